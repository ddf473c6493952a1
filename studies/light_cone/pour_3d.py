"""Make, or go on making, the 3D arm's packs of the light-cone study ([full.packs3d] of spec.toml).

    python studies/light_cone/pour_3d.py            # pours every missing 3D pack, one job at a time on np ranks

The packs are a signac campaign (results/campaign_packs3d_ladder_full_*): one stiffness continuation per
seed (kappa 1e4 -> 1e5 -> 1e6, ``--stages all``). Each finished stage is a file of its own, so the run can be
stopped at any time (Ctrl-C, a timeout, the end of a session) and started again: every job goes on from its
last finished stage (``nullstress pack --resume``), and finished jobs are not run again. The stage files
are pack files (in results/, not committed): resuming needs the same disk, not a fresh clone. When all packs are
there, set ``arm3d = true`` in spec.toml's [full] table and run ``run.py`` (or ``run.py --cached``).
"""
from __future__ import annotations

import argparse
import time

import run as R

if __name__ == "__main__":
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    p = R.C.load_spec(R.HERE, False)
    p["cached"] = False
    t0 = time.time()
    packs = R.pour_3d(p)
    seeds = sorted({sp["seed"] for sp, _ in packs})
    print(f"3D arm: {len(packs)} packs (seeds {seeds}, stages included) after {time.time() - t0:.0f} s")
