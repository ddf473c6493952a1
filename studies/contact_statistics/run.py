"""Friction and contact statistics (paper §6.2): Z, excess, sliding, φ and P(f) against μ, 2D and 3D.

``python studies/contact_statistics/run.py [--quick]``. See README.md.
"""

import math
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import claims as C  # noqa: E402

import matplotlib  # noqa: E402
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from nullstress import contacts as CT  # noqa: E402
from nullstress import response as RS  # noqa: E402

RESPONSE_MU = (0.0, 0.001)

X_EDGES = np.linspace(0.0, 5.0, 26)  # common P(f/<f>) bins, so seeds pool and frictions compare


mean_sem = C.mean_sem  # over seeds (nullstress.stats), error None for one seed


def packs(q, p):
    """``[(state point, network)]``: the pours of one dimension, through a nullstress campaign (``pack``)."""
    params = {"dim": q["dim"], "grains": q["grains"], "width": q["width"], "stiffness": q["stiffness"],
              "friction": list(q.get("frictions", p["frictions"])), "seed": list(q["seeds"])}
    return C.campaign_packs(HERE, f"contacts_{q['dim']}d_{p['size']}", params, timeout=int(q.get("timeout", 900)))


def measure(q, p):
    """Per-pack statistics and, per μ, the seed averages and the pooled depth-normalised P(f/<f>)."""
    per, nets = {}, {}
    cost = 0.0
    for sp, net in packs(q, p):
        cost += float(net.metadata.get("wall_time_s", 0.0))
        nets.setdefault(float(sp["friction"]), []).append(net)
        st = CT.contact_statistics(net, margin=q["margin"])
        z = net.coordination()[net.bulk_mask(q["margin"])]
        # grain-to-grain scatter of Z inside one pack: the error of Z_bulk when there is a single seed
        st["Z_bulk_sem_pack"] = float(z.std(ddof=1) / np.sqrt(len(z))) if len(z) > 1 else float("nan")
        loc = CT.depth_normalised_forces(net, margin=q["margin"])
        per.setdefault(float(sp["friction"]), []).append((sp["seed"], st, loc))
    rows, agg = [], {}
    d = q["dim"]
    for mu in sorted(per):
        items = per[mu]
        a = {k: mean_sem([st[k] for _, st, _ in items]) for k in
             ("Z_bulk", "excess_per_grain", "sliding_fraction", "near_coulomb_fraction", "packing_fraction",
              "bulk_grains")}
        if a["Z_bulk"][1] is None:
            a["Z_bulk"] = (a["Z_bulk"][0], items[0][1]["Z_bulk_sem_pack"])
        forces = np.concatenate([loc for _, _, loc in items])
        # §6.2 pooled over seeds: one histogram on common bins, tail rate by maximum likelihood
        fd = CT.force_distribution(forces, tail_from=p["tail_from"]) if len(forces) else None
        hist = np.histogram(forces, X_EDGES)[0] / max(len(forces), 1) / np.diff(X_EDGES)
        if mu in RESPONSE_MU and "response" in p:
            # stiffness-matrix response (stuck contacts) at h: mean over sources of Σ|p|, per pack
            r = p["response"]
            # sources at least min(5 d, width/4) from the side walls (the 3D quick box is 6 d wide)
            a["abs_p"] = C.mean_sem([float(np.mean([x.floor_abs_sum for x in RS.stiffness_responses(
                n, RS.choose_sources(n, r["sources"], height=r["height"], seed=0,
                                     margin=min(5.0, 0.25 * q["width"])))])) for n in nets[mu]])
        a.update({"tail_rate": fd["tail_rate"] if fd else np.nan, "tail_rate_err": fd["tail_rate_err"] if fd else np.nan,
                  "n_forces": len(forces), "P": hist, "seeds": len(items),
                  # frictional counting (§6.2): d force components per contact, d(d+1)/2 equations per grain
                  "Z_frictional_excess": (a["Z_bulk"][0] - (d + 1), a["Z_bulk"][1])})
        agg[mu] = a
        rows.append([f"{d}D", f"{mu:g}", len(items), C.fmt(*a["Z_bulk"]), C.fmt(*a["Z_frictional_excess"]),
                     C.fmt(*a["excess_per_grain"]), C.fmt(*a["sliding_fraction"]),
                     C.fmt(*a["near_coulomb_fraction"]), C.fmt(*a["packing_fraction"]),
                     C.fmt(a["tail_rate"], a["tail_rate_err"]), f"{a['bulk_grains'][0]:.0f}"])
    return agg, rows, cost


# ------------------------------------------------------------------ why so few contacts slide (item 3)
def settle_history(h, mu, xgammat=None):
    """Re-pour one pack in process and follow the sliding contacts through the settle phases.

    The engine's settle loop calls back after every chunk; the callback extracts the contact network
    (read only) and records the fraction of loaded grain-grain contacts with ``|t| >= 0.99 μ f``. The
    contacts still sliding at the last chunk where that fraction was >= 1 % are then followed to the
    final static state: do they stop sliding because their normal force grew (reloading under the weight
    that keeps arriving) or because their tangential force fell (elastic unloading of the spring)?
    ``xgammat`` overrides the pour's tangential damping ratio (params.lmp ``xgammat``; 0: no tangential
    damping) to test whether damping, not the Coulomb law, leaves the contacts below the cone.
    """
    from nullstress import engine
    from nullstress.packing import pour as P

    pp = P.PourParams(dim=h["dim"], grains=h["grains"], width=h["width"], stiffness=h["stiffness"],
                      friction=mu, seed=h["seed"]).validated()
    lv = {**P.lammps_variables(pp), "python_driver": 1}
    if xgammat is not None:
        lv["xgammat"] = float(xgammat)
    rec, snaps = [], {}

    def state(net):
        n = net.n_grains
        key = net.pairs[:, 0].astype(np.int64) * n + net.pairs[:, 1]
        f = net.normal_forces
        t = np.linalg.norm(net.tangential_forces, axis=1)
        return key, f, t

    with tempfile.TemporaryDirectory() as tmp, engine.Simulation(log=Path(tmp) / "log.lammps") as sim:
        sim.run_file(engine.INPUTS / "pack_setup.lmp", lv, stage="setup")

        def progress(step, phase, ke, fm):
            key, f, t = state(sim.extract())
            load = f > 0
            slide = load & (t >= 0.99 * mu * f)
            rec.append((step, phase, ke, slide.sum() / max(load.sum(), 1)))
            snaps[step] = (key[slide], f[slide], t[slide])

        sim.settle(progress=progress)
        key, f, t = state(sim.extract())
    rec = np.array(rec)
    out = {"mu": mu, "xgammat": 1.0 if xgammat is None else float(xgammat), "steps": int(rec[-1, 0])}
    for ph, name in ((1, "fall"), (2, "viscous"), (3, "static")):
        r = rec[rec[:, 1] == ph]
        out[f"end_{name}"] = float(r[-1, 3]) if len(r) else float("nan")
        out[f"steps_{name}"] = int(r[-1, 0]) if len(r) else -1
    out["max_fall"] = float(rec[rec[:, 1] == 1, 3].max())
    # §6.2 describes slipping while the pack forms: the sliding fraction averaged over the chunks of the
    # fall phase in which grains are still arriving and moving (kinetic energy above 1e-3 of its maximum)
    fall = rec[rec[:, 1] == 1]
    moving = fall[fall[:, 2] > 1e-3 * fall[:, 2].max()] if len(fall) else fall
    out["mean_fall"] = float(moving[:, 3].mean()) if len(moving) else float("nan")
    hi = np.nonzero(rec[:, 3] >= 0.01)[0]
    out["last_sliding_step"] = int(rec[hi[-1], 0]) if len(hi) else -1
    out["last_sliding_phase"] = int(rec[hi[-1], 1]) if len(hi) else -1
    if len(hi):
        k0, f0, t0 = snaps[int(rec[hi[-1], 0])]
        idx = {k: i for i, k in enumerate(key)}
        m = np.array([idx.get(k, -1) for k in k0])
        kept = m >= 0
        out["followed"] = int(len(k0))
        out["still_touching"] = float(kept.mean())
        fe, te = f[m[kept]], t[m[kept]]
        out["median_f_ratio"] = float(np.median(fe / f0[kept]))
        out["median_t_ratio"] = float(np.median(te / t0[kept]))
        out["median_mobilisation"] = float(np.median(te / (mu * fe)))
    return out


def figure(series):
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    for key, mk in (("d2", "o"), ("d3", "s")):
        agg, d = series[key]
        mus = np.array(sorted(agg))
        for axis, name, lab in ((ax[0, 0], "Z_bulk", "Z (bulk)"), (ax[0, 1], "excess_per_grain",
                                                                    "(N_c + N_w - dM)/M"),
                                (ax[1, 0], "sliding_fraction", "sliding fraction |t| ≥ 0.99 μ f")):
            v = np.array([agg[m][name][0] for m in mus])
            e = np.array([agg[m][name][1] or 0.0 for m in mus])
            axis.errorbar(mus, v, e, fmt=mk + "-", label=f"{d}D", capsize=3)
            axis.set_ylabel(lab)
        ax[0, 0].axhline(2 * d, ls="--", c="C0" if d == 2 else "C1", lw=0.8)
        ax[0, 0].axhline(d + 1, ls=":", c="C0" if d == 2 else "C1", lw=0.8)
        sty = "-" if d == 2 else "--"
        for i, mu in enumerate(mus):
            P = agg[mu]["P"]
            c = X_EDGES[:-1] + 0.5 * np.diff(X_EDGES)
            ok = P > 0
            ax[1, 1].semilogy(c[ok], P[ok], sty, color=plt.cm.viridis(i / max(len(mus) - 1, 1)),
                              label=f"{d}D μ={mu:g} (β={agg[mu]['tail_rate']:.2f})")
    for a in (ax[0, 0], ax[0, 1], ax[1, 0]):
        a.set_xscale("symlog", linthresh=1e-3)
        a.set_xlim(-3e-4, 1.5)
        a.set_xlabel("μ")
        a.legend(fontsize=7)
    ax[0, 0].set_title("dashed: 2d (frictionless isostatic), dotted: d+1 (frictional)", fontsize=8)
    ax[0, 1].axhline(0, c="k", lw=0.8)
    ax[1, 1].set_xlabel("f / <f>(depth)")
    ax[1, 1].set_ylabel("P(f/<f>)")
    ax[1, 1].legend(fontsize=5, ncol=2)
    return fig


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    series, rows = {}, []
    cost = {}
    for key in ("d2", "d3"):
        agg, r, cost[key] = measure(p[key], p)
        series[key] = (agg, p[key]["dim"])
        rows += r
    h = p["history"]
    # the settle histories are independent in-process re-pours: two at a time, each in its own process
    # (one LAMMPS instance per process; `spawn`, so no LAMMPS state is inherited)
    tasks = [({**h, "seed": seed}, mu, None) for seed in h["seeds"] for mu in h["frictions"]]
    if h.get("xgammat_control", True):
        tasks.append(({**h, "seed": h["seeds"][0]}, max(h["frictions"]), 0.0))
    t1 = time.time()
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        hist = [{**r, "seed": t[0]["seed"]} for t, r in
                zip(tasks, pool.map(settle_history, *zip(*tasks)))]
    cost["history_wall"] = time.time() - t1
    # what the pours cost (each pack's /metadata wall_time_s, summed): a rerun on a finished campaign
    # redoes only the analysis and the settle histories
    p = {**p, "pour_core_seconds": {k: round(v, 1) for k, v in cost.items()}}

    claims = []
    for key, lab in (("d2", "2D"), ("d3", "3D")):
        agg, d = series[key]
        npk = agg[0.0]["seeds"]
        z0, e0 = agg[0.0]["Z_bulk"]
        z1, e1 = agg[0.001]["Z_bulk"]
        err = math.hypot(e0, e1) if e0 is not None and e1 is not None else None
        diff = z1 - z0
        tol = 0.1 * (d - 1)
        vz = C.window_verdict(diff, err, -tol, tol)
        parts = [f"Z: {vz}"]
        verdict = vz
        if "abs_p" in agg[0.0] and "abs_p" in agg[0.001]:
            (a0, s0), (a1, s1) = agg[0.0]["abs_p"], agg[0.001]["abs_p"]
            ratio = a1 / a0
            rerr = ratio * math.hypot((s0 or np.nan) / a0, (s1 or np.nan) / a1)
            vr = C.window_verdict(ratio, rerr, 0.8, 1.25)
            parts.append(f"response Σ|p|(0.001)/Σ|p|(0) = {C.fmt(ratio, rerr)}: {vr}")
            verdict = ("supported" if vz == vr == "supported" else "not supported"
                       if "not supported" in (vz, vr) else "inconclusive")
        claims.append(C.claim(
            f"§6.2: as μ → 0 the pack becomes indistinguishable from a frictionless one ({lab})",
            f"Z_bulk(μ=0.001) − Z_bulk(μ=0) over packs ({lab}), and the stiffness response", diff, err,
            f"|ΔZ| ≤ {tol:g} (a tenth of the gap 2d − (d+1)) and Σ|p| ratio in [0.8, 1.25]", verdict,
            "; ".join(parts) + ". Z_bulk over μ = " + ", ".join(f"{m:g}: {agg[m]['Z_bulk'][0]:.3f}" for m in sorted(agg))
            + ". The stiffness response treats frictional contacts as stuck (k_t independent of μ), so at any "
              "μ > 0 it is the stuck-elastic one by construction: the finite LAMMPS push of response_friction "
              "tests the response with sliding",
            packs=npk, source="paper §6.2",
            rule="window_verdict on ΔZ (|ΔZ| ≤ 0.1 (d−1)) and on the Σ|p| ratio ([0.8, 1.25]); supported only if both are"))
    for key, lab in (("d2", "2D"), ("d3", "3D")):
        agg, d = series[key]
        v, e = agg[0.5]["Z_frictional_excess"]
        claims.append(C.claim(f"§6.2: a frictional pack keeps redundant constraints, i.e. is hyperstatic (elastic) ({lab})",
                              f"Z_bulk - (d+1) at μ = 0.5 ({lab}; d+1 is the frictional isostatic Z)", v, e, "> 0",
                              C.window_verdict(v, e, lo=0.0),
                              f"normal-force count excess at μ = 0.5: {agg[0.5]['excess_per_grain'][0]:+.3f} (< 0: "
                              "the normal forces alone are underdetermined, the tangential forces hold the pack); "
                              + (f"Z - (d+1) at μ = 1: {agg[1.0]['Z_frictional_excess'][0]:.3f}" if 1.0 in agg else ""),
                              packs=agg[0.5]["seeds"], source="paper §6.2", rule="window_verdict(lo=0)"))
    # §6.2 on slipping: judged during formation (the fall), where the paper's argument applies
    by_mu = {}
    for r in hist:
        if r["xgammat"] == 1.0:
            by_mu.setdefault(r["mu"], []).append(r["mean_fall"])
    agg2, _ = series["d2"]
    mus = sorted(by_mu)
    mu_hi, mu_lo = max(mus), min(mus)
    v, e = C.mean_sem(by_mu[mu_hi])
    claims.append(C.claim(f"§6.2: μ of order unity prevents slipping of a substantial fraction of the contacts (2D, μ = {mu_hi:g})",
                          f"sliding fraction |t| ≥ 0.99 μ f during formation (mean over the moving chunks of the fall), μ = {mu_hi:g}",
                          v, e, "≤ 0.5 (at least half the loaded contacts do not slip)", C.window_verdict(v, e, hi=0.5),
                          "during formation by μ: " + ", ".join(f"{m:g}: {C.fmt(*C.mean_sem(by_mu[m]))}" for m in mus)
                          + "; in the final static packs: " + ", ".join(
                              f"{m:g}: {agg2[m]['sliding_fraction'][0]:.3f}" for m in sorted(agg2))
                          + " (sliding stops while the pack comes to rest: see the settle-history table)",
                          packs=len(by_mu[mu_hi]), source="paper §6.2",
                          rule="window_verdict(hi=0.5): a substantial fraction is at least half"))
    v, e = C.mean_sem(by_mu[mu_lo])
    claims.append(C.claim(f"§6.2: if μ were very small, virtually all contacts would slip (2D, μ = {mu_lo:g})",
                          f"sliding fraction during formation (mean over the moving chunks of the fall), μ = {mu_lo:g}",
                          v, e, "≥ 0.5 (a majority; 'virtually all' cannot mean less)", C.window_verdict(v, e, lo=0.5),
                          "the final static packs keep almost no contact on the Coulomb cone at any μ",
                          packs=len(by_mu[mu_lo]), source="paper §6.2", rule="window_verdict(lo=0.5)"))

    fig = figure(series)
    figs = [C.savefig(fig, HERE, "contact_statistics.png")]
    sec = (f"Pours: 2D {cost['d2']:.0f}, 3D {cost['d3']:.0f} core-seconds of LAMMPS (the sum of each pack's "
           f"`/metadata/wall_time_s`); settle histories {cost['history_wall']:.0f} s wall, two at a time.\n\n")
    sec += "### Contact statistics against friction (mean ± s.e.m. over seeds; P(f) pooled)\n\n" + C.md_table(
        ["dim", "μ", "seeds", "Z_bulk", "Z_bulk - (d+1)", "(N_c+N_w-dM)/M", "sliding", "|t| ≥ 0.9 μ f",
         "φ (bulk)", "tail rate β of P(f/<f>) ∝ e^{-β x}", "bulk grains"], rows)
    hrows = [[r["seed"], f"{r['mu']:g}", f"{r['xgammat']:g}", f"{r['mean_fall']:.3f}", f"{r['max_fall']:.3f}", f"{r['end_fall']:.4f}",
              f"{r['end_viscous']:.4f}", f"{r['end_static']:.4f}",
              f"{r['last_sliding_step']} (phase {r['last_sliding_phase']})", f"{r['steps_fall']}",
              f"{r.get('followed', 0)}", f"{r.get('still_touching', np.nan):.2f}",
              f"{r.get('median_f_ratio', np.nan):.3g}", f"{r.get('median_t_ratio', np.nan):.3g}",
              f"{r.get('median_mobilisation', np.nan):.3g}"] for r in hist]
    sec += (f"\n\n### Sliding fraction through the settle ({h['dim']}D, {h['grains']} grains)\n\n"
            + C.md_table(["seed", "μ", "xgammat", "mean while moving (fall)", "max in fall", "end of fall", "end of viscous", "end (static)",
                          "last chunk ≥ 1 %", "fall ends at", "followed", "still touching", "median f_end/f",
                          "median |t|_end/|t|", "median |t|/(μ f) at end"], hrows))
    C.write_results(HERE, "contact_statistics", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "contact_statistics", "claims": claims}]))
    print(sec)


if __name__ == "__main__":
    main()
