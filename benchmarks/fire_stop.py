"""What a stop inside a FIRE stage costs: the same two-rank continuation uninterrupted and stopped inside its
kappa 1e5 stage's FIRE (then resumed from the partial file, `nullstress pack --resume`), side by side in one
run. Prints the stage's FIRE iterations of both, their ratio, and the two final packs (Z_bulk, phi, excess per
grain, how far the grains differ); not a timed test.

    python benchmarks/fire_stop.py                          # 2D, 2000 disks, periodic 40 d, kappa 1e4 -> 1e5, seed 1
    python benchmarks/fire_stop.py --grains 4000 --width 50 --stops 5000 10000

The stops are made deterministic with the partial file of a FIRE out of its budget: the stopped run's 1e5
stage gets `--fire-maxiter` = each stop's cumulative iteration count in turn, and the last resume the full
budget. A SIGTERM stop writes the same partial file (docs/lammps.md "Stopping inside a stage").
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def pack(args, out, budget=None, resume=False):
    cmd = [sys.executable, "-m", "nullstress", "pack", "--dim", "2", "--grains", str(args.grains), "--sides",
           "periodic", "--width", str(args.width), "--seed", str(args.seed), "--settle", "fire", "--np", "2",
           "--from-stiffness", "1e4", "--stiffness", "1e5", "--stages", "all", "--out", str(out)]
    if budget is not None:
        cmd += ["--fire-maxiter", str(budget)]
    if resume:
        cmd += ["--resume"]
    return subprocess.run(cmd, capture_output=True, text=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grains", type=int, default=2000)
    ap.add_argument("--width", type=float, default=40.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--stops", type=int, nargs="+", default=[5000],
                    help="the 1e5 stage's cumulative FIRE iterations at each stop (default 5000)")
    a = ap.parse_args(argv)
    from nullstress import io
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        r = pack(a, t / "whole.h5")
        if r.returncode:
            sys.exit(f"fire_stop.py: the uninterrupted pour failed: {r.stderr.strip().splitlines()[-1]}")
        # the stopped run starts from the same 1e4 stage file (its 1e5 stage alone has the budgets below)
        shutil.copy(t / "whole.kappa1e+04.h5", t / "cut.kappa1e+04.h5")
        for n in a.stops:   # FIRE of the 1e5 stage stopped at n iterations: its partial file kept
            r = pack(a, t / "cut.h5", budget=n, resume=True)
            if r.returncode == 0 or not list(t.glob("cut.partial.kappa*.h5")):
                sys.exit(f"fire_stop.py: no stop at {n} iterations (the stage converged first?): {r.stderr[-300:]}")
        r = pack(a, t / "cut.h5", resume=True)
        if r.returncode:
            sys.exit(f"fire_stop.py: the resumed pour failed: {r.stderr.strip().splitlines()[-1]}")
        w, c = io.read_network(t / "whole.h5"), io.read_network(t / "cut.h5")
        fw, fc = w.metadata["stage_fire_iterations"][-1], c.metadata["stage_fire_iterations"][-1]
        print(f"# benchmarks/fire_stop.py: 2D, {a.grains} disks, periodic W = {a.width:g}, seed {a.seed}, "
              f"kappa 1e4 -> 1e5, two ranks; stops inside the 1e5 stage's FIRE at {a.stops} iterations")
        print(f"recorded stops: kappa {c.metadata['fire_stop_kappa']} iterations {c.metadata['fire_stop_iterations']}")
        print(f"1e5 stage FIRE iterations: uninterrupted {fw}, with {len(a.stops)} stop(s) {fc}: ratio "
              f"{fc / fw:.3f} ({fc - fw:+d} iterations)")
        for name, n in (("uninterrupted", w), ("stopped", c)):
            s = n.summary()
            print(f"{name}: residual {n.max_residual():.2e} m g, contacts {n.n_contacts}, Z_bulk {s['Z_bulk']:.4f}, "
                  f"phi {s['packing_fraction']:.4f}, excess per grain {s['excess_per_grain']:.4f}")
        u = np.linalg.norm(c.minimum_image(c.positions - w.positions), axis=1) / w.mean_diameter
        print(f"grain positions, stopped - uninterrupted: median {np.median(u):.3g} d, max {u.max():.3g} d")


if __name__ == "__main__":
    main()
