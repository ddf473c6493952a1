"""Jamming calibration: z - z_c and G/B of periodic frictionless packs without gravity (O'Hern et al. 2003).

``python studies/jamming/run.py [--quick]``. See README.md.

Frictionless bidisperse (1:1.4) disks in a fully periodic square box, no gravity, compressed above jamming
and brought down to each target pressure by FIRE at constant box
(:func:`nullstress.packing.isotropic.isotropic_series`); per pack, rattlers removed, the excess contact
number over the isostatic count and the bulk and shear moduli from the prestressed stiffness matrix
(:func:`nullstress.moduli.moduli`). Per seed: the exponents of z - z_iso against p / k_n and against
φ - φ_c (φ_c and the exponent of p from the fit p = A (φ - φ_c)^α), and the slope of log(G/B) against
log(z - z_iso). Errors: standard errors over seeds (independent packs).
"""

import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import claims as C  # noqa: E402

from nullstress import io, moduli as MO  # noqa: E402
from nullstress.network import ContactNetwork  # noqa: E402
from nullstress.packing.isotropic import IsotropicParams, isotropic_series  # noqa: E402

# the independent checker beside the checkout (as tests/helpers.netcheck_path), or the shared copy
NETCHECK = next((q for q in (HERE.parents[2] / "shared" / "tools" / "netcheck.py",
                             Path("/work/shared/tools/netcheck.py")) if q.exists()), HERE / "no-netcheck")


def fit_jamming_point(phi, p):
    """``p = A (φ - φ_c)^α`` by least squares in log p (scipy ``curve_fit``), ``φ_c`` below every φ;
    returns ``(φ_c, α)``, or ``(nan, nan)`` if it does not converge."""
    from scipy.optimize import curve_fit
    phi, p = np.asarray(phi, float), np.asarray(p, float)
    lin = np.polyfit(p, phi, 1)  # harmonic start: φ = φ_c + p / A
    x0 = [math.log(1 / lin[0]), min(lin[1], phi.min() - 1e-5), 1.0]
    try:
        par, _ = curve_fit(lambda x, la, pc, a: la + a * np.log(np.maximum(x - pc, 1e-300)), phi, np.log(p),
                           p0=x0, bounds=([-50, phi.min() - 0.1, 0.2], [50, phi.min() - 1e-7, 5.0]), maxfev=20000)
    except (RuntimeError, ValueError):
        return float("nan"), float("nan")
    return float(par[1]), float(par[2])


def netcheck(net, tmp):
    """Write ``net`` and run the independent checker; its JSON line (None when the checker is absent)."""
    if not NETCHECK.exists():
        return None
    path = Path(tmp) / "pack.h5"
    path.unlink(missing_ok=True)
    io.write_network(path, net)
    out = subprocess.run([sys.executable, str(NETCHECK), str(path)], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"netcheck failed on a jamming pack: {out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.replace("NaN", "null"))


def triangular_check(k=100.0, overlap=1e-2):
    """Relative error of the moduli of the periodic triangular lattice against B = √3k/2 + p/2,
    G = √3k/4 - 3p/4 (the lattice derivation in tests/test_moduli.py)."""
    nx = ny = 6
    x = np.array([[i + 0.5 * (j % 2), math.sqrt(3) / 2 * j] for j in range(ny) for i in range(nx)])
    L = np.array([nx, ny * math.sqrt(3) / 2])
    dx = x[None] - x[:, None]
    dx -= L * np.round(dx / L)
    i, j = np.nonzero(np.triu(np.abs(np.linalg.norm(dx, axis=2) - 1) < 1e-9, 1))
    net = ContactNetwork.from_arrays(x, np.full(len(x), (1 + overlap) / 2), box_lo=[0, 0], box_hi=L,
                                     periodic=[True, True], pairs=np.stack([i, j], 1),
                                     metadata={"k_n": k, "friction": 0.0})
    net = net.replace(normal_forces=np.full(net.n_contacts, k * overlap))
    m = MO.moduli(net)
    p = math.sqrt(3) * k * overlap
    return max(abs(m.bulk / (math.sqrt(3) * k / 2 + p / 2) - 1), abs(m.shear / (math.sqrt(3) * k / 4 - 3 * p / 4) - 1))


def crossing_contacts(net):
    """Contacts whose minimum-image branch vector differs from the raw position difference (they cross a
    periodic boundary), per axis."""
    raw = net.positions[net.pairs[:, 1]] - net.positions[net.pairs[:, 0]]
    return [int(np.sum(np.abs(raw[:, a] - net.branch_vectors[:, a]) > 1e-9)) for a in range(net.dim)]


def measure_seed(p, seed, pressures, normal, checks, tmp):
    """One pack (seed) at every pressure with the ``normal`` contact law: per point z, z − z_iso, p/k_n, φ
    (and the moduli for hooke contacts); per seed the fits. ``checks``: a list to append each file's
    netcheck line to, or None."""
    t = time.time()
    prm = IsotropicParams(dim=p["dim"], grains=p["grains"], seed=seed, stiffness=p["stiffness"],
                          radii=p["radii"], aspect=p["aspect"], normal=normal)
    nets = isotropic_series(pressures, params=prm, phi_start=p["phi_start"])
    pts = []
    for P, net in zip(pressures, nets):
        md = net.metadata
        q = {"P": P, "p_kn": md["pressure_over_kn"], "phi": md["iso_phi"], "res": md["static_residual"],
             "fire": md["fire_iterations"], "cross": crossing_contacts(net),
             "periodic": bool(np.all(net.periodic)), "walls": int(net.n_walls)}
        if normal == "hooke":
            m, m0 = MO.moduli(net), MO.moduli(net, prestress=False)
            q.update({"N": m.grains, "z": m.z, "dz": m.z - m.z_iso, "B": m.bulk / m.k_n, "G": m.shear / m.k_n,
                      "GB": m.ratio, "GB0": m0.ratio})
        else:  # the count moduli() makes (no stiffness matrix for hertz contacts)
            core, z, z_iso = MO.periodic_excess(net)
            q.update({"N": core.n_grains, "z": z, "dz": z - z_iso})
        pts.append(q)
        if checks is not None:
            checks.append(netcheck(net, tmp))
    phi_c, alpha = fit_jamming_point([q["phi"] for q in pts], [q["p_kn"] for q in pts])
    for q in pts:
        q["dphi"] = q["phi"] - phi_c
    b_p, _ = C.fit_power([q["p_kn"] for q in pts], [q["dz"] for q in pts])
    b_phi, _ = C.fit_power([q["dphi"] for q in pts], [q["dz"] for q in pts])
    hi = pts[1:] if len(pts) > 3 else pts  # without the lowest pressure (finite-size check)
    b_p_hi, _ = C.fit_power([q["p_kn"] for q in hi], [q["dz"] for q in hi])
    rec = {"seed": seed, "normal": normal, "phi_c": phi_c, "alpha": alpha, "beta_p": b_p, "beta_p_upper": b_p_hi,
           "beta_phi": b_phi, "points": pts}
    if normal == "hooke":
        rec["slope_GB"], _ = C.fit_power([q["dz"] for q in pts], [q["GB"] for q in pts])
        rec["slope_GB0"], _ = C.fit_power([q["dz"] for q in pts], [q["GB0"] for q in pts])
    rec["seconds"] = time.time() - t
    print(f"jamming {normal} seed {seed}: {rec['seconds']:.0f} s, φ_c {phi_c:.5f}, α {alpha:.3f}, β_p {b_p:.3f}, "
          f"β_φ {b_phi:.3f}" + (f", G/B slope {rec['slope_GB']:.3f}" if normal == "hooke" else ""),
          file=sys.stderr, flush=True)
    return rec


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    pressures = [float(x) for x in p["pressures"]]
    per, rows, checks = [], [], []
    with tempfile.TemporaryDirectory(prefix="jamming-") as tmp:
        for seed in p["seeds"]:
            rec = measure_seed(p, seed, pressures, "hooke", checks if seed == p["seeds"][0] else None, tmp)
            per.append(rec)
            for q in rec["points"]:
                rows.append([seed, f"{q['P']:g}", f"{q['p_kn']:.3e}", f"{q['phi']:.5f}", f"{q['dphi']:.2e}",
                             q["N"], f"{q['z']:.4f}", f"{q['dz']:.4f}", f"{q['B']:.4f}", f"{q['G']:.4f}",
                             f"{q['GB']:.4f}", f"{q['GB0']:.4f}", f"{q['res']:.1e}", q["fire"],
                             f"{q['cross'][0]}/{q['cross'][1]}"])
        hz = p.get("hertz")
        hper = [measure_seed(p, seed, pressures, "hertz", None, tmp) for seed in (hz or {}).get("seeds", [])]

    n = len(per)
    allpts = [q for r in per for q in r["points"]]
    claims = []
    src = "O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003) (jamming literature, not the paper)"

    def negative_control(key, v, e, lo, hi, verdict):
        """The harmonic row's rule applied to the Hertzian packs (the README's addendum): the row keeps its
        verdict only if the rule rejects them (not supported); otherwise it is inconclusive. Returns the
        verdict and the note's sentence."""
        if not hper:
            return verdict, ""
        vh, eh = C.mean_sem([r[key] for r in hper])
        ctl = C.window_verdict(vh, eh, lo, hi)
        sep = abs(v - vh) / math.hypot(e, eh)
        note = (f"; negative control (the Hertzian packs, {len(hper)} seeds, the same fit): {C.fmt(vh, eh)}, "
                f"by this row's rule {ctl}, {sep:.1f} standard errors from this row's value")
        return (verdict if ctl == "not supported" else "inconclusive"), note

    v, e = C.mean_sem([r["beta_p"] for r in per])
    verdict, ctl = negative_control("beta_p", v, e, 0.4, 0.6, C.window_verdict(v, e, 0.4, 0.6))
    claims.append(C.claim(
        "calibration (jamming literature): z − z_c ∝ p^(1/2) in periodic frictionless packs without gravity (2D)",
        "exponent β of z − z_iso = A (p/k_n)^β (rattlers removed), fitted per pack over "
        f"{len(pressures)} pressures", v, e, "β in [0.4, 0.6] (1/2 for harmonic contacts, p ∝ Δφ)",
        verdict, f"p/k_n from {min(q['p_kn'] for q in allpts):.2g} to "
        f"{max(q['p_kn'] for q in allpts):.2g}; N = {p['grains']} {p['radii']} disks; without the lowest "
        f"pressure (N² p/k_n larger): {C.fmt(*C.mean_sem([r['beta_p_upper'] for r in per]))}" + ctl, packs=n,
        source=src, rule="window_verdict(0.4, 0.6) on β" + (", and the same rule rejects the Hertzian packs "
                                                              "(else inconclusive)" if hper else "")))
    v, e = C.mean_sem([r["beta_phi"] for r in per])
    claims.append(C.claim(
        "calibration (jamming literature): z − z_c ∝ Δφ^(1/2) in periodic frictionless packs without gravity (2D)",
        "exponent of z − z_iso = A (φ − φ_c)^β, φ_c per pack from p = A (φ − φ_c)^α", v, e, "β in [0.4, 0.6]",
        C.window_verdict(v, e, 0.4, 0.6), "", packs=n, source=src, rule="window_verdict(0.4, 0.6) on β"))
    v, e = C.mean_sem([r["alpha"] for r in per])
    verdict, ctl = negative_control("alpha", v, e, 0.8, 1.2, C.window_verdict(v, e, 0.8, 1.2))
    claims.append(C.claim(
        "calibration (jamming literature): p ∝ Δφ for harmonic contacts (2D)",
        "exponent α of p/k_n = A (φ − φ_c)^α (three-parameter fit per pack)", v, e, "α in [0.8, 1.2] (1 for harmonic)",
        verdict, ctl[2:], packs=n, source=src, rule="window_verdict(0.8, 1.2) on α" + (
            ", and the same rule rejects the Hertzian packs (else inconclusive)" if hper else "")))
    v, e = C.mean_sem([r["phi_c"] for r in per])
    claims.append(C.claim(
        "calibration (jamming literature): bidisperse 1:1.4 disks jam at φ_c ≈ 0.842",
        "φ_c of the fit p = A (φ − φ_c)^α, per pack", v, e, "φ_c in [0.83, 0.85] (0.8415 for N → ∞; "
        "finite packs scatter by ~0.005)", C.window_verdict(v, e, 0.83, 0.85), "", packs=n, source=src,
        rule="window_verdict(0.83, 0.85) on φ_c"))
    v, e = C.mean_sem([r["slope_GB"] for r in per])
    v0, e0 = C.mean_sem([r["slope_GB0"] for r in per])
    claims.append(C.claim(
        "calibration (jamming literature): G/B ∝ z − z_c in periodic frictionless packs (2D)",
        "slope of log(G/B) against log(z − z_iso) (stiffness-matrix moduli with prestress), per pack", v, e,
        "slope in [0.7, 1.3] (1)", C.window_verdict(v, e, 0.7, 1.3),
        f"without the prestress terms (unstressed network of the same contacts): {C.fmt(v0, e0)}; "
        f"{sum(q['GB'] <= 0 for q in allpts)} of {len(allpts)} packs with G ≤ 0 (left out of the log fit); "
        f"G/B from {min(q['GB'] for q in allpts):.3g} to {max(q['GB'] for q in allpts):.3g}",
        packs=n, source="Ellenbroek, van Hecke & van Saarloos, PRE 80, 061307 (2009); O'Hern et al. 2003",
        rule="window_verdict(0.7, 1.3) on the slope"))
    if hper:
        hsrc = ("O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003): harmonic and Hertzian contacts, p ∝ Δφ^α "
                "(α = 1, 3/2), z − z_c ∝ Δφ^(1/2) for both (jamming literature, not the paper)")
        hpts = [q for r in hper for q in r["points"]]
        for key, what, lo, hi, exp, role in (
                ("alpha", "exponent α of p/k_n = A (φ − φ_c)^α (three-parameter fit per pack)", 1.3, 1.7,
                 "p ∝ Δφ^(3/2)", "the negative control of the harmonic α row"),
                ("beta_phi", "exponent of z − z_iso = A (φ − φ_c)^β, φ_c per pack from p = A (φ − φ_c)^α", 0.4, 0.6,
                 "z − z_c ∝ Δφ^(1/2) (as for harmonic contacts)", "the positive control of the harmonic β (Δφ) row"),
                ("beta_p", "exponent β of z − z_iso = A (p/k_n)^β (rattlers removed), fitted per pack over "
                 f"{len(pressures)} pressures", 0.25, 0.4, "z − z_c ∝ p^(1/3)",
                 "the negative control of the harmonic β (p) row")):
            v, e = C.mean_sem([r[key] for r in hper])
            claims.append(C.claim(
                f"calibration (jamming literature), Hertzian contacts: {exp} in periodic frictionless packs without "
                "gravity (2D)", what + " (LAMMPS hertz, f = k_n sqrt(δ/d) δ)", v, e, f"in [{lo}, {hi}]",
                C.window_verdict(v, e, lo, hi), f"{role} (README addendum); p/k_n "
                f"from {min(q['p_kn'] for q in hpts):.2g} to {max(q['p_kn'] for q in hpts):.2g}", packs=len(hper),
                source=hsrc, rule=f"window_verdict({lo}, {hi})"))
        hworst = max(q["res"] for q in hpts)
        claims.append(C.claim(
            "periodic Hertzian jamming packs are static (no gravity: relative to the mean contact force)",
            "max over packs of max |net force| / mean contact force", hworst, None, "< 1e-6 (ftol)",
            "supported" if hworst < 1e-6 else "not supported", f"{len(hpts)} packs", kind="verification"))
    worst = max(q["res"] for q in allpts)
    claims.append(C.claim(
        "periodic jamming packs are static (no gravity: relative to the mean contact force)",
        "max over packs of max |net force| / mean contact force", worst, None, "< 1e-6 (ftol)",
        "supported" if worst < 1e-6 else "not supported", f"{len(allpts)} packs", kind="verification"))
    per_ok = all(q["periodic"] and q["walls"] == 0 for q in allpts)
    cross = min(min(q["cross"]) for q in allpts)
    claims.append(C.claim(
        "periodic jamming packs keep their contacts across both periodic boundaries",
        "fewest contacts crossing the x or the y boundary in any pack (periodic in both, no walls)", cross, None,
        "> 0, periodic in both directions", "supported" if per_ok and cross > 0 else "not supported",
        kind="verification"))
    if checks and checks[0] is not None:
        nerr = max(c["normal_unit_err"] for c in checks)
        fmin = min(c["min_normal_force"] for c in checks)
        tan = max(c["max_tangential_over_normal"] for c in checks)
        claims.append(C.claim(
            "jamming pack files pass the independent checker (shared/tools/netcheck.py)",
            "max |normal| − 1 error over the files of the first seed", nerr, None,
            "< 1e-12, every force compressive, no tangential force",
            "supported" if nerr < 1e-12 and fmin > 0 and tan == 0 else "not supported",
            f"{len(checks)} files; min normal force {fmin:.3g}; netcheck's residual is per mean body force, "
            "which is zero without gravity (it prints NaN): the static row above measures it per contact force",
            kind="verification"))
    terr = triangular_check()
    claims.append(C.claim(
        "moduli: the periodic triangular lattice gives B = √3k/2 + p/2, G = √3k/4 − 3p/4",
        "max relative error of B and G (k = 100, overlap 0.01)", terr, None, "< 1e-10",
        "supported" if terr < 1e-10 else "not supported", kind="verification"))

    figs = ()
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 3 if hper else 2, figsize=(15 if hper else 10, 4))
        for r in hper:  # the Hertzian control: the same Δφ law (left), another p law (right)
            ax[0].loglog([q["dphi"] for q in r["points"]], [q["dz"] for q in r["points"]], "s:", ms=3, color="0.6",
                         label="Hertzian" if r is hper[0] else None)
            ax[2].loglog([q["p_kn"] for q in r["points"]], [q["dz"] for q in r["points"]], "s:", ms=3, color="0.6",
                         label="Hertzian" if r is hper[0] else None)
        for r in per:
            if hper:
                ax[2].loglog([q["p_kn"] for q in r["points"]], [q["dz"] for q in r["points"]], "o-", ms=4, color="C0",
                             label="harmonic" if r is per[0] else None)
            dphi = np.array([q["dphi"] for q in r["points"]])
            ax[0].loglog(dphi, [q["dz"] for q in r["points"]], "o-", ms=4, label=f"seed {r['seed']}")
            ax[1].loglog([q["dz"] for q in r["points"]], [q["GB"] for q in r["points"]], "o-", ms=4)
        x = np.array([q["dphi"] for q in allpts if q["dphi"] > 0])
        if len(x):
            xs = np.geomspace(x.min(), x.max(), 10)
            c0 = np.median([q["dz"] / q["dphi"] ** 0.5 for q in allpts if q["dphi"] > 0 and q["dz"] > 0])
            ax[0].loglog(xs, c0 * xs ** 0.5, "k--", label="∝ Δφ^½")
        dz = np.array([q["dz"] for q in allpts if q["dz"] > 0])
        if len(dz):
            zs = np.geomspace(dz.min(), dz.max(), 10)
            ax[1].loglog(zs, np.median([q["GB"] / q["dz"] for q in allpts if q["dz"] > 0]) * zs, "k--",
                         label="∝ Δz")
        if hper:
            for arm, slope, ls in ((allpts, 0.5, "k--"), ([q for r in hper for q in r["points"]], 1 / 3, "k-.")):
                ps = np.array([q["p_kn"] for q in arm])
                xs = np.geomspace(ps.min(), ps.max(), 10)
                c = np.median([q["dz"] / q["p_kn"] ** slope for q in arm if q["dz"] > 0])
                ax[2].loglog(xs, c * xs ** slope, ls, label=f"∝ p^{'½' if slope == 0.5 else '⅓'}")
            ax[2].set(xlabel="p / k_n", ylabel="z − z_iso", title="the pressure exponent: 1/2 harmonic, 1/3 Hertzian")
            ax[2].legend(fontsize=7)
        ax[0].set(xlabel="φ − φ_c", ylabel="z − z_iso", title=f"N = {p['grains']}, {p['radii']}")
        ax[1].set(xlabel="z − z_iso", ylabel="G / B", title="stiffness-matrix moduli")
        from matplotlib.ticker import NullFormatter
        for a in ax:
            a.xaxis.set_minor_formatter(NullFormatter())
            a.yaxis.set_minor_formatter(NullFormatter())
        ax[0].legend(fontsize=7)
        ax[1].legend(fontsize=7)
        figs = (C.savefig(fig, HERE, "jamming.png"),)
    except ImportError:
        pass

    sec = ("### Per pack\n\nz, B, G of the rattler-free network (grains with ≥ d + 1 contacts); z_iso = "
           "2 (d (N − 1) + 1) / N; B, G in units of k_n; G/B₀ without the prestress terms; residual = max "
           "|net force| / mean contact force; crossing = contacts across the x / y periodic boundary.\n\n"
           + C.md_table(["seed", "P target (m g/d)", "p/k_n", "φ", "φ − φ_c", "N", "z", "z − z_iso", "B/k_n",
                         "G/k_n", "G/B", "G/B₀", "residual", "FIRE steps", "crossing"], rows)
           + "\n\n### Per seed\n\n"
           + C.md_table(["seed", "φ_c", "α", "β (p)", "β (p), upper pressures", "β (Δφ)", "slope G/B", "slope G/B₀", "seconds"],
                        [[r["seed"], f"{r['phi_c']:.5f}", f"{r['alpha']:.3f}", f"{r['beta_p']:.3f}",
                          f"{r['beta_p_upper']:.3f}", f"{r['beta_phi']:.3f}", f"{r['slope_GB']:.3f}", f"{r['slope_GB0']:.3f}",
                          f"{r['seconds']:.0f}"] for r in per])
           + ("\n\n### Per seed, Hertzian contacts (the negative control)\n\n"
              + C.md_table(["seed", "φ_c", "α", "β (p)", "β (p), upper pressures", "β (Δφ)", "z − z_iso by pressure",
                            "seconds"],
                           [[r["seed"], f"{r['phi_c']:.5f}", f"{r['alpha']:.3f}", f"{r['beta_p']:.3f}",
                             f"{r['beta_p_upper']:.3f}", f"{r['beta_phi']:.3f}",
                             ", ".join(f"{q['dz']:.4f}" for q in r["points"]), f"{r['seconds']:.0f}"] for r in hper])
              if hper else ""))
    C.write_results(HERE, "jamming", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "jamming", "claims": claims}]))


if __name__ == "__main__":
    main()
