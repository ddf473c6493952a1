"""Channel soft mode (paper §2, Fig. 2): ``f^x / f^y = ε / δ`` from deposition geometry and from the solver.

``python studies/channel_softmode/run.py [--quick]``. See README.md.
"""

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

from nullstress import isostatic as I  # noqa: E402
from nullstress.packing import sequential as S  # noqa: E402


def solver_ratio(net, top):
    """``f^x / f^y`` from statics: a unit lid force down on the top grain, no gravity (paper §2, Fig. 2).

    The forces are unique (the pack is isostatic: exactly ``d`` supporters per grain); ``f^x`` is the total
    horizontal force the pack puts on the right wall (``xhi``), which the wall must return to hold it.
    """
    load = np.zeros_like(net.body_forces)
    load[top] = (0.0, -1.0)
    sol = I.solve_forces(net, load)
    xhi = [k for k, n in enumerate(net.wall_names) if n == "xhi"]
    on = np.isin(net.wall_labels, xhi)
    # a wall contact pushes its grain with -f_w n_w, so the grain pushes the wall with +f_w n_w
    fx = float(np.sum(sol.wall_normal_forces[on] * net.wall_normals[on, 0]))
    return fx, sol.status, sol.residual_mg


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    rows, per_seed = [], []
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for seed in p["seeds"]:
        dmax = S.max_topology_delta(p["grains"], p["width"], radii=p["radii"], seed=seed)
        first = S.channel_soft_mode(p["grains"], p["width"], dmax * p["delta_fractions"][0], radii=p["radii"], seed=seed)
        net, sup = first["packs"][0]
        fx, status, res = solver_ratio(net, first["top_grain"])
        ratios = []
        for frac in p["delta_fractions"]:
            r = first if frac == p["delta_fractions"][0] else S.channel_soft_mode(
                p["grains"], p["width"], dmax * frac, radii=p["radii"], seed=seed)
            ratios.append((r["delta"], r["ratio"], r["same_topology"]))
        d, rr, same = map(np.array, zip(*ratios))
        rel = abs(rr[0] - fx) / abs(fx)
        per_seed.append((seed, dmax, rr[0], fx, rel, bool(same.all()), status))
        rows.append([seed, f"{dmax:.3g}", f"{rr[0]:.6g}", f"{fx:.6g}", f"{rel:.1e}", status,
                     ", ".join(f"{x:.4g}" for x in rr)])
        ax.semilogx(d / dmax, rr / fx, "o-", ms=3, label=f"seed {seed}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("δ / δ_max (largest widening that keeps the contact topology)")
    ax.set_ylabel("(ε/δ) / (f^x/f^y from the solver)")
    ax.set_title(f"Channel soft mode, {p['grains']} grains, width {p['width']}")
    ax.legend(fontsize=7)
    figs = [C.savefig(fig, HERE, "ratio_vs_delta.png")]

    rel = np.array([s[4] for s in per_seed])
    geo = np.array([s[2] for s in per_seed])
    claims = [
        C.claim("§2 Fig. 2: a lid force f^y and wall force f^x balance a channel pack iff f^x/f^y = ε/δ",
                "max over seeds of |ε/δ - (f^x/f^y)_solver| / (f^x/f^y), smallest δ", float(rel.max()), None,
                "0 (virtual work, exact as δ → 0)",
                "supported" if rel.max() < 1e-3 else "not supported",
                f"{len(per_seed)} seeds; ε/δ ranges {geo.min():.3g}..{geo.max():.3g} (a property of each pack); the "
                "geometric ratio moves away from the solver's as δ grows (finite widening: the mode is "
                "nonlinear), see the figure; topology kept at every δ listed: "
                f"{all(s[5] for s in per_seed)}. Seeds with ε/δ < 0 ({int(np.sum(geo < 0))} of {len(geo)}): the "
                "top rises as the channel widens, so holding the lid down needs a wall that pulls (f^x < 0): "
                "the solver finds the same sign, a tensile equilibrium a real pack could not hold",
                kind="verification"),
        C.claim("§2: the channel pack's forces are fixed by geometry alone (isostatic)",
                "solver status on every seed", float(np.mean([s[6] == "isostatic" for s in per_seed])), None,
                "1 (all isostatic)", "supported" if all(s[6] == "isostatic" for s in per_seed) else "not supported",
                "fraction of seeds whose equilibrium matrix is square and of full rank", kind="verification"),
    ]
    sec = "### Per seed\n\n" + C.md_table(
        ["seed", "δ_max", "ε/δ (smallest δ)", "f^x/f^y solver", "relative difference", "solver",
         "ε/δ at δ/δ_max = " + ", ".join(f"{f:g}" for f in p["delta_fractions"])], rows)
    C.write_results(HERE, "channel_softmode", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "channel_softmode", "claims": claims}]))


if __name__ == "__main__":
    main()
