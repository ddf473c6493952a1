"""``nullstress stress``: coarse-grained stress fields to an HDF5 file."""
from __future__ import annotations

from ..errors import InputError
from ._common import add_json, add_out, check_outputs, emit, positive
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
    q.add_argument("--width", type=positive, required=True, metavar="W", help="kernel width (lj length units)")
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
    if any(c < 2 for c in cells):
        raise InputError(f"--grid {text!r}: expected NX or NX,NY (integers >= 2)")
    return cells


#: bytes per grid cell the coarse-graining holds at once, per tensor component: the Love, support and
#: mean-field sums, their FFTs (complex) and the kernel, with room for temporaries
_BYTES_PER_CELL_COMPONENT = 8 * 12


def _available_memory():
    try:
        for ln in open("/proc/meminfo"):
            if ln.startswith("MemAvailable:"):
                return int(ln.split()[1]) * 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    return 8 * 2**30


def check_memory(net, width, cells, kernel):
    """Refuse a grid whose fields would not fit in memory, before allocating anything."""
    from ..stress import make_grid
    grid = make_grid(net, cells, width, kernel)
    n = 1
    for k in grid.shape:
        n *= int(k)
    need = n * net.dim * net.dim * _BYTES_PER_CELL_COMPONENT
    have = _available_memory()
    if need > 0.5 * have:
        raise InputError(f"--grid {','.join(map(str, cells))} with --width {width:g} makes a padded grid of "
                         f"{' x '.join(map(str, grid.shape))} cells, about {need / 2**30:.3g} GiB of fields; "
                         f"{have / 2**30:.3g} GiB are available: use fewer cells or a smaller --width")
    return need


def run_stress(args):
    from .. import io
    from .. import meanfield
    from pathlib import Path
    cells = _parse_grid(args.grid)
    stem = Path(args.out).with_suffix("")
    pngs_out = [f"{stem}_szz.png", f"{stem}_sxz.png"] if args.png else []
    check_outputs([args.out, *pngs_out], args.overwrite, inputs=[args.file])
    net = io.read_network(args.file)
    check_memory(net, args.width, cells, args.kernel)
    sup = None
    if args.support != "none":
        try:
            sup = load_support(args.file, net, args.support)
        except InputError:
            if args.support is not None:
                raise
    from ..meanfield import ensure_forces
    net, how = ensure_forces(net, sup)
    tree, summary = meanfield.to_tree(net, args.width, cells, kernel=args.kernel, walls=args.walls, support=sup,
                                source=str(args.file))
    summary["forces"] = how
    tree["attrs"]["forces"] = how
    pngs = []
    io.write_h5(args.out, tree, kind="stress", overwrite=args.overwrite)
    if args.png:
        from ..stress import plot_fields
        pngs = plot_fields(tree, args.out, overwrite=args.overwrite)
    summary["out"] = str(args.out)
    if pngs:
        summary["png"] = [str(p) for p in pngs]
    emit(summary, args.json, title=f"nullstress stress {args.file}")
    return 0
