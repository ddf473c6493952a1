"""Counting, forces from geometry, support graphs and Green functions (paper §2, §4, §6.1).

Conventions are those of ``docs/conventions.md``. The force of contact ``c`` on grain ``i`` is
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

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from .errors import InputError, LoopError, UnderdeterminedError
from .network import ContactNetwork, Support

__all__ = ["equilibrium_matrix", "count", "solve_forces", "ForceSolution", "support_graph", "support_levels",
           "loop_statistics", "propagate", "PropagateResult", "green_function", "floor_profile",
           "subregion_counts", "EquilibriumMatrix", "boundary_forces", "compare_forces", "lowest_acyclic",
           "translation_modes", "ANCHOR", "lowest_exclusive", "support_solve", "LowestBasis"]


# ============================================================================================= matrix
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


# ============================================================================================= inertia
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


# ============================================================================================= count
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


# ============================================================================================= solve
@dataclass(frozen=True, eq=False)
class ForceSolution:
    """Forces from geometry, with how they were obtained (in the manner of ``scipy.sparse.linalg.lsqr``).

    Attributes
    ----------
    normal_forces : (Nc,) float
        Compressive normal force on every network contact (0 on contacts between two fixed grains).
    wall_normal_forces : (Nw,) float
    tangential_forces, wall_tangential_forces : (Nc, d), (Nw, d) float or None
        Only with ``friction=True``.
    status : str
        ``"isostatic"`` (unique forces) or ``"hyperstatic"`` (``self_stress`` states; min-norm forces).
    self_stress, soft_modes, rank : int
        Soft modes the load does not excite are allowed (e.g. horizontal sliding on a flat floor).
    residual_mg : float
        Largest per-grain balance residual over the mean grain weight.
    tensile : (k,) int64; tensile_walls : (k',) int64
        Contacts (and wall contacts) whose force came out negative.
    method : str
    """

    normal_forces: np.ndarray
    wall_normal_forces: np.ndarray
    status: str
    self_stress: int
    soft_modes: int
    rank: int
    residual_mg: float
    tensile: np.ndarray
    tensile_walls: np.ndarray
    method: str
    tangential_forces: np.ndarray | None = None
    wall_tangential_forces: np.ndarray | None = None
    support_rule: str | None = None
    info: dict = field(default_factory=dict)

    @property
    def n_tensile(self) -> int:
        return int(len(self.tensile) + len(self.tensile_walls))

    def network(self, network: ContactNetwork) -> ContactNetwork:
        """``network`` carrying these forces."""
        return network.with_forces(self.normal_forces, self.wall_normal_forces, self.tangential_forces,
                                   self.wall_tangential_forces)

    def to_group(self) -> dict:
        """The ``/solution`` group of ``docs/format.md``."""
        attrs = {"status": self.status, "method": self.method, "residual_mg": float(self.residual_mg),
                 "self_stress": int(self.self_stress), "soft_modes": int(self.soft_modes),
                 "n_tensile": self.n_tensile}
        if self.support_rule is not None:
            attrs["support_rule"] = self.support_rule
        out = {"normal_force": np.asarray(self.normal_forces, float),
               "wall_normal_force": np.asarray(self.wall_normal_forces, float), "attrs": attrs}
        if self.tangential_forces is not None:  # frictional solve: tangential unknowns too
            out["tangential_force"] = np.asarray(self.tangential_forces, float)
            out["wall_tangential_force"] = np.asarray(self.wall_tangential_forces, float)
        return out

    def summary(self) -> dict:
        f = np.concatenate([self.normal_forces, self.wall_normal_forces])
        return {"status": self.status, "self_stress": self.self_stress, "soft_modes": self.soft_modes,
                "rank": self.rank, "residual_mg": self.residual_mg, "n_tensile": self.n_tensile,
                "max_force": float(np.abs(f).max()) if len(f) else 0.0, "method": self.method,
                **({"support_rule": self.support_rule} if self.support_rule else {}), **self.info}


def _load(network, load):
    if load is None:
        return np.asarray(network.body_forces, float)
    L = np.asarray(load, float)
    if L.shape != (network.n_grains, network.dim):
        raise InputError(f"load.shape={L.shape}; expected shape = ({network.n_grains}, {network.dim}) "
                         "(one force per grain row; rows of fixed grains are ignored)")
    return L


def _residual_mg(A, x, b, d, weight):
    r = (A @ x + b).reshape(-1, d)
    return float(np.linalg.norm(r, axis=1).max() / weight) if len(r) else 0.0, r


def _name_modes(network, E, r, k=5):
    """Name the grains where the unbalanced load (its projection on the soft modes) is largest."""
    mag = np.linalg.norm(r, axis=1)
    top = np.argsort(mag)[::-1][:k]
    top = top[mag[top] > 0]
    rows = E.free_rows[top]
    z = network.coordination()
    return ", ".join(f"row {int(q)} (id {int(network.ids[q])}, {int(z[q])} contacts)" for q in rows)


def solve_forces(network: ContactNetwork, load=None, *, weights=None, friction: bool = False,
                 tol: float = 1e-6, atol_mg: float = 1e-6) -> ForceSolution:
    """Contact forces from geometry alone (paper §2): solve ``A f = -load``.

    Parameters
    ----------
    network : ContactNetwork
    load : (N, d) array, optional
        Force on each grain row (default ``network.body_forces``: gravity plus any applied force).
    weights : (n_columns,) array, optional
        Positive weights ``w``: the hyperstatic solution minimises ``sum f^2 / w`` (default all 1: min-norm).
    friction : bool
        Solve for tangential forces too (always hyperstatic).
    tol : float
        Relative singular-value threshold of the rank count (see module notes).
    atol_mg : float
        Largest balance residual (over the mean weight) accepted before the load is declared to excite a
        soft mode. For a square ``A`` solved by LU, round-off up to ``1e-10`` times the largest force is
        accepted too (see ``info["max_force_over_total_load"]`` for how ill-conditioned the pack is).

    Returns
    -------
    ForceSolution

    Raises
    ------
    UnderdeterminedError
        The load has a component on a soft mode (the equations have no solution); the message names the
        grains where the unbalanced force is largest.

    Notes
    -----
    Isostatic (``N = d M`` and no soft mode): the unique solution, by sparse LU of ``A``. Otherwise the
    weighted minimum-norm solution ``f = W A^T y`` with ``(A W A^T + delta I) y = -load`` and one step of
    iterative refinement; ``delta = 1e-14 lambda_max`` only regularises soft modes that the load does not
    excite. Min-norm is *not* the physical answer of a hyperstatic pack (that depends on its history).
    """
    E = equilibrium_matrix(network, friction)
    A = E.A.tocsc()
    dM, N = A.shape
    d = network.dim
    L = _load(network, load)
    b = L[E.free_rows].ravel()
    weight = network.mean_weight
    G = (A @ A.T).tocsc()
    lam = max(_gersh(G), 1e-300)
    n_soft, _ = _count_below(G, tol**2 * lam)
    rank = dM - n_soft
    n_ss = N - rank
    info = {"columns": int(N), "dM": int(dM)}
    x = None
    accept = atol_mg
    if N == dM and weights is None:
        # square: LU of A itself is the exact solve, and copes with the near-singular A of deep frozen
        # sequential packs (forces growing exponentially with depth) far better than the normal equations
        try:
            x = spla.splu(A).solve(-b)
            method = "sparse LU of A (square)"
            # accept round-off relative to the largest force (forces of frozen sequential packs reach
            # 1e10 weights and more, so an absolute residual in weights would reject an exact solve)
            big = float(np.abs(x).max(initial=0)) / weight if np.all(np.isfinite(x)) else np.inf
            if not np.isfinite(big) or _residual_mg(A, x, b, d, weight)[0] > max(atol_mg, 1e-10 * big):
                x = None
            else:
                accept = max(atol_mg, 1e-10 * big)
                if n_soft:
                    # the count (singular values below tol) saw near-zero modes, yet the load balances to
                    # round-off: A is nonsingular but ill-conditioned; say so rather than "underdetermined"
                    info["near_singular_modes"] = int(n_soft)
                    n_soft, rank, n_ss = 0, dM, 0
        except RuntimeError:     # exactly singular
            x = None
    if x is None:
        w = np.ones(N) if weights is None else np.asarray(weights, float)
        if w.shape != (N,) or np.any(w <= 0):
            raise InputError(f"weights must be {N} positive numbers (one per column of A); got shape {w.shape}")
        W = sp.diags(w)
        AW = (A @ W).tocsc()
        S = (AW @ A.T).tocsc()
        if n_soft:
            # regularise only the soft modes: a load that does not excite them is still balanced exactly
            S = S + (1e-14 * lam) * sp.identity(dM, format="csc")
        lu = spla.splu(S)
        y = lu.solve(-b)
        x = AW.T @ y
        # iterative refinement: the normal equations square the condition number
        for _ in range(2):
            r = -b - A @ x
            x = x + AW.T @ lu.solve(r)
        method = "weighted min-norm (normal equations, sparse LU)" if weights is not None else \
                 "min-norm (normal equations, sparse LU)"
    res, r = _residual_mg(A, x, b, d, weight)
    if res > accept:
        raise UnderdeterminedError(
            f"the load excites {n_soft} soft mode(s) (of rank {rank} < dM = {dM}): no balanced forces exist, "
            f"residual {res:.3g} mg; largest unbalanced grains: {_name_modes(network, E, r)}. Remove rattlers "
            "(grains with fewer than d contacts) or give the pack boundaries that hold these modes")
    fn = np.zeros(network.n_contacts)
    nc = len(E.contacts)
    fn[E.contacts] = x[:nc]
    fw = x[nc:nc + E.n_walls].copy()
    ft = fwt = None
    if friction:
        tc, tw = E.tangent_basis
        ft = np.zeros((network.n_contacts, d))
        fwt = np.zeros((network.n_walls, d))
        off = E.n_normal
        for k in range(d - 1):
            ft[E.contacts] += x[off:off + nc, None] * tc[:, k]
            fwt += x[off + nc:off + nc + E.n_walls, None] * tw[:, k]
            off += nc + E.n_walls
    scale = max(float(np.abs(x[:E.n_normal]).max()) if E.n_normal else 0.0, 1e-300)
    thr = -1e-12 * scale
    tens = E.contacts[x[:nc] < thr]
    tensw = np.nonzero(fw < thr)[0]
    status = "isostatic" if n_ss == 0 else "hyperstatic"
    info["max_force_over_total_load"] = float(np.abs(x[:E.n_normal]).max(initial=0)
                                              / max(float(np.abs(b).sum()), 1e-300))
    return ForceSolution(fn, fw, status, int(n_ss), int(n_soft), int(rank), res, tens, tensw, method, ft, fwt,
                         info=info)


# ============================================================================================= support graph
def _grain_contacts(network):
    """For each free grain, every contact: (grain rows, kind, index, outward unit vector, contact point)."""
    d = network.dim
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    nc = network.n_contacts
    g = np.concatenate([pi, pj, network.wall_grains])
    kind = np.concatenate([np.zeros(2 * nc, np.int8), np.ones(network.n_walls, np.int8)])
    idx = np.concatenate([np.arange(nc), np.arange(nc), np.arange(network.n_walls)])
    nout = np.concatenate([network.normals, -network.normals, network.wall_normals]).reshape(-1, d)
    other = np.concatenate([pj, pi, -np.ones(network.n_walls, np.int64)])
    keep = ~network.fixed[g]
    g, kind, idx, nout, other = g[keep], kind[keep], idx[keep], nout[keep], other[keep]
    point = network.positions[g] + network.radii[g][:, None] * nout
    return g, kind, idx, nout, other, point


class _Contacts:
    """Every contact of every free grain, sorted by grain and then by contact-point height (paper §6.1).

    Entries ``start[r] .. start[r] + cnt[r] - 1`` are grain ``r``'s contacts, lowest first.
    """

    def __init__(self, network):
        g, kind, idx, nout, other, point = _grain_contacts(network)
        v = network.vertical
        o = np.lexsort((point[:, v], g))
        self.g, self.kind, self.idx, self.nout, self.point = g[o], kind[o], idx[o], nout[o], point[o]
        other = other[o]
        # the free grain each entry leans on (-1: wall or fixed grain, which end a support path)
        self.other = np.where((other >= 0) & ~network.fixed[np.maximum(other, 0)], other, -1)
        N = network.n_grains
        self.start = np.searchsorted(self.g, np.arange(N))
        self.cnt = np.bincount(self.g, minlength=N)


def _lowest_choice(network, C, rows, banned, independence):
    """Entry indices ``(len(rows), d)`` of each row's ``d`` lowest non-banned contacts with independent
    directions (``-1`` in slots that cannot be filled). Vectorised; a greedy height-order scan only for the
    rare rows whose ``d`` lowest available contacts are dependent (``|det| <= independence``)."""
    d = network.dim
    rows = np.asarray(rows, np.int64)
    out = np.full((len(rows), d), -1, np.int64)
    if len(rows) == 0:
        return out
    lens = C.cnt[rows]
    ent = np.repeat(C.start[rows], lens) + _ragged_arange(lens)      # all entries of these rows
    owner = np.repeat(np.arange(len(rows)), lens)
    avail = ~banned[ent]
    before = np.cumsum(avail) - avail                                  # available entries before each one
    first = np.minimum(np.r_[0, np.cumsum(lens)[:-1]], max(len(ent) - 1, 0))
    base = before[first] if len(ent) else np.zeros(len(rows), np.int64)
    rank = before - base[owner]                                        # rank among available, lowest first
    n_av = np.bincount(owner, weights=avail, minlength=len(rows)).astype(np.int64)
    take = avail & (rank < d)
    sel = np.full((len(rows), d), -1, np.int64)
    sel[owner[take], rank[take]] = ent[take]
    full = np.nonzero(n_av >= d)[0]
    good = np.zeros(len(rows), bool)
    if len(full):
        good[full] = np.abs(np.linalg.det(C.nout[sel[full]])) > independence   # rows of B are directions
    out[good] = sel[good]
    # slow path (rare: e.g. the two lowest contacts nearly opposite): greedy scan in height order
    for q in np.setdiff1d(full, np.nonzero(good)[0]):
        r = rows[q]
        chosen = []
        for e in range(C.start[r], C.start[r] + C.cnt[r]):
            if banned[e]:
                continue
            trial = chosen + [e]
            if len(trial) == 1 or _independent(C.nout[trial], independence):
                chosen = trial
            if len(chosen) == d:
                break
        out[q, :len(chosen)] = chosen
    return out          # rows with fewer than d available contacts stay unsupported (-1)


def _support_from_entries(network, C, E, rule, anchors=()):
    """A :class:`Support` from chosen entries ``E`` (N, d), with ``order`` a topological order (supporters
    first) where the graph has no loops; grains on loops and above them get ``order = -2``. ``anchors``:
    ``(row, slot, axis)`` of virtual horizontal supports (``kind = ANCHOR``, ``index = axis``)."""
    N, d = network.n_grains, network.dim
    K = np.full((N, d), -1, np.int8)
    I = np.full((N, d), -1, np.int64)
    has = E >= 0
    K[has] = C.kind[E[has]]
    I[has] = C.idx[E[has]]
    for r, k, ax in anchors:
        K[r, k], I[r, k] = ANCHOR, ax
    sup = Support(np.full(N, -1, np.int64), K, I, rule)
    lev = support_levels(network, sup)
    order = np.full(N, -1, np.int64)
    ok = lev["level"] > 0
    o2 = np.lexsort((np.arange(N)[ok], lev["level"][ok]))
    order[np.nonzero(ok)[0][o2]] = np.arange(int(ok.sum()))
    order[(lev["level"] < 0) & ~network.fixed] = -2
    return Support(order, K, I, rule)


ANCHOR = 2
"""``Support.kind`` of a virtual horizontal support (``index`` = the axis); see :func:`lowest_acyclic`."""


def translation_modes(network: ContactNetwork) -> list:
    """Horizontal axes along which the whole pack can slide: periodic, no fixed grain, no wall with a normal
    component along them (a flat frictionless floor under periodic sides). Such a pack has no acyclic
    support graph: the floor cannot take a horizontal force, so some grain must rest on one sideways."""
    if network.fixed.any():
        return []
    wn = np.asarray(network.wall_normals)
    return [k for k in range(network.dim) if k != network.vertical and network.periodic[k]
            and not (len(wn) and np.abs(wn[:, k]).max() > 1e-9)]


def support_graph(network: ContactNetwork, rule: str = "lowest", recorded: Support | None = None,
                  independence: float = 1e-6) -> Support:
    """The support graph: ``d`` supporting contacts per free grain (paper §3, §6.1).

    Parameters
    ----------
    network : ContactNetwork
    rule : {"lowest", "lowest-acyclic", "sequential"}
        ``"lowest"`` (§6.1): each grain's ``d`` lowest contact points (walls and fixed grains included),
        taken in order of height and skipping any contact whose direction is dependent on those already
        taken (``|det| < independence``). Its closed loops are a finding (:func:`loop_statistics`).
        ``"lowest-acyclic"``: ``"lowest"`` with every closed loop broken physically, see
        :func:`lowest_acyclic` (which also returns how many grains deviate from the pure rule).
        ``"sequential"``: the supporters recorded by deposition (``recorded``, e.g. ``io.read_support(path)``),
        checked against the network.
    recorded : Support, optional

    Returns
    -------
    Support
        ``order`` is a topological order of the graph (supporters first) where it has no loops; grains on
        loops and above them get ``order = -2``. Grains with fewer than ``d`` independent contacts keep
        ``kind = -1`` in the missing slots.

    Raises
    ------
    LoopError
        ``"lowest-acyclic"`` only: a loop could not be broken (its grains have no spare contact).
    """
    if rule == "sequential":
        if recorded is None:
            raise InputError("rule='sequential' needs the supporters recorded at deposition: pass "
                             "recorded=io.read_support(path) (the file's /support group), or use rule='lowest'")
        _validate_support(network, recorded)
        return recorded
    if rule == "lowest-acyclic":
        return lowest_acyclic(network, independence)[0]
    if rule == "lowest-exclusive":
        return lowest_exclusive(network, independence)[0]
    if rule != "lowest":
        raise InputError(f"rule={rule!r}; expected 'lowest', 'lowest-acyclic', 'lowest-exclusive' or 'sequential'")
    C = _Contacts(network)
    free = np.nonzero(~network.fixed)[0]
    E = np.full((network.n_grains, network.dim), -1, np.int64)
    E[free] = _lowest_choice(network, C, free, np.zeros(len(C.g), bool), independence)
    return _support_from_entries(network, C, E, "lowest")


def lowest_acyclic(network: ContactNetwork, independence: float = 1e-6, strict: bool = True):
    """The §6.1 ``lowest`` support graph with its closed loops broken by the physical direction of support.

    On frictionless LAMMPS packs the pure rule puts 15-25 % of the grains on closed loops, almost all 2-loops
    of two side-by-side grains that both count their shared, nearly horizontal contact among their ``d``
    lowest. Physically that contact holds up the grain whose centre is higher. The repair is a deposition
    in the order the pure rule allows:

    1. place (Kahn's algorithm, frontier by frontier) every grain whose ``lowest`` supporters are all placed
       (walls and fixed grains are placed from the start); it keeps its ``lowest`` supporters;
    2. when only loops and grains resting on them are left, take every loop (strongly connected component
       of the unplaced grains) whose outside supporters are all placed; in each, the grain with the *lowest
       centre* that has ``d`` independent contacts with placed grains or walls is placed on its ``d``
       lowest such contacts. So in a 2-loop the lower grain gives up the shared contact and takes its
       next-lowest one, and the higher grain then rests on it as the pure rule says; if the lower grain has
       no such contacts (it is braced sideways), the higher one is placed first instead;
    3. if no loop can be broken so, place the lowest grain left (near a stuck loop if possible) that has
       ``d`` independent contacts with placed grains;
    4. if no grain left has, but one touches a floor-like wall: a frictionless flat floor cannot hold the
       bottom row sideways (under periodic sides the whole pack slides, :func:`translation_modes`), so let
       the floor grip the lowest such grain: it rests on the floor and on ``d - 1`` virtual horizontal
       supports (``Support.kind == ANCHOR``, ``index`` = axis; :func:`propagate` reports their reaction,
       which sums to the horizontal applied load: zero under gravity and vertical point forces);
    5. repeat from 1.

    Every placed grain rests only on grains placed before it, so the graph is acyclic by construction, and a
    grain deviates from ``lowest`` only if it was placed in steps 2-4. The search is complete: a grain that
    can be placed stays placeable as more grains are placed, so if at some point no grain left can be
    placed, no acyclic support graph with these boundaries exists at all (``LoopError``). This is what
    happens on LAMMPS packs (frictionless, kappa 1e4): the deposition stalls after the bottom row and a few
    grains, because a grain of a marginally rigid pack (``Z ~ 2d``) often has fewer than ``d`` contacts with
    the grains below it (it leans on a neighbour that leans back). Such packs are not sequential: their
    forces couple grains both ways and need a sparse solve (:func:`solve_forces`). Each round costs
    ``O(N)``; the number of rounds is the number of repairs that cannot run in parallel.

    Parameters
    ----------
    network : ContactNetwork
    independence : float
        Directions with ``|det| <= independence`` count as dependent (as for ``"lowest"``).
    strict : bool
        If false, a stall returns the partial graph (grains left keep their ``lowest`` supporters and get
        ``order = -2``) instead of raising; ``report["unsupported"]`` counts them.

    Returns
    -------
    support : Support
        Rule ``"lowest-acyclic"``, ``order`` a topological order (supporters first).
    report : dict
        ``loops_in_lowest`` and ``on_loops_in_lowest`` (loops of the pure rule and grains on them),
        ``deviated`` (grains whose supporters differ from the pure rule), ``fraction_deviated`` (of the free
        grains), ``upward`` (deviated grains now resting on a contact above their centre), ``anchors``
        (``[row, axis]`` of the virtual floor supports), ``rounds``, ``unsupported`` (free grains not placed:
        rattlers and what rests on them, as for ``"lowest"``, or with ``strict=False`` the grains left at a
        stall; :func:`propagate` refuses them) and ``fraction_placed``.

    Raises
    ------
    LoopError
        (``strict`` only) No acyclic support graph exists for the grains left (e.g. the arch of two grains
        each resting on one fixed grain and on the other: a soft mode). One loop is named in the message.
    """
    N, d = network.n_grains, network.dim
    y = network.positions[:, network.vertical]
    C = _Contacts(network)
    free = ~network.fixed
    frows = np.nonzero(free)[0]
    E0 = np.full((N, d), -1, np.int64)
    E0[frows] = _lowest_choice(network, C, frows, np.zeros(len(C.g), bool), independence)
    E = E0.copy()
    complete = np.all(E0 >= 0, axis=1)
    # pure-rule edges: grain -> free supporter
    tgt0 = np.where(E0 >= 0, C.other[np.maximum(E0, 0)], -1)
    src, slot = np.nonzero(tgt0 >= 0)
    dst = tgt0[src, slot]
    Gr = sp.csr_matrix((np.ones(len(src)), (src, dst)), shape=(N, N))
    ncomp, lab = connected_components(Gr, directed=True, connection="strong")
    size = np.bincount(lab, minlength=ncomp)
    report = {"loops_in_lowest": int((size > 1).sum()), "on_loops_in_lowest": int((size[lab[frows]] > 1).sum())}
    o = np.argsort(dst, kind="stable")
    rev_ptr = np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=N))])
    rev = src[o]
    placed = ~free
    pending = (tgt0 >= 0).sum(axis=1)
    front = np.nonzero(free & complete & (pending == 0))[0]
    rounds = 0
    anchors = []
    v = network.vertical
    floor_e = (C.kind == 1) & (np.abs(C.nout[:, v]) > 0.5)     # contacts with a floor-like wall
    on_floor = np.zeros(N, bool)
    on_floor[C.g[floor_e]] = True
    horiz = [k for k in range(d) if k != v]
    while True:
        # 1. Kahn on the pure rule from the current frontier
        while len(front):
            placed[front] = True
            lens = rev_ptr[front + 1] - rev_ptr[front]
            ch = rev[np.repeat(rev_ptr[front], lens) + _ragged_arange(lens)]
            np.subtract.at(pending, ch, 1)
            cand = np.unique(ch)
            front = cand[(pending[cand] == 0) & ~placed[cand] & complete[cand]]
        left = free & ~placed
        if not left.any():
            break
        # 2. loops of the unplaced grains whose outside supporters are all placed
        e = left[src] & left[dst]
        nc, lb = connected_components(sp.csr_matrix((np.ones(int(e.sum())), (src[e], dst[e])), shape=(N, N)),
                                      directed=True, connection="strong")
        sz = np.bincount(lb[left], minlength=nc)
        out = np.zeros(nc, bool)          # has an edge to another unplaced component, or an incomplete grain
        cross = e & (lb[src] != lb[dst])
        out[lb[src[cross]]] = True
        out[lb[np.nonzero(left & ~complete)[0]]] = True
        ready = left & (sz[lb] > 1) & ~out[lb]
        banned = (C.other >= 0) & ~placed[np.maximum(C.other, 0)]        # only placed grains may support
        rows = np.nonzero(ready)[0]
        ch = _lowest_choice(network, C, rows, banned, independence)
        ok = np.all(ch >= 0, axis=1)
        if ok.any():
            r, c = rows[ok], ch[ok]
            pick = np.lexsort((r, y[r], lb[r]))        # per loop: the lowest centre first
            first = pick[np.r_[True, lb[r][pick][1:] != lb[r][pick][:-1]]]
        else:
            # 3. no loop can be broken from below (e.g. two grains side by side on a flat floor, each on the
            # floor and the other): place a grain above it first, on d contacts with placed grains, so that
            # the loop can lean on it. Any grain that can be placed is placed eventually, so if none can the
            # remaining grains admit no acyclic support at all.
            rows = np.nonzero(left & complete)[0]
            ch = _lowest_choice(network, C, rows, banned, independence)
            ok = np.all(ch >= 0, axis=1)
            cand = np.nonzero(left & on_floor)[0]
            if not ok.any() and len(cand):
                # 4. nothing can be placed: a frictionless flat floor cannot hold the bottom row sideways (with
                # periodic sides the whole pack slides). Let the floor grip one grain: the lowest floor grain
                # of a stuck loop (else the lowest unplaced floor grain) rests on the floor and on d - 1
                # virtual horizontal supports ("anchors"), as if the floor were rough under that grain.
                pick = cand[ready[cand]] if ready[cand].any() else cand
                a = int(pick[np.argmin(y[pick])])
                E[a] = -1
                E[a, 0] = C.start[a] + np.nonzero(floor_e[C.start[a]:C.start[a] + C.cnt[a]])[0][0]
                anchors += [(a, 1 + q, int(ax)) for q, ax in enumerate(horiz)]
                complete[a] = True
                front = np.array([a])
                rounds += 1
                continue
            if not ok.any():
                loopy = left & (sz[lb] > 1)
                if not loopy.any() or not strict:
                    break                  # rattlers and what rests on them, or a partial graph was asked for
                loop = np.nonzero(lb == lb[np.nonzero(loopy)[0][0]])[0]
                raise LoopError(f"lowest-acyclic: no acyclic choice of d={d} independent supporters exists for the "
                                f"{int(left.sum())} grains left of {len(frows)} ({len(np.unique(lb[loopy]))} loops, "
                                f"{len(anchors) // max(d - 1, 1)} floor grains gripped; none of the grains left has "
                                f"d contacts with placed ones), e.g. the loop of rows {loop.tolist()} (ids "
                                f"{network.ids[loop].tolist()}). The pack is not sequential: use solve_forces, or "
                                "lowest_acyclic(strict=False) for the partial graph")
            r, c = rows[ok], ch[ok]
            can = np.zeros(N, bool)
            can[r] = True
            pos = -np.ones(N, np.int64)
            pos[r] = np.arange(len(r))
            # prefer, for each stuck loop, its lowest placeable neighbour; else the lowest placeable grain
            lr = np.nonzero(ready)[0]
            lens = C.cnt[lr]
            ent = np.repeat(C.start[lr], lens) + _ragged_arange(lens)
            nb = C.other[ent]
            lab_e = np.repeat(lb[lr], lens)
            m = (nb >= 0) & can[np.maximum(nb, 0)]
            if m.any():
                nb, lab_e = nb[m], lab_e[m]
                pk = np.lexsort((nb, y[nb], lab_e))
                nb = np.unique(nb[pk[np.r_[True, lab_e[pk][1:] != lab_e[pk][:-1]]]])
                first = pos[nb]
            else:
                first = np.array([np.lexsort((r, y[r]))[0]])
        E[r[first]] = c[first]
        front = r[first]
        rounds += 1
    dev = (np.sort(E, axis=1) != np.sort(E0, axis=1)).any(axis=1) & free
    up = dev & np.any((E >= 0) & (C.nout[np.maximum(E, 0), network.vertical] > 0), axis=1)
    sup = _support_from_entries(network, C, E, "lowest-acyclic", anchors)
    report.update({"anchors": [[r, ax] for r, _, ax in anchors], "deviated": int(dev.sum()), "fraction_deviated": float(dev.sum() / len(frows)) if len(frows) else 0.0,
                   "upward": int(up.sum()), "rounds": rounds, "unsupported": int((free & ~placed).sum()),
                   "fraction_placed": float(placed[frows].mean()) if len(frows) else 1.0})
    return sup, report


def lowest_exclusive(network: ContactNetwork, independence: float = 1e-6):
    """The §6.1 ``lowest`` rule with every contact supporting at most one grain: a square, non-causal system.

    Where two side-by-side grains both count their shared contact among their ``d`` lowest (the 2-loops that
    put 15-25 % of the grains of LAMMPS packs on loops), the contact is given to the grain it holds up
    physically, the one with the higher centre; the lower grain, now one support short, takes the lowest
    contact nobody uses, or one a neighbour uses if that neighbour can in turn take another (an augmenting
    path, breadth first, lowest contacts first: grains low in the pack are served first). Under periodic sides on a flat frictionless floor
    (:func:`translation_modes`) the lowest grain on the floor is gripped by ``d - 1`` virtual horizontal
    supports (``kind == ANCHOR``) that take the horizontal load (zero under vertical loads).

    Every free grain then has ``d`` supports and every support column is distinct, so the balance equations
    restricted to them are square (``d M`` by ``d M``). Loops of three or more grains may remain, so the
    forces are not found top-down: :func:`support_solve` solves the square system by sparse LU. Unlike an
    acyclic graph (which LAMMPS packs do not admit, :func:`lowest_acyclic`), a force applied to a grain can
    reach grains above it through the remaining loops.

    Returns
    -------
    support : Support
        Rule ``"lowest-exclusive"``; ``order`` as for ``"lowest"`` (``-2`` on and above loops).
    report : dict
        ``shared_in_lowest`` (contacts chosen by both their grains), ``deviated`` and ``fraction_deviated``,
        ``augmenting_paths`` and ``longest_path`` (grains passing a support on), ``anchors``, ``failed``.

    Raises
    ------
    LoopError
        Some grain cannot get ``d`` supports of its own: the balance equations have a soft mode there.
    """
    N, d = network.n_grains, network.dim
    v = network.vertical
    y = network.positions[:, v]
    C = _Contacts(network)
    free = ~network.fixed
    frows = np.nonzero(free)[0]
    banned = np.zeros(len(C.g), bool)
    E = np.full((N, d), -1, np.int64)
    E[frows] = _lowest_choice(network, C, frows, banned, independence)
    E0 = E.copy()
    anchors = []
    modes = translation_modes(network)
    if modes:
        floor_e = (C.kind == 1) & (np.abs(C.nout[:, v]) > 0.5)
        cand = np.unique(C.g[floor_e])
        if len(cand) and len(modes) == d - 1:
            a = int(cand[np.argmin(y[cand])])
            E[a] = -1
            E[a, 0] = C.start[a] + np.nonzero(floor_e[C.start[a]:C.start[a] + C.cnt[a]])[0][0]
            anchors = [(a, 1 + q, int(ax)) for q, ax in enumerate(modes)]
    # exclusive assignment: owner[e] for the contact of entry e. A shared contact goes to the higher grain;
    # a grain short of supports then takes, by an augmenting path (breadth first, lowest contacts first),
    # a contact nobody uses, possibly passing one of its own on to a neighbour that needs one in turn.
    # Such an assignment with d per grain exists iff the pinned (d, 0) count holds, which for generic
    # positions is exactly when the square system is invertible (pinned Laman condition in 2D).
    nc = network.n_contacts
    owner = -np.ones(nc, np.int64)                     # grain that a grain-grain contact supports
    ent_of = -np.ones((nc, 2), np.int64)               # the entry of each end, by end (pairs order)
    gg = np.nonzero(C.kind == 0)[0]
    end = (network.pairs[C.idx[gg], 1] == C.g[gg]).astype(np.int64)
    ent_of[C.idx[gg], end] = gg
    rows_, slot_ = np.nonzero(E >= 0)
    ee = E[rows_, slot_]
    g0 = C.kind[ee] == 0
    rr, cc = rows_[g0], C.idx[ee[g0]]
    o = np.lexsort((y[rr], cc))                         # a shared contact: the higher grain comes last, wins
    owner[cc[o]] = rr[o]
    shared = np.bincount(cc, minlength=nc) > 1
    have = np.zeros(N, np.int64)
    np.add.at(have, rr, owner[cc] == rr)
    np.add.at(have, rows_[~g0], 1)
    for q, _s, _a in anchors:
        have[q] = d
    wall_used = np.zeros(len(C.g), bool)
    wall_used[ee[~g0]] = True
    rep = {"shared_in_lowest": int(shared.sum()), "augmenting_paths": 0, "longest_path": 0}
    short = np.nonzero(free & (have < d) & (C.cnt >= d))[0]
    failed = []
    for g in short[np.argsort(y[short], kind="stable")]:
        while have[g] < d:
            # BFS over grains; parent[h] = (grain that takes h's contact, that contact)
            parent = {int(g): (-1, -1)}
            queue = [int(g)]
            found = None
            qi = 0
            while qi < len(queue) and found is None:
                h = queue[qi]
                qi += 1
                for e in range(C.start[h], C.start[h] + C.cnt[h]):
                    if C.kind[e] == 1:
                        if not wall_used[e]:
                            found = (h, e)
                            break
                        continue
                    c = C.idx[e]
                    w = owner[c]
                    if w == h:
                        continue
                    if w < 0:
                        found = (h, e)
                        break
                    if w not in parent and not network.fixed[w]:
                        parent[w] = (h, c)
                        queue.append(w)
            if found is None:
                failed.append(int(g))
                break
            h, e = found
            if C.kind[e] == 1:
                wall_used[e] = True
            else:
                owner[C.idx[e]] = h
            length = 1
            while h != g:                       # h got a new support; it gives its contact c to its parent
                p_, c = parent[h]
                owner[c] = p_
                h = p_
                length += 1
            have[g] += 1
            rep["augmenting_paths"] += 1
            rep["longest_path"] = max(rep["longest_path"], length)
    # supports of each grain: its owned contacts and used walls, lowest first
    mine = np.zeros(len(C.g), bool)
    mine[gg] = owner[C.idx[gg]] == C.g[gg]
    mine |= wall_used
    for q, _s, _a in anchors:
        mine[C.start[q]:C.start[q] + C.cnt[q]] = False
        mine[E[q, 0]] = True
    sel = np.nonzero(mine)[0]                            # sorted by grain, then height
    rank = np.arange(len(sel)) - np.searchsorted(C.g[sel], C.g[sel])
    E = np.full((N, d), -1, np.int64)
    k = rank < d
    E[C.g[sel][k], rank[k]] = sel[k]
    rep["failed"] = len(failed)
    if failed:
        r = np.array(failed[:5])
        raise LoopError(f"lowest-exclusive: {len(failed)} grain(s) cannot get d={d} supports of their own (e.g. rows "
                        f"{r.tolist()}, ids {network.ids[r].tolist()}): the pack has a soft mode there; remove "
                        "rattlers and soft clusters (network.filter) or use solve_forces")
    dev = (np.sort(E, axis=1) != np.sort(E0, axis=1)).any(axis=1) & free
    rep.update({"deviated": int(dev.sum()), "fraction_deviated": float(dev.sum() / len(frows)) if len(frows) else 0.0,
                "anchors": [[r, ax] for r, _, ax in anchors]})
    return _support_from_entries(network, C, E, "lowest-exclusive", anchors), rep


class _SquarePlan:
    """The balance equations of the free grains restricted to their support columns, factorised once."""

    def __init__(self, network, support):
        N, d = network.n_grains, network.dim
        free = ~network.fixed
        rows = np.nonzero(free)[0]
        if np.any(support.kind[rows] < 0):
            bad = rows[np.any(support.kind[rows] < 0, axis=1)][:5]
            raise InputError(f"free grains without d={d} supporters (e.g. rows {bad.tolist()}): remove rattlers "
                             "(network.filter) before solving on a support graph")
        tgt, nout = _support_edges(network, support)
        fidx = -np.ones(N, np.int64)
        fidx[rows] = np.arange(len(rows))
        col = np.arange(len(rows) * d).reshape(-1, d)
        # column (a, k): force f on a's k-th support. a gets -f nout, a free supporter s gets +f nout
        r_a = (fidx[rows][:, None, None] * d + np.arange(d)[None, None, :]).repeat(d, axis=1)
        v_a = -nout[rows]
        c_a = np.repeat(col[:, :, None], d, axis=2)
        s = tgt[rows]
        ok = s >= 0
        r_s = (fidx[np.maximum(s, 0)][:, :, None] * d + np.arange(d))[ok]
        A = sp.csc_matrix((np.concatenate([v_a.ravel(), nout[rows][ok].ravel()]),
                           (np.concatenate([r_a.ravel(), r_s.ravel()]),
                            np.concatenate([c_a.ravel(), c_a[ok].ravel()]))), shape=(len(rows) * d,) * 2)
        # a contact chosen by both its grains appears as two equal-and-opposite... columns: singular
        try:
            self.lu = spla.splu(A)
        except RuntimeError:
            raise LoopError("the support graph's balance equations are singular (a contact supports both its "
                            "grains, or a loop has a soft mode); use rule 'lowest-exclusive' or solve_forces") from None
        u = np.abs(self.lu.U.diagonal())
        if u.min() <= 1e-13 * u.max():
            raise LoopError(f"the support graph's balance equations are numerically singular (pivot ratio "
                            f"{u.min() / u.max():.2g}); use solve_forces")
        self.A, self.rows, self.kind, self.index = A, rows, support.kind, support.index
        self.aslot = np.nonzero(support.kind[rows].ravel() == ANCHOR)[0]
        B = np.transpose(nout[rows], (0, 2, 1))
        self.max_cond = float(np.linalg.cond(B).max()) if len(rows) else 1.0


def support_solve(network: ContactNetwork, support: Support, load=None, _plan=None) -> PropagateResult:
    """Forces carried by the support graph alone, by sparse LU of its square balance equations (§4, §6.1).

    Works on any support graph with ``d`` distinct supports per free grain, acyclic or not (e.g.
    :func:`lowest_exclusive`); on an acyclic graph it equals :func:`propagate` to round-off. Returns a
    :class:`PropagateResult` (``levels = -1``, ``F`` the force each grain passes to its supports).
    """
    plan = _plan if _plan is not None else _SquarePlan(network, support)
    d = network.dim
    L = np.ascontiguousarray(_load(network, load), dtype=float)
    rows = plan.rows
    f = plan.lu.solve(-L[rows].ravel()).reshape(-1, d)
    fsup = np.zeros((network.n_grains, d))
    fsup[rows] = f
    fn = np.zeros(network.n_contacts)
    fw = np.zeros(network.n_walls)
    anchor = np.zeros(d)
    k, ix = plan.kind[rows], plan.index[rows]
    fn[ix[k == 0]] = f[k == 0]
    fw[ix[k == 1]] = f[k == 1]
    np.add.at(anchor, ix[k == ANCHOR], f[k == ANCHOR])
    _, nout = _support_edges(network, Support(np.zeros(network.n_grains, np.int64), plan.kind, plan.index))
    F = np.einsum("ak,akc->ac", fsup, nout)
    tot = float(np.abs(L[rows]).sum()) or 1.0
    amp = float(max(np.abs(fn).max(initial=0), np.abs(fw).max(initial=0)) / tot)
    res = _residual_normal(network, fn, fw, L, plan, fsup)
    return PropagateResult(fn, fw, F, -1, plan.max_cond, amp, res, "sparse LU of the support system", anchor)


class LowestBasis:
    """An isostatic reference for packs with no acyclic support graph: the lowest basis of the contacts.

    The columns of the equilibrium matrix ``A`` (one per contact and wall contact, §2) are taken greedily in
    order of preference and kept when independent of those kept already (a greedy basis of the column
    matroid, which is the one of least total preference rank): first the supports of
    :func:`lowest_exclusive` (the §6.1 lowest rule with each contact supporting one grain), lowest contact
    point first, then every other contact by height. Under periodic sides on a flat frictionless floor a
    virtual horizontal support on the lowest floor grain comes last (it is taken only for the translation
    mode, and carries the horizontal load: zero under vertical loads). The kept ``d M`` columns form an
    invertible square system: the forces of the isostatic sub-pack, unique for every load, with the sum
    rule exact. On an acyclic pack the basis is the support graph's contacts and the forces equal
    :func:`propagate`'s; on a LAMMPS pack loops remain, so a force also reaches grains above its source.

    Greedy independence is read off the diagonal of a QR factorisation without pivoting of the reordered
    dense ``A`` (``|R_jj| <= tol |R|_max``: dependent), so the cost is ``O((d M)^3)``: fine to a few thousand
    grains. ``solve(load)`` then uses a sparse LU of the kept columns.

    Attributes
    ----------
    columns : (d M,) int64
        Kept columns of ``A`` (contacts first, in network order of ``equilibrium_matrix``, then walls; an
        anchor column is numbered ``n_normal + axis``).
    dropped_exclusive : int
        Supports of :func:`lowest_exclusive` that were dependent and replaced.
    report : dict
    """

    def __init__(self, network: ContactNetwork, tol: float = 1e-10, max_grains: int = 4000):
        if network.n_free > max_grains:
            raise InputError(f"LowestBasis: {network.n_free} free grains; the dense QR is limited to "
                             f"max_grains={max_grains} (raise it if you have the memory: (d M)^2 doubles)")
        d, v = network.dim, network.vertical
        E = equilibrium_matrix(network)
        A = E.A.tocsc()
        dM = A.shape[0]
        nc = len(E.contacts)
        # height of each column's contact point
        pc = network.positions[network.pairs[E.contacts, 0]] + \
            network.radii[network.pairs[E.contacts, 0], None] * network.normals[E.contacts]
        pw = network.positions[network.wall_grains] + network.radii[network.wall_grains, None] * network.wall_normals
        height = np.r_[pc[:, v], pw[:, v]]
        sup, rep = lowest_exclusive(network)
        # anchor columns: the virtual horizontal supports of lowest_exclusive (a wall of normal e_axis)
        ra, sa = np.nonzero(sup.kind == ANCHOR)
        extra = []
        for r, k in zip(ra, sa):
            col = np.zeros(dM)
            col[np.searchsorted(E.free_rows, r) * d + sup.index[r, k]] = -1.0
            extra.append(col)
        self.anchor_axes = [int(sup.index[r, k]) for r, k in zip(ra, sa)]
        A_all = sp.hstack([A] + ([sp.csc_matrix(np.array(extra).T)] if extra else [])).tocsc()
        ncol = A_all.shape[1]
        key = np.r_[height, np.full(len(extra), np.inf)]
        colof = -np.ones(network.n_contacts, np.int64)
        colof[E.contacts] = np.arange(nc)
        k0, k1 = sup.kind == 0, sup.kind == 1
        S = np.r_[colof[sup.index[k0]], nc + sup.index[k1], A.shape[1] + np.arange(len(extra))].astype(np.int64)
        if len(S) != dM or np.any(S < 0):
            raise InputError(f"LowestBasis: lowest_exclusive gave {len(S)} supports for d M = {dM} equations: "
                             "remove rattlers (grains with fewer than d contacts) first")
        inS = np.zeros(ncol, bool)
        inS[S] = True
        Ad = A_all.toarray()
        norms = np.linalg.norm(Ad, axis=0)
        swaps = 0
        for _ in range(50):
            # exchange steps of the column matroid: while the square system has a null vector z (A_S z = 0)
            # drop the highest of the columns it involves, and take the lowest outside column with a
            # component on the left null vector u (so it restores the rank)
            cols = np.nonzero(inS)[0]
            U_, sv, Vt = np.linalg.svd(Ad[:, cols])
            if sv[-1] > tol * sv[0]:
                break
            z, u = Vt[-1], U_[:, -1]
            inv = np.abs(z) > 1e-8 * np.abs(z).max()
            out = cols[inv][np.argmax(key[cols[inv]])]
            proj = np.abs(u @ Ad) > 1e-8 * np.maximum(norms, 1e-300)
            cand = np.nonzero(proj & ~inS)[0]
            if not len(cand):
                raise UnderdeterminedError("LowestBasis: the contacts do not span the balance equations (a soft "
                                           "mode other than sliding): remove rattlers first")
            inS[out] = False
            inS[cand[np.argmin(key[cand])]] = True
            swaps += 1
        else:
            raise UnderdeterminedError("LowestBasis: no invertible basis found after 50 exchanges")
        cols = np.nonzero(inS)[0]
        pref = np.zeros(ncol)
        pref[S] = 0
        self.network, self.E, self.columns, self.n_extra = network, E, cols, len(extra)
        self.lu = spla.splu(A_all[:, cols].tocsc())
        self.support = sup
        self.dropped_exclusive = swaps
        self.report = {"columns": int(ncol), "kept": int(len(cols)), "redundant": int(ncol - len(cols)),
                       "swaps": swaps, "condition": float(sv[0] / sv[-1]),
                       **{f"exclusive_{k}": v for k, v in rep.items()}}

    def solve(self, load=None) -> PropagateResult:
        """Forces of the isostatic sub-pack under ``load`` (default the network's body forces)."""
        net, E, d = self.network, self.E, self.network.dim
        L = _load(net, load)
        x = np.zeros(E.A.shape[1] + self.n_extra)
        x[self.columns] = self.lu.solve(-L[E.free_rows].ravel())
        nc = len(E.contacts)
        fn = np.zeros(net.n_contacts)
        fn[E.contacts] = x[:nc]
        fw = x[nc:nc + E.n_walls].copy()
        anchor = np.zeros(d)
        for q, ax in enumerate(self.anchor_axes):
            anchor[ax] += x[E.A.shape[1] + q]
        res = _residual_normal(net, fn, fw, L)
        rows = E.free_rows
        tot = float(np.abs(L[rows]).sum()) or 1.0
        amp = float(max(np.abs(fn).max(initial=0), np.abs(fw).max(initial=0)) / tot)
        # the residual leaves the anchor out: under a horizontal load it shows the anchor's reaction
        return PropagateResult(fn, fw, np.zeros((net.n_grains, d)), -1, float("nan"), amp, res, "lowest basis (sparse LU)",
                               anchor)


def _independent(B, eps):
    s = np.linalg.svd(B, compute_uv=False)
    return s[-1] > eps


def _validate_support(network, sup):
    N, d = network.n_grains, network.dim
    if sup.kind.shape != (N, d):
        raise InputError(f"support.kind.shape={sup.kind.shape}; expected shape = ({N}, {d})")
    k0 = sup.kind == 0
    k1 = sup.kind == 1
    if np.any(sup.index[k0] >= network.n_contacts) or np.any(sup.index[k1] >= network.n_walls) or \
            np.any(sup.index[k0 | k1] < 0):
        raise InputError("support.index out of range of /contacts or /walls")
    rows = np.nonzero(k0)[0]
    c = sup.index[k0]
    if not np.all((network.pairs[c, 0] == rows) | (network.pairs[c, 1] == rows)):
        bad = rows[~((network.pairs[c, 0] == rows) | (network.pairs[c, 1] == rows))][0]
        raise InputError(f"support of row {bad} names a contact that does not touch it")
    rows = np.nonzero(k1)[0]
    if not np.all(network.wall_grains[sup.index[k1]] == rows):
        raise InputError("support names a wall contact of another grain")
    ka = sup.kind == ANCHOR
    if np.any((sup.index[ka] < 0) | (sup.index[ka] >= d) | (sup.index[ka] == network.vertical)):
        raise InputError("a virtual (anchor) support must name a horizontal axis")


def _support_edges(network, sup):
    """Supported-grain -> supporting-free-grain edges (rows), with slot and outward normals (N, d, d)."""
    d = network.dim
    N = network.n_grains
    nout = np.zeros((N, d, d))
    k0 = sup.kind == 0
    k1 = sup.kind == 1
    rows0, slot0 = np.nonzero(k0)
    c = sup.index[rows0, slot0]
    s = np.where(network.pairs[c, 0] == rows0, 1.0, -1.0)
    nout[rows0, slot0] = network.normals[c] * s[:, None]
    rows1, slot1 = np.nonzero(k1)
    nout[rows1, slot1] = network.wall_normals[sup.index[rows1, slot1]]
    rows2, slot2 = np.nonzero(sup.kind == ANCHOR)      # virtual support along a horizontal axis
    nout[rows2, slot2, sup.index[rows2, slot2]] = 1.0
    tgt = sup.supporters(network)
    tgt = np.where((tgt >= 0) & ~network.fixed[np.maximum(tgt, 0)], tgt, -1)
    return tgt, nout


def support_levels(network: ContactNetwork, support: Support) -> dict:
    """Depth of every grain in the support graph: ``level = 1 + max(level of its free supporters)``.

    Fixed grains have level 0, grains resting only on the boundary level 1. Grains on loops, and every
    grain that rests on a loop, get level ``-1``. Computed frontier by frontier (Kahn's algorithm), linear in
    the number of grains.

    Returns
    -------
    dict with ``level`` (N,) int64, ``targets`` (N, d) free-supporter rows or -1, ``stuck`` (rows with -1)
    """
    N = network.n_grains
    tgt, _ = _support_edges(network, support)
    free = ~network.fixed
    missing = free & np.any(support.kind < 0, axis=1)
    # pending[r]: free supporters of r not yet processed
    pending = (tgt >= 0).sum(axis=1)
    # reverse adjacency: supporter -> supported (CSR)
    src, slot = np.nonzero(tgt >= 0)
    dst = tgt[src, slot]
    o = np.argsort(dst, kind="stable")
    rev_ptr = np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=N))])
    rev = src[o]
    level = np.full(N, -1, np.int64)
    level[~free] = 0
    front = np.nonzero(free & (pending == 0) & ~missing)[0]
    lv = 1
    pending = pending.copy()
    blocked = missing.copy()
    while len(front):
        level[front] = lv
        # children of the frontier
        lens = rev_ptr[front + 1] - rev_ptr[front]
        if lens.sum() == 0:
            break
        ch = rev[np.repeat(rev_ptr[front], lens) + _ragged_arange(lens)]
        np.subtract.at(pending, ch, 1)
        cand = np.unique(ch)
        front = cand[(pending[cand] == 0) & ~blocked[cand]]
        lv += 1
    stuck = np.nonzero(free & (level < 0))[0]
    return {"level": level, "targets": tgt, "stuck": stuck, "missing": np.nonzero(missing)[0]}


def _ragged_arange(lens):
    """Concatenation of ``arange(l)`` for each ``l`` in ``lens``."""
    if len(lens) == 0:
        return np.zeros(0, np.int64)
    tot = int(lens.sum())
    ends = np.cumsum(lens)
    return np.arange(tot) - np.repeat(ends - lens, lens)


def _find_cycle(network, tgt, stuck):
    """One closed loop among the ``stuck`` grains: follow free supporters that are themselves stuck."""
    st = np.zeros(network.n_grains, bool)
    st[stuck] = True
    start = int(stuck[0])
    seen = {}
    r = start
    path = []
    while r not in seen:
        seen[r] = len(path)
        path.append(r)
        nxt = [int(q) for q in tgt[r] if q >= 0 and st[q]]
        if not nxt:
            return []
        r = nxt[0]
    return path[seen[r]:]


def loop_statistics(network: ContactNetwork, support: Support) -> dict:
    """Loops of the support graph and how far support paths rise (paper §6.1's ~1% estimate).

    Returns
    -------
    dict
        ``grains``; ``on_loops`` and ``fraction_on_loops`` (grains in strongly connected components of more
        than one grain); ``loops`` (number of such components) and ``loop_sizes`` (their size distribution as
        ``{size: count}``); ``resting_on_loops`` (grains whose support paths reach a loop); ``example_loop``
        (rows of one loop); ``max_rise``, ``mean_rise`` and ``fraction_rise_ge_1``: the largest height a support
        path starting at a grain reaches above that grain, in mean diameters; ``mean_step`` and ``rms_step``:
        the drop ``y_a - y_supporter_contact_centre`` per support step (diameters).
    """
    N = network.n_grains
    d0 = network.mean_diameter
    v = network.vertical
    tgt, _ = _support_edges(network, support)
    free = ~network.fixed
    src, slot = np.nonzero(tgt >= 0)
    dst = tgt[src, slot]
    Gr = sp.csr_matrix((np.ones(len(src)), (src, dst)), shape=(N, N))
    ncomp, lab = connected_components(Gr, directed=True, connection="strong")
    size = np.bincount(lab, minlength=ncomp)
    on = free & (size[lab] > 1)
    sizes, nsz = np.unique(size[size > 1], return_counts=True)
    lev = support_levels(network, support)
    y = network.positions[:, v]
    # rise on the condensation DAG: top(C) = max(max y in C, top of the components C rests on)
    ctop = np.full(ncomp, -np.inf)
    np.maximum.at(ctop, lab, y)
    csrc, cdst = lab[src], lab[dst]
    e = csrc != cdst
    csrc, cdst = csrc[e], cdst[e]
    # process components from the boundary up: Kahn on the component graph
    pend = np.bincount(csrc, minlength=ncomp)
    o = np.argsort(cdst, kind="stable")
    ptr = np.concatenate([[0], np.cumsum(np.bincount(cdst, minlength=ncomp))])
    rev = csrc[o]
    front = np.nonzero(pend == 0)[0]
    while len(front):
        lens = ptr[front + 1] - ptr[front]
        if lens.sum() == 0:
            break
        par = np.repeat(front, lens)
        ch = rev[np.repeat(ptr[front], lens) + _ragged_arange(lens)]
        np.maximum.at(ctop, ch, ctop[par])
        np.subtract.at(pend, ch, 1)
        cand = np.unique(ch)
        front = cand[pend[cand] == 0]
    rise = (ctop[lab] - y)[free] / d0
    # step statistics: drop from each grain to the point where its supporting contact touches
    g, kind, idx, nout, other, point = _grain_contacts(network)
    has = support.kind >= 0
    rows, sl = np.nonzero(has & free[:, None])
    _, nout_all = _support_edges(network, support)
    cp = network.positions[rows] + network.radii[rows, None] * nout_all[rows, sl]
    step = (y[rows] - cp[:, v]) * 2 / d0    # centre-to-centre drop for equal grains, in diameters
    loop = _find_cycle(network, lev["targets"], lev["stuck"]) if len(lev["stuck"]) else []
    M = int(free.sum())
    return {"grains": M, "on_loops": int(on.sum()), "fraction_on_loops": float(on.sum() / M) if M else 0.0,
            "loops": int((size > 1).sum()), "loop_sizes": {int(s): int(c) for s, c in zip(sizes, nsz)},
            "resting_on_loops": int(len(lev["stuck"]) - on.sum()), "example_loop": [int(q) for q in loop],
            "max_rise": float(rise.max()) if M else 0.0, "mean_rise": float(rise.mean()) if M else 0.0,
            "fraction_rise_ge_1": float((rise >= 1).mean()) if M else 0.0,
            "mean_step": float(step.mean()) if len(step) else 0.0,
            "rms_step": float(np.sqrt((step**2).mean())) if len(step) else 0.0,
            "missing_supporters": int(len(lev["missing"]))}


# ============================================================================================= propagate
@dataclass(frozen=True, eq=False)
class PropagateResult:
    """Forces from the §4 unidirectional solve.

    Attributes
    ----------
    normal_forces (Nc,), wall_normal_forces (Nw,)
        Zero on contacts that are not in the support graph.
    F : (N, d)
        ``F_a``: the force each grain passes down (its load plus what the grains it supports push on it).
    levels : int
        Depth of the support graph.
    max_local_cond : float
        Largest condition number of a grain's ``d x d`` matrix of supporting directions.
    amplification : float
        ``max |f| / sum |load|``: above 1 the forces exceed the total load (sign alternation, growth with
        depth); rounding errors grow by the same factor.
    residual_mg : float
        Largest per-grain balance residual over the mean weight.
    anchor_force : (d,) float
        Total force the pack puts on the virtual floor supports of :func:`lowest_acyclic` (zero without
        them; the horizontal applied load with them, so zero under gravity and vertical point forces).
    """

    normal_forces: np.ndarray
    wall_normal_forces: np.ndarray
    F: np.ndarray
    levels: int
    max_local_cond: float
    amplification: float
    residual_mg: float
    method: str
    anchor_force: np.ndarray | None = None

    @property
    def tensile(self):
        return np.nonzero(self.normal_forces < 0)[0]

    def to_group(self, support_rule):
        f = np.concatenate([self.normal_forces, self.wall_normal_forces])
        return {"normal_force": self.normal_forces, "wall_normal_force": self.wall_normal_forces,
                "attrs": {"status": "isostatic", "method": f"propagate ({self.method})",
                          "residual_mg": float(self.residual_mg), "self_stress": 0, "soft_modes": 0,
                          "n_tensile": int((f < 0).sum()), "support_rule": support_rule}}


try:  # a compiled serial loop is ~10x faster than numpy level by level
    import numba

    @numba.njit(cache=True)
    def _prop_kernel(seq, tgt, nout, load, F, fsup):  # pragma: no cover - compiled
        d = nout.shape[1]
        for q in range(len(seq)):
            a = seq[q]
            for k in range(d):
                F[a, k] += load[a, k]
            # solve sum_k f_k nout[a, k, :] = F[a]: columns are the directions (dual basis, §4)
            if d == 2:
                a00 = nout[a, 0, 0]; a01 = nout[a, 1, 0]
                a10 = nout[a, 0, 1]; a11 = nout[a, 1, 1]
                det = a00 * a11 - a01 * a10
                f0 = (F[a, 0] * a11 - a01 * F[a, 1]) / det
                f1 = (a00 * F[a, 1] - a10 * F[a, 0]) / det
                fsup[a, 0] = f0
                fsup[a, 1] = f1
            else:
                m = np.empty((3, 3))
                for r in range(3):
                    for c in range(3):
                        m[r, c] = nout[a, c, r]
                det = (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
                       - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
                       + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))
                for c in range(3):
                    mc = m.copy()
                    for r in range(3):
                        mc[r, c] = F[a, r]
                    dc = (mc[0, 0] * (mc[1, 1] * mc[2, 2] - mc[1, 2] * mc[2, 1])
                          - mc[0, 1] * (mc[1, 0] * mc[2, 2] - mc[1, 2] * mc[2, 0])
                          + mc[0, 2] * (mc[1, 0] * mc[2, 1] - mc[1, 1] * mc[2, 0]))
                    fsup[a, c] = dc / det
            for k in range(d):
                g = tgt[a, k]
                if g >= 0:
                    for c in range(d):
                        F[g, c] += fsup[a, k] * nout[a, k, c]
    @numba.njit(cache=True)
    def _post_kernel(rows, kind, index, fsup, load, fn, fw, anchor):  # pragma: no cover - compiled
        """Scatter the supporting forces onto contacts / walls / anchors; return sum |load| over rows."""
        d = fsup.shape[1]
        tot = 0.0
        for q in range(len(rows)):
            a = rows[q]
            for k in range(d):
                tot += abs(load[a, k])
                kk = kind[a, k]
                if kk == 0:
                    fn[index[a, k]] = fsup[a, k]
                elif kk == 1:
                    fw[index[a, k]] = fsup[a, k]
                elif kk == 2:
                    anchor[index[a, k]] += fsup[a, k]
        return tot

    @numba.njit(cache=True)
    def _residual_kernel(pairs, normals, fn, wall_grains, wall_normals, fw, load, fixed, kind, index, fsup,
                         weight):  # pragma: no cover - compiled
        """Largest per-grain |load + normal contact forces + anchor reactions| over the mean weight."""
        N, d = load.shape
        F = load.copy()
        for c in range(len(fn)):
            i = pairs[c, 0]
            j = pairs[c, 1]
            for k in range(d):
                t = fn[c] * normals[c, k]
                F[j, k] += t
                F[i, k] -= t
        for w in range(len(fw)):
            g = wall_grains[w]
            for k in range(d):
                F[g, k] -= fw[w] * wall_normals[w, k]
        big = 0.0
        for a in range(N):
            if fixed[a]:
                continue
            for k in range(d):
                if kind[a, k] == 2:
                    F[a, index[a, k]] -= fsup[a, k]
            r = 0.0
            for k in range(d):
                r += F[a, k] * F[a, k]
            if r > big:
                big = r
        return np.sqrt(big) / weight if N else 0.0

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


class _Plan:
    """Everything :func:`propagate` needs from (network, support), computed once and reusable."""

    def __init__(self, network, support):
        d = network.dim
        lev = support_levels(network, support)
        if len(lev["missing"]):
            r = lev["missing"][:5]
            raise InputError(f"{len(lev['missing'])} free grain(s) have fewer than d={d} supporters (e.g. rows "
                             f"{r.tolist()}, ids {network.ids[r].tolist()}): rattlers cannot pass force down; "
                             "remove them (network.filter) before propagating")
        if len(lev["stuck"]):
            loop = _find_cycle(network, lev["targets"], lev["stuck"])
            ids = network.ids[loop].tolist() if loop else []
            raise LoopError(f"the support graph has closed loops: {len(lev['stuck'])} grains are on or rest on a "
                            f"loop, e.g. rows {loop} (ids {ids}); the unidirectional solve needs an acyclic graph "
                            "(paper §6.1). Use solve_forces instead")
        self.level = lev["level"]
        self.tgt, self.nout = _support_edges(network, support)
        free = ~network.fixed
        rows = np.nonzero(free)[0]
        # process from the last supported (deepest level) to the first
        self.seq = rows[np.argsort(-self.level[rows], kind="stable")]
        self.levels = int(self.level.max()) if len(rows) else 0
        B = np.transpose(self.nout[rows], (0, 2, 1))
        self.max_cond = float(np.linalg.cond(B).max()) if len(rows) else 1.0
        self.kind = support.kind
        self.index = support.index
        self.rows = rows
        kk = support.kind[rows].ravel()
        ii = support.index[rows].ravel()
        self.cslot = np.nonzero(kk == 0)[0]
        self.cidx = ii[self.cslot]
        self.wslot = np.nonzero(kk == 1)[0]
        self.widx = ii[self.wslot]
        self.aslot = np.nonzero(kk == ANCHOR)[0]
        self.seq64 = self.seq.astype(np.int64)
        self.tgt64 = self.tgt.astype(np.int64)
        self.nout = np.ascontiguousarray(self.nout)


def propagate(network: ContactNetwork, support: Support, load=None, method: str = "auto",
              residual: bool = True, _plan: _Plan | None = None) -> PropagateResult:
    """The unidirectional solve of paper §4: ``f_ag = <F_a | n_ag>_a``, from the last supported grain down.

    Parameters
    ----------
    network : ContactNetwork
    support : Support
        An acyclic support graph (sequential deposition, or :func:`support_graph` ``"lowest"``).
    load : (N, d) array, optional
        Default ``network.body_forces``.
    method : {"auto", "numba", "numpy"}
        ``numba``: a compiled serial loop in processing order. ``numpy``: level by level, grains of one
        level solved together with a batched ``d x d`` ``numpy.linalg.solve``.

    Returns
    -------
    PropagateResult

    Raises
    ------
    LoopError
        The support graph has a closed loop (named in the message).
    InputError
        A free grain has fewer than ``d`` supporters.

    Notes
    -----
    ``F_a = load_a + sum_{b supported by a} f_ba n_ba`` (§4); the supporting forces solve
    ``sum_g f_ag n_ag = F_a``, i.e. ``f_ag`` is the component of ``F_a`` on the dual basis of the
    ``n_ag`` (unit vectors from ``a`` towards its supporters). Cost ``O(M d^3)``.
    """
    plan = _plan if _plan is not None else _Plan(network, support)
    d = network.dim
    N = network.n_grains
    L = np.ascontiguousarray(_load(network, load), dtype=float)
    F = np.zeros((N, d))
    fsup = np.zeros((N, d))
    if method == "auto":
        method = "numba" if HAVE_NUMBA else "numpy"
    if method == "numba":
        if not HAVE_NUMBA:
            raise InputError("method='numba' needs numba installed (pip install numba); use method='numpy'")
        _prop_kernel(plan.seq64, plan.tgt64, plan.nout, np.ascontiguousarray(L), F, fsup)
    elif method == "numpy":
        lv = plan.level[plan.seq]
        cuts = np.nonzero(np.diff(lv))[0] + 1
        for grp in np.split(plan.seq, cuts):
            Fa = F[grp] + L[grp]
            F[grp] = Fa
            B = np.transpose(plan.nout[grp], (0, 2, 1))          # columns: supporting directions
            f = np.linalg.solve(B, Fa[:, :, None])[:, :, 0]
            fsup[grp] = f
            t = plan.tgt[grp]
            ok = t >= 0
            contrib = f[:, :, None] * plan.nout[grp]               # reaction pushed onto each supporter
            for c in range(d):
                F[:, c] += np.bincount(t[ok], weights=contrib[:, :, c][ok], minlength=N)
    else:
        raise InputError(f"method={method!r}; expected 'auto', 'numba' or 'numpy'")
    fn = np.zeros(network.n_contacts)
    fw = np.zeros(network.n_walls)
    anchor = np.zeros(d)
    rows = plan.rows
    if HAVE_NUMBA:
        # compiled scatter and residual: the numpy versions cost 3x the kernel at 1e6 grains
        tot = _post_kernel(plan.seq64, plan.kind, plan.index, fsup, L, fn, fw, anchor) or 1.0
    else:  # pragma: no cover
        fs = fsup[rows].ravel()
        fn[plan.cidx] = fs[plan.cslot]
        fw[plan.widx] = fs[plan.wslot]
        np.add.at(anchor, plan.index[rows].ravel()[plan.aslot], fs[plan.aslot])
        tot = float(np.abs(L[rows]).sum()) or 1.0
    amp = float(max(np.abs(fn).max(initial=0), np.abs(fw).max(initial=0)) / tot)
    if not residual:
        res = float("nan")
    elif HAVE_NUMBA:
        res = float(_residual_kernel(network.pairs, network.normals, fn, network.wall_grains, network.wall_normals,
                                     fw, L, network.fixed, plan.kind, plan.index, fsup, network.mean_weight))
    else:  # pragma: no cover
        res = _residual_normal(network, fn, fw, L, plan, fsup)
    return PropagateResult(fn, fw, F, plan.levels, plan.max_cond, amp, res, method, anchor)


def _residual_normal(network, fn, fw, L, plan=None, fsup=None):
    """Largest per-grain ``|load + normal contact forces|`` over the mean weight (signs of docs/conventions.md)."""
    N, d = network.n_grains, network.dim
    fc = fn[:, None] * network.normals
    F = np.array(L, float)
    if plan is not None and len(plan.aslot):
        ra, sa = np.nonzero(plan.kind == ANCHOR)
        np.add.at(F, (ra, plan.index[ra, sa]), -fsup[ra, sa])
    for k in range(d):
        F[:, k] += (np.bincount(network.pairs[:, 1], fc[:, k], N) - np.bincount(network.pairs[:, 0], fc[:, k], N)
                    - np.bincount(network.wall_grains, fw * network.wall_normals[:, k], N))
    r = np.linalg.norm(F, axis=1)
    r[network.fixed] = 0
    return float(r.max() / network.mean_weight) if N else 0.0


# ============================================================================================= green
def green_function(network: ContactNetwork, support: Support, source, force, _plan=None) -> PropagateResult:
    """Change of every contact and wall force when ``force`` is applied to grain ``source`` (paper §4).

    Parameters
    ----------
    support : Support or LowestBasis
        An acyclic support graph (propagated top-down), or a :class:`LowestBasis` built on ``network``
        (solved by sparse LU; for packs with no acyclic support graph, e.g. LAMMPS packs: the response is
        then not zero above the source).
    source : int or (k,) ints
        Row(s) of the grain(s) pushed.
    force : (d,) or (k, d) array

    Returns
    -------
    PropagateResult
        Linear in ``force``. Exactly zero on every contact not reachable downward from the source (nothing
        above the source changes). Sum rule: the boundary (walls and fixed grains) receives exactly ``force``.
    """
    src = np.atleast_1d(np.asarray(source, np.int64))
    f = np.atleast_2d(np.asarray(force, float))
    reference = support if isinstance(support, LowestBasis) else None
    if f.shape[1] != network.dim or len(f) not in (1, len(src)):
        raise InputError(f"force.shape={np.shape(force)}; expected ({network.dim},) or ({len(src)}, {network.dim})")
    if np.any((src < 0) | (src >= network.n_grains)) or np.any(network.fixed[src]):
        raise InputError("source must be rows of free grains")
    L = np.zeros((network.n_grains, network.dim))
    np.add.at(L, src, np.broadcast_to(f, (len(src), network.dim)))
    if reference is not None:
        return reference.solve(L)
    return propagate(network, support, L, _plan=_plan)


def boundary_forces(network: ContactNetwork, normal_forces, wall_normal_forces):
    """Forces the pack puts on its boundary: ``(points (K, d), forces (K, d))`` for wall and free-fixed contacts.

    A wall contact pushes the wall with ``+f n_w``; a contact between free ``i`` and fixed ``j`` pushes ``j``
    with ``+f n_c`` (and the opposite for fixed ``i``).
    """
    fi, fj = network.fixed[network.pairs[:, 0]], network.fixed[network.pairs[:, 1]]
    ci = np.nonzero(~fi & fj)[0]          # free i on fixed j
    cj = np.nonzero(fi & ~fj)[0]          # fixed i under free j
    g = np.concatenate([network.pairs[ci, 0], network.pairs[cj, 1], network.wall_grains])
    nout = np.concatenate([network.normals[ci], -network.normals[cj], network.wall_normals])
    f = np.concatenate([np.asarray(normal_forces)[ci], np.asarray(normal_forces)[cj], np.asarray(wall_normal_forces)])
    pts = network.positions[g] + network.radii[g][:, None] * nout
    return pts, f[:, None] * nout


def floor_profile(network: ContactNetwork, support: Support, sources, force=None, bins=None, *,
                  reference: "LowestBasis | None" = None):
    """Floor force profile against horizontal offset, averaged over sources (paper §4.2, §6.4).

    Parameters
    ----------
    sources : (k,) ints
        Rows of the grains pushed one at a time (e.g. all grains in a slab at one depth).
    force : (d,), optional
        Default one mean weight straight down.
    bins : array, optional
        Offset bin edges in mean diameters (default ``-H..H`` in steps of 1, ``H`` the pack height).
    reference : LowestBasis, optional
        Solve each source on this isostatic sub-pack instead of propagating on ``support`` (which may then
        be None): for packs with no acyclic support graph, e.g. LAMMPS packs.

    Returns
    -------
    dict
        ``centers`` (diameters), ``profile`` (mean downward boundary force per bin per unit applied force),
        ``stderr``, ``depth`` (mean source height above the lowest boundary point, diameters), ``sum_rule``
        (largest deviation of a source's total boundary force from the applied force, relative).
    """
    d, v = network.dim, network.vertical
    d0 = network.mean_diameter
    src = np.atleast_1d(np.asarray(sources, np.int64))
    if force is None:
        force = np.zeros(d)
        force[v] = -network.mean_weight
    force = np.asarray(force, float)
    plan = _Plan(network, support) if reference is None else None
    pts0, _ = boundary_forces(network, np.zeros(network.n_contacts), np.zeros(network.n_walls))
    base = pts0[:, v].min() if len(pts0) else network.box_lo[v]
    if bins is None:
        H = (network.positions[:, v].max() - base) / d0
        bins = np.arange(-np.ceil(H) - 0.5, np.ceil(H) + 1.0, 1.0)
    bins = np.asarray(bins, float)
    L = network.box_hi - network.box_lo
    profs = np.zeros((len(src), len(bins) - 1))
    dev = 0.0
    for s_i, s in enumerate(src):
        if reference is None:
            r = green_function(network, support, s, force, _plan=plan)
        else:
            Ls = np.zeros((network.n_grains, d))
            Ls[s] = force
            r = reference.solve(Ls)
        pts, fb = boundary_forces(network, r.normal_forces, r.wall_normal_forces)
        dev = max(dev, float(np.linalg.norm(fb.sum(axis=0) - force) / np.linalg.norm(force)))
        off = pts[:, :v] - network.positions[s, :v]
        off = off - network.periodic[:v] * L[:v] * np.round(off / L[:v])
        dist = off[:, 0] if d == 2 else np.linalg.norm(off, axis=1)
        down = -fb[:, v] / np.abs(force[v])
        profs[s_i] = np.histogram(dist / d0, bins=bins, weights=down)[0]
    return {"centers": 0.5 * (bins[1:] + bins[:-1]), "profile": profs.mean(axis=0),
            "stderr": profs.std(axis=0, ddof=1) / np.sqrt(len(src)) if len(src) > 1 else np.zeros(len(bins) - 1),
            "depth": float((network.positions[src, v].mean() - base) / d0), "sum_rule": dev,
            "sources": int(len(src))}


# ============================================================================================= subregions
def subregion_counts(network: ContactNetwork, radii, n_regions: int = 200, seed: int = 0, margin: float = 1.0):
    """Counting in random compact subregions (paper §2): ``N_0 = M' d - N_int`` against ``N_ext / 2``.

    Parameters
    ----------
    radii : sequence of float
        Region radii in mean diameters (discs in 2D, balls in 3D).
    n_regions : int
        Random regions per radius, centres uniform in the bulk (``network.bulk_mask(margin)``'s bounding box
        shrunk by the radius).
    seed : int

    Returns
    -------
    list of dict
        Per radius: ``r``, ``regions``, means of ``M'``, ``N_int``, ``N_ext``, ``N_0``, and mean and standard
        deviation of ``N_0 - N_ext / 2`` (zero on average for an isostatic pack, §2).
    """
    rng = np.random.default_rng(seed)
    d0 = network.mean_diameter
    d = network.dim
    bulk = network.bulk_mask(margin)
    if bulk.sum() < 2:
        raise InputError("subregion_counts: the pack has no bulk grains; use a larger pack or a smaller margin")
    lo = network.positions[bulk].min(axis=0)
    hi = network.positions[bulk].max(axis=0)
    free = ~network.fixed
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    Lb = network.box_hi - network.box_lo
    out = []
    for r in np.atleast_1d(radii):
        R = float(r) * d0
        a, b = lo + R, hi - R
        if np.any(b <= a):
            continue
        c = rng.uniform(a, b, size=(n_regions, d))
        rows = []
        for cc in c:
            dx = network.positions - cc
            dx = dx - network.periodic * Lb * np.round(dx / Lb)
            ins = free & (np.einsum("ij,ij->i", dx, dx) <= R * R)
            ii, jj = ins[pi], ins[pj]
            Mp = int(ins.sum())
            Nint = int((ii & jj).sum())
            Next = int((ii ^ jj).sum() + ins[network.wall_grains].sum())
            rows.append((Mp, Nint, Next, Mp * d - Nint))
        A = np.array(rows, float)
        x = A[:, 3] - A[:, 2] / 2
        out.append({"r": float(r), "regions": len(A), "M_prime": float(A[:, 0].mean()),
                    "N_int": float(A[:, 1].mean()), "N_ext": float(A[:, 2].mean()), "N_0": float(A[:, 3].mean()),
                    "N0_minus_half_Next_mean": float(x.mean()), "N0_minus_half_Next_std": float(x.std(ddof=1)),
                    "N0_minus_half_Next_stderr": float(x.std(ddof=1) / np.sqrt(len(x)))})
    return out


# ============================================================================================= comparison
def _weighted_quantile(x, w, q):
    o = np.argsort(x)
    cw = np.cumsum(w[o])
    return float(x[o][np.searchsorted(cw, q * cw[-1])]) if len(x) else float("nan")


def compare_forces(reference, candidate) -> dict:
    """Force-weighted relative difference of two force lists (e.g. LAMMPS's and the solver's).

    Parameters
    ----------
    reference, candidate : (K,) arrays
        Normal forces on the same contacts (and wall contacts); only contacts with ``reference > 0`` count.

    Returns
    -------
    dict
        ``median_rel`` and ``p95_rel``: quantiles of ``|candidate - reference| / reference`` weighted by
        ``reference`` (so that the contacts carrying the load dominate); ``mean_rel``:
        ``sum |candidate - reference| / sum reference``; ``contacts`` compared.
    """
    ref = np.asarray(reference, float)
    can = np.asarray(candidate, float)
    if ref.shape != can.shape:
        raise InputError(f"compare_forces: shapes differ ({ref.shape} vs {can.shape})")
    m = ref > 0
    r = np.abs(can[m] - ref[m]) / ref[m]
    return {"median_rel": _weighted_quantile(r, ref[m], 0.5), "p95_rel": _weighted_quantile(r, ref[m], 0.95),
            "mean_rel": float(np.abs(can[m] - ref[m]).sum() / ref[m].sum()) if m.any() else float("nan"),
            "contacts": int(m.sum())}
