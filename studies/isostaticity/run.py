"""Isostaticity (paper §2): excess against kappa and mu, subregion counting, solver against LAMMPS.

``python studies/isostaticity/run.py [--quick]``. See README.md.
"""

import json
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






def fixed_depth(raw, slab):
    """δZ = Z − 2d of the non-rattler grains (≥ d+1 contacts, as O'Hern et al. 2003 count) in a slab at a fixed
    depth below the top of the pile (``slab = [from, to]`` mean diameters, ≥ 2 d from the walls and floor),
    and the mean overlap strain of their contacts: at a fixed depth the pressure is fixed, as in the
    jamming literature's isotropic packs, instead of growing through the pack."""
    nr = raw.without_rattlers()[0]
    if not (~nr.fixed).any():   # frictional packs (Z < d+1 for many grains) lose every grain to the d+1 rule
        return {"dZ_slab": float("nan"), "overlap_slab": float("nan"), "slab_grains": 0}
    z = nr.positions[:, -1]
    depth = (z[~nr.fixed].max() - z) / nr.mean_diameter
    m = nr.bulk_mask(2.0) & (depth >= slab[0]) & (depth < slab[1])
    if not m.any():
        return {"dZ_slab": float("nan"), "overlap_slab": float("nan"), "slab_grains": 0}
    cm = m[nr.pairs[:, 0]] | m[nr.pairs[:, 1]]
    gam = nr.overlaps[cm] / (nr.radii[nr.pairs[cm, 0]] + nr.radii[nr.pairs[cm, 1]])
    return {"dZ_slab": float(nr.coordination()[m].mean() - 2 * nr.dim), "overlap_slab": float(np.mean(gam)),
            "slab_grains": int(m.sum())}


# the frictional negative control of the two μ = 0 exponent rows (README addendum; frictional_control.py)
EXPONENT_ROWS = ("§2 (with soft contacts): the frictionless excess vanishes like sqrt(overlap)",
                 "§2 (with soft contacts) at a fixed depth: the excess coordination vanishes like sqrt(overlap)")
CONTROL_FILE = HERE / "results" / "frictional_control.json"
CONTROL_RULE = ", and the window rejects the frictional negative control (else inconclusive)"
CONTROL_NOTE = ". Negative control (frictional packs"   # how the sentence apply_control adds to a note begins


def control_file(size):
    """The committed frictional control of this size (``frictional_control.json``), or None."""
    if not CONTROL_FILE.exists():
        return None
    doc = json.loads(CONTROL_FILE.read_text())
    return doc if doc.get("size") == size else None


def apply_control(claims, ctl):
    """``claims`` with the two μ = 0 exponent rows re-decided by the control (their verdict kept if the
    control passed, i.e. the window rejected the frictional packs, else inconclusive; a sentence and the rule
    added) and the control's own row after them. ``claims`` carry the verdicts of their own rules."""
    out, at = [], None
    for c in claims:
        if c["claim"] == ctl["row"]["claim"]:
            continue
        if c["claim"] in EXPONENT_ROWS:
            c = dict(c)
            kept = ctl["row"]["verdict"] == "supported"
            c["verdict"] = c["verdict"] if kept else "inconclusive"
            c["note"] = (c.get("note", "").rstrip().rstrip(".") + CONTROL_NOTE + f", the same fit, {ctl['row']['packs']} "
                         f"seeds): b = {C.fmt(ctl['b'], ctl['b_sem'])}, by this row's window "
                         f"{ctl['window_verdict_0.4_0.6']}: {'verdict kept' if kept else 'so this row is inconclusive'} "
                         "(frictional_control.json).")
            c["rule"] = c.get("rule", "") + CONTROL_RULE
            at = len(out) + 1
        out.append(c)
    if at is None:
        raise SystemExit("the claims have none of the exponent rows the frictional control decides")
    return out[:at] + [ctl["row"]] + out[at:]


def pack_record(sp, raw, slab):
    """One pack's row of the excess table: the rattler-free network (fewer than 2 contacts removed,
    repeatedly) and its counts, mean overlap strain, bulk δZ = Z_bulk − 2d, and (μ = 0) the fixed-depth slab's."""
    net = raw.without_rattlers(2)[0]
    cnt = I.count(net)
    gamma = float(np.mean(net.overlaps / (net.radii[net.pairs[:, 0]] + net.radii[net.pairs[:, 1]])))
    rec = {"mu": sp["friction"], "kappa": sp["stiffness"], "seed": sp["seed"], "M": cnt["M"],
           "rattlers": raw.n_grains - net.n_grains, "excess": cnt["excess_per_grain"], "Z": cnt["Z_with_walls"],
           "self_stress": cnt["self_stress"], "soft": cnt["soft_modes"], "overlap": gamma,
           # bulk coordination excess (grains >= 2 d from walls and top): no surface grains, not integer-limited
           "dZ_bulk": net.bulk_stats(2.0)["Z_bulk"] - 2 * net.dim,
           **(fixed_depth(raw, slab) if sp["friction"] == 0.0 else {})}
    return net, rec


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    # the stiffest frictional pours (2000 grains, kappa 1e6, damped dynamics) take ~10 min on a loaded core
    packs = C.campaign_packs(HERE, "lammps_" + p["size"], p["lammps"], timeout=900 if args.quick else 3600)
    recs = []
    for sp, raw in packs:
        net, rec = pack_record(sp, raw, p["slab_depth"])
        if sp["friction"] == 0.0:
            rec.update(C.solver_agreement(net))  # a soft mode the load excites: said in 'solver', goes on
            if sp["stiffness"] == max(p["lammps"]["stiffness"]) and sp["seed"] == p["lammps"]["seed"][0]:
                rec["subregions"] = I.subregion_counts(net, p["subregion_radii"], n_regions=p["subregion_regions"])
        recs.append(rec)

    def group(mu, key):
        out = []
        for k in sorted({r["kappa"] for r in recs}):
            v = np.array([r[key] for r in recs if r["mu"] == mu and r["kappa"] == k], float)
            v = v[np.isfinite(v)]
            out.append((k, v.mean() if len(v) else np.nan, v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.nan))
        return out

    rows = []
    for mu in sorted({r["mu"] for r in recs}):
        for (k, ex, exe), (_, z, ze), (_, ov, _), (_, df, dfe) in zip(group(mu, "excess"), group(mu, "Z"),
                                                                      group(mu, "overlap"), group(mu, "diff") if mu == 0 else
                                                                      [(0, np.nan, np.nan)] * 99):
            bz = [r["dZ_bulk"] for r in recs if r["mu"] == mu and r["kappa"] == k]
            rows.append([mu, f"{k:g}", C.fmt(ex, exe), C.fmt(z, ze), C.fmt(np.mean(bz), np.std(bz, ddof=1) / np.sqrt(len(bz)) if len(bz) > 1 else None),
                         f"{ov:.2e}", C.fmt(df, dfe) if mu == 0 else "—"])

    claims = []
    fr = [r for r in recs if r["mu"] == 0.0]
    g0 = group(0.0, "excess")
    b, be = C.fit_power([r["overlap"] for r in fr], [r["excess"] for r in fr])
    npk = len({r["seed"] for r in fr})
    # the exponent per pack series (one seed across kappa), then mean and s.e.m. over seeds
    bper = [C.fit_power([r["overlap"] for r in fr if r["seed"] == sd], [r["excess"] for r in fr if r["seed"] == sd])[0]
            for sd in sorted({r["seed"] for r in fr})]
    bm, bme = C.mean_sem(bper)
    bb, bbe = C.fit_power([r["overlap"] for r in fr], [r["dZ_bulk"] for r in fr])
    ex_hi, ex_hi_e = g0[-1][1], g0[-1][2]
    n_stiff = float(np.mean([r["excess"] * r["M"] for r in fr if r["kappa"] == g0[-1][0]]))
    dzb, dzbe = C.mean_sem([r["dZ_bulk"] for r in fr if r["kappa"] == g0[-1][0]])
    dzbe = float("nan") if dzbe is None else dzbe
    claims.append(C.claim("§2: a frictionless pack of rigid grains is isostatic, N_c + N_w = dM",
                          f"(N_c+N_w-dM)/M at kappa = {g0[-1][0]:g}, mu = 0 (rattlers removed)", ex_hi, ex_hi_e,
                          "≤ 0.02 at the stiffest kappa, and falling with kappa",
                          C.window_verdict(ex_hi, ex_hi_e, hi=0.02) if g0[0][1] > ex_hi else "not supported",
                          "excess by kappa: " + ", ".join(f"{k:g}: {e:.4f}" for k, e, _ in g0),
                          packs=npk, source="paper §2",
                          rule="window_verdict(hi=0.02): two redundant contacts per hundred grains"))
    claims.append(C.claim("§2 (with soft contacts): the frictionless excess vanishes like sqrt(overlap)",
                          "exponent b of excess ∝ overlap^b (mu = 0), fitted per seed across kappa", bm, bme,
                          "b in [0.4, 0.6]",
                          "inconclusive" if n_stiff <= 2 else C.window_verdict(bm, bme, 0.4, 0.6),
                          "per seed b = " + ", ".join(f"{x:.3g}" for x in bper) + f"; pooled fit {b:.3g} ± {be:.2g}; "
                          f"fit over {sum(r['excess'] > 0 for r in fr)} packs with positive excess; at the stiffest "
                          f"kappa the excess is {n_stiff:.3g} contacts per pack"
                          + (", integer-limited, so the exponent of these small packs is not a measurement of the "
                             "asymptotic law (the full size decides)" if n_stiff <= 2 else
                             " (more than the rule's 2: not integer-limited)")
                          + f". The bulk coordination excess Z - 2d (grains >= 2 d from the boundaries) gives b = "
                          f"{bb:.3g} ± {bbe:.2g} over the {sum(r['dZ_bulk'] > 0 for r in fr)} of {len(fr)} packs where "
                          f"it is positive (at the stiffest kappa {dzb:+.3g} ± {dzbe:.2g}"
                          + (", 0 within its noise, so that agreement is suggestive, not a test)" if abs(dzb) < 2 * dzbe
                             else ")")
                          + ". Gravity packs mix pressures over depth: the isotropic calibration without gravity is "
                          "studies/jamming's",
                          packs=npk, source="the jamming literature, not the paper: O'Hern, Silbert, Liu & Nagel, "
                          "PRE 68, 011306 (2003), z − z_c ∝ Δφ^(1/2) with overlap ∝ Δφ",
                          rule="window_verdict(0.4, 0.6) over per-seed exponents; inconclusive if the stiffest packs "
                               "have ≤ 2 excess contacts (integer-limited)"))
    # the same exponent at a fixed depth (fixed pressure), per seed across kappa
    bs = []
    for sd in sorted({r["seed"] for r in fr}):
        rr = [r for r in fr if r["seed"] == sd and r["dZ_slab"] > 0]
        if len(rr) >= 3:
            bs.append(C.fit_power([r["overlap_slab"] for r in rr], [r["dZ_slab"] for r in rr])[0])
    bsm, bse = C.mean_sem(bs)
    claims.append(C.claim("§2 (with soft contacts) at a fixed depth: the excess coordination vanishes like sqrt(overlap)",
                          f"exponent b of δZ ∝ overlap^b of the non-rattlers {p['slab_depth'][0]:g}-{p['slab_depth'][1]:g} d "
                          "below the top, fitted per seed across kappa", bsm, bse, "b in [0.4, 0.6]",
                          C.window_verdict(bsm, bse, 0.4, 0.6),
                          f"{len(bs)} of {npk} seeds with δZ_slab > 0 at every kappa; per seed b = "
                          + ", ".join(f"{x:.3g}" for x in bs) + "; δZ_slab (kappa, seed): "
                          + ", ".join(f"{r['kappa']:g}/{r['seed']}: {r['dZ_slab']:+.3f}" for r in fr)
                          + "; slab grains per pack: " + ", ".join(str(r["slab_grains"]) for r in fr),
                          packs=len(bs), source="the jamming literature: O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 "
                          "(2003), z − z_c ∝ Δφ^(1/2) in isotropic packs (a fixed depth fixes the pressure)",
                          rule="window_verdict(0.4, 0.6) over per-seed exponents"))
    g5 = group(0.5, "excess")
    if g5:
        z5 = group(0.5, "Z")
        claims.append(C.claim("§6.2: friction adds constraints: frictional packs are hypostatic in the frictionless "
                              "count, with Z between d+1 and 2d",
                              f"(N_c+N_w-dM)/M at kappa = {g5[-1][0]:g}, mu = 0.5", g5[-1][1], g5[-1][2],
                              "< 0 (Z < 2d = 4, >= d+1 = 3)",
                              C.window_verdict(g5[-1][1], g5[-1][2], hi=0.0) if z5[-1][1] >= 3 else "not supported",
                              f"Z (walls included) = {z5[-1][1]:.3f}; excess by kappa: "
                              + ", ".join(f"{k:g}: {e:.4f}" for k, e, _ in g5),
                              packs=npk, source="paper §6.2", rule="window_verdict(hi=0) on the excess, and Z ≥ d+1"))
    gd = group(0.0, "diff")
    claims.append(C.claim("§2: the forces follow from the geometry alone (solver = LAMMPS in the rigid limit)",
                          f"sum |f_solver - f_LAMMPS| / sum f_LAMMPS at kappa = {gd[-1][0]:g}, mu = 0", gd[-1][1], gd[-1][2],
                          "≤ 0.05 at the stiffest kappa",
                          C.window_verdict(gd[-1][1], gd[-1][2], hi=0.05),
                          "by kappa: " + ", ".join(f"{k:g}: {d:.3g}" for k, d, _ in gd) + " (median relative "
                          "difference: " + ", ".join(f"{k:g}: {d:.3g}" for k, d, _ in group(0.0, "diff_median"))
                          + "). The difference falls with kappa but slowly: a pack hyperstatic by even one contact "
                          "has a one-parameter family of balanced forces, and the solver's min-norm member is not "
                          "LAMMPS's elastic one; solver status: "
                          + ", ".join(sorted({str(r.get('solver')) for r in fr})),
                          packs=npk, source="paper §2", rule="window_verdict(hi=0.05): forces within 5 % of LAMMPS's"))
    sub = next((r["subregions"] for r in recs if "subregions" in r), None)
    figs = []
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    # positive excess (mu = 0: hyperstatic by the soft overlaps) and minus the negative one (mu = 0.5:
    # hypostatic in the frictionless count); packs with an excess of exactly 0 cannot be shown on log axes
    for mu, sign, mk in ((0.0, 1, "o"), (0.5, -1, "x")):
        rr = [r for r in recs if r["mu"] == mu and sign * r["excess"] > 0]
        if rr:
            ax[0].loglog([r["overlap"] for r in rr], [sign * r["excess"] for r in rr], mk,
                         label=f"{'' if sign > 0 else '-'}excess, mu = {mu:g}")
    ov = np.logspace(-5.5, -1.5, 20)   # the whole overlap range of the full size (kappa 1e3: ~2e-2)
    if np.isfinite(b):
        a0 = np.exp(np.mean([np.log(r["excess"]) - 0.5 * np.log(r["overlap"]) for r in fr if r["excess"] > 0]))
        ax[0].loglog(ov, a0 * np.sqrt(ov), "k--", label="∝ sqrt(overlap)")
    ax[0].set_xlabel("mean overlap / contact distance"); ax[0].set_ylabel("(N_c+N_w-dM)/M"); ax[0].legend(fontsize=7)
    ax[1].loglog([r["kappa"] for r in fr], [r["diff"] for r in fr], "o")
    ax[1].set_xlabel("kappa"); ax[1].set_ylabel("solver vs LAMMPS, sum|Δf|/sum f"); ax[1].set_title("mu = 0")
    sub_rows = []
    if sub:
        rs = [s["r"] for s in sub]
        dev = [s.get("mean_N0_minus_half_Next", s.get("N0_minus_half_Next_mean")) for s in sub]
        keys = list(sub[0].keys())
        mean_key = [k for k in keys if "minus" in k.lower() and "mean" in k.lower()]
        std_key = [k for k in keys if "minus" in k.lower() and ("std" in k.lower() or "sd" in k.lower())]
        next_key = [k for k in keys if "ext" in k.lower() and "minus" not in k.lower()]
        dev = np.array([s[mean_key[0]] for s in sub]) if mean_key else np.full(len(sub), np.nan)
        sd = np.array([s[std_key[0]] for s in sub]) if std_key else np.full(len(sub), np.nan)
        nex = np.array([s[next_key[0]] for s in sub]) if next_key else np.full(len(sub), np.nan)
        nreg = np.array([s.get("regions", 1) for s in sub], float)
        ax[2].errorbar(rs, dev, yerr=sd, fmt="o-", label="N_0 - N_ext/2 (± sd)")
        ax[2].plot(rs, nex / 2, "s--", label="N_ext/2")
        ax[2].axhline(0, color="k", lw=0.8); ax[2].legend(fontsize=7)
        ax[2].set_xlabel("region radius (d)"); ax[2].set_title(f"subregions, mu = 0, kappa = {max(p['lammps']['stiffness']):g}")
        sub_rows = [[s["r"], s.get("regions"), *(f"{s[k]:.3g}" for k in keys if k not in ("r", "regions"))] for s in sub]
        rel = float(np.max(np.abs(dev) / np.maximum(nex / 2, 1e-12)))
        dzr = -2 * dev / np.array([s["M_prime"] for s in sub], float)
        err_rel = float(np.max(sd / np.sqrt(nreg) / np.maximum(nex / 2, 1e-12)))
        claims.append(C.claim("§2: a subregion needs N_0 = N_ext/2 external forces on average (half the boundary "
                              "forces fix the other half)",
                              "max over radii of |<N_0 - N_ext/2>| / <N_ext/2>", rel, err_rel, "0",
                              "supported" if rel < 0.1 else "not supported",
                              f"radii {rs} d; N_ext/2 = " + ", ".join(f"{x:.3g}" for x in nex / 2)
                              + "; the fluctuation of N_0 - N_ext/2 grows with the region (sd "
                              + ", ".join(f"{x:.2g}" for x in sd) + "); the regions overlap in a small pack, so the "
                              "error (sd/sqrt(regions)) understates the true uncertainty. It restates Z = 2d for the "
                              "subregion (a count, not a separate prediction): N_0 - N_ext/2 = M'(d - Z'/2) exactly, "
                              "so the regions' own excess coordination is δZ' = -2<N_0 - N_ext/2>/<M'> = "
                              + ", ".join(f"{x:+.3g}" for x in dzr) + f" (bulk Z - 2d of these packs: {dzb:+.3g} "
                              f"± {dzbe:.2g}); a residual δZ' > 0 grows with the area M' while N_ext/2 grows with the "
                              "perimeter, so the ratio rises with r", kind="verification"))
    figs.append(C.savefig(fig, HERE, "isostaticity.png"))

    sec = "### Excess and solver difference (means ± s.e. over seeds; rattlers removed)\n\n" + C.md_table(
        ["mu", "kappa", "(N_c+N_w-dM)/M", "Z (walls incl.)", "bulk Z - 2d", "mean overlap", "solver vs LAMMPS"], rows)
    if sub:
        sec += "\n\n### Subregion counting (mu = 0)\n\n" + C.md_table(
            ["r", "regions", *(k for k in sub[0] if k not in ("r", "regions"))], sub_rows)
    # the pours' cost (each pack's /metadata wall_time_s, summed): the analysis time alone is what a rerun on a
    # finished campaign takes
    pour_s = float(sum(float(net.metadata.get("wall_time_s", 0.0)) for _, net in packs))
    p = {**p, "pour_core_seconds": round(pour_s, 1), "pours": len(packs)}
    sec = (f"Pours: {len(packs)} packs, {pour_s:.0f} core-seconds of LAMMPS in all (the sum of each pour's "
           f"`/metadata/wall_time_s`; {pour_s / 3600:.1f} core-hours); the time above is this analysis run's.\n\n" + sec)
    ctl = control_file(p["size"])
    if ctl is not None:  # the frictional negative control (README addendum), from its committed file
        claims = apply_control(claims, ctl)
    C.write_results(HERE, "isostaticity", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "isostaticity", "claims": claims}]))


if __name__ == "__main__":
    main()
