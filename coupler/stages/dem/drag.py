"""The drag coupling (eqs 13-14 in 3-D): the flow's velocity and drag factor at every grain.

Every ``dem.coupling_interval_steps`` the worker samples the fluid velocity ``u``
at every grain (:func:`coupler.stages.flow.sampler.load_sampler`; points outside
the water are clamped onto it) and writes ``uf = u`` and ``Ksl = 0.5 rho C_D A2
d^2 |u - v|``; LIGGGHTS applies ``F = Ksl (uf - v)`` with the live velocity every
step.  With ``dem.turbulence = "random-walk"`` the fluctuation of
:mod:`coupler.stages.dem.turbulence` is added to ``uf`` at every refresh; with
``"well-mixed"`` that of :mod:`coupler.stages.dem.wellmixed` (same per-atom state).

Lift (``dem.lift``).  The shear lift of saltation models, Wiberg and Smith (1985,
J. Geophys. Res. 90(C4), 7341), from the difference of the flow's speed over the
grain's top and bottom::

    F_L = 0.5 rho_w C_L (pi d^2 / 4) (|u(top)|^2 - |u(bottom)|^2),

with ``u`` the horizontal velocity of the mean flow read from the near-bed profile
(the sampler's, with its secondary flow) at the centre plus and minus a radius,
vertically (the bed normal within atan(slope)).  ``"wiberg-smith"`` takes it relative
to the grain (``u - v_p``), as Wiberg and Smith do: it vanishes for a grain that moves
with the fluid at its centre and turns downwards for a faster one.  ``"fluid-shear"``
takes the fluid's own velocities (the closure as the project's notes state it): about
the submerged weight for a grain resting on the default bed, whatever the grain does.
The force is written into the coupling fix's explicit per-atom force (``dragforce``,
which ``couple/cfd/force/implicit`` adds every step) at every refresh, like ``Ksl``;
the fluctuation of ``dem.turbulence`` is not in it.  With the rough log law
(``flow.near_bed_profile = "rough-log"``) the flow is 0 at its zero plane.

Zero plane.  On a bed of bumps (``dem.bed_roughness = "stochastic"``) the grains rest
on the bumps' tops, and the flow's zero plane lies :data:`ZERO_PLANE_OVER_K` of a bump
diameter below them (Jackson 1981): drag and lift read the profile that much higher.
On the flat bed the zero plane is the bed.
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

__all__ = ["ZERO_PLANE_OVER_K", "DragCoupling"]

ZERO_PLANE_OVER_K = 0.3
"""Depth of the flow's zero plane below the tops of a bed of spheres of diameter k, over
k (Jackson 1981, J. Fluid Mech. 111, 15: the displacement of about 0.7 k above their base)."""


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
        self.relative_lift = case.dem.lift == "wiberg-smith"
        self.radius = 0.5 * case.grain.diameter_m
        # A bed of bumps: the flow's zero plane lies below the bumps' tops, where the
        # grains rest (ZERO_PLANE_OVER_K); the profile is read that much higher.
        self.zero_plane_m = (ZERO_PLANE_OVER_K * case.dem.bed_roughness_m
                             if case.dem.bed_roughness == "stochastic" else 0.0)
        self._zero_plane_up = np.array([0.0, 0.0, self.zero_plane_m])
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
        if self.zero_plane_m:
            return self.sampler.velocity(x + self._zero_plane_up, clamp=True)
        return self.sampler.velocity(x, clamp=True)

    def lift(self, x: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Shear lift (N) on grains at ``x`` moving at ``v``: vertical, (N, 3).

        ``wiberg-smith``: the velocities relative to the grain; ``fluid-shear``: the
        fluid's own.
        """
        if self.lift_factor is None:
            return np.zeros_like(x)
        up = np.array([0.0, 0.0, self.radius])
        top = self.fluid_velocity(x + up)[:, :2]
        bottom = self.fluid_velocity(x - up)[:, :2]
        if self.relative_lift:
            top = top - v[:, :2]
            bottom = bottom - v[:, :2]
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
