"""Post-hoc diagnostic of the rigidity_length result (decides nothing; R4's verdict is unchanged).

``python studies/rigidity_length/diagnose.py [--heights 24 32 48] [--sources N] [--n-boot N]``

Re-analyses the cached second set of packs (spec.toml ``[full]``, seeds 9-16; poured by run.py's campaign,
loaded through ``run.packs`` with ``cached``, pouring nothing) and asks why ℓ* is flat at ~24 d between
kappa 1e4 and 3e4:

a. ℓ* at several source heights h in the same packs (``run.respond`` and ``lightcone.lstar_from_responses``,
   cuts at the spec's depths below h, the floor at h): a floor cap would give ℓ* ∝ h (ℓ* ≈ h/2).
b. the local excess coordination δZ = Z − 4 (rattlers removed, wall contacts counted, as
   ``lightcone.excess_coordination_bulk``) of the grains between the source and the floor and in bands at each
   cut depth, against the whole-pack δZ_bulk.
c. the R4 slope with a bootstrap over seeds done jointly at every kappa (one seed is one continuation
   through every kappa), and the χ²/dof of the weighted fit of log ℓ* against log 1/δZ_bulk.

Every error is a bootstrap (or standard error) over packs (seeds), never over sources. Writes
``results/diagnostics.json``, ``results/diagnostics.md``, ``results/diagnostics.png``. Refuses (exit 2) if the
second set's packs are not on disk.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):   # one core (see README)
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as R  # noqa: E402  (run.py: packs(), respond(), plt; it puts studies/ on the path for claims)

C, LC, plt = R.C, R.LC, R.plt
from nullstress import response as rs  # noqa: E402

LABEL = "post-hoc diagnostic: decides nothing; R4's verdict (inconclusive) is unchanged"


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------- packs
def packs_on_disk(p) -> list:
    """The seeds of ``p`` whose continuation (final pack and every earlier stage) is not in a campaign
    workspace of this study (read from the job state points; nothing is initialised or run)."""
    ks = sorted(float(k) for k in p["kappa"])
    have = set()
    for f in (HERE / "results").glob(f"campaign_ladder_{p['size']}_*/workspace/*/signac_statepoint.json"):
        sp = json.loads(f.read_text())
        if (sp.get("grains") == p["grains"] and float(sp.get("width", 0)) == float(p["width"])
                and float(sp.get("stiffness", 0)) == ks[-1] and float(sp.get("from_stiffness", 0)) == ks[0]
                and (f.parent / "pack.h5").exists() and len(list(f.parent.glob("pack.kappa*.h5"))) >= len(ks) - 1):
            have.add(int(sp["seed"]))
    return sorted(set(int(s) for s in p["seeds"]) - have)


def load(p):
    miss = packs_on_disk(p)
    if miss:
        print(f"diagnose.py: the packs of seeds {miss} ([{p['size']}] of spec.toml) are not on disk under "
              f"{HERE / 'results'}/campaign_ladder_{p['size']}_*; run `python studies/rigidity_length/run.py` "
              "first (this script never pours)", file=sys.stderr)
        raise SystemExit(2)
    by = R.packs({**p, "cached": True})
    seeds = sorted(int(s) for s in p["seeds"])
    for k, nets in by.items():
        got = [int(n.metadata["seed"]) for n in nets]
        if got != seeds:
            print(f"diagnose.py: kappa {k:g}: packs of seeds {got} loaded, expected {seeds}; refusing",
                  file=sys.stderr)
            raise SystemExit(2)
    return by, seeds


def slim(r):
    """A response without its per-contact arrays (ℓ* needs only h, cuts and the floor profile)."""
    return dataclasses.replace(r, d_normal_forces=np.empty(0), d_wall_normal_forces=np.empty(0),
                               contact_force_changes=None, wall_force_changes=None)


# ------------------------------------------------------------------------------------------- δZ
def excess_coordination_band(network, lo, hi, surface_margin=None) -> tuple:
    """``(δZ, grains)``: ``Z − 2d`` of the free grains whose centres are ``lo <= height < hi`` mean diameters
    above the floor level (:func:`nullstress.response.floor_level`), counted as
    :func:`nullstress.lightcone.excess_coordination_bulk` counts (rattlers removed by
    :meth:`ContactNetwork.without_rattlers`, wall contacts included); with ``surface_margin`` the grains must
    also be in ``bulk_mask(surface_margin)`` (away from the free surface). ``nan`` with fewer than 4 grains."""
    y0, d0, v = rs.floor_level(network), network.mean_diameter, network.vertical
    net, _ = network.without_rattlers()
    hgt = (net.positions[:, v] - y0) / d0
    m = (~net.fixed) & (hgt >= lo) & (hgt < hi)
    if surface_margin is not None:
        m &= net.bulk_mask(surface_margin)
    if m.sum() < 4:
        return float("nan"), int(m.sum())
    return float(net.coordination()[m].mean() - 2 * net.dim), int(m.sum())


#: half width (mean diameters) of the δZ band around each cut's height
BAND = 2.0


# ------------------------------------------------------------------------------------------- ℓ*
def lstar_of(cp, idx, last):
    sub = {z: [v[i] for i in idx] for z, v in cp.items()}
    return float(LC.lstar_estimate(sub, 0, last=last)["lstar"].value)


def est(x):
    return {"value": C._finite(x[0]), "sem": C._finite(x[1])}


def jd(e):
    return {"value": C._finite(e.value), "sem": C._finite(e.sem), "n": int(e.n)}


def boot_summary(a):
    a = np.asarray(a, float)
    f = a[np.isfinite(a)]
    if len(f) < 2:
        return {"mean": None, "sd": None, "median": None, "p16": None, "p84": None, "n_finite": int(len(f)),
                "n_boot": int(len(a))}
    return {"mean": float(f.mean()), "sd": float(f.std(ddof=1)), "median": float(np.median(f)),
            "p16": float(np.percentile(f, 16)), "p84": float(np.percentile(f, 84)), "n_finite": int(len(f)),
            "n_boot": int(len(a))}


def local_product(ls, dz):
    """ℓ* · δZ_local with the two errors (over packs) in quadrature; None if ℓ* is not bracketed."""
    if dz[0] is None or not np.isfinite(ls.value):
        return {"value": None, "sem": None}
    v = ls.value * dz[0]
    return {"value": float(v), "sem": float(np.hypot(ls.sem * dz[0], ls.value * (dz[1] or 0.0)))}


def weighted_fit(x, y, sy):
    """Weighted least squares ``log y = a + s log x`` with ``σ(log y) = sy / y``: slope, its error from the
    weights alone, χ², dof, and the error scaled by √(χ²/dof) (misfit included)."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    w = (np.asarray(y, float) / np.asarray(sy, float)) ** 2
    A = np.vstack([np.ones_like(lx), lx]).T
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    a, s = cov @ (A.T @ (w * ly))
    chi2 = float(np.sum(w * (ly - a - s * lx) ** 2))
    dof = len(lx) - 2
    se = float(np.sqrt(cov[1, 1]))
    return {"slope": float(s), "sem": se, "chi2": chi2, "dof": dof,
            "chi2_dof": chi2 / dof if dof > 0 else None,
            "sem_scaled": se * float(np.sqrt(max(chi2 / dof, 1.0))) if dof > 0 else None,
            "p_value": float(_chi2_sf(chi2, dof)) if dof > 0 else None}


def _chi2_sf(x, k):
    from scipy.stats import chi2
    return chi2.sf(x, k)


# ------------------------------------------------------------------------------------------- main
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--heights", type=float, nargs="+", default=[24.0, 32.0, 48.0],
                    help="source heights above the floor, mean diameters (default 24 32 48; 48 is R4's)")
    ap.add_argument("--sources", type=int, default=None, help="sources per pack (default: spec.toml's, 48)")
    ap.add_argument("--n-boot", type=int, default=None, help="bootstrap resamples (default: spec.toml's, 1000)")
    ap.add_argument("--replot", action="store_true",
                    help="only rewrite diagnostics.md and diagnostics.png from results/diagnostics.json")
    a = ap.parse_args()
    t0 = time.time()
    p = C.load_spec(HERE, False)
    if a.replot:
        o = derive(json.loads((HERE / "results" / "diagnostics.json").read_text()))
        C.atomic_text(HERE / "results" / "diagnostics.json", json.dumps(o, indent=1, ensure_ascii=False) + "\n")
        C.atomic_text(HERE / "results" / "diagnostics.md", markdown(o, p))
        plot(o, p)
        return
    S = int(a.sources or p["sources"])
    nb = int(a.n_boot or p["n_boot"])
    last = p["crossing"] == "last"
    hs = sorted(float(h) for h in a.heights)
    by, seeds = load(p)
    ks = sorted(by)
    n = len(seeds)
    log(f"packs: {', '.join(f'{k:g}: {len(by[k])}' for k in ks)}, seeds {seeds} ({time.time() - t0:.0f} s)")
    X = LC.profile_grid(3.0, 301)

    # ---- responses and δZ, pack by pack
    resp = {(k, h): [] for k in ks for h in hs}
    dz = {k: {"bulk": [], "floor_sum": 0.0} for k in ks}
    prof_edges = np.arange(0.0, 60.0 + 1e-9, 2.0)
    for k in ks:
        for net in by[k]:
            dz[k]["bulk"].append(LC.excess_coordination_bulk(net, p["bulk_margin"]))
            for h in hs:
                Rh = R.respond(net, {**p, "height": h, "sources": S})
                dz[k]["floor_sum"] = max(dz[k]["floor_sum"], max(abs(r.floor_sum - 1) for r in Rh))
                resp[(k, h)].append([slim(r) for r in Rh])
                dz[k].setdefault(("below", h), []).append(excess_coordination_band(net, 0.0, h)[0])
                dz[k].setdefault(("below3", h), []).append(excess_coordination_band(net, p["bulk_margin"], h)[0])
                dz[k].setdefault(("above", h), []).append(
                    excess_coordination_band(net, h, np.inf, p["bulk_margin"])[0])
                for z in [q for q in p["depths"] if q < h] + [h]:
                    c = h - z
                    dz[k].setdefault(("band", h, z), []).append(
                        excess_coordination_band(net, max(c - BAND, 0.0), c + BAND)[0])
            dz[k].setdefault("profile", []).append(
                [excess_coordination_band(net, lo, hi)[0] for lo, hi in zip(prof_edges[:-1], prof_edges[1:])])
            log(f"kappa {k:g} seed {net.metadata['seed']}: done ({time.time() - t0:.0f} s)")

    # ---- (a) ℓ* per (kappa, h), the library's estimate
    lst, cps = {}, {}
    for k in ks:
        for h in hs:
            # the profile sets of lightcone.lstar_from_responses, kept for the joint resamples of (c)
            cps[(k, h)] = cp = LC.lstar_profile_sets(resp[(k, h)], p["depths"], p["smooth"], p["lstar_smooth"], X)
            e = LC.lstar_estimate(cp, nb, last=last)
            ls, D, ls2 = e["lstar"], {z: e[f"D_{z:g}"] for z in sorted(cp)}, e["lstar_other"]
            hm = float(np.mean([r.h for R_ in resp[(k, h)] for r in R_]))
            lst[(k, h)] = {"lstar": ls, "first": ls2, "D": D, "h_mean": hm}
            # δZ where this ℓ* was measured: the band from the source down to ℓ* (all-seed ℓ*), and ±2 d at the
            # source; per pack, then mean ± s.e. over packs
            lv = ls.value if np.isfinite(ls.value) and 0 < ls.value < hm else np.nan
            lst[(k, h)]["dz_source"] = C.mean_sem([excess_coordination_band(nt, h - BAND, h + BAND)[0] for nt in by[k]])
            lst[(k, h)]["dz_to_lstar"] = (C.mean_sem([excess_coordination_band(nt, h - lv, h)[0] for nt in by[k]])
                                          if np.isfinite(lv) else (None, None))
            log(f"kappa {k:g} h {h:g}: ℓ* = {ls.value:.4g} ± {ls.sem:.2g} d ({time.time() - t0:.0f} s)")
    resp.clear()

    # ---- (c) joint bootstrap over seeds: the same resample of seeds at every kappa and every h
    rng = np.random.default_rng(20261224)
    B = {"slope": {h: [] for h in hs}, "lstar": {(k, h): [] for k in ks for h in hs},
         "h_exp": {k: [] for k in ks}}
    dzb = {k: np.array(dz[k]["bulk"]) for k in ks}
    for b in range(nb):
        idx = rng.integers(0, n, n)
        inv = [1.0 / dzb[k][idx].mean() for k in ks]
        for h in hs:
            v = [lstar_of(cps[(k, h)], idx, last) for k in ks]
            for k, x in zip(ks, v):
                B["lstar"][(k, h)].append(x)
            B["slope"][h].append(LC.slope_fit(inv, v) if all(np.isfinite(v)) and min(v) > 0 else np.nan)
        for k in ks:
            v = [B["lstar"][(k, h)][-1] for h in hs]
            B["h_exp"][k].append(LC.slope_fit(hs, v) if all(np.isfinite(v)) and min(v) > 0 else np.nan)
    log(f"joint bootstrap: {nb} resamples ({time.time() - t0:.0f} s)")

    # ---- numbers
    inv_full = [1.0 / np.mean(dz[k]["bulk"]) for k in ks]
    committed = json.loads((HERE / "results" / "results.json").read_text())
    c0 = next(c for c in committed["claims"] if c["kind"] == "claim")
    out = {"label": LABEL,
           "what": "ℓ* (last fall of D through 1, lightcone.lstar_from_responses) of the cached second set "
                   "(spec.toml [full], seeds 9-16) at several source heights; local δZ in height bands; the R4 "
                   "slope with a joint bootstrap over seeds and the χ²/dof of its weighted fit",
           "seeds": seeds, "kappa": ks, "heights": hs, "sources_per_pack": S, "n_boot": nb,
           "bootstrap": "over packs (seeds), never sources; (a) lightcone.lstar_from_responses (seed 0); (c) one "
                        "resample of seeds used at every kappa and h (numpy seed 20261224)",
           "dz_band_half_width": BAND, "spec": {k: v for k, v in p.items()},
           "committed": {"slope": c0["value"], "error": c0["error"], "verdict": c0["verdict"]}}
    rows = []
    for k in ks:
        for h in hs:
            e = lst[(k, h)]
            rows.append({"kappa": k, "h": h, "h_mean": e["h_mean"], "lstar": jd(e["lstar"]),
                         "bracketed": bool(np.isfinite(e["lstar"].value) and 0 < e["lstar"].value < e["h_mean"]),
                         "lstar_first_fall": jd(e["first"]),
                         "lstar_over_h": {"value": C._finite(e["lstar"].value / h), "sem": C._finite(e["lstar"].sem / h)},
                         "lstar_joint_bootstrap": boot_summary(B["lstar"][(k, h)]),
                         "D": {f"{z:g}": jd(d) for z, d in e["D"].items()},
                         "dz_at_source": est(e["dz_source"]), "dz_source_to_lstar": est(e["dz_to_lstar"]),
                         "lstar_times_dz_local": local_product(e["lstar"], e["dz_to_lstar"])})
    out["lstar"] = rows
    out["lstar_height_exponent"] = {f"{k:g}": boot_summary(B["h_exp"][k]) | {
        "value": LC.slope_fit(hs, [lst[(k, h)]["lstar"].value for h in hs])} for k in ks}
    out["dz"] = {}
    for k in ks:
        d = dz[k]
        ent = {"bulk": est(C.mean_sem(d["bulk"])), "bulk_each": d["bulk"], "by_h": {}}
        for h in hs:
            ent["by_h"][f"{h:g}"] = {
                "floor_to_source": est(C.mean_sem(d[("below", h)])),
                "floor+3d_to_source": est(C.mean_sem(d[("below3", h)])),
                "above_source": est(C.mean_sem(d[("above", h)])),
                "bands": [{"depth": z, "height": h - z, "lo": max(h - z - BAND, 0.0),
                           "hi": h - z + BAND, **est(C.mean_sem(d[("band", h, z)]))}
                          for z in [q for q in p["depths"] if q < h] + [h]]}
        P = np.array(d["profile"], float)
        ent["profile"] = [{"lo": float(lo), "hi": float(hi), **est(C.mean_sem(P[:, i]))}
                          for i, (lo, hi) in enumerate(zip(prof_edges[:-1], prof_edges[1:]))]
        out["dz"][f"{k:g}"] = ent
    out["floor_sum_max_deviation"] = max(dz[k]["floor_sum"] for k in ks)   # sum rule |Σp − 1|, every source
    sl = {}
    for h in hs:
        ls = [lst[(k, h)]["lstar"] for k in ks]
        s, se = LC.lstar_slope(inv_full, ls)
        ok = all(np.isfinite(e.value) and e.value > 0 and np.isfinite(e.sem) for e in ls)
        sl[f"{h:g}"] = {"lstar_slope": {"value": C._finite(s), "sem": C._finite(se)},
                        "joint_bootstrap": boot_summary(B["slope"][h]),
                        "weighted_fit": weighted_fit(inv_full, [e.value for e in ls], [e.sem for e in ls]) if ok else None}
    out["slope"] = sl
    out["inv_dz_bulk"] = {f"{k:g}": float(i) for k, i in zip(ks, inv_full)}
    h0 = float(p["height"])
    if h0 in hs:
        out["reproduces_committed"] = bool(np.isclose(sl[f"{h0:g}"]["lstar_slope"]["value"], c0["value"], rtol=1e-9))
    out["seconds"] = round(time.time() - t0, 1)
    derive(out)
    C.atomic_text(HERE / "results" / "diagnostics.json", json.dumps(out, indent=1, ensure_ascii=False) + "\n")
    C.atomic_text(HERE / "results" / "diagnostics.md", markdown(out, p))
    plot(out, p)
    print(markdown(out, p))


# ------------------------------------------------------------------------------------------- output
def derive(o):
    """Ratios of δZ between consecutive kappas (in every band of the deepest h, and of δZ_bulk): whether a
    local δZ would rescale the kappas differently from δZ_bulk. Added to ``o`` (from the numbers in it)."""
    ks, hb = o["kappa"], f"{max(o['heights']):g}"
    rat = {}
    for k1, k2 in zip(ks[:-1], ks[1:]):
        a, b = o["dz"][f"{k1:g}"], o["dz"][f"{k2:g}"]
        rat[f"{k1:g}/{k2:g}"] = {
            "bulk": a["bulk"]["value"] / b["bulk"]["value"],
            "bands_h" + hb: {f"{x['depth']:g}": (x["value"] / y["value"] if x["value"] and y["value"] else None)
                             for x, y in zip(a["by_h"][hb]["bands"], b["by_h"][hb]["bands"])}}
    o["dz_ratio_between_kappas"] = rat
    return o


def f2(v, s=None, d=".3g"):
    if v is None:
        return "n/a"
    return f"{v:{d}}" if s is None else f"{v:{d}} ± {s:.2g}"


def markdown(o, p):
    ks, hs = o["kappa"], o["heights"]
    L = [f"# rigidity_length: diagnostic (post hoc, decides nothing)\n",
         f"**{o['label']}.** Regenerate with `python studies/rigidity_length/diagnose.py` ({o['seconds']:.0f} s). "
         f"Packs: the cached second set, seeds {o['seeds'][0]}-{o['seeds'][-1]} ({len(o['seeds'])} per kappa), "
         f"{o['sources_per_pack']} sources per pack at every h; errors: {o['bootstrap']}, {o['n_boot']} resamples.",
         f"\nh = {p['height']:g} d reproduces the committed R4 slope exactly: "
         f"{o.get('reproduces_committed')} (committed {o['committed']['slope']:.4f} ± {o['committed']['error']:.2g}, "
         f"{o['committed']['verdict']}).\n",
         "## (a) ℓ* against the source height h\n",
         "| kappa | h (d) | ℓ* (d, last fall) | ℓ*/h | ℓ* (d, first fall) | D(z) at z (d) |", "|---|---|---|---|---|---|"]
    for r in o["lstar"]:
        nb_ = "not bracketed (D ≥ 1 at the floor)"
        L.append(f"| {r['kappa']:g} | {r['h']:g} | "
                 f"{f2(r['lstar']['value'], r['lstar']['sem'], '.4g') if r['bracketed'] else nb_} | "
                 f"{f2(r['lstar_over_h']['value'], r['lstar_over_h']['sem']) if r['bracketed'] else 'n/a'} | "
                 f"{f2(r['lstar_first_fall']['value'], r['lstar_first_fall']['sem'], '.4g')} | "
                 + ", ".join(f"{z}: {d['value']:.2f}" for z, d in r["D"].items()) + " |")
    L += ["", "δZ where each ℓ* was measured (mean ± s.e. over packs): ±2 d around the source height, and the band "
          "from the source down to ℓ* (heights h − ℓ* to h, with the all-seed ℓ*); ℓ* δZ_local against ℓ* δZ_bulk:", "",
          "| kappa | h (d) | δZ at the source | δZ source→ℓ* | 1/δZ source→ℓ* (d) | ℓ* δZ_local | ℓ* δZ_bulk |",
          "|---|---|---|---|---|---|---|"]
    for r in o["lstar"]:
        q, pr = r["dz_source_to_lstar"], r["lstar_times_dz_local"]
        b = o["dz"][f"{r['kappa']:g}"]["bulk"]["value"]
        L.append(f"| {r['kappa']:g} | {r['h']:g} | {f2(r['dz_at_source']['value'], r['dz_at_source']['sem'], '.3f')} | "
                 f"{f2(q['value'], q['sem'], '.3f')} | {f2(1 / q['value'] if q['value'] else None)} | "
                 f"{f2(pr['value'], pr['sem'])} | "
                 + (f2(r['lstar']['value'] * b, r['lstar']['sem'] * b) if r["bracketed"] else "n/a") + " |")
    L += ["", "Exponent of ℓ* ∝ h^a over h = " + ", ".join(f"{h:g}" for h in hs)
          + " d (joint bootstrap over seeds; a = 1: ℓ* set by the geometry, a = 0: by the pack):", "",
          "| kappa | a (all seeds) | bootstrap mean ± sd | resamples with finite a |", "|---|---|---|---|"]
    for k in ks:
        e = o["lstar_height_exponent"][f"{k:g}"]
        L.append(f"| {k:g} | {f2(e['value'])} | {f2(e['mean'], e['sd'])} | {e['n_finite']}/{e['n_boot']} |")
    L += ["", "Where an ℓ* is not bracketed at some h, the all-seed a is over the bracketed heights only, and its "
          "bootstrap only over the resamples bracketed at every h (a handful at kappa 3e4: not a measurement).",
          "", "## (b) local δZ = Z − 4 (rattlers removed, walls counted), mean ± s.e. over packs\n",
          "| kappa | δZ_bulk | 1/δZ_bulk (d) | " + " | ".join(f"floor→source h={h:g}" for h in hs)
          + " | " + " | ".join(f"above source h={h:g}" for h in hs) + " |", "|---|---|---|" + "---|" * (2 * len(hs))]
    for k in ks:
        e = o["dz"][f"{k:g}"]
        L.append(f"| {k:g} | {f2(e['bulk']['value'], e['bulk']['sem'], '.4g')} | {1 / e['bulk']['value']:.3g} | "
                 + " | ".join(f2(e['by_h'][f'{h:g}']['floor_to_source']['value'],
                                 e['by_h'][f'{h:g}']['floor_to_source']['sem'], '.4g') for h in hs) + " | "
                 + " | ".join(f2(e['by_h'][f'{h:g}']['above_source']['value'],
                                 e['by_h'][f'{h:g}']['above_source']['sem'], '.4g') for h in hs) + " |")
    hb = max(hs)
    zs = [b["depth"] for b in o["dz"][f"{ks[0]:g}"]["by_h"][f"{hb:g}"]["bands"]]
    L += ["", f"δZ in bands ±{o['dz_band_half_width']:g} d around each cut of the sources at h = {hb:g} d "
          "(cut depth z below the source; height h − z above the floor):", "",
          "| kappa | " + " | ".join(f"z={z:g}" for z in zs) + " |", "|---|" + "---|" * len(zs)]
    for k in ks:
        bs = o["dz"][f"{k:g}"]["by_h"][f"{hb:g}"]["bands"]
        L.append(f"| {k:g} | " + " | ".join(f2(b["value"], b["sem"], ".3f") for b in bs) + " |")
    for key, r in o.get("dz_ratio_between_kappas", {}).items():
        L.append(f"| ratio {key} (bulk {r['bulk']:.3g}) | "
                 + " | ".join(f2(v, None, ".3g") for v in r[f"bands_h{hb:g}"].values()) + " |")
    L += ["", "## (c) the R4 slope, bootstrap over seeds jointly at every kappa\n",
          "| h (d) | slope (lightcone.lstar_slope, ℓ* errors propagated) | joint bootstrap mean ± sd | median [16, 84 %] | "
          "resamples with all ℓ* bracketed | weighted fit slope ± sem | χ²/dof (dof) | p | sem × √(χ²/dof) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for h in hs:
        s = o["slope"][f"{h:g}"]
        j, w = s["joint_bootstrap"], s["weighted_fit"]
        L.append(f"| {h:g} | {f2(s['lstar_slope']['value'], s['lstar_slope']['sem'], '.4f')} | "
                 f"{f2(j['mean'], j['sd'], '.4f')} | {f2(j['median'], None, '.3f')} [{f2(j['p16'])}, {f2(j['p84'])}] | "
                 f"{j['n_finite']}/{j['n_boot']} | "
                 + (f"{w['slope']:.4f} ± {w['sem']:.2g} | {w['chi2_dof']:.3g} ({w['dof']}) | {w['p_value']:.2g} | "
                    f"{w['sem_scaled']:.2g} |" if w else "n/a | n/a | n/a | n/a |"))
    L += ["", "A slope over fewer kappas than all (an ℓ* not bracketed on all seeds) is the slope of the bracketed "
          "ones only; its bootstrap counts only resamples where every kappa is bracketed. The weighted fit uses "
          "σ(log ℓ*) = sem/ℓ*; χ²/dof ≫ 1 means the three points do not lie on one power law within their errors.",
          "", f"The committed R4 result (h = {p['height']:g} d): slope {o['committed']['slope']:.4f} ± "
          f"{o['committed']['error']:.2g}, **{o['committed']['verdict']}**; this file changes nothing of it.",
          "", "![diagnostics.png](diagnostics.png)", ""]
    return "\n".join(L)


def plot(o, p):
    ks, hs = o["kappa"], o["heights"]
    fig, ax = plt.subplots(2, 2, figsize=(12, 9))
    col = {k: f"C{i}" for i, k in enumerate(ks)}
    ls_ = {h: s for h, s in zip(hs, ["-", "--", ":", "-."] * 3)}
    mk = {h: m for h, m in zip(hs, ["o", "s", "^", "v", "D"] * 3)}
    a = ax[0, 0]
    for i, k in enumerate(ks):
        r = [x for x in o["lstar"] if x["kappa"] == k]
        x_ = np.array([x["h"] for x in r]) * (1 + 0.012 * (i - 1))
        v = np.array([np.nan if x["lstar"]["value"] is None else x["lstar"]["value"] for x in r])
        a.errorbar(x_, v, yerr=[x["lstar"]["sem"] or 0 for x in r], fmt="o-", color=col[k], capsize=3,
                   label=f"kappa={k:g} (1/δZ_bulk = {o['inv_dz_bulk'][f'{k:g}']:.2g} d)")
        nb_ = np.array([not x["bracketed"] for x in r])
        if nb_.any():   # D never fell below 1 for good: ℓ* not bracketed (>= h), drawn at the top
            a.plot(x_[nb_], np.full(nb_.sum(), max(hs) * 0.62), "^", color=col[k], ms=10, mfc="none", mew=1.5)
            for xx in x_[nb_]:
                a.annotate("not bracketed\n(D ≥ 1 at the floor)", (xx, max(hs) * 0.62), xytext=(8, -4),
                           textcoords="offset points", fontsize=7, color=col[k], va="top")
    g = np.linspace(0, max(hs) * 1.05, 10)
    a.plot(g, g / 2, "k--", lw=0.9, label="ℓ* = h/2")
    a.set_xlim(0, max(hs) * 1.08); a.set_ylim(0, max(hs) * 0.68)
    a.set_xlabel("source height above the floor h (d)"); a.set_ylabel("ℓ* (d), last fall of D through 1")
    a.set_title("(a) ℓ* against h, same packs (bootstrap over seeds; open ^: not bracketed)")
    a.legend(fontsize=8, loc="lower right")
    for a, key in ((ax[0, 1], "z"), (ax[1, 0], "z/h")):
        for r in o["lstar"]:
            z = np.array([float(q) for q in r["D"]])
            D = [d["value"] for d in r["D"].values()]
            a.plot(z / (r["h"] if key == "z/h" else 1), D, ls=ls_[r["h"]], marker=mk[r["h"]], ms=3,
                   color=col[r["kappa"]], label=f"kappa={r['kappa']:g}, h={r['h']:g}")
        a.axhline(1, color="k", lw=0.8)
        a.set_xscale("log"); a.set_yscale("log")
        a.set_ylabel("D(z) = rms ‖p_single − p̄‖/‖p̄‖")
    ax[0, 1].set_xlabel("depth below the source z (d)"); ax[0, 1].set_title("(a) D(z): colour kappa, line h")
    ax[0, 1].legend(fontsize=7, ncol=2)
    ax[1, 0].set_xlabel("z / h (the floor at 1)"); ax[1, 0].set_title("(a) D against z/h")
    a = ax[1, 1]
    for k in ks:
        P = o["dz"][f"{k:g}"]["profile"]
        y = np.array([0.5 * (q["lo"] + q["hi"]) for q in P])
        v = np.array([np.nan if q["value"] is None else q["value"] for q in P])
        e = np.array([np.nan if q["sem"] is None else q["sem"] for q in P])
        a.errorbar(v, y, xerr=np.nan_to_num(e), fmt="o-", ms=3, color=col[k], label=f"kappa={k:g}")
        a.axvline(o["dz"][f"{k:g}"]["bulk"]["value"], color=col[k], lw=0.8, ls=":")
    for h in hs:
        a.axhline(h, color="grey", lw=0.6, ls=ls_[h])
    a.set_xscale("log")
    a.set_xlabel("δZ = Z − 4 in 2 d bands (rattlers removed); dotted: δZ_bulk")
    a.set_ylabel("height above the floor (d); grey: source heights")
    a.set_title("(b) local δZ against height"); a.legend(fontsize=8)
    fig.suptitle("rigidity_length: post-hoc diagnostic (decides nothing; R4 verdict unchanged)", fontsize=11)
    fig.tight_layout()
    return C.savefig(fig, HERE, "diagnostics.png")


if __name__ == "__main__":
    main()
