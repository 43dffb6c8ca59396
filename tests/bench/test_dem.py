"""The DEM benchmark on real LIGGGHTS: its modes run, and its drag-overhead control is valid."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from coupler.bench import dem as dem_bench


@pytest.mark.liggghts
@pytest.mark.openfoam
@pytest.mark.gmsh
@pytest.mark.slow
def test_bench_modes_and_zero_drag_control(tmp_path: Path) -> None:
    rows = dem_bench.bench_dem(tmp_path, grains=dem_bench.GRAINS, measure_steps=3000, repeats=1,
                               scenes=("packed",))
    by_mode = {r["mode"]: r for r in rows if r["scene"] == "packed"}
    assert set(by_mode) == {*dem_bench.MODES, "ratios"}
    for mode in dem_bench.MODES:
        r = by_mode[mode]
        assert r["steps"] == 3000
        assert r["grains"] == dem_bench.GRAINS
        assert r["wall_s"] > 0 and r["particle_steps_per_s"] > 0
    # The overhead's control: the drag's whole machinery with a zero factor leaves the
    # motion bit-identical to the bare run; the real factor moves the grains.
    assert by_mode["drag_zero"]["state"] == by_mode["bare"]["state"]
    assert by_mode["bare_chunked"]["state"] == by_mode["bare"]["state"]
    assert by_mode["drag"]["state"] != by_mode["bare"]["state"]
    assert by_mode["drag_static"]["state"] != by_mode["bare"]["state"]
    assert by_mode["drag_recording"]["state"] == by_mode["drag"]["state"]
    # The production loop's control: coupling and recording on the bare trajectories.
    assert by_mode["drag_zero_recording"]["state"] == by_mode["bare"]["state"]
    # LIGGGHTS' own part of it (no Python sample) on the same trajectories too.
    assert by_mode["floor"]["state"] == by_mode["bare"]["state"]
    ratios = by_mode["ratios"]
    assert ratios["floor_same_trajectory"] is True
    assert ratios["production_floor_over_bare"] == pytest.approx(
        by_mode["floor"]["wall_s"] / by_mode["bare"]["wall_s"])
    assert ratios["drag_zero_same_trajectory"] is True
    assert ratios["production_same_trajectory"] is True
    assert ratios["production_over_bare"] == pytest.approx(
        by_mode["drag_zero_recording"]["wall_s"] / by_mode["bare"]["wall_s"])
    for key in ("drag_overhead", "drag_overhead_physics", "recording_cost", "chunking_cost"):
        assert math.isfinite(ratios[key]) and ratios[key] > 0
    # Only the recording modes and the floor read the wall contacts (the grains are
    # still settling onto the bed here, so the counts themselves are near zero).
    for mode in dem_bench.MODES:
        rows_per_sample = by_mode[mode]["contact_rows"]
        reads = mode.endswith("_recording") or mode == "floor"
        assert (rows_per_sample is None) == (not reads)
