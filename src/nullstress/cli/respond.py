"""``nullstress respond PACK.h5``: push grains and measure where the extra force arrives (paper §6.4)."""
from __future__ import annotations

from pathlib import Path

from ._common import add_json, add_out, check_outputs, emit, figure_path, positive, positive_int, refuse_tensile, seed

ORDER = 60

SCHEMA = """\
Output (HDF5, root attrs format="nullstress.response"):
  /sources/row, id, h (K,)  push (K,d)  linearity, contacts_changed, floor_sum, floor_abs_sum,
           above_fraction, residual (K,)              one row per source
  /profile/edges (nb+1,) centres (nb,) in units of h; floor (K,nb) per-source floor load p h/F (2D) or
           p h^2/F (3D); floor_mean, floor_sem (nb,); reference (nb,) Flamant (2D) / Boussinesq (3D)
  /cuts/depth_<f>/floor (K,nb)   load on the horizontal cut at depth f*h below the source, per unit offset/depth
  /response/d_normal_force (K,Nc)  d_wall_normal_force (K,Nw)   rows of the pack's /contacts and /walls
  /green/floor, floor_mean, floor_sem   isostatic Green function on the same sources (frictionless packs)
  /metrics attrs: every summary value, ensemble means with <name>_sem
"""


def register(sub):
    p = sub.add_parser(
        "respond", help="perturbation response: push source grains, measure the floor and interior response",
        description="Apply a small force eps*m*g to K source grains of a static pack and measure the change of "
                    "every contact and floor force, by the prestressed stiffness matrix (default; one sparse "
                    "factorisation) or by LAMMPS fix addforce with re-settling (+eps and -eps, ground truth). "
                    "Prints FWHM/h, two-peak index, peak offsets, lambda from the peaks, sum |p|, linearity, "
                    "with standard errors, beside Flamant/Boussinesq and the isostatic Green function.",
        epilog=SCHEMA, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("pack", metavar="PACK.h5", help="network file of a static pack (nullstress pack)")
    p.add_argument("--sources", type=positive_int, default=8, metavar="K", help="number of source grains; default 8")
    p.add_argument("--force", type=positive, default=1e-2, metavar="EPS",
                   help="push in units of the source's weight m g; default 1e-2")
    p.add_argument("--direction", choices=["vertical", "horizontal"], default="vertical",
                   help="push down (extra weight, default) or along +x")
    p.add_argument("--height", type=positive, default=None, metavar="H",
                   help="source height above the floor in mean diameters; default half the pile height")
    p.add_argument("--method", choices=["stiffness", "lammps"], default="stiffness",
                   help="stiffness-matrix linear response (default) or LAMMPS fix addforce")
    p.add_argument("--restart", default=None, metavar="FILE",
                   help="LAMMPS restart of the pack (keeps contact history; --method lammps)")
    p.add_argument("--resettle-ftol", type=positive, default=None, metavar="F",
                   help="--method lammps: static criterion of the ±ε re-settles, max |net force| < F m g "
                        "(default: the pack's 1e-6). The LAMMPS response carries an error ~ F/EPS: at kappa "
                        "1e6 use 1e-7 for 1e-3 agreement")
    p.add_argument("--seed", type=seed, default=0, help="seed of the source choice; default 0")
    p.add_argument("--bin", type=positive, default=0.1, metavar="DX", help="profile bin width in units of h")
    p.add_argument("--figure", type=figure_path, default=None, metavar="FIG.png",
                   help="profile figure; default beside --out with suffix .png")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run)


def run(args):
    from tqdm import tqdm

    from .. import io, response
    out = Path(args.out)
    fig = Path(args.figure) if args.figure else out.with_suffix(".png")
    log = out.with_suffix(".log") if args.method == "lammps" else None
    # the result, its figure and (lammps) its log all respect --overwrite, and none may be the input
    check_outputs([out, fig, log], args.overwrite, inputs=[args.pack, args.restart])
    if args.resettle_ftol is not None and args.method != "lammps":
        from ..errors import InputError
        raise InputError("--resettle-ftol sets the LAMMPS re-settles: add --method lammps or drop it")
    net = io.read_network(args.pack)
    refuse_tensile(net, args.pack, "respond", "the stiffness matrix and the LAMMPS re-settle use a repulsive "
                   "hooke law on touching contacts")

    def bar(items):
        return tqdm(items, desc=f"respond ({args.method})", unit="source", disable=args.json, leave=False)

    summary, tree, ens, gens = response.respond(
        net, args.sources, args.force, args.direction, height=args.height, method=args.method, seed=args.seed,
        bin_width=args.bin, progress=bar, log=log,
        restart=args.restart, resettle_ftol=args.resettle_ftol)
    tree["attrs"]["source_file"] = str(args.pack)
    io.write_h5(out, tree, kind="response", overwrite=args.overwrite)
    label = f"mu={summary['friction']:g}, {args.method}"
    response.plot_profiles(fig, {label: ens}, green=gens, lam=summary.get("lambda_meanfield"),
                           title=f"{args.pack}: {summary['sources']} sources, eps={args.force:g}")
    summary["out"] = str(out)
    summary["figure"] = str(fig)
    if args.json:
        emit(summary, True)
    else:
        flat = {k: (f"{v['value']:.4g} ± {v['sem']:.2g}" if isinstance(v, dict) else v) for k, v in summary.items()}
        emit(flat, False, title=f"nullstress respond {args.pack}")
    return 0
