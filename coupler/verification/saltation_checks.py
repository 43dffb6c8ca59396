"""Verification of the grains' saltation (``coupler verify saltation``).

Free grains (no lid) are fed into a straight channel of the default case's
cross-section and run through the production DEM (:func:`coupler.stages.dem.worker.run_dem`)
with shear lift (``fluid-shear``, or ``wiberg-smith`` with ``relative_lift = 1``), a
rough bed (``stochastic``) and the rest of its DEM physics (turbulence, restitution)
as the default case file sets them.  The flow is the uniform flow of the slope and the
discharge (with the default case's side-wall friction: its Shields number is the bed's),
along the channel, with the rough log law near the bed
(``flow.near_bed_profile = "rough-log"``); no flow solver runs.  ``spin_rebound = 1``
rebounds the bumps with the grain's spin (``dem.bed_rebound = "spin"``),
``added_mass = C_m`` adds the added mass to the grains' free motion
(``dem.added_mass_coefficient``), ``flux_normals = 1`` weights the bumps' normals by the
arrival flux (``dem.bump_normals = "flux"``); all are off by default.

Hops are read from the tracks (``dem.track_stride = 1``, every grain;
:mod:`post.hops`): from one bed contact to the next, at least a tenth of a grain
high (smaller separations are the contact chatter of a sliding grain).  Only hops
that begin after a development length (``develop_m`` from the inlet, where the
grains fall from the feed and accelerate) and end before the exit reach count.
Their mean height, mean length and speed (total length over total duration) are
compared with the Sklar and Dietrich (2004) fits at the run's transport stage
``tau*/tau*_c`` (the uniform flow's Shields number over ``flow.critical_shields``).

Tolerance 30 % of the fit.  The fits pass through flume data (Abbott and Francis
1977; Fernandez Luque and van Beek 1976; Sekine and Kikkawa 1992; Lee and Hsu
1994; Hu and Hui 1996; Nino et al. 1994) that scatter about them by tens of per
cent at a given transport stage, between data sets more than within one; a model
within 30 % of the fit lies within that scatter, one outside it does not (the
issue's criterion).  The spread of the grain speeds (their standard deviation over
the snapshots in the measured reach) is reported with the inputs
(``grain_speed_cv``), as are the hop count and the transport stage.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any

from coupler.bench.synthetic import write_synthetic_upstream
from coupler.case.config import Case, load_case
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.resources import cases_dir
from coupler.stages.dem.worker import run_dem
from coupler.verification.registry import (
    Check,
    Quantity,
    VerifyResult,
    quantity,
    resolve_inputs,
)

__all__ = ["CHECKS", "DEFAULTS", "TOLERANCE", "saltation", "saltation_case"]

DEFAULTS: dict[str, float] = {
    "slope": 0.01, "discharge": 5.0e-4, "diameter": 7.4e-4,
    "duration": 4.0, "feed": 5.0e-7, "length": 0.6, "develop_m": 0.2,
    "lift_coefficient": 0.2, "bed_roughness_m": 5.0e-4, "seed": 4242.0,
    "relative_lift": 0.0, "spin_rebound": 0.0, "added_mass": 0.0, "flux_normals": 0.0,
}
"""``--set`` inputs: slope, discharge (m^3/s), grain diameter (m), simulated time (s),
feed (m^2/s), channel length (m), development length (m), C_L, bump diameter (m), seed,
1 for the lift of the velocities relative to the grain (``dem.lift = "wiberg-smith"``)
instead of the fluid's (``"fluid-shear"``, the closer of the two: docs/BENCHMARKS.md),
1 for the bumps' rebound with the grain's spin (``dem.bed_rebound = "spin"``), the
added-mass coefficient C_m (``dem.added_mass_coefficient``), and 1 for the bumps' normals
weighted by the arrival flux (``dem.bump_normals = "flux"``)."""
TOLERANCE = 0.30
MIN_HOPS = 30
"""Fewer hops than this in the measured reach: the means are not a measurement."""


def saltation_case(p: dict[str, float]) -> Case:
    """The straight channel of the check with the default case's DEM physics."""
    return load_case(cases_dir() / "mishra2016.toml", [
        "channel.waves=1", f"channel.wavelength_m={p['length']!r}",
        "channel.meander_angle_deg=0", "channel.entry_length_m=0.05",
        "channel.exit_length_m=0.05", f"channel.slope={p['slope']!r}",
        f"flow.discharge_m3_s={p['discharge']!r}", f"grain.diameter_m={p['diameter']!r}",
        "flow.model='depth-averaged'",
        "flow.near_bed_profile='rough-log'",
        "dem.mode=free", f"dem.duration_s={p['duration']!r}", "dem.spinup_s=0",
        "dem.prefill=false", f"dem.feed_rate_m2_s={p['feed']!r}",
        "dem.lift='wiberg-smith'" if p["relative_lift"] else "dem.lift='fluid-shear'",
        f"dem.lift_coefficient={p['lift_coefficient']!r}",
        "dem.bed_roughness='stochastic'", f"dem.bed_roughness_m={p['bed_roughness_m']!r}",
        "dem.bed_rebound='spin'" if p["spin_rebound"] else "dem.bed_rebound='no-spin'",
        f"dem.added_mass_coefficient={p['added_mass']!r}",
        "dem.bump_normals='flux'" if p["flux_normals"] else "dem.bump_normals='area'",
        "dem.track_stride=1", f"dem.seed={int(p['seed'])}",
        "dem.checkpoint_interval_s=1000", "dem.stats_interval_s=0.02",
    ])


def _validate(p: dict[str, float]) -> None:
    for key in ("slope", "discharge", "diameter", "duration", "feed", "length",
                "bed_roughness_m"):
        if not (math.isfinite(p[key]) and p[key] > 0):
            raise ValueError(f"check 'saltation': {key} = {p[key]!r} (allowed: > 0)")
    if not 0.0 <= p["lift_coefficient"] <= 2.0:
        raise ValueError(f"check 'saltation': lift_coefficient = {p['lift_coefficient']!r} "
                         "(allowed: 0 to 2)")
    for key in ("relative_lift", "spin_rebound", "flux_normals"):
        if p[key] not in (0.0, 1.0):
            raise ValueError(f"check 'saltation': {key} = {p[key]!r} (allowed: 0 or 1)")
    if not 0.0 <= p["added_mass"] <= 1.0:
        raise ValueError(f"check 'saltation': added_mass = {p['added_mass']!r} "
                         "(allowed: 0 to 1)")
    if not 0.0 <= p["develop_m"] < p["length"]:
        raise ValueError(f"check 'saltation': develop_m = {p['develop_m']!r} (allowed: 0 to "
                         f"length = {p['length']!r})")


def measure(case: Case, dem_dir: Path, develop_m: float) -> dict[str, Any]:
    """Hops and grain speeds in the measured reach of a finished run (:mod:`post.hops`)."""
    from post.hops import hop_summary, hop_table, read_tracks, speed_spread
    from post.records import read_stats

    d = case.grain.diameter_m
    ch = case.channel
    s0 = ch.entry_length_m + develop_m
    s1 = ch.entry_length_m + ch.waves * ch.wavelength_m
    hops = hop_table(read_tracks(dem_dir), min_height_m=0.1 * d)
    hops = hops[(hops["s_start"] >= s0) & (hops["s_end"] <= s1)]
    stats = read_stats(dem_dir, Centerline(case.channel))
    spread = speed_spread(stats[stats["s"] <= s1], s_min=s0)
    return {"hops": hops, "summary": hop_summary(hops, d), "spread": spread}


def saltation(overrides: dict[str, float]) -> VerifyResult:
    """Hop height, length and speed against Sklar and Dietrich (2004), 30 %.

    Args:
        overrides: Any of :data:`DEFAULTS`.

    Raises:
        ValueError: An unknown or out-of-range input, or a transport stage at or
            below the threshold of motion.
    """
    from post.hops import sklar_dietrich_dimensional

    t0 = time.perf_counter()
    p = resolve_inputs(overrides, DEFAULTS)
    _validate(p)
    case = saltation_case(p)
    hyd = uniform_flow(case)
    rel = case.grain.density_kg_m3 / case.water.density_kg_m3 - 1.0
    expected = sklar_dietrich_dimensional(hyd.shields, case.flow.critical_shields,
                                          case.grain.diameter_m, rel, case.flow.gravity_m_s2)
    with tempfile.TemporaryDirectory(prefix="verify-saltation-") as tmp:
        run = write_synthetic_upstream(case, Path(tmp) / "run")
        summary = run_dem(case, run, run / "dem")
        got = measure(case, run / "dem", p["develop_m"])
    hs = got["summary"]
    qs: list[Quantity] = []
    count = int(hs["count"])
    for name, key, ref in (("hop_height_m", "mean_height_m", "hop_height_m"),
                           ("hop_length_m", "mean_length_m", "hop_length_m"),
                           ("hop_speed_m_s", "mean_speed_m_s", "hop_speed_m_s")):
        # Too few hops: no measurement, the quantity fails.
        value = hs[key] if count >= MIN_HOPS else None
        qs.append(quantity(name, math.nan if value is None else float(value),
                           float(expected[ref]), TOLERANCE))
    sd = float(got["spread"]["grain_speed_sd_m_s"])
    mean = float(got["spread"]["grain_speed_mean_m_s"])
    inputs = {**p, "hops": float(count),
              "transport_stage": hyd.shields / case.flow.critical_shields,
              "shields": hyd.shields, "depth_m": hyd.depth_m,
              "grain_speed_mean_m_s": mean, "grain_speed_cv": sd / mean if mean > 0 else math.nan,
              "hops_median_height_m": float(hs["median_height_m"] or math.nan),
              "steps_per_s": float(summary.get("steps_per_s") or math.nan),
              "rough_landings": float(summary["rough_landings"]),
              "rough_bumps": float(summary["rough_bumps"])}
    return VerifyResult("saltation", qs, time.perf_counter() - t0, inputs)


CHECKS: dict[str, Check] = {"saltation": saltation}
