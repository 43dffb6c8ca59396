"""The case's schema: its sections as frozen dataclasses, each field with its unit and range.

Pure declarations, importing nothing else of :mod:`coupler.case`, so that the physics
modules (:mod:`~coupler.case.geometry`, :mod:`~coupler.case.hydraulics`,
:mod:`~coupler.case.planform`) can name a :class:`Case` or a :class:`Channel` without
importing the loader (:mod:`coupler.case.config`), which imports them.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field, fields
from typing import Any

from coupler.case.flow_keys import MODEL_KEYS

__all__ = [
    "DEFAULT_MANNING_N",
    "EROSION_LAWS",
    "PLANFORMS",
    "SECTIONS",
    "SINE_ONLY_KEYS",
    "VALUE_NAMES",
    "Case",
    "Channel",
    "Dem",
    "Erosion",
    "Flow",
    "Grain",
    "Mesh",
    "Meta",
    "Wall",
    "Water",
]

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
# The bed friction of a case that gives neither flow.cf nor flow.manning_n: the
# smooth mortar flume of the bundled cases (cases/README.md).
DEFAULT_MANNING_N = 0.012


def _num(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    doc: str = "",
) -> Any:
    return field(
        default=default,
        metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "doc": doc},
    )


def _choice(default: str, choices: tuple[str, ...], doc: str = "",
            names: dict[str, str] | None = None) -> Any:
    """One of ``choices``; ``names`` maps a stored value to the name a case file gives it."""
    return field(default=default, metadata={"choices": choices, "doc": doc, "names": names or {}})


def _pos(default: Any, doc: str = "", hi: float | None = None) -> Any:
    return _num(default, 0.0, hi, lo_open=True, doc=doc)


def _choices(default: tuple[str, ...], choices: tuple[str, ...], doc: str = "") -> Any:
    """A list of distinct values from ``choices`` (TOML array; at least one)."""
    return field(default=default, metadata={"choices": choices, "doc": doc})


PLANFORMS = ("sine-generated", "file")
EROSION_LAWS = ("ecrc", "sklar-dietrich", "finnie")
# Channel keys that only the sine-generated planform reads.
SINE_ONLY_KEYS = ("wavelength_m", "waves", "meander_angle_deg")

# The stored value "paper" meant three unrelated things; a case file names each by what
# it does.  The stored value stays "paper": the stage cache keys hash it and the stages
# compare with it, so runs made before the rename stay done.  Section.key -> {stored
# value: name in a case file}; the old name is still read (coupler.case.config warns).
VALUE_NAMES: dict[str, dict[str, str]] = {
    "dem.mode": {"paper": "lid-at-hop-height"},
    "erosion.method": {"paper": "eq30"},
    "flow.secondary_flow": {"paper": "eq10-surface-slope"},
}


@dataclass(frozen=True)
class Meta:
    """Identification of the case; ``name`` may reach file names, so it is allow-listed."""

    name: str = field(default="case", metadata={"pattern": NAME_RE, "doc": "[A-Za-z0-9_.-]"})
    description: str = field(default="", metadata={"doc": "free text, never passed to a solver"})


@dataclass(frozen=True)
class Channel:
    """Sine-generated meander flume (Mishra et al. 2016, Table 1)."""

    width_m: float = _pos(0.05)
    wavelength_m: float = _pos(1.0, doc="wavelength measured along the centerline")
    waves: int = _num(3, 1, 50)
    meander_angle_deg: float = _num(60.0, 0.0, 126.0, hi_open=True)
    slope: float = _num(0.01, 0.0, 0.2, lo_open=True)
    entry_length_m: float = _num(0.1, 0.0, 10.0)
    exit_length_m: float = _num(0.1, 0.0, 10.0)
    bank_height_m: float = _pos(0.05)
    planform: str = _choice("sine-generated", PLANFORMS,
                            doc="file: centerline_file; wavelength, waves, angle unused")
    centerline_file: str | None = field(default=None, metadata={
        "doc": "CSV of x,y (m) along the meander, relative to the case file"})
    centerline_smoothing_m: float = _num(
        0.0, 0.0, 0.01, doc="RMS distance the smoothing spline may keep from the points")


@dataclass(frozen=True)
class Grain:
    """Sediment grain material (quartz sand)."""

    diameter_m: float = _pos(0.74e-3, hi=0.05)
    density_kg_m3: float = _num(2650.0, 1000.0, 20000.0, lo_open=True)
    youngs_modulus_pa: float = _num(7.0e10, 5.0e6, 1.0e12)
    poisson: float = _num(0.17, 0.0, 0.5, hi_open=True)
    restitution: float = _num(0.5, 0.05, 1.0, lo_open=True, doc="grain-grain")
    friction: float = _num(0.5, 0.0, 2.0, doc="grain-grain Coulomb coefficient")


@dataclass(frozen=True)
class Wall:
    """Bank and bed material (mortar in Mishra's flume)."""

    density_kg_m3: float = _num(2100.0, 500.0, 20000.0)
    youngs_modulus_pa: float = _num(2.0e10, 5.0e6, 1.0e12)
    poisson: float = _num(0.2, 0.0, 0.5, hi_open=True)
    brinell_hardness: float = _pos(25.0, doc="E/CRC units (kgf/mm^2)")
    restitution: float = _num(0.5, 0.05, 1.0, lo_open=True, doc="grain-wall")
    friction: float = _num(0.5, 0.0, 2.0, doc="grain-wall Coulomb coefficient")
    tensile_strength_pa: float = _num(2.2e6, 1.0e4, 1.0e9,
                                      doc="Sklar-Dietrich sigma_T; mortar 2.2 MPa")


@dataclass(frozen=True)
class Water:
    """Fluid properties."""

    density_kg_m3: float = _num(1000.0, 500.0, 2000.0)
    kinematic_viscosity_m2_s: float = _pos(1.0e-6, hi=1.0e-3)


@dataclass(frozen=True)
class Flow:
    """Flow model inputs. Exactly one of ``cf`` and ``manning_n`` is set.

    ``manning_n`` defaults to 0.012 (the documented default); a section that gives
    ``cf`` alone leaves ``manning_n`` unset (see :func:`case_from_dict`).
    """

    model: str = _choice("depth-averaged", tuple(MODEL_KEYS),
                         doc="coupler.stages.flow plug-in; its own keys: coupler.case.flow_keys")
    sidewall_friction: str = _choice(
        "none", ("none", "hydraulic-radius"),
        doc="banks' share of the drag: none (R = h) or Manning/Cf with R = A/P")
    discharge_m3_s: float = _pos(5.0e-4, hi=10.0)
    manning_n: float | None = _num(DEFAULT_MANNING_N, 0.005, 0.1)
    cf: float | None = _num(None, 1.0e-4, 0.1)
    kappa: float = _num(0.4, 0.3, 0.5)
    gravity_m_s2: float = _num(9.81, 9.7, 9.9)
    critical_shields: float = _num(0.03, 0.01, 0.1)
    secondary_flow: str = _choice(
        "zero-flux", ("zero-flux", "paper", "spiral-lag", "spiral-lag-saturated", "none"),
        doc="eq 10 closure for the near-bed secondary flow seen by the grains: "
            "eq10-surface-slope feeds eq 10 the field's dH/dn; spiral-lag: Delft3D's "
            "spiral-flow intensity with its adaptation length; spiral-lag-saturated: "
            "the same, saturated in sharp bends (coupler.stages.flow.secondary)",
        names=VALUE_NAMES["flow.secondary_flow"])
    near_bed_profile: str = _choice(
        "eq9", ("eq9", "rough-log"),
        doc="vertical profile of the 2-D models' velocity seen by the grains: eq 9 or "
            "the rough log law with the flow's own Cf (coupler.stages.flow.secondary)")
    drag_coefficient: float = _pos(1.1, hi=10.0)
    shape_factor_a2: float = _pos(math.pi / 4, hi=2.0)
    # Keys of one model or two (coupler.case.flow_keys): a case lists only its model's.
    max_iterations: int = _num(3000, 10, 100000)
    tolerance: float = _num(1.0e-6, 1.0e-12, 1.0e-2)
    ks_over_d: float = _pos(2.0, hi=50.0, doc="rans3d only: Nikuradse roughness / grain size")
    depth_tolerance: float = _num(0.05, 0.001, 0.5, doc="rans3d only")
    max_depth_iterations: int = _num(6, 1, 30, doc="rans3d only")
    lid_3d: str = _choice(
        "solved-depth", ("solved-depth", "shallow-water"),
        doc="rans3d only: rigid lid at the uniform depth solved for the bed slope, or at "
            "the surface z_bed + h(x, y) of a shallow-water solve of the same case")
    banks_3d: str = _choice("no-slip", ("no-slip", "slip"),
                            doc="rans3d only: smooth no-slip walls or frictionless banks")
    ks_3d: str = _choice(
        "grain", ("grain", "manning-strickler"),
        doc="rans3d only: bed Ks = ks_over_d x grain diameter, or from flow.manning_n by "
            "the Manning-Strickler law Ks = (8.1 sqrt(g) n)^6 (Parker 1991)")
    max_simulated_s: float = _num(
        60.0, 1.0, 3600.0, doc="shallow-water only: simulated time allowed to reach steady state")
    steady_tolerance: float = _num(
        1.0e-3, 1.0e-6, 0.1,
        doc="shallow-water only: max change of h (over h) and of the discharge per second")
    courant: float = _num(0.5, 0.05, 2.0, doc="shallow-water only: gravity-wave Courant number")
    tailwater_depth_m: float | None = _num(
        None, 1.0e-4, 10.0, doc="shallow-water only: outlet depth; default the uniform depth")


@dataclass(frozen=True)
class Mesh:
    """Mesh resolution for the flow and the STL surfaces."""

    cell_length_m: float = _pos(0.005, hi=1.0, doc="cell size along the centerline")
    cells_across: int = _num(10, 2, 400)
    layers_3d: int = _num(10, 2, 200, doc="rans3d only")
    wall_sag_over_d: float | None = _num(
        None, 0.001, 1.0,
        doc="STL wall stations from the curvature: chord sag <= this x grain diameter; "
            "unset: the flow's stations (cell_length_m)")
    wall_max_spacing_m: float = _num(
        0.02, 0.002, 0.2, doc="largest STL station spacing (straight reaches); with "
                              "wall_sag_over_d only")


@dataclass(frozen=True)
class Dem:
    """DEM run controls (LIGGGHTS)."""

    mode: str = _choice("paper", ("paper", "free"),
                        doc="lid-at-hop-height: grains confined below a lid at H_s (eq 29)",
                        names=VALUE_NAMES["dem.mode"])
    duration_s: float = _pos(12.0, hi=1.0e5)
    feed_rate_m2_s: float = _pos(1.06e-7, hi=1.0e-2, doc="volume per unit width and time")
    impact_velocity_m_s: float = _num(0.5, 0.01, 50.0, doc="characteristic speed for k_n")
    grain_youngs_modulus_pa: float | None = _num(
        None, 5.0e6, 1.0e12, doc="softened modulus used by the DEM; default grain.youngs_modulus_pa"
    )
    dt_over_contact_time: float = _pos(1.0 / 30.0, hi=1.0)
    dt_s: float | None = _pos(None, hi=1.0e-2, doc="explicit time step; overrides the fraction")
    allow_large_dt: bool = field(default=False, metadata={"doc": "permit dt > T/10 (studies)"})
    coupling_interval_steps: int = _num(100, 1, 1000000)
    impact_sample_steps: int | None = _num(None, 1, 100000,
                                           doc="default: about T/(3 dt); at most T/(2 dt)")
    stats_interval_s: float = _pos(0.05, hi=100.0)
    checkpoint_interval_s: float = _pos(1.0, hi=1.0e5)
    lid_height_m: float | None = _pos(
        None, doc="lid-at-hop-height mode; default: hop height H_s of eq 29")
    bed_mesh: str = _choice("coarse", ("coarse", "geometry"),
                            doc="DEM bed: one quad across per station, or geometry/bed.stl")
    seed: int = _num(4242, 1, 2**31 - 1)
    spinup_s: float | str = field(default=0.0, metadata={
        "lo": 0.0, "hi": 1.0e5, "auto": True,
        "doc": "spin-up before the recording window (s), or \"auto\": until the flume is "
               "steady (coupler.stages.dem.steady); impacts are recorded after it"})
    max_spinup_s: float = _pos(30.0, hi=1.0e5, doc="cap of the auto spin-up")
    prefill: bool = field(default=False, metadata={
        "doc": "place grains along the channel at t = 0 (stages.dem.steady.prefill_grains)"})
    turbulence: str = _choice("none", ("none", "random-walk", "well-mixed"),
                              doc="velocity fluctuation seen by the grains (stages.dem.turbulence; "
                                  "well-mixed: stages.dem.wellmixed)")
    restitution: str = _choice(
        "dry", ("dry", "stokes"),
        doc="dry: grain.restitution and wall.restitution at every contact; stokes: each "
            "rebound's e = dry_restitution exp(-35/St), St = rho_s v d / (9 mu) (Legendre et "
            "al. 2006; stages.dem.wet)")
    dry_restitution: float = _num(0.9, 0.05, 1.0, lo_open=True,
                                  doc="restitution = stokes: e of a collision in air")
    lift: str = _choice(
        "none", ("none", "wiberg-smith", "fluid-shear"),
        doc="shear lift F_L = 0.5 rho C_L (pi d^2/4) (u_top^2 - u_bottom^2) from the near-bed "
            "profile at the grain's top and bottom (Wiberg and Smith 1985; stages.dem.drag): "
            "wiberg-smith with the velocities relative to the grain, fluid-shear with the "
            "fluid's own")
    lift_coefficient: float = _num(0.2, 0.0, 2.0,
                                   doc="lift = wiberg-smith: C_L (0.2, Wiberg and Smith 1985)")
    bed_roughness: str = _choice(
        "flat", ("flat", "stochastic"),
        doc="stochastic: each bed contact rebounds from a local normal tilted at random by "
            "bumps of diameter bed_roughness_m (stages.dem.roughbed)")
    bed_roughness_m: float = _num(0.0005, 1.0e-6, 0.01, lo_open=True,
                                  doc="bed_roughness = stochastic: bump diameter k (m)")
    bed_rebound: str = _choice(
        "no-spin", ("no-spin", "spin"),
        doc="bed_roughness = stochastic: the bumps' hard-sphere rebound without the grain's "
            "spin (no-spin) or with it, friction on the contact point's slip (spin; Walton "
            "1993; stages.dem.roughbed.collide_spin)")
    bump_normals: str = _choice(
        "area", ("area", "flux"),
        doc="bed_roughness = stochastic: the bumps' contact normals uniform over the "
            "horizontal area (area: grains arriving vertically) or weighted by the arriving "
            "grain's flux onto each face, max(0, -n . v/|v|) dA (flux; "
            "stages.dem.roughbed.flux_normals)")
    added_mass_coefficient: float = _num(
        0.0, 0.0, 1.0,
        doc="C_m of the added mass in the grains' free motion, (rho_s + C_m rho_w) V dv/dt "
            "= F_drag + F_lift + (rho_s - rho_w) V g (0.5 for a sphere, Auton et al. 1988); "
            "0: none")
    track_stride: int = _num(0, 0, 1000000,
                             doc="tracks.csv for the grains with id % stride == 0 (0: none): "
                                 "bed take-offs and landings, positions while off the bed")
    track_interval_s: float = _pos(0.001, hi=1.0,
                                   doc="track_stride > 0: row interval while off the bed (s)")
    initial_state_file: str | None = field(default=None, metadata={
        "doc": "grains at t = 0 from a state file (.npz of x, v, omega: "
               "coupler.case.grainstate), relative to the case file; with prefill = false"})


@dataclass(frozen=True)
class Erosion:
    """E/CRC erosion and the erosion-width scaling of eq 30."""

    c: float = _pos(2.17e-7)
    n: float = _num(2.41, 0.5, 5.0)
    fs: float = _pos(0.2, hi=1.0)
    beta_m: float = _pos(5.0, hi=1.0e6)
    experiment_duration_s: float = _pos(4 * 3600.0)
    experiment_feed_m2_s: float = _pos(1.7e-5)
    bin_m: float = _pos(0.02, hi=10.0)
    spinup_s: float = _num(0.0, 0.0, 1.0e5)
    min_normal_speed_m_s: float = _num(
        0.02, 0.0, 10.0, doc="slower contacts are sliding touches, not impacts")
    method: str = _choice("paper", ("paper", "mass-balance"),
                          doc="eq30: the width of eq 30 as printed",
                          names=VALUE_NAMES["erosion.method"])
    law: str = _choice("ecrc", EROSION_LAWS, doc="post.laws; ecrc is the paper's")
    compare: tuple[str, ...] = _choices(EROSION_LAWS, EROSION_LAWS,
                                        doc="laws drawn side by side in the report")
    kv: float = _num(1.0e6, 1.0e2, 1.0e10, doc="Sklar-Dietrich k_v (dimensionless)")
    finnie_flow_stress_pa: float | None = _num(
        None, 1.0e5, 1.0e11, doc="Finnie's p; default the Brinell hardness in Pa")


@dataclass(frozen=True)
class Case:
    """A complete, validated case."""

    meta: Meta = field(default_factory=Meta)
    channel: Channel = field(default_factory=Channel)
    grain: Grain = field(default_factory=Grain)
    wall: Wall = field(default_factory=Wall)
    water: Water = field(default_factory=Water)
    flow: Flow = field(default_factory=Flow)
    mesh: Mesh = field(default_factory=Mesh)
    dem: Dem = field(default_factory=Dem)
    erosion: Erosion = field(default_factory=Erosion)

    def replace(self, **sections: Any) -> Case:
        """Return a copy with whole sections replaced."""
        return dataclasses.replace(self, **sections)


SECTIONS: dict[str, type] = {f.name: f.default_factory for f in fields(Case)}  # type: ignore[misc]
