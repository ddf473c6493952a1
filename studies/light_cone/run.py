"""The light-cone study (paper §4.2, §6.3, §6.4): cone or elastic spreading, decided by depth scaling, with controls.

``python studies/light_cone/run.py [--quick]``. See README.md: the verdict rules are stated there, with the
controls' numbers, before the full run.

Arms, all through the same pipeline (responses -> per-pack mean profiles smoothed at a fixed absolute width
-> statistics of the mean over packs -> bootstrap over packs):

* frictionless LAMMPS packs at each kappa (stiffness-matrix response, one LAMMPS ``fix addforce`` check per
  kappa);
* positive controls: the triangular crystal (isostatic Green function, two exact rays at ±tan 30° h) and
  geometric sequential packs (isostatic Green function on their recorded supports);
* negative controls: frictional LAMMPS packs (mu = 0.5, stiffness response) and the finite-layer elastic
  continuum (:mod:`nullstress.elastic`, Poisson ratios 0.1-0.45 and one anisotropic case with the affine
  moduli of a pack).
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

from nullstress import elastic as EL, lightcone as LC, response as rs, stiffness  # noqa: E402
from nullstress.packing import lattices as LT, sequential as SQ  # noqa: E402

#: thresholds of the verdict rules (README "Verdict rules"); R1-R3 live in nullstress.lightcone (shared with
#: nullstress compare), R4-R5 here; changing one changes the README too
DIP_TWO_PEAKS, CONE_WINDOW = LC.DIP_TWO_PEAKS, LC.CONE_WINDOW
WIDTH_EXPONENT, HEIGHT_EXPONENT = LC.WIDTH_EXPONENT, LC.HEIGHT_EXPONENT
#: where each rule's expected value comes from (the claims table's "source")
SRC_CONE = "paper §4.2, §6.4"
SRC_WIDTH = "paper §4.2; Otto et al., PRE 67, 031302 (2003) for the elastic alternative"
SRC_HEIGHT = "paper §4.2; Head, Tkachenko & Witten, EPJE 6, 99 (2001)"
SRC_LSTAR = "paper §6.3; Ellenbroek, van Hecke & van Saarloos, PRE 80, 061307 (2009)"
LSTAR_WINDOW = (0.7, 1.3)     # slope of log ℓ* against log 1/δZ (the ±2 sem interval inside it)
RATIO_WINDOW = (0.9, 1.1)     # σxx/σyy over λ (the ±2 sem interval inside it)
#: static criterion (m g) of the LAMMPS check's ±ε re-settles: with the packs' own 1e-6 the re-settles' stopping
#: error is ~1e-2 of the ε = 1e-2 response at kappa 1e6 (check_tolerance.py, results/check_tolerance.txt)
CHECK_FTOL = 1e-7


def log(*a):
    print(*a, file=sys.stderr, flush=True)


class Arm:
    """One set of packs: per-pack responses at each height, √λ per pack, and extras."""

    def __init__(self, name, kind):
        self.name, self.kind = name, kind
        self.resp = {}          # h -> list over packs of list of responses
        self.lam = []           # per pack λ
        self.extra = {}

    def add(self, h, pack_responses):
        self.resp.setdefault(h, []).append(pack_responses)


class FloorOnly:
    """A floor profile as a response-like object (the FEM reference)."""

    def __init__(self, offsets, loads, h, above, height):
        self.floor_offsets, self.floor_loads, self.h, self.above_fraction = offsets, loads, h, above
        self.above_norm = above / ((height - h) / height)       # over the share of the layer's area above
        self.floor_abs_sum = float(np.abs(loads).sum())


def pour_params(p, table):
    """The campaign parameters of one arm; the spec's ``settle`` route applies to frictionless arms only
    (FIRE minimises an energy: frictional packs always settle by damped dynamics, ``md``)."""
    par = dict(p[table])
    if p.get("settle") and float(par.get("friction", 0.0)) == 0.0:
        par["settle"] = p["settle"]
    return par


def pour_arm(p, table, parameters=None, **kw):
    """The packs of one arm from resumable campaigns: ``[(state_point, ContactNetwork)]``.

    With ``from_stiffness = k0`` in the table, kappa = k0 is a direct pour (one campaign) and every kappa
    above it comes from ONE stiffness continuation per seed, from k0 to the largest kappa, that keeps its
    earlier stages (``nullstress pack --stages all``): the 1e5 pack of a seed is the 1e5 stage of its
    continuation to 1e6, exactly the pack a continuation stopped at 1e5 would be. The k0 stage of that
    continuation must equal the direct pour of the same seed (checked here: LAMMPS on one rank is
    deterministic). Every file records its route in ``/metadata/stiffness_protocol``.
    """
    par = dict(parameters if parameters is not None else pour_params(p, table))
    kw.setdefault("run", not p.get("cached"))
    k0 = par.pop("from_stiffness", None)
    ks = [float(k) for k in (par["stiffness"] if isinstance(par["stiffness"], list) else [par["stiffness"]])]
    if k0 is None:
        return C.campaign_packs(HERE, f"{table}_{p['size']}", par, **kw)
    k0 = float(k0)
    if any(k < k0 for k in ks):
        raise SystemExit(f"spec [{table}]: stiffness {ks} below from_stiffness {k0:g}: a continuation raises kappa")
    out = []
    if k0 in ks:
        out += C.campaign_packs(HERE, f"{table}_{p['size']}", {**par, "stiffness": [k0]}, **kw)
    cont = [k for k in ks if k > k0]
    if cont:
        lad = C.campaign_packs(HERE, f"{table}_ladder_{p['size']}",
                               {**par, "stiffness": [max(cont)], "from_stiffness": k0, "stages": "all"}, **kw)
        direct = {sp["seed"]: n for sp, n in out}
        for sp, n in lad:
            k = float(sp["stiffness"])
            if k in cont:
                out.append((sp, n))
            elif k == k0 and sp["seed"] in direct:
                d = direct[sp["seed"]]
                same = np.array_equal(d.pairs, n.pairs) and np.array_equal(d.positions, n.positions)
                LADDER_CHECK.append((sp["seed"], bool(same)))
                log(f"[{table}] seed {sp['seed']}: continuation's kappa={k0:g} stage "
                    f"{'is bit-identical to' if same else 'DIFFERS from'} the direct pour")
    return out


#: (seed, the continuation's first stage is bit-identical to the direct pour) of every ladder (pour_arm)
LADDER_CHECK = []


def respond_lammps_arm(arm, nets, p, hs, lstar_store=None):
    for net in nets:
        K = stiffness.build(net)  # one matrix (and factorisation) per pack for every height
        for h in hs:
            src = rs.choose_sources(net, p["sources"], height=h, seed=int(net.metadata.get("seed", 0) or 0))
            fr = LC.lstar_depth_fractions(h, p["lstar_depths"]) if h == max(hs) else (0.25, 0.5, 0.75)
            R = rs.stiffness_responses(net, src, depth_fractions=fr, matrix=K)
            for r in R:
                r.above_norm = r.above_fraction / LC.above_share(net, r.source)
            arm.add(h, R)
            if lstar_store is not None and h == max(hs):
                lstar_store.append(R)


def green(net, sources, support):
    """Isostatic Green-function responses (the positive controls), with the normalised fraction above."""
    out = []
    for s in sources:
        r = rs.green_function_response(net, int(s), rs.push_vector(net, int(s), 1e-2), support=support)
        r.above_norm = r.above_fraction / LC.above_share(net, r.source)
        out.append(r)
    return out


def arm_statistics(arm, X, p):
    out = {}
    for h, packs in sorted(arm.resp.items()):
        prof = LC.pack_mean_profiles(packs, X, p["smooth"])
        hm = float(np.mean([r.h for R in packs for r in R]))
        st = LC.statistics_with_errors(X, prof, hm, p["n_boot"])
        above = LC.bootstrap_packs(lambda idx: {"a": float(np.mean([np.mean([r.above_fraction for r in packs[i]])
                                                                     for i in idx]))}, len(packs), p["n_boot"])["a"]
        above_n = LC.bootstrap_packs(lambda idx: {"a": float(np.mean([np.mean([r.above_norm for r in packs[i]])
                                                                       for i in idx]))}, len(packs), p["n_boot"])["a"]
        absum = LC.bootstrap_packs(lambda idx: {"a": float(np.abs(prof[idx].mean(0)).sum() * (X[1] - X[0]))},
                                   len(packs), p["n_boot"])["a"]
        out[h] = {"profiles": prof, "h_mean": hm, "stats": st, "above": above, "above_norm": above_n, "abs_sum": absum,
                  "n_packs": len(packs), "n_sources": sum(len(R) for R in packs),
                  "resolution": LC.profile_resolution(prof)}
    byh = {h: v["profiles"] for h, v in out.items()}
    hs = sorted(byh)
    if len(hs) >= 2:
        # exponents use the actual mean heights (the statistic is per pack-set, so rescale the keys)
        hm = {out[h]["h_mean"]: byh[h] for h in hs}
        # every depth (the rules as first written) and the resolved depths only (the gate, README "Verdict
        # rules"): R2 and R3 are decided on the second, None when fewer than MIN_RESOLVED_DEPTHS pass
        arm.extra["width_exp_all"] = LC.depth_exponent(X, hm, "peak_width", p["n_boot"])
        arm.extra["height_exp_all"] = LC.depth_exponent(X, hm, "peak_height", p["n_boot"])
        arm.extra["width_exp"], arm.extra["height_exp"], arm.extra["resolved"] = LC.gated_exponents(X, hm, p["n_boot"])
    lam = np.asarray(arm.lam, float)
    lam = lam[np.isfinite(lam)]
    arm.extra["sqrt_lambda"] = (float(np.sqrt(lam).mean()) if len(lam) else float("nan"),
                                float(np.sqrt(lam).std(ddof=1) / np.sqrt(len(lam))) if len(lam) > 1 else 0.0)
    return out


def cone_pass(v, sl):
    """Rule R1 for one (arm, h), ``v`` the height's entry of :func:`arm_statistics`: ``(on the cone, against,
    x_peak/(√λ h), its sem)``; neither on nor against where the mean profile is unresolved (the gate)."""
    return LC.rule_cone_resolved(v["stats"], v["resolution"], sl[0], sl[1])


def r1_mark(v, res):
    """One (arm, h) of R1 in words."""
    if not v["resolution"] < LC.RESOLVED:
        return "unresolved"
    return "two peaks on the cone" if res[0] else ("no" if res[1] else "undecided")


#: the 3D arm's analysed packs: one committed JSON file per (seed, kappa), written by pour_3d.py as each seed's
#: continuation finishes (the pack files stay in results/, not committed), so the arm can grow over several
#: sittings and fresh clones; arm_3d reads only these files
ARM3D = HERE / "results" / "arm3d"


def arm3d_file(seed, kappa) -> Path:
    return ARM3D / f"seed{int(seed)}_kappa{float(kappa):.0e}.json"


def edges_3d(p):
    """Radial annuli of the 3D floor profiles: 0.1 h wide out to ``x_max`` h."""
    return np.linspace(0.0, p["x_max"], int(round(p["x_max"] / 0.1)) + 1)


def pour_3d(p, seeds=None):
    """The 3D arm's packs ([*.packs3d]) of ``seeds`` (default: every seed of the table), one resumable
    campaign per seed (a stiffness continuation with its stages), each pour on ``np`` MPI ranks, one job at a
    time: ``[(state_point, ContactNetwork)]`` (with ``p["cached"]``, only those already made)."""
    import os
    from nullstress import campaign as camp
    t3 = dict(p["packs3d"])
    ranks = int(t3.pop("np", 2))
    t3.pop("heights3d")
    if p.get("settle") and float(t3.get("friction", 0.0)) == 0.0:
        t3["settle"] = p["settle"]
    seeds = list(t3["seed"]) if seeds is None else list(seeds)
    old = os.environ.get(camp.ENV_NP)
    os.environ[camp.ENV_NP] = str(ranks)
    out = []
    try:
        for seed in seeds:
            out += pour_arm({**p, "size": f"{p['size']}_seed{seed}"}, "packs3d", {**t3, "seed": [seed]}, parallel=1,
                            timeout=14400)
    finally:
        if old is None:
            os.environ.pop(camp.ENV_NP, None)
        else:
            os.environ[camp.ENV_NP] = old
    return out


def analyse_pack_3d(net, p) -> dict:
    """One 3D pack's share of the arm, all that :func:`arm_3d` needs: per height the mean radial floor profile
    over ``sources`` stiffness responses (``response.bin_profile`` on :func:`edges_3d`), λ of the pack's own
    geometry (rattlers removed), and the pack's provenance. JSON-ready."""
    edges = edges_3d(p)
    K = stiffness.build(net)  # one matrix per pack for every height
    rows = {}
    for h in (float(h) for h in p["packs3d"]["heights3d"]):
        R = rs.stiffness_responses(net, rs.choose_sources(net, p["sources"], height=h, seed=1), matrix=K)
        prof = np.mean([rs.bin_profile(r.floor_offsets, r.floor_loads, r.h, 3, edges) for r in R], 0)
        rows[f"{h:g}"] = {"profile": [float(v) for v in prof], "sources": len(R),
                          "h_mean": float(np.mean([r.h for r in R])),
                          "sum_rule": float(max(abs(r.floor_sum - 1) for r in R))}
    md = net.metadata
    s = net.summary()
    keep = ("seed", "stiffness", "stiffness_protocol", "from_stiffness", "settle", "fire_iterations", "steps",
            "wall_time_s", "nprocs", "width", "grains", "friction", "nullstress_version", "git_commit",
            "sort_every", "fire_maxiter", "stage_fire_iterations")
    return {"seed": int(md["seed"]), "stiffness": float(md["stiffness"]),
            "lambda": float(rs.meanfield_lambda(net.without_rattlers()[0])), "top": rs.pile_height(net),
            "edges": [float(e) for e in edges], "sources": int(p["sources"]), "heights": rows,
            "pack": {**{k: (v.item() if hasattr(v, "item") else v) for k, v in md.items() if k in keep},
                     "n_grains": int(net.n_grains), "Z_bulk": float(s["Z_bulk"]),
                     "max_residual_mg": float(s["max_residual_mg"])}}


def write_arm3d(packs, p) -> list:
    """Analyse every pack of ``packs`` whose per-pack file is missing and write it (atomically): the paths
    written."""
    import json
    ARM3D.mkdir(parents=True, exist_ok=True)
    done = []
    for sp, net in packs:
        if float(sp["stiffness"]) not in {float(k) for k in p["packs3d"]["stiffness"]}:
            continue                      # the continuation's first stage (kappa 1e4) is not in the arm
        f = arm3d_file(sp["seed"], sp["stiffness"])
        if f.exists():
            continue
        C.atomic_text(f, json.dumps(analyse_pack_3d(net, p), indent=1) + "\n")
        done.append(f)
    return done


def missing_3d_seeds(p) -> list:
    """The seeds of [*.packs3d] with at least one kappa not yet analysed (no per-pack file)."""
    t3 = p["packs3d"]
    return [s for s in t3["seed"] if not all(arm3d_file(s, k).exists() for k in t3["stiffness"])]


def read_arm3d(p) -> dict:
    """``kappa -> [per-pack dict]`` from the committed per-pack files of the 3D arm, seeds in order; a file made
    with other analysis parameters (heights, sources, annuli) than the spec's is an error."""
    import json
    t3 = p["packs3d"]
    want_h = sorted(f"{float(h):g}" for h in t3["heights3d"])
    out = {}
    for k in t3["stiffness"]:
        for s in t3["seed"]:
            f = arm3d_file(s, k)
            if not f.exists():
                continue
            d = json.loads(f.read_text())
            if (sorted(d["heights"]) != want_h or d["sources"] != p["sources"]
                    or not np.allclose(d["edges"], edges_3d(p))):
                raise SystemExit(f"{f}: analysed with other parameters than spec.toml's (heights {sorted(d['heights'])}, "
                                 f"{d['sources']} sources): delete it and run pour_3d.py again")
            out.setdefault(float(k), []).append(d)
    return out


def arm_3d(p, t0):
    """The 3D arm ([*.packs3d], full size): radial floor profiles, ring index and radius, rule R6.

    Reads the per-pack files (:func:`read_arm3d`; pour_3d.py pours and analyses the packs): per pack the mean
    radial profile over ``sources`` grains per height (annuli of 0.1 h); ring index (first annulus over the
    maximum) and ring radius of the mean over packs, bootstrap over packs. ``n_packs`` against ``n_wanted``
    (the table's seeds): R6 is decided only on the full set.
    """
    return arm_3d_from(read_arm3d(p), p, t0)


def arm_3d_from(per_by_kappa, p, t0=None, n_wanted=None):
    """:func:`arm_3d` on per-pack dicts in :func:`analyse_pack_3d`'s format (``kappa -> [dict]``); also the
    disordered positive control's (sequential_control_3d.py), through the same statistics."""
    t0 = time.time() if t0 is None else t0
    edges = edges_3d(p)
    centres = 0.5 * (edges[1:] + edges[:-1])
    out = {}
    for kap, per in per_by_kappa.items():
        sl = np.sqrt(np.array([d["lambda"] for d in per if np.isfinite(d["lambda"])]))
        sqrt_lam = (float(sl.mean()) if len(sl) else float("nan"),
                    float(sl.std(ddof=1) / np.sqrt(len(sl))) if len(sl) > 1 else 0.0)
        rows, r7 = {}, {}
        for hk in sorted(per[0]["heights"], key=float):
            prof = np.array([d["heights"][hk]["profile"] for d in per])

            def fn(idx, prof=prof):
                m = rs.profile_metrics(centres, prof[idx].mean(0), dim=3)
                return {"ring_index": m["two_peak_index"], "r_peak": m["peaks_over_h"]}
            rows[float(hk)] = LC.bootstrap_packs(fn, len(prof), p["n_boot"])
            # rule R7 (README, amended before the arm's first pour): the interior share against the elastic layer
            if np.isfinite(sqrt_lam[0]) and sqrt_lam[0] > 0 and all("top" in d for d in per):
                h_m = float(np.mean([d["heights"][hk]["h_mean"] for d in per]))
                r7[float(hk)] = LC.r7_height(prof, edges, sqrt_lam[0] ** 2, h_m, float(np.mean([d["top"] for d in per])),
                                             float(p["packs3d"]["width"]) / 2, p["n_boot"])
        out[kap] = {"rows": rows, "r7": r7, "sqrt_lambda": sqrt_lam, "n_packs": len(per), "edges": edges,
                    "h_mean": {float(hk): float(np.mean([d["heights"][hk]["h_mean"] for d in per]))
                               for hk in per[0]["heights"]},
                    "n_wanted": len(p["packs3d"]["seed"]) if n_wanted is None else int(n_wanted),
                    "seeds": [d["seed"] for d in per],
                    "sum_rule": max(v["sum_rule"] for d in per for v in d["heights"].values())}
        log(f"3D kappa={kap:g}: {len(per)} packs ({time.time() - t0:.0f} s)")
    return out


def ring_claim(res3d, kappas=()):
    """Rule R6 on the 3D arm: one claim row (all kappas). Decided only when every kappa of ``kappas`` (the
    table's) has all its packs (``n_wanted``); with fewer it is inconclusive and says how many are there."""
    if not res3d:
        return None
    notes, on_all, against_all, tested = [], True, True, 0
    for kap, v in res3d.items():
        sl, ss = v["sqrt_lambda"]
        for h, e in v["rows"].items():
            ri, rp = e["ring_index"], e["r_peak"]
            # the radius against the positive control processed like the data: the mean-field ring of the
            # packs' λ smoothed over one grain diameter and binned on the same annuli (it peaks ~one smoothing
            # width outside √λ h; response_3d's quick run showed it before any 3D arm pack existed)
            ctl = LC.ring_reference(sl ** 2, v["h_mean"].get(h, h), v["edges"], smooth=1.0)[1] \
                if np.isfinite(sl) and sl > 0 else None
            if ctl is None or not LC.ring_testable(ctl):
                # at h of about one grain diameter the smoothed ring is itself one central peak: h cannot test it
                notes.append(f"kappa={kap:g} h={h:g}: ring index {C.fmt(ri.value, ri.sem)}; not tested (the smoothed "
                             "mean-field ring is no ring at this h)")
                continue
            tested += 1
            sr = ctl["peaks_over_h"]
            ring, against, r, rse = LC.rule_ring(ri, rp, sr, sr * ss / sl)
            on_all &= ring
            against_all &= against
            notes.append(f"kappa={kap:g} h={h:g}: ring index {C.fmt(ri.value, ri.sem)}, r_peak/r_ring {C.fmt(r, rse)} "
                         f"(r_ring/h {sr:.3g}, √λ {sl:.3g})")
    kap = max(res3d)
    hd = max(res3d[kap]["rows"])
    e = res3d[kap]["rows"][hd]["ring_index"]
    short = [f"kappa={k:g}: {res3d[k]['n_packs'] if k in res3d else 0} of "
             f"{next(iter(res3d.values()))['n_wanted']} packs" for k in (kappas or res3d)
             if k not in res3d or res3d[k]["n_packs"] < res3d[k]["n_wanted"]]
    if short:
        notes.insert(0, "not decided: the arm is incomplete (" + ", ".join(short)
                     + "; studies/light_cone/pour_3d.py makes the rest)")
    elif not tested:
        notes.insert(0, "not decided: no height could test the ring (no λ, or the smoothed control is no ring)")
    if short or not tested:
        on_all = against_all = False
    return C.claim("§4.2 in 3D: a frictionless pack carries a point force on a floor ring r = √λ h",
                   f"ring index of the mean radial floor profile, kappa = {kap:g}, h = {hd:g} d "
                   f"({_packs(res3d[kap]['n_packs'])})", e.value, e.sem,
                   f"rule R6: ring index + 3 sem < {DIP_TWO_PEAKS} and r_peak/r_ring ± 2 sem inside 1 ± {CONE_WINDOW} "
                   "at every h and kappa (r_ring: the mean-field ring smoothed over d, binned like the data)", "supported" if on_all else ("not supported" if against_all else "inconclusive"),
                   "; ".join(notes), packs=min(v["n_packs"] for v in res3d.values()), source=SRC_CONE)


def r7_outcomes(v) -> list:
    """Rule R7's words per height (increasing h) of one kappa of :func:`arm_3d_from`'s result."""
    return [v["r7"][h]["outcome"] for h in sorted(v["r7"])]


def r7_note(v) -> str:
    return "; ".join(f"h={h:g}: not tested (the smoothed mean-field ring is no ring at this h)" if e["outcome"] == "untestable"
                     else f"h={h:g}: share {C.fmt(e['share'].value, e['share'].sem)} within {e['r_edge']:.3g} h against "
                     f"{e['threshold']:.3g} (half the least elastic layer's, {min(e['elastic'].values()):.3g}; "
                     f"mean-field ring {e['meanfield']:.3g}, Boussinesq {e['boussinesq']:.3g}): {e['outcome']}"
                     for h, e in sorted(v["r7"].items()))


def _packs(n) -> str:
    """``1 pack``, ``2 packs``: the pack count of a 3D row's statistic."""
    return f"{n} pack" + ("" if n == 1 else "s")


def _lstar_text(e, d_of_z, unit=" d"):
    """``= v ± s d``, or the bound when ℓ* is not bracketed by the cut depths ``d_of_z`` (its keys): ``inf``
    means D stayed above 1 at the deepest cut, ``0`` that it was below 1 at the shallowest (as in the figure).
    ``unit=""`` for a table cell whose header carries the unit (``v ± s``, ``> z``)."""
    zz = sorted(d_of_z)
    if e.value == np.inf and zz:
        return f"> {max(zz):.3g}{unit} (not bracketed: D > 1 at every cut)"
    if e.value == 0 and zz:
        return f"< {min(zz):.3g}{unit} (not bracketed: D < 1 at every cut)"
    return f"= {C.fmt(e.value, e.sem)}{unit}" if unit else C.fmt(e.value, e.sem)


def ring_claims_r7(res3d, kappas, r6=None) -> list:
    """Rule R7 on the 3D arm (README, amended before its first pour): one claim row per kappa of ``kappas``,
    decided only when that kappa has all its packs; R6's outcome (``r6``, :func:`ring_claim`) is kept in the
    note, for the record."""
    rows = []
    for kap in kappas:
        v = (res3d or {}).get(float(kap))
        name = f"§4.2 in 3D at kappa = {kap:g}: a frictionless pack carries a point force on a floor ring r = √λ h"
        rule = (f"rule R7: ring at a height if the interior share (within half the smoothed mean-field ring's "
                f"radius) + 3 sem < {LC.SHARE_LEVEL:g} x the least elastic layer's share (axisymmetric FEM, "
                f"ν {min(LC.POISSON_3D):g}-{max(LC.POISSON_3D):g}, stick/slip floor), elastic if − 3 sem > it; "
                "supported if a ring at one height or more and elastic at none")
        if not v or not v["r7"]:
            rows.append(C.claim(name, "interior share of the mean radial floor profile (3D arm)", None, None, rule,
                                "inconclusive", source=SRC_CONE,
                                note="not decided: no 3D pack analysed yet (results/arm3d/; ~2e4 spheres per pack, "
                                     "4 seeds, kappa 1e5 and 1e6; studies/light_cone/pour_3d.py makes them over "
                                     "several sittings)" if not v else "not decided: no λ for these packs"))
            continue
        h0 = min(v["r7"])
        e = v["r7"][h0]["share"]
        full = v["n_packs"] >= v["n_wanted"]
        verdict = LC.r7_verdict(r7_outcomes(v)) if full else "inconclusive"
        note = ("" if full else f"not decided: {v['n_packs']} of {v['n_wanted']} packs (pour_3d.py makes the rest); ") \
            + r7_note(v) + (f"; R6 (superseded for this arm before its first pour): {r6['verdict']}" if r6 else "")
        rows.append(C.claim(name, f"interior share of the mean radial floor profile, h = {h0:g} d ({_packs(v['n_packs'])})",
                            e.value, e.sem, rule, verdict, note, packs=v["n_packs"], source=SRC_CONE))
    return rows


def verdict3(ok, bad):
    return "supported" if ok else ("not supported" if bad else "inconclusive")


def arm3d_only(p, t0):
    """``run.py --arm3d``: re-decide only the 3D arm's rows (rule R7) from the committed per-pack files
    (results/arm3d/) and rewrite the committed results with every other row as it was (the 2D arms' packs need
    not be on this disk)."""
    k3 = [float(k) for k in p["packs3d"]["stiffness"]]
    res3d = arm_3d(p, t0)      # {} before any per-pack file exists: every row says so
    rows = ring_claims_r7(res3d, k3, ring_claim(res3d, k3))
    C.replace_rows(HERE, lambda c: c["claim"].startswith("§4.2 in 3D"), rows, label="§4.2 in 3D (run.py --arm3d)")
    print(C.tables([{"study": "light_cone", "claims": rows}]))


def main():
    args = C.options(__doc__, [("--arm3d", "re-decide only the 3D arm's rows (rule R7) from the committed "
                                "results/arm3d/*.json and rewrite results/ with every other row unchanged (full size)")])
    if args.arm3d:
        if args.quick:
            raise SystemExit("run.py: error: --arm3d is the full size's 3D arm; drop --quick")
        return arm3d_only(C.load_spec(HERE, False), time.time())
    p = C.load_spec(HERE, args.quick)
    p["cached"] = bool(args.cached)   # campaigns read as they are, nothing poured (recorded in results.json)
    t0 = time.time()
    hs = [float(h) for h in p["heights"]]
    X = LC.profile_grid(p["x_max"], int(round(p["x_max"] * 100)) * 2 + 1)
    Xcut = LC.profile_grid(3.0, 301)
    arms = {}
    # ---------------------------------------------------------------- packs (resumable campaigns)
    tmo = int(p.get("pack_timeout", 900))   # seconds per pour (the campaign's per-operation limit)
    fl = pour_arm(p, "packs", timeout=tmo)
    if p.get("packs_more"):   # the precision-based extension of the stiff arms ([*.packs_more], README)
        fl += pour_arm(p, "packs_more", timeout=tmo)
    fr = pour_arm(p, "friction", timeout=tmo)
    log(f"packs: {len(fl)} frictionless, {len(fr)} frictional ({time.time() - t0:.0f} s)")
    kappas = sorted({float(sp["stiffness"]) for sp, _ in fl})
    lstar_resp, dz, ratios, fem_height = {}, {}, {}, []
    for kap in kappas:
        nets = [n for sp, n in sorted(fl, key=lambda t: t[0]["seed"]) if float(sp["stiffness"]) == kap]
        arm = Arm(f"mu=0 kappa={kap:g}", "pack")
        lstar_resp[kap] = []
        respond_lammps_arm(arm, nets, p, hs, lstar_resp[kap])
        dz[kap] = [LC.excess_coordination_bulk(n) for n in nets]
        sr = [LC.stress_ratio(n) for n in nets]
        arm.lam = [s["lambda"] for s in sr]
        ratios[kap] = sr
        arms[arm.name] = arm
        fem_height += [float(np.percentile(n.positions[~n.fixed, -1], 99) - rs.floor_level(n)) for n in nets]
        log(f"kappa={kap:g}: responses done ({time.time() - t0:.0f} s)")
    arm = Arm("mu=0.5 (negative control)", "control-")
    frn = [n for sp, n in sorted(fr, key=lambda t: t[0]["seed"])]
    lstar_resp["friction"] = []
    respond_lammps_arm(arm, frn, p, hs, lstar_resp["friction"])
    sr = [LC.stress_ratio(n) for n in frn]
    arm.lam = [s["lambda"] for s in sr]
    ratios["friction"] = sr
    arms[arm.name] = arm
    # ---------------------------------------------------------------- positive controls
    lt = p["lattice"]
    net, sup = LT.triangular_lattice(lt["nx"], lt["ny"])
    arm = Arm("triangular crystal (positive control)", "control+")
    for h in hs:
        src = rs.choose_sources(net, p["sources"], height=h, margin=0)
        arm.add(h, green(net, src, sup))
    arm.lam = [rs.meanfield_lambda(net, sup)]
    # R5's positive control: the crystal under its own weight (exact forces), λ of its own supports
    from nullstress import stress as ST
    f, fw = LT.triangular_lattice_forces(net)
    netf = net.with_forces(f, fw, np.zeros((net.n_contacts, 2)), np.zeros((net.n_walls, 2)))
    sg = ST.love_stress(netf, ST.bulk_region(netf))
    lam_t = rs.meanfield_lambda(net, sup)
    ratios["triangular crystal"] = [{"measured": float(sg[0, 0] / sg[1, 1]), "lambda": lam_t,
                                     "ratio": float(sg[0, 0] / sg[1, 1]) / lam_t}]
    arms[arm.name] = arm
    sq = p["sequential"]
    arm = Arm("sequential packs (positive control)", "control+")
    for seed in sq["seeds"]:
        snet, ssup = SQ.sequential(2, sq["grains"], sq["width"], sides="periodic", seed=seed)
        for h in hs:
            src = rs.choose_sources(snet, p["sources"], height=h, seed=seed)
            arm.add(h, green(snet, src, ssup))
        arm.lam.append(rs.meanfield_lambda(snet, ssup))
    arms[arm.name] = arm
    log(f"positive controls done ({time.time() - t0:.0f} s)")
    # ---------------------------------------------------------------- elastic continuum (finite layer)
    H = float(np.mean(fem_height))
    W = float(p["packs"]["width"])
    fem = {}
    aniso = EL.affine_moduli(next(n for sp, n in fl if float(sp["stiffness"]) == kappas[0]))
    cases = [(f"elastic ν={nu:g}", dict(poisson=nu)) for nu in p["poisson"]]
    cases += [("elastic ν=0.3, slip floor", dict(poisson=0.3, floor="slip")),
              ("elastic, pack's affine moduli", dict(moduli=aniso))]
    for name, kw in cases:
        arm = Arm(name, "control-")
        for h in hs:
            r = EL.layer_response(H, h, W, cell=p["fem_cells"], **kw)
            arm.add(h, [FloorOnly(r.floor_offsets, r.floor_loads, h, r.above_fraction, H)])
            fem.setdefault(name, {})[h] = r.floor_sum
        arms[name] = arm
    log(f"elastic references done ({time.time() - t0:.0f} s)")
    # ---------------------------------------------------------------- statistics
    stats = {name: arm_statistics(a, X, p) for name, a in arms.items()}
    # ℓ*: single-source cut profiles below the deepest sources, bootstrap over packs
    ls, lsD = {}, {}
    for key, per_pack in lstar_resp.items():
        ls[key], lsD[key], _ = LC.lstar_from_responses(per_pack, p["lstar_depths"], p["smooth"], p["lstar_smooth"],
                                                       Xcut, p["n_boot"])
    # ---------------------------------------------------------------- LAMMPS check (one source per kappa)
    checks = {}
    if p.get("lammps_check"):
        # the check's own packs ([*.check]: the packs table at a smaller size, one seed) where the spec has
        # them: LAMMPS's ±ε re-settles of a 7400-disk pack take longer than the rest of the study
        ck = p.get("check")
        cnets = fl if not ck else pour_arm(p, "check", {**pour_params(p, "packs"), **ck}, timeout=tmo)
        for kap in kappas:
            net = next((n for sp, n in sorted(cnets, key=lambda t: t[0]["seed"]) if float(sp["stiffness"]) == kap),
                       None)
            if net is None:
                log(f"LAMMPS check kappa={kap:g}: no check pack (--cached before it was poured)")
                continue
            s = rs.choose_sources(net, 1, height=hs[len(hs) // 2], seed=1)
            t = time.time()
            try:
                sim, base = rs.lammps_session(net)
                with sim:
                    Rl = rs.lammps_responses(sim, base, s, 1e-2, resettle_ftol=CHECK_FTOL)
                Rs = rs.stiffness_responses(base, s, 1e-2)
                d = float(np.abs(Rs[0].floor_loads - Rl[0].floor_loads).sum() / np.abs(Rl[0].floor_loads).sum())
            except Exception as exc:  # noqa: BLE001 -- a check; report why it did not run
                d = float("nan")
                log(f"LAMMPS check kappa={kap:g} failed: {str(exc).splitlines()[0][:200]}")
            checks[kap] = d
            log(f"LAMMPS check kappa={kap:g}: {d:.3g} ({time.time() - t:.0f} s)")
    res3d = arm_3d(p, t0) if p.get("packs3d") else {}   # the committed per-pack files (pour_3d.py makes them)
    return finish(p, t0, hs, X, Xcut, arms, stats, ls, lsD, dz, ratios, fem, checks, kappas, H, W, aniso, res3d)


def save_profiles(X, stats):
    """``results/profiles.npz``: every arm's per-pack mean floor profile at every h (the unit of every bootstrap),
    so R1-R3 and the gate can be recomputed without the stiffness responses. Keys ``X`` (the grid, x/h) and
    ``<arm>|h=<h>`` -> (n_packs, len(X)) float32 of P(X) = p(x) h / F."""
    import os
    import tempfile
    arrs = {"X": np.asarray(X, np.float32)}
    for name, st in stats.items():
        for h, v in st.items():
            arrs[f"{name}|h={h:g}"] = np.asarray(v["profiles"], np.float32)
    out = HERE / "results" / "profiles.npz"
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".tmp.npz")  # savez appends .npz to any other name
    os.close(fd)
    try:
        np.savez_compressed(tmp, **arrs)
        os.replace(tmp, out)
    finally:
        Path(tmp).unlink(missing_ok=True)


def finish(p, t0, hs, X, Xcut, arms, stats, ls, lsD, dz, ratios, fem, checks, kappas, H, W, aniso, res3d=None):
    claims = []
    figs = plots(p, hs, X, arms, stats, ls, lsD, dz, kappas)
    save_profiles(X, stats)
    rows = []
    for name, st in stats.items():
        a = arms[name]
        sl = a.extra["sqrt_lambda"]
        for h, v in st.items():
            s = v["stats"]
            res = cone_pass(v, sl)
            rows.append([name, f"{v['h_mean']:.2f}", v["n_packs"], v["n_sources"],
                         C.fmt(s["x_peak"].value, s["x_peak"].sem), C.fmt(*sl),
                         C.fmt(s["dip_index"].value, s["dip_index"].sem),
                         C.fmt(s["peak_width"].value, s["peak_width"].sem),
                         C.fmt(s["width_over_separation"].value, s["width_over_separation"].sem),
                         C.fmt(s["peak_height"].value, s["peak_height"].sem),
                         C.fmt(v["above"].value, v["above"].sem), C.fmt(v["above_norm"].value, v["above_norm"].sem),
                         C.fmt(v["abs_sum"].value, v["abs_sum"].sem),
                         f"{v['resolution']:.3g}", r1_mark(v, res)])
    exps = []
    for name, a in arms.items():
        cells = [name, ", ".join(f"{h:g}" for h in a.extra.get("resolved", []))]
        for k in ("width_exp", "height_exp", "width_exp_all", "height_exp_all"):
            e = a.extra.get(k)
            cells.append(C.fmt(e.value, e.sem) if e is not None else "n/a")
        exps.append(cells)
    sec = ("### Mean-profile statistics (bootstrap over packs)\n\n" + C.md_table(
        ["arm", "h (d)", "packs", "sources", "x_peak/h", "√λ", "dip index", "peak width/h", "width/separation",
         "peak height (1/d)", "above fraction", "above fraction / share above", "Σ|P| ΔX",
         f"resolution E (gate < {LC.RESOLVED})", "rule R1"], rows))
    sec += ("\n\n### Depth exponents (bootstrap over packs)\n\nR2 and R3 are decided on the resolved depths "
            f"(mean profile's relative standard error E < {LC.RESOLVED}; n/a with fewer than "
            f"{LC.MIN_RESOLVED_DEPTHS}); the exponents over every depth are the rules as first written, for the "
            "record.\n\n" + C.md_table(
                ["arm", "resolved h (d)", "width exponent b (R2)", "height exponent c (R3)", "b, every h",
                 "c, every h"], exps))
    # --- claim rows: per kappa
    for kap in kappas:
        name = f"mu=0 kappa={kap:g}"
        st, sl = stats[name], arms[name].extra["sqrt_lambda"]
        res = [cone_pass(st[h], sl) for h in hs]
        dips = "; ".join(f"h={st[h]['h_mean']:.1f}: dip {C.fmt(st[h]['stats']['dip_index'].value, st[h]['stats']['dip_index'].sem)}, "
                         f"x_peak/(√λ h) {C.fmt(r[2], r[3])}, E {st[h]['resolution']:.2g} ({r1_mark(st[h], r)})"
                         for h, r in zip(hs, res))
        v = LC.r1_verdict([(r[0], r[1], st[h]["resolution"]) for h, r in zip(hs, res)])   # over resolved depths
        # the headline: the deepest resolved depth (the deepest if none is)
        hd = next((h for h in reversed(hs) if st[h]["resolution"] < LC.RESOLVED), hs[-1])
        claims.append(C.claim(f"§4.2/§6.4: a frictionless pack carries a point force on the light cone: two floor "
                              f"peaks at x = ±√λ h (2D, kappa = {kap:g})", f"dip index P(0)/P_peak of the mean floor "
                              f"profile at h = {st[hd]['h_mean']:.1f} d ({st[hd]['n_packs']} packs)",
                              st[hd]["stats"]["dip_index"].value, st[hd]["stats"]["dip_index"].sem,
                              f"rule R1: dip + 3 sem < {DIP_TWO_PEAKS} and x_peak/(√λ h) ± 2 sem inside 1 ± {CONE_WINDOW} "
                              f"at every resolved h (E < {LC.RESOLVED}, at least {LC.MIN_RESOLVED_DEPTHS}) (§4.2)", v, dips + f"; √λ = {C.fmt(*sl)} from the packs' own τ",
                              packs=min(st[h]["n_packs"] for h in hs), source=SRC_CONE))
        a = arms[name]
        got = ", ".join(f"{h:.1f}" for h in a.extra["resolved"]) or "none"
        every = ", ".join(f"{st[h]['h_mean']:.1f}" for h in hs)
        Es = ", ".join(f"{st[h]['resolution']:.2g}" for h in hs)
        gate = (f"resolved depths (E < {LC.RESOLVED}): h = {got} d of {every} (E = {Es}); at least "
                f"{LC.MIN_RESOLVED_DEPTHS} needed")
        npk = min(st[h]["n_packs"] for h in hs)
        for key, stat, rule, thr, below, src, what in (
                ("width_exp", "exponent b of (peak width / h) ∝ h^b over the resolved depths", "R2", WIDTH_EXPONENT,
                 True, SRC_WIDTH, f"§4.2 vs elasticity: each peak narrows relative to the depth (hyperbolic), not a "
                                  f"profile scaling with h (elliptic) (kappa = {kap:g})"),
                ("height_exp", "exponent c of the mean profile's peak height ∝ h^c over the resolved depths", "R3",
                 HEIGHT_EXPONENT, False, SRC_HEIGHT, f"§4.2 / Head et al. 2001: the ray amplitude decays as h^(-1/2), "
                                                     f"not as h^(-1) (elastic) (kappa = {kap:g})")):
            e, e_all = a.extra[key], a.extra[key + "_all"]
            rr = {"cone": "supported", "elastic": "not supported"}.get(LC.rule_exponent(e, thr, below), "inconclusive")
            exp = (f"rule {rule}: b + 3 sem < {thr} (cone); b - 3 sem > {thr}: elastic (b = 0 for a profile that "
                   "scales with h)" if below else
                   f"rule {rule}: c - 3 sem > {thr} (rays: -1/2, sharp rays 0); c + 3 sem < {thr}: elastic (-1)")
            claims.append(C.claim(what, stat, e.value if e is not None else float("nan"),
                                  e.sem if e is not None else float("nan"), exp + "; resolved depths only", rr,
                                  f"{npk} packs; {gate}; over every depth: {C.fmt(e_all.value, e_all.sem)}",
                                  packs=npk, source=src))
        rr = np.array([s["ratio"] for s in ratios[kap]])
        m, e = float(rr.mean()), float(rr.std(ddof=1) / np.sqrt(len(rr))) if len(rr) > 1 else float("nan")
        lo, hi = RATIO_WINDOW
        claims.append(C.claim(f"§4.2: the null-stress law fixes the bulk stress ratio from geometry, σxx/σyy = λ "
                              f"(kappa = {kap:g})", "(σxx/σyy of the bulk Love stress) / λ of the pack's own τ, mean "
                              "over packs", m, e, f"rule R5: the ±2 sem interval inside [{lo}, {hi}]",
                              verdict3(m - 2 * _s0(e) > lo and m + 2 * _s0(e) < hi, m + 2 * _s0(e) < lo or m - 2 * _s0(e) > hi),
                              "per pack σxx/σyy, λ: " + ", ".join(f"{s['measured']:.3f}, {s['lambda']:.3f}"
                                                                  for s in ratios[kap]),
                              packs=len(rr), source="paper §4.2"))
    # ℓ* against 1/δZ
    inv = [1.0 / np.mean(dz[k]) for k in kappas]
    sl_, sem_s = LC.lstar_slope(inv, [ls[k] for k in kappas])
    lo, hi = LSTAR_WINDOW
    ok_l = np.isfinite(sl_) and np.isfinite(sem_s) and sl_ - 2 * sem_s > lo and sl_ + 2 * sem_s < hi
    bad_l = np.isfinite(sl_) and np.isfinite(sem_s) and (sl_ + 2 * sem_s < lo or sl_ - 2 * sem_s > hi)
    claims.append(C.claim("§6.3 / Ellenbroek et al. 2009: single packs are disorder-dominated up to ℓ* ∝ 1/δZ",
                          "slope of log ℓ* against log(1/δZ_bulk) over kappa", sl_, sem_s,
                          f"rule R4: slope ± 2 sem inside [{lo}, {hi}] (1: paper §6.3 and Ellenbroek et al.)",
                          verdict3(ok_l, bad_l),
                          "; ".join(f"kappa={k:g}: ℓ* {_lstar_text(ls[k], lsD[k])}, 1/δZ = {i:.3g} d"
                                    for k, i in zip(kappas, inv))
                          + f"; frictional control: ℓ* {_lstar_text(ls['friction'], lsD['friction'])}",
                          packs=min(len(dz[k]) for k in kappas), source=SRC_LSTAR))
    k3 = [float(k) for k in p["packs3d"]["stiffness"]] if p.get("packs3d") else []
    if k3:
        claims += ring_claims_r7(res3d, k3, ring_claim(res3d, k3))
    else:
        claims.append(C.claim("§4.2 in 3D: a frictionless pack carries a point force on a floor ring r = √λ h",
                              "interior share of the mean radial floor profile (3D arm)", None, None,
                              "rule R7 (README)", "inconclusive", source=SRC_CONE,
                              note="not run at the quick size (the 3D arm is [full.packs3d])"))
    # verification rows
    fs = max(abs(r.floor_sum - 1) for a in arms.values() if a.kind != "control-" or "elastic" not in a.name
             for R in a.resp.values() for P in R for r in P if hasattr(r, "floor_sum"))
    fe = max(abs(v - 1) for d in fem.values() for v in d.values())
    c = C.claim("sum rule: the floor receives exactly the applied force (every source, every arm, and the FEM layer)",
                "max |Σ p - 1|", max(fs, fe), None, "< 1e-9", "supported" if max(fs, fe) < 1e-9 else "not supported",
                f"packs and lattices {fs:.2g}, FEM {fe:.2g}")
    c["kind"] = "verification"
    claims.append(c)
    if LADDER_CHECK:
        same = sum(ok for _, ok in LADDER_CHECK)
        c = C.claim("a stiffness continuation's first stage is the direct pour of the same seed (the packs above "
                    "it are stages of one continuation per seed)", "seeds whose first stage is bit-identical "
                    "(pairs and positions) to the direct pour, over seeds compared", same / len(LADDER_CHECK), None,
                    "1 (LAMMPS on one rank is deterministic)",
                    "supported" if same == len(LADDER_CHECK) else "not supported",
                    f"{same} of {len(LADDER_CHECK)} seeds")
        c["kind"] = "verification"
        claims.append(c)
    if checks:
        worst = max(checks.values()) if all(np.isfinite(list(checks.values()))) else float("nan")
        c = C.claim("the stiffness-matrix response is LAMMPS's linear response (fix addforce, ±ε re-settles), 2D",
                    "Σ|Δp_stiff − Δp_LAMMPS| / Σ|Δp_LAMMPS|, one source per kappa", worst, None, "≲ 1e-2",
                    "supported" if worst < 1e-2 else ("inconclusive" if not np.isfinite(worst) else "not supported"),
                    ", ".join(f"kappa={k:g}: {v:.3g}" for k, v in checks.items())
                    + (f"; on one pack per kappa of {p['check']['grains']} grains, width {p['check']['width']:g} d, "
                       "made by the packs' own route" if p.get("check") else "")
                    + f"; LAMMPS re-settles to max |net force| < {CHECK_FTOL:g} m g (results/check_tolerance.txt)")
        c["kind"] = "verification"
        claims.append(c)
    sec += "\n\n### Controls under the same rules\n\n" + controls_table(arms, stats, hs)
    sec += ("\n\n### ℓ*\n\n" + C.md_table(["set", "1/δZ_bulk (d)", "ℓ* (d)", "D(z) at the cut depths z (d)"],
            [[k if isinstance(k, str) else f"kappa={k:g}",
              f"{1 / np.mean(dz[k]):.3g}" if k in dz else "–", _lstar_text(ls[k], lsD[k], unit=""),
              ", ".join(f"{z:g}: {e.value:.2f}" for z, e in lsD[k].items())] for k in ls]))
    sec += "\n\n### Constitutive law (R5): bulk σxx/σyy against λ of the pack's own τ\n\n" + C.md_table(
        ["set", "packs", "σxx/σyy", "λ", "(σxx/σyy)/λ"],
        [[k if isinstance(k, str) else f"mu=0 kappa={k:g}", len(v),
          C.fmt(*_ms([s["measured"] for s in v])), C.fmt(*_ms([s["lambda"] for s in v])),
          C.fmt(*_ms([s["ratio"] for s in v]))] for k, v in ratios.items()])
    sec += (f"\n\nElastic layer: height H = {H:.1f} d (the packs' mean height), width W = {W:g} d, rigid floor "
            f"(stick; one slip case), P2 finite elements; the pack's affine moduli (C11, C22, C12, C66) = "
            f"{', '.join(f'{c:.4g}' for c in aniso)}.")
    C.write_results(HERE, "light_cone", claims, sec, figs, p, time.time() - t0)
    print(C.table([{"study": "light_cone", "claims": claims}]))
    return 0


def _ms(v):
    v = np.asarray(v, float)
    return float(v.mean()), (float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else None)


def _s(e):
    return e.sem if np.isfinite(e.sem) else 0.0


def _s0(e):
    return e if np.isfinite(e) else 0.0


def controls_table(arms, stats, hs):
    rows = []
    for name, a in arms.items():
        if not a.kind.startswith("control") and "kappa" not in name:
            continue
        sl = a.extra["sqrt_lambda"]
        r1 = [cone_pass(stats[name][h], sl) for h in hs]
        we, he = a.extra.get("width_exp"), a.extra.get("height_exp")
        word = {"cone": "supported", "elastic": "not supported"}
        marks = ["·" if not stats[name][h]["resolution"] < LC.RESOLVED else ("✓" if r[0] else ("✗" if r[1] else "?"))
                 for h, r in zip(hs, r1)]
        rows.append([name, a.kind, " ".join(marks),
                     C.fmt(we.value, we.sem) if we is not None else "n/a",
                     word.get(LC.rule_exponent(we, WIDTH_EXPONENT, True), "inconclusive"),
                     C.fmt(he.value, he.sem) if he is not None else "n/a",
                     word.get(LC.rule_exponent(he, HEIGHT_EXPONENT, False), "inconclusive")])
    return C.md_table(["arm", "role", "R1 at h = " + ", ".join(f"{h:g}" for h in hs) + " (· unresolved)",
                       "R2 exponent b", "R2", "R3 exponent c", "R3"], rows)


def plots(p, hs, X, arms, stats, ls, lsD, dz, kappas):
    figs = []
    names = list(arms)
    show = [n for n in names if "elastic ν=" not in n or n == "elastic ν=0.3"]
    fig, ax = plt.subplots(len(hs), len(show), figsize=(2.6 * len(show), 2.2 * len(hs)), sharex=True, squeeze=False)
    for i, h in enumerate(hs):
        for j, n in enumerate(show):
            v = stats[n][h]
            P = v["profiles"]
            m = P.mean(0)
            e = P.std(0, ddof=1) / np.sqrt(len(P)) if len(P) > 1 else 0 * m
            a = ax[i, j]
            a.fill_between(X, m - e, m + e, color="tab:blue", alpha=0.3, lw=0)
            a.plot(X, m, color="tab:blue", lw=1)
            if n == "elastic ν=0.3":
                for nn in names:
                    if nn.startswith("elastic") and nn != n:
                        a.plot(X, stats[nn][h]["profiles"][0], lw=0.6, alpha=0.7, label=nn[8:])
                if i == 0:
                    a.legend(fontsize=5)
            sl = arms[n].extra["sqrt_lambda"][0]
            if np.isfinite(sl):
                for s in (-1, 1):
                    a.axvline(s * sl, color="r", lw=0.6, ls="--")
            a.axhline(0, color="0.7", lw=0.5)
            if i == 0:
                a.set_title(n, fontsize=7)
            if j == 0:
                a.set_ylabel(f"h={h:g}: P = p h/F", fontsize=7)
            a.tick_params(labelsize=6)
    for a in ax[-1]:
        a.set_xlabel("x / h", fontsize=7)
    fig.suptitle("mean floor profiles (±1 sem over packs); red: ±√λ of each arm's own τ", fontsize=8)
    figs.append(C.savefig(fig, HERE, "profiles.png"))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    for n in names:
        if "elastic ν=" in n and n != "elastic ν=0.3":
            continue
        hh = [stats[n][h]["h_mean"] for h in hs]
        xp = [stats[n][h]["stats"]["x_peak"] for h in hs]
        pk = [stats[n][h]["stats"]["peak_height"] for h in hs]
        l0, = ax[0].plot(hh, [e.value for e in xp], "o-", ms=3, lw=1, label=n)
        ax[0].errorbar(hh, [e.value for e in xp], yerr=[_s(e) for e in xp], fmt="none", color=l0.get_color())
        sl = arms[n].extra["sqrt_lambda"][0]
        if np.isfinite(sl):
            ax[0].axhline(sl, color=l0.get_color(), lw=0.6, ls="--")
        ax[1].errorbar(hh, [e.value for e in pk], yerr=[_s(e) for e in pk], fmt="o-", ms=3, lw=1,
                       color=l0.get_color(), label=n)
    h_ = np.array([min(hs), max(hs)])
    ax[1].plot(h_, 0.3 * (h_ / h_[0]) ** -0.5, "k:", lw=1, label="∝ h^-1/2 (ray)")
    ax[1].plot(h_, 0.3 * (h_ / h_[0]) ** -1.0, "k--", lw=1, label="∝ h^-1 (elastic)")
    ax[1].set_xscale("log")
    ax[1].set_yscale("log")
    _plain_log_ticks(ax[1])
    ax[0].set_xlabel("h (d)")
    ax[0].set_ylabel("x_peak / h   (dashed: √λ)")
    ax[1].set_xlabel("h (d)")
    ax[1].set_ylabel("peak height of the mean profile (1/d)")
    ax[0].legend(fontsize=6)
    ax[1].legend(fontsize=6)
    figs.append(C.savefig(fig, HERE, "xpeak_and_height.png"))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    for k in ls:
        zz = list(lsD[k])
        ax[0].plot(zz, [lsD[k][z].value for z in zz], "o-", ms=3,
                   label=k if isinstance(k, str) else f"kappa={k:g}")
    ax[0].axhline(1, color="k", lw=0.6)
    ax[0].set_xscale("log")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("depth below the source z (d)")
    ax[0].set_ylabel("D(z) = rms ‖p_single − p̄‖ / ‖p̄‖")
    ax[0].legend(fontsize=7)
    inv = [1 / np.mean(dz[k]) for k in kappas]
    ax[1].errorbar(inv, [ls[k].value for k in kappas], yerr=[_s(ls[k]) for k in kappas], fmt="o", label="ℓ*")
    for k, i in zip(kappas, inv):      # ℓ* not bracketed by the cut depths: bounds at the deepest/shallowest cut
        zz = list(lsD[k])
        if ls[k].value == np.inf:
            ax[1].plot([i], [max(zz)], "^", color="tab:red", label=f"ℓ* > {max(zz):.1f} d (kappa={k:g})")
        elif ls[k].value == 0:
            ax[1].plot([i], [min(zz)], "v", color="tab:red", label=f"ℓ* < {min(zz):.1f} d (kappa={k:g})")
    xx = np.array([min(inv) * 0.8, max(inv) * 1.2])
    ax[1].plot(xx, xx, "k--", lw=0.8, label="ℓ* = 1/δZ")
    ax[1].set_xscale("log")
    ax[1].set_yscale("log")
    for a in ax:
        _plain_log_ticks(a)
    ax[1].set_xlabel("1/δZ_bulk (d)")
    ax[1].set_ylabel("ℓ* (d)")
    ax[1].legend(fontsize=7)
    figs.append(C.savefig(fig, HERE, "lstar.png"))
    return figs


def _plain_log_ticks(ax):
    """Plain numbers on the major ticks of a log axis and none on the minor ones (2x10^0, 3x10^0, ... overlap)."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter
    for axis in (ax.xaxis, ax.yaxis):
        if axis.get_scale() == "log":
            axis.set_major_formatter(ScalarFormatter())
            axis.set_minor_formatter(NullFormatter())


if __name__ == "__main__":
    sys.exit(main())
