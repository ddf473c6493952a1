"""Benchmark of `nullstress pack`: time to static vs N, cost per atom-step, 1 vs 2 MPI ranks, Python share,
and the ratio to LAMMPS's own granular benchmark (bench/in.chute of the wheel, 32000 spheres,
gran/hooke/history). Prints a table; not a timed test.

    python benchmarks/pack.py                       # the issue's table: 2D N = 500 1000 2000 4000, 1 and 2 ranks
    python benchmarks/pack.py --sizes 500 --ranks 1 # smallest size only (a quick check that it works)

Where the time goes is read from the LAMMPS log of each run (the "MPI task timing breakdown" of every settle
chunk, summed): Pair (contact forces), Neigh, Comm, Modify (fixes: walls, gravity, integration, viscous),
Output, Other. The Python share is wall time minus LAMMPS loop time, over wall time.
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nullstress import engine
from nullstress.packing.pour import PourParams, pour

_LOOP = re.compile(r"^Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms", re.M)
_SECT = re.compile(r"^(Pair|Neigh|Comm|Output|Modify|Other)\s+\|\s+(?:(\S+)\s+\|\s+(\S+)\s+\|\s+(\S+)\s+\|\s+\S+\s+\||\s+\|\s+(\S+)\s+\|\s+\|\s+\|)", re.M)


def parse_log(text):
    """(loop seconds, atom-steps, {section: seconds}) summed over every run of a LAMMPS log."""
    loop = sum(float(m.group(1)) for m in _LOOP.finditer(text))
    atom_steps = sum(int(m.group(3)) * int(m.group(4)) for m in _LOOP.finditer(text))
    sect = {}
    for m in _SECT.finditer(text):
        v = m.group(3) if m.group(3) else m.group(5)  # average over ranks
        sect[m.group(1)] = sect.get(m.group(1), 0.0) + float(v)
    return loop, atom_steps, sect


def bench_pack(n, nprocs, width, tmp):
    log = Path(tmp) / f"pack_{n}_{nprocs}.log"
    t0 = time.perf_counter()
    net = pour(PourParams(dim=2, grains=n, width=width, seed=1), log=log, nprocs=nprocs)
    wall = time.perf_counter() - t0
    loop, atom_steps, sect = parse_log(log.read_text())
    return {"N": n, "ranks": nprocs, "steps": net.metadata["lammps_steps"], "wall_s": wall,
            "us_atom_step": 1e6 * loop / atom_steps if atom_steps else float("nan"),
            "python_share": (wall - loop) / wall, "sections": sect, "loop_s": loop,
            "residual": net.max_residual()}


def bench_chute(nprocs, tmp):
    bench = Path(engine.lammps_module().__file__).parent / "share" / "lammps" / "bench"
    log = Path(tmp) / f"chute_{nprocs}.log"
    cmd = [str(engine.lmp_path()), "-in", "in.chute", "-log", str(log), "-screen", "none"]
    if nprocs > 1:
        cmd = [str(engine.mpirun_path()), "-np", str(nprocs)] + cmd
    subprocess.run(cmd, cwd=bench, check=True)
    loop, atom_steps, sect = parse_log(log.read_text())
    return {"us_atom_step": 1e6 * loop / atom_steps, "sections": sect, "loop_s": loop}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000, 4000])
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--aspect", type=float, default=2.0, help="pile height / width (2D); width = sqrt(N/aspect/0.85)")
    ap.add_argument("--no-chute", action="store_true", help="skip LAMMPS's in.chute reference")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        chute = {} if args.no_chute else {p: bench_chute(p, tmp) for p in args.ranks}
        rows = []
        for n in args.sizes:
            width = float(np.ceil(np.sqrt(n / args.aspect / 0.85)))
            for p in args.ranks:
                rows.append(bench_pack(n, p, width, tmp))
                r = rows[-1]
                print(f"# N={n} ranks={p} done in {r['wall_s']:.1f} s", file=sys.stderr, flush=True)
    print(f"{'N':>6} {'ranks':>5} {'steps':>8} {'wall s':>8} {'us/atom-step':>12} {'python %':>8} "
          f"{'vs chute':>8} {'Pair %':>6} {'Modify %':>8} {'Neigh %':>7} {'Comm %':>6} {'Other %':>7}")
    for r in rows:
        s, L = r["sections"], r["loop_s"]
        ratio = r["us_atom_step"] / chute[r["ranks"]]["us_atom_step"] if r["ranks"] in chute else float("nan")
        pct = lambda k: 100 * s.get(k, 0.0) / L if L else float("nan")  # noqa: E731
        print(f"{r['N']:>6} {r['ranks']:>5} {r['steps']:>8} {r['wall_s']:>8.2f} {r['us_atom_step']:>12.3f} "
              f"{100 * r['python_share']:>8.2f} {ratio:>8.2f} {pct('Pair'):>6.1f} {pct('Modify'):>8.1f} "
              f"{pct('Neigh'):>7.1f} {pct('Comm'):>6.1f} {pct('Other'):>7.1f}")
    for p, c in chute.items():
        s, L = c["sections"], c["loop_s"]
        print(f"in.chute ranks={p}: {c['us_atom_step']:.3f} us/atom-step; Pair {100 * s.get('Pair', 0) / L:.1f} %, "
              f"Modify {100 * s.get('Modify', 0) / L:.1f} %, Neigh {100 * s.get('Neigh', 0) / L:.1f} %")
    if len(args.sizes) > 1:
        one = [r for r in rows if r["ranks"] == args.ranks[0]]
        k = np.polyfit(np.log([r["N"] for r in one]), np.log([r["wall_s"] for r in one]), 1)[0]
        print(f"time to static grows as N^{k:.2f} (ranks={args.ranks[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
