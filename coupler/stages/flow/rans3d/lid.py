"""rans3d's rigid lid at a shallow-water surface (``flow.lid_3d = "shallow-water"``).

3-D river models commonly put a rigid lid at the free surface computed by a 2-D model
and solve the 3-D flow under it. Here the shallow-water model of the same case (its
own plug-in, called through the registry) is solved into ``<flow stage>/lid``; its
depth h at the cell centres of the planform grid becomes the lid height above the
flat 3-D mesh's bed: a node at fraction ``z / t`` of the flat mesh's thickness ``t``
moves to ``(z / t) h(s, n)``, so every column keeps ``mesh.layers_3d`` equal layers.

The same planform grid means one lid value per 3-D column, at its centre; the nodes
on the banks, the inlet and the outlet (half a cell beyond the outer centres) take
the linear extrapolation of the two nearest centres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RegularGridInterpolator

from coupler.case.geometry import Centerline
from coupler.case.schema import Case
from coupler.contracts.field import read_field
from coupler.errors import ContractError, FlowError
from coupler.progress import ProgressCallback
from coupler.stages.flow.common import structured_grid
from coupler.stages.flow.registry import get_model

__all__ = ["LID_DIR", "Lid", "lid_from_field", "solve_lid"]

LID_DIR = "lid"
SHALLOW_WATER = "shallow-water"


@dataclass(frozen=True)
class Lid:
    """The lid height over the planform grid.

    Attributes:
        columns: (nx, ny) lid height above the bed at the column centres (m), ``i``
            along s, ``j`` from the right bank.
        length: Centerline length (m).
        width: Channel width (m).
    """

    columns: NDArray[np.float64]
    length: float
    width: float

    @property
    def mean_depth(self) -> float:
        """Mean lid height (equal columns: the section-mean depth)."""
        return float(self.columns.mean())

    def mesh_columns(self, case: Case, centerline: Centerline) -> NDArray[np.float64]:
        """The lid heights the 3-D mesh has: each column's mean of its four top corners.

        The mesh's nodes take :meth:`at_sn` at the planform grid's corners, so a cell's
        centre lies at its layer's sigma times this mean, not times the lid at the
        column centre (they differ where the lid curves).
        """
        from coupler.stages.geometry import planform_grid

        xy = planform_grid(case, centerline).xy
        s, n = centerline.to_sn(xy.reshape(-1, 2))
        h = self.at_sn(s, n).reshape(xy.shape[:2])
        return 0.25 * (h[:-1, :-1] + h[1:, :-1] + h[1:, 1:] + h[:-1, 1:])

    def at_sn(self, s: NDArray[np.float64], n: NDArray[np.float64]) -> NDArray[np.float64]:
        """Lid height at channel coordinates, linear between the column centres."""
        nx, ny = self.columns.shape
        sc = (np.arange(nx) + 0.5) * self.length / nx
        nc = (np.arange(ny) + 0.5) * self.width / ny - 0.5 * self.width
        f = RegularGridInterpolator((sc, nc), self.columns, method="linear",
                                    bounds_error=False, fill_value=None)
        return np.asarray(f(np.column_stack([s, n])), dtype=float)


def lid_from_field(case: Case, centerline: Centerline, field_dir: Path) -> Lid:
    """The lid from a finished shallow-water stage's ``field.npz``.

    Raises:
        FlowError: The field is missing, lacks the depth, has a dry cell, or does not
            lie on the case's planform grid.
    """
    try:
        arrays = read_field(field_dir)
    except ContractError as exc:
        raise FlowError(f"lid: {exc}") from None
    if "h" not in arrays:
        raise FlowError(f"lid: {Path(field_dir) / 'field.npz'} holds no depth h")
    C = np.asarray(arrays["C"], dtype=float)
    h = np.asarray(arrays["h"], dtype=float)
    nx = len(centerline.stations(case.mesh.cell_length_m)) - 1
    ny = case.mesh.cells_across
    if C.shape != (nx * ny, 3) or h.shape != (nx * ny,):
        raise FlowError(f"lid: the shallow-water field has {len(h)} cells, not the "
                        f"{nx} x {ny} planform grid")
    if not (np.all(np.isfinite(h)) and h.min() > 0.0):
        raise FlowError(f"lid: the shallow-water depth has a dry or non-finite cell "
                        f"(min h = {float(np.nanmin(h)):.3g} m)")
    grid = structured_grid(case, C, centerline)
    return Lid(columns=h[grid.index], length=centerline.length, width=centerline.width)


def solve_lid(case: Case, centerline: Centerline, geometry_dir: Path, out_dir: Path, *,
              nprocs: int = 1, progress: ProgressCallback | None = None) -> Lid:
    """Solve the case's shallow-water flow into ``out_dir`` and return its surface.

    Raises:
        FlowError: The shallow-water solve failed, or its field is unusable.
    """
    sw_case = dataclasses.replace(case, flow=dataclasses.replace(case.flow, model=SHALLOW_WATER))
    get_model(SHALLOW_WATER).run(sw_case, Path(geometry_dir), Path(out_dir), nprocs=nprocs,
                                 progress=progress)
    return lid_from_field(case, centerline, Path(out_dir))
