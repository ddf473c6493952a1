"""Compression-induced contacts (paper §6.3): δZ(γ), its exponent, the 4γ line, the rigidity length.

``python studies/compression/run.py [--quick]``. See README.md.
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

from nullstress import compression as CP  # noqa: E402
from nullstress.packing.pour import PourParams  # noqa: E402


def loglog_slope(x, y):
    """Slope of log y against log x, its standard error and the number of usable points
    (:func:`nullstress.stats.power_law_fit`; nan with fewer than 3 usable points)."""
    from nullstress.stats import power_law_fit
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 3:
        return float("nan"), float("nan"), int(ok.sum())
    f = power_law_fit(x[ok], y[ok])
    return f.beta, f.beta_err, int(ok.sum())


def compressions(q, p):
    """``[(seed, states, slabs_beta)]``: one compression series per seed (a list of per-step dicts) and its
    fixed-depth exponent (the fit of ``δZ = A γ^β`` over the bulk slabs of all its steps).

    With ``campaign = true`` (the full size) the pours and compressions are a ``nullstress.campaign`` with the
    operations ``pack`` and ``compress`` (resumable, failures recorded per job; the bulk margin is then the
    CLI's default 3). Otherwise ``compression.pour_and_compress`` runs in this process, with the spec's margin.
    """
    if p.get("campaign"):
        from nullstress.io import read_h5
        params = {"dim": q["dim"], "grains": q["grains"], "width": q["width"], "friction": 0.0,
                  "stiffness": q["stiffness"], "seed": list(q["seeds"]),
                  "gravity_factors": ",".join(f"{g:g}" for g in p["gravity_factors"])}
        out = []
        for sp, path, doc in C.campaign_jobs(HERE, f"compress_{q['dim']}d_{p['size']}", params, ("pack", "compress"),
                                          timeout=int(q.get("timeout", 900))):
            f = path / "compressed.h5"
            if not f.exists():
                print(f"warning: job {sp}: no compression ({doc})", file=sys.stderr)
                continue
            cdoc = read_h5(f, kind="compression")
            steps = cdoc["steps"]
            keys = [k for k in steps if k != "attrs"]
            n = len(steps["gravity_factor"])
            out.append((sp["seed"], [{k: float(steps[k][i]) for k in keys} for i in range(n)],
                        float(cdoc["fit"]["attrs"].get("slabs_beta", np.nan))))
        return out
    out = []
    for seed in q["seeds"]:
        params = PourParams(dim=q["dim"], grains=q["grains"], width=q["width"], stiffness=q["stiffness"], seed=seed)
        _, res = CP.pour_and_compress(params, gravity_factors=p["gravity_factors"], margin=q["margin"])
        out.append((seed, res.states, float(res.fit.get("slabs_beta", np.nan))))
    return out


def response_check(r):
    """Floor response to a point force on compressed networks (the rigidity-length cross-check, issue 7).

    One 2D pour per seed, compressed in the same LAMMPS run at ``r["gravity_factors"]``; on every step's
    network ``response.respond`` (stiffness method: the linear response of the contact network, one
    factorisation) with sources at each height of ``r["heights"]``. Returns one row per (step, height) with
    the seed means of FWHM/h, the two-peak index p(0)/p_max and Σ|p| beside δZ (bulk), ℓ_measured and h·δZ.
    """
    from nullstress import response as RS
    acc = {}
    for seed in r["seeds"]:
        params = PourParams(dim=r["dim"], grains=r["grains"], width=r["width"], stiffness=r["stiffness"], seed=seed,
                            sides=r.get("sides", "walls"))
        _, res = CP.pour_and_compress(params, gravity_factors=r["gravity_factors"], margin=r["margin"])
        for st, net in zip(res.states, res.networks):
            for h in r["heights"]:
                s, *_ = RS.respond(net, r["sources"], r["eps"], height=h, method="stiffness",
                                   bin_width=r["bin_width"], green=False, seed=seed)
                acc.setdefault((st["gravity_factor"], h), []).append(
                    {"dZ": st["dZ"], "dZ_global": st["dZ_global"], "gamma": st["gamma_overlap_all"],
                     "ell": st.get("rigidity_length_measured", np.nan), "h": s["h_mean"],
                     "fwhm": s["fwhm_over_h"]["value"], "tpi": s["two_peak_index"]["value"],
                     "tpi_sem": s["two_peak_index"]["sem"], "abs": s["floor_abs_sum"]["value"],
                     "lin": s["linearity"]["value"], "sources": s["sources"]})
    out = []
    for (G, h), v in sorted(acc.items()):
        m = {k: float(np.nanmean([x[k] for x in v])) if np.any(np.isfinite([x[k] for x in v])) else float("nan")
             for k in v[0]}
        for k in ("fwhm", "tpi", "abs"):
            a = np.array([x[k] for x in v], float)
            a = a[np.isfinite(a)]
            m[k + "_sem"] = float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else float("nan")  # over packs
        m["tpi_packs"] = [x["tpi"] for x in v]
        m.update({"G": G, "height": h, "seeds": len(v), "h_dZ": m["h"] * m["dZ"]})
        out.append(m)
    return out


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    series = {}
    rows = []
    for key in ("d2", "d3"):
        q = p[key]
        pts, slabs = [], {}
        for seed, states, slab_beta in compressions(q, p):
            slabs[seed] = slab_beta
            for s in states:
                # whole-pack pair (compression.py): no bulk sampling noise, exact zero at isostaticity
                pts.append((seed, s["gravity_factor"], s["gamma_overlap_all"], s["dZ_global"], s["dZ"],
                            s.get("rigidity_length", np.nan), s.get("rigidity_length_measured", np.nan),
                            s["packing_fraction"]))
                rows.append([f"{q['dim']}D", seed, f"{s['gravity_factor']:g}", f"{s['gamma_overlap_all']:.3g}",
                             f"{s['dZ_global']:.3f}", f"{s['dZ']:.3f}", f"{s['packing_fraction']:.3f}",
                             f"{s.get('rigidity_length', np.nan):.3g}", f"{s.get('rigidity_length_measured', np.nan):.3g}"])
        a = np.array([t[1:] for t in pts], float)
        fit = CP.fit_delta_z(a[:, 1], a[:, 2])
        bulk = CP.fit_delta_z(a[:, 1], a[:, 3])
        seed = np.array([t[0] for t in pts])
        series[key] = {"dim": q["dim"], "pts": a, "fit": fit, "bulk": bulk, "seed": seed, "seeds": seed.tolist(),
                       "slabs": slabs}

    claims = []
    for key, lab in (("d3", "3D"), ("d2", "2D")):
        s = series[key]
        f = s["fit"]
        seeds = sorted(set(s["seeds"]))
        per = [CP.fit_delta_z(s["pts"][s["seed"] == k, 1], s["pts"][s["seed"] == k, 2])["beta"] for k in seeds]
        beta, be = C.mean_sem(per)
        sb, sbe = C.mean_sem([s["slabs"][k] for k in seeds])
        claims.append(C.claim(f"§6.3: compression by a strain γ adds contacts linearly, δZ ∝ γ ({lab})",
                              f"β of δZ = A γ^β ({lab}, whole-pack δZ against mean overlap strain), fitted per pack",
                              beta, be, "β in [0.8, 1.2] (linear within 20 %)", C.window_verdict(beta, be, 0.8, 1.2),
                              "per pack β = " + ", ".join(f"{b:.3g}" for b in per) + f"; pooled fit {f['beta']:.3g} ± "
                              f"{f['beta_err']:.2g} over γ = {s['pts'][:, 1].min():.2g}..{s['pts'][:, 1].max():.2g}; "
                              f"bulk δZ gives β = {s['bulk']['beta']:.3g} ± {s['bulk']['beta_err']:.2g}. The jamming "
                              "literature (O'Hern et al., PRE 68, 011306 (2003), isotropic packs without gravity) has "
                              "z − z_c ∝ Δφ^(1/2); these packs are under gravity, where pressure grows with depth, so "
                              "the whole-pack exponent mixes depths. At fixed depth (bulk slabs 2 d thick, each "
                              f"pack's slabs of all steps fitted together) β = {C.fmt(sb, sbe)} over packs; the "
                              "isotropic calibration without gravity is studies/jamming's",
                              packs=len(per), source="paper §6.3 (δZ ≈ 6 φ g(2R) γ)",
                              rule="window_verdict(β, 0.8, 1.2) over per-pack fits"))
    s3 = series["d3"]
    per = []
    for k in sorted(set(s3["seeds"])):
        q3 = s3["pts"][s3["seed"] == k]
        i = np.argmin(q3[:, 1])
        per.append(q3[i, 2] / (4 * q3[i, 1]))
    ratio, rerr = C.mean_sem(per)
    claims.append(C.claim("§6.3: δZ ≈ 6 φ g(2R) γ ≈ 4γ (3D)",
                          "δZ / (4γ) at the smallest strain (3D), per pack", ratio, rerr, "in [0.5, 2]",
                          C.window_verdict(ratio, rerr, 0.5, 2.0),
                          "per pack: " + ", ".join(f"{r:.3g}" for r in per)
                          + ". δZ here is the coordination excess Z - 2d; read as extra contacts per grain (δZ/2) "
                          "the ratio halves. At small γ the measured excess is far above the linear estimate",
                          packs=len(per), source="paper §6.3", rule="window_verdict(0.5, 2): a factor 2 either way"))
    # rigidity length: the measured size where <N_0> reaches 0 against 1/δZ (the scaling estimate
    # `rigidity_length` is (a/b)/δZ by construction, so only `length_measured` tests the claim)
    s2 = series["d2"]
    allp = s2["pts"]
    per = []
    for k in sorted(set(s2["seeds"])):
        q2 = allp[s2["seed"] == k]
        b_, _, n_ = loglog_slope(1.0 / q2[:, 3], q2[:, 5])
        if n_ >= 3:
            per.append(b_)
    sl, sle = C.mean_sem(per)
    claims.append(C.claim("§6.3: a region is rigid beyond a size ∝ 1/δZ (rigidity length)",
                          "slope of log ℓ_measured against log(1/δZ_bulk) (2D), per pack", sl, sle, "in [0.7, 1.3]",
                          C.window_verdict(sl, sle, 0.7, 1.3),
                          f"{len(per)} packs with ≥ 3 steps where <N_0> reaches 0 inside the counting box; "
                          "ℓ_measured·δZ = " + ", ".join(f"{l * z:.3g}" for l, z in zip(allp[:, 5], allp[:, 3])
                                                       if np.isfinite(l)),
                          packs=len(per), source="paper §6.3 (ℓ* ∝ 1/δZ)",
                          rule="window_verdict(0.7, 1.3) over per-pack slopes; inconclusive with < 2 packs"))

    resp = response_check(p["response"])
    hmax = max(p["response"]["heights"])
    deep = sorted([m for m in resp if m["height"] == hmax], key=lambda m: m["dZ"])
    lo, hi = deep[0], deep[-1]
    # per pack (seed): the index change from the least to the most compressed step, then over packs
    dpk = [b - a for a, b in zip(lo["tpi_packs"], hi["tpi_packs"])]
    d_tpi, e_tpi = C.mean_sem(dpk)
    r = p["response"]
    claims.append(C.claim("§6.3: beyond the rigidity length the pack is elastic: the point-force response turns "
                          "from two peaks to one as compression grows (2D)",
                          f"change of the two-peak index p(0)/p_max from the least to the most compressed network, "
                          f"per pack (source at h ≈ {hmax:g} d, {r.get('sides', 'walls')} box {r['width']:g} d wide)",
                          d_tpi, e_tpi, "> 0", C.window_verdict(d_tpi, e_tpi, lo=0.0),
                          f"two-peak index {lo['tpi']:.3f} ± {lo['tpi_sem']:.2g} at h·δZ = {lo['h_dZ']:.2g} "
                          f"(G = {lo['G']:g}), {hi['tpi']:.3f} ± {hi['tpi_sem']:.2g} at h·δZ = {hi['h_dZ']:.2g} "
                          f"(G = {hi['G']:g}); FWHM/h {lo['fwhm']:.3g} -> {hi['fwhm']:.3g}, Σ|p| {lo['abs']:.3g} -> "
                          f"{hi['abs']:.3g}. The light-cone statistics proper are studies/light_cone's",
                          packs=len(dpk), source="paper §6.3",
                          rule="window_verdict(lo=0) on the per-pack index change"))

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    g = np.logspace(-4, -0.5, 50)
    for key, mk in (("d2", "o"), ("d3", "s")):
        s = series[key]
        ax[0].loglog(s["pts"][:, 1], s["pts"][:, 2], mk, label=f"{s['dim']}D measured")
        f = s["fit"]
        if np.isfinite(f["beta"]):
            ax[0].loglog(g, f["A"] * g ** f["beta"], "--", label=f"{s['dim']}D fit β = {f['beta']:.2f} ± {f['beta_err']:.2f}")
    ax[0].loglog(g, 4 * g, "k-", label="4γ (paper, 3D)")
    ax[0].set_xlabel("γ (mean overlap / contact distance)"); ax[0].set_ylabel("δZ = Z - 2d (whole pack)")
    ax[0].legend(fontsize=7)
    p2 = series["d2"]["pts"]
    ax[1].loglog(1 / p2[:, 3], p2[:, 4], "o", label="scaling estimate (a/b)/δZ")
    ax[1].loglog(1 / p2[:, 3], p2[:, 5], "s", label="measured: <N_0> = 0")
    ax[1].set_xlabel("1/δZ (bulk)"); ax[1].set_ylabel("rigidity length (d)"); ax[1].legend(fontsize=7)
    ax[1].set_title("2D")
    figs = [C.savefig(fig, HERE, "compression.png")]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for h, mk in zip(sorted({m["height"] for m in resp}), "os^"):
        ms = sorted([m for m in resp if m["height"] == h], key=lambda m: m["h_dZ"])
        x = [m["h_dZ"] for m in ms]
        for a, k, lab in ((ax[0], "fwhm", "FWHM / h"), (ax[1], "tpi", "two-peak index p(0)/p_max"),
                          (ax[2], "abs", "Σ|p| (floor)")):
            a.errorbar(x, [m[k] for m in ms], [m[k + "_sem"] if np.isfinite(m[k + "_sem"]) else 0 for m in ms],
                       fmt=mk + "-", capsize=3, label=f"source h ≈ {h:g} d")
            a.set_xscale("log"); a.set_xlabel("h · δZ (bulk)"); a.set_ylabel(lab); a.legend(fontsize=7)
    ax[1].axhline(1, c="k", lw=0.8)
    if hmax:
        ax[0].axhline(1.287, c="k", lw=0.8, ls="--")  # Flamant FWHM/h (2D elastic half-plane)
    figs.append(C.savefig(fig, HERE, "compression_response.png"))
    sec = "### Compression steps\n\n" + C.md_table(
        ["dim", "seed", "gravity factor", "γ", "δZ (whole pack)", "δZ (bulk)", "φ (bulk)", "ℓ* = (a/b)/δZ",
         "ℓ measured"], rows)
    r = p["response"]
    sec += (f"\n\n### Point-force response of the compressed networks ({r['dim']}D, {r['grains']} grains, seeds "
            f"{', '.join(map(str, r['seeds']))}; {r['sources']} sources per height, stiffness method; seed means ± s.e.m.)\n\n"
            + C.md_table(["G", "δZ (bulk)", "γ", "ℓ measured", "source h (d)", "h·δZ", "h/ℓ", "FWHM/h",
                          "two-peak index p(0)/p_max", "Σ|p|", "linearity"],
                         [[f"{m['G']:g}", f"{m['dZ']:.3f}", f"{m['gamma']:.3g}", f"{m['ell']:.3g}", f"{m['h']:.2f}",
                           f"{m['h_dZ']:.2f}", f"{m['h'] / m['ell']:.2f}" if np.isfinite(m['ell']) else "nan",
                           C.fmt(m["fwhm"], m["fwhm_sem"]), C.fmt(m["tpi"], m["tpi_sem"]), C.fmt(m["abs"], m["abs_sem"]),
                           f"{m['lin']:.2g}"] for m in resp]))
    C.write_results(HERE, "compression", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "compression", "claims": claims}]))


if __name__ == "__main__":
    main()
