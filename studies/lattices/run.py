"""Lattices (paper §2, §4, Fig. 3): the closed-form cases, reproduced by the solver and the mean field.

``python studies/lattices/run.py [--quick]``. See README.md.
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

from nullstress import isostatic as I, meanfield as MF, stress as ST  # noqa: E402
from nullstress.packing import lattices as L  # noqa: E402


def solved(net, sup, load=None):
    """The network with the §4 unidirectional forces (and the solve's residual)."""
    r = I.propagate(net, sup, load)
    return net.with_forces(r.normal_forces, r.wall_normal_forces), r


def force_error(net, fc, fw):
    """Largest |f - f_exact| over the mean weight, contacts and walls."""
    mg = net.mean_weight
    return max(np.abs(net.normal_forces - fc).max(initial=0), np.abs(net.wall_normal_forces - fw).max(initial=0)) / mg


def main():
    args = C.options(__doc__)
    p = C.load_spec(HERE, args.quick)
    t0 = time.time()
    claims, rows = [], []

    # ---- square lattice (§2): sigma^xy = 0, characteristics vertical and horizontal, forces = column loads
    net, sup = L.square_lattice(*p["square"], sides="left")
    cnt = I.count(net)
    n2, r = solved(net, sup)
    err_sq = force_error(n2, *L.square_lattice_forces(net))
    a = MF.analyse(n2, sup)
    ang = np.sort(np.abs(a["angles_deg"]))
    sxy = abs(a["sigma_support"][0, 1]) / abs(a["sigma_support"][1, 1])
    rows.append(["square", cnt["excess_total"], f"{err_sq:.1e}", f"{ang[0]:.3f}, {ang[1]:.3f}", "0, 90",
                 f"{a['ansatz_ratio']:.1e}", f"{sxy:.1e}"])
    ok = err_sq < 1e-9 and np.allclose(ang, [0, 90], atol=1e-6) and sxy < 1e-9 and cnt["excess_total"] == 0
    claims.append(C.claim("§2 square lattice: isostatic, sigma^xy = 0, stress along x = const and y = const",
                          "max |f - f_exact| / mg", err_sq, None, "0 (round-off); angles 0 and 90 deg",
                          "supported" if ok else "not supported",
                          f"excess N_c+N_w-dM = {cnt['excess_total']}, angles {ang[0]:.3g} and {ang[1]:.3g} deg, "
                          f"|sigma^xy/sigma^yy| = {sxy:.1e}", kind="verification"))

    # ---- sheared square lattice (§2 end): characteristics at any angle, here asin(shear) from the vertical
    net, sup = L.sheared_square_lattice(*p["sheared"], shear=p["shear"], sides="left")
    n2, r = solved(net, sup)
    a = MF.analyse(n2, sup)
    exp_angle = np.degrees(np.arcsin(p["shear"]))          # the column bond leans by asin(shear)
    ang = np.sort(np.abs(a["angles_deg"]))
    d_ang = abs(ang[0] - exp_angle)
    rows.append(["sheared", "", f"{r.residual_mg:.1e} (residual)", f"{ang[0]:.3f}, {ang[1]:.3f}",
                 f"{exp_angle:.3f}, 90", f"{a['ansatz_ratio']:.1e}", ""])
    claims.append(C.claim("§2 sheared square lattice: characteristics along the leaning columns and the rows",
                          "characteristic angle - asin(shear) (deg)", d_ang, None,
                          f"0: angles {exp_angle:.4g} and 90 deg",
                          "supported" if d_ang < 1e-6 and abs(ang[1] - 90) < 1e-6 else "not supported",
                          f"measured {ang[0]:.6g} and {ang[1]:.6g} deg at shear {p['shear']}", kind="verification"))

    # ---- triangular lattice at ±30° (§4): lambda = tan^2 30° = 1/3, forces linear in depth
    th = np.radians(p["triangular_angle_deg"])
    net, sup = L.triangular_lattice(*p["triangular"], angle=th)
    n2, r = solved(net, sup)
    err_tr = force_error(n2, *L.triangular_lattice_forces(net))
    a = MF.analyse(n2, sup)
    lam = a["lambda"]
    rows.append(["triangular", "", f"{err_tr:.1e}", ", ".join(f"{x:.3f}" for x in a["angles_deg"]),
                 f"±{p['triangular_angle_deg']:g}", f"{a['ansatz_ratio']:.1e}", ""])
    claims.append(C.claim("§4 triangular lattice (supports at ±30°): lambda = tan^2(30°) = 1/3, exact forces",
                          "lambda = tau^011/tau^000", lam, None, f"{np.tan(th) ** 2:.6g}",
                          "supported" if abs(lam - np.tan(th) ** 2) < 1e-9 and err_tr < 1e-9 else "not supported",
                          f"max |f - f_exact|/mg = {err_tr:.1e}, cone half-angle {a['cone_half_angle_deg']:.6g} deg, "
                          f"Ansatz ratio {a['ansatz_ratio']:.1e} (one grain per cell: exact)", kind="verification"))

    # ---- buckled square lattice, Fig. 3 (§4): bottom forces oscillate; mean field exact over whole cells
    ncx, ncy = p["buckled_cells"]
    net, sup = L.buckled_square_lattice(ncx, ncy, np.radians(p["buckle_deg"]))
    K = net.metadata["K"]
    lev, site = np.arange(net.n_grains) // K, np.arange(net.n_grains) % K
    results_fig3 = {}
    for load_name, load in (("vertical", (0.0, -1.0)), ("horizontal", (1.0, 0.0))):
        bf = np.zeros_like(net.body_forces)
        bf[lev == lev.max()] = load                         # uniform load on the top level (Fig. 3)
        bf[net.fixed] = 0.0
        n2, r = solved(net, sup, bf)
        fl = np.nonzero(n2.fixed)[0]
        fl = fl[np.argsort(n2.positions[fl, 0])]
        Fb = -ST.applied_forces(n2)[fl]                     # force the pack puts on each bottom site

        def err(w):
            m = MF.mean_field(n2, sup, ST.Region("r", w.astype(float), 1.0))
            return np.linalg.norm(m.sigma_love - m.sigma_meanfield) / np.linalg.norm(m.sigma_meanfield)

        mid = max(1, lev.max() // 2)
        whole = max(err((lev >= mid) & (lev < mid + 2)), err((lev >= mid) & (lev < mid + 2) & (site < 2)))
        partial = min(err((lev >= mid) & (lev < mid + 2) & (site < 1)), err((lev >= mid) & (lev < mid + 2) & (site < 3)))
        results_fig3[load_name] = (Fb, whole, partial, n2)
    Fb, whole_v, partial_v, n2v = results_fig3["vertical"]
    osc = np.abs(Fb[:, 0]).min() / np.abs(Fb[:, 1]).mean()
    # how the oscillation depends on depth: the same lattice with half the cells in height
    nh, sh = L.buckled_square_lattice(ncx, max(1, ncy // 2), np.radians(p["buckle_deg"]))
    lh = np.arange(nh.n_grains) // nh.metadata["K"]
    bh = np.zeros_like(nh.body_forces)
    bh[lh == lh.max()] = (0.0, -1.0)
    bh[nh.fixed] = 0.0
    rh = I.propagate(nh, sh, bh)
    Fh = -ST.applied_forces(nh.with_forces(rh.normal_forces, rh.wall_normal_forces))[nh.fixed]
    osc_half = np.abs(Fh[:, 0]).min() / np.abs(Fh[:, 1]).mean()
    alternates = bool(np.all(np.sign(Fb[:-1, 0]) == -np.sign(Fb[1:, 0])))
    whole_h, partial_h = results_fig3["horizontal"][1:3]
    a = MF.analyse(n2v, sup)
    rows.append(["buckled (Fig. 3)", "", f"{n2v.max_residual():.1e} (residual)",
                 ", ".join(f"{x:.3f}" for x in a["angles_deg"]), "", f"{a['ansatz_ratio']:.3f}", ""])
    claims.append(C.claim("Fig. 3: under a vertical load the bottom forces of the buckled lattice oscillate left/right",
                          "min |F_x| / mean F_y on the bottom sites", osc, None, "> 0, alternating signs",
                          "supported" if osc > 0.01 and alternates else "not supported",
                          f"signs alternate: {alternates}; vertical part equal on every site to "
                          f"{np.ptp(Fb[:, 1]) / np.abs(Fb[:, 1]).mean():.1e} (relative spread). The oscillation grows linearly "
                          f"with the depth of the lattice: {osc_half:.4g} with {max(1, ncy // 2)} cells in height, "
                          f"{osc:.4g} with {ncy} (the paper does not say how large it is)", kind="verification"))
    worst_whole, best_partial = max(whole_v, whole_h), min(partial_v, partial_h)
    claims.append(C.claim("§4 (Fig. 3): the mean field rho Fbar tau is exact over whole cells, not over partial ones",
                          "|sigma_Love - rho Fbar tau| / |rho Fbar tau|, whole cells (worst of vertical, horizontal load)",
                          worst_whole, None, "0 over whole cells; > 0 over partial cells",
                          "supported" if worst_whole < 1e-9 and best_partial > 1e-3 else "not supported",
                          f"partial cells (1 or 3 sites across): smallest error {best_partial:.3g}; the paper's "
                          f"Ansatz inequality (each contact at its supported grain) gives {a['ansatz_ratio']:.3g} "
                          "over the bulk, a stricter test that is not zero even over whole cells", kind="verification"))

    # ---- figure: the Fig. 3 lattice's force network and its bottom forces
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.5))
    from nullstress import plots
    plots.force_network(ax[0], n2v, title=f"buckled lattice, {p['buckle_deg']:g}°, load on top")
    xs = n2v.positions[fl, 0]
    ax[0].quiver(xs, n2v.positions[fl, 1], Fb[:, 0], Fb[:, 1], color="r", scale=None, width=0.006)
    ax[1].bar(np.arange(len(fl)) - 0.2, Fb[:, 0], 0.4, label="F_x on bottom site")
    ax[1].bar(np.arange(len(fl)) + 0.2, -Fb[:, 1], 0.4, label="-F_y on bottom site")
    ax[1].set_xlabel("bottom site (left to right)"); ax[1].legend(); ax[1].set_title("Fig. 3: unequal bottom forces")
    figs = [C.savefig(fig, HERE, "fig3_buckled.png")]

    sec = "### Lattices\n\n" + C.md_table(
        ["lattice", "excess", "max force error / mg", "characteristic angles (deg)", "expected", "Ansatz ratio",
         "|sigma^xy/sigma^yy|"], rows)
    sec += (f"\n\nFig. 3 lattice, |sigma_Love - rho Fbar tau|/|rho Fbar tau|: whole cells {whole_v:.1e} (vertical load), "
            f"{whole_h:.1e} (horizontal); partial cells {partial_v:.3g} (vertical), {partial_h:.3g} (horizontal).")
    C.write_results(HERE, "lattices", claims, sec, figs, p, time.time() - t0)
    print(C.tables([{"study": "lattices", "claims": claims}]))


if __name__ == "__main__":
    main()
