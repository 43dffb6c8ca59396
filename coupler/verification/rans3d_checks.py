"""Verification of the 3-D rigid-lid RANS model (``rans3d``) with the real solver.

``bend-secondary-flow``: the secondary flow of a circular bend (:func:`check_bend`).

``rans3d-straight``: a straight channel (1.5 m, about 30k cells) solved once with
the lid at the uniform-flow depth; no depth iteration, since neither reference
depends on the depth:

- continuity: the discharge through 10 cross-sections (cell-centred velocities,
  midpoint rule) equals the inlet discharge within 1 %;
- the rough-wall log law: in the centre of the channel, past the inlet
  development (s from 50 % to 90 % of the length), every cell in the lower 20 %
  of the depth has ``u / u* = ln(30 z / Ks) / kappa`` within 10 %, with ``u*``
  from the computed bed shear stress under the same column.

:func:`bench_flow` times the production flow stage (depth iteration included) on
one wave of the default meander at three mesh sizes against the finest.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from coupler.case.config import Case, case_from_dict, load_case
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.resources import cases_dir
from coupler.stages.flow.rans3d.solver import (
    prepare_mesh,
    section_discharges_3d,
    solve_at_depth,
)
from coupler.stages.flow.secondary import spiral_deviation_coefficient
from coupler.verification.registry import Quantity, VerifyResult, quantity

if TYPE_CHECKING:
    from coupler.stages.flow.rans3d.solver import DepthSolution

__all__ = [
    "CHECKS",
    "bend_coefficients",
    "bend_deviation_3d",
    "check_bend",
    "check_straight",
    "log_law_profile",
    "straight_case",
]

# Override key -> (section, key) of the case.
_KEYS: dict[str, tuple[str, str]] = {
    "slope": ("channel", "slope"),
    "discharge": ("flow", "discharge_m3_s"),
    "width": ("channel", "width_m"),
    "length": ("channel", "wavelength_m"),
    "ks_over_d": ("flow", "ks_over_d"),
    "grain_diameter": ("grain", "diameter_m"),
    "manning_n": ("flow", "manning_n"),
    "cell_length": ("mesh", "cell_length_m"),
    "cells_across": ("mesh", "cells_across"),
    "layers": ("mesh", "layers_3d"),
    "tolerance": ("flow", "tolerance"),
}
_INT_KEYS = frozenset({"cells_across", "layers"})

DISCHARGE_TOL = 0.01
LOG_LAW_TOL = 0.10
LOWER_FRACTION = 0.2
PROFILE_WINDOW = (0.5, 0.9)
SECTIONS = 10


def straight_case(overrides: Mapping[str, float] | None = None) -> Case:
    """The check's straight channel: 1.5 m x 5 cm, 7.5 mm x 5 mm cells, 15 layers.

    Raises:
        ValueError: An unknown override key (the message names the allowed keys).
        coupler.case.config.CaseError: An override out of range.
    """
    raw: dict[str, dict[str, Any]] = {
        "meta": {"name": "verify-rans3d"},
        "channel": {"width_m": 0.05, "slope": 0.01, "bank_height_m": 1.0,
                    "entry_length_m": 0.0, "exit_length_m": 0.0, "wavelength_m": 1.5,
                    "meander_angle_deg": 0.0, "waves": 1},
        # Residuals of 1e-5 already fix the profile and the slope to 1e-6 relative
        # (measured against 1e-6) at 12 % fewer iterations.
        "flow": {"model": "rans3d", "discharge_m3_s": 5.0e-4, "manning_n": 0.012,
                 "tolerance": 1.0e-5},
        "mesh": {"cell_length_m": 0.0075, "cells_across": 10, "layers_3d": 15},
        "dem": {"mode": "free"},
    }
    for key, value in (overrides or {}).items():
        if key not in _KEYS:
            raise ValueError(f"unknown override {key!r} for rans3d-straight; allowed: "
                             f"{', '.join(sorted(_KEYS))}")
        section, name = _KEYS[key]
        raw[section][name] = int(value) if key in _INT_KEYS else float(value)
    return case_from_dict(raw)


def log_law_profile(case: Case, sol: Any, centerline: Centerline) -> dict[str, Any]:
    """Centre-column velocity profile and bed shear velocity past the development.

    Args:
        case: The case.
        sol: A :class:`coupler.stages.flow.rans3d.solver.DepthSolution`.
        centerline: The centerline.

    Returns:
        ``z`` (cell heights), ``u`` (mean streamwise velocity at those heights),
        ``ustar`` (bed shear velocity under the same columns), ``ks``.
    """
    nx, ny, nz = sol.grid.shape
    cols = [ny // 2 - 1, ny // 2] if ny % 2 == 0 else [ny // 2]
    length = centerline.length
    s_rows = sol.grid.s[sol.grid.index[:, cols[0], 0]]
    rows = np.nonzero((s_rows >= PROFILE_WINDOW[0] * length)
                      & (s_rows <= PROFILE_WINDOW[1] * length))[0]
    idx = sol.grid.index[np.ix_(rows, cols, np.arange(nz))]
    t = centerline.tangent(sol.grid.s[idx])
    along = sol.U[idx, 0] * t[..., 0] + sol.U[idx, 1] * t[..., 1]
    z = sol.C[idx, 2].mean(axis=(0, 1))
    u = along.mean(axis=(0, 1))
    bs, bn = centerline.to_sn(sol.bed_centres[:, :2])
    bi = np.floor(bs / length * nx).astype(np.int64)
    bj = np.floor((bn / centerline.width + 0.5) * ny).astype(np.int64)
    under = np.isin(bi, rows) & np.isin(bj, cols)
    ustar = math.sqrt(float(np.linalg.norm(sol.bed_tau[under], axis=1).mean()))
    return {"z": z, "u": u, "ustar": ustar,
            "ks": case.flow.ks_over_d * case.grain.diameter_m}


def check_straight(overrides: dict[str, float]) -> VerifyResult:
    """Straight channel, 3-D RANS: Q through 10 sections (1 %), near-bed log law (10 %)."""
    t0 = time.monotonic()
    case = straight_case(overrides)
    cl = Centerline(case.channel)
    depth = uniform_flow(case).depth_m
    with tempfile.TemporaryDirectory(prefix="coupler-rans3d-") as tmp:
        mesh_dir = Path(tmp) / "mesh"
        thickness = prepare_mesh(case, cl, mesh_dir)
        sol = solve_at_depth(case, cl, mesh_dir, thickness, Path(tmp) / "case", depth)
    nx = sol.grid.shape[0]
    rows = np.unique(np.linspace(0, nx - 1, SECTIONS).round().astype(np.int64))
    s_sec, q_sec = section_discharges_3d(case, sol, cl, rows)
    q0 = case.flow.discharge_m3_s
    worst = int(np.argmax(np.abs(q_sec - q0)))
    quantities: list[Quantity] = [
        quantity(f"discharge at the worst of {len(rows)} sections (s = {s_sec[worst]:.3f} m)",
                 q_sec[worst], q0, DISCHARGE_TOL),
    ]
    prof = log_law_profile(case, sol, cl)
    kappa = case.flow.kappa
    lower = prof["z"] <= LOWER_FRACTION * depth
    for z, u in zip(prof["z"][lower], prof["u"][lower], strict=True):
        expected = math.log(30.0 * z / prof["ks"]) / kappa
        quantities.append(quantity(f"u/u* at z/h = {z / depth:.3f}", u / prof["ustar"],
                                   expected, LOG_LAW_TOL))
    nu = case.water.kinematic_viscosity_m2_s
    inputs = {
        "slope": case.channel.slope, "discharge": q0, "width": case.channel.width_m,
        "length": cl.length, "ks_over_d": case.flow.ks_over_d,
        "grain_diameter": case.grain.diameter_m, "depth_m": depth,
        "cells": float(sol.C.shape[0]), "ustar_m_s": prof["ustar"],
        "ks_plus": prof["ustar"] * prof["ks"] / nu,
        "solver_iterations": float(sol.result.iterations),
    }
    return VerifyResult(check="rans3d-straight", quantities=quantities,
                        wall_s=time.monotonic() - t0, inputs=inputs)


def bend_coefficients(cf: float, kappa: float) -> dict[str, float]:
    """A of the closed forms ``tan(delta) = A h/r`` the bend check spans (fully developed
    flow in a wide channel): Engelund (1974), A = 7; Rozovskii (1957),
    ``(2/kappa^2)(1 - sqrt(Cf)/kappa)``; de Vriend (1977), Delft3D's,
    ``(2/kappa^2)(1 - sqrt(Cf)/(2 kappa))`` (:func:`spiral_deviation_coefficient`)."""
    return {"engelund": 7.0,
            "rozovskii": 2.0 / kappa**2 * (1.0 - math.sqrt(cf) / kappa),
            "de-vriend": spiral_deviation_coefficient(cf, kappa)}


_BEND_DEFAULTS: dict[str, float] = {"radius_over_width": 10.0, "angle_deg": 90.0,
                                    "layers": 20.0}
MESH_TOL = 0.10
"""Added to the closed forms' half-range: the mesh error of the 3-D deviation (15 -> 25
layers moved it by 6 % at mid-bend, 21 December)."""
CLOSURE_TOL_DEG = 5.0
"""A 2-D closure against the 3-D reference: compare-flow's acceptance (rms 5 degrees)."""


def bend_deviation_3d(sol: DepthSolution, centerline: Any, s0: float,
                      band: float = 0.3) -> float:
    """Deviation (degrees, positive to the left) of the bed shear stress from the
    depth-averaged velocity, around ``s0`` (+-2 cm) and ``|n| < band W``."""
    bs, bn = centerline.to_sn(sol.bed_centres[:, :2])
    sel = (np.abs(bs - s0) < 0.02) & (np.abs(bn) < band * centerline.width)
    t = centerline.tangent(bs[sel])
    # OpenFOAM's wallShearStress is the stress on the wall's fluid side: against the flow.
    tau = -sol.bed_tau[sel, :2]
    tau_s = float(np.mean(tau[:, 0] * t[:, 0] + tau[:, 1] * t[:, 1]))
    tau_n = float(np.mean(-tau[:, 0] * t[:, 1] + tau[:, 1] * t[:, 0]))
    cols = sol.grid.index  # (nx, ny, nz)
    s_col = sol.grid.s[cols[:, :, 0]]
    n_col = sol.grid.n[cols[:, :, 0]]
    near = (np.abs(s_col - s0) < 0.02) & (np.abs(n_col) < band * centerline.width)
    u = sol.U[cols[near]].mean(axis=1)  # depth averages of the chosen columns
    tc = centerline.tangent(s_col[near])
    u_s = float(np.mean(u[:, 0] * tc[:, 0] + u[:, 1] * tc[:, 1]))
    u_n = float(np.mean(-u[:, 0] * tc[:, 1] + u[:, 1] * tc[:, 0]))
    return math.degrees(math.atan2(tau_n, tau_s) - math.atan2(u_n, u_s))


def closure_deviations(case: Case, radius: float) -> dict[str, float]:
    """Each 2-D closure's equilibrium near-bed deviation (degrees) in a bend of ``radius``.

    The bed velocity ``u_nb`` of :func:`coupler.stages.flow.sampler.secondary_bed_velocity`
    against eq 9's bed velocity ``g(0) U`` (the rough log law has none at the bed), with the
    uniform flow's speed and depth; ``spiral-lag`` and ``spiral-lag-saturated`` at their
    equilibrium intensity (the lag relaxed), the saturated one times ``f(beta)``.
    """
    from coupler.stages.flow.sampler import secondary_bed_velocity
    from coupler.stages.flow.secondary import bend_parameter, saturation_factor

    hyd = uniform_flow(case)
    cf, kappa, g = hyd.cf_bed, case.flow.kappa, case.flow.gravity_m_s2
    u, h = hyd.velocity_m_s, hyd.depth_m
    bed = u * (1.0 - 2.0 * math.sqrt(cf) / kappa)
    out: dict[str, float] = {}
    for closure in ("zero-flux", "spiral-lag", "spiral-lag-saturated"):
        curv = 1.0 / radius
        if closure == "spiral-lag-saturated":
            curv *= float(saturation_factor(bend_parameter(h, curv, cf)))
        un = float(secondary_bed_velocity(np.array([u]), np.array([curv]), np.array([0.0]),
                                          depth=h, cf=cf, kappa=kappa, g=g,
                                          closure=closure)[0])
        out[closure] = math.degrees(math.atan2(un, bed))
    return out


def check_bend(overrides: dict[str, float]) -> VerifyResult:
    """A circular bend, r/W = 10: the 3-D near-bed deviation against the closed forms, and
    the 2-D closures against the 3-D reference.

    The rans3d model (rigid lid at the uniform depth, rough bed, no-slip banks) on a
    straight 0.3 m entry, a 90-degree left bend and a 0.3 m exit, the default
    cross-section (5 cm, slope 0.01, 0.5 L/s).  At mid-bend, in the middle 60 % of the
    width, the bed shear stress deviates from the depth-averaged flow by ``delta``;
    the published closed forms ``tan(delta) = A h/r`` of fully developed flow in a wide
    channel (:func:`bend_coefficients`) differ in A (7 to 11.4 at this Cf), and the 3-D value must
    lie within that range, widened by the mesh error (:data:`MESH_TOL`), around its
    middle.  The default case's 2-D closure's equilibrium deviation
    (:func:`closure_deviations`) is compared with the 3-D one within
    :data:`CLOSURE_TOL_DEG`; every closure's is in the inputs.  Here W/h = 2.8, far from a
    wide channel: the banks' boundary layers weaken the secondary flow, which is why the
    range and not one constant is the reference.

    Args:
        overrides: ``radius_over_width``, ``angle_deg``, ``layers`` and any key of
            :func:`straight_case` (slope, discharge, width, ...).
    """
    from coupler.verification.swe_checks import ArcCenterline

    t0 = time.monotonic()
    ov = dict(overrides)
    bend = {k: float(ov.pop(k, v)) for k, v in _BEND_DEFAULTS.items()}
    if not 5.0 <= bend["radius_over_width"] <= 100.0:
        raise ValueError(f"radius_over_width = {bend['radius_over_width']!r} "
                         "(allowed: 5 to 100)")
    if not 30.0 <= bend["angle_deg"] <= 180.0:
        raise ValueError(f"angle_deg = {bend['angle_deg']!r} (allowed: 30 to 180)")
    case = straight_case({**ov, "layers": bend["layers"]})
    width = case.channel.width_m
    radius = bend["radius_over_width"] * width
    cl = ArcCenterline(width, radius, bend["angle_deg"], 0.3, 0.3, case.channel.slope)
    hyd = uniform_flow(case)
    with tempfile.TemporaryDirectory(prefix="coupler-bend-") as tmp:
        mesh_dir = Path(tmp) / "mesh"
        thickness = prepare_mesh(case, cl, mesh_dir)
        sol = solve_at_depth(case, cl, mesh_dir, thickness, Path(tmp) / "case", hyd.depth_m)
    mid = cl.meander_start + 0.5 * cl.arc
    delta = bend_deviation_3d(sol, cl, mid)
    a = bend_coefficients(hyd.cf_bed, case.flow.kappa)
    lo, hi = (math.atan(min(a.values()) * hyd.depth_m / radius),
              math.atan(max(a.values()) * hyd.depth_m / radius))
    middle = 0.5 * (lo + hi)
    qs = [quantity("bed_deviation_mid_bend_3d_deg", delta, math.degrees(middle),
                   (hi - lo) / (2.0 * middle) + MESH_TOL)]
    closures = closure_deviations(case, radius)
    default = load_case(cases_dir() / "mishra2016.toml").flow.secondary_flow
    if default in closures:
        qs.append(quantity(f"bed_deviation_{default}_deg (the default closure)",
                           closures[default], delta, CLOSURE_TOL_DEG, scale=1.0))
    inputs = {**bend, "radius_m": radius, "depth_m": hyd.depth_m,
              "h_over_r": hyd.depth_m / radius, "cells": float(sol.C.shape[0]),
              **{f"closure_{k}_deg": v for k, v in closures.items()},
              **{f"closed_form_{k}_deg": math.degrees(math.atan(v * hyd.depth_m / radius))
                 for k, v in a.items()}}
    return VerifyResult(check="bend-secondary-flow", quantities=qs,
                        wall_s=time.monotonic() - t0, inputs=inputs)


CHECKS = {"rans3d-straight": check_straight, "bend-secondary-flow": check_bend}
