"""Study response_friction: where does a push arrive on the floor, frictionless against frictional packs?

    python studies/response_friction/run.py [--quick] [--write-campaign]

Pours LAMMPS packs (spec.toml [quick] or [full].analysis), measures the stiffness-matrix linear response
(validated against LAMMPS fix addforce in tests/test_response.py) of many sources at two heights, bins the
floor profiles, and writes results/results.json, results/results.md, figures, and the README's results
section. Paper §6.4 (Fig. 1) and §6.2.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from nullstress import response as rs
from nullstress.packing.pour import PourParams, pour

HERE = Path(__file__).resolve().parent


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def excess_coordination(net):
    """Mean contacts per non-rattler free grain (walls included) minus the isostatic 2d (frictionless)."""
    z = net.coordination()
    ok = (~net.fixed) & (z >= net.dim + 1)
    Z = float(z[ok].mean())
    return Z, Z - 2 * net.dim


def measure(net, heights, k, cfg, label):
    """Ensembles per height, the Green-function reference where the support graph allows, λ."""
    out = {}
    gref = {}
    note = ""
    lam = float("nan")
    mu = float(net.metadata.get("friction", 0.0) or 0.0)
    sup_net = None
    if mu == 0:
        try:
            sup_net, sup, kept = rs.reference_support(net)
            lam = rs.meanfield_lambda(sup_net, sup)
        except Exception as exc:  # noqa: BLE001 -- the reference may not exist; say why
            note = f"green function: {str(exc).splitlines()[0][:140]}"
    for h in heights:
        src = rs.choose_sources(net, k, height=h, seed=0)
        R = rs.stiffness_responses(net, src)
        out[h] = R
        if sup_net is not None:
            try:
                rows = np.searchsorted(kept, src)
                ok = kept[np.minimum(rows, len(kept) - 1)] == src
                gref[h] = [rs.green_function_response(sup_net, int(r), RR.push, support=sup)
                           for r, RR, o in zip(rows, R, ok) if o]
            except Exception as exc:  # noqa: BLE001
                note = f"green function: {str(exc).splitlines()[0][:140]}"
    return out, gref, lam, note


def ens(R, cfg):
    return rs.ensemble(R, bin_width=cfg["bin"], x_max=cfg["x_max"])


def mv(m, key):
    return m[key]["value"], m[key]["sem"]


def run(cfg, outdir):
    t0 = time.perf_counter()
    figs = outdir / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    # the friction sweep at kappa0 (large box), and the frictionless stiffness sweep (a smaller box: the
    # settle costs ~ kappa^1/2 more steps); keys (mu, kappa, set)
    todo = [(mu, cfg["kappa"], "mu", cfg["grains"], cfg["width"]) for mu in cfg["friction"]]
    todo += [(0.0, kap, "kappa", cfg["sweep_grains"], cfg["sweep_width"]) for kap in cfg["kappa_sweep"]]
    store = {}
    for mu, kap, tag, n, w in todo:
        for seed in cfg["seeds"]:
            t = time.perf_counter()
            net = pour(PourParams(dim=cfg["dim"], grains=n, friction=mu, width=w,
                                  sides=cfg["sides"], stiffness=kap, seed=seed, radii=cfg["radii"]))
            log(f"pour mu={mu} kappa={kap:g} N={n} seed={seed}: {time.perf_counter() - t:.0f} s, "
                f"{net.n_contacts} contacts")
            store.setdefault((mu, kap, tag), []).append(net)
    rows = []
    results = {}
    for (mu, kap, tag), nets in store.items():
        allR = {h: [] for h in cfg["heights"]}
        allG = {h: [] for h in cfg["heights"]}
        notes, lams, dz = set(), [], []
        for net in nets:
            R, G, lam, note = measure(net, cfg["heights"], cfg["sources"], cfg, f"mu={mu}")
            for h in cfg["heights"]:
                allR[h] += R[h]
                allG[h] += G.get(h, [])
            lams.append(lam)
            if note:
                notes.add(note)
            if mu == 0:
                dz.append(excess_coordination(net)[1])
        for h in cfg["heights"]:
            E = ens(allR[h], cfg)
            Gn = ens(allG[h], cfg) if allG[h] else None
            m = E.metrics
            row = {"set": tag, "mu": mu, "kappa": kap, "h": m["h"]["value"], "n_sources": len(allR[h]),
                   "n_packs": len(nets), "grains": nets[0].n_grains,
                   "width": float(nets[0].box_hi[0] - nets[0].box_lo[0])}
            for key in ("fwhm_over_h", "two_peak_index", "floor_abs_sum", "peaks_over_h", "above_fraction",
                        "floor_sum", "width_exponent"):
                row[key], row[key + "_sem"] = mv(m, key)
            row["dZ"] = float(np.mean(dz)) if dz else None
            row["one_over_dZ"] = 1.0 / row["dZ"] if dz and row["dZ"] > 0 else None
            row["lambda_meanfield"] = float(np.nanmean(lams)) if np.any(np.isfinite(lams)) else None
            if Gn is not None:
                row["green_fwhm_over_h"], _ = mv(Gn.metrics, "fwhm_over_h")
                row["green_two_peak_index"], _ = mv(Gn.metrics, "two_peak_index")
                row["green_floor_abs_sum"], _ = mv(Gn.metrics, "floor_abs_sum")
            row["note"] = "; ".join(sorted(notes))
            rows.append(row)
            results[(tag, mu, kap, h)] = (E, Gn, row)
    # ---------------------------------------------------------------- figures
    kap0 = cfg["kappa"]
    for h in cfg["heights"]:
        ensd = {f"mu={mu:g}": results[("mu", mu, kap0, h)][0] for mu in cfg["friction"]}
        G = results.get(("mu", 0.0, kap0, h), (None, None))[1]
        lam = results.get(("mu", 0.0, kap0, h), (None, None, {}))[2].get("lambda_meanfield")
        rs.plot_profiles(figs / f"profiles_mu_h{h:g}.png", ensd, green=G, lam=lam,
                         title=f"2D floor profiles, kappa={kap0:g}, source height {h:g} d")
        ensk = {f"mu=0 kappa={k:g}": results[("kappa", 0.0, k, h)][0] for k in cfg["kappa_sweep"]}
        rs.plot_profiles(figs / f"profiles_kappa_h{h:g}.png", ensk, lam=lam,
                         title=f"frictionless floor profiles against stiffness, source height {h:g} d")
    hmax = max(cfg["heights"])
    for mu in (min(cfg["friction"]), max(cfg["friction"])):
        net = store[(mu, kap0, "mu")][0]
        src = rs.choose_sources(net, 8, height=hmax, seed=0)
        R = rs.stiffness_responses(net, src)
        rs.plot_delta_sigma(figs / f"delta_sigma_mu{mu:g}.png", net, R, width=1.0,
                            title=f"mean Δσ^zz h/F, mu={mu:g}, kappa={kap0:g}, h={hmax:g} d, 8 sources")
    return rows, time.perf_counter() - t0


def fmt(v, e=None, nd=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    s = f"{v:.{nd}g}"
    if e is not None and isinstance(e, float) and math.isfinite(e):
        s += f" ± {e:.2g}"
    return s


def claims(rows, cfg):
    kap0 = cfg["kappa"]
    hs = sorted(cfg["heights"])
    get = {(r["set"], r["mu"], r["kappa"], min(hs, key=lambda h: abs(h - r["h"]))): r for r in rows}
    out = []
    # 1. frictionless packs: two peaks (light cone) -- §6.4 null-stress prediction
    fr = [get[("mu", 0.0, kap0, h)] for h in hs] + [get[("kappa", 0.0, k, h)] for k in cfg["kappa_sweep"] for h in hs]
    two = [r for r in fr if r["two_peak_index"] + 2 * (r["two_peak_index_sem"] or 0) < 0.7
           and r["floor_abs_sum"] < 1.5]
    meas = "; ".join(f"kappa={r['kappa']:g} h={r['h']:.1f}: index {fmt(r['two_peak_index'], r['two_peak_index_sem'])},"
                     f" Σ|p| {fmt(r['floor_abs_sum'], r['floor_abs_sum_sem'])}" for r in fr)
    worst = max(fr, key=lambda r: r["floor_abs_sum"])
    out.append({"claim": "§6.4: a frictionless (null-stress) pack carries a point load along a light cone: two "
                         "floor peaks at ±√λ h in 2D, all-positive",
                "measured": "two-peak index (value at 0 / peak) and Σ|p| of the mean floor profile, mu = 0",
                "value": worst["floor_abs_sum"], "error": worst["floor_abs_sum_sem"],
                "expected": "index < 1 well outside its error, peaks at √λ, Σ|p| = 1",
                "verdict": "supported" if len(two) == len(fr) else ("partly" if two else "not supported"),
                "note": meas + ". Σ|p| > 1 means the response alternates in sign: not a cone of positive force."})
    # 2. Σ|p| as the excess contacts vanish
    sw = [get[("kappa", 0.0, k, hs[0])] for k in cfg["kappa_sweep"]]
    grows = sw[-1]["floor_abs_sum"] > sw[0]["floor_abs_sum"] + 2 * math.hypot(sw[-1]["floor_abs_sum_sem"] or 0,
                                                                              sw[0]["floor_abs_sum_sem"] or 0)
    out.append({"claim": "§6.2: as kappa → ∞ a frictionless pack tends to isostatic and its response to the "
                         "null-stress one (propagating, positive)",
                "measured": f"Σ|p| at h={hs[0]:g} d against kappa " + ", ".join(
                    f"{r['kappa']:g}: {fmt(r['floor_abs_sum'], r['floor_abs_sum_sem'])} (δZ={fmt(r['dZ'])})"
                    for r in sw),
                "value": sw[-1]["floor_abs_sum"], "error": sw[-1]["floor_abs_sum_sem"],
                "expected": "Σ|p| falls towards 1 and the two-peak index drops as δZ → 0",
                "verdict": "not supported" if grows else "inconclusive",
                "note": "Σ|p| grows with kappa: the linear response becomes wilder (near-soft modes of the "
                        "nearly isostatic pack), not a cleaner cone" if grows else
                        "no significant trend over this kappa range"})
    # 3. frictional: one broad Flamant-like peak
    mu_hi = max(cfg["friction"])
    fh = [get[("mu", mu_hi, kap0, h)] for h in hs]
    single = all(r["two_peak_index"] > 0.8 and r["floor_abs_sum"] < 1.3 for r in fh)
    close = all(abs(r["fwhm_over_h"] - rs.FLAMANT_FWHM) < max(0.3 * rs.FLAMANT_FWHM, 2 * (r["fwhm_over_h_sem"] or 0))
                for r in fh)
    out.append({"claim": "§6.4: a frictional (elastic) pack spreads the load into one broad peak under the "
                         "source (Flamant, FWHM/h = 1.287)",
                "measured": f"FWHM/h, mu={mu_hi:g}: " + ", ".join(
                    f"h={r['h']:.1f}: {fmt(r['fwhm_over_h'], r['fwhm_over_h_sem'])} (index "
                    f"{fmt(r['two_peak_index'], r['two_peak_index_sem'])}, Σ|p| {fmt(r['floor_abs_sum'])})"
                    for r in fh),
                "value": fh[0]["fwhm_over_h"], "error": fh[0]["fwhm_over_h_sem"],
                "expected": "single peak (index ≈ 1), Σ|p| ≈ 1, FWHM/h within 30% of 1.287",
                "verdict": "supported" if single and close else ("partly" if single or close else "not supported"),
                "note": ""})
    # 4. friction sweep
    ms = [get[("mu", mu, kap0, hs[-1])] for mu in cfg["friction"]]
    out.append({"claim": "friction sweep: the response crosses from the frictionless to the elastic shape as mu grows",
                "measured": f"h={hs[-1]:g} d: " + ", ".join(
                    f"mu={r['mu']:g}: FWHM/h {fmt(r['fwhm_over_h'], r['fwhm_over_h_sem'])}, Σ|p| "
                    f"{fmt(r['floor_abs_sum'], r['floor_abs_sum_sem'])}" for r in ms),
                "value": ms[-1]["floor_abs_sum"] - ms[0]["floor_abs_sum"], "error": None,
                "expected": "Σ|p| falls to ≈ 1 and the two-peak index rises to ≈ 1 with mu",
                "verdict": "supported" if ms[-1]["floor_abs_sum"] < ms[0]["floor_abs_sum"] else "not supported",
                "note": "value: Σ|p|(mu max) - Σ|p|(mu = 0)"})
    # 5. sum rule (sanity of the measurement)
    fs = max(abs(r["floor_sum"] - 1) for r in rows)
    out.append({"claim": "sum rule: the floor receives exactly the applied force",
                "measured": "max |Σ p - 1| over all ensembles", "value": fs, "error": None,
                "expected": "< 1e-9 (stiffness response is balanced to round-off)",
                "verdict": "supported" if fs < 1e-9 else "not supported", "note": ""})
    g = [r for r in rows if r.get("green_fwhm_over_h") is not None]
    notes = sorted({r["note"] for r in rows if r["note"]})
    out.append({"claim": "reference: isostatic Green function on the same frictionless packs (rattlers dropped)",
                "measured": ("Green FWHM/h " + ", ".join(f"kappa={r['kappa']:g} h={r['h']:.1f}: "
                                                          f"{fmt(r['green_fwhm_over_h'])}" for r in g))
                if g else "not available", "value": None, "error": None,
                "expected": "a two-peaked cone (exact for rigid frictionless grains)",
                "verdict": "inconclusive", "note": "; ".join(notes)[:400]})
    return out


def table(rows):
    head = ("| set | N | width | mu | kappa | h (d) | n | FWHM/h | two-peak index | Σ\\|p\\| | peak/h | above frac. | 1/δZ (d) |"
            " Green FWHM/h |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    body = ""
    for r in rows:
        body += (f"| {r['set']} | {r['grains']} | {r['width']:.0f} | {r['mu']:g} | {r['kappa']:g} | {r['h']:.2f} | {r['n_sources']} | "
                 f"{fmt(r['fwhm_over_h'], r['fwhm_over_h_sem'])} | {fmt(r['two_peak_index'], r['two_peak_index_sem'])} | "
                 f"{fmt(r['floor_abs_sum'], r['floor_abs_sum_sem'])} | {fmt(r['peaks_over_h'], r['peaks_over_h_sem'])} | "
                 f"{fmt(r['above_fraction'], r['above_fraction_sem'])} | {fmt(r['one_over_dZ'])} | "
                 f"{fmt(r.get('green_fwhm_over_h'))} |\n")
    return head + body


def write_outputs(rows, cl, cfg, size, wall, outdir):
    res = {"study": "response_friction", "size": size, "config": cfg, "wall_time_s": wall, "claims": cl,
           "table": rows}
    (outdir / "results.json").write_text(json.dumps(res, indent=1, default=float))
    md = [f"Size `{size}` ({wall:.0f} s here). Stiffness-matrix linear response (LAMMPS-validated) of "
          f"{cfg['sources']} sources per height and pack, {len(cfg['seeds'])} seed(s), {cfg['grains']} disks, "
          f"periodic width {cfg['width']:g} d. Errors: standard errors over sources (bootstrap for the profile "
          "metrics).", "", "| claim | measured | verdict |", "|---|---|---|"]
    for c in cl:
        md.append(f"| {c['claim']} | {c['measured']} | **{c['verdict']}** {c['note']} |")
    md += ["", table(rows), "", "Figures: " + ", ".join(f"`figures/{p.name}`" for p in
                                                       sorted((outdir / "figures").glob("*.png")))]
    text = "\n".join(md) + "\n"
    (outdir / "results.md").write_text(text)
    readme = HERE / "README.md"
    src = readme.read_text()
    a, b = "<!-- results -->", "<!-- /results -->"
    if a in src and b in src:
        i, j = src.index(a) + len(a), src.index(b)
        readme.write_text(src[:i] + "\n" + text + src[j:])


def toml_dump(d, prefix=""):
    """Tiny TOML writer for the campaign tables (str, numbers, bools, lists of those; nested tables)."""
    def val(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)
    lines = [f"{k} = {val(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{prefix}{k}]", toml_dump(v, prefix + k + ".")]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the quick size (a few minutes on 2 cores)")
    ap.add_argument("--write-campaign", action="store_true",
                    help="only write results/campaign_full.toml and campaign_full3d.toml (validated) and exit")
    ap.add_argument("--out", default=str(HERE / "results"))
    a = ap.parse_args(argv)
    spec = tomllib.loads((HERE / "spec.toml").read_text())
    outdir = Path(a.out)
    outdir.mkdir(parents=True, exist_ok=True)
    if a.write_campaign:
        from nullstress import campaign
        for key in ("full", "full3d"):
            sub = {k: v for k, v in spec[key].items() if k != "analysis"}
            campaign.parse_spec(sub, source=f"spec.toml [{key}]")
            (outdir / f"campaign_{key}.toml").write_text(toml_dump(sub) + "\n")
            log(f"wrote {outdir / f'campaign_{key}.toml'}")
        return 0
    size = "quick" if a.quick else "full"
    cfg = dict(spec["quick"]) if a.quick else {**spec["quick"], **spec["full"]["analysis"]}
    cfg.setdefault("radii", "uniform:0.2")
    cfg.setdefault("sides", "periodic")
    rows, wall = run(cfg, outdir)
    cl = claims(rows, cfg)
    write_outputs(rows, cl, cfg, size, wall, outdir)
    print(table(rows))
    for c in cl:
        print(f"- {c['verdict']}: {c['claim']}\n    {c['measured']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
