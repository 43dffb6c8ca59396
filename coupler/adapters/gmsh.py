"""Thin wrapper on the gmsh Python API: the only module that imports ``gmsh``.

It builds one kind of mesh: a structured hexahedral channel extruded from a
planform given by paired right/left bank nodes at the same s-stations.

Each bank is a chain of straight segments between consecutive stations, each
segment meshed with exactly two nodes (``setTransfiniteCurve(c, 2)``): one spline
per bank would let gmsh redistribute its nodes by arc length, and the inner and
outer banks have different lengths, so left and right nodes would drift apart by
several cells. With paired nodes and straight, uniformly meshed inlet/outlet
lines, gmsh's transfinite interpolation places the interior node ``(i, j)`` on
the straight cross-section between the paired bank nodes, at ``j / cells_across``
of the way from the right bank: exactly the ``(s_i, n_j)`` grid.

The planform is meshed as a single transfinite surface with four corners; the
volume is extruded in +z with ``layers`` layers of recombined hexahedra. The
OpenCASCADE kernel builds it: the built-in kernel's extrusion is quadratic in the
number of bank segments, and one patch per station interval is slower still in
both kernels (measured: 300k cells take about 6 s this way).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from coupler.errors import MeshError, tail

__all__ = [
    "GMSH_AVAILABLE",
    "SURFACE_GROUPS",
    "VOLUME_GROUP",
    "gmsh_version",
    "session",
    "structured_channel_msh",
]

log = logging.getLogger(__name__)

try:
    import gmsh

    GMSH_AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where gmsh is missing
    gmsh = None
    GMSH_AVAILABLE = False

# gmsh keeps one global model per process: serialise sessions between threads.
_LOCK = threading.Lock()

SURFACE_GROUPS = ("inlet", "outlet", "leftBank", "rightBank", "bed", "top")
VOLUME_GROUP = "channel"


def gmsh_version() -> str:
    """Version string of the gmsh Python API, or ``""`` when it is not installed."""
    return str(gmsh.__version__) if GMSH_AVAILABLE else ""


@contextmanager
def session() -> Iterator[Any]:
    """Initialise gmsh quietly for the duration of a ``with`` block.

    Yields:
        The ``gmsh`` module, initialised with a fresh model.

    Raises:
        MeshError: When the gmsh Python API is not installed.
    """
    if not GMSH_AVAILABLE:
        raise MeshError("the gmsh Python API is not installed (pip install gmsh)")
    with _LOCK:
        # interruptible=False: gmsh would otherwise install a SIGINT handler, which
        # fails outside the main thread and steals Ctrl-C from the caller.
        gmsh.initialize(readConfigFiles=False, interruptible=False)
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.option.setNumber("General.Verbosity", 2)
            # Keep gmsh's warnings and errors for MeshError.log_tail.
            gmsh.logger.start()
            gmsh.model.add("channel")
            yield gmsh
        finally:
            gmsh.logger.stop()
            gmsh.finalize()


def _log_messages(g: Any) -> list[str]:
    try:
        return [str(m) for m in g.logger.get()]
    except Exception:  # the logger is best effort; it must never mask the real error
        return []


def _as_xy(a: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
        raise MeshError(f"{name} must have shape (N, 2) with N >= 2, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MeshError(f"{name} contains non-finite coordinates")
    return arr


def structured_channel_msh(
    right_xy: ArrayLike,
    left_xy: ArrayLike,
    path: str | Path,
    *,
    cells_across: int,
    layers: int,
    thickness: float,
    top: Callable[[np.ndarray], np.ndarray] | None = None,
) -> dict[str, Any]:
    """Mesh a channel planform with hexahedra and write it as ASCII msh 2.2.

    Args:
        right_xy: Right-bank nodes (NS+1, 2) at the stations, inlet first.
        left_xy: Left-bank nodes (NS+1, 2) at the same stations.
        path: Output ``.msh`` file.
        cells_across: Cells between the banks.
        layers: Cell layers in z.
        thickness: Height of the mesh (m); the bed is at z = 0, the top at z = thickness.
        top: Optional top height (m) at node positions ``(N, 2)``: each node column is
            then stretched from ``thickness`` to it, keeping equal layers.

    Returns:
        ``cells`` (hexahedra), ``nodes``, ``faces`` (element count per physical
        surface), ``seconds`` (wall time) and ``gmsh_version``.

    Raises:
        MeshError: For bad input or when gmsh fails or produces unexpected counts.
    """
    right = _as_xy(right_xy, "right_xy")
    left = _as_xy(left_xy, "left_xy")
    if right.shape != left.shape:
        raise MeshError(f"bank arrays differ in shape: {right.shape} vs {left.shape}")
    if cells_across < 1 or layers < 1:
        raise MeshError(f"cells_across={cells_across} and layers={layers} must be >= 1")
    if not thickness > 0.0:
        raise MeshError(f"thickness must be > 0, got {thickness!r}")
    ring = np.concatenate([right, left[::-1]])
    signed_area = 0.5 * float(np.sum(ring[:, 0] * np.roll(ring[:, 1], -1)
                                     - np.roll(ring[:, 0], -1) * ring[:, 1]))
    if not signed_area > 0.0:
        # Swapped banks would give a clockwise loop and inverted hexahedra.
        raise MeshError(f"planform loop is not counter-clockwise (signed area {signed_area:g});"
                        " is the left bank on the left looking downstream?")
    ns = right.shape[0] - 1
    out = Path(path)
    t0 = time.perf_counter()
    with session() as g:
        try:
            faces, cells, nodes = _build(g, right, left, cells_across, layers, thickness)
            if top is not None:
                _stretch_to_top(g, thickness, top)
            g.option.setNumber("Mesh.MshFileVersion", 2.2)
            g.option.setNumber("Mesh.Binary", 0)
            g.option.setNumber("Mesh.SaveAll", 0)
            out.parent.mkdir(parents=True, exist_ok=True)
            g.write(str(out))
        except MeshError as exc:
            exc.log_tail = exc.log_tail or tail(_log_messages(g))
            raise
        except Exception as exc:  # gmsh raises a bare Exception carrying its last error
            raise MeshError(f"gmsh failed: {exc}", command="gmsh python api",
                            log_tail=tail(_log_messages(g))) from exc
        warnings = [m for m in _log_messages(g) if m.startswith("Warning")]
    for w in warnings:
        log.warning("gmsh: %s", w)
    expected = {
        "inlet": cells_across * layers,
        "outlet": cells_across * layers,
        "leftBank": ns * layers,
        "rightBank": ns * layers,
        "bed": ns * cells_across,
        "top": ns * cells_across,
    }
    if faces != expected or cells != ns * cells_across * layers:
        raise MeshError(
            f"gmsh produced an unexpected mesh: faces {faces}, cells {cells}; "
            f"expected {expected}, cells {ns * cells_across * layers}"
        )
    seconds = time.perf_counter() - t0
    log.info("meshed %d hexahedra in %.2f s -> %s", cells, seconds, out)
    return {
        "cells": cells,
        "nodes": nodes,
        "faces": faces,
        "seconds": seconds,
        "gmsh_version": gmsh_version(),
    }


def _stretch_to_top(g: Any, thickness: float, top: Callable[[np.ndarray], np.ndarray]) -> None:
    tags, coords, _ = g.model.mesh.getNodes()
    xyz = np.asarray(coords, dtype=float).reshape(-1, 3)
    height = np.asarray(top(xyz[:, :2]), dtype=float)
    if height.shape != (len(xyz),) or not np.all(np.isfinite(height)) or height.min() <= 0.0:
        raise MeshError("top height must be one finite positive value per node")
    xyz[:, 2] *= height / thickness
    for tag, p in zip(tags, xyz, strict=True):
        g.model.mesh.setNode(int(tag), p.tolist(), [])


def _build(
    g: Any, right: np.ndarray, left: np.ndarray, nb: int, nz: int, thickness: float
) -> tuple[dict[str, int], int, int]:
    # OpenCASCADE, not the built-in kernel: the built-in extrusion of a face with
    # thousands of edges is quadratic (6.6 s for 6000 edges, 0.2 s with OCC).
    occ = g.model.occ
    ns = right.shape[0] - 1
    pr = [occ.addPoint(float(x), float(y), 0.0) for x, y in right]
    pl = [occ.addPoint(float(x), float(y), 0.0) for x, y in left]
    # Counter-clockwise seen from +z (the water is left of the right bank walking
    # downstream), so the bed normal is +z and extrusion gives positive hexahedra.
    right_lines = [occ.addLine(pr[i], pr[i + 1]) for i in range(ns)]
    outlet = occ.addLine(pr[ns], pl[ns])
    left_lines = [occ.addLine(pl[i + 1], pl[i]) for i in reversed(range(ns))]
    inlet = occ.addLine(pl[0], pr[0])
    loop = occ.addCurveLoop([*right_lines, outlet, *left_lines, inlet])
    bed = occ.addPlaneSurface([loop])
    ext = occ.extrude([(2, bed)], 0.0, 0.0, float(thickness), numElements=[nz], recombine=True)
    occ.synchronize()
    top = ext[0][1]
    vol = ext[1][1]
    mesh = g.model.mesh
    for c in (*right_lines, *left_lines):
        mesh.setTransfiniteCurve(c, 2)
    mesh.setTransfiniteCurve(outlet, nb + 1)
    mesh.setTransfiniteCurve(inlet, nb + 1)
    mesh.setTransfiniteSurface(bed, "Left", [pr[0], pr[ns], pl[ns], pl[0]])
    mesh.setRecombine(2, bed)

    def side(curve: int) -> int:
        # The side wall swept by a bed curve is its other adjacent surface.
        up = [int(t) for t in g.model.getAdjacencies(1, curve)[0] if t != bed]
        if len(up) != 1:
            raise MeshError(f"bed curve {curve} borders surfaces {up} besides the bed")
        return up[0]

    groups = {
        "inlet": [side(inlet)],
        "outlet": [side(outlet)],
        "leftBank": [side(c) for c in left_lines],
        "rightBank": [side(c) for c in right_lines],
        "bed": [bed],
        "top": [top],
    }
    for name, tags in groups.items():
        g.model.addPhysicalGroup(2, tags, name=name)
    g.model.addPhysicalGroup(3, [vol], name=VOLUME_GROUP)
    mesh.generate(3)
    faces = {}
    for name, tags in groups.items():
        n = 0
        for tag in tags:
            types, elems, _ = mesh.getElements(2, tag)
            if any(t != 3 for t in types):  # 3 = 4-node quadrangle
                raise MeshError(f"surface {name} holds non-quadrilateral elements {types}")
            n += sum(len(e) for e in elems)
        faces[name] = n
    types, vol_elems, _ = mesh.getElements(3, vol)
    if any(t != 5 for t in types):  # 5 = 8-node hexahedron
        raise MeshError(f"volume holds non-hexahedral elements {types}")
    cells = sum(len(e) for e in vol_elems)
    node_tags, _, _ = mesh.getNodes()
    return faces, cells, len(node_tags)
