"""Benchmark of the response experiment (issue 6; not a timed test). Run small:

    /tmp/venv/bin/python benchmarks/response.py --grains 200 --width 16 --height 5

Reports (1) LAMMPS steps and wall time to re-settle after a push against the original settle (a re-settle
should cost a small fraction of it), (2) the LAMMPS response of the sources against the stiffness matrix
(relative floor difference) and, for frictionless packs whose support graph is acyclic, against the isostatic
solver's Green function (ratio of the floor profiles' Σ|p| and FWHM), and (3) the stiffness-matrix cost.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from nullstress import response as rs
from nullstress import stiffness as st
from nullstress.packing.pour import PourParams


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grains", type=int, default=200)
    ap.add_argument("--width", type=float, default=16)
    ap.add_argument("--friction", type=float, default=0.0)
    ap.add_argument("--stiffness", type=float, default=1e4)
    ap.add_argument("--height", type=float, default=5.0)
    ap.add_argument("--sources", type=int, default=2)
    ap.add_argument("--eps", type=float, default=1e-2)
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args(argv)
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
