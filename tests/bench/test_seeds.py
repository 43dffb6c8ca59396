"""coupler.bench.seeds and the goals table of ``make bench`` (no solver, no timing)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from coupler import pipeline
from coupler.bench.run import goals
from coupler.bench.seeds import quartz_projection
from coupler.case.config import case_to_toml, load_case

ROOT = Path(__file__).resolve().parents[2]


def _run(tmp_path: Path, summary: dict[str, float] | None) -> Path:
    run = tmp_path / "run"
    (run / "dem").mkdir(parents=True)
    # Dry contacts at e = 0.5: the restitution of SOLVER-NOTES' contact-time table (the
    # default's wet rebounds run their contacts at e_dry = 0.9, a 3 % shorter contact).
    case = load_case(ROOT / "cases" / "mishra2016.toml", ["dem.restitution=dry"])
    (run / "case.toml").write_text(case_to_toml(case))
    if summary is not None:
        (run / "dem" / "summary.json").write_text(json.dumps(summary))
    return run


def test_quartz_projection_uses_the_quartz_contact_time(tmp_path: Path) -> None:
    run = _run(tmp_path, {"simulated_s": 12.0, "dt_s": 3.8e-6, "steps": 3.16e6,
                          "steps_per_s": 4000.0})
    q = quartz_projection(run)
    # SOLVER-NOTES' contact-time table: 2.9 us for 0.74 mm quartz grains; dt = T/30.
    assert q["dt_quartz_s"] == pytest.approx(2.9e-6 / 30.0, rel=0.02)
    assert q["quartz_steps"] == pytest.approx(12.0 / q["dt_quartz_s"])
    assert q["quartz_wall_np1_s"] == pytest.approx(q["quartz_steps"] / 4000.0)
    assert q["quartz_wall_np32_ideal_s"] == pytest.approx(q["quartz_wall_np1_s"] / 32.0)


def test_quartz_projection_needs_a_finished_dem(tmp_path: Path) -> None:
    with pytest.raises(pipeline.RunError, match="no finished DEM"):
        quartz_projection(_run(tmp_path, None))


def test_goals_read_the_sections_and_project_the_ensemble() -> None:
    everything = {
        "dem": [{"scene": "flowing", "mode": "ratios", "production_over_bare": 1.6,
                 "production_floor_over_bare": 1.2},
                {"scene": "seeds", "two_seeds_over_one": 1.1}],
        "post": [{"total_s": 1.5}],
        "pipeline": [{"stage": "geometry", "wall_s": 1.0}, {"stage": "flow", "wall_s": 59.0},
                     {"stage": "dem", "wall_s": 230.0}, {"stage": "post", "wall_s": 10.0},
                     {"stage": "total", "wall_s": 300.0},
                     {"stage": "quartz (projected, np = 1)", "quartz_wall_np1_s": 3.3e4}],
    }
    rows = {r["goal"][:2]: r for r in goals(everything)}
    assert rows["1 "]["value"] == 1.6 and rows["1 "]["met"] is False
    assert rows["1f"]["value"] == 1.2 and rows["1f"]["met"] is False
    assert rows["2 "]["value"] == 1.1 and rows["2 "]["met"] is True
    assert rows["3a"]["value"] == 300.0 and rows["3a"]["met"] is True
    # Upstream once, then two rounds of two seeds side by side.
    assert rows["3b"]["value"] == pytest.approx(60.0 + 2.0 * 240.0 * 1.1)
    assert rows["4 "]["met"] is True
    assert rows["5 "]["met"] is False
    only_post = {r["goal"][:2]: r for r in goals({"post": [{"total_s": 2.5}]})}
    assert only_post["4 "]["met"] is False
    assert only_post["1 "]["value"] is None and "not measured" in only_post["1 "]["how"]


def test_crossover_interpolates_in_log_grains() -> None:
    from coupler.bench.run import crossover

    # 0.8 at 100 grains, 1.2 at 10,000: 1 is half-way in log -> 1,000 grains
    assert crossover([(30.0, 0.6), (100.0, 0.8), (1e4, 1.2)]) == pytest.approx(1000.0)
    assert crossover([(100.0, 0.7), (1e3, 0.9)]) is None
    assert crossover([(100.0, 1.0), (1e3, 1.3)]) == pytest.approx(100.0)


def test_quartz_projection_takes_the_probes_rate(tmp_path: Path) -> None:
    run = _run(tmp_path, {"simulated_s": 12.0, "dt_s": 3.8e-6, "steps": 3.16e6,
                          "steps_per_s": 4000.0})
    q = quartz_projection(run, {"steps_per_s": 8000.0, "steps": 1.0e6, "wall_s": 125.0,
                                "simulated_s": 0.1})
    assert q["rate_from"] == "quartz probe" and q["default_steps_per_s"] == 4000.0
    assert q["quartz_wall_np1_s"] == pytest.approx(q["quartz_steps"] / 8000.0)
    assert quartz_projection(run)["quartz_wall_np1_s"] == pytest.approx(
        2.0 * q["quartz_wall_np1_s"])


@pytest.mark.liggghts
@pytest.mark.openfoam
@pytest.mark.gmsh
@pytest.mark.slow
def test_quartz_probe_runs_the_case_at_quartz_stiffness(tmp_path: Path) -> None:
    from coupler.bench.seeds import quartz_probe

    run = tmp_path / "run"
    pipeline.create_run(ROOT / "cases" / "smoke.toml", run, overrides=("channel.waves=1",))
    pipeline.run(run, stages=("geometry", "flow"))
    summary = quartz_probe(run, tmp_path / "probe", duration_s=0.001)
    case = pipeline.load_run_case(tmp_path / "probe")
    assert case.dem.grain_youngs_modulus_pa == case.grain.youngs_modulus_pa == 7.0e10
    # T/30 of the quartz contact (2.9 us, SOLVER-NOTES): about 10,400 steps in 1 ms.
    assert summary["dt_s"] == pytest.approx(2.9e-6 / 30.0, rel=0.02)
    assert summary["steps"] == pytest.approx(0.001 / summary["dt_s"], abs=1)
    assert summary["steps_per_s"] > 0 and summary["spinup_s"] == 0.0
    # the flow was reused, not recomputed
    assert (tmp_path / "probe" / "flow" / "field.npz").read_bytes() == (
        run / "flow" / "field.npz").read_bytes()
