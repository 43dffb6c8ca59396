"""compare-flow's table and numbers against synthetic flows with known near-bed angles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from small_flume import small_case

from coupler.bench.synthetic import synthetic_field
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.cli.dispatch import main
from coupler.contracts.field import write_field
from coupler.flowcompare import COLUMNS, grain_heights, near_bed_table, summarize
from coupler.stages.flow.sampler import load_sampler

U0, V0 = 0.5, 0.1


def _straight(*extra: str):
    return small_case("channel.meander_angle_deg=0", "flow.secondary_flow='none'", *extra)


def _field(case, tmp: Path, name: str, model: str | None = None) -> Path:
    def vel(s: np.ndarray, n: np.ndarray, z: np.ndarray) -> np.ndarray:
        h = uniform_flow(case).depth_m
        xi = z / h
        # Along x everywhere; across, an antisymmetric profile whose depth average is 0.
        return np.column_stack([np.full_like(s, U0), V0 * (1.0 - 2.0 * xi), 0.0 * z])

    write_field(tmp / name, synthetic_field(case, vel, lambda s, n, z: 0.0 * s, model=model))
    return tmp / name


def test_a_flow_against_itself_differs_by_nothing(tmp_path: Path) -> None:
    case = _straight()
    flow = _field(case, tmp_path, "flow")
    sampler = load_sampler(case, flow)
    table = near_bed_table(case, sampler, sampler)
    assert list(table.columns) == list(COLUMNS)
    assert len(table) == 3 * len(grain_heights(case)) * table["s_m"].nunique()
    summary = summarize(table, Centerline(case.channel).bed_apexes(), case.mesh.cell_length_m)
    assert summary["deviation_rms_deg"] == 0.0
    assert summary["near_bed_speed_rel_rms"] == 0.0


def test_the_reference_angles_are_the_field_s(tmp_path: Path) -> None:
    case = _straight()
    model = load_sampler(case, _field(case, tmp_path, "flow"), secondary=False)
    ref_case = _straight("flow.model='rans3d'", "mesh.layers_3d=10")
    ref = load_sampler(ref_case, _field(ref_case, tmp_path, "ref", model="rans3d"))
    table = near_bed_table(case, model, ref)
    h = ref.depth
    xi1 = 0.5 / 10  # the first layer's centre: the wall law keeps its direction below it
    for z, g in table.groupby("z_m"):
        xi = max(z / h, xi1)
        expected = math.degrees(math.atan2(V0 * (1.0 - 2.0 * xi), U0))
        assert g["angle_ref_deg"].to_numpy() == pytest.approx(expected, abs=1e-6)
    # The depth-averaged model has no cross flow at all: its deviation is 0 everywhere.
    assert np.abs(table["angle_model_deg"]).max() < 1e-9
    summary = summarize(table, np.array([]), case.mesh.cell_length_m)
    rms = math.sqrt(float(np.mean(table["angle_ref_deg"] ** 2)))
    assert summary["deviation_rms_deg"] == pytest.approx(rms, rel=1e-12)
    assert summary["apex_deviation_model_deg"] is None


def test_bad_options_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["compare-flow", str(tmp_path), "--layers", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--layers" in err[0] and "[20, 200]" in err[0]
    assert main(["compare-flow", str(tmp_path), "--reference", "lbm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rans3d" in err[0]
    assert main(["compare-flow", str(tmp_path)]) == 2
    assert "no finished flow" in capsys.readouterr().err
