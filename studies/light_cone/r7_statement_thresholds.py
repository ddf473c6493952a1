"""The thresholds rule R7's statement was written on (README "Rule R7"), recomputed into a committed file.

    python studies/light_cone/r7_statement_thresholds.py      # ~1 min, no LAMMPS, no packs

The statement quotes T = 0.0877, 0.0888, 0.0676 at h = 2, 4, 8 d: half the least concentrated of the eight
elastic layers (`lightcone.elastic_shares_3d`) of height 18.1 d (the sequential control's mean
99th-percentile grain height, read off its packs by hand when the rule was written), radius W/2 = 16 d, out
to the interior edges the control's rerun uses (`results/sequential_control_3d.json` "rows": 0.5, 0.5, 0.4 h).
The rows decide with the layer at the pile top (19.5 d, the same file); this file records the statement's
own numbers and what the two heights change. Writes ``results/r7_statement_thresholds.json``.
"""
import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import claims as C  # noqa: E402
from nullstress import lightcone as LC  # noqa: E402

STATEMENT_HEIGHT = 18.1   # d, as the README statement gives it (the control's 99th-percentile height)

if __name__ == "__main__":
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    ctl = json.loads((HERE / "results" / "sequential_control_3d.json").read_text())
    radius = float(ctl["width"]) / 2
    out = {"layer_height_statement": STATEMENT_HEIGHT, "layer_height_rows": ctl["pile_top"], "radius": radius,
           "share_level": LC.SHARE_LEVEL, "heights": {}}
    for h, row in ctl["rows"].items():
        r7 = row["R7"]
        el = LC.elastic_shares_3d(STATEMENT_HEIGHT, float(h), radius, r7["r_edge_over_h"])
        t = LC.SHARE_LEVEL * min(el.values())
        S = LC.Estimate(r7["value"], r7["sem"], ctl["packs"])
        out["heights"][h] = {"r_edge_over_h": r7["r_edge_over_h"], "elastic": el, "threshold_statement": t,
                             "outcome_statement": LC.rule_share(S, t), "threshold_rows": r7["threshold"],
                             "outcome_rows": r7["outcome"]}
        print(f"h = {h} d: T = {t:.4g} on the {STATEMENT_HEIGHT} d layer ({LC.rule_share(S, t)}), "
              f"{r7['threshold']:.4g} on the {ctl['pile_top']:.3g} d layer ({r7['outcome']})", flush=True)
    C.atomic_text(HERE / "results" / "r7_statement_thresholds.json", json.dumps(out, indent=1) + "\n")
