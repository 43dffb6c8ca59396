"""A rough bed (``dem.bed_roughness = "stochastic"``): bed contacts rebound from tilted bumps.

The DEM's bed is a plane: a grain that lands on it leaves at the mirror angle, and a
grain that slides on it meets nothing.  The mortar bed of a bedrock flume is sand
set in cement, bumps of about the size of its sand.  This module treats the bumps
statistically, as the saltation model of Sekine and Kikkawa (1992, J. Hydraul.
Eng. 118(4), 536) treats an irregular bed: at each bed contact the bed's local
normal is drawn at random, and the rebound is that from the tilted plane.

Bumps.  Spheres of diameter ``k`` (``dem.bed_roughness_m``) side by side.  A grain
of diameter ``d`` touching one at a horizontal offset ``rho`` of the centres has
its contact normal tilted from the vertical by ``sin(theta) = rho / ((d + k)/2)``;
a grain that rests in the gap between two bumps ``k`` apart touches at ``rho =
k/2``, the largest tilt, ``sin(theta_max) = k / (d + k)`` (30 degrees for ``k = d``,
0 for a smooth bed).  The contact points of grains arriving anywhere are spread
uniformly over the area: ``sin(theta) = sin(theta_max) sqrt(U1)``, azimuth ``2 pi
U2`` (:func:`tilted_normals`), turned to face the grain's velocity when it would
not (the face a grain can hit).

Events, every impact sample (the wet rebounds' interval, a third of a contact time).
Bumps lie ``k`` apart: a grain meets one only after travelling ``k`` along the bed
since its last (or since it was first seen); the contacts of a grain chattering on
the bed in between are the flat contact's.

* a *landing*: a bed contact that began, moving into the bed, a bump diameter from
  the grain's last bump rebounds from a tilted normal when it ends, with the
  velocity it arrived with (the previous sample's, before the flat contact braked it);
* a *bump*: a grain in continuous bed contact (sliding or rolling) that has
  travelled ``k`` since its last bump meets the next one, with its velocity now.

The rebound (:func:`collide`) is that of a hard sphere from a fixed plane
(Walton 1993): normal velocity reversed and scaled by ``e``, tangential velocity
reduced by Coulomb friction, at most to the rolling limit 5/7.  ``e`` is the
wall's (dry contacts) or the wet rebound's ``e_dry exp(-35/St)`` of the normal
approach speed on the tilted face (``dem.restitution = "stokes"``; the wet
correction then leaves bed contacts to this module).  A rebound that would head
into the bed is not applied: the flat contact's stands.  The spin is left as the
contact left it.

Arrival flux (``dem.bump_normals = "flux"``, :func:`flux_normals`).  Spread uniformly
over the horizontal area, the contact points are those of grains that arrive
vertically.  Grains arriving along ``u`` strike a surface element at the rate of its
area projected normal to ``u``, ``max(0, -n . u/|u|) dA`` (the flux through it): a
grain that lands at a shallow angle, or slides into a bump, meets the faces tilted
towards it more often, and the steepest of them most.  On the same caps (tilt up to
``theta_max``) the normals are drawn with that weight, by rejection from the area
law (whose density is ``cos(theta) dA``): a proposal is kept with probability
``(-n . u/|u|) / (cos(theta) M)``, ``M`` the ratio's largest value on the cap; up to
:data:`FLUX_TRIES` proposals per rebound, each from its own stream, and the area
law's (facing the velocity) when none is kept.  A vertical arrival takes the area
law's first draw.  The shadows the neighbouring bumps cast are not modelled.

With the spin (``dem.bed_rebound = "spin"``, :func:`collide_spin`) the rebound is
the same hard-sphere law with the grain's rotation in it, as Walton (1993) states it
and as the saltation models of Crowe, Sommerfeld and Tsuji (1998, ch. 5, the wall
collision of a rotating sphere) and Sommerfeld and Huber (1999, Exp. Fluids 26, 43)
use it: friction acts on the *slip* of the contact point, ``v_t + omega x (-r n)``,
not on the centre's tangential velocity, and the tangential impulse changes the spin
as well.  A grain that rolls (or spins forwards after its last rebound) into a bump
keeps its tangential speed up to its slip's share; without the spin a rolling grain
loses 2/7 of it at every bump, as if it arrived without rotating.  In water the
normal and tangential parts of an oblique rebound are decoupled: the normal one takes
the wet restitution, the tangential one follows this dry rigid-body law (Joseph and
Hunt 2004, J. Fluid Mech. 510, 71).  A landing takes the spin it arrived with (the
previous sample's), a bump the spin now.

Random numbers: Philox4x32-10 keyed by ``(dem.seed, a tag)`` with the counter
``(sample index, grain id)`` (:func:`coupler.stages.dem.turbulence.keyed_uniforms`).
One rank only: the open contacts live in the process.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coupler.stages.dem.turbulence import keyed_uniforms
from coupler.stages.dem.wet import lookup_rows

__all__ = ["FLUX_TRIES", "ROLLING_LIMIT", "RoughBed", "collide", "collide_spin",
           "flux_normals", "max_tilt_sine", "tilted_normals", "uniforms"]

FloatArray = NDArray[np.float64]

ROLLING_LIMIT = 2.0 / 7.0
"""Largest share of the tangential speed a contact takes from a solid sphere (rolling)."""
_STREAM_TAG = 0x5B1D
"""Second key word: keeps the bumps' stream apart from the turbulence's."""
_EMPTY_IDS = np.zeros(0, np.int64)
FLUX_TRIES = 48
"""Proposals per rebound of :func:`flux_normals`; about one in five is kept for a grain
moving along the bed, so that almost none is left to the area law."""


def max_tilt_sine(bump_m: float, diameter: float) -> float:
    """``sin(theta_max) = k / (d + k)``: a grain seated in the gap of two bumps."""
    return bump_m / (diameter + bump_m)


def uniforms(seed: int, ids: NDArray[np.int64], index: int) -> FloatArray:
    """Four uniforms in (0, 1) per grain, from ``(seed, id, index)`` only (the bumps' stream)."""
    return keyed_uniforms(seed, _STREAM_TAG, ids, index)


def tilted_normals(u1: FloatArray, u2: FloatArray, sin_max: float,
                   v: FloatArray | None = None) -> FloatArray:
    """Unit bump normals: ``sin(theta) = sin_max sqrt(u1)``, azimuth ``2 pi u2``.

    Args:
        u1, u2: Uniforms in (0, 1) (N,).
        sin_max: :func:`max_tilt_sine`.
        v: Velocities (N, 3); where given, a normal whose face the velocity does not
            approach (``v . n >= 0``) has its horizontal part turned round.
    """
    sin_t = sin_max * np.sqrt(np.asarray(u1, dtype=float))
    cos_t = np.sqrt(1.0 - sin_t * sin_t)
    phi = 2.0 * math.pi * np.asarray(u2, dtype=float)
    n = np.column_stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t])
    if v is not None:
        away = np.einsum("ij,ij->i", n, v) >= 0.0
        n[away, :2] *= -1.0
    return n


def flux_normals(seed: int, ids: NDArray[np.int64], index: int, sin_max: float,
                 v: FloatArray) -> FloatArray:
    """Unit bump normals weighted by the arrival flux, ``max(0, -n . v/|v|) dA`` on the caps.

    Rejection from the area law (:func:`tilted_normals` without the turn, density
    ``cos(theta) dA``): proposal ``t`` (of :data:`FLUX_TRIES`) takes the uniforms of
    the bumps' stream tag plus ``t`` (``t = 0``: :func:`uniforms`) and is kept when
    ``U3 M cos(theta) <= -n . v/|v|``, ``M = max(-v_z, 0)/|v| + |v_h|/|v|
    tan(theta_max)``.  Rows with no proposal kept take the area law's first, turned to
    face ``v``.

    Args:
        seed: ``dem.seed``.
        ids: Grain ids (N,).
        index: The sample index.
        sin_max: :func:`max_tilt_sine`.
        v: Arrival velocities (N, 3).
    """
    v = np.asarray(v, dtype=float)
    speed = np.maximum(np.linalg.norm(v, axis=1), 1e-300)
    u_hat = v / speed[:, None]
    tan_max = sin_max / math.sqrt(1.0 - sin_max * sin_max)
    bound = np.maximum(-u_hat[:, 2], 0.0) + np.hypot(u_hat[:, 0], u_hat[:, 1]) * tan_max
    bound = np.maximum(bound, 1e-12)
    first = uniforms(seed, ids, index)
    out = tilted_normals(first[:, 0], first[:, 1], sin_max, v)
    todo = np.ones(len(ids), bool)
    for t in range(FLUX_TRIES):
        if not todo.any():
            break
        u = first[todo] if t == 0 else keyed_uniforms(seed, _STREAM_TAG + t, ids[todo], index)
        n = tilted_normals(u[:, 0], u[:, 1], sin_max)
        weight = -np.einsum("ij,ij->i", n, u_hat[todo])
        keep = u[:, 2] * bound[todo] * n[:, 2] <= weight
        rows = np.flatnonzero(todo)[keep]
        out[rows] = n[keep]
        todo[rows] = False
    return out


def collide(v: FloatArray, n: FloatArray, e: FloatArray | float, mu: float) -> FloatArray:
    """Hard-sphere rebound from a fixed plane of unit normal ``n`` (rows approaching it).

    Normal velocity ``-e v_n``; tangential velocity reduced by ``mu (1 + e) |v_n|``,
    at most by :data:`ROLLING_LIMIT` of itself (Walton 1993).
    """
    vn = np.einsum("ij,ij->i", v, n)
    vt = v - vn[:, None] * n
    st = np.linalg.norm(vt, axis=1)
    e = np.broadcast_to(np.asarray(e, dtype=float), vn.shape)
    loss = np.minimum(mu * (1.0 + e) * np.abs(vn), ROLLING_LIMIT * st)
    scale = np.where(st > 0, 1.0 - loss / np.maximum(st, 1e-300), 1.0)
    return vt * scale[:, None] - (e * vn)[:, None] * n


def collide_spin(v: FloatArray, w: FloatArray, n: FloatArray, e: FloatArray | float,
                 mu: float, radius: float) -> tuple[FloatArray, FloatArray]:
    """Hard-sphere rebound of a rotating solid sphere from a fixed plane (Walton 1993).

    The contact point (at ``-r n`` from the centre) slips at ``s = v_t + (omega x (-r
    n))_t``.  The normal impulse per mass is ``(1 + e) |v_n|``, the tangential one
    ``min(mu (1 + e) |v_n|, (2/7) |s|)`` against the slip (at 2/7 the contact ends
    rolling: no slip).  The centre's tangential velocity and the spin change by it,
    ``dv = -J_t s/|s|``, ``d omega = (5 / (2 r)) J_t (n x s/|s|)`` (``I = 2/5 m r^2``).

    Args:
        v: Centre velocities approaching the plane (N, 3).
        w: Angular velocities (N, 3), rad/s.
        n: Unit normals of the plane (N, 3), into the water.
        e: Normal restitution, one or per row.
        mu: Coulomb friction coefficient.
        radius: Grain radius r (m).

    Returns:
        The velocities and the angular velocities after the rebound.
    """
    vn = np.einsum("ij,ij->i", v, n)
    contact = v + np.cross(w, -radius * n)
    slip = contact - np.einsum("ij,ij->i", contact, n)[:, None] * n
    size = np.linalg.norm(slip, axis=1)
    e = np.broadcast_to(np.asarray(e, dtype=float), vn.shape)
    jt = np.minimum(mu * (1.0 + e) * np.abs(vn), ROLLING_LIMIT * size)
    direction = slip / np.maximum(size, 1e-300)[:, None]
    v_out = v - ((1.0 + e) * vn)[:, None] * n - jt[:, None] * direction
    w_out = w + (2.5 / radius) * jt[:, None] * np.cross(n, direction)
    return v_out, w_out


def _previous_or_now(before: FloatArray, now: FloatArray, at: NDArray[np.intp]) -> FloatArray:
    """The previous sample's rows at ``at``, or this sample's where there was none (NaN)."""
    rows = np.maximum(at, 0)
    prev = before[rows] if len(before) else np.full((len(at), 3), np.nan)
    return np.where(np.isnan(prev), now[rows], prev)


@dataclass
class RoughBed:
    """Bed contacts between samples, and their rebounds from tilted bumps (module docstring).

    Args:
        bump_m: Bump diameter ``k`` (``dem.bed_roughness_m``).
        diameter: Grain diameter (m).
        seed: ``dem.seed``.
        restitution: ``e`` of a rebound from its normal approach speed (m/s).
        friction: Grain-wall Coulomb friction coefficient.
        bed_mesh: The bed's mesh index in the wall-contact rows.
        spin: Rebound with the grain's spin (:func:`collide_spin`; ``dem.bed_rebound =
            "spin"``): :meth:`update` then needs the angular velocities, and
            :attr:`omega_out` holds the corrected ones.
        normals: ``"area"``, contact points uniform over the horizontal area
            (:func:`tilted_normals`), or ``"flux"``, weighted by the arrival flux
            (:func:`flux_normals`; ``dem.bump_normals``).
    """

    bump_m: float
    diameter: float
    seed: int
    restitution: Callable[[FloatArray], FloatArray]
    friction: float
    bed_mesh: int = 0
    spin: bool = False
    normals: str = "area"
    open_ids: NDArray[np.int64] = field(default_factory=lambda: _EMPTY_IDS.copy())
    """Grains touching the bed at the last sample (sorted)."""
    v_in: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    w_in: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """The open contacts' arrival spins (with :attr:`spin`)."""
    landing: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    """The open contact is a landing on a bump (rebounds when it ends)."""
    grain_ids: NDArray[np.int64] = field(default_factory=lambda: _EMPTY_IDS.copy())
    """Every grain seen (sorted), with where it met its last bump (or was first seen)."""
    bump_xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    prev_v: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """The previous sample's velocities, by :attr:`grain_ids` (NaN: not present then)."""
    prev_w: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """The previous sample's angular velocities, by :attr:`grain_ids` (with :attr:`spin`)."""
    omega_out: FloatArray | None = None
    """The angular velocities :meth:`update` corrected (``None``: none changed)."""
    landings: int = 0
    """Landings rebounded from a bump so far."""
    bumps: int = 0
    """Bumps met by grains in continuous bed contact so far."""

    @property
    def sin_max(self) -> float:
        return max_tilt_sine(self.bump_m, self.diameter)

    def update(self, wall_rows: FloatArray, ids: NDArray[np.int64], x: FloatArray,
               v: FloatArray, index: int, omega: FloatArray | None = None) -> FloatArray | None:
        """One sample: the wall contacts now, and every grain's id, position and velocity.

        A grain meets a bump only after travelling ``k`` along the bed since its last
        one: the contacts of a grain chattering on the bed in between are the flat
        contact's.

        Args:
            wall_rows: Rows of the wall-contact compute (mesh index in column 12,
                grain id in column 14).
            ids, x, v: This process's grains.
            index: The sample index (keys the random stream).
            omega: Their angular velocities (needed with :attr:`spin`; the corrected
                ones are left in :attr:`omega_out`).

        Returns:
            The corrected velocities (nlocal, 3), or ``None`` when nothing changed.
        """
        if self.spin and omega is None:
            raise ValueError("RoughBed(spin=True).update needs the angular velocities")
        w = omega if self.spin and omega is not None else np.zeros_like(v)
        if len(wall_rows):
            on = wall_rows[:, 12].astype(np.int64) == self.bed_mesh
            now = np.unique(wall_rows[on, 14].astype(np.int64))
        else:
            now = _EMPTY_IDS
        order = np.argsort(ids, kind="stable")
        c_sorted = ids[order]
        # By row of ids: the previous sample's velocity and spin.
        before, before_w = self._carry(ids, x, order)
        new_v = v.copy()
        new_w = w.copy()
        changed = False
        ended = ~np.isin(self.open_ids, now, assume_unique=True)

        # Landings on a bump that ended: rebound with the arrival velocity.
        done = ended & self.landing
        if done.any():
            at = lookup_rows(c_sorted, order, self.open_ids[done])
            ok = at >= 0  # gone through the outlet: nothing to correct
            changed |= self._rebound(new_v, new_w, at[ok], self.open_ids[done][ok],
                                     self.v_in[done][ok], self._w_in()[done][ok], index) > 0
        kept = ~ended
        ids_k, v_in, landing = self.open_ids[kept], self.v_in[kept], self.landing[kept]
        w_in = self._w_in()[kept]
        new_ids = now[~np.isin(now, self.open_ids, assume_unique=True)]
        # Contacts that go on: a grain sliding or rolling a bump diameter meets a bump.
        if len(ids_k):
            at = lookup_rows(c_sorted, order, ids_k)
            due = (at >= 0) & ~landing & self._travelled(ids_k, x, at)
            if due.any():
                changed |= self._rebound(new_v, new_w, at[due], ids_k[due], v[at[due]],
                                         w[at[due]], index, count_bumps=True) > 0
                self._bumped(ids_k[due], x[at[due]])
        # New contacts: a landing on a bump when the grain has travelled k since its last.
        if len(new_ids):
            at = lookup_rows(c_sorted, order, new_ids)
            arrival = _previous_or_now(before, v, at)
            arrival_w = _previous_or_now(before_w, w, at)
            bump = (at >= 0) & (arrival[:, 2] < 0.0) & self._travelled(new_ids, x, at)
            self._bumped(new_ids[bump], x[at[bump]])
            all_ids = np.concatenate([ids_k, new_ids])
            srt = np.argsort(all_ids)
            self.open_ids = all_ids[srt]
            self.v_in = np.concatenate([v_in, arrival])[srt]
            self.landing = np.concatenate([landing, bump])[srt]
            if self.spin:
                self.w_in = np.concatenate([w_in, arrival_w])[srt]
        else:
            self.open_ids, self.v_in, self.landing = ids_k, v_in, landing
            if self.spin:
                self.w_in = w_in
        self.prev_v = new_v[order]  # grain_ids is ids[order]
        if self.spin:
            self.prev_w = new_w[order]
        self.omega_out = new_w if changed and self.spin else None
        return new_v if changed else None

    def _w_in(self) -> FloatArray:
        """The open contacts' arrival spins (zeros without :attr:`spin`)."""
        return self.w_in if self.spin else np.zeros((len(self.open_ids), 3))

    def _carry(self, ids: NDArray[np.int64], x: FloatArray,
               order: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """Keep the grains present now (new ones start their travel here), sorted by
        ``order``; returns the previous sample's velocity and spin (NaN without
        :attr:`spin`) of each, by its row in ``ids``."""
        prev = np.full((len(ids), 3), np.nan)
        prev_w = np.full((len(ids), 3), np.nan)
        if len(self.grain_ids):
            at = lookup_rows(self.grain_ids, np.arange(len(self.grain_ids)), ids)
            seen = at >= 0
            prev[seen] = self.prev_v[at[seen]]
            if self.spin and len(self.prev_w) == len(self.grain_ids):
                prev_w[seen] = self.prev_w[at[seen]]
            xy = np.where(seen[:, None], self.bump_xy[np.maximum(at, 0)], x[:, :2])
        else:
            xy = x[:, :2].copy()
        self.grain_ids, self.bump_xy = ids[order], xy[order]
        return prev, prev_w

    def _travelled(self, gids: NDArray[np.int64], x: FloatArray,
                   at: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Grains ``gids`` (rows ``at`` of ``x``) a bump diameter from their last bump."""
        row = np.searchsorted(self.grain_ids, gids)
        row = np.minimum(row, max(len(self.grain_ids) - 1, 0))
        d = x[np.maximum(at, 0), :2] - self.bump_xy[row]
        return np.hypot(d[:, 0], d[:, 1]) >= self.bump_m

    def _bumped(self, gids: NDArray[np.int64], x: FloatArray) -> None:
        self.bump_xy[np.searchsorted(self.grain_ids, gids)] = x[:, :2]

    def _rebound(self, v: FloatArray, w: FloatArray, at: NDArray[np.int64],
                 gids: NDArray[np.int64], v_in: FloatArray, w_in: FloatArray, index: int, *,
                 count_bumps: bool = False) -> int:
        """Rebound the grains at rows ``at`` of ``v`` (and ``w``, the spins, with
        :attr:`spin`) from a random bump; returns how many."""
        if len(at) == 0:
            return 0
        if self.normals == "flux":
            n = flux_normals(self.seed, gids, index, self.sin_max, v_in)
        else:
            u = uniforms(self.seed, gids, index)
            n = tilted_normals(u[:, 0], u[:, 1], self.sin_max, v_in)
        vn = np.einsum("ij,ij->i", v_in, n)
        approaching = vn < 0.0
        e = self.restitution(np.abs(vn))
        if self.spin:
            out, w_out = collide_spin(v_in, w_in, n, e, self.friction, 0.5 * self.diameter)
        else:
            out = collide(v_in, n, e, self.friction)
        ok = approaching & (out[:, 2] > 0.0)
        v[at[ok]] = out[ok]
        if self.spin:
            w[at[ok]] = w_out[ok]
        count = int(ok.sum())
        if count_bumps:
            self.bumps += count
        else:
            self.landings += count
        return count

    # -- checkpoints ---------------------------------------------------------------------
    def state(self) -> dict[str, FloatArray]:
        """Arrays that restore the open bed contacts and the grains' last bumps."""
        spins = ({"rough_w_in": self.w_in.reshape(-1, 3),
                  "rough_prev_w": self.prev_w.reshape(-1, 3)} if self.spin else {})
        return {**spins, "rough_open": np.column_stack([
                    self.open_ids.astype(float), self.v_in,
                    self.landing.astype(float)]).reshape(-1, 5),
                "rough_grains": np.column_stack([
                    self.grain_ids.astype(float), self.bump_xy, self.prev_v]).reshape(-1, 6),
                "rough_counts": np.array([float(self.landings), float(self.bumps)])}

    def load_state(self, state: Mapping[str, FloatArray]) -> None:
        """Restore what :meth:`state` saved."""
        a = np.asarray(state["rough_open"], dtype=float).reshape(-1, 5)
        self.open_ids = a[:, 0].astype(np.int64)
        self.v_in, self.landing = a[:, 1:4].copy(), a[:, 4] > 0.5
        g = np.asarray(state["rough_grains"], dtype=float).reshape(-1, 6)
        self.grain_ids = g[:, 0].astype(np.int64)
        self.bump_xy, self.prev_v = g[:, 1:3].copy(), g[:, 3:6].copy()
        if self.spin:
            self.w_in = np.asarray(state["rough_w_in"], dtype=float).reshape(-1, 3).copy()
            self.prev_w = np.asarray(state["rough_prev_w"], dtype=float).reshape(-1, 3).copy()
        counts = np.asarray(state["rough_counts"], dtype=float)
        self.landings, self.bumps = int(counts[0]), int(counts[1])
