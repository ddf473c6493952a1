"""The equilibrium matrix and Maxwell counting (paper §2).

The force of contact ``c`` on grain ``i`` is
``-f_c n_c + t_c`` and on ``j`` the opposite; a wall contact puts ``-f_w n_w + t_w`` on its grain. Balance of
free grain ``a``: ``sum of contact forces + load_a = 0``. With the equilibrium matrix ``A`` (``d M`` rows,
one column per normal contact with at least one free end, then one per wall contact) this reads
``A f = -load``.

Numerical rank
--------------
``scipy`` has no sparse rank-revealing QR. The rank is obtained from inertia (Sylvester's law): the number
of eigenvalues of the positive semi-definite ``G = A A^T`` (soft modes) and ``K = A^T A`` (self-stress)
below ``tau = tol^2 * lambda_max`` equals the number of negative pivots of an ``L D L^T`` factorisation of
``G - tau I`` (resp. ``K - tau I``). The factorisation is SuperLU's ``splu`` in symmetric mode with pure
diagonal pivoting under a fill-reducing symmetric ordering; the code checks that no off-diagonal pivot
was taken (``perm_r == perm_c``), which is what makes the pivot signs the inertia. A singular value of
``A`` counts as zero when it is below ``tol`` (default ``1e-6``) times the largest. Exact zero modes come
out at round-off (``~1e-16 lambda_max``), ten orders below ``tau``; a genuine mode is mis-counted only if
``sigma_min(A) < 1e-6 sigma_max``, which does happen on deep frozen sequential packs whose forces grow
exponentially with depth (there the balance equations are numerically close to singular, and the count
reports it: ``rank_from_soft != rank_from_self_stress``). Both counts are reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..network import ContactNetwork

__all__ = ["EquilibriumMatrix", "equilibrium_matrix", "count"]


@dataclass(frozen=True, eq=False)
class EquilibriumMatrix:
    """The sparse equilibrium matrix ``A`` (paper §2) and the maps from its rows and columns to the network.

    Attributes
    ----------
    A : scipy.sparse.csr_matrix, shape (d M, n_columns)
        ``A f = -load`` on the free grains.
    free_rows : (M,) int64
        Network row of each free grain (equation block ``a`` is rows ``d a .. d a + d - 1``).
    contacts : (n_c,) int64
        Network contact index of each grain-contact column (contacts with at least one free end).
    n_normal : int
        Number of normal columns: ``len(contacts) + n_walls``; tangential columns (if any) follow.
    tangent_basis : (Nc, d-1, d), (Nw, d-1, d) arrays or None
    """

    A: sp.csr_matrix
    free_rows: np.ndarray
    contacts: np.ndarray
    n_walls: int
    n_normal: int
    tangent_basis: tuple | None = None


def _tangents(n):
    """Orthonormal tangent vectors perpendicular to each unit normal: (K, d-1, d)."""
    K, d = n.shape
    if d == 2:
        return np.stack([-n[:, 1], n[:, 0]], axis=1)[:, None, :]
    # 3D: cross with the axis least aligned with n
    ax = np.zeros_like(n)
    ax[np.arange(K), np.argmin(np.abs(n), axis=1)] = 1.0
    t1 = np.cross(n, ax)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(n, t1)
    return np.stack([t1, t2], axis=1)


def equilibrium_matrix(network: ContactNetwork, friction: bool = False) -> EquilibriumMatrix:
    """Build ``A``: ``d M`` rows (free grains), one column per normal contact, walls and free-fixed included.

    Parameters
    ----------
    network : ContactNetwork
    friction : bool
        Add ``d - 1`` tangential columns per contact and wall contact (frictional networks, §6.2).

    Notes
    -----
    Column of contact ``c = (i, j)``: ``-n_c`` in the rows of ``i``, ``+n_c`` in those of ``j`` (force per unit
    compressive ``f_c``); rows of fixed grains are left out. Wall column: ``-n_w``. Tangential column along
    ``t``: ``+t`` on ``i``, ``-t`` on ``j``, ``+t`` on a wall's grain.
    """
    d = network.dim
    free = ~network.fixed
    fidx = -np.ones(network.n_grains, np.int64)
    fidx[free] = np.arange(int(free.sum()))
    M = int(free.sum())
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    act = np.nonzero(free[pi] | free[pj])[0]
    i, j = pi[act], pj[act]
    n = network.normals[act]
    nc = len(act)
    nw = network.n_walls

    def block(vec_i, ends_i, vec_j, ends_j, vec_w, col0):
        rows, cols, vals = [], [], []
        for vec, ends, cofs in ((vec_i, ends_i, np.arange(nc)), (vec_j, ends_j, np.arange(nc))):
            ok = fidx[ends] >= 0
            r = (fidx[ends[ok]][:, None] * d + np.arange(d)).ravel()
            rows.append(r)
            cols.append(np.repeat(col0 + cofs[ok], d))
            vals.append(vec[ok].ravel())
        wr = fidx[network.wall_grains]
        rows.append((wr[:, None] * d + np.arange(d)).ravel())
        cols.append(np.repeat(col0 + nc + np.arange(nw), d))
        vals.append(vec_w.ravel())
        return rows, cols, vals

    rows, cols, vals = block(-n, i, n, j, -network.wall_normals, 0)
    ncol = nc + nw
    tb = None
    if friction:
        tc = _tangents(n) if nc else np.zeros((0, d - 1, d))
        tw = _tangents(network.wall_normals) if nw else np.zeros((0, d - 1, d))
        tb = (tc, tw)
        for k in range(d - 1):
            r2, c2, v2 = block(tc[:, k], i, -tc[:, k], j, tw[:, k], ncol)
            rows += r2
            cols += c2
            vals += v2
            ncol += nc + nw
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(d * M, ncol))
    return EquilibriumMatrix(A, np.nonzero(free)[0], act, nw, nc + nw, tb)


def _count_below(S, tau):
    """Number of eigenvalues of the symmetric PSD sparse matrix ``S`` below ``tau`` (Sylvester inertia).

    Returns ``(count, method)``. Uses SuperLU with diagonal pivoting on ``S - tau I``; falls back to a dense
    eigen-decomposition for small matrices if SuperLU took an off-diagonal pivot.
    """
    n = S.shape[0]
    if n == 0:
        return 0, "empty"
    T = (S - tau * sp.identity(n, format="csc")).tocsc()
    try:
        lu = spla.splu(T, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
        if np.array_equal(lu.perm_r, lu.perm_c):
            return int((lu.U.diagonal() < 0).sum()), "superlu-ldlt-inertia"
    except RuntimeError:
        pass
    if n <= 4000:
        ev = np.linalg.eigvalsh(S.toarray())
        return int((ev < tau).sum()), "dense-eigvalsh"
    raise ArithmeticError("sparse inertia count failed (SuperLU pivoted off the diagonal) and the matrix is "
                          f"too large ({n}) for a dense check; pass a different tol")


def _square_lu_ok(A):
    """Whether sparse LU of a square ``A`` succeeds with finite pivots no smaller than 1e-14 of the largest.

    On deep frozen sequential packs ``A`` is exactly isostatic yet so ill-conditioned that the ``tol`` count
    sees near-zero singular values; a clean LU says the matrix is still numerically invertible.
    """
    try:
        u = np.abs(spla.splu(A.tocsc()).U.diagonal())
    except RuntimeError:
        return False
    return bool(len(u) == 0 or (np.all(np.isfinite(u)) and u.min() > 1e-14 * u.max()))


def _gersh(S):
    return float(np.abs(S).sum(axis=1).max()) if S.shape[0] else 1.0


def count(network: ContactNetwork, friction: bool = False, tol: float = 1e-6) -> dict:
    """The counting report of paper §2: constraints, rank, soft modes, states of self-stress.

    Parameters
    ----------
    network : ContactNetwork
    friction : bool
        Count tangential forces as unknowns too (``d`` unknowns per contact).
    tol : float
        Singular values of ``A`` below ``tol * sigma_max`` count as zero (module notes).

    Returns
    -------
    dict
        ``M``, ``fixed``, ``N_c`` (free-free contacts), ``N_w`` (wall plus free-fixed contacts), ``dM``,
        ``unknowns`` (columns of ``A``), ``rank``, ``soft_modes = dM - rank``, ``self_stress = unknowns - rank``,
        ``Z = 2 N_c / M``, ``Z_with_walls``, ``excess_total = N_c + N_w - d M``, ``excess_per_grain``,
        ``rattlers`` (free grains with fewer than ``d`` contacts), ``rank_from_soft``,
        ``rank_from_self_stress`` (the two inertia counts; equal when the rank is well separated),
        ``square_lu_nonsingular`` (square ``A`` only: LU finds it numerically invertible, so any rank deficit
        at ``tol`` is ill-conditioning, not a soft mode), ``method``.
    """
    E = equilibrium_matrix(network, friction)
    A = E.A.tocsc()
    dM, N = A.shape
    G = (A @ A.T).tocsc()
    K = (A.T @ A).tocsc()
    lam = max(_gersh(G), 1e-300)
    tau = tol**2 * lam
    n_soft, m1 = _count_below(G, tau)
    n_ss, m2 = _count_below(K, tau)
    rank_g, rank_k = dM - n_soft, N - n_ss
    out = dict(network.counts())
    out = {"M": out["grains"], "fixed": out["fixed"], "N_c": out["contacts"], "N_w": out["wall_contacts"],
           "dM": dM, "unknowns": N, "friction": bool(friction), "rank": int(min(rank_g, rank_k)),
           "soft_modes": int(dM - min(rank_g, rank_k)), "self_stress": int(N - min(rank_g, rank_k)),
           "Z": out["Z"], "Z_with_walls": out["Z_with_walls"], "excess_total": out["excess_total"],
           "excess_per_grain": out["excess_per_grain"],
           "rattlers": int(((network.coordination() < network.dim) & ~network.fixed).sum()),
           "rank_from_soft": int(rank_g), "rank_from_self_stress": int(rank_k), "tol": tol,
           "square_lu_nonsingular": _square_lu_ok(A) if dM == N else None,
           "method": f"inertia of A A^T and A^T A below tol^2 lambda_max ({m1}, {m2})"}
    return out
