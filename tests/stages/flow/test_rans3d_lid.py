"""rans3d under a shallow-water lid, its slip banks and its Manning-Strickler roughness.

The lid, the sampler's sigma layers and the head slope are checked against fields built
from closed forms; the real chain (shallow-water solve, lid mesh, simpleFoam) runs on
the one-wave smoke flume, coarsened.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from coupler.adapters import gmsh as gmsh_adapter
from coupler.adapters import openfoam
from coupler.bench.synthetic import synthetic_field
from coupler.case.config import Case, case_from_dict, load_case
from coupler.case.geometry import Centerline
from coupler.contracts.field import read_field, write_field
from coupler.errors import FlowError
from coupler.stages.flow.rans3d.lid import Lid, lid_from_field
from coupler.stages.flow.rans3d.solver import (
    TEMPLATE,
    DepthSolution,
    bed_ks,
    patch_types_3d,
    section_discharges_3d,
    structured_grid_3d,
    surface_slope_3d,
    template_values,
)
from coupler.stages.flow.sampler import FlowSampler, load_sampler
from coupler.stages.flow.wall_law import rough_wall_factor

ROOT = Path(__file__).resolve().parents[3]
HAVE_SOLVERS = openfoam.available() and gmsh_adapter.GMSH_AVAILABLE

CASE = case_from_dict({
    "meta": {"name": "t"},
    "channel": {"width_m": 0.05, "slope": 0.01, "bank_height_m": 1.0, "entry_length_m": 0.05,
                "exit_length_m": 0.05, "wavelength_m": 0.5, "meander_angle_deg": 30.0,
                "waves": 2},
    "flow": {"model": "rans3d", "discharge_m3_s": 5.0e-4, "manning_n": 0.012},
    "mesh": {"cell_length_m": 0.01, "cells_across": 6, "layers_3d": 4},
    "dem": {"mode": "free"},
})
CL = Centerline(CASE.channel)
NX = len(CL.stations(CASE.mesh.cell_length_m)) - 1
NY, NZ = CASE.mesh.cells_across, CASE.mesh.layers_3d


def lid_height(s: np.ndarray, n: np.ndarray) -> np.ndarray:
    """A lid that rises along s and tilts across, as a superelevated surface does."""
    return 0.02 + 0.004 * s + 0.05 * n


def column_centres() -> tuple[np.ndarray, np.ndarray]:
    s = (np.arange(NX) + 0.5) * CL.length / NX
    n = (np.arange(NY) + 0.5) * CL.width / NY - 0.5 * CL.width
    return np.meshgrid(s, n, indexing="ij")


# -- the lid ---------------------------------------------------------------------------
def test_lid_is_exact_for_a_plane_surface_up_to_the_banks() -> None:
    S, N = column_centres()
    lid = Lid(columns=lid_height(S, N), length=CL.length, width=CL.width)
    rng = np.random.default_rng(5)
    s = np.concatenate([rng.uniform(0.0, CL.length, 50), [0.0, CL.length]])
    n = np.concatenate([rng.uniform(-0.5, 0.5, 50) * CL.width, [-0.025, 0.025]])
    # Linear between the centres, extrapolated linearly half a cell to the walls.
    np.testing.assert_allclose(lid.at_sn(s, n), lid_height(s, n), rtol=1e-12)
    # The mesh's columns (means of their four corners) of a plane: its centre values.
    np.testing.assert_allclose(lid.mesh_columns(CASE, CL), lid_height(S, N), rtol=1e-6)
    assert lid.mean_depth == pytest.approx(float(lid_height(S, N).mean()))


def test_lid_from_a_shallow_water_field(tmp_path: Path) -> None:
    sw = dataclasses.replace(CASE, flow=dataclasses.replace(CASE.flow, model="shallow-water"))
    arrays = synthetic_field(sw, lambda s, n, z: np.zeros((s.size, 3)),
                             lambda s, n, z: 0.0 * s, depth_field=lid_height)
    write_field(tmp_path, arrays)
    lid = lid_from_field(CASE, CL, tmp_path)
    S, N = column_centres()
    np.testing.assert_allclose(lid.columns, lid_height(S, N), rtol=1e-12)
    dry = dict(arrays, h=np.where(np.arange(arrays["h"].size) == 7, 0.0, arrays["h"]))
    write_field(tmp_path, dry)
    with pytest.raises(FlowError, match="dry"):
        lid_from_field(CASE, CL, tmp_path)
    coarse = CASE.replace(mesh=dataclasses.replace(CASE.mesh, cells_across=5))
    write_field(tmp_path, arrays)
    with pytest.raises(FlowError, match="planform grid"):
        lid_from_field(coarse, CL, tmp_path)


# -- the solver's bookkeeping under a lid that is not flat ----------------------------
def _synthetic_solution(p_of) -> DepthSolution:
    S, N = column_centres()
    columns = lid_height(S, N)
    i, j, k = (a.ravel() for a in np.meshgrid(np.arange(NX), np.arange(NY), np.arange(NZ),
                                              indexing="ij"))
    s = (i + 0.5) * CL.length / NX
    n = -CL.width / 2 + (j + 0.5) * CL.width / NY
    z = (k + 0.5) / NZ * columns[i, j]
    order = np.random.default_rng(3).permutation(s.size)
    s, n, z = s[order], n[order], z[order]
    C = np.column_stack([CL.to_xy(s, n), z])
    t = CL.tangent(s)
    U = np.column_stack([0.4 * t[:, 0], 0.4 * t[:, 1], 0.0 * s])
    dummy = openfoam.RunResult(command=["simpleFoam"], log_path=Path("log.simpleFoam"),
                               wall_s=0.0, iterations=1.0, converged=True, residuals={},
                               continuity=None)
    depth = float(columns.mean())
    grid = structured_grid_3d(CASE, C, depth, CL, columns)
    return DepthSolution(case_dir=Path("."), depth_m=depth, C=C, U=U, p=p_of(s, n, z),
                         k=0.0 * s, nut=0.0 * s, grid=grid, bed_centres=np.zeros((1, 3)),
                         bed_tau=np.zeros((1, 3)), result=dummy, column_depth=columns)


def test_grid_discharge_and_head_slope_under_a_tilted_lid() -> None:
    g, slope = CASE.flow.gravity_m_s2, 0.0123

    def p(s: np.ndarray, n: np.ndarray, z: np.ndarray) -> np.ndarray:
        # A lid at the free surface: p/g - h_lid + S s is uniform (the flat mesh's p
        # carries the bed slope).
        return g * (lid_height(s, n) - slope * s + 0.1)

    sol = _synthetic_solution(p)
    idx = sol.grid.index
    assert np.all(np.diff(sol.C[idx[0, 0, :], 2]) > 0)
    # The section's area is the lid's: Q = U W mean(h) in every row.
    _, q = section_discharges_3d(CASE, sol, CL)
    S, N = column_centres()
    np.testing.assert_allclose(q, 0.4 * CL.width / NY * lid_height(S, N).sum(axis=1),
                               rtol=1e-12)
    assert surface_slope_3d(CASE, sol, CL) == pytest.approx(slope, rel=1e-9)
    # Sorting with the flat lid's layers instead puts the lid's cells in wrong layers.
    with pytest.raises(FlowError, match="one-to-one"):
        structured_grid_3d(CASE, sol.C, 0.5 * sol.depth_m, CL)


def test_sampler_follows_sigma_layers_and_the_local_first_centre() -> None:
    ks = bed_ks(CASE)

    def u_sigma(s: np.ndarray, n: np.ndarray, z: np.ndarray) -> np.ndarray:
        # Linear in the sigma coordinate: trilinear interpolation reproduces it.
        sigma = z / lid_height(s, n)
        th = CL.theta(s)
        speed = 0.2 + 0.3 * sigma
        return np.column_stack([speed * np.cos(th), speed * np.sin(th), 0.0 * s])

    arrays = synthetic_field(CASE, u_sigma, lambda s, n, z: 0.0 * s, depth_field=lid_height)
    sp = FlowSampler(CL, arrays, ks=ks)
    rng = np.random.default_rng(11)
    S, N = column_centres()
    i = rng.integers(0, NX, 300)
    j = rng.integers(0, NY, 300)
    s, n = S[i, j], N[i, j]
    h = lid_height(s, n)
    sigma = rng.uniform(0.5 / NZ, 1.0 - 0.5 / NZ, 300)
    u = sp.velocity_sn(s, n, sigma * h)
    np.testing.assert_allclose(np.hypot(u[:, 0], u[:, 1]), 0.2 + 0.3 * sigma, rtol=1e-10)
    # Below the first centre (z1 = h / (2 nz) of that column) the rough log law.
    frac = rng.uniform(0.05, 1.0, 300)
    z1 = 0.5 * h / NZ
    u = sp.velocity_sn(s, n, frac * z1)
    expected = (0.2 + 0.3 * 0.5 / NZ) * rough_wall_factor(frac * z1, z1, ks)
    np.testing.assert_allclose(np.hypot(u[:, 0], u[:, 1]), expected, rtol=1e-10)
    # The water ends at the lid, not at the mean depth.
    np.testing.assert_allclose(sp.depth_at(s, n), h, rtol=1e-12)
    assert sp.contains(np.column_stack([CL.to_xy(s, n), 0.999 * h - CL.slope * s])).all()
    assert not sp.contains(np.column_stack([CL.to_xy(s, n), 1.01 * h - CL.slope * s])).any()


# -- banks and roughness ----------------------------------------------------------------
def test_manning_strickler_roughness_matches_manning_at_every_depth() -> None:
    case = CASE.replace(flow=dataclasses.replace(CASE.flow, ks_3d="manning-strickler"))
    ks = bed_ks(case)
    g, n = case.flow.gravity_m_s2, case.flow.manning_n
    assert ks == pytest.approx((8.1 * math.sqrt(g) * n) ** 6, rel=1e-12)
    assert ks == pytest.approx(7.94e-4, rel=0.01)
    for h in (0.005, 0.02, 0.3):
        # Parker's U/u* = 8.1 (h/Ks)^(1/6) against Manning's h^(1/6) / (n sqrt(g)).
        assert 8.1 * (h / ks) ** (1 / 6) == pytest.approx(h ** (1 / 6) / (n * math.sqrt(g)))
    assert bed_ks(CASE) == pytest.approx(CASE.flow.ks_over_d * CASE.grain.diameter_m)


def test_slip_banks_are_patches_without_wall_laws(tmp_path: Path) -> None:
    assert patch_types_3d(CASE)["leftBank"] == "wall"
    slip = CASE.replace(flow=dataclasses.replace(CASE.flow, banks_3d="slip"))
    types = patch_types_3d(slip)
    assert types["leftBank"] == types["rightBank"] == "patch" and types["bed"] == "wall"
    for case, u_type, nut_type in ((CASE, "noSlip", "nutkWallFunction"),
                                   (slip, "slip", "calculated")):
        out = tmp_path / case.flow.banks_3d
        openfoam.render_templates(TEMPLATE, out, template_values(case, 0.02, 10))
        for name in ("U", "nut", "k", "omega"):
            text = (out / "0" / name).read_text()
            assert "$" not in text
        u = (out / "0" / "U").read_text()
        assert u.count(f"type            {u_type};") >= 2
        assert (out / "0" / "nut").read_text().count(f"type            {nut_type};") >= 2


# -- the real chain --------------------------------------------------------------------
def _smoke(*extra: str) -> Case:
    return load_case(ROOT / "cases" / "smoke-sw.toml",
                     ["flow.model=rans3d", "flow.lid_3d=shallow-water", "mesh.layers_3d=8",
                      "mesh.cell_length_m=0.01", *extra])


@pytest.fixture(scope="module")
def lid_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Case, Path, dict]]:
    if not HAVE_SOLVERS:
        pytest.skip("needs OpenFOAM v1912 (Debian package) and the gmsh Python API")
    from coupler.stages import geometry
    from coupler.stages.flow.rans3d.solver import run_rans3d

    out: dict[str, tuple[Case, Path, dict]] = {}
    root = tmp_path_factory.mktemp("lid")
    for banks in ("no-slip", "slip"):
        case = _smoke(f"flow.banks_3d={banks}")
        work = root / banks
        geometry.build_geometry(case, work / "geometry")
        out[banks] = (case, work / "flow", run_rans3d(case, work / "geometry", work / "flow"))
    return out


@pytest.mark.openfoam
@pytest.mark.gmsh
def test_the_lid_follows_the_shallow_water_surface(lid_runs) -> None:
    case, flow, summary = lid_runs["no-slip"]
    sw = read_field(flow / "lid")
    f = read_field(flow)
    cols = np.asarray(f["h_columns"])
    assert summary["lid_3d"] == "shallow-water" and len(summary["depth_iterations"]) == 1
    # No depth was solved for: the head slope is a diagnostic, not a miss.
    assert summary["depth_converged"] is None and summary["depth_miss"] is None
    # One lid value per column, within a few per cent of the shallow-water depth there
    # (the corner average smooths the cross waves a little).
    lid = lid_from_field(case, Centerline(case.channel), flow / "lid")
    assert np.abs(cols / lid.columns - 1.0).max() < 0.05
    assert cols.max() - cols.min() > 0.1 * cols.mean()  # the surface is not flat
    assert summary["lid_depth_min_m"] == pytest.approx(cols.min())
    assert np.asarray(sw["h"]).min() > 0
    # The top layer's centres sit at (1 - 1/(2 nz)) of their column's lid.
    sp = load_sampler(case, flow)
    nz = case.mesh.layers_3d
    C = np.asarray(f["C"])
    s, n = Centerline(case.channel).to_sn(C[:, :2])
    rel = C[:, 2] / sp.depth_at(s, n)
    top = rel > 1.0 - 1.0 / nz
    assert top.sum() == cols.size
    np.testing.assert_allclose(rel[top], 1.0 - 0.5 / nz, atol=0.02)
    assert summary["discharge_error_max"] < 0.01
    assert 0.5 < summary["surface_slope_over_bed_slope"] < 2.0


@pytest.mark.openfoam
@pytest.mark.gmsh
def test_slip_banks_carry_the_flow_to_the_walls(lid_runs) -> None:
    speeds = {}
    for banks, (case, flow, summary) in lid_runs.items():
        assert summary["banks_3d"] == banks
        sp = load_sampler(case, flow)
        cl = Centerline(case.channel)
        s = np.linspace(cl.meander_start + 0.1, cl.meander_end - 0.1, 40)
        h = sp.depth_at(s, 0.0 * s)
        y = 0.2e-3  # inside the first bank half-cell
        u = sp.velocity_sn(np.tile(s, 2), np.concatenate([0.0 * s + 0.025 - y, 0.0 * s]),
                           np.tile(0.5 * h, 2))
        speed = np.hypot(u[:, 0], u[:, 1])
        speeds[banks] = float(np.mean(speed[:40] / speed[40:]))
    # No-slip banks: the smooth wall law brings the speed down 0.2 mm from the wall; slip
    # banks keep most of the centreline's speed there.
    assert speeds["no-slip"] < 0.7 < speeds["slip"]
