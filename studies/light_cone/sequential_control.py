"""The sequential positive control at more packs: can rules R1-R3 find a disordered cone beyond 2 d?

``python studies/light_cone/sequential_control.py [--quick] [--packs N]``. README "The sequential positive
control at 192 packs" states the size and what it decides before it ran: only the power of the rules on a
disordered cone (geometric sequential packs, isostatic Green function on their recorded supports), at the
depths where the mean over packs is resolved (E < 0.25). No verdict of the arms is re-decided here.

Everything is run.py's: the packs (``packing.sequential`` with ``[full.sequential]``'s grains and width, seeds
1..N), the sources (``sources`` per h), :func:`run.green`, :func:`run.arm_statistics` (mean profiles, bootstrap
over packs, resolution, gated depth exponents) and the rules (:func:`run.cone_pass`, ``lightcone.rule_exponent``).
Writes ``results/sequential_control.{json,md,png}``; pours nothing (no LAMMPS).
"""

import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as R  # noqa: E402

from tqdm import tqdm  # noqa: E402

LC, C = R.LC, R.C


def control_arm(p, n_packs, progress=True):
    """The sequential control on seeds 1..n_packs, exactly as run.py builds it."""
    sq = p["sequential"]
    arm = R.Arm("sequential packs (positive control)", "control+")
    for seed in tqdm(range(1, n_packs + 1), desc="sequential packs", disable=not progress, file=sys.stderr):
        snet, ssup = R.SQ.sequential(2, sq["grains"], sq["width"], sides="periodic", seed=seed)
        for h in p["heights"]:
            src = R.rs.choose_sources(snet, p["sources"], height=h, seed=seed)
            arm.add(h, [_floor_only(r) for r in R.green(snet, src, ssup)])
        arm.lam.append(R.rs.meanfield_lambda(snet, ssup))
    return arm


def _floor_only(r):
    """What :func:`run.arm_statistics` reads of a response (the floor loads, h, the fractions above): a whole
    response keeps every contact's force change, ~90 kB here, 17 GB over 192 packs x 240 sources."""
    return SimpleNamespace(floor_offsets=np.asarray(r.floor_offsets), floor_loads=np.asarray(r.floor_loads),
                           h=float(r.h), above_fraction=float(r.above_fraction), above_norm=float(r.above_norm))


def summarise(arm, st, X):
    """Per h: resolution, R1 and its numbers; R2 / R3 over the resolved depths (the gate), as JSON-able dicts."""
    sl = arm.extra["sqrt_lambda"]
    word = {"cone": "supported", "elastic": "not supported", "undecided": "inconclusive"}
    per_h = []
    for h in sorted(st):
        v = st[h]
        on, against, ratio, rse = R.cone_pass(v, sl)
        s = v["stats"]
        per_h.append({"h": float(v["h_mean"]), "packs": int(v["n_packs"]), "sources": int(v["n_sources"]),
                      "resolution_E": float(v["resolution"]), "resolved": bool(v["resolution"] < LC.RESOLVED),
                      "R1": R.r1_mark(v, (on, against)), "x_peak_over_sqrt_lambda_h": [float(ratio), float(rse)],
                      "dip_index": [float(s["dip_index"].value), float(s["dip_index"].sem)]})
    out = {"sqrt_lambda": list(map(float, sl)), "resolved_h": [float(h) for h in arm.extra.get("resolved", [])],
           "per_h": per_h}
    for key, name, thr, below in (("width_exp", "R2", LC.WIDTH_EXPONENT, True),
                                  ("height_exp", "R3", LC.HEIGHT_EXPONENT, False)):
        e = arm.extra.get(key)
        out[name] = {"value": None if e is None else float(e.value), "sem": None if e is None else float(e.sem),
                     "threshold": float(thr), "verdict": word[LC.rule_exponent(e, thr, below)]}
    return out


def figure(st, X, name):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    hs = sorted(st)
    fig, axes = plt.subplots(1, len(hs), figsize=(3.2 * len(hs), 3.0), sharey=False)
    for ax, h in zip(np.atleast_1d(axes), hs):
        prof = st[h]["profiles"]
        m = prof.mean(0)
        se = prof.std(0, ddof=1) / np.sqrt(len(prof))
        ax.fill_between(X, m - se, m + se, color="C0", alpha=0.3, lw=0)
        ax.plot(X, m, color="C0", lw=1)
        ax.axhline(0, color="0.6", lw=0.5)
        ax.set_title(f"h = {st[h]['h_mean']:.1f} d, E = {st[h]['resolution']:.2f}", fontsize=9)
        ax.set_xlabel("x / h")
    np.atleast_1d(axes)[0].set_ylabel("p(x) h / F (mean over packs ± s.e.)")
    fig.suptitle(f"sequential positive control, {len(st[hs[0]]['profiles'])} packs", fontsize=10)
    fig.tight_layout()
    C.savefig(fig, HERE, name)


def main(argv=None):
    p, n, suffix = C.control_options(__doc__, HERE, 192, 12, argv)
    t0 = time.time()
    X = LC.profile_grid(p["x_max"], int(round(p["x_max"] * 100)) * 2 + 1)   # run.py's grid
    arm = control_arm(p, n)
    st = R.arm_statistics(arm, X, p)
    res = {"size": p["size"], "packs": n, "grains": p["sequential"]["grains"], "width": p["sequential"]["width"],
           "sources_per_h": p["sources"], "gate_E": LC.RESOLVED, **summarise(arm, st, X)}
    res["seconds"] = round(time.time() - t0, 1)
    rows = [[f"{r['h']:.2f}", r["packs"], r["sources"], f"{r['resolution_E']:.3g}", r["R1"],
             C.fmt(*r["x_peak_over_sqrt_lambda_h"]), C.fmt(*r["dip_index"])]
            for r in res["per_h"]]
    md = (f"# Sequential positive control at {n} packs ({p['size']} size; README \"The sequential positive "
          f"control at {n} packs\", where one states it)\n\n√λ = {C.fmt(*res['sqrt_lambda'])} (the packs' own supports); gate E < "
          f"{LC.RESOLVED}; resolved h = {', '.join(f'{h:.3g}' for h in res['resolved_h']) or 'none'} d.\n\n"
          + C.md_table(["h (d)", "packs", "sources", "resolution E", "R1", "x_peak/(√λ h)", "dip index"], rows)
          + "\n\n" + "\n".join(f"- {k}: {C.fmt(res[k]['value'], res[k]['sem']) if res[k]['value'] is not None else 'n/a'}"
                               f" (threshold {res[k]['threshold']:g}): **{res[k]['verdict']}**" for k in ("R2", "R3"))
          + f"\n\nRun time: {res['seconds']:.0f} s.\n")
    out = HERE / "results"
    stem = "sequential_control" + suffix
    C.atomic_text(out / f"{stem}.json", json.dumps(res, indent=1) + "\n")
    C.atomic_text(out / f"{stem}.md", md)
    figure(st, X, f"{stem}.png")
    print(md)


if __name__ == "__main__":
    main()
