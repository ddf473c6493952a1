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
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from nullstress import response as rs
from nullstress.packing.pour import PourParams

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import claims as C  # noqa: E402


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
            sup_net, sup, kept = rs.reference_support(net, max_grains=cfg.get("green_max_grains", 4000))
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


def packs(cfg, run=True):
    """``{(mu, kappa, set): [network per seed]}``: the pours, through nullstress campaigns (operation ``pack``,
    periodic sides), two at a time; a rerun resumes (``results/campaign_rf_<set>_<size>_<hash>/``).

    The friction sweep at kappa0 (``set = "mu"``); the frictionless stiffness sweep (``"kappa"``) reuses the
    mu = 0 packs where its size and kappa agree and pours the rest in its own campaign.
    """
    base = {"dim": cfg["dim"], "sides": cfg["sides"], "radii": cfg["radii"], "seed": list(cfg["seeds"])}
    tmo = int(cfg.get("timeout", 900))
    size = cfg.get("size", "quick")
    out = {}
    par = {**base, "grains": cfg["grains"], "width": cfg["width"], "stiffness": cfg["kappa"],
           "friction": list(cfg["friction"])}
    got = C.campaign_packs(HERE, f"rf_mu_{size}", par, timeout=tmo, run=run)
    cfg["pour_seconds"] = C.campaign_seconds(HERE, f"rf_mu_{size}", par, timeout=tmo)
    for sp, net in sorted(got, key=lambda t: (t[0]["friction"], t[0]["seed"])):
        out.setdefault((float(sp["friction"]), float(cfg["kappa"]), "mu"), []).append(net)
    same = cfg["sweep_grains"] == cfg["grains"] and cfg["sweep_width"] == cfg["width"]
    rest = [k for k in cfg["kappa_sweep"] if not (same and k == cfg["kappa"])]
    if same and cfg["kappa"] in cfg["kappa_sweep"]:
        out[(0.0, float(cfg["kappa"]), "kappa")] = out[(0.0, float(cfg["kappa"]), "mu")]
    if rest:
        par = {**base, "grains": cfg["sweep_grains"], "width": cfg["sweep_width"], "friction": 0.0,
               "stiffness": [float(k) for k in rest]}
        got = C.campaign_packs(HERE, f"rf_kappa_{size}", par, timeout=tmo, run=run)
        cfg["pour_seconds"] += C.campaign_seconds(HERE, f"rf_kappa_{size}", par, timeout=tmo)
        for sp, net in sorted(got, key=lambda t: (t[0]["stiffness"], t[0]["seed"])):
            out.setdefault((0.0, float(sp["stiffness"]), "kappa"), []).append(net)
    for key, nets in out.items():
        log(f"packs {key}: {len(nets)} ({', '.join(str(n.n_contacts) for n in nets)} contacts)")
    return out


POISSON = (0.1, 0.2, 0.3, 0.4, 0.45)


def elastic_reference(height, h, width, cfg):
    """FWHM/h and two-peak index of the finite-layer elastic floor profile (:mod:`nullstress.elastic`: a layer of
    the pile's height on a rigid floor, periodic width, a point force at height ``h``), binned as the packs'
    profiles are (:func:`nullstress.response.profile_metrics` on the same bins), for the Poisson ratios
    ``POISSON`` on a stuck floor and ν = 0.3 on a slipping one."""
    from nullstress import elastic as EL
    edges = np.linspace(-cfg["x_max"], cfg["x_max"], int(round(2 * cfg["x_max"] / cfg["bin"])) + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    out = {"height": height, "h": h, "width": width, "poisson": list(POISSON), "fwhm_over_h": [],
           "two_peak_index": [], "centres": centres.tolist(), "profiles": []}
    for nu in POISSON:
        prof = EL.layer_response(height, h, width, poisson=nu, cell=0.5).floor_profile(edges)
        m = rs.profile_metrics(centres, prof)
        out["fwhm_over_h"].append(m["fwhm_over_h"])
        out["two_peak_index"].append(m["two_peak_index"])
        out["profiles"].append(prof.tolist())
    m = rs.profile_metrics(centres, EL.layer_response(height, h, width, poisson=0.3, floor="slip",
                                                      cell=0.5).floor_profile(edges))
    out["slip_fwhm_over_h"] = m["fwhm_over_h"]
    return out


def elastic_window(ref):
    """The frictional row's window for FWHM/h: the finite-layer span over ν, widened by 30 % each side."""
    return 0.7 * min(ref["fwhm_over_h"]), 1.3 * max(ref["fwhm_over_h"])


def run(cfg, outdir):
    t0 = time.perf_counter()
    figs = outdir / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    # the friction sweep at kappa0 and the frictionless stiffness sweep; keys (mu, kappa, set)
    store = packs(cfg)
    rows = []
    results = {}
    measured = {}
    for (mu, kap, tag), nets in store.items():
        allR = {h: [] for h in cfg["heights"]}
        allG = {h: [] for h in cfg["heights"]}
        perpack = {h: [] for h in cfg["heights"]}
        notes, lams, dz = set(), [], []
        for net in nets:
            if id(net) not in measured:   # the kappa sweep's point at kappa0 is the mu = 0 set's packs
                measured[id(net)] = measure(net, cfg["heights"], cfg["sources"], cfg, f"mu={mu}")
            R, G, lam, note = measured[id(net)]
            for h in cfg["heights"]:
                allR[h] += R[h]
                perpack[h].append(R[h])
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
            # errors over packs: the metrics of each pack's own mean profile, then mean and s.e.m. over packs
            for key in ("fwhm_over_h", "two_peak_index", "floor_abs_sum"):
                per = [ens(R, cfg).metrics[key]["value"] for R in perpack[h]]
                row[key + "_packs"] = per
                row[key + "_pack_mean"], row[key + "_pack_sem"] = C.mean_sem(per)
            # the pile's height above the floor (99th percentile of the free grains' heights, as in
            # studies/light_cone): the layer height of the finite-layer elastic reference
            row["pack_height"] = float(np.mean([np.percentile(n.positions[~n.fixed, -1], 99) - rs.floor_level(n)
                                                for n in nets]))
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
    # ------------------------------------------------------- finite-layer elastic reference (frictional rows)
    mu_hi = max(cfg["friction"])
    for row in rows:
        if row["set"] == "mu" and row["mu"] == mu_hi and mu_hi > 0:
            h = min(cfg["heights"], key=lambda x: abs(x - row["h"]))
            row["elastic"] = elastic_reference(row["pack_height"], h, row["width"], cfg)
            log(f"elastic reference h={h:g}: FWHM/h " + ", ".join(
                f"ν={nu:g} {f:.3f}" for nu, f in zip(row["elastic"]["poisson"], row["elastic"]["fwhm_over_h"])))
    # ---------------------------------------------------------------- figures
    kap0 = cfg["kappa"]
    for h in cfg["heights"]:
        ensd = {f"mu={mu:g}": results[("mu", mu, kap0, h)][0] for mu in cfg["friction"]}
        G = results.get(("mu", 0.0, kap0, h), (None, None))[1]
        lam = results.get(("mu", 0.0, kap0, h), (None, None, {}))[2].get("lambda_meanfield")
        el = results.get(("mu", mu_hi, kap0, h), (None, None, {}))[2].get("elastic")
        refs = {f"elastic layer H={el['height']:.0f} d, ν={el['poisson'][i]:g}": (el["centres"], el["profiles"][i])
                for i in (0, -1)} if el else None
        rs.plot_profiles(figs / f"profiles_mu_h{h:g}.png", ensd, green=G, lam=lam, references=refs,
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


def sliding_push(q, log_prefix="push", partial=None):
    """A finite-amplitude LAMMPS push (``fix addforce``, ±ε re-settles) at small mu, where contacts may slide.

    The stiffness matrix treats every frictional contact as stuck (tangential spring k_t, independent of
    mu), so any mu > 0 gives the stuck-elastic response by construction. Here the push ε (in m g) is of
    order mu f at the contacts near the source, so Coulomb sliding can happen during the re-settle (§6.2).
    Per pack (seed) and mu: the mean over sources of Σ|p| of the LAMMPS push and of the stuck stiffness
    response of the same sources, and the mean normal force ``f̄`` of the contacts within 2 d of the sources.

    ``partial``: a JSON file that keeps the (mu, seed) rows done so far for this very ``q``, written after each
    one (atomically), so that a killed run resumes where it stopped.
    """
    out = []
    if partial is not None and Path(partial).exists():
        old = json.loads(Path(partial).read_text())
        if old.get("config") == q:
            out = old["rows"]
            log(f"{log_prefix}: resuming, {len(out)} done ({partial})")
    for mu in q["frictions"]:
        for seed in q["seeds"]:
            if any(r["mu"] == mu and r["seed"] == seed for r in out):
                continue
            t = time.perf_counter()
            pp = PourParams(dim=2, grains=q["grains"], friction=mu, width=q["width"], sides="periodic",
                            stiffness=q["kappa"], seed=seed, radii=q.get("radii", "uniform:0.2"))
            sim, net, _ = rs.pour_session(pp)
            try:
                src = rs.choose_sources(net, q["sources"], height=q["height"], seed=0)
                stuck = rs.stiffness_responses(net, src)
                push = rs.lammps_responses(sim, net, src, eps=q["eps"])
            finally:
                sim.close()
            x = net.positions
            near = np.zeros(net.n_contacts, bool)
            for s_ in src:
                mid = 0.5 * (x[net.pairs[:, 0]] + x[net.pairs[:, 1]])
                d = mid - x[s_]
                d[:, 0] -= np.round(d[:, 0] / (net.box_hi[0] - net.box_lo[0])) * (net.box_hi[0] - net.box_lo[0])
                near |= np.linalg.norm(d, axis=1) < 2.0
            fbar = float(net.normal_forces[near].mean()) if near.any() else float("nan")
            out.append({"mu": mu, "seed": seed, "sources": len(src), "eps": q["eps"], "f_near": fbar,
                        "eps_over_mu_f": q["eps"] / (mu * fbar) if mu > 0 else None,
                        "abs_push": float(np.mean([r.floor_abs_sum for r in push])),
                        "abs_stuck": float(np.mean([r.floor_abs_sum for r in stuck])),
                        "linearity": float(np.mean([r.linearity for r in push])),
                        "contacts_changed": float(np.mean([r.contacts_changed for r in push]))})
            out[-1]["seconds"] = round(time.perf_counter() - t, 1)
            log(f"{log_prefix} mu={mu} seed={seed}: {time.perf_counter() - t:.0f} s, Σ|p| push "
                f"{out[-1]['abs_push']:.3f}, stuck {out[-1]['abs_stuck']:.3f}")
            if partial is not None:
                C.atomic_text(Path(partial), json.dumps({"config": q, "rows": out}, indent=1) + "\n")
    return out


def fmt(v, e=None, nd=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    s = f"{v:.{nd}g}"
    if e is not None and isinstance(e, float) and math.isfinite(e):
        s += f" ± {e:.2g}"
    return s


FLAMANT_WINDOW = (0.7 * rs.FLAMANT_FWHM, 1.3 * rs.FLAMANT_FWHM)
STUCK = ("The stiffness matrix treats every frictional contact as stuck (tangential spring k_t, independent of "
         "mu), so any mu > 0 gives the stuck-elastic response by construction")


def pm(r, key):
    """Mean and s.e.m. over packs of one metric of a table row."""
    return r[key + "_pack_mean"], r[key + "_pack_sem"]


def claims(rows, cfg, push=None):
    """The study's rows; each rule is stated in README.md ("Verdict rules") before the run."""
    kap0 = cfg["kappa"]
    hs = sorted(cfg["heights"])
    npk = len(cfg["seeds"])
    get = {(r["set"], r["mu"], r["kappa"], min(hs, key=lambda h: abs(h - r["h"]))): r for r in rows}
    out = []
    # 1. frictionless light cone: decided by studies/light_cone (issue-13 statistics); numbers stay here
    fr = [get[("mu", 0.0, kap0, h)] for h in hs] + [get[("kappa", 0.0, k, h)] for k in cfg["kappa_sweep"] for h in hs]
    r0 = get[("mu", 0.0, kap0, hs[0])]
    v, e = pm(r0, "floor_abs_sum")
    out.append(C.claim(
        "§6.4: a frictionless (null-stress) pack carries a point load along a light cone: two floor peaks at ±√λ h in 2D",
        f"mean over packs of the mean over sources of each source's Σ|p| (not of the mean profile), mu = 0, "
        f"kappa = {kap0:g}, h = {hs[0]:g} d", v, e,
        "two peaks at ±√λ h; Σ|p| is not the test (negative floor loads are allowed)", "superseded",
        "two-peak index of the mean profile per (kappa, h), over packs: " + "; ".join(
            f"kappa={r['kappa']:g} h={r['h']:.1f}: {fmt(*pm(r, 'two_peak_index'))}" for r in fr),
        packs=npk, source="paper §4.2, §6.4", superseded_by="light_cone",
        rule="decided in studies/light_cone with controls (h ≪ ℓ*, wide periodic boxes)"))
    sw = [get[("kappa", 0.0, k, hs[0])] for k in cfg["kappa_sweep"]]
    out.append(C.claim(
        "§6.2: as kappa → ∞ a frictionless pack tends to isostatic and its response to the null-stress one",
        f"mean over sources of Σ|p| at h={hs[0]:g} d against kappa " + ", ".join(
            f"{r['kappa']:g}: {fmt(*pm(r, 'floor_abs_sum'))} (δZ={fmt(r['dZ'])})" for r in sw),
        *pm(sw[-1], "floor_abs_sum"), "the light-cone statistics approach the null-stress ones as δZ → 0",
        "superseded", "", packs=npk, source="paper §6.2", superseded_by="light_cone",
        rule="decided in studies/light_cone (kappa 1e4-1e6, ℓ* against 1/δZ)"))
    if len(sw) < 2:   # a sweep of one kappa says nothing about the limit
        out.pop()
    # 3. frictional: one broad peak, against the finite-layer elastic reference of the same geometry
    mu_hi = max(cfg["friction"])
    fh = [get[("mu", mu_hi, kap0, h)] for h in hs]
    verd, wins = [], []
    for r in fh:
        if r.get("elastic"):
            win = elastic_window(r["elastic"])
            src = "the finite-layer elastic reference (nullstress.elastic, the pile's height, periodic width)"
        else:   # a results file of the first edition: Flamant's half-plane was the stand-in
            win = FLAMANT_WINDOW
            src = "Flamant's half-plane (first edition's stand-in)"
        wins.append(win)
        verd.append(C.window_verdict(*pm(r, "fwhm_over_h"), *win))
        verd.append(C.window_verdict(*pm(r, "two_peak_index"), lo=0.8))   # the index is ≤ 1 by construction
    verdict = ("not supported" if "not supported" in verd else "supported" if all(x == "supported" for x in verd)
               else "inconclusive")
    ref = "; ".join(
        f"h={r['h']:.1f}: elastic layer H={r['elastic']['height']:.1f} d, FWHM/h " + ", ".join(
            f"ν={nu:g} {f:.3f}" for nu, f in zip(r["elastic"]["poisson"], r["elastic"]["fwhm_over_h"]))
        + f", slip floor ν=0.3 {r['elastic']['slip_fwhm_over_h']:.3f}" for r in fh if r.get("elastic"))
    out.append(C.claim(
        "§6.4: a frictional (elastic) pack spreads the load into one broad peak under the source",
        f"FWHM/h of each pack's mean profile, mu={mu_hi:g}, over packs: " + ", ".join(
            f"h={r['h']:.1f}: {fmt(*pm(r, 'fwhm_over_h'))} (index {fmt(*pm(r, 'two_peak_index'))})" for r in fh),
        *pm(fh[0], "fwhm_over_h"),
        "FWHM/h in " + ", ".join(f"[{w[0]:.3f}, {w[1]:.3f}]" for w in wins) + " at h = " + ", ".join(
            f"{h:g}" for h in hs) + " d (the reference's span over ν ± 30 %) and index ≥ 0.8 at every height",
        verdict, ref or "no finite-layer reference in this results file",
        packs=npk, source=f"{src}; paper §6.4 for one peak",
        rule="claims.window_verdict (value ± 3 s.e.m. over packs inside the window) for FWHM/h and the index at "
             "each height; not supported if any is wholly outside, supported only if all are inside"))
    # 4. friction sweep at the lower height (the upper one is closer to the periodic image)
    ms = [get[("mu", mu, kap0, hs[0])] for mu in cfg["friction"]]
    a0, a1 = pm(ms[0], "floor_abs_sum"), pm(ms[-1], "floor_abs_sum")
    i0, i1 = pm(ms[0], "two_peak_index"), pm(ms[-1], "two_peak_index")
    hyp = lambda x, y: math.hypot(x or 0, y or 0) if (x is not None and y is not None) else None  # noqa: E731
    dA, eA = a1[0] - a0[0], hyp(a1[1], a0[1])
    dI, eI = i1[0] - i0[0], hyp(i1[1], i0[1])
    vA = C.window_verdict(dA, eA, hi=0.0)
    vI = C.window_verdict(dI, eI, lo=0.0)
    verdict = ("supported" if vA == vI == "supported" else "not supported" if "not supported" in (vA, vI)
               else "inconclusive")
    out.append(C.claim(
        "friction sweep: the response crosses from the frictionless shape (two peaks) to the elastic one (one peak) as mu grows",
        f"h={hs[0]:g} d, Σ|p|(mu={mu_hi:g}) − Σ|p|(mu=0) over packs (two-peak index difference {fmt(dI, eI)}); "
        + ", ".join(f"mu={r['mu']:g}: index {fmt(*pm(r, 'two_peak_index'))}, Σ|p| {fmt(*pm(r, 'floor_abs_sum'))}"
                    for r in ms), dA, eA,
        "Σ|p| difference < 0 and index difference > 0", verdict, STUCK + "; the finite push row tests sliding",
        packs=npk, source="paper §6.2, §6.4",
        rule="window_verdict on both differences (3 s.e.m. over packs); supported only if both are"))
    # 5. finite push at small mu (contacts may slide)
    if push:
        ref = {r["seed"]: r for r in push if r["mu"] == 0.0}
        for mu in sorted({r["mu"] for r in push if r["mu"] > 0}):
            per = [r for r in push if r["mu"] == mu and r["seed"] in ref]
            sfrac = [(r["abs_push"] - r["abs_stuck"]) / (ref[r["seed"]]["abs_push"] - r["abs_stuck"]) for r in per]
            v, e = C.mean_sem(sfrac)
            out.append(C.claim(
                f"§6.2: at small mu a push of order mu f lets contacts slide, and the pack responds as a frictionless one (mu = {mu:g})",
                "s = (Σ|p|_push − Σ|p|_stuck) / (Σ|p|_push(mu=0) − Σ|p|_stuck), LAMMPS fix addforce ±ε, same seed",
                v, e, "s ≥ 0.5 (1: frictionless response, 0: stuck elastic)", C.window_verdict(v, e, lo=0.5),
                "per seed: " + ", ".join(f"seed {r['seed']}: push {r['abs_push']:.3f}, stuck {r['abs_stuck']:.3f}, "
                                         f"mu=0 push {ref[r['seed']]['abs_push']:.3f}, ε/(mu f̄) "
                                         f"{r['eps_over_mu_f']:.2g}, linearity {r['linearity']:.2g}" for r in per),
                packs=len(per), source="paper §6.2 (small mu: contacts slip, frictionless behaviour)",
                rule="window_verdict(s, lo=0.5)"))
    fs = max(abs(r["floor_sum"] - 1) for r in rows)
    out.append(C.claim("sum rule: the floor receives exactly the applied force", "max |Σ p - 1| over all ensembles",
                       fs, None, "< 1e-9 (stiffness response is balanced to round-off)",
                       "supported" if fs < 1e-9 else "not supported", kind="verification"))
    g = [r for r in rows if r.get("green_fwhm_over_h") is not None]
    notes = sorted({r["note"] for r in rows if r["note"]})
    out.append(C.claim("reference: isostatic Green function on the same frictionless packs (rattlers dropped)",
                       ("Green FWHM/h " + ", ".join(f"kappa={r['kappa']:g} h={r['h']:.1f}: {fmt(r['green_fwhm_over_h'])}"
                                                    for r in g)) if g else "not available", None, None,
                       "a two-peaked cone (exact for rigid frictionless grains)", "inconclusive",
                       "; ".join(notes)[:400], kind="verification"))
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


def write_outputs(rows, cl, cfg, size, wall, outdir, push=None):
    res = {"study": "response_friction", "size": size, "params": cfg, "seconds": round(wall, 1), "claims": cl,
           "table": rows, "push": push}
    C.atomic_text(outdir / "results.json", json.dumps(res, indent=1, default=float))
    cost = f"{wall:.0f} s of analysis here"
    if cfg.get("pour_seconds"):
        cost += f"; the pours {cfg['pour_seconds']:.0f} s of LAMMPS, two at a time, in a resumable campaign"
    if cfg.get("push_seconds"):
        cost += f"; the finite push {cfg['push_seconds']:.0f} s"
    md = [f"Size `{size}` ({cost}). Stiffness-matrix linear response (LAMMPS-validated) of "
          f"{cfg['sources']} sources per height and pack, {len(cfg['seeds'])} seed(s), {cfg['grains']} disks, "
          f"periodic width {cfg['width']:g} d. Errors: standard errors over sources (bootstrap for the profile "
          "metrics) in the table below; the claims use the standard error over packs.", "",
          "| claim | packs | measured | value ± error | verdict |", "|---|---|---|---|---|"]
    for c in cl:
        md.append(f"| {c['claim']} | {c.get('packs') or ''} | {c['measured']} | {C.fmt(c['value'], c['error'])} | "
                  f"**{c['verdict']}** {('Rule: ' + c['rule'] + '. ') if c.get('rule') else ''}{c['note']} |")
    md += ["", table(rows), "", "Figures: " + ", ".join(f"`figures/{p.name}`" for p in
                                                       sorted((outdir / "figures").glob("*.png")))]
    text = "\n".join(md) + "\n"
    C.atomic_text(outdir / "results.md", text)
    C.update_readme(HERE / "README.md", text.rstrip("\n"), start="<!-- results -->", end="<!-- /results -->")


def push_cost(rows) -> float:
    """Seconds of the push: the sum over its (mu, seed) rows, so that a resumed push reports its whole cost."""
    return round(sum(r.get("seconds", 0.0) for r in rows), 1)


def _alive(lock: Path) -> bool:
    """Whether the ``--push-only`` process that wrote ``lock`` (its pid) still runs (a killed one leaves the
    lock behind; then the main run computes, or resumes, the push itself)."""
    try:
        os.kill(int(lock.read_text().strip()), 0)
    except (ValueError, ProcessLookupError, FileNotFoundError):
        return False
    except PermissionError:   # alive, under another user
        pass
    return True


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the quick size (a few minutes on 2 cores)")
    ap.add_argument("--write-campaign", action="store_true",
                    help="only write results/campaign_full.toml and campaign_full3d.toml (validated) and exit")
    ap.add_argument("--out", default=str(HERE / "results"))
    ap.add_argument("--reclaim", action="store_true",
                    help="recompute the claims from the committed results/results.json (no LAMMPS)")
    ap.add_argument("--push-only", action="store_true",
                    help="only the finite-amplitude LAMMPS push at small mu (results/push_<size>.json), which the "
                         "main run then uses")
    a = ap.parse_args(argv)
    spec = tomllib.loads((HERE / "spec.toml").read_text())
    outdir = Path(a.out)
    outdir.mkdir(parents=True, exist_ok=True)
    if a.write_campaign:
        from nullstress import campaign
        for key in ("full", "full3d"):
            sub = {k: v for k, v in spec[key].items() if k not in ("analysis", "push")}
            campaign.parse_spec(sub, source=f"spec.toml [{key}]")
            (outdir / f"campaign_{key}.toml").write_text(campaign.to_toml(sub))
            log(f"wrote {outdir / f'campaign_{key}.toml'}")
        return 0
    size = "quick" if a.quick else "full"
    cfg = dict(spec["quick"]) if a.quick else {**spec["quick"], **spec["full"]["analysis"]}
    cfg.setdefault("radii", "uniform:0.2")
    cfg.setdefault("sides", "periodic")
    cfg["size"] = size
    t0 = time.perf_counter()
    pq = spec[size].get("push")
    push_file = outdir / f"push_{size}.json"
    partial = outdir / f"push_{size}.partial.json"   # the rows of an unfinished push (sliding_push resumes)
    if a.push_only:
        # the finite push alone (it can run beside the main run: `run.py --quick --push-only &`)
        lock = outdir / f"push_{size}.running"
        lock.write_text(str(os.getpid()))
        try:
            rows = sliding_push(pq, partial=partial)
            res = {"config": pq, "rows": rows, "seconds": push_cost(rows)}
            C.atomic_text(push_file, json.dumps(res, indent=1) + "\n")
            partial.unlink(missing_ok=True)   # push_<size>.json has every row
        finally:
            lock.unlink()
        log(f"wrote {push_file} ({res['seconds']} s)")
        return 0
    if a.reclaim:
        # the verdicts again from the committed measurements (results.json: table and push), no LAMMPS
        res = json.loads((outdir / "results.json").read_text())
        cl = claims(res["table"], res["params"], res.get("push"))
        write_outputs(res["table"], cl, res["params"], res["size"], res["seconds"], outdir, res.get("push"))
        for c in cl:
            print(f"- {c['verdict']}: {c['claim']}")
        return 0
    rows, _ = run(cfg, outdir)
    push = None
    if pq:
        # a push file written by --push-only for this very config is used (waiting for it while its process
        # runs); otherwise the push is computed here
        lock = outdir / f"push_{size}.running"
        while lock.exists() and _alive(lock):
            time.sleep(10)
        old = json.loads(push_file.read_text()) if push_file.exists() else None
        if old and old.get("config") == pq:
            push, push_seconds = old["rows"], old["seconds"]
        else:
            push = sliding_push(pq, partial=partial)
            push_seconds = push_cost(push)
            partial.unlink(missing_ok=True)
        cfg["push_seconds"] = push_seconds
    wall = time.perf_counter() - t0
    cl = claims(rows, cfg, push)
    write_outputs(rows, cl, cfg, size, wall, outdir, push)
    print(table(rows))
    for c in cl:
        print(f"- {c['verdict']}: {c['claim']}\n    {c['measured']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
