"""Benchmark of the mean-field / stress module (issue 5). Not a timed test; run by hand.

    python benchmarks/meanfield.py                       # full: 1e6 contacts on 512², tau on 1e6 grains
    python benchmarks/meanfield.py --contacts 1e5 --grid 128 --grains 1e5 --small   # quick check
    python benchmarks/meanfield.py --green 2 --packs 6      # Green function vs prediction, 2D (~1 min)
    python benchmarks/meanfield.py --green 3 --packs 4      # the same in 3D

Prints the best of ``--repeat`` CPU times (``time.process_time``; set OMP_NUM_THREADS=1 for one core) of ``stress.coarse_grain`` (one core: numpy bincount + FFT),
its cost per contact over a ladder of sizes (linear cost = flat column), ``meanfield.geometric_tensor`` on
``--grains`` grains, and a naive per-grid-point loop on a small case with the speed ratio and the largest
difference between the two fields (discretisation: cloud-in-cell deposit against exact kernel values).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from nullstress import meanfield as mf
from nullstress import stress as st
from nullstress.network import ContactNetwork, Support, SupportKind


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
    kind = np.full((M, 2), SupportKind.CONTACT, np.int8)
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


def green_comparison(dim, npacks, depths, grains3d=2500):
    """Ensemble Green function of frozen sequential packs (sequential support) against the mean-field
    prediction (2D rays at h tan θ, 3D ring at √λ h): peaks, widths (bootstrap errors), tensile fraction,
    growth of |load| per source with depth. 2D: width 50, 1500 grains; 3D: 10 x 10, ``grains3d``; periodic."""
    from nullstress import isostatic
    from nullstress.packing.sequential import sequential
    rng = np.random.default_rng(7)
    res = {h: [] for h in depths}
    taus = []
    t0 = time.time()
    failed = []
    seeds = iter(range(1000))
    done = 0
    while done < npacks:
        seed = next(seeds)
        if dim == 2:
            net, sup = sequential(2, 1500, 50, seed=seed, sides="periodic")
        else:
            try:
                net, sup = sequential(3, grains3d, (10, 10), seed=seed, sides="periodic")
            except RuntimeError as exc:
                failed.append((seed, str(exc)[:80])); continue
        done += 1
        taus.append(mf.geometric_tensor(net, sup, "bulk").tau)
        plan = isostatic._Plan(net, sup)
        v = net.vertical
        pts0, _ = isostatic.boundary_forces(net, np.zeros(net.n_contacts), np.zeros(net.n_walls))
        base = pts0[:, v].min()
        L = net.box_hi - net.box_lo
        for h in depths:
            src = np.nonzero((~net.fixed) & (np.abs(net.positions[:, v] - base - h) < 0.5))[0]
            for s in src:
                F = np.zeros(dim); F[v] = -1.0
                r = isostatic.green_function(net, sup, s, F, _plan=plan)
                pts, fb = isostatic.boundary_forces(net, r.normal_forces, r.wall_normal_forces)
                off = pts[:, :v] - net.positions[s, :v]
                off = off - net.periodic[:v] * L[:v] * np.round(off / L[:v])
                dist = off[:, 0] if dim == 2 else np.linalg.norm(off, axis=1)
                hs = net.positions[s, v] - base
                res[h].append((dist, -fb[:, v], hs))
    print(f"# dim {dim}: {npacks} packs, {time.time() - t0:.1f} s; failed seeds {failed}")
    tau = np.mean(taus, axis=0)
    ax = mf.axial(tau)
    out = {"lambda": ax.lam, "lambda_sem": float(np.std([mf.axial(t).lam for t in taus], ddof=1) / np.sqrt(npacks)),
           "axial_deviation": ax.deviation}
    if dim == 2:
        ns = mf.null_stress(tau); out["angles_deg"] = ns.angles_deg.tolist()
    print(json.dumps(out))
    edges = np.arange(-30.5, 31, 1.0) if dim == 2 else np.arange(0, 16.01, 1.0)
    cent = 0.5 * (edges[1:] + edges[:-1])
    for h in depths:
        S = res[h]
        P = np.array([np.histogram(d, bins=edges, weights=f)[0] for d, f, _ in S])
        hbar = float(np.mean([x[2] for x in S]))
        n = len(P)
        mean = P.mean(0); sem = P.std(0, ddof=1) / np.sqrt(n)
        absP = np.array([np.abs(f).sum() for _, f, _ in S])                  # total |boundary load| per source
        neg = np.array([np.abs(f[f < 0]).sum() for _, f, _ in S]) / absP     # fraction of |load| that is tensile
        pred = mf.predicted_floor_bins(tau, hbar, edges)
        def moments(p):
            if dim == 2:
                o = []
                for side in (cent < 0, cent > 0):
                    w = p[side]; x = cent[side]
                    m = (w * x).sum() / w.sum(); o += [m, np.sqrt(max((w * (x - m) ** 2).sum() / w.sum(), 0))]
                return np.array(o)
            k = np.argmax(p); return np.array([cent[k], (p * cent).sum() / p.sum()])
        boot = np.array([moments(P[rng.integers(0, n, n)].mean(0)) for _ in range(300)])
        mm = moments(mean)
        print(f"h={hbar:.2f} sources={n} |load|/source mean={absP.mean():.3g} median={np.median(absP):.3g} "
              f"tensile fraction mean={neg.mean():.3f}; mean-profile negative fraction="
              f"{np.abs(mean[mean<0]).sum()/np.abs(mean).sum():.3f}; rel noise (sem/peak)={sem.max()/np.abs(mean).max():.3f}")
        if dim == 2:
            pm = np.array([-hbar * np.tan(np.radians(-ns.angles_deg[0])), 0, hbar * np.tan(np.radians(ns.angles_deg[1])), 0])
            print(f"   measured left peak {mm[0]:.2f}±{boot[:,0].std():.2f} width {mm[1]:.2f}±{boot[:,1].std():.2f} | "
                  f"right {mm[2]:.2f}±{boot[:,2].std():.2f} width {mm[3]:.2f}±{boot[:,3].std():.2f} | predicted ±h tanθ = "
                  f"{pm[0]:.2f}, {pm[2]:.2f} (width 0; bins 1)")
        else:
            pp = moments(pred)
            print(f"   measured peak bin r={mm[0]:.1f}, first moment {mm[1]:.2f}±{boot[:,1].std():.2f}; predicted ring "
                  f"sqrt(lam) h={np.sqrt(ax.lam)*hbar:.2f} (peak bin {pp[0]:.1f}, first moment {pp[1]:.2f})")
        sl = slice(None) if dim == 3 else slice(30 - 16, 30 + 17)
        print("   centres ", np.round(cent[sl], 1).tolist())
        print("   measured", np.round(mean[sl], 3).tolist())
        print("   sem     ", np.round(sem[sl], 3).tolist())
        print("   predict ", np.round(pred[sl], 3).tolist())



def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--contacts", type=float, default=1e6)
    ap.add_argument("--grid", type=int, default=512)
    ap.add_argument("--grains", type=float, default=1e6)
    ap.add_argument("--width", type=float, default=2.0)
    ap.add_argument("--quadrature", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--small", action="store_true", help="shorter ladder and naive case (a quick check)")
    ap.add_argument("--green", type=int, choices=(2, 3), default=None,
                    help="instead: ensemble Green function vs prediction on sequential packs (about a minute)")
    ap.add_argument("--packs", type=int, default=6)
    ap.add_argument("--depths", default=None, help="source heights, e.g. 4,8,12,16 (2D) or 3,6,9 (3D)")
    args = ap.parse_args(argv)
    if args.green:
        dep = args.depths or ("4,8,12,16" if args.green == 2 else "3,6,9")
        green_comparison(args.green, args.packs, [float(x) for x in dep.split(",")])
        return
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
