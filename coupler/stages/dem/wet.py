"""Wet collisions (``dem.restitution = "stokes"``): a rebound's restitution from its Stokes number.

A grain that hits a wall or another grain in water loses most of its rebound to the
liquid it must squeeze out of the gap, and the less so the faster it comes: the
measured normal restitution falls from its dry value ``e_dry`` at large impact
Stokes numbers ``St = rho_s v d / (9 mu)`` to nothing below St of about 10.
Legendre, Zenit, Daniel and Guiraud (2006) fitted the measurements of Joseph et al.
(2001), Gondret et al. (2002) and their own with

    e / e_dry = exp(-35 / St)                                        (Legendre 2006)

(:func:`wet_restitution`).  ``v`` is the normal approach speed (of the grain
towards the wall, or of the two grains towards each other, ``d`` the grain
diameter in both cases, as in their particle-particle data).

How (LIGGGHTS 3.8 has no velocity-dependent damping).  The contacts run with the
dry constants (``dem.dry_restitution``), and :class:`WetRebound` corrects each
rebound once, when the contact has ended: every ``K`` steps (the impact sampling
interval, below half a contact time) it sees which grain-wall and grain-grain
contacts began and which ended since the last sample.  At the start it keeps the
approach speed (from the previous sample's velocities, before the contact
braked them) and the normal; at the end it scales the normal separation velocity
by ``e_wet(St) / e_dry`` (for two grains symmetrically, so that momentum is kept).
The tangential velocity and everything the contact did besides are left alone.
Cost: reading the pair contacts each sample (``compute pair/gran/local``), the
wall contacts being read anyway, and sampling during the spin-up too (measured
in docs/BENCHMARKS.md).  The rebound keeps its dry normal speed for at most ``K``
steps (a third of a contact time by default: a few micrometres of travel).

One rank only: the pairs of grains on two ranks are listed by both.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from coupler.adapters.liggghts import Liggghts

__all__ = ["LEGENDRE_ST", "PAIR_COLUMNS", "WET_INPUT", "WetRebound", "lookup_rows",
           "read_pair_contacts", "stokes_number", "wet_restitution"]

LEGENDRE_ST = 35.0
"""The Stokes number scale of Legendre et al. (2006): ``e/e_dry = exp(-35/St)``."""
WET_INPUT = "in.wet"
"""The LIGGGHTS input of the pair-contact compute (``templates/liggghts/flume_wet.in``)."""
PAIR_COLUMNS = 15
"""Columns of ``compute pair/gran/local pos vel id``: x_i, x_j, v_i, v_j, id_i, id_j, flag."""
_MESH_SLOTS = 16  # the detector's key: grain id * 16 + mesh index
_PAIR_KEY = 1 << 31


def stokes_number(v: float | NDArray[np.float64], d: float, rho_s: float,
                  mu: float) -> float | NDArray[np.float64]:
    """``St = rho_s v d / (9 mu)`` of a grain of diameter ``d`` approaching at ``v``."""
    return rho_s * v * d / (9.0 * mu)


def wet_restitution(st: float | NDArray[np.float64],
                    e_dry: float) -> float | NDArray[np.float64]:
    """Legendre et al. (2006): ``e_dry exp(-35 / St)`` (0 at St <= 0)."""
    s = np.asarray(st, dtype=float)
    out = np.where(s > 0, e_dry * np.exp(-LEGENDRE_ST / np.maximum(s, 1e-300)), 0.0)
    return float(out) if out.ndim == 0 else out


def read_pair_contacts(lmp: Liggghts) -> NDArray[np.float64]:
    """Rows (n, 15) of ``compute pair/gran/local pos vel id`` (``in.wet``) now."""
    total, mean = lmp.compute_scalar("cpsum"), lmp.compute_scalar("cpave")
    nrows = round(total / mean) if mean > 0 else 0
    return lmp.compute_local("cp", PAIR_COLUMNS, nrows)


_EMPTY_KEYS = np.zeros(0, np.int64)


@dataclass
class _Open:
    """Contacts open at the last sample: sorted keys, approach speeds, normals at the start."""

    keys: NDArray[np.int64] = field(default_factory=lambda: _EMPTY_KEYS.copy())
    v_in: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    normal: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))

    def step(self, keys: NDArray[np.int64], normals: NDArray[np.float64],
             v_in_of: Callable[[NDArray[np.int64], NDArray[np.float64]], NDArray[np.float64]],
             ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Open the new contacts among ``keys`` (sorted, unique), close the others.

        Returns:
            The contacts that ended: keys, approach speeds, normals at their start.
        """
        ended = ~np.isin(self.keys, keys, assume_unique=True)
        out = (self.keys[ended], self.v_in[ended], self.normal[ended])
        new = ~np.isin(keys, self.keys, assume_unique=True)
        if new.any() or ended.any():
            kk = np.concatenate([self.keys[~ended], keys[new]])
            fresh = v_in_of(keys[new], normals[new]) if new.any() else np.zeros(0)
            vv = np.concatenate([self.v_in[~ended], fresh])
            nn = np.concatenate([self.normal[~ended], normals[new]])
            order = np.argsort(kk)
            self.keys, self.v_in, self.normal = kk[order], vv[order], nn[order]
        return out

    def pack(self) -> NDArray[np.float64]:
        return np.column_stack([self.keys.astype(float), self.v_in, self.normal]).reshape(-1, 5)

    @classmethod
    def unpack(cls, a: NDArray[np.float64]) -> _Open:
        a = np.asarray(a, dtype=float).reshape(-1, 5)
        return cls(a[:, 0].astype(np.int64), a[:, 1].copy(), a[:, 2:5].copy())


def lookup_rows(sorted_ids: NDArray[np.int64], order: NDArray[np.int64],
            want: NDArray[np.int64]) -> NDArray[np.int64]:
    """Row of each id of ``want`` in the unsorted array that ``order`` sorts (-1: absent)."""
    if len(sorted_ids) == 0:
        return np.full(len(want), -1, np.int64)
    pos = np.minimum(np.searchsorted(sorted_ids, want), len(sorted_ids) - 1)
    return np.where(sorted_ids[pos] == want, order[pos], -1)


@dataclass
class WetRebound:
    """Tracks contacts between samples and corrects each rebound (see the module docstring).

    Args:
        normals: Mesh index -> unit triangle normals (T, 3), pointing into the water.
        e_dry: The dry restitution the contacts run with.
        diameter: Grain diameter (m).
        rho_s: Grain density (kg/m^3).
        mu: Dynamic viscosity of the water (Pa s).
        skip_meshes: Meshes whose contacts another model rebounds (the rough bed's).
    """

    normals: Mapping[int, NDArray[np.float64]]
    e_dry: float
    diameter: float
    rho_s: float
    mu: float
    skip_meshes: tuple[int, ...] = ()
    walls: _Open = field(default_factory=_Open)
    pairs: _Open = field(default_factory=_Open)
    prev_ids: NDArray[np.int64] = field(default_factory=lambda: _EMPTY_KEYS.copy())
    prev_v: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    corrected: int = 0
    """Rebounds corrected so far (grain-wall and grain-grain)."""

    def restitution(self, v_in: NDArray[np.float64]) -> NDArray[np.float64]:
        """``e_wet(St(v_in))`` of rebounds approaching at normal speeds ``v_in``."""
        st = stokes_number(np.asarray(v_in, dtype=float), self.diameter, self.rho_s, self.mu)
        return np.asarray(wet_restitution(st, self.e_dry), dtype=float)

    def factor(self, v_in: NDArray[np.float64]) -> NDArray[np.float64]:
        """``e_wet(St(v_in)) / e_dry``: the share of the dry rebound the water leaves."""
        return self.restitution(v_in) / self.e_dry

    def update(self, wall_rows: NDArray[np.float64], pair_rows: NDArray[np.float64],
               ids: NDArray[np.int64], x: NDArray[np.float64],
               v: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """One sample: the contacts now, and the ids, positions and velocities of all grains.

        Returns:
            The corrected velocities (nlocal, 3), or ``None`` when no rebound ended.
        """
        prev_v = self.prev_v.reshape(-1, 3)
        # The previous sample's ids sorted once, and only on a sample with new contacts.
        sorted_prev: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []

        def before(gids: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
            if not sorted_prev:
                order = np.argsort(self.prev_ids, kind="stable")
                sorted_prev.append((self.prev_ids[order], order))
            at = lookup_rows(*sorted_prev[0], gids)
            return prev_v[np.maximum(at, 0)] if len(prev_v) else np.zeros((len(gids), 3)), at >= 0

        def wall_v_in(keys: NDArray[np.int64], n: NDArray[np.float64]) -> NDArray[np.float64]:
            pv, ok = before(keys // _MESH_SLOTS)
            return np.where(ok, np.maximum(-np.einsum("ij,ij->i", pv, n), 0.0), 0.0)

        def pair_v_in(keys: NDArray[np.int64], n: NDArray[np.float64]) -> NDArray[np.float64]:
            pa, oka = before(keys // _PAIR_KEY)
            pb, okb = before(keys % _PAIR_KEY)
            # Approach speed of b towards a along n (a -> b): -(v_b - v_a) . n.
            return np.where(oka & okb, np.maximum(-np.einsum("ij,ij->i", pb - pa, n), 0.0), 0.0)

        wkeys, wn = self._wall_contacts(wall_rows)
        w_end = self.walls.step(wkeys, wn, wall_v_in)
        pkeys, pn = _pair_contacts(pair_rows)
        p_end = self.pairs.step(pkeys, pn, pair_v_in)
        new_v: NDArray[np.float64] | None = None
        if len(w_end[0]) or len(p_end[0]):
            order = np.argsort(ids, kind="stable")
            c_sorted = ids[order]
            new_v = v.copy()
            self._close_walls(new_v, lookup_rows(c_sorted, order, w_end[0] // _MESH_SLOTS),
                              w_end[1], w_end[2])
            self._close_pairs(new_v, x, lookup_rows(c_sorted, order, p_end[0] // _PAIR_KEY),
                              lookup_rows(c_sorted, order, p_end[0] % _PAIR_KEY),
                              p_end[1], p_end[2])
        self.prev_ids, self.prev_v = ids, v if new_v is None else new_v
        return new_v

    def _wall_contacts(self, rows: NDArray[np.float64]
                       ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Sorted unique (grain id * 16 + mesh) keys of the wall rows and their normals."""
        if self.skip_meshes and len(rows):
            rows = rows[~np.isin(rows[:, 12].astype(np.int64), self.skip_meshes)]
        if len(rows) == 0:
            return _EMPTY_KEYS, np.zeros((0, 3))
        keys = (rows[:, 14] * _MESH_SLOTS + rows[:, 12]).astype(np.int64)
        uk, first = np.unique(keys, return_index=True)
        mesh = rows[first, 12].astype(np.int64)
        tri = rows[first, 13].astype(np.int64)
        n = np.zeros((len(uk), 3))
        for m in np.unique(mesh).tolist():
            sel = mesh == m
            n[sel] = self.normals[m][tri[sel]]
        return uk, n

    def _close_walls(self, v: NDArray[np.float64], at: NDArray[np.int64],
                     v_in: NDArray[np.float64], n: NDArray[np.float64]) -> None:
        ok = at >= 0  # a grain gone through the outlet has nothing to correct
        at, v_in, n = at[ok], v_in[ok], n[ok]
        out = np.einsum("ij,ij->i", v[at], n)
        away = out > 0.0
        dv = -((1.0 - self.factor(v_in[away])) * out[away])[:, None] * n[away]
        np.add.at(v, at[away], dv)
        self.corrected += int(away.sum())

    def _close_pairs(self, v: NDArray[np.float64], x: NDArray[np.float64],
                     ia: NDArray[np.int64], ib: NDArray[np.int64], v_in: NDArray[np.float64],
                     n_start: NDArray[np.float64]) -> None:
        ok = (ia >= 0) & (ib >= 0)
        ia, ib, v_in, n = ia[ok], ib[ok], v_in[ok], n_start[ok]
        branch = x[ib] - x[ia]
        length = np.linalg.norm(branch, axis=1)
        n = np.where(length[:, None] > 0, branch / np.maximum(length, 1e-300)[:, None], n)
        sep = np.einsum("ij,ij->i", v[ib] - v[ia], n)
        away = sep > 0.0
        # Equal masses: each grain takes half of the change of the relative speed.
        dv = (0.5 * (1.0 - self.factor(v_in[away])) * sep[away])[:, None] * n[away]
        np.add.at(v, ia[away], dv)
        np.add.at(v, ib[away], -dv)
        self.corrected += int(away.sum())

    # -- checkpoints ---------------------------------------------------------------------
    def state(self) -> dict[str, NDArray[np.float64]]:
        """Arrays that restore the open contacts (for checkpoints)."""
        return {"wet_walls": self.walls.pack(), "wet_pairs": self.pairs.pack(),
                "wet_prev_ids": self.prev_ids.astype(float), "wet_prev_v": self.prev_v,
                "wet_corrected": np.array(float(self.corrected))}

    def load_state(self, state: Mapping[str, NDArray[np.float64]]) -> None:
        """Restore what :meth:`state` saved."""
        self.walls = _Open.unpack(state["wet_walls"])
        self.pairs = _Open.unpack(state["wet_pairs"])
        self.prev_ids = np.asarray(state["wet_prev_ids"]).astype(np.int64)
        self.prev_v = np.asarray(state["wet_prev_v"], dtype=float).reshape(-1, 3)
        self.corrected = int(float(state["wet_corrected"]))


def _pair_contacts(rows: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Sorted unique (low id * 2^31 + high id) keys of the pair rows, normals low -> high."""
    if len(rows) == 0:
        return _EMPTY_KEYS, np.zeros((0, 3))
    a, b = rows[:, 12].astype(np.int64), rows[:, 13].astype(np.int64)
    swap = a > b
    lo, hi = np.where(swap, b, a), np.where(swap, a, b)
    branch = np.where(swap[:, None], rows[:, 0:3] - rows[:, 3:6], rows[:, 3:6] - rows[:, 0:3])
    keys = lo * _PAIR_KEY + hi
    uk, first = np.unique(keys, return_index=True)
    br = branch[first]
    return uk, br / np.maximum(np.linalg.norm(br, axis=1), 1e-300)[:, None]
