"""Lattice packs with exact geometry and exact support graphs: the closed-form cases of the paper.

Every builder returns ``(ContactNetwork, Support)``: unit mean diameter, LAMMPS ``lj`` units, gravity
``g`` as body force (``-m g`` along the vertical, unit density so ``m = pi/4`` for a unit disk), the floor
and the sides as fixed grains or walls. Contacts are exactly touching pairs (overlap zero); every builder
checks that no pair it did not list is closer than a diameter.

The support graph (paper §3, §4) gives each free grain ``d = 2`` supporters, all earlier in ``order``.

Choices (documented because a lattice is not a generic pack):

* Square lattice (paper §2, the spring lattice ``H = K ∫ (u_xx^2 + u_yy^2)``). A grain in a column touches
  the one below, the one above and its side neighbours (Z = 4 = 2d). Its ``d`` supporters are the grain
  below (or the floor) and its *left* neighbour (or the left side). That is the §2 reading: vertical force
  runs down ``x = const``, horizontal force along ``y = const`` (``sigma^xy = 0``), and the order "row by
  row, left to right" is a valid sequential order. With both sides closed (``sides="both"``) each row is a
  chain between two boundaries and carries one state of self-stress (hyperstatic by ``ny``); with
  ``sides="left"`` the right side is open and the network is exactly isostatic and sequential.
* The buckled square lattice of Fig. 3 is the square lattice of a sequential pack standing on a corner
  (supporters at ±45 deg, one grain per cell), buckled so that bond angles alternate (four grains per
  cell); see :func:`buckled_square_lattice`.
* The sheared square lattice is built from a rhombus (parallelogram) lattice ``x_{i,k} = H_i + V_k`` of unit bonds: with four unit sides every cell
  must be a rhombus, so horizontal bond ``h_i`` depends only on the column and vertical bond ``v_k`` only
  on the row. Their sides are columns of fixed grains (the lattice continued), because tilted columns do
  not line up on a flat wall.
* Triangular lattice: rows of unit disks, each resting on the two grains below at ``±angle`` from the
  vertical (default 30 deg). At exactly 30 deg side neighbours are at distance exactly 1; the 4-contact
  triangular network leaves those side contacts out (the limit ``angle -> 30 deg+`` where the side gap
  opens), and :func:`hexagonal_lattice` includes them (Z = 6: hyperstatic, ``nx ny`` self-stress states with
  periodic sides).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..network import ContactNetwork, Support, SupportKind

__all__ = ["pocket_disk", "pocket_disk_forces", "square_lattice", "square_lattice_forces",
           "sheared_square_lattice", "buckled_square_lattice", "triangular_lattice",
           "triangular_lattice_forces", "hexagonal_lattice", "rhombus_lattice"]

_TOL = 1e-9


def _int(name, v, lo):
    if int(v) != v or v < lo:
        raise InputError(f"{name}={v!r}; expected an integer >= {lo}")
    return int(v)


def _check_no_extra_contacts(positions, radii, pairs, box_lo, box_hi, periodic, fixed=None):
    """Raise if two grains that are not listed as a contact overlap or touch (geometry must be exact).

    Pairs of two fixed grains are boundary and are never contacts."""
    L = np.asarray(box_hi) - np.asarray(box_lo)
    pos = np.asarray(positions) - box_lo
    # periodic directions: add the images on both sides, then map image rows back to their owners
    imgs = [pos]
    for k in np.nonzero(periodic)[0]:
        sh = np.zeros(pos.shape[1])
        sh[k] = L[k]
        imgs = imgs + [p + sh for p in imgs] + [p - sh for p in imgs]
    allpos = np.concatenate(imgs)
    owner = np.tile(np.arange(len(pos)), len(imgs))
    near = cKDTree(allpos).query_pairs(2 * radii.max() * (1 + 1e-6), output_type="ndarray")
    a, b = owner[near[:, 0]], owner[near[:, 1]]
    dist = np.linalg.norm(allpos[near[:, 0]] - allpos[near[:, 1]], axis=1)
    close = (dist < radii[a] + radii[b] + _TOL) & (a != b)
    if fixed is not None:
        close &= ~(fixed[a] & fixed[b])
    a, b = np.minimum(a, b)[close], np.maximum(a, b)[close]
    listed = set(map(tuple, np.sort(np.asarray(pairs), axis=1).tolist()))
    extra = sorted({(int(i), int(j)) for i, j in zip(a, b)} - listed)
    if extra:
        raise InputError(f"lattice geometry has {len(extra)} touching pairs that are not contacts "
                         f"(first: rows {extra[0]}); choose parameters where only lattice bonds touch")


def _support(order, kind, index):
    return Support(np.asarray(order, np.int64), np.asarray(kind, np.int8), np.asarray(index, np.int64),
                   "sequential")


# ---------------------------------------------------------------------------------------------- pocket
def pocket_disk(theta=np.pi / 4, weight=None, gravity=1.0):
    """A disk resting in the pocket between two fixed disks (a reference case of docs/conventions.md).

    Parameters
    ----------
    theta : float
        Angle (radians, ``0 < theta < pi/2``) between each contact normal and the vertical.
    weight : float, optional
        Body force ``W`` on the free disk (downwards); default its weight ``m g``.
    gravity : float
        ``g`` in lj units.

    Returns
    -------
    network : ContactNetwork
        Row 0 the free unit disk, rows 1, 2 the fixed supporters (radius 0.5, or smaller for
        ``theta < 30 deg`` so that they do not overlap each other).
    support : Support
        The free disk supported by its two contacts.

    Notes
    -----
    Each contact carries ``W / (2 cos theta)`` (vertical balance ``2 f cos theta = W``).
    """
    theta = float(theta)
    if not 0 < theta < np.pi / 2:
        raise InputError(f"theta={theta!r}; expected 0 < theta < pi/2 (radians)")
    R = 0.5
    s = np.sin(theta)
    rs = min(0.5, R * s / (1 - s) * (1 - 1e-12))
    D = R + rs
    pos = np.array([[0.0, D * np.cos(theta)], [-D * s, 0.0], [D * s, 0.0]])
    radii = np.array([R, rs, rs])
    masses = np.pi * radii**2
    bf = np.zeros((3, 2))
    bf[0, 1] = -(masses[0] * gravity if weight is None else float(weight))
    net = ContactNetwork.from_arrays(pos, radii, masses=masses, body_forces=bf,
                                     fixed=[False, True, True], pairs=[[0, 1], [0, 2]],
                                     metadata={"protocol": "lattice:pocket_disk", "theta": theta,
                                               "gravity": float(gravity)})
    sup = _support([0, -1, -1], [[0, 0], [-1, -1], [-1, -1]], [[0, 1], [-1, -1], [-1, -1]])
    return net, sup


def pocket_disk_forces(network):
    """Exact contact forces of :func:`pocket_disk`: ``W / (2 cos theta)`` on both contacts."""
    W = -network.body_forces[0, 1]
    th = float(network.metadata["theta"])
    return np.full(2, W / (2 * np.cos(th))), np.zeros(0)


# ---------------------------------------------------------------------------------------------- square
def square_lattice(nx, ny, sides="both", gravity=1.0):
    """Unit disks in ``nx`` columns of ``ny`` on a flat floor wall between flat side walls (paper §2).

    Parameters
    ----------
    nx, ny : int
        Columns and rows of free grains.
    sides : {"both", "left"}
        ``"both"``: walls ``xlo`` and ``xhi`` touch the end grains of every row (one self-stress state per
        row: hyperstatic by ``ny``). ``"left"``: only ``xlo``; exactly isostatic and sequential.
    gravity : float

    Returns
    -------
    network, support
        Row ``r = k nx + i`` is column ``i``, row ``k`` (from the bottom). Walls ``floor`` (normal
        ``(0, -1)``), ``xlo`` (``(-1, 0)``), ``xhi`` (``(1, 0)``). Supporters: the grain below (or the floor)
        and the left neighbour (or ``xlo``).

    Notes
    -----
    Under vertical load the forces run straight down the columns (§2): the contact below a grain carries
    the weight of its column above and including it; side contacts carry nothing, so ``sigma^xy = 0``.
    """
    nx, ny = _int("nx", nx, 1), _int("ny", ny, 1)
    if sides not in ("both", "left"):
        raise InputError(f"sides={sides!r}; expected 'both' or 'left'")
    ii, kk = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    ii, kk = ii.ravel(), kk.ravel()  # row r = k nx + i
    pos = np.stack([ii + 0.5, kk + 0.5], axis=1).astype(float)
    M = nx * ny
    r = np.arange(M)
    # contacts: vertical (r, r + nx) first, then horizontal (r, r + 1)
    vert = r[kk < ny - 1]
    hor = r[ii < nx - 1]
    pairs = np.concatenate([np.stack([vert, vert + nx], 1), np.stack([hor, hor + 1], 1)])
    nv = len(vert)
    # walls: floor under the bottom row, xlo left of column 0, xhi right of column nx-1
    floor = r[kk == 0]
    left = r[ii == 0]
    right = r[ii == nx - 1] if sides == "both" else np.zeros(0, np.int64)
    wg = np.concatenate([floor, left, right])
    wl = np.concatenate([np.zeros(len(floor)), np.ones(len(left)), 2 * np.ones(len(right))]).astype(np.int64)
    wn = np.concatenate([np.tile([0.0, -1.0], (len(floor), 1)), np.tile([-1.0, 0.0], (len(left), 1)),
                         np.tile([1.0, 0.0], (len(right), 1))]).reshape(-1, 2)
    hi_x = float(nx) + (0.0 if sides == "both" else 0.5)
    net = ContactNetwork.from_arrays(pos, np.full(M, 0.5), gravity=gravity, pairs=pairs,
                                     box_lo=[0.0, 0.0], box_hi=[hi_x, ny + 0.5],
                                     wall_grains=wg, wall_labels=wl, wall_normals=wn,
                                     wall_names=("floor", "xlo", "xhi"),
                                     metadata={"protocol": "lattice:square", "nx": nx, "ny": ny,
                                               "sides": sides, "gravity": float(gravity)})
    _check_no_extra_contacts(net.positions, net.radii, net.pairs, net.box_lo, net.box_hi, net.periodic, net.fixed)
    kind = np.full((M, 2), SupportKind.CONTACT, np.int8)
    index = np.zeros((M, 2), np.int64)
    # supporter 0: below. Vertical contact (r - nx, r) has index of r - nx in `vert` == r - nx.
    below_is_floor = kk == 0
    kind[below_is_floor, 0] = SupportKind.WALL
    index[below_is_floor, 0] = np.arange(len(floor))
    index[~below_is_floor, 0] = r[~below_is_floor] - nx
    # supporter 1: left. Horizontal contact (r - 1, r) has index nv + position of r - 1 in `hor`.
    left_is_wall = ii == 0
    kind[left_is_wall, 1] = SupportKind.WALL
    index[left_is_wall, 1] = len(floor) + np.arange(len(left))
    rl = r[~left_is_wall] - 1
    index[~left_is_wall, 1] = nv + kk[~left_is_wall] * (nx - 1) + ii[rl]
    return net, _support(r, kind, index)


def square_lattice_forces(network, load=None):
    """Exact forces of :func:`square_lattice` under a vertical load.

    Parameters
    ----------
    network : ContactNetwork from :func:`square_lattice`
    load : (M, 2) array, optional
        Applied forces (default the body forces); only the vertical component is allowed.

    Returns
    -------
    normal_forces (Nc,), wall_normal_forces (Nw,)
        Each vertical contact carries the downward load of its column above it; side contacts and side
        walls carry nothing; the floor carries each column's total.
    """
    nx, ny = int(network.metadata["nx"]), int(network.metadata["ny"])
    F = network.body_forces if load is None else np.asarray(load, float)
    if np.any(F[:, 0] != 0):
        raise InputError("square_lattice_forces: closed form only for purely vertical loads")
    down = -F[:, 1].reshape(ny, nx)
    above = np.cumsum(down[::-1], axis=0)[::-1]  # load at and above each grain
    fv = above[1:].ravel()                       # contact (k-1 -> k) carries load at and above row k
    f = np.concatenate([fv, np.zeros(ny * (nx - 1))])
    fw = np.zeros(network.n_walls)
    fw[:nx] = above[0]
    return f, fw


# ---------------------------------------------------------------------------------------------- rhombus
def rhombus_lattice(h_bonds, v_bonds, nx, ny, sides="both", gravity=1.0, protocol="lattice:rhombus",
                    extra_metadata=None):
    """General rhombus lattice ``x_{i,k} = H_i + V_k`` of unit disks with fixed floor and side columns.

    Parameters
    ----------
    h_bonds, v_bonds : (p, 2) arrays
        Unit bond vectors, repeated periodically: ``h_bonds[i % p]`` joins column ``i`` to ``i+1``,
        ``v_bonds[k % q]`` joins row ``k`` to ``k+1``. With unit bonds on all four sides each cell is a
        rhombus, so this is the general 4-connected lattice of touching equal disks.
    nx, ny : int
        Free columns and rows. Row 0 (the floor) and column 0 (the left side) are fixed grains; with
        ``sides="both"`` column ``nx + 1`` (the right side) is fixed too.
    sides : {"both", "left"}

    Returns
    -------
    network, support
        Supporters: the grain below and the left neighbour.
    """
    nx, ny = _int("nx", nx, 1), _int("ny", ny, 1)
    if sides not in ("both", "left"):
        raise InputError(f"sides={sides!r}; expected 'both' or 'left'")
    h = np.atleast_2d(np.asarray(h_bonds, float))
    v = np.atleast_2d(np.asarray(v_bonds, float))
    if np.any(np.abs(np.linalg.norm(h, axis=1) - 1) > 1e-12) or np.any(np.abs(np.linalg.norm(v, axis=1) - 1) > 1e-12):
        raise InputError("rhombus_lattice: bond vectors must be unit vectors (touching unit disks)")
    if np.any(h[:, 0] <= 0) or np.any(v[:, 1] <= 0):
        raise InputError("rhombus_lattice: h bonds must point right (h_x > 0), v bonds up (v_y > 0)")
    ncol = nx + (2 if sides == "both" else 1)
    nrow = ny + 1
    H = np.concatenate([[[0.0, 0.0]], np.cumsum(h[np.arange(ncol - 1) % len(h)], axis=0)])
    V = np.concatenate([[[0.0, 0.0]], np.cumsum(v[np.arange(nrow - 1) % len(v)], axis=0)])
    ii, kk = np.meshgrid(np.arange(ncol), np.arange(nrow), indexing="xy")
    ii, kk = ii.ravel(), kk.ravel()
    pos = H[ii] + V[kk]
    N = len(pos)
    r = np.arange(N)
    fixed = (kk == 0) | (ii == 0) | ((ii == ncol - 1) & (sides == "both"))
    # bonds: vertical (r, r + ncol), horizontal (r, r + 1); keep those touching at least one free grain
    vert = r[kk < nrow - 1]
    vert = vert[~(fixed[vert] & fixed[vert + ncol])]
    hor = r[ii < ncol - 1]
    hor = hor[~(fixed[hor] & fixed[hor + 1])]
    pairs = np.concatenate([np.stack([vert, vert + ncol], 1), np.stack([hor, hor + 1], 1)])
    lo = pos.min(axis=0) - 0.5
    hi = pos.max(axis=0) + 0.5
    md = {"protocol": protocol, "nx": nx, "ny": ny, "sides": sides, "gravity": float(gravity),
          "h_bonds": h.tolist(), "v_bonds": v.tolist()}
    md.update(extra_metadata or {})
    radii = np.full(N, 0.5)
    masses = np.pi * radii**2
    bf = np.zeros((N, 2))
    bf[~fixed, 1] = -masses[~fixed] * gravity
    net = ContactNetwork.from_arrays(pos, radii, masses=masses, body_forces=bf, fixed=fixed, pairs=pairs,
                                     box_lo=lo, box_hi=hi, metadata=md)
    _check_no_extra_contacts(net.positions, net.radii, net.pairs, net.box_lo, net.box_hi, net.periodic, net.fixed)
    # support: below = vertical bond (r - ncol, r), left = horizontal bond (r - 1, r)
    vidx = -np.ones(N, np.int64)
    vidx[vert + ncol] = np.arange(len(vert))
    hidx = -np.ones(N, np.int64)
    hidx[hor + 1] = len(vert) + np.arange(len(hor))
    free = ~fixed
    kind = np.full((N, 2), SupportKind.NONE, np.int8)
    index = -np.ones((N, 2), np.int64)
    kind[free] = SupportKind.CONTACT
    index[free, 0] = vidx[free]
    index[free, 1] = hidx[free]
    order = -np.ones(N, np.int64)
    order[free] = np.arange(int(free.sum()))  # row by row from the bottom, left to right
    return net, _support(order, kind, index)


def sheared_square_lattice(nx, ny, shear=0.25, sides="both", gravity=1.0):
    """Square lattice whose columns lean by ``shear`` diameters per row (paper §2, end).

    The vertical bonds become ``(s, sqrt(1 - s^2))`` with ``s = shear``; horizontal bonds stay ``(1, 0)``.
    The characteristics of the §2 spring lattice then run along the columns and the rows at any angle.
    ``|shear| < 0.5`` keeps the diagonal neighbours apart (they touch at ``|shear| = 1/2``).
    """
    s = float(shear)
    if not abs(s) < 0.5:
        raise InputError(f"shear={shear!r}; expected |shear| < 0.5 (at 0.5 diagonal neighbours touch)")
    return rhombus_lattice([[1.0, 0.0]], [[s, np.sqrt(1 - s * s)]], nx, ny, sides, gravity,
                           protocol="lattice:sheared_square", extra_metadata={"shear": s})


def buckled_square_lattice(ncx, ncy, buckle=0.15, gravity=1.0):
    """The buckled square lattice of the paper's Fig. 3: four grains per unit cell (§4).

    The square lattice of a sequential pack stands on a corner: every grain rests on two grains below, on
    bonds at ``±alpha`` from the vertical (one grain per cell at ``alpha = 45 deg``, where the mean-field
    Ansatz is exact). Buckling along its soft modes alternates the bond angles: along each of the two bond
    families the angle alternates ``45 deg + buckle``, ``45 deg - buckle``, so cells become rhombuses of
    two shapes, the unit cell holds 2 x 2 grains, and the bottom row of sites has alternating wide and narrow
    spacing (Fig. 3 caption). Under a vertical load the forces on the bottom sites alternate left and
    right, yet the stress across a whole cell is the mean force times the length (§4).

    Parameters
    ----------
    ncx, ncy : int
        Unit cells across (periodic sides, ``2 ncx`` grains per row) and up (``2 ncy`` free rows above the
        fixed bottom row).
    buckle : float
        ``0 <= buckle < pi/12`` radians (at 15 deg the narrow neighbours on a row touch).

    Returns
    -------
    network, support
        Row ``n K + j`` is grain ``j`` of level ``n`` (``K = 2 ncx``); level 0 is fixed. Grain ``(p, q)`` sits at
        ``P_p + Q_q`` with ``P`` the sum of the up-right bonds ``a_p = (sin a_p, cos a_p)`` and ``Q`` of the
        up-left bonds ``b_q = (-sin a_q, cos a_q)``; its supporters are ``(p-1, q)`` (contact ``2u``) and
        ``(p, q-1)`` (contact ``2u + 1``) for the ``u``-th free grain.
    """
    ncx, ncy = _int("ncx", ncx, 1), _int("ncy", ncy, 1)
    dl = float(buckle)
    if not 0 <= dl < np.pi / 12:
        raise InputError(f"buckle={buckle!r}; expected 0 <= buckle < pi/12 radians (row neighbours touch at 15 deg)")
    al = np.array([np.pi / 4 + dl, np.pi / 4 - dl])
    A = np.stack([np.sin(al), np.cos(al)], 1)          # up-right bonds a_0, a_1
    B = np.stack([-np.sin(al), np.cos(al)], 1)         # up-left bonds b_0, b_1

    def P(p, bonds):
        k, r = np.divmod(p, 2)
        return k[:, None] * bonds.sum(axis=0) + r[:, None] * bonds[0]

    K = 2 * ncx
    nlev = 2 * ncy + 1
    n, j = np.meshgrid(np.arange(nlev), np.arange(K), indexing="ij")
    n, j = n.ravel(), j.ravel()
    m = 2 * j + ((n + 1) % 2)          # level 0: the flat row of alternating wide and narrow spacing
    p, q = (n + m) // 2, (n - m) // 2
    pos = P(p, A) + P(q, B)
    Lx = K * (np.sin(al).sum())
    pos[:, 0] = np.mod(pos[:, 0], Lx)
    pos[:, 1] += 0.5 - pos[:, 1].min()
    N = len(pos)

    def row(nn, mm):
        return nn * K + (np.mod(mm - ((nn + 1) % 2), 2 * K)) // 2

    up = np.nonzero(n >= 1)[0]
    left = row(n[up] - 1, m[up] - 1)                     # (p-1, q): down-left
    right = row(n[up] - 1, m[up] + 1)                    # (p, q-1): down-right
    pairs = np.stack([np.stack([left, up], 1), np.stack([right, up], 1)], 1).reshape(-1, 2)
    fixed = n == 0
    radii = np.full(N, 0.5)
    masses = np.pi * radii**2
    bf = np.zeros((N, 2))
    bf[~fixed, 1] = -masses[~fixed] * gravity
    net = ContactNetwork.from_arrays(pos, radii, masses=masses, body_forces=bf, fixed=fixed, pairs=pairs,
                                     box_lo=[0.0, 0.0], box_hi=[Lx, pos[:, 1].max() + 0.5],
                                     periodic=[True, False],
                                     metadata={"protocol": "lattice:buckled_square", "buckle": dl,
                                               "cells": [ncx, ncy], "gravity": float(gravity), "K": K})
    _check_no_extra_contacts(net.positions, net.radii, net.pairs, net.box_lo, net.box_hi, net.periodic, net.fixed)
    kind = np.full((N, 2), SupportKind.NONE, np.int8)
    index = -np.ones((N, 2), np.int64)
    u = np.arange(len(up))
    kind[up] = SupportKind.CONTACT
    index[up, 0] = 2 * u
    index[up, 1] = 2 * u + 1
    order = -np.ones(N, np.int64)
    order[up] = u
    return net, _support(order, kind, index)


# ---------------------------------------------------------------------------------------------- triangular
def _triangular(nx, ny, angle, periodic, side_contacts, gravity, protocol):
    nx, ny = _int("nx", nx, 3), _int("ny", ny, 1)
    angle = float(angle)
    if not np.pi / 6 - 1e-12 <= angle < np.pi / 2:
        raise InputError(f"angle={angle!r}; expected pi/6 <= angle < pi/2 (side neighbours overlap below 30 deg)")
    if side_contacts and abs(angle - np.pi / 6) > 1e-12:
        raise InputError("hexagonal lattice needs angle = pi/6 (side neighbours touching)")
    if not periodic:
        raise InputError("triangular lattices are built with periodic sides (periodic=True)")
    a = 2 * np.sin(angle)          # horizontal spacing of a row
    hgt = np.cos(angle)            # row spacing
    nrow = ny + 1                  # row 0: the fixed floor grains
    ii, kk = np.meshgrid(np.arange(nx), np.arange(nrow), indexing="xy")
    ii, kk = ii.ravel(), kk.ravel()
    x = (ii + 0.5 * (kk % 2)) * a + 0.25 * a
    pos = np.stack([x, kk * hgt + 0.5], 1)
    N = len(pos)
    r = np.arange(N)
    fixed = kk == 0
    # row k grain i rests on row k-1 grains: for odd k, i and i+1; for even k, i-1 and i (mod nx)
    up = r[kk >= 1]
    ku, iu = kk[up], ii[up]
    left = np.where(ku % 2 == 1, iu, iu - 1) % nx + (ku - 1) * nx
    right = np.where(ku % 2 == 1, iu + 1, iu) % nx + (ku - 1) * nx
    down_pairs = np.stack([np.stack([left, up], 1), np.stack([right, up], 1)], 1).reshape(-1, 2)
    pairs = down_pairs
    if side_contacts:
        sp_ = r[kk >= 1]
        nb = kk[sp_] * nx + (ii[sp_] + 1) % nx
        pairs = np.concatenate([pairs, np.stack([sp_, nb], 1)])
    L = nx * a
    md = {"protocol": protocol, "nx": nx, "ny": ny, "angle": angle, "gravity": float(gravity),
          "periodic": True}
    radii = np.full(N, 0.5)
    masses = np.pi * radii**2
    bf = np.zeros((N, 2))
    bf[~fixed, 1] = -masses[~fixed] * gravity
    net = ContactNetwork.from_arrays(pos, radii, masses=masses, body_forces=bf, fixed=fixed, pairs=pairs,
                                     box_lo=[0.0, 0.0], box_hi=[L, nrow * hgt + 0.5], periodic=[True, False],
                                     metadata=md)
    if not side_contacts and abs(angle - np.pi / 6) < 1e-12:
        # side neighbours are at exactly one diameter; check against the 6-contact list instead
        sp_ = r[kk >= 1]
        chk = np.concatenate([pairs, np.stack([sp_, kk[sp_] * nx + (ii[sp_] + 1) % nx], 1)])
    else:
        chk = net.pairs
    _check_no_extra_contacts(net.positions, net.radii, chk, net.box_lo, net.box_hi, net.periodic, net.fixed)
    # support: contacts 2u (left below) and 2u+1 (right below) of the u-th free grain
    kind = np.full((N, 2), SupportKind.NONE, np.int8)
    index = -np.ones((N, 2), np.int64)
    kind[up] = SupportKind.CONTACT
    u = np.arange(len(up))
    index[up, 0] = 2 * u
    index[up, 1] = 2 * u + 1
    order = -np.ones(N, np.int64)
    order[up] = u
    return net, _support(order, kind, index)


def triangular_lattice(nx, ny, angle=np.pi / 6, periodic=True, gravity=1.0):
    """Rows of unit disks on a floor of fixed unit disks, each on two supporters at ``±angle`` (§4).

    Parameters
    ----------
    nx : int
        Grains per row (>= 3; the sides are periodic, box width ``2 nx sin(angle)``).
    ny : int
        Free rows above the floor row.
    angle : float
        Angle of the supporting contacts from the vertical, ``>= pi/6``. At ``pi/6`` side neighbours are at
        exactly one diameter but are not listed as contacts (see module notes).

    Returns
    -------
    network, support
        Rows ``0 .. nx-1`` are the fixed floor; row ``k nx + i`` is grain ``i`` of layer ``k``. Contact
        ``2u, 2u+1`` are the lower-left and lower-right contacts of the ``u``-th free grain.

    Notes
    -----
    Closed form (§4 projection): the grain in layer ``m`` from the top carries ``F = m w`` down and each of
    its two supporting contacts ``m w / (2 cos angle)``; see :func:`triangular_lattice_forces`.
    """
    return _triangular(nx, ny, angle, periodic, False, gravity, "lattice:triangular")


def triangular_lattice_forces(network):
    """Exact forces of :func:`triangular_lattice` under its own weight: linear in depth.

    Returns
    -------
    normal_forces (Nc,), wall_normal_forces (0,)
        Contacts below a grain of layer ``m`` (counted from the top, ``m = 1`` the top layer) carry
        ``m w / (2 cos angle)``.
    """
    nx, ny = int(network.metadata["nx"]), int(network.metadata["ny"])
    ang = float(network.metadata["angle"])
    w = -network.body_forces[nx, 1]
    k = np.repeat(np.arange(1, ny + 1), nx)        # layer of each free grain, from the bottom
    m = ny + 1 - k                                 # layer from the top
    f = np.repeat(m * w / (2 * np.cos(ang)), 2)
    return f, np.zeros(network.n_walls)


def hexagonal_lattice(nx, ny, gravity=1.0):
    """Close-packed (hexagonal) disks: :func:`triangular_lattice` at 30 deg with side contacts (Z = 6).

    Hyperstatic: with periodic sides the rank is ``2 nx ny`` (no soft modes) and each side contact adds a
    state of self-stress, ``nx ny`` in all (the rings of each row compressed, and their combinations).
    """
    return _triangular(nx, ny, np.pi / 6, True, True, gravity, "lattice:hexagonal")
