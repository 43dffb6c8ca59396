"""Turbulent dispersion of the grains: an Ornstein-Uhlenbeck fluid velocity fluctuation.

``dem.turbulence = "random-walk"`` adds a fluctuation ``u'`` to the fluid velocity
each grain sees at every drag refresh (``coupler.stages.dem.worker.DragCoupling``).  Per grain
a unit-variance Ornstein-Uhlenbeck state ``eta`` (three components) advances over
the refresh interval ``dt``::

    eta_k+1 = a eta_k + sqrt(1 - a^2) xi_k,   a = exp(-dt / T_L),

with ``xi_k`` standard normals, so that ``eta`` is stationary with variance 1 and
autocorrelation ``exp(-tau / T_L)`` (:func:`ou_step`; a grain's first refresh
draws ``eta`` from the stationary law).  The fluctuation is ``u' = sigma(zeta) eta``
in the frame (along the local depth-averaged flow, across it, vertical):

* Intensities: Nezu and Nakagawa (1993), *Turbulence in Open-Channel Flows*
  (IAHR Monograph, Balkema), their exponential fits to open-channel data
  (constants D_u, D_w, D_v): ``u'/u* = 2.30 exp(-xi)`` streamwise, ``1.63 exp(-xi)``
  spanwise, ``1.27 exp(-xi)`` vertical, ``xi = zeta/h``
  (:data:`NEZU_NAKAGAWA`).  ``u* = sqrt(Cf) |U|`` with the local depth-averaged
  ``U`` (the sampler's friction law; for rans3d the layer average).  For rans3d
  the same profiles are used: the field's ``k`` is not read (not done).
* Lagrangian time scale ``T_L = c_L h / u*`` with
  ``c_L = (kappa/6) / <(1.27 exp(-xi))^2>`` (:func:`lagrangian_constant`, 0.096
  for kappa = 0.4): Taylor's (1921) ``K = sigma_w^2 T_L`` with the depth-averaged
  eddy viscosity ``kappa u* h / 6`` of the flow model (``coupler.case.hydraulics``,
  Elder's parabolic profile) and the depth average of the vertical intensity
  above, so that the random walk diffuses as the flow model's eddy viscosity.
  The Thomson (1987) drift correction for the inhomogeneous sigma(zeta) is not
  applied: the grains are inertial and confined below the hop height, and the
  normalised state keeps the local variance at every height.

Random stream.  ``xi`` is Philox4x32-10 (Salmon et al. 2011, "Parallel random
numbers: as easy as 1, 2, 3", SC11; :func:`philox4x32`, checked against the
Random123 known-answer vectors) with the key ``(dem.seed, a tag)`` and the counter
``(refresh index, grain id)``: a grain's numbers depend on the seed, its id and
the refresh index only, never on which MPI rank owns it or how many grains are
on that rank.  ``eta`` and the last refresh index live in a LIGGGHTS per-atom
property (``fix property/atom turbEta``), which migrates with the grain between
ranks and is saved in restart files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from coupler.stages.flow.sampler import FlowSampler

__all__ = ["NEZU_NAKAGAWA", "PROPERTY", "GrainFlow", "TurbulentFluctuation", "grain_flow",
           "keyed_uniforms", "lagrangian_constant", "normals", "ou_step", "philox4x32",
           "to_dem_frame"]

FloatArray = NDArray[np.float64]

NEZU_NAKAGAWA = (2.30, 1.63, 1.27)
"""``u'/u*``, ``v'/u*`` (spanwise), ``w'/u*`` (vertical) at the bed, times ``exp(-zeta/h)``
(Nezu and Nakagawa 1993, the exponential fits D_u, D_w, D_v)."""
PROPERTY = "turbEta"
"""LIGGGHTS per-atom property: eta (3) and 1 + the index of the refresh it belongs to."""
_STREAM_TAG = 0x7A4B
"""Second key word: keeps this stream apart from any other Philox use of the seed."""

# Philox4x32 constants (Salmon et al. 2011, Table 2; Random123 philox.h).
_M0, _M1 = 0xD2511F53, 0xCD9E8D57
_W0, _W1 = 0x9E3779B9, 0xBB67AE85
_MASK = 0xFFFFFFFF


def philox4x32(counter: NDArray[np.uint64], key: tuple[int, int],
               rounds: int = 10) -> NDArray[np.uint64]:
    """Philox4x32-``rounds`` of many counters under one key, vectorised.

    Args:
        counter: (N, 4) 32-bit words (held in uint64).
        key: Two 32-bit words.
        rounds: 10 for Philox4x32-10.

    Returns:
        (N, 4) 32-bit output words (uint64).
    """
    c = np.asarray(counter, dtype=np.uint64)
    c0, c1, c2, c3 = (c[:, i].copy() for i in range(4))
    k0, k1 = key[0] & _MASK, key[1] & _MASK
    m0, m1, mask = np.uint64(_M0), np.uint64(_M1), np.uint64(_MASK)
    s32 = np.uint64(32)
    for _ in range(rounds):
        p0 = c0 * m0
        p1 = c2 * m1
        hi0, lo0 = p0 >> s32, p0 & mask
        hi1, lo1 = p1 >> s32, p1 & mask
        c0, c1, c2, c3 = hi1 ^ c1 ^ np.uint64(k0), lo1, hi0 ^ c3 ^ np.uint64(k1), lo0
        k0, k1 = (k0 + _W0) & _MASK, (k1 + _W1) & _MASK
    return np.stack([c0, c1, c2, c3], axis=1)


def keyed_uniforms(seed: int, tag: int, ids: NDArray[np.int64], index: int) -> FloatArray:
    """Four uniforms ``(w + 1/2) / 2^32`` in (0, 1) per grain: one Philox block keyed by
    ``(seed, tag)`` with the counter ``(index, id)``, so from those alone.

    Args:
        seed: ``dem.seed``.
        tag: The stream's second key word (each model its own).
        ids: Grain ids (N,).
        index: The refresh or sample index.
    """
    ids = np.asarray(ids, dtype=np.int64)
    ctr = np.zeros((len(ids), 4), dtype=np.uint64)
    ctr[:, 0] = np.uint64(index & _MASK)
    ctr[:, 1] = np.uint64((index >> 32) & _MASK)
    ctr[:, 2] = ids.astype(np.uint64) & np.uint64(_MASK)
    ctr[:, 3] = (ids.astype(np.uint64) >> np.uint64(32)) & np.uint64(_MASK)
    w = philox4x32(ctr, (seed & _MASK, tag & _MASK))
    return (w.astype(np.float64) + 0.5) * (1.0 / 4294967296.0)


def normals(seed: int, ids: NDArray[np.int64], index: int) -> FloatArray:
    """Three standard normals per grain for one refresh, from ``(seed, id, index)`` only.

    Box-Muller on the four uniforms of one Philox block (:func:`keyed_uniforms`).
    """
    u = keyed_uniforms(seed, _STREAM_TAG, ids, index)
    r0 = np.sqrt(-2.0 * np.log(u[:, 0]))
    r1 = np.sqrt(-2.0 * np.log(u[:, 2]))
    a0, a1 = 2.0 * math.pi * u[:, 1], 2.0 * math.pi * u[:, 3]
    return np.column_stack([r0 * np.cos(a0), r0 * np.sin(a0), r1 * np.cos(a1)])


def ou_step(eta: FloatArray, xi: FloatArray, a: FloatArray | float) -> FloatArray:
    """One exact step of the unit-variance Ornstein-Uhlenbeck process.

    Args:
        eta: (N, 3) state.
        xi: (N, 3) standard normals.
        a: ``exp(-dt / T_L)`` per grain (N,) or one value.
    """
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    return a * eta + np.sqrt(1.0 - a * a) * xi


def lagrangian_constant(kappa: float) -> float:
    """``c_L`` of ``T_L = c_L h / u*``: Taylor's ``K = <sigma_w^2> T_L``, ``K = kappa u* h / 6``.

    ``<(1.27 exp(-xi))^2>`` over ``0 <= xi <= 1`` is ``1.27^2 (1 - e^-2) / 2``.
    """
    mean_w2 = NEZU_NAKAGAWA[2] ** 2 * (1.0 - math.exp(-2.0)) / 2.0
    return (kappa / 6.0) / mean_w2


@dataclass(frozen=True)
class GrainFlow:
    """The depth-averaged flow at grain centres, in the channel's frame.

    Attributes:
        s, n_raw, zeta_raw: Arc length, cross-stream position and height above the bed
            of each centre, as mapped (a centre may lie beyond the water by a radius).
        n, zeta: The same clamped onto the water, where the flow is read.
        U: (N, 2+) depth-averaged velocity there; speed: its horizontal magnitude.
        ct, st: The centreline tangent, the frame where the flow is at rest.
    """

    s: FloatArray
    n_raw: FloatArray
    zeta_raw: FloatArray
    n: FloatArray
    zeta: FloatArray
    U: FloatArray
    speed: FloatArray
    ct: FloatArray
    st: FloatArray


def grain_flow(sampler: FlowSampler, x: FloatArray) -> GrainFlow:
    """One inverse map of the grain centres ``x`` (N, 3) and the flow the fluctuation follows.

    Centres beyond the water (up to a radius) are clamped onto it, as the drag's own
    velocity is.
    """
    s, nn, ct, st = sampler.inverse.to_sn_tangent(x)
    zeta_raw = x[:, 2] + sampler.slope * s
    zeta = np.clip(zeta_raw, 0.0, sampler.depth)
    half = 0.5 * sampler.width
    n = np.clip(nn, -half, half)
    U = sampler.velocity_sn(np.clip(s, 0.0, sampler.length), n, zeta, depth_averaged=True)
    return GrainFlow(s, nn, zeta_raw, n, zeta, U, np.hypot(U[:, 0], U[:, 1]), ct, st)


def to_dem_frame(du: FloatArray, dv: FloatArray, dw: FloatArray,
                 flow: GrainFlow) -> FloatArray:
    """The fluctuation (along the local flow, across it, vertical) in DEM coordinates.

    The frame follows the local depth-averaged flow, or the centreline where it is 0.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        ex = np.where(flow.speed > 0, flow.U[:, 0] / flow.speed, flow.ct)
        ey = np.where(flow.speed > 0, flow.U[:, 1] / flow.speed, flow.st)
    return np.column_stack([du * ex - dv * ey, du * ey + dv * ex, dw])


class TurbulentFluctuation:
    """The fluctuation each grain sees at a drag refresh (state kept by the caller).

    Args:
        sampler: The flow sampler (depth, Cf, kappa, centerline inverse).
        seed: ``dem.seed``.
        interval_s: Simulated time between refreshes (``coupling_steps * dt``).
    """

    def __init__(self, sampler: FlowSampler, seed: int, interval_s: float) -> None:
        self.sampler = sampler
        self.seed = int(seed)
        self.interval_s = float(interval_s)
        self.c_l = lagrangian_constant(sampler.kappa)
        self.sqrt_cf = math.sqrt(sampler.cf)

    def advance(self, x: FloatArray, ids: NDArray[np.int64], state: FloatArray,
                index: int) -> FloatArray:
        """Advance the grains' states to refresh ``index`` and return ``u'`` (N, 3).

        Args:
            x: Grain centres (N, 3), DEM coordinates.
            ids: Grain ids (N,).
            state: (N, 4) per-atom property, updated in place: ``eta`` and
                ``1 + index`` of the refresh the state belongs to (0: new grain).
            index: The refresh index (``step // coupling_steps``, the same on every rank).
        """
        n = len(ids)
        if n == 0:
            return np.zeros((0, 3))
        sm = self.sampler
        flow = grain_flow(sm, x)
        ustar = self.sqrt_cf * flow.speed
        stamp = float(index + 1)
        due = state[:, 3] != stamp
        if np.any(due):
            xi = normals(self.seed, ids[due], index)
            with np.errstate(divide="ignore"):
                tl = self.c_l * sm.depth / ustar[due]
            a = np.where(ustar[due] > 0, np.exp(-self.interval_s / tl), 0.0)
            # A grain's first refresh draws from the stationary law.
            a = np.where(state[due, 3] > 0, a, 0.0)
            state[due, :3] = ou_step(state[due, :3], xi, a)
            state[due, 3] = stamp
        sigma = ustar * np.exp(-flow.zeta / sm.depth)
        du, dv, dw = (NEZU_NAKAGAWA[i] * sigma * state[:, i] for i in range(3))
        return to_dem_frame(du, dv, dw, flow)
