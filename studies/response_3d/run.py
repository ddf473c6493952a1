"""Response to a point load in 3D (paper §6.4, Fig. 1): a ring at √λ h (frictionless) or Boussinesq (frictional)?

``python studies/response_3d/run.py [--quick]``. See README.md.

Pours sphere packs in LAMMPS (periodic sides, flat floor) at mu = 0 and mu > 0, measures the stiffness-matrix
linear response (``nullstress.response.respond(method="stiffness")``) of many sources at one height h, bins
the floor load radially in r/h, and compares it with the Boussinesq half-space profile and with the
mean-field ring at r = √λ h (λ of the geometric tensor of the §6.1 ``lowest`` support graph, §4.2). One
source per friction is checked against LAMMPS ``fix addforce`` (``response.lammps_responses``).
"""

import math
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

from nullstress import isostatic as I, meanfield as MF, response as rs  # noqa: E402
from nullstress.io import read_network, write_network  # noqa: E402
from nullstress.packing.pour import PourParams, pour  # noqa: E402

#: Boussinesq FWHM/h of the continuous profile: (1+ρ²)^(-5/2) = 1/2 at ρ² = 2^(2/5) - 1 (twice the radius).
BOUSSINESQ_FWHM = 2.0 * math.sqrt(2.0 ** 0.4 - 1.0)


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def get_pack(p, mu, seed):
    """Pour (or reuse from results/packs/, not committed) one pack; returns (network, pour seconds)."""
    name = f"mu{mu:g}_N{p['grains']}_W{p['width']:g}_k{p['kappa']:g}_s{seed}.h5"
    path = HERE / "results" / "packs" / name
    if path.exists():
        net = read_network(path)
        return net, float(net.metadata.get("wall_time_s", float("nan"))), True
    t = time.perf_counter()
    net = pour(PourParams(dim=p["dim"], grains=p["grains"], width=p["width"], sides=p["sides"], friction=mu,
                          stiffness=p["kappa"], seed=seed, radii=p["radii"]))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_network(path, net, overwrite=True)
    return net, time.perf_counter() - t, False


def geometric_lambda(net):
    """λ = τ^011/τ^000 (§4.2) of the geometric tensor on the ``lowest`` support graph; purely geometric, so
    it exists even where the support graph has loops and the forces are not the isostatic ones."""
    try:
        sup = I.support_graph(net, rule="lowest")
        return float(MF.axial(MF.geometric_tensor(net, sup).tau).lam), ""
    except Exception as exc:  # noqa: BLE001 -- a reference only; say why it is missing
        lam = rs.meanfield_lambda(net)
        return lam, f"geometric tensor failed ({str(exc).splitlines()[0][:100]}); meanfield_lambda: {lam:.3g}"


def boussinesq_bins(edges):
    """Boussinesq σ_zz h²/F averaged over each annulus: load in [a, b] is (1+a²)^-3/2 - (1+b²)^-3/2."""
    e = np.asarray(edges, float)
    load = (1 + e[:-1] ** 2) ** -1.5 - (1 + e[1:] ** 2) ** -1.5
    return load / (np.pi * np.diff(e ** 2))


def lammps_check(net, k, p):
    """Stiffness response against LAMMPS fix addforce on ``k`` sources, about LAMMPS's re-settled state."""
    src = rs.choose_sources(net, k, height=p["height"], seed=1)
    t = time.perf_counter()
    sim, base = rs.lammps_session(net)
    with sim:
        lam = rs.lammps_responses(sim, base, src, p["eps"])
    st = rs.stiffness_responses(base, src, p["eps"])
    out = []
    for a, b in zip(st, lam):
        da, db = np.asarray(a.floor_loads), np.asarray(b.floor_loads)
        out.append({"source": int(a.source), "h": float(a.h),
                    "rel_L1": float(np.abs(da - db).sum() / max(np.abs(db).sum(), 1e-300)),
                    "sum_abs_stiffness": float(np.abs(da).sum()), "sum_abs_lammps": float(np.abs(db).sum()),
                    "lammps_linearity": float(b.linearity), "contacts_changed": int(b.contacts_changed)})
    return out, time.perf_counter() - t


def mv(m, key):
    return m[key]["value"], m[key]["sem"]


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    edges = None
    rows, ens, checks, notes = [], {}, [], []
    for mu in p["friction"]:
        Rs, lams, infos = [], [], []
        for seed in p["seeds"]:
            net, tp, reused = get_pack(p, mu, seed)
            log(f"pack mu={mu:g} seed={seed}: {net.n_grains} spheres, {net.n_contacts} contacts, "
                f"top {(net.positions[:, -1].max() - rs.floor_level(net)) / net.mean_diameter:.1f} d, "
                f"pour {tp:.0f} s{' (reused)' if reused else ''}")
            # the stiffness path of response.respond (choose_sources + stiffness_responses), kept per
            # source so that the sources of every seed pool into one ensemble
            src = rs.choose_sources(net, p["sources"], height=p["height"], seed=seed)
            Rs += rs.stiffness_responses(net, src, p["eps"])
            lam, note = geometric_lambda(net)
            lams.append(lam)
            if note:
                notes.append(f"mu={mu:g} seed {seed}: {note}")
            z = net.coordination()
            ok = (~net.fixed) & (z >= net.dim + 1)
            infos.append({"seed": seed, "pour_s": tp, "reused": reused, "Z": float(z[ok].mean()),
                          "rattlers": int(((~net.fixed) & (z < net.dim + 1)).sum()),
                          "top_over_h": float((net.positions[:, -1].max() - rs.floor_level(net))
                                              / net.mean_diameter / p["height"])})
            if p["lammps_check"] and seed == p["seeds"][0]:
                ch, tl = lammps_check(net, int(p["lammps_check"]), p)
                log(f"  LAMMPS check mu={mu:g}: {ch} ({tl:.0f} s)")
                checks += [{"mu": mu, "seconds": tl, **c} for c in ch]
        # pool every source of every seed into one ensemble (bootstrap errors over sources)
        E = rs.ensemble(Rs, bin_width=p["bin"], x_max=p["x_max"])
        edges = E.edges
        m = E.metrics
        row = {"mu": mu, "packs": len(infos), "n_sources": len(E.floor), "h": m["h"]["value"],
               "lambda_geometric": float(np.nanmean(lams)), "sqrt_lambda": float(np.sqrt(np.nanmean(lams))),
               "Z": float(np.mean([i["Z"] for i in infos])), "top_over_h": infos[0]["top_over_h"],
               "pour_s": [i["pour_s"] for i in infos], "reused_packs": any(i["reused"] for i in infos)}
        for key in ("peaks_over_h", "two_peak_index", "fwhm_over_h", "floor_abs_sum", "floor_sum",
                    "above_fraction", "width_exponent"):
            row[key], row[key + "_sem"] = mv(m, key)
        # the floor sum rule per source (the ensemble only gives the mean): worst |Σp - 1|
        row["max_sum_error"] = float(np.max(np.abs(E.per_source["floor_sum"] - 1.0)))
        # share of the net floor load inside the light cone r < √λ h (per source, then mean ± sem)
        inside = [float(r.floor_loads[np.linalg.norm(np.asarray(r.floor_offsets).reshape(len(r.floor_loads), -1),
                                                     axis=1) < row["sqrt_lambda"] * r.h].sum()) for r in Rs]
        row["inside_cone"], row["inside_cone_sem"] = float(np.mean(inside)), float(np.std(inside, ddof=1) / np.sqrt(len(inside)))
        # Boussinesq: load within ρ is 1 - (1 + ρ²)^-3/2
        row["inside_cone_boussinesq"] = float(1 - (1 + row["lambda_geometric"]) ** -1.5)
        rows.append(row)
        ens[mu] = E
        log(f"mu={mu:g}: peak/h {row['peaks_over_h']:.3g} ± {row['peaks_over_h_sem']:.2g}, ring index "
            f"{row['two_peak_index']:.3g}, FWHM/h {row['fwhm_over_h']:.3g}, Σ|p| {row['floor_abs_sum']:.3g}, "
            f"√λ {row['sqrt_lambda']:.3g}")
    centres = 0.5 * (edges[1:] + edges[:-1])
    pb = boussinesq_bins(edges)
    bq = rs.profile_metrics(centres, pb, 3)   # Boussinesq binned like the data (same first-bin index)
    cl = make_claims(rows, checks, bq, p)
    figs = [figure(ens, rows, edges, pb, p)]
    sections = tables(rows, checks, bq, notes)
    C.write_results(HERE, "response_3d", cl, sections, figs, params=p, seconds=time.time() - t0)
    for c in cl:
        print(f"- {c['verdict']}: {c['claim']}\n    {c['measured']}: {C.fmt(c['value'], c['error'])}")


def make_claims(rows, checks, bq, p):
    r0 = next(r for r in rows if r["mu"] == 0)
    rf = [r for r in rows if r["mu"] > 0][-1]
    out = []
    # 1. frictionless: a ring at √λ h (the null-stress light cone in 3D, §4.2 / §6.4)
    c = r0["sqrt_lambda"]
    tol = max(2 * (r0["peaks_over_h_sem"] or 0), p["bin"])
    at_ring = r0["peaks_over_h"] > 0 and abs(r0["peaks_over_h"] - c) <= tol
    dip = r0["two_peak_index"] + 2 * (r0["two_peak_index_sem"] or 0) < 0.7
    verdict = "supported" if at_ring and dip else ("partly" if at_ring or dip else "not supported")
    out.append(C.claim(
        "§6.4 in 3D: a frictionless pack carries a point load on a light cone: a floor ring at r = √λ h",
        f"mu=0: radial peak r/h (√λ = {c:.3g}); ring index p(0)/p(peak) {C.fmt(r0['two_peak_index'], r0['two_peak_index_sem'])}; "
        f"Σ|p| {C.fmt(r0['floor_abs_sum'], r0['floor_abs_sum_sem'])}",
        r0["peaks_over_h"], r0["peaks_over_h_sem"],
        f"peak at √λ = {c:.3g} (± max(2 sem, one bin)), ring index well below 1",
        verdict,
        f"h = {r0['h']:.2f} d, {r0['n_sources']} sources; FWHM/h {C.fmt(r0['fwhm_over_h'], r0['fwhm_over_h_sem'])} "
        f"(Boussinesq binned {bq['fwhm_over_h']:.3g}); Σ|p| = {r0['floor_abs_sum']:.2f} means the response "
        "alternates in sign (the mean-field 3D ring has a negative interior too, so Σ|p| = 1 is not required). "
        f"Net load inside r < √λ h: {C.fmt(r0['inside_cone'], r0['inside_cone_sem'])} (Boussinesq "
        f"{r0['inside_cone_boussinesq']:.3f}; mean-field ring: the whole load at the rim)."))
    # 2. frictional: one broad Boussinesq-like peak
    # the 2D study's criterion (response_friction): index > 0.8 and Σ|p| < 1.3
    single = rf["two_peak_index"] > 0.8 and rf["floor_abs_sum"] < 1.3
    close = abs(rf["fwhm_over_h"] - bq["fwhm_over_h"]) <= max(0.3 * bq["fwhm_over_h"], 2 * (rf["fwhm_over_h_sem"] or 0))
    out.append(C.claim(
        f"§6.4 in 3D: a frictional (mu={rf['mu']:g}) pack spreads the load into one broad peak (Boussinesq)",
        f"mu={rf['mu']:g}: FWHM/h; ring index {C.fmt(rf['two_peak_index'], rf['two_peak_index_sem'])}, "
        f"peak r/h {C.fmt(rf['peaks_over_h'], rf['peaks_over_h_sem'])}, Σ|p| {C.fmt(rf['floor_abs_sum'], rf['floor_abs_sum_sem'])}",
        rf["fwhm_over_h"], rf["fwhm_over_h_sem"],
        f"one central peak (index ≈ 1), FWHM/h within 30% of Boussinesq {bq['fwhm_over_h']:.3g} (binned; "
        f"continuous {BOUSSINESQ_FWHM:.3f})",
        "supported" if single and close else ("partly" if single or close else "not supported"),
        f"h = {rf['h']:.2f} d, {rf['n_sources']} sources"))
    # 3. sum rule
    fs = max(r["max_sum_error"] for r in rows)
    out.append(C.claim("sum rule: the floor receives exactly the applied force (every source, both frictions)",
                       "max over sources |Σ p − 1|", fs, None, "< 1e-9 (the stiffness response is balanced to round-off)",
                       "supported" if fs < 1e-9 else "not supported"))
    # 4. stiffness response = LAMMPS linear response
    if checks:
        worst = max(c["rel_L1"] for c in checks)
        out.append(C.claim(
            "the stiffness-matrix response is LAMMPS's linear response in 3D (fix addforce, ±ε re-settles)",
            "max over checked sources of Σ|Δp_stiff − Δp_LAMMPS| / Σ|Δp_LAMMPS|", worst, None, "≲ 1e-2",
            "supported" if worst < 1e-2 else ("partly" if worst < 0.1 else "not supported"),
            "; ".join(f"mu={c['mu']:g} source {c['source']} (h={c['h']:.2f}): rel {c['rel_L1']:.2g}, "
                      f"LAMMPS linearity {c['lammps_linearity']:.2g}, contacts changed {c['contacts_changed']}"
                      for c in checks)))
    return out


def tables(rows, checks, bq, notes):
    hdr = ["mu", "packs", "sources", "h (d)", "pile top / h", "Z", "√λ", "peak r/h", "ring index p(0)/p(peak)",
           "FWHM/h", "Σ|p|", "load inside r<√λh (Boussinesq)", "above frac.", "max |Σp−1|"]
    body = [[f"{r['mu']:g}", r["packs"], r["n_sources"], f"{r['h']:.2f}", f"{r['top_over_h']:.2f}", f"{r['Z']:.2f}",
             f"{r['sqrt_lambda']:.3f}", C.fmt(r["peaks_over_h"], r["peaks_over_h_sem"]),
             C.fmt(r["two_peak_index"], r["two_peak_index_sem"]), C.fmt(r["fwhm_over_h"], r["fwhm_over_h_sem"]),
             C.fmt(r["floor_abs_sum"], r["floor_abs_sum_sem"]),
             f"{C.fmt(r['inside_cone'], r['inside_cone_sem'])} ({r['inside_cone_boussinesq']:.3f})", C.fmt(r["above_fraction"], r["above_fraction_sem"]),
             f"{r['max_sum_error']:.1e}"] for r in rows]
    body.append(["Boussinesq (binned)", "", "", "", "", "", "", C.fmt(bq["peaks_over_h"]), C.fmt(bq["two_peak_index"]),
                 f"{bq['fwhm_over_h']:.3g} (continuous {BOUSSINESQ_FWHM:.3f})", "1", "", "", ""])
    out = "### Floor profiles\n\n" + C.md_table(hdr, body)
    out += ("\n\nErrors: bootstrap over sources (profile metrics) or standard error over sources (Σ|p|, above "
            "fraction). Ring index = mean load density in the first radial bin over its maximum. √λ: geometric "
            "tensor of the `lowest` support graph (§4.2), both frictions.")
    if checks:
        out += "\n\n### Stiffness response against LAMMPS fix addforce\n\n" + C.md_table(
            ["mu", "source", "h (d)", "rel. L1 difference", "Σ|p| stiffness", "Σ|p| LAMMPS", "LAMMPS linearity",
             "contacts changed", "seconds"],
            [[f"{c['mu']:g}", c["source"], f"{c['h']:.2f}", f"{c['rel_L1']:.2g}", f"{c['sum_abs_stiffness']:.3f}",
              f"{c['sum_abs_lammps']:.3f}", f"{c['lammps_linearity']:.2g}", c["contacts_changed"],
              f"{c['seconds']:.0f}"] for c in checks])
    if notes:
        out += "\n\nNotes: " + "; ".join(notes)
    return out


def figure(ens, rows, edges, pb, p):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    rf = np.linspace(0, edges[-1], 400)
    lam0 = next(r for r in rows if r["mu"] == 0)["lambda_geometric"]
    h = next(r for r in rows if r["mu"] == 0)["h"]
    for mu, E in ens.items():
        c = E.centres
        for ax, w in ((axes[0], np.ones_like(c)), (axes[1], 2 * np.pi * c)):
            ax.errorbar(c, w * E.floor_mean, yerr=w * E.floor_sem, fmt="o-", ms=2, lw=1, capsize=1, label=f"mu={mu:g}")
    for ax, w in ((axes[0], np.ones_like(rf)), (axes[1], 2 * np.pi * rf)):
        ax.plot(rf, w * rs.boussinesq(rf), "k--", lw=1, label="Boussinesq")
        if np.isfinite(lam0):
            # mean-field ring (§4.2, 2+1 wave equation) smoothed over one grain diameter (d/h in units of h)
            ax.plot(rf, w * MF.floor_profile_3d(lam0, 1.0, rf, 1.0 / h), ":", color="tab:gray", lw=1,
                    label="mean-field ring, smoothed d")
            ax.axvline(np.sqrt(lam0), color="tab:gray", lw=0.8, ls="-.", label="r = √λ h")
        ax.axhline(0, color="0.7", lw=0.5)
        ax.set_xlabel("r / h")
    axes[0].set_ylabel("floor load density  p h² / F")
    axes[1].set_ylabel("load per unit r/h:  2π (r/h) p h² / F")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"3D floor response, {p['grains']} spheres, width {p['width']:g} d, kappa {p['kappa']:g}, "
                 f"h ≈ {h:.1f} d (stiffness-matrix response)", fontsize=9)
    fig.tight_layout()
    return C.savefig(fig, HERE, "profiles_3d.png")


if __name__ == "__main__":
    main()
