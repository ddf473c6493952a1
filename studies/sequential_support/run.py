"""Sequential support (paper §3, §6.1): exact counting, frozen-support tension, loops of the `lowest` rule.

``python studies/sequential_support/run.py [--quick]``. See README.md.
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
from nullstress.network import SupportKind  # noqa: E402
from nullstress.packing import sequential as S  # noqa: E402


def mean_err(x):
    x = np.asarray(x, float)
    return float(x.mean()), (float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else None)


def loop_geometry(net, sup):
    """For every 2-loop (two grains each among the other's supporters): |Δz| / |l| of the pair."""
    kinds, idx = np.asarray(sup.kind), np.asarray(sup.index)
    out = []
    grains = net.pairs
    # grain a is supported by contact c (SupportKind.CONTACT: a grain-grain contact)
    sup_pairs = set()
    for a in range(net.n_grains):
        for k, c in zip(kinds[a], idx[a]):
            if k == SupportKind.CONTACT and c >= 0:
                i, j = grains[c]
                sup_pairs.add((a, j if i == a else i))
    for a, b in sup_pairs:
        if a < b and (b, a) in sup_pairs:
            l = net.positions[b] - net.positions[a]
            out.append(abs(l[-1]) / np.linalg.norm(l))
    return np.array(out)


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    claims = []

    # ---- geometric sequential packs: exact counting and the frozen-support full load
    sq = p["sequential"]
    rows_seq, excess, exact_d, tens, xi, profiles = [], [], [], [], [], []
    for seed in sq["seeds"]:
        net, sup = S.sequential(2, sq["grains"], sq["width"], seed=seed)
        cnt = I.count(net)
        nsup = (np.asarray(sup.kind)[~net.fixed] != SupportKind.NONE).sum(axis=1)
        fl = S.full_load_profile(net, sup)
        excess.append(cnt["excess_total"])
        exact_d.append(float(np.mean(nsup == 2)))
        tens.append(fl["tensile_fraction_total"])
        xi.append(fl["growth_length"])
        profiles.append(fl)
        rows_seq.append([seed, cnt["N_c"], cnt["N_w"], cnt["dM"], cnt["excess_total"], cnt["soft_modes"],
                         cnt["self_stress"], f"{exact_d[-1]:.3f}", f"{tens[-1]:.3f}", f"{xi[-1]:.3g}",
                         f"{fl['max_abs_force_mg']:.3g}"])
    claims.append(C.claim("§3: in a sequential pack every grain rests on exactly d supporters, so N_c + N_w = dM",
                          "max |N_c + N_w - dM| over seeds (geometric sequential packs)",
                          float(np.abs(excess).max()), None, "0 exactly",
                          "supported" if np.abs(excess).max() == 0 and min(exact_d) == 1.0 else "not supported",
                          f"{len(excess)} packs of {sq['grains']} grains; fraction of grains with exactly 2 "
                          f"supporters: {min(exact_d):.3f}; no soft modes or self-stress"))
    m, e = mean_err(tens)
    mx, ex = mean_err(xi)
    # below 10 diameters of depth (where the exponential growth is fitted)
    deep = [np.sum((fl["tensile_fraction"] * fl["count"])[fl["depth"] > 10]) / max(1, np.sum(fl["count"][fl["depth"] > 10]))
            for fl in profiles]
    md, mde = mean_err(deep)
    claims.append(C.claim("§3: with the supports frozen, a disordered 2D sequential pack under its full weight "
                          "has many tensile contacts, forces alternating and growing exponentially with depth",
                          "tensile fraction (all contacts)", m, e, "about 0.45 (PHYSICS.md §3, an earlier trial)",
                          "supported" if m > 0.2 and np.isfinite(mx) and mx < 20 else "not supported",
                          f"deeper than 10 diameters the tensile fraction is {md:.3f} ± {mde or 0:.2g}; growth length xi = {mx:.3g} ± {ex if ex is None else round(ex, 2)} diameters "
                          f"(fit of log rms|f| over depth > 10); the tensile fraction rises with depth (see "
                          f"the figure), so the pack-wide value depends on the pack height "
                          f"({sq['grains']} grains, width {sq['width']:g}); the 45% of the earlier trial is "
                          f"reached at depth, not as a pack-wide mean here"))

    # ---- LAMMPS packs: the `lowest` rule's loops (§6.1)
    packs = C.campaign_packs(HERE, "lammps_" + p["size"], p["lammps"])
    rows_l, frac_loop, frac_rise, steps, rms, sizes, vert = [], [], [], [], [], {}, []
    for sp, net in packs:
        sup = I.support_graph(net, "lowest")
        L = I.loop_statistics(net, sup)
        g = loop_geometry(net, sup)
        vert.extend(g.tolist())
        frac_loop.append(L["fraction_on_loops"])
        frac_rise.append(L["fraction_rise_ge_1"])
        steps.append(L["mean_step"])
        rms.append(L["rms_step"])
        for k, v in L["loop_sizes"].items():
            sizes[int(k)] = sizes.get(int(k), 0) + int(v)
        rows_l.append([sp.get("stiffness"), sp["seed"], L["grains"], f"{L['fraction_on_loops']:.3f}", L["loops"],
                       dict(sorted(L["loop_sizes"].items())), L["resting_on_loops"], f"{L['max_rise']:.3f}",
                       f"{L['fraction_rise_ge_1']:.4f}", f"{L['mean_step']:.3f}", f"{L['rms_step']:.3f}"])
    vert = np.array(vert)
    fr, fre = mean_err(frac_rise)
    fl_, fle = mean_err(frac_loop)
    st, ste = mean_err(steps)
    rr, rre = mean_err(rms)
    claims.append(C.claim("§6.1: support paths of the `lowest` rule rarely rise by a diameter (the paper's ~1%)",
                          "fraction of grains whose support path rises >= 1 diameter (LAMMPS, mu = 0)",
                          fr, fre, "about 0.01", "supported" if fr <= 0.02 else "not supported",
                          f"{len(packs)} packs; largest rise over all packs {max(float(r[7]) for r in rows_l):.3g} d; "
                          f"mean drop per support step {st:.3f} ± {ste or 0:.2g} d (paper 0.51), rms {rr:.3f} d "
                          f"= {rr / st:.2f} × mean (paper 1.2 ×)"))
    claims.append(C.claim("§6.1: closed loops in the `lowest` support graph are rare",
                          "fraction of grains on loops (LAMMPS, mu = 0)", fl_, fle,
                          "rare (the paper's 1% estimate is for a rise of one diameter)",
                          "not supported" if fl_ > 0.02 else "supported",
                          f"loop sizes {dict(sorted(sizes.items()))}: almost all are 2-loops, two grains at nearly "
                          f"the same height each taking the other as one of its two lowest contacts "
                          f"(median |Δz|/|l| = {np.median(vert) if len(vert) else float('nan'):.3f}, i.e. side by side). "
                          "They rise by less than a diameter, so the paper's random-walk estimate does not see them, "
                          "but they do break the unidirectional solve for the grains resting on them"))

    # ---- figures
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for s, fl in zip(sq["seeds"], profiles):
        ax[0].plot(fl["depth"], fl["tensile_fraction"], "o-", ms=3, label=f"seed {s}")
        ax[1].semilogy(fl["depth"], fl["rms_force_mg"], "o-", ms=3)
    ax[0].set_xlabel("depth (d)"); ax[0].set_ylabel("tensile fraction"); ax[0].legend(fontsize=7)
    ax[0].set_title("sequential pack, supports frozen, full weight")
    ax[1].set_xlabel("depth (d)"); ax[1].set_ylabel("rms |f| / mg")
    if len(vert):
        ax[2].hist(vert, bins=20, range=(0, 1))
    ax[2].set_xlabel("|Δz| / |l| of the two grains of a 2-loop"); ax[2].set_title("`lowest` rule 2-loops (LAMMPS)")
    figs = [C.savefig(fig, HERE, "sequential_support.png")]

    sec = "### Geometric sequential packs\n\n" + C.md_table(
        ["seed", "N_c", "N_w", "dM", "excess", "soft modes", "self-stress", "exactly d supporters",
         "tensile fraction", "growth length (d)", "max |f| / mg"], rows_seq)
    sec += "\n\n### LAMMPS packs, `lowest` rule\n\n" + C.md_table(
        ["kappa", "seed", "grains", "on loops", "loops", "loop sizes", "resting on loops", "max rise (d)",
         "rise >= 1 d", "mean step (d)", "rms step (d)"], rows_l)
    C.write_results(HERE, "sequential_support", claims, sec, figs, p, time.time() - t0)
    print(C.table([{"study": "sequential_support", "claims": claims}]))


if __name__ == "__main__":
    main()
