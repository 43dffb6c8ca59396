"""The rough bed's rebounds against the hard-sphere law and its bump statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coupler.stages.dem.roughbed import (
    ROLLING_LIMIT,
    RoughBed,
    collide,
    collide_spin,
    flux_normals,
    max_tilt_sine,
    tilted_normals,
    uniforms,
)

D = 7.4e-4


def _rows(ids: list[int], mesh: int = 0) -> np.ndarray:
    """Wall-contact rows (15 columns) of grains touching mesh ``mesh``."""
    rows = np.zeros((len(ids), 15))
    rows[:, 12] = mesh
    rows[:, 14] = ids
    return rows


def _x(dx: float) -> np.ndarray:
    """One grain at ``dx`` along the bed."""
    return np.array([[dx, 0.0, 0.0]])


def _bed(e: float = 0.5, mu: float = 0.5, bump: float = D) -> RoughBed:
    return RoughBed(bump_m=bump, diameter=D, seed=7,
                    restitution=lambda vn: np.full(len(vn), e), friction=mu)


def test_largest_tilt_is_the_gap_between_two_bumps() -> None:
    assert max_tilt_sine(D, D) == pytest.approx(0.5)           # 30 degrees
    assert max_tilt_sine(1e-9, D) == pytest.approx(0.0, abs=1e-5)


def test_tilts_are_uniform_over_the_contact_area() -> None:
    u = uniforms(3, np.arange(100000), 11)
    n = tilted_normals(u[:, 0], u[:, 1], 0.5)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    sin_t = np.hypot(n[:, 0], n[:, 1])
    # P(sin <= x) = (x / sin_max)^2: the mean of sin is 2/3 sin_max, the median 0.5^0.5.
    assert sin_t.max() <= 0.5 + 1e-12
    assert sin_t.mean() == pytest.approx(2.0 / 3.0 * 0.5, rel=5e-3)
    assert np.median(sin_t) == pytest.approx(0.5 * math.sqrt(0.5), rel=5e-3)
    # Azimuth uniform: no mean horizontal direction.
    assert abs(n[:, 0].mean()) < 3e-3 and abs(n[:, 1].mean()) < 3e-3


def test_normals_face_the_velocity() -> None:
    u = uniforms(3, np.arange(1000), 2)
    v = np.tile([0.3, 0.0, 0.0], (1000, 1))
    n = tilted_normals(u[:, 0], u[:, 1], 0.5, v)
    assert np.all(n @ np.array([0.3, 0.0, 0.0]) <= 0.0)


def test_stream_depends_on_seed_id_and_index_only() -> None:
    a = uniforms(5, np.array([10, 20, 30]), 4)
    b = uniforms(5, np.array([30, 10]), 4)
    assert np.array_equal(a[[2, 0]], b)
    assert not np.array_equal(a, uniforms(6, np.array([10, 20, 30]), 4))
    assert not np.array_equal(a, uniforms(5, np.array([10, 20, 30]), 5))


def test_collide_on_a_flat_plane_is_the_hard_sphere_law() -> None:
    n = np.array([[0.0, 0.0, 1.0]] * 3)
    v = np.array([[0.0, 0.0, -0.2],        # normal: -e v
                  [0.3, 0.0, -0.1],        # sliding: loss mu (1 + e) |v_n|
                  [0.3, 0.0, -0.5]])       # sticking: the rolling limit 2/7
    out = collide(v, n, 0.5, 0.4)
    assert out[0] == pytest.approx([0.0, 0.0, 0.1])
    assert out[1] == pytest.approx([0.3 - 0.4 * 1.5 * 0.1, 0.0, 0.05])
    assert out[2] == pytest.approx([0.3 * (1 - ROLLING_LIMIT), 0.0, 0.25])


def test_collide_on_a_tilted_plane_reflects_about_its_normal() -> None:
    th = math.radians(20.0)
    n = np.array([[-math.sin(th), 0.0, math.cos(th)]])
    v = np.array([[0.3, 0.0, 0.0]])
    out = collide(v, n, 1.0, 0.0)[0]
    # Elastic and frictionless: the mirror image, speed kept, rising at 2 theta.
    assert np.linalg.norm(out) == pytest.approx(0.3)
    assert math.degrees(math.atan2(out[2], out[0])) == pytest.approx(40.0)


def test_a_landing_rebounds_from_a_bump_with_its_arrival_velocity() -> None:
    bed = _bed()
    ids = np.array([1, 2])
    x = np.zeros((2, 3))
    v_air = np.array([[0.25, 0.0, -0.10], [0.2, 0.0, 0.0]])
    # First seen 2 mm upstream (more than a bump diameter), in the water.
    upstream = np.array([[-2e-3, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert bed.update(_rows([]), ids, upstream, v_air, 0) is None
    v_flat = np.array([[0.20, 0.0, -0.01], [0.2, 0.0, 0.0]])
    assert bed.update(_rows([1]), ids, x, v_flat, 1) is None          # contact begins
    v_after = np.array([[0.19, 0.0, 0.04], [0.2, 0.0, 0.0]])
    out = bed.update(_rows([]), ids, x, v_after, 2)                   # contact ended
    assert out is not None and bed.landings == 1
    # The rebound of the arrival velocity from the bump drawn for (seed, id 1, sample 2).
    u = uniforms(7, np.array([1]), 2)
    n = tilted_normals(u[:, 0], u[:, 1], 0.5, v_air[:1])
    expected = collide(v_air[:1], n, 0.5, 0.5)[0]
    if expected[2] > 0:
        assert out[0] == pytest.approx(expected)
    else:
        assert out[0] == pytest.approx(v_after[0])  # it would head into the bed: kept
    assert out[1] == pytest.approx(v_after[1])      # untouched grain


def test_a_sliding_grain_meets_a_bump_every_bump_diameter() -> None:
    bed = _bed(bump=1e-3)
    ids = np.array([4])
    v = np.array([[0.3, 0.0, 0.0]])
    bed.update(_rows([4]), ids, np.zeros((1, 3)), v, 0)
    assert bed.update(_rows([4]), ids, np.array([[0.9e-3, 0, 0]]), v, 1) is None
    out = bed.update(_rows([4]), ids, np.array([[1.1e-3, 0, 0]]), v, 2)
    assert bed.bumps == 1 and out is not None
    assert out[0, 2] > 0.0 and out[0, 0] < 0.3   # kicked up, slowed
    # The contact's end after a bump is not a landing, and the next bump needs k again.
    assert bed.update(_rows([]), ids, np.array([[1.5e-3, 0, 0]]), out, 3) is None
    assert bed.landings == 0


def test_other_meshes_are_not_the_bed_and_state_round_trips() -> None:
    bed = _bed()
    ids = np.array([1])
    bed.update(_rows([]), ids, np.zeros((1, 3)), np.array([[0.2, 0, -0.1]]), 0)
    bed.update(_rows([1], mesh=1), ids, np.zeros((1, 3)), np.array([[0.2, 0, -0.1]]), 1)
    assert len(bed.open_ids) == 0
    bed.update(_rows([1]), ids, np.zeros((1, 3)), np.array([[0.2, 0, -0.05]]), 2)
    copy = _bed()
    copy.load_state(bed.state())
    assert np.array_equal(copy.open_ids, bed.open_ids)
    assert np.array_equal(copy.v_in, bed.v_in) and np.array_equal(copy.landing, bed.landing)
    a = bed.update(_rows([]), ids, np.zeros((1, 3)), np.array([[0.2, 0, 0.02]]), 3)
    b = copy.update(_rows([]), ids, np.zeros((1, 3)), np.array([[0.2, 0, 0.02]]), 3)
    assert (a is None and b is None) or np.array_equal(a, b)


def test_contacts_within_a_bump_diameter_of_the_last_bump_are_flat() -> None:
    bed = _bed(bump=1e-3)
    ids = np.array([5])
    down = np.array([[0.2, 0.0, -0.05]])
    up = np.array([[0.2, 0.0, 0.03]])
    at = _x(0.0)
    bed.update(_rows([]), ids, _x(-2e-3), down, 0)
    bed.update(_rows([5]), ids, at, down, 1)                 # lands on a bump ...
    assert bed.update(_rows([]), ids, at, up, 2) is not None  # ... and rebounds
    # A chattering contact 0.5 mm on: the flat contact's, nothing changes.
    bed.update(_rows([]), ids, _x(0.4e-3), down, 3)
    bed.update(_rows([5]), ids, _x(0.5e-3), down, 4)
    assert bed.update(_rows([]), ids, _x(0.6e-3), up, 5) is None
    assert bed.landings == 1


# -- with the spin (dem.bed_rebound = "spin") -------------------------------------------
R = 0.5 * D


def _about_contact(v: np.ndarray, w: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Angular momentum per mass about the contact point, ``r n x v + (2/5) r^2 w`` (every
    impulse of the rebound acts there, so the rebound keeps it)."""
    return np.cross(R * n, v) + 0.4 * R * R * w


def test_collide_spin_without_spin_is_the_translational_law() -> None:
    n = np.array([[0.0, 0.0, 1.0]] * 2)
    v = np.array([[0.3, 0.0, -0.1], [0.3, 0.0, -0.5]])
    out, _ = collide_spin(v, np.zeros_like(v), n, 0.5, 0.4, R)
    assert out == pytest.approx(collide(v, n, 0.5, 0.4))


def test_a_rolling_grain_keeps_its_speed_and_a_sticking_one_keeps_its_contact_momentum() -> None:
    n = np.array([[0.0, 0.0, 1.0]])
    # Rolling forwards along +x on the bed: omega_y = v/r, the contact point at rest.
    v = np.array([[0.2, 0.0, -0.1]])
    w = np.array([[0.0, 0.2 / R, 0.0]])
    out, w_out = collide_spin(v, w, n, 0.5, 0.5, R)
    assert out[0] == pytest.approx([0.2, 0.0, 0.05])      # no slip, no friction
    assert w_out[0] == pytest.approx(w[0])
    # Without the spin the same grain loses the rolling limit, 2/7 of its speed.
    assert collide(v, n, 0.5, 0.5)[0, 0] == pytest.approx(0.2 * (1.0 - ROLLING_LIMIT))
    # Spinning backwards, steep enough to stick: it leaves rolling (no slip), with the
    # angular momentum about the contact point it came with (Walton 1993):
    # v_t' = (5 v_t + 2 r omega) / 7 in the rolling sense.
    w_back = np.array([[0.0, -100.0, 0.0]])
    v_steep = np.array([[0.2, 0.0, -0.5]])
    out, w_out = collide_spin(v_steep, w_back, n, 0.5, 0.5, R)
    assert out[0, 0] == pytest.approx((5.0 * 0.2 + 2.0 * R * -100.0) / 7.0)
    contact = out + np.cross(w_out, -R * n)
    assert contact[0, :2] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert _about_contact(out, w_out, n)[0, 1] == pytest.approx(
        _about_contact(v_steep, w_back, n)[0, 1])


def test_on_a_tilted_bump_the_spin_keeps_more_of_the_speed_and_kicks_higher() -> None:
    th = math.radians(20.0)
    n = np.array([[-math.sin(th), 0.0, math.cos(th)]])
    v = np.array([[0.2, 0.0, -0.02]])
    w = np.array([[0.0, 0.2 / R, 0.0]])                       # rolling into the bump
    with_spin, w_out = collide_spin(v, w, n, 0.2, 0.5, R)
    without = collide(v, n, 0.2, 0.5)
    assert np.linalg.norm(with_spin) > np.linalg.norm(without)
    assert with_spin[0, 2] > without[0, 2] > 0.0
    # Sliding (mu (1 + e) |v_n| below 2/7 of the slip): the tangential impulse is Coulomb's.
    vn = float(v[0] @ n[0])
    slip = v + np.cross(w, -R * n)
    slip -= (slip @ n[0])[:, None] * n
    jt = min(0.5 * 1.2 * abs(vn), ROLLING_LIMIT * float(np.linalg.norm(slip)))
    assert np.linalg.norm((with_spin - v) - (-(1.2 * vn)) * n) == pytest.approx(jt, rel=1e-9)
    assert _about_contact(with_spin, w_out, n)[0, 1] == pytest.approx(
        _about_contact(v, w, n)[0, 1])


def test_the_spinning_bed_rebounds_landings_with_their_arrival_spin_and_round_trips() -> None:
    bed = RoughBed(bump_m=D, diameter=D, seed=7, restitution=lambda vn: np.full(len(vn), 0.5),
                   friction=0.5, spin=True)
    ids = np.array([1])
    v_air = np.array([[0.25, 0.0, -0.10]])
    w_air = np.array([[0.0, 300.0, 0.0]])
    with pytest.raises(ValueError, match="angular"):
        bed.update(_rows([]), ids, _x(-2e-3), v_air, 0)
    assert bed.update(_rows([]), ids, _x(-2e-3), v_air, 0, w_air) is None
    assert bed.omega_out is None
    v_flat, w_flat = np.array([[0.2, 0.0, -0.01]]), np.array([[0.0, 100.0, 0.0]])
    assert bed.update(_rows([1]), ids, _x(0.0), v_flat, 1, w_flat) is None
    copy = RoughBed(bump_m=D, diameter=D, seed=7, restitution=lambda vn: np.full(len(vn), 0.5),
                    friction=0.5, spin=True)
    copy.load_state(bed.state())
    after = np.array([[0.19, 0.0, 0.04]])
    out = bed.update(_rows([]), ids, _x(0.0), after, 2, w_flat)
    u = uniforms(7, ids, 2)
    n = tilted_normals(u[:, 0], u[:, 1], 0.5, v_air)
    expected, w_expected = collide_spin(v_air, w_air, n, 0.5, 0.5, R)
    if expected[0, 2] > 0:
        assert out is not None and bed.omega_out is not None
        assert out[0] == pytest.approx(expected[0])
        assert bed.omega_out[0] == pytest.approx(w_expected[0])
    again = copy.update(_rows([]), ids, _x(0.0), after, 2, w_flat)
    assert (out is None and again is None) or np.array_equal(out, again)


# -- normals weighted by the arrival flux (dem.bump_normals = "flux") -------------------
def _flux_mean(u_hat: np.ndarray, sin_max: float) -> np.ndarray:
    """Mean normal on the cap theta <= theta_max under the density max(0, -n . u) dA,
    by quadrature on a (theta, phi) grid (dA = sin(theta) dtheta dphi)."""
    th = np.linspace(0.0, math.asin(sin_max), 801)
    ph = np.linspace(0.0, 2.0 * math.pi, 1601)
    t, f = np.meshgrid(0.5 * (th[1:] + th[:-1]), 0.5 * (ph[1:] + ph[:-1]), indexing="ij")
    n = np.stack([np.sin(t) * np.cos(f), np.sin(t) * np.sin(f), np.cos(t)], axis=-1)
    w = np.maximum(-(n @ u_hat), 0.0) * np.sin(t)
    return (n * w[..., None]).sum(axis=(0, 1)) / w.sum()


def test_flux_normals_of_a_vertical_arrival_are_the_area_law() -> None:
    ids = np.arange(5000)
    v = np.tile([0.0, 0.0, -0.2], (len(ids), 1))
    u = uniforms(9, ids, 3)
    assert np.array_equal(flux_normals(9, ids, 3, 0.4, v), tilted_normals(u[:, 0], u[:, 1], 0.4, v))


@pytest.mark.parametrize("angle_deg", [10.0, 45.0, 0.0])
def test_flux_normals_follow_the_flux_through_each_face(angle_deg: float) -> None:
    a = math.radians(angle_deg)
    u_hat = np.array([math.cos(a), 0.0, -math.sin(a)])
    ids = np.arange(100000)
    n = flux_normals(11, ids, 7, 0.4, np.tile(0.25 * u_hat, (len(ids), 1)))
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.hypot(n[:, 0], n[:, 1]).max() <= 0.4 + 1e-12
    # Every normal faces the grain, and the mean is the flux-weighted one.
    assert np.all(n @ u_hat < 0.0)
    assert n.mean(axis=0) == pytest.approx(_flux_mean(u_hat, 0.4), abs=2e-3)
    # Faces tilted towards the grain are met more often than under the area law.
    area = tilted_normals(*uniforms(11, ids, 7)[:, :2].T, 0.4, np.tile(u_hat, (len(ids), 1)))
    assert n[:, 0].mean() < area[:, 0].mean() - 0.01
