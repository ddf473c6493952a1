"""``nullstress meanfield`` (τ, ρ, λ, characteristics, Ansatz ratio) and ``nullstress stress`` (fields)."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._common import add_json, add_out, emit

ORDER = 50


def load_support(path, network, rule=None):
    """The file's ``/support`` if it matches ``rule`` (or no rule is asked), else ``isostatic.support_graph``."""
    from .. import io
    sup = io.read_support(path)
    if sup is not None and (rule is None or sup.rule == rule):
        return sup
    try:
        from ..isostatic import support_graph
    except ImportError:  # pragma: no cover - solver module not installed yet
        raise InputError(f"{path} has no /support{'' if rule is None else f' with rule {rule!r}'} and "
                         f"nullstress.isostatic is not available to build one: run 'nullstress solve' first") from None
    return support_graph(network, rule=rule or "lowest")


def _fmt_tensor(t):
    return np.round(np.asarray(t, float), 6).tolist()


def register(sub):
    p = sub.add_parser("meanfield", help="geometric tensor, wave speed, characteristics, Ansatz ratio",
                       description="Mean-field analysis of a pack (paper §4): the geometric tensor tau^kij, number "
                                   "density rho, lambda = tau^011/tau^000 and the cone half-angle, the 2D "
                                   "characteristic angles (from the downward vertical), and the Ansatz ratio "
                                   "|sigma - rho Fbar tau| / |rho Fbar tau|, in the bulk and per horizontal slab. "
                                   "Uses the file's /support, or builds one with the given rule.")
    p.add_argument("file", metavar="IN.h5")
    p.add_argument("--support", choices=("sequential", "lowest"), default=None,
                   help="support rule (default: the file's /support, else 'lowest')")
    p.add_argument("--slabs", type=int, default=4, help="number of horizontal slabs (default 4)")
    p.add_argument("--margin", type=float, default=3.0, help="bulk margin in diameters (default 3)")
    add_json(p)
    p.set_defaults(handler=run_meanfield)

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
    q.add_argument("--support", choices=("sequential", "lowest", "none"), default=None,
                   help="support rule for the mean-field fields (default: the file's /support if any; 'none' skips)")
    q.add_argument("--png", action="store_true", help="also write OUT_szz.png and OUT_sxz.png maps")
    add_out(q)
    add_json(q)
    q.set_defaults(handler=run_stress)


def run_meanfield(args):
    from .. import io
    from ..meanfield import analyse
    net = io.read_network(args.file)
    sup = load_support(args.file, net, args.support)
    s = analyse(net, sup, n_slabs=args.slabs, margin=args.margin)
    if args.json:
        emit(s, True)
        return 0
    slabs = s.pop("slabs")
    show = {k: (_fmt_tensor(v) if isinstance(v, np.ndarray) else v) for k, v in s.items()
            if k not in ("sigma_support", "u")}
    emit(show, False, title=f"nullstress meanfield {args.file} (bulk)")
    print("  per slab (bottom to top): grains rho lambda angles_deg ansatz_ratio")
    for sl in slabs:
        print(f"    {sl['region']:<7} {sl['region_grains']:>6d} {sl['rho']:.4g} {sl['lambda']:.4g} "
              f"{np.round(sl['angles_deg'], 2).tolist()} {sl['ansatz_ratio']:.4g}")
    return 0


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
