"""Measured stress: Love/Christoffersen region averages and MercuryCG-style coarse-grained fields.

Conventions (``docs/conventions.md``): compression is positive. Contact ``c`` joins rows ``i < j`` with
branch vector ``l_c = x_j - x_i``; the force that grain ``i`` exerts on grain ``j`` is
``P_c = f_c n_c - t_c``, and the stress of the contact is ``P_c^i l_c^j`` (paper §4, the stress of
Eq. (sigma.of.n) with tangential forces added, Christoffersen et al. 1981). Force balance reads
``∂_j sigma^ij = b^i`` (paper Eq. (balance)), with ``b`` the density of applied force.

Coarse graining (Weinhart et al., MercuryCG): each contact's stress is spread along its branch vector,
``sigma^ij(r) = Σ_c P_c^i l_c^j ∫_0^1 φ(r - x_i - s l_c) ds``, the line integral done by Gauss–Legendre
points along the branch. Then exactly ``∂_j sigma^ij = Σ_a s_a^i φ(r - x_a)`` where ``s_a`` is minus the
contact force on grain ``a``: body force plus wall forces (applied as point forces at the grain centre) for
free grains in balance, and the reaction of fixed grains. The field's integral is the contact sum.

Numerics: the quadrature points are deposited on the grid by cloud-in-cell (linear) weights, and the
result is convolved (FFT) with the kernel sampled on the grid and normalised to sum 1. Both steps
conserve the total exactly, so ``Σ_grid field · cell volume`` equals the contact sum to round-off; the
divergence identity holds to ``O(h²)`` in the grid spacing ``h``. Non-periodic directions are padded by
the kernel cutoff so that nothing is lost at the edges; the returned grid covers the padded domain.
Cost is linear in contacts (one ``bincount`` per component) plus one FFT of the grid.

Kernels (``kernel=``): ``"gaussian"``, ``φ(r) ∝ exp(-r²/2w²) - exp(-8)``, cut off at ``4w`` (MercuryCG
cuts at ``3w``; the shift makes the kernel continuous, which finite-difference divergences need);
``"lucy"``, ``φ(r) ∝ (1 + 3q)(1 - q)³`` with ``q = r/c`` and cutoff ``c = 2w``.

Stress field files (``nullstress stress``, ``io.write_h5(kind="stress")``)::

    /            attrs: format="nullstress.stress", version=1, units="lj", source, width, kernel, cutoff,
                        quadrature, walls, dim, cells (cells across the box per direction),
                        forces ("file" | "propagated" | "solved (<status>)": where the forces came from)
    /grid/x, /grid/y (, /grid/z)   (n_k,) cell-centre coordinates of each axis (padded domain)
    /grid        attrs: spacing (d,), periodic (d,)
    /fields/sigma        (n_x, n_y[, n_z], d, d)  Love stress, all contacts, tangential forces included
    /fields/density      (n_x, ...)               number density of free grains
    /fields/applied      (n_x, ..., d)            applied force density (body + wall + fixed reactions)
    /fields/divergence   (n_x, ..., d)            ∂_j sigma^ij by central differences (check against applied)
    /fields/sigma_support   (..., d, d)  paper's stress: support contacts assigned to the supported grain
    /fields/sigma_meanfield (..., d, d)  ρ F̄^k τ^kij from the coarse-grained ρτ and ρF̄ (paper Eq. constitutive)
    /fields/tau          (..., d, d, d)  local geometric tensor τ^kij
    /fields/force_mean   (..., d)        local mean force passed down, F̄
    /fields/violation    (...)           2D: |sigma:u| / (|sigma| |u|) with u from the local τ (NaN outside)
    /summary     attrs: grid_shape, spacing, width, kernel, quadrature, walls, integral_rel_error (field
                        integral vs contact sum), divergence_rel_error (|div sigma - applied| / |applied|,
                        inner cells), contact_sum (d*d,), violation_median (2D), support_rule

The ``sigma_support`` ... ``violation`` fields are present when a support graph was available.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .network import ContactNetwork

from .regions import (KERNELS, Region, _check_kernel, _quadrature,  # noqa: F401
                      box_region, bulk_region, kernel_cutoff, kernel_region, kernel_value, region_contact_weights,
                      slab_regions)

# Regions and kernels live in nullstress.regions; they are re-exported here, where they were first defined.
__all__ = ["KERNELS", "kernel_value", "kernel_cutoff", "Grid", "make_grid", "deposit", "contact_stresses",
           "contact_points", "coarse_grain", "StressField", "applied_forces", "Region", "box_region",
           "slab_regions", "bulk_region", "kernel_region", "region_contact_weights", "love_stress", "divergence",
           "to_tree", "plot_fields"]


# ---------------------------------------------------------------------------------------------- grid
@dataclass(frozen=True)
class Grid:
    """A regular grid of cell centres ``origin + (index) * spacing`` of ``shape`` cells.

    ``cells`` is the number of cells across the box in each direction (as requested); ``shape`` includes
    the padding of non-periodic directions by the kernel cutoff.
    """

    origin: np.ndarray
    spacing: np.ndarray
    shape: tuple
    periodic: np.ndarray
    cells: tuple

    @property
    def dim(self):
        return len(self.shape)

    @property
    def axes(self):
        return [self.origin[k] + self.spacing[k] * np.arange(self.shape[k]) for k in range(self.dim)]

    @property
    def cell_volume(self):
        return float(np.prod(self.spacing))

    def mesh(self):
        """(*shape, d) cell-centre coordinates."""
        return np.stack(np.meshgrid(*self.axes, indexing="ij"), axis=-1)


def _parse_cells(cells, network):
    d = network.dim
    L = network.box_hi - network.box_lo
    if np.isscalar(cells):
        cells = (int(cells),)
    cells = [int(c) for c in cells]
    if not 1 <= len(cells) <= d or min(cells) < 2:
        raise InputError(f"grid={cells}; expected 1 to {d} cell counts >= 2 (NX[,NY{',NZ' if d == 3 else ''}])")
    h0 = L[0] / cells[0]
    while len(cells) < d:  # square cells by default
        cells.append(max(2, int(round(L[len(cells)] / h0))))
    return tuple(cells)


def make_grid(network: ContactNetwork, cells, width: float, kernel: str = "gaussian", extra_points=None) -> Grid:
    """The grid for coarse-graining ``network``: ``cells`` across the box, padded by the kernel cutoff.

    Parameters
    ----------
    cells : int or sequence of int
        Cells across the box along each axis; missing trailing counts give square cells.
    width : float
        Kernel width ``w``; with ``kernel`` it fixes the padding.
    extra_points : (P, d) array, optional
        Points that must lie inside the padded domain (grain centres already do).
    """
    cells = _parse_cells(cells, network)
    d = network.dim
    lo, hi = np.array(network.box_lo, float), np.array(network.box_hi, float)
    h = (hi - lo) / np.array(cells)
    c = kernel_cutoff(width, kernel)
    pts = network.positions if extra_points is None else np.vstack([network.positions, extra_points])
    origin, shape = np.empty(d), []
    for k in range(d):
        if network.periodic[k]:
            if c >= 0.5 * (hi[k] - lo[k]):
                raise InputError(f"kernel cutoff {c:g} (width {width:g}) is at least half the periodic box length "
                                 f"{hi[k] - lo[k]:g} along axis {k}: use a smaller --width")
            origin[k] = lo[k] + 0.5 * h[k]
            shape.append(cells[k])
        else:
            a = min(lo[k], pts[:, k].min() if len(pts) else lo[k]) - c
            b = max(hi[k], pts[:, k].max() if len(pts) else hi[k]) + c
            # cell centres aligned with the box cells, two cells of slack for the CIC stencil
            n_lo = int(np.ceil((lo[k] - a) / h[k])) + 2
            n_hi = int(np.ceil((b - hi[k]) / h[k])) + 2
            origin[k] = lo[k] + 0.5 * h[k] - n_lo * h[k]
            shape.append(cells[k] + n_lo + n_hi)
    return Grid(origin, h, tuple(shape), np.array(network.periodic, bool), cells)


def _discrete_kernel(grid: Grid, width, kernel, dim):
    """The kernel sampled at grid offsets (wrap-around order), normalised so that its weights sum to 1."""
    offs = []
    for k in range(grid.dim):
        n = grid.shape[k]
        i = np.arange(n)
        i = np.where(i > n // 2, i - n, i)
        offs.append(i * grid.spacing[k])
    r = np.sqrt(sum(np.meshgrid(*[o**2 for o in offs], indexing="ij")))
    K = kernel_value(r, width, dim, kernel)
    s = K.sum()
    if s <= 0:
        raise InputError(f"kernel width {width:g} is far below the grid spacing {grid.spacing.min():g}: the kernel "
                         f"misses every grid point; use a larger --width or a finer --grid")
    return K / s


def deposit(grid: Grid, points, values, width=None, kernel="gaussian"):
    """Scatter ``values`` at ``points`` onto the grid (cloud-in-cell), then convolve with the kernel.

    Parameters
    ----------
    points : (P, d) array
    values : (P, m) array
    width : float or None
        Kernel width; ``None`` returns the cloud-in-cell densities only (per unit volume).

    Returns
    -------
    (m, *grid.shape) array of densities; ``sum * cell_volume`` equals ``values.sum(0)`` exactly.
    """
    values = np.asarray(values, float)
    if values.ndim == 1:
        values = values[:, None]
    out = np.zeros((values.shape[1], int(np.prod(grid.shape))))
    _cic(grid, points, np.ascontiguousarray(values.T), out)
    return _convolve(grid, out, width, kernel)


def _cic(grid: Grid, points, vT, out):
    """Add the cloud-in-cell weights of ``points`` times ``vT`` (m, P) to ``out`` (m, G), in place."""
    points = np.asarray(points, float)
    d, G = grid.dim, out.shape[1]
    s = (points - grid.origin) / grid.spacing
    i0 = np.floor(s).astype(np.int64)
    fr = s - i0
    shape = np.array(grid.shape)
    if np.any(i0 < np.where(grid.periodic, -np.inf, 0)) or np.any(i0 + 1 >= np.where(grid.periodic, np.inf, shape)):
        raise InputError("a point lies outside the coarse-graining grid; grains outside the box? "
                         "check box_lo/box_hi of the network")
    # per-axis (index, weight) of the two cloud-in-cell neighbours, combined corner by corner
    axis_idx = [[(i0[:, k] + c) % shape[k] if grid.periodic[k] else i0[:, k] + c for c in (0, 1)] for k in range(d)]
    axis_w = [[1.0 - fr[:, k], fr[:, k]] for k in range(d)]
    strides = np.cumprod((list(grid.shape[1:]) + [1])[::-1])[::-1]
    for corner in itertools.product((0, 1), repeat=d):
        flat = axis_idx[0][corner[0]] * strides[0]
        wgt = axis_w[0][corner[0]]
        for k in range(1, d):
            flat = flat + axis_idx[k][corner[k]] * strides[k]
            wgt = wgt * axis_w[k][corner[k]]
        for a in range(len(vT)):
            out[a] += np.bincount(flat, weights=wgt * vT[a], minlength=G)
    return out


def _convolve(grid: Grid, flat_sums, width, kernel):
    """Densities ``(m, *shape)`` from per-cell sums, convolved (FFT) with the normalised discrete kernel."""
    d = grid.dim
    out = flat_sums.reshape((len(flat_sums),) + grid.shape) / grid.cell_volume
    if width is None:
        return out
    K = _discrete_kernel(grid, width, kernel, d)
    axes = tuple(range(1, d + 1))
    Kf = np.fft.rfftn(K)
    return np.fft.irfftn(np.fft.rfftn(out, axes=axes) * Kf, s=grid.shape, axes=axes)


# ---------------------------------------------------------------------------------------------- contacts
def contact_stresses(network: ContactNetwork, walls: str = "point"):
    """Per-contact stress ``P^i l^j`` with the segment it is spread along.

    Returns
    -------
    starts, branches : (K, d)
        Each segment runs from ``starts`` to ``starts + branches``.
    stresses : (K, d, d)
        ``P^i l^j``; ``P = f n - t`` is the force that the start grain exerts on the other end.

    ``walls="point"`` leaves wall contacts out (their forces act as applied forces at the grain centre);
    ``walls="branch"`` adds a segment from the grain centre to the wall contact point ``x + r n_w``.
    """
    if walls not in ("point", "branch"):
        raise InputError(f"walls={walls!r}; expected 'point' or 'branch'")
    P = network.normal_forces[:, None] * network.normals - network.tangential_forces
    starts = network.positions[network.pairs[:, 0]]
    l = network.branch_vectors
    if walls == "branch" and network.n_walls:
        g = network.wall_grains
        lw = network.radii[g, None] * network.wall_normals
        Pw = network.wall_normal_forces[:, None] * network.wall_normals - network.wall_tangential_forces
        starts = np.vstack([starts, network.positions[g]])
        l = np.vstack([l, lw])
        P = np.vstack([P, Pw])
    return starts, l, P[:, :, None] * l[:, None, :]


def contact_points(starts, branches, values, quadrature):
    """Gauss–Legendre points along each segment with the values weighted by the quadrature weights."""
    s, w = _quadrature(quadrature)
    pts = (starts[None, :, :] + s[:, None, None] * branches[None, :, :]).reshape(-1, starts.shape[1])
    vals = (w[:, None, None] * values.reshape(len(values), -1)[None]).reshape(len(s) * len(values), -1)
    return pts, vals


def applied_forces(network: ContactNetwork, walls: str = "point") -> np.ndarray:
    """(N, d) the force each grain receives from outside the contact network of the stress field.

    Free grains: body force, plus wall forces when ``walls="point"``. Fixed grains: minus the force of
    their grain contacts (the reaction that holds them). Then ``∂_j sigma^ij`` equals the coarse-grained
    sum of these, up to the force-balance residual of the free grains.
    """
    F = np.array(network.body_forces, float)
    if walls == "point":
        fw = -network.wall_normal_forces[:, None] * network.wall_normals + network.wall_tangential_forces
        np.add.at(F, network.wall_grains, fw)
    if network.fixed.any():
        fc = -network.normal_forces[:, None] * network.normals + network.tangential_forces  # on i
        C = np.zeros_like(F)
        np.add.at(C, network.pairs[:, 0], fc)
        np.add.at(C, network.pairs[:, 1], -fc)
        F[network.fixed] = -C[network.fixed]
    return F


@dataclass
class StressField:
    """Coarse-grained fields on a :class:`Grid`. Arrays have the grid's shape first."""

    grid: Grid
    width: float
    kernel: str
    quadrature: int
    walls: str
    sigma: np.ndarray
    density: np.ndarray
    applied: np.ndarray
    contact_sum: np.ndarray
    extra: dict

    def integral(self, name="sigma"):
        a = self.sigma if name == "sigma" else getattr(self, name, None)
        if a is None:
            a = self.extra[name]
        return a.reshape((-1,) + a.shape[self.grid.dim:]).sum(axis=0) * self.grid.cell_volume

    def divergence(self):
        return divergence(self.sigma, self.grid)


def divergence(sigma, grid: Grid):
    """``∂_j sigma^ij`` by second-order central differences (``np.gradient``), shape ``(*grid.shape, d)``."""
    d = grid.dim
    out = np.zeros(sigma.shape[:d] + (d,))
    for j in range(d):
        out += np.gradient(sigma[..., :, j], grid.spacing[j], axis=j)
    return out


def _auto_quadrature(network, width, walls):
    lmax = float(np.linalg.norm(network.branch_vectors, axis=1).max()) if network.n_contacts else 0.0
    if walls == "branch" and network.n_walls:
        lmax = max(lmax, float(network.radii.max()))
    # Gauss–Legendre on a smooth kernel: a few points per kernel width along the branch
    return int(np.clip(np.ceil(3.0 * lmax / width), 2, 16))


def coarse_grain(network: ContactNetwork, width: float, cells, *, kernel: str = "gaussian",
                 quadrature: int | None = None, walls: str = "point") -> StressField:
    """Coarse-grained Love stress, density and applied-force density on a grid (MercuryCG).

    Parameters
    ----------
    network : ContactNetwork
    width : float
        Kernel width ``w`` (mean diameters are ~1 in lj units).
    cells : int or sequence of int
        Cells across the box (``NX[, NY[, NZ]]``); the grid is padded beyond the box by the cutoff.
    kernel : {"gaussian", "lucy"}
    quadrature : int, optional
        Gauss–Legendre points along each branch; default ``ceil(3 l_max / w)`` clipped to ``[2, 16]``.
    walls : {"point", "branch"}
        How wall contacts enter (see :func:`contact_stresses`).

    Returns
    -------
    StressField
        ``sigma`` ``(*shape, d, d)``, ``density`` ``(*shape)``, ``applied`` ``(*shape, d)``; ``contact_sum``
        is ``Σ_c P_c ⊗ l_c``, which ``integral()`` reproduces to round-off.

    Notes
    -----
    ``sigma^ij(r) = Σ_c P_c^i l_c^j ∫_0^1 φ(r - x_i - s l_c) ds`` (paper §4 stress with MercuryCG's line
    integral), so that ``∂_j sigma^ij = Σ_a s_a^i φ(r - x_a)`` (Eq. (balance)) with ``s`` from
    :func:`applied_forces`.
    """
    _check_kernel(kernel, width)
    d = network.dim
    if quadrature is None:
        quadrature = _auto_quadrature(network, width, walls)
    if int(quadrature) < 1:
        raise InputError(f"quadrature={quadrature}; expected at least 1 point per branch")
    starts, l, S = contact_stresses(network, walls)
    extra_pts = starts + l if len(l) else None
    grid = make_grid(network, cells, width, kernel, extra_points=extra_pts)
    # one quadrature node at a time: the same sums as depositing all points at once, in less memory
    sT = np.ascontiguousarray(S.reshape(len(S), -1).T)
    sums = np.zeros((d * d, int(np.prod(grid.shape))))
    for sq, wq in zip(*_quadrature(quadrature)):
        _cic(grid, starts + sq * l, wq * sT, sums)
    sig = _convolve(grid, sums, width, kernel)  # (d*d, *shape)
    free = ~network.fixed
    gv = np.hstack([free[:, None].astype(float), applied_forces(network, walls)])
    gfields = deposit(grid, network.positions, gv, width, kernel)
    sigma = np.moveaxis(sig.reshape((d, d) + grid.shape), (0, 1), (-2, -1))
    applied = np.moveaxis(gfields[1:], 0, -1)
    return StressField(grid, float(width), kernel, int(quadrature), walls, sigma, gfields[0], applied,
                       S.sum(axis=0), {})


def love_stress(network: ContactNetwork, region: Region, walls: str = "branch") -> np.ndarray:
    """Region-averaged Love/Christoffersen stress ``(1/V) Σ_c w_c P_c^i l_c^j`` (d, d), tangential included.

    ``w_c`` is the weight of contact ``c`` in the region (see :class:`Region`). Wall contacts enter as
    segments to their contact points (``walls="branch"``) or not at all (``"point"``).
    """
    starts, l, S = contact_stresses(network, walls)
    i = network.pairs[:, 0]
    j = network.pairs[:, 1]
    if walls == "branch" and network.n_walls:
        i = np.concatenate([i, network.wall_grains])
        j = np.concatenate([j, -np.ones(network.n_walls, np.int64)])
    w = region_contact_weights(network, region, starts, l, (i, j))
    return np.einsum("c,cij->ij", w, S) / region.volume


# ---------------------------------------------------------------------------------------------- files
def to_tree(network: ContactNetwork, width: float, cells, *, kernel="gaussian", walls="point", source="",
                field: StressField | None = None):
    """Everything ``nullstress stress`` writes, as an ``io.write_h5`` tree, and a one-screen summary.

    ``field``: a :func:`coarse_grain` result already computed with these parameters (reused, not redone).
    The mean-field fields (``sigma_support`` ... ``violation``) are added by
    :func:`nullstress.meanfield.to_tree`.
    """
    f = coarse_grain(network, width, cells, kernel=kernel, walls=walls) if field is None else field
    g = f.grid
    d = network.dim
    div = f.divergence()
    # compare away from the outermost cells, where one-sided differences are first order
    inner = tuple(slice(1, -1) for _ in range(d))
    err = float(np.linalg.norm((div - f.applied)[inner]) / max(np.linalg.norm(f.applied[inner]), 1e-300))
    integ = f.integral()
    csum = f.contact_sum
    ierr = float(np.linalg.norm(integ - csum) / max(np.linalg.norm(csum), 1e-300))
    fields = {"sigma": f.sigma, "density": f.density, "applied": f.applied, "divergence": div}
    summary = {"grid_shape": list(g.shape), "spacing": g.spacing.tolist(), "width": float(width), "kernel": kernel,
               "quadrature": f.quadrature, "walls": walls, "integral_rel_error": ierr,
               "divergence_rel_error": err, "contact_sum": csum}
    names = "xyz" if d == 3 else "xy"
    tree = {"attrs": {"source": source, "width": float(width), "kernel": kernel, "cutoff": kernel_cutoff(width, kernel),
                      "quadrature": f.quadrature, "walls": walls, "dim": d, "cells": list(g.cells)},
            "grid": {names[k]: g.axes[k] for k in range(d)},
            "fields": fields,
            "summary": {"attrs": {k: v for k, v in summary.items() if not isinstance(v, np.ndarray)}}}
    tree["grid"]["attrs"] = {"spacing": g.spacing, "periodic": g.periodic.astype(np.int8)}
    tree["summary"]["attrs"]["contact_sum"] = csum.ravel()
    return tree, summary


def plot_fields(tree, out, overwrite=False):
    """PNG maps of ``sigma^zz`` and ``sigma^xz`` (vertical = last axis) beside ``out``: ``OUT_szz.png``, ``OUT_sxz.png``.

    3D fields are shown on the mid-plane through ``y``. Written atomically (``io.atomic_output``).
    """
    from pathlib import Path
    from .io import atomic_output, check_output_path
    from .plots import _plt
    plt = _plt()
    sig = tree["fields"]["sigma"]
    d = sig.ndim - 2
    x = tree["grid"]["x"]
    z = tree["grid"]["y" if d == 2 else "z"]
    if d == 3:
        sig = sig[:, sig.shape[1] // 2]
    base = Path(out)
    stem = base.with_suffix("")
    paths = [Path(f"{stem}_szz.png"), Path(f"{stem}_sxz.png")]
    for p in paths:
        check_output_path(p, overwrite)
    v = d - 1
    for p, comp, label in zip(paths, [(v, v), (0, v)], ["sigma^zz", "sigma^xz"]):
        a = sig[..., comp[0], comp[1]]
        if comp[0] != comp[1]:
            a = 0.5 * (a + sig[..., comp[1], comp[0]])
        fig, axx = plt.subplots(figsize=(6, 5))
        lim = np.nanmax(np.abs(a)) or 1.0
        im = axx.pcolormesh(x, z, a.T, shading="nearest", cmap="RdBu_r", vmin=-lim, vmax=lim)
        fig.colorbar(im, ax=axx, label=label + " (compression > 0)")
        axx.set_aspect("equal")
        axx.set_xlabel("x")
        axx.set_ylabel("z" if d == 3 else "y")
        axx.set_title(f"{label}, {tree['attrs']['kernel']} w = {tree['attrs']['width']:g}")
        with atomic_output(p, overwrite, suffix=".png.part") as tmp:
            fig.savefig(tmp, format="png", dpi=110)
        plt.close(fig)
    return paths
