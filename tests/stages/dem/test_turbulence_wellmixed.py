"""`dem.turbulence = "well-mixed"`: profiles, drift, walls, rank-independent stream."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from coupler.case.config import load_case
from coupler.stages.dem import wellmixed
from coupler.stages.dem.turbulence import NEZU_NAKAGAWA

CASE = Path(__file__).resolve().parents[3] / "cases" / "mishra2016.toml"
P = wellmixed.Profile(width=0.05, depth=0.02, ustar=0.04, nu=1.0e-6, kappa=0.4)


def test_damping_and_intensities_follow_van_driest() -> None:
    y = np.array([1e-5, 3e-4, 1e-3, 5e-3])
    expect = 1.0 - np.exp(-y * 0.04 / (1e-6 * 26.0))
    assert np.allclose(wellmixed.damping(y, 0.04, 1e-6), expect, rtol=1e-12)
    # On the centerline the bed is the nearest wall: y_w = zeta.
    n, zeta = np.zeros(4), y
    sigma = wellmixed.fields(P, n, zeta)[0]
    base = 0.04 * np.exp(-zeta / 0.02) * expect
    assert np.allclose(sigma, np.outer(base, NEZU_NAKAGAWA), rtol=1e-12)
    # Near the left bank (n = W/2 - 2e-4) at mid-depth the bank damps instead.
    s2 = wellmixed.fields(P, np.array([0.025 - 2e-4]), np.array([0.01]))[0]
    d = 1.0 - math.exp(-2e-4 * 0.04 / 26e-6)
    assert math.isclose(s2[0, 1], 1.63 * 0.04 * math.exp(-0.5) * d, rel_tol=1e-12)


def test_time_scale_is_k_over_sigma_w_squared() -> None:
    zeta = np.array([1e-3, 5e-3, 1e-2, 1.5e-2])
    n = np.zeros(4)
    tl = wellmixed.time_scale(P, n, zeta)
    d = wellmixed.damping(zeta, 0.04, 1e-6)
    k = 0.4 * 0.04 * zeta * (1.0 - zeta / 0.02) * d
    sigma_w = 1.27 * 0.04 * np.exp(-zeta / 0.02) * d
    assert np.allclose(tl, k / sigma_w**2, rtol=1e-12)
    # At the bed (and at the lid, where 1 - zeta/h -> 0) the floor kappa A+ nu/(c_w^2 u*^2).
    floor = 0.4 * 26.0 * 1e-6 / (1.27**2 * 0.04**2)
    at = wellmixed.time_scale(P, np.zeros(2), np.array([0.0, 0.02]))
    assert np.allclose(at, floor, rtol=1e-4)  # the bed value is reached as y_w -> 0


def test_drift_on_a_linear_variance_profile() -> None:
    # sigma_w^2 = a + b zeta: d ln sigma^2 / dzeta = b / sigma^2.
    a, b, zeta, w = 1e-4, 2e-3, 0.01, np.array([-0.02, 0.0, 0.03])
    s2 = a + b * zeta
    sigma = np.column_stack([np.full(3, 1.0), np.full(3, 1.0), np.full(3, math.sqrt(s2))])
    u = np.column_stack([np.zeros(3), np.zeros(3), w])
    out = wellmixed.drift_term(u, sigma, np.zeros(3), np.full(3, b / s2))
    assert np.allclose(out[:, 2], 0.5 * b * (1.0 + w**2 / s2), rtol=1e-12)
    assert np.all(out[:, 2] > 0)  # towards the larger variance
    assert np.allclose(out[:, :2], 0.0)
    neg = wellmixed.drift_term(u, sigma, np.zeros(3), np.full(3, -b / s2))
    assert np.allclose(neg[:, 2], -out[:, 2])


def test_reflection_mirrors_and_flips_the_normal_component() -> None:
    n = np.array([0.026, -0.0255, 0.0, 0.0, 0.001])
    zeta = np.array([0.01, 0.01, -0.001, 0.021, 0.005])
    u = np.arange(15.0).reshape(5, 3) + 1.0
    u0 = u.copy()
    wellmixed.reflect(P, n, zeta, u)
    assert np.allclose(n, [0.024, -0.0245, 0.0, 0.0, 0.001])
    assert np.allclose(zeta, [0.01, 0.01, 0.001, 0.019, 0.005])
    assert np.allclose(u[:2, 1], -u0[:2, 1]) and np.allclose(u[2:4, 2], -u0[2:4, 2])
    assert np.allclose(u[4], u0[4]) and np.allclose(u[:, 0], u0[:, 0])
    assert np.allclose(u[:2, 2], u0[:2, 2]) and np.allclose(u[2:4, 1], u0[2:4, 1])


class _Inverse:
    """A straight channel along x: s = x, n = y."""

    def to_sn_tangent(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        m = len(x)
        return x[:, 0].copy(), x[:, 1].copy(), np.ones(m), np.zeros(m)


def _fluctuation() -> wellmixed.WellMixedFluctuation:
    sm = SimpleNamespace(
        inverse=_Inverse(), slope=0.0, depth=0.02, width=0.05, length=1.0, kappa=0.4, cf=0.006,
        velocity_sn=lambda s, n, z, depth_averaged=True: np.column_stack(
            [np.full(len(s), 0.5), np.zeros(len(s)), np.zeros(len(s))]))
    return wellmixed.WellMixedFluctuation(sm, seed=4242, interval_s=2e-3, nu=1e-6)  # type: ignore[arg-type]


def test_stream_is_the_same_on_one_and_two_ranks() -> None:
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(0, 1, 40), rng.uniform(-0.024, 0.024, 40),
                         rng.uniform(1e-3, 0.019, 40)])
    ids = np.arange(1, 41, dtype=np.int64)
    one = _fluctuation()
    state1 = np.zeros((40, 4))
    two = [_fluctuation(), _fluctuation()]
    # Rank split and order differ: grains 0, 2, 4, ... on one rank, reversed.
    parts = [np.arange(0, 40, 2)[::-1], np.arange(1, 40, 2)]
    states2 = [np.zeros((len(p), 4)) for p in parts]
    for index in range(5):
        u1 = one.advance(x, ids, state1, index)
        for r, p in enumerate(parts):
            u2 = two[r].advance(x[p], ids[p], states2[r], index)
            assert np.array_equal(u2, u1[p])
            assert np.array_equal(states2[r], state1[p])
    # The state is the normalised fluctuation, stamped with the refresh.
    assert np.all(state1[:, 3] == 5.0) and np.all(np.isfinite(state1))


def test_centre_beyond_the_bed_sees_no_fluctuation_into_it() -> None:
    fl = _fluctuation()
    x = np.array([[0.5, 0.0, -1e-4]] * 50)
    state = np.zeros((50, 4))
    ids = np.arange(50, dtype=np.int64)
    for index in range(3):
        u = fl.advance(x, ids, state, index)
        assert np.all(u[:, 2] >= 0.0)


def test_the_default_case_runs_well_mixed_and_accepts_none() -> None:
    assert load_case(CASE).dem.turbulence == "well-mixed"
    assert load_case(CASE, ["dem.turbulence=none"]).dem.turbulence == "none"
