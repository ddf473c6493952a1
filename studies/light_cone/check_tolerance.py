"""Why the kappa = 1e6 LAMMPS check of the light-cone study missed its 1e-2 target (one-off diagnostic).

The check compares the stiffness-matrix floor response of one source with LAMMPS's ``fix addforce`` response
(±ε re-settles, ``response.lammps_responses``). Each re-settle stops anywhere inside the static criterion,
max |net force| < ftol m g, so the LAMMPS side carries an error of order ftol / ε. This script repeats the
check on the same pack and source with the pack's ftol = 1e-6 and ε = 1e-2 (the study's first setting), with
ftol = 1e-7, and with ε = 3e-2: if the difference is the re-settle tolerance it falls about 10x with ftol and
about 3x with ε.

    python studies/light_cone/check_tolerance.py PACK.h5 > studies/light_cone/results/check_tolerance.txt

PACK.h5: the study's kappa = 1e6 check pack (results/campaign_check_ladder_full_*/workspace/*/pack.h5).
"""
import sys
import time

import numpy as np

from nullstress import io, response as rs


def main(path):
    net = io.read_network(path)
    s = rs.choose_sources(net, 1, height=8.0, seed=1)   # the study's check: h = hs[len(hs) // 2], seed 1
    print(f"# {path}: {net.n_grains} grains, kappa {net.metadata['stiffness']:g}, source {int(s[0])}")
    print("ftol_resettle  eps    rel_diff  linearity  contacts_changed  seconds")
    for ftol, eps in [(None, 1e-2), (1e-7, 1e-2), (None, 3e-2)]:
        t = time.time()
        sim, base = rs.lammps_session(net)
        with sim:
            (rl,) = rs.lammps_responses(sim, base, s, eps, resettle_ftol=ftol)
        (rk,) = rs.stiffness_responses(base, s, eps)
        d = float(np.abs(rk.floor_loads - rl.floor_loads).sum() / np.abs(rl.floor_loads).sum())
        print(f"{ftol or 1e-6:<14g} {eps:<6g} {d:<9.4g} {rl.linearity:<10.3g} {rl.contacts_changed:<17d} "
              f"{time.time() - t:.0f}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python studies/light_cone/check_tolerance.py PACK.h5")
    main(sys.argv[1])
