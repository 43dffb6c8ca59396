"""The post stage: impacts -> erosion -> widths, diagnostics, figures, VTK, summary.

:class:`post.analysis.RunAnalysis` (re-exported here) loads a finished run lazily, so
the CLI's single commands read only what they need.  :func:`run_post` is the
pipeline's entry point and writes everything under the directory it is given.

Erosion inputs can be changed without rerunning the DEM: :func:`with_overrides`
applies ``section.key`` values to a case and revalidates it.

Files written by :func:`run_post` (bins along s of ``erosion.bin_m``; only the
recording window counts, see :attr:`RunAnalysis.window`: impacts and snapshots
before it are excluded everywhere, and eq 30's ``T_s`` is its length; a bin no
grain reached in it is "no data", NaN):

* ``width_paper.csv``, ``width_mass-balance.csv`` and their ``.png``: erosion width
  (m) per bin for the left and right banks, ``both`` (sum) and ``max``
  (see :mod:`post.width`);
* ``erosion_per_bin.csv``: impacts and simulated eroded mass per bank and bin;
* ``erosion_per_triangle.csv``: the same per STL triangle, with its area and the
  eroded depth; ``banks.vtp``: bed and banks with per-triangle ``impacts``,
  ``eroded_mass_kg`` (simulated) and ``eroded_depth_m`` (scaled like the
  mass-balance width) for ParaView;
* ``angles.csv``, ``angle_histogram.csv`` and their ``.png``; ``speed.csv``,
  ``speed.png``; ``spread.csv``, ``spread.png`` (:mod:`post.diagnostics`; speed
  and spread are skipped with a warning when the run has no ``stats.csv``);
* ``hops.csv``, ``hop_heights.png``: the saltation hops of the tracked grains
  (:mod:`post.hops`) against Sklar and Dietrich's height at the case's uniform flow
  (the summary's ``diagnostics.hops``), skipped with a warning when the run has no
  track record; ``diagnostics.grain_speed_spread``: the spread of the snapshot
  grain speeds;
* ``laws.csv``, ``width_laws.png``, ``bed_erosion.csv``, ``bed_erosion.png``,
  ``bed_map.png``: every erosion law side by side and the bed erosion
  (:mod:`post.compare_laws`; the summary's keys ``laws`` and ``bed``);
* the stage summary: impacts per bank (recorded, after the spin-up, and those whose
  recorded velocity does not head into the wall, which get alpha = 0), eroded
  mass per bank (``eroded_mass_kg``: simulated E/CRC ``sum ER m``;
  ``eroded_mass_experiment_kg``: times ``beta_m (N_o T_o)/(N_s T_s)``), per method
  and bank the maximum width, its s and distance after the last apex, the mean
  and the linear trend along s (slope, standard error, r, p), the outer-bank
  shares of :func:`outer_bank_shares` (``outer_bank``) and per local bend of
  :func:`post.shares.local_outer_bank_shares` (``outer_bank_local``), the
  diagnostics' means, the exposure per bin (grain-seconds), the paper's claims
  (:mod:`post.claims`, within-run intervals, judged against practical margins) and
  the inputs.

The impact record must be the one the DEM summary describes (its rows and
bytes, :func:`coupler.contracts.records.impact_record_mismatch`): a record cut short
is refused (:class:`RunError`).  ``force_partial`` analyses it anyway, and marks every
output: the summary's keys ``partial_record`` (true) and ``partial_record_detail``,
a ``partial_record`` column in every CSV, ``[PARTIAL RECORD]`` in every figure title
and a line of the printed report.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coupler.case.config import (
    Case,
    CaseError,
    apply_overrides,
    case_from_dict,
    case_to_dict,
)
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.contracts.rundir import SUMMARY_FILE, Run, summary_path, write_text
from coupler.errors import PostError
from coupler.progress import Progress, ProgressCallback
from post import claims, compare_laws, diagnostics, hops, plots, records, vtk, width
from post.analysis import RunAnalysis
from post.laws import LAW_LABELS, LAWS
from post.shares import local_outer_bank_shares, outer_bank_shares

__all__ = [
    "OVERRIDE_KEYS",
    "RunAnalysis",
    "format_report",
    "run_post",
    "with_overrides",
]

log = logging.getLogger(__name__)

# CLI option -> case key of the erosion inputs that may change without a DEM rerun.
OVERRIDE_KEYS: dict[str, str] = {
    "brinell": "wall.brinell_hardness",
    "fs": "erosion.fs",
    "c": "erosion.c",
    "n": "erosion.n",
    "beta_m": "erosion.beta_m",
    "bin": "erosion.bin_m",
    "spinup": "erosion.spinup_s",
    "min_normal_speed": "erosion.min_normal_speed_m_s",
    "method": "erosion.method",
    "law": "erosion.law",
    "kv": "erosion.kv",
    "tensile_strength": "wall.tensile_strength_pa",
}


def with_overrides(case: Case, overrides: Mapping[str, Any]) -> Case:
    """Return ``case`` with ``{"section.key": value}`` applied and revalidated.

    Raises:
        PostError: A value is out of range or the key is unknown (one line).
    """
    if not overrides:
        return case
    items = [f"{k}={_toml_literal(v)}" for k, v in overrides.items()]
    try:
        return case_from_dict(apply_overrides(case_to_dict(case), items))
    except CaseError as exc:
        raise PostError(f"bad override: {exc}") from None


def _toml_literal(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_literal(v) for v in value) + "]"
    return repr(float(value))


def _width_summary(table: pd.DataFrame, cl: Centerline) -> dict[str, Any]:
    apexes = cl.bed_apexes()
    out: dict[str, Any] = {}
    tr = width.trends(table)
    for col in width.WIDTH_COLUMNS:
        w = table[col].to_numpy(float)
        ok = np.isfinite(w)
        if not ok.any():
            out[col] = {"max_m": None, "s_at_max_m": None, "after_apex_m": None,
                        "mean_m": None, "trend_m_per_m": tr[col], "bins_no_data": len(w)}
            continue
        i = int(np.nanargmax(w))
        s_max = float(table["s_mid_m"].iloc[i])
        before = apexes[apexes <= s_max]
        out[col] = {
            "max_m": float(w[i]), "s_at_max_m": s_max,
            "after_apex_m": float(s_max - before.max()) if len(before) else None,
            "mean_m": float(np.nanmean(w)), "trend_m_per_m": tr[col],
            "bins_no_data": int((~ok).sum()),
        }
    return out


def _exposure_summary(expo: np.ndarray | None, edges: np.ndarray) -> dict[str, Any]:
    """Grain-seconds per bin in the recording window: range and the bins without data."""
    if expo is None:
        return {"available": False}
    mids = 0.5 * (edges[:-1] + edges[1:])
    return {"available": True, "min_grain_s": float(expo.min()),
            "max_grain_s": float(expo.max()), "mean_grain_s": float(expo.mean()),
            "bins": len(expo), "bins_no_grain": int((expo <= 0).sum()),
            "s_no_grain_m": [float(s) for s in mids[expo <= 0]]}


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN and inf become null, numpy scalars plain numbers."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as indented JSON (NaN -> null), atomically."""
    write_text(path, json.dumps(_clean(dict(data)), indent=2, allow_nan=False) + "\n")


def _speed_spread(an: RunAnalysis) -> dict[str, Any] | str:
    """:func:`post.hops.speed_spread` of the recording window, or why it was skipped."""
    try:
        # Downstream of the straight entry reach only: the feed box is at its
        # upstream end, where grains are still falling and accelerating.
        return hops.speed_spread(an.stats, an.case.channel.entry_length_m,
                                 spinup_s=an.spinup_s)
    except PostError as exc:
        log.warning("grain speed spread skipped: %s", exc)
        return f"skipped: {exc}"


def _hop_outputs(an: RunAnalysis, out: Path, save_csv: Callable[[pd.DataFrame, str], None],
                 files: list[str]) -> dict[str, Any] | str:
    """``hops.csv``, ``hop_heights.png`` and their summary, or why they were skipped."""
    case = an.case
    d = case.grain.diameter_m
    if case.dem.track_stride == 0:
        # Not asked for: no warning (dem.track_stride = 0 is the default).
        return "skipped: dem.track_stride = 0 (no grain tracked)"
    try:
        tracks = hops.read_tracks(an.dem_dir)
    except PostError as exc:
        log.warning("saltation hops skipped: %s", exc)
        return f"skipped: {exc}"
    if not len(tracks):
        log.warning("saltation hops skipped: the track record in %s has no rows", an.dem_dir)
        return f"skipped: the track record in {an.dem_dir} has no rows"
    # Separations below a tenth of a grain are the contact chatter of a grain sliding
    # or rolling on the bed (a make-and-break of the contact), not hops.
    table = hops.hop_table(tracks, min_height_m=0.1 * d)
    t0, t1 = an.window
    in_window = (table["t_start"].to_numpy(float) >= t0) & (table["t_end"].to_numpy(float) <= t1)
    table = table[in_window].reset_index(drop=True)
    flow = uniform_flow(case)
    try:
        expected: dict[str, Any] | str = hops.sklar_dietrich_dimensional(
            flow.shields, case.flow.critical_shields, d,
            case.grain.density_kg_m3 / case.water.density_kg_m3 - 1.0, case.flow.gravity_m_s2)
    except ValueError as exc:
        expected = f"not applicable: {exc}"
    save_csv(table, "hops.csv")
    plots.plot_hop_heights(table, out / "hop_heights.png", d,
                           expected["hop_height_m"] if isinstance(expected, dict) else None)
    files.append("hop_heights.png")
    return hops.hop_summary(table, d) | {"sklar_dietrich": expected, "min_height_m": 0.1 * d,
                                          "recording_window_s": [t0, t1]}


def run_post(
    case: Case, run_dir: str | Path, out_dir: str | Path,
    progress: ProgressCallback | None = None, *, force_partial: bool = False,
) -> dict[str, Any]:
    """Post stage entry point: write tables, figures, VTK and the stage summary.

    Args:
        case: The run's case (erosion inputs may differ from the DEM's).
        run_dir: The run directory with finished ``dem/`` and ``geometry/``.
        out_dir: Where to write (the pipeline passes ``RUN/post.partial``).
        progress: Optional progress callback.
        force_partial: Analyse an impact record that does not match the DEM summary,
            marking every output as partial (module docstring).

    Returns:
        The summary dict, also written into ``out_dir``.

    Raises:
        PostError: Missing run or DEM output, no impacts, bad inputs.
        RunError: The impact record does not match the DEM summary (no ``force_partial``).
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    steps = 7

    def step(i: int, message: str) -> None:
        if progress is not None:
            progress(Progress(stage="post", done=float(i), total=float(steps), unit="steps",
                              message=message))

    an = RunAnalysis(case, run_dir, progress, force_partial=force_partial)
    with plots.partial_titles(an.partial_record is not None):
        summary = _run_post(an, out, step, t0)
    write_json(summary_path(out), summary)
    step(7, "done")
    return _clean(summary)


def _run_post(an: RunAnalysis, out: Path, step: Callable[[int, str], None],
              t0: float) -> dict[str, Any]:
    """The body of :func:`run_post`: every file but the summary, and the summary."""
    case = an.case
    cl = an.centerline
    apexes = cl.bed_apexes()
    files: list[str] = []
    partial = an.partial_record

    def save_csv(table: pd.DataFrame, name: str) -> None:
        records.mark_partial(table, partial).to_csv(out / name, index=False, float_format="%.9g")
        files.append(name)

    step(0, "reading impacts")
    all_imp = an.all_impacts
    imp = an.impacts
    step(1, "erosion widths")
    widths: dict[str, Any] = {}
    heights: dict[str, Any] = {}
    primary: pd.DataFrame | None = None
    for method in width.METHODS:
        table, h = an.width(method)
        if method == case.erosion.method:
            primary = table
        save_csv(table, f"width_{method}.csv")
        plots.plot_width(table, method, out / f"width_{method}.png", apexes)
        files.append(f"width_{method}.png")
        widths[method] = _width_summary(table, cl)
        if h:
            heights[method] = h
    save_csv(an.per_bin(), "erosion_per_bin.csv")

    step(2, "collision angles")
    angles = an.angles()
    save_csv(angles, "angles.csv")
    hist = an.angle_histogram()
    save_csv(hist, "angle_histogram.csv")
    plots.plot_angles(angles, out / "angles.png", apexes)
    plots.plot_angle_histogram(hist, out / "angle_histogram.png", apexes)
    files += ["angles.png", "angle_histogram.png"]

    step(3, "grain speed and spread")
    diag: dict[str, Any] = {}
    for group in ("left", "right", "banks", "bed"):
        sel_g = records.bank_mask(imp, *diagnostics.ANGLE_GROUPS[group])
        deg = np.degrees(imp["alpha"].to_numpy(float)[sel_g])
        diag[f"mean_angle_deg_{group}"] = float(deg.mean()) if len(deg) else None
        speeds = imp["speed"].to_numpy(float)[sel_g]
        diag[f"mean_impact_speed_m_s_{group}"] = float(speeds.mean()) if len(speeds) else None
    speed: pd.DataFrame | None = None
    spread: pd.DataFrame | None = None
    try:
        speed = an.speed()
        spread = an.spread()
    except PostError as exc:
        log.warning("speed and spread skipped: %s", exc)
        diag["speed_and_spread"] = f"skipped: {exc}"
    else:
        save_csv(speed, "speed.csv")
        save_csv(spread, "spread.csv")
        plots.plot_speed(speed, out / "speed.png", apexes)
        plots.plot_spread(spread, out / "spread.png", apexes)
        files += ["speed.png", "spread.png"]
        diag["mean_grain_speed_m_s"] = float(np.nanmean(speed["mean_speed_m_s"]))
        diag["mean_sigma_t"] = float(np.nanmean(spread["sigma_t"]))
    diag["grain_speed_spread"] = _speed_spread(an)
    diag["hops"] = _hop_outputs(an, out, save_csv, files)

    ch = case.channel
    reach = (ch.entry_length_m, ch.entry_length_m + ch.waves * ch.wavelength_m)
    peaks = width.peak_widths(primary, apexes, ch.wavelength_m) if primary is not None else []
    diag["peak_width_bins"] = peaks
    diag["mean_peak_width_bins"] = float(np.mean(peaks)) if peaks else None
    ob = outer_bank_shares(an)
    if primary is None:
        raise PostError(f"unknown width method {case.erosion.method!r}")
    ob_local = local_outer_bank_shares(an)
    run_claim_list = claims.run_claims(primary, speed, spread, ob, apexes, ch.wavelength_m,
                                       reach, local_outer=ob_local)
    expo = an.exposure

    step(4, "per-triangle erosion and VTK")
    tri = an.per_triangle().merge(compare_laws.per_triangle_laws(imp, LAWS),
                                  on=["bank", "tri"], how="left")
    try:
        _, tri = vtk.write_surfaces(an.run.stage_dir("geometry"), tri, an.depth_per_kg,
                                    out / "banks.vtp")
        files.append("banks.vtp")
    except PostError as exc:
        log.warning("bank VTK skipped: %s", exc)
    save_csv(tri, "erosion_per_triangle.csv")
    laws_summary, law_files = compare_laws.write_law_outputs(an, out)
    files += law_files

    step(5, "summary")
    banks = ("left", "right", "bed")
    sel = {b: records.bank_mask(imp, b) for b in banks}
    mass = {b: float(imp["eroded_mass"].to_numpy(float)[sel[b]].sum()) for b in banks}
    summary: dict[str, Any] = {
        "stage": "post",
        "partial_record": partial is not None,
        "partial_record_detail": partial,
        "impacts_recorded": {b: int(records.bank_mask(all_imp, b).sum()) for b in banks},
        "impacts": {b: int(sel[b].sum()) for b in banks},
        "impacts_not_heading_into_wall": {
            b: int((imp["v_into"].to_numpy(float)[sel[b]] <= 0).sum()) for b in banks},
        "eroded_mass_kg": mass,
        "eroded_mass_experiment_kg": {b: an.inputs.beta_m * an.factor * m
                                      for b, m in mass.items()},
        "mean_erosion_ratio": {
            b: float(imp["er"].to_numpy(float)[sel[b]].mean())
            if sel[b].any() else None for b in banks
        },
        "sliding_contacts_excluded": an.sliding_share,
        "width": widths,
        "primary_method": case.erosion.method,
        "erosion_law": case.erosion.law,
        "laws": laws_summary["per_law"],
        "bed": laws_summary["bed"],
        "wetted_height_m": heights,
        "outer_bank": ob,
        "outer_bank_local": ob_local,
        "diagnostics": diag,
        "exposure": _exposure_summary(expo, an.edges),
        "claims": run_claim_list,
        "inputs": an.inputs_summary(),
        "bend_apexes_m": [float(a) for a in apexes],
        "files": [*files, SUMMARY_FILE],
        "wall_time_s": time.perf_counter() - t0,
    }
    return summary


def _num(x: Any, scale: float = 1.0, fmt: str = ".4g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(scale * float(x), fmt)


def format_report(run_dir: str | Path, stage_walls: Mapping[str, float] | None = None) -> str:
    """The end-of-run report as text, from ``RUN/post`` and ``RUN/dem`` summaries.

    Args:
        run_dir: A run directory whose post stage has finished.
        stage_walls: Wall time (s) of each stage of this invocation, if known.

    Raises:
        PostError: No post summary in ``RUN/post``.
    """
    rd = Run(run_dir)
    run = rd.path
    path = rd.summary_path("post")
    try:
        post = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PostError(f"cannot read {path}: {exc}") from None
    dem: dict[str, Any] = {}
    try:
        dem = json.loads(rd.summary_path("dem").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        log.info("no readable DEM summary in %s", rd.dem_dir)
    lines = [f"Report of {run}"]
    if post.get("partial_record"):
        lines.append(f"  PARTIAL RECORD, analysed with --force-partial: "
                     f"{post.get('partial_record_detail')}")
    figs = sorted(name for name in post.get("files", []) if name.endswith(".png"))
    post_dir = rd.stage_dir("post")
    lines.append(f"  figures in {post_dir}: {', '.join(figs)}")
    if "banks.vtp" in post.get("files", []):
        lines.append(f"  bank surfaces with eroded depth (ParaView): {post_dir / 'banks.vtp'}")
    if dem:
        lines.append(
            f"  grains fed {dem.get('inserted_count', 'n/a')} "
            f"({_num(dem.get('inserted_mass_kg'))} kg), removed at the outlet "
            f"{dem.get('removed_count', 'n/a')}, still in the flume "
            f"{dem.get('present_count', 'n/a')}; simulated {_num(dem.get('duration_s'))} s"
        )
    imp = post["impacts"]
    mass = post["eroded_mass_kg"]
    mass_x = post["eroded_mass_experiment_kg"]
    lines.append(f"  impacts after spin-up: left {imp['left']}, right {imp['right']}, "
                 f"bed {imp['bed']}")
    law = post.get("erosion_law", "ecrc")
    lines.append(
        f"  eroded mass, simulated ({LAW_LABELS.get(law, law)}): left {_num(mass['left'])} kg, "
        f"right {_num(mass['right'])} kg, bed {_num(mass['bed'])} kg; scaled to the experiment "
        f"(x beta_m N_o T_o / N_s T_s): left {_num(mass_x['left'])} kg, "
        f"right {_num(mass_x['right'])} kg"
    )
    for method, banks in post["width"].items():
        mark = " (primary)" if method == post.get("primary_method") else ""
        parts = []
        for bank in ("left", "right", "max"):
            w = banks[bank]
            t = w["trend_m_per_m"]
            parts.append(
                f"{bank} max {_num(w['max_m'], 1e3)} mm at s = {_num(w['s_at_max_m'], 1, '.3f')} m,"
                f" trend {_num(t['slope'], 1e3)} +- {_num(t['stderr'], 1e3)} mm/m"
            )
        lines.append(f"  width, {method}{mark}: " + "; ".join(parts))
    expo = post.get("exposure", {})
    window = post.get("inputs", {}).get("recording_window_s")
    if window:
        lines.append(f"  recording window {_num(window[0])}-{_num(window[1])} s "
                     f"(T_s = {_num(window[1] - window[0])} s of eq 30)")
    if expo.get("available"):
        nog = expo.get("bins_no_grain", 0)
        lines.append(f"  exposure per bin {_num(expo['min_grain_s'])}-{_num(expo['max_grain_s'])}"
                     f" grain-s; {nog} of {expo['bins']} bins saw no grain (no data)")
    ob = post["outer_bank"]
    per = ", ".join(
        f"{_num(a['s_apex_m'], 1, '.2f')} m: {_num(a['outer_mass_share'], 1, '.2f')}"
        for a in ob["apexes"]
    )
    lines.append(
        f"  share of bank erosion on the outer bank within {_num(ob['window_m'])} m after each "
        f"apex: pooled {_num(ob['pooled_outer_mass_share'], 1, '.3f')} (0.5 = no preference); "
        f"per apex {per}"
    )
    for name, row in post.get("laws", {}).items():
        bed = post.get("bed", {}).get(name, {})
        lines.append(
            f"  law {LAW_LABELS.get(name, name)}: max width {_num(row['max_m'], 1e3)} mm at "
            f"s = {_num(row['s_at_max_m'], 1, '.3f')} m, trend {_num(row['trend_m_per_m'], 1e3)}"
            f" mm/m, outer-bank share {_num(row['outer_bank_share'], 1, '.3f')}; bed lowering "
            f"{_num(bed.get('mean_bed_depth_m'), 1e3)} mm (mean), bank/bed "
            f"{_num(bed.get('lateral_to_vertical_of_means'))}"
        )
    if post.get("claims"):
        lines.append("  the paper's claims (statistic [95 % interval], verdict (margin)):")
        lines += claims.format_claims(post["claims"])
    if stage_walls:
        lines.append("  wall time: " + ", ".join(
            f"{k} {v:.1f} s" for k, v in stage_walls.items()))
    return "\n".join(lines)
