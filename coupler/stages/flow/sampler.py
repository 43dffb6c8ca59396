"""Fluid velocity at DEM particle positions, for both flow models.

The DEM works in tilted coordinates (bed at ``z_bed(s) = -slope * s``); the flow
meshes are flat.  A DEM point ``(x, y, z)`` is mapped to channel coordinates
``(s, n)`` (:class:`coupler.case.inverse.FastInverse`) and its height above the bed
``zeta = z + slope * s``; the field is read there and returned in DEM
coordinates.

Structured grid.  Both flow meshes are structured in ``(s, n[, zeta])``: cells
along are uniform in ``s`` (``Centerline.stations``), cells across uniform in
``n``, layers uniform in ``z``.  :func:`load_sampler` maps every cell centre of
``field.npz`` to ``(s, n)`` once and sorts it onto that grid; sampling is then
index arithmetic plus bilinear (2-D) or trilinear (3-D) interpolation between
the nominal cell-centre positions ``((i + 1/2) ds, -W/2 + (j + 1/2) dn,
(k + 1/2) dz)``.  A real mesh's centroids deviate from those nominal positions by
second-order curvature effects (about 0.3 % of a cell for the paper's flume);
:attr:`FlowSampler.grid_offset` reports the measured deviation.

Between the outermost cell centres and the banks, the inlet, the outlet, the bed
and the lid (half a cell), the field is **clamped constant** (the value at the
outermost centre), except for rans3d's walls (below).  Points outside the channel raise
:class:`~coupler.case.geometry.OutsideChannelError`; nothing is extrapolated beyond
the walls.

Depth-averaged model (paper eqs 9-10).  The horizontal velocity at relative
height ``xi = zeta / h`` is the depth-averaged ``U`` times the eq-9 profile
factor

    g(xi) = 1 + sqrt(Cf) (6 / kappa) (xi - xi^2 / 2 - 1/3),

obtained from eq 9 with ``phi = <u>/u* = 1/sqrt(Cf)`` and the local
``u* = sqrt(Cf) |U|``; its depth average is exactly 1.  The secondary velocity at
the bed (eq 10), with eq 10's ``n`` pointing away from the centre of curvature
rewritten in the project's left-normal convention, is

    u_nb = -(beta_s h / u*) [u*^2 kappa_c A + g dH/dn],
    A = 24/(5 kappa^2) + 4 beta_s/kappa + beta_s^2,  beta_s = phi - 2/kappa,

with ``kappa_c`` the signed centerline curvature at ``s`` and ``dH/dn`` (``H = p/g``)
from central differences across the structured grid (second-order one-sided at
the banks).  The paper gives only the bed value; it is spread over the depth as
``u_n(xi) = u_nb (1 - 2 xi)`` along the centerline's left normal ``N(s)``, a
profile with zero depth average so that the depth-averaged cross-stream flux
stays the 2-D field's.  Where the local ``u*`` vanishes the secondary velocity is
set to 0 (eq 10 is singular there).  ``A`` equals ``<u_s^2>/u*^2`` of the eq-9
profile, so eq 10's bracket is the water column's net cross-stream force
(centrifugal minus surface slope).  A 2-D solution balances ``<u>^2/r`` instead,
leaving ``u*^2 (4/(5 kappa^2))/r`` outward: on the paper's flume eq 10 gives about
0.36 m/s (0.64 U) at the bed, pointing away from the centre of curvature, and the
vertical profile eq 10 derives from (eddy viscosity ``kappa u* h / 6``, bed
friction ``u*/beta_s`` times the bed velocity) would then carry a large net
cross-stream discharge.  ``closure="zero-flux"`` uses instead the ``dH/dn`` at
which that profile carries none: the classical inward helical flow at the bed
(about -6 h/r U here).  ``secondary=False`` switches the secondary flow off.

Shallow-water model.  As the depth-averaged model, with the local depth
``h(s, n)`` (array ``h`` of ``field.npz``, bilinear between cell centres) in place
of the uniform one: ``xi = zeta / h`` in eq 9, ``h`` in eq 10, and the water's top
at ``zeta = h``.  ``p = g H`` is the computed free surface, so eq 10's ``dH/dn``
(closure ``paper``) is the computed cross-stream surface slope, as in the paper.
At the entry of a bend the computed surface does not follow the curvature
step: the superelevation builds up over a few widths and overshoots in cross
waves (about 9 cm long on the default meander), so ``paper``'s bed velocity
oscillates there, while ``zero-flux`` (which takes ``dH/dn`` from the local
curvature, not from the surface) switches on with the curvature.  ``spiral-lag``
(:mod:`coupler.stages.flow.secondary`) replaces the local curvature by its value
lagged over Delft3D's adaptation length (``spiral-lag-saturated``: its equilibrium
saturated in sharp bends); ``near_bed_profile="rough-log"`` replaces
eq 9 by the rough log law with the flow's own Cf.  Dry cells
(``h <= 0``) are refused when the field is loaded.  :meth:`FlowSampler.depth_at`
and :meth:`FlowSampler.hop_height_at` give the local h and eq 29's local H_s.

rans3d.  Trilinear interpolation of the 3-D ``U`` (already in flat (x, y, z)
components).  Below the first cell centre from a wall the solver knows only that
centre's value, and its wall function assumed a law between it and the wall; the
sampler follows that law (issue #22, item 2; :mod:`coupler.stages.flow.wall_law`),
scaled so that it equals the interpolated value at the first centre:

- bed (``zeta < z1 = dz/2``): ``U`` times the rough log law's
  ``ln(30 zeta / ks) / ln(30 z1 / ks)`` (0 below ``ks/30``), with the
  ``nutkRoughWallFunction``'s ``ks = flow.ks_over_d * d``;
- banks (distance ``y < y1 = dn/2``): ``U`` times Spalding's smooth law
  ``u(y)/u(y1)``, with the shear velocity at which the law passes through the
  interpolated speed parallel to the bank at ``y1`` (``nutkWallFunction``'s law,
  ``nu = water.kinematic_viscosity_m2_s``);
- corners (below both first centres): the product of the two factors, each
  taken as if the other wall were absent (the bank factor from the corner cell's
  speed), a closure of ours: the wall functions treat each wall on its own too.

All three components are scaled (the wall-normal one vanishes at the wall as
well).  The lid (slip), the inlet and the outlet stay clamped.  Without ``ks``
and ``nu`` (a :class:`FlowSampler` built directly) the first cell's value is
held constant down to the walls, as before.

Both models: the flow follows the tilted bed, so the DEM vertical component gets
``w += -slope * (u . T(s))`` with ``T`` the centerline tangent (the flat field's
own vertical component, zero in 2-D, is kept).

Speed: points are processed in cache-sized blocks (inverse and field in one
pass); :func:`bench_sampler` times it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coupler.case.geometry import Centerline
from coupler.case.inverse import FastInverse
from coupler.contracts.field import FIELD_FILE, read_field
from coupler.errors import ContractError, FlowError, OutsideChannelError
from coupler.stages.flow.secondary import SpiralLag, log_profile_factor
from coupler.stages.flow.wall_law import NIKURADSE_KS_OVER_Z0, rough_wall_factor, smooth_wall_factor

if TYPE_CHECKING:

    from coupler.case.schema import Case

__all__ = [
    "FlowSampler",
    "load_sampler",
    "profile_factor",
    "secondary_bed_velocity",
    "structured_centres",
]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
MODELS = ("depth-averaged", "rans3d", "shallow-water")
# Models whose field is one layer with the eq 9-10 reconstruction.
_DEPTH_AVERAGED = ("depth-averaged", "shallow-water")
# "paper" is the stored value of flow.secondary_flow = "eq10-surface-slope"
# (coupler.case.schema.VALUE_NAMES).
CLOSURES = ("paper", "zero-flux", "spiral-lag", "spiral-lag-saturated")
# Closures whose curvature is the lagged one of coupler.stages.flow.secondary.SpiralLag.
_SPIRAL = ("spiral-lag", "spiral-lag-saturated")
# flow.near_bed_profile: eq 9, or the rough log law (coupler.stages.flow.secondary).
PROFILES = ("eq9", "rough-log")
_INSIDE_TOL = 1e-12
# Points per vectorised pass: keeps the temporaries in cache (2-3x faster than
# whole-array passes at 1e5 points).
_CHUNK = 8192


# -- eq 9 and eq 10 --------------------------------------------------------------
def profile_factor(xi: ArrayLike, cf: float, kappa: float) -> FloatArray:
    """Eq-9 velocity at relative height ``xi`` divided by the depth average.

    Args:
        xi: Relative height above the bed, ``zeta / h`` in [0, 1].
        cf: Bed friction coefficient (``u* = sqrt(Cf) <u>``).
        kappa: von Karman constant.

    Returns:
        ``1 + sqrt(Cf) (6/kappa) (xi - xi^2/2 - 1/3)``.
    """
    xi = np.asarray(xi, dtype=float)
    return 1.0 + math.sqrt(cf) * (6.0 / kappa) * (xi - 0.5 * xi * xi - 1.0 / 3.0)


def secondary_bed_velocity(
    speed: ArrayLike, curvature: ArrayLike, dhdn: ArrayLike, *, depth: float, cf: float,
    kappa: float, g: float, closure: str = "paper",
) -> FloatArray:
    """Eq-10 cross-stream velocity at the bed, positive towards the left bank.

    Args:
        speed: Depth-averaged speed ``|U|`` (m/s).
        curvature: Signed centerline curvature (1/m), positive turning left.
        dhdn: Water-surface slope ``dH/dn`` along the left normal (``paper`` only).
        depth: Flow depth h (m).
        cf: Bed friction coefficient.
        kappa: von Karman constant.
        g: Gravity (m/s^2).
        closure: ``paper``: eq 10 with the field's ``dH/dn``.  ``zero-flux``: eq 10
            with the ``dH/dn`` at which the secondary flow carries no net
            cross-stream discharge, ``g dH/dn = u*^2 <q^3> / (r phi)`` for the eq-9
            profile ``q = u_s/u*``; closed form
            ``u_nb = beta h u* kappa_c (8/(5 kappa^2) - 16/(35 kappa^3 phi))``
            (inwards; ``u_nb / U = -6 h / r`` for the paper's flume, near
            Engelund's classical 7).  ``spiral-lag``: ``curvature`` is the lagged
            curvature ``c`` of :class:`~coupler.stages.flow.secondary.SpiralLag`
            and the bed flow deviates from the eq-9 bed velocity ``g(0) |U|`` by
            Delft3D's ``tan(delta) = A h c``:
            ``u_nb = A h c g(0) |U|`` (inwards).  ``spiral-lag-saturated``: the
            same, with ``c`` lagging the saturated equilibrium
            (``SpiralLag(saturated=True)``).

    Returns:
        ``u_nb`` along the left normal; 0 where the local ``u*`` is 0.
    """
    speed = np.asarray(speed, dtype=float)
    kap = np.asarray(curvature, dtype=float)
    ustar = math.sqrt(cf) * speed
    phi = 1.0 / math.sqrt(cf)
    beta = phi - 2.0 / kappa
    if closure == "zero-flux":
        b = 8.0 / (5.0 * kappa**2) - 16.0 / (35.0 * kappa**3 * phi)
        return beta * depth * b * ustar * kap
    if closure in _SPIRAL:
        a_dev = 2.0 / kappa**2 * (1.0 - 0.5 * math.sqrt(cf) / kappa)
        bed = 1.0 - 2.0 * math.sqrt(cf) / kappa  # eq 9's g(0)
        return a_dev * depth * kap * bed * speed
    if closure != "paper":
        raise ValueError(f"closure {closure!r} (allowed: {CLOSURES})")
    a = 24.0 / (5.0 * kappa**2) + 4.0 * beta / kappa + beta**2
    bracket = ustar**2 * kap * a + g * np.asarray(dhdn, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -(beta * depth / ustar) * bracket
    return np.where(ustar > 0.0, out, 0.0)


# -- fast (x, y) -> (s, n) ---------------------------------------------------------
def structured_centres(
    centerline: Centerline, nx: int, ny: int, nz: int, depth: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nominal cell-centre coordinates ``(s, n, zeta)`` of the structured flow mesh.

    Args:
        centerline: The channel's centerline.
        nx: Cells along.
        ny: Cells across.
        nz: Layers (1 for the depth-averaged mesh).
        depth: Mesh thickness (m).

    Returns:
        Arrays of shape (nx, ny, nz), ``s`` varying slowest.
    """
    ds = centerline.length / nx
    dn = centerline.width / ny
    dz = depth / nz
    s = (np.arange(nx) + 0.5) * ds
    n = -0.5 * centerline.width + (np.arange(ny) + 0.5) * dn
    z = (np.arange(nz) + 0.5) * dz
    S, N, Z = np.meshgrid(s, n, z, indexing="ij")
    return S, N, Z


def _lerp_index(f: FloatArray, m: int) -> tuple[NDArray[np.intp], FloatArray]:
    """Lower index and weight on a grid of ``m`` centres; clamped in the end half-cells."""
    if m == 1:
        return np.zeros(f.shape, dtype=np.intp), np.zeros_like(f)
    i = np.floor(f).astype(np.intp)
    np.clip(i, 0, m - 2, out=i)
    t = f - i
    np.clip(t, 0.0, 1.0, out=t)
    return i, t


@dataclass(frozen=True)
class GridOffset:
    """Largest deviation of the mesh's cell centres from the nominal grid, in cells."""

    along: float
    across: float
    vertical: float


class FlowSampler:
    """Fluid velocity at DEM points from a structured flow field.

    Build with :func:`load_sampler`.  Attributes ``model``, ``depth``, ``cf``,
    ``kappa``, ``nx``, ``ny``, ``nz`` describe the field.

    Args:
        centerline: The channel's centerline.
        arrays: The contents of ``field.npz``.
        gravity: g (m/s^2), used for ``H = p/g`` in eq 10.
        profile: Apply the eq-9 vertical profile (depth-averaged model).
        secondary: Add the eq-10 secondary flow (depth-averaged model).
        closure: How eq 10 gets ``dH/dn``: ``paper`` (from the field) or
            ``zero-flux``; or ``spiral-lag``, the spiral-flow intensity with its
            adaptation length, or ``spiral-lag-saturated`` (see
            :func:`secondary_bed_velocity`).
        near_bed_profile: ``eq9`` or ``rough-log``
            (:func:`coupler.stages.flow.secondary.log_profile_factor`).
        ks: Bed roughness (m) of rans3d's rough wall function: the rough log law
            below the first layer centre; ``None`` holds that centre's value.
        nu: Kinematic viscosity (m^2/s): Spalding's law below the first bank
            cell centre (rans3d); ``None`` holds that centre's value.

    Raises:
        FlowError: If the field is malformed, or ``ks`` puts the first layer
            centre below ``z0 = ks/30`` (rans3d).
    """

    def __init__(
        self, centerline: Centerline, arrays: dict[str, Any], *, gravity: float = 9.81,
        profile: bool = True, secondary: bool = True, closure: str = "paper",
        near_bed_profile: str = "eq9", ks: float | None = None, nu: float | None = None,
    ) -> None:
        if closure not in CLOSURES:
            raise ValueError(f"closure {closure!r} (allowed: {CLOSURES})")
        if near_bed_profile not in PROFILES:
            raise ValueError(f"near_bed_profile {near_bed_profile!r} (allowed: {PROFILES})")
        self.cl = centerline
        self.inverse = FastInverse(centerline)
        self.model = str(arrays["model"])
        if self.model not in MODELS:
            raise FlowError(f"field.npz: unknown model {self.model!r} (allowed: {MODELS})")
        self.depth = float(arrays["depth_m"])
        self.cf = float(arrays["cf"])
        self.ustar = float(arrays["ustar_m_s"])
        self.kappa = float(arrays["kappa"])
        self.g = float(gravity)
        self.nx = int(arrays["nx_along"])
        self.ny = int(arrays["ny_across"])
        self.nz = int(arrays["nz_layers"]) if self.model == "rans3d" else 1
        self._h: FloatArray | None = None
        self.profile = profile
        self.secondary = secondary
        self.closure = closure
        self.near_bed_profile = near_bed_profile
        self.slope = centerline.slope
        self.length = centerline.length
        self.width = centerline.width
        self.ds = self.length / self.nx
        self.dn = self.width / self.ny
        self.dz = self.depth / self.nz
        if not (self.depth > 0 and self.cf > 0 and self.kappa > 0):
            raise FlowError("field.npz: depth_m, cf and kappa must be positive")
        if self.model == "rans3d" and "h_columns" in arrays:
            self._h = self._lid_columns(arrays)
        order = self._sort_cells(np.asarray(arrays["C"], dtype=float))
        U = np.asarray(arrays["U"], dtype=float)
        p = np.asarray(arrays["p"], dtype=float)
        if U.shape != (len(order), 3) or p.shape != (len(order),):
            raise FlowError(f"field.npz: U {U.shape} and p {p.shape} do not match "
                            f"{len(order)} cells")
        if not (np.all(np.isfinite(U)) and np.all(np.isfinite(p))):
            raise FlowError("field.npz: U or p is not finite")
        U = U[order]
        p = p[order]
        self._fields3: list[FloatArray] | None = None
        self._spiral: SpiralLag | None = None
        if self.model in _DEPTH_AVERAGED:
            H = p.reshape(self.nx, self.ny) / self.g
            dhdn = np.gradient(H, self.dn, axis=1, edge_order=2 if self.ny >= 3 else 1)
            self._fields2 = [np.ascontiguousarray(U[:, 0]), np.ascontiguousarray(U[:, 1]),
                             np.ascontiguousarray(dhdn.ravel())]
            if self.model == "shallow-water":
                self._h = self._local_depth(arrays, order)
            if closure in _SPIRAL and secondary:
                # Along the centreline with the uniform depth: L_a is a property of
                # the reach, not of each cell (coupler.stages.flow.secondary).
                self._spiral = SpiralLag(centerline, depth=self.depth, cf=self.cf,
                                         kappa=self.kappa,
                                         saturated=closure == "spiral-lag-saturated")
        else:
            self._fields3 = [np.ascontiguousarray(U[:, c]) for c in range(3)]
            mean = U[:, :2].reshape(self.nx, self.ny, self.nz, 2).mean(axis=2)
            self._fields2 = [np.ascontiguousarray(mean[..., c].ravel()) for c in range(2)]
        # The wall laws are the 3-D model's only; the 2-D models keep eq 9 untouched.
        self.ks = ks if self.model == "rans3d" else None
        self.nu = nu if self.model == "rans3d" else None
        z1 = 0.5 * (self.dz if self._h is None else float(self._h.min()) / self.nz)
        if self.ks is not None and not z1 > self.ks / NIKURADSE_KS_OVER_Z0:
            raise FlowError(
                f"field.npz: first layer centre {z1:.4g} m is below "
                f"z0 = ks/30 = {self.ks / NIKURADSE_KS_OVER_Z0:.4g} m: no rough log law there")

    def _lid_columns(self, arrays: dict[str, Any]) -> FloatArray | None:
        """rans3d's lid height per column, flattened; ``None`` for a flat lid."""
        h = np.asarray(arrays["h_columns"], dtype=float)
        if h.shape != (self.nx, self.ny) or not (np.all(np.isfinite(h)) and h.min() > 0.0):
            raise FlowError(f"field.npz: h_columns {h.shape} is not one positive lid height "
                            f"per column of the {self.nx} x {self.ny} grid")
        if float(h.max() - h.min()) <= 1e-12 * float(h.max()):
            return None
        return np.ascontiguousarray(h.ravel())

    def _local_depth(self, arrays: dict[str, Any], order: NDArray[np.intp]) -> FloatArray:
        """The sorted depth field; a dry cell is refused with its (s, n)."""
        if "h" not in arrays:
            raise FlowError("field.npz: the shallow-water model needs the depth array h")
        h = np.asarray(arrays["h"], dtype=float)
        if h.shape != (len(order),) or not np.all(np.isfinite(h)):
            raise FlowError(f"field.npz: h {h.shape} is not one finite value per cell")
        h = h[order]
        k = int(np.argmin(h))
        if h[k] <= 0.0:
            i, j = divmod(k, self.ny)
            raise FlowError(
                f"field.npz: dry cell (h = {h[k]:.3g} m) at s = {(i + 0.5) * self.ds:.4g} m, "
                f"n = {-0.5 * self.width + (j + 0.5) * self.dn:.4g} m")
        return np.ascontiguousarray(h)

    def depth_at(self, s: ArrayLike, n: ArrayLike) -> FloatArray:
        """Local water depth at ``(s, n)`` (the uniform depth for the rigid-lid models)."""
        s = np.atleast_1d(np.asarray(s, dtype=float)).ravel()
        n = np.atleast_1d(np.asarray(n, dtype=float)).ravel()
        if self._h is None:
            return np.full(s.shape, self.depth)
        return self._bilinear([self._h], s, n)[0]

    def hop_height_at(self, s: ArrayLike, n: ArrayLike, *, diameter: float,
                      relative_density: float, critical_shields: float) -> FloatArray:
        """Eq 29's saltation hop height from the local bed shear ``u* = sqrt(Cf) |U|``.

        Args:
            s, n: Channel coordinates.
            diameter: Grain diameter (m).
            relative_density: ``rho_s / rho - 1``.
            critical_shields: Critical Shields number.

        Returns:
            ``1.44 d sqrt(theta / theta_c - 1)``, 0 where theta <= theta_c, capped
            at the local depth.
        """
        s = np.atleast_1d(np.asarray(s, dtype=float)).ravel()
        n = np.atleast_1d(np.asarray(n, dtype=float)).ravel()
        ux, uy = self._bilinear(self._fields2[:2], s, n)
        theta = self.cf * (ux * ux + uy * uy) / (relative_density * self.g * diameter)
        hs = 1.44 * diameter * np.sqrt(np.maximum(theta / critical_shields - 1.0, 0.0))
        return np.minimum(hs, self.depth_at(s, n))

    def _sort_cells(self, C: FloatArray) -> NDArray[np.intp]:
        """Permutation putting the cells in (s, n, zeta) C-order; checks the structure."""
        nc = self.nx * self.ny * self.nz
        if C.shape != (nc, 3):
            raise FlowError(
                f"field.npz: C has shape {C.shape}, expected ({nc}, 3) for "
                f"nx_along={self.nx}, ny_across={self.ny}, nz_layers={self.nz}")
        s, n = self.inverse.to_sn(C[:, :2])
        fs = s / self.ds
        fn = (n + 0.5 * self.width) / self.dn
        i = np.floor(fs).astype(np.intp)
        j = np.floor(fn).astype(np.intp)
        if self._h is None:
            fz = C[:, 2] / self.dz
        else:
            # Equal layers in every column: the sigma coordinate of the lid's height.
            col = np.clip(i, 0, self.nx - 1) * self.ny + np.clip(j, 0, self.ny - 1)
            fz = C[:, 2] * self.nz / self._h[col]
        k = np.floor(fz).astype(np.intp)
        inside = ((i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny) & (k >= 0) & (k < self.nz))
        if not np.all(inside):
            bad = int(np.argmin(inside))
            raise FlowError(
                f"field.npz: cell centre {tuple(C[bad])} (s={s[bad]:.6g}, n={n[bad]:.6g}) "
                "lies outside the structured channel grid")
        flat = (i * self.ny + j) * self.nz + k
        counts = np.bincount(flat, minlength=nc)
        if np.any(counts != 1):
            raise FlowError(
                f"field.npz: {int(np.sum(counts == 0))} grid slots empty and "
                f"{int(np.sum(counts > 1))} shared: the mesh is not the structured "
                f"{self.nx} x {self.ny} x {self.nz} grid")
        self.grid_offset = GridOffset(
            along=float(np.max(np.abs(fs - i - 0.5))),
            across=float(np.max(np.abs(fn - j - 0.5))),
            vertical=float(np.max(np.abs(fz - k - 0.5))),
        )
        if max(self.grid_offset.along, self.grid_offset.across, self.grid_offset.vertical) > 0.25:
            raise FlowError(
                f"field.npz: cell centres deviate from the nominal grid by up to "
                f"{self.grid_offset} cells (> 0.25)")
        log.debug("field sorted onto %d x %d x %d grid, offset %s", self.nx, self.ny, self.nz,
                  self.grid_offset)
        order = np.empty(nc, dtype=np.intp)
        order[flat] = np.arange(nc)
        return order

    # -- public sampling -------------------------------------------------------------
    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """True for DEM points (N, 3) inside the channel and the water.

        Lets a caller (the DEM, for grains leaving through the outlet) select the
        points :meth:`velocity` accepts instead of catching the error.
        """
        pts = self._points(points)
        s, n, _, _ = self.inverse.to_sn_tangent(pts)
        return self._inside_mask(s, n, pts[:, 2] + self.slope * s)

    def velocity(self, points: ArrayLike, *, depth_averaged: bool = False,
                 clamp: bool = False) -> FloatArray:
        """Fluid velocity (N, 3) at DEM points (N, 3).

        Args:
            points: DEM coordinates.
            depth_averaged: Return the depth-averaged velocity (no eq 9-10 profile for
                the depth-averaged model, the layer average for rans3d).
            clamp: Evaluate points outside the water at the nearest ``(s, n, zeta)``
                inside it instead of raising (grain centres sit up to a radius
                beyond the water's bounds, and a grain can overlap a wall).

        Raises:
            OutsideChannelError: If any point is outside the channel or the water
                (``clamp=False`` only).
        """
        pts = self._points(points)
        px, py, pz = (np.ascontiguousarray(pts[:, k]) for k in range(3))
        m = len(px)
        loc = np.empty((4, m))
        ok = np.empty(m, dtype=bool)
        out = np.empty((m, 3))
        # One pass per cache-sized block: inverse, then the field, while it is hot.
        # Indices are clamped, so points outside are harmless until the check below.
        for a in range(0, m, _CHUNK):
            b = slice(a, a + _CHUNK)
            s, n, ct, st, ok[b] = self.inverse.chunk(px[b], py[b])
            loc[0, b], loc[1, b], loc[2, b], loc[3, b] = s, n, ct, st
            zeta = pz[b] + self.slope * s
            if clamp:
                s, n, zeta = self._clamp(s, n, zeta)
            out[b] = self._velocity_chunk(s, n, zeta, ct, st, depth_averaged).T
        bad = self.inverse.fix(px, py, ok, loc)
        if not clamp:
            self._check_inside(loc[0], loc[1], pz + self.slope * loc[0], pts)
        if np.any(bad):
            # Everything here is elementwise: the points the fast inverse could not
            # serve are redone alone (the DEM's drag refresh rarely has any).
            s, n = loc[0, bad], loc[1, bad]
            zeta = pz[bad] + self.slope * s
            if clamp:
                s, n, zeta = self._clamp(s, n, zeta)
            out[bad] = self._velocity_chunk(s, n, zeta, loc[2, bad], loc[3, bad],
                                            depth_averaged).T
        return out

    def _clamp(self, s: FloatArray, n: FloatArray, zeta: FloatArray
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        eps = 1e-9
        half = 0.5 * self.width - eps
        s = np.clip(s, eps, self.length - eps)
        n = np.clip(n, -half, half)
        top = self.depth if self._h is None else self._bilinear([self._h], s, n)[0]
        return s, n, np.clip(zeta, eps, top - eps)

    def velocity_sn(self, s: ArrayLike, n: ArrayLike, zeta: ArrayLike, *,
                    depth_averaged: bool = False) -> FloatArray:
        """Fluid velocity (N, 3) in DEM components at channel coordinates.

        Raises:
            OutsideChannelError: If any point is outside the channel or the water.
        """
        s, n, zeta = (np.ascontiguousarray(a, dtype=float) for a in np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, dtype=float)).ravel() for a in (s, n, zeta))))
        self._check_inside(s, n, zeta, None)
        th = self.cl.theta(s)
        return self._velocity(s, n, zeta, np.cos(th), np.sin(th), depth_averaged)

    def bed_secondary_velocity(self, s: ArrayLike, n: ArrayLike) -> FloatArray:
        """Eq-10 bed cross-stream velocity (along the left normal) at ``(s, n)``.

        Only defined for the depth-averaged and shallow-water models.
        """
        if self.model not in _DEPTH_AVERAGED:
            raise ValueError("eq 10 applies to the depth-averaged models only")
        s = np.atleast_1d(np.asarray(s, dtype=float)).ravel()
        n = np.atleast_1d(np.asarray(n, dtype=float)).ravel()
        self._check_inside(s, n, np.zeros_like(s), None)
        ux, uy, dhdn = self._bilinear(self._fields2, s, n)
        depth: Any = self.depth if self._h is None else self._bilinear([self._h], s, n)[0]
        return secondary_bed_velocity(
            np.hypot(ux, uy), self._curvature(s), dhdn, depth=depth,
            cf=self.cf, kappa=self.kappa, g=self.g, closure=self.closure)

    # -- internals -------------------------------------------------------------------
    def _curvature(self, s: FloatArray) -> FloatArray:
        """The curvature eq 10 sees: the centreline's, or its lagged value (spiral-lag)."""
        if self._spiral is not None:
            return self._spiral.curvature(s)
        return self.cl.curvature(s)

    @staticmethod
    def _points(points: ArrayLike) -> FloatArray:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        return pts

    def _locate(self, points: ArrayLike) -> tuple[FloatArray, ...]:
        pts = self._points(points)
        s, n, ct, st = self.inverse.to_sn_tangent(pts)
        zeta = pts[:, 2] + self.slope * s
        self._check_inside(s, n, zeta, pts)
        return s, n, zeta, ct, st

    def _inside_mask(self, s: FloatArray, n: FloatArray, zeta: FloatArray
                     ) -> NDArray[np.bool_]:
        tol = _INSIDE_TOL
        top: Any = self.depth
        if self._h is not None:
            top = self._bilinear([self._h], np.clip(s, 0.0, self.length),
                                 np.clip(n, -0.5 * self.width, 0.5 * self.width))[0]
        return ((s >= -tol) & (s <= self.length + tol) & (np.abs(n) <= 0.5 * self.width + tol)
                & (zeta >= -tol) & (zeta <= top + tol))

    def _check_inside(self, s: FloatArray, n: FloatArray, zeta: FloatArray,
                      pts: FloatArray | None) -> None:
        ok = self._inside_mask(s, n, zeta)
        if not np.all(ok):
            bad = int(np.argmin(ok))
            ex = tuple(float(v) for v in pts[bad]) if pts is not None else (
                float(s[bad]), float(n[bad]), float(zeta[bad]))
            raise OutsideChannelError(int(np.sum(~ok)), ex)

    def _bilinear(self, fields: list[FloatArray], s: FloatArray, n: FloatArray
                  ) -> list[FloatArray]:
        i, ts = _lerp_index(s * (1.0 / self.ds) - 0.5, self.nx)
        j, tn = _lerp_index((n + 0.5 * self.width) * (1.0 / self.dn) - 0.5, self.ny)
        k = i * self.ny + j
        out = []
        for f in fields:
            lo = f[k]
            lo += tn * (f[k + 1] - lo)
            hi = f[k + self.ny]
            hi += tn * (f[k + self.ny + 1] - hi)
            lo += ts * (hi - lo)
            out.append(lo)
        return out

    def _trilinear(self, fields: list[FloatArray], s: FloatArray, n: FloatArray,
                   zeta: FloatArray, top: FloatArray | None = None) -> list[FloatArray]:
        nz = self.nz
        nyz = self.ny * nz
        i, ts = _lerp_index(s * (1.0 / self.ds) - 0.5, self.nx)
        j, tn = _lerp_index((n + 0.5 * self.width) * (1.0 / self.dn) - 0.5, self.ny)
        fz = zeta * (1.0 / self.dz) if top is None else zeta * nz / top
        k, tz = _lerp_index(fz - 0.5, nz)
        base = i * nyz + j * nz + k
        out = []
        for f in fields:
            corner = []
            for off in (0, nz, nyz, nyz + nz):
                v = f[base + off]
                v += tz * (f[base + off + 1] - v)
                corner.append(v)
            a, b, c, d = corner
            a += tn * (b - a)
            c += tn * (d - c)
            a += ts * (c - a)
            out.append(a)
        return out

    def _wall_factor(self, ux: FloatArray, uy: FloatArray, uz: FloatArray, n: FloatArray,
                     zeta: FloatArray, ct: FloatArray, st: FloatArray,
                     top: FloatArray | None = None) -> FloatArray:
        """rans3d's wall-law factor ``u(y)/u(y1)`` below the first cell centres.

        ``ux, uy, uz`` are the interpolated values, clamped (so equal to the first
        centre's) in the wall half-cells.  1 above the first centres; the product of
        the bed's and the bank's factor in a corner.  ``top``: the lid height at the
        points when it is not flat.
        """
        fac = np.ones_like(zeta)
        if self.ks is not None:
            z1: Any = 0.5 * self.dz if top is None else 0.5 * top / self.nz
            low = zeta < z1
            if np.any(low):
                z1_low = z1 if top is None else z1[low]
                fac[low] = rough_wall_factor(np.maximum(zeta[low], 0.0), z1_low, self.ks)
        if self.nu is not None:
            y1 = 0.5 * self.dn
            y = 0.5 * self.width - np.abs(n)
            near = y < y1
            if np.any(near):
                # The wall function sees the speed parallel to the bank: drop the
                # component along the left normal (-sin, cos, 0), the bank's normal.
                a, b, c = ux[near], uy[near], uz[near]
                un = b * ct[near] - a * st[near]
                u1 = np.sqrt(np.maximum(a * a + b * b + c * c - un * un, 0.0))
                fac[near] *= smooth_wall_factor(np.maximum(y[near], 0.0), y1, u1, self.nu,
                                                self.kappa)
        return fac

    def _velocity(self, s: FloatArray, n: FloatArray, zeta: FloatArray, ct: FloatArray,
                  st: FloatArray, depth_averaged: bool) -> FloatArray:
        out = np.empty((len(s), 3))
        for a in range(0, len(s), _CHUNK):
            b = slice(a, a + _CHUNK)
            out[b] = self._velocity_chunk(s[b], n[b], zeta[b], ct[b], st[b], depth_averaged).T
        return out

    def _velocity_chunk(self, s: FloatArray, n: FloatArray, zeta: FloatArray,
                        ct: FloatArray, st: FloatArray, depth_averaged: bool) -> FloatArray:
        if self._fields3 is not None and not depth_averaged:
            top = None if self._h is None else self._bilinear([self._h], s, n)[0]
            ux, uy, uz = self._trilinear(self._fields3, s, n, zeta, top)
            if self.ks is not None or self.nu is not None:
                fac = self._wall_factor(ux, uy, uz, n, zeta, ct, st, top)
                ux *= fac
                uy *= fac
                uz *= fac
        elif self._fields3 is not None or depth_averaged or not (self.profile or self.secondary):
            ux, uy = self._bilinear(self._fields2[:2], s, n)
            uz = np.zeros_like(s)
        else:
            ux, uy, dhdn = self._bilinear(self._fields2, s, n)
            uz = np.zeros_like(s)
            depth: Any = self.depth
            if self._h is not None:
                # Local depth: xi = zeta / h(s, n) (eq 9) and h in eq 10.
                depth = self._bilinear([self._h], s, n)[0]
                xi = np.clip(zeta / depth, 0.0, 1.0)
            else:
                xi = zeta * (1.0 / self.depth)
            if self.secondary:
                speed = np.hypot(ux, uy)
                un = secondary_bed_velocity(
                    speed, self._curvature(s), dhdn, depth=depth, cf=self.cf,
                    kappa=self.kappa, g=self.g, closure=self.closure)
                un *= 1.0 - 2.0 * xi
            if self.profile:
                if self.near_bed_profile == "rough-log":
                    gfac = log_profile_factor(xi, self.cf, self.kappa)
                else:
                    gfac = profile_factor(xi, self.cf, self.kappa)
                ux = ux * gfac
                uy = uy * gfac
            if self.secondary:
                ux -= un * st
                uy += un * ct
        uz -= self.slope * (ux * ct + uy * st)
        return np.stack([ux, uy, uz])


# -- loading and synthetic fields --------------------------------------------------------
def load_sampler(case: Case, flow_dir: str | Path, *, profile: bool = True,
                 secondary: bool | None = None, closure: str | None = None) -> FlowSampler:
    """Read ``flow_dir/field.npz`` and build the sampler for a case.

    Args:
        case: The validated case (geometry, mesh and gravity).
        flow_dir: The finished flow stage directory.
        profile: Apply the eq-9 profile (depth-averaged model).
        secondary: Add the eq-10 secondary flow (depth-averaged model); default from
            ``case.flow.secondary_flow`` (off when it is ``none``).
        closure: ``paper``, ``zero-flux``, ``spiral-lag`` or ``spiral-lag-saturated``
            (see :func:`secondary_bed_velocity`); default from
            ``case.flow.secondary_flow``.

    The rans3d model's wall laws take the bed roughness ``ks = flow.ks_over_d *
    grain.diameter_m`` and ``nu = water.kinematic_viscosity_m2_s`` from the case,
    the values its wall functions were given (``coupler.stages.flow.rans3d.solver``).

    Raises:
        FlowError: If the file is missing or does not match the case's structured mesh.
    """
    path = Path(flow_dir) / FIELD_FILE
    try:
        arrays = read_field(flow_dir)
    except ContractError as exc:
        raise FlowError(str(exc), log_path=str(path)) from None
    cl = Centerline(case.channel)
    nx_case = len(cl.stations(case.mesh.cell_length_m)) - 1
    if int(arrays["nx_along"]) != nx_case or int(arrays["ny_across"]) != case.mesh.cells_across:
        raise FlowError(
            f"{path}: grid {int(arrays['nx_along'])} x {int(arrays['ny_across'])} does not "
            f"match the case mesh {nx_case} x {case.mesh.cells_across}", log_path=str(path))
    mode = case.flow.secondary_flow
    if secondary is None:
        secondary = mode != "none"
    if closure is None:
        closure = mode if mode != "none" else "zero-flux"
    # The field states the roughness and banks its wall functions had; older fields
    # (no-slip banks, grain roughness) do not.
    ks = (float(arrays["ks_m"]) if "ks_m" in arrays
          else case.flow.ks_over_d * case.grain.diameter_m)
    slip_banks = "banks" in arrays and str(arrays["banks"]) == "slip"
    return FlowSampler(cl, arrays, gravity=case.flow.gravity_m_s2, profile=profile,
                       secondary=secondary, closure=closure,
                       near_bed_profile=case.flow.near_bed_profile, ks=ks,
                       nu=None if slip_banks else case.water.kinematic_viscosity_m2_s)
