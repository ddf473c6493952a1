"""The global solve ``A f = -load`` for contact forces from geometry alone (paper §2)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError, UnderdeterminedError
from ..network import ContactNetwork
from .matrix import _count_below, _gersh, equilibrium_matrix

__all__ = ["ForceSolution", "solve_forces", "STATUS"]

STATUS = {
    "isostatic": "unique forces: as many independent contact columns as balance equations, no soft mode the "
                 "load excites (solve_forces), or supports that are every contact column of the pack (a "
                 "solver on a support graph)",
    "hyperstatic": "self-stress states exist (N > rank): the minimum-norm forces, one of many balanced sets "
                   "(solve_forces)",
    "support-subsystem": "the pack has contact columns outside the support graph (they carry zero): the unique "
                         "forces of the isostatic sub-pack of the supports, one of many balanced sets of the "
                         "pack (propagate, support_solve, LowestBasis)",
}
"""Every ``status`` a force solver returns, with its meaning (in the manner of ``scipy.sparse.linalg.lsqr``'s
``istop`` table). Written to ``/solution`` attr ``status``."""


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
        A key of :data:`STATUS`: ``"isostatic"`` (unique forces) or ``"hyperstatic"`` (``self_stress``
        states; min-norm forces).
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

    def to_tree(self) -> dict:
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
    info = {"columns": int(N), "dM": int(dM)}
    x = None
    accept = atol_mg
    n_soft = lam = None
    if N == dM and weights is None:
        # square: LU of A itself is the exact solve, and copes with the near-singular A of deep frozen
        # sequential packs (forces growing exponentially with depth) far better than the normal equations.
        # A nonsingular square A has rank dM: no soft mode and no self-stress, so the inertia count (which
        # costs more than the solve) is needed only where this fails.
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
                n_soft, rank, n_ss = 0, dM, 0
        except RuntimeError:     # exactly singular
            x = None
    if x is None:
        G = (A @ A.T).tocsc()
        lam = max(_gersh(G), 1e-300)
        n_soft, _ = _count_below(G, tol**2 * lam)
        rank = dM - n_soft
        n_ss = N - rank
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
