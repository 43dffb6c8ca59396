"""Wall laws: the velocity between a wall and the first cell centre of a RANS field.

A wall function gives the solver the velocity at the first cell centre only; below it
the flow follows the law the wall function assumed (issue #22, item 2).  Two laws:

- **Rough log law** (Nikuradse, fully rough): ``u = (u*/kappa) ln(z / z0)`` with
  ``z0 = ks / 30``, i.e. ``u+ = ln(z/ks)/kappa + 8.5`` at kappa = 0.4.  OpenFOAM's
  ``nutkRoughWallFunction`` (``u+ = ln(E y+ / (1 + Cs ks+)) / kappa``) is this law in
  its fully rough limit with the package's ``Cs = E/30``
  (:data:`coupler.stages.flow.rans3d.solver.CS_ROUGHNESS`).
- **Spalding's smooth-wall law** (Spalding 1961, J. Appl. Mech. 28, 455-458), one
  formula from the viscous sublayer through the buffer layer to the log layer:

      y+ = u+ + exp(-kappa B) [exp(kappa u+) - 1 - kappa u+ - (kappa u+)^2/2
                                - (kappa u+)^3/6],

  explicit in ``y+``; :func:`spalding_u_plus` inverts it by Newton's method.  With
  ``B = ln(E)/kappa`` its log region is OpenFOAM's ``nutkWallFunction`` law
  ``u+ = ln(E y+)/kappa`` (E = 9.8).

:func:`rough_wall_factor` and :func:`smooth_wall_factor` give ``u(y)/u(y1)``: the
velocity at a distance ``y`` from the wall over its value at the first cell centre
``y1``, the scaling the sampler applies below that centre.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "NIKURADSE_KS_OVER_Z0",
    "WALL_E",
    "rough_log_velocity",
    "rough_wall_factor",
    "smooth_wall_factor",
    "spalding_u_plus",
    "spalding_y_plus",
]

FloatArray = NDArray[np.float64]
# z0 = ks / 30 of the fully rough log law (Nikuradse 1933).
NIKURADSE_KS_OVER_Z0 = 30.0
# OpenFOAM's wall-function constant E (log law u+ = ln(E y+) / kappa).
WALL_E = 9.8
_NEWTON_STEPS = 60
_NEWTON_RTOL = 1e-13


def rough_log_velocity(z: ArrayLike, ustar: ArrayLike, ks: float, kappa: float) -> FloatArray:
    """Fully rough log law ``(u*/kappa) ln(30 z / ks)``, floored at 0.

    The law is negative below ``z0 = ks/30``, where it does not hold; 0 there is the
    no-slip value it tends to.

    Args:
        z: Distance from the wall (m).
        ustar: Shear velocity (m/s).
        ks: Nikuradse roughness (m), > 0.
        kappa: von Karman constant.
    """
    z = np.asarray(z, dtype=float)
    arg = np.maximum(NIKURADSE_KS_OVER_Z0 * z / ks, 1.0)
    return np.asarray(ustar, dtype=float) / kappa * np.log(arg)


def rough_wall_factor(z: ArrayLike, z1: ArrayLike, ks: float) -> FloatArray:
    """``u(z) / u(z1)`` of the rough log law, for ``z <= z1``; 1 at and above ``z1``.

    Args:
        z: Distance from the wall (m).
        z1: Distance of the first cell centre (m), above ``z0 = ks/30``: one value,
            or one per ``z`` (a lid that is not flat).
        ks: Nikuradse roughness (m).

    Raises:
        ValueError: If ``z1 <= ks/30`` (the law gives no positive velocity there).
    """
    z1 = np.asarray(z1, dtype=float)
    top = np.log(NIKURADSE_KS_OVER_Z0 * z1 / ks)
    if not np.all(top > 0.0):
        raise ValueError(f"first cell centre {float(np.min(z1)):g} m is below z0 = ks/30 = "
                         f"{ks / NIKURADSE_KS_OVER_Z0:g} m")
    z = np.minimum(np.asarray(z, dtype=float), z1)
    return np.log(np.maximum(NIKURADSE_KS_OVER_Z0 * z / ks, 1.0)) / top


def spalding_y_plus(u_plus: ArrayLike, kappa: float, b: float) -> FloatArray:
    """Spalding's law: ``y+`` as an explicit function of ``u+``.

    Args:
        u_plus: ``u / u*`` (>= 0).
        kappa: von Karman constant.
        b: Log-law intercept B.
    """
    ku = kappa * np.asarray(u_plus, dtype=float)
    # expm1 minus the Taylor terms: the bracket is O((kappa u+)^4) near the wall.
    bracket = np.expm1(ku) - ku - ku**2 / 2.0 - ku**3 / 6.0
    return np.asarray(u_plus, dtype=float) + math.exp(-kappa * b) * bracket


def _spalding_dy_du(u_plus: FloatArray, kappa: float, b: float) -> FloatArray:
    ku = kappa * u_plus
    return 1.0 + kappa * math.exp(-kappa * b) * (np.expm1(ku) - ku - ku**2 / 2.0)


def spalding_u_plus(y_plus: ArrayLike, kappa: float, b: float) -> FloatArray:
    """``u+`` from ``y+`` by inverting Spalding's law with Newton's method.

    ``y+(u+)`` is increasing and convex for ``u+ >= 0``, so Newton's iteration
    converges from any start (monotonically once above the root); it starts at the
    log law clipped to ``[0, y+]`` (``u+ <= y+`` always).

    Args:
        y_plus: ``y u* / nu`` (>= 0).
        kappa: von Karman constant.
        b: Log-law intercept B.
    """
    yp = np.asarray(y_plus, dtype=float)
    with np.errstate(divide="ignore"):
        guess = np.log(np.maximum(yp, 1e-300)) / kappa + b
    u = np.clip(guess, 0.0, yp)
    for _ in range(_NEWTON_STEPS):
        step = (spalding_y_plus(u, kappa, b) - yp) / _spalding_dy_du(u, kappa, b)
        u = np.maximum(u - step, 0.0)
        if np.all(np.abs(step) <= _NEWTON_RTOL * np.maximum(u, 1.0)):
            break
    return u


def _spalding_u_plus_from_reynolds(re1: FloatArray, kappa: float, b: float) -> FloatArray:
    """``u+`` at the first cell centre from ``Re1 = y1 u1 / nu = u+ y+(u+)``."""
    # F(u+) = u+ y+(u+) - Re1 is increasing and convex; y+ >= u+ makes F(sqrt(Re1)) >= 0,
    # so Newton's iteration from sqrt(Re1) descends monotonically onto the root.
    # The floor keeps F' > 0 where u1 = 0 (the caller returns 1 there).
    u = np.sqrt(np.maximum(re1, 1e-300))
    for _ in range(_NEWTON_STEPS):
        y = spalding_y_plus(u, kappa, b)
        f = u * y - re1
        df = y + u * _spalding_dy_du(u, kappa, b)
        step = f / df
        u = np.maximum(u - step, 1e-300)
        if np.all(np.abs(step) <= _NEWTON_RTOL * np.maximum(u, 1.0)):
            break
    return u


def smooth_wall_factor(y: ArrayLike, y1: float, u1: ArrayLike, nu: float, kappa: float,
                       b: float | None = None) -> FloatArray:
    """``u(y) / u(y1)`` of Spalding's law, given the speed ``u1`` at ``y1``.

    The shear velocity is the one at which Spalding's law passes through ``u1`` at
    ``y1`` (as a wall function infers it from the first cell); the factor is 1 at and
    above ``y1`` and where ``u1`` is 0.

    Args:
        y: Distance from the wall (m).
        y1: Distance of the first cell centre (m).
        u1: Speed at the first cell centre (m/s), one per ``y`` or a scalar.
        nu: Kinematic viscosity (m^2/s).
        kappa: von Karman constant.
        b: Log-law intercept; default ``ln(E)/kappa`` (OpenFOAM's wall functions).
    """
    b = math.log(WALL_E) / kappa if b is None else b
    y = np.minimum(np.asarray(y, dtype=float), y1)
    u1 = np.abs(np.broadcast_to(np.asarray(u1, dtype=float), y.shape))
    re1 = y1 * u1 / nu
    up1 = _spalding_u_plus_from_reynolds(re1, kappa, b)
    ustar = u1 / up1
    up = spalding_u_plus(np.maximum(y, 0.0) * ustar / nu, kappa, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = up / up1
    return np.where(u1 > 0.0, out, 1.0)
