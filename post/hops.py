"""Saltation hops of the tracked grains, against Sklar and Dietrich (2004).

The DEM writes ``RUN/dem/tracks.csv`` (rank R >= 1 of an MPI run ``tracks-R.csv``,
named by :func:`coupler.contracts.records.rank_file`) for a subset of the grains,
columns :data:`TRACK_COLUMNS`:

* ``t`` simulated time (s), ``id`` grain id;
* ``s``, ``n`` channel coordinates (m, ``n`` positive to the left);
* ``gap`` height of the grain's bottom above the local bed (m, about zero or
  slightly negative in contact);
* ``us`` velocity along the local centreline tangent (m/s);
* ``bed`` 1 when the grain touches the bed at that sample, else 0.

A row is written when a grain's ``bed`` flag changes (and at its first sample) and
every track interval (about 1 ms) while it is off the bed.  A sliding grain writes
nothing, so one hop reads as a take-off row (``bed = 0``, the first sample without
contact), the airborne rows, and a landing row (``bed = 1``, the first sample in
contact): :func:`hop_table`.

Sklar and Dietrich (2004, Water Resour. Res. 40, W06301) fitted saltation
trajectories in terms of the excess transport stage ``T = tau*/tau*_c - 1``:
hop height ``H_s/d = 1.44 T^0.50``, hop length ``L_s/d = 8.0 T^0.88`` and hop speed
``u_s/sqrt(R g d) = 1.56 T^0.56`` with ``R = rho_s/rho_w - 1``
(:func:`sklar_dietrich`).  Their ``u_s`` is the length over the duration of a mean
hop, which :func:`hop_summary` gives as ``mean_speed_m_s``
(``sum(length) / sum(duration)``); the mean of the per-hop speeds
(``mean_of_hop_speeds_m_s``) weights short hops as much as long ones and is
reported beside it only.

:func:`speed_spread` is the spread of the grain speeds in the ``stats.csv``
snapshots, which every run has (the track record is newer).
"""

from __future__ import annotations

import io
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from coupler.contracts.records import complete_length, rank_file
from coupler.errors import PostError

__all__ = [
    "HOP_COLUMNS",
    "TRACK_COLUMNS",
    "TRACK_STEM",
    "hop_summary",
    "hop_table",
    "read_tracks",
    "sklar_dietrich",
    "sklar_dietrich_dimensional",
    "speed_spread",
    "track_files",
]

log = logging.getLogger(__name__)

TRACK_STEM = "tracks"
TRACK_COLUMNS: tuple[str, ...] = ("t", "id", "s", "n", "gap", "us", "bed")
HOP_COLUMNS: tuple[str, ...] = (
    "id", "t_start", "t_end", "s_start", "s_end", "n_start", "n_end",
    "duration_s", "length_m", "height_m", "speed_m_s",
)
_INT_COLUMNS = ("id", "bed")


# -- Sklar and Dietrich (2004) ----------------------------------------------------

def sklar_dietrich(transport_stage: float) -> tuple[float, float, float]:
    """Dimensionless saltation hop of Sklar and Dietrich (2004).

    Args:
        transport_stage: Excess transport stage ``T = tau*/tau*_c - 1``.

    Returns:
        ``(H_s/d, L_s/d, u_s/sqrt(R g d))``: ``1.44 T^0.50``, ``8.0 T^0.88`` and
        ``1.56 T^0.56``.

    Raises:
        ValueError: ``transport_stage`` is not > 0 (no saltation at or below the
            threshold of motion).
    """
    stage = float(transport_stage)
    if not stage > 0:
        raise ValueError(f"transport_stage = {transport_stage!r} (allowed: > 0; at or below "
                         "the threshold of motion the fits predict no saltation)")
    return 1.44 * stage**0.50, 8.0 * stage**0.88, 1.56 * stage**0.56


def sklar_dietrich_dimensional(shields: float, critical_shields: float, d: float, R: float,
                               g: float) -> dict[str, float]:
    """The hop of :func:`sklar_dietrich` in metres and metres per second.

    Args:
        shields: Shields number of the flow, ``tau*``.
        critical_shields: Critical Shields number, ``tau*_c`` (> 0).
        d: Grain diameter (m, > 0).
        R: Submerged specific gravity ``rho_s/rho_w - 1`` (> 0).
        g: Gravity (m/s^2, > 0).

    Returns:
        ``hop_height_m``, ``hop_length_m``, ``hop_speed_m_s`` and ``transport_stage``
        (``T = tau*/tau*_c - 1``).

    Raises:
        ValueError: A non-positive input, or a Shields number at or below the
            critical one (``T <= 0``).
    """
    for name, value in (("critical_shields", critical_shields), ("d", d), ("R", R), ("g", g)):
        if not float(value) > 0:
            raise ValueError(f"{name} = {value!r} (allowed: > 0)")
    stage = float(shields) / float(critical_shields) - 1.0
    height, length, speed = sklar_dietrich(stage)
    return {
        "hop_height_m": height * d,
        "hop_length_m": length * d,
        "hop_speed_m_s": speed * math.sqrt(R * g * d),
        "transport_stage": stage,
    }


# -- the track record -----------------------------------------------------------

def track_files(dem_dir: str | Path) -> list[Path]:
    """The track records of a DEM output directory, rank 0 first, then by rank.

    Only names that :func:`coupler.contracts.records.rank_file` writes count
    (``tracks.csv``, ``tracks-R.csv``).
    """
    found: list[tuple[int, Path]] = []
    for path in Path(dem_dir).glob(f"{TRACK_STEM}*.csv"):
        tail = path.name[len(TRACK_STEM):-len(".csv")]
        rank = 0 if tail == "" else int(tail[1:]) if tail[1:].isdigit() else -1
        if rank >= 0 and rank_file(TRACK_STEM, rank) == path.name and path.is_file():
            found.append((rank, path))
    return [p for _, p in sorted(found)]


def _empty_tracks() -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=np.int64 if c in _INT_COLUMNS else np.float64)
                         for c in TRACK_COLUMNS})


def _read_track_file(path: Path) -> pd.DataFrame:
    """One track file, complete lines only; malformed lines are skipped with a warning."""
    size = path.stat().st_size
    usable = complete_length(path)
    if usable < size:
        log.warning("%s: skipping a final partial line of %d bytes (run killed while writing?)",
                    path, size - usable)
    if usable == 0:
        return _empty_tracks()
    with path.open("rb") as fh:
        data = fh.read(usable)
    header = data.split(b"\n", 1)[0].decode("utf-8", "replace").strip()
    if tuple(h.strip() for h in header.split(",")) != TRACK_COLUMNS:
        raise PostError(f"{path}: header {header!r} is not {','.join(TRACK_COLUMNS)!r}")
    # Floats first, ids and flags included: a short line then reads as NaNs to drop,
    # not as a parse error of an integer column.
    try:
        frame = pd.read_csv(io.BytesIO(data), dtype=np.float64, engine="c")
    except (ValueError, pd.errors.ParserError) as exc:
        log.warning("%s: malformed lines (%s); reparsing and skipping them", path, exc)
        frame = pd.read_csv(io.BytesIO(data), dtype=str, engine="python", on_bad_lines="skip")
        frame = frame.apply(pd.to_numeric, errors="coerce")
    bad = ~np.isfinite(frame.to_numpy(np.float64)).all(axis=1)
    if bad.any():
        log.warning("%s: skipped %d malformed line(s)", path, int(bad.sum()))
        frame = frame[~bad]
    flag = frame["bed"].to_numpy(np.float64)
    odd = (flag != 0) & (flag != 1)
    if odd.any():
        raise PostError(f"{path}: bed = {float(flag[odd][0]):g} in {int(odd.sum())} row(s) "
                        "(allowed: 0 or 1)")
    for name in _INT_COLUMNS:
        frame[name] = frame[name].astype(np.int64)
    return frame.reset_index(drop=True)


def read_tracks(dem_dir: str | Path) -> pd.DataFrame:
    """Every track file of a DEM output directory (or the one CSV named) as one table.

    A cut last line is skipped, as in :mod:`coupler.contracts.records`.

    Args:
        dem_dir: ``RUN/dem``, or one track CSV file.

    Returns:
        The columns of :data:`TRACK_COLUMNS` (``id`` and ``bed`` int64), sorted by
        ``(t, id)`` (stable: a grain's rows of equal time keep their file order);
        empty, with these columns, when the files hold no rows.

    Raises:
        PostError: No track file (a run made before the record existed), a file
            with the wrong header, or a ``bed`` flag other than 0 and 1.
    """
    path = Path(dem_dir)
    files = [path] if path.suffix == ".csv" and path.is_file() else track_files(path)
    if not files:
        raise PostError(f"no {TRACK_STEM}*.csv in {dem_dir} (the DEM did not track grains; "
                        "runs before the track record have none)")
    frames = [f for f in (_read_track_file(p) for p in files) if len(f)]
    if not frames:
        return _empty_tracks()
    table = pd.concat(frames, ignore_index=True)
    if len(frames) > 1 or not table["t"].is_monotonic_increasing:
        table = table.sort_values(["t", "id"], kind="stable", ignore_index=True)
    return table


# -- hops -----------------------------------------------------------------------

def _grain_order(ids: NDArray[np.int64], t: NDArray[np.float64]) -> NDArray[np.intp]:
    """Stable order by ``(id, t)``: rows of equal ``(id, t)`` keep their input order."""
    order = np.argsort(t, kind="stable")
    return order[np.argsort(ids[order], kind="stable")]


def hop_table(tracks: pd.DataFrame, min_height_m: float = 0.0) -> pd.DataFrame:
    """One row per complete hop of a tracked grain.

    A hop runs from a take-off row (``bed == 0`` after a row of the same grain with
    ``bed == 1``) to that grain's next row with ``bed == 1`` (the landing).  Dropped:
    hops no landing closes (the grain left the flume or the record ended), airborne
    rows no contact opened (a grain's first rows, falling from the feed), and hops
    lower than ``min_height_m``.

    Args:
        tracks: Rows of :data:`TRACK_COLUMNS` (:func:`read_tracks`), in any order.
        min_height_m: Lowest hop kept (m, >= 0).

    Returns:
        Columns :data:`HOP_COLUMNS`, by grain and time: ``length_m = s_end -
        s_start`` along the channel, ``duration_s = t_end - t_start``, ``height_m``
        the largest ``gap`` of the hop's rows (take-off and landing included),
        ``speed_m_s = length_m / duration_s`` (NaN for a zero duration).

    Raises:
        ValueError: ``min_height_m`` is negative or not a number.
    """
    if not min_height_m >= 0:
        raise ValueError(f"min_height_m = {min_height_m!r} (allowed: >= 0 m)")
    ids = tracks["id"].to_numpy(np.int64)
    t = tracks["t"].to_numpy(np.float64)
    order = _grain_order(ids, t)
    ids, t = ids[order], t[order]
    s = tracks["s"].to_numpy(np.float64)[order]
    n = tracks["n"].to_numpy(np.float64)[order]
    gap = tracks["gap"].to_numpy(np.float64)[order]
    contact = tracks["bed"].to_numpy(np.int64)[order] == 1

    after_contact = np.zeros(len(ids), dtype=bool)
    after_contact[1:] = contact[:-1] & (ids[1:] == ids[:-1])
    start = np.flatnonzero(~contact & after_contact)
    contacts = np.flatnonzero(contact)
    # The first contact row after each take-off; every row between is airborne.
    k = np.searchsorted(contacts, start, side="right")
    has_next = k < len(contacts)
    start = start[has_next]
    end = contacts[k[has_next]]
    same = ids[end] == ids[start]
    start, end = start[same], end[same]

    if len(start):
        # Hops are disjoint and in row order, so one reduceat over the edges
        # [start, end + 1) gives every hop's maximum (the odd segments are the gaps
        # between hops); the sentinel keeps end + 1 a valid index.
        edges = np.empty(2 * len(start), dtype=np.intp)
        edges[0::2] = start
        edges[1::2] = end + 1
        height = np.maximum.reduceat(np.append(gap, -np.inf), edges)[0::2]
    else:
        height = np.zeros(0)
    duration = t[end] - t[start]
    length = s[end] - s[start]
    speed = np.full(len(start), np.nan)
    np.divide(length, duration, out=speed, where=duration > 0)
    hops = pd.DataFrame({
        "id": ids[start], "t_start": t[start], "t_end": t[end],
        "s_start": s[start], "s_end": s[end], "n_start": n[start], "n_end": n[end],
        "duration_s": duration, "length_m": length, "height_m": height, "speed_m_s": speed,
    })
    return hops[hops["height_m"].to_numpy() >= min_height_m].reset_index(drop=True)


def hop_summary(hops: pd.DataFrame, d: float) -> dict[str, Any]:
    """Means and quantiles of a hop table (:func:`hop_table`).

    ``mean_speed_m_s`` is ``sum(length) / sum(duration)``, the speed of the mean hop:
    Sklar and Dietrich's ``u_s`` (``L_s / t_s`` of their mean hops) is compared with
    it.  ``mean_of_hop_speeds_m_s`` averages the per-hop speeds instead.

    Args:
        hops: The hop table.
        d: Grain diameter (m, > 0), for the means in diameters.

    Returns:
        ``count``, ``mean_height_m``, ``median_height_m``, ``p90_height_m``,
        ``mean_length_m``, ``mean_duration_s``, ``mean_speed_m_s``,
        ``mean_of_hop_speeds_m_s``, ``mean_height_over_d`` and
        ``mean_length_over_d``; ``None`` for each value when there is no hop.

    Raises:
        ValueError: ``d`` is not > 0.
    """
    if not d > 0:
        raise ValueError(f"d = {d!r} (allowed: a grain diameter > 0 m)")
    keys = ("mean_height_m", "median_height_m", "p90_height_m", "mean_length_m",
            "mean_duration_s", "mean_speed_m_s", "mean_of_hop_speeds_m_s",
            "mean_height_over_d", "mean_length_over_d")
    out: dict[str, Any] = {"count": len(hops)}
    if not len(hops):
        return out | dict.fromkeys(keys)
    height = hops["height_m"].to_numpy(float)
    length = hops["length_m"].to_numpy(float)
    duration = hops["duration_s"].to_numpy(float)
    speeds = hops["speed_m_s"].to_numpy(float)
    total_time = float(duration.sum())
    finite = speeds[np.isfinite(speeds)]
    mean_h = float(height.mean())
    mean_l = float(length.mean())
    return out | {
        "mean_height_m": mean_h,
        "median_height_m": float(np.median(height)),
        "p90_height_m": float(np.percentile(height, 90.0)),
        "mean_length_m": mean_l,
        "mean_duration_s": total_time / len(hops),
        "mean_speed_m_s": float(length.sum()) / total_time if total_time > 0 else None,
        "mean_of_hop_speeds_m_s": float(finite.mean()) if len(finite) else None,
        "mean_height_over_d": mean_h / d,
        "mean_length_over_d": mean_l / d,
    }


# -- grain speeds from the snapshots --------------------------------------------

def speed_spread(stats: pd.DataFrame, s_min: float | None = None, *,
                 spinup_s: float = 0.0) -> dict[str, Any]:
    """Spread of the horizontal grain speed ``|(vx, vy)|`` over the snapshots.

    Every snapshot of every grain counts once (a grain seen in ten snapshots weighs
    ten times one seen once), like the per-bin speeds of
    :func:`post.diagnostics.speed_table`; the standard deviation is the population
    one (``ddof = 0``).

    Args:
        stats: Grain snapshots, ``t, id, vx, vy`` and ``s`` (with ``s_min``):
            :func:`post.records.read_stats`.
        s_min: Only grains at ``s >= s_min`` (m), to leave out those still falling
            from the feed.
        spinup_s: Only snapshots at ``t >= spinup_s`` (the recording window).

    Returns:
        ``grain_speed_mean_m_s``, ``grain_speed_sd_m_s``, ``grain_speed_cv``
        (sd / mean, ``None`` for a zero mean), ``grain_speed_p10_m_s``,
        ``grain_speed_p90_m_s``, with the ``samples`` and ``grains`` counted and the
        cuts applied (``spinup_s``, ``s_min_m``).

    Raises:
        PostError: No snapshot is left after the cuts.
    """
    keep = stats["t"].to_numpy(float) >= spinup_s
    if s_min is not None:
        keep &= stats["s"].to_numpy(float) >= s_min
    speed = np.hypot(stats["vx"].to_numpy(float)[keep], stats["vy"].to_numpy(float)[keep])
    if not len(speed):
        cuts = ", ".join(c for c in (
            f"t >= {spinup_s:g} s",
            f"s >= {s_min:g} m" if s_min is not None else "") if c)
        raise PostError(f"no grain snapshot with {cuts} for the speed spread")
    mean = float(speed.mean())
    sd = float(speed.std())
    p10, p90 = np.percentile(speed, [10.0, 90.0])
    return {
        "grain_speed_mean_m_s": mean,
        "grain_speed_sd_m_s": sd,
        "grain_speed_cv": sd / mean if mean > 0 else None,
        "grain_speed_p10_m_s": float(p10),
        "grain_speed_p90_m_s": float(p90),
        "samples": len(speed),
        "grains": int(pd.unique(stats["id"].to_numpy()[keep]).size),
        "spinup_s": float(spinup_s),
        "s_min_m": None if s_min is None else float(s_min),
    }
