"""The Wiberg-Smith lift against its formula, and the track record of hops."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from small_flume import small_case, write_upstream

from coupler.case.hydraulics import uniform_flow
from coupler.stages.dem.drag import DragCoupling
from coupler.stages.dem.tracks import HEADER, TrackRecorder

STRAIGHT = ("channel.meander_angle_deg=0", "flow.near_bed_profile='rough-log'",
            "flow.secondary_flow='none'", "dem.lift='wiberg-smith'")


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    case = small_case(*STRAIGHT)
    run = write_upstream(case, tmp_path_factory.mktemp("lift") / "run")
    return case, run


def _log_law(z: np.ndarray, case) -> np.ndarray:
    """u(z) = (u*/kappa) ln(z/z0), z0 = h exp(-(1 + kappa/sqrt(Cf))), 0 below z0."""
    hyd = uniform_flow(case)
    kappa = case.flow.kappa
    ustar = math.sqrt(hyd.cf) * hyd.velocity_m_s
    z0 = hyd.depth_m * math.exp(-(1.0 + kappa / math.sqrt(hyd.cf)))
    return np.where(z > z0, ustar / kappa * np.log(np.maximum(z, z0) / z0), 0.0)


@pytest.mark.parametrize("form", ["wiberg-smith", "fluid-shear"])
def test_lift_is_the_wiberg_smith_formula_in_the_rough_log_profile(straight: tuple,
                                                                   form: str) -> None:
    case, run = straight
    case = case.replace(dem=dataclasses.replace(case.dem, lift=form))
    d = case.grain.diameter_m
    rho, cl = case.water.density_kg_m3, case.dem.lift_coefficient
    factor = 0.5 * rho * cl * math.pi * d * d / 4.0
    drag = DragCoupling(case, str(run / "flow"), 1.0, lift_factor=factor)
    s = case.channel.entry_length_m + 0.05
    slope = case.channel.slope
    # Centres resting on the bed, one and 2.5 diameters above it; at rest and moving.
    zeta = np.array([0.5 * d, 1.5 * d, 3.0 * d, 0.5 * d])
    vx = np.array([0.0, 0.0, 0.0, 0.1])
    x = np.column_stack([np.full(4, s), np.zeros(4), zeta - slope * s])
    v = np.column_stack([vx, np.zeros(4), np.zeros(4)])
    got = drag.lift(x, v)
    # Wiberg and Smith's velocities are relative to the grain; fluid-shear's the fluid's.
    rel = vx if form == "wiberg-smith" else 0.0 * vx
    top = _log_law(zeta + 0.5 * d, case) - rel
    bottom = _log_law(zeta - 0.5 * d, case) - rel
    expected = factor * (top**2 - bottom**2)
    assert got[:, :2] == pytest.approx(np.zeros((4, 2)))
    # The sampler's along-channel speed is the depth average times the profile factor.
    assert got[:, 2] == pytest.approx(expected, rel=2e-3)
    # A grain on the bed feels about its submerged weight at C_L = 0.2 (Shields 3x critical).
    weight = (case.grain.density_kg_m3 - rho) * 9.81 * math.pi * d**3 / 6.0
    assert 0.05 < got[0, 2] / weight < 5.0
    # Lift falls off with height; a grain moving with the flow feels less (relative) or
    # the same (the fluid's velocities).
    assert got[0, 2] > got[1, 2] > got[2, 2] > 0.0
    if form == "wiberg-smith":
        assert got[3, 2] < got[0, 2]
    else:
        assert got[3, 2] == got[0, 2]


def test_a_bed_of_bumps_moves_the_zero_plane_up(straight: tuple) -> None:
    case, run = straight
    k = 1e-3
    rough = case.replace(dem=dataclasses.replace(case.dem, bed_roughness="stochastic",
                                                 bed_roughness_m=k))
    flat = DragCoupling(case, str(run / "flow"), 1.0)
    bumps = DragCoupling(rough, str(run / "flow"), 1.0)
    s = case.channel.entry_length_m + 0.05
    x = np.array([[s, 0.0, 1e-3 - case.channel.slope * s]])
    assert bumps.zero_plane_m == pytest.approx(0.3 * k)
    raised = x + np.array([0.0, 0.0, 0.3 * k])
    assert bumps.fluid_velocity(x) == pytest.approx(flat.fluid_velocity(raised))
    assert bumps.fluid_velocity(x)[0, 0] > flat.fluid_velocity(x)[0, 0]


def test_no_lift_without_the_key(straight: tuple) -> None:
    case, run = straight
    drag = DragCoupling(case, str(run / "flow"), 1.0)
    assert not drag.lift(np.tile([0.05, 0.0, 0.001], (2, 1)), np.zeros((2, 3))).any()


class _Inverse:
    def to_sn_tangent(self, x: np.ndarray) -> tuple:
        n = len(x)
        return x[:, 0], x[:, 1], np.ones(n), np.zeros(n)


class _Sampler:
    inverse = _Inverse()
    slope = 0.0


def test_tracks_write_contact_changes_and_airborne_rows(tmp_path: Path) -> None:
    r = 5e-4
    rec = TrackRecorder(tmp_path / "tracks.csv", stride=2, interval_steps=10,
                        sampler=_Sampler(), radius=r)  # type: ignore[arg-type]
    ids = np.array([1, 2, 4])
    v = np.tile([0.2, 0.0, 0.0], (3, 1))
    on_bed = np.array([[0.0, 0.0, r]] * 3)
    # Grain 2 slides (rows only at changes), grain 4 takes off at step 3 and lands at 25.
    for step in range(1, 31):
        x = on_bed.copy()
        x[:, 0] = 0.01 * step
        bed = [2, 4]
        if 3 <= step < 25:
            x[2, 2] = r + 1e-4 * (step - 2)
            bed = [2]
        rec.update(step, step * 1e-3, ids, x, v, np.array(bed))
    rec.close()
    t = pd.read_csv(tmp_path / "tracks.csv")
    assert (tmp_path / "tracks.csv").read_text().startswith(HEADER)
    assert set(t["id"]) == {2, 4}                 # grain 1 is not tracked
    assert t[t["id"] == 2]["bed"].tolist() == [1]  # first sample only
    g4 = t[t["id"] == 4]
    # First sample, take-off, every 10th step while off the bed, landing.
    assert g4["t"].round(6).tolist() == [0.001, 0.003, 0.010, 0.020, 0.025]
    assert g4["bed"].tolist() == [1, 0, 0, 0, 1]
    assert g4["gap"].iloc[3] == pytest.approx(1e-4 * 18, rel=1e-4)
    assert g4["us"].tolist() == pytest.approx([0.2] * 5)


def test_tracks_resume_cuts_back_and_keeps_flags(tmp_path: Path) -> None:
    path = tmp_path / "tracks.csv"
    rec = TrackRecorder(path, 1, 5, _Sampler(), 5e-4)  # type: ignore[arg-type]
    x = np.array([[0.0, 0.0, 5e-4]])
    v = np.array([[0.1, 0.0, 0.0]])
    rec.update(1, 0.001, np.array([3]), x, v, np.array([3]))
    state = rec.state()
    rec.update(2, 0.002, np.array([3]), x + np.array([0.0, 0.0, 1e-3]), v, np.array([], np.int64))
    rec.close()
    assert len(pd.read_csv(path)) == 2
    again = TrackRecorder(path, 1, 5, _Sampler(), 5e-4,  # type: ignore[arg-type]
                          truncate_to=int(state["tracks_bytes"]))
    again.load_state(state["tracks_ids"], state["tracks_flags"])
    again.update(2, 0.002, np.array([3]), x + np.array([0.0, 0.0, 1e-3]), v, np.array([], np.int64))
    again.close()
    t = pd.read_csv(path)
    assert t["bed"].tolist() == [1, 0] and t["t"].tolist() == [0.001, 0.002]
