"""Benchmark of the response experiment (issue 6; not a timed test). Run small:

    /tmp/venv/bin/python benchmarks/response.py --grains 200 --width 16 --height 5

Reports (1) LAMMPS steps and wall time to re-settle after a push against the original settle (a re-settle
should cost a small fraction of it), (2) the LAMMPS response of the sources against the stiffness matrix
(relative floor difference) and, for frictionless packs whose support graph is acyclic, against the isostatic
solver's Green function (ratio of the floor profiles' Σ|p| and FWHM), and (3) the stiffness-matrix cost.

    python benchmarks/response.py --solvers --sizes 10000 100000 --dims 2 3 --rhs 100

times the stiffness-matrix back ends instead (stiffness.SOLVERS: SuperLU, MKL Pardiso where pypardiso is
installed) on the same matrix: factorisation, then 100 sources in one multi-right-hand-side solve, and the
largest relative difference of their solutions (must be <= 1e-10). The matrices are those of geometric
sequential packs (paper §3; no LAMMPS), frictional by default (k_t > 0: d + rotations dofs per grain,
prestress off, which only changes values, not the sparsity the solvers see); ``--friction 0`` gives the
frictionless matrix (d dofs per grain) of the light-cone study's packs, ``--aspect`` the pile's height over
its width (default 4; the light-cone packs have 0.28). ``--backends pardiso`` times one back end alone (SuperLU
did not finish factorising the 3D frictionless matrix of 1e5 grains in 15 minutes).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from nullstress import response as rs
from nullstress import stiffness as st
from nullstress.packing.pour import PourParams


def solvers(a):
    import scipy.sparse as sp
    from nullstress.packing.sequential import sequential
    rng = np.random.default_rng(1)
    print(f"{'dim':>3} {'grains':>7} {'n_dof':>8} {'nnz':>9} {'solver':>8} {'factor s':>9} {'solve s':>8} "
          f"{'total s':>8} {'max rel diff':>12}")
    for d in a.dims:
        for n in a.sizes:
            asp = a.aspect   # pile height / width
            width = np.sqrt(n / asp) if d == 2 else (n / asp) ** (1 / 3)
            net = sequential(d, n, float(np.ceil(width)), seed=1, sides="periodic")[0]
            if a.friction > 0:
                K = st.build(net, k_n=1.0, k_t=2 / 7, friction=a.friction, prestress=False)
            else:
                K = st.build(net, k_n=1.0, k_t=0.0, friction=0.0, prestress=False)
            A = (K.matrix + 1e-8 * sp.identity(K.n_dof, format="csc")).tocsc()  # as factorize() shifts K
            B = rng.standard_normal((K.n_dof, a.rhs))
            xs = {}
            for name in sorted(a.backends or st.SOLVERS, key=lambda s: s != "superlu"):  # the reference first
                try:
                    t0 = time.perf_counter()
                    lu = st.factorise(A, name)
                    t1 = time.perf_counter()
                    xs[name] = lu.solve(B)
                    t2 = time.perf_counter()
                except Exception as exc:  # noqa: BLE001 -- a missing optional back end
                    print(f"{d:>3} {n:>7} {K.n_dof:>8} {A.nnz:>9} {name:>8}  unavailable: {str(exc)[:60]}")
                    continue
                ref = xs.get("superlu", next(iter(xs.values())))
                diff = float(np.max(np.linalg.norm(xs[name] - ref, axis=0) / np.linalg.norm(ref, axis=0)))
                print(f"{d:>3} {n:>7} {K.n_dof:>8} {A.nnz:>9} {name:>8} {t1 - t0:>9.2f} {t2 - t1:>8.2f} "
                      f"{t2 - t0:>8.2f} {diff:>12.1e}", flush=True)
            if len(xs) > 1:  # agreement both ways (the reference of the first printed row is itself)
                x = list(xs.values())
                diff = float(np.max(np.linalg.norm(x[0] - x[1], axis=0) / np.linalg.norm(x[1], axis=0)))
                res = {k: float(np.max(np.linalg.norm(A @ v - B, axis=0) / np.linalg.norm(B, axis=0)))
                       for k, v in xs.items()}
                print(f"    agreement {list(xs)}: max relative difference {diff:.1e}; relative residuals "
                      + ", ".join(f"{k} {v:.1e}" for k, v in res.items()))
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--solvers", action="store_true", help="time the stiffness-matrix back ends (see above)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000, 100000])
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--rhs", type=int, default=100)
    ap.add_argument("--backends", nargs="+", choices=sorted(st.SOLVERS), default=None,
                    help="--solvers: time only these back ends (default: all of stiffness.SOLVERS; with one, "
                         "no agreement is printed)")
    ap.add_argument("--grains", type=int, default=200)
    ap.add_argument("--width", type=float, default=16)
    ap.add_argument("--friction", type=float, default=None,
                    help="Coulomb mu (default 0 for the response run, 0.5 for --solvers)")
    ap.add_argument("--aspect", type=float, default=4.0, help="--solvers: pile height / width (default 4)")
    ap.add_argument("--stiffness", type=float, default=1e4)
    ap.add_argument("--height", type=float, default=5.0)
    ap.add_argument("--sources", type=int, default=2)
    ap.add_argument("--eps", type=float, default=1e-2)
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args(argv)
    if a.friction is None:
        a.friction = 0.5 if a.solvers else 0.0
    if a.solvers:
        return solvers(a)
    p = PourParams(dim=2, grains=a.grains, friction=a.friction, width=a.width, sides="periodic",
                   stiffness=a.stiffness, seed=a.seed)
    t0 = time.perf_counter()
    sim, base, rep = rs.pour_session(p)
    t_pack = time.perf_counter() - t0
    with sim:
        src = rs.choose_sources(base, a.sources, height=a.height)
        timing = {}
        lmp = rs.lammps_responses(sim, base, src, eps=a.eps, timing=timing)
    t1 = time.perf_counter()
    K = st.build(base)
    K.factorize()
    t_fact = time.perf_counter() - t1
    t2 = time.perf_counter()
    stf = rs.stiffness_responses(base, src, a.eps, matrix=K)
    t_solve = (time.perf_counter() - t2) / len(src)
    out = {"grains": a.grains, "friction": a.friction, "stiffness": a.stiffness,
           "pack_steps": rep.steps, "pack_wall_s": t_pack,
           "resettle_steps": timing["steps"], "resettle_wall_s": timing["seconds"],
           "resettle_over_pack_steps": float(np.mean(timing["steps"]) / rep.steps),
           "linearity": [r.linearity for r in lmp], "contacts_changed": [r.contacts_changed for r in lmp],
           "stiffness_vs_lammps_floor": [float(np.linalg.norm(s.floor_loads - l.floor_loads)
                                               / np.linalg.norm(l.floor_loads)) for s, l in zip(stf, lmp)],
           "floor_abs_sum_lammps": [r.floor_abs_sum for r in lmp],
           "stiffness_factorise_s": t_fact, "stiffness_solve_s_per_source": t_solve, "n_dof": K.n_dof}
    if a.friction == 0:
        try:
            from nullstress import isostatic
            sup = isostatic.support_graph(base, rule="lowest")
            g = [rs.green_function_response(base, s, r.push, support=sup) for s, r in zip(src, lmp)]
            out["lammps_over_green_floor_abs_sum"] = [l.floor_abs_sum / gg.floor_abs_sum for l, gg in zip(lmp, g)]
            out["lammps_vs_green_floor"] = [float(np.linalg.norm(gg.floor_loads - l.floor_loads)
                                                  / np.linalg.norm(l.floor_loads)) for gg, l in zip(g, lmp)]
        except Exception as exc:  # noqa: BLE001
            out["green_note"] = str(exc).splitlines()[0][:200]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
