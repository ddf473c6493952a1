"""Rain packs (paper §3, §4.2): positivity, λ and the response rays against Head, Tkachenko & Witten (2001).

``python studies/rain/run.py [--quick]``. See README.md.

The paper's sequential pack that may rearrange (§3: "adding a grain can violate positivity ... and rearrange
the network") is closest to rain: frictionless grains deposited a few at a time onto a pile free to
rearrange (:mod:`nullstress.packing.rain`). Head, Tkachenko & Witten, EPJE 6, 99 (2001) found the
ensemble-averaged response of such packs on rays near 45°.
"""

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import claims as C  # noqa: E402

from nullstress import isostatic as I, meanfield as MF, response as RS  # noqa: E402


def packs(p):
    """``[(state point, network)]``: the rain pours, through a nullstress campaign (operation ``pack``,
    ``protocol = "rain"``), two at a time; a rerun resumes (``results/campaign_rain_<size>_<hash>/``)."""
    params = {"dim": p["dim"], "grains": p["grains"], "width": p["width"], "stiffness": p["stiffness"],
              "sides": "periodic", "protocol": "rain", "seed": list(p["seeds"])}
    return C.campaign_packs(HERE, f"rain_{p['size']}", params, timeout=int(p.get("timeout", 900)))


def figure(per, p, path):
    """Mean floor profile over packs (± standard error over packs) at each source height, drawn by
    :func:`nullstress.response.draw_floor_profiles` (Flamant, the mean-field cone ±√λ at the mean λ over packs),
    with the 45° rays of Head et al. (x/h = ±1)."""
    from types import SimpleNamespace
    from nullstress.plots import _plt, save
    plt = _plt()
    hs = p["heights"]
    fig, axes = plt.subplots(1, len(hs), figsize=(4.2 * len(hs), 3.6), squeeze=False)
    lam = float(np.nanmean([r["lambda"] for r in per]))
    for ax, h in zip(axes[0], hs):
        P = np.array([r[h]["profile"] for r in per])
        sem = P.std(axis=0, ddof=1) / np.sqrt(len(P)) if len(P) > 1 else np.zeros(P.shape[1])
        over_packs = SimpleNamespace(dim=p["dim"], centres=per[0][h]["centres"], floor_mean=P.mean(axis=0),
                                     floor_sem=sem)
        for sg in (-1, 1):
            ax.axvline(sg, color="tab:red", lw=0.8, ls=":", label="45° rays (Head et al.)" if sg > 0 else None)
        RS.draw_floor_profiles(ax, {f"rain, mean of {len(P)} packs": over_packs}, lam=lam, cone_legend=True)
        ax.set_ylim(top=1.5 * ax.get_ylim()[1])  # room above the peak for the legend
        ax.legend(fontsize=6, loc="upper left")
        ax.set_title(f"source at h = {h:g} d", fontsize=9)
    fig.suptitle(f"rain packs: {p['grains']} disks, periodic width {p['width']:g} d, κ = {p['stiffness']:g} "
                 "(stiffness response)", fontsize=9)
    fig.tight_layout()
    save(fig, path)


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    per, rows = [], []
    for sp, net in sorted(packs(p), key=lambda x: x[0]["seed"]):
        seed = sp["seed"]
        t = time.time() - float(net.metadata["wall_time_s"])  # the pour's own wall time, then the analysis
        loaded = net.normal_forces[net.normal_forces != 0]
        tensile = float(np.mean(net.normal_forces < 0)) if net.n_contacts else float("nan")
        try:
            a = MF.analyse(net, I.support_graph(net, "lowest"))
            lam = float(a["lambda"])
        except Exception as exc:  # noqa: BLE001 -- a pack without a valid support graph: say why
            print(f"warning: seed {seed}: mean field: {str(exc).splitlines()[0]}", file=sys.stderr)
            lam = float("nan")
        dz = float(net.bulk_stats(p["margin"])["Z_bulk"] - 2 * net.dim)  # δZ of the bulk: ℓ* ≈ 1/δZ (§6.3)
        rec = {"seed": seed, "tensile": tensile, "loaded": int(len(loaded)), "lambda": lam, "dZ": dz,
               "pour": float(net.metadata["wall_time_s"])}
        for h in p["heights"]:
            src = RS.choose_sources(net, p["sources"], height=h, seed=0)
            R = RS.stiffness_responses(net, src)
            E = RS.ensemble(R, bin_width=p["bin"], x_max=p["x_max"])
            m = E.metrics
            rec[h] = {"peak": m["peaks_over_h"]["value"], "index": m["two_peak_index"]["value"],
                      "abs": m["floor_abs_sum"]["value"], "fwhm": m["fwhm_over_h"]["value"],
                      "sum": float(np.max(np.abs([r.floor_sum - 1 for r in R]))), "n": len(R),
                      "centres": E.centres, "profile": E.floor_mean}
        rec["seconds"] = time.time() - t
        for h in p["heights"]:
            rows.append([seed, f"{h:g}", rec[h]["n"], f"{rec[h]['peak']:.3f}", f"{rec[h]['index']:.3f}",
                         f"{rec[h]['fwhm']:.3f}", f"{rec[h]['abs']:.3f}", f"{lam:.3f}", f"{dz:.3f}", f"{h * dz:.2g}",
                         f"{tensile:.3g}",
                         f"{rec['seconds']:.0f}"])
        per.append(rec)
        print(f"rain seed {seed}: {rec['seconds']:.0f} s, λ {lam:.3f}", file=sys.stderr, flush=True)

    n = len(per)
    claims = []
    worst_t = max(r["tensile"] for r in per)
    claims.append(C.claim("§3: a rearranging sequential (rain) pack keeps every contact force compressive",
                          "largest tensile fraction of the contact forces over packs", worst_t, None,
                          "0 (LAMMPS's frictionless contacts cannot pull)", "supported" if worst_t == 0 else
                          "not supported", f"{n} packs", kind="verification"))
    lam, le = C.mean_sem([r["lambda"] for r in per])
    sl = [np.sqrt(r["lambda"]) for r in per if np.isfinite(r["lambda"]) and r["lambda"] > 0]
    v, e = C.mean_sem(sl)
    claims.append(C.claim("§4.2: the mean-field characteristics of a rain pack lie near ±45° (√λ ≈ 1)",
                          "√λ of the `lowest`-rule mean field over the bulk, per pack", v, e, "√λ in [0.8, 1.2]",
                          C.window_verdict(v, e, 0.8, 1.2), f"λ = {C.fmt(lam, le)}",
                          packs=len(sl), source="Head, Tkachenko & Witten, EPJE 6, 99 (2001): rays near 45° in "
                          "rearranging sequential packs", rule="window_verdict(0.8, 1.2) on √λ"))
    sums = max(r[h]["sum"] for r in per for h in p["heights"])
    for h in p["heights"]:
        v, e = C.mean_sem([r[h]["peak"] for r in per])
        ix, ixe = C.mean_sem([r[h]["index"] for r in per])
        ab, abe = C.mean_sem([r[h]["abs"] for r in per])
        vp = C.window_verdict(v, e, 0.8, 1.2)
        vi = C.window_verdict(ix, ixe, hi=0.8)
        verdict = ("supported" if vp == vi == "supported" else "not supported" if "not supported" in (vp, vi)
                   else "inconclusive")
        claims.append(C.claim(f"§4.2: a point force on a rain pack spreads along two rays near ±45° (h = {h:g} d)",
                              "peak offset x_peak/h of each pack's mean floor profile (stiffness response), over packs",
                              v, e, "x_peak/h in [0.8, 1.2] and two-peak index ≤ 0.8", verdict,
                              f"two-peak index {C.fmt(ix, ixe)}; Σ|p| (mean over sources) {C.fmt(ab, abe)}; "
                              f"{per[0][h]['n']} sources per pack",
                              packs=n, source="Head, Tkachenko & Witten, EPJE 6, 99 (2001) (45° rays); paper §4.2",
                              rule="window_verdict(0.8, 1.2) on x_peak/h and (hi=0.8) on the index; supported only if both"))
    claims.append(C.claim("sum rule: the floor receives exactly the applied force (rain packs)",
                          "max |Σ p − 1| over sources", sums, None, "< 1e-9", "supported" if sums < 1e-9 else
                          "not supported", kind="verification"))
    sec = "### Per pack\n\n" + C.md_table(["seed", "h (d)", "sources", "x_peak/h", "two-peak index", "FWHM/h",
                                           "Σ|p|", "λ", "δZ (bulk)", "h·δZ", "tensile fraction",
                                           "pour + analysis (s)"], rows)
    sec += (f"\n\nPours: {sum(r['pour'] for r in per):.0f} s of LAMMPS wall time in all "
            f"({n} packs, two at a time through the campaign).")
    figure(per, p, HERE / "results" / "rain_profiles.png")
    C.write_results(HERE, "rain", claims, sec, ("rain_profiles.png",), p, time.time() - t0)
    print(C.tables([{"study": "rain", "claims": claims}]))


if __name__ == "__main__":
    main()
