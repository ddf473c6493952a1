"""Rigidity length (paper §6.3; Ellenbroek et al., PRE 80, 061307 (2009)): ℓ* against 1/δZ in deep packs.

``python studies/rigidity_length/run.py [--quick] [--cached]``. See README.md: the verdict rule is stated
there before the full run.

Per seed one frictionless 2D periodic pour at the softest kappa and a stiffness continuation through the
others (a resumable campaign, ``nullstress pack --from-stiffness K0 --stages all --settle fire``); per pack the
stiffness-matrix response of ``sources`` grains at one deep height h, cut profiles at every depth of
``depths`` below them and the floor profile (``lightcone.lstar_from_responses``: the root-mean-square
relative deviation D(z) of single-source profiles from the ensemble mean, ℓ* where D falls through 1,
bootstrap over packs), and the bulk excess coordination δZ = Z_bulk − 4 (rattlers removed). The claim: the
slope of log ℓ* against log 1/δZ over kappa (rule R4 of studies/light_cone, with its window).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import claims as C  # noqa: E402

import matplotlib  # noqa: E402
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from nullstress import lightcone as LC, response as rs, stiffness  # noqa: E402
from nullstress.packing.pour import PourParams, stiffness_ladder  # noqa: E402

#: rule R4 (README "Verdict rule"): the ±2 sem interval of the slope inside this window; the window of
#: studies/light_cone's R4, unchanged
LSTAR_WINDOW = (0.7, 1.3)
SRC = "paper §6.3; Ellenbroek, van Hecke & van Saarloos, PRE 80, 061307 (2009)"


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def packs(p):
    """``{kappa: [network per seed, by seed]}`` from one continuation per seed (every stage kept)."""
    ks = sorted(float(k) for k in p["kappa"])
    # the campaign's continuation steps kappa by x10 (nullstress pack --from-stiffness), the last capped
    ladder = stiffness_ladder(PourParams(stiffness=ks[-1], from_stiffness=ks[0], continuation_factor=p["factor"]))
    if ladder != ks:
        raise SystemExit(f"spec kappa {ks}: expected the stages of a continuation from {ks[0]:g} by factor "
                         f"{p['factor']:g}, {ladder}; fix kappa in spec.toml")
    par = {"dim": 2, "grains": p["grains"], "width": p["width"], "sides": "periodic", "friction": 0.0,
           "stiffness": [ks[-1]], "from_stiffness": ks[0], "stages": "all", "settle": "fire", "seed": p["seeds"]}
    got = C.campaign_packs(HERE, f"ladder_{p['size']}", par, timeout=int(p["pack_timeout"]),
                           run=not p.get("cached"))
    out = {k: [] for k in ks}
    for sp, net in sorted(got, key=lambda t: t[0]["seed"]):
        k = float(net.metadata["stiffness"])
        if k in out:
            out[k].append(net)
    return out


def respond(net, p):
    """The stiffness-matrix responses of one pack's sources at height h, with the ℓ* cuts."""
    K = stiffness.build(net)
    src = rs.choose_sources(net, p["sources"], height=p["height"], seed=int(net.metadata.get("seed", 0) or 0))
    return rs.stiffness_responses(net, src, depth_fractions=LC.lstar_depth_fractions(p["height"], p["depths"]),
                                  matrix=K)


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    p["cached"] = bool(args.cached)
    t0 = time.time()
    by = packs(p)
    ks = [k for k in sorted(by) if by[k]]
    log(f"packs: {', '.join(f'{k:g}: {len(by[k])}' for k in ks)} ({time.time() - t0:.0f} s)")
    Xcut = LC.profile_grid(3.0, 301)
    res = {}
    for k in ks:
        per_pack = []
        for net in by[k]:
            per_pack.append(respond(net, p))
        dz = [LC.excess_coordination_bulk(n, p["bulk_margin"]) for n in by[k]]
        ls, D, ls2 = LC.lstar_from_responses(per_pack, p["depths"], p["smooth"], p["lstar_smooth"], Xcut,
                                             p["n_boot"], last=p["crossing"] == "last")
        fs = max(abs(float(r.floor_sum) - 1) for R in per_pack for r in R)
        res[k] = {"packs": len(by[k]), "dz": C.mean_sem(dz), "dz_each": dz, "lstar": ls, "lstar_other": ls2, "D": D,
                  "floor_sum": fs,
                  "h": float(np.mean([r.h for R in per_pack for r in R])),
                  "residual": max(n.max_residual() for n in by[k])}
        log(f"kappa={k:g}: δZ = {res[k]['dz'][0]:.4g}, ℓ* = {ls.value:.3g} ± {ls.sem:.2g} d ({time.time() - t0:.0f} s)")
    finish(p, t0, ks, res)


def finish(p, t0, ks, res):
    inv = [1.0 / res[k]["dz"][0] for k in ks]
    ls = [res[k]["lstar"] for k in ks]
    s, se = LC.lstar_slope(inv, ls)
    bracketed = all(np.isfinite(e.value) and 0 < e.value < res[k]["h"] for e, k in zip(ls, ks))
    lo, hi = LSTAR_WINDOW
    if not bracketed or not (np.isfinite(s) and np.isfinite(se)):
        verdict = "inconclusive"
    elif s - 2 * se > lo and s + 2 * se < hi:
        verdict = "supported"
    elif s + 2 * se < lo or s - 2 * se > hi:
        verdict = "not supported"
    else:
        verdict = "inconclusive"
    npk = min(res[k]["packs"] for k in ks)
    claims = [C.claim(
        "§6.3 / Ellenbroek et al. 2009: single packs are disorder-dominated up to ℓ* ∝ 1/δZ (deep packs)",
        f"slope of log ℓ* against log(1/δZ_bulk) over kappa {', '.join(f'{k:g}' for k in ks)}, sources at "
        f"h = {p['height']:g} d", s, se, f"slope ± 2 sem inside [{lo}, {hi}]", verdict,
        "; ".join(f"kappa={k:g}: ℓ* = {C.fmt(e.value, e.sem)} d, 1/δZ = {i:.3g} d, ℓ* δZ = {e.value / i:.3g}"
                  for k, e, i in zip(ks, ls, inv))
        + ("" if bracketed else "; ℓ* not bracketed by the cuts (0 < ℓ* < h) at every kappa: inconclusive by the rule")
        + f". ℓ* is the {p['crossing']} fall of D(z) through 1 (lightcone.crossing_depth); by the "
        + ("first" if p["crossing"] == "last" else "last") + " fall, for the record: "
        + ", ".join(f"{k:g}: {C.fmt(res[k]['lstar_other'].value, res[k]['lstar_other'].sem)} d" for k in ks)
        + (f"; slope {C.fmt(*LC.lstar_slope(inv, [res[k]['lstar_other'] for k in ks]))}"),
        packs=npk, source=SRC,
        rule=f"R4 of studies/light_cone: slope ± 2 sem inside [{lo}, {hi}] supported, wholly outside not supported, "
             f"else inconclusive; inconclusive if ℓ* is not bracketed at some kappa; ℓ* the {p['crossing']} fall of D "
             "through 1")]
    fs = max(res[k]["floor_sum"] for k in ks)
    claims.append(C.claim("sum rule: the floor receives exactly the applied force (every source)",
                          "max |Σ p - 1| over every source", fs, None, "< 1e-9",
                          "supported" if fs < 1e-9 else "not supported", kind="verification"))
    rows = [[f"{k:g}", res[k]["packs"], C.fmt(*res[k]["dz"]), f"{1 / res[k]['dz'][0]:.3g}",
             C.fmt(res[k]["lstar"].value, res[k]["lstar"].sem),
             C.fmt(res[k]["lstar_other"].value, res[k]["lstar_other"].sem), f"{res[k]['h']:.2f}", f"{res[k]['residual']:.2g}",
             ", ".join(f"{z:g}: {d.value:.2f}" for z, d in res[k]["D"].items())] for k in ks]
    sec = ("### ℓ* per kappa (bootstrap over packs)\n\n" + C.md_table(
        ["kappa", "packs", "δZ_bulk", "1/δZ (d)", f"ℓ* (d, {p['crossing']} fall)",
         f"ℓ* (d, {'first' if p['crossing'] == 'last' else 'last'} fall)", "source h (d)", "max residual (m g)",
         "D(z) at the cut depths z (d)"], rows))
    figs = [plot(p, ks, res, s)]
    C.write_results(HERE, "rigidity_length", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "rigidity_length", "claims": claims}]))
    print(sec)


def plot(p, ks, res, s):
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for k in ks:
        z = list(res[k]["D"])
        ax[0].errorbar(z, [res[k]["D"][q].value for q in z], yerr=[np.nan_to_num(res[k]["D"][q].sem) for q in z],
                       fmt="o-", ms=3, label=f"kappa={k:g}")
    ax[0].axhline(1, color="k", lw=0.8)
    ax[0].set_xscale("log"); ax[0].set_yscale("log")
    ax[0].set_xlabel("depth below the source z (d)"); ax[0].set_ylabel("D(z) = rms ‖p_single − p̄‖/‖p̄‖")
    ax[0].set_title("ℓ*: where D falls through 1"); ax[0].legend(fontsize=8)
    inv = np.array([1 / res[k]["dz"][0] for k in ks])
    lv = np.array([res[k]["lstar"].value for k in ks]); le = np.array([np.nan_to_num(res[k]["lstar"].sem) for k in ks])
    ax[1].errorbar(inv, lv, yerr=le, fmt="o", label="ℓ* (bootstrap over packs)")
    ok = np.isfinite(lv) & (lv > 0)
    if ok.any():
        g = np.geomspace(inv.min() / 1.3, inv.max() * 1.3, 20)
        a1 = np.exp(np.mean(np.log(lv[ok]) - np.log(inv[ok])))
        ax[1].plot(g, a1 * g, "k--", lw=0.8, label="slope 1")
        if np.isfinite(s):
            a = np.exp(np.mean(np.log(lv[ok]) - s * np.log(inv[ok])))
            ax[1].plot(g, a * g ** s, "r-", lw=0.8, label=f"fit, slope {s:.2f}")
    ax[1].set_xscale("log"); ax[1].set_yscale("log")
    ax[1].set_xlabel("1/δZ_bulk (d)"); ax[1].set_ylabel("ℓ* (d)"); ax[1].legend(fontsize=8)
    ax[1].set_title(f"sources at h = {p['height']:g} d, {p['width']:g} d wide, periodic")
    return C.savefig(fig, HERE, "lstar.png")


if __name__ == "__main__":
    main()
