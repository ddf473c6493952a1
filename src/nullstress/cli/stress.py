"""``nullstress stress``: coarse-grained stress fields to an HDF5 file."""
from __future__ import annotations

from ..errors import InputError
from ._common import add_json, add_out, emit
from .meanfield import load_support

ORDER = 51


def register(sub):
    from ..isostatic import support_rule_names   # the registry of support rules: one place to add one
    q = sub.add_parser("stress", help="coarse-grained stress fields (MercuryCG kernel) to an HDF5 file",
                       description="Coarse-grain the Love stress (all contacts, tangential forces included, each "
                                   "spread along its branch), number density and applied force density on a grid "
                                   "(format nullstress.stress, groups in nullstress.stress's docstring). With a "
                                   "support graph also the paper's stress, the mean-field stress rho Fbar tau, tau "
                                   "and (2D) the null-stress violation |sigma:u|/(|sigma||u|).")
    q.add_argument("file", metavar="IN.h5")
    q.add_argument("--width", type=float, required=True, metavar="W", help="kernel width (lj length units)")
    q.add_argument("--grid", required=True, metavar="NX[,NY]", help="cells across the box per axis")
    q.add_argument("--kernel", choices=("gaussian", "lucy"), default="gaussian")
    q.add_argument("--walls", choices=("point", "branch"), default="point",
                   help="wall forces as point forces at grain centres (default) or spread to the contact point")
    q.add_argument("--support", choices=support_rule_names() + ["none"], default=None,
                   help="support rule for the mean-field fields (default: the file's /support if any; 'none' skips)")
    q.add_argument("--png", action="store_true", help="also write OUT_szz.png and OUT_sxz.png maps")
    add_out(q)
    add_json(q)
    q.set_defaults(handler=run_stress)


def _parse_grid(text):
    try:
        cells = [int(t) for t in str(text).split(",") if t.strip()]
    except ValueError:
        raise InputError(f"--grid {text!r}: expected NX or NX,NY (integers >= 2)") from None
    if not cells:
        raise InputError(f"--grid {text!r}: expected NX or NX,NY (integers >= 2)")
    return cells


def run_stress(args):
    from .. import io
    from ..meanfield import fields_tree
    cells = _parse_grid(args.grid)
    io.check_output_path(args.out, args.overwrite)
    net = io.read_network(args.file)
    sup = None
    if args.support != "none":
        try:
            sup = load_support(args.file, net, args.support)
        except InputError:
            if args.support is not None:
                raise
    from ..meanfield import ensure_forces
    net, how = ensure_forces(net, sup)
    tree, summary = fields_tree(net, args.width, cells, kernel=args.kernel, walls=args.walls, support=sup,
                                source=str(args.file))
    summary["forces"] = how
    tree["attrs"]["forces"] = how
    pngs = []
    if args.png:  # refuse before writing anything
        from pathlib import Path
        stem = Path(args.out).with_suffix("")
        for suffix in ("_szz.png", "_sxz.png"):
            io.check_output_path(f"{stem}{suffix}", args.overwrite)
    io.write_h5(args.out, tree, kind="stress", overwrite=args.overwrite)
    if args.png:
        from ..stress import plot_fields
        pngs = plot_fields(tree, args.out, overwrite=args.overwrite)
    summary["out"] = str(args.out)
    if pngs:
        summary["png"] = [str(p) for p in pngs]
    emit(summary, args.json, title=f"nullstress stress {args.file}")
    return 0
