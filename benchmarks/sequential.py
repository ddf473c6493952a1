"""Benchmark of geometric sequential deposition: grains per second in 2D and 3D against N (cost linear in N),
beside the LAMMPS pour-and-settle time of the same N (and the rain protocol, once it exists), as a ratio.
Prints a table; not a timed test.

    python benchmarks/sequential.py                          # the issue's table: N = 1e3 1e4 1e5, 2D and 3D
    python benchmarks/sequential.py --sizes 1000             # smallest size only (a quick check that it works)
    python benchmarks/sequential.py --sizes 1000 --lammps 1000   # also pour the same N in LAMMPS (slow)

``--baseline`` (default on) also deposits the same packs with the deposition code of commit ``BASELINE``
(read with ``git show``, before the compiled loop was split into kernels with a geometry record) in the
same run, and prints the time ratio and whether the packs are bit-identical.

Widths: 2D periodic width 100, 3D periodic 30 x 30 (so N = 1e5 is a pile ~1000 and ~110 diameters high);
uniform:0.2 radii, rough floor. ``inner`` counts the compiled deposition loop only; ``total`` adds the floor,
the network assembly (``ContactNetwork.from_arrays``) and the self-weight check. The JIT is warmed first.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from nullstress.errors import InputError
from nullstress.packing.sequential import sequential
from _baseline import BASELINE, baseline_module  # noqa: E402  (benchmarks/ is the script's folder)



def baseline_sequential(commit=BASELINE):
    """``packing/sequential.py`` as it was at ``commit``, imported beside today's (None if git fails)."""
    return baseline_module("packing/sequential.py", "nullstress.packing._sequential_baseline", commit)


def same_pack(a, b):
    (na, sa), (nb, sb) = a, b
    return all(np.array_equal(x, y) for x, y in [(na.positions, nb.positions), (na.radii, nb.radii),
                                                 (na.pairs, nb.pairs), (na.normals, nb.normals),
                                                 (sa.kind, sb.kind), (sa.index, sb.index)])


def bench(dim, n, width, seed=1, base=None):
    t0 = time.perf_counter()
    net, sup = sequential(dim, n, width, seed=seed, sides="periodic", floor="rough")
    total = time.perf_counter() - t0
    inner = net.metadata["deposit_time_s"]
    row = {"dim": dim, "N": n, "inner_s": inner, "total_s": total, "inner_per_s": n / inner,
           "total_per_s": n / total, "excess": net.counts()["excess_total"]}
    if base is not None:
        bn, bs = base.sequential(dim, n, width, seed=seed, sides="periodic", floor="rough")
        row.update({"base_inner_s": bn.metadata["deposit_time_s"], "identical": same_pack((net, sup), (bn, bs))})
    return row


def lammps_pour(n, protocol="bulk"):
    from nullstress.packing.pour import PourParams, pour
    t0 = time.perf_counter()
    pour(PourParams(dim=2, grains=n, seed=1, protocol=protocol))
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--lammps", type=int, nargs="*", default=[], metavar="N",
                    help="also time the LAMMPS pour (2D, default width) of these N; the ratio is per N")
    ap.add_argument("--no-baseline", action="store_true",
                    help=f"skip the deposition code of commit {BASELINE} (read with git) printed side by side")
    a = ap.parse_args(argv)
    widths = {2: 100.0, 3: 30.0}
    base = None if a.no_baseline else baseline_sequential()
    for dim in a.dims:
        sequential(dim, 50, widths[dim], seed=0, sides="periodic")  # compile / load the JIT cache
        if base is not None:
            base.sequential(dim, 50, widths[dim], seed=0, sides="periodic")
    rows = [bench(dim, n, widths[dim], base=base) for dim in a.dims for n in a.sizes]
    print(f"{'dim':>3} {'N':>8} {'inner s':>9} {'total s':>9} {'inner grains/s':>15} {'total grains/s':>15} "
          f"{'us/grain':>9} {'excess':>6}" + (f" {'base inner s':>12} {'base/now':>8} {'identical':>9}" if base else ""))
    for r in rows:
        line = (f"{r['dim']:>3} {r['N']:>8} {r['inner_s']:>9.3f} {r['total_s']:>9.3f} {r['inner_per_s']:>15.4g} "
                f"{r['total_per_s']:>15.4g} {1e6 * r['inner_s'] / r['N']:>9.2f} {r['excess']:>6}")
        if base is not None:
            line += f" {r['base_inner_s']:>12.3f} {r['base_inner_s'] / r['inner_s']:>8.2f} {str(r['identical']):>9}"
        print(line)
    print("targets: >= 1e5 grains/s in 2D, >= 2e4 grains/s in 3D on one core; cost linear in N (us/grain flat); "
          "packs bit-identical to the baseline's")
    for n in a.lammps:
        seq_t = bench(2, n, 20.0)["total_s"]
        bulk = lammps_pour(n, "bulk")
        line = f"2D N={n}: sequential {seq_t:.3f} s, LAMMPS bulk pour+settle {bulk:.1f} s, ratio {bulk / seq_t:.3g}"
        try:
            rain = lammps_pour(n, "rain")
            line += f"; LAMMPS rain {rain:.1f} s, rain/bulk {rain / bulk:.3g}"
        except (InputError, TypeError, ValueError) as exc:
            line += f"; rain protocol not available ({str(exc).splitlines()[0][:60]})"
        print(line)


if __name__ == "__main__":
    main()
