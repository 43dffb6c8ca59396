"""The short, coarse flume the DEM tests run, and its upstream stages without solvers.

2 mm soft grains in a quarter-wavelength meander: dt about 1e-5 s, 0.3 s in about
10 s.  Its geometry comes from :mod:`coupler.stages.geometry` (STLs only, no gmsh) and
its flow is a synthetic uniform field along the centreline, so a DEM starts at once.
"""

from __future__ import annotations

from pathlib import Path

from coupler.bench.synthetic import write_synthetic_upstream
from coupler.case.config import Case, load_case

ROOT = Path(__file__).resolve().parents[1]

SMALL = (
    "channel.waves=1", "channel.wavelength_m=0.25", "channel.entry_length_m=0.03",
    "channel.exit_length_m=0.03", "mesh.cell_length_m=0.005", "grain.diameter_m=0.002",
    "dem.lid_height_m=0.005", "dem.grain_youngs_modulus_pa=5e6", "dem.feed_rate_m2_s=2e-5",
    "dem.checkpoint_interval_s=0.1", "dem.stats_interval_s=0.02",
    # Recording from t = 0 in an empty flume, no turbulence, whatever the default case's.
    "dem.spinup_s=0", "dem.prefill=false", "dem.turbulence=none", "dem.restitution=dry",
    "flow.model='depth-averaged'", "flow.sidewall_friction='none'",
)


def small_case(*extra: str) -> Case:
    """The default case cut to the small flume; ``extra`` overrides come last and win."""
    return load_case(ROOT / "cases" / "mishra2016.toml", [*SMALL, *extra])


def write_upstream(case: Case, run: Path) -> Path:
    """Geometry STLs and a synthetic uniform flow along the centreline, into ``run``."""
    return write_synthetic_upstream(case, run)
