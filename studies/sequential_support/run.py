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


mean_err = C.mean_sem  # mean and s.e.m. over packs (nullstress.stats), error None for one pack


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


D61 = ("The paper's 1 % is for a 3D model with 12 neighbour sites; this 2D number answers a different question "
       "(the 2D `lowest` rule on LAMMPS packs), so it neither supports nor refutes §6.1; the 3D rows are the test")
RULE61 = "inconclusive by design: the 2D value is reported, not judged; the 3D rows below are judged"
#: §6.1 in 3D (stated before the full run, README): the paper's "about one percent" within a factor 3, and
#: loops no more frequent than that bound (a loop needs a support path back to its own grain)
RISE_WINDOW = (0.0033, 0.03)
LOOP_MAX = 0.03


def walk_rise(mean, rms, height=1.0):
    """Chance that a Gaussian random walk with mean step ``-mean`` and rms step ``rms`` ever climbs ``height``
    above its start: ``exp(-2 mean height / σ²)``, ``σ² = rms² - mean²`` (the Brownian first-passage result)."""
    var = rms ** 2 - mean ** 2
    return float(np.exp(-2.0 * mean * height / var)) if var > 0 else float("nan")


def lowest_rule(packs):
    """The §6.1 `lowest`-rule statistics of a list of ``(state point, network)`` LAMMPS packs."""
    rows, frac_loop, frac_rise, steps, rms, sizes, vert = [], [], [], [], [], {}, []
    for sp, net in packs:
        sup = I.support_graph(net, "lowest")
        L = I.loop_statistics(net, sup)
        vert.extend(loop_geometry(net, sup).tolist())
        frac_loop.append(L["fraction_on_loops"])
        frac_rise.append(L["fraction_rise_ge_1"])
        steps.append(L["mean_step"])
        rms.append(L["rms_step"])
        for k, v in L["loop_sizes"].items():
            sizes[int(k)] = sizes.get(int(k), 0) + int(v)
        rows.append([f"{net.dim}D", sp.get("stiffness"), sp["seed"], L["grains"], f"{L['fraction_on_loops']:.3f}",
                     L["loops"], dict(sorted(L["loop_sizes"].items())), L["resting_on_loops"], f"{L['max_rise']:.3f}",
                     f"{L['fraction_rise_ge_1']:.4f}", f"{L['mean_step']:.3f}", f"{L['rms_step']:.3f}"])
    vert = np.array(vert)
    st, ste = mean_err(steps)
    rr, _ = mean_err(rms)
    return {"packs": len(packs), "rows": rows, "vert": vert, "rise": mean_err(frac_rise), "loop": mean_err(frac_loop),
            "rise_note": f"{len(packs)} packs; largest rise over all packs "
                         f"{max((float(r[8]) for r in rows), default=float('nan')):.3g} d; mean drop per support step "
                         f"{st:.3f} ± {ste or 0:.2g} d (paper 0.51), rms {rr:.3f} d = {rr / st:.2f} × mean (paper 1.2 ×). "
                         f"For scale, a Gaussian random walk with drift -m and step variance σ² = rms² - m² ever rises "
                         f"by 1 d with probability exp(-2 m / σ²) (in d): {walk_rise(st, rr):.1e} with these step "
                         f"moments, {walk_rise(0.51, 1.2 * 0.51):.1e} with the paper's.",
            "loop_note": f"loop sizes {dict(sorted(sizes.items()))}: almost all are 2-loops, two grains at nearly "
                         f"the same height each taking the other as one of their lowest contacts (median |Δz|/|l| = "
                         f"{np.median(vert) if len(vert) else float('nan'):.3f}, i.e. side by side). They rise by "
                         "less than a diameter, so the paper's random-walk estimate does not see them, but they do "
                         "break the unidirectional solve for the grains resting on them."}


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
                          f"supporters: {min(exact_d):.3f}; no soft modes or self-stress (true by construction of "
                          "the deposition)", kind="verification"))
    m, e = mean_err(tens)
    mx, ex = mean_err(xi)
    # below 10 diameters of depth (where the exponential growth is fitted)
    deep = [np.sum((fl["tensile_fraction"] * fl["count"])[fl["depth"] > 10]) / max(1, np.sum(fl["count"][fl["depth"] > 10]))
            for fl in profiles]
    md, mde = mean_err(deep)
    claims.append(C.claim("§3: with the supports frozen, a disordered 2D sequential pack under its full weight "
                          "has many tensile contacts, forces alternating and growing exponentially with depth",
                          "tensile fraction (all contacts), over packs", m, e,
                          "≥ 0.2 (many), with a finite growth length; about 0.45 in an earlier trial",
                          C.window_verdict(m, e, lo=0.2) if np.isfinite(mx) and 0 < mx < 20 else "not supported",
                          f"deeper than 10 diameters the tensile fraction is {md:.3f} ± {mde or 0:.2g}; growth length xi = {mx:.3g} ± {ex if ex is None else round(ex, 2)} diameters "
                          f"(fit of log rms|f| over depth > 10); the tensile fraction rises with depth (see "
                          f"the figure), so the pack-wide value depends on the pack height "
                          f"({sq['grains']} grains, width {sq['width']:g}); the 45% of the earlier trial is "
                          f"reached at depth, not as a pack-wide mean here",
                          packs=len(tens), source="paper §3 (tensile, alternating, growing); the 0.45 is this "
                          "project's own earlier trial (PHYSICS.md §3), not the paper",
                          rule="window_verdict(lo=0.2) on the tensile fraction, and 0 < growth length < 20 d"))

    # ---- LAMMPS packs: the `lowest` rule's loops (§6.1), 2D (reported) and 3D (judged)
    arms = {"2D": lowest_rule(C.campaign_packs(HERE, "lammps_" + p["size"], p["lammps"]))}
    if "lammps3d" in p:
        # 3D pours take longer: one hour per pour before the campaign calls it failed
        arms["3D"] = lowest_rule(C.campaign_packs(HERE, "lammps3d_" + p["size"], p["lammps3d"], timeout=3600))
    a = arms["2D"]
    claims.append(C.claim("§6.1: support paths of the `lowest` rule rarely rise by a diameter (the paper's ~1%)",
                          "fraction of grains whose support path rises >= 1 diameter (LAMMPS, mu = 0)",
                          *a["rise"], "about 0.01 (for the paper's 3D 12-site model)", "inconclusive",
                          a["rise_note"] + " " + D61, packs=a["packs"],
                          source="paper §6.1 (a 3D 12-site random-walk estimate)", rule=RULE61))
    claims.append(C.claim("§6.1: closed loops in the `lowest` support graph are rare",
                          "fraction of grains on loops (LAMMPS, mu = 0)", *a["loop"],
                          "rare (the paper's 1% estimate is for a rise of one diameter, in 3D)", "inconclusive",
                          a["loop_note"] + " " + D61, packs=a["packs"], source="paper §6.1 (3D 12-site model)",
                          rule=RULE61))
    if "3D" in arms:
        a = arms["3D"]
        claims.append(C.claim(
            "§6.1 in 3D: support paths of the `lowest` rule rise by a diameter in about 1% of the grains",
            "fraction of grains whose support path rises >= 1 diameter (3D LAMMPS spheres, mu = 0)", *a["rise"],
            f"in [{RISE_WINDOW[0]:g}, {RISE_WINDOW[1]:g}] (about 0.01, within a factor 3)",
            C.window_verdict(*a["rise"], *RISE_WINDOW), a["rise_note"], packs=a["packs"],
            source="paper §6.1 (biased random walk on the 12 sites of a close-packed lattice: mean step 0.51 d, "
                   "rms 1.2 x mean, net rise of >= 1 d about one percent)",
            rule=f"window_verdict(rise fraction, {RISE_WINDOW[0]:g}, {RISE_WINDOW[1]:g})"))
        claims.append(C.claim(
            "§6.1 in 3D: closed loops in the `lowest` support graph are rare (neglecting them is reasonable)",
            "fraction of grains on loops (3D LAMMPS spheres, mu = 0)", *a["loop"],
            f"≤ {LOOP_MAX:g} (a loop is rarer than a rise of a diameter, about 0.01; a factor 3 margin)",
            C.window_verdict(*a["loop"], hi=LOOP_MAX), a["loop_note"], packs=a["packs"],
            source="paper §6.1 (\"a return to the original bead must be even more rare\" than the ~1 % rise)",
            rule=f"window_verdict(fraction on loops, hi={LOOP_MAX:g})"))
    rows_l = [r for k in arms for r in arms[k]["rows"]]
    vert = arms["2D"]["vert"]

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
        ["dim", "kappa", "seed", "grains", "on loops", "loops", "loop sizes", "resting on loops", "max rise (d)",
         "rise >= 1 d", "mean step (d)", "rms step (d)"], rows_l)
    C.write_results(HERE, "sequential_support", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "sequential_support", "claims": claims}]))


if __name__ == "__main__":
    main()
