"""Cost of LAMMPS's contact kernels on one static pack: `pair granular` (hooke, the package's law) against
`pair gran/hooke` (the same normal law, F = k_n overlap - m_eff eta v_n, no tangential force), side by side
on the same frictionless pack, alternating, in one run. Prints ms per MD step; not a timed test.

    python benchmarks/pair_kernel.py                    # 2D, 2000 disks, periodic 50 d, kappa 1e4, seed 3
    python benchmarks/pair_kernel.py --grains 500 --steps 500

Why it matters: FIRE (settle_fire.lmp) minimises on gran/hooke, and a FIRE iteration on a static pack was
~3.5 MD steps of the fall, most of it `Pair` (benchmarks/README.md).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grains", type=int, default=2000)
    ap.add_argument("--width", type=float, default=50.0)
    ap.add_argument("--stiffness", type=float, default=1e4)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--steps", type=int, default=2000, help="MD steps per timing (after 200 unmeasured)")
    ap.add_argument("--repeats", type=int, default=3, help="alternations of the two kernels")
    a = ap.parse_args(argv)
    from nullstress.packing.pour import PourParams, load_session, pour
    with tempfile.TemporaryDirectory() as tmp:
        net = pour(PourParams(dim=2, grains=a.grains, width=a.width, sides="periodic", stiffness=a.stiffness,
                              seed=a.seed, settle="fire"))
        sim, _ = load_session(net, phase=3, log=Path(tmp) / "kernel.log")
        try:
            kn, etan, law = sim.number("kn"), sim.number("etan"), sim.variable("law")
            sim.command("uncompute cpl")   # compute pair/local reads pair granular's fields

            def timed():
                sim.command("run 200")
                t0 = time.perf_counter()
                sim.command(f"run {a.steps}")
                return 1e3 * (time.perf_counter() - t0) / a.steps

            rows = {"granular": [], "gran/hooke": []}
            for _ in range(a.repeats):
                sim.command("pair_style granular")
                sim.command(f"pair_coeff * * {law}")
                rows["granular"].append(timed())
                sim.command(f"pair_style gran/hooke {kn!r} 0.0 {etan!r} 0.0 0.0 0")
                sim.command("pair_coeff * *")
                rows["gran/hooke"].append(timed())
        finally:
            sim.close()
    print(f"# 2D, {a.grains} disks, periodic {a.width:g} d, kappa {a.stiffness:g}, seed {a.seed}: static pack "
          f"({net.n_contacts} contacts), {a.steps} MD steps per timing, one rank")
    print(f"{'pair style':>12} " + " ".join(f"{'ms/step':>8}" for _ in range(a.repeats)))
    for k, v in rows.items():
        print(f"{k:>12} " + " ".join(f"{x:>8.3f}" for x in v))
    g, h = min(rows["granular"]), min(rows["gran/hooke"])
    print(f"granular / gran/hooke (fastest of each): {g / h:.2f}x")
    return 0


if __name__ == "__main__":
    from nullstress.errors import run_unwinding
    sys.exit(run_unwinding(main, "benchmarks/pair_kernel.py"))
