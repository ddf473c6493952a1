"""Stiffness limit (paper §2, §6.2, §6.4): frictionless packs as kappa -> infinity, counting, forces, response.

``python studies/stiffness_limit/run.py [--quick] [--cached]``. See README.md.

For each contact stiffness kappa = k_n d/(m g) one (or a few) frictionless 2D periodic pours; per pack the
isostatic excess (N_c + N_w - dM)/M (``ContactNetwork.counts``, rattlers removed), the mean overlap / contact
distance, the bulk coordination excess Z - 2d, the geometry-only forces (``isostatic.solve_forces``) against
LAMMPS's (``compare_forces``), and the stiffness-matrix floor response to a point force at two source
heights (``response.respond``): FWHM/h, two-peak index, Σ|p| and the peak positions beside √λ (mean field
λ of the pack's support graph) and the rigidity length 1/δZ.
"""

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

from nullstress import isostatic as I  # noqa: E402
from nullstress import response as rs  # noqa: E402
from nullstress.packing.pour import PourParams, stiffness_ladder  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)






def ladder(p):
    """The kappa of one seed's pour: a direct pour at the softest kappa, then stiffness continuation through
    every kappa of the spec (``PourParams.from_stiffness``; issue 12's protocol), each stage static before the
    next. Refuses a spec whose kappa are not the stages of that continuation."""
    ks = sorted(float(k) for k in p["kappa"])
    pp = PourParams(stiffness=ks[-1], from_stiffness=ks[0], continuation_factor=p["factor"])
    if stiffness_ladder(pp) != ks:
        raise SystemExit(f"spec kappa {ks}: expected the stages of a continuation from {ks[0]:g} by factor "
                         f"{p['factor']:g} (got {stiffness_ladder(pp)}); fix kappa or factor in spec.toml")
    # the campaign pours with the package's continuation factor and static criterion (nullstress pack)
    for key, have, want in (("factor", p["factor"], PourParams.continuation_factor), ("ftol", p["ftol"], PourParams.ftol)):
        if float(have) != float(want):
            raise SystemExit(f"spec {key} = {have:g}: the campaign's pours use {want:g} (nullstress pack); "
                             f"set {key} = {want:g} in spec.toml")
    return ks


def get_packs(p):
    """``({seed: {kappa: ContactNetwork}}, pour seconds)``: one continuation per seed, every stage kept.

    The pours are one resumable campaign (``results/campaign_ladder_<size>_*``, not committed; ``nullstress
    pack --from-stiffness K0 --stages all --settle fire``), two seeds at a time; a rerun only redoes the
    analysis, a run stopped inside a ladder redoes that seed. ``--cached`` pours nothing.
    """
    ks = ladder(p)
    par = {"dim": p["dim"], "grains": p["grains"], "width": p["width"], "sides": "periodic", "friction": 0.0,
           "radii": p["radii"], "stiffness": [ks[-1]], "from_stiffness": ks[0], "stages": "all",
           "settle": p["settle"], "max_steps": int(p["max_steps"]), "seed": list(p["seeds"])}
    name = f"ladder_{p['size']}"
    got = C.campaign_packs(HERE, name, par, timeout=int(p["pack_timeout"]), run=not p.get("cached"))
    out = {}
    for sp, net in got:
        k = float(net.metadata["stiffness"])
        if k in ks:
            out.setdefault(int(sp["seed"]), {})[k] = net
    missing = [s for s in p["seeds"] if len(out.get(s, {})) < len(ks)]
    if missing:
        log(f"warning: seeds {missing} have not every kappa of {ks} yet (campaign {name}): left out")
    done = {s: out[s] for s in p["seeds"] if s not in missing}
    return done, C.campaign_seconds(HERE, name, par, timeout=int(p["pack_timeout"]))


def measure(raw, p):
    """Every per-pack number of the study (one dict)."""
    net = raw.without_rattlers(2)[0]
    cnt = net.counts()
    rad = net.radii
    overlap = float(np.mean(net.overlaps / (rad[net.pairs[:, 0]] + rad[net.pairs[:, 1]])))
    rec = {"kappa": float(raw.metadata["stiffness"]), "seed": int(raw.metadata["seed"]), "M": cnt["grains"],
           "rattlers": raw.n_grains - net.n_grains, "excess": cnt["excess_per_grain"],
           "excess_total": cnt["excess_total"], "overlap": overlap,
           "dZ_bulk": net.bulk_stats(p["bulk_margin"])["Z_bulk"] - 2 * net.dim,
           "steps": int(raw.metadata["lammps_steps"])}
    rec.update(C.solver_agreement(net))  # a soft mode the load excites: said in 'solver', goes on
    # mean-field λ of the support graph (§4), as response.respond computes it; a reference, may fail
    try:
        rec["lambda"] = float(rs.meanfield_lambda(raw, I.support_graph(raw, rule="lowest")))
    except Exception as exc:  # noqa: BLE001 -- say why, go on
        rec["lambda"], rec["lambda_note"] = float("nan"), str(exc).splitlines()[0][:160]
    rec["resp"] = {}
    for h in p["heights"]:
        t = time.perf_counter()
        # the stiffness path of response.respond (method="stiffness"), unrolled so that the per-source
        # responses of several seeds can be pooled into one ensemble (respond returns only the ensemble);
        # the pack as poured: rattlers carry nothing
        src = rs.choose_sources(raw, p["sources"], height=h, seed=rec["seed"])
        rec["resp"][h] = rs.stiffness_responses(raw, src, p["eps"])
        log(f"  response h={h:g}: {len(src)} sources, {time.perf_counter() - t:.1f} s")
    return rec


mean_sem = C.mean_sem  # nullstress.stats.mean_sem as (value, sem or None)


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    p["cached"] = bool(args.cached)
    recs, pour_s = [], {}
    by_seed, campaign_s = get_packs(p)
    for s, packs in sorted(by_seed.items()):
        for k in sorted(packs):
            raw = packs[k]
            # LAMMPS wall time of the ladder up to this stage, as recorded when it was made
            pour_s[k] = pour_s.get(k, 0.0) + float(raw.metadata.get("wall_time_s", 0.0))
            recs.append(measure(raw, p))
            r = recs[-1]
            log(f"seed {s} kappa={k:g}: excess {r['excess']:.4g} ({r['excess_total']} contacts), overlap "
                f"{r['overlap']:.3g}, bulk dZ {r['dZ_bulk']:.3g}, solver diff {r['diff']:.3g}, λ {r['lambda']:.3g}")
    kap = sorted({r["kappa"] for r in recs})
    by = {k: [r for r in recs if r["kappa"] == k] for k in kap}
    hs = sorted(p["heights"])

    # ---------------------------------------------------------------- per-kappa table
    agg = {}
    for k in kap:
        rr = by[k]
        a = {key: mean_sem([r[key] for r in rr]) for key in ("excess", "overlap", "dZ_bulk", "diff", "diff_median")}
        a["excess_total"] = float(np.mean([r["excess_total"] for r in rr]))
        a["M"] = float(np.mean([r["M"] for r in rr]))
        a["resp"] = {}
        for h in hs:
            # pool the sources of all seeds of this kappa into one ensemble
            ens = rs.ensemble([x for r in rr for x in r["resp"][h]], bin_width=p["bin"], x_max=p["x_max"])
            m = ens.metrics
            lam = float(np.nanmean([r["lambda"] for r in rr]))
            a["resp"][h] = {key: (m[key]["value"], m[key]["sem"]) for key in
                            ("h", "fwhm_over_h", "two_peak_index", "floor_abs_sum", "peaks_over_h", "floor_sum",
                             "above_fraction")}
            a["resp"][h]["lambda"] = lam
            a["resp"][h]["ens"] = ens
        agg[k] = a

    def inv(x):
        return 1.0 / x if np.isfinite(x) and x > 0 else float("nan")

    rows = []
    for k in kap:
        a = agg[k]
        rows.append([f"{k:g}", f"{a['M']:.0f}", C.fmt(*a["excess"]), f"{a['excess_total']:.3g}",
                     f"{a['overlap'][0]:.2e}", C.fmt(*a["dZ_bulk"]), C.fmt(*a["diff"]), C.fmt(*a["diff_median"]),
                     f"{pour_s.get(k, 0):.0f}"])
    rrows = []
    for k in kap:
        a = agg[k]
        for h in hs:
            q = a["resp"][h]
            rrows.append([f"{k:g}", f"{q['h'][0]:.2f}", C.fmt(*q["fwhm_over_h"]), C.fmt(*q["two_peak_index"]),
                          C.fmt(*q["floor_abs_sum"]), C.fmt(*q["peaks_over_h"]),
                          f"{np.sqrt(q['lambda']):.3g}" if np.isfinite(q["lambda"]) and q["lambda"] > 0 else "–",
                          f"{inv(a['dZ_bulk'][0]):.3g}", f"{inv(2 * a['excess'][0]):.3g}", f"{q['floor_sum'][0]:.6f}"])

    # ---------------------------------------------------------------- claims
    claims = []
    npk = len(p["seeds"])
    # b per seed (one continuation = one history), fitted across the kappa whose packs are not integer-limited
    # (every seed >= min_excess excess contacts there); mean ± s.e. over seeds (README, rule stated before the run)
    kfit = [k for k in kap if min(r["excess_total"] for r in by[k]) >= p["min_excess"]]
    bper = [C.fit_power([r["overlap"] for r in recs if r["seed"] == s and r["kappa"] in kfit],
                        [r["excess"] for r in recs if r["seed"] == s and r["kappa"] in kfit])[0] for s in p["seeds"]]
    bm, bme = mean_sem(bper) if len(kfit) >= 3 else (float("nan"), None)
    bb = [C.fit_power([r["overlap"] for r in recs if r["seed"] == s], [r["dZ_bulk"] for r in recs if r["seed"] == s])[0]
          for s in p["seeds"]]
    n_hi = agg[kap[-1]]["excess_total"]
    claims.append(C.claim(
        "§2 rigid limit along a stiffness continuation: the frictionless excess vanishes like sqrt(overlap)",
        f"exponent b of (N_c+N_w-dM)/M ∝ (mean overlap/d)^b, fitted per seed across kappa "
        f"{', '.join(f'{k:g}' for k in kfit)} (rattlers removed)", bm, bme, "b in [0.4, 0.6]",
        "inconclusive" if len(kfit) < 3 else C.window_verdict(bm, bme, 0.4, 0.6),
        "per seed b = " + ", ".join(f"{x:.3g}" for x in bper) + "; excess by kappa: "
        + ", ".join(f"{k:g}: {agg[k]['excess'][0]:.4g} ({agg[k]['excess_total']:.3g} contacts)" for k in kap)
        + f"; fitted where every pack has >= {p['min_excess']} excess contacts ({len(kfit)} kappa; at the stiffest "
        f"kappa {n_hi:.3g} contacts per pack); bulk Z - 4 per seed gives b = "
        + ", ".join(f"{x:.3g}" for x in bb) + ". One pour per seed at the softest kappa, each stiffer pack the "
        "same pack re-minimised at the higher kappa (issue 12's continuation), so b is the exponent of one history "
        "unloading towards the rigid limit; studies/isostaticity measures it on direct pours",
        packs=npk, source="the jamming literature: O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003), "
        "z - z_c ∝ Δφ^(1/2) with the overlap ∝ Δφ; not the paper",
        rule="window_verdict(0.4, 0.6) on the mean over seeds, k = 3 standard errors"))
    d = [agg[k]["diff"] for k in kap]
    claims.append(C.claim(
        "§2: the forces follow from the geometry alone (solver = LAMMPS in the rigid limit, along a continuation)",
        f"Σ|f_solver - f_LAMMPS| / Σ f_LAMMPS at kappa = {kap[-1]:g}", d[-1][0], d[-1][1], "≤ 0.05 at the stiffest kappa",
        C.window_verdict(d[-1][0], d[-1][1], hi=0.05),
        "by kappa: " + ", ".join(f"{k:g}: {C.fmt(*x)}" for k, x in zip(kap, d)) + " (median relative difference: "
        + ", ".join(f"{k:g}: {agg[k]['diff_median'][0]:.3g}" for k in kap) + "); solver status: "
        + ", ".join(sorted({str(r.get('solver')) for r in recs}))
        + ". A pack hyperstatic by n contacts has an n-parameter family of balanced forces; the solver's "
        "min-norm member differs from LAMMPS's elastic one unless n = 0",
        packs=npk, source="paper §2 (0 in the limit); 0.05 is this project's threshold, as in studies/isostaticity",
        rule="window_verdict(hi=0.05) on the mean over seeds, k = 3 standard errors"))
    sabs = {h: [agg[k]["resp"][h]["floor_abs_sum"] for k in kap] for h in hs}
    tpi = {h: [agg[k]["resp"][h]["two_peak_index"] for k in kap] for h in hs}
    hi = kap[-1]
    claims.append(C.claim(
        "§6.2/§6.4: as kappa → ∞ the frictionless response approaches the null-stress shape (two peaks at "
        "±√λ h, positive, Σ|p| → 1)",
        f"Σ|p| of the mean floor profile at h ≈ {hs[0]:g} d, kappa = {hi:g}", sabs[hs[0]][-1][0], sabs[hs[0]][-1][1],
        "Σ|p| falls to 1, two-peak index < 1, peaks at √λ", "superseded",
        "; ".join(f"h={h:g}: Σ|p| " + ", ".join(f"{k:g}: {v:.3g}±{e:.2g}" for k, (v, e) in zip(kap, sabs[h]))
                  + "; two-peak index " + ", ".join(f"{k:g}: {v:.3g}" for k, (v, _) in zip(kap, tpi[h]))
                  + "; peak/h " + ", ".join(f"{k:g}: {agg[k]['resp'][h]['peaks_over_h'][0]:.2g}" for k in kap)
                  for h in hs)
        + f"; mean-field √λ ≈ {np.sqrt(np.nanmean([r['lambda'] for r in recs])):.2g}"
        + ". Reported, not decided here: the light-cone statistics, controls and rules are studies/light_cone's "
        "(errors here are bootstrap over the pooled sources)",
        packs=npk, superseded_by="light_cone"))
    fs = max(abs(agg[k]["resp"][h]["floor_sum"][0] - 1) for k in kap for h in hs)
    claims.append(C.claim("sum rule: the floor receives exactly the applied force (sanity of the response)",
                          "max |Σ p - 1| over all kappa and heights", fs, None, "< 1e-9",
                          "supported" if fs < 1e-9 else "not supported", kind="verification"))

    # ---------------------------------------------------------------- figures
    figs = []
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    ov = np.array([r["overlap"] for r in recs])
    exv = np.array([r["excess"] for r in recs])
    dzb = np.array([r["dZ_bulk"] for r in recs])
    ax[0].loglog(ov[exv > 0], exv[exv > 0], "o", label="(N_c+N_w-dM)/M")
    ax[0].loglog(ov[dzb > 0], dzb[dzb > 0], "s", mfc="none", label="bulk Z - 4")
    if (exv > 0).any():
        a0 = np.exp(np.mean(np.log(exv[exv > 0]) - 0.5 * np.log(ov[exv > 0])))
        g = np.logspace(np.log10(ov.min()) - 0.2, np.log10(ov.max()) + 0.2, 20)
        ax[0].loglog(g, a0 * np.sqrt(g), "k--", label="∝ sqrt(overlap)")
        ax[0].axhline(1.0 / np.mean([r["M"] for r in recs]), color="gray", lw=0.8, ls=":", label="1 contact / M")
    ax[0].set_xlabel("mean overlap / contact distance"); ax[0].legend(fontsize=7)
    ax[1].loglog([r["kappa"] for r in recs], [r["diff"] for r in recs], "o-", label="Σ|Δf|/Σf")
    ax[1].loglog([r["kappa"] for r in recs], [r["diff_median"] for r in recs], "s--", label="median rel.")
    ax[1].set_xlabel("kappa"); ax[1].set_title("solver vs LAMMPS, mu = 0"); ax[1].legend(fontsize=7)
    for h in hs:
        ax[2].errorbar(kap, [v for v, _ in sabs[h]], yerr=[np.nan_to_num(e) for _, e in sabs[h]], fmt="o-",
                       label=f"Σ|p|, h={h:g} d")
        ax[2].plot(kap, [v for v, _ in tpi[h]], "s--", label=f"two-peak index, h={h:g} d")
    ax[2].axhline(1, color="k", lw=0.8); ax[2].set_xscale("log"); ax[2].set_xlabel("kappa")
    ax[2].set_title("floor response (null stress: Σ|p| = 1, index < 1)"); ax[2].legend(fontsize=7)
    figs.append(C.savefig(fig, HERE, "stiffness_limit.png"))
    for h in hs:
        lam = agg[hi]["resp"][h]["lambda"]
        name = f"profiles_h{h:g}.png"
        rs.plot_profiles(HERE / "results" / name, {f"kappa={k:g}": agg[k]["resp"][h]["ens"] for k in kap},
                         lam=lam if np.isfinite(lam) else None,
                         title=f"frictionless floor profiles against kappa, source height {h:g} d")
        figs.append(name)

    sec = ("### Counting and forces (rattlers removed; one row per kappa, mean ± s.e. over seeds)\n\n"
           + C.md_table(["kappa", "M", "(N_c+N_w-dM)/M", "excess contacts", "mean overlap/d", "bulk Z - 4",
                         "solver vs LAMMPS Σ|Δf|/Σf", "median rel.", "ladder s to here (Σ seeds)"], rows)
           + "\n\n### Floor response (stiffness matrix, sources pooled; ± bootstrap s.e.)\n\n"
           + C.md_table(["kappa", "h (d)", "FWHM/h", "two-peak index", "Σ|p|", "peak/h", "√λ (mean field)",
                         "1/δZ bulk (d)", "1/(2·excess) (d)", "Σp"], rrows))
    # seconds: the analysis of this run plus the campaign's recorded pour time (the cost of a fresh run,
    # however many sittings the pours took)
    C.write_results(HERE, "stiffness_limit", claims, sec + f"\n\nThe run time above includes the campaign's "
                    f"recorded pour time, {campaign_s:.0f} s (results/campaign_ladder_{p['size']}_*).", figs, p,
                    time.time() - t0 + campaign_s)
    print(C.tables([{"study": "stiffness_limit", "claims": claims}]))
    print(sec)


if __name__ == "__main__":
    main()
