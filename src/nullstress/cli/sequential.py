"""``nullstress sequential``: random sequential deposition with exact support trees (paper §3)."""
from __future__ import annotations

from ._common import add_json, add_out, emit

ORDER = 12


def register(sub):
    p = sub.add_parser(
        "sequential", help="deposit grains one by one, each at rest on exactly d supporters (geometric)",
        description="Random sequential deposition (paper §3): each grain enters at a random horizontal position, "
                    "falls, rolls under gravity until its weight rests with positive forces on exactly d "
                    "supporters (grains, side walls, fixed floor grains) and never moves again. Writes the "
                    "network and its support graph (/support, docs/format.md); normal forces are left zero "
                    "(use 'nullstress solve' for the full-load forces).")
    p.add_argument("--dim", type=int, default=2, help="2 (disks) or 3 (spheres); default 2")
    p.add_argument("--grains", type=int, required=True, metavar="N", help="number of free grains")
    p.add_argument("--width", type=float, required=True, metavar="W",
                   help="horizontal size in mean diameters (3D: both x and y; y rounds to whole floor rows)")
    p.add_argument("--seed", type=int, default=1, metavar="S", help="random seed; default 1")
    p.add_argument("--radii", default="uniform:0.2", metavar="SPEC",
                   help="uniform:W (diameters 1-W..1+W; default uniform:0.2), bidisperse:R or mono")
    p.add_argument("--sides", default="walls", metavar="{walls,periodic}",
                   help="flat side walls (default) or periodic sides")
    p.add_argument("--floor", default="rough", metavar="{rough,lattice}",
                   help="rough: fixed touching grains of the same sizes (default); lattice: equal touching grains")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run)


def run(args):
    from .. import io
    from ..packing.sequential import sequential
    from .info import network_summary
    out = io.check_output_path(args.out, args.overwrite)
    net, sup = sequential(args.dim, args.grains, args.width, radii=args.radii, seed=args.seed,
                          sides=args.sides, floor=args.floor)
    io.write_network(out, net, support=sup, overwrite=args.overwrite)
    s = network_summary(out)
    md = net.metadata
    s["floor_grains"] = md["floor_grains"]
    s["degenerate_contacts"] = md["degenerate_contacts"] + md["degenerate_wall_contacts"]
    s["wall_time_s"] = md["wall_time_s"]
    s["grains_per_second"] = md["grains_per_second"]
    emit(s, args.json, title=f"nullstress sequential -> {out}")
    return 0
