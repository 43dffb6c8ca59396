"""Geometry stage: flow meshes (via :mod:`coupler.adapters.gmsh`) and STL surfaces.

Everything is built on one structured grid of the channel: stations
``s_i = i L / NS`` (i = 0..NS, NS = round(L / mesh.cell_length_m), from
:meth:`Centerline.stations`) and cross-stream positions
``n_j = -W/2 + j W / NB`` (j = 0..NB, NB = mesh.cells_across, so j = 0 is the
right bank and j = NB the left bank). Node (i, j) sits at
``Centerline.to_xy(s_i, n_j)``; the flow meshes and the STL files share these
planform positions exactly.

Flow meshes (``flow2d.msh``, ``flow3d.msh``) are flat: bed at z = 0, top at
z = thickness, ``NS x NB x layers`` hexahedra, physical surfaces ``inlet``,
``outlet``, ``leftBank``, ``rightBank``, ``bed``, ``top`` and the volume
``channel`` (ASCII msh 2.2).

STL surfaces are in DEM coordinates (tilted): the bed at ``z_bed(s) = -slope s``,
the banks from the bed up to ``channel.bank_height_m`` above it. Each quad
(a, b, c, d) is split into triangles ``(a, b, c)`` = 2q and ``(a, c, d)`` = 2q+1
(vertex order flipped for the right bank), so triangle order is:

- ``leftBank.stl``, ``rightBank.stl``: quad q = i is station interval i, corners
  bottom(s_i), bottom(s_i+1), top(s_i+1), top(s_i). Triangle k lies in station
  interval ``k // 2``.
- ``bed.stl``: quad q = i * NB + j spans stations i..i+1 and n_j..n_j+1 (j = 0 at
  the right bank). Triangle k lies in interval ``k // (2 NB)`` and cross-stream
  strip ``(k // 2) % NB``.
- ``inlet.stl`` (s = 0) and ``outlet.stl`` (s = L): quad q = j spans n_j..n_j+1
  from the bed to the bank top; triangle k lies in strip ``k // 2``.

Wall stations (``mesh.wall_sag_over_d`` set, :func:`wall_stations`): the STL
surfaces, and so the DEM's coarse bed and lid built from ``bed.stl``, use stations of
their own, spaced by the local radius of curvature so that every bank chord sags
at most ``wall_sag_over_d`` grain diameters from the true bank (capped at
``mesh.wall_max_spacing_m``); the flow meshes keep the uniform stations above,
since nothing of the flow reads the STL files.  The triangle order is the same
with NS the number of wall station intervals.  Unset, the walls use the flow's
stations and the files are those of the uniform grid, byte for byte.

Normals (facet normals and the right-hand vertex winding agree) of the bed and
both banks point into the channel, towards the water. The inlet and outlet normals
both point downstream (+tangent): into the channel at the inlet, out of it at the
outlet.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coupler.adapters import gmsh as gmsh_adapter
from coupler.case.geometry import Centerline
from coupler.case.hydraulics import uniform_flow
from coupler.contracts.rundir import summary_path, write_text
from coupler.contracts.stl import write_stl
from coupler.progress import Progress, ProgressCallback

if TYPE_CHECKING:
    from coupler.case.config import Case

__all__ = [
    "STL_NAMES",
    "PlanformGrid",
    "build_geometry",
    "planform_grid",
    "stl_triangles",
    "wall_grid",
    "wall_spacing",
    "wall_stations",
    "write_centerline_csv",
    "write_flow_msh",
    "write_stls",
]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
STL_NAMES = ("bed", "leftBank", "rightBank", "inlet", "outlet")


@dataclass(frozen=True)
class PlanformGrid:
    """The structured (s, n) grid of a channel and its planform positions.

    Attributes:
        s: Stations (NS+1,), inlet to outlet.
        n: Cross-stream positions (NB+1,), right bank (-W/2) to left bank (+W/2).
        xy: Planform positions (NS+1, NB+1, 2) of node (i, j).
    """

    s: FloatArray
    n: FloatArray
    xy: FloatArray

    @property
    def cells_along(self) -> int:
        """NS, the number of station intervals."""
        return len(self.s) - 1

    @property
    def cells_across(self) -> int:
        """NB, the number of cells between the banks."""
        return len(self.n) - 1


def planform_grid(case: Case, centerline: Centerline,
                  s: FloatArray | None = None) -> PlanformGrid:
    """The structured grid of a case: stations along and ``cells_across`` strips.

    Args:
        case: The case (``mesh`` and ``channel`` are read).
        centerline: The case's centerline.
        s: Stations to use; default the flow's uniform ones (``mesh.cell_length_m``).
    """
    if s is None:
        s = centerline.stations(case.mesh.cell_length_m)
    half = 0.5 * case.channel.width_m
    n = np.linspace(-half, half, case.mesh.cells_across + 1)
    ss, nn = np.meshgrid(s, n, indexing="ij")
    xy = centerline.to_xy(ss.ravel(), nn.ravel()).reshape(len(s), len(n), 2)
    return PlanformGrid(s=s, n=n, xy=xy)


# How fast the wall spacing may grow along s (d spacing / ds).  The sag spacing jumps
# where the curvature does (a straight reach meeting the sine's apex): unlimited, the
# interval across the jump would reach far into the bend and its chord would sag
# by several times the tolerance.  0.2 keeps neighbouring intervals within 20 %.
WALL_SPACING_GRADATION = 0.2
# Resolution of the quadrature of ds / spacing: fine against the smallest spacing so
# that the stations follow the spacing to a few per cent.
_SPACING_SAMPLES_PER_STATION = 16


def wall_spacing(case: Case, centerline: Centerline, s: ArrayLike) -> FloatArray:
    """The sag-limited wall station spacing (m) at centerline arc lengths ``s``.

    A chord of length c on a circle of radius r sags by ``c**2 / (8 r)``.  The two
    banks share their stations (the bed joins them), and the outer bank, at radius
    ``R + W/2`` with ``R = 1/|kappa(s)|``, sags most: its chord ``c = ds (R + W/2) / R``
    for a centerline step ds.  Holding its sag at ``tol d`` (``tol`` =
    ``mesh.wall_sag_over_d``, d = ``grain.diameter_m``) gives::

        spacing = sqrt(8 R tol d) / sqrt(1 + W / (2 R))

    which is the centerline form ``sqrt(8 R tol d)`` up to the outer-bank factor
    (1.08 at the default flume's apex), capped at ``mesh.wall_max_spacing_m`` (the
    whole of a straight reach, R = inf).  These are the raw values; the stations
    follow them after the gradation limit of :func:`wall_stations`.

    Raises:
        ValueError: When ``mesh.wall_sag_over_d`` is unset.
    """
    tol = case.mesh.wall_sag_over_d
    if tol is None:
        raise ValueError("mesh.wall_sag_over_d is unset: the walls use the flow's stations")
    kappa = np.abs(centerline.curvature(np.asarray(s, dtype=float)))
    cap = case.mesh.wall_max_spacing_m
    half_w = 0.5 * case.channel.width_m
    sag = 8.0 * tol * case.grain.diameter_m
    with np.errstate(divide="ignore"):
        raw = np.sqrt(sag / (kappa * (1.0 + kappa * half_w)))
    return np.minimum(raw, cap)


def _limit_gradation(s: FloatArray, h: FloatArray, g: float) -> FloatArray:
    """The largest ``f <= h`` with ``|f(a) - f(b)| <= g |a - b|`` (sorted ``s``).

    ``f(s) = min over s' of h(s') + g |s - s'|``, split into the s' <= s and s' >= s
    halves, each a running minimum.
    """
    fwd = g * s + np.minimum.accumulate(h - g * s)
    bwd = -g * s + np.minimum.accumulate((h + g * s)[::-1])[::-1]
    return np.minimum(fwd, bwd)


def wall_stations(case: Case, centerline: Centerline) -> FloatArray:
    """Stations of the STL walls, inlet (0) to outlet (L) exactly.

    Unset ``mesh.wall_sag_over_d``: the flow's uniform stations, the same array as
    :meth:`Centerline.stations` gives.  Set: the spacing of :func:`wall_spacing`,
    limited to grow by :data:`WALL_SPACING_GRADATION` per metre of s, is
    integrated as ``F(s) = int_0^s ds' / spacing(s')``; the N = ceil(F(L))
    intervals take equal steps F(L) / N <= 1 of F, so each is at most the spacing
    around it and the spacing varies smoothly along s.
    """
    if case.mesh.wall_sag_over_d is None:
        return centerline.stations(case.mesh.cell_length_m)
    length = centerline.length
    # The spacing is smallest at the tightest radius; sample well below it.
    probe = np.linspace(0.0, length, max(2, math.ceil(length / 5.0e-4)) + 1)
    finest = float(wall_spacing(case, centerline, probe).min())
    n = max(len(probe) - 1, math.ceil(_SPACING_SAMPLES_PER_STATION * length / finest))
    grid = np.linspace(0.0, length, n + 1)
    sp = _limit_gradation(grid, wall_spacing(case, centerline, grid), WALL_SPACING_GRADATION)
    inv = 1.0 / sp
    f = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(grid))])
    nst = max(1, math.ceil(f[-1] - 1e-9))
    s = np.interp(f[-1] * np.arange(nst + 1) / nst, f, grid)
    s[0], s[-1] = 0.0, length
    return s


def wall_grid(case: Case, centerline: Centerline) -> PlanformGrid:
    """The grid of the STL surfaces: :func:`wall_stations` along, ``cells_across``."""
    return planform_grid(case, centerline, wall_stations(case, centerline))


def write_flow_msh(
    case: Case, centerline: Centerline, path: str | Path, *, thickness_m: float, layers: int = 1,
    top: Callable[[FloatArray], FloatArray] | None = None,
) -> dict[str, Any]:
    """Write a flat structured hexahedral flow mesh (bed z = 0, top z = thickness).

    Args:
        case: The case (``mesh`` and ``channel`` sections are read).
        centerline: The case's centerline.
        path: Output ``.msh`` file (ASCII msh 2.2).
        thickness_m: Mesh height, usually the flow depth (m).
        layers: Cell layers in z (1 for the depth-averaged model).
        top: Optional top height (m) at node positions ``(N, 2)`` (a lid that is not
            flat); ``thickness_m`` is then only the height the columns are built at.

    Returns:
        ``path``, ``cells``, ``cells_along``, ``cells_across``, ``layers``,
        ``stations`` (station count NS+1), ``thickness_m``, ``faces`` per physical
        surface, ``nodes`` and ``seconds``.

    Raises:
        MeshError: When gmsh fails or is missing.
    """
    grid = planform_grid(case, centerline)
    res = gmsh_adapter.structured_channel_msh(
        grid.xy[:, 0], grid.xy[:, -1], path,
        cells_across=grid.cells_across, layers=layers, thickness=thickness_m, top=top,
    )
    return {
        "path": str(path),
        "cells": res["cells"],
        "cells_along": grid.cells_along,
        "cells_across": grid.cells_across,
        "layers": layers,
        "stations": len(grid.s),
        "thickness_m": float(thickness_m),
        "faces": res["faces"],
        "nodes": res["nodes"],
        "seconds": res["seconds"],
    }


def _split_quads(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray,
                 flip: bool = False) -> FloatArray:
    """Triangles (Q*2, 3, 3): quad q gives (a, b, c) as 2q and (a, c, d) as 2q+1."""
    if flip:
        t0, t1 = np.stack([a, c, b], axis=1), np.stack([a, d, c], axis=1)
    else:
        t0, t1 = np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)
    return np.stack([t0, t1], axis=1).reshape(-1, 3, 3)


def stl_triangles(case: Case, centerline: Centerline,
                  grid: PlanformGrid | None = None) -> dict[str, FloatArray]:
    """Triangles (T, 3, 3) of every STL surface in DEM coordinates, in file order.

    See the module docstring for the order and orientation.

    Args:
        case: The case.
        centerline: The case's centerline.
        grid: The grid to triangulate; default the walls' (:func:`wall_grid`).
    """
    g = grid if grid is not None else wall_grid(case, centerline)
    ns, nb = g.cells_along, g.cells_across
    zb = centerline.z_bed(g.s) + 0.0  # + 0.0 turns the inlet's -0.0 into 0.0
    h = case.channel.bank_height_m
    pts = np.concatenate([g.xy, np.broadcast_to(zb[:, None, None], (ns + 1, nb + 1, 1))], axis=2)
    up = np.array([0.0, 0.0, h])

    # Bed quads, ordered i-major then j.
    a = pts[:-1, :-1].reshape(-1, 3)
    b = pts[1:, :-1].reshape(-1, 3)
    c = pts[1:, 1:].reshape(-1, 3)
    d = pts[:-1, 1:].reshape(-1, 3)
    out = {"bed": _split_quads(a, b, c, d)}

    for name, j, flip in (("leftBank", nb, False), ("rightBank", 0, True)):
        bot = pts[:, j]
        out[name] = _split_quads(bot[:-1], bot[1:], bot[1:] + up, bot[:-1] + up, flip=flip)

    for name, i in (("inlet", 0), ("outlet", ns)):
        bot = pts[i]
        out[name] = _split_quads(bot[:-1], bot[1:], bot[1:] + up, bot[:-1] + up)
    return out


def write_stls(case: Case, centerline: Centerline, out_dir: str | Path,
               grid: PlanformGrid | None = None) -> dict[str, Path]:
    """Write ``bed``, ``leftBank``, ``rightBank``, ``inlet``, ``outlet`` ``.stl`` files.

    Returns:
        Surface name -> written path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, tris in stl_triangles(case, centerline, grid).items():
        p = out / f"{name}.stl"
        write_stl(p, name, tris)
        paths[name] = p
    return paths


def write_centerline_csv(path: str | Path, centerline: Centerline, s: FloatArray) -> None:
    """Write ``s,x,y,z,theta,curvature`` at the stations, floats in ``repr`` form."""
    cols = centerline.table(s)
    cols["z"] = cols["z"] + 0.0  # no "-0.0" at the inlet
    names = ("s", "x", "y", "z", "theta", "curvature")
    data = np.column_stack([cols[k] for k in names]).tolist()
    lines = [",".join(names)] + [",".join(repr(float(v)) for v in row) for row in data]
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")


def _area(tris: FloatArray) -> float:
    return float(0.5 * np.linalg.norm(
        np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum())


def _planform_area(xy: FloatArray) -> float:
    a, b, c, d = xy[:-1, :-1], xy[1:, :-1], xy[1:, 1:], xy[:-1, 1:]
    # Shoelace formula on each quad (a, b, c, d), counter-clockwise.
    x = np.stack([a[..., 0], b[..., 0], c[..., 0], d[..., 0]])
    y = np.stack([a[..., 1], b[..., 1], c[..., 1], d[..., 1]])
    return float(0.5 * np.sum(x * np.roll(y, -1, axis=0) - np.roll(x, -1, axis=0) * y))


def build_geometry(case: Case, out_dir: str | Path,
                   progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Geometry stage: centerline table, STL surfaces, flow meshes and a summary.

    Writes into ``out_dir``: ``centerline.csv``, ``stations.npy``, the five STL
    files, ``flow2d.msh`` (one layer, thickness = uniform-flow depth), ``flow3d.msh``
    when ``case.flow.model == "rans3d"`` (``mesh.layers_3d`` layers, same
    thickness) and the stage summary.

    Returns:
        The summary dict (also written into ``out_dir``).

    Raises:
        MeshError: When gmsh fails or produces an unexpected mesh.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rans = case.flow.model == "rans3d"
    total = 5 if rans else 4
    t0 = time.perf_counter()

    def report(done: int, message: str) -> None:
        if progress is not None:
            progress(Progress(stage="geometry", done=done, total=total, unit="steps",
                              message=message))

    report(0, "centerline")
    cl = Centerline(case.channel)
    grid = planform_grid(case, cl)
    write_centerline_csv(out / "centerline.csv", cl, grid.s)
    np.save(out / "stations.npy", grid.s)

    report(1, "STL surfaces")
    walls = grid if case.mesh.wall_sag_over_d is None else wall_grid(case, cl)
    tris = stl_triangles(case, cl, walls)
    for name, t in tris.items():
        write_stl(out / f"{name}.stl", name, t)

    depth = uniform_flow(case).depth_m
    report(2, "flow2d.msh")
    meshes = {"flow2d": write_flow_msh(case, cl, out / "flow2d.msh", thickness_m=depth)}
    if rans:
        report(3, "flow3d.msh")
        meshes["flow3d"] = write_flow_msh(case, cl, out / "flow3d.msh", thickness_m=depth,
                                          layers=case.mesh.layers_3d)
    for info in meshes.values():
        info["path"] = Path(info["path"]).name

    bank_len = {
        side: float(np.linalg.norm(np.diff(grid.xy[:, j], axis=0), axis=1).sum())
        for side, j in (("left", -1), ("right", 0))
    }
    summary: dict[str, Any] = {
        "stations": len(grid.s),
        "cells_along": grid.cells_along,
        "cells_across": grid.cells_across,
        "station_spacing_m": float(grid.s[1] - grid.s[0]),
        "depth_m": depth,
        "cells": {k: v["cells"] for k, v in meshes.items()},
        "meshes": meshes,
        "triangles": {k: len(v) for k, v in tris.items()},
        "lengths_m": {
            "centerline": cl.length,
            "left_bank": bank_len["left"],
            "right_bank": bank_len["right"],
        },
        "areas_m2": {
            "planform": _planform_area(grid.xy),
            "nominal_planform": cl.length * case.channel.width_m,
            **{k: _area(v) for k, v in tris.items()},
        },
        "bank_height_m": case.channel.bank_height_m,
        "gmsh_version": gmsh_adapter.gmsh_version(),
        "planform": case.channel.planform,
        "bend_apexes_m": [float(a) for a in cl.bed_apexes()],
    }
    if case.mesh.wall_sag_over_d is not None:
        ds = np.diff(walls.s)
        summary["wall_stations"] = {"stations": len(walls.s),
                                    "min_spacing_m": float(ds.min()),
                                    "max_spacing_m": float(ds.max())}
    if hasattr(cl, "transform"):
        summary["planform_transform"] = cl.transform()
    summary["seconds"] = time.perf_counter() - t0
    write_text(summary_path(out), json.dumps(summary, indent=2) + "\n")
    report(total, "done")
    log.info("geometry: %d stations, %s cells in %.2f s", len(grid.s), summary["cells"],
             summary["seconds"])
    return summary
