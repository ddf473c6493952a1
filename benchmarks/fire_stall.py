"""Why FIRE is slow on 3D frictionless piles (issue 12: "finding why ... is part of the work"). A diagnostic,
not a timed test: for one 3D pour it runs the ``fire`` settle with one change at a time and prints, every
``--every`` FIRE iterations, the kinetic energy, max |net force| / m g and the depth below the pile's top (in
mean diameters) of the grain that carries that force.

    python benchmarks/fire_stall.py                                  # 6000 spheres, W = 16, kappa 1e4, all variants
    python benchmarks/fire_stall.py --variants default --maxiter 40000

Variants (each from the same pour, seed and fall):

- ``default``: today's ``settle fire`` (``fire_switch`` 0.5 of the fall, then FIRE, ``tmax`` 10, no contact damping)
- ``switch1``: FIRE only after the whole fall phase (``fire_switch`` 1.0): is the stall the unfinished fall?
- ``tmax5``: FIRE's largest step halved (``min_modify tmax 5``): is it the step size at the stability edge?
- ``damped``: contact damping kept on during FIRE: does local dissipation help?
- ``abcfire``: ABC-FIRE (``min_modify abcfire yes``; Echeverri Restrepo & Andric, Comput. Mater. Sci. 218,
  111978 (2023)), FIRE 2.0 with the bias of its velocity mixing corrected
- ``verlet``: the velocity-Verlet integrator instead of FIRE 2.0's semi-implicit Euler
- ``viscous`` / ``viscous01``: a drag ``fix viscous`` (LAMMPS applies it during ``minimize``: FixViscous has a
  min_post_force) on FIRE's velocities, gamma = the md settle's viscous phase (``visc`` 1 m sqrt(g/d)) or a tenth
  of it: does a per-grain dissipation that FIRE's global velocity reset lacks stop the rearrangements?

A FIRE that stops at ``--maxiter`` without reaching the criterion is reported as such (the pack is refused,
as in ``nullstress pack``); the trail up to there is the result. Writes nothing outside a temporary folder.
"""
from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nullstress import engine, io
from nullstress.errors import SettleError
from nullstress.packing.pour import PourParams, pour

VARIANTS = {
    "default": ({}, []),
    "switch1": ({"fire_switch": 1.0}, []),
    "tmax5": ({}, [(r"^variable fire_tmax    index 10.0", "variable fire_tmax    index 5.0")]),
    "damped": ({}, [(r"^pair_coeff      \* \* hooke \$\(v_kn\) 0.0 tangential",
                     "pair_coeff      * * hooke $(v_kn) $(v_etan) tangential")]),
    "abcfire": ({}, [(r"^min_modify      norm max tmax \$\{fire_tmax\}",
                      "min_modify      norm max tmax ${fire_tmax} abcfire yes")]),
    "verlet": ({}, [(r"^min_modify      norm max tmax \$\{fire_tmax\}",
                     "min_modify      norm max tmax ${fire_tmax} integrator verlet")]),
    "viscous": ({}, [(r"^min_style       fire", "fix firevisc ${fire_group} viscous $(v_gammav)\nmin_style       fire"),
                     (r"^unfix           fireg", "unfix firevisc\nunfix           fireg")]),
    "viscous01": ({}, [(r"^min_style       fire",
                        "fix firevisc ${fire_group} viscous $(0.1*v_gammav)\nmin_style       fire"),
                       (r"^unfix           fireg", "unfix firevisc\nunfix           fireg")]),
}


def edited_inputs(tmp: Path, edits) -> Path:
    """A copy of ``lammps_inputs/`` in ``tmp`` whose settle_fire.lmp has ``edits`` ((line pattern, replacement),
    each line there exactly once; also benchmarks/fire_mass.py's)."""
    out = tmp / "lammps_inputs"
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(engine.INPUTS, out)
    f = out / "settle_fire.lmp"
    text = f.read_text()
    for pat, rep in edits:
        text, n = re.subn(pat, lambda m: rep, text, count=1, flags=re.M)
        if n != 1:
            raise SystemExit(f"settle_fire.lmp: the line {pat!r} of this variant is not there (the script is out of date)")
    f.write_text(text)
    return out


def variant_inputs(tmp: Path, edits, dump: Path, every: int) -> Path:
    """A copy of ``lammps_inputs/`` whose settle_fire.lmp has ``edits`` and dumps forces every ``every`` iterations."""
    out = edited_inputs(tmp, edits)
    f = out / "settle_fire.lmp"
    text = f.read_text()
    text, n = re.subn(r"^label           fire_rezone", f"dump fstall all custom {every} {dump}.* id x y z fx fy fz\n"
                      "dump_modify fstall sort id\nlabel           fire_rezone", text, count=1, flags=re.M)
    assert n == 1
    text = text.replace("unfix           fireg", "undump fstall\nunfix           fireg", 1)
    f.write_text(text)
    return out


def trail(log: Path, dump: Path, dim: int):
    """[(FIRE iteration, KE, max|f|/mg, depth of that grain / d)] from the thermo lines and the force dumps."""
    text = log.read_text()
    start = text.find("Parameters for fire")
    mave = None
    rows = {}
    for m in re.finditer(r"^\s+(\d+)\s+\d+\s+(\S+)\s+\S+\s+(\S+)\s+(\S+)\s+\S+\s*$", text[start:], re.M):
        step, ke, fmax, mave = int(m[1]), float(m[2]), float(m[3]), float(m[4])
        rows[step] = (ke, fmax)
    out = []
    first = min(rows) if rows else 0
    for f in sorted(dump.parent.glob(dump.name + ".*"), key=lambda p: int(p.suffix[1:])):
        step = int(f.suffix[1:])
        fr = io.read_dump(f, "a force dump of settle_fire.lmp")
        col = {c: k for k, c in enumerate(fr.columns)}
        z = fr.data[:, col["z" if dim == 3 else "y"]]
        fn = np.linalg.norm(fr.data[:, [col["fx"], col["fy"], col["fz"]]], axis=1)
        i = int(np.argmax(fn))
        top = np.quantile(z, 0.999)
        ke, fmax = rows.get(step, (float("nan"), fn[i]))
        out.append((step - first, ke, fn[i] / mave if mave else float("nan"), top - z[i]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--grains", type=int, default=6000)
    ap.add_argument("--width", type=float, default=16.0)
    ap.add_argument("--stiffness", type=float, default=1e4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--maxiter", type=int, default=80000, help="FIRE iteration budget of each variant")
    ap.add_argument("--every", type=int, default=5000, help="FIRE iterations between two printed rows")
    a = ap.parse_args(argv)
    print(f"# 3D frictionless, {a.grains} spheres, periodic W = {a.width:g}, kappa {a.stiffness:g}, seed {a.seed}, "
          f"FIRE budget {a.maxiter}; criterion max|f| < 1e-6 m g (FIRE stops at 0.5e-6)")
    for v in a.variants:
        kw, edits = VARIANTS[v]
        with tempfile.TemporaryDirectory(prefix="nullstress-firestall-") as tmp:
            tmp = Path(tmp)
            dump = tmp / "forces"
            old, engine.INPUTS = engine.INPUTS, variant_inputs(tmp, edits, dump, a.every)
            log = tmp / "pour.log"
            t0 = time.perf_counter()
            try:
                net = pour(PourParams(dim=3, grains=a.grains, width=a.width, seed=a.seed, stiffness=a.stiffness,
                                      sides="periodic", settle="fire", fire_maxiter=a.maxiter, **kw), log=log)
                end = (f"static: {net.metadata['fire_iterations']} FIRE iterations, residual "
                       f"{net.max_residual():.2e} m g, Z_bulk {net.summary()['Z_bulk']:.3f}")
            except SettleError as e:
                end = f"not static within the budget: {e}"
            finally:
                engine.INPUTS = old
            wall = time.perf_counter() - t0
            print(f"\n## {v} {kw or ''} {[r for _, r in edits] or ''}")
            print(f"{'FIRE it':>8} {'KE':>10} {'max|f|/mg':>10} {'depth/d':>8}")
            for it, ke, fm, dz in trail(log, dump, 3):
                print(f"{it:>8d} {ke:>10.3g} {fm:>10.3g} {dz:>8.1f}")
            print(f"# {v}: {end} ({wall:.0f} s wall)", flush=True)


if __name__ == "__main__":
    from nullstress.errors import run_unwinding
    sys.exit(run_unwinding(main, "benchmarks/fire_stall.py"))
