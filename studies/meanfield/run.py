"""Mean field (paper §4): τ, λ, Ansatz ratio, characteristic angles; the predicted cone against the Green function.

``python studies/meanfield/run.py [--quick]``. See README.md.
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

from nullstress import isostatic as I, meanfield as MF  # noqa: E402
from nullstress.packing import sequential as S  # noqa: E402


mean_err = C.mean_sem  # mean and s.e.m. over packs (nullstress.stats), error None for one pack


def moments(c, p):
    """First and second moment of a floor profile over its net load (the sum rule makes the net load 1)."""
    s = p.sum()
    return float((c * p).sum() / s), float((c ** 2 * p).sum() / s)


def isotropic_violation(u):
    """``|σ:u| / (|σ| |u|)`` of an isotropic stress ``σ = δ``: the scale a stress unrelated to the null-stress
    law gives (``|tr u| / (√2 |u|)`` in 2D)."""
    u = np.asarray(u, float)
    return float(abs(np.trace(u)) / (np.sqrt(2.0) * np.linalg.norm(u)))


def flamant_bins(bins, h):
    """Flamant's floor load (point force on an elastic half-plane, p = 2h³/(π(h²+x²)²)) integrated over each
    bin: the elastic stand-in reference for the central weight (the source here sits inside a layer)."""
    t = np.asarray(bins, float) / h
    cdf = (np.arctan(t) + t / (1 + t * t)) / np.pi
    return np.diff(cdf)


def per_pack(g, key):
    """Mean over the sources of each pack: one value per pack (the unit of the errors)."""
    packs = np.asarray(g["pack"])
    v = np.asarray(g[key], float)
    return [float(v[packs == k].mean()) for k in np.unique(packs)]


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    sq = p["sequential"]
    rows, seq = [], {"lambda": [], "ansatz": [], "a1": [], "a2": [], "hyper": [], "meanfield_error": [],
                     "violation": [], "violation_iso": []}
    green = {h: {"m2": [], "m2_pred": [], "m1": [], "abs": [], "profiles": [], "pred": [], "depth": [],
                 "pack": [], "W": [], "W_pred": [], "W_flamant": []} for h in p["heights"]}
    for seed in sq["seeds"]:
        net, sup = S.sequential(2, sq["grains"], sq["width"], seed=seed)
        a = MF.analyse(net, sup)
        ang = np.sort(a["angles_deg"])
        for k, v in (("lambda", a["lambda"]), ("ansatz", a["ansatz_ratio"]), ("a1", ang[0]), ("a2", ang[1]),
                     ("hyper", float(a["hyperbolic"])), ("meanfield_error", a["meanfield_error"]),
                     ("violation", a["violation_love"]), ("violation_iso", isotropic_violation(a["u"]))):
            seq[k].append(v)
        rows.append(["sequential", seed, net.n_free, f"{a['lambda']:.3f}", f"{ang[0]:.1f}, {ang[1]:.1f}",
                     a["hyperbolic"], f"{a['ansatz_ratio']:.3f}", f"{a['meanfield_error']:.3f}",
                     f"{a['axial_deviation']:.3f}"])
        # Green function (§4): unit weight straight down on each source, one source at a time
        z, x = net.positions[:, -1], net.positions[:, 0]
        floor = z[net.fixed].max()
        xmid = 0.5 * (net.box_lo[0] + net.box_hi[0])
        for h in p["heights"]:
            reach = h * np.tan(np.radians(max(abs(ang).max(), 45.0))) + 3.0     # keep the cone off the walls
            src = np.nonzero(~net.fixed & (np.abs(z - floor - h) < p["slab"] / 2)
                             & (np.abs(x - xmid) < 0.5 * sq["width"] - reach))[0]
            bins = np.arange(-2 * h - 5.5, 2 * h + 6.5, 1.0)
            for s in src:
                fp = I.floor_profile(net, sup, [s], bins=bins)
                c, pr = fp["centers"], fp["profile"]
                pred = MF.predicted_floor_bins(a["tau"], fp["depth"], bins)
                g = green[h]
                g["profiles"].append(pr)
                g["pred"].append(pred)
                g["depth"].append(fp["depth"])
                m1, m2 = moments(c, pr)
                g["m1"].append(m1 / fp["depth"])
                g["m2"].append(m2 / fp["depth"] ** 2)
                g["m2_pred"].append(moments(c, pred)[1] / fp["depth"] ** 2)
                g["abs"].append(np.abs(pr).sum())               # 1 if every floor force is positive
                # central weight: the net load within |x| < sqrt(lambda) h / 2, over the load in range
                inner = np.abs(c) < 0.5 * np.sqrt(max(a["lambda"], 0.0)) * fp["depth"]
                g["pack"].append(seed)
                g["W"].append(pr[inner].sum() / pr.sum())
                g["W_pred"].append(pred[inner].sum() / pred.sum())
                fl = flamant_bins(bins, fp["depth"])
                g["W_flamant"].append(fl[inner].sum() / fl.sum())
                g.setdefault("m2_flamant", []).append(moments(c, fl)[1] / fp["depth"] ** 2)
            green[h]["centers"] = bins[:-1] + 0.5

    # ---- LAMMPS packs: `lowest` support, LAMMPS forces
    # one group per kappa: the pours of one seed at two kappa share their insertion cloud, so they are not
    # independent packs and are never pooled into one error
    lams = {}
    for sp, net in C.campaign_packs(HERE, "lammps_" + p["size"], p["lammps"]):
        sup = I.support_graph(net, "lowest")
        a = MF.analyse(net, sup)
        ang = np.sort(a["angles_deg"])
        lam = lams.setdefault(float(sp["stiffness"]), {k: [] for k in (
            "lambda", "ansatz", "a1", "a2", "hyper", "meanfield_error", "violation", "violation_iso")})
        for k, v in (("lambda", a["lambda"]), ("ansatz", a["ansatz_ratio"]), ("a1", ang[0]), ("a2", ang[1]),
                     ("hyper", float(a["hyperbolic"])), ("meanfield_error", a["meanfield_error"]),
                     ("violation", a["violation_love"]), ("violation_iso", isotropic_violation(a["u"]))):
            lam[k].append(v)
        rows.append([f"LAMMPS mu=0 kappa={sp['stiffness']:g}", sp["seed"], net.n_free, f"{a['lambda']:.3f}",
                     f"{ang[0]:.1f}, {ang[1]:.1f}", a["hyperbolic"], f"{a['ansatz_ratio']:.3f}",
                     f"{a['meanfield_error']:.3f}", f"{a['axial_deviation']:.3f}"])

    claims = []
    groups = [("sequential", seq, len(seq["lambda"]))] + [
        (f"LAMMPS mu = 0, κ = {k:g}, lowest rule", lams[k], len(lams[k]["lambda"])) for k in sorted(lams)]
    for name, d, n in groups:
        v, e = mean_err(d["violation"])
        vi, _ = mean_err(d["violation_iso"])
        l_, le = mean_err(d["lambda"])
        claims.append(C.claim(
            f"§4.1: the stress obeys the null-stress law σ:u = 0 of the packs' own τ, with two real characteristics ({name} packs)",
            "|σ_Love : u| / (|σ_Love| |u|) over the bulk, σ_Love from the contact forces", v, e,
            "≤ 0.1, and hyperbolic (det u < 0) in every pack", (C.window_verdict(v, e, hi=0.1)
                                                                 if all(d["hyper"]) else "not supported"),
            f"an isotropic stress gives {vi:.3f} against the same u; λ = {C.fmt(l_, le)}, hyperbolic in "
            f"{int(sum(d['hyper']))}/{len(d['hyper'])} packs. The mean-field stress ρ F̄ τ obeys σ:u = 0 by "
            "construction, so the test is the Love stress of the actual forces",
            packs=n, source="paper §4.1", rule="window_verdict(hi=0.1): σ:u within a tenth of |σ||u|; all packs hyperbolic"))
    for name, d, n in groups:
        v, e = mean_err(d["ansatz"])
        claims.append(C.claim(
            f"§4: the mean-field Ansatz (F_α replaced by its local mean) is good ({name} packs)",
            "Ansatz ratio Σ<F − F̄|n> nnR / Σ<F̄|n> nnR over the bulk", v, e, "≤ 0.1 (« 1)",
            C.window_verdict(v, e, hi=0.1),
            f"|σ_Love − ρ F̄ τ|/|ρ F̄ τ| = {C.fmt(*mean_err(d['meanfield_error']))}"
            + (". In the sequential packs the frozen-support forces alternate in sign and grow with depth "
               "(sequential_support), so F_α is far from its mean" if name == "sequential" else ""),
            packs=n, source="paper §4 (the Ansatz was made for sequential packs)", rule="window_verdict(hi=0.1)"))
    hs = p["heights"]
    for h in hs:
        g = green[h]
        W, Wp, Wf = per_pack(g, "W"), per_pack(g, "W_pred"), per_pack(g, "W_flamant")
        sc = [(w - f) / (q - f) for w, q, f in zip(W, Wp, Wf)]
        v, e = mean_err(sc)
        claims.append(C.claim(
            f"§4.2: a point force spreads on the cone x = ±√λ h, not elastically (ensemble-averaged Green function, "
            f"sequential packs, h = {h:g} d)",
            "s = (W − W_Flamant)/(W_cone − W_Flamant), W = net floor load within |x| < √λ h/2", v, e,
            "s in [0.5, 1.5] (1: the predicted cone, 0: Flamant's elastic spreading)",
            C.window_verdict(v, e, 0.5, 1.5),
            f"per pack W = {', '.join(f'{w:.3f}' for w in W)}; predicted cone {np.mean(Wp):.3f}, Flamant "
            f"{np.mean(Wf):.3f}; {len(g['W'])} sources. <x²>/h² measured/predicted: "
            f"{C.fmt(*mean_err(g['m2']))} / {C.fmt(*mean_err(g['m2_pred']))}; Flamant truncated to the same bins "
            f"{np.mean(g['m2_flamant']):.3g}: a second moment cannot tell a cone from elastic spreading",
            packs=len(W), source="paper §4.2 (cone); Flamant half-plane as the elastic stand-in",
            rule="window_verdict(s, 0.5, 1.5): closer to the cone than to Flamant by 3 s.e.m. over packs"))
    ab = [mean_err(green[h]["abs"]) for h in hs]
    a0, a1 = per_pack(green[hs[0]], "abs"), per_pack(green[hs[-1]], "abs")
    v, e = mean_err(np.log(np.asarray(a1) / np.asarray(a0)))
    claims.append(C.claim("§3/§4: the Green function of a frozen-support sequential pack is noisy, and the noise "
                          "grows with depth",
                          f"ln(Σ|G|(h={hs[-1]:g}) / Σ|G|(h={hs[0]:g})) per pack (Σ|G| = 1 if all floor forces positive)",
                          v, e, "> 0", C.window_verdict(v, e, lo=0.0),
                          "Σ|G| by height: " + ", ".join(f"h={h:g}: {a[0]:.3g} ± {a[1] or 0:.2g}" for h, a in zip(hs, ab))
                          + "; the sum rule (net floor force = applied force) holds to round-off on every source",
                          packs=len(a0), source="this project's sequential_support study (frozen supports)",
                          rule="window_verdict(lo=0)"))

    fig, ax = plt.subplots(1, len(hs) + 1, figsize=(4 * (len(hs) + 1), 3.6))
    for k, h in enumerate(hs):
        g = green[h]
        if not g["profiles"]:
            continue
        P = np.array(g["profiles"])
        mean = P.mean(0)
        err = P.std(0, ddof=1) / np.sqrt(len(P)) if len(P) > 1 else 0 * mean
        ax[k].errorbar(g["centers"], mean, yerr=err, fmt="o-", ms=2, label="Green function (mean)")
        ax[k].step(g["centers"], np.mean(g["pred"], 0), where="mid", color="r", label="mean-field cone")
        ax[k].set_title(f"h = {h:g} ({len(P)} sources)"); ax[k].set_xlabel("x - x_source (d)")
    ax[0].legend(fontsize=7); ax[0].set_ylabel("floor load per bin / applied")
    ax[-1].semilogy(hs, [a[0] for a in ab], "o-")
    ax[-1].set_xlabel("source height h (d)"); ax[-1].set_ylabel("sum |G| (noise)")
    figs = [C.savefig(fig, HERE, "green_vs_cone.png")]

    sec = "### Packs\n\n" + C.md_table(["pack", "seed", "grains", "lambda", "angles (deg)", "hyperbolic",
                                        "Ansatz ratio", "|Love - mean field|", "axial deviation"], rows)
    sec += "\n\n### Green function against the cone (sequential packs)\n\n" + C.md_table(
        ["h (d)", "sources", "<x^2>/h^2 measured", "<x^2>/h^2 predicted", "<x>/h measured", "sum |G|",
         "W (over packs)", "W cone", "W Flamant"],
        [[h, len(green[h]["m2"]), C.fmt(*mean_err(green[h]["m2"])), C.fmt(*mean_err(green[h]["m2_pred"])),
          C.fmt(*mean_err(green[h]["m1"])), C.fmt(*mean_err(green[h]["abs"])),
          C.fmt(*mean_err(per_pack(green[h], "W"))), C.fmt(*mean_err(per_pack(green[h], "W_pred"))),
          C.fmt(*mean_err(per_pack(green[h], "W_flamant")))] for h in hs])
    C.write_results(HERE, "meanfield", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "meanfield", "claims": claims}]))


if __name__ == "__main__":
    main()
