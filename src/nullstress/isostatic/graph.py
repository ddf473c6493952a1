"""Structure of a support graph: edges, levels (depth), loops and rise statistics (paper §3, §6.1)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..network import ContactNetwork, Support, SupportKind

__all__ = ["support_levels", "loop_statistics"]


def _grain_contacts(network):
    """For each free grain, every contact: (grain rows, kind, index, outward unit vector, contact point)."""
    d = network.dim
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    nc = network.n_contacts
    g = np.concatenate([pi, pj, network.wall_grains])
    kind = np.concatenate([np.full(2 * nc, SupportKind.CONTACT, np.int8), np.full(network.n_walls, SupportKind.WALL, np.int8)])
    idx = np.concatenate([np.arange(nc), np.arange(nc), np.arange(network.n_walls)])
    nout = np.concatenate([network.normals, -network.normals, network.wall_normals]).reshape(-1, d)
    other = np.concatenate([pj, pi, -np.ones(network.n_walls, np.int64)])
    keep = ~network.fixed[g]
    g, kind, idx, nout, other = g[keep], kind[keep], idx[keep], nout[keep], other[keep]
    point = network.positions[g] + network.radii[g][:, None] * nout
    return g, kind, idx, nout, other, point


def _support_edges(network, sup):
    """Supported-grain -> supporting-free-grain edges (rows), with slot and outward normals (N, d, d)."""
    d = network.dim
    N = network.n_grains
    nout = np.zeros((N, d, d))
    k0 = sup.kind == SupportKind.CONTACT
    k1 = sup.kind == SupportKind.WALL
    rows0, slot0 = np.nonzero(k0)
    c = sup.index[rows0, slot0]
    s = np.where(network.pairs[c, 0] == rows0, 1.0, -1.0)
    nout[rows0, slot0] = network.normals[c] * s[:, None]
    rows1, slot1 = np.nonzero(k1)
    nout[rows1, slot1] = network.wall_normals[sup.index[rows1, slot1]]
    rows2, slot2 = np.nonzero(sup.kind == SupportKind.ANCHOR)      # virtual support along a horizontal axis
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
    missing = free & np.any(support.kind == SupportKind.NONE, axis=1)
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
    has = support.kind != SupportKind.NONE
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
