"""Tests of the DEM stage: set-up helpers, a short real flume run, kill and resume."""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from small_flume import small_case, write_upstream

from coupler.adapters import liggghts
from coupler.case.config import Case
from coupler.case.contact import contact_parameters, grain_mass
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.contracts.records import read_impact_records
from coupler.contracts.stl import read_stl, triangle_normals
from coupler.errors import DEMError
from coupler.progress import Progress
from coupler.stages import geometry as meshing
from coupler.stages.dem import inputs
from coupler.stages.dem import worker as dem
from coupler.stages.dem.impacts import BedRefiner
from coupler.stages.dem.inputs import prepare_stage
from coupler.stages.dem.lid import coarse_bed, lid_triangles
from coupler.stages.dem.seeds import liggghts_seeds


def read_impacts(path: Path) -> dict[str, np.ndarray]:
    """The impact record as numpy columns (positional indexing, as the DEM wrote them)."""
    return {c: col.to_numpy() for c, col in read_impact_records(path).items()}

ROOT = Path(__file__).resolve().parents[3]

# -- no solver -------------------------------------------------------------------------
def test_lid_follows_the_bed_and_faces_down(tmp_path: Path) -> None:
    case = small_case()
    cl = Centerline(case.channel)
    meshing.write_stls(case, cl, tmp_path)
    bed = read_stl(tmp_path / "bed.stl")
    lid = lid_triangles(bed, case.mesh.cells_across, 0.004)
    assert len(lid) == 2 * (len(bed) // (2 * case.mesh.cells_across))
    s, n = cl.to_sn(lid.reshape(-1, 3))
    zeta = lid.reshape(-1, 3)[:, 2] + case.channel.slope * s
    np.testing.assert_allclose(zeta, 0.004, atol=1e-9)
    np.testing.assert_allclose(np.abs(n), case.channel.width_m / 2, atol=1e-9)
    nz = triangle_normals(lid)[:, 2]
    assert np.all(nz < -0.99)


def test_coarse_bed_covers_the_geometry_bed_and_faces_up(tmp_path: Path) -> None:
    case = small_case()
    cl = Centerline(case.channel)
    meshing.write_stls(case, cl, tmp_path)
    bed = read_stl(tmp_path / "bed.stl")
    coarse = coarse_bed(bed, case.mesh.cells_across)
    assert len(coarse) == len(bed) // case.mesh.cells_across
    assert np.all(triangle_normals(coarse)[:, 2] > 0.99)
    # Same plan area, and the same height above the tilted bed at every vertex.
    def area(t: np.ndarray) -> float:
        e = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        return float(0.5 * np.abs(e[:, 2]).sum())
    assert area(coarse) == pytest.approx(area(bed), rel=1e-6)
    s, n = cl.to_sn(coarse.reshape(-1, 3))
    np.testing.assert_allclose(coarse.reshape(-1, 3)[:, 2], -case.channel.slope * s, atol=1e-9)
    np.testing.assert_allclose(np.abs(n), case.channel.width_m / 2, atol=1e-9)


def test_bed_refiner_finds_the_geometry_triangle_under_a_point(tmp_path: Path) -> None:
    case = small_case()
    cl = Centerline(case.channel)
    meshing.write_stls(case, cl, tmp_path)
    bed = read_stl(tmp_path / "bed.stl")
    coarse = coarse_bed(bed, case.mesh.cells_across)
    rng = np.random.default_rng(5)
    fine_i = rng.integers(0, len(bed), 400)
    w = rng.dirichlet([1.0, 1.0, 1.0], 400)
    pts = np.einsum("nk,nkj->nj", w, bed[fine_i])
    # The coarse triangle under each point, found by brute force in plan.
    a = coarse[:, 0, :2]
    e1, e2 = coarse[:, 1, :2] - a, coarse[:, 2, :2] - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    coarse_i = []
    for p in pts:
        q = p[:2] - a
        u = (q[:, 0] * e2[:, 1] - q[:, 1] * e2[:, 0]) / det
        v = (e1[:, 0] * q[:, 1] - e1[:, 1] * q[:, 0]) / det
        coarse_i.append(int(np.argmin(np.maximum(np.maximum(-u, -v), u + v - 1.0))))
    got = BedRefiner(bed, case.mesh.cells_across).fine_index(np.array(coarse_i), pts)
    np.testing.assert_array_equal(got, fine_i)
    with pytest.raises(DEMError):
        BedRefiner(bed[:-1], case.mesh.cells_across)


def test_seeds_are_distinct_primes_above_10000() -> None:
    for seed in (1, 4242, 2**31 - 1):
        a, b, c = liggghts_seeds(seed)
        assert 10000 < a < b < c < 2**31
        for p in (a, b, c):
            assert all(p % k for k in range(2, math.isqrt(p) + 1))
    # Neighbouring seeds are different runs (they once shared their primes).
    triples = [liggghts_seeds(seed) for seed in range(4230, 4260)]
    assert len({t for t in triples}) == len(triples)
    assert len({p for t in triples for p in t}) == 3 * len(triples)


def test_large_time_step_is_refused_with_the_bound(tmp_path: Path) -> None:
    case = small_case("dem.dt_over_contact_time=0.2")
    run = write_upstream(case, tmp_path / "run")
    T = contact_parameters(small_case()).contact_time
    with pytest.raises(DEMError) as info:
        dem.run_dem(case, run, tmp_path / "run" / "dem")
    text = str(info.value)
    assert f"{T:.4g}" in text and f"{T / 10:.4g}" in text


@pytest.mark.parametrize("mode", ["paper", "free"])
def test_prepare_places_the_lid_and_the_feed_box(tmp_path: Path, mode: str) -> None:
    case = small_case(f"dem.mode={mode}", "dem.duration_s=0.01")
    run = write_upstream(case, tmp_path / "run")
    plan = prepare_stage(case, run, tmp_path / "out", resume=False)
    expected = 0.005 if mode == "paper" else case.channel.bank_height_m
    assert plan.lid_height_m == expected
    lid = read_stl(tmp_path / "out" / "mesh" / "lid.stl")
    zeta = lid[:, :, 2] + case.channel.slope * lid[:, :, 0]  # straight entry: s = x
    assert np.allclose(zeta[lid[:, :, 0] < case.channel.entry_length_m], expected)
    text = (tmp_path / "out" / "in.model").read_text()
    # The feed box sits inside the channel, above the bed and below the lid.
    box = next(line for line in text.splitlines() if line.startswith("region") and "feed" in line)
    x0, x1, y0, y1, z0, z1 = (float(v) for v in box.split()[3:9])
    r = case.grain.diameter_m / 2
    s_ = case.channel.slope
    assert x0 >= r and x1 <= case.channel.entry_length_m
    assert y0 >= -case.channel.width_m / 2 + r and y1 <= case.channel.width_m / 2 - r
    depth = uniform_flow(case).depth_m
    assert z0 >= -s_ * x0 + r and z1 <= -s_ * x1 + min(expected, depth) - r
    # Sampling interval below half the contact time (no contact missed); the case's
    # explicit dem.impact_sample_steps is used when set, else a third of it.
    limit = 2 if case.dem.impact_sample_steps is not None else 3
    assert plan.sample_steps * plan.dt <= plan.contact["contact_time_s"] / limit
    assert plan.checkpoint_steps % plan.coupling_steps == 0
    assert plan.coupling_steps % plan.sample_steps == 0


def test_sampling_at_exactly_half_the_contact_time_is_allowed(tmp_path: Path) -> None:
    # K dt = T/2 is the detector's limit: K = 10 at dt = T/20 is allowed whatever the
    # round-off of 10 * 0.05 T (at E = 1.2e7 it lands above T/2), K = 11 is not.
    stiff = "dem.grain_youngs_modulus_pa=1.2e7"
    ok = small_case(stiff, "dem.dt_over_contact_time=0.05", "dem.impact_sample_steps=10")
    run = write_upstream(ok, tmp_path / "run")
    plan = prepare_stage(ok, run, tmp_path / "out", resume=False)
    assert plan.sample_steps == 10
    assert plan.sample_steps * plan.dt == pytest.approx(plan.contact["contact_time_s"] / 2)
    over = small_case(stiff, "dem.dt_over_contact_time=0.05", "dem.impact_sample_steps=11")
    with pytest.raises(DEMError, match="impact_sample_steps = 11"):
        prepare_stage(over, run, tmp_path / "out2", resume=False)


def test_missing_geometry_is_a_demerror(tmp_path: Path) -> None:
    with pytest.raises(DEMError, match="geometry"):
        dem.run_dem(small_case(), tmp_path, tmp_path / "dem")


# -- real runs --------------------------------------------------------------------------
DURATION = 0.3


@pytest.fixture(scope="module")
def baseline(tmp_path_factory: pytest.TempPathFactory) -> tuple[Case, Path, dict[str, Any]]:
    if not liggghts.library_available():
        pytest.skip("libliggghts.so.3 not found")
    case = small_case(f"dem.duration_s={DURATION}")
    run = write_upstream(case, tmp_path_factory.mktemp("flume") / "run")
    reports: list[Progress] = []
    summary = dem.run_dem(case, run, run / "dem", progress=reports.append)
    summary["_reports"] = len(reports)
    return case, run, summary


@pytest.mark.liggghts
def test_flume_mass_balance_and_feed_rate(baseline: tuple[Case, Path, dict[str, Any]]) -> None:
    case, run, s = baseline
    assert s["inserted_count"] == s["present_count"] + s["removed_count"]
    assert s["lost_count"] == 0
    assert s["inserted_count"] == s["max_grain_id"]  # LIGGGHTS ids are 1..N
    m = grain_mass(case.grain.diameter_m, case.grain.density_kg_m3)
    assert s["inserted_mass_kg"] == pytest.approx(s["inserted_count"] * m, rel=1e-12)
    # Whole insertions of a fixed batch at fixed intervals: the count is exact.
    batches = s["steps"] // s["insert_every_steps"] + 1
    expected = batches * s["grains_per_insertion"]
    assert abs(s["inserted_count"] - expected) <= s["grains_per_insertion"]
    rate = case.dem.feed_rate_m2_s * case.channel.width_m * case.grain.density_kg_m3
    assert s["feed_mass_rate_kg_s"] == pytest.approx(rate)
    on_disk = json.loads((run / "dem" / "summary.json").read_text())
    assert on_disk["inserted_count"] == s["inserted_count"]
    assert s["_reports"] >= 1
    # A 0.3 s window cannot hold a 1 s contact; the longest one fits in the window.
    assert s["stuck_grains"] == 0 and s["stuck_after_s"] == 1.0
    assert 0.0 <= s["longest_bank_contact_s"] <= s["recording_s"] + 1e-9


@pytest.mark.liggghts
def test_flume_impacts_lie_on_the_walls(baseline: tuple[Case, Path, dict[str, Any]]) -> None:
    case, run, s = baseline
    imp = read_impacts(run / "dem" / "impacts.csv")
    cl = Centerline(case.channel)
    r = case.grain.diameter_m / 2
    w = case.channel.width_m
    assert {"left", "right", "bed"} <= set(imp["bank"].tolist())
    assert s["impacts"] == {b: int(np.sum(imp["bank"] == b)) for b in ("bed", "left", "right")}
    ss, n = cl.to_sn(np.column_stack([imp["cx"], imp["cy"]]))
    assert np.all((ss >= -r) & (ss <= cl.length + r))
    for bank, sign in (("left", 1.0), ("right", -1.0)):
        sel = imp["bank"] == bank
        assert np.all(np.abs(sign * n[sel] - w / 2) < r)
        # Normals point into the channel: along -sign * N(s).
        nrm = cl.normal(ss[sel])
        dot = imp["nx"][sel] * nrm[:, 0] + imp["ny"][sel] * nrm[:, 1]
        np.testing.assert_allclose(dot, -sign, atol=0.05)
    bed = imp["bank"] == "bed"
    zeta = imp["cz"][bed] + case.channel.slope * ss[bed]
    # Contact points lie on the DEM's bed mesh, whose plane triangles depart from
    # the analytic bed z = -slope s by the quads' twist: measured here by sampling them.
    dem_bed = read_stl(run / "dem" / "mesh" / "bed.stl")
    rng = np.random.default_rng(0)
    k = rng.integers(0, len(dem_bed), 20000)
    pts = np.einsum("nk,nkj->nj", rng.dirichlet([1.0, 1.0, 1.0], 20000), dem_bed[k])
    s_pts, _ = cl.to_sn(pts[:, :2])
    twist = float(np.abs(pts[:, 2] + case.channel.slope * s_pts).max())
    assert twist < 0.05 * r
    assert np.all(np.abs(zeta) <= 1.05 * twist + 1e-9)
    # The record's triangle is the geometry bed's triangle under the contact point.
    fine = read_stl(run / "geometry" / "bed.stl")[imp["tri"][bed]]
    a = fine[:, 0, :2]
    e1, e2 = fine[:, 1, :2] - a, fine[:, 2, :2] - a
    q = np.column_stack([imp["cx"][bed], imp["cy"][bed]]) - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    u = (q[:, 0] * e2[:, 1] - q[:, 1] * e2[:, 0]) / det
    v = (e1[:, 0] * q[:, 1] - e1[:, 1] * q[:, 0]) / det
    assert np.all((u > -1e-6) & (v > -1e-6) & (u + v < 1 + 1e-6))
    assert np.all(np.abs(n[bed]) <= w / 2)
    # Incoming velocity points at the wall for (nearly) every recorded impact.
    vn = imp["vx"] * imp["nx"] + imp["vy"] * imp["ny"] + imp["vz"] * imp["nz"]
    assert np.mean(vn < 0) > 0.9
    assert np.all(-vn[bed] >= 0.02 - 1e-12)
    assert np.all(np.diff(imp["t"]) >= 0)
    assert np.all(imp["d"] == case.grain.diameter_m)


@pytest.mark.liggghts
def test_flume_stats_snapshots(baseline: tuple[Case, Path, dict[str, Any]]) -> None:
    case, run, s = baseline
    data = np.loadtxt(run / "dem" / "stats.csv", delimiter=",", skiprows=1)
    t = np.unique(data[:, 0])
    step = case.dem.stats_interval_s
    np.testing.assert_allclose(np.diff(t), step, rtol=0.02)
    last = data[data[:, 0] == t[-1]]
    assert len(np.unique(last[:, 1])) == len(last)
    assert len(last) <= s["inserted_count"]
    # Every grain stays inside the channel, between bed and lid (overlaps are microns).
    cl = Centerline(case.channel)
    r = case.grain.diameter_m / 2
    ss, n = cl.to_sn(data[:, 2:4])
    zeta = data[:, 4] + case.channel.slope * ss
    assert np.all(np.abs(n) <= case.channel.width_m / 2 - 0.9 * r)
    assert np.all((zeta >= 0.9 * r) & (zeta <= s["lid_height_m"] - 0.9 * r))


class _KillError(Exception):
    pass


def kill_and_resume(case: Case, base_run: Path, tmp_path: Path,
                    monkeypatch: pytest.MonkeyPatch, *, nprocs: int = 1,
                    resume_np: int = 1) -> tuple[Path, dict[str, Any], float]:
    """Run the DEM on ``base_run``'s geometry and flow, kill it after its first
    checkpoint, resume it; returns the stage directory, the summary and the
    checkpoint's time."""
    monkeypatch.setattr(inputs, "PROGRESS_EVERY_S", 0.2)
    run = tmp_path / "run"
    shutil.copytree(base_run / "geometry", run / "geometry")
    shutil.copytree(base_run / "flow", run / "flow")
    out = run / "dem"

    def killer(p: Progress) -> None:
        if p.done > 1.7 * case.dem.checkpoint_interval_s:
            raise _KillError

    with pytest.raises(_KillError):
        dem.run_dem(case, run, out, nprocs=nprocs, progress=killer)
    assert sorted((out / "restart").glob("state.*.npz")), "no checkpoint before the kill"
    summary = dem.run_dem(case, run, out, resume=True, nprocs=resume_np)
    assert summary["resumed_from"] is not None
    t_ckpt = int(Path(summary["resumed_from"]).name.split(".")[1]) * summary["dt_s"]
    return out, summary, t_ckpt


def assert_record_continues(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray],
                            t_ckpt: float) -> tuple[np.ndarray, np.ndarray]:
    """The resumed record ``b`` against the uninterrupted ``a`` (columns as arrays).

    No duplicate rows; up to the checkpoint the same rows; after it no gap: the
    first impact is the uninterrupted run's, and most of the next ones.  Not all:
    LIGGGHTS restarts the feed's random generator and the grains in the flume
    drift apart from the uninterrupted run (about a micrometre in 0.02 s).

    Returns:
        The masks of the rows after the checkpoint in ``a`` and ``b``.
    """
    keys = list(zip(b["t"], b["id"], b["bank"], b["tri"], strict=True))
    assert len(keys) == len(set(keys)), "duplicate impact rows after resume"
    pa, pb = a["t"] <= t_ckpt, b["t"] <= t_ckpt
    for col in ("t", "id", "tri", "vx", "vy", "vz"):
        np.testing.assert_array_equal(a[col][pa], b[col][pb])
    qa, qb = a["t"] > t_ckpt, b["t"] > t_ckpt
    n = int(min(10, qa.sum(), qb.sum()))
    assert n >= 1
    assert b["t"][qb][0] == pytest.approx(a["t"][qa][0])
    assert b["id"][qb][0] == a["id"][qa][0]
    first_a = set(zip(a["id"][qa][:n].tolist(), a["bank"][qa][:n].tolist(), strict=True))
    first_b = set(zip(b["id"][qb][:2 * n].tolist(), b["bank"][qb][:2 * n].tolist(), strict=True))
    assert len(first_a & first_b) >= 0.6 * len(first_a)
    assert 0.7 < qb.sum() / qa.sum() < 1.3
    return qa, qb


@pytest.mark.liggghts
def test_resume_after_kill_has_no_duplicates_or_gaps(
        baseline: tuple[Case, Path, dict[str, Any]], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    case, base_run, base = baseline
    out, summary, t_ckpt = kill_and_resume(case, base_run, tmp_path, monkeypatch)
    a = read_impacts(base_run / "dem" / "impacts.csv")
    b = read_impacts(out / "impacts.csv")
    assert np.all(np.diff(b["t"]) >= 0)
    qa, qb = assert_record_continues(a, b, t_ckpt)
    np.testing.assert_allclose(b["vx"][qb][0], a["vx"][qa][0], rtol=1e-2, atol=1e-6)
    # Stats snapshots: the same times, each once.
    sa = np.loadtxt(base_run / "dem" / "stats.csv", delimiter=",", skiprows=1)
    sb = np.loadtxt(out / "stats.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(np.unique(sa[:, 0]), np.unique(sb[:, 0]))
    pairs = {(t, i) for t, i in sb[:, :2].tolist()}
    assert len(pairs) == len(sb)
    # Counts continue across the restart.
    assert summary["inserted_count"] == base["inserted_count"]
    assert summary["inserted_count"] == summary["present_count"] + summary["removed_count"]
    assert summary["steps"] == base["steps"]


@pytest.mark.liggghts
@pytest.mark.slow
def test_outlet_removes_and_counts_grains(tmp_path: Path) -> None:
    case = small_case("dem.duration_s=1.6", "dem.checkpoint_interval_s=10.0")
    run = write_upstream(case, tmp_path / "run")
    s = dem.run_dem(case, run, run / "dem")
    assert s["removed_outlet_count"] > 0
    assert s["lost_count"] == 0
    assert s["inserted_count"] == s["present_count"] + s["removed_outlet_count"]
    assert s["removed_mass_kg"] == pytest.approx(
        s["removed_count"] * grain_mass(case.grain.diameter_m, case.grain.density_kg_m3))


def test_added_mass_scales_gravity_drag_and_lift_by_the_grains_share(tmp_path: Path) -> None:
    # (rho_s + C_m rho_w) V dv/dt = F_D + F_L + (rho_s - rho_w) V g: LIGGGHTS integrates
    # rho_s V, so every body force is scaled by rho_s / (rho_s + C_m rho_w).
    base = small_case("dem.lift='fluid-shear'", "dem.duration_s=0.01")
    heavy = small_case("dem.lift='fluid-shear'", "dem.duration_s=0.01",
                       "dem.added_mass_coefficient=0.5")
    run = write_upstream(base, tmp_path / "run")
    a = prepare_stage(base, run, tmp_path / "a", resume=False)
    b = prepare_stage(heavy, run, tmp_path / "b", resume=False)
    rho_s, rho_w = base.grain.density_kg_m3, base.water.density_kg_m3
    share = rho_s / (rho_s + 0.5 * rho_w)
    assert inputs.free_motion_share(base) == 1.0
    assert inputs.free_motion_share(heavy) == pytest.approx(share)
    assert b.g_eff == pytest.approx(a.g_eff * share)
    assert b.g_eff == pytest.approx(9.81 * (rho_s - rho_w) / (rho_s + 0.5 * rho_w))
    assert b.drag_factor == pytest.approx(a.drag_factor * share)
    assert a.lift_factor is not None and b.lift_factor is not None
    assert b.lift_factor == pytest.approx(a.lift_factor * share)
    # The contacts keep the grain's own mass: the same constants and time step.
    assert b.contact == a.contact and b.dt == a.dt and b.grain_mass == a.grain_mass
    gravity = next(line for line in (tmp_path / "b" / "in.model").read_text().splitlines()
                   if line.startswith("fix") and "gravity" in line)
    assert float(gravity.split()[4]) == pytest.approx(b.g_eff)
