"""DEM stage: the Mishra flume in LIGGGHTS with mapped drag, feed, impacts and checkpoints.

The parent sets the stage up (:func:`coupler.stages.dem.inputs.prepare_stage`: meshes,
LIGGGHTS inputs, the plan) and runs :func:`_worker` in a child process
(:func:`coupler.adapters.liggghts.run_in_child`), or on every rank under ``mpirun``.

Physics.  Spheres in 3-D on the tilted geometry (bed at ``z = -slope s``).
Gravity is vertical and reduced to ``g (1 - rho_w/rho_s)`` (buoyancy as reduced
weight; the along-slope part of the hydrostatic buoyancy of uniform open-channel
flow, ``rho_w/rho_s g S``, is neglected, an error of 0.4 % of g for S = 0.01).
Contacts: ``hooke/stiffness`` with ``absolute_damping on``, grain-grain and
grain-wall constants separately.  Drag: :mod:`coupler.stages.dem.drag`.  With added
mass (``dem.added_mass_coefficient``) gravity, drag and lift are scaled by
``rho_s / (rho_s + C_m rho_w)`` (:func:`coupler.stages.dem.inputs.free_motion_share`).

Walls: ``bed``, ``leftBank``, ``rightBank`` (impacts recorded), a lid
(:mod:`coupler.stages.dem.lid`) and the inlet face.  The bed is by default the
geometry's bed with one quad across per station interval (``dem.bed_mesh``):
LIGGGHTS checks each grain against every triangle near it every step, and
grain-wall work dominates a run of sparse bedload (97 % of the loop time of the
default case with 10 quads across, and the coarse bed halves it); bed impacts
are mapped back to the geometry's triangle under the contact point
(:class:`coupler.stages.dem.impacts.BedRefiner`).  Feed:
:mod:`coupler.stages.dem.inputs`.  Outlet: ``massflow/mesh`` on ``outlet.stl``
deletes and counts grains.

Records (``docs/ARCHITECTURE.md``, :mod:`coupler.stages.dem.recording`):
``impacts.csv`` sampled every ``sample_steps`` steps, ``stats.csv`` every
``dem.stats_interval_s``, the DEM summary.  Checkpoints every
``dem.checkpoint_interval_s`` (:mod:`coupler.stages.dem.checkpoints`); ``resume=True``
cuts ``impacts.csv`` and ``stats.csv`` back to their sizes at that checkpoint and
continues: no duplicate and no missing rows.  The continuation is the same
physics, not the same trajectories: LIGGGHTS restarts the feed's random generator
from its seed (grains inserted after the checkpoint start elsewhere in the feed
box), and the grains already in the flume drift apart from the uninterrupted run
by about a micrometre in the first 0.02 s (measured on the test flume).

Recording window (:mod:`coupler.stages.dem.steady`).  The run spins up for ``dem.spinup_s``
(or, with ``"auto"``, until the outlet flux and the grain count are steady, at most
``dem.max_spinup_s``), then records impacts for ``dem.duration_s``.  The spin-up
samples no impacts (one ``run`` per drag refresh or snapshot); at its end the
detector is primed with one discarded sample.  ``impacts.csv`` holds ``t >=
spinup_s`` only, ``stats.csv`` the whole run; the DEM summary gives ``spinup_s``
and ``recording_s``.  ``dem.prefill`` places grains along the channel at t = 0
(:mod:`coupler.stages.dem.prefill`); ``dem.turbulence = "random-walk"`` adds the
fluctuation of :mod:`coupler.stages.dem.turbulence` (``"well-mixed"``:
:mod:`coupler.stages.dem.wellmixed`) to ``uf`` at every refresh (state
in ``in.turbulence``'s per-atom property, which migrates between ranks and is in the
restart files).  Progress: :mod:`coupler.stages.dem.report`.

Cost: ``python -m coupler.bench dem`` (:mod:`coupler.bench.dem`) times the
production loop against the bare DEM on the same grains; the DEM summary keeps
the time spent sampling contacts (``sampling_s``) and refreshing the drag
(``drag_refresh_s``).  Each sample costs a ``run`` call, LIGGGHTS' evaluation of
the wall-contact compute and the detector; ``dem.impact_sample_steps`` up to
``T/(2 dt)`` is accepted and cuts that cost.

MPI (``nprocs`` > 1).  The same worker runs on every rank under ``mpirun``
(:func:`coupler.adapters.liggghts.run_mpi`); LIGGGHTS cuts the box along x only
(``processors * 1 1``: the flume is long and thin).  Each rank refreshes the
drag of its own grains and writes its own records, ``impacts.csv`` and
``stats.csv`` on rank 0, ``impacts-R.csv`` and ``stats-R.csv`` on rank R
(:func:`coupler.contracts.records.rank_file`; the post-processor merges them).
``compute reduce`` is global, so each rank takes its wall-contact row count from
a per-rank ``dump local`` (``in.mpi``, :class:`~coupler.stages.dem.recording.RowCounts`),
checked against the global count on every drag-refresh step.  Grains that change
rank take their previous contacts and velocities along (one allgather per sample,
:class:`coupler.stages.dem.impacts.ImpactDetector`), and the impact table of np = 2
is identical to np = 1 on the test flume (``tests/stages/dem/test_mpi.py``; a grain
touching two triangles is recorded with the deepest, not with whichever row the
rank lists first).  Counts in the DEM summary are reduced over the ranks and
written by rank 0.

MPI cost.  Python samples the contacts every ``sample_steps`` steps, so every
``sample_steps`` steps each rank makes a ``run`` call (with its set-up
communication), one integer reduction (an allgather when grains changed ranks)
and a small file.  On the smoke case (at most 125 grains, all in the upstream
half) np = 2 is slower than np = 1 (``make bench``/report numbers); MPI pays only
when each rank has many grains, and the static cut balances only a flume filled
along its length.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from coupler.adapters import liggghts, process
from coupler.contracts.records import rank_file
from coupler.contracts.rundir import summary_path, write_text
from coupler.contracts.stl import read_stl
from coupler.errors import DEMError
from coupler.progress import Progress
from coupler.stages.dem import checkpoints, steady
from coupler.stages.dem.checkpoints import latest_checkpoint
from coupler.stages.dem.drag import DragCoupling
from coupler.stages.dem.impacts import (
    BED_MIN_NORMAL_SPEED_M_S,
    MESH_SLOTS,
    BedRefiner,
    ImpactDetector,
    ImpactWriter,
    bank_normals,
)
from coupler.stages.dem.inputs import prepare_stage
from coupler.stages.dem.lid import coarse_bed
from coupler.stages.dem.plan import DemPlan, SpinupPlan
from coupler.stages.dem.prefill import (
    PREFILL_INPUT,
    set_prefill_velocities,
    set_state_velocities,
)
from coupler.stages.dem.recording import (
    BED_MESH,
    MESH_ORDER,
    MPI_INPUT,
    RECORDED_BANKS,
    Ranks,
    RowCounts,
    lock_rank_files,
    open_stats,
    rebound_sample,
    sample_impacts,
    start_recording,
    write_snapshot,
)
from coupler.stages.dem.report import dem_progress
from coupler.stages.dem.roughbed import RoughBed
from coupler.stages.dem.stuck import BankContactTracker
from coupler.stages.dem.tracks import TRACKS_FILE, TrackRecorder
from coupler.stages.dem.wet import WET_INPUT, WetRebound

if TYPE_CHECKING:
    from coupler.case.config import Case

# MESH_ORDER ... sample_impacts: re-exported for the importers of their old home here.
__all__ = ["MESH_ORDER", "RECORDED_BANKS", "DragCoupling", "coarse_bed", "latest_checkpoint",
           "prepare_stage", "run_dem", "sample_impacts"]

log = logging.getLogger(__name__)



@dataclass
class SpinupState:
    """Where the spin-up stands (saved in every checkpoint).

    Attributes:
        record_step: The step recording began on (``None`` while spinning up).
        steady: The auto test passed (always true for a fixed spin-up).
        history: The auto test's ``(t, grains through the outlet, grains present)``
            over the last two windows.
        prefill_count: Grains placed at t = 0 (counted as inserted).
    """

    record_step: int | None
    steady: bool
    history: list[tuple[float, float, int]] = field(default_factory=list)
    prefill_count: int = 0

    @classmethod
    def fresh(cls, spin: SpinupPlan, prefill_count: int) -> SpinupState:
        """The state of a new run (no spin-up at all records from step 0)."""
        return cls(record_step=0 if spin.max_steps == 0 else None,
                   steady=spin.mode == "fixed", prefill_count=prefill_count)

    @classmethod
    def from_checkpoint(cls, saved: dict[str, Any]) -> SpinupState:
        """The state saved by :meth:`as_checkpoint`."""
        return cls(record_step=saved["record_step"], steady=saved["steady"],
                   history=[tuple(h) for h in saved["history"]],  # type: ignore[misc]
                   prefill_count=saved.get("prefill_count", 0))

    def as_checkpoint(self) -> dict[str, Any]:
        """The state as the checkpoint's JSON holds it."""
        return {"record_step": self.record_step, "steady": self.steady,
                "history": self.history, "prefill_count": self.prefill_count}

    def observe(self, t: float, removed: float, present: int, feed_per_s: float,
                ranks: Ranks) -> None:
        """Add one drag-refresh sample to the auto test and update :attr:`steady`
        (rank 0's verdict, on every rank)."""
        self.history.append((t, removed, present))
        cut = t - 2.0 * steady.WINDOW_S
        while self.history and self.history[0][0] < cut:
            self.history.pop(0)
        h = np.array(self.history)
        self.steady = bool(ranks.bcast(steady.steady_reached(
            h[:, 0], h[:, 1], h[:, 2], feed_per_s)))


def rough_bed(case: Case, wet: WetRebound | None) -> RoughBed:
    """The rough bed of ``case``: its rebounds take the wet restitution when ``wet`` runs."""
    e_wall = case.wall.restitution

    def dry(vn: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.full(len(vn), e_wall)

    return RoughBed(bump_m=case.dem.bed_roughness_m, diameter=case.grain.diameter_m,
                    seed=case.dem.seed, restitution=dry if wet is None else wet.restitution,
                    friction=case.wall.friction, bed_mesh=BED_MESH,
                    spin=case.dem.bed_rebound == "spin", normals=case.dem.bump_normals)


def _feed_counts(lmp: liggghts.Liggghts) -> tuple[float, float]:
    """(grains inserted, grains through the outlet) as LIGGGHTS counts them in this run."""
    return lmp.fix_vector("ins", 0), lmp.fix_vector("outflow", 1)


def _worker(plan: DemPlan, report: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    case = plan.case
    out = Path(plan.out_dir)
    ranks = Ranks(liggghts.mpi_comm())
    writer_fd = lock_rank_files(out, ranks)  # noqa: F841 - the lock lives while it is open
    mpi = ranks.comm is not None
    dt, window_steps = plan.dt, plan.duration_steps
    sample_steps, coupling_steps = plan.sample_steps, plan.coupling_steps
    stats_steps, checkpoint_steps = plan.stats_steps, plan.checkpoint_steps
    spin = plan.spinup
    diameter = case.grain.diameter_m
    normals = bank_normals({i: plan.stl[i] for i in range(len(MESH_ORDER))})
    detector = ImpactDetector(normals=normals, recorded=RECORDED_BANKS, radius=0.5 * diameter,
                              gravity=np.array([0.0, 0.0, -plan.g_eff]), bed_mesh=BED_MESH)
    drag = DragCoupling(case, plan.flow_dir, plan.drag_factor, interval_s=coupling_steps * dt,
                        lift_factor=plan.lift_factor)
    refiner = (None if plan.fine_bed is None
               else BedRefiner(read_stl(plan.fine_bed), plan.cells_across))
    # Totals of the earlier runs this one continues (all zero for a new run).
    earlier: dict[str, Any] = {"inserted": 0, "removed": 0,
                               "impacts": dict.fromkeys(RECORDED_BANKS.values(), 0),
                               "steps_done": 0, "wall_s": 0.0}
    impacts_bytes: int | None = None
    stats_bytes: int | None = None
    spinup = SpinupState.fresh(spin, plan.prefill_count)
    # Reads the detector's contact keys after each sample (stuck_grains); no record changes.
    contacts = BankContactTracker(
        (m for m, name in RECORDED_BANKS.items() if name in ("left", "right")), MESH_SLOTS)
    mu_water = case.water.density_kg_m3 * case.water.kinematic_viscosity_m2_s
    wet = (WetRebound(normals=normals, e_dry=case.dem.dry_restitution, diameter=diameter,
                      rho_s=case.grain.density_kg_m3, mu=mu_water,
                      skip_meshes=(BED_MESH,) if plan.rough_bed else ())
           if plan.wet else None)
    rough = rough_bed(case, wet) if plan.rough_bed else None
    # Rebound corrections sample the spin-up too (their rebounds shape the flume's state).
    corrects = wet is not None or rough is not None
    tracks_bytes: int | None = None
    if plan.checkpoint is not None:
        resumed = checkpoints.resume(Path(plan.checkpoint), detector, out, ranks, earlier)
        earlier = resumed.earlier
        impacts_bytes, stats_bytes = resumed.impacts_bytes, resumed.stats_bytes
        spinup = SpinupState.from_checkpoint(resumed.spinup)
        contacts.load_state(resumed.bank_contacts)
        with np.load(plan.checkpoint, allow_pickle=False) as saved:
            if wet is not None:
                wet.load_state(saved)
            if rough is not None:
                rough.load_state(saved)
            if plan.track_stride and "tracks_bytes" in saved:
                tracks_bytes = int(float(saved["tracks_bytes"]))
                track_state = (saved["tracks_ids"], saved["tracks_flags"])
    writer = ImpactWriter(out / rank_file("impacts", ranks.rank), RECORDED_BANKS, diameter,
                          truncate_to=impacts_bytes)
    if ranks.rank == 0:
        writer.counts.update(earlier["impacts"])
    stats_file = open_stats(out / rank_file("stats", ranks.rank), stats_bytes)
    tracks = None
    if plan.track_stride:
        tracks = TrackRecorder(out / TRACKS_FILE, plan.track_stride, plan.track_steps,
                               drag.sampler, 0.5 * diameter, truncate_to=tracks_bytes)
        if tracks_bytes is not None:
            tracks.load_state(*track_state)
    row_counts = RowCounts(out, ranks.rank, sample_steps) if mpi else None

    wall_start = time.perf_counter()
    sample_time = 0.0
    spin_wall = 0.0
    with liggghts.Liggghts(out) as lmp:
        lmp.file(out / plan.first_input)
        lmp.file(out / "in.model")
        if plan.turbulence:
            lmp.file(out / "in.turbulence")
        if wet is not None:
            lmp.file(out / WET_INPUT)
        prefilled = 0
        if plan.checkpoint is None and plan.prefill_count:
            lmp.file(out / PREFILL_INPUT)
            prefilled = plan.prefill_count
            if plan.initial_state is not None:
                set_state_velocities(lmp, plan.initial_state, ranks.sum)
            else:
                set_prefill_velocities(lmp, drag.fluid_velocity, plan.prefill_speed_m_s)
        # The row-count dump fires every sample_steps steps: during the spin-up (no
        # sampling) it is left out, and added when recording starts.
        if row_counts is not None and spinup.record_step is not None:
            lmp.file(out / MPI_INPUT)
        lmp.setup()
        if row_counts is not None:
            row_counts.clear()
        first_step = lmp.timestep_number()
        inserted_at_start, removed_at_start = _feed_counts(lmp)
        step = first_step
        drag.refresh(lmp, step // coupling_steps)
        last_report = time.perf_counter()
        rate_wall, rate_step = last_report, step

        def totals() -> tuple[float, float]:
            """(grains inserted, grains through the outlet) over every run so far."""
            inserted, removed = _feed_counts(lmp)
            return (earlier["inserted"] + inserted - inserted_at_start + prefilled,
                    earlier["removed"] + removed - removed_at_start)

        def end_step() -> int:
            """The last step: the window's end, or the cap's while spinning up."""
            start = spinup.record_step if spinup.record_step is not None else spin.max_steps
            return start + window_steps

        def phases() -> dict[str, Any]:
            """The report's description of the phases (:mod:`coupler.stages.dem.report`)."""
            return {"spinup_mode": spin.mode,
                    "record_start_t": (None if spinup.record_step is None
                                       else spinup.record_step * dt),
                    "max_spinup_s": spin.max_steps * dt, "recording_s": window_steps * dt}

        while spinup.record_step is None or step < spinup.record_step + window_steps:
            recording = spinup.record_step is not None
            if recording:
                chunk = min(sample_steps, spinup.record_step + window_steps - step)
            else:
                # Spin-up: no impact sampling, one `run` per drag refresh or snapshot
                # (and per sample with wet rebounds, which correct the spin-up's too).
                chunk = min(coupling_steps - step % coupling_steps,
                            stats_steps - step % stats_steps)
                if corrects:
                    chunk = min(chunk, sample_steps - step % sample_steps)
            lmp.run(chunk)
            step += chunk
            t = step * dt
            if recording:
                sample_start = time.perf_counter()
                nrows = None
                if row_counts is not None:
                    nrows = row_counts.count(lmp, step, out / MPI_INPUT)
                    if (step % coupling_steps == 0
                            or step == spinup.record_step + window_steps):
                        row_counts.check(lmp, ranks, nrows, step)
                writer.add(sample_impacts(lmp, detector, t, nrows=nrows, comm=ranks.comm,
                                          refiner=refiner, wet=wet, rough=rough,
                                          index=step // sample_steps))
                contacts.update(t, detector.prev_keys)
                if tracks is not None:
                    keys = detector.prev_keys
                    tracks.update(step, t, lmp.atom_ids(), lmp.atom_array("x"),
                                  lmp.atom_array("v"),
                                  keys[keys % MESH_SLOTS == BED_MESH] // MESH_SLOTS)
                sample_time += time.perf_counter() - sample_start
            elif corrects and step % sample_steps == 0:
                sample_start = time.perf_counter()
                rebound_sample(lmp, wet, rough, step // sample_steps)
                sample_time += time.perf_counter() - sample_start
            if step % coupling_steps == 0:
                drag.refresh(lmp, step // coupling_steps)
            if step % stats_steps == 0:
                write_snapshot(lmp, stats_file, t)
            if not recording and step % coupling_steps == 0:
                if spin.mode == "auto":
                    spinup.observe(t, totals()[1], lmp.natoms(), plan.feed_per_s, ranks)
                auto_done = spinup.steady and spin.mode == "auto" and step >= spin.min_steps
                if auto_done or step >= spin.max_steps:
                    spinup.record_step = step
                    spin_wall = time.perf_counter() - wall_start
                    start_recording(lmp, detector, t, row_counts, out, ranks, refiner)
                    contacts.update(t, detector.prev_keys)
            if step % checkpoint_steps == 0 and step < end_step():
                stats_file.flush()
                inserted, removed = totals()
                checkpoints.write_checkpoint(
                    lmp, out, step, detector, writer, stats_file.tell(),
                    {"inserted": inserted, "removed": removed,
                     "wall_s": earlier["wall_s"] + (time.perf_counter() - wall_start)},
                    ranks, spinup.as_checkpoint(), bank_contacts=contacts.state(),
                    extra={**({} if wet is None else wet.state()),
                           **({} if rough is None else rough.state()),
                           **({} if tracks is None else tracks.state())})
            now = time.perf_counter()
            # Rank 0's clock decides, so that every rank joins the reductions; under
            # MPI it is asked on drag-refresh steps only (one collective fewer per sample).
            if (not mpi or step % coupling_steps == 0) and ranks.bcast(
                    now - last_report >= plan.progress_every_s):
                rate = (step - rate_step) / (now - rate_wall)
                rate_wall, rate_step = now, step
                # No ETA while an auto spin-up lasts: its end is not known.
                spinning_up = spinup.record_step is None and spin.mode == "auto"
                report({"t": t, "total_t": end_step() * dt, "grains": lmp.natoms(),
                        "impacts": ranks.sum(sum(writer.counts.values())), "steps_per_s": rate,
                        "eta_s": (None if spinning_up
                                  else (end_step() - step) / rate if rate > 0 else None),
                        "inserted": totals()[0], "recording": spinup.record_step is not None,
                        **phases()})
                last_report = now
        inserted_total, removed_total = totals()
        ids = lmp.atom_ids()
        present = ranks.sum(len(ids))
        impacts = ranks.sum_counts(writer.counts)
        elapsed = time.perf_counter() - wall_start
        report({"t": step * dt, "total_t": step * dt, "grains": present,
                "impacts": sum(impacts.values()),
                "steps_per_s": (step - first_step) / elapsed if elapsed > 0 else 0.0,
                "eta_s": 0.0, "inserted": inserted_total, "recording": True, **phases()})
        max_id = ranks.max(int(ids.max()) if len(ids) else 0)
        inserted = round(inserted_total)
        removed = round(removed_total)
        steps_this_run = step - first_step
    writer.close()
    stats_file.close()
    if tracks is not None:
        tracks.close()
    wall = time.perf_counter() - wall_start
    filtered = ranks.sum(detector.filtered)
    sample_time, drag_time = ranks.max(sample_time), ranks.max(drag.time_s)
    # A grain lives on one rank at a time: the union of the ranks' stuck sets counts it once.
    stuck_ids = ranks.sum(sorted(contacts.stuck)) if ranks.comm is not None else contacts.stuck
    longest_contact = ranks.max(contacts.longest_s)
    mass = plan.grain_mass
    lost = inserted - present - removed
    record_step = spinup.record_step
    assert record_step is not None
    return {
        "inserted_count": inserted, "inserted_mass_kg": inserted * mass,
        "removed_count": removed + lost, "removed_mass_kg": (removed + lost) * mass,
        "removed_outlet_count": removed, "lost_count": lost,
        "present_count": present, "present_mass_kg": present * mass,
        "max_grain_id": max_id,
        "impacts": impacts,
        "bed_impacts_below_threshold": filtered,
        # Grains in continuous bank contact (every sample) for longer than STUCK_AFTER_S
        # during the recording window (coupler.stages.dem.stuck).
        "stuck_grains": len(set(stuck_ids)),
        "stuck_after_s": contacts.threshold_s,
        "longest_bank_contact_s": longest_contact,
        # The recording window: impacts.csv holds t >= spinup_s; duration_s is the
        # window (eq 30's T_s), simulated_s the end time of the run.
        "spinup_s": record_step * dt, "recording_s": window_steps * dt,
        "duration_s": window_steps * dt,
        "simulated_s": step * dt, "spinup_mode": spin.mode, "spinup_steady": spinup.steady,
        "spinup_wall_this_run_s": spin_wall, "prefill_count": spinup.prefill_count,
        "turbulence": case.dem.turbulence,
        "restitution": case.dem.restitution,
        # Rebounds whose normal speed coupler.stages.dem.wet scaled to their Stokes number.
        "wet_rebounds": 0 if wet is None else wet.corrected,
        "lift": case.dem.lift,
        "bed_roughness": case.dem.bed_roughness,
        # Rough-bed rebounds (coupler.stages.dem.roughbed): landings and bumps met sliding.
        "rough_landings": 0 if rough is None else rough.landings,
        "rough_bumps": 0 if rough is None else rough.bumps,
        "track_rows": 0 if tracks is None else tracks.rows,
        "dt_s": dt, "steps": step,
        "steps_this_run": steps_this_run, "wall_s": wall + earlier["wall_s"],
        "wall_this_run_s": wall,
        "steps_per_s": steps_this_run / wall if wall > 0 else None,
        "sampling_s": sample_time, "drag_refresh_s": drag_time,
        "impacts_bytes": (out / "impacts.csv").stat().st_size,
        "nprocs": ranks.size,
        "impact_files": [rank_file("impacts", r) for r in range(ranks.size)],
    }


# -- entry point ----------------------------------------------------------------------
def run_dem(case: Case, run_dir: str | Path, out_dir: str | Path, *, resume: bool = False,
            nprocs: int = 1, progress: Callable[[Progress], None] | None = None
            ) -> dict[str, Any]:
    """Run the DEM stage and write ``impacts.csv``, ``stats.csv`` and the DEM summary.

    Args:
        case: The validated case.
        run_dir: The run directory (reads ``geometry/`` and ``flow/``).
        out_dir: Where the stage writes (``log.liggghts``, ``restart/``, records).
        resume: Continue from the newest checkpoint in ``out_dir/restart``.
        nprocs: MPI ranks; 1 runs the library in a child process, more run
            ``mpirun -np nprocs`` (needs Open MPI and mpi4py).
        progress: Callback receiving :class:`~coupler.progress.Progress`
            (:func:`coupler.stages.dem.report.dem_progress`).

    Returns:
        The summary (also written into ``out_dir`` as the DEM summary): the contract's
        ``inserted_count/_mass_kg``, ``removed_count/_mass_kg`` (through the outlet
        plus ``lost_count``, grains that left the box some other way, normally 0),
        ``present_count/_mass_kg`` (inserted = present + removed exactly),
        ``impacts`` per bank, ``duration_s``, ``dt_s``, ``steps``, ``contact``
        (coupler.case.contact constants), ``wall_s``; and run details (``steps_per_s``,
        ``impact_sample_steps``, ``bed_impacts_below_threshold``, ``resumed_from``,
        ``nprocs``, ``impact_files``).  The recording window: ``spinup_s``
        (simulated time at which recording began; ``impacts.csv`` holds only
        ``t >= spinup_s``, ``stats.csv`` the whole run), ``recording_s`` (its
        length, eq 30's T_s; ``duration_s`` is the same), ``simulated_s`` (end
        time), ``spinup_mode``, ``spinup_steady`` (false: the auto spin-up hit
        ``dem.max_spinup_s``), ``prefill_count``, ``turbulence``.

    Raises:
        DEMError: Bad set-up (time step, feed box), a LIGGGHTS ERROR or a crash.
        RunLockedError: Another process writes ``out_dir`` (a second writer would
            append to its records).
    """
    run_dir, out_dir = Path(run_dir).resolve(), Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    if nprocs < 1:
        raise DEMError(f"nprocs must be >= 1, not {nprocs}")
    # One writer: this process holds out_dir/.writer for the whole stage, its solver
    # processes each their own lock (recording.lock_rank_files), so neither a second
    # stage process nor a solver child that outlived an earlier one can be writing here.
    with process.stage_writer(out_dir):
        return _run_dem(case, run_dir, out_dir, resume=resume, nprocs=nprocs,
                        progress=progress)


def _run_dem(case: Case, run_dir: Path, out_dir: Path, *, resume: bool, nprocs: int,
             progress: Callable[[Progress], None] | None) -> dict[str, Any]:
    plan = prepare_stage(case, run_dir, out_dir, resume, nprocs)

    def relay(report: dict[str, Any]) -> None:
        if progress is not None:
            progress(dem_progress(report))

    if nprocs == 1:
        result = liggghts.run_in_child(_worker, plan, out_dir, on_message=relay)
    else:
        result = liggghts.run_mpi(_worker, plan, out_dir, nprocs, on_message=relay)
    summary: dict[str, Any] = {
        **result,
        "contact": plan.contact,
        "lid_height_m": plan.lid_height_m,
        "mode": case.dem.mode,
        "feed_mass_rate_kg_s": plan.massrate_kg_s,
        "insert_every_steps": plan.insert_every,
        "grains_per_insertion": plan.grains_per_insertion,
        "impact_sample_steps": plan.sample_steps,
        "coupling_steps": plan.coupling_steps,
        "prefill_speed_m_s": plan.prefill_speed_m_s,
        "bed_min_normal_speed_m_s": BED_MIN_NORMAL_SPEED_M_S,
        # Relative to the stage directory: the pipeline renames dem.partial to dem.
        "resumed_from": (None if plan.checkpoint is None
                         else str(Path(plan.checkpoint).relative_to(out_dir))),
    }
    if not summary["spinup_steady"]:
        log.warning("dem: the auto spin-up reached dem.max_spinup_s = %g s before the flume "
                    "was steady (coupler.stages.dem.steady); recording began at t = %.3g s anyway",
                    case.dem.max_spinup_s, summary["spinup_s"])
    write_text(summary_path(out_dir), json.dumps(summary, indent=2))
    return summary
