"""`coupler verify saltation`: its inputs, its hop measurement and the check on the real DEM."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from coupler.adapters import liggghts
from coupler.bench.synthetic import write_synthetic_upstream
from coupler.case.hydraulics import uniform_flow
from coupler.stages.dem.worker import run_dem
from coupler.verification.registry import resolve_inputs
from coupler.verification.saltation_checks import DEFAULTS, measure, saltation, saltation_case

SHORT = {"duration": 1.2, "length": 0.3, "develop_m": 0.1, "feed": 1.0e-6}


@pytest.mark.parametrize(("key", "value", "message"), [
    ("slope", -0.01, "slope"), ("lift_coefficient", 3.0, "lift_coefficient"),
    ("develop_m", 0.7, "develop_m"), ("nonsense", 1.0, "unknown"),
    ("relative_lift", 0.5, "relative_lift"), ("spin_rebound", 2.0, "spin_rebound"),
    ("added_mass", 1.5, "added_mass"), ("flux_normals", -1.0, "flux_normals"),
])
def test_bad_inputs_are_refused_by_name(key: str, value: float, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        saltation({key: value})


def test_the_case_is_straight_free_and_saltating() -> None:
    case = saltation_case(resolve_inputs({}, DEFAULTS))
    assert case.channel.meander_angle_deg == 0.0 and case.dem.mode == "free"
    assert case.dem.lift == "fluid-shear" and case.dem.bed_roughness == "stochastic"
    assert saltation_case(resolve_inputs({"relative_lift": 1.0}, DEFAULTS)).dem.lift == (
        "wiberg-smith")
    assert case.flow.near_bed_profile == "rough-log" and case.dem.track_stride == 1
    spun = saltation_case(resolve_inputs({"spin_rebound": 1.0, "added_mass": 0.5}, DEFAULTS))
    assert spun.dem.bed_rebound == "spin" and spun.dem.added_mass_coefficient == 0.5
    assert case.dem.bump_normals == "area" and saltation_case(resolve_inputs(
        {"flux_normals": 1.0}, DEFAULTS)).dem.bump_normals == "flux"
    # The default case's transport stage: Shields 0.098 over 0.03.
    assert uniform_flow(case).shields == pytest.approx(0.098, abs=0.002)


def _independent_hops(tracks: pd.DataFrame, d: float, s0: float, s1: float) -> np.ndarray:
    """(duration, length, height) of each hop, by a plain loop over each grain's rows."""
    out = []
    for _, g in tracks.sort_values(["id", "t"], kind="stable").groupby("id"):
        bed, t, s, gap = (g[c].to_numpy() for c in ("bed", "t", "s", "gap"))
        start = None
        for k in range(1, len(g)):
            if bed[k - 1] == 1 and bed[k] == 0:
                start = k
            elif bed[k] == 1 and bed[k - 1] == 0 and start is not None:
                height = gap[start:k + 1].max()
                if height >= 0.1 * d and s[start] >= s0 and s[k] <= s1:
                    out.append((t[k] - t[start], s[k] - s[start], height))
                start = None
    return np.array(out).reshape(-1, 3)


@pytest.mark.liggghts
def test_hops_of_a_real_run_match_an_independent_count(tmp_path: Path) -> None:
    if not liggghts.library_available():
        pytest.skip("libliggghts.so.3 not found")
    p = resolve_inputs(SHORT, DEFAULTS)
    case = saltation_case(p)
    run = write_synthetic_upstream(case, tmp_path / "run")
    summary = run_dem(case, run, run / "dem")
    assert summary["rough_landings"] > 0 and summary["track_rows"] > 0
    got = measure(case, run / "dem", p["develop_m"])
    d = case.grain.diameter_m
    s0 = case.channel.entry_length_m + p["develop_m"]
    s1 = case.channel.entry_length_m + case.channel.wavelength_m
    ref = _independent_hops(pd.read_csv(run / "dem" / "tracks.csv"), d, s0, s1)
    hs = got["summary"]
    assert hs["count"] == len(ref) > 0
    assert hs["mean_height_m"] == pytest.approx(ref[:, 2].mean(), rel=1e-9)
    assert hs["mean_length_m"] == pytest.approx(ref[:, 1].mean(), rel=1e-9)
    assert hs["mean_speed_m_s"] == pytest.approx(ref[:, 1].sum() / ref[:, 0].sum(), rel=1e-9)
    # The grains no longer move at one speed (the smooth bed's sliding grains did).
    assert got["spread"]["grain_speed_cv"] > 0.05


@pytest.mark.liggghts
def test_the_check_compares_with_the_sklar_dietrich_fits() -> None:
    if not liggghts.library_available():
        pytest.skip("libliggghts.so.3 not found")
    result = saltation(SHORT)
    q = {x.name: x for x in result.quantities}
    assert set(q) == {"hop_height_m", "hop_length_m", "hop_speed_m_s"}
    t = result.inputs["transport_stage"] - 1.0
    d, rgd = 7.4e-4, math.sqrt(1.65 * 9.81 * 7.4e-4)
    assert q["hop_height_m"].expected == pytest.approx(1.44 * t**0.5 * d, rel=1e-3)
    assert q["hop_length_m"].expected == pytest.approx(8.0 * t**0.88 * d, rel=1e-3)
    assert q["hop_speed_m_s"].expected == pytest.approx(1.56 * t**0.56 * rgd, rel=1e-3)
    assert all(x.tolerance == 0.3 for x in result.quantities)
    assert result.inputs["hops"] >= 0 and result.inputs["grain_speed_cv"] > 0
