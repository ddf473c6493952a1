"""FIRE with equal masses (issue 12: fewer FIRE iterations per stage?). Not a timed test: FIRE iterations do not
depend on the machine's load.

The static pack is a minimum of elastic plus gravitational energy, which does not depend on the grains' masses:
during FIRE gravity is ``fix efield`` on a charge q = m (set before the minimisation) and the walls are
``fix addforce``, and ``gran/hooke`` without damping uses no mass. So the masses FIRE integrates with are free.
Real masses of a polydisperse pack (uniform:0.2: diameters 0.8-1.2, masses ∝ d^dim, a ratio of 2.25 in 2D and
3.4 in 3D) give the lightest grains the highest frequencies, which bound FIRE's time step; equal masses (the mean
mass, ``set group all mass``) remove that spread. The real masses are put back (from q) before the md static
test. Whether the minimum FIRE reaches is the same kind of pack is printed beside the counts (paired seeds).

    python benchmarks/fire_mass.py                                 # 2D, 2000 disks, W = 50, 1e4 -> 1e6, seeds 1-3
    python benchmarks/fire_mass.py --dim 3 --grains 1500 --width 10 --seeds 1

Variants: ``default`` (settle_fire.lmp as it is), ``equal`` (equal masses during FIRE), ``equal-t14`` (equal
masses and FIRE's ``tmax`` 14 instead of 10: the lightest grain no longer sets the stable step). Writes nothing
outside a temporary folder; prints one row per variant and seed and the paired ratios.
"""
from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nullstress import engine
from nullstress.errors import SettleError
from nullstress.packing.pour import PourParams, pour

from fire_stall import edited_inputs  # noqa: E402  (benchmarks/ is the script's folder)

EQUAL = [(r"^min_style       fire", "set             group all mass $(c_mave)\nmin_style       fire"),
         (r"^unfix           fireg", "variable        firemreal atom q\nset             group all mass v_firemreal\n"
                                     "unfix           fireg")]
VARIANTS = {"default": ({}, []), "equal": ({}, EQUAL), "equal-t14": ({"fire_tmax": 14.0}, EQUAL)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--grains", type=int, default=2000)
    ap.add_argument("--width", type=float, default=50.0)
    ap.add_argument("--stiffness", type=float, default=1e6)
    ap.add_argument("--from-stiffness", type=float, default=1e4)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--np", type=int, default=1)
    ap.add_argument("--pool", nargs="+", type=Path, metavar="FILE",
                    help="pour nothing: pool the rows of earlier outputs of this script (same case) and print the "
                         "paired ratios over all their seeds, with the geometric mean and its standard error")
    a = ap.parse_args(argv)
    if a.pool:
        return pool(a.pool)
    print(f"# {a.dim}D frictionless, {a.grains} grains, periodic W = {a.width:g}, kappa {a.from_stiffness:g} -> "
          f"{a.stiffness:g} (x10 stages), {a.np} rank(s), seeds {a.seeds}; lammps {engine.Simulation().version}")
    print(f"{'variant':<10} {'seed':>4} {'FIRE its by stage':<28} {'total':>8} {'residual':>9} {'Z_bulk':>7} "
          f"{'phi':>7} {'excess/M':>8} {'wall s':>7}")
    res = {}
    for seed in a.seeds:
        for v in a.variants:
            kw, edits = VARIANTS[v]
            with tempfile.TemporaryDirectory(prefix="nullstress-firemass-") as tmp:
                old, engine.INPUTS = engine.INPUTS, edited_inputs(Path(tmp), edits)
                t0 = time.perf_counter()
                try:
                    net = pour(PourParams(dim=a.dim, grains=a.grains, width=a.width, seed=seed, sides="periodic",
                                          settle="fire", stiffness=a.stiffness, from_stiffness=a.from_stiffness,
                                          fire_maxiter=2_000_000, **kw), log=Path(tmp) / "pour.log", nprocs=a.np)
                except SettleError as e:
                    print(f"{v:<10} {seed:>4} not static: {e}", flush=True)
                    continue
                finally:
                    engine.INPUTS = old
                wall = time.perf_counter() - t0
            md, s = net.metadata, net.summary()
            its = md["stage_fire_iterations"]
            res[(v, seed)] = (sum(its), s)
            print(f"{v:<10} {seed:>4} {str(its):<28} {sum(its):>8d} {net.max_residual():>9.2e} {s['Z_bulk']:>7.4f} "
                  f"{s['packing_fraction']:>7.4f} {s['excess_per_grain']:>8.4f} {wall:>7.1f}", flush=True)
    print("\n# paired against default (same seed): FIRE iterations default / variant; Z_bulk, phi, excess/M "
          "variant - default")
    for v in a.variants:
        if v == "default":
            continue
        pairs = [s for s in a.seeds if (v, s) in res and ("default", s) in res]
        if not pairs:
            continue
        r = [res[("default", s)][0] / res[(v, s)][0] for s in pairs]
        d = {k: [res[(v, s)][1][k] - res[("default", s)][1][k] for s in pairs]
             for k in ("Z_bulk", "packing_fraction", "excess_per_grain")}
        print(f"{v:<10} seeds {pairs}: ratio {', '.join(f'{x:.2f}' for x in r)}; "
              + "; ".join(f"{k} {', '.join(f'{x:+.4f}' for x in vals)}" for k, vals in d.items()))


def pool(files):
    """Paired default / variant FIRE iterations over every seed of ``files`` (rows as this script prints them)."""
    rows = {}
    for f in files:
        print(f"# from {f}: {Path(f).read_text().splitlines()[0].lstrip('# ')}")
        for ln in Path(f).read_text().splitlines():
            m = re.match(r"^(\S+)\s+(\d+)\s+\[[\d, ]+\]\s+(\d+)\s", ln)
            if m:
                rows[(m[1], int(m[2]))] = int(m[3])
    for v in sorted({k[0] for k in rows} - {"default"}):
        seeds = sorted(s for (w, s) in rows if w == v and ("default", s) in rows)
        lr = np.log([rows[("default", s)] / rows[(v, s)] for s in seeds])
        sem = lr.std(ddof=1) / np.sqrt(len(lr)) if len(lr) > 1 else float("nan")
        print(f"{v}: {len(seeds)} paired seeds {seeds}; default / {v} FIRE iterations "
              f"{', '.join(f'{x:.2f}' for x in np.exp(lr))}; geometric mean {np.exp(lr.mean()):.3f} "
              f"(log mean {lr.mean():+.3f} ± {sem:.3f} sem: x/÷ {np.exp(sem):.2f}); "
              f"more iterations with {v} on {int((lr < 0).sum())} of {len(lr)} seeds")
    return 0


if __name__ == "__main__":
    from nullstress.errors import run_unwinding
    sys.exit(run_unwinding(main, "benchmarks/fire_mass.py"))
