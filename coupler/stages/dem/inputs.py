"""Set-up of the DEM stage (parent process, no solver): meshes, LIGGGHTS inputs, the plan.

Contact constants from :mod:`coupler.case.contact`, STL copies plus a lid in
``out_dir/mesh/`` (:mod:`coupler.stages.dem.lid`), the input files ``in.box`` /
``in.restart`` and ``in.model`` (and ``in.prefill``, ``in.turbulence``, ``in.mpi``)
filled from ``templates/liggghts/``, and the :class:`~coupler.stages.dem.plan.DemPlan`
the worker runs (:func:`prepare_stage`).

Feed: ``fix insert/rate/region`` in a box just downstream of the inlet and inside
the lid (:func:`feed_box`), at ``feed_rate * W * rho_s`` kg/s; overlapping
candidates are retried.  Sampling: every ``sample_steps`` steps, about ``T/3`` by
default and at most ``T/2`` (``T`` the contact time).
"""

from __future__ import annotations

import logging
import math
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from coupler.adapters import liggghts
from coupler.case import contact, hydraulics
from coupler.case.geometry import Centerline
from coupler.contracts.rundir import Run
from coupler.contracts.stl import read_stl, write_stl
from coupler.errors import DEMError
from coupler.resources import templates_dir
from coupler.stages.dem import steady
from coupler.stages.dem.checkpoints import RESTART_DIR, latest_checkpoint
from coupler.stages.dem.lid import coarse_bed, lid_height, lid_triangles
from coupler.stages.dem.plan import DemPlan, SpinupPlan
from coupler.stages.dem.prefill import PREFILL_INPUT, write_prefill, write_state_prefill
from coupler.stages.dem.recording import MESH_ORDER, MPI_INPUT
from coupler.stages.dem.seeds import liggghts_seeds
from coupler.stages.dem.wet import WET_INPUT

if TYPE_CHECKING:
    from coupler.case.config import Case

__all__ = ["FEED_LENGTH_M", "PROGRESS_EVERY_S", "TEMPLATES", "feed_box", "free_motion_share",
           "prepare_stage"]

log = logging.getLogger(__name__)

TEMPLATES = templates_dir() / "liggghts"
FEED_LENGTH_M = 0.02
"""The longest feed box along x (m)."""
PROGRESS_EVERY_S = 2.0
"""Wall-clock seconds between two progress reports of the worker."""


def free_motion_share(case: Case) -> float:
    """``rho_s / (rho_s + C_m rho_w)``: the share of the body forces a grain's own mass feels.

    With added mass (``dem.added_mass_coefficient`` C_m; 0.5 for a sphere in potential
    flow, Auton, Hunt and Prud'homme 1988, J. Fluid Mech. 197, 241) a grain that
    accelerates drags ``C_m rho_w V`` of water with it.  The saltation models write its
    free motion as ``(rho_s + C_m rho_w) V dv/dt = F_D + F_L + (rho_s - rho_w) V g``
    (Wiberg and Smith 1985; Nino and Garcia 1994, J. Hydraul. Res. 32(2), 181), the
    fluid's own acceleration neglected (steady flow along the bed, ``Du/Dt = 0``).
    LIGGGHTS integrates the grain's own mass, so the stage scales gravity, drag and lift
    by this share: the same accelerations.  Contacts keep the grain's mass (their
    restitution is the collision's, which the water's inertia does not enter in these
    models); a resting grain's friction is scaled with the drag it resists, so the
    threshold of sliding is unchanged.  1 without added mass.
    """
    rho_s, rho_w = case.grain.density_kg_m3, case.water.density_kg_m3
    return rho_s / (rho_s + case.dem.added_mass_coefficient * rho_w)


def feed_box(centerline: Centerline, x0: float, gap: float) -> tuple[float, float, float]:
    """Feed box ``(x1, y0, y1)`` from ``x0``: up to 2 cm long, corners ``gap`` inside the banks.

    The box is axis-aligned; where the channel already turns (no straight entry
    reach) it is narrowed by the turn's offset, or shortened.
    """
    half_inside = 0.5 * centerline.width - gap
    length = FEED_LENGTH_M
    while length > 2.0 * gap:
        xs = np.array([x0, x0 + 0.5 * length, x0 + length])
        s, _ = centerline.to_sn(np.column_stack([xs, np.zeros(3)]))
        y_centre = centerline.position(s)[:, 1]
        lo = float(np.max(y_centre)) - half_inside
        hi = float(np.min(y_centre)) + half_inside
        if hi - lo > 0.5 * centerline.width:
            corners = np.array([[x, y] for x in (x0, x0 + length) for y in (lo, hi)])
            _, n = centerline.to_sn(corners)
            if np.all(np.abs(n) <= 0.5 * centerline.width - gap + 1e-9):
                return x0 + length, lo, hi
        length *= 0.8
    raise DEMError("no room for the feed box at the inlet (the channel turns too soon)")


def _write_meshes(case: Case, geometry_dir: Path, mesh_dir: Path,
                  lid_height_m: float) -> dict[str, NDArray[np.float64]]:
    """Copy the geometry's STL walls into ``mesh_dir`` (the bed coarse with
    ``dem.bed_mesh = "coarse"``) and add the lid; returns the geometry's triangles
    and the lid's, by name."""
    mesh_dir.mkdir(parents=True, exist_ok=True)
    tris: dict[str, NDArray[np.float64]] = {}
    for name in ("bed", "leftBank", "rightBank", "inlet", "outlet"):
        src = geometry_dir / f"{name}.stl"
        if not src.exists():
            raise DEMError(f"missing geometry {src}; run the geometry stage first")
        tris[name] = read_stl(src)
        if name == "bed" and case.dem.bed_mesh == "coarse":
            write_stl(mesh_dir / "bed.stl", "bed",
                      coarse_bed(tris["bed"], case.mesh.cells_across))
        else:
            shutil.copyfile(src, mesh_dir / f"{name}.stl")
    tris["lid"] = lid_triangles(tris["bed"], case.mesh.cells_across, lid_height_m)
    write_stl(mesh_dir / "lid.stl", "lid", tris["lid"])
    return tris


def _spinup_plan(case: Case, coupling_steps: int, dt: float) -> SpinupPlan:
    """The spin-up in steps, on drag-refresh steps: recording starts on a step where the
    impact sampling, the MPI row-count dump and the drag refresh all fall."""
    dem = case.dem
    if dem.spinup_s == "auto":
        # With prefill, at least one bend passage at the expected grain speed: the
        # grains were placed uniformly across and take a bend to find their paths.
        min_s = (steady.bend_passage_s(case) if dem.prefill else 0.0)
        return SpinupPlan(
            mode="auto", min_steps=coupling_steps * math.ceil(min_s / (coupling_steps * dt)),
            max_steps=coupling_steps * max(
                1, math.ceil(dem.max_spinup_s / (coupling_steps * dt))))
    spin_steps = coupling_steps * round(float(dem.spinup_s) / (coupling_steps * dt))
    return SpinupPlan(mode="fixed", min_steps=spin_steps, max_steps=spin_steps)


def prepare_stage(case: Case, run_dir: Path, out_dir: Path, resume: bool,
                  nprocs: int = 1, *, progress_every_s: float | None = None) -> DemPlan:
    """Set up the DEM stage in ``out_dir`` (no solver runs) and return the worker's plan.

    Writes ``mesh/`` (the STL copies and the lid), ``in.box`` or ``in.restart``,
    ``in.model`` (and ``in.mpi`` for ``nprocs`` > 1) from ``templates/liggghts/``.

    Args:
        case: The validated case.
        run_dir: The run directory (reads ``geometry/`` and ``flow/``).
        out_dir: The stage directory.
        resume: Continue from the newest checkpoint in ``out_dir/restart``.
        nprocs: MPI ranks the worker will run on.
        progress_every_s: Wall-clock seconds between the worker's progress reports
            (default :data:`PROGRESS_EVERY_S`, read at each call: tests shorten it).

    Returns:
        The plan: time step, step counts of sampling, coupling, statistics and
        checkpoints, contact constants, drag factor, mesh paths, feed rates.

    Raises:
        DEMError: Time step beyond the limit, missing geometry or flow, a feed
            box that does not fit, a sampling interval beyond half the contact time.
    """
    try:
        constants = contact.contact_parameters(case)
    except contact.TimeStepError as exc:
        raise DEMError(str(exc)) from exc
    run = Run(run_dir)
    field = run.stage_dir("flow") / "field.npz"
    if not field.exists():
        raise DEMError(f"missing flow field {field}; run the flow stage first")
    geometry_dir = run.stage_dir("geometry")
    mesh_dir = out_dir / "mesh"
    uniform = hydraulics.uniform_flow(case)
    channel, grain, dem = case.channel, case.grain, case.dem
    lid_h = lid_height(case, uniform)
    tris = _write_meshes(case, geometry_dir, mesh_dir, lid_h)

    d = grain.diameter_m
    radius = 0.5 * d
    dt = constants.dt
    # Sampling interval: at most a third of the contact time, so that every
    # contact (lasting T) spans at least two samples and the previous sample
    # precedes it (the oblique check holds up to T/2; each sample is a `run` call).
    default_sample_steps = max(1, math.floor(constants.contact_time / (3.0 * dt)))
    sample_steps = (dem.impact_sample_steps if dem.impact_sample_steps is not None
                    else default_sample_steps)
    # 1e-9: K dt = T/2 exactly (K = 10 at dt = T/20) must not fail on round-off.
    if sample_steps * dt > 0.5 * constants.contact_time * (1.0 + 1e-9):
        raise DEMError(
            f"dem.impact_sample_steps = {sample_steps}: sampling interval "
            f"{sample_steps * dt:.3g} s exceeds half the contact time "
            f"T = {constants.contact_time:.3g} s; impacts would be missed")

    corners = np.concatenate([t.reshape(-1, 3) for t in tris.values()])
    margin = 4.0 * d + 0.005
    lo, hi = corners.min(axis=0) - margin, corners.max(axis=0) + margin
    rho_s = grain.density_kg_m3
    share = free_motion_share(case)
    grain_mass = contact.grain_mass(d, rho_s)
    massrate = dem.feed_rate_m2_s * channel.width_m * rho_s
    # Whole grains per insertion, at least one, inserted at least 1000 steps apart.
    per_insertion = max(1, math.ceil(massrate * 1000 * dt / grain_mass))
    insert_every = max(1, round(per_insertion * grain_mass / massrate / dt))

    slope = channel.slope
    gap = 1.05 * radius
    feed_x0 = 2.0 * d
    centerline = Centerline(channel)
    feed_x1, feed_y0, feed_y1 = feed_box(centerline, feed_x0, gap)
    feed_z0 = -slope * feed_x0 + gap
    # Grains start in the water: below the lid and below the uniform-flow depth.
    feed_z1 = -slope * feed_x1 + min(lid_h, uniform.depth_m) - gap
    if feed_z1 - feed_z0 < d:
        # all_in needs a whole grain inside the box: under a low lid (H_s about 2 d
        # with side-wall friction) the centre bounds above are thinner than d, so
        # the box keeps the gap from the grains' surfaces instead.
        feed_z0, feed_z1 = feed_z0 - radius, feed_z1 + radius
    if feed_z1 - feed_z0 < 0.05 * d:
        raise DEMError(
            f"feed box has no height: lid {lid_h:.4g} m above the bed leaves "
            f"{feed_z1 - feed_z0:.3g} m for grains of diameter {d:.4g} m over a "
            f"{feed_x1 - feed_x0:.3g} m box")
    grain_grain, grain_wall = constants.grain_grain, constants.grain_wall
    seeds = liggghts_seeds(dem.seed)
    values: dict[str, Any] = {
        "xlo": float(lo[0]), "xhi": float(hi[0]), "ylo": float(lo[1]), "yhi": float(hi[1]),
        "zlo": float(lo[2]), "zhi": float(hi[2]),
        # Bins of 2 cm: LIGGGHTS re-tabulates every wall triangle's bins at the first
        # neighbour build after each `run` call (FixNeighlistMesh::post_run), and a
        # bank triangle spans the bank height: with 5 mm bins that made a 100-step
        # call 35 % slower per step than one long run on the default flume, with
        # 2 cm bins 2-9 %.  A pile of 2,200 grains steps as fast (docs/BENCHMARKS.md).
        "skin": d, "binsize": max(0.02, 4.0 * d),
        "kn_gg": grain_grain.k_n, "kn_gw": grain_wall.k_n,
        "kt_gg": grain_grain.k_t, "kt_gw": grain_wall.k_t,
        "gn_gg": grain_grain.gamma_n, "gn_gw": grain_wall.gamma_n,
        "gt_gg": grain_grain.gamma_t, "gt_gw": grain_wall.gamma_t,
        "mu_gg": grain_grain.mu, "mu_gw": grain_wall.mu, "dt": dt,
        # With added mass (dem.added_mass_coefficient) the free grain accelerates as one
        # of (rho_s + C_m rho_w) V: gravity, drag and lift are scaled by free_motion_share.
        "g_eff": (case.flow.gravity_m_s2 * (1.0 - case.water.density_kg_m3 / rho_s)
                  * share),
        "bed_stl": "mesh/bed.stl", "left_stl": "mesh/leftBank.stl",
        "right_stl": "mesh/rightBank.stl", "lid_stl": "mesh/lid.stl",
        "inlet_stl": "mesh/inlet.stl", "outlet_stl": "mesh/outlet.stl",
        "seed_a": seeds[0], "seed_b": seeds[1], "seed_c": seeds[2],
        "rho_s": rho_s, "radius": radius,
        "fx0": feed_x0, "fx1": feed_x1, "fy0": feed_y0, "fy1": feed_y1,
        "fz0": feed_z0, "fz1": feed_z1, "massrate": massrate, "insert_every": insert_every,
        "vx0": 0.0,
    }
    restart_dir = out_dir / RESTART_DIR
    checkpoint = latest_checkpoint(restart_dir) if resume else None
    if resume and checkpoint is None:
        log.info("resume requested but no checkpoint in %s: starting afresh", restart_dir)
    if checkpoint is None:
        if restart_dir.exists():
            shutil.rmtree(restart_dir)
        (out_dir / "in.box").write_text(
            liggghts.fill_template(TEMPLATES / "flume_box.in", values), encoding="utf-8")
        first_input = "in.box"
        if dem.initial_state_file is not None:
            prefill_count = write_state_prefill(case, out_dir)
        else:
            prefill_count = write_prefill(case, centerline, out_dir, feed_x1, lid_h, uniform,
                                          massrate / grain_mass)
        # A fresh run: no record file of an earlier run with more MPI ranks survives.
        for stale in [*out_dir.glob("impacts-*.csv"), *out_dir.glob("stats-*.csv"),
                      *out_dir.glob("tracks*.csv")]:
            stale.unlink()
        log_path = out_dir / liggghts.LOG_NAME
        if log_path.exists():
            log_path.unlink()
    else:
        restart_file = checkpoint[1].relative_to(out_dir).as_posix()
        (out_dir / "in.restart").write_text(
            liggghts.fill_template(TEMPLATES / "flume_restart.in",
                                   {"restart_file": restart_file}),
            encoding="utf-8")
        first_input = "in.restart"
        prefill_count = 0
        (out_dir / PREFILL_INPUT).unlink(missing_ok=True)
    restart_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "in.model").write_text(
        liggghts.fill_template(TEMPLATES / "flume_model.in", values), encoding="utf-8")
    wet_input = out_dir / WET_INPUT
    if dem.track_stride and nprocs > 1:
        # tracks.csv is cut back to its checkpoint size on resume, one file (stages.dem.tracks).
        raise DEMError(f"dem.track_stride > 0 runs on one rank, not np = {nprocs}")
    if dem.bed_roughness == "stochastic" and nprocs > 1:
        # The open bed contacts live in the rank's process (coupler.stages.dem.roughbed).
        raise DEMError(f'dem.bed_roughness = "stochastic" runs on one rank, not np = {nprocs}')
    if dem.restitution == "stokes":
        if nprocs > 1:
            # The pairs of grains on two ranks are listed on both (coupler.stages.dem.wet).
            raise DEMError(f'dem.restitution = "stokes" runs on one rank, not np = {nprocs}')
        wet_input.write_text((TEMPLATES / "flume_wet.in").read_text(encoding="utf-8"),
                             encoding="utf-8")
    else:
        wet_input.unlink(missing_ok=True)
    turbulence_input = out_dir / "in.turbulence"
    if dem.turbulence != "none":
        turbulence_input.write_text(
            (TEMPLATES / "flume_turbulence.in").read_text(encoding="utf-8"), encoding="utf-8")
    else:
        turbulence_input.unlink(missing_ok=True)
    if nprocs > 1:
        (out_dir / MPI_INPUT).write_text(
            liggghts.fill_template(TEMPLATES / "flume_mpi.in", {"sample_steps": sample_steps}),
            encoding="utf-8")

    def every(interval_s: float, unit: int) -> int:
        return unit * max(1, round(interval_s / (unit * dt)))

    coupling_steps = sample_steps * max(1, round(dem.coupling_interval_steps / sample_steps))
    return DemPlan(
        case=case,
        out_dir=str(out_dir),
        flow_dir=str(run.stage_dir("flow")),
        first_input=first_input,
        checkpoint=None if checkpoint is None else str(checkpoint[2]),
        dt=dt,
        duration_steps=max(1, round(dem.duration_s / dt)),
        spinup=_spinup_plan(case, coupling_steps, dt),
        feed_per_s=massrate / grain_mass,
        prefill_count=prefill_count,
        initial_state=dem.initial_state_file,
        turbulence=dem.turbulence != "none",
        wet=dem.restitution == "stokes",
        prefill_speed_m_s=steady.expected_grain_speed(case),
        sample_steps=sample_steps,
        coupling_steps=coupling_steps,
        stats_steps=every(dem.stats_interval_s, sample_steps),
        # Checkpoints on drag-refresh steps: the resumed run refreshes uf and Ksl
        # from the same state and continues exactly.
        checkpoint_steps=every(dem.checkpoint_interval_s, coupling_steps),
        grain_mass=grain_mass,
        drag_factor=0.5 * case.water.density_kg_m3 * case.flow.drag_coefficient
        * case.flow.shape_factor_a2 * d * d * share,
        g_eff=values["g_eff"],
        stl={i: str(mesh_dir / f"{name}.stl") for i, name in enumerate(MESH_ORDER)},
        # Records index the geometry's bed (BedRefiner) when the DEM runs on the coarse one.
        fine_bed=(str(geometry_dir / "bed.stl") if case.dem.bed_mesh == "coarse" else None),
        cells_across=case.mesh.cells_across,
        contact=constants.as_dict(),
        lid_height_m=lid_h,
        massrate_kg_s=massrate,
        insert_every=insert_every,
        grains_per_insertion=per_insertion,
        progress_every_s=PROGRESS_EVERY_S if progress_every_s is None else progress_every_s,
        lift_factor=(None if dem.lift == "none" else 0.5 * case.water.density_kg_m3
                     * dem.lift_coefficient * math.pi * d * d / 4.0 * share),
        rough_bed=dem.bed_roughness == "stochastic",
        track_stride=dem.track_stride,
        track_steps=every(dem.track_interval_s, sample_steps) if dem.track_stride else 0,
    )
