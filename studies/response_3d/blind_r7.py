"""Rule R7 on a blind set of 3D frictionless packs (README "Rule R7 here, on a blind set of packs").

``python studies/response_3d/blind_r7.py [--cached]``. Pours ``[full.blind]``'s seeds as the stiffness arm's
ladder (FIRE at kappa = 1e4, continued to 1e5; resumable campaign ``mu0_ladder_blind``, a stage stopped at
its FIRE budget retried once as run.py retries it), the same ladders continued to ``extend_kappa`` (README
addendum "a blind kappa = 1e6 row"; campaign ``mu0_ladder_blind_1e6``, each job starting from its seed's
packs of ``mu0_ladder_blind`` placed as its stage files, :func:`place_stages`) and the frictional seeds of
``friction`` (README addendum; campaign ``mu0.5_blind``, damped dynamics as run.py), analyses every pack as run.py does (``sources``
stiffness responses at h = ``height``, the radial annuli), and applies R7 (``lightcone.r7_height``) per kappa,
with its controls: the positive one from ``results/sequential_control.json`` (committed), the negative one
the first set's frictional packs (seeds 1-5, read from their campaign, poured by run.py). R7 on the first
set's frictionless packs (seeds 1-5, seen before R7 was written) is reported as a post hoc description.
Writes ``results/blind_r7.{json,md}``; run.py turns them into the R7 claim rows.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as R  # noqa: E402

LC, C, rs = R.LC, R.C, R.rs
RESULT = HERE / "results" / "blind_r7.json"


def blind_params(p) -> dict:
    """The blind set's parameters: ``[full]`` with ``[full.blind]``'s seeds and ladder, size ``blind``."""
    if "blind" not in p:
        raise SystemExit("blind_r7.py: error: spec.toml [full] has no blind table; add [full.blind] (seeds, ladder_kappa)")
    q = {k: v for k, v in p.items() if k != "blind"}
    q.update(p["blind"])
    q["size"] = "blind"
    return q


def extended_params(q) -> dict:
    """The blind ladders continued to ``extend_kappa`` (README addendum "a blind kappa = 1e6 row"): the same
    parameters, the ladder to the stiffest kappa, size ``blind_<kappa>`` (campaign ``mu0_ladder_blind_1e6``)."""
    ks = sorted(float(k) for k in q["ladder_kappa"]) + sorted(float(k) for k in q["extend_kappa"])
    return {**q, "ladder_kappa": ks, "size": f"blind_{ks[-1]:.0e}".replace("+0", "").replace("+", "")}


def place_stages(new_jobs, old_jobs) -> list:
    """Put each seed's finished packs of ``old_jobs`` (the blind ladder to 1e5: its 1e4 stage file and its final
    pack; or a failed continued job: the stage files it kept) into the job of the same seed of ``new_jobs``
    (the continued ladder, or its retry) as that job's finished stage files, which ``pack --resume`` continues
    from (it checks each is a stage of this pour). Only into a job that has no stage file and no pack yet; each
    copy is written whole (a temporary name, then a rename). Returns the seeds placed."""
    import os
    import shutil
    from nullstress.cli.pack import stage_file
    from nullstress.io import read_network
    old = {int(sp["seed"]): sorted(path.glob("pack.kappa*.h5")) + [f for f in [path / "pack.h5"] if f.exists()]
           for sp, path, _ in old_jobs}
    placed = []
    for sp, path, _ in new_jobs:
        files = old.get(int(sp["seed"]))
        if not files or (path / "pack.h5").exists() or any(path.glob("pack.kappa*.h5")):
            continue
        for f in files:
            dst = stage_file(path / "pack", float(read_network(f).metadata["stiffness"]))
            tmp = dst.with_name(dst.name + ".tmp")
            shutil.copyfile(f, tmp)
            os.replace(tmp, dst)
        placed.append(int(sp["seed"]))
    return placed


def r7_of(nets, p, edges, centres, window=None, per=None):
    """R7 at h = ``height`` on ``nets`` (each analysed as run.py's :func:`run.analyse_pack`, or ``per`` already
    analysed): JSON-ready. ``window``: another set's result whose λ (interior radius) and layer height are used
    (README amendment: a frictional set has no λ)."""
    per = per if per is not None else [R.analyse_pack(n, p, edges) for n in nets]
    a = R.arm(per, centres, p["n_boot"])
    H, rad = a["top_over_h"] * a["h"], float(p["width"]) / 2
    lam = a["sqrt_lambda"][0] ** 2
    if window is not None:
        lam, H = window["sqrt_lambda"][0] ** 2, window["layer_height"]
    e = LC.r7_height(np.array([d["profile"] for d in per]), edges, lam, a["h"], H, rad, p["n_boot"])
    return {"seeds": [d["seed"] for d in per], "packs": len(per), "h": a["h"], "sqrt_lambda": list(a["sqrt_lambda"]),
            "lambda_each": a["lambda_each"], "layer_height": float(H), "layer_radius": rad,
            "r_in_over_h": e["r_in"], "r_edge_over_h": e["r_edge"], "share": [float(e["share"].value), float(e["share"].sem)],
            "threshold": e["threshold"], "elastic": e["elastic"], "meanfield_ring": e["meanfield"],
            "boussinesq": e["boussinesq"], "outcome": e["outcome"],
            "ring_index": [float(a["est"]["ring_index"].value), float(a["est"]["ring_index"].sem)],
            "abs_sum": list(map(float, a["abs_sum"])), "sum_rule": float(a["sum_rule"]),
            "residual": float(a["residual"]), "fire_iterations": [list(x) for x in a["fire_each"]],
            "mean_profile": a["mean"].tolist(), "sem_profile": [float(x) for x in a["sem"]],
            "window_of": None if window is None else window.get("name")}


def main():
    args = C.options(__doc__)
    if args.quick:
        raise SystemExit("blind_r7.py: error: the blind set is full size only; drop --quick")
    t0 = time.time()
    p = C.load_spec(HERE, False)
    q = blind_params(p)
    q["cached"] = bool(args.cached)
    edges = np.linspace(0.0, p["x_max"], int(round(p["x_max"] / p["bin"])) + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    lad, failed, jobs = R.ladder_packs(q)
    rjobs = R.retry_jobs(q, failed)
    out = {"seeds": q["seeds"], "kappas": {}, "failed_first_try": failed}

    def decide(k, nets):   # R7 on one blind frictionless set, at its own window
        R.log(f"blind kappa={k:g}: {len(nets)} packs ({time.time() - t0:.0f} s)")
        out["kappas"][f"{k:g}"] = {**r7_of(nets, q, edges, centres), "name": f"the blind kappa = {k:g} set"} if nets else {"packs": 0}
    for k in [float(q["kappa"])] + sorted(float(x) for x in q["ladder_kappa"]):
        decide(k, lad.get(k, []))
    if q.get("extend_kappa"):   # README addendum: the blind ladders continued from their 1e5 packs
        qx = extended_params(q)
        placed = place_stages(R.ladder_jobs(qx), jobs) if not q["cached"] else []
        R.log(f"blind ladders continued to {qx['ladder_kappa'][-1]:g}: stage files placed now for seeds "
              f"{placed or 'none'} ({time.time() - t0:.0f} s)")
        ladx, failx, jobsx = R.ladder_packs(qx, before_retry=None if q["cached"] else place_stages)
        # the continued ladders' earlier stages are the blind packs of the rows above (placed copies, or a pour
        # of the same deterministic ladder): bit for bit, per kappa
        out["extended_stages_identical"] = {f"{k:g}": R.identical_stage(lad.get(k, []), ladx.get(k, []))
                                            for k in sorted(lad)}
        rjobsx = R.retry_jobs(qx, failx)
        out["failed_first_try_extended"] = failx
        out["extended_failures"] = {str(sp["seed"]): C.job_failure(doc) for sp, _, doc in jobsx if int(sp["seed"]) in failx}
        out["extended_pour_seconds"] = C.jobs_seconds(jobsx) + C.jobs_seconds(rjobsx)
        # the first tries that stopped at their FIRE budget cost time too (job.doc failures, not in the above)
        out["extended_failed_seconds"] = float(sum(doc.get("failures", {}).get("pack", {}).get("seconds", 0.0)
                                                   for _, _, doc in jobsx + rjobsx))
        for k in sorted(float(x) for x in q["extend_kappa"]):
            decide(k, ladx.get(k, []))
    w4 = out["kappas"].get(f"{float(q['kappa']):g}", {})   # the blind frictionless kappa = 1e4 set: the frictional window
    # the blind frictional set (README addendum): the first set's pour, the blind seeds
    for mu in q.get("friction", []):
        if float(mu) > 0:
            nets = R.packs(q, float(mu))
            R.log(f"blind mu={float(mu):g}: {len(nets)} packs ({time.time() - t0:.0f} s)")
            out.setdefault("frictional", {})[f"{float(mu):g}"] = (r7_of(nets, q, edges, centres, window=w4)
                                                                 if nets and w4.get("packs") else {"packs": len(nets)})
    first = {**p, "cached": True}
    fr = R.packs(first, 0.5)
    per_fr = [R.analyse_pack(n, first, edges) for n in fr]
    # the negative control at each blind frictionless row's own window (README amendment)
    out["negative_control"] = {k: {**r7_of(fr, first, edges, centres, window=w, per=per_fr),
                                   "what": "frictional packs mu = 0.5, seeds 1-5 (run.py's first set)"}
                               for k, w in out["kappas"].items() if w.get("packs")}
    seen = {f"{float(p['kappa']):g}": R.packs(first, 0.0)}
    lad1, _, _ = R.ladder_packs(first)
    for k, nets in lad1.items():
        if float(k) != float(p["kappa"]):
            seen[f"{float(k):g}"] = nets
    out["post_hoc_first_set"] = {k: r7_of(v, first, edges, centres) for k, v in seen.items() if v}
    sc = json.loads((HERE / "results" / "sequential_control.json").read_text())
    out["positive_control"] = sc["R7"]
    out["pour_seconds"] = C.jobs_seconds(jobs) + C.jobs_seconds(rjobs) + sum(
        C.campaign_seconds(HERE, f"mu{float(mu):g}_blind", R.packs_parameters(q, float(mu)), timeout=int(q["pack_timeout"]))
        for mu in q.get("friction", []) if float(mu) > 0)
    out["seconds"] = round(time.time() - t0, 1)
    out["figure"] = figure(out, edges, centres)
    C.atomic_text(RESULT, json.dumps(out, indent=1) + "\n")
    C.atomic_text(RESULT.with_suffix(".md"), markdown(out))
    print(markdown(out))


def figure(out, edges, centres) -> str:
    """The blind sets' mean radial profiles (± s.e. over packs) against the elastic layer and the smoothed
    mean-field ring of each set's λ, with R7's interior edge: ``results/blind_r7.png``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from nullstress import elastic as EL
    sets = [(f"frictionless kappa = {k}", d) for k, d in out["kappas"].items() if d.get("packs")]
    sets += [(f"frictional mu = {k}", d) for k, d in out.get("frictional", {}).items() if d.get("packs")]
    fig, axes = plt.subplots(1, len(sets), figsize=(4.2 * len(sets), 3.4), squeeze=False, sharey=True)
    for ax, (name, d) in zip(axes[0], sets):
        m, se = np.array(d["mean_profile"]), np.array(d["sem_profile"])
        ax.fill_between(centres, m - se, m + se, color="C0", alpha=0.3, lw=0)
        ax.plot(centres, m, "o-", ms=3, color="C0", label=f"{d['packs']} blind packs, mean ± s.e.")
        if np.isfinite(d["sqrt_lambda"][0]):
            ax.plot(centres, LC.ring_reference(d["sqrt_lambda"][0] ** 2, d["h"], edges)[0], "--", color="C1",
                    label="mean-field ring (§4.2), smoothed d")
        for nu, ls in ((0.1, ":"), (0.45, "-.")):
            lay = EL.axisymmetric_layer_response(d["layer_height"], d["h"], d["layer_radius"], poisson=nu, cell=0.5)
            e = edges[edges * d["h"] <= d["layer_radius"]]           # the layer ends at r = W/2
            ax.plot(0.5 * (e[1:] + e[:-1]), lay.floor_profile(e), ls, color="k", lw=1,
                    label=f"elastic layer ν = {nu:g} (stick)")
        ax.axvline(d["r_edge_over_h"], color="0.5", lw=0.8)
        ax.axhline(0, color="0.8", lw=0.5)
        ax.set_title(f"{name}: R7 {d['outcome']}", fontsize=9)
        ax.set_xlabel("r / h")
    axes[0][0].set_ylabel("p h² / F (annulus mean)")
    axes[0][0].legend(fontsize=6)
    return C.savefig(fig, HERE, "blind_r7.png")


def _row(name, d):
    sl = C.fmt(*d["sqrt_lambda"]) if np.isfinite(d["sqrt_lambda"][0]) else f"n/a (the window of {d.get('window_of') or 'another set'})"
    return [name, d["packs"], f"{d['h']:.2f}", sl, f"{d['r_edge_over_h']:.3g}",
            C.fmt(*d["share"]), f"{d['threshold']:.3g}", f"{min(d['elastic'].values()):.3g}-{max(d['elastic'].values()):.3g}",
            f"{d['meanfield_ring']:.3g}", f"**{d['outcome']}**"]


def markdown(out) -> str:
    rows = [_row(f"blind, kappa = {k}", d) for k, d in out["kappas"].items() if d.get("packs")]
    rows += [_row(f"blind, frictional mu = {k}", d) for k, d in out.get("frictional", {}).items() if d.get("packs")]
    rows += [_row(f"negative control: frictional, seeds 1-5, at the kappa = {k} row's window", d)
             for k, d in out["negative_control"].items()]
    rows += [_row(f"post hoc: first set, kappa = {k} (seen)", d)
             for k, d in sorted(out["post_hoc_first_set"].items(), key=lambda t: float(t[0]))]
    pc = out["positive_control"]
    return ("# Rule R7 on the blind set (README \"Rule R7 here, on a blind set of packs\")\n\n"
            + C.md_table(["set", "packs", "h (d)", "√λ", "interior out to (h)", "interior share S", "T",
                          "elastic layers' shares", "mean-field ring's", "R7 at h"], rows)
            + f"\n\nPositive control (192 sequential packs, `sequential_control.json`): S = {C.fmt(pc['value'], pc['sem'])} "
            f"out to {pc['r_edge_over_h']:.3g} h against T = {pc['threshold']:.3g}: **{pc['outcome']}**; out to "
            + "; ".join(f"{k} h {C.fmt(v['value'], v['sem'])} against {v['threshold']:.3g}: {v['outcome']}"
                        for k, v in pc["at_edges"].items())
            + ".\n\nS: the signed share of the push on the annuli within half the smoothed mean-field ring's radius "
            "(bootstrap over packs); T: half the least concentrated elastic layer's share (axisymmetric FEM, ν 0.1-0.45, "
            "bonded and frictionless floor, the set's pile height, radius W/2). Blind seeds whose first try stopped: "
            f"{out['failed_first_try'] or 'none'}. Pours {out['pour_seconds']:.0f} s (campaign records); "
            + (f"the ladders continued from 1e5 (README addendum, campaign mu0_ladder_blind_1e6): "
               f"{out['extended_pour_seconds']:.0f} s more, and {out['extended_failed_seconds']:.0f} s in the first "
               f"tries that stopped at their FIRE budget (seeds {out['failed_first_try_extended'] or 'none'}, retried); "
               f"their earlier stages bit-identical to the blind packs "
               + ", ".join(f"{s[0]} of {s[1]} at kappa = {k}" for k, s in out.get("extended_stages_identical", {}).items())
               + "; " if "extended_pour_seconds" in out else "")
            + f"analysis "
            f"{out['seconds']:.0f} s.\n\n![blind sets](blind_r7.png)\n\nGrey line: R7's interior edge.\n")


if __name__ == "__main__":
    main()
