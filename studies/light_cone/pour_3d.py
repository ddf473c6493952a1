"""Make, or go on making, the 3D arm of the light-cone study ([full.packs3d] of spec.toml), one seed at a time.

    python studies/light_cone/pour_3d.py                 # every seed not yet analysed, one after the other
    python studies/light_cone/pour_3d.py --seeds 2       # only seed 2 (e.g. one seed per sitting)
    python studies/light_cone/pour_3d.py --cached        # pour nothing: analyse the packs already on this disk

Each seed is one stiffness continuation (kappa 1e4 -> 1e5 -> 1e6, ``--stages all``) in its own resumable
signac campaign (results/campaign_packs3d_ladder_full_seed<S>_*, not committed), on ``np`` MPI ranks. When a
seed's continuation is done, each of its kappa stages in the arm is analysed at once (stiffness responses,
radial floor profiles; ``run.analyse_pack_3d``) into ``results/arm3d/seed<S>_kappa<K>.json``, small files that
are committed. So the arm grows over sittings and fresh clones: commit results/arm3d/ after each seed, and a
later sitting pours only the seeds without their files. A sitting stopped in the middle of a seed (Ctrl-C, a
timeout, the end of a session) loses nothing on the same disk: that seed's campaign goes on from its last
finished stage file (``nullstress pack --resume``). ``run.py`` reads only the committed files: rule R7 is
decided once every seed of every kappa is there, inconclusive before (the row says how many).

While a seed pours (hours per stage), ``nullstress campaign status
studies/light_cone/results/campaign_packs3d_ladder_full_seed<S>_*`` says for how long, at which step and stage,
and at what max |f| / m g (the last state of the pour's progress bar in its job's ``logs/pack.err``).
"""
from __future__ import annotations

import argparse
import sys
import time

import run as R


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", metavar="S",
                    help="pour only these seeds of [full.packs3d] (default: every seed without its files)")
    ap.add_argument("--cached", action="store_true", help="pour nothing; analyse the packs this disk already has")
    a = ap.parse_args()
    p = R.C.load_spec(R.HERE, False)
    p["cached"] = bool(a.cached)
    todo = R.missing_3d_seeds(p)
    if a.seeds:
        bad = sorted(set(a.seeds) - set(p["packs3d"]["seed"]))
        if bad:
            sys.exit(f"pour_3d.py: --seeds {bad} not in spec.toml [full.packs3d] seed = {p['packs3d']['seed']}")
        todo = [s for s in todo if s in a.seeds]
    print(f"3D arm: seeds to pour and analyse {todo or 'none'} (done: "
          f"{sorted(set(p['packs3d']['seed']) - set(R.missing_3d_seeds(p)))})", flush=True)
    t0 = time.time()
    for seed in todo:
        packs = R.pour_3d(p, [seed])
        written = R.write_arm3d(packs, p)
        print(f"seed {seed}: {len(packs)} packs (stages included), wrote {[f.name for f in written]} "
              f"({time.time() - t0:.0f} s)", flush=True)
    left = R.missing_3d_seeds(p)
    print(f"3D arm: {len(p['packs3d']['seed']) - len(left)} of {len(p['packs3d']['seed'])} seeds analysed"
          + (f"; still to pour: {left}" if left else "; run.py --arm3d now decides R7") + ": commit results/arm3d/")


if __name__ == "__main__":
    from nullstress.errors import run_unwinding
    sys.exit(run_unwinding(main, "pour_3d.py"))
