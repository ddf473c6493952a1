"""Solvers on a support graph (paper §4, §6.1), sharing one finishing step and one result type.

* :func:`propagate`: the unidirectional solve of §4 on an acyclic graph, top-down, one compiled kernel
  (the plan, :class:`_Plan`, is compiled too: support edges, Kahn's topological order, levels);
* :func:`support_solve`: the square balance equations of any support graph with ``d`` distinct supports
  per grain (loops allowed), by sparse LU;
* :class:`LowestBasis`: the isostatic sub-pack of the greedy lowest basis of the contact columns.

Each returns a :class:`SupportSolution` (``PropagateResult`` is the same type) whose ``status`` is a key
of :data:`~nullstress.isostatic.global_solve.STATUS`, built by :func:`_finish` (scatter onto contacts,
amplification, balance residual).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError, LoopError, UnderdeterminedError
from ..network import ContactNetwork, Support, SupportKind
from .global_solve import STATUS, _load
from .graph import _find_cycle, _support_edges, support_levels
from .matrix import equilibrium_matrix
from .rules import lowest_exclusive

__all__ = ["SupportSolution", "PropagateResult", "propagate", "support_solve", "LowestBasis"]

# compile-time constants of the kernels (numba reads module globals as constants)
_NONE, _CONTACT, _WALL, _ANCHOR = (int(SupportKind.NONE), int(SupportKind.CONTACT), int(SupportKind.WALL),
                                   int(SupportKind.ANCHOR))


@dataclass(frozen=True, eq=False)
class SupportSolution:
    """Forces carried by a support graph (paper §4, §6.1), with how they were obtained.

    Attributes
    ----------
    normal_forces (Nc,), wall_normal_forces (Nw,)
        Zero on contacts that are not supports (for :class:`LowestBasis`: not in the basis).
    F : (N, d)
        ``F_a``: the force each grain passes down (its load plus what the grains it supports push on it);
        :func:`propagate` only (zero from the sparse solvers, which do not form it).
    levels : int
        Depth of the support graph (:func:`propagate`; ``-1`` from the sparse solvers).
    amplification : float
        ``max |f| / sum |load|``: above 1 the forces exceed the total load (sign alternation, growth with
        depth); rounding errors grow by the same factor.
    residual_mg : float
        Largest per-grain balance residual over the mean weight (anchor reactions included); NaN when
        the residual was not asked for.
    method : str
    anchor_force : (d,) float
        Total force the pack puts on the virtual horizontal supports (``SupportKind.ANCHOR``) of
        :func:`~nullstress.isostatic.lowest_acyclic` / ``lowest_exclusive`` (zero without them).
    status : str
        A key of ``STATUS``: ``"isostatic"`` when the supports are every contact column of the pack (the
        forces are the pack's own), ``"support-subsystem"`` when the pack has contacts outside them.
    redundant : int
        Contact columns of the pack (contacts with a free end, wall contacts) that carry no support.
    max_local_cond : float
        Largest condition number of a grain's ``d x d`` matrix of supporting directions (computed on
        first access; NaN for :class:`LowestBasis`).
    """

    normal_forces: np.ndarray
    wall_normal_forces: np.ndarray
    F: np.ndarray
    levels: int
    amplification: float
    residual_mg: float
    method: str
    anchor_force: np.ndarray | None = None
    status: str = "isostatic"
    redundant: int = 0
    _nout: np.ndarray | None = field(default=None, repr=False)
    _rows: np.ndarray | None = field(default=None, repr=False)

    @property
    def tensile(self):
        return np.nonzero(self.normal_forces < 0)[0]

    @property
    def n_tensile(self) -> int:
        return int((self.normal_forces < 0).sum() + (self.wall_normal_forces < 0).sum())

    @property
    def max_local_cond(self) -> float:
        if self._nout is None:
            return float("nan")
        if not len(self._rows):
            return 1.0
        nout = self._nout() if callable(self._nout) else self._nout
        return float(np.linalg.cond(np.transpose(nout[self._rows], (0, 2, 1))).max())

    @property
    def message(self) -> str:
        return STATUS[self.status]

    def network(self, network: ContactNetwork) -> ContactNetwork:
        """``network`` carrying these forces."""
        return network.with_forces(self.normal_forces, self.wall_normal_forces)

    def to_tree(self, support_rule=None):
        """The ``/solution`` group of ``docs/format.md``."""
        attrs = {"status": self.status, "method": self.method, "residual_mg": float(self.residual_mg),
                 "self_stress": 0, "soft_modes": 0, "n_tensile": self.n_tensile,
                 "redundant_contacts": int(self.redundant)}
        if support_rule is not None:
            attrs["support_rule"] = support_rule
        return {"normal_force": self.normal_forces, "wall_normal_force": self.wall_normal_forces, "attrs": attrs}


PropagateResult = SupportSolution
"""The result type of every solver on a support graph (the old name of :class:`SupportSolution`)."""


# ============================================================================== compiled kernels
@numba.njit(cache=True)
def _plan_kernel(kind, index, pairs, fixed, tgt, seq, level):  # pragma: no cover - compiled
    """The support-level plan of :func:`propagate` in one compiled pass per stage:

    1. ``tgt[a, k]``: the free grain holding up slot ``k`` of ``a`` (-1: a wall, a fixed grain, an anchor);
    2. ``level[a] = 1 + max(level of a's free supporters)`` (fixed grains 0), by an iterative depth-first
       search that stops at the first closed loop;
    3. ``seq``: the free grains by decreasing level, rows ascending within a level (every supported grain
       before its supporters: the processing order of the top-down solve).

    Returns ``(status, contact and wall slots of free grains, anchor slots of free grains, deepest level)``;
    status 0, ``-1`` (some free grain lacks a supporter) or ``-2`` (a closed loop)."""
    N, d = kind.shape
    missing = 0
    used = 0
    anchors = 0
    for a in range(N):
        for k in range(d):
            kk = kind[a, k]
            tgt[a, k] = -1
            if kk == _CONTACT:
                c = index[a, k]
                o = pairs[c, 1] if pairs[c, 0] == a else pairs[c, 0]
                if not fixed[o]:
                    tgt[a, k] = o
            if not fixed[a]:
                if kk == _CONTACT or kk == _WALL:
                    used += 1
                elif kk == _ANCHOR:
                    anchors += 1
                else:
                    missing += 1
    if missing:
        return -1, used, anchors, 0
    for a in range(N):
        level[a] = 0 if fixed[a] else -1          # -1: not visited yet, -2: on the search path
    stack = np.empty(N, np.int64)
    deepest = 0
    for a0 in range(N):
        if level[a0] != -1:
            continue
        top = 0
        stack[0] = a0
        level[a0] = -2
        while top >= 0:
            a = stack[top]
            pushed = False
            for k in range(d):
                g = tgt[a, k]
                if g >= 0:
                    if level[g] == -1:
                        level[g] = -2
                        top += 1
                        stack[top] = g
                        pushed = True
                        break
                    if level[g] == -2:
                        return -2, used, anchors, 0    # a supporter on the search path: a loop
            if pushed:
                continue
            lv = 1
            for k in range(d):
                g = tgt[a, k]
                if g >= 0 and level[g] + 1 > lv:
                    lv = level[g] + 1
            level[a] = lv
            if lv > deepest:
                deepest = lv
            top -= 1
    # counting sort by decreasing level, rows ascending within a level
    start = np.zeros(deepest + 2, np.int64)
    for a in range(N):
        if level[a] > 0:
            start[level[a]] += 1
    acc = 0
    for lv in range(deepest, 0, -1):
        c = start[lv]
        start[lv] = acc
        acc += c
    for a in range(N):
        lv = level[a]
        if lv > 0:
            seq[start[lv]] = a
            start[lv] += 1
    return 0, used, anchors, deepest


@numba.njit(cache=True)
def _det3(m00, m01, m02, m10, m11, m12, m20, m21, m22):  # pragma: no cover - compiled
    return (m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20))


@numba.njit(cache=True)
def _prop_kernel(seq, tgt, kind, index, pairs, normals, wall_normals, load, F, fsup, fn, fw,
                 anchor):  # pragma: no cover - compiled
    """The top-down solve of paper §4, the one implementation: grains in ``seq`` order (every supported
    grain before its supporters), ``F_a = load_a + pushes received``, ``sum_k f_k n_k = F_a`` with ``n_k``
    the unit vector from ``a`` towards its ``k``-th support (Cramer's rule on the ``d x d`` system whose
    columns are the ``n_k``), then each ``f_k n_k`` pushed onto the free supporter ``tgt[a, k]``.

    The supporting forces are also scattered onto ``fn`` / ``fw`` / ``anchor`` as they are found; returns
    ``(sum |load| over seq, largest |f|)`` for the amplification."""
    d = F.shape[1]
    n = np.zeros((3, 3))
    tot = 0.0
    big = 0.0
    for q in range(len(seq)):
        a = seq[q]
        for k in range(d):
            F[a, k] += load[a, k]
            tot += abs(load[a, k])
            kk = kind[a, k]
            ix = index[a, k]
            if kk == _CONTACT:
                s = 1.0 if pairs[ix, 0] == a else -1.0
                for c in range(d):
                    n[k, c] = normals[ix, c] * s
            elif kk == _WALL:
                for c in range(d):
                    n[k, c] = wall_normals[ix, c]
            else:                               # anchor: a virtual support along axis ix
                for c in range(d):
                    n[k, c] = 1.0 if c == ix else 0.0
        if d == 2:
            a00 = n[0, 0]
            a01 = n[1, 0]
            a10 = n[0, 1]
            a11 = n[1, 1]
            det = a00 * a11 - a01 * a10
            fsup[a, 0] = (F[a, 0] * a11 - a01 * F[a, 1]) / det
            fsup[a, 1] = (a00 * F[a, 1] - a10 * F[a, 0]) / det
        else:
            # m[r, c] = n[c, r]; column c replaced by F for Cramer's rule
            m00, m01, m02 = n[0, 0], n[1, 0], n[2, 0]
            m10, m11, m12 = n[0, 1], n[1, 1], n[2, 1]
            m20, m21, m22 = n[0, 2], n[1, 2], n[2, 2]
            b0, b1, b2 = F[a, 0], F[a, 1], F[a, 2]
            det = _det3(m00, m01, m02, m10, m11, m12, m20, m21, m22)
            fsup[a, 0] = _det3(b0, m01, m02, b1, m11, m12, b2, m21, m22) / det
            fsup[a, 1] = _det3(m00, b0, m02, m10, b1, m12, m20, b2, m22) / det
            fsup[a, 2] = _det3(m00, m01, b0, m10, m11, b1, m20, m21, b2) / det
        for k in range(d):
            f = fsup[a, k]
            kk = kind[a, k]
            if kk == _CONTACT or kk == _WALL:
                if kk == _CONTACT:
                    fn[index[a, k]] = f
                else:
                    fw[index[a, k]] = f
                if abs(f) > big:
                    big = abs(f)
            else:
                anchor[index[a, k]] += f
            g = tgt[a, k]
            if g >= 0:
                for c in range(d):
                    F[g, c] += f * n[k, c]
    return tot, big


@numba.njit(cache=True)
def _scatter_kernel(rows, kind, index, fsup, fn, fw, anchor):  # pragma: no cover - compiled
    """Scatter the supporting forces of ``rows`` onto contacts / walls / anchors."""
    d = fsup.shape[1]
    for q in range(len(rows)):
        a = rows[q]
        for k in range(d):
            kk = kind[a, k]
            if kk == _CONTACT:
                fn[index[a, k]] = fsup[a, k]
            elif kk == _WALL:
                fw[index[a, k]] = fsup[a, k]
            elif kk == _ANCHOR:
                anchor[index[a, k]] += fsup[a, k]


@numba.njit(cache=True)
def _finish_kernel(pairs, normals, fn, wall_grains, wall_normals, fw, load, body, fixed, arows, aaxes, aforce,
                   residual, sums):  # pragma: no cover - compiled
    """``(sum |load| over free grains, max |f| over contacts and walls, largest per-grain |load + normal
    contact forces + anchor reactions| over the mean weight)``; the last is NaN unless ``residual``. The
    mean weight is the mean ``|body force|`` of the free grains (``ContactNetwork.mean_weight``)."""
    N, d = load.shape
    tot = 0.0
    big_f = 0.0
    if sums:
        for a in range(N):
            if not fixed[a]:
                for k in range(d):
                    tot += abs(load[a, k])
        for c in range(len(fn)):
            if abs(fn[c]) > big_f:
                big_f = abs(fn[c])
        for w in range(len(fw)):
            if abs(fw[w]) > big_f:
                big_f = abs(fw[w])
    if not residual:
        return tot, big_f, np.nan
    nfree = 0
    wsum = 0.0
    for a in range(N):
        if not fixed[a]:
            nfree += 1
            b = 0.0
            for k in range(d):
                b += body[a, k] * body[a, k]
            wsum += np.sqrt(b)
    weight = wsum / nfree if nfree else 1.0
    if not weight > 0:
        weight = 1.0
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
    for q in range(len(arows)):
        F[arows[q], aaxes[q]] -= aforce[q]
    big = 0.0
    for a in range(N):
        if fixed[a]:
            continue
        r = 0.0
        for k in range(d):
            r += F[a, k] * F[a, k]
        if r > big:
            big = r
    return tot, big_f, (np.sqrt(big) / weight if N else 0.0)


@numba.njit(cache=True)
def _columns_kernel(pairs, fixed, wall_grains):  # pragma: no cover - compiled
    """Columns of the equilibrium matrix: contacts with a free end, wall contacts of free grains."""
    n = 0
    for c in range(len(pairs)):
        if not (fixed[pairs[c, 0]] and fixed[pairs[c, 1]]):
            n += 1
    for w in range(len(wall_grains)):
        if not fixed[wall_grains[w]]:
            n += 1
    return n


def _count_columns(network):
    return int(_columns_kernel(network.pairs, network.fixed, network.wall_grains))


def _count_support_columns(kind_rows):
    k = np.asarray(kind_rows)
    return int(np.count_nonzero((k == SupportKind.CONTACT) | (k == SupportKind.WALL)))


# ============================================================================== the finishing step
def _finish(network, fn, fw, anchor_rows, anchor_axes, anchor_f, L, *, F, levels, method, redundant,
            residual=True, nout=None, rows=None, sums=None):
    """The step every solver on a support graph ends with: anchor totals, amplification, balance residual
    and status, as one :class:`SupportSolution`."""
    d = network.dim
    anchor_rows = np.asarray(anchor_rows, np.int64)
    anchor_axes = np.asarray(anchor_axes, np.int64)
    anchor_f = np.asarray(anchor_f, float)
    anchor = np.zeros(d)
    np.add.at(anchor, anchor_axes, anchor_f)
    tot, big_f, res = _finish_kernel(network.pairs, network.normals, fn, network.wall_grains, network.wall_normals,
                                     fw, L, network.body_forces, network.fixed, anchor_rows, anchor_axes, anchor_f,
                                     bool(residual), sums is None)
    if sums is not None:             # (sum |load|, max |f|) found by the solver itself
        tot, big_f = sums
    amp = float(big_f / (tot or 1.0))
    status = "isostatic" if redundant == 0 else "support-subsystem"
    return SupportSolution(fn, fw, F, levels, amp, float(res), method, anchor, status, int(redundant), nout, rows)


def _anchor_slots(kind, index, rows, fsup):
    """(rows, axes, forces) of the anchor slots among ``rows``."""
    k = kind[rows]
    q, s = np.nonzero(k == SupportKind.ANCHOR)
    r = rows[q]
    return r, index[r, s], fsup[r, s]


# ============================================================================== propagate
class _Plan:
    """Everything :func:`propagate` needs from (network, support), computed once and reusable: each slot's
    free supporter, the levels and the processing order (:func:`_plan_kernel`, linear in the grains)."""

    def __init__(self, network, support):
        N, d = network.n_grains, network.dim
        kind = np.ascontiguousarray(support.kind)
        index = np.ascontiguousarray(support.index)
        if kind.shape != (N, d):
            raise InputError(f"support.kind.shape={kind.shape}; expected shape = ({N}, {d}) for this network")
        tgt = np.empty((N, d), np.int64)
        seq = np.empty(N, np.int64)
        level = np.empty(N, np.int64)
        status, used, n_anchor, deepest = _plan_kernel(kind, index, network.pairs, network.fixed, tgt, seq, level)
        if status == -1:
            rows = np.nonzero(~network.fixed & np.any(kind == int(SupportKind.NONE), axis=1))[0]
            r = rows[:5]
            raise InputError(f"{len(rows)} free grain(s) have fewer than d={d} supporters (e.g. rows "
                             f"{r.tolist()}, ids {network.ids[r].tolist()}): rattlers cannot pass force down; "
                             "remove them (network.filter) before propagating")
        if status == -2:
            lev = support_levels(network, support)
            loop = _find_cycle(network, lev["targets"], lev["stuck"])
            ids = network.ids[loop].tolist() if loop else []
            raise LoopError(f"the support graph has closed loops: {len(lev['stuck'])} grains are on or rest on a "
                            f"loop, e.g. rows {loop} (ids {ids}); the unidirectional solve needs an acyclic graph "
                            "(paper §6.1). Use support_solve (rule 'lowest-exclusive') or solve_forces instead")
        nfree = N - int(np.count_nonzero(network.fixed))
        self.level, self.tgt, self.seq = level, tgt, seq[:nfree]
        self.levels = int(deepest)
        self.kind, self.index = kind, index
        self.rows = self.seq                  # the free rows (in processing order)
        self.redundant = _count_columns(network) - int(used)
        self.n_anchor = int(n_anchor)
        self._network, self._support = network, support

    def nout(self):
        """(N, d, d) unit vectors from each grain towards its supports (for ``max_local_cond``)."""
        return _support_edges(self._network, self._support)[1]


def propagate(network: ContactNetwork, support: Support, load=None, method: str = "auto",
              residual: bool = True, _plan: _Plan | None = None) -> SupportSolution:
    """The unidirectional solve of paper §4: ``f_ag = <F_a | n_ag>_a``, from the last supported grain down.

    Parameters
    ----------
    network : ContactNetwork
    support : Support
        An acyclic support graph (sequential deposition, or :func:`support_graph` ``"lowest-acyclic"``).
    load : (N, d) array, optional
        Default ``network.body_forces``.
    method : {"auto", "numba"}
        Both name the one compiled serial loop (``_prop_kernel``); kept so that existing calls still work.
    residual : bool
        Compute the balance residual (one pass over the contacts).

    Returns
    -------
    SupportSolution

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
    ``n_ag`` (unit vectors from ``a`` towards its supporters). Cost ``O(M d^3)``, plan included.
    """
    if method not in ("auto", "numba"):
        raise InputError(f"method={method!r}; expected 'auto' or 'numba' (the one compiled top-down kernel)")
    plan = _plan if _plan is not None else _Plan(network, support)
    d = network.dim
    N = network.n_grains
    L = np.ascontiguousarray(_load(network, load), dtype=float)
    F = np.zeros((N, d))
    fsup = np.zeros((N, d))
    fn = np.zeros(network.n_contacts)
    fw = np.zeros(network.n_walls)
    sums = _prop_kernel(plan.seq, plan.tgt, plan.kind, plan.index, network.pairs, network.normals,
                        network.wall_normals, L, F, fsup, fn, fw, np.zeros(d))
    ar, ax, af = _anchor_slots(plan.kind, plan.index, plan.seq, fsup) if plan.n_anchor else ((), (), ())
    return _finish(network, fn, fw, ar, ax, af, L, F=F, levels=plan.levels, method="numba",
                   redundant=plan.redundant, residual=residual, nout=plan.nout, rows=plan.rows, sums=sums)


def _residual_normal(network, fn, fw, L, plan=None, fsup=None):
    """Largest per-grain ``|load + normal contact forces|`` over the mean weight (numpy; a cross-check of
    the compiled finishing step)."""
    N, d = network.n_grains, network.dim
    fc = fn[:, None] * network.normals
    F = np.array(L, float)
    if plan is not None and fsup is not None:
        ra, sa = np.nonzero(plan.kind == SupportKind.ANCHOR)
        np.add.at(F, (ra, plan.index[ra, sa]), -fsup[ra, sa])
    for k in range(d):
        F[:, k] += (np.bincount(network.pairs[:, 1], fc[:, k], N) - np.bincount(network.pairs[:, 0], fc[:, k], N)
                    - np.bincount(network.wall_grains, fw * network.wall_normals[:, k], N))
    r = np.linalg.norm(F, axis=1)
    r[network.fixed] = 0
    return float(r.max() / network.mean_weight) if N else 0.0


# ============================================================================== square sparse solve
class _SquarePlan:
    """The balance equations of the free grains restricted to their support columns, factorised once."""

    def __init__(self, network, support):
        N, d = network.n_grains, network.dim
        free = ~network.fixed
        rows = np.nonzero(free)[0]
        if np.any(support.kind[rows] == SupportKind.NONE):
            bad = rows[np.any(support.kind[rows] == SupportKind.NONE, axis=1)][:5]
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
        self.nout = nout
        self.redundant = _count_columns(network) - _count_support_columns(support.kind[rows])



def support_solve(network: ContactNetwork, support: Support, load=None, _plan=None) -> SupportSolution:
    """Forces carried by the support graph alone, by sparse LU of its square balance equations (§4, §6.1).

    Works on any support graph with ``d`` distinct supports per free grain, acyclic or not (e.g.
    :func:`lowest_exclusive`); on an acyclic graph it equals :func:`propagate` to round-off. Returns a
    :class:`SupportSolution` (``levels = -1``, ``F`` zero).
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
    _scatter_kernel(rows, plan.kind, plan.index, fsup, fn, fw, np.zeros(d))
    ar, ax, af = _anchor_slots(plan.kind, plan.index, rows, fsup)
    F = np.einsum("ak,akc->ac", fsup, plan.nout)      # what each grain passes to its supports
    return _finish(network, fn, fw, ar, ax, af, L, F=F, levels=-1,
                   method="sparse LU of the support system", redundant=plan.redundant, nout=plan.nout, rows=rows)


# ============================================================================== lowest basis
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
        ra, sa = np.nonzero(sup.kind == SupportKind.ANCHOR)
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
        k0, k1 = sup.kind == SupportKind.CONTACT, sup.kind == SupportKind.WALL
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
        self.anchor_rows = np.asarray(ra, np.int64)
        self.redundant = int(A.shape[1] - np.count_nonzero(cols < A.shape[1]))
        self.report = {"columns": int(ncol), "kept": int(len(cols)), "redundant": int(ncol - len(cols)),
                       "swaps": swaps, "condition": float(sv[0] / sv[-1]),
                       **{f"exclusive_{k}": v for k, v in rep.items()}}


    def solve(self, load=None) -> SupportSolution:
        """Forces of the isostatic sub-pack under ``load`` (default the network's body forces)."""
        net, E, d = self.network, self.E, self.network.dim
        L = np.ascontiguousarray(_load(net, load), dtype=float)
        x = np.zeros(E.A.shape[1] + self.n_extra)
        x[self.columns] = self.lu.solve(-L[E.free_rows].ravel())
        nc = len(E.contacts)
        fn = np.zeros(net.n_contacts)
        fn[E.contacts] = x[:nc]
        fw = x[nc:nc + E.n_walls].copy()
        af = x[E.A.shape[1]:]
        return _finish(net, fn, fw, self.anchor_rows, np.asarray(self.anchor_axes, np.int64), af, L,
                       F=np.zeros((net.n_grains, d)), levels=-1, method="lowest basis (sparse LU)",
                       redundant=self.redundant)
