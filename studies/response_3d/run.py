"""Response to a point load in 3D (paper §6.4, Fig. 1): a ring at √λ h (frictionless) or one central peak (frictional)?

``python studies/response_3d/run.py [--quick] [--cached]``. See README.md: the verdict rules are stated there
before the full run.

Pours sphere packs in LAMMPS (periodic sides, flat floor; resumable campaigns, frictionless by FIRE, frictional
by damped dynamics) at mu = 0 and mu = 0.5, measures the stiffness-matrix linear response of ``sources`` grains
at one height h per pack, bins each pack's mean floor load radially in r/h, and decides on the mean over packs
with errors by bootstrap over packs: rule R6 of studies/light_cone (ring index and ring radius against √λ of
the packs' own geometry) for the frictionless packs, its converse for the frictional ones. The mean-field ring
(§4.2) and the Boussinesq profile, binned on the same annuli, are the exact positive and negative controls of
the ring index. One source per friction is checked against LAMMPS ``fix addforce``.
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

from nullstress import lightcone as LC, meanfield as MF, response as rs, stiffness  # noqa: E402
from nullstress.packing.pour import PourParams, stiffness_ladder  # noqa: E402

#: Boussinesq FWHM/h of the continuous profile: (1+ρ²)^(-5/2) = 1/2 at ρ² = 2^(2/5) - 1 (twice the radius).
BOUSSINESQ_FWHM = 2.0 * math.sqrt(2.0 ** 0.4 - 1.0)
#: rule R6 of studies/light_cone (README "Verdict rules", lightcone.rule_ring): a ring if ring index + 3 sem <
#: RING, at r_peak/r_ring within 1 ± WINDOW (the ±2 sem interval)
RING, WINDOW = LC.DIP_TWO_PEAKS, LC.CONE_WINDOW
SRC = "paper §4.2, §6.4"


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def packs_parameters(p, mu):
    """The campaign parameters of one friction's packs (frictionless: FIRE; frictional: damped dynamics)."""
    par = {"dim": 3, "grains": p["grains"], "width": p["width"], "sides": p["sides"], "radii": p["radii"],
           "friction": float(mu), "stiffness": p["kappa"], "seed": p["seeds"]}
    if float(mu) == 0.0 and p.get("settle"):
        par["settle"] = p["settle"]
    return par


def packs(p, mu):
    """The packs of one friction from a resumable campaign (frictionless: FIRE; frictional: damped dynamics)."""
    got = C.campaign_packs(HERE, f"mu{mu:g}_{p['size']}", packs_parameters(p, mu), timeout=int(p["pack_timeout"]),
                           run=not p.get("cached"))
    return [n for _, n in sorted(got, key=lambda t: t[0]["seed"])]


def ladder_parameters(p):
    """The stiffness arm's campaign parameters (README): the frictionless seeds poured as :func:`packs` pours
    them, then continued to every kappa of ``ladder_kappa`` (stages x10, ``--stages all``)."""
    ks = [float(p["kappa"])] + sorted(float(k) for k in p["ladder_kappa"])
    got = stiffness_ladder(PourParams(stiffness=ks[-1], from_stiffness=ks[0]))
    if got != ks:
        raise SystemExit(f"spec ladder_kappa {ks[1:]}: expected the stages of a continuation from kappa = {ks[0]:g} "
                         f"by factor 10, {got[1:]}; fix ladder_kappa in spec.toml")
    return {"dim": 3, "grains": p["grains"], "width": p["width"], "sides": p["sides"], "radii": p["radii"],
            "friction": 0.0, "stiffness": [ks[-1]], "from_stiffness": ks[0], "stages": "all",
            "settle": p["settle"], "seed": p["seeds"]}


def ladder_jobs(p):
    """The stiffness arm's campaign jobs as they are (runs nothing): ``[(state_point, path, doc)]``."""
    return C.campaign_jobs(HERE, f"mu0_ladder_{p['size']}", ladder_parameters(p), ("pack",),
                           timeout=int(p["ladder_timeout"]), run=False)


def retry_parameters(p, seeds):
    """The retry of the ladders that stopped (README amendment): the same parameters, the failed ``seeds``
    only, FIRE budget ``ladder_retry_maxiter``."""
    return {**ladder_parameters(p), "seed": sorted(int(s) for s in seeds), "fire_maxiter": int(p["ladder_retry_maxiter"])}


def failed_seeds(jobs):
    """Seeds whose ladder job (of :func:`ladder_jobs`) ran and failed (a recorded failure, no final pack); an
    unfinished job is not one."""
    return sorted(int(sp["seed"]) for sp, path, doc in jobs
                  if not (path / "pack.h5").exists() and doc.get("failures", {}).get("pack"))


def ladder_packs(p, before_retry=None):
    """``({kappa: [network per seed, by seed]}, retried seeds, the ladder jobs)`` of the stiffness arm, its
    kappa = ``p["kappa"]`` stage included; a retried seed's every stage from its retry (README amendment), which
    runs after the first campaign. ``before_retry(retry jobs, ladder jobs)`` is called before the retry runs
    (blind_r7.py: the failed jobs' kept stages placed in the retry's jobs)."""
    # with a retry configured and every ladder run once, a failed one goes to the retry, not to the campaign's
    # second attempt at the same budget (FIRE on one rank is deterministic: it would stop again, after as long)
    unfinished = any(not (path / "pack.h5").exists() and not doc.get("failures", {}).get("pack")
                     for _, path, doc in ladder_jobs(p))
    got = C.campaign_packs(HERE, f"mu0_ladder_{p['size']}", ladder_parameters(p), timeout=int(p["ladder_timeout"]),
                           run=not p.get("cached") and (unfinished or not p.get("ladder_retry_maxiter")))
    jobs = ladder_jobs(p)   # as the run left them
    failed = failed_seeds(jobs) if p.get("ladder_retry_maxiter") else []
    if failed:
        got = [t for t in got if int(t[0]["seed"]) not in failed]
        if before_retry is not None:
            before_retry(retry_jobs(p, failed), jobs)
        got += C.campaign_packs(HERE, f"mu0_ladder_{p['size']}_retry", retry_parameters(p, failed),
                                timeout=int(p["ladder_timeout"]), run=not p.get("cached"))
    out = {}
    for sp, net in sorted(got, key=lambda t: t[0]["seed"]):
        out.setdefault(float(net.metadata["stiffness"]), []).append(net)
    return out, failed, jobs


def retry_jobs(p, failed):
    """The retry campaign's jobs for the ``failed`` seeds (runs nothing), ``[]`` when none failed."""
    return C.campaign_jobs(HERE, f"mu0_ladder_{p['size']}_retry", retry_parameters(p, failed), ("pack",),
                           timeout=int(p["ladder_timeout"]), run=False) if failed else []


def retry_stages_identical(ljobs, rjobs):
    """``(identical, compared)``: the retried ladders' stage files (``rjobs``) against the stages their failed
    job (of ``ljobs``) kept (README amendment: the budget changes nothing before the stage that hit it), bit for
    bit."""
    from nullstress.io import read_network
    kept = {int(sp["seed"]): path for sp, path, _ in ljobs}
    same = n = 0
    for sp, path, _ in rjobs:
        for f in sorted(path.glob("pack.kappa*.h5")):
            g = kept[int(sp["seed"])] / f.name
            if g.exists():
                a, b = read_network(f), read_network(g)
                n += 1
                same += bool(np.array_equal(a.positions, b.positions) and np.array_equal(a.pairs, b.pairs)
                             and np.array_equal(a.normal_forces, b.normal_forces))
    return same, n


def response_record(net, R, edges, p) -> dict:
    """What :func:`arm` needs of one pack's responses ``R`` (stiffness or Green function): the mean radial floor
    profile on ``edges``, Σ|p|, the sum rule, the share above the source, h and the pile's top over h."""
    return {"profile": np.mean([rs.bin_profile(r.floor_offsets, r.floor_loads, r.h, 3, edges) for r in R], 0),
            "sources": len(R), "h": float(np.mean([r.h for r in R])),
            "abs_sum": float(np.mean([r.floor_abs_sum for r in R])),
            "sum_rule": float(max(abs(r.floor_sum - 1) for r in R)),
            "above": float(np.mean([r.above_fraction for r in R])),
            "top_over_h": rs.pile_height(net) / p["height"]}


def analyse_pack(net, p, edges):
    """One pack: its mean radial floor profile over ``sources`` stiffness responses, Σ|p|, λ of its own geometry."""
    K = stiffness.build(net)
    R = rs.stiffness_responses(net, rs.choose_sources(net, p["sources"], height=p["height"],
                                                      seed=int(net.metadata.get("seed", 1))), p["eps"], matrix=K)
    z = net.coordination()
    ok = (~net.fixed) & (z >= net.dim + 1)
    return {"seed": int(net.metadata.get("seed", 0)), **response_record(net, R, edges, p),
            "lambda": float(rs.meanfield_lambda(net.without_rattlers()[0])), "Z": float(z[ok].mean()),
            "residual": float(net.max_residual()), "wall_s": float(net.metadata.get("wall_time_s", float("nan"))),
            "fire_iterations": [int(i) for i in net.metadata.get("stage_fire_iterations",
                                                                 [net.metadata.get("fire_iterations", 0)])]}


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
        # re-settles to 1e-7 m g: at the packs' own 1e-6 the re-settle's stopping error is ~1e-2 of the
        # ε = 1e-2 response (studies/light_cone/check_tolerance.py), the size of the difference being checked
        lam = rs.lammps_responses(sim, base, src, p["eps"], resettle_ftol=1e-7)
    st = rs.stiffness_responses(base, src, p["eps"])
    out = []
    for a, b in zip(st, lam):
        da, db = np.asarray(a.floor_loads), np.asarray(b.floor_loads)
        out.append({"source": int(a.source), "h": float(a.h),
                    "rel_L1": float(np.abs(da - db).sum() / max(np.abs(db).sum(), 1e-300)),
                    "sum_abs_stiffness": float(np.abs(da).sum()), "sum_abs_lammps": float(np.abs(db).sum()),
                    "lammps_linearity": float(b.linearity), "contacts_changed": int(b.contacts_changed)})
    return out, time.perf_counter() - t


def arm(per, centres, n_boot):
    """Statistics of one friction's packs: the mean profile over packs and its metrics, bootstrap over packs."""
    prof = np.array([d["profile"] for d in per])

    def fn(idx):
        m = rs.profile_metrics(centres, prof[idx].mean(0), dim=3)
        return {"ring_index": m["two_peak_index"], "r_peak": m["peaks_over_h"], "fwhm": m["fwhm_over_h"]}
    est = LC.bootstrap_packs(fn, len(prof), n_boot)
    # √λ over the packs whose λ exists (meanfield_lambda is nan where the pack's τ is degenerate, e.g. a
    # frictional pack whose grains all have fewer than d + 1 contacts), as light_cone's 3D arm
    lam = np.array([d["lambda"] for d in per], float)
    sl = np.sqrt(lam[np.isfinite(lam) & (lam > 0)])
    return {"est": est, "mean": prof.mean(0), "sem": prof.std(0, ddof=1) / np.sqrt(len(prof)) if len(prof) > 1 else
            np.zeros(prof.shape[1]),
            "sqrt_lambda": (float(sl.mean()) if len(sl) else float("nan"),
                            float(sl.std(ddof=1) / np.sqrt(len(sl))) if len(sl) > 1 else 0.0),
            "abs_sum": C.mean_sem([d["abs_sum"] for d in per]), "above": C.mean_sem([d["above"] for d in per]),
            "packs": len(per), "h": float(np.mean([d["h"] for d in per])), "Z": float(np.mean([d["Z"] for d in per])),
            "top_over_h": float(np.mean([d["top_over_h"] for d in per])), "sum_rule": max(d["sum_rule"] for d in per),
            "residual": max(d["residual"] for d in per), "wall_s": float(np.nansum([d["wall_s"] for d in per])),
            "sources": sum(d["sources"] for d in per), "lambda_packs": int(len(sl)),
            "fire_each": [(d["seed"], d.get("fire_iterations", [])) for d in per],
            "lambda_each": [float(x) for x in lam]}


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    p["cached"] = bool(args.cached)
    t0 = time.time()
    edges = np.linspace(0.0, p["x_max"], int(round(p["x_max"] / p["bin"])) + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    res, checks, direct0 = {}, [], []
    for mu in p["friction"]:
        nets = packs(p, mu)
        if float(mu) == 0.0:
            direct0 = nets
        log(f"mu={mu:g}: {len(nets)} packs ({time.time() - t0:.0f} s)")
        per = [analyse_pack(n, p, edges) for n in nets]
        res[float(mu)] = arm(per, centres, p["n_boot"])
        if p["lammps_check"] and nets:
            ch, tl = lammps_check(nets[0], int(p["lammps_check"]), p)
            log(f"  LAMMPS check mu={mu:g}: {ch} ({tl:.0f} s)")
            checks += [{"mu": mu, "seconds": tl, **c} for c in ch]
    # the stiffness arm (README): the frictionless seeds continued to stiffer kappa
    lad, failed, ljobs = ladder_packs(p) if p.get("ladder_kappa") else ({}, [], [])
    rjobs = retry_jobs(p, failed)
    stiff = {}
    for k in sorted(float(x) for x in p.get("ladder_kappa", [])):
        if lad.get(k):
            stiff[k] = arm([analyse_pack(n, p, edges) for n in lad[k]], centres, p["n_boot"])
            log(f"kappa={k:g}: {len(lad[k])} packs ({time.time() - t0:.0f} s)")
    same = identical_stage(direct0, lad.get(float(p["kappa"]), []))
    rsame = retry_stages_identical(ljobs, rjobs)
    pb = boussinesq_bins(edges)
    bq = rs.profile_metrics(centres, pb, 3)
    lam0 = res[0.0]["sqrt_lambda"][0] ** 2
    h0 = res[0.0]["h"]
    # the mean-field ring (§4.2) of the frictionless packs' λ, smoothed over one grain diameter, binned like the data
    _, mf = LC.ring_reference(lam0, h0, edges, smooth=1.0)
    controls = {"mean-field ring (§4.2), smoothed d, binned": mf, "Boussinesq half-space, binned": bq}
    # each stiffer kappa's own positive control (its packs' λ)
    stiff_ctl = {k: LC.ring_reference(v["sqrt_lambda"][0] ** 2, v["h"], edges, smooth=1.0)[1] for k, v in stiff.items()}
    cl = make_claims(res, checks, controls, p, stiff, stiff_ctl, same, rsame)
    figs = [figure(res, edges, pb, lam0, h0, p, stiff)]
    sections = tables(res, checks, controls, lam0, stiff, stiff_ctl, same, p)
    pour_s = sum(C.campaign_seconds(HERE, f"mu{mu:g}_{p['size']}", packs_parameters(p, mu), timeout=int(p["pack_timeout"]))
                 for mu in p["friction"])
    pour_s += C.jobs_seconds(ljobs) + C.jobs_seconds(rjobs)
    if p.get("ladder_kappa"):
        sections += ladder_failures(p, ljobs, rjobs)
    sections += (f"\n\nRun time: {time.time() - t0:.0f} s of analysis here plus {pour_s:.0f} s of pours recorded by "
                 "the campaigns (however many sittings they took); the seconds above are their sum.")
    C.write_results(HERE, "response_3d", cl, sections, figs, params=p, seconds=time.time() - t0 + pour_s)
    print(C.tables([{"study": "response_3d", "claims": cl}]))


def ladder_failures(p, ljobs, rjobs) -> str:
    """The stiffness arm's campaign jobs without a final pack, with the reason their job document records
    (the last line of the error) and what their retry (README amendment) gave, as a results section; "" when
    every ladder finished at the first try."""
    retried = {int(sp["seed"]): (path, doc) for sp, path, doc in rjobs}
    rows = []
    for sp, path, doc in ljobs:
        if (path / "pack.h5").exists():
            continue
        fail = doc.get("failures", {}).get("pack", {})
        why = C.job_failure(doc)
        stages = sorted(float(f.name[len("pack.kappa"):-len(".h5")]) for f in path.glob("pack.kappa*.h5"))
        retry = "not retried"
        if int(sp["seed"]) in retried:
            rpath, rdoc = retried[int(sp["seed"])]
            if (rpath / "pack.h5").exists():
                from nullstress.io import read_network
                md = read_network(rpath / "pack.h5").metadata
                retry = (f"final pack (fire_maxiter {int(p['ladder_retry_maxiter'])}): FIRE iterations per stage "
                         + ", ".join(str(int(i)) for i in md.get("stage_fire_iterations", []))
                         + f"; {float(rdoc.get('results', {}).get('pack', {}).get('seconds', 0.0)):.0f} s")
            elif rdoc.get("failures", {}).get("pack"):
                retry = f"failed too (fire_maxiter {int(p['ladder_retry_maxiter'])}): {C.job_failure(rdoc)}"
            else:
                retry = "not finished yet"
        rows.append([sp["seed"], ", ".join(f"{k:g}" for k in stages) or "none", fail.get("count", 0),
                     f"{float(fail.get('seconds', 0.0)):.0f}", why, retry])
    if not rows:
        return ""
    return ("\n\n### Stiffness-arm ladders without a final pack at the first try\n\n"
            + C.md_table(["seed", "finished stages (kappa)", "failed attempts", "seconds of the last attempt", "reason",
                          "retry (README amendment)"], rows))


def identical_stage(direct, stage):
    """``(identical, compared)``: how many of the ladder's kappa = ``kappa`` stages are bit-identical (positions
    and contact forces) to the direct pack of the same seed (README: the verification of the shared history)."""
    by = {int(n.metadata["seed"]): n for n in direct}
    pairs = [(by[int(n.metadata["seed"])], n) for n in stage if int(n.metadata["seed"]) in by]
    same = sum(np.array_equal(a.positions, b.positions) and np.array_equal(a.normal_forces, b.normal_forces)
               for a, b in pairs)
    return int(same), len(pairs)


def disordered_control(p) -> str:
    """The disordered positive control's R6 outcome (sequential_control.py, committed results of this size and
    height), as a sentence for the frictionless rows; "" when there is none."""
    f = HERE / "results" / "sequential_control.json"
    if not f.exists():
        return ""
    import json
    d = json.loads(f.read_text())
    if d.get("size") != p["size"] or float(d.get("height", -1)) != float(p["height"]):
        return ""
    word = "passes" if d["R6"] == "supported" else "fails"
    return (f"; disordered positive control ({d['packs']} 3D sequential packs, isostatic Green function, README): "
            f"R6 {d['R6']}, r_peak/r_ring = {C.fmt(*d['r_peak_over_r_ring'])}: the rule {word} it"
            + ("" if word == "passes" else ", so a 'not supported' here lacks a passing disordered positive control"))


def ring_claim(r0, mf, kappa, p, ctl, note=""):
    """The frictionless ring row at one kappa (README: R6 at one height, the radius against the smoothed
    mean-field ring of these packs' own λ); the same rule at every kappa."""
    e0 = r0["est"]
    sl, ss = r0["sqrt_lambda"]
    # the radius window is centred on the positive control processed like the data: the mean-field ring of
    # the packs' λ smoothed over one grain diameter and binned on the same annuli peaks outside √λ h (by about
    # one smoothing width: 0.95 h against √λ h = 0.78 h at h = 4 d), so bare √λ h would reject an exact ring
    r_ref, r_ref_se = mf["peaks_over_h"], mf["peaks_over_h"] * ss / sl if sl else 0.0
    ring, against, r, rse = LC.rule_ring(e0["ring_index"], e0["r_peak"], r_ref, r_ref_se)
    return C.claim(
        f"§6.4 in 3D at kappa = {kappa:g}, h = {p['height']:g} d: a frictionless pack carries a point load on a floor ring r = √λ h",
        f"ring index of the mean radial floor profile over packs (mu = 0, h = {r0['h']:.2f} d)", e0["ring_index"].value,
        e0["ring_index"].sem, f"ring index + 3 sem < {RING} and r_peak/r_ring ± 2 sem inside 1 ± {WINDOW} (R6 of "
        "studies/light_cone, the radius against the smoothed mean-field ring r_ring)",
        "supported" if ring else ("not supported" if against else "inconclusive"),
        f"r_peak/r_ring = {C.fmt(r, rse)} (r_ring/h = {r_ref:.3g}, √λ = {C.fmt(sl, ss)} over the "
        f"{r0['lambda_packs']} of {r0['packs']} packs whose λ exists: " + ", ".join(f"{x:.3g}" for x in r0["lambda_each"])
        + "); FWHM/h "
        f"{C.fmt(e0['fwhm'].value, e0['fwhm'].sem)}; "
        f"Σ|p| per pack {C.fmt(*r0['abs_sum'])}; controls of the ring index: {ctl}{disordered_control(p)}{note}",
        packs=r0["packs"], source=SRC,
        rule="R6 of studies/light_cone at one height, the radius window centred on the smoothed mean-field ring; "
             "not supported if ring index - 3 sem > 0.75 or the r interval lies wholly outside the window")


R7_MIN_PACKS = 5   # README "Rule R7 here": fewer packs in a blind row -> inconclusive


#: a negative control blind_r7.json lacks for a row: the row then says so and is not decided
MISSING = {"outcome": "missing", "share": [float("nan")] * 2, "threshold": float("nan")}


def r7_claims(p) -> list:
    """The R7 rows of the blind set (README "Rule R7 here, on a blind set of packs"), from the committed
    ``results/blind_r7.json`` (blind_r7.py): one row per kappa; ``[]`` when the file is not there."""
    import json
    f = HERE / "results" / "blind_r7.json"
    if not f.exists():
        return []
    d = json.loads(f.read_text())
    pos = d["positive_control"]
    out = []
    for k, v in d["kappas"].items():
        neg = d["negative_control"].get(k, MISSING)
        name = (f"§6.4 in 3D at kappa = {float(k):g}, h = {p['height']:g} d, blind seeds: a frictionless pack carries "
                "a point load on a floor ring (rule R7, interior share)")
        rule = ("R7 of studies/light_cone at one height: ring (supported) if S + 3 sem < T, elastic (not supported) if "
                "S - 3 sem > T, else inconclusive; inconclusive with fewer than 5 packs or unless the positive control "
                "reads ring and the frictional negative control elastic")
        expected = ("S + 3 sem < T = ½ × the least elastic layer's interior share (axisymmetric FEM, ν 0.1-0.45, "
                    "stick/slip floor); ring interior ≤ 0 (mean-field ring §4.2)")
        if not v.get("packs"):
            out.append(C.claim(name, "interior share within r_ring/2", None, None, expected, "inconclusive",
                               "not decided: no blind pack at this kappa yet (blind_r7.py)", packs=0, source=SRC, rule=rule))
            continue
        word = {"ring": "supported", "elastic": "not supported"}.get(v["outcome"], "inconclusive")
        why = []
        if v["packs"] < R7_MIN_PACKS:
            why.append(f"{v['packs']} packs (< {R7_MIN_PACKS})")
        if pos["outcome"] != "ring":
            why.append(f"the positive control reads {pos['outcome']}")
        if neg["outcome"] != "elastic":
            why.append(f"the frictional negative control reads {neg['outcome']} (R7 did not separate it)")
        at = pos.get("at_edges", {}).get(f"{v['r_edge_over_h']:g}")
        note = ((f"not decided: {'; '.join(why)}; would read {word}; " if why else "")
                + f"seeds {', '.join(str(x) for x in v['seeds'])}; S out to {v['r_edge_over_h']:.3g} h "
                f"(r_ring/2 = {v['r_in_over_h']:.3g} h, √λ = {C.fmt(*v['sqrt_lambda'])}); T = {v['threshold']:.3g} "
                f"(elastic layers {min(v['elastic'].values()):.3g}-{max(v['elastic'].values()):.3g}, layer "
                f"{v['layer_height']:.3g} d high; Boussinesq {v['boussinesq']:.3g}; mean-field ring {v['meanfield_ring']:.3g}); "
                f"negative control (frictional, seeds 1-5): S = {C.fmt(*neg['share'])} against T = {neg['threshold']:.3g}: "
                f"{neg['outcome']}; positive control (192 sequential packs) at its own radius: {C.fmt(pos['value'], pos['sem'])} "
                f"against {pos['threshold']:.3g}: {pos['outcome']}"
                + (f"; at this interior edge it reads {C.fmt(at['value'], at['sem'])} against {at['threshold']:.3g}: "
                   f"{at['outcome']}" + (" (R7's power to find a disordered ring is not shown at this edge)"
                                          if at["outcome"] != "ring" else "") if at else "")
                + f"; ring index {C.fmt(*v['ring_index'])}; Σ|p| per pack {C.fmt(*v['abs_sum'])}")
        out.append(C.claim(name, f"interior share S of the mean radial floor profile over packs (mu = 0, h = {v['h']:.2f} d)",
                           v["share"][0], v["share"][1], expected, "inconclusive" if why else word, note,
                           packs=v["packs"], source=SRC, rule=rule))
    neg = d["negative_control"].get(f"{float(p['kappa']):g}", MISSING)
    for mu, v in d.get("frictional", {}).items():   # README addendum: the blind frictional set, R7's converse
        name = (f"§6.2/§6.4 in 3D, blind seeds: a frictional (mu={float(mu):g}) pack spreads the load elastically "
                "(rule R7's converse, interior share)")
        rule = ("R7's converse at one height: elastic (supported) if S - 3 sem > T, ring (not supported) if S + 3 sem < "
                "T, else inconclusive; inconclusive with fewer than 5 packs or unless the positive control reads ring "
                "and the first set's frictional packs elastic")
        expected = "S - 3 sem > T = ½ × the least elastic layer's interior share (axisymmetric FEM, ν 0.1-0.45)"
        if not v.get("packs"):
            out.append(C.claim(name, "interior share within r_ring/2", None, None, expected, "inconclusive",
                               "not decided: no blind frictional pack yet (blind_r7.py)", packs=0, source="paper §6.2, §6.4",
                               rule=rule))
            continue
        word = {"elastic": "supported", "ring": "not supported"}.get(v["outcome"], "inconclusive")
        why = ([f"{v['packs']} packs (< {R7_MIN_PACKS})"] if v["packs"] < R7_MIN_PACKS else []) \
            + ([f"the positive control reads {pos['outcome']}"] if pos["outcome"] != "ring" else []) \
            + ([f"the first set's frictional packs read {neg['outcome']}"] if neg["outcome"] != "elastic" else [])
        note = ((f"not decided: {'; '.join(why)}; would read {word}; " if why else "")
                + f"seeds {', '.join(str(x) for x in v['seeds'])}; S out to {v['r_edge_over_h']:.3g} h "
                f"(the window of the blind kappa = {float(p['kappa']):g} frictionless set, README amendment); T = {v['threshold']:.3g} (elastic layers "
                f"{min(v['elastic'].values()):.3g}-{max(v['elastic'].values()):.3g}, layer {v['layer_height']:.3g} d high; "
                f"Boussinesq {v['boussinesq']:.3g}); first set's frictional packs: S = {C.fmt(*neg['share'])}: "
                f"{neg['outcome']}"
                + (f"; the positive control at this interior edge: {C.fmt(at['value'], at['sem'])} against "
                   f"{at['threshold']:.3g}: {at['outcome']}" if (at := pos.get("at_edges", {}).get(f"{v['r_edge_over_h']:g}"))
                   else "")
                + f"; ring index {C.fmt(*v['ring_index'])}; Σ|p| per pack {C.fmt(*v['abs_sum'])}")
        out.append(C.claim(name, f"interior share S of the mean radial floor profile over packs (mu = {float(mu):g}, "
                           f"h = {v['h']:.2f} d)", v["share"][0], v["share"][1], expected,
                           "inconclusive" if why else word, note, packs=v["packs"], source="paper §6.2, §6.4", rule=rule))
    return out


def supersede_r6(rows, r7) -> list:
    """README: once the blind R7 row of a kappa has its packs, the first set's R6 row at that kappa is
    superseded by it (numbers kept)."""
    done = {r["claim"].split(",")[0] for r in r7 if (r.get("packs") or 0) >= R7_MIN_PACKS}
    for r in rows:
        if "floor ring r = √λ h" in r["claim"] and r["claim"].split(",")[0] in done:
            r["note"] = f"superseded by the blind R7 row at this kappa (README \"Rule R7 here\"); by R6 it read {r['verdict']}; " + r["note"]
            r["verdict"] = "superseded"
            r["superseded_by"] = "response_3d"
    return rows


def make_claims(res, checks, controls, p, stiff=None, stiff_ctl=None, same=(0, 0), rsame=(0, 0)):
    stiff, stiff_ctl = stiff or {}, stiff_ctl or {}
    rf = res[max(res)]
    mu_f = max(res)
    mf = controls["mean-field ring (§4.2), smoothed d, binned"]
    ctl = "; ".join(f"{k}: ring index {v['two_peak_index']:.3g}, r_peak/h {v['peaks_over_h']:.3g}" for k, v in controls.items())
    out = [ring_claim(res[0.0], mf, p["kappa"], p, ctl, ". The stiffness arm (kappa "
                      + ", ".join(f"{k:g}" for k in p.get("ladder_kappa", [])) + ", the same seeds continued) and the "
                      "light-cone study's 3D arm (kappa 1e5, 1e6, h up to 8 d) are the deeper tests")]
    for k, v in stiff.items():
        c = stiff_ctl[k]
        row = ring_claim(v, c, k, p, f"mean-field ring of these packs' λ, smoothed d, binned: ring index "
                         f"{c['two_peak_index']:.3g}, r_peak/h {c['peaks_over_h']:.3g}",
                         f". The same {v['packs']} seeds as kappa = {p['kappa']:g}, continued (README: the stiffness arm)")
        if v["packs"] < len(p["seeds"]):   # README: decided on every seed of the spec, not on the first to finish
            row["note"] = (f"kappa={k:g}: {v['packs']} of {len(p['seeds'])} packs: not decided (the rule needs every "
                           f"seed; the missing seeds' campaign jobs failed or are unfinished, their reasons on run.py's "
                           f"stderr and in the study README); would read {row['verdict']}; " + row["note"])
            row["verdict"] = "inconclusive"
        out.append(row)
    r7 = r7_claims(p) if p["size"] == "full" else []
    out = supersede_r6(out, r7) + r7
    ef = rf["est"]
    ri = ef["ring_index"].value
    rise = float(ef["ring_index"].sem) if np.isfinite(ef["ring_index"].sem) else 0.0
    out.append(C.claim(
        f"§6.2/§6.4 in 3D: a frictional (mu={mu_f:g}) pack spreads the load into one central peak (elastic)",
        f"ring index of the mean radial floor profile over packs (mu = {mu_f:g}, h = {rf['h']:.2f} d)", ri,
        ef["ring_index"].sem, f"one central peak: ring index - 3 sem > {RING} (the converse of R6)",
        "supported" if ri - 3 * rise > RING else ("not supported" if ri + 3 * rise < RING else "inconclusive"),
        f"FWHM/h {C.fmt(ef['fwhm'].value, ef['fwhm'].sem)} (Boussinesq half-space binned "
        f"{controls['Boussinesq half-space, binned']['fwhm_over_h']:.3g}, continuous {BOUSSINESQ_FWHM:.3f}: a surface "
        f"load on a half-space, reported, not a test); peak r/h {C.fmt(ef['r_peak'].value, ef['r_peak'].sem)}; Σ|p| per pack "
        f"{C.fmt(*rf['abs_sum'])}", packs=rf["packs"], source="paper §6.2, §6.4",
        rule="supported if ring index - 3 sem > 0.75, not supported if ring index + 3 sem < 0.75, else inconclusive"))
    if same[1]:
        out.append(C.claim(
            f"the stiffness arm shares the kappa = {p['kappa']:g} packs' history (each ladder's first stage is the direct pack)",
            "ladder stages bit-identical to the direct pack of their seed (positions and contact forces)", same[0],
            None, f"all {same[1]}", "supported" if same[0] == same[1] else "not supported", f"{same[0]} of {same[1]}",
            kind="verification"))
    if rsame[1]:
        out.append(C.claim(
            "a retried ladder (README amendment: a larger FIRE budget) repeats the stages its failed try kept",
            "retried ladders' earlier stages bit-identical to the failed job's kept stages (positions, pairs, normal forces)",
            rsame[0], None, f"all {rsame[1]}", "supported" if rsame[0] == rsame[1] else "not supported",
            f"{rsame[0]} of {rsame[1]}", kind="verification"))
    fs = max(v["sum_rule"] for v in list(res.values()) + list(stiff.values()))
    out.append(C.claim("sum rule: the floor receives exactly the applied force (every source, both frictions, every kappa)",
                       "max over sources |Σ p − 1|", fs, None, "< 1e-9 (the stiffness response is balanced to round-off)",
                       "supported" if fs < 1e-9 else "not supported", kind="verification"))
    if checks:
        worst = max(c["rel_L1"] for c in checks)
        out.append(C.claim(
            "the stiffness-matrix response is LAMMPS's linear response in 3D (fix addforce, ±ε re-settles)",
            "max over checked sources of Σ|Δp_stiff − Δp_LAMMPS| / Σ|Δp_LAMMPS|", worst, None, "≲ 1e-2",
            "supported" if worst < 1e-2 else ("partly" if worst < 0.1 else "not supported"),
            "; ".join(f"mu={c['mu']:g} source {c['source']} (h={c['h']:.2f}): rel {c['rel_L1']:.2g}, "
                      f"LAMMPS linearity {c['lammps_linearity']:.2g}, contacts changed {c['contacts_changed']}"
                      for c in checks), kind="verification"))
    return out


def sets(res, p, stiff):
    """Every measured set, labelled, in table order: both frictions at kappa, then the stiffness arm."""
    out = {f"mu={mu:g}" + (f", kappa={p['kappa']:g}" if stiff and mu == 0 else ""): v for mu, v in res.items()}
    out.update({f"mu=0, kappa={k:g}": v for k, v in (stiff or {}).items()})
    return out


def tables(res, checks, controls, lam0, stiff=None, stiff_ctl=None, same=(0, 0), p=None):
    hdr = ["set", "packs", "sources", "h (d)", "pile top / h", "Z", "√λ", "ring index", "peak r/h", "FWHM/h", "Σ|p|",
           "above frac.", "max |Σp−1|", "max residual (m g)", "pour s (Σ packs)"]
    body = []
    for name, v in sets(res, p, stiff).items():
        e = v["est"]
        body.append([name, v["packs"], v["sources"], f"{v['h']:.2f}", f"{v['top_over_h']:.2f}", f"{v['Z']:.2f}",
                     C.fmt(*v["sqrt_lambda"]) if np.isfinite(v["sqrt_lambda"][0]) else "–",
                     C.fmt(e["ring_index"].value, e["ring_index"].sem),
                     C.fmt(e["r_peak"].value, e["r_peak"].sem), C.fmt(e["fwhm"].value, e["fwhm"].sem),
                     C.fmt(*v["abs_sum"]), C.fmt(*v["above"]), f"{v['sum_rule']:.1e}", f"{v['residual']:.1e}",
                     f"{v['wall_s']:.0f}"])
    for name, m in controls.items():
        body.append([name, "", "", "", "", "", f"{math.sqrt(lam0):.3f}" if "ring" in name else "",
                     f"{m['two_peak_index']:.3g}", f"{m['peaks_over_h']:.3g}", f"{m['fwhm_over_h']:.3g}", "", "", "", "", ""])
    for k, m in (stiff_ctl or {}).items():
        body.append([f"mean-field ring of the kappa={k:g} packs' λ, smoothed d, binned", "", "", "", "", "",
                     C.fmt(*stiff[k]["sqrt_lambda"]), f"{m['two_peak_index']:.3g}", f"{m['peaks_over_h']:.3g}",
                     f"{m['fwhm_over_h']:.3g}", "", "", "", "", ""])
    out = "### Floor profiles (mean over packs; ± bootstrap over packs)\n\n" + C.md_table(hdr, body)
    out += ("\n\nRing index = mean load density in the first radial annulus (0.1 h) over its maximum. √λ: "
            "`response.meanfield_lambda` of each pack without rattlers, mean ± s.e. over packs. The two control rows are "
            "exact profiles on the same annuli: the mean-field ring of the frictionless packs' λ (§4.2, smoothed over one "
            "grain diameter; its interior is negative) and the Boussinesq half-space.")
    if stiff:
        out += (f" The stiffness arm's rows (kappa {', '.join(f'{k:g}' for k in stiff)}) are the same seeds continued "
                f"from kappa = {p['kappa']:g} (README); their pour seconds are each ladder's time up to that stage, summed "
                f"over packs; {same[0]} of {same[1]} ladders' kappa = {p['kappa']:g} stages are bit-identical to the direct packs.")
    fire = [[name, ", ".join(f"{sd}: " + " / ".join(str(i) for i in it) for sd, it in v["fire_each"])]
            for name, v in sets(res, p, stiff).items() if any(it and any(it) for _, it in v["fire_each"])]
    if fire:
        out += ("\n\n### FIRE iterations per pack (issue 12: what a frictionless 3D pack costs)\n\n"
                "Per seed, the FIRE iterations of each stage of its pour (`/metadata/stage_fire_iterations`: the first "
                "stage after the fall, then one per tenfold kappa).\n\n" + C.md_table(["set", "seed: iterations per stage"], fire))
    if checks:
        out += "\n\n### Stiffness response against LAMMPS fix addforce\n\n" + C.md_table(
            ["mu", "source", "h (d)", "rel. L1 difference", "Σ|p| stiffness", "Σ|p| LAMMPS", "LAMMPS linearity",
             "contacts changed", "seconds"],
            [[f"{c['mu']:g}", c["source"], f"{c['h']:.2f}", f"{c['rel_L1']:.2g}", f"{c['sum_abs_stiffness']:.3f}",
              f"{c['sum_abs_lammps']:.3f}", f"{c['lammps_linearity']:.2g}", c["contacts_changed"],
              f"{c['seconds']:.0f}"] for c in checks])
    return out


def figure(res, edges, pb, lam0, h0, p, stiff=None):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    rf = np.linspace(0, edges[-1], 400)
    c = 0.5 * (edges[1:] + edges[:-1])
    for name, v in sets(res, p, stiff).items():
        for ax, w in ((axes[0], np.ones_like(c)), (axes[1], 2 * np.pi * c)):
            ax.errorbar(c, w * v["mean"], yerr=w * v["sem"], fmt="o-", ms=2, lw=1, capsize=1,
                        label=f"{name} ({v['packs']} packs, ± s.e. over packs)")
    for ax, w in ((axes[0], np.ones_like(rf)), (axes[1], 2 * np.pi * rf)):
        ax.plot(rf, w * rs.boussinesq(rf), "k--", lw=1, label="Boussinesq half-space")
        if np.isfinite(lam0):
            ax.plot(rf, w * MF.floor_profile_3d(lam0, 1.0, rf, 1.0 / h0), ":", color="tab:gray", lw=1,
                    label=f"mean-field ring (kappa {p['kappa']:g} packs' λ), smoothed d")
            ax.axvline(np.sqrt(lam0), color="tab:gray", lw=0.8, ls="-.", label="r = √λ h")
        ax.axhline(0, color="0.7", lw=0.5)
        ax.set_xlabel("r / h")
    axes[0].set_ylabel("floor load density  p h² / F")
    axes[1].set_ylabel("load per unit r/h:  2π (r/h) p h² / F")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"3D floor response, {p['grains']} spheres, width {p['width']:g} d, kappa {p['kappa']:g}"
                 + (f" (frictionless also {', '.join(f'{k:g}' for k in stiff)})" if stiff else "") + ", "
                 f"h ≈ {h0:.1f} d (stiffness-matrix response)", fontsize=9)
    fig.tight_layout()
    return C.savefig(fig, HERE, "profiles_3d.png")


if __name__ == "__main__":
    main()
