"""``nullstress sequential``: random sequential deposition with exact support trees (paper §3)."""
from __future__ import annotations

from ._common import add_json, add_out, emit, positive, positive_int, seed

ORDER = 12


def register(sub):
    p = sub.add_parser(
        "sequential", help="deposit grains one by one, each at rest on exactly d supporters (geometric)",
        description="Random sequential deposition (paper §3): each grain enters at a random horizontal position, "
                    "falls, rolls under gravity until its weight rests with positive forces on exactly d "
                    "supporters (grains, side walls, fixed floor grains) and never moves again. Writes the "
                    "network and its support graph (/support, docs/format.md); normal forces are left zero "
                    "(use 'nullstress solve' for the full-load forces).")
    p.add_argument("--dim", type=int, choices=[2, 3], default=2, help="2 (disks) or 3 (spheres); default 2")
    p.add_argument("--grains", type=positive_int, required=True, metavar="N", help="number of free grains")
    p.add_argument("--width", type=positive, required=True, metavar="W",
                   help="horizontal size in mean diameters (3D: both x and y; y rounds to whole floor rows)")
    p.add_argument("--seed", type=seed, default=1, metavar="S", help="random seed; default 1")
    p.add_argument("--radii", default="uniform:0.2", metavar="SPEC",
                   help="uniform:W (diameters 1-W..1+W; default uniform:0.2), bidisperse:R or mono")
    p.add_argument("--sides", default="walls", metavar="{walls,periodic}",
                   help="flat side walls (default) or periodic sides")
    p.add_argument("--floor", default="rough", metavar="{rough,lattice}",
                   help="rough: fixed touching grains of the same sizes (default); lattice: equal touching grains")
    p.add_argument("--full-load", action="store_true",
                   help="also solve the full weight with the supports frozen (paper §4, top-down) and print the "
                        "tensile fraction, its profile against depth and the growth length of |f| with depth")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run)


def run(args):
    from .. import io
    from ..packing.sequential import full_load_profile, sequential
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
    s["forces"] = "zero in the file (frozen-support forces: nullstress solve, or --full-load)"
    if args.full_load:
        prof = full_load_profile(net, sup)
        s["full_load_tensile_fraction"] = prof["tensile_fraction_total"]
        s["full_load_growth_length_d"] = prof["growth_length"]
        s["full_load_max_abs_force_mg"] = prof["max_abs_force_mg"]
        s["full_load_depth_d"] = prof["depth"].tolist()
        s["full_load_tensile_by_depth"] = [round(float(x), 4) for x in prof["tensile_fraction"]]
    emit(s, args.json, title=f"nullstress sequential -> {out}")
    return 0
