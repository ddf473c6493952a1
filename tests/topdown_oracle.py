"""A slow, independent top-down solve (paper §4), kept only as a test oracle for ``isostatic.propagate``.

Written from the paper, not from the package: grains are taken from the last deposited to the first (the
order recorded in ``Support.order``, a topological order of an acyclic support graph by construction),
each one's supporting directions are rebuilt from the contact geometry (``pairs``, ``normals``,
``wall_normals``), and the ``d x d`` system ``sum_k f_k n_k = F_a`` is solved with ``numpy.linalg.solve``
one grain at a time; ``f_k n_k`` is then pushed onto the supporter when it is a free grain.
"""
import numpy as np

from nullstress.network import SupportKind


def topdown(network, support, load=None):
    """``(normal_forces (Nc,), wall_normal_forces (Nw,))`` under ``load`` (default the body forces)."""
    N, d = network.n_grains, network.dim
    F = np.array(network.body_forces if load is None else load, float)
    fn = np.zeros(network.n_contacts)
    fw = np.zeros(network.n_walls)
    rows = [r for r in range(N) if not network.fixed[r]]
    rows.sort(key=lambda r: support.order[r], reverse=True)
    assert all(support.order[r] >= 0 for r in rows), "the oracle needs a topological order"
    for a in rows:
        dirs, other, where = [], [], []
        for k in range(d):
            kind, idx = support.kind[a, k], int(support.index[a, k])
            if kind == SupportKind.CONTACT:                                   # grain-grain contact: unit vector a -> other
                i, j = network.pairs[idx]
                s = 1.0 if i == a else -1.0
                o = j if i == a else i
                dirs.append(s * network.normals[idx])
                other.append(-1 if network.fixed[o] else int(o))
                where.append(("c", idx))
            elif kind == SupportKind.WALL:                  # wall: unit vector towards the wall
                dirs.append(np.asarray(network.wall_normals[idx], float))
                other.append(-1)
                where.append(("w", idx))
            else:
                raise AssertionError(f"grain {a}: the oracle handles contacts and walls only")
        f = np.linalg.solve(np.array(dirs).T, F[a])
        for k in range(d):
            kind, idx = where[k]
            if kind == "c":
                fn[idx] = f[k]
            else:
                fw[idx] = f[k]
            if other[k] >= 0:
                F[other[k]] += f[k] * dirs[k]
    return fn, fw
