"""Flow stage, model ``rans3d``: 3-D rigid-lid RANS (simpleFoam, k-omega SST).

The case comes from ``templates/openfoam/rans3d/``: a flat mesh of ``mesh.layers_3d``
layers between the bed (z = 0) and a rigid lid (z = h), SIMPLEC with relaxation
U 0.7 and k/omega 0.5, ``linearUpwind`` for U and ``upwind`` for k and omega
(``../shared/reference/SOLVER-NOTES.md``). The lid is ``slip``; the bed is a
rough wall (``nutkRoughWallFunction``, Ks from :func:`bed_ks`: ``flow.ks_over_d`` x
grain diameter, or the Manning-Strickler Ks of ``flow.manning_n``); the banks are
smooth no-slip walls (``nutkWallFunction``) or, with ``flow.banks_3d = "slip"``,
frictionless; the inlet carries the discharge with 5 % turbulence intensity; the
outlet holds p = 0.

With ``flow.lid_3d = "shallow-water"`` the lid is not flat and not solved for: it
follows the depth of a shallow-water solve of the same case
(:mod:`~coupler.stages.flow.rans3d.lid`), and one solve under it is the stage; the
head slope under the lid is then a diagnostic of how well the two models' friction
agrees.

Unlike the depth-averaged model, the friction is not an input: the banks and the
bed produce it. The depth is therefore solved for. For a trial depth h the
water-surface slope under the lid, ``-dH/ds`` with ``H = p / g`` fitted along the
centre of the channel, is compared with the bed slope S; the depth is updated
(ratio rule ``h (S_h / S)^(1/3)`` first, then secant steps on ``ln S_h`` against
``ln h``) until ``|S_h / S - 1| <= flow.depth_tolerance`` or
``flow.max_depth_iterations`` solves were made. A miss is not an error: the
stage finishes with the closest depth and the stage summary states the miss.

Every trial depth reuses one mesh, scaled in z by ``transformPoints``, so all
trials share the same cells and each trial starts from the closest one so far.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coupler.adapters import openfoam
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import hop_height, uniform_flow
from coupler.case.schema import Case
from coupler.contracts.field import write_field
from coupler.contracts.rundir import summary_path, write_text
from coupler.errors import FlowError, MeshError
from coupler.progress import Progress, ProgressCallback
from coupler.stages.flow.rans3d.lid import LID_DIR, Lid, solve_lid

__all__ = [
    "BANK_BCS",
    "CS_ROUGHNESS",
    "MANNING_STRICKLER_ALPHA",
    "PATCH_TYPES_3D",
    "TEMPLATE",
    "DepthSolution",
    "Grid3D",
    "bed_ks",
    "bed_shear_velocity",
    "next_depth",
    "patch_face_count",
    "patch_types_3d",
    "prepare_mesh",
    "read_patch_vectors",
    "run_rans3d",
    "section_discharges_3d",
    "slope_window",
    "solve_at_depth",
    "structured_grid_3d",
    "summarize",
    "surface_slope_3d",
    "template_values",
]

log = logging.getLogger(__name__)

MODEL = "rans3d"
TEMPLATE = openfoam.TEMPLATE_ROOT / "rans3d"
PATCH_TYPES_3D: dict[str, str] = {
    "bed": "wall", "leftBank": "wall", "rightBank": "wall",
    "top": "patch", "inlet": "patch", "outlet": "patch",
}
# flow.banks_3d -> the banks' boundary conditions. Slip banks are plain patches, so the
# wall distance of the SST blending and the wall functions see the bed alone.
BANK_BCS: dict[str, dict[str, str]] = {
    "no-slip": {"bank_u": "noSlip", "bank_nut": "nutkWallFunction",
                "bank_k": "kqRWallFunction", "bank_omega": "omegaWallFunction"},
    "slip": {"bank_u": "slip", "bank_nut": "calculated", "bank_k": "zeroGradient",
             "bank_omega": "zeroGradient"},
}
# Manning-Strickler, U / u* = ALPHA (h / Ks)^(1/6) with ALPHA = 8.1 (Parker 1991,
# J. Hydraul. Eng. 117(2), 131-149), against Manning's U / u* = h^(1/6) / (n sqrt(g)):
# Ks = (ALPHA sqrt(g) n)^6.
MANNING_STRICKLER_ALPHA = 8.1
# OpenFOAM's rough wall law is u+ = ln(E y+ / (1 + Cs Ks+)) / kappa with E = 9.8.
# In the fully rough limit it equals Nikuradse's ln(30 z / Ks) / kappa only for
# Cs = E / 30; with the often quoted Cs = 0.5 the near-bed velocity comes out
# 15 % below the Nikuradse law for the same Ks (measured on the straight check).
WALL_E = 9.8
CS_ROUGHNESS = WALL_E / 30.0
TURBULENT_INTENSITY = 0.05
# Inlet mixing length relative to the depth (about 0.07 x hydraulic diameter).
MIXING_LENGTH_OVER_DEPTH = 0.1
C_MU = 0.09
# Guards on a converged field (as in the depth-averaged model).
SPEED_GUARD = 10.0
CONTINUITY_GUARD = 0.03
# Depth updates: surface slope ~ h^-3 at fixed discharge (Cf constant).
DEFAULT_SLOPE_EXPONENT = -3.0
MAX_DEPTH_STEP = 2.0
# Straight channels: fit the surface slope past the inlet development, clear of
# the outlet.
STRAIGHT_WINDOW = (0.2, 0.9)
CENTRE_BAND = 0.25
WARM_START_FIELDS = ("U", "p", "k", "omega", "nut")


# -- grid -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Grid3D:
    """Cells sorted onto the structured (s, n, z) grid of the channel mesh.

    Attributes:
        index: (nx, ny, nz) cell indices in OpenFOAM order; i along s, j from the
            right bank (n = -W/2) to the left bank, k from the bed up.
        s: (Nc,) arc length of each cell centre.
        n: (Nc,) cross-stream coordinate of each cell centre.
    """

    index: NDArray[np.int64]
    s: NDArray[np.float64]
    n: NDArray[np.float64]

    @property
    def shape(self) -> tuple[int, int, int]:
        nx, ny, nz = self.index.shape
        return int(nx), int(ny), int(nz)


def structured_grid_3d(case: Case, C: NDArray[np.float64], depth_m: float,
                       centerline: Centerline,
                       column_depth: NDArray[np.float64] | None = None) -> Grid3D:
    """Sort 3-D cell centres onto the (s, n, z) grid of the structured channel mesh.

    Args:
        case: The case.
        C: (Nc, 3) cell centres.
        depth_m: Lid height of a flat lid.
        centerline: The case's centerline.
        column_depth: (nx, ny) lid height per column, for a lid that is not flat.

    Raises:
        FlowError: The cells do not form the expected structured grid.
    """
    nx = len(centerline.stations(case.mesh.cell_length_m)) - 1
    ny = case.mesh.cells_across
    if C.shape[0] % (nx * ny):
        raise FlowError(f"mesh has {C.shape[0]} cells, not a multiple of the {nx} x {ny} "
                        "planform grid")
    nz = C.shape[0] // (nx * ny)
    s, n = centerline.to_sn(C[:, :2])
    i = np.floor(s / centerline.length * nx).astype(np.int64)
    j = np.floor((n / centerline.width + 0.5) * ny).astype(np.int64)
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    if column_depth is None:
        top = np.full(C.shape[0], depth_m)
    else:
        top = np.full(C.shape[0], depth_m)
        top[ok] = column_depth[i[ok], j[ok]]
    k = np.floor(C[:, 2] / top * nz).astype(np.int64)
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny) & (k >= 0) & (k < nz)
    index = np.full((nx, ny, nz), -1, dtype=np.int64)
    if ok.all():
        index[i, j, k] = np.arange(C.shape[0])
    if not ok.all() or (index < 0).any():
        raise FlowError(f"cell centres do not map one-to-one onto the structured "
                        f"{nx} x {ny} x {nz} (s, n, z) grid of the channel")
    return Grid3D(index=index, s=s, n=n)


# -- boundary values ---------------------------------------------------------------------
_NFACES_RE = r"\b{name}\s*\{{[^{{}}]*?\bnFaces\s+(\d+)\s*;"


def patch_face_count(boundary_path: Path, patch: str) -> int:
    """Faces of one patch, from a ``constant/polyMesh/boundary`` file.

    Raises:
        FlowError: The patch is not in the file.
    """
    text = Path(boundary_path).read_text(encoding="utf-8", errors="replace")
    m = re.search(_NFACES_RE.format(name=re.escape(patch)), text, re.S)
    if not m:
        raise FlowError(f"patch {patch} not in {boundary_path}")
    return int(m.group(1))


def read_patch_vectors(path: Path, patch: str, n_faces: int) -> NDArray[np.float64]:
    """Read the ``value`` of one patch of an ASCII volVectorField file.

    The adapter's :func:`coupler.adapters.openfoam.read_field` reads internal fields only;
    the bed shear stress and the bed face centres are patch values.

    Args:
        path: Field file.
        patch: Patch name.
        n_faces: Faces of the patch (expands a ``uniform`` value).

    Returns:
        ``(n_faces, 3)`` values.

    Raises:
        FlowError: The patch or its value is missing or malformed.
    """
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    start = text.find("boundaryField")
    m = re.compile(r"\n\s*" + re.escape(patch) + r"\s*\{").search(text, max(start, 0))
    if start < 0 or not m:
        raise FlowError(f"{path}: no boundary entry for patch {patch}")
    block_end = text.find("}", m.end())
    v = re.compile(r"\bvalue\s+(uniform|nonuniform)\s+").search(text, m.end(), block_end)
    if not v:
        raise FlowError(f"{path}: patch {patch} has no value")
    if v.group(1) == "uniform":
        end = text.index(";", v.end())
        vals = np.array(text[v.end():end].replace("(", " ").replace(")", " ").split(), float)
        if vals.size != 3:
            raise FlowError(f"{path}: malformed uniform value on patch {patch}")
        return np.tile(vals, (n_faces, 1))
    lst = re.compile(r"List<vector>\s*(\d+)\s*\(").search(text, v.end())
    if not lst:
        raise FlowError(f"{path}: malformed nonuniform value on patch {patch}")
    count = int(lst.group(1))
    end = text.index(";", lst.end())
    body = text[lst.end():end]
    body = body[: body.rindex(")")]
    vals = np.array(body.replace("(", " ").replace(")", " ").split(), float)
    if count != n_faces or vals.size != 3 * count:
        raise FlowError(f"{path}: patch {patch} holds {vals.size // 3} vectors, "
                        f"expected {n_faces}")
    return vals.reshape(count, 3)


# -- one depth -------------------------------------------------------------------------
@dataclass(frozen=True)
class DepthSolution:
    """A converged 3-D field at one trial depth.

    Attributes:
        case_dir: The OpenFOAM case.
        depth_m: Mesh thickness (the trial depth h).
        C, U, p, k, nut: Cell centres and fields, OpenFOAM order.
        grid: Cells on the structured grid.
        bed_centres: (Nb, 3) bed face centres; bed_tau: (Nb, 3) kinematic bed shear stress.
        result: The simpleFoam run.
        column_depth: (nx, ny) lid height of each column (default all ``depth_m``: a
            flat lid).
    """

    case_dir: Path
    depth_m: float
    C: NDArray[np.float64]
    U: NDArray[np.float64]
    p: NDArray[np.float64]
    k: NDArray[np.float64]
    nut: NDArray[np.float64]
    grid: Grid3D
    bed_centres: NDArray[np.float64]
    bed_tau: NDArray[np.float64]
    result: openfoam.RunResult
    column_depth: NDArray[np.float64] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.column_depth is None:
            nx, ny, _ = self.grid.shape
            object.__setattr__(self, "column_depth", np.full((nx, ny), self.depth_m))


def bed_ks(case: Case) -> float:
    """The bed's Nikuradse roughness Ks (m) that the rough wall function is given.

    ``flow.ks_3d = "grain"``: ``flow.ks_over_d`` grain diameters. ``"manning-strickler"``:
    the Ks whose Manning-Strickler friction equals the 2-D models' Manning n
    (:data:`MANNING_STRICKLER_ALPHA`); a case that gives ``flow.cf`` instead takes the n
    of that Cf at the uniform-flow depth.
    """
    fl = case.flow
    if fl.ks_3d == "grain":
        return float(fl.ks_over_d * case.grain.diameter_m)
    n = fl.manning_n
    if n is None:
        h = uniform_flow(case).depth_m
        n = math.sqrt(fl.cf or 0.0) * h ** (1.0 / 6.0) / math.sqrt(fl.gravity_m_s2)
    return float((MANNING_STRICKLER_ALPHA * math.sqrt(fl.gravity_m_s2) * n) ** 6)


def patch_types_3d(case: Case) -> dict[str, str]:
    """The 3-D mesh's patch types: banks are walls unless ``flow.banks_3d = "slip"``."""
    types = dict(PATCH_TYPES_3D)
    if case.flow.banks_3d == "slip":
        types["leftBank"] = types["rightBank"] = "patch"
    return types


def template_values(case: Case, depth_m: float, end_time: int) -> dict[str, object]:
    """Placeholder values of the rans3d templates for a lid at ``depth_m``.

    Args:
        case: The case.
        depth_m: Trial depth (sets the initial velocity, k, omega and the inlet
            mixing length).
        end_time: SIMPLE iteration limit (``endTime``).
    """
    fl = case.flow
    u = fl.discharge_m3_s / (case.channel.width_m * depth_m)
    k0 = 1.5 * (TURBULENT_INTENSITY * u) ** 2
    lm = MIXING_LENGTH_OVER_DEPTH * depth_m
    tol = float(fl.tolerance)
    return {
        "u_init": float(u),
        "discharge": float(fl.discharge_m3_s),
        "k_init": float(k0),
        "intensity": float(TURBULENT_INTENSITY),
        "omega_init": float(math.sqrt(k0) / (C_MU**0.25 * lm)),
        "mixing_length": float(lm),
        "ks": bed_ks(case),
        "cs": float(CS_ROUGHNESS),
        "kappa": float(fl.kappa),
        "nu": float(case.water.kinematic_viscosity_m2_s),
        "end_time": int(end_time),
        "tol_p": tol,
        "tol_u": tol,
        "tol_turb": tol,
        **BANK_BCS[fl.banks_3d],
    }


def prepare_mesh(case: Case, centerline: Centerline, mesh_dir: Path,
                 geometry_dir: Path | None = None, lid: Lid | None = None) -> float:
    """Convert the 3-D flow mesh into ``mesh_dir/constant/polyMesh``.

    Uses ``geometry_dir/flow3d.msh`` when it exists, else writes one at the
    uniform-flow depth with ``mesh.layers_3d`` layers. With a ``lid``, writes one whose
    top follows the lid (and returns its mean height).

    Returns:
        The mesh thickness (m).

    Raises:
        MeshError: The mesh is missing patches or fails checkMesh.
    """
    from coupler.stages import geometry as meshing

    mesh_dir = Path(mesh_dir)
    if mesh_dir.exists():
        shutil.rmtree(mesh_dir)
    mesh_dir.mkdir(parents=True)
    depth = uniform_flow(case).depth_m if lid is None else lid.mean_depth
    msh = Path(geometry_dir) / "flow3d.msh" if geometry_dir is not None else None
    if lid is not None:
        msh = mesh_dir / "flow3d.msh"

        def top(xy: NDArray[np.float64]) -> NDArray[np.float64]:
            return lid.at_sn(*centerline.to_sn(xy))

        meshing.write_flow_msh(case, centerline, msh, thickness_m=depth,
                               layers=case.mesh.layers_3d, top=top)
    elif msh is None or not msh.is_file():
        msh = mesh_dir / "flow3d.msh"
        meshing.write_flow_msh(case, centerline, msh, thickness_m=depth,
                               layers=case.mesh.layers_3d)
    openfoam.render_templates(TEMPLATE, mesh_dir, template_values(case, depth, 1))
    openfoam.gmsh_to_foam(msh, mesh_dir, patch_types=patch_types_3d(case))
    check = openfoam.check_mesh(mesh_dir)
    if not check.ok or check.bounds is None:
        hint = ""
        if lid is not None:
            # Sigma layers under a steep lid warp every horizontal face by more than
            # the layer's thickness, and OpenFOAM's face decomposition inverts.
            hint = (f": the shallow-water lid spans {lid.columns.min():.4g}-"
                    f"{lid.columns.max():.4g} m, too steep for {case.mesh.layers_3d} layers "
                    "on this planform grid (fewer layers, shorter cells, or "
                    "flow.lid_3d = \"solved-depth\")")
        raise MeshError(f"checkMesh reports a bad 3-D mesh in {mesh_dir}{hint}",
                        log_path=str(check.log))
    if lid is not None:
        return depth
    thickness = float(check.bounds[1][2] - check.bounds[0][2])
    # checkMesh prints 6 digits: a mesh made at the uniform-flow depth is taken
    # at that depth exactly, so no trial rescales it by rounding noise.
    return depth if abs(thickness / depth - 1.0) < 1e-5 else thickness


def solve_at_depth(
    case: Case,
    centerline: Centerline,
    mesh_dir: Path,
    mesh_thickness_m: float,
    case_dir: Path,
    depth_m: float,
    *,
    nprocs: int = 1,
    progress: ProgressCallback | None = None,
    max_iterations: int | None = None,
    initial_from: Path | None = None,
    lid: Lid | None = None,
) -> DepthSolution:
    """Solve the 3-D flow with the lid at ``depth_m`` on the mesh of ``mesh_dir``.

    Args:
        case: The case.
        centerline: Its centerline.
        mesh_dir: Directory holding ``constant/polyMesh`` (see :func:`prepare_mesh`).
        mesh_thickness_m: Thickness of that mesh; it is scaled in z to ``depth_m``.
        case_dir: OpenFOAM case to create (replaced if present).
        depth_m: Trial depth h.
        nprocs: MPI ranks.
        progress: Solver progress callback.
        max_iterations: SIMPLE iteration limit; default ``flow.max_iterations``.
        initial_from: A solved case on the same mesh (any depth) whose latest
            U, p, k, omega and nut start this solve; the cells correspond one to
            one because every trial scales the same mesh.
        lid: The lid the mesh of ``mesh_dir`` was built under (``depth_m`` is then its
            mean height and ``mesh_thickness_m`` the same).

    Raises:
        FlowError: The solver failed, did not converge, or the field fails the
            speed or continuity guard.
    """
    case_dir = Path(case_dir)
    if case_dir.exists():
        shutil.rmtree(case_dir)
    iters = int(max_iterations if max_iterations is not None else case.flow.max_iterations)
    openfoam.render_templates(TEMPLATE, case_dir, template_values(case, depth_m, iters))
    shutil.copytree(Path(mesh_dir) / "constant" / "polyMesh", case_dir / "constant" / "polyMesh")
    if initial_from is not None:
        src = Path(initial_from) / openfoam.latest_time(Path(initial_from))
        # phi is left out: simpleFoam rebuilds it from U on the rescaled faces.
        for name in WARM_START_FIELDS:
            shutil.copyfile(src / name, case_dir / "0" / name)
    ratio = depth_m / mesh_thickness_m
    if abs(ratio - 1.0) > 1e-12:
        openfoam.run(case_dir, ["transformPoints", "-scale", f"(1 1 {ratio:.12g})"],
                     error_cls=MeshError)
    result = openfoam.run_solver(case_dir, "simpleFoam", nprocs=nprocs, progress=progress,
                                 max_iterations=iters)
    tdir = case_dir / openfoam.latest_time(case_dir)
    C = openfoam.read_field(tdir / "C")
    nc = C.shape[0]
    U = openfoam.read_field(tdir / "U", n_cells=nc)
    p = openfoam.read_field(tdir / "p", n_cells=nc)
    k = openfoam.read_field(tdir / "k", n_cells=nc)
    nut = openfoam.read_field(tdir / "nut", n_cells=nc)
    nb = patch_face_count(case_dir / "constant" / "polyMesh" / "boundary", "bed")
    bed_centres = read_patch_vectors(tdir / "C", "bed", nb)
    bed_tau = read_patch_vectors(tdir / "wallShearStress", "bed", nb)
    if not all(np.isfinite(a).all() for a in (U, p, k, nut, bed_tau)):
        raise FlowError(f"non-finite values in the converged field of {case_dir}",
                        log_path=str(result.log_path))
    columns = lid.mesh_columns(case, centerline) if lid is not None else None
    grid = structured_grid_3d(case, C, depth_m, centerline, columns)
    sol = DepthSolution(case_dir=case_dir, depth_m=depth_m, C=C, U=U, p=p, k=k, nut=nut,
                        grid=grid, bed_centres=bed_centres, bed_tau=bed_tau, result=result,
                        column_depth=columns)
    mean_u = case.flow.discharge_m3_s / (case.channel.width_m * depth_m)
    speed = float(np.linalg.norm(U, axis=1).max())
    if speed > SPEED_GUARD * mean_u:
        raise FlowError(f"speed {speed:.4g} m/s exceeds {SPEED_GUARD:g} x the mean velocity "
                        f"{mean_u:.4g} m/s: the field is wrong", log_path=str(result.log_path))
    _, q = section_discharges_3d(case, sol, centerline)
    err = np.abs(q / case.flow.discharge_m3_s - 1.0)
    if err.max() > CONTINUITY_GUARD:
        raise FlowError(f"cross-section discharge off by {err.max():.2%} (guard "
                        f"{CONTINUITY_GUARD:.0%}): the field is not trustworthy",
                        log_path=str(result.log_path))
    return sol


# -- diagnostics --------------------------------------------------------------------------
def section_discharges_3d(case: Case, sol: DepthSolution, centerline: Centerline,
                          rows: NDArray[np.int64] | None = None
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Discharge through cross-sections normal to the centerline at cell-centre rows.

    ``Q_i = sum_jk (U . T(s_ijk)) dn dz`` (midpoint rule over the section).

    Returns:
        ``(s_i, Q_i)`` for the requested rows (default all).
    """
    nx, ny, nz = sol.grid.shape
    rows = np.arange(nx) if rows is None else np.asarray(rows)
    idx = sol.grid.index[rows]
    t = centerline.tangent(sol.grid.s[idx])
    un = sol.U[idx, 0] * t[..., 0] + sol.U[idx, 1] * t[..., 1]
    area = centerline.width / ny * sol.column_depth[rows] / nz
    return sol.grid.s[idx].mean(axis=(1, 2)), (area * un.sum(axis=2)).sum(axis=1)


def slope_window(case: Case, centerline: Centerline) -> tuple[float, float]:
    """The s-range over which the mean surface slope is fitted.

    On a meander: whole wavelengths (the bends' set-up and set-down cancel),
    leaving out the first wavelength when there are two or more, where the flow
    still develops from the inlet. On a straight channel: 20-90 % of the length.
    """
    cl = centerline
    if cl.p.theta0 == 0.0:
        return STRAIGHT_WINDOW[0] * cl.length, STRAIGHT_WINDOW[1] * cl.length
    skip = cl.p.wavelength if cl.p.waves >= 2 else 0.0
    return cl.meander_start + skip, cl.meander_end


def surface_slope_3d(case: Case, sol: DepthSolution, centerline: Centerline,
                     window: tuple[float, float] | None = None) -> float:
    """Mean water-surface slope ``-dH/ds`` under the lid, ``H = p / g - h_lid``.

    Least-squares line through H of the top-layer cells in the centre half of
    the channel (``|n| <= W/4``) over ``window`` (default :func:`slope_window`).
    The lid height enters because a lid at the true free surface has a uniform
    head ``p / g - h_lid + S s`` (the flat mesh takes the bed slope into p); it is
    constant under a flat lid.

    Raises:
        FlowError: Too few cells in the window.
    """
    lo, hi = window if window is not None else slope_window(case, centerline)
    top = sol.grid.index[:, :, -1].ravel()
    s, n = sol.grid.s[top], sol.grid.n[top]
    m = (s >= lo) & (s <= hi) & (np.abs(n) <= CENTRE_BAND * centerline.width + 1e-12)
    if m.sum() < 3:
        raise FlowError(f"too few lid cells ({int(m.sum())}) in s = [{lo:g}, {hi:g}] to "
                        "fit the surface slope")
    lid = sol.column_depth.ravel()
    H = sol.p[top][m] / case.flow.gravity_m_s2 - lid[m]
    return float(-np.polyfit(s[m], H, 1)[0])


def bed_shear_velocity(sol: DepthSolution, centerline: Centerline,
                       window: tuple[float, float]) -> float:
    """sqrt of the mean bed shear stress magnitude over the bed faces in ``window``."""
    s, _ = centerline.to_sn(sol.bed_centres[:, :2])
    m = (s >= window[0]) & (s <= window[1])
    if not m.any():
        raise FlowError(f"no bed faces in s = [{window[0]:g}, {window[1]:g}]")
    return float(math.sqrt(np.linalg.norm(sol.bed_tau[m], axis=1).mean()))


def next_depth(history: list[tuple[float, float]], bed_slope: float) -> float:
    """Next trial depth from the (depth, surface slope) pairs so far.

    The first step assumes ``S ~ h^-3``; later ones take the secant of ``ln S``
    against ``ln h`` through the last two trials (falling back to the exponent
    -3 when the secant is flat, of the wrong sign or implausibly steep). A step
    changes h by at most a factor of 2.
    """
    h1, s1 = history[-1]
    b = DEFAULT_SLOPE_EXPONENT
    if len(history) >= 2:
        h0, s0 = history[-2]
        if h0 != h1 and s0 > 0 and s1 > 0:
            cand = math.log(s1 / s0) / math.log(h1 / h0)
            if -10.0 <= cand <= -0.5:
                b = cand
    if s1 <= 0 or not math.isfinite(s1):
        return h1 * MAX_DEPTH_STEP
    step = math.log(bed_slope / s1) / b
    step = max(-math.log(MAX_DEPTH_STEP), min(math.log(MAX_DEPTH_STEP), step))
    return h1 * math.exp(step)


# -- stage --------------------------------------------------------------------------------
def _report(progress: ProgressCallback | None, done: int, total: int, message: str,
            metrics: dict[str, Any]) -> None:
    if progress is not None:
        progress(Progress(stage="flow", done=done, total=total, unit="depth iterations",
                          message=message, metrics=metrics))


def _keep_logs_only(case_dir: Path) -> None:
    for p in case_dir.iterdir():
        if p.name.startswith("log."):
            continue
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()


def run_rans3d(case: Case, geometry_dir: Path, out_dir: Path, *, nprocs: int = 1,
               progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Flow stage for ``flow.model = "rans3d"``: depth iteration, then the outputs.

    Writes ``out_dir/case/`` (the OpenFOAM case at the final depth),
    ``out_dir/iterations/NN/`` (logs of every trial depth), ``field.npz``,
    ``field.vtu`` and the stage summary.

    Args:
        case: The case.
        geometry_dir: Finished geometry stage (``flow3d.msh`` is used if present).
        out_dir: Directory to write into.
        nprocs: MPI ranks.
        progress: Progress callback (solver iterations and depth iterations).

    Returns:
        The summary dict.

    Raises:
        FlowError: A solve failed or did not converge.
        MeshError: The mesh is bad.
    """
    t0 = time.monotonic()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fl, ch = case.flow, case.channel
    cl = Centerline(ch)
    hyd = uniform_flow(case)
    window = slope_window(case, cl)
    mesh_dir = out_dir / "mesh"
    lid: Lid | None = None
    if fl.lid_3d == "shallow-water":
        _report(progress, 0, 1, "shallow-water solve for the lid", {})
        lid = solve_lid(case, cl, geometry_dir, out_dir / LID_DIR, nprocs=nprocs,
                        progress=progress)
    thickness = prepare_mesh(case, cl, mesh_dir, geometry_dir, lid=lid)
    iter_root = out_dir / "iterations"
    if iter_root.exists():
        shutil.rmtree(iter_root)
    # A lid at a computed surface is not moved: one solve, its head slope a diagnostic.
    total = 1 if lid is not None else int(fl.max_depth_iterations)
    history: list[tuple[float, float]] = []
    records: list[dict[str, Any]] = []
    best: tuple[float, int, DepthSolution] | None = None
    depth = hyd.depth_m if lid is None else thickness
    clamped = False
    for it in range(total):
        _report(progress, it, total, f"depth iteration {it + 1}: h = {depth:.5g} m",
                {"depth_m": depth})
        t_it = time.monotonic()
        sol = solve_at_depth(case, cl, mesh_dir, thickness, iter_root / f"{it:02d}", depth,
                             nprocs=nprocs, progress=progress,
                             initial_from=None if best is None else best[2].case_dir, lid=lid)
        slope = surface_slope_3d(case, sol, cl, window)
        err = slope / ch.slope - 1.0
        records.append({
            "iteration": it + 1, "depth_m": depth, "surface_slope": slope,
            "slope_ratio": slope / ch.slope, "rel_error": err,
            "solver_iterations": int(sol.result.iterations), "warm_start": it > 0,
            "converged": bool(sol.result.converged),
            "final_residuals": sol.result.residuals, "wall_s": time.monotonic() - t_it,
        })
        log.info("rans3d depth %.5g m: surface slope %.5g (%.2f x bed slope)", depth, slope,
                 slope / ch.slope)
        if best is None or abs(err) < best[0]:
            if best is not None:
                _keep_logs_only(best[2].case_dir)
            best = (abs(err), it, sol)
        else:
            _keep_logs_only(sol.case_dir)
        _report(progress, it + 1, total, f"h = {depth:.5g} m: slope ratio {slope / ch.slope:.4f}",
                {"depth_m": depth, "slope_ratio": slope / ch.slope})
        history.append((depth, slope))
        if abs(err) <= fl.depth_tolerance:
            break
        if it + 1 < total:
            new = next_depth(history, ch.slope)
            # Above the banks the DEM geometry no longer holds the water.
            if new > ch.bank_height_m:
                new, clamped = ch.bank_height_m, True
            if any(abs(new / h - 1.0) < 1e-9 for h, _ in history):
                break
            depth = new
    assert best is not None
    err_abs, best_it, sol = best
    final_dir = out_dir / "case"
    if final_dir.exists():
        shutil.rmtree(final_dir)
    shutil.move(str(sol.case_dir), str(final_dir))
    sol = dataclasses.replace(sol, case_dir=final_dir)
    met = err_abs <= fl.depth_tolerance
    if not met and lid is not None:
        log.info("rans3d under the shallow-water lid: head slope %.4g x the bed slope",
                 records[best_it]["slope_ratio"])
    elif not met:
        log.warning("rans3d depth iteration missed the tolerance: surface slope off by "
                    "%.2f %% (tolerance %.2f %%)", 100 * err_abs, 100 * fl.depth_tolerance)
    summary = summarize(case, sol, cl, window, records, best_it, met)
    summary["depth_clamped_to_bank_height"] = clamped
    summary["nprocs"] = int(nprocs)
    nx, ny, nz = sol.grid.shape
    write_field(out_dir, {
        "C": sol.C, "U": sol.U, "p": sol.p, "k": sol.k, "nut": sol.nut, "model": MODEL,
        "depth_m": sol.depth_m, "cf": summary["cf"], "ustar_m_s": summary["shear_velocity_m_s"],
        "kappa": fl.kappa, "nx_along": nx, "ny_across": ny, "nz_layers": nz,
        # What the sampler's wall laws and sigma layers must follow.
        "h_columns": sol.column_depth, "ks_m": bed_ks(case), "banks": fl.banks_3d,
    })
    openfoam.write_vtu(sol.case_dir, out_dir / "field.vtu",
              {"U": sol.U, "p": sol.p, "H": sol.p / fl.gravity_m_s2, "k": sol.k,
               "nut": sol.nut})
    shutil.rmtree(mesh_dir, ignore_errors=True)
    summary["wall_s"] = time.monotonic() - t0
    write_text(summary_path(out_dir), json.dumps(summary, indent=2) + "\n")
    return summary


def summarize(case: Case, sol: DepthSolution, centerline: Centerline,
              window: tuple[float, float], records: list[dict[str, Any]], best_it: int,
              met: bool) -> dict[str, Any]:
    """The rans3d flow summary: depth iteration, hydraulics at the final depth, checks."""
    fl, ch = case.flow, case.channel
    g = fl.gravity_m_s2
    h = sol.depth_m
    u = fl.discharge_m3_s / (ch.width_m * h)
    ustar = bed_shear_velocity(sol, centerline, window)
    rel = case.grain.density_kg_m3 / case.water.density_kg_m3 - 1.0
    shields = ustar**2 / (rel * g * case.grain.diameter_m)
    _, q = section_discharges_3d(case, sol, centerline)
    final = records[best_it]
    nx, ny, nz = sol.grid.shape
    return {
        "model": MODEL,
        "depth_m": h,
        "velocity_m_s": u,
        "shear_velocity_m_s": ustar,
        "shear_velocity_uniform_m_s": math.sqrt(g * h * ch.slope),
        "cf": ustar**2 / u**2,
        "froude": u / math.sqrt(g * h),
        "shields": shields,
        "hop_height_m": hop_height(case.grain.diameter_m, shields, fl.critical_shields),
        "bed_slope": ch.slope,
        "surface_slope": final["surface_slope"],
        "surface_slope_over_bed_slope": final["slope_ratio"],
        "depth_rel_error_of_slope": final["rel_error"],
        "depth_tolerance": fl.depth_tolerance,
        # Under the shallow-water lid no depth is solved for: nothing converged or missed.
        "depth_converged": met if fl.lid_3d == "solved-depth" else None,
        "depth_miss": None if met or fl.lid_3d != "solved-depth" else (
            f"surface slope is {final['slope_ratio']:.4f} x the bed slope "
            f"({100 * abs(final['rel_error']):.2f} % off, tolerance "
            f"{100 * fl.depth_tolerance:.2f} %) after {len(records)} depth iterations"),
        "depth_iterations": records,
        "final_iteration": best_it + 1,
        "slope_window_m": list(window),
        "uniform_flow": uniform_flow(case).as_dict(),
        "ks_m": bed_ks(case),
        "ks_3d": fl.ks_3d,
        "roughness_cs": CS_ROUGHNESS,
        "banks_3d": fl.banks_3d,
        "lid_3d": fl.lid_3d,
        "lid_depth_min_m": float(sol.column_depth.min()),
        "lid_depth_max_m": float(sol.column_depth.max()),
        "cells": int(sol.C.shape[0]),
        "nx_along": nx,
        "ny_across": ny,
        "nz_layers": nz,
        "iterations": int(sol.result.iterations),
        "converged": bool(sol.result.converged),
        "tolerance": fl.tolerance,
        "final_residuals": sol.result.residuals,
        "discharge_error_max": float(np.abs(q / fl.discharge_m3_s - 1.0).max()),
        "max_speed_m_s": float(np.linalg.norm(sol.U, axis=1).max()),
        "shear_velocity_note": (
            "shear_velocity_m_s is sqrt of the mean computed bed shear stress over the "
            "slope window; the banks carry the rest of the drag"),
        "openfoam": openfoam.foam_version(),
    }
