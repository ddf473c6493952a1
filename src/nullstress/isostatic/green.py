"""Green functions: the response of the forces to a point force on one grain (paper §4, §4.2, §6.4)."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..network import ContactNetwork, Support
from .solvers import LowestBasis, SupportSolution, _Plan, propagate

__all__ = ["green_function", "boundary_forces", "floor_profile"]


def green_function(network: ContactNetwork, support: Support, source, force, _plan=None) -> SupportSolution:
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
    SupportSolution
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
        off = network.minimum_image(off, slice(0, v))
        dist = off[:, 0] if d == 2 else np.linalg.norm(off, axis=1)
        down = -fb[:, v] / np.abs(force[v])
        profs[s_i] = np.histogram(dist / d0, bins=bins, weights=down)[0]
    return {"centers": 0.5 * (bins[1:] + bins[:-1]), "profile": profs.mean(axis=0),
            "stderr": profs.std(axis=0, ddof=1) / np.sqrt(len(src)) if len(src) > 1 else np.zeros(len(bins) - 1),
            "depth": float((network.positions[src, v].mean() - base) / d0), "sum_rule": dev,
            "sources": int(len(src))}
