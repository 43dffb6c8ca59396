"""DEM speed benchmark: particle-steps per second and the cost of coupling and recording.

The same grains in the same walls are run with the production LIGGGHTS input
(``templates/liggghts/flume_*.in`` as :mod:`coupler.dem` fills them), the feed
replaced by one packed insertion of :data:`GRAINS` grains in the straight entry
reach, so that every variant starts from the identical state:

* ``bare``: the drag fixes (``couple/cfd``, ``couple/cfd/force/implicit``) removed,
  one ``run`` call;
* ``bare_chunked``: the same, in ``run`` calls of the coupling interval;
* ``drag_static``: the drag fixes on, ``uf`` and ``Ksl`` set once, one ``run`` call
  (what LIGGGHTS' implicit drag force itself costs);
* ``drag``: the mapped drag, ``uf`` and ``Ksl`` refreshed from the flow sampler
  every coupling interval (what the drag costs the DEM);
* ``drag_recording``: the production loop, ``run`` calls of the impact-sampling
  interval ``K`` with the wall-contact compute read and the impact detector
  updated after each, drag refreshed every coupling interval.

Ratios: ``drag_overhead = drag / bare`` (issue target <= 1.3),
``drag_force_only = drag_static / bare`` and
``recording_cost = drag_recording / drag``, from wall times and (``_cpu``) from CPU
times.  Each variant runs in its own child process
(:func:`coupler.liggghts.run_in_child`), one after the other, in :data:`REPEATS`
rounds; the fastest time of each mode is kept.
"""

from __future__ import annotations

import math
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from coupler import dem, liggghts, pipeline
from coupler.config import load_case
from coupler.impacts import ImpactDetector, bank_normals

__all__ = ["GRAINS", "MODES", "bench_dem"]

BENCH_CASE = Path(__file__).resolve().parent.parent / "cases" / "smoke.toml"
BENCH_OVERRIDES: tuple[str, ...] = ("meta.name=bench-dem", "channel.waves=1")
GRAINS = 600
SETTLE_STEPS = 1000
MEASURE_STEPS = 30000
REPEATS = 3
MODES = ("bare", "bare_chunked", "drag_static", "drag", "drag_recording")


def _worker(p: dict[str, Any], report: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """Child side: set up the production model, pack the grains, time one mode."""
    out = Path(p["out_dir"])
    mode = p["mode"]
    with liggghts.Liggghts(out) as lmp:
        lmp.file(out / p["first_input"])
        lmp.file(out / "in.model")
        lmp.command("unfix ins")
        x0, x1, y0, y1, z0, z1 = p["pack_box"]
        lmp.command(f"region bench block {x0!r} {x1!r} {y0!r} {y1!r} {z0!r} {z1!r} units box")
        lmp.command(f"fix pack all insert/pack seed {p['seed']} distributiontemplate pdd "
                    f"insert_every once overlapcheck yes all_in yes "
                    f"particles_in_region {p['grains']} region bench ntry_mc 10000")
        if mode.startswith("bare"):
            lmp.command("unfix cfd2")
            lmp.command("unfix cfd")
        lmp.setup()
        drag = None if mode.startswith("bare") else dem.DragCoupling(
            p["case"], p["flow_dir"], p["drag_factor"])
        if drag is not None:
            drag.refresh(lmp)
        lmp.run(p["settle_steps"])
        natoms0 = lmp.natoms()
        n, k, ck = p["measure_steps"], p["sample_steps"], p["coupling_steps"]
        det = ImpactDetector(normals=bank_normals(p["stl"]), recorded=dem.RECORDED_BANKS,
                             radius=p["radius"], bed_mesh=0)
        sampled = 0
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        if mode in ("bare", "drag_static"):
            lmp.run(n)
        elif mode in ("bare_chunked", "drag"):
            for _ in range(n // ck):
                lmp.run(ck)
                if drag is not None:
                    drag.refresh(lmp)
        else:
            step = 0
            assert drag is not None
            for _ in range(n // k):
                lmp.run(k)
                step += k
                sampled += len(dem.sample_impacts(lmp, det, step * p["dt"]))
                if step % ck == 0:
                    drag.refresh(lmp)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        if mode in ("bare", "drag_static"):
            steps = n
        else:
            chunk = k if mode == "drag_recording" else ck
            steps = (n // chunk) * chunk
        natoms1 = lmp.natoms()
    return {"mode": mode, "grains": 0.5 * (natoms0 + natoms1), "grains_start": natoms0,
            "steps": steps, "wall_s": wall, "cpu_s": cpu, "impacts": sampled,
            "drag_refresh_s": drag.time_s if drag is not None else 0.0}


def _base_run(workdir: Path) -> Path:
    run = workdir / "dem-bench-run"
    pipeline.create_run(BENCH_CASE, run, overrides=BENCH_OVERRIDES)
    pipeline.run(run, stages=("geometry", "flow"))
    return run


def bench_dem(workdir: str | Path | None = None, *, grains: int = GRAINS,
              measure_steps: int = MEASURE_STEPS, repeats: int = REPEATS
              ) -> list[dict[str, Any]]:
    """Time the DEM modes and return one row per mode plus a row of ratios.

    Args:
        workdir: Where the geometry/flow run and the DEM set-up are kept (default a
            directory under the system temporary directory).
        grains: Grains packed into the entry reach.
        measure_steps: Timed steps per mode (after 1000 settling steps).
        repeats: Rounds over all modes; each mode's fastest wall and CPU time is kept.

    Returns:
        Rows ``mode, grains, steps, wall_s, cpu_s, particle_steps_per_s, us_per_grain_step``
        and a final ``ratios`` row with ``drag_overhead`` and ``recording_cost``.
    """
    root = Path(workdir) if workdir is not None else (
        Path(tempfile.gettempdir()) / "coupler-bench")
    run = _base_run(root)
    case = load_case(run / "case.toml")
    out = root / "dem-bench"
    out.mkdir(parents=True, exist_ok=True)
    plan = dem.prepare_stage(case, run, out, resume=False)
    ch, d = case.channel, case.grain.diameter_m
    gap = 1.05 * 0.5 * d
    # A short box: over the entry reach the bed drops slope * x, which eats into the
    # thin layer below the lid.
    x0, x1 = 2.0 * d, max(2.0 * d + 0.01, min(0.04, ch.entry_length_m - 2.0 * d))
    depth_top = min(plan["lid_height_m"], float(case.channel.bank_height_m))
    z0 = -ch.slope * x0 + gap
    z1 = -ch.slope * x1 + depth_top - gap
    k = plan["sample_steps"]
    payload = {
        **{key: plan[key] for key in ("case", "out_dir", "flow_dir", "first_input",
                                      "drag_factor", "sample_steps", "coupling_steps",
                                      "stl", "dt")},
        "radius": 0.5 * d, "grains": grains, "seed": 10007,
        "pack_box": (x0, x1, -0.5 * ch.width_m + gap, 0.5 * ch.width_m - gap, z0, z1),
        "settle_steps": SETTLE_STEPS,
        "measure_steps": plan["coupling_steps"] * max(1, measure_steps // plan["coupling_steps"]),
    }
    # Rounds of every mode, the fastest of each kept: on a machine shared with other
    # jobs, interference only ever adds time.
    best: dict[str, dict[str, Any]] = {}
    loads: dict[str, list[float]] = {m: [] for m in MODES}
    for _ in range(max(1, repeats)):
        for mode in MODES:
            loads[mode].append(os.getloadavg()[0])
            res = liggghts.run_in_child(_worker, {**payload, "mode": mode}, out)
            prev = best.get(mode)
            if prev is None:
                best[mode] = res
            else:
                prev["wall_s"] = min(prev["wall_s"], res["wall_s"])
                prev["cpu_s"] = min(prev["cpu_s"], res["cpu_s"])
                prev["drag_refresh_s"] = min(prev["drag_refresh_s"], res["drag_refresh_s"])
    rows: list[dict[str, Any]] = []
    by_mode: dict[str, float] = {}
    cpu_mode: dict[str, float] = {}
    for mode in MODES:
        res = best[mode]
        gs = res["grains"] * res["steps"]
        by_mode[mode] = res["wall_s"] / res["steps"]
        cpu_mode[mode] = res["cpu_s"] / res["steps"]
        rows.append({"mode": mode, "grains": res["grains"], "steps": res["steps"],
                     "K": k, "coupling": plan["coupling_steps"],
                     "wall_s": res["wall_s"], "cpu_s": res["cpu_s"],
                     "particle_steps_per_s": gs / res["wall_s"],
                     "us_per_grain_step": 1e6 * res["wall_s"] / gs,
                     "drag_refresh_s": res["drag_refresh_s"],
                     "impacts": res["impacts"], "repeats": max(1, repeats),
                     "load_1min_max": max(loads[mode])})
    rows.append({
        "mode": "ratios",
        "drag_overhead": by_mode["drag"] / by_mode["bare"],
        "drag_overhead_same_chunks": by_mode["drag"] / by_mode["bare_chunked"],
        "drag_force_only": by_mode["drag_static"] / by_mode["bare"],
        "recording_cost": by_mode["drag_recording"] / by_mode["drag"],
        "production_over_bare": by_mode["drag_recording"] / by_mode["bare"],
        # CPU-time ratios: what the ratios are worth on a machine shared with other jobs.
        "drag_overhead_cpu": cpu_mode["drag"] / cpu_mode["bare"],
        "recording_cost_cpu": cpu_mode["drag_recording"] / cpu_mode["drag"],
        "cpu_children_s": _children_cpu(),
    })
    return rows


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime) if math.isfinite(ru.ru_utime) else math.nan
