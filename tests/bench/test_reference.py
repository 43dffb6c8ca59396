"""The reference bench (coupler.bench.run.bench_reference): the two stages' times, measured."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from coupler.adapters import gmsh as gmsh_adapter
from coupler.adapters import openfoam
from coupler.bench.run import CASES, bench_reference


@pytest.mark.openfoam
@pytest.mark.gmsh
@pytest.mark.slow
def test_reference_bench_times_both_flows(tmp_path: Path) -> None:
    if not (openfoam.available() and gmsh_adapter.GMSH_AVAILABLE):
        pytest.skip("OpenFOAM or gmsh missing")
    rows = bench_reference(tmp_path, CASES / "smoke-sw.toml",
                           overrides=("mesh.cell_length_m=0.01",),
                           compare={"layers": 20, "cells_across": 6,
                                    "reference_overrides": ("flow.tolerance=1e-4",)})
    own, ref = rows
    run = tmp_path / "reference-run"
    flow = json.loads((run / "flow" / "summary.json").read_text())
    ref_flow = json.loads((run / "compare-flow" / "reference" / "flow" / "summary.json")
                          .read_text())
    assert own["cells"] == flow["cells"] and ref["cells"] == ref_flow["cells"] == 110 * 6 * 20
    # The times are the stages' own: the run's flow as its record has it, the reference's
    # including its lid's shallow-water solve.
    assert own["wall_s"] == pytest.approx(flow["wall_s"], rel=0.05)
    assert ref["wall_s"] >= ref_flow["wall_s"] > ref["lid_solve_s"] > 0
    assert ref["over_run_flow"] == pytest.approx(ref["wall_s"] / own["wall_s"])
    assert ref["under_30_min"] is (ref["wall_s"] < 1800.0)
