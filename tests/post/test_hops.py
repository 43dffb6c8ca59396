"""Saltation hops from the track record, Sklar and Dietrich's fits, the grain-speed spread.

The hop tests build track records of ballistic hops with known answers
(:func:`ballistic_tracks`): between a take-off and a landing the grain's bottom
follows ``gap(tau) = w0 tau - g tau^2 / 2`` exactly, sampled every
:data:`DT` like the DEM's track interval, with exact take-off and landing rows, at a
constant speed ``u`` along s.  ``tests/data/post/tracks_small.csv`` is that record
written by :func:`write_tracks_small`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from coupler.case.config import Case
from coupler.contracts.records import rank_file
from coupler.errors import PostError
from post.hops import (
    HOP_COLUMNS,
    TRACK_COLUMNS,
    hop_summary,
    hop_table,
    read_tracks,
    sklar_dietrich,
    sklar_dietrich_dimensional,
    speed_spread,
    track_files,
)
from post.plots import plot_hop_heights

DATA = Path(__file__).resolve().parents[1] / "data" / "post"
G = 9.81
DT = 1.0e-3
D = 0.74e-3
SLIDE_SPEED = 0.1
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SAMPLING_BOUND = G * DT**2 / 8.0
"""Largest shortfall of the sampled maximum of a hop below its apex (m): the
nearest sample is at most DT / 2 from the apex, where the parabola has dropped by
``g (DT/2)^2 / 2``."""


@dataclass(frozen=True)
class Hop:
    """A hop the generator made: the answer :func:`hop_table` must find."""

    id: int
    t_start: float
    t_end: float
    s_start: float
    s_end: float
    n_start: float
    n_end: float
    height: float
    u: float


def _grain(gid: int, t0: float, s0: float, n0: float, u: float, w0s: list[float],
           slides: list[float], *, fall_from: float | None = None,
           unclosed_w0: float | None = None) -> tuple[list[tuple], list[Hop]]:
    """Rows ``(t, id, s, n, gap, us, bed)`` of one grain and the hops it made.

    ``slides[i]`` is the sliding time before hop ``i`` (and before the unclosed hop
    at the end).  ``fall_from``: the grain starts airborne at that gap, falling from
    rest (from the feed), so its first rows open no hop.
    """
    rows: list[tuple] = []
    made: list[Hop] = []
    t, s, n = t0, s0, n0
    drift = 0.01  # cross-stream speed in the air (m/s), so n_end differs from n_start

    def airborne(w0: float, t_up: float, s_up: float, n_up: float, until: float) -> None:
        k = 1
        while k * DT < until - 1e-9:
            tau = k * DT
            rows.append((t_up + tau, gid, s_up + u * tau, n_up + drift * tau,
                         w0 * tau - 0.5 * G * tau**2, u, 0))
            k += 1

    if fall_from is not None:
        rows.append((t, gid, s, n, fall_from, u, 0))
        fall = math.sqrt(2.0 * fall_from / G)
        k = 1
        while k * DT < fall - 1e-9:
            tau = k * DT
            rows.append((t + tau, gid, s + u * tau, n, fall_from - 0.5 * G * tau**2, u, 0))
            k += 1
        t, s = t + fall, s + u * fall
    rows.append((t, gid, s, n, -2.0e-6, SLIDE_SPEED, 1))
    for i, w0 in enumerate(w0s):
        t += slides[i]
        s += SLIDE_SPEED * slides[i]
        flight = 2.0 * w0 / G
        rows.append((t, gid, s, n, 0.0, u, 0))
        airborne(w0, t, s, n, flight)
        made.append(Hop(gid, t, t + flight, s, s + u * flight, n, n + drift * flight,
                        w0**2 / (2.0 * G), u))
        t, s, n = t + flight, s + u * flight, n + drift * flight
        rows.append((t, gid, s, n, 0.0, SLIDE_SPEED, 1))
    if unclosed_w0 is not None:
        t += slides[len(w0s)]
        s += SLIDE_SPEED * slides[len(w0s)]
        rows.append((t, gid, s, n, 0.0, u, 0))
        airborne(unclosed_w0, t, s, n, 0.5 * unclosed_w0 / G)
    return rows, made


def ballistic_tracks() -> tuple[pd.DataFrame, list[Hop]]:
    """Two tracked grains, interleaved in time order as one DEM rank writes them.

    Grain 7 starts on the bed, makes three hops and ends in a hop that never lands.
    Grain 3 falls from the feed (no hop: no contact opened it), lands, and makes five
    hops, one of them contact chatter 20 um high (below 0.1 d).
    """
    rows_a, hops_a = _grain(7, 0.100, 0.050, 0.004, 0.30, [0.12, 0.18, 0.09],
                            [0.020, 0.035, 0.050, 0.010], unclosed_w0=0.15)
    rows_b, hops_b = _grain(3, 0.1005, 0.040, -0.006, 0.25, [0.20, 0.02, 0.10, 0.14, 0.16],
                            [0.015, 0.004, 0.030, 0.025, 0.012], fall_from=0.004)
    table = pd.DataFrame(rows_a + rows_b, columns=list(TRACK_COLUMNS))
    table = table.sort_values("t", kind="stable", ignore_index=True)
    return table, sorted(hops_a + hops_b, key=lambda h: (h.id, h.t_start))


def write_tracks_small(path: Path) -> None:
    """Write ``tests/data/post/tracks_small.csv`` (the DEM's 9 significant digits)."""
    ballistic_tracks()[0].to_csv(path, index=False, float_format="%.9g")


def _write(directory: Path, name: str, table: pd.DataFrame) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    table.to_csv(directory / name, index=False, float_format="%.17g")
    return directory / name


# -- Sklar and Dietrich ---------------------------------------------------------

def test_sklar_dietrich_at_the_default_stage() -> None:
    shields, critical, R = 0.098, 0.03, 2650.0 / 1000.0 - 1.0
    stage = shields / critical - 1.0
    h, length, u = sklar_dietrich(stage)
    assert h == pytest.approx(1.44 * stage**0.5, rel=1e-12)
    assert length == pytest.approx(8.0 * stage**0.88, rel=1e-12)
    assert u == pytest.approx(1.56 * stage**0.56, rel=1e-12)
    dim = sklar_dietrich_dimensional(shields, critical, D, R, G)
    assert dim["transport_stage"] == pytest.approx(stage, rel=1e-12)
    assert dim["hop_height_m"] == pytest.approx(1.44 * math.sqrt(stage) * D, rel=1e-12)
    assert dim["hop_length_m"] == pytest.approx(8.0 * stage**0.88 * D, rel=1e-12)
    assert dim["hop_speed_m_s"] == pytest.approx(
        1.56 * stage**0.56 * math.sqrt(R * G * D), rel=1e-12)
    # The numbers quoted for the default case: H 1.6 mm, L 12 mm, u 0.27 m/s.
    assert dim["hop_height_m"] == pytest.approx(1.6e-3, abs=0.05e-3)
    assert dim["hop_length_m"] == pytest.approx(12e-3, abs=0.5e-3)
    assert dim["hop_speed_m_s"] == pytest.approx(0.27, abs=0.005)


@pytest.mark.parametrize("stage", [0.0, -0.5, math.nan])
def test_sklar_dietrich_refuses_no_excess_stage(stage: float) -> None:
    with pytest.raises(ValueError, match=r"transport_stage.*allowed: > 0"):
        sklar_dietrich(stage)


def test_sklar_dietrich_dimensional_refuses_bad_inputs() -> None:
    with pytest.raises(ValueError, match="transport_stage"):
        sklar_dietrich_dimensional(0.03, 0.03, D, 1.65, G)
    with pytest.raises(ValueError, match=r"^d = "):
        sklar_dietrich_dimensional(0.098, 0.03, 0.0, 1.65, G)
    with pytest.raises(ValueError, match="critical_shields"):
        sklar_dietrich_dimensional(0.098, 0.0, D, 1.65, G)


# -- hop detection ----------------------------------------------------------------

def _assert_hops(table: pd.DataFrame, want: list[Hop], rel: float = 1e-9) -> None:
    assert list(table.columns) == list(HOP_COLUMNS)
    assert len(table) == len(want)
    for row, hop in zip(table.itertuples(index=False), want, strict=True):
        assert row.id == hop.id
        assert row.t_start == pytest.approx(hop.t_start, rel=rel)
        assert row.t_end == pytest.approx(hop.t_end, rel=rel)
        assert row.s_start == pytest.approx(hop.s_start, rel=rel)
        assert row.n_end == pytest.approx(hop.n_end, rel=rel, abs=1e-9)
        flight = hop.t_end - hop.t_start
        assert row.duration_s == pytest.approx(flight, rel=1e3 * rel)
        assert row.length_m == pytest.approx(hop.u * flight, rel=1e3 * rel)
        assert row.speed_m_s == pytest.approx(hop.u, rel=1e3 * rel)
        # The sampled maximum: below the apex by at most the sampling bound.
        assert hop.height - SAMPLING_BOUND - 1e-9 <= row.height_m <= hop.height + 1e-9


def test_hops_of_ballistic_trajectories() -> None:
    tracks, want = ballistic_tracks()
    hops = hop_table(tracks)
    # 3 + 5 closed hops: grain 3's fall from the feed and grain 7's last hop are not.
    assert len(want) == 8
    _assert_hops(hops, want)
    assert hops["id"].dtype == np.int64
    first_contact = tracks[(tracks["id"] == 3) & (tracks["bed"] == 1)]["t"].min()
    assert hops[hops["id"] == 3]["t_start"].min() > first_contact
    last_takeoff = tracks[(tracks["id"] == 7) & (tracks["bed"] == 0)]["t"].max()
    assert hops[hops["id"] == 7]["t_end"].max() < last_takeoff
    # The bound is met with a real sampling shortfall, not by sampling the apex.
    short = np.array([h.height for h in want]) - hops["height_m"].to_numpy()
    assert short.max() > 0.1 * SAMPLING_BOUND


def test_hop_table_does_not_depend_on_the_row_order() -> None:
    tracks, want = ballistic_tracks()
    shuffled = tracks.sample(frac=1.0, random_state=5).reset_index(drop=True)
    _assert_hops(hop_table(shuffled), want)


def test_min_height_drops_contact_chatter() -> None:
    tracks, want = ballistic_tracks()
    tall = [h for h in want if h.height >= 0.1 * D]
    assert len(tall) == len(want) - 1
    _assert_hops(hop_table(tracks, min_height_m=0.1 * D), tall)
    assert len(hop_table(tracks, min_height_m=1.0)) == 0
    with pytest.raises(ValueError, match="min_height_m"):
        hop_table(tracks, min_height_m=-1e-6)


def test_hop_summary_means() -> None:
    tracks, want = ballistic_tracks()
    hops = hop_table(tracks)
    got = hop_summary(hops, D)
    heights = hops["height_m"].to_numpy()
    lengths = np.array([h.u * (h.t_end - h.t_start) for h in want])
    flights = np.array([h.t_end - h.t_start for h in want])
    speeds = np.array([h.u for h in want])
    assert got["count"] == 8
    assert got["mean_height_m"] == pytest.approx(heights.mean())
    assert got["median_height_m"] == pytest.approx(np.median(heights))
    assert got["p90_height_m"] == pytest.approx(np.percentile(heights, 90))
    assert got["mean_length_m"] == pytest.approx(lengths.mean(), rel=1e-9)
    assert got["mean_speed_m_s"] == pytest.approx(lengths.sum() / flights.sum(), rel=1e-9)
    assert got["mean_of_hop_speeds_m_s"] == pytest.approx(speeds.mean(), rel=1e-9)
    # The two grains move at different speeds and hop for different times, so the
    # speed of the mean hop is not the mean of the hop speeds.
    assert abs(got["mean_speed_m_s"] - got["mean_of_hop_speeds_m_s"]) > 1e-4
    assert got["mean_height_over_d"] == pytest.approx(heights.mean() / D)
    assert got["mean_length_over_d"] == pytest.approx(lengths.mean() / D, rel=1e-9)
    with pytest.raises(ValueError, match="d = "):
        hop_summary(hops, 0.0)


# -- the record -------------------------------------------------------------------

def test_empty_tracks_give_no_hops(tmp_path: Path) -> None:
    (tmp_path / "tracks.csv").write_text(",".join(TRACK_COLUMNS) + "\n")
    tracks = read_tracks(tmp_path)
    assert list(tracks.columns) == list(TRACK_COLUMNS) and len(tracks) == 0
    assert tracks["id"].dtype == np.int64 and tracks["bed"].dtype == np.int64
    hops = hop_table(tracks)
    assert list(hops.columns) == list(HOP_COLUMNS) and len(hops) == 0
    summary = hop_summary(hops, D)
    assert summary["count"] == 0
    assert all(v is None for k, v in summary.items() if k != "count")
    (tmp_path / "tracks.csv").write_text("")
    assert len(read_tracks(tmp_path)) == 0


def test_missing_tracks_raise(tmp_path: Path) -> None:
    (tmp_path / "stats.csv").write_text("t,id,x,y,z,vx,vy,vz\n")
    (tmp_path / "tracks-old.csv").write_text(",".join(TRACK_COLUMNS) + "\n")
    with pytest.raises(PostError, match=r"no tracks\*\.csv"):
        read_tracks(tmp_path)
    with pytest.raises(PostError, match=r"no tracks\*\.csv"):
        read_tracks(tmp_path / "missing")


def test_rank_files_are_merged(tmp_path: Path) -> None:
    tracks, want = ballistic_tracks()
    # Split in time, so both grains' rows run across the two files (a grain that
    # migrated to the other rank's subdomain).
    late = tracks["t"].to_numpy() > 0.2
    _write(tmp_path, rank_file("tracks", 0), tracks[~late])
    _write(tmp_path, rank_file("tracks", 1), tracks[late])
    assert [p.name for p in track_files(tmp_path)] == ["tracks.csv", "tracks-1.csv"]
    assert set(tracks[~late]["id"]) == set(tracks[late]["id"]) == {3, 7}
    merged = read_tracks(tmp_path)
    assert len(merged) == len(tracks)
    assert merged["t"].is_monotonic_increasing
    pd.testing.assert_frame_equal(merged, tracks.astype({"id": np.int64, "bed": np.int64}),
                                  check_exact=False, rtol=1e-15)
    _assert_hops(hop_table(merged), want)


def test_a_cut_last_line_is_skipped(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    tracks, _ = ballistic_tracks()
    path = _write(tmp_path, "tracks.csv", tracks)
    path.write_bytes(path.read_bytes() + b"0.9,7,0.4")
    with caplog.at_level(logging.WARNING, logger="post.hops"):
        assert len(read_tracks(tmp_path)) == len(tracks)
    assert "partial line" in caplog.text


def test_a_wrong_header_or_flag_is_refused(tmp_path: Path) -> None:
    (tmp_path / "tracks.csv").write_text("t,id,s,n,z,us,bed\n0.1,1,0,0,0,0,1\n")
    with pytest.raises(PostError, match="header"):
        read_tracks(tmp_path)
    (tmp_path / "tracks.csv").write_text(",".join(TRACK_COLUMNS) + "\n0.1,1,0,0,0,0,2\n")
    with pytest.raises(PostError, match=r"bed = 2.*allowed: 0 or 1"):
        read_tracks(tmp_path)


def test_the_stored_small_record() -> None:
    tracks = read_tracks(DATA / "tracks_small.csv")
    made, want = ballistic_tracks()
    assert len(tracks) == len(made) < 400
    np.testing.assert_allclose(tracks[["t", "s", "n", "us"]].to_numpy(),
                               made[["t", "s", "n", "us"]].to_numpy(), rtol=1e-8)
    np.testing.assert_array_equal(tracks["bed"].to_numpy(), made["bed"].to_numpy())
    # Nine digits cost relative 1e-7 in a 20 ms hop's duration out of times of 0.3 s.
    _assert_hops(hop_table(tracks), want, rel=1e-7)
    assert len(hop_table(tracks, min_height_m=0.1 * D)) == 7


def test_hop_table_is_fast_on_a_million_rows() -> None:
    rng = np.random.default_rng(1)
    rows = 1_000_000
    tracks = pd.DataFrame({
        "t": np.sort(rng.uniform(0.0, 10.0, rows)), "id": rng.integers(0, 2000, rows),
        "s": rng.uniform(0.0, 3.0, rows), "n": rng.uniform(-0.02, 0.02, rows),
        "gap": rng.uniform(0.0, 2e-3, rows), "us": rng.uniform(0.0, 0.5, rows),
        "bed": (rng.uniform(size=rows) < 0.3).astype(np.int64),
    })
    start = time.perf_counter()
    hops = hop_table(tracks, min_height_m=0.1 * D)
    # About 0.6 s here; the margin is for a loaded machine.
    assert time.perf_counter() - start < 3.0
    assert len(hops) > 100_000


# -- grain speeds ---------------------------------------------------------------

def test_speed_spread_of_known_speeds() -> None:
    rng = np.random.default_rng(2)
    speeds = np.tile([0.1, 0.2, 0.3, 0.4], 50)
    angle = rng.uniform(-0.5, 0.5, len(speeds))
    good = pd.DataFrame({
        "t": rng.uniform(2.0, 5.0, len(speeds)), "id": np.arange(len(speeds)) % 40,
        "s": rng.uniform(0.5, 2.0, len(speeds)),
        "vx": speeds * np.cos(angle), "vy": speeds * np.sin(angle),
        # Vertical motion is not part of the horizontal speed.
        "vz": rng.normal(0.0, 0.1, len(speeds)),
    })
    spin = good.assign(t=1.0, vx=5.0, vy=0.0)  # before the recording window
    feed = good.assign(s=0.05, vx=7.0, vy=0.0)  # still falling from the feed
    stats = pd.concat([good, spin, feed], ignore_index=True)
    got = speed_spread(stats, 0.1, spinup_s=2.0)
    sd = math.sqrt(np.mean((speeds - 0.25) ** 2))
    assert got["grain_speed_mean_m_s"] == pytest.approx(0.25, rel=1e-12)
    assert got["grain_speed_sd_m_s"] == pytest.approx(sd, rel=1e-12)
    assert got["grain_speed_cv"] == pytest.approx(sd / 0.25, rel=1e-12)
    assert got["grain_speed_p10_m_s"] == pytest.approx(np.percentile(speeds, 10), rel=1e-12)
    assert got["grain_speed_p90_m_s"] == pytest.approx(np.percentile(speeds, 90), rel=1e-12)
    assert got["samples"] == len(speeds) and got["grains"] == 40
    assert got["s_min_m"] == 0.1 and got["spinup_s"] == 2.0
    everything = speed_spread(stats)
    assert everything["samples"] == 3 * len(speeds)
    assert everything["grain_speed_mean_m_s"] > 1.0
    with pytest.raises(PostError, match="t >= 9 s"):
        speed_spread(stats, spinup_s=9.0)


# -- figure and report ------------------------------------------------------------

def test_plot_hop_heights_writes_a_png(tmp_path: Path) -> None:
    hops = hop_table(ballistic_tracks()[0])
    path = plot_hop_heights(hops, tmp_path / "hops.png", D, expected_height_m=1.6e-3)
    assert path.read_bytes()[:8] == PNG_MAGIC
    empty = plot_hop_heights(hops.iloc[:0], tmp_path / "none.png", D)
    assert empty.read_bytes()[:8] == PNG_MAGIC


def test_run_post_writes_the_hops(tmp_path: Path, case: Case) -> None:
    from coupler.bench.synthetic import make_run
    from post.report import run_post

    case = case.replace(dem=dataclasses.replace(case.dem, track_stride=1))
    with_tracks = make_run(tmp_path / "tracks", case, 400, seed=4, geometry=False)
    _write(with_tracks / "dem", "tracks.csv", ballistic_tracks()[0])
    summary = run_post(case, with_tracks, with_tracks / "post.partial")
    out = with_tracks / "post.partial"
    assert {"hops.csv", "hop_heights.png"} <= set(summary["files"])
    assert (out / "hop_heights.png").read_bytes()[:8] == PNG_MAGIC
    hops = summary["diagnostics"]["hops"]
    assert hops["count"] == len(pd.read_csv(out / "hops.csv")) == 7
    assert hops["sklar_dietrich"]["hop_height_m"] > 0
    assert summary["diagnostics"]["grain_speed_spread"]["samples"] > 0


def test_hops_are_skipped_without_a_track_record(tmp_path: Path, case: Case,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    from coupler.bench.synthetic import make_run
    from post.analysis import RunAnalysis
    from post.report import _hop_outputs

    run = make_run(tmp_path / "run", case, 50, seed=4, geometry=False)
    out = tmp_path / "out"
    out.mkdir()
    files: list[str] = []

    def save_csv(table: pd.DataFrame, name: str) -> None:
        table.to_csv(out / name, index=False)
        files.append(name)

    with caplog.at_level(logging.WARNING, logger="post.report"):
        # Not tracked (the default): skipped without a warning.
        assert _hop_outputs(RunAnalysis(case, run), out, save_csv, files).startswith(
            "skipped: dem.track_stride = 0")
    assert caplog.text == ""
    tracked = case.replace(dem=dataclasses.replace(case.dem, track_stride=1))
    an = RunAnalysis(tracked, run)
    with caplog.at_level(logging.WARNING, logger="post.report"):
        assert _hop_outputs(an, out, save_csv, files).startswith("skipped: no tracks")
        (run / "dem" / "tracks.csv").write_text(",".join(TRACK_COLUMNS) + "\n")
        assert _hop_outputs(an, out, save_csv, files).startswith("skipped: the track record")
    assert "saltation hops skipped" in caplog.text
    assert files == [] and not list(out.iterdir())
