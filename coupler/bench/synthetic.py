"""Synthetic inputs with known answers, for tests, checks and benchmarks: run directories
with known impacts (:func:`make_run`, :func:`write_run`) and analytic flow fields
(:func:`synthetic_field`).

The records follow the DEM -> post contract of ``docs/ARCHITECTURE.md``: contact
points on the bank and bed surfaces, triangle indices consistent with the STL
order, unit normals into the water, velocities heading into the wall at known
angles.  Nothing here runs a solver.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coupler.case.config import Case, case_to_toml
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.contracts.field import write_field
from coupler.contracts.rundir import Run, write_text
from coupler.stages.flow.sampler import structured_centres
from coupler.stages.geometry import write_stls

FloatArray = np.ndarray

__all__ = ["bank_frame", "impact_rows", "make_run", "synthetic_field", "write_post_result",
           "write_run"]


def bank_frame(cl: Centerline, side: str, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangent and unit wall normal into the water (both (N, 3)) of a surface.

    For the banks the tangent is the centerline direction and the normal is
    horizontal; for the bed the tangent follows the slope and the normal is the
    tilted bed's upward normal.
    """
    t2 = cl.tangent(s)
    n2 = cl.normal(s)
    zero = np.zeros(len(s))
    if side in ("left", "right"):
        sign = -1.0 if side == "left" else 1.0
        tangent = np.column_stack([t2, zero])
        normal = sign * np.column_stack([n2, zero])
        return tangent, normal
    slope = cl.slope
    tangent = np.column_stack([t2, -slope * np.ones(len(s))]) / math.hypot(1.0, slope)
    normal = np.column_stack([slope * t2, np.ones(len(s))]) / math.hypot(1.0, slope)
    return tangent, normal


def impact_rows(
    case: Case, side: str, s: np.ndarray, zeta: np.ndarray, speed: np.ndarray,
    alpha: np.ndarray, t: np.ndarray, ids: np.ndarray, n_bed: np.ndarray | None = None,
) -> pd.DataFrame:
    """Impact records at given (s, height, speed, angle) on one surface.

    Args:
        case: The case (channel geometry, mesh for triangle indices, grain size).
        side: ``left``, ``right`` or ``bed``.
        s: Arc length of the contacts (m).
        zeta: Height above the bed of bank contacts (m; ignored on the bed).
        speed: Incoming speeds (m/s).
        alpha: Angles between velocity and wall surface (radians).
        t: Times (s).
        ids: Grain ids.
        n_bed: Cross-stream positions of bed contacts (m; default the centerline).

    Returns:
        A table with the columns of ``impacts.csv``.
    """
    cl = Centerline(case.channel)
    s = np.asarray(s, float)
    w = case.channel.width_m
    ns = len(cl.stations(case.mesh.cell_length_m)) - 1
    pos = s / cl.length * ns
    interval = np.clip(pos.astype(np.int64), 0, ns - 1)
    # Quad corners a, b, c, d split into (a, b, c) = 2q below the diagonal, (a, c, d) above.
    u = pos - interval
    tangent, normal = bank_frame(cl, side, s)
    if side in ("left", "right"):
        n = np.full(len(s), 0.5 * w if side == "left" else -0.5 * w)
        xy = cl.to_xy(s, n)
        z = cl.z_bed(s) + np.asarray(zeta, float)
        tri = 2 * interval + (np.asarray(zeta) / case.channel.bank_height_m > u)
    else:
        n = np.zeros(len(s)) if n_bed is None else np.asarray(n_bed, float)
        xy = cl.to_xy(s, n)
        z = cl.z_bed(s)
        nb = case.mesh.cells_across
        across = (n + 0.5 * w) / w * nb
        strip = np.clip(across.astype(np.int64), 0, nb - 1)
        tri = 2 * (interval * nb + strip) + (across - strip > u)
    v = (speed * np.cos(alpha))[:, None] * tangent - (speed * np.sin(alpha))[:, None] * normal
    return pd.DataFrame({
        "t": t, "id": ids, "bank": side, "tri": tri,
        "cx": xy[:, 0], "cy": xy[:, 1], "cz": z,
        "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2],
        "nx": normal[:, 0], "ny": normal[:, 1], "nz": normal[:, 2],
        "d": case.grain.diameter_m,
    })


def make_run(
    run_dir: str | Path, case: Case, n_impacts: int = 1000, *, seed: int = 1,
    stats_rows: int = 2000, duration_s: float | None = None, geometry: bool = True,
) -> Path:
    """Write a synthetic run directory (case, geometry STLs, DEM records).

    Impacts are spread uniformly along s on both banks (40 % each) and the bed
    (20 %), at random heights below the hop height, speeds 0.1-0.8 m/s and
    angles 0-90 degrees.

    Returns:
        The run directory.
    """
    rd = Run(run_dir)
    run, dem = rd.path, rd.dem_dir
    dem.mkdir(parents=True, exist_ok=True)
    rd.write_case_text(case_to_toml(case))
    cl = Centerline(case.channel)
    if geometry:
        write_stls(case, cl, rd.stage_dir("geometry"))
    duration = case.dem.duration_s if duration_s is None else duration_s
    rng = np.random.default_rng(seed)
    hop = max(uniform_flow(case).hop_height_m, 2 * case.grain.diameter_m)
    frames = []
    counts = rng.multinomial(n_impacts, [0.4, 0.4, 0.2])
    for side, k in zip(("left", "right", "bed"), counts, strict=True):
        frames.append(impact_rows(
            case, side, rng.uniform(0.0, cl.length, k), rng.uniform(0.0, hop, k),
            rng.uniform(0.1, 0.8, k), rng.uniform(0.0, 0.5 * np.pi, k),
            rng.uniform(0.0, duration, k), rng.integers(1, 10_000, k),
            n_bed=rng.uniform(-0.45, 0.45, k) * case.channel.width_m,
        ))
    impacts = pd.concat(frames, ignore_index=True).sort_values(["t", "id"], kind="stable")
    impacts.to_csv(dem / "impacts.csv", index=False, float_format="%.9g")
    s = rng.uniform(0.0, cl.length, stats_rows)
    n = rng.uniform(-0.45, 0.45, stats_rows) * case.channel.width_m
    xy = cl.to_xy(s, n)
    stats = pd.DataFrame({
        "t": np.sort(rng.uniform(0.0, duration, stats_rows)),
        "id": rng.integers(1, 500, stats_rows),
        "x": xy[:, 0], "y": xy[:, 1], "z": cl.z_bed(s) + 0.5 * case.grain.diameter_m,
        "vx": rng.normal(0.3, 0.05, stats_rows), "vy": rng.normal(0.0, 0.05, stats_rows),
        "vz": np.zeros(stats_rows),
    })
    stats.to_csv(dem / "stats.csv", index=False, float_format="%.9g")
    summary = {"duration_s": duration, "impacts": {b: int(c) for b, c in
                                                   zip(("left", "right", "bed"), counts,
                                                       strict=True)}}
    write_text(rd.summary_path("dem"), json.dumps(summary))
    return run


def write_run(
    run_dir: str | Path, case: Case, files: dict[str, str | Path | pd.DataFrame], *,
    duration_s: float | None = None, geometry: bool = True,
) -> Path:
    """Write a run directory around given DEM records (hand-made test data).

    Args:
        run_dir: The run directory to create.
        case: Written as the run's case file.
        files: ``RUN/dem`` file name -> text, a file to copy, or a table.
        duration_s: ``duration_s`` of the DEM summary (default the case's).
        geometry: Also write the STL surfaces.

    Returns:
        The run directory.
    """
    rd = Run(run_dir)
    dem = rd.dem_dir
    dem.mkdir(parents=True, exist_ok=True)
    rd.write_case_text(case_to_toml(case))
    if geometry:
        write_stls(case, Centerline(case.channel), rd.stage_dir("geometry"))
    for name, content in files.items():
        if isinstance(content, pd.DataFrame):
            content.to_csv(dem / name, index=False, float_format="%.17g")
        elif isinstance(content, Path):
            (dem / name).write_bytes(content.read_bytes())
        else:
            (dem / name).write_text(content, encoding="utf-8")
    duration = case.dem.duration_s if duration_s is None else duration_s
    write_text(rd.summary_path("dem"), json.dumps({"duration_s": duration}))
    return rd.path


def synthetic_field(
    case: Case,
    velocity: Callable[[FloatArray, FloatArray, FloatArray], FloatArray],
    pressure: Callable[[FloatArray, FloatArray, FloatArray], FloatArray],
    *,
    model: str | None = None,
    depth: float | None = None,
    seed: int = 1,
    depth_field: Callable[[FloatArray, FloatArray], FloatArray] | None = None,
) -> dict[str, Any]:
    """``field.npz`` arrays of an analytic field on the case's structured cell centres.

    For verifying interpolation, not a flow solution: ``velocity(s, n, zeta)``
    returns flat (x, y, z) components (N, 3), ``pressure(s, n, zeta)`` kinematic
    pressure (N,).  Cells are shuffled as a solver's ordering would be.

    Args:
        case: The case (channel, mesh, flow sections).
        velocity: Analytic velocity.
        pressure: Analytic kinematic pressure.
        model: ``depth-averaged`` or ``rans3d``; default the case's.
        depth: Mesh thickness; default the uniform-flow depth.
        seed: Shuffle seed.
        depth_field: ``h(s, n)`` for the ``shallow-water`` model's array ``h``, or the
            rans3d model's lid height per column (``h_columns``, equal layers in each
            column); default the uniform depth.
    """
    hyd = uniform_flow(case)
    model = model or case.flow.model
    h = depth if depth is not None else hyd.depth_m
    cl = Centerline(case.channel)
    nx = len(cl.stations(case.mesh.cell_length_m)) - 1
    ny = case.mesh.cells_across
    nz = case.mesh.layers_3d if model == "rans3d" else 1
    S, N, Z = (a.ravel() for a in structured_centres(cl, nx, ny, nz, h))
    lid = None
    if model == "rans3d" and depth_field is not None:
        lid = np.asarray(depth_field(S[::nz], N[::nz]), dtype=float).reshape(nx, ny)
        Z = Z * np.repeat(lid.ravel(), nz) / h
    xy = cl.to_xy(S, N)
    C = np.column_stack([xy, Z])
    U = np.asarray(velocity(S, N, Z), dtype=float).reshape(-1, 3)
    p = np.asarray(pressure(S, N, Z), dtype=float).reshape(-1)
    perm = np.random.default_rng(seed).permutation(len(S))
    out: dict[str, Any] = {
        "C": C[perm], "U": U[perm], "p": p[perm], "model": np.array(model),
        # The bed's coefficient and u*, as the flow stages write them (the profiles' own).
        "depth_m": np.array(h), "cf": np.array(hyd.cf_bed),
        "ustar_m_s": np.array(hyd.shear_velocity_m_s), "kappa": np.array(case.flow.kappa),
        "nx_along": np.array(nx), "ny_across": np.array(ny), "nz_layers": np.array(nz),
    }
    if model == "shallow-water":
        hs = np.full(len(S), h) if depth_field is None else np.asarray(
            depth_field(S, N), dtype=float).reshape(-1)
        out["h"] = hs[perm]
    if model == "rans3d":
        out["k"] = np.full(len(S), 1e-4)
        out["nut"] = np.full(len(S), hyd.eddy_viscosity_m2_s)
        if lid is not None:
            out["h_columns"] = lid
    return out


def write_post_result(
    run_dir: str | Path, case: Case, width: pd.DataFrame, summary: dict[str, object],
) -> Path:
    """A run directory with a hand-made finished post stage (for ensemble tests).

    Writes the case, ``post/width_<method>.csv`` (``method`` from the summary's
    ``primary_method``, default the case's) and the post summary, and marks the post
    stage done in its stage record.

    Returns:
        The run directory.
    """
    rd = Run(run_dir)
    post = rd.stage_dir("post")
    post.mkdir(parents=True, exist_ok=True)
    rd.write_case_text(case_to_toml(case))
    method = str(summary.get("primary_method", case.erosion.method))
    width.to_csv(post / f"width_{method}.csv", index=False, float_format="%.17g")
    write_text(rd.summary_path("post"), json.dumps({"primary_method": method, **summary}))
    write_text(rd.stage_record_path("post"), json.dumps({"state": "done"}))
    return rd.path


def write_synthetic_upstream(case: Case, run: str | Path) -> Path:
    """Geometry STLs and a synthetic uniform flow along the centreline, into ``run``.

    The DEM of ``case`` can then start at once, without gmsh or OpenFOAM: the flow is
    the uniform-flow speed along the local centreline tangent, with the
    superelevation ``dH/dn = -U^2 kappa_c / g`` that balances eq 10's curvature term.
    """
    run = Path(run)
    cl = Centerline(case.channel)
    write_stls(case, cl, run / "geometry")
    u = uniform_flow(case).velocity_m_s

    def vel(s: FloatArray, n: FloatArray, z: FloatArray) -> FloatArray:
        th = cl.theta(s)
        return np.column_stack([u * np.cos(th), u * np.sin(th), 0.0 * s])

    def pressure(s: FloatArray, n: FloatArray, z: FloatArray) -> FloatArray:
        return -u * u * cl.curvature(s) * n

    write_field(run / "flow", synthetic_field(case, vel, pressure))
    return run
