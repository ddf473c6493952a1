"""Benchmark of `nullstress pack`: time to static vs N, cost per atom-step, 1 vs 2 MPI ranks, Python share,
and the ratio to LAMMPS's own granular benchmark (bench/in.chute of the wheel, 32000 spheres,
gran/hooke/history). Prints a table; not a timed test.

    python benchmarks/pack.py                       # the issue's table: 2D N = 500 1000 2000 4000, 1 and 2 ranks
    python benchmarks/pack.py --sizes 500 --ranks 1 # smallest size only (a quick check that it works)
    python benchmarks/pack.py --compare --sizes 2000 --kappa 1e4 1e6 --seeds 1   # settle routes side by side

``--compare`` pours the same N, kappa and seed with each settle route (``md``: today's damped dynamics;
``fire``: FIRE after half the fall; ``fire-cont``: FIRE, poured at ``--from-stiffness`` and raised x10 per
step, or by each of ``--factors``; ``fire-base`` and ``fire-cont-base``: the same with the ``lammps_inputs/`` of
``--baseline-commit`` (default ``8a811c8``, before the FIRE wall law was restricted to a wall zone), to show the
cost per FIRE iteration side by side) and prints force evaluations (LAMMPS steps; one FIRE iteration is one step), wall time, the residual
reached, Z (bulk), phi (bulk), excess per grain and two P(f) moments, with the ratio of force evaluations
to ``md`` of the same case; with several seeds, the paired statistics of each route against ``md``.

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
from nullstress.errors import SettleError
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


ROUTES = {"md": {"settle": "md"}, "fire": {"settle": "fire"}, "fire-cont": {"settle": "fire", "from_stiffness": None},
          "md-cont": {"settle": "md", "from_stiffness": None}, "fire-base": {"settle": "fire"},
          "fire-cont-base": {"settle": "fire", "from_stiffness": None}}
#: lammps_inputs/ of the ``*-base`` routes: the commit before the FIRE wall zone (settle_fire.lmp applied the
#: wall law's atom-style formulas to every grain)
INPUTS_BASELINE = "8a811c8"
_MIN = re.compile(r"^Loop time of (\S+) on \d+ procs for (\d+) steps with \d+ atoms\s+\S+% CPU use[^\n]*\n\s*"
                  r"\nMinimization stats", re.M)


def baseline_inputs(tmp, commit=INPUTS_BASELINE):
    """``lammps_inputs/`` as it was at ``commit`` (``git archive``) in ``tmp``; None outside a checkout."""
    root = Path(__file__).resolve().parents[1]
    out = Path(tmp) / f"inputs_{commit}"
    if not out.exists():
        try:
            tar = subprocess.run(["git", "-C", str(root), "archive", commit, "lammps_inputs"], check=True,
                                 capture_output=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
        out.mkdir()
        subprocess.run(["tar", "-x", "-C", str(out)], input=tar, check=True)
    return out / "lammps_inputs"


def fire_cost(text):
    """(FIRE iterations, LAMMPS loop seconds of the minimisations) summed over a log."""
    ms = _MIN.findall(text)
    return sum(int(n) for _, n in ms), sum(float(t) for t, _ in ms)


def bench_route(n, kappa, seed, route, width, nprocs, from_kappa, tmp, dim=2, sides="walls", friction=0.0,
                factor=None, tmax=None, baseline=INPUTS_BASELINE, sort=None):
    kw = dict(ROUTES[route])
    if tmax is not None:
        kw["fire_tmax"] = float(tmax)
    if sort is not None:
        kw["sort_every"] = int(sort)
    if friction > 0 and kw.get("settle") == "fire":
        print(f"# {route}: FIRE needs frictionless contacts (--friction {friction:g}): skipped", file=sys.stderr)
        return None
    if "from_stiffness" in kw:
        if not kappa > from_kappa:
            return None
        kw["from_stiffness"] = from_kappa
        if factor is not None:
            kw["continuation_factor"] = float(factor)
    label = ((route if factor is None else f"{route}x{factor:g}") + ("" if tmax is None else f"-t{tmax:g}")
             + ("" if sort is None else f"-s{sort:d}"))
    log = Path(tmp) / f"{label}_{n}_{kappa:g}_{seed}_{nprocs}.log"
    inputs = engine.INPUTS
    if route.endswith("-base"):
        inputs = baseline_inputs(tmp, baseline)
        if inputs is None:
            print(f"# {route}: commit {baseline} not available (not a git checkout): skipped", file=sys.stderr)
            return None
    old, engine.INPUTS = engine.INPUTS, inputs
    try:
        t0 = time.perf_counter()
        net = pour(PourParams(dim=dim, grains=n, width=width, seed=seed, stiffness=kappa, sides=sides,
                              friction=friction, **kw),
                   log=log, nprocs=nprocs)
        wall = time.perf_counter() - t0
    except SettleError as exc:   # a route that misses the static criterion is a result: say so, go on
        print(f"# N={n} kappa={kappa:g} seed={seed} {label} ranks={nprocs}: refused after "
              f"{time.perf_counter() - t0:.0f} s: {exc}", file=sys.stderr, flush=True)
        return None
    finally:
        engine.INPUTS = old
    text = log.read_text()
    fit, fsec = fire_cost(text)
    loop, _, _ = parse_log(text)
    s = net.summary()
    f = np.asarray(net.normal_forces, float)
    f = f / f.mean()
    md = net.metadata
    return {"N": n, "kappa": kappa, "seed": seed, "route": label, "ranks": nprocs, "evals": md["lammps_steps"],
            "fire_iterations": md.get("fire_iterations", 0), "wall_s": wall, "residual": net.max_residual(),
            "Z": s["Z"], "Z_bulk": s["Z_bulk"], "phi": s["packing_fraction"], "excess": s["excess_per_grain"],
            "f2": float(np.mean(f ** 2)), "p_small": float(np.mean(f < 0.2)), "forces": f,
            "stages": md.get("stage_steps"),
            "fire_ms_it": 1e3 * fsec / fit if fit else float("nan"),
            "dyn_ms_step": 1e3 * (loop - fsec) / (md["lammps_steps"] - fit) if md["lammps_steps"] > fit else float("nan")}


def compare(args):
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            width = args.width or float(np.ceil(np.sqrt(n / args.aspect / 0.85)))
            for kappa in args.kappa:
                for seed in args.seeds:
                    for route in args.routes:
                        # continuation routes once per --factors value (labelled route x factor); others once
                        cont = "from_stiffness" in ROUTES[route] and args.factors
                        tms = args.fire_tmax if (args.fire_tmax and ROUTES[route]["settle"] == "fire") else [None]
                        sorts = args.sort_every if (args.sort_every and not route.endswith("-base")) else [None]
                        for factor, tmax, sort in ((f, t, s) for f in (args.factors if cont else [None])
                                                   for t in tms for s in sorts):
                            for p in args.ranks:
                                r = bench_route(n, kappa, seed, route, width, p, args.from_stiffness, tmp,
                                                dim=args.dim, sides=args.sides, friction=args.friction,
                                                factor=factor, tmax=tmax, baseline=args.baseline_commit, sort=sort)
                                if r is None:
                                    continue
                                rows.append(r)
                                print(f"# N={n} kappa={kappa:g} seed={seed} {r['route']} ranks={p}: {r['evals']} "
                                      f"evals, {r['wall_s']:.1f} s", file=sys.stderr, flush=True)
    print(f"{'N':>6} {'kappa':>7} {'seed':>4} {'route':>14} {'ranks':>5} {'evals':>8} {'FIRE it':>7} {'md/evals':>8} "
          f"{'wall s':>8} {'FIRE ms/it':>10} {'MD ms/step':>10} {'residual':>9} {'Z':>6} {'Z_bulk':>6} {'phi':>6} "
          f"{'excess':>8} {'<f2>':>6} {'P(f<.2)':>7}")
    for r in rows:
        ref = [q for q in rows if q["route"] == "md" and (q["N"], q["kappa"], q["seed"], q["ranks"]) ==
               (r["N"], r["kappa"], r["seed"], r["ranks"])]
        ratio = ref[0]["evals"] / r["evals"] if ref else float("nan")
        print(f"{r['N']:>6} {r['kappa']:>7.0e} {r['seed']:>4} {r['route']:>14} {r['ranks']:>5} {r['evals']:>8} "
              f"{r['fire_iterations']:>7} {ratio:>8.2f} {r['wall_s']:>8.1f} {r['fire_ms_it']:>10.3f} {r['dyn_ms_step']:>10.3f} "
              f"{r['residual']:>9.2e} {r['Z']:>6.3f} "
              f"{r['Z_bulk']:>6.3f} {r['phi']:>6.4f} {r['excess']:>8.4f} {r['f2']:>6.3f} {r['p_small']:>7.3f}")
    if len(args.seeds) > 1:
        from scipy import stats
        print("paired over seeds (route - md): mean +- sem; P(f): two-sample KS on the pooled f/<f>")
        for n in args.sizes:
            for kappa in args.kappa:
                md = {r["seed"]: r for r in rows if (r["N"], r["kappa"], r["route"]) == (n, kappa, "md")}
                for route in sorted({r["route"] for r in rows}):
                    if route == "md":
                        continue
                    other = {r["seed"]: r for r in rows if (r["N"], r["kappa"], r["route"]) == (n, kappa, route)}
                    seeds = sorted(set(md) & set(other))
                    if len(seeds) < 2:
                        continue
                    line = f"N={n} kappa={kappa:g} {route}:"
                    for k in ("Z_bulk", "phi", "excess", "f2", "p_small"):
                        d = np.array([other[s][k] - md[s][k] for s in seeds])
                        line += f" d{k} = {d.mean():+.4f} +- {d.std(ddof=1) / np.sqrt(len(d)):.4f};"
                    ks = stats.ks_2samp(np.concatenate([md[s]["forces"] for s in seeds]),
                                        np.concatenate([other[s]["forces"] for s in seeds]))
                    print(line + f" KS D = {ks.statistic:.3f}, p = {ks.pvalue:.3f}")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--compare", action="store_true", help="settle routes side by side (see above)")
    ap.add_argument("--routes", nargs="+", default=["md", "fire", "fire-cont"], choices=sorted(ROUTES))
    ap.add_argument("--kappa", type=float, nargs="+", default=[1e4])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--from-stiffness", type=float, default=1e4)
    ap.add_argument("--factors", type=float, nargs="+", default=None, metavar="R",
                    help="--compare: continuation factors (kappa ratio of successive stages, > 1) to run each "
                         "continuation route with, one row each (route xR); default: the pour's 10")
    ap.add_argument("--sort-every", type=int, nargs="+", default=None, metavar="N",
                    help="--compare: LAMMPS atom sort intervals (steps; 0 never, the default) to run each route "
                         "but the *-base ones with, one row each (route-sN)")
    ap.add_argument("--fire-tmax", type=float, nargs="+", default=None, metavar="T",
                    help="--compare: FIRE's largest step (units of the time step; default 10) to run each FIRE "
                         "route with, one row each (route-tT)")
    ap.add_argument("--width", type=float, default=None)
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--sides", default="walls")
    ap.add_argument("--friction", type=float, default=0.0, help="--compare: Coulomb mu of the pours (md routes only)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000, 4000])
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--aspect", type=float, default=2.0, help="pile height / width (2D); width = sqrt(N/aspect/0.85)")
    ap.add_argument("--no-chute", action="store_true", help="skip LAMMPS's in.chute reference")
    ap.add_argument("--baseline-commit", default=INPUTS_BASELINE, metavar="REV",
                    help="--compare: the commit whose lammps_inputs/ the *-base routes use (default %(default)s, "
                         "before the FIRE wall zone)")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(args)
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
    from nullstress.errors import run_unwinding
    sys.exit(run_unwinding(main, "benchmarks/pack.py"))   # SIGTERM removes the temporary folders and MPI ranks
