"""Erosion laws per impact: E/CRC (the paper's), Sklar-Dietrich saltation-abrasion, Finnie.

Every law returns the erosion ratio ``ER`` (kg of wall removed per kg of impacting
grain), so the widths of :mod:`post.width` (eq 30 and the mass balance) take any of
them unchanged: a law that gives a volume ``V_i`` per impact of a grain of mass
``M`` has ``ER = rho_wall V_i / M``.  ``V`` is the impact speed, ``alpha`` the angle
between the incoming velocity and the wall surface (pi/2 = normal incidence) and
``w = V sin(alpha)`` the normal component of the impact velocity.

``ecrc`` -- E/CRC (Erosion/Corrosion Research Center, University of Tulsa), as
printed in the paper (../shared/reference/000_ba2bd8b731638633.txt, eqs 27-28)::

    ER = C BH^-0.59 F_s V^n F(alpha),   F(alpha) = sum_{i=1..5} A_i alpha^i

fitted to sand on metals (:mod:`post.erosion`).

``sklar-dietrich`` -- saltation-abrasion of bedrock, Sklar, L. S. and Dietrich,
W. E. (2004), "A mechanistic model for river incision into bedrock by saltating
bed load", Water Resources Research 40, W06301, eqs 3-4 (the law was introduced
in Sklar and Dietrich 2001, Geology 29, 1087-1090).  The volume detached per
impact is the impact's normal kinetic energy over the energy needed to detach a
unit volume of rock::

    V_i = M w^2 / eps_v,   eps_v = k_v sigma_T^2 / Y
    ER  = rho_wall Y w^2 / (k_v sigma_T^2)

with ``sigma_T`` the rock's tensile strength (``wall.tensile_strength_pa``), ``Y``
its Young's modulus (``wall.youngs_modulus_pa``) and ``k_v`` a dimensionless
coefficient (``erosion.kv``; Sklar and Dietrich calibrated ``k_v ~ 1e6`` on their
abrasion-mill experiments).  ``M w^2 = pi rho_s D^3 w^2 / 6`` is twice the normal
kinetic energy and ``sigma_T^2 / Y`` twice the elastic strain energy per unit
volume at tensile failure: the two factors 1/2 cancel, and any other constant is
absorbed in the fitted ``k_v``, so ``k_v`` must be read with the formula it was
fitted with (the equation numbers and this form are cited from memory of the
papers, which are not in ../shared/reference).  The law has no speed threshold,
erodes nothing at grazing incidence (``w = 0``) and grows as ``sin^2 alpha`` to
normal incidence.

``finnie`` -- ductile micro-cutting, Finnie, I. (1960), "Erosion of surfaces by
solid particles", Wear 3, 87-103.  Volume removed by a grain of mass
``M``::

    V_i = M V^2 / (p psi K) f(alpha)
    f(alpha) = sin(2 alpha) - (6 / K) sin^2(alpha)   for tan(alpha) <= K / 6
    f(alpha) = K cos^2(alpha) / 6                    for tan(alpha) >= K / 6
    ER  = rho_wall V^2 f(alpha) / (p psi K)

with ``K = 2`` (ratio of the vertical to the horizontal force on the grain) and
``psi = 2`` (ratio of the contact depth to the cut depth), Finnie's values, and
``p`` the wall's plastic flow stress (``erosion.finnie_flow_stress_pa``; default
the Brinell hardness in Pa, ``BH x 9.80665e6``, since the flow pressure of an
indentation is the hardness).  ``f`` peaks at ``alpha = atan(2/3)/2 = 16.8`` deg
and vanishes at normal incidence: a ductile law, here as a cross-check of the
angle dependence of E/CRC (which peaks near 30 deg and keeps erosion at 90 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from post.erosion import ecrc_ratio

if TYPE_CHECKING:
    from coupler.case.config import Case

__all__ = [
    "FINNIE_K",
    "FINNIE_PSI",
    "KGF_MM2_PA",
    "LAWS",
    "LAW_LABELS",
    "LawInputs",
    "add_law_erosion",
    "erosion_ratio",
    "finnie_angle_function",
    "finnie_ratio",
    "sklar_dietrich_ratio",
]

LAWS: tuple[str, ...] = ("ecrc", "sklar-dietrich", "finnie")
LAW_LABELS: dict[str, str] = {
    "ecrc": "E/CRC", "sklar-dietrich": "Sklar-Dietrich", "finnie": "Finnie (ductile)",
}
FINNIE_K = 2.0
FINNIE_PSI = 2.0
KGF_MM2_PA = 9.80665e6
_HALF_PI = 0.5 * math.pi
_ANGLE_SLACK = 1e-9


def _speed_angle(speed: ArrayLike, alpha: ArrayLike) -> tuple[NDArray[np.float64],
                                                              NDArray[np.float64]]:
    v = np.asarray(speed, dtype=float)
    a = np.asarray(alpha, dtype=float)
    if v.size and not np.all(v >= 0):
        raise ValueError("impact speeds must be finite and >= 0 m/s")
    if a.size and not np.all((a >= -_ANGLE_SLACK) & (a <= _HALF_PI + _ANGLE_SLACK)):
        raise ValueError("impact angles must lie in [0, pi/2] radians")
    return v, np.clip(a, 0.0, _HALF_PI)


def sklar_dietrich_ratio(
    speed: ArrayLike, alpha: ArrayLike, wall_density: float, youngs_modulus: float,
    tensile_strength: float, kv: float,
) -> NDArray[np.float64]:
    """ER of the saltation-abrasion law, ``rho_wall Y (V sin alpha)^2 / (k_v sigma_T^2)``.

    Args:
        speed: Impact speed(s) (m/s), >= 0.
        alpha: Impact angle(s) to the wall surface, radians in [0, pi/2].
        wall_density: Wall density (kg/m^3).
        youngs_modulus: Wall Young's modulus Y (Pa).
        tensile_strength: Wall tensile strength sigma_T (Pa).
        kv: The dimensionless coefficient k_v.

    Raises:
        ValueError: Negative or NaN speed, angles out of range, non-positive material inputs.
    """
    v, a = _speed_angle(speed, alpha)
    for name, x in (("wall density", wall_density), ("Young's modulus", youngs_modulus),
                    ("tensile strength", tensile_strength), ("k_v", kv)):
        if not x > 0:
            raise ValueError(f"{name} must be > 0, got {x!r}")
    w = v * np.sin(a)
    return wall_density * youngs_modulus * w * w / (kv * tensile_strength**2)


def finnie_angle_function(alpha: ArrayLike, k: float = FINNIE_K) -> NDArray[np.float64]:
    """Finnie's f(alpha), continuous at ``tan alpha = K/6``."""
    _, a = _speed_angle(0.0, alpha)
    sa, ca = np.sin(a), np.cos(a)
    # sin 2a = 2 sin a cos a; tan a <= K/6 is a <= atan(K/6) on [0, pi/2].
    low = sa * (2.0 * ca - (6.0 / k) * sa)
    high = (k / 6.0) * ca * ca
    return np.where(a <= math.atan(k / 6.0), low, high)


def finnie_ratio(
    speed: ArrayLike, alpha: ArrayLike, wall_density: float, flow_stress: float,
    k: float = FINNIE_K, psi: float = FINNIE_PSI,
) -> NDArray[np.float64]:
    """ER of Finnie's ductile law, ``rho_wall V^2 f(alpha) / (p psi K)``.

    Args:
        speed: Impact speed(s) (m/s), >= 0.
        alpha: Impact angle(s) to the wall surface, radians in [0, pi/2].
        wall_density: Wall density (kg/m^3).
        flow_stress: Plastic flow stress p of the wall (Pa).
        k: Ratio of vertical to horizontal force on the grain (Finnie: 2).
        psi: Ratio of contact depth to cut depth (Finnie: 2).

    Raises:
        ValueError: Negative or NaN speed, angles out of range, non-positive inputs.
    """
    v, a = _speed_angle(speed, alpha)
    for name, x in (("wall density", wall_density), ("flow stress", flow_stress),
                    ("K", k), ("psi", psi)):
        if not x > 0:
            raise ValueError(f"{name} must be > 0, got {x!r}")
    return wall_density * v * v * finnie_angle_function(a, k) / (flow_stress * psi * k)


@dataclass(frozen=True)
class LawInputs:
    """Material inputs of every law, taken from a case."""

    brinell: float
    fs: float
    c: float
    n: float
    wall_density: float
    youngs_modulus: float
    tensile_strength: float
    kv: float
    flow_stress: float

    @classmethod
    def from_case(cls, case: Case) -> LawInputs:
        """Collect the inputs from a validated case."""
        er, wall = case.erosion, case.wall
        p = er.finnie_flow_stress_pa
        return cls(
            brinell=wall.brinell_hardness, fs=er.fs, c=er.c, n=er.n,
            wall_density=wall.density_kg_m3, youngs_modulus=wall.youngs_modulus_pa,
            tensile_strength=wall.tensile_strength_pa, kv=er.kv,
            flow_stress=p if p is not None else wall.brinell_hardness * KGF_MM2_PA,
        )


def erosion_ratio(law: str, speed: ArrayLike, alpha: ArrayLike,
                  inputs: LawInputs) -> NDArray[np.float64]:
    """ER (kg/kg) of one of :data:`LAWS`.

    Raises:
        ValueError: Unknown law or bad inputs.
    """
    if law == "ecrc":
        return ecrc_ratio(speed, alpha, inputs.brinell, fs=inputs.fs, c=inputs.c, n=inputs.n)
    if law == "sklar-dietrich":
        return sklar_dietrich_ratio(speed, alpha, inputs.wall_density, inputs.youngs_modulus,
                                    inputs.tensile_strength, inputs.kv)
    if law == "finnie":
        return finnie_ratio(speed, alpha, inputs.wall_density, inputs.flow_stress)
    raise ValueError(f"unknown erosion law {law!r} (allowed: {', '.join(LAWS)})")


def add_law_erosion(impacts: pd.DataFrame, inputs: LawInputs, primary: str,
                    laws: tuple[str, ...] = LAWS) -> pd.DataFrame:
    """Add ``er_<law>``, ``eroded_mass_<law>`` per law and ``er``, ``eroded_mass`` of ``primary``.

    ``er``/``eroded_mass`` stay the columns every existing consumer reads, so a
    case with ``erosion.law = "finnie"`` gets Finnie widths everywhere.
    """
    speed = impacts["speed"].to_numpy(float)
    alpha = impacts["alpha"].to_numpy(float)
    mass = impacts["mass"].to_numpy(float)
    for law in dict.fromkeys((*laws, primary)):
        er = erosion_ratio(law, speed, alpha, inputs)
        impacts[f"er_{law}"] = er
        impacts[f"eroded_mass_{law}"] = er * mass
    impacts["er"] = impacts[f"er_{primary}"]
    impacts["eroded_mass"] = impacts[f"eroded_mass_{primary}"]
    return impacts
