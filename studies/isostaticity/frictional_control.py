"""The negative control of isostaticity's exponent rows: frictional packs, whose excess does not vanish.

``python studies/isostaticity/frictional_control.py [--quick]``. See README.md ("Addendum: a negative
control of the exponent rows").

The μ = 0.5 pours of this study (the same state points, in a campaign of their own, ``lammps_<size>_frictional``,
because the study's campaign is not on every disk), measured by the study's own :func:`run.pack_record`; per
seed the exponent b of ``Z_bulk − (d+1)`` against the mean overlap strain across κ (the fit of the μ = 0
exponent rows, :func:`claims.fit_power`), mean and standard error over seeds. The μ = 0 rows' window
[0.4, 0.6] must reject it; otherwise both μ = 0 exponent rows become inconclusive. Writes
``results/frictional_control.json`` and re-decides only the two exponent rows, with the control's row beside
them, in the committed results (``claims.replace_rows``); every other row stays as committed. Each κ's means
are checked against the committed table's μ = 0.5 rows (one rank is deterministic: the same packs).
"""

import json
import re
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
import claims as C  # noqa: E402
import run as R  # noqa: E402

CONTROL = ("negative control of the exponent rows: the frictional excess over d+1 does not vanish in the rigid "
           "limit (μ = 0.5)")


def committed_rows(md_text):
    """The committed table's μ = 0.5 rows, ``{kappa label: [excess, Z, bulk Z - 2d, overlap]}``."""
    out = {}
    for line in md_text.splitlines():
        m = re.match(r"^\| 0\.5 \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \|", line)
        if m:
            out[m.group(1).strip()] = [m.group(k).strip() for k in (2, 3, 4, 5)]
    return out


def table_fmt(values):
    """Mean ± standard error over packs, formatted as run.py's excess table formats them."""
    v = np.asarray(values, float)
    return C.fmt(v.mean(), v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else None)


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    params = {**p["lammps"], "friction": [0.5]}
    name = f"lammps_{p['size']}_frictional"
    packs = C.campaign_packs(HERE, name, params, timeout=900 if args.quick else 3600)
    recs = [R.pack_record(sp, raw, p["slab_depth"])[1] for sp, raw in packs]
    d = int(p["lammps"]["dim"])
    for r in recs:
        r["Z_bulk_minus_iso"] = r["dZ_bulk"] + 2 * d - (d + 1)
    seeds = sorted({r["seed"] for r in recs})
    kappas = sorted({r["kappa"] for r in recs})
    per = []
    for sd in seeds:
        rr = sorted((r for r in recs if r["seed"] == sd), key=lambda r: r["kappa"])
        b, be = C.fit_power([r["overlap"] for r in rr], [r["Z_bulk_minus_iso"] for r in rr])
        per.append({"seed": sd, "b": b, "fit_error": be, "kappas": [r["kappa"] for r in rr]})
    bm, bse = C.mean_sem([q["b"] for q in per if len(q["kappas"]) == len(kappas)])
    n = sum(len(q["kappas"]) == len(kappas) for q in per)
    ctl = C.window_verdict(bm, bse, 0.4, 0.6)

    # the same packs as the committed table's (the same formatting, so the strings must be equal)
    md = (HERE / "results" / "results.md").read_text()
    committed = committed_rows(md)
    repro = {}
    for k in kappas:
        def col(key):
            return table_fmt([r[key] for r in recs if r["kappa"] == k])
        ov = np.mean([r["overlap"] for r in recs if r["kappa"] == k])
        mine = [col("excess"), col("Z"), col("dZ_bulk"), f"{ov:.2e}"]
        repro[f"{k:g}"] = {"measured": mine, "committed": committed.get(f"{k:g}"),
                           "equal": committed.get(f"{k:g}") == mine}
    same = bool(repro) and all(v["equal"] for v in repro.values())
    # the pours' cost as run.py counts it: each pack's /metadata wall_time_s, summed
    seconds = float(sum(float(raw.metadata.get("wall_time_s", 0.0)) for _, raw in packs))

    by_k = {f"{k:g}": table_fmt([r["Z_bulk_minus_iso"] for r in recs if r["kappa"] == k]) for k in kappas}
    control = C.claim(
        CONTROL, "exponent b of Z_bulk − (d+1) ∝ overlap^b (μ = 0.5, the μ = 0 rows' fit), per seed across kappa",
        bm, bse, "b < 0.4, outside the μ = 0 rows' window [0.4, 0.6] (the excess tends to z_c(μ) − (d+1) > 0)",
        C.window_verdict(bm, bse, hi=0.4),
        "per seed b = " + ", ".join(f"{q['b']:.3g}" for q in per) + "; Z_bulk − (d+1) by kappa: "
        + ", ".join(f"{k}: {v}" for k, v in by_k.items())
        + f"; the packs are the committed table's μ = 0.5 packs: {'every' if same else 'NOT every'} kappa's "
        f"means equal ({len(recs)} pours, {seconds:.0f} core-seconds, campaign {name})",
        packs=n, source="Somfai, van Hecke, Ellenbroek, Shundyak & van Saarloos, PRE 75, 020301 (2007) (frictional "
        "packs jam at z_c(μ) > d + 1); paper §6.2 (frictional packs hyperstatic)",
        rule="window_verdict(hi=0.4): the control passes if the exponent rows' window rejects it")

    out = {"study": "isostaticity", "control": "frictional packs, Z_bulk - (d+1) against the overlap",
           "size": p["size"], "campaign": name, "parameters": params, "pour_core_seconds": seconds,
           "packs": recs, "per_seed": per, "b": bm, "b_sem": bse, "window_verdict_0.4_0.6": ctl,
           "row": control, "same_packs_as_committed_table": same, "reproduction": repro,
           "seconds": time.time() - t0, "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    # the exponent rows as their own rules decided them (a rerun first undoes the previous control's edit)
    doc = json.loads((HERE / "results" / "results.json").read_text())
    prev = R.control_file(p["size"]) or {}
    old = []
    for c in doc["claims"]:
        if c["claim"] in R.EXPONENT_ROWS:
            c = {**c, "note": c.get("note", "").split(R.CONTROL_NOTE)[0],
                 "rule": c.get("rule", "").replace(R.CONTROL_RULE, ""),
                 "verdict": prev.get("verdicts_before_control", {}).get(c["claim"], c["verdict"])}
        old.append(c)
    missing = [t for t in R.EXPONENT_ROWS if t not in {c["claim"] for c in old}]
    if missing:
        raise SystemExit(f"the committed results have no row {missing[0]!r}: run studies/isostaticity/run.py first")
    out["verdicts_before_control"] = {c["claim"]: c["verdict"] for c in old if c["claim"] in R.EXPONENT_ROWS}
    rows = [c for c in R.apply_control(old, out) if c["claim"] in R.EXPONENT_ROWS or c["claim"] == CONTROL]
    C.atomic_text(HERE / "results" / "frictional_control.json", json.dumps(out, indent=1, default=float) + "\n")
    C.replace_rows(HERE, lambda c: c["claim"] in R.EXPONENT_ROWS or c["claim"] == CONTROL, rows,
                   label="frictional control")
    print(f"frictional control: b = {C.fmt(bm, bse)} over {n} seeds, by the window [0.4, 0.6] {ctl}; control "
          f"{control['verdict']}; same packs as the committed table: {same}; pours {seconds:.0f} core-s")


if __name__ == "__main__":
    main()
