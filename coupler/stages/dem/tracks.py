"""Grain tracks for the hops (``dem.track_stride``): ``tracks.csv``, read by :mod:`post.hops`.

The grains whose id is a multiple of ``dem.track_stride`` are followed through the
recording window at every impact sample.  A row ``t, id, s, n, gap, us, bed`` is
written

* when a tracked grain's bed contact begins or ends (``bed`` 1 or 0; the take-off
  and the landing of a hop, at the sampling interval of a third of a contact time),
  and at the first sample that sees the grain;
* every ``dem.track_interval_s`` while it is off the bed (the hop's height).

A grain sliding on the bed writes nothing between its contact changes, so the file
stays small.  ``s, n`` are the channel coordinates of the centre, ``gap`` the height
of the grain's bottom above the local bed (``zeta - d/2``), ``us`` the velocity
along the local centreline tangent.  One rank only (the file is cut back to the
checkpoint on resume, as ``impacts.csv`` is).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from coupler.stages.flow.sampler import FlowSampler

__all__ = ["HEADER", "TRACKS_FILE", "TrackRecorder"]

TRACKS_FILE = "tracks.csv"
HEADER = "t,id,s,n,gap,us,bed\n"
_EMPTY = np.zeros(0, np.int64)


class TrackRecorder:
    """Writes ``tracks.csv`` (module docstring).

    Args:
        path: The file.
        stride: Tracked grains: ``id % stride == 0``.
        interval_steps: Steps between rows of a grain off the bed.
        sampler: The flow sampler (its centreline inverse and slope).
        radius: Grain radius (m).
        truncate_to: Resume: cut the file back to this size (``None``: a new file).
    """

    def __init__(self, path: Path, stride: int, interval_steps: int, sampler: FlowSampler,
                 radius: float, truncate_to: int | None = None) -> None:
        self.path = path
        self.stride = int(stride)
        self.interval_steps = int(interval_steps)
        self.sampler = sampler
        self.radius = float(radius)
        if truncate_to is None:
            self._file = path.open("w", encoding="utf-8")
            self._file.write(HEADER)
        else:
            with path.open("r+b") as raw:
                raw.truncate(truncate_to)
            self._file = path.open("a", encoding="utf-8")
        self.ids = _EMPTY.copy()
        """Tracked grains seen so far (sorted) and their last bed flag."""
        self.flags = np.zeros(0, bool)
        self.rows = 0

    def update(self, step: int, t: float, ids: NDArray[np.int64], x: NDArray[np.float64],
               v: NDArray[np.float64], bed_ids: NDArray[np.int64]) -> None:
        """One sample: this process's grains and the ids of those touching the bed."""
        mine = np.flatnonzero(ids % self.stride == 0)
        if len(mine) == 0:
            return
        gid = ids[mine]
        bed = np.isin(gid, bed_ids)
        if len(self.ids):
            pos = np.minimum(np.searchsorted(self.ids, gid), len(self.ids) - 1)
            known = self.ids[pos] == gid
            # An unknown grain's "last" flag differs from its flag: its first row is written.
            last = np.where(known, self.flags[pos], ~bed)
        else:
            known, last = np.zeros(len(gid), bool), ~bed
        write = (last != bed) | (~bed & (step % self.interval_steps == 0))
        if not known.all():
            all_ids = np.concatenate([self.ids, gid[~known]])
            all_flags = np.concatenate([self.flags, bed[~known]])
            srt = np.argsort(all_ids)
            self.ids, self.flags = all_ids[srt], all_flags[srt]
        self.flags[np.searchsorted(self.ids, gid)] = bed
        if not write.any():
            return
        rows = mine[write]
        xs = x[rows]
        s, n, ct, st = self.sampler.inverse.to_sn_tangent(xs)
        gap = xs[:, 2] + self.sampler.slope * s - self.radius
        us = v[rows, 0] * ct + v[rows, 1] * st
        block = np.column_stack([np.full(len(rows), t), ids[rows], s, n, gap, us,
                                 bed[write].astype(float)])
        np.savetxt(self._file, block, fmt=["%.9g", "%d", "%.7g", "%.6g", "%.5g", "%.5g", "%d"],
                   delimiter=",")
        self.rows += len(rows)

    def flush(self) -> int:
        """Flush and return the file's size (for checkpoints)."""
        self._file.flush()
        return self._file.tell()

    def close(self) -> None:
        self._file.close()

    # -- checkpoints ---------------------------------------------------------------------
    def state(self) -> dict[str, NDArray[np.float64]]:
        """The file size and the grains' last flags."""
        return {"tracks_bytes": np.array(float(self.flush())),
                "tracks_ids": self.ids.astype(float), "tracks_flags": self.flags.astype(float)}

    def load_state(self, ids: NDArray[np.float64], flags: NDArray[np.float64]) -> None:
        """Restore the last flags (the file was cut back by the constructor)."""
        self.ids = np.asarray(ids).astype(np.int64)
        self.flags = np.asarray(flags) > 0.5
