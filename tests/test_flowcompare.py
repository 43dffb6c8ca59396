"""compare-flow's table and numbers against synthetic flows with known near-bed angles."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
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
    assert main(["compare-flow", str(tmp_path), "--lid", "flat"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--lid" in err[0] and "shallow-water | solved-depth" in err[0]
    assert main(["compare-flow", str(tmp_path), "--cells-across", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--cells-across" in err[0] and "[4, 400]" in err[0]
    assert main(["compare-flow", str(tmp_path)]) == 2
    assert "no finished flow" in capsys.readouterr().err


@pytest.mark.openfoam
@pytest.mark.gmsh
@pytest.mark.slow
def test_compare_flow_on_a_real_run_is_cached(tmp_path: Path) -> None:
    from coupler import pipeline
    from coupler.adapters import gmsh as gmsh_adapter
    from coupler.adapters import openfoam
    from coupler.flowcompare import compare_flow
    from coupler.resources import cases_dir

    if not (openfoam.available() and gmsh_adapter.GMSH_AVAILABLE):
        pytest.skip("OpenFOAM or gmsh missing")
    run = tmp_path / "run"
    pipeline.create_run(cases_dir() / "mishra2016.toml", run, overrides=(
        "channel.waves=1", "channel.entry_length_m=0.05",
        "channel.exit_length_m=0.05", "mesh.cell_length_m=0.01", "mesh.cells_across=6",
        "flow.model='depth-averaged'"))
    pipeline.run(run, stages=("geometry", "flow"))
    quick = ("flow.max_depth_iterations=2", "flow.tolerance=1e-4")
    first = compare_flow(run, layers=20, cells_across=6, reference_overrides=quick)
    # The reference's default set-up: under the shallow-water surface, with the
    # Manning-Strickler roughness of the run's n.
    assert (first["lid"], first["banks"], first["ks"]) == (
        "shallow-water", "no-slip", "manning-strickler")
    ref_flow = json.loads((run / "compare-flow" / "reference" / "flow" / "summary.json")
                          .read_text())
    assert ref_flow["lid_3d"] == "shallow-water" and ref_flow["ks_3d"] == "manning-strickler"
    table = pd.read_csv(run / "compare-flow" / "near_bed.csv")
    assert list(table.columns) == list(COLUMNS) and len(table) == first["points"]
    # Both flows turn the near-bed flow inwards at the apex: the same sign of deviation.
    assert first["apex_deviation_ref_deg"] > 0 and first["apex_deviation_model_deg"] > 0
    assert math.isfinite(first["near_bed_speed_rel_rms"]) and first["near_bed_speed_rel_rms"] > 0
    assert (run / "compare-flow" / "near_bed.png").stat().st_size > 0
    # A second call reruns no solver: the reference is up to date.
    stamp = (run / "compare-flow" / "reference" / "flow").stat().st_mtime_ns
    again = compare_flow(run, layers=20, cells_across=6, reference_overrides=quick)
    assert again["deviation_rms_deg"] == first["deviation_rms_deg"]
    assert (run / "compare-flow" / "reference" / "flow").stat().st_mtime_ns == stamp
