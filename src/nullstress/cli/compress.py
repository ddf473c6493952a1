"""``nullstress compress``: compression-induced contacts (§6.3).

Compression file (``io.write_h5(kind="compression")``)::

    /            attrs: format="nullstress.compression", version=1, units="lj", source, method="gravity",
                        margin, dim, friction, grains, seed, reference_gravity, reference_stiffness,
                        reference_gamma_overlap(_all), reference_dZ_global, g_contact, g_contact_window,
                        packing_fraction_ref
    /steps/<column> (K,)   one row per compression step: gravity_factor, gravity, gamma_overlap (bulk
                           <overlap / (R_i + R_j)>), gamma_overlap_all (all contacts), gamma_height, Z_bulk,
                           dZ (Z_bulk - 2d), excess_per_grain ((N_c + N_w - dM)/M), dZ_global (2 x excess),
                           packing_fraction, pressure (tr sigma / d, bulk Love stress), bulk_grains, contacts,
                           wall_contacts, max_residual_mg, centre_height, rigidity_length(_measured)
    /fit         attrs: A, beta, beta_err, logA_err, chi2, dof, n_points (dZ_global = A gamma_overlap_all^beta)
                        and the same with prefix bulk_ (dZ = A gamma_overlap^beta)
    /near/h_lo, /near/h_hi, /near/g, /near/Z_cumulative (B,)   near-contact table of the reference pack
    /rigidity/stepNNN/sizes, M, N_ext, N_0, windows (S,)   window means per size;
                 attrs: dZ, length (scaling estimate), length_measured (N_0 = 0 crossing), a, b
    /depth/stepNNN/height, grains, gamma, dZ (L,)   bulk slabs 2 diameters thick (compression.depth_profile);
                 /fit attrs slabs_* fit dZ = A gamma^beta over the slabs of all steps
"""
from __future__ import annotations

from ._common import add_json, add_out, check_outputs, emit, figure_path, nonnegative, positive_int, refuse_tensile

ORDER = 60


def _floats(text, flag):
    from ..errors import InputError
    try:
        vals = [float(t) for t in str(text).split(",") if t.strip()]
    except ValueError:
        vals = []
    if not vals:
        raise InputError(f"{flag} {text!r}: expected comma-separated numbers, e.g. {flag} 1e-3,3e-3,1e-2")
    return vals


def register(sub):
    p = sub.add_parser("compress", help="compress a pack by steps of gravity; dZ vs strain, rigidity length",
                       description="Compress a settled pack in steps (raising gravity = lowering kappa), re-settle "
                                   "each step to the static criterion, measure strain, bulk Z - 2d, isostatic "
                                   "excess, packing fraction, pressure, and fit dZ = A gamma^beta (paper §6.3).")
    p.add_argument("pack", metavar="PACK.h5")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--strain-steps", metavar="S1,S2,...", help="target strains (mean overlap per contact distance)")
    g.add_argument("--gravity-factors", metavar="G1,G2,...", help="gravity at each step relative to the pack's")
    p.add_argument("--margin", type=nonnegative, default=3.0, help="bulk margin in mean diameters (default 3)")
    p.add_argument("--no-rigidity", action="store_true", help="skip the subregion counting")
    p.add_argument("--max-steps", type=positive_int, default=None, help="LAMMPS step budget of each re-settle")
    p.add_argument("--figure", type=figure_path, metavar="FIG.png", help="dZ against gamma on log axes, with the 4 gamma line and the fit")
    p.add_argument("--networks", metavar="PREFIX", help="also write each step's network to PREFIX_kNN.h5")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run_compress)


def _check_png(path, overwrite, inputs=()):
    from ..io import check_output_path
    if path:
        check_output_path(path, overwrite, inputs=inputs)


def run_compress(args):
    from .. import compression, contacts, io
    kw = ({"strain_steps": _floats(args.strain_steps, "--strain-steps")} if args.strain_steps
          else {"gravity_factors": _floats(args.gravity_factors, "--gravity-factors")})
    nets = [f"{args.networks}_k{k:02d}.h5" for k in range(len(next(iter(kw.values()))))] if args.networks else []
    check_outputs([args.out, args.figure, *nets], args.overwrite, inputs=[args.pack])
    net = io.read_network(args.pack)
    refuse_tensile(net, args.pack, "compress", "it re-settles the pack in LAMMPS with a repulsive hooke law")
    kw = ({"strain_steps": _floats(args.strain_steps, "--strain-steps")} if args.strain_steps
          else {"gravity_factors": _floats(args.gravity_factors, "--gravity-factors")})
    res = compression.compress(net, margin=args.margin, rigidity=not args.no_rigidity, max_steps=args.max_steps,
                               **kw)
    near = contacts.near_contacts(net, margin=args.margin)   # the pack as given: the §6.3 prediction
    tree = compression.to_tree(res, source=args.pack)
    tree["attrs"].update({"g_contact": near.g_contact(), "g_contact_window": float(near.h_edges[1]),
                          "packing_fraction_ref": near.packing_fraction})
    tree["near"] = near.table()
    io.write_h5(args.out, tree, kind="compression", overwrite=args.overwrite)
    if args.networks:
        for k, n in enumerate(res.networks):
            io.write_network(f"{args.networks}_k{k:02d}.h5", n, overwrite=args.overwrite)
    if args.figure:
        compression_figure(res, near, args.figure)
    s = {"file": args.out}
    s.update(res.summary())
    s["g_contact"] = near.g_contact()
    s["prediction_paper_per_gamma"] = float(contacts.predicted_delta_z(near.packing_fraction, near.g_contact(), 1.0,
                                                                        net.dim, "paper"))
    emit(s, args.json, title=f"nullstress compress {args.pack}")
    return 0


def compression_figure(res, near, path):
    """δZ against γ on log axes: measured (whole pack and bulk), 4γ, the §6.3 prediction, the fit."""
    import numpy as np
    from .. import contacts, plots
    t = res.table()
    fig, ax = plots.figure(figsize=(5, 4))
    g = t["gamma_overlap_all"]
    ok = t["dZ_global"] > 0
    ax.loglog(g[ok], t["dZ_global"][ok], "o", label="measured, whole pack: 2(N_c+N_w-dM)/M")
    okb = t["dZ"] > 0
    ax.loglog(t["gamma_overlap"][okb], t["dZ"][okb], "s", mfc="none", label="measured, bulk: Z - 2d")
    gg = np.logspace(np.log10(max(g.min(), 1e-6)) - 0.3, np.log10(g.max()) + 0.3, 50)
    ax.loglog(gg, 4 * gg, "k--", label="4γ (paper, 3D)")
    d = res.parameters["dim"]
    ax.loglog(gg, contacts.predicted_delta_z(near.packing_fraction, near.g_contact(), gg, d, "paper"), "k:",
              label=f"{2 if d == 2 else 6}φg(2R)γ, g={near.g_contact():.2g}")
    f = res.fit
    if np.isfinite(f.get("beta", np.nan)):
        ax.loglog(gg, f["A"] * gg ** f["beta"], "C0-", label=f"fit β = {f['beta']:.2f} ± {f['beta_err']:.2f}")
    ax.set_xlabel("γ (mean overlap / contact distance)")
    ax.set_ylabel("δZ")
    ax.legend(fontsize=7)
    plots.save(fig, path)
