"""``python -m coupler.bench physics``: what the near-wall physics options cost the DEM.

The smoke flume cut to one wave (:data:`PHYSICS_OVERRIDES`, the standard study's flume
with a shorter window) runs its DEM with each combination of :data:`VARIANTS`:
turbulence off or well-mixed (``dem.turbulence``), collisions dry or wet
(``dem.restitution``), and the saltation options (``dem.lift``, ``dem.bed_roughness``
with the rough log law near the bed).  Each row gives the DEM's wall and CPU time per step against
the run with both off, on the same seed and grains fed the same way (the trajectories
differ, so the impact counts and the stuck grains do too), the wet rebounds and the
grains stuck to a bank.  The runs stay in ``WORKDIR/physics/`` and are reused.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from coupler import pipeline
from coupler.bench.dem import bench_dir
from coupler.contracts.rundir import Run
from coupler.resources import cases_dir

__all__ = ["PHYSICS_OVERRIDES", "VARIANTS", "bench_physics"]

PHYSICS_OVERRIDES: tuple[str, ...] = (
    "channel.waves=1", "channel.entry_length_m=0.03", "channel.exit_length_m=0.05",
    "dem.duration_s=1.0", "dem.feed_rate_m2_s=2e-06", "dem.checkpoint_interval_s=0.5",
)
VARIANTS: dict[str, tuple[str, ...]] = {
    "dry, no turbulence": ("dem.turbulence=none", "dem.restitution=dry"),
    "dry, well-mixed turbulence": ("dem.turbulence=well-mixed", "dem.restitution=dry"),
    "wet, no turbulence": ("dem.turbulence=none", "dem.restitution=stokes"),
    "wet, well-mixed turbulence": ("dem.turbulence=well-mixed", "dem.restitution=stokes"),
    "dry, lift and rough bed": ("dem.turbulence=none", "dem.restitution=dry",
                                "dem.lift=wiberg-smith", "dem.bed_roughness=stochastic",
                                "flow.near_bed_profile=rough-log"),
    "wet, well-mixed, lift and rough bed": (
        "dem.turbulence=well-mixed", "dem.restitution=stokes", "dem.lift=wiberg-smith",
        "dem.bed_roughness=stochastic", "flow.near_bed_profile=rough-log"),
}


def bench_physics(workdir: str | Path | None = None) -> list[dict[str, Any]]:
    """Run (or reuse) each variant; rows of DEM cost against the first."""
    root = bench_dir(workdir) / "physics"
    rows: list[dict[str, Any]] = []
    for i, (name, extra) in enumerate(VARIANTS.items()):
        run = root / f"variant-{i}"
        pipeline.create_run(cases_dir() / "smoke.toml", run,
                            overrides=("meta.name=bench-physics", *PHYSICS_OVERRIDES, *extra))
        pipeline.run(run)
        dem = Run(run).summary("dem") or {}
        rows.append({
            "variant": name, "steps": dem.get("steps"),
            "dem_wall_s": dem.get("wall_s"),
            "us_per_step": 1e6 * dem.get("wall_s", math.nan) / max(1, dem.get("steps", 1)),
            "bank_impacts": sum(v for k, v in dem.get("impacts", {}).items() if k != "bed"),
            "wet_rebounds": dem.get("wet_rebounds", 0),
            "rough_rebounds": dem.get("rough_landings", 0) + dem.get("rough_bumps", 0),
            "stuck_grains": dem.get("stuck_grains"),
            "sampling_s": dem.get("sampling_s"), "drag_refresh_s": dem.get("drag_refresh_s")})
    base = rows[0]["us_per_step"]
    for r in rows:
        r["dem_cost_over_dry_no_turbulence"] = r["us_per_step"] / base
    return rows
