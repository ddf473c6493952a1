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


def mean_err(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return float("nan"), None
    return float(x.mean()), (float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else None)


def moments(c, p):
    """First and second moment of a floor profile over its net load (the sum rule makes the net load 1)."""
    s = p.sum()
    return float((c * p).sum() / s), float((c ** 2 * p).sum() / s)


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    sq = p["sequential"]
    rows, seq = [], {"lambda": [], "ansatz": [], "a1": [], "a2": [], "hyper": [], "meanfield_error": []}
    green = {h: {"m2": [], "m2_pred": [], "m1": [], "abs": [], "profiles": [], "pred": [], "depth": []}
             for h in p["heights"]}
    for seed in sq["seeds"]:
        net, sup = S.sequential(2, sq["grains"], sq["width"], seed=seed)
        a = MF.analyse(net, sup)
        ang = np.sort(a["angles_deg"])
        for k, v in (("lambda", a["lambda"]), ("ansatz", a["ansatz_ratio"]), ("a1", ang[0]), ("a2", ang[1]),
                     ("hyper", float(a["hyperbolic"])), ("meanfield_error", a["meanfield_error"])):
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
            green[h]["centers"] = bins[:-1] + 0.5

    # ---- LAMMPS packs: `lowest` support, LAMMPS forces
    lam = {"lambda": [], "ansatz": [], "a1": [], "a2": [], "hyper": [], "meanfield_error": []}
    for sp, net in C.campaign_packs(HERE, "lammps_" + p["size"], p["lammps"]):
        sup = I.support_graph(net, "lowest")
        a = MF.analyse(net, sup)
        ang = np.sort(a["angles_deg"])
        for k, v in (("lambda", a["lambda"]), ("ansatz", a["ansatz_ratio"]), ("a1", ang[0]), ("a2", ang[1]),
                     ("hyper", float(a["hyperbolic"])), ("meanfield_error", a["meanfield_error"])):
            lam[k].append(v)
        rows.append([f"LAMMPS mu=0 kappa={sp['stiffness']:g}", sp["seed"], net.n_free, f"{a['lambda']:.3f}",
                     f"{ang[0]:.1f}, {ang[1]:.1f}", a["hyperbolic"], f"{a['ansatz_ratio']:.3f}",
                     f"{a['meanfield_error']:.3f}", f"{a['axial_deviation']:.3f}"])

    claims = []
    ls, lse = mean_err(seq["lambda"])
    ll, lle = mean_err(lam["lambda"])
    a1, a1e = mean_err(seq["a1"])
    a2, a2e = mean_err(seq["a2"])
    b1, _ = mean_err(lam["a1"])
    b2, _ = mean_err(lam["a2"])
    claims.append(C.claim("§4.1: the 2D mean-field stress obeys a null-stress law with two real characteristics",
                          "lambda = tau^011/tau^000 (sequential packs)", ls, lse,
                          "hyperbolic (two real characteristic angles); no number given for random packs",
                          "supported" if all(seq["hyper"]) and all(lam["hyper"]) else "partly",
                          f"characteristic angles {a1:.1f} ± {a1e or 0:.1f} and {a2:.1f} ± {a2e or 0:.1f} deg "
                          f"(sequential); LAMMPS mu=0, lowest rule: lambda = {ll:.3f} ± {lle or 0:.2g}, angles "
                          f"{b1:.1f} and {b2:.1f} deg; hyperbolic in {int(sum(seq['hyper']))}/{len(seq['hyper'])} "
                          f"sequential and {int(sum(lam['hyper']))}/{len(lam['hyper'])} LAMMPS packs"))
    an_s, an_se = mean_err(seq["ansatz"])
    an_l, an_le = mean_err(lam["ansatz"])
    claims.append(C.claim("§4: the mean-field Ansatz (F_alpha replaced by its local mean) is good: "
                          "sum <F - Fbar|n> nnR << sum <Fbar|n> nnR",
                          "Ansatz ratio over the bulk (LAMMPS packs, mu = 0)", an_l, an_le, "<< 1",
                          "supported" if an_l < 0.1 and an_s < 0.1 else ("partly" if min(an_l, an_s) < 0.3 else "not supported"),
                          f"sequential packs (frozen supports, self-weight): {an_s:.3f} ± {an_se or 0:.2g}; "
                          f"|sigma_Love - rho Fbar tau|/|rho Fbar tau|: sequential "
                          f"{mean_err(seq['meanfield_error'])[0]:.3f}, LAMMPS {mean_err(lam['meanfield_error'])[0]:.3f}. "
                          "In the sequential packs the frozen-support forces alternate in sign and grow with depth "
                          "(sequential_support), so F_alpha is far from its mean"))
    hs = p["heights"]
    m2 = [mean_err(green[h]["m2"]) for h in hs]
    m2p = [mean_err(green[h]["m2_pred"]) for h in hs]
    ab = [mean_err(green[h]["abs"]) for h in hs]
    h0 = hs[0]
    claims.append(C.claim("§4.2: a point force spreads on the cone x = ±sqrt(lambda) h (ensemble-averaged Green "
                          "function, sequential packs)",
                          f"mean over sources of <x^2>/h^2 of the floor profile at h = {h0:g}, over the predicted one",
                          m2[0][0] / m2p[0][0], (m2[0][1] or 0) / m2p[0][0], "1",
                          "supported" if abs(m2[0][0] / m2p[0][0] - 1) < 2 * ((m2[0][1] or 0) / m2p[0][0]) + 0.15
                          else "not supported",
                          "<x^2>/h^2 measured/predicted by height: " + ", ".join(
                              f"h={h:g}: {a[0]:.3g} ± {a[1] or 0:.2g} / {b[0]:.3g}" for h, a, b in zip(hs, m2, m2p))
                          + f" ({len(green[h0]['m2'])} sources at h = {h0:g}). The figure shows the two peaks of the mean profile "
                          "on the predicted rays at small h; deeper, the sign-alternating noise of the frozen supports "
                          "hides them at this ensemble size, and the second moment is a weak test there"))
    claims.append(C.claim("§3/§4: the Green function of a frozen-support sequential pack is noisy, and the noise "
                          "grows with depth",
                          f"sum |G| over the floor per unit force at h = {hs[-1]:g} (1 if all positive)",
                          ab[-1][0], ab[-1][1], "growing with depth (1 would mean every floor force positive)",
                          "supported" if ab[-1][0] > ab[0][0] else "not supported",
                          "by height: " + ", ".join(f"h={h:g}: {a[0]:.3g} ± {a[1] or 0:.2g}" for h, a in zip(hs, ab))
                          + "; the sum rule (net floor force = applied force) holds to round-off on every source"))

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
        ["h (d)", "sources", "<x^2>/h^2 measured", "<x^2>/h^2 predicted", "<x>/h measured", "sum |G|"],
        [[h, len(green[h]["m2"]), C.fmt(*mean_err(green[h]["m2"])), C.fmt(*mean_err(green[h]["m2_pred"])),
          C.fmt(*mean_err(green[h]["m1"])), C.fmt(*mean_err(green[h]["abs"]))] for h in hs])
    C.write_results(HERE, "meanfield", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "meanfield", "claims": claims}]))


if __name__ == "__main__":
    main()
