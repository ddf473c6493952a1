"""A disordered positive control for rule R6: would R6 find a ring in the mean of disordered 3D packs at h = 4 d?

``python studies/response_3d/sequential_control.py [--quick] [--packs N]``. README "A disordered positive
control for R6" states the size and what it decides before it ran: only R6's power (no row is re-decided).

Geometric sequential packs (``packing.sequential``, 3D, seeds 1..N, the spec's grains on the rough triangular
floor, periodic width), the isostatic Green function on each pack's recorded supports, ``sources`` per pack at
h = ``height`` chosen as run.py chooses them, binned radially on run.py's annuli; the mean over packs and its
bootstrap over packs are :func:`run.arm`'s, R6 is ``lightcone.rule_ring`` with r_ring from the smoothed
mean-field ring of these packs' own λ, exactly as :func:`run.ring_claim` applies it to the LAMMPS packs.
Writes ``results/sequential_control.{json,md,png}``; no LAMMPS.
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

from nullstress.packing import sequential as SQ  # noqa: E402

LC, C, rs = R.LC, R.C, R.rs


def analyse_sequential(seed, p, edges):
    """One sequential pack in run.analyse_pack's format (profile, Σ|p|, λ of its own supports, ...)."""
    net, sup = SQ.sequential(3, p["grains"], p["width"], sides="periodic", seed=seed)
    src = rs.choose_sources(net, p["sources"], height=p["height"], seed=seed)
    G = [rs.green_function_response(net, int(s), rs.push_vector(net, int(s), p["eps"]), support=sup) for s in src]
    z = net.coordination()
    return {"seed": seed, **R.response_record(net, G, edges, p), "lambda": float(rs.meanfield_lambda(net, sup)),
            "Z": float(z[~net.fixed].mean()), "residual": float("nan"), "wall_s": float("nan")}


def main(argv=None):
    p, n, suffix = C.control_options(__doc__, HERE, 192, 12, argv)
    t0 = time.time()
    edges = np.linspace(0.0, p["x_max"], int(round(p["x_max"] / p["bin"])) + 1)   # run.py's annuli
    centres = 0.5 * (edges[1:] + edges[:-1])
    per = [analyse_sequential(s, p, edges) for s in tqdm(range(1, n + 1), desc="sequential packs", file=sys.stderr)]
    res = R.arm(per, centres, p["n_boot"])
    e0 = res["est"]
    sl, ss = res["sqrt_lambda"]
    pmf, mf = LC.ring_reference(sl ** 2, res["h"], edges, smooth=1.0)
    r_ref, r_ref_se = mf["peaks_over_h"], mf["peaks_over_h"] * ss / sl if sl else 0.0
    ring, against, r, rse = LC.rule_ring(e0["ring_index"], e0["r_peak"], r_ref, r_ref_se)
    # the candidate for R6's amendment (light_cone README): the signed share landing within r_ring / 2
    r_in = 0.5 * r_ref
    f_in = LC.interior_share(np.array([d["profile"] for d in per]), edges, r_in, p["n_boot"])
    f_mf = LC.interior_share(pmf[None, :], edges, r_in).value
    r_edge = LC.interior_edge(edges, r_in)
    verdict = "supported" if ring else ("not supported" if against else "inconclusive")
    # rule R7 (README "Rule R7"): the interior share against half the least elastic layer's, at this control's
    # own ring radius and, for the LAMMPS sets whose λ puts the interior edge elsewhere, at 0.3 h and 0.4 h (the
    # first set's 1e4 and 1e5 packs) and 0.7 h (the blind 1e6 set's, README addendum "a blind kappa = 1e6 row")
    prof = np.array([d["profile"] for d in per])
    H, rad = res["top_over_h"] * res["h"], p["width"] / 2
    r7 = LC.r7_height(prof, edges, sl ** 2, res["h"], H, rad, p["n_boot"])
    r7_at = {}
    for r_e in (0.3, 0.4, 0.7):
        t = LC.r7_at_radius(prof, edges, r_e, res["h"], H, rad, p["n_boot"])
        r7_at[f"{r_e:g}"] = {"value": float(t["share"].value), "sem": float(t["share"].sem),
                             "threshold": t["threshold"], "outcome": t["outcome"]}
    out = {"size": p["size"], "packs": n, "grains": p["grains"], "width": p["width"], "height": p["height"],
           "sources_per_pack": p["sources"], "h": res["h"], "Z": res["Z"], "top_over_h": res["top_over_h"],
           "sqrt_lambda": [sl, ss], "ring_index": [float(e0["ring_index"].value), float(e0["ring_index"].sem)],
           "r_peak_over_h": [float(e0["r_peak"].value), float(e0["r_peak"].sem)],
           "fwhm_over_h": [float(e0["fwhm"].value), float(e0["fwhm"].sem)],
           "r_ring_over_h": float(r_ref), "r_peak_over_r_ring": [float(r), float(rse)],
           "control_ring_index": float(mf["two_peak_index"]), "abs_sum": list(map(float, res["abs_sum"])),
           "sum_rule": float(res["sum_rule"]), "R6": verdict,
           "interior_share": {"r_in_over_h": float(r_in), "value": float(f_in.value), "sem": float(f_in.sem),
                              "meanfield_ring": float(f_mf), "r_edge_over_h": r_edge,
                              "boussinesq": LC.boussinesq_share(r_edge)},
           "R7": {"r_edge_over_h": r7["r_edge"], "value": float(r7["share"].value), "sem": float(r7["share"].sem),
                  "threshold": r7["threshold"], "elastic": r7["elastic"], "meanfield_ring": r7["meanfield"],
                  "layer_height": float(H), "layer_radius": float(rad), "outcome": r7["outcome"],
                  "verdict": LC.r7_verdict([r7["outcome"]]), "at_edges": r7_at},
           "rule": f"ring index + 3 sem < {R.RING} and r_peak/r_ring ± 2 sem inside 1 ± {R.WINDOW} (run.ring_claim)",
           "centres": centres.tolist(), "mean_profile": res["mean"].tolist(), "sem_profile": res["sem"].tolist()}
    out["seconds"] = round(time.time() - t0, 1)
    md = (f"# A disordered positive control for R6 at {n} packs ({p['size']} size; README \"A disordered positive "
          f"control for R6\")\n\n"
          + C.md_table(["packs", "sources", "h (d)", "Z (free grains)", "√λ", "ring index", "r_peak/h", "r_ring/h",
                        "r_peak/r_ring", "FWHM/h", "Σ|p| per pack", "max |Σp−1|", "R6"],
                       [[n, n * p["sources"], f"{res['h']:.2f}", f"{res['Z']:.3g}", C.fmt(sl, ss),
                         C.fmt(*out["ring_index"]), C.fmt(*out["r_peak_over_h"]), f"{r_ref:.3g}", C.fmt(r, rse),
                         C.fmt(*out["fwhm_over_h"]), C.fmt(*out["abs_sum"]), f"{out['sum_rule']:.1e}", f"**{verdict}**"]])
          + f"\n\nRule: {out['rule']}; the smoothed mean-field ring of these packs' λ has ring index "
          f"{out['control_ring_index']:.3g}.\n\nCandidate for R6's amendment (decides nothing here): the signed share of "
          f"the push landing on the annuli within r_ring/2 = {out['interior_share']['r_in_over_h']:.3g} h (out to "
          f"{out['interior_share']['r_edge_over_h']:.3g} h): "
          f"{C.fmt(out['interior_share']['value'], out['interior_share']['sem'])} (bootstrap over packs); the smoothed "
          f"mean-field ring {out['interior_share']['meanfield_ring']:.3g}, Boussinesq "
          f"{out['interior_share']['boussinesq']:.3g}.\n\n"
          f"Rule R7 (README \"Rule R7\"): the share out to {r7['r_edge']:.3g} h, "
          f"{C.fmt(r7['share'].value, r7['share'].sem)}, against the threshold {r7['threshold']:.3g} (half the least "
          f"elastic layer's share: layer {H:.3g} d high, radius {rad:g} d; cases "
          + ", ".join(f"{k} {v:.3g}" for k, v in r7["elastic"].items())
          + f"): **{r7['outcome']}**, R7 **{LC.r7_verdict([r7['outcome']])}**. At the interior edges of stiffer-λ "
          "sets: " + "; ".join(f"out to {k} h {C.fmt(v['value'], v['sem'])} against {v['threshold']:.3g}: {v['outcome']}"
                               for k, v in r7_at.items())
          + f".\n\nRun time: {out['seconds']:.0f} s.\n")
    stem = "sequential_control" + suffix
    C.atomic_text(HERE / "results" / f"{stem}.json", json.dumps(out, indent=1) + "\n")
    C.atomic_text(HERE / "results" / f"{stem}.md", md)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.fill_between(centres, res["mean"] - res["sem"], res["mean"] + res["sem"], color="C0", alpha=0.3, lw=0)
    ax.plot(centres, res["mean"], "o-", ms=3, color="C0", label=f"sequential packs (mean ± s.e., {n} packs)")
    ax.plot(centres, pmf, "--", color="C1", label="mean-field ring of their λ, smoothed d")
    ax.axvline(sl, color="0.5", lw=0.6, ls=":")
    ax.axhline(0, color="0.7", lw=0.5)
    ax.set_xlabel("r / h")
    ax.set_ylabel("floor load density p(r) h² / F")
    ax.set_title(f"3D sequential packs, h = {res['h']:.1f} d: R6 {verdict}", fontsize=9)
    ax.legend(fontsize=7)
    C.savefig(fig, HERE, f"{stem}.png")
    print(md)


if __name__ == "__main__":
    main()
