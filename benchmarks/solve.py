"""Benchmark of the isostatic solver. Not a timed test; run by hand.

    python benchmarks/solve.py                 # the issue's sizes: propagate 1e5, 1e6; solve_forces 1e4, 1e5
    python benchmarks/solve.py --small         # a quick check that it works (seconds)
    python benchmarks/solve.py --lammps 2000   # also time LAMMPS relaxing a pack of that size to 1e-6 m g
    python benchmarks/solve.py --propagate 100000 1000000   # propagate only (kernel and full call)
    python benchmarks/solve.py --green-lammps PACK.h5 --height 10 --sources 50   # isostatic reference profile

Packs: exact 2D sequential packs built geometrically (each grain placed on two neighbours of the layer
below, periodic sides; ``stacked_sequential_pack``), so every size has an exact support tree and is exactly
isostatic. ``propagate`` is timed end to end (plan + solve + residual, as users call it); ``solve_forces``
against ``scipy.sparse.linalg.spsolve`` and ``lsqr`` on the same matrix (printed as ratios). Both are
also timed with the baseline implementation (``isostatic.py`` of commit ``BASELINE``, read with ``git
show``) in the same run, side by side. Cost growth is reported as the exponent between consecutive sizes.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import scipy.sparse.linalg as spla

from nullstress import ContactNetwork, Support
from nullstress.network import SupportKind
from nullstress import isostatic as I
from _baseline import BASELINE, baseline_module  # noqa: E402  (benchmarks/ is the script's folder)


def stacked_sequential_pack(n_grains, width=None, seed=0):
    """An exact 2D sequential pack of about ``n_grains`` disks, vectorised layer by layer.

    A periodic floor of fixed disks; every layer puts one disk on each neighbouring pair of the layer below
    (upper intersection of the two contact circles). Radii are drawn per layer and the horizontal order is
    kept, so layers stay well separated: each grain touches exactly its two supporters.
    """
    rng = np.random.default_rng(seed)
    nx = int(width or max(8, int(np.sqrt(n_grains))))
    layers = max(1, n_grains // nx)
    r0 = rng.uniform(0.45, 0.55, nx)
    gap = 1.3 - 0.5 * (r0 + np.roll(r0, -1)) * 2
    x0 = np.cumsum(np.r_[0, (r0 + np.roll(r0, -1) + gap)[:-1]])
    Lx = x0[-1] + r0[-1] + r0[0] + gap[-1]
    X = [np.stack([x0, np.full(nx, 0.5)], 1)]
    R = [r0]
    pairs = []
    base = 0
    for _ in range(layers):
        p, r = X[-1], R[-1]
        q = np.roll(np.arange(nx), -1)
        dx = p[q] - p
        dx[:, 0] -= Lx * np.round(dx[:, 0] / Lx)
        D = np.linalg.norm(dx, axis=1)
        rn = np.maximum(rng.uniform(0.45, 0.55, nx), 0.5 * (D - r - r[q]) + 0.02)
        ra, rb = r + rn, r[q] + rn
        t = (ra**2 - rb**2 + D**2) / (2 * D)
        h = np.sqrt(np.maximum(ra**2 - t**2, 0))
        e = dx / D[:, None]
        new = p + t[:, None] * e + h[:, None] * np.stack([-e[:, 1], e[:, 0]], 1)
        new[:, 0] %= Lx
        top = base + nx
        pairs.append(np.stack([np.stack([base + np.arange(nx), top + np.arange(nx)], 1),
                               np.stack([base + q, top + np.arange(nx)], 1)], 1).reshape(-1, 2))
        X.append(new)
        R.append(rn)
        base = top
    pos = np.concatenate(X)
    rad = np.concatenate(R)
    N = len(pos)
    fixed = np.zeros(N, bool)
    fixed[:nx] = True
    pairs = np.concatenate(pairs)
    net = ContactNetwork.from_arrays(pos, rad, fixed=fixed, pairs=pairs, gravity=1.0, box_lo=[0, 0],
                                     box_hi=[Lx, pos[:, 1].max() + 1], periodic=[True, False])
    kind = np.full((N, 2), SupportKind.NONE, np.int8)
    index = np.full((N, 2), -1, np.int64)
    kind[nx:] = SupportKind.CONTACT
    index[nx:] = np.arange(2 * (N - nx)).reshape(-1, 2)
    order = np.where(fixed, -1, np.arange(N) - nx)
    return net, Support(order, kind, index, "sequential")


LSQR_ITERS = 1000   # lsqr does not converge on these ill-conditioned packs; capped, its error is reported


CPU = {}   # the best process CPU time of the last _t call, by label (on a shared machine wall time is noisy)


def _t(fn, repeat=1, label=None):
    best = cpu = np.inf
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    if label:
        CPU[label] = cpu
    return best, out




def baseline_isostatic(commit=BASELINE):
    """The isostatic module as it was at ``commit``, imported beside today's (``git show``; None if unavailable)."""
    return baseline_module("isostatic.py", "nullstress._isostatic_baseline", commit)


def bench_propagate(sizes, base=None):
    """``propagate`` end to end (plan + solve + residual, as users call it), today's against the baseline's."""
    rows = []
    for n in sizes:
        net, sup = stacked_sequential_pack(n)
        I.propagate(net, sup)                                        # compile / warm up
        tp, plan = _t(lambda: I._Plan(net, sup), 3)
        tk, _ = _t(lambda: I.propagate(net, sup, _plan=plan, residual=False), 5)
        te, r = _t(lambda: I.propagate(net, sup), 7, "now")
        M = net.n_free
        row = {"what": "propagate", "grains": M, "levels": r.levels, "plan_s": tp, "solve_no_residual_s": tk,
               "end_to_end_s": te, "end_to_end_grains_per_s": M / te, "end_to_end_cpu_s": CPU["now"],
               "end_to_end_cpu_grains_per_s": M / CPU["now"], "status": r.status,
               "amplification": r.amplification, "residual_mg": r.residual_mg}
        if base is not None:
            base.propagate(net, sup)
            tb, rb = _t(lambda: base.propagate(net, sup), 3, "base")
            row.update({"baseline_end_to_end_s": tb, "baseline_grains_per_s": M / tb, "speedup": tb / te,
                        "baseline_cpu_s": CPU["base"], "speedup_cpu": CPU["base"] / CPU["now"],
                        "max_rel_diff_vs_baseline": float(np.abs(r.normal_forces - rb.normal_forces).max()
                                                          / np.abs(rb.normal_forces).max())})
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def bench_solve(sizes, with_lsqr=True, base=None):
    rows = []
    for n in sizes:
        net, sup = stacked_sequential_pack(n)
        ts, s = _t(lambda: I.solve_forces(net), 3, "now")
        E = I.equilibrium_matrix(net)
        A = E.A.tocsc()
        b = -net.body_forces[E.free_rows].ravel()
        tsp, x = _t(lambda: spla.spsolve(A, b), 3, "spsolve")
        row = {"what": "solve_forces", "grains": net.n_free, "solve_forces_s": ts, "status": s.status,
               "residual_mg": s.residual_mg, "spsolve_s": tsp, "ratio_solve_forces_over_spsolve": ts / tsp,
               "ratio_cpu": CPU["now"] / CPU["spsolve"],
               "rel_diff_vs_spsolve": float(np.abs(x[:len(E.contacts)] - s.normal_forces[E.contacts]).max()
                                            / np.abs(x).max())}
        if base is not None:
            tb, sb = _t(lambda: base.solve_forces(net), 3, "base")
            row.update({"baseline_solve_forces_s": tb, "baseline_ratio_over_spsolve": tb / tsp,
                        "baseline_ratio_cpu": CPU["base"] / CPU["spsolve"],
                        "speedup": tb / ts, "same_status": sb.status == s.status,
                        "max_rel_diff_vs_baseline": float(np.abs(sb.normal_forces - s.normal_forces).max()
                                                          / np.abs(sb.normal_forces).max())})
        tc, c = _t(lambda: I.count(net))
        row["count_s"] = tc
        row["rank_ok"] = c["rank"] == c["dM"]
        if with_lsqr:
            tl, out = _t(lambda: spla.lsqr(A, b, atol=1e-12, btol=1e-12, iter_lim=LSQR_ITERS))
            row.update({"lsqr_s": tl, "lsqr_istop": int(out[1]), "lsqr_iters": int(out[2]),
                        "ratio_solve_forces_over_lsqr": ts / tl,
                        "lsqr_rel_err": float(np.abs(out[0][:len(E.contacts)] - s.normal_forces[E.contacts]).max()
                                              / np.abs(s.normal_forces).max())})
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def table(pr, sr):
    """The side-by-side summary: today against the baseline, and against the targets."""
    nan = float("nan")
    print(f"{'propagate N':>12} {'wall s':>8} {'grains/s':>9} {'cpu s':>8} {'cpu g/s':>9} {'base wall s':>11} "
          f"{'base cpu s':>10} {'speedup':>7} {'cpu speedup':>11}  (target >= 2e7 grains/s on 1e6, linear in N)")
    for r in pr:
        print(f"{r['grains']:>12} {r['end_to_end_s']:>8.4f} {r['end_to_end_grains_per_s']:>9.3g} "
              f"{r['end_to_end_cpu_s']:>8.4f} {r['end_to_end_cpu_grains_per_s']:>9.3g} "
              f"{r.get('baseline_end_to_end_s', nan):>11.4f} {r.get('baseline_cpu_s', nan):>10.4f} "
              f"{r.get('speedup', nan):>7.1f} {r.get('speedup_cpu', nan):>11.1f}")
    print(f"{'solve N':>12} {'solve_forces s':>14} {'spsolve s':>10} {'ratio':>6} {'cpu ratio':>9} {'baseline s':>11} "
          f"{'base ratio':>10} {'base cpu ratio':>14}  (target ratio <= 1.5)")
    for r in sr:
        print(f"{r['grains']:>12} {r['solve_forces_s']:>14.4f} {r['spsolve_s']:>10.4f} "
              f"{r['ratio_solve_forces_over_spsolve']:>6.2f} {r['ratio_cpu']:>9.2f} "
              f"{r.get('baseline_solve_forces_s', nan):>11.4f} {r.get('baseline_ratio_over_spsolve', nan):>10.2f} "
              f"{r.get('baseline_ratio_cpu', nan):>14.2f}")


def growth(rows, key):
    out = []
    for a, b in zip(rows, rows[1:]):
        out.append(float(np.log(b[key] / a[key]) / np.log(b["grains"] / a["grains"])))
    return out


def bench_lammps(n):
    from nullstress.packing.pour import PourParams, pour
    t0 = time.perf_counter()
    net = pour(PourParams(dim=2, grains=n, stiffness=1e4, seed=1))
    tl = time.perf_counter() - t0
    ts, s = _t(lambda: I.solve_forces(net))
    row = {"what": "lammps_vs_solve", "grains": net.n_free, "lammps_pour_and_relax_s": tl,
           "lammps_residual_mg": net.max_residual(), "solve_forces_s": ts, "solve_status": s.status,
           "solve_residual_mg": s.residual_mg, "ratio_lammps_over_solve": tl / ts}
    print(json.dumps(row), flush=True)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--small", action="store_true", help="smallest sizes only (a check that it works)")
    ap.add_argument("--lammps", type=int, default=0, metavar="N", help="also time LAMMPS on an N-grain pack")
    ap.add_argument("--propagate", type=int, nargs="+", metavar="N", help="only time propagate at these sizes")
    ap.add_argument("--green-lammps", metavar="IN.h5", help="only the ensemble floor profile of the isostatic "
                    "reference (LowestBasis) on this LAMMPS pack, sources at --height diameters")
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline (the isostatic.py of commit "
                    f"{BASELINE}, read with git) printed side by side")
    ap.add_argument("--height", type=float, nargs="+", default=[10.0])
    ap.add_argument("--sources", type=int, default=50)
    a = ap.parse_args(argv)
    if a.green_lammps:
        rows = green_lammps(a.green_lammps, a.height, a.sources)
        print(json.dumps({"profile_x": rows[-1]["profile_x"], "profile": rows[-1]["profile"]}))
        return
    base = None if a.no_baseline else baseline_isostatic()
    if a.propagate:
        pr = bench_propagate(a.propagate, base)
        print(json.dumps({"propagate_growth_exponent": growth(pr, "end_to_end_s")}))
        table(pr, [])
        return
    if a.small:
        pr = bench_propagate([10_000, 40_000], base)
        sr = bench_solve([2_000, 8_000], base=base)
    else:
        pr = bench_propagate([100_000, 1_000_000], base)
        sr = bench_solve([10_000, 100_000], with_lsqr=True, base=base)
    print(json.dumps({"propagate_growth_exponent": growth(pr, "end_to_end_s"),
                      "solve_forces_growth_exponent": growth(sr, "solve_forces_s"),
                      "count_growth_exponent": growth(sr, "count_s")}))
    table(pr, sr)
    if a.lammps:
        bench_lammps(a.lammps)



def green_lammps(path, heights=(10.0,), n_sources=50, seed=0):
    """Ensemble floor profile of the isostatic reference (``LowestBasis``) on a LAMMPS pack, sources at each
    height (diameters) above the floor, against the mean-field cone ``±sqrt(lambda) h`` (§4.2)."""
    from nullstress import io, meanfield
    net = io.read_network(path)
    for _ in range(50):                                  # rattlers (fewer than d contacts) carry nothing
        bad = ~net.fixed & (net.coordination() < net.dim)
        if not bad.any():
            break
        net = net.filter(~bad)
    t0 = time.perf_counter()
    B = I.LowestBasis(net)
    t_basis = time.perf_counter() - t0
    sup = B.support
    tau = meanfield.geometric_tensor(net, sup, "bulk")
    ax = meanfield.axial(tau.tau)
    ns = meanfield.null_stress(tau.tau) if net.dim == 2 else None
    print(json.dumps({"what": "green_lammps_reference", "file": str(path), "grains": net.n_free, "basis": B.report,
                      "basis_s": t_basis, "lambda": ax.lam, "cone_offset_over_h": float(np.sqrt(max(ax.lam, 0))),
                      "cone_half_angle_deg": ax.cone_half_angle_deg, "axial_deviation": ax.deviation,
                      "null_stress_angles_deg": None if ns is None else np.asarray(ns.angles_deg).tolist(),
                      "null_stress_ray_offsets_over_h": None if ns is None else
                      np.tan(np.radians(np.asarray(ns.angles_deg))).tolist()}), flush=True)
    d0, v = net.mean_diameter, net.vertical
    pts0, _ = I.boundary_forces(net, np.zeros(net.n_contacts), np.zeros(net.n_walls))
    base = pts0[:, v].min()
    hgt = (net.positions[:, v] - base) / d0
    rng = np.random.default_rng(seed)
    F = np.zeros(net.dim)
    F[v] = -net.mean_weight
    Lx = (net.box_hi - net.box_lo)[0]
    bins = np.arange(-np.floor(Lx / 2 / d0) - 0.5, np.floor(Lx / 2 / d0) + 0.51, 1.0)
    x = 0.5 * (bins[1:] + bins[:-1])
    rows = []
    for h in heights:
        cand = np.nonzero(~net.fixed & (np.abs(hgt - h) < 0.5))[0]
        src = np.sort(rng.choice(cand, size=min(n_sources, len(cand)), replace=False))
        profs, absum, neg, sumrule, anch = [], [], [], 0.0, 0.0
        for s in src:
            r = I.green_function(net, B, s, F)
            pts, fb = I.boundary_forces(net, r.normal_forces, r.wall_normal_forces)
            sumrule = max(sumrule, float(np.linalg.norm(fb.sum(axis=0) - F) / net.mean_weight))
            anch = max(anch, float(np.abs(r.anchor_force).max() / net.mean_weight))
            off = pts[:, 0] - net.positions[s, 0]
            off -= Lx * np.round(off / Lx) if net.periodic[0] else 0.0
            down = -fb[:, v] / net.mean_weight
            profs.append(np.histogram(off / d0, bins=bins, weights=down)[0])
            absum.append(np.abs(down).sum())
            neg.append(-down[down < 0].sum() / np.abs(down).sum())
        p = np.mean(profs, axis=0)
        hh = float(np.mean(hgt[src]))
        half = np.nonzero(p >= 0.5 * p.max())[0]
        left, right = x < 0, x > 0
        row = {"what": "green_lammps", "height": h, "sources": int(len(src)), "mean_source_height": hh,
               "sum_rule_max_dev_mg": sumrule, "anchor_max_mg": anch, "profile_sum": float(p.sum()),
               "fwhm_over_h": float((x[half[-1]] - x[half[0]] + 1) / hh),
               "two_peak_index_p0_over_peak": float(p[np.argmin(np.abs(x))] / p.max()),
               "peak_offsets_over_h": [float(x[left][np.argmax(p[left])] / hh), float(x[right][np.argmax(p[right])] / hh)],
               "sum_abs_p_mean": float(np.mean(absum)), "sum_abs_p_median": float(np.median(absum)),
               "negative_fraction_mean": float(np.mean(neg)), "negative_fraction_median": float(np.median(neg)),
               "profile_x": x.tolist(), "profile": np.round(p, 4).tolist()}
        print(json.dumps({k: v for k, v in row.items() if k not in ("profile_x", "profile")}), flush=True)
        rows.append(row)
    return rows

if __name__ == "__main__":
    main()
