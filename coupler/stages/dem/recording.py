"""The DEM's records as each process writes them: impact samples, snapshots, MPI reductions.

Impacts (``docs/ARCHITECTURE.md``): every ``sample_steps`` steps each process reads
its wall contacts and grain velocities into the
:class:`~coupler.stages.dem.impacts.ImpactDetector` (:func:`sample_impacts`), which
writes the new contacts through an :class:`~coupler.stages.dem.impacts.ImpactWriter`;
snapshots go to ``stats.csv`` (:func:`write_snapshot`).  Under MPI every rank writes
its own files (:func:`coupler.contracts.records.rank_file`), takes its wall-contact
row count from a per-rank ``dump local`` (``in.mpi``, :class:`RowCounts`) and joins
the reductions of :class:`Ranks`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from coupler.adapters import process
from coupler.contracts.records import STATS_COLUMNS
from coupler.errors import DEMError, RunLockedError
from coupler.stages.dem.impacts import (
    BedRefiner,
    ImpactBatch,
    ImpactDetector,
    read_wall_contacts,
    wall_contact_count,
)
from coupler.stages.dem.roughbed import RoughBed
from coupler.stages.dem.wet import WetRebound, read_pair_contacts

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from coupler.adapters import liggghts

__all__ = ["BED_MESH", "MESH_ORDER", "MPI_INPUT", "RECORDED_BANKS", "Ranks", "RowCounts",
           "lock_rank_files", "open_stats", "rebound_sample", "sample_impacts", "start_recording",
           "wet_sample", "write_snapshot"]

MESH_ORDER = ("bed", "leftBank", "rightBank", "lid", "inlet")
"""Meshes of the wall fix, in the order of compute wall/gran/local's mesh index."""
RECORDED_BANKS = {0: "bed", 1: "left", 2: "right"}
BED_MESH = MESH_ORDER.index("bed")
MPI_INPUT = "in.mpi"
"""The per-rank row-count dump (``templates/liggghts/flume_mpi.in``), in the stage directory."""


class Ranks:
    """This process's place in the run: rank 0 of 1 without MPI, else the communicator's.

    Args:
        comm: The MPI communicator, or ``None`` without MPI.
    """

    def __init__(self, comm: Any) -> None:
        self.comm = comm
        self.rank = 0 if comm is None else int(comm.Get_rank())
        self.size = 1 if comm is None else int(comm.Get_size())

    def sum(self, value: Any) -> Any:
        """The sum over the ranks (on every rank)."""
        return value if self.comm is None else self.comm.allreduce(value)

    def max(self, value: Any) -> Any:
        """The maximum over the ranks (on every rank)."""
        return value if self.comm is None else max(self.comm.allgather(value))

    def sum_counts(self, counts: dict[str, int]) -> dict[str, int]:
        """Counts per key, summed over the ranks (on every rank)."""
        if self.comm is None:
            return dict(counts)
        every = self.comm.allgather(dict(counts))
        return {key: sum(c[key] for c in every) for key in counts}

    def bcast(self, value: Any) -> Any:
        """Rank 0's value (on every rank)."""
        return value if self.comm is None else self.comm.bcast(value, root=0)

    def gather(self, value: Any) -> list[Any] | None:
        """Values of every rank on rank 0 (``None`` elsewhere)."""
        return [value] if self.comm is None else self.comm.gather(value, root=0)


def lock_rank_files(out: Path, ranks: Ranks) -> int | None:
    """Each rank's writer lock, taken before any file is touched (held until exit).

    Returns:
        The lock's descriptor (kept open by the caller).

    Raises:
        RunLockedError: On every rank, when a process of an earlier run still
            writes ``out`` (no rank then writes anything).
    """
    try:
        fd: int | None = process.child_writer(out, ranks.rank)
        refused = ""
    except RunLockedError as exc:
        fd, refused = None, str(exc)
    if ranks.comm is not None:
        refused = next((r for r in ranks.comm.allgather(refused) if r), "")
    if refused:
        if fd is not None:
            os.close(fd)
        raise RunLockedError(refused)
    return fd


class RowCounts:
    """Per-rank wall-contact row counts from the per-rank ``dump local`` files of ``in.mpi``.

    ``compute reduce`` is global, so under MPI each rank counts its own rows from
    the dump, and the counts are checked against the global one on every
    drag-refresh step (:meth:`check`).

    Args:
        out: The stage directory (the dumps go to ``out/.mpi/cw``).
        rank: This process's rank.
        sample_steps: The dump's period (the impact sampling interval).
    """

    def __init__(self, out: Path, rank: int, sample_steps: int) -> None:
        self.dir = out / ".mpi" / "cw"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.rank = rank
        self.sample_steps = sample_steps
        self.forced = 0

    def clear(self) -> None:
        """Remove this rank's dumps of an earlier run."""
        for f in self.dir.glob(f"rank{self.rank}.step*.txt"):
            f.unlink()

    def count(self, lmp: liggghts.Liggghts, step: int, mpi_input: Path) -> int:
        """Rows of this rank at ``step`` (every rank calls this at the same steps)."""
        if step % self.sample_steps:
            # Off the dump's period (the last, partial chunk): write it now, at set-up.
            lmp.command("undump cwcount")
            lmp.file(mpi_input)
            lmp.command("dump_modify cwcount first yes")
            lmp.command("run 0 post no")
            self.forced += 1
        path = os.path.join(self.dir, f"rank{self.rank}.step{step}.txt")
        # os-level calls: this runs every sample (a third of the cost of pathlib).
        chunks = []
        try:
            fd = os.open(path, os.O_RDONLY)
            try:
                while chunk := os.read(fd, 1 << 20):
                    chunks.append(chunk)
            finally:
                os.close(fd)
            os.unlink(path)
        except OSError as exc:
            raise DEMError(f"rank {self.rank}: no wall-contact count for step {step} "
                           f"({path}: {exc})") from None
        data = b"".join(chunks)
        # LIGGGHTS 3.8 writes the header (with the global count) on rank 0 only:
        # count the rows, one line each, after the header if there is one.
        head = data.find(b"ITEM: ENTRIES")
        if head >= 0:
            data = data[data.find(b"\n", head) + 1:]
        return data.count(b"\n")

    @staticmethod
    def check(lmp: liggghts.Liggghts, ranks: Ranks, rows: int, step: int) -> None:
        """The ranks' counts must add up to the global count of ``read_wall_contacts``."""
        expected = wall_contact_count(lmp)
        got = ranks.sum(rows)
        if got != expected:
            raise DEMError(f"step {step}: the ranks' wall-contact rows add up to {got}, "
                           f"the global count is {expected}")


def sample_impacts(lmp: liggghts.Liggghts, det: ImpactDetector, t: float, *,
                   nrows: int | None = None, comm: Any = None,
                   refiner: BedRefiner | None = None,
                   wet: WetRebound | None = None, rough: RoughBed | None = None,
                   index: int = 0) -> ImpactBatch:
    """One impact sample: this process's wall contacts and grain velocities into ``det``.

    The production loop and ``coupler.bench.dem`` both call this after every
    ``sample_steps``-step ``run``.

    Args:
        lmp: The running LIGGGHTS instance.
        det: The detector (holds the previous sample).
        t: Simulated time of the sample (s).
        nrows: This rank's contact-row count under MPI (``None``: serial, from
            the global reductions).
        comm: The MPI communicator, or ``None``.
        refiner: Maps bed impacts on the coarse DEM bed to the geometry's triangles.
        wet: Wet rebounds: the rebounds that ended since the last sample are corrected
            (the detector keeps the corrected velocities).
        rough: The rough bed's rebounds (:mod:`coupler.stages.dem.roughbed`), after the
            wet ones.
        index: The sample index (``step // sample_steps``; keys the rough bed's stream).

    Returns:
        The new impacts.
    """
    rows = read_wall_contacts(lmp, nrows=nrows)
    ids, v = lmp.atom_ids(), lmp.atom_array("v")
    batch = det.update(t, rows, ids, v, comm=comm)
    if wet is not None or rough is not None:
        corrected = rebound_sample(lmp, wet, rough, index, rows, ids, v)
        if corrected is not None:
            det.prev_v = corrected
    if refiner is not None and len(batch):
        bed = batch.mesh == BED_MESH
        if np.any(bed):
            batch.tri[bed] = refiner.fine_index(batch.tri[bed], batch.point[bed])
    return batch


def wet_sample(lmp: liggghts.Liggghts, wet: WetRebound, rows: NDArray[np.float64] | None = None,
               ids: NDArray[np.int64] | None = None, v: NDArray[np.float64] | None = None,
               ) -> NDArray[np.float64] | None:
    """One wet-rebound sample (:mod:`coupler.stages.dem.wet`): the rebounds that ended are
    written back; returns the corrected velocities (``None``: nothing ended).

    Without ``rows``, ``ids`` and ``v`` (the spin-up, which records no impacts) they are read
    here; one rank only.
    """
    return rebound_sample(lmp, wet, None, 0, rows, ids, v)


def rebound_sample(lmp: liggghts.Liggghts, wet: WetRebound | None, rough: RoughBed | None,
                   index: int, rows: NDArray[np.float64] | None = None,
                   ids: NDArray[np.int64] | None = None, v: NDArray[np.float64] | None = None,
                   ) -> NDArray[np.float64] | None:
    """One sample of the rebound corrections: wet (:mod:`coupler.stages.dem.wet`), then the
    rough bed's (:mod:`coupler.stages.dem.roughbed`); the corrected velocities are written
    back and returned (``None``: nothing changed).

    Without ``rows``, ``ids`` and ``v`` (the spin-up, which records no impacts) they are read
    here; one rank only.
    """
    if rows is None:
        rows = read_wall_contacts(lmp)
    if ids is None or v is None:
        ids, v = lmp.atom_ids(), lmp.atom_array("v")
    x = lmp.atom_array("x")
    corrected = None
    if wet is not None:
        corrected = wet.update(rows, read_pair_contacts(lmp), ids, x, v)
    if rough is not None:
        omega = lmp.atom_array("omega") if rough.spin else None
        bumped = rough.update(rows, ids, x, v if corrected is None else corrected, index,
                              omega)
        if rough.omega_out is not None:
            lmp.set_atom_array("omega", rough.omega_out)
        if bumped is not None:
            corrected = bumped
            if wet is not None:
                # The wet rebounds' next approach speeds start from the bumped velocities.
                wet.prev_v = bumped
    if corrected is not None:
        lmp.set_atom_array("v", corrected)
    return corrected


def start_recording(lmp: liggghts.Liggghts, det: ImpactDetector, t: float,
                    counter: RowCounts | None, out: Path, ranks: Ranks,
                    refiner: BedRefiner | None) -> None:
    """End of the spin-up: the detector learns the current contacts, none is recorded.

    Contacts present now are not impacts of the window; the next sample records the
    contacts that begin after it.  Under MPI the row-count dump starts here.
    """
    nrows = None
    if counter is not None:
        lmp.file(out / MPI_INPUT)
        lmp.command("dump_modify cwcount first yes")
        lmp.command("run 0 post no")
        lmp.command("dump_modify cwcount first no")
        nrows = counter.count(lmp, lmp.timestep_number(), out / MPI_INPUT)
    sample_impacts(lmp, det, t, nrows=nrows, comm=ranks.comm, refiner=refiner)
    det.filtered = 0


def open_stats(path: Path, size: int | None) -> IO[str]:
    """This process's ``stats.csv`` for appending: new with its header, or cut back to
    ``size`` bytes (a resumed run's checkpoint)."""
    if size is None or not path.exists():
        path.write_text(",".join(STATS_COLUMNS) + "\n", encoding="ascii")
    else:
        with open(path, "r+b") as f:
            f.truncate(size)
    return open(path, "a", encoding="ascii")


def write_snapshot(lmp: liggghts.Liggghts, stats: IO[str], t: float) -> None:
    """One ``stats.csv`` snapshot of this process's grains: ``t, id, x, y, z, vx, vy, vz``."""
    ids = lmp.atom_ids()
    v = lmp.atom_array("v")
    x = lmp.atom_array("x")
    block = np.column_stack([np.full(len(ids), t), ids, x, v])
    np.savetxt(stats, block, fmt=["%.12g", "%d"] + ["%.9g"] * 6, delimiter=",")
