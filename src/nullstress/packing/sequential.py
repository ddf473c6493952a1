"""Random sequential deposition with exact support trees (paper §3), and the channel soft mode (§2, Fig. 2).

Each grain enters at a random horizontal position above the pile, falls vertically to its first touch,
rolls under gravity keeping its contacts (on one sphere along a great circle, on two along the circle that
keeps both, against a side wall), and stops for good once its weight is held by positive forces on exactly
``d`` supporters: earlier grains, side walls or fixed floor grains (Visscher and Bolsterli; Jullien,
Pavlovitch and Meakin). The support graph is recorded as the pack grows, so the deposition order is a
topological order of it by construction.

The compiled inner loop
-----------------------
Geometry is always three-component: a 2D pack lives in the ``x-z`` plane with ``y = 0`` and one cell in
``y``, so one code path serves both dimensions. Each grain moves through a sequence of exact motions:

* free fall (no contact kept): straight down until the first touch;
* rolling on one sphere (great circle in the vertical plane through both centres);
* rolling on two constraints, sphere-sphere or sphere-wall (3D only): along the circle that keeps both;

and stops when gravity lies strictly inside the cone of ``d`` contact normals (all self-weight
coefficients positive, paper §3). Every event (a new touch, a contact whose constraint force would turn
negative, the equator of a sphere) is the first root of ``P cos(phi) + Q sin(phi) = K`` along the current
circle, so positions are exact to round-off. Contacts are recomputed geometrically after each move (gap
below ``tolc``), and the motion is chosen as the first admissible one: rest on ``d`` contacts with positive
coefficients (the lowest such set if there are more, e.g. in crystals), else keep ``d-1``, ..., ``0``
contacts with positive constraint forces and an initial velocity that does not push into any other
contact (the unilateral-constraint rule).

Status codes returned by :func:`_deposit`: 0 done, 1 grid too short (grow and resume), 2 fell through the
floor, 3 stuck (no admissible motion), 4 too many events for one grain.

Public API: :func:`sequential`, :func:`self_weight_coefficients`, :func:`full_load_forces`,
:func:`full_load_profile`, :func:`channel_soft_mode`, :func:`max_topology_delta`, :func:`lid_height`,
:func:`same_topology`, :func:`floor_hole_radius`, :func:`parse_radii`.

Metadata written with every pack: protocol parameters (``dim, grains, width, radii, seed, sides, floor``),
``floor_grains``, ``tol_contact``, ``degenerate_contacts`` / ``degenerate_wall_contacts`` (touching pairs
that are not supports, e.g. a crystal's side neighbours; their contact rows in
``degenerate_contact_index``), ``zero_share_supports`` (grains on a degenerate site whose weight puts a zero
share on one supporter), ``min_self_weight_share``, ``forces`` (normal forces are left zero), timings.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

MAXC = 32        # contacts remembered at one position (crystals have at most 12)
MAXSTEP = 400    # events per grain before giving up
MAXCOEF = 1e9    # a rest whose self-weight share exceeds this is a knife-edge wedge, not a support

Geometry = namedtuple("Geometry", ["Wx", "Wy", "csx", "csy", "csz", "rmax", "tolc", "tolv", "tolcoef",
                                   "d", "ncx", "ncy", "ncz", "per", "walls"])
Geometry.__doc__ = """The box, cell grid and tolerances of one deposition, as the compiled kernels read them.

``Wx, Wy``: box widths (``Wy = 1`` in 2D); ``csx, csy, csz``: cell sizes; ``rmax``: largest radius; ``tolc``:
contact gap, ``tolv``: approach speed, ``tolcoef``: smallest supporting share (all in mean diameters);
``d``: dimension; ``ncx, ncy, ncz``: cells per axis; ``per``: periodic sides; ``walls``: side walls present."""

Grid = namedtuple("Grid", ["head", "nxt", "colmax"])
Grid.__doc__ = """Linked-cell grid of the placed grains: ``head[cx, cy, cz]`` the first row in a cell (-1: none),
``nxt[row]`` the next row in its cell, ``colmax[cx, cy]`` the highest grain surface in a column."""

Record = namedtuple("Record", ["sup_t", "sup_i", "ext_t", "ext_i", "n_ext", "coefs"])
Record.__doc__ = """What deposition records per row: the supporters' types (0 grain, 1 wall: the values of
``SupportKind.CONTACT`` / ``WALL``) and ids ``sup_t, sup_i`` (N, 3), the other touching contacts
``ext_t, ext_i`` (N, 8) and their number ``n_ext``, and the self-weight shares ``coefs`` (N, 3)."""

Work = namedtuple("Work", ["Ct", "Ci", "Cd", "Cu", "bx", "by", "bz", "S", "coef", "p", "c0r", "e1", "e2", "t", "v",
                           "rel", "ah", "c0b", "Ub", "ab", "bb", "idxb", "crd", "g"])
Work.__doc__ = """Scratch arrays of one grain's motion: its contacts (type, id, centre offsets ``Cd``, unit
normals ``Cu``), cell spans, the support set ``S`` and shares, the position ``p`` and circle frame, small
linear-algebra buffers, the coordinates used in 2D (``crd``) and gravity's direction ``g``."""


BASE = 4  # wall id of the plane z = 0 the floor rests on (side walls: 0 xlo, 1 xhi, 2 ylo, 3 yhi)


@njit(cache=True)
def _has_wall(w, d, walls):
    """Side walls exist with ``sides="walls"`` (y walls only in 3D); the base plane always."""
    if w == BASE:
        return True
    return walls and (d == 3 or w < 2)


@njit(cache=True)
def _mi(dx, L, per):
    if per:
        dx -= L * np.floor(dx / L + 0.5)
    return dx


@njit(cache=True)
def _span(x, reach, cs, n, per, out):
    """Distinct cell indices along one axis that meet ``[x - reach, x + reach]``."""
    lo = int(np.floor((x - reach) / cs))
    hi = int(np.floor((x + reach) / cs))
    m = 0
    if per:
        if hi - lo + 1 >= n:
            for t in range(n):
                out[t] = t
            return n
        for t in range(lo, hi + 1):
            out[m] = t % n
            m += 1
        return m
    lo = max(lo, 0)
    hi = min(hi, n - 1)
    for t in range(lo, hi + 1):
        out[m] = t
        m += 1
    return m


@njit(cache=True)
def _cell(x, cs, n, per):
    c = int(np.floor(x / cs))
    if per:
        c = c % n
    elif c < 0:
        c = 0
    elif c >= n:
        c = n - 1
    return c


@njit(cache=True)
def _first_root(P, Q, K, phimax):
    """Smallest ``phi`` in ``(0, phimax]`` with ``P cos(phi) + Q sin(phi) = K``; ``inf`` if none."""
    H = np.sqrt(P * P + Q * Q)
    if H < 1e-300:
        return np.inf
    c = K / H
    if c > 1.0 or c < -1.0:
        return np.inf
    psi = np.arctan2(Q, P)
    a = np.arccos(c)
    best = np.inf
    two = 2.0 * np.pi
    for s in (psi + a, psi - a):
        t = s % two
        if t < 1e-13:
            t += two
        if t <= phimax and t < best:
            best = t
    return best


@njit(cache=True)
def _reentry_root(P, Q, K, phimax):
    """For a surface touched at ``phi = 0`` and left behind: the root away from 0, if the circle comes back."""
    H = np.sqrt(P * P + Q * Q)
    if H < 1e-300:
        return np.inf
    c = min(1.0, max(-1.0, K / H))
    psi = np.arctan2(Q, P)
    a = np.arccos(c)
    two = 2.0 * np.pi
    best = np.inf
    far = -1.0
    for s in (psi + a, psi - a):
        t = s % two
        dist0 = min(t, two - t)
        if dist0 > far:
            far = dist0
            best = t
    if far < 1e-9 or best > phimax:
        return np.inf
    return best


@njit(cache=True)
def _in(x, arr, n):
    for k in range(n):
        if arr[k] == x:
            return True
    return False


@njit(cache=True)
def _contacts(p, r, pos, rad, head, nxt, geo, Ct, Ci, Cd, Cu, bx, by, bz):
    """All grains and walls within ``tolc`` of a sphere of radius ``r`` at ``p``."""
    Wx, Wy, csx, csy, csz, rmax, tolc = geo.Wx, geo.Wy, geo.csx, geo.csy, geo.csz, geo.rmax, geo.tolc
    d, ncx, ncy, ncz, per, walls = geo.d, geo.ncx, geo.ncy, geo.ncz, geo.per, geo.walls
    nC = 0
    reach = r + rmax + tolc
    mx = _span(p[0], reach, csx, ncx, per, bx)
    my = _span(p[1], reach, csy, ncy, per, by)
    mz = _span(p[2], reach, csz, ncz, False, bz)
    for a in range(mx):
        for b in range(my):
            for c in range(mz):
                j = head[bx[a], by[b], bz[c]]
                while j >= 0:
                    dx = _mi(pos[j, 0] - p[0], Wx, per)
                    dy = _mi(pos[j, 1] - p[1], Wy, per) if d == 3 else 0.0
                    dz = pos[j, 2] - p[2]
                    dist = np.sqrt(dx * dx + dy * dy + dz * dz)
                    if dist - r - rad[j] < tolc and nC < MAXC:
                        Ct[nC] = 0
                        Ci[nC] = j
                        Cd[nC, 0] = dx
                        Cd[nC, 1] = dy
                        Cd[nC, 2] = dz
                        Cu[nC, 0] = dx / dist
                        Cu[nC, 1] = dy / dist
                        Cu[nC, 2] = dz / dist
                        nC += 1
                    j = nxt[j]
    for w in range(5):
        if _has_wall(w, d, walls):
            ax = w // 2
            L = Wx if ax == 0 else Wy
            gap = p[ax] - r if w % 2 == 0 else L - r - p[ax]
            if gap < tolc and nC < MAXC:
                Ct[nC] = 1
                Ci[nC] = w
                for k in range(3):
                    Cu[nC, k] = 0.0
                    Cd[nC, k] = 0.0
                s = -1.0 if w % 2 == 0 else 1.0
                Cu[nC, ax] = s
                Cd[nC, ax] = s * (gap + r)  # centre to the wall plane
                nC += 1
    return nC


@njit(cache=True)
def _fall(p, r, pos, rad, head, nxt, geo, Ci, Ct, nC, bx, by):
    """Height of the first touch falling straight down from ``p`` (contacts ``Ci`` excluded)."""
    Wx, Wy, csx, csy, csz, rmax, tolc = geo.Wx, geo.Wy, geo.csx, geo.csy, geo.csz, geo.rmax, geo.tolc
    d, ncx, ncy, ncz, per = geo.d, geo.ncx, geo.ncy, geo.ncz, geo.per
    mx = _span(p[0], r + rmax, csx, ncx, per, bx)
    my = _span(p[1], r + rmax, csy, ncy, per, by)
    best = -np.inf
    jb = -1
    rz = _cell(p[2], csz, ncz, False)
    while rz >= 0:
        if (rz + 1) * csz + r + rmax < best:
            break
        for a in range(mx):
            for b in range(my):
                j = head[bx[a], by[b], rz]
                while j >= 0:
                    skip = False
                    for k in range(nC):
                        if Ct[k] == 0 and Ci[k] == j:
                            skip = True
                    if not skip:
                        dx = _mi(pos[j, 0] - p[0], Wx, per)
                        dy = _mi(pos[j, 1] - p[1], Wy, per) if d == 3 else 0.0
                        h2 = dx * dx + dy * dy
                        R = r + rad[j]
                        # a grain passed at a grazing distance (R - h below tolc) is not hit: sqrt would
                        # amplify round-off (a crystal's slot exactly one diameter wide)
                        if R * R - h2 > 2.0 * R * tolc:
                            zc = pos[j, 2] + np.sqrt(R * R - h2)
                            if zc <= p[2] + tolc and zc > best:
                                best = zc
                                jb = j
                    j = nxt[j]
        rz -= 1
    # the base plane z = 0 under the floor layer (reached only through a hole in a bumpy 3D floor)
    if r <= p[2] + tolc and r > best:
        best = r
        jb = -2
    return best, jb


@njit(cache=True)
def _circle_event(p, c0r, e1, e2, rho, r, pos, rad, head, nxt, geo, Ct, Ci, nC, S, nS, rel, nrel,
                  bx, by, bz, c0):
    """First event along the circle ``c0 + rho (cos phi e1 + sin phi e2)``: a touch or a release.

    Contacts kept (``S``) stay touching by construction; contacts left behind (in ``C`` but not ``S``) are
    obstacles again where the circle comes back to them.
    """
    Wx, Wy, csx, csy, csz, rmax, tolc = geo.Wx, geo.Wy, geo.csx, geo.csy, geo.csz, geo.rmax, geo.tolc
    d, ncx, ncy, ncz, per, walls = geo.d, geo.ncx, geo.ncy, geo.ncz, geo.per, geo.walls
    for c in range(3):
        c0[c] = p[c] + c0r[c]
    best = np.pi
    kind = -1
    reach = rho + r + rmax
    mx = _span(c0[0], reach, csx, ncx, per, bx)
    my = _span(c0[1], reach, csy, ncy, per, by)
    mz = _span(c0[2], reach, csz, ncz, False, bz)
    for a in range(mx):
        for b in range(my):
            for c in range(mz):
                j = head[bx[a], by[b], bz[c]]
                while j >= 0:
                    state = 0  # 0 free obstacle, 1 left behind, 2 kept
                    for k in range(nC):
                        if Ct[k] == 0 and Ci[k] == j:
                            state = 2 if _in(k, S, nS) else 1
                    if state < 2:
                        dx = _mi(pos[j, 0] - c0[0], Wx, per)
                        dy = _mi(pos[j, 1] - c0[1], Wy, per) if d == 3 else 0.0
                        dz = pos[j, 2] - c0[2]
                        dd = dx * dx + dy * dy + dz * dz
                        R = r + rad[j]
                        if np.sqrt(dd) < rho + R:
                            P = dx * e1[0] + dy * e1[1] + dz * e1[2]
                            Q = dx * e2[0] + dy * e2[1] + dz * e2[2]
                            K = (rho * rho + dd - R * R) / (2.0 * rho)
                            # deepest approach of the full circle: R^2 - min dist^2 = 2 rho (H - K).
                            # A grazing pass (depth below tolc, e.g. a crystal's slot exactly one
                            # diameter wide) is not a touch: acos would turn round-off into a stop.
                            H = np.sqrt(P * P + Q * Q)
                            if 2.0 * rho * (H - K) < 2.0 * R * tolc:
                                j = nxt[j]
                                continue
                            if state == 0:
                                t = _first_root(P, Q, K, np.pi)
                            else:
                                t = _reentry_root(P, Q, K, np.pi)
                            if t < best:
                                best = t
                                kind = 0
                    j = nxt[j]
    for w in range(5):
        if _has_wall(w, d, walls):
            state = 0
            for k in range(nC):
                if Ct[k] == 1 and Ci[k] == w:
                    state = 2 if _in(k, S, nS) else 1
            if state == 2:
                continue
            ax = w // 2
            L = Wx if ax == 0 else Wy
            target = r if w % 2 == 0 else L - r
            Hw = np.sqrt(e1[ax] ** 2 + e2[ax] ** 2)
            if rho * (Hw - abs(target - c0[ax]) / rho) < tolc:
                continue
            if state == 0:
                t = _first_root(e1[ax], e2[ax], (target - c0[ax]) / rho, np.pi)
            else:
                t = _reentry_root(e1[ax], e2[ax], (target - c0[ax]) / rho, np.pi)
            if t < best:
                best = t
                kind = 1
    for k in range(nrel):
        t = _first_root(rel[k, 0], rel[k, 1], rel[k, 2], np.pi)
        if t < best:
            best = t
            kind = 2
    return best, kind


@njit(cache=True)
def _solve(U, g, d, out):
    """Coefficients ``a`` of ``g = sum_k a_k U[k]`` for ``d`` vectors (2D uses the x-z components)."""
    if d == 2:
        a0, a1 = U[0, 0], U[1, 0]
        b0, b1 = U[0, 2], U[1, 2]
        det = a0 * b1 - a1 * b0
        if abs(det) < 1e-14:
            return False
        out[0] = (g[0] * b1 - a1 * g[2]) / det
        out[1] = (a0 * g[2] - g[0] * b0) / det
        return True
    m00, m01, m02 = U[0, 0], U[1, 0], U[2, 0]
    m10, m11, m12 = U[0, 1], U[1, 1], U[2, 1]
    m20, m21, m22 = U[0, 2], U[1, 2], U[2, 2]
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    if abs(det) < 1e-14:
        return False
    out[0] = (g[0] * (m11 * m22 - m12 * m21) - m01 * (g[1] * m22 - m12 * g[2]) + m02 * (g[1] * m21 - m11 * g[2])) / det
    out[1] = (m00 * (g[1] * m22 - m12 * g[2]) - g[0] * (m10 * m22 - m12 * m20) + m02 * (m10 * g[2] - g[1] * m20)) / det
    out[2] = (m00 * (m11 * g[2] - g[1] * m21) - m01 * (m10 * g[2] - g[1] * m20) + g[0] * (m10 * m21 - m11 * m20)) / det
    return True


@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _admissible_velocity(v, Cu, nC, S, nS, tolv):
    for m in range(nC):
        if _in(m, S, nS):
            continue
        if v[0] * Cu[m, 0] + v[1] * Cu[m, 1] + v[2] * Cu[m, 2] > tolv:
            return False
    return True


@njit(cache=True)
def _rest_set(Cu, nC, d, g, tolcoef, S, coef, U, a, idx):
    """The lowest set of ``d`` contacts holding the weight with positive coefficients (paper §3)."""
    best = -np.inf
    found = False
    if nC < d:
        return False
    # enumerate d-subsets of range(nC)
    for i0 in range(nC):
        for i1 in range(i0 + 1, nC):
            rng2 = nC if d == 3 else i1 + 2
            for i2 in range(i1 + 1, rng2):
                idx[0] = i0
                idx[1] = i1
                idx[2] = i2
                for k in range(d):
                    for c in range(3):
                        U[k, c] = Cu[idx[k], c]
                if not _solve(U, g, d, a):
                    continue
                ok = True
                low = 0.0
                for k in range(d):
                    # positive, and not a knife-edge wedge between nearly opposite normals
                    if a[k] <= tolcoef or a[k] > MAXCOEF:
                        ok = False
                    low -= U[k, 2]
                if ok and low > best + 1e-12:
                    best = low
                    found = True
                    for k in range(d):
                        S[k] = idx[k]
                        coef[k] = a[k]
                if d == 2:
                    break
    return found


@njit(cache=True)
def _snap(p, r, d, S, Ct, Ci, Cd, rad, geo, per, U, b, out, crd):
    """Newton-project a resting grain onto its ``d`` support constraints (exact touches).

    Coincident events (a crystal's slot reached at a sphere's equator) are resolved to ~1e-12 only; left
    alone, such errors would accumulate row after row. The correction is of that size.
    """
    Wx, Wy = geo.Wx, geo.Wy
    for it in range(3):
        # rows A[k] = grad f_k; solve A delta = -f through _solve (which solves U^T out = b)
        for k in range(d):
            m = S[k]
            if Ct[m] == 0:
                R = r + rad[Ci[m]]
                fk = Cd[m, 0] ** 2 + Cd[m, 1] ** 2 + Cd[m, 2] ** 2 - R * R
                for jj in range(d):
                    U[jj, crd[k]] = -2.0 * Cd[m, crd[jj]]
            else:
                w = Ci[m]
                ax = w // 2
                # Cd of a wall is its normal times r: distance to the wall plane minus r
                fk = 0.0 if abs(Cd[m, ax]) == 0 else abs(Cd[m, ax]) - r
                for jj in range(d):
                    U[jj, crd[k]] = (-np.sign(Cd[m, ax]) if crd[jj] == ax else 0.0)
            b[crd[k]] = -fk
        if not _solve(U, b, d, out):
            return
        for jj in range(d):
            c = crd[jj]
            p[c] += out[jj]
            for k in range(d):
                m = S[k]
                if Ct[m] == 0:
                    Cd[m, c] -= out[jj]
                else:
                    ax = Ci[m] // 2
                    if c == ax:
                        Cd[m, c] -= out[jj]
    if per:
        p[0] = p[0] % Wx
        if d == 3:
            p[1] = p[1] % Wy


@njit(cache=True)
def _rest_here(i, r, pos, rad, grid, geo, rec, w):
    """Grain ``i`` comes to rest on the contacts ``w.S``: record its supporters and shares, snap it exactly
    onto them, and record its other (degenerate, non-supporting) contacts. Returns how many of those."""
    d = geo.d
    for k in range(d):
        rec.sup_t[i, k] = w.Ct[w.S[k]]
        rec.sup_i[i, k] = w.Ci[w.S[k]]
        rec.coefs[i, k] = w.coef[k]
    _snap(w.p, r, d, w.S, w.Ct, w.Ci, w.Cd, rad, geo, geo.per, w.Ub, w.bb, w.ab, w.crd)
    nC = _contacts(w.p, r, pos, rad, grid.head, grid.nxt, geo, w.Ct, w.Ci, w.Cd, w.Cu, w.bx, w.by, w.bz)
    ne = 0
    for m in range(nC):
        is_sup = False
        for k in range(d):
            if rec.sup_t[i, k] == w.Ct[m] and rec.sup_i[i, k] == w.Ci[m]:
                is_sup = True
        if not is_sup and ne < rec.ext_t.shape[1]:
            rec.ext_t[i, ne] = w.Ct[m]
            rec.ext_i[i, ne] = w.Ci[m]
            ne += 1
    return ne


@njit(cache=True)
def _work(d):
    """Fresh scratch arrays (:data:`Work`) for a deposition in ``d`` dimensions."""
    return Work(np.zeros(MAXC, np.int64), np.zeros(MAXC, np.int64), np.zeros((MAXC, 3)), np.zeros((MAXC, 3)),
                np.zeros(64, np.int64), np.zeros(64, np.int64), np.zeros(64, np.int64), np.zeros(3, np.int64),
                np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros(3),
                np.zeros(3, np.int64), np.array([0, 2, 2]) if d == 2 else np.array([0, 1, 2]),
                np.array([0.0, 0.0, -1.0]))


@njit(cache=True)
def _enter(i, r, entries, geo, grid, w):
    """Put grain ``i`` at its entry point just above the local top of the pile; False if the grid is too
    short for it (grow and resume)."""
    p = w.p
    p[0] = entries[i, 0]
    p[1] = entries[i, 1]
    mx = _span(p[0], r + geo.rmax, geo.csx, geo.ncx, geo.per, w.bx)
    my = _span(p[1], r + geo.rmax, geo.csy, geo.ncy, geo.per, w.by)
    top = 0.0
    for a in range(mx):
        for b in range(my):
            if grid.colmax[w.bx[a], w.by[b]] > top:
                top = grid.colmax[w.bx[a], w.by[b]]
    p[2] = top + r + 1e-9
    return not (int(np.floor((p[2] + 2 * geo.rmax) / geo.csz)) >= geo.ncz - 1)


@njit(cache=True)
def _roll_on_two(r, nC, tb, pos, rad, grid, geo, w):
    """Motion 2 (3D): roll keeping two constraints, sphere-sphere or sphere-wall, along the circle that
    keeps both, to its first event. Returns 1 moved, 0 no admissible such motion, -1 stuck."""
    Ct, Cd, Cu, S, c0r, e1, e2, t, rel, ah, g = w.Ct, w.Cd, w.Cu, w.S, w.c0r, w.e1, w.e2, w.t, w.rel, w.ah, w.g
    tolv, tolcoef = geo.tolv, geo.tolcoef
    for q0 in range(nC):
        for q1 in range(nC):
            if q1 == q0 or Ct[q0] != 0:
                continue
            if Ct[q1] == 0 and q1 < q0:
                continue
            # q0 is a sphere j; q1 a sphere k or a wall
            if Ct[q1] == 0:
                for c in range(3):
                    t[c] = Cd[q1, c] - Cd[q0, c]
            else:
                for c in range(3):
                    t[c] = Cu[q1, c]
            nt = np.sqrt(_dot(t, t))
            for c in range(3):
                ah[c] = t[c] / nt
            sj = _dot(Cd[q0], ah)
            for c in range(3):
                c0r[c] = Cd[q0, c] - sj * ah[c]
            rho = np.sqrt(_dot(c0r, c0r))
            if rho < 1e-12:
                continue
            for c in range(3):
                e1[c] = -c0r[c] / rho
            # t = ah x e1
            t[0] = ah[1] * e1[2] - ah[2] * e1[1]
            t[1] = ah[2] * e1[0] - ah[0] * e1[2]
            t[2] = ah[0] * e1[1] - ah[1] * e1[0]
            gt = _dot(g, t)
            sg = 1.0 if gt > 0 else -1.0
            if abs(gt) < 1e-12:
                sg = 1.0 if tb < 0.5 else -1.0
            # sigma, tau of u = sigma ah - tau e1 for both constraints
            Rj = np.sqrt(_dot(Cd[q0], Cd[q0]))
            sig_j = (sj - _dot(c0r, ah)) / Rj
            tau_j = rho / Rj
            if Ct[q1] == 0:
                Rk = np.sqrt(_dot(Cd[q1], Cd[q1]))
                sig_k = (_dot(Cd[q1], ah) - _dot(c0r, ah)) / Rk
                tau_k = rho / Rk
            else:
                sig_k = 1.0
                tau_k = 0.0
            alpha = _dot(g, ah)
            beta0 = _dot(g, e1)
            det = sig_k * tau_j - sig_j * tau_k
            if abs(det) < 1e-14:
                continue
            aj = (-alpha * tau_k - sig_k * beta0) / det
            ak = (sig_j * beta0 + tau_j * alpha) / det
            if aj <= tolcoef or ak <= tolcoef:
                continue
            ok = False
            for flip in range(2):
                for c in range(3):
                    e2[c] = sg * t[c]
                S[0] = q0
                S[1] = q1
                if _admissible_velocity(e2, Cu, nC, S, 2, tolv):
                    ok = True
                    break
                if abs(gt) >= 1e-12:
                    break
                sg = -sg
            if not ok:
                continue
            nrel = 0
            if abs(sig_k) > 1e-14:
                rel[nrel, 0] = _dot(g, e1)
                rel[nrel, 1] = _dot(g, e2)
                rel[nrel, 2] = -alpha * tau_k / sig_k
                nrel += 1
            if abs(sig_j) > 1e-14:
                rel[nrel, 0] = _dot(g, e1)
                rel[nrel, 1] = _dot(g, e2)
                rel[nrel, 2] = -tau_j * alpha / sig_j
                nrel += 1
            return _roll_to_event(rho, r, pos, rad, grid, geo, w, nC, 2, nrel)
    return 0


@njit(cache=True)
def _roll_to_event(rho, r, pos, rad, grid, geo, w, nC, nS, nrel):
    """Roll grain ``w.p`` on the circle of radius ``rho`` about ``w.c0r`` in the plane (``w.e1``, ``w.e2``),
    kept on its ``nS`` supporters ``w.S``, to the first event of :func:`_circle_event`, and move it there.
    Returns 1 moved, -1 stuck."""
    p, c0r, e1, e2 = w.p, w.c0r, w.e1, w.e2
    phi, kind = _circle_event(p, c0r, e1, e2, rho, r, pos, rad, grid.head, grid.nxt, geo,
                              w.Ct, w.Ci, nC, w.S, nS, w.rel, nrel, w.bx, w.by, w.bz, w.c0b)
    if kind < 0:
        return -1
    cp, sp = np.cos(phi), np.sin(phi)
    for c in range(3):
        p[c] = p[c] + c0r[c] + rho * (cp * e1[c] + sp * e2[c])
    return 1


@njit(cache=True)
def _roll_on_one(r, nC, tb, pos, rad, grid, geo, w):
    """Motion 3: roll on one sphere along the great circle in the vertical plane through both centres, to
    its first event. Returns 1 moved, 0 no admissible such motion, -1 stuck."""
    Ct, Cd, Cu, S, c0r, e1, e2, t, v, rel, g = w.Ct, w.Cd, w.Cu, w.S, w.c0r, w.e1, w.e2, w.t, w.v, w.rel, w.g
    d, tolv, tolcoef = geo.d, geo.tolv, geo.tolcoef
    for q0 in range(nC):
        if Ct[q0] != 0:
            continue
        rho = np.sqrt(_dot(Cd[q0], Cd[q0]))
        for c in range(3):
            c0r[c] = Cd[q0, c]
            e1[c] = -Cd[q0, c] / rho
        a0 = -_dot(g, e1)  # = g . u_j, the self-weight share on this sphere
        if a0 <= tolcoef:
            continue
        ge = _dot(g, e1)
        for c in range(3):
            t[c] = g[c] - ge * e1[c]
        nt = np.sqrt(_dot(t, t))
        ok = False
        S[0] = q0
        if nt > 1e-9:
            for c in range(3):
                e2[c] = t[c] / nt
            ok = _admissible_velocity(e2, Cu, nC, S, 1, tolv)
        else:
            # balanced on the very top: roll off in a direction fixed by the seed
            for trial in range(16):
                if d == 2:
                    s = 1.0 if (tb < 0.5) == (trial % 2 == 0) else -1.0
                    v[0] = s
                    v[1] = 0.0
                    v[2] = 0.0
                else:
                    ang = 2 * np.pi * (tb + trial / 16.0)
                    v[0] = np.cos(ang)
                    v[1] = np.sin(ang)
                    v[2] = 0.0
                vv = _dot(v, e1)
                for c in range(3):
                    e2[c] = v[c] - vv * e1[c]
                ne2 = np.sqrt(_dot(e2, e2))
                for c in range(3):
                    e2[c] /= ne2
                if _admissible_velocity(e2, Cu, nC, S, 1, tolv):
                    ok = True
                    break
        if not ok:
            continue
        rel[0, 0] = _dot(g, e1)
        rel[0, 1] = _dot(g, e2)
        rel[0, 2] = 0.0
        return _roll_to_event(rho, r, pos, rad, grid, geo, w, nC, 1, 1)
    return 0


@njit(cache=True)
def _settle_grain(i, r, tb, pos, rad, geo, grid, rec, w):
    """Move grain ``i`` through its exact motions until it rests (module docstring). Returns 0 at rest, or
    a status of :func:`_deposit`: 2 fell through the floor, 3 stuck, 4 too many events."""
    d, per = geo.d, geo.per
    p = w.p
    falling = True
    nC = 0
    for step in range(MAXSTEP):
        if falling:
            zc, jb = _fall(p, r, pos, rad, grid.head, grid.nxt, geo, w.Ci, w.Ct, nC, w.bx, w.by)
            if jb == -1:
                return 2
            p[2] = zc
        nC = _contacts(p, r, pos, rad, grid.head, grid.nxt, geo, w.Ct, w.Ci, w.Cd, w.Cu, w.bx, w.by, w.bz)
        # 1. rest on d contacts
        if _rest_set(w.Cu, nC, d, w.g, geo.tolcoef, w.S, w.coef, w.Ub, w.ab, w.idxb):
            rec.n_ext[i] = _rest_here(i, r, pos, rad, grid, geo, rec, w)
            return 0
        moved = 0
        # 2. keep two constraints (3D): circle through both
        if d == 3:
            moved = _roll_on_two(r, nC, tb, pos, rad, grid, geo, w)
        # 3. keep one sphere: great circle
        if moved == 0:
            moved = _roll_on_one(r, nC, tb, pos, rad, grid, geo, w)
        if moved < 0:
            return 3
        if moved == 1:
            falling = False
            if per:
                p[0] = p[0] % geo.Wx
                if d == 3:
                    p[1] = p[1] % geo.Wy
            continue
        # 4. free fall, leaving every contact
        if _admissible_velocity(w.g, w.Cu, nC, w.S, 0, geo.tolv):
            falling = True
            continue
        # 5. degenerate site (e.g. four equal spheres in a rectangle below, gravity through its centre):
        # every admissible motion is blocked and every d-subset has a zero share. Rest on the lowest
        # subset whose shares are >= 0 to round-off; a zero share is recorded (n_ext < 0 flag).
        if _rest_set(w.Cu, nC, d, w.g, -1e-9, w.S, w.coef, w.Ub, w.ab, w.idxb):
            rec.n_ext[i] = _rest_here(i, r, pos, rad, grid, geo, rec, w)
            return 0
        return 3
    return 4


@njit(cache=True)
def _insert(i, p, r, pos, geo, grid):
    """Place grain ``i`` at ``p`` for good: its row of ``pos`` and its cell of the grid."""
    for c in range(3):
        pos[i, c] = p[c]
    cx = _cell(p[0], geo.csx, geo.ncx, geo.per)
    cy = _cell(p[1], geo.csy, geo.ncy, geo.per)
    cz = _cell(p[2], geo.csz, geo.ncz, False)
    grid.nxt[i] = grid.head[cx, cy, cz]
    grid.head[cx, cy, cz] = i
    if p[2] + r > grid.colmax[cx, cy]:
        grid.colmax[cx, cy] = p[2] + r


@njit(cache=True)
def _deposit(pos, rad, start, stop, entries, tieb, geo, grid, rec):
    """Deposit grains ``start..stop-1`` (rows of ``pos``/``rad``) onto the grains already in ``grid``.

    Returns ``(status, row)``: status 0 when every grain is placed, otherwise the row where it stopped.
    """
    w = _work(geo.d)
    for i in range(start, stop):
        r = rad[i]
        if not _enter(i, r, entries, geo, grid, w):
            return 1, i
        status = _settle_grain(i, r, tieb[i], pos, rad, geo, grid, rec, w)
        if status != 0:
            return status, i
        _insert(i, w.p, r, pos, geo, grid)
    return 0, stop


@njit(cache=True)
def _build_grid(pos, rad, n, geo, grid):
    """Insert rows ``0..n-1`` into an empty grid."""
    for i in range(n):
        _insert(i, pos[i], rad[i], pos, geo, grid)


# ================================================================================================ Python API
import time  # noqa: E402

from ..errors import InputError  # noqa: E402
from ..isostatic import propagate  # noqa: E402
from ..network import ContactNetwork, Support, SupportKind, minimum_image  # noqa: E402

__all__ = ["sequential", "parse_radii", "floor_hole_radius", "self_weight_coefficients", "full_load_forces",
           "full_load_profile",
           "lid_height", "channel_soft_mode", "max_topology_delta", "same_topology"]

TOL_CONTACT = 1e-11   # gap (mean diameters) below which two surfaces touch (spec: supports within 1e-10)
_TOLV = 1e-9          # a released contact may not be approached faster than this (unit speed)
_TOLCOEF = 1e-12      # a supporting coefficient must exceed this (units of the grain weight)
_STATUS = {2: "a grain fell through the floor (a hole in the floor layer)",
           3: "a grain found no admissible motion (a degenerate contact set)",
           4: f"a grain needed more than {MAXSTEP} motion events"}
SIDES = ("walls", "periodic")
FLOORS = ("rough", "lattice")


def parse_radii(spec):
    """Parse a size distribution: ``"uniform:W"``, ``"bidisperse:RATIO"`` or ``"mono"``.

    Returns ``(kind, parameter, largest_radius)`` for unit mean diameter. ``uniform:W`` draws diameters
    uniformly in ``[1 - W, 1 + W]``; ``bidisperse:RATIO`` draws small and large grains (diameter ratio
    ``RATIO``) with probability 1/2 each; ``mono`` gives unit diameters.
    """
    s = str(spec).strip().lower()
    kind, _, par = s.partition(":")
    try:
        if kind == "mono" and not par:
            return "mono", 0.0, 0.5
        if kind == "uniform":
            w = float(par or 0.2)
            if not 0 <= w < 1:
                raise ValueError
            return "uniform", w, 0.5 * (1 + w)
        if kind == "bidisperse":
            q = float(par or 1.4)
            if not q >= 1:
                raise ValueError
            return "bidisperse", q, q / (1 + q)
    except ValueError:
        pass
    raise InputError(f"radii={spec!r} not recognised. It must be one of 'uniform:W' (0 <= W < 1, diameters in "
                     f"[1-W, 1+W]), 'bidisperse:RATIO' (RATIO >= 1) or 'mono'")


def _draw_radii(spec, n, rng):
    kind, par, _ = parse_radii(spec)
    if kind == "mono":
        return np.full(n, 0.5)
    if kind == "uniform":
        return 0.5 * rng.uniform(1 - par, 1 + par, n)
    small = 1.0 / (1 + par)  # radius of the small grain for unit mean diameter
    return np.where(rng.random(n) < 0.5, small, par * small)


def _floor_2d(floor, spec, W, periodic, rng):
    """Fixed floor of touching disks resting on the line ``z = 0`` (so the floor grains touch each other)."""
    n = max(3 if periodic else 1, int(round(W)))
    if floor == "lattice":
        r = np.full(n, W / (2 * n))
    else:
        r = _draw_radii(spec, n, rng)
        # two disks resting on a line touch at horizontal distance 2 sqrt(r r'); rescale so the chain
        # closes on itself (periodic) or spans wall to wall: lengths scale with the radii
        rn = np.roll(r, -1)
        h = 2 * np.sqrt(r * rn)
        total = h.sum() if periodic else r[0] + h[:-1].sum() + r[-1]
        r = r * (W / total)
    rn = np.roll(r, -1)
    x = r[0] + np.concatenate([[0.0], np.cumsum(2 * np.sqrt(r * rn))[:-1]])
    pos = np.zeros((n, 3))
    pos[:, 0] = x % W if periodic else x
    pos[:, 2] = r
    return pos, r, 1.0


def _floor_3d(floor, spec, Wx, Wy, periodic, rng):
    """Fixed triangular layer resting on the plane ``z = 0``; the y width is adjusted to whole rows.

    ``lattice``: equal touching spheres, pitch ``a = Wx / round(Wx)`` (about one mean diameter).
    ``rough``: spheres of the grain distribution (scaled by ``a / d_max <= 1 + 1/nx``), each resting on
    the plane (centre at ``z = r``), on a triangular lattice whose pitch ``a`` is the largest scaled
    diameter, so that no two overlap; neighbours touch where both are of the largest size. (A touching
    layer of random sizes cannot be flat and hole-free at once: lifting grains onto their neighbours opens
    holes a grain falls through.) The holes of this layer are smaller than the grains: a vertical line is
    never farther than ``a / sqrt(3)`` from a site (``sequential`` checks this with
    :func:`floor_hole_radius` and refuses too wide a size distribution).
    """
    if floor == "lattice":
        nx = max(1, int(round(Wx)))
    else:
        nx = max(1, int(np.floor(Wx / (2 * parse_radii(spec)[2]))))
    a = Wx / nx
    hrow = a * np.sqrt(3) / 2
    if periodic:
        ny = max(2, 2 * int(round(Wy / (2 * hrow))))
        Wy_eff = ny * hrow
        ys = np.arange(ny) * hrow
        xs = [(np.arange(nx) + 0.5 * (m % 2)) * a for m in range(ny)]
    else:
        ny = max(1, 1 + int(round((Wy - a) / hrow)))
        Wy_eff = a + (ny - 1) * hrow
        ys = a / 2 + np.arange(ny) * hrow
        xs = [(np.arange(nx) + 0.5) * a if m % 2 == 0 else (np.arange(nx - 1) + 1.0) * a for m in range(ny)]
    xy = np.concatenate([np.column_stack([x, np.full(len(x), y)]) for x, y in zip(xs, ys)])
    n = len(xy)
    # rough: sizes of the distribution scaled by a / (largest diameter) <= 1 + 1/nx, so that the largest
    # would touch their neighbours and the holes stay small
    r = np.full(n, a / 2) if floor == "lattice" else _draw_radii(spec, n, rng) * (a / (2 * parse_radii(spec)[2]))
    if floor == "rough" and not periodic and ny > 1:
        # the staggered rows leave a pocket at each side wall that a small grain could fall through:
        # close it with an end grain touching the wall and its row neighbour (a floor grain need not be of
        # the distribution's sizes)
        m_of = np.concatenate([np.full(len(x), m) for m, x in enumerate(xs)])
        ex, ey, er = [], [], []
        for m in range(1, ny, 2):
            row = np.nonzero(m_of == m)[0]
            for end, sgn in ((row[0], 1), (row[-1], -1)):
                re = 0.5 * (a - r[end])
                ex.append(re if sgn > 0 else Wx - re)
                ey.append(ys[m])
                er.append(re)
        xy = np.concatenate([xy, np.column_stack([ex, ey])])
        r = np.concatenate([r, er])
    pos = np.column_stack([xy, r])
    return pos, r, Wy_eff


def floor_hole_radius(network: ContactNetwork, spacing=0.01) -> float:
    """Largest sphere (disk) radius that falls vertically through the floor layer without touching it.

    The clearance of a horizontal point ``p`` is ``min_j (|p - X_j| - r_j)`` over the floor grains (and the
    distance to non-periodic side walls); the answer is its maximum over the plane. The clearance is
    1-Lipschitz, so it is sampled on a coarse grid first (nearest floor grains from a KD-tree, periodic
    images added), and refined to ``spacing`` only around the coarse points within one coarse cell diagonal
    of the coarse maximum: exact to ``spacing`` at a cost linear in the floor area.
    """
    from scipy.spatial import cKDTree
    f = network.fixed
    d = network.dim
    X = network.positions[f, : d - 1]
    R = network.radii[f]
    lo, hi = network.box_lo[: d - 1], network.box_hi[: d - 1]
    L = hi - lo
    per = network.periodic[: d - 1]
    if len(X) == 0:
        return float("inf")
    reach = 4 * R.max() + 4 * spacing
    imgX, imgR = [X], [R]
    for k in range(d - 1):  # periodic images of the grains near each periodic edge
        if per[k]:
            cur_X, cur_R = np.concatenate(imgX), np.concatenate(imgR)
            for sgn in (-1.0, 1.0):
                near = (cur_X[:, k] - lo[k] < reach) if sgn > 0 else (hi[k] - cur_X[:, k] < reach)
                sh = cur_X[near].copy()
                sh[:, k] += sgn * L[k]
                imgX.append(sh)
                imgR.append(cur_R[near])
    XX, RR = np.concatenate(imgX), np.concatenate(imgR)
    tree = cKDTree(XX)
    kq = min(len(XX), 8)
    spread = RR.max() - RR.min()

    def clearance(pts):
        dist, idx = tree.query(pts, k=kq)
        dist, idx = dist.reshape(len(pts), -1), idx.reshape(len(pts), -1)
        c = (dist - RR[idx]).min(axis=1)
        # the k nearest centres hold the minimiser unless radii differ by more than the k-th gap
        bad = dist[:, -1] - dist[:, 0] < spread
        if bad.any() and kq < len(XX):
            dd, ii = tree.query(pts[bad], k=min(len(XX), 32))
            c[bad] = (dd - RR[ii]).min(axis=1)
        for k in range(d - 1):  # a grain of radius r must also clear the side walls
            if not per[k]:
                c = np.minimum(c, np.minimum(pts[:, k] - lo[k], hi[k] - pts[:, k]))
        return c

    def grid(a, b, h):
        axes = [np.arange(a[k], b[k] + 0.5 * h, h) for k in range(d - 1)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d - 1)

    coarse = max(spacing, 0.1 * float(R.mean()))
    pts = grid(lo, hi - 1e-12, coarse)
    pts = pts[np.all(pts < hi, axis=1)]
    c = clearance(pts)
    if coarse <= spacing:
        return float(c.max())
    diag = coarse * np.sqrt(d - 1)
    best = c.max()
    for p in pts[c >= best - diag]:
        q = grid(np.maximum(p - coarse, lo), np.minimum(p + coarse, hi - 1e-12), spacing)
        best = max(best, float(clearance(q).max()))
    return float(best)


def _check_args(dim, grains, width, radii, sides, floor):
    if dim not in (2, 3):
        raise InputError(f"dim={dim!r}; expected 2 (disks) or 3 (spheres)")
    if sides not in SIDES:
        raise InputError(f"sides={sides!r} not recognised. It must be one of {', '.join(SIDES)}")
    if floor not in FLOORS:
        raise InputError(f"floor={floor!r} not recognised. It must be one of {', '.join(FLOORS)}")
    try:
        grains = int(grains)
    except (TypeError, ValueError):
        raise InputError(f"grains={grains!r}; expected a whole number >= 1") from None
    if grains < 1:
        raise InputError(f"grains={grains}; expected at least 1 grain")
    w = np.atleast_1d(np.asarray(width, dtype=float))
    if w.size == 1:
        w = np.repeat(w, dim - 1)
    if w.shape != (dim - 1,) or not np.all(np.isfinite(w)):
        raise InputError(f"width={width!r}; expected one number (or {dim - 1} for the x and y widths)")
    kind, par, rmax = parse_radii(radii)
    dmax = 2 * rmax
    if np.any(w < dmax):
        raise InputError(f"width={w.min():g} is below the largest grain diameter {dmax:g}: a grain would not fit "
                         f"between the sides; use --width >= {dmax:g}")
    # the cell list sees a neighbour once only if a periodic box is wider than the interaction range
    need = 4 * dmax if sides == "periodic" else (3 * dmax if dim == 3 else dmax)
    if np.any(w < need):
        why = ("periodic sides need a width of at least 4 largest diameters (minimum image)" if sides == "periodic"
               else "a 3D floor layer needs a width of at least 3 largest diameters")
        raise InputError(f"width={w.min():g} too small: {why}; use --width >= {need:g}")
    return grains, w


def _streams(seed):
    ss = np.random.SeedSequence(seed)
    return [np.random.default_rng(s) for s in ss.spawn(4)]  # radii, entries, tie-breaks, floor


def _draw_sequence(dim, grains, radii, seed):
    """The free grains' radii, entry fractions and tie-break numbers: independent of the width."""
    r_rng, e_rng, t_rng, _ = _streams(seed)
    return _draw_radii(radii, grains, r_rng), e_rng.random((grains, 2)), t_rng.random(grains)


def _run(dim, floor_pos, floor_rad, rad, frac, tieb, Wx, Wy, periodic, walls):
    """Deposit grains with radii ``rad`` at entry fractions ``frac`` onto the floor; returns raw arrays."""
    n0, M = len(floor_rad), len(rad)
    N = n0 + M
    pos = np.zeros((N, 3))
    pos[:n0] = floor_pos
    radall = np.concatenate([floor_rad, rad])
    entries = np.zeros((N, 2))
    ex = frac[:, 0] * Wx if periodic else rad + frac[:, 0] * (Wx - 2 * rad)
    ey = (frac[:, 1] * Wy if periodic else rad + frac[:, 1] * (Wy - 2 * rad)) if dim == 3 else 0.0
    entries[n0:, 0] = ex
    entries[n0:, 1] = ey
    tb = np.concatenate([np.zeros(n0), tieb])
    rmax = radall.max()
    cs = 2 * rmax * (1 + 1e-6)  # strictly above the contact range r + r_j + tol
    ncx = max(1, int(Wx // cs))
    ncy = max(1, int(Wy // cs)) if dim == 3 else 1
    area = Wx * (Wy if dim == 3 else 1.0)
    vol = (np.pi * rad**2).sum() if dim == 2 else (4 / 3 * np.pi * rad**3).sum()
    height = (floor_pos[:, 2] + floor_rad).max() + vol / (area * 0.4) + 4 * cs
    ncz = int(height / cs) + 4
    rec = Record(-np.ones((N, 3), np.int64), -np.ones((N, 3), np.int64), -np.ones((N, 8), np.int64),
                 -np.ones((N, 8), np.int64), np.zeros(N, np.int64), np.zeros((N, 3)))
    placed = n0
    t0 = time.perf_counter()
    while True:
        geo = Geometry(float(Wx), float(Wy) if dim == 3 else 1.0, float(Wx / ncx), float(Wy / ncy) if dim == 3 else 1.0,
                       float(cs), float(rmax), TOL_CONTACT, _TOLV, _TOLCOEF, int(dim), int(ncx), int(ncy), int(ncz),
                       bool(periodic), bool(walls))
        grid = Grid(-np.ones((ncx, ncy, ncz), np.int64), -np.ones(N, np.int64), np.zeros((ncx, ncy)))
        _build_grid(pos, radall, placed, geo, grid)
        status, row = _deposit(pos, radall, placed, N, entries, tb, geo, grid, rec)
        if status == 0:
            break
        if status == 1:
            placed = row
            ncz *= 2
            continue
        raise RuntimeError(f"sequential deposition failed at grain {row - n0}: {_STATUS[status]}; "
                           f"this is a bug, please report it with the seed")
    _run.last_deposit_time = time.perf_counter() - t0
    return pos, radall, rec.sup_t, rec.sup_i, rec.ext_t, rec.ext_i, rec.n_ext, rec.coefs


def _assemble(dim, pos, radall, n0, sup_t, sup_i, ext_t, ext_i, n_ext, Wx, Wy, periodic, metadata):
    """Network (supports first, then degenerate extra contacts) and its Support."""
    N = len(radall)
    d = dim
    cols = [0, 2] if d == 2 else [0, 1, 2]
    rows = np.arange(n0, N)
    # all contacts recorded by the later grain: supports (d per grain) then extras
    st, si = sup_t[n0:, :d], sup_i[n0:, :d]
    ke = np.arange(ext_t.shape[1])[None, :] < n_ext[n0:, None]
    I = np.concatenate([np.repeat(rows, d), np.repeat(rows, ext_t.shape[1])[ke.ravel()]])
    T = np.concatenate([st.ravel(), ext_t[n0:][ke]])
    J = np.concatenate([si.ravel(), ext_i[n0:][ke]])
    is_sup = np.concatenate([np.ones(st.size, bool), np.zeros(int(ke.sum()), bool)])
    g = T == 0
    w = T == 1
    cidx = np.cumsum(g) - 1
    widx = np.cumsum(w) - 1
    pairs = np.column_stack([I[g], J[g]])
    L = np.array([Wx, Wy, 1.0])
    bv = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    if periodic:
        bv[:, :2] = minimum_image(bv[:, :2], L[:2], True)
    bv = bv[:, cols]
    normals = bv / np.linalg.norm(bv, axis=1)[:, None]
    wall_normals_all = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1]], float)[:, cols]
    # wall ids of the compiled loop -> labels into wall_names (2D has no y walls)
    wall_names = ["xlo", "xhi", "base"] if d == 2 else ["xlo", "xhi", "ylo", "yhi", "base"]
    label_of = np.array([0, 1, -1, -1, 2]) if d == 2 else np.arange(5)
    index = np.where(g, cidx, widx).reshape(-1)[: st.size].reshape(-1, d)
    kind = np.full((N, d), SupportKind.NONE, np.int8)
    idx = -np.ones((N, d), np.int64)
    kind[n0:] = st     # the loop's contact types 0 (grain) and 1 (wall) are SupportKind.CONTACT / WALL
    idx[n0:] = index
    order = -np.ones(N, np.int64)
    order[n0:] = np.arange(N - n0)
    fixed = np.zeros(N, bool)
    fixed[:n0] = True
    P = pos[:, cols]
    top = float((P[:, -1] + radall).max())
    box_lo = np.zeros(d)
    box_hi = np.array(([Wx] if d == 2 else [Wx, Wy]) + [top])
    md = dict(metadata)
    md["degenerate_contacts"] = int((~is_sup[g]).sum())
    md["degenerate_wall_contacts"] = int((~is_sup[w]).sum())
    md["degenerate_contact_index"] = np.nonzero(~is_sup[g])[0].tolist()
    md["forces"] = ("zero: the full-load forces come from nullstress.isostatic (or "
                    "packing.sequential.full_load_forces); self-weight shares from self_weight_coefficients")
    net = ContactNetwork.from_arrays(
        P, radall, fixed=fixed, box_lo=box_lo, box_hi=box_hi,
        periodic=np.array([periodic] * (d - 1) + [False]), pairs=pairs, branch_vectors=bv, normals=normals,
        wall_grains=I[w], wall_labels=label_of[J[w]], wall_normals=wall_normals_all[J[w]], wall_names=wall_names,
        metadata=md, gravity=1.0)
    return net, Support(order, kind, idx, "sequential")


def _build_floor(dim, floor, radii, w, periodic, seed):
    f_rng = _streams(seed)[3]
    if dim == 2:
        return _floor_2d(floor, radii, float(w[0]), periodic, f_rng)
    return _floor_3d(floor, radii, float(w[0]), float(w[1]), periodic, f_rng)


def sequential(dim, grains, width, radii="uniform:0.2", seed=0, sides="walls", floor="rough", *,
               _floor_override=None):
    """Random sequential deposition: each grain comes to rest on exactly ``d`` supporters (paper §3).

    Parameters
    ----------
    dim : {2, 3}
    grains : int
        Number of free grains ``M`` (the floor grains come in addition, fixed).
    width : float or (d-1,) floats
        Horizontal size in mean diameters. In 3D the y width is rounded to whole rows of the triangular
        floor layer (the value used is ``metadata["width"]``).
    radii : str
        ``"uniform:W"``, ``"bidisperse:RATIO"`` or ``"mono"`` (unit mean diameter), see :func:`parse_radii`.
    seed : int
        Fixes radii, entry points (as fractions of the width), tie-breaks and the floor, each from its own
        stream: the same seed at another width deposits the same sequence (channel soft mode).
    sides : {"walls", "periodic"}
    floor : {"rough", "lattice"}
        ``rough``: fixed grains of the same size distribution, resting on the plane ``z = 0``: in 2D a
        chain of touching disks (radii rescaled by a few percent so the chain closes), in 3D a triangular
        layer at the largest diameter's pitch (see :func:`_floor_3d`). ``lattice``: a row (2D) or a
        triangular layer (3D) of equal touching grains. Floor grains are ``fixed`` rows; their contacts
        with free grains are boundary contacts. The plane ``z = 0`` (wall ``"base"``) is a backstop no
        grain reaches with these floors.

    Returns
    -------
    network : ContactNetwork
        Every contact the geometry creates (supports, and degenerate touching pairs such as side neighbours
        in a crystal, listed in ``metadata["degenerate_contact_index"]``). Normal forces are left zero.
    support : Support
        ``order`` = deposition order, ``kind``/``index`` = the ``d`` supporting contacts of each grain.

    Raises
    ------
    InputError
        Unknown ``sides``/``floor``/``radii``, ``grains < 1``, or a width below the largest diameter.

    Notes
    -----
    Supports touch to within ``TOL_CONTACT`` mean diameters (exact up to round-off in practice). A grain
    exactly on top of one sphere rolls off in a direction fixed by the seed; if more than ``d`` contacts
    form at once (crystals), the lowest ``d`` with positive weight coefficients are the supporters.
    """
    grains, w = _check_args(dim, grains, width, radii, sides, floor)
    periodic = sides == "periodic"
    t0 = time.perf_counter()
    if _floor_override is None:
        fpos, frad, Wy = _build_floor(dim, floor, radii, w, periodic, seed)
    else:
        fpos, frad, Wy = _floor_override
    rad, frac, tieb = _draw_sequence(dim, grains, radii, seed)
    Wx = float(w[0])
    if dim == 3 and len(frad) <= 5000:
        probe = ContactNetwork.from_arrays(fpos, frad, fixed=np.ones(len(frad), bool), box_lo=np.zeros(3),
                                           box_hi=np.array([Wx, Wy, 1.0]),
                                           periodic=np.array([periodic, periodic, False]))
        hole = floor_hole_radius(probe, spacing=0.05)
        if hole >= rad.min():
            raise InputError(f"radii={radii!r}: grains as small as {rad.min():.3g} fall through the {floor} floor "
                             f"(holes up to radius {hole:.3g}); use a narrower size distribution")
    pos, radall, sup_t, sup_i, ext_t, ext_i, n_ext, _ = _run(dim, fpos, frad, rad, frac, tieb, Wx, Wy,
                                                             periodic, not periodic)
    elapsed = time.perf_counter() - t0
    md = {"protocol": "sequential", "dim": dim, "grains": grains,
          "width": [Wx] if dim == 2 else [Wx, Wy], "radii": str(radii), "seed": int(seed), "sides": sides,
          "floor": floor, "floor_grains": len(frad), "tol_contact": TOL_CONTACT,
          "wall_time_s": elapsed, "grains_per_second": grains / elapsed if elapsed > 0 else float("inf"),
          "deposit_time_s": _run.last_deposit_time}
    net, sup = _assemble(dim, pos, radall, len(frad), sup_t, sup_i, ext_t, ext_i, n_ext, Wx, Wy, periodic, md)
    # degenerate sites (crystals) can leave a supporter with a zero share of the weight: report them
    shares = self_weight_coefficients(net, sup)
    net.metadata["zero_share_supports"] = int((shares[sup.order >= 0].min(axis=1) < 1e-9).sum())
    net.metadata["min_self_weight_share"] = float(np.nanmin(shares))
    return net, sup


# ================================================================================================ analysis
def _supporting_normals(network: ContactNetwork, support: Support):
    """(N, d) supporter rows (-1 for walls and fixed grains) and (N, d, 3) unit vectors to the supporters."""
    N, d = network.n_grains, network.dim
    nout = np.zeros((N, d, 3))
    cols = [0, 2] if d == 2 else [0, 1, 2]
    rows_sup = -np.ones((N, d), np.int64)
    free = support.order >= 0
    for k in range(d):
        kk, ii = support.kind[:, k], support.index[:, k]
        g = free & (kk == SupportKind.CONTACT)
        c = ii[g]
        i = np.nonzero(g)[0]
        # normals point pair[0] -> pair[1]; flip where this grain is the second member
        sgn = np.where(network.pairs[c, 0] == i, 1.0, -1.0)
        nout[np.ix_(i, [k], cols)] = (sgn[:, None] * network.normals[c])[:, None, :]
        other = np.where(sgn > 0, network.pairs[c, 1], network.pairs[c, 0])
        rows_sup[i, k] = np.where(network.fixed[other], -1, other)
        w = free & (kk == SupportKind.WALL)
        nout[np.ix_(np.nonzero(w)[0], [k], cols)] = network.wall_normals[ii[w]][:, None, :]
    return rows_sup, nout


def self_weight_coefficients(network: ContactNetwork, support: Support) -> np.ndarray:
    """(N, d): each grain's own weight split on its ``d`` supporters, in units of its weight (paper §3).

    Solves ``sum_k a_k n_k = -e_vertical`` for the unit vectors ``n_k`` from the grain to its supporters,
    recomputed from the network geometry. All ``a_k > 0`` means gravity lies inside the supporters' cone.
    Rows of fixed grains are NaN.
    """
    d = network.dim
    _, nout = _supporting_normals(network, support)
    cols = [0, 2] if d == 2 else [0, 1, 2]
    B = np.transpose(nout[:, :, cols], (0, 2, 1))
    free = support.order >= 0
    g = np.zeros(d)
    g[-1] = -1.0
    out = np.full((network.n_grains, d), np.nan)
    out[free] = np.linalg.solve(B[free], np.broadcast_to(g, (int(free.sum()), d))[:, :, None])[:, :, 0]
    return out


def full_load_forces(network: ContactNetwork, support: Support, method="auto"):
    """Contact and wall normal forces under the full weight with the supports frozen (paper §4).

    The top-down solve of :func:`nullstress.isostatic.propagate` (its one compiled kernel).
    Returns ``(normal_forces (Nc,), wall_normal_forces (Nw,))``; compressive is positive.
    ``method`` is kept for existing calls: ``"auto"`` and ``"isostatic"`` both mean that solve.
    """
    if method not in ("auto", "isostatic"):
        raise InputError(f"method={method!r}; expected 'auto' (the top-down solve of isostatic.propagate)")
    res = propagate(network, support)
    return np.asarray(res.normal_forces), np.asarray(res.wall_normal_forces)


def full_load_profile(network: ContactNetwork, support: Support, bin_width=2.0, method="auto",
                      fit_from=10.0) -> dict:
    """Tensile fraction and force amplitude against depth under the full weight, supports frozen.

    Depth of a contact is ``top - z`` of its midpoint, in mean diameters, with ``top`` the highest grain
    surface. Per bin: number of contacts, fraction with ``f < 0``, rms ``|f|`` / mean weight. The growth
    length ``xi`` fits ``log rms|f| = c + depth / xi`` over bins deeper than ``fit_from`` (an all-positive
    pack has ``|f|`` linear in depth, hence a large ``xi`` that grows with the fit range).
    """
    fn, fw = full_load_forces(network, support, method)
    mid = network.positions[network.pairs[:, 0]] + 0.5 * network.branch_vectors
    D = network.mean_diameter
    top = float((network.positions[:, -1] + network.radii)[~network.fixed].max())
    depth = (top - mid[:, -1]) / D
    keep = network.internal_mask | network.boundary_mask
    depth, f = depth[keep], fn[keep] / network.mean_weight
    nb = max(1, int(np.ceil(depth.max() / bin_width))) if len(depth) else 1
    b = np.minimum((depth / bin_width).astype(int), nb - 1)
    cnt = np.bincount(b, minlength=nb)
    neg = np.bincount(b, weights=(f < 0).astype(float), minlength=nb)
    ms = np.bincount(b, weights=f * f, minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = neg / cnt
        rms = np.sqrt(ms / cnt)
    centres = (np.arange(nb) + 0.5) * bin_width
    ok = (cnt > 0) & (centres > fit_from) & (rms > 0)
    xi = float("nan")
    if ok.sum() >= 3:
        slope, _ = np.polyfit(centres[ok], np.log(rms[ok]), 1)
        xi = float(1.0 / slope) if slope > 0 else float("inf")
    return {"depth": centres, "count": cnt, "tensile_fraction": frac, "rms_force_mg": rms,
            "tensile_fraction_total": float(np.mean(f < 0)) if len(f) else 0.0,
            "max_abs_force_mg": float(np.abs(f).max()) if len(f) else 0.0,
            "growth_length": xi, "method": method}


# ================================================================================================ channel
def lid_height(network: ContactNetwork) -> float:
    """Height of a flat horizontal lid resting on the top grains: ``max(z + r)`` over free grains."""
    free = ~network.fixed
    return float((network.positions[free, -1] + network.radii[free]).max())


def same_topology(a: tuple, b: tuple) -> bool:
    """True if two ``(network, support)`` packs have the same contacts, wall contacts and supporters."""
    na, sa = a
    nb, sb = b
    if na.n_grains != nb.n_grains or na.n_contacts != nb.n_contacts or na.n_walls != nb.n_walls:
        return False
    return bool(np.array_equal(na.pairs, nb.pairs) and np.array_equal(na.wall_grains, nb.wall_grains)
                and np.array_equal(na.wall_labels, nb.wall_labels)
                and np.array_equal(sa.kind, sb.kind) and np.array_equal(sa.index, sb.index))


def _channel(dim, grains, width, delta, radii, seed, floor):
    """Two packs in a walled channel, widths ``L`` and ``L + delta``: same grains, same entry fractions,
    the same floor (built for ``L``); the ``xhi`` wall moves out by ``delta``."""
    grains, w = _check_args(dim, grains, width, radii, "walls", floor)
    fl = _build_floor(dim, floor, radii, w, False, seed)
    a = sequential(dim, grains, w, radii, seed, "walls", floor, _floor_override=fl)
    w2 = w.copy()
    w2[0] += delta
    b = sequential(dim, grains, w2, radii, seed, "walls", floor, _floor_override=fl)
    return a, b


def channel_soft_mode(grains, width, delta, radii="uniform:0.2", seed=0, floor="rough", dim=2) -> dict:
    """The channel soft mode (paper §2, Fig. 2): widen a walled channel by ``delta``, measure the lid's rise.

    The same seed deposits the same radii at the same entry fractions in widths ``L`` and ``L + delta``
    (the right wall ``xhi`` moves; floor and left wall stay). While the contact topology survives, the
    grains move continuously and a flat lid on the top grains rises by ``epsilon`` (negative: the top
    comes down as the channel widens). Virtual work of this zero-energy mode with a lid force ``f^y`` and a
    wall force ``f^x`` (both compressive, pushing on the pack) gives ``f^x delta + f^y epsilon = 0``, i.e.
    the paper's ``f^x / f^y = |epsilon| / delta`` with ``epsilon`` the lid's descent.

    Returns a dict: ``delta``, ``epsilon`` (signed rise), ``ratio = -epsilon / delta``, ``same_topology``,
    ``top_grain`` (row under the lid at width L), ``packs`` (the two ``(network, support)`` pairs).
    """
    a, b = _channel(dim, grains, width, delta, radii, seed, floor)
    eps = lid_height(b[0]) - lid_height(a[0])
    free = ~a[0].fixed
    top = int(np.nonzero(free)[0][np.argmax((a[0].positions[:, -1] + a[0].radii)[free])])
    return {"delta": float(delta), "epsilon": float(eps), "ratio": float(-eps / delta) if delta else float("nan"),
            "same_topology": same_topology(a, b), "top_grain": top, "packs": (a, b)}


def max_topology_delta(grains, width, radii="uniform:0.2", seed=0, floor="rough", dim=2, start=1e-9,
                       rtol=1e-3) -> float:
    """Largest channel widening ``delta`` for which the contact topology survives (to relative ``rtol``).

    Doubles ``delta`` from ``start`` until the topology changes, then bisects. Raises InputError if the
    topology already changes at ``start``.
    """
    grains, w = _check_args(dim, grains, width, radii, "walls", floor)
    fl = _build_floor(dim, floor, radii, w, False, seed)
    ref = sequential(dim, grains, w, radii, seed, "walls", floor, _floor_override=fl)

    def ok(dl):
        w2 = w.copy()
        w2[0] += dl
        return same_topology(ref, sequential(dim, grains, w2, radii, seed, "walls", floor, _floor_override=fl))

    if not ok(start):
        raise InputError(f"the topology already changes at delta={start:g}; pass a smaller start")
    lo, hi = start, 2 * start
    while ok(hi):
        lo, hi = hi, 2 * hi
        if hi > w[0]:
            return float(lo)
    while hi - lo > rtol * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return float(lo)
