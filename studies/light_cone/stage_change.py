"""How much a pack changes from one stage of a stiffness continuation to the next (the 3D arm's seeds).

    python studies/light_cone/stage_change.py A.kappa1e+04.h5 B.kappa1e+05.h5 --out results/stage_change_seed1.json

Both files are stages of one pour (the same grains by id). Prints and writes the displacement of every grain
between them (minimum image, in mean diameters d), the contacts kept, opened and formed, the mean overlap, and
where the second file's residual forces sit (by depth; a partial stage file is not static).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from nullstress import io


def stage_change(a, b) -> dict:
    if a.n_grains != b.n_grains or not np.array_equal(a.ids, b.ids):
        raise SystemExit("stage_change.py: the two files are not stages of one pour (their grain ids differ)")
    d = b.mean_diameter
    u = np.linalg.norm(b.minimum_image(b.positions - a.positions), axis=1) / d
    pa = {tuple(p) for p in np.sort(a.ids[a.pairs], axis=1).tolist()}
    pb = {tuple(p) for p in np.sort(b.ids[b.pairs], axis=1).tolist()}
    return {"kappa": [float(a.metadata["stiffness"]), float(b.metadata["stiffness"])], "grains": int(a.n_grains),
            "displacement_d": {"median": float(np.median(u)), "p99": float(np.percentile(u, 99)),
                               "max": float(u.max())},
            "contacts": [len(pa), len(pb)], "contacts_kept": len(pa & pb), "contacts_opened": len(pa - pb),
            "contacts_formed": len(pb - pa),
            "mean_overlap_d": [float(np.mean(n.normal_forces) / n.metadata["k_n"] / d) for n in (a, b)],
            "second_residuals": residual_profile(b)}


def residual_profile(net, band=2.0) -> dict:
    """Where a (not static) pack's out-of-balance forces sit: the grains above 1e-4 m g, and the rms residual
    (m g) of the grains in each ``band`` of depth below the highest grain centre (the top band first)."""
    r = net.residuals()
    depth = net.positions[:, -1].max() - net.positions[:, -1]
    bands = np.floor(depth / band).astype(int)
    rms = [float(np.sqrt(np.mean(r[bands == k] ** 2))) for k in range(bands.max() + 1) if np.any(bands == k)]
    return {"max_mg": float(r.max()), "grains_above_1e-4_mg": int(np.count_nonzero(r > 1e-4)),
            "band_d": band, "rms_mg_by_depth_band": rms}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("first"), ap.add_argument("second")
    ap.add_argument("--out", help="write the numbers as JSON here")
    a = ap.parse_args()
    out = stage_change(io.read_network(a.first), io.read_network(a.second))
    out["files"] = [Path(a.first).name, Path(a.second).name]
    print(json.dumps(out, indent=1))
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
