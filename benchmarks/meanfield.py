"""Benchmark of the mean-field / stress module (issue 5). Not a timed test; run by hand.

    python benchmarks/meanfield.py                       # full: 1e6 contacts on 512², tau on 1e6 grains
    python benchmarks/meanfield.py --contacts 1e5 --grid 128 --grains 1e5 --small   # quick check

Prints the best of ``--repeat`` CPU times (``time.process_time``; set OMP_NUM_THREADS=1 for one core) of ``stress.coarse_grain`` (one core: numpy bincount + FFT),
its cost per contact over a ladder of sizes (linear cost = flat column), ``meanfield.geometric_tensor`` on
``--grains`` grains, and a naive per-grid-point loop on a small case with the speed ratio and the largest
difference between the two fields (discretisation: cloud-in-cell deposit against exact kernel values).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from nullstress import meanfield as mf
from nullstress import stress as st
from nullstress.network import ContactNetwork, Support


def synthetic(n_contacts, rng, dim=2):
    """A random 2D network: ``n_contacts / 2`` grains at packing density, each with 2 contacts of unit branch."""
    M = max(int(n_contacts // 2), 4)
    side = np.sqrt(M / 1.15)
    pos = rng.uniform(0, side, size=(M, dim))
    i = np.repeat(np.arange(M), 2)
    j = rng.integers(0, M, size=2 * M)
    j = np.where(j == i, (j + 1) % M, j)
    ang = rng.uniform(0, 2 * np.pi, 2 * M)
    l = np.stack([np.cos(ang), np.sin(ang)], 1)        # unit branches (geometry need not close for timing)
    net = ContactNetwork.from_arrays(pos, np.full(M, 0.5), pairs=np.stack([i, j], 1), branch_vectors=l,
                                     normals=l, overlaps=np.zeros(2 * M), normal_forces=rng.uniform(0, 2, 2 * M),
                                     box_lo=[-1, -1], box_hi=[side + 1, side + 1])
    # support: each grain's own two contacts (indices 2a, 2a + 1 before the i < j reordering keep their rows)
    kind = np.zeros((M, 2), np.int8)
    index = np.arange(2 * M).reshape(M, 2)
    return net, Support(np.arange(M), kind, index, "synthetic")


def best(fn, repeat):
    """Best CPU time of this process (``time.process_time``: fair on a shared machine) over ``repeat`` runs."""
    t = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        t.append(time.process_time() - t0)
    return min(t)


def naive_field(net, width, grid, quadrature):
    """The same field by a Python loop over grid points, the kernel evaluated exactly at each point."""
    starts, l, S = st.contact_stresses(net)
    pts, vals = st.contact_points(starts, l, S, quadrature)
    c = st.kernel_cutoff(width)
    out = np.zeros(grid.shape + (4,))
    X = grid.mesh()
    norm = 1.0 / (2 * np.pi * width**2)
    for idx in np.ndindex(grid.shape):
        r2 = ((pts - X[idx]) ** 2).sum(axis=1)
        w = np.where(r2 < c * c, norm * (np.exp(-0.5 * r2 / width**2) - np.exp(-0.5 * (c / width) ** 2)), 0.0)
        out[idx] = w @ vals
    return out.reshape(grid.shape + (2, 2))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--contacts", type=float, default=1e6)
    ap.add_argument("--grid", type=int, default=512)
    ap.add_argument("--grains", type=float, default=1e6)
    ap.add_argument("--width", type=float, default=2.0)
    ap.add_argument("--quadrature", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--small", action="store_true", help="shorter ladder and naive case (a quick check)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(1)

    Nc = int(args.contacts)
    net, _ = synthetic(Nc, rng)
    t = best(lambda: st.coarse_grain(net, args.width, args.grid, quadrature=args.quadrature), args.repeat)
    f = st.coarse_grain(net, args.width, args.grid, quadrature=args.quadrature)
    print(f"coarse_grain: {net.n_contacts} contacts, grid {args.grid} across ({f.grid.shape} padded), "
          f"w={args.width}, Q={args.quadrature}: best {t:.3f} s  ({1e9 * t / net.n_contacts:.0f} ns/contact)")

    print("linear in contacts (same grid):  contacts   time_s   ns/contact")
    ladder = [Nc // 8, Nc // 4, Nc // 2, Nc] if not args.small else [Nc // 4, Nc // 2, Nc]
    for n in ladder:
        nn, _ = synthetic(n, rng)
        tn = best(lambda: st.coarse_grain(nn, args.width, args.grid, quadrature=args.quadrature), args.repeat)
        print(f"    {nn.n_contacts:>10d} {tn:8.3f} {1e9 * tn / nn.n_contacts:10.0f}")

    M = int(args.grains)
    gnet, gsup = synthetic(2 * M, rng)
    tg = best(lambda: mf.geometric_tensor(gnet, gsup, "all"), args.repeat)
    print(f"geometric_tensor: {gnet.n_grains} grains: best {tg:.3f} s")

    small, _ = synthetic(400 if args.small else 2000, rng)
    cells = 24 if args.small else 48
    fs = st.coarse_grain(small, args.width, cells, quadrature=args.quadrature)
    tf = best(lambda: st.coarse_grain(small, args.width, cells, quadrature=args.quadrature), args.repeat)
    t0 = time.process_time()
    ref = naive_field(small, args.width, fs.grid, args.quadrature)
    tn = time.process_time() - t0
    diff = np.abs(ref - fs.sigma).max() / np.abs(ref).max()
    print(f"naive per-grid-point loop: {small.n_contacts} contacts on {fs.grid.shape}: {tn:.3f} s vs {tf:.4f} s "
          f"(ratio {tn / tf:.0f}x); max |difference| / max = {diff:.2e} (cloud-in-cell vs exact kernel)")


if __name__ == "__main__":
    main()
