"""Support rules: which ``d`` contacts hold each free grain up (paper §3, §6.1), as a registry."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import InputError, LoopError
from ..network import ContactNetwork, Support, SupportKind
from .graph import _grain_contacts, _ragged_arange, support_levels

__all__ = ["SUPPORT_RULES", "support_rule_names", "support_graph", "lowest_acyclic", "lowest_exclusive",
           "translation_modes", "ANCHOR"]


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
    ``(row, slot, axis)`` of virtual horizontal supports (``SupportKind.ANCHOR``, ``index = axis``)."""
    N, d = network.n_grains, network.dim
    K = np.full((N, d), SupportKind.NONE, np.int8)
    I = np.full((N, d), -1, np.int64)
    has = E >= 0
    K[has] = C.kind[E[has]]
    I[has] = C.idx[E[has]]
    for r, k, ax in anchors:
        K[r, k], I[r, k] = SupportKind.ANCHOR, ax
    sup = Support(np.full(N, -1, np.int64), K, I, rule)
    lev = support_levels(network, sup)
    order = np.full(N, -1, np.int64)
    ok = lev["level"] > 0
    o2 = np.lexsort((np.arange(N)[ok], lev["level"][ok]))
    order[np.nonzero(ok)[0][o2]] = np.arange(int(ok.sum()))
    order[(lev["level"] < 0) & ~network.fixed] = -2
    return Support(order, K, I, rule)


ANCHOR = SupportKind.ANCHOR   # the old module constant, kept for callers that import it


def translation_modes(network: ContactNetwork) -> list:
    """Horizontal axes along which the whole pack can slide: periodic, no fixed grain, no wall with a normal
    component along them (a flat frictionless floor under periodic sides). Such a pack has no acyclic
    support graph: the floor cannot take a horizontal force, so some grain must rest on one sideways."""
    if network.fixed.any():
        return []
    wn = np.asarray(network.wall_normals)
    return [k for k in range(network.dim) if k != network.vertical and network.periodic[k]
            and not (len(wn) and np.abs(wn[:, k]).max() > 1e-9)]


def _rule_lowest(network, recorded=None, independence=1e-6):
    """Paper §6.1: each grain's ``d`` lowest contact points (walls and fixed grains included), taken in order
    of height, skipping any contact whose direction is dependent on those already taken
    (``|det| < independence``). Its closed loops are a finding (:func:`loop_statistics`)."""
    C = _Contacts(network)
    free = np.nonzero(~network.fixed)[0]
    E = np.full((network.n_grains, network.dim), -1, np.int64)
    E[free] = _lowest_choice(network, C, free, np.zeros(len(C.g), bool), independence)
    return _support_from_entries(network, C, E, "lowest")


def _rule_lowest_acyclic(network, recorded=None, independence=1e-6):
    """The ``lowest`` rule with every closed loop broken physically (:func:`lowest_acyclic`)."""
    return lowest_acyclic(network, independence)[0]


def _rule_lowest_exclusive(network, recorded=None, independence=1e-6):
    """The ``lowest`` rule with each contact supporting one grain, a square system (:func:`lowest_exclusive`)."""
    return lowest_exclusive(network, independence)[0]


def _rule_sequential(network, recorded=None, independence=1e-6):
    """The supporters recorded by deposition (paper §3), checked against the network."""
    if recorded is None:
        raise InputError("rule='sequential' needs the supporters recorded at deposition: pass "
                         "recorded=io.read_support(path) (the file's /support group), or use rule='lowest'")
    _validate_support(network, recorded)
    return recorded


SUPPORT_RULES = {
    "lowest": _rule_lowest,
    "lowest-acyclic": _rule_lowest_acyclic,
    "lowest-exclusive": _rule_lowest_exclusive,
    "sequential": _rule_sequential,
}
"""Every support rule by name: ``rule(network, recorded=None, independence=1e-6) -> Support``.

The one place a rule is added: :func:`support_graph`, the CLI's ``--support`` choices (``nullstress solve``,
``count``, ``meanfield``, ``stress``) and the error messages all read this mapping."""


def support_rule_names() -> list:
    """The names of :data:`SUPPORT_RULES`, in registry order (the CLI's ``--support`` choices)."""
    return list(SUPPORT_RULES)


def support_graph(network: ContactNetwork, rule: str = "lowest", recorded: Support | None = None,
                  independence: float = 1e-6) -> Support:
    """The support graph: ``d`` supporting contacts per free grain (paper §3, §6.1).

    Parameters
    ----------
    network : ContactNetwork
    rule : str
        A name in :data:`SUPPORT_RULES`: ``"lowest"`` (§6.1, loops are a finding), ``"lowest-acyclic"``
        (:func:`lowest_acyclic`), ``"lowest-exclusive"`` (:func:`lowest_exclusive`) or ``"sequential"``
        (the supporters recorded by deposition, ``recorded``, e.g. ``io.read_support(path)``, checked against
        the network).
    recorded : Support, optional

    Returns
    -------
    Support
        ``order`` is a topological order of the graph (supporters first) where it has no loops; grains on
        loops and above them get ``order = -2``. Grains with fewer than ``d`` independent contacts keep
        ``SupportKind.NONE`` in the missing slots.

    Raises
    ------
    InputError
        Unknown rule, or ``"sequential"`` without ``recorded``.
    LoopError
        ``"lowest-acyclic"`` only: a loop could not be broken (its grains have no spare contact).
    """
    fn = SUPPORT_RULES.get(rule)
    if fn is None:
        raise InputError(f"rule={rule!r}; expected one of {', '.join(repr(r) for r in SUPPORT_RULES)}")
    return fn(network, recorded=recorded, independence=independence)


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
       supports (``SupportKind.ANCHOR``, ``index`` = axis; :func:`propagate` reports their reaction,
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
    floor_e = (C.kind == SupportKind.WALL) & (np.abs(C.nout[:, v]) > 0.5)     # contacts with a floor-like wall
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
    supports (``SupportKind.ANCHOR``) that take the horizontal load (zero under vertical loads).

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
        floor_e = (C.kind == SupportKind.WALL) & (np.abs(C.nout[:, v]) > 0.5)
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
    gg = np.nonzero(C.kind == SupportKind.CONTACT)[0]
    end = (network.pairs[C.idx[gg], 1] == C.g[gg]).astype(np.int64)
    ent_of[C.idx[gg], end] = gg
    rows_, slot_ = np.nonzero(E >= 0)
    ee = E[rows_, slot_]
    g0 = C.kind[ee] == SupportKind.CONTACT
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
                    if C.kind[e] == SupportKind.WALL:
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
            if C.kind[e] == SupportKind.WALL:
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


def _independent(B, eps):
    s = np.linalg.svd(B, compute_uv=False)
    return s[-1] > eps


def _validate_support(network, sup):
    N, d = network.n_grains, network.dim
    if sup.kind.shape != (N, d):
        raise InputError(f"support.kind.shape={sup.kind.shape}; expected shape = ({N}, {d})")
    k0 = sup.kind == SupportKind.CONTACT
    k1 = sup.kind == SupportKind.WALL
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
    ka = sup.kind == SupportKind.ANCHOR
    if np.any((sup.index[ka] < 0) | (sup.index[ka] >= d) | (sup.index[ka] == network.vertical)):
        raise InputError("a virtual (anchor) support must name a horizontal axis")
