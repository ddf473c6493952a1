"""R6's disordered positive control at the 3D arm's geometry: would R6 find a ring in disordered 3D packs there?

``python studies/light_cone/sequential_control_3d.py [--quick] [--packs N]``. README "R6's disordered positive
control at the 3D arm's own geometry" states it before its run: design information for the unpoured 3D arm,
deciding no claim. Geometric sequential packs (``packing.sequential``, 3D, seeds 1..N, ``[*.packs3d]``'s
grains and width, periodic sides, rough floor), the isostatic Green function on each pack's recorded supports at
every height of ``heights3d`` (``sources`` each, chosen as :func:`run.analyse_pack_3d` chooses them), binned on
:func:`run.edges_3d`; the statistics are :func:`run.arm_3d_from` and the rule :func:`run.ring_claim`, exactly
as the arm's LAMMPS packs would go through them. Writes ``results/sequential_control_3d{_<size>_<N>}.{json,md}``;
no LAMMPS.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as R  # noqa: E402

from tqdm import tqdm  # noqa: E402

LC, C, rs = R.LC, R.C, R.rs


def analyse_sequential_3d(seed, p):
    """One 3D sequential pack in :func:`run.analyse_pack_3d`'s per-pack format (Green function responses)."""
    t3 = p["packs3d"]
    net, sup = R.SQ.sequential(3, int(t3["grains"]), float(t3["width"]), sides="periodic", seed=seed)
    edges = R.edges_3d(p)
    rows = {}
    for h in (float(h) for h in t3["heights3d"]):
        src = rs.choose_sources(net, p["sources"], height=h, seed=1)
        G = [rs.green_function_response(net, int(s), rs.push_vector(net, int(s), 1e-2), support=sup) for s in src]
        prof = np.mean([rs.bin_profile(r.floor_offsets, r.floor_loads, r.h, 3, edges) for r in G], 0)
        rows[f"{h:g}"] = {"profile": [float(v) for v in prof], "sources": len(G),
                          "h_mean": float(np.mean([r.h for r in G])),
                          "sum_rule": float(max(abs(r.floor_sum - 1) for r in G)),
                          "abs_sum": float(np.mean([r.floor_abs_sum for r in G]))}
    return {"seed": seed, "lambda": float(rs.meanfield_lambda(net, sup)), "top": rs.pile_height(net), "edges": [float(e) for e in edges],
            "sources": int(p["sources"]), "heights": rows, "n_grains": int(net.n_grains)}


def main(argv=None):
    p, n, suffix = C.control_options(__doc__, HERE, 96, 8, argv)
    if "packs3d" not in p:
        raise SystemExit(f"sequential_control_3d.py: error: spec.toml [{p['size']}] has no packs3d table")
    t0 = time.time()
    per = [analyse_sequential_3d(s, p) for s in tqdm(range(1, n + 1), desc="3D sequential packs", file=sys.stderr)]
    res3d = R.arm_3d_from({0.0: per}, p, t0, n_wanted=n)
    row = R.ring_claim(res3d)
    v = res3d[0.0]
    out = {"size": p["size"], "packs": n, "grains": int(p["packs3d"]["grains"]), "width": float(p["packs3d"]["width"]),
           "heights": [float(h) for h in p["packs3d"]["heights3d"]], "sources_per_h": int(p["sources"]),
           "sqrt_lambda": list(map(float, v["sqrt_lambda"])), "R6": row["verdict"], "note": row["note"],
           "rows": {f"{h:g}": {"h_mean": float(v["h_mean"][h]), "ring_index": [float(e["ring_index"].value),
                                                                                float(e["ring_index"].sem)],
                               "r_peak_over_h": [float(e["r_peak"].value), float(e["r_peak"].sem)],
                               "abs_sum_per_source": float(np.mean([d["heights"][f"{h:g}"]["abs_sum"] for d in per])),
                               "mean_profile": np.mean([d["heights"][f"{h:g}"]["profile"] for d in per], 0).tolist()}
                    for h, e in v["rows"].items()},
           "sum_rule": float(v["sum_rule"])}
    # the candidate for R6's amendment (README): the signed share landing within r_ring / 2, per height
    edges = np.asarray(R.edges_3d(p))
    for hk, r in out["rows"].items():
        pmf, mf = LC.ring_reference(v["sqrt_lambda"][0] ** 2, r["h_mean"], edges, smooth=1.0)
        r_in, r_edge = 0.5 * mf["peaks_over_h"], LC.interior_edge(edges, 0.5 * mf["peaks_over_h"])
        f = LC.interior_share(np.array([d["heights"][hk]["profile"] for d in per]), edges, r_in, p["n_boot"])
        r["interior_share"] = {"r_in_over_h": float(r_in), "value": float(f.value), "sem": float(f.sem),
                               "meanfield_ring": float(LC.interior_share(pmf[None, :], edges, r_in).value),
                               "r_edge_over_h": r_edge, "boussinesq": LC.boussinesq_share(r_edge)}
    # rule R7 (README "Rule R7", stated after this control's first run, on its numbers): per height and over them
    r7 = v["r7"]
    for h, e in r7.items():
        out["rows"][f"{h:g}"]["R7"] = {"r_edge_over_h": e["r_edge"], "value": float(e["share"].value),
                                      "sem": float(e["share"].sem), "threshold": e["threshold"], "elastic": e["elastic"],
                                      "meanfield_ring": e["meanfield"], "boussinesq": e["boussinesq"],
                                      "outcome": e["outcome"]}
    out["R7"] = LC.r7_verdict(R.r7_outcomes(v)) if r7 else "inconclusive"
    out["pile_top"] = float(np.mean([d["top"] for d in per]))
    out["seconds"] = round(time.time() - t0, 1)
    md = (f"# R6's disordered positive control at the 3D arm's geometry: {n} sequential packs of "
          f"{out['grains']} spheres, W = {out['width']:g} d ({p['size']} size)\n\n"
          f"√λ = {C.fmt(*out['sqrt_lambda'])}; R6 (`run.ring_claim`): **{out['R6']}**.\n\n"
          + C.md_table(["h (d)", "ring index", "r_peak/h", "Σ|p| per source", "interior share (annuli within r_ring/2)",
                        "its mean-field ring", "its Boussinesq"],
                       [[f"{r['h_mean']:.2f}", C.fmt(*r["ring_index"]), C.fmt(*r["r_peak_over_h"]),
                         f"{r['abs_sum_per_source']:.4g}",
                         C.fmt(r["interior_share"]["value"], r["interior_share"]["sem"]),
                         f"{r['interior_share']['meanfield_ring']:.3g}", f"{r['interior_share']['boussinesq']:.3g}"]
                        for r in out["rows"].values()])
          + f"\n\nRule R7 (README \"Rule R7\"; pile top {out['pile_top']:.3g} d): **{out['R7']}**. "
          + R.r7_note(v)
          + f"\n\nR6's notes: {out['note']}\n\nmax |Σp − 1| = {out['sum_rule']:.1e}. Run time: {out['seconds']:.0f} s.\n")
    stem = "sequential_control_3d" + suffix
    C.atomic_text(HERE / "results" / f"{stem}.json", json.dumps(out, indent=1) + "\n")
    C.atomic_text(HERE / "results" / f"{stem}.md", md)
    print(md)


if __name__ == "__main__":
    main()
