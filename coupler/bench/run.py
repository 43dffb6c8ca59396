"""``make bench``: speed against error, printed as tables (never asserted in tests).

Sections (each can be chosen with ``python -m coupler.bench SECTION ...``):

* ``sampler``  -- flow sampler cost per 10^5 points
* ``post``     -- parse and post-process 10^6 impacts
* ``flow``     -- each flow model at three mesh sizes, error against the finest
* ``dem``      -- DEM particle-steps per second, drag-coupling and impact-recording
  overhead ratios, and two seeds on two cores against one seed on one
* ``levers``   -- cheap LIGGGHTS settings (skin, neighbour checks, sorting, bins, the
  wall triangle count) on the production loop, with LIGGGHTS' own time split
* ``walls``    -- DEM time per step against the wall triangle count: today's 5 mm
  stations and ``mesh.wall_sag_over_d`` = 0.03 and 0.1 on the flowing scene
* ``wall-answer`` -- the default case's answer (4 seeds) in walls at
  ``mesh.wall_sag_over_d`` = 0.03 and 0.1 against today's, in the seed noise
* ``physics``  -- the DEM's cost with well-mixed turbulence and wet collisions, as a
  ratio to the same run without them
* ``study``    -- the standard speed/error study on a short flume
* ``pipeline`` -- the default case end to end, wall time per stage, and what it
  would cost at quartz stiffness (projected)
* ``scaling``  -- strong scaling of the flow stage, np = 1 against np = 2
* ``reference`` -- compare-flow's 3-D reference on the default meander beside the
  default run's shallow-water stage (issue 22: under 30 minutes)

After the sections, a ``goals`` table puts the five speed goals of the project
(docs/BENCHMARKS.md) next to what this run measured, with the load average.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from coupler.bench import dem, flow, physics, post, sampler, seeds, wall_answer
from coupler.contracts.field import read_field
from coupler.contracts.rundir import Run
from coupler.resources import cases_dir
from coupler.sweeps import standard_study

__all__ = ["main"]

CASES = cases_dir()
log = logging.getLogger(__name__)


def _table(rows: list[dict[str, Any]], title: str) -> str:
    if not rows:
        return f"{title}: no rows"
    cols = list(dict.fromkeys(k for r in rows for k in r))

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    width = {c: max(len(c), *(len(fmt(r.get(c))) for r in rows)) for c in cols}
    lines = [title, "  ".join(c.ljust(width[c]) for c in cols),
             "  ".join("-" * width[c] for c in cols)]
    lines += ["  ".join(fmt(r.get(c)).ljust(width[c]) for c in cols) for r in rows]
    return "\n".join(lines)


def bench_sampler() -> list[dict[str, Any]]:
    return [sampler.bench_sampler()]


def bench_post() -> list[dict[str, Any]]:
    return [post.bench_post()]


def bench_flow(workdir: Path | None = None) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for name, fn in (("depth-averaged", flow.bench_depth_averaged),
                     ("rans3d", flow.bench_rans3d)):
        try:
            rows.extend(fn(None if workdir is None else workdir / name))
        except Exception as exc:  # one model failing must not hide the other's rows
            rows.append({"component": name, "error": f"{type(exc).__name__}: {exc}"})
    return rows


def bench_dem(workdir: Path | None = None) -> list[dict[str, Any]]:
    rows = list(dem.bench_dem(workdir))
    try:
        rows.extend(seeds.bench_seeds(workdir))
    except Exception as exc:  # the ratios above stand without it
        rows.append({"scene": "seeds", "error": f"{type(exc).__name__}: {exc}"})
    return rows


def bench_levers(workdir: Path | None = None) -> list[dict[str, Any]]:
    return dem.bench_levers(workdir)


def bench_walls(workdir: Path | None = None) -> list[dict[str, Any]]:
    return dem.bench_walls(workdir)


def bench_physics(workdir: Path | None = None) -> list[dict[str, Any]]:
    return physics.bench_physics(workdir)


def bench_wall_answer(workdir: Path | None = None) -> list[dict[str, Any]]:
    return wall_answer.bench_wall_answer(workdir)


def bench_study(workdir: Path | None = None) -> list[dict[str, Any]]:
    return list(standard_study(workdir))


def bench_pipeline(workdir: Path | None = None, case: Path = CASES / "mishra2016.toml"
                   ) -> list[dict[str, Any]]:
    """``make run`` of ``case`` end to end in a fresh directory: ``workdir/pipeline-run``
    (kept, to compare its records with another build's) or a temporary one."""
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="bench-run-") as tmp:
            return _pipeline_rows(case, Path(tmp) / "run")
    run = Path(workdir) / "pipeline-run"
    if run.exists():
        shutil.rmtree(run)
    return _pipeline_rows(case, run)


def _pipeline_rows(case: Path, run: Path) -> list[dict[str, Any]]:
    from coupler import pipeline

    t0 = time.perf_counter()
    pipeline.create_run(case, run)
    t_geom = time.perf_counter() - t0
    results = pipeline.run(run)
    rows = [{"stage": "geometry", "wall_s": t_geom}]
    rows += [{"stage": st, "wall_s": r["wall_s"]} for st, r in results.items()
             if st != "geometry"]
    rows.append({"stage": "total", "wall_s": sum(r["wall_s"] for r in rows)})
    try:
        probe = seeds.quartz_probe(run, run.parent / f"{run.name}-quartz-probe")
    except Exception as exc:  # the projection falls back on the default run's rate
        log.warning("quartz probe failed (%s): projecting from the default run", exc)
        probe = None
    rows.append({"stage": "quartz (projected, np = 1)",
                 **seeds.quartz_projection(run, probe)})
    return rows


def bench_reference(workdir: Path | None = None, case: Path = CASES / "mishra2016.toml",
                    overrides: tuple[str, ...] = (),
                    compare: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """compare-flow's 3-D reference on ``case`` beside the case's own flow stage.

    Runs the case's geometry and flow, then ``coupler compare-flow`` with its defaults
    (``compare`` overrides them), in ``workdir/reference-run`` (kept) or a temporary one.
    """
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="bench-reference-") as tmp:
            return _reference_rows(case, Path(tmp) / "run", overrides, compare or {})
    run = Path(workdir) / "reference-run"
    if run.exists():
        shutil.rmtree(run)
    return _reference_rows(case, run, overrides, compare or {})


def _reference_rows(case: Path, run: Path, overrides: tuple[str, ...],
                    compare: dict[str, Any]) -> list[dict[str, Any]]:
    from coupler import pipeline
    from coupler.flowcompare import compare_flow

    pipeline.create_run(case, run, overrides=overrides)
    flow_s = pipeline.run(run, stages=("geometry", "flow"))["flow"]["wall_s"]
    own = json.loads((run / "flow" / "summary.json").read_text(encoding="utf-8"))
    t0 = time.perf_counter()
    compare_flow(run, **compare)
    ref_s = time.perf_counter() - t0
    ref_dir = run / "compare-flow" / "reference" / "flow"
    ref = json.loads((ref_dir / "summary.json").read_text(encoding="utf-8"))
    lid = ref_dir / "lid" / "summary.json"
    lid_s = (json.loads(lid.read_text(encoding="utf-8"))["wall_s"] if lid.is_file()
             else None)
    return [
        {"flow": f"{own['model']} (the run's flow stage)", "cells": own.get("cells"),
         "wall_s": flow_s, "over_run_flow": 1.0},
        {"flow": "rans3d reference (compare-flow)", "cells": ref["cells"], "wall_s": ref_s,
         "over_run_flow": ref_s / flow_s, "lid_solve_s": lid_s,
         "under_30_min": ref_s < 1800.0},
    ]


SCALING_CASES: tuple[tuple[str, Path, tuple[str, ...]], ...] = (
    # The shallow-water default runs serially: the scaling row stays the rigid lid's.
    ("depth-averaged, default mesh", CASES / "mishra2016.toml",
     ("flow.model=depth-averaged",)),
    ("rans3d, one wave, coarse", CASES / "smoke.toml",
     ("channel.waves=1", "flow.model=rans3d", "dem.mode=free")),
)


def bench_scaling(workdir: Path | None = None) -> list[dict[str, Any]]:
    """Strong scaling, np = 1 against np = 2, of the flow (with its field error) and the DEM."""
    import os
    import resource

    import numpy as np
    from scipy.spatial import cKDTree

    from coupler import pipeline
    from coupler.stages.flow import run_flow

    root = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="bench-"))
    rows: list[dict[str, Any]] = []
    for label, case_path, overrides in SCALING_CASES:
        run = root / f"scaling-{len(rows) // 2}"
        case = pipeline.create_run(case_path, run, overrides=overrides)
        fields = {}
        walls = {}
        for nprocs in (1, 2):
            out = run / f"flow-np{nprocs}"
            load = os.getloadavg()[0]
            cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            summary = run_flow(case, Run(run).stage_dir("geometry"), out, nprocs=nprocs)
            walls[nprocs] = time.perf_counter() - t0
            cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            f = read_field(out)
            fields[nprocs] = (f["C"], f["U"])
            rows.append({"flow": label, "np": nprocs, "cells": len(fields[nprocs][0]),
                         "wall_s": walls[nprocs],
                         "cpu_s": cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime,
                         "iterations": summary.get("iterations"), "load_1min": load})
        # Cell centres of the reconstructed case differ by round-off: match them by
        # nearest neighbour, not by sorting.
        (c1, u1), (c2, u2) = fields[1], fields[2]
        _, j = cKDTree(c2).query(c1)
        u2 = u2[j]
        rows[-1]["ratio_np1_over_np2"] = walls[1] / walls[2]
        rows[-1]["max_dU_over_Umax"] = float(np.abs(u1 - u2).max() / np.abs(u1).max())
    rows.extend(_dem_scaling(root))
    return rows


CROSSOVER_FEEDS_M2_S: tuple[float, ...] = (1.06e-7, 1.06e-6, 3.2e-6, 1.06e-5)
"""Feeds of the one-wave smoke flume for the np = 1 / np = 2 crossover: 1x to 100x the
paper's feed, the flume prefilled (about 80 to 8,000 grains spread along it, as in a
production run at steady state; fed from empty, every grain would sit in the first
rank's slab and the second rank would idle)."""


def _dem_scaling(root: Path) -> list[dict[str, Any]]:
    """The DEM of a one-wave flume on 1 and 2 MPI ranks at several feeds, and the crossover.

    One row per feed and rank count (``grains`` present at the end), a ratio row per
    feed (``ratio_np1_over_np2`` > 1: two ranks pay) and a last row with
    ``crossover_grains``: where the ratio, interpolated linearly in log(grains),
    passes 1 (``None`` when it never does over the measured range).
    """
    import os

    from coupler import pipeline
    from coupler.adapters import liggghts
    from coupler.stages.dem.worker import run_dem

    if not liggghts.mpi_available():
        return [{"flow": "dem", "note": "no mpirun/mpi4py: DEM scaling not measured"}]
    rows: list[dict[str, Any]] = []
    points: list[tuple[float, float]] = []
    for k, feed in enumerate(CROSSOVER_FEEDS_M2_S):
        run = root / f"scaling-dem-{k}"
        case = pipeline.create_run(CASES / "smoke.toml", run, overrides=(
            "channel.waves=1", "dem.duration_s=0.1", f"dem.feed_rate_m2_s={feed!r}",
            "dem.checkpoint_interval_s=0.1", "dem.prefill=true", "dem.spinup_s=0"))
        pipeline.run(run, stages=("geometry", "flow"))
        walls = {}
        grains = 0
        for nprocs in (1, 2):
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            summary = run_dem(case, run, run / f"dem-np{nprocs}", nprocs=nprocs)
            walls[nprocs] = time.perf_counter() - t0
            grains = summary["present_count"]
            rows.append({"flow": "dem (smoke, 1 wave, prefilled, 0.1 s)", "feed_m2_s": feed,
                         "np": nprocs,
                         "grains": grains, "wall_s": walls[nprocs],
                         "steps": summary["steps"], "load_1min": load})
        ratio = walls[1] / walls[2]
        rows[-1]["ratio_np1_over_np2"] = ratio
        points.append((float(max(grains, 1)), ratio))
    rows.append({"flow": "dem crossover", "crossover_grains": crossover(points),
                 "ratios": " ".join(f"{g:.0f}:{r:.2f}" for g, r in points)})
    return rows


def crossover(points: list[tuple[float, float]]) -> float | None:
    """Grains at which ``np1/np2`` first passes 1, linear in log(grains) between points.

    Args:
        points: (grains, np1/np2 wall-time ratio), in the order measured (rising grains).

    Returns:
        The grain count, or ``None`` when no pair of neighbouring points brackets 1.
    """
    for (g0, r0), (g1, r1) in itertools.pairwise(points):
        if (r0 - 1.0) * (r1 - 1.0) <= 0 and r0 != r1:
            f = (1.0 - r0) / (r1 - r0)
            return math.exp(math.log(g0) + f * (math.log(g1) - math.log(g0)))
    return None


SECTIONS: dict[str, Callable[..., list[dict[str, Any]]]] = {
    "sampler": bench_sampler,
    "post": bench_post,
    "flow": bench_flow,
    "dem": bench_dem,
    "levers": bench_levers,
    "walls": bench_walls,
    "wall-answer": bench_wall_answer,
    "physics": bench_physics,
    "study": bench_study,
    "pipeline": bench_pipeline,
    "scaling": bench_scaling,
    "reference": bench_reference,
}


_WITH_WORKDIR = ("flow", "dem", "levers", "walls", "wall-answer", "physics", "study",
                 "scaling", "pipeline", "reference")


def _row(rows: list[dict[str, Any]] | None, **match: Any) -> dict[str, Any]:
    for r in rows or []:
        if all(r.get(k) == v for k, v in match.items()):
            return r
    return {}


def goals(everything: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """The five speed goals against what the sections of this run measured.

    A goal whose section did not run reads "not measured"; the ensemble's and the
    quartz run's times are projections from measured rows, and say so.
    """
    dem_r = _row(everything.get("dem"), scene="flowing", mode="ratios")
    seed_r = next((r for r in everything.get("dem", []) if "two_seeds_over_one" in r), {})
    post_r = _row(everything.get("post"))
    pipe = {r.get("stage"): r for r in everything.get("pipeline", [])}
    quartz = pipe.get("quartz (projected, np = 1)", {})
    total = pipe.get("total", {}).get("wall_s")
    ensemble = None
    if total is not None and seed_r.get("two_seeds_over_one") is not None:
        upstream = sum(pipe.get(st, {}).get("wall_s", 0.0) for st in ("geometry", "flow"))
        # 4 seeds on 2 cores: two rounds of two seeds side by side.
        ensemble = upstream + 2.0 * (total - upstream) * seed_r["two_seeds_over_one"]
    rows = [
        ("1 DEM production / bare (flowing scene)", dem_r.get("production_over_bare"), 1.15,
         "measured"),
        ("1f the same loop without Python / bare", dem_r.get("production_floor_over_bare"),
         1.15, "measured: LIGGGHTS' share of goal 1 (drag fixes, K-step runs, contact compute)"),
        ("2 two seeds on two cores / one seed", seed_r.get("two_seeds_over_one"), 1.15,
         "measured"),
        ("3a make run, one seed (s)", total, 300.0, "measured"),
        ("3b ensemble, 4 seeds, --jobs 2 (s)", ensemble, 600.0, "projected from 3a and goal 2"),
        ("4 post, 1e6 impacts (s)", post_r.get("total_s"), 2.0, "measured"),
        ("5 quartz reference, 12 s (s)", quartz.get("quartz_wall_np1_s"), 3600.0,
         f"projected from the {quartz.get('rate_from', 'default run')}'s steps/s"),
    ]
    load = os.getloadavg()
    return [{"goal": g, "value": v, "target": f"<= {lim:g}",
             "met": (None if v is None else bool(v <= lim)),
             "how": how if v is not None else "not measured (section not run)",
             "load_1_5_15": f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"}
            for g, v, lim, how in rows]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the chosen benchmark sections (default: all) and print their tables."""
    ap = argparse.ArgumentParser(prog="python -m coupler.bench", description=__doc__)
    ap.add_argument("sections", nargs="*", default=[], help=", ".join(SECTIONS))
    ap.add_argument("--json", type=Path, help="also write all rows to this JSON file")
    ap.add_argument("--workdir", type=Path,
                    help="keep the study and DEM benchmark runs here (reused next time)")
    args = ap.parse_args(list(argv) if argv is not None else None)
    logging.basicConfig(level=logging.WARNING)
    chosen = args.sections or list(SECTIONS)
    unknown = [s for s in chosen if s not in SECTIONS]
    if unknown:
        ap.error(f"unknown section {unknown[0]!r}; allowed: {', '.join(SECTIONS)}")
    everything: dict[str, Any] = {}
    for name in chosen:
        t0 = time.perf_counter()
        try:
            fn = SECTIONS[name]
            rows = fn(args.workdir) if name in _WITH_WORKDIR else fn()
        except Exception as exc:  # a benchmark failing must not hide the others
            rows = [{"component": name, "error": f"{type(exc).__name__}: {exc}"}]
        everything[name] = rows
        print(_table(rows, f"== {name} ({time.perf_counter() - t0:.0f} s) =="))
        print(flush=True)
    everything["goals"] = goals(everything)
    print(_table(everything["goals"], "== goals =="))
    if args.json:
        args.json.write_text(json.dumps(everything, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
