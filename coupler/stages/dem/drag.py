"""The drag coupling (eqs 13-14 in 3-D): the flow's velocity and drag factor at every grain.

Every ``dem.coupling_interval_steps`` the worker samples the fluid velocity ``u``
at every grain (:func:`coupler.stages.flow.sampler.load_sampler`; points outside
the water are clamped onto it) and writes ``uf = u`` and ``Ksl = 0.5 rho C_D A2
d^2 |u - v|``; LIGGGHTS applies ``F = Ksl (uf - v)`` with the live velocity every
step.  With ``dem.turbulence = "random-walk"`` the fluctuation of
:mod:`coupler.stages.dem.turbulence` is added to ``uf`` at every refresh; with
``"well-mixed"`` that of :mod:`coupler.stages.dem.wellmixed` (same per-atom state).

Lift (``dem.lift = "wiberg-smith"``).  The shear lift of saltation models, Wiberg and
Smith (1985, J. Geophys. Res. 90(C4), 7341), from the difference of the flow's speed
over the grain's top and bottom::

    F_L = 0.5 rho_w C_L (pi d^2 / 4) (|u(top)|^2 - |u(bottom)|^2),

with ``u`` the horizontal velocity of the mean flow read from the near-bed profile
(the sampler's, with its secondary flow) at the centre plus and minus a radius,
vertically (the bed normal within atan(slope)): the fluid's velocities, as the issue
and the notes state the closure, not the velocities relative to the grain.  Relative
velocities (``u - v_p``) press a grain that rolls at the fluid's speed at its centre
onto the bed (its bottom sees ``-v_p``, its top almost nothing), because the profile
is zero at the DEM's bed plane, where Wiberg and Smith's bed grains put it below the
resting grain's bottom.  It is
written into the coupling fix's explicit per-atom force (``dragforce``, which
``couple/cfd/force/implicit`` adds every step) at every refresh, like ``Ksl``; the
fluctuation of ``dem.turbulence`` is not in it.  With the rough log law
(``flow.near_bed_profile = "rough-log"``) the bottom of a grain resting on the bed
sees no flow (below ``z0``).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from coupler.stages.dem import turbulence, wellmixed

if TYPE_CHECKING:
    from coupler.adapters import liggghts
    from coupler.case.config import Case

__all__ = ["DragCoupling"]


class DragCoupling:
    """Refreshes ``uf`` and ``Ksl`` of every grain from the flow sampler (eqs 13-14).

    Args:
        case: The validated case.
        flow_dir: The flow stage directory (``field.npz``).
        factor: ``0.5 rho_w C_D A2 d^2``; ``Ksl = factor |u - v|``.
        interval_s: The refresh interval, which the turbulent fluctuation needs
            (``None``: no fluctuation).
        lift_factor: ``0.5 rho_w C_L pi d^2 / 4`` (``None``: no lift).
    """

    def __init__(self, case: Case, flow_dir: str, factor: float,
                 interval_s: float | None = None, lift_factor: float | None = None) -> None:
        from coupler.stages.flow.sampler import load_sampler

        self.sampler = load_sampler(case, flow_dir)
        self.factor = factor
        self.lift_factor = lift_factor
        self.radius = 0.5 * case.grain.diameter_m
        self.time_s = 0.0
        # dem.turbulence: the fluctuation needs the refresh interval (the worker's plan).
        self.turbulence: (turbulence.TurbulentFluctuation | wellmixed.WellMixedFluctuation
                          | None) = None
        if interval_s is not None and case.dem.turbulence == "random-walk":
            self.turbulence = turbulence.TurbulentFluctuation(
                self.sampler, case.dem.seed, interval_s)
        elif interval_s is not None and case.dem.turbulence == "well-mixed":
            self.turbulence = wellmixed.WellMixedFluctuation(
                self.sampler, case.dem.seed, interval_s, case.water.kinematic_viscosity_m2_s)

    def fluid_velocity(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Fluid velocity at grain centres, clamped onto the water volume."""
        return self.sampler.velocity(x, clamp=True)

    def lift(self, x: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Wiberg-Smith lift (N) on grains at ``x``: vertical, (N, 3) (``v`` is not used:
        the closure reads the fluid's velocities)."""
        if self.lift_factor is None:
            return np.zeros_like(x)
        up = np.array([0.0, 0.0, self.radius])
        top = self.sampler.velocity(x + up, clamp=True)[:, :2]
        bottom = self.sampler.velocity(x - up, clamp=True)[:, :2]
        out = np.zeros_like(x)
        out[:, 2] = self.lift_factor * (np.einsum("ij,ij->i", top, top)
                                        - np.einsum("ij,ij->i", bottom, bottom))
        return out

    def refresh(self, lmp: liggghts.Liggghts, index: int = 0) -> None:
        """Write ``uf`` and ``Ksl`` of this process's grains (time kept in ``time_s``).

        Args:
            lmp: The running LIGGGHTS instance.
            index: The refresh index (``step // coupling_steps``), which keys the
                turbulent fluctuation's random stream (unused without turbulence).
        """
        if lmp.nlocal() == 0:
            return
        t0 = time.perf_counter()
        x = lmp.atom_array("x")
        v = lmp.atom_array("v")
        u = self.fluid_velocity(x)
        if self.turbulence is not None:
            state = lmp.fix_peratom_view(turbulence.PROPERTY, 4)
            u += self.turbulence.advance(x, lmp.atom_ids(), state, index)
        uf = lmp.fix_peratom_view("uf", 3)
        ksl = lmp.fix_peratom_view("Ksl", 1)
        uf[:] = u
        ksl[:] = self.factor * np.linalg.norm(u - v, axis=1)
        if self.lift_factor is not None:
            lmp.fix_peratom_view("dragforce", 3)[:] = self.lift(x, v)
        self.time_s += time.perf_counter() - t0
