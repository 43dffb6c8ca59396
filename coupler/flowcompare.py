"""The near-bed flow a run's DEM sees, against a resolved 3-D reference (``coupler compare-flow``).

:func:`compare_flow` runs the reference flow on RUN's geometry (``flow.model = "rans3d"``
with ``mesh.layers_3d`` layers, at least 20) as a variant in ``RUN/compare-flow/reference``
(:mod:`coupler.variants`): cached by its stage keys, resumed and stopped like any run.
Then it reads both flows where the grains are and compares them
(:func:`near_bed_table`, :func:`summarize`):

* stations every mesh cell along the meander (the reaches before and after left out),
  at the centreline and 0.35 W either side of it (the right and the left bank's side);
* at the grain-centre heights ``d/2``, ``H_s/2`` and ``H_s`` above the bed (``H_s`` the
  hop height of the uniform flow, eq 29);
* per point the horizontal speed and the deviation of the horizontal velocity from the
  same flow's depth-averaged direction there (degrees, positive to the left): RUN's own
  flow model with its near-bed profile and secondary-flow closure (what the DEM reads),
  and the reference's resolved field with its wall-law reconstruction below the first
  cell centre.

Outputs in ``RUN/compare-flow/``: ``near_bed.csv`` (``s_m, n_m, z_m, speed_model_m_s,
angle_model_deg, speed_ref_m_s, angle_ref_deg``), ``summary.json`` (``deviation_rms_deg``
and ``near_bed_speed_rel_rms`` over every point, ``apex_deviation_model_deg`` and
``apex_deviation_ref_deg`` at the apexes' centreline at ``d/2``) and ``near_bed.png``.

The reference's set-up (:data:`REFERENCE_DEFAULTS`, each an option):

* ``lid``: ``shallow-water`` puts its rigid lid at the surface of the case's
  shallow-water solve (``flow.lid_3d``; the usual practice of 3-D river models),
  ``solved-depth`` at the uniform depth its own iteration finds;
* ``banks``: ``no-slip`` smooth walls or ``slip`` (``flow.banks_3d``);
* ``ks``: ``manning-strickler``, the bed roughness of RUN's Manning n, or ``grain``,
  ``flow.ks_over_d`` grain diameters (``flow.ks_3d``);
* ``cells_across``: RUN's, at least :data:`MIN_CELLS_ACROSS`: on the default meander the
  bed deviation at the apexes moves by 12 degrees from 10 to 20 cells across and by 2
  from 20 to 40 (docs/BENCHMARKS.md).

Not done (issue 22): its layers are uniform, not graded towards the bed and banks.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coupler import pipeline
from coupler.case.config import Case
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.contracts.rundir import Run, write_json
from coupler.errors import CaseError, RunError
from coupler.progress import ProgressCallback
from coupler.variants import prepare_variant, reuse_pool, reuse_stages

__all__ = ["COLUMNS", "LAYERS_RANGE", "MIN_CELLS_ACROSS", "REFERENCES", "REFERENCE_CHOICES",
           "REFERENCE_DEFAULTS", "SIDE_FRACTION", "compare_flow", "near_bed_table",
           "summarize"]

REFERENCES = ("rans3d",)
LAYERS_RANGE = (20, 200)
CELLS_ACROSS_RANGE = (4, 400)
MIN_CELLS_ACROSS = 20
"""The reference's default cells across when RUN has fewer."""
REFERENCE_CHOICES: dict[str, tuple[str, tuple[str, ...]]] = {
    "lid": ("lid_3d", ("shallow-water", "solved-depth")),
    "banks": ("banks_3d", ("no-slip", "slip")),
    "ks": ("ks_3d", ("manning-strickler", "grain")),
}
"""Reference option -> the rans3d ``flow`` key it sets and its allowed values."""
REFERENCE_DEFAULTS: dict[str, str] = {"lid": "shallow-water", "banks": "no-slip",
                                      "ks": "manning-strickler"}
SIDE_FRACTION = 0.35
"""Cross-stream positions: the centreline and this fraction of the width either side."""
REFERENCE_SOLVER = ("flow.tolerance=1e-5",)
"""The reference's residual tolerance: 1e-5 fixes the straight channel's profile and slope
to 1e-6 of the 1e-6 solution's (``coupler.verification.rans3d_checks``), in fewer
iterations."""
COLUMNS = ("s_m", "n_m", "z_m", "speed_model_m_s", "angle_model_deg", "speed_ref_m_s",
           "angle_ref_deg")


def grain_heights(case: Case) -> tuple[float, ...]:
    """``d/2``, ``H_s/2`` and ``H_s`` above the bed (each at least ``d/2``), ascending."""
    r = 0.5 * case.grain.diameter_m
    hs = uniform_flow(case).hop_height_m
    return tuple(sorted({r, max(r, 0.5 * hs), max(r, hs)}))


def _deviation(sampler: Any, cl: Any, s: np.ndarray, n: np.ndarray, zeta: np.ndarray,
               slope: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed and deviation (degrees, left positive) from the depth-averaged direction."""
    xy = cl.to_xy(s, n)
    pts = np.column_stack([xy, zeta - slope * s])
    u = sampler.velocity(pts, clamp=True)
    mean = sampler.velocity(np.column_stack([xy, 0.5 * sampler.depth - slope * s]),
                            depth_averaged=True, clamp=True)
    ang = np.arctan2(u[:, 1], u[:, 0]) - np.arctan2(mean[:, 1], mean[:, 0])
    ang = (ang + math.pi) % (2.0 * math.pi) - math.pi
    return np.hypot(u[:, 0], u[:, 1]), np.degrees(ang)


def near_bed_table(case: Case, model: Any, reference: Any,
                   centerline: Any | None = None) -> pd.DataFrame:
    """Both flows at the grain heights along the meander (columns :data:`COLUMNS`).

    Args:
        case: RUN's case.
        model: RUN's sampler (:func:`coupler.stages.flow.sampler.load_sampler`).
        reference: The reference's sampler.
        centerline: The planform (default: the case's).
    """
    cl = centerline if centerline is not None else Centerline(case.channel)
    ch = case.channel
    s0 = ch.entry_length_m
    s1 = cl.length - ch.exit_length_m
    step = case.mesh.cell_length_m
    s_st = np.arange(s0 + 0.5 * step, s1, step)
    w = ch.width_m
    n_st = np.array([-SIDE_FRACTION * w, 0.0, SIDE_FRACTION * w])
    z_st = np.array(grain_heights(case))
    S, N, Z = (a.ravel() for a in np.meshgrid(s_st, n_st, z_st, indexing="ij"))
    sm, am = _deviation(model, cl, S, N, Z, ch.slope)
    sr, ar = _deviation(reference, cl, S, N, Z, ch.slope)
    return pd.DataFrame({"s_m": S, "n_m": N, "z_m": Z, "speed_model_m_s": sm,
                         "angle_model_deg": am, "speed_ref_m_s": sr, "angle_ref_deg": ar})


def summarize(table: pd.DataFrame, apexes: np.ndarray, cell_m: float,
              curvature: np.ndarray | None = None) -> dict[str, Any]:
    """The comparison's numbers (module docstring).

    ``deviation_rms_deg``: rms of (model - reference) deviation over every point;
    ``near_bed_speed_rel_rms``: rms of the speed difference over the rms reference speed;
    the apex values: the mean over apexes of the centreline deviation at the lowest
    height, each taken at the station nearest the apex, positive towards the inside of
    the bend (the sign of ``curvature`` at each apex; without it, the magnitude).
    """
    low = table["z_m"] == table["z_m"].min()
    centre = table["n_m"].abs() < 1e-12
    sel = table[low & centre]
    model_apex, ref_apex = [], []
    apexes = np.asarray(apexes, dtype=float)
    signs = None if curvature is None else np.sign(np.asarray(curvature, dtype=float))
    for k, a in enumerate(apexes):
        if len(sel) == 0:
            break
        i = int(np.argmin(np.abs(sel["s_m"].to_numpy() - a)))
        if abs(float(sel["s_m"].iloc[i]) - a) <= cell_m:
            m, r = float(sel["angle_model_deg"].iloc[i]), float(sel["angle_ref_deg"].iloc[i])
            if signs is None:
                m, r = abs(m), abs(r)
            else:
                m, r = m * signs[k], r * signs[k]
            model_apex.append(m)
            ref_apex.append(r)
    return {
        **_differences(table),
        "apex_deviation_model_deg": float(np.mean(model_apex)) if model_apex else None,
        "apex_deviation_ref_deg": float(np.mean(ref_apex)) if ref_apex else None,
        "points": len(table),
        "per_height": {f"{z:.6g}": _differences(g) for z, g in table.groupby("z_m")},
    }


def _differences(g: pd.DataFrame) -> dict[str, float]:
    """rms of the deviation difference, and of the speed difference over the reference's."""
    d_ang = g["angle_model_deg"] - g["angle_ref_deg"]
    d_speed = g["speed_model_m_s"] - g["speed_ref_m_s"]
    return {"deviation_rms_deg": float(np.sqrt(np.mean(d_ang**2))),
            "near_bed_speed_rel_rms": float(np.sqrt(np.mean(d_speed**2))
                                            / np.sqrt(np.mean(g["speed_ref_m_s"] ** 2)))}


def _figure(table: pd.DataFrame, apexes: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    low = table[table["z_m"] == table["z_m"].min()]
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    names = {-1: "right bank's side", 0: "centreline", 1: "left bank's side"}
    for ax, (sign, name) in zip(axes, sorted(names.items(), reverse=True), strict=True):
        g = low[np.sign(low["n_m"].round(12)) == sign]
        ax.plot(g["s_m"], g["angle_model_deg"], label="RUN's flow model and closure")
        ax.plot(g["s_m"], g["angle_ref_deg"], label="3-D reference", ls="--")
        for a in apexes:
            ax.axvline(a, color="0.7", ls=":", lw=0.8)
        ax.set_ylabel("deviation (deg)")
        ax.set_title(f"{name}, z = {1e3 * float(g['z_m'].iloc[0]):.2f} mm above the bed",
                     fontsize=9)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("s along the centreline (m)")
    fig.suptitle("Near-bed deviation from the depth-averaged direction (left positive)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def compare_flow(run_dir: str | Path, *, reference: str = "rans3d", layers: int = 20,
                 lid: str = REFERENCE_DEFAULTS["lid"], banks: str = REFERENCE_DEFAULTS["banks"],
                 ks: str = REFERENCE_DEFAULTS["ks"], cells_across: int | None = None,
                 nprocs: int = 1, progress: ProgressCallback | None = None,
                 reference_overrides: tuple[str, ...] = ()) -> dict[str, Any]:
    """Run (or reuse) the reference flow on RUN's geometry and compare (module docstring).

    Args:
        run_dir: A run whose flow stage has finished.
        reference: The reference flow model (:data:`REFERENCES`).
        layers: The reference's layers over the depth (:data:`LAYERS_RANGE`).
        lid, banks, ks: The reference's lid, banks and bed roughness
            (:data:`REFERENCE_CHOICES`).
        cells_across: The reference's cells across; default RUN's, at least
            :data:`MIN_CELLS_ACROSS`.
        nprocs: MPI ranks of the reference's solver.
        progress: Progress callback of the reference's stages.
        reference_overrides: Further ``section.key=value`` overrides of the reference's
            case (its solver controls, say).

    Returns:
        The summary written to ``RUN/compare-flow/summary.json``.

    Raises:
        CaseError: An unknown reference or option value, or a count out of range.
        RunError: RUN has no finished flow, or the reference failed.
    """
    from coupler.stages.flow.sampler import load_sampler

    if reference not in REFERENCES:
        raise CaseError("--reference", reference, " | ".join(REFERENCES))
    lo, hi = LAYERS_RANGE
    if not lo <= layers <= hi:
        raise CaseError("--layers", layers, f"[{lo}, {hi}]")
    chosen = {"lid": lid, "banks": banks, "ks": ks}
    for option, value in chosen.items():
        allowed = REFERENCE_CHOICES[option][1]
        if value not in allowed:
            raise CaseError(f"--{option}", value, " | ".join(allowed))
    if cells_across is not None and not (
            CELLS_ACROSS_RANGE[0] <= cells_across <= CELLS_ACROSS_RANGE[1]):
        raise CaseError("--cells-across", cells_across, "[{}, {}]".format(*CELLS_ACROSS_RANGE))
    run_dir = Path(run_dir).resolve()
    run = Run(run_dir)
    if not run.is_run() or run.stage_record("flow") is None:
        raise RunError(f"{run_dir}: no finished flow stage (run `coupler run {run_dir}` first)")
    case = run.case
    out = run_dir / "compare-flow"
    ref_dir = out / "reference"
    out.mkdir(parents=True, exist_ok=True)
    across = (max(case.mesh.cells_across, MIN_CELLS_ACROSS) if cells_across is None
              else cells_across)
    settings = tuple(f"flow.{REFERENCE_CHOICES[o][0]}='{v}'" for o, v in chosen.items())
    prepare_variant(run.case_path, ref_dir,
                    (f"flow.model='{reference}'", f"mesh.layers_3d={layers}",
                     f"mesh.cells_across={across}", *settings, *REFERENCE_SOLVER,
                     *reference_overrides))
    reuse_stages(ref_dir, reuse_pool(run_dir, out))
    # Only the flow: the reference's grains are not asked for.
    pipeline.run(ref_dir, stages=("geometry", "flow"), nprocs=nprocs, progress=progress)
    ref_run = Run(ref_dir)
    model = load_sampler(case, run.stage_dir("flow"))
    ref = load_sampler(ref_run.case, ref_run.stage_dir("flow"))
    table = near_bed_table(case, model, ref)
    table.to_csv(out / "near_bed.csv", index=False, float_format="%.9g")
    cl = Centerline(case.channel)
    apexes = cl.bed_apexes()
    summary = summarize(table, apexes, case.mesh.cell_length_m, cl.curvature(apexes))
    summary.update({
        "reference": reference, "layers": layers, "cells_across": across, **chosen,
        "model": case.flow.model, "secondary_flow": case.flow.secondary_flow,
        "near_bed_profile": case.flow.near_bed_profile,
        "heights_m": list(grain_heights(case)),
        "side_fraction_of_width": SIDE_FRACTION,
        "reference_depth_m": float(ref.depth),
        "files": ["near_bed.csv", "near_bed.png", "summary.json"],
    })
    write_json(out / "summary.json", summary)
    _figure(table, apexes, out / "near_bed.png")
    return summary

