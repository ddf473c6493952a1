"""``nullstress import-lammps``: turn the dumps of a user's own LAMMPS run into a network file."""
from __future__ import annotations

from ._common import add_json, add_out, emit

ORDER = 11


def register(sub):
    q = sub.add_parser(
        "import-lammps", help="turn dumps of your own LAMMPS run into a network file",
        description="Read a per-atom custom dump (id, x, y, z, radius[, mass]) with MDAnalysis, and optionally "
                    "a local dump of property/local patom1 patom2 + pair/local fx fy fz p1 p2 p3 [p10 p11 p12] and "
                    "a per-atom dump of fix wall/gran ... contacts arrays; see docs/lammps.md for the lines to "
                    "add to your script. Without --contacts, contacts are found geometrically (overlap > 0) "
                    "and carry no forces.")
    q.add_argument("--dump", required=True, metavar="ATOMS", help="per-atom custom dump (last frame is used)")
    q.add_argument("--contacts", metavar="PAIRS", help="local dump of contacts with forces")
    q.add_argument("--walls", metavar="WALLS", help="per-atom dump of wall/gran contacts arrays")
    q.add_argument("--gravity", type=float, default=1.0, metavar="G",
                   help="gravity g of the run (body force -m g along the vertical); default 1")
    q.add_argument("--dim", type=int, choices=[2, 3], default=None,
                   help="dimension; default: 2 if every z is 0, else 3")
    add_out(q)
    add_json(q)
    q.set_defaults(handler=run_import)


def run_import(args):
    from .. import io
    from .info import network_summary
    out = io.check_output_path(args.out, args.overwrite)
    net = io.read_lammps_dumps(args.dump, args.contacts, args.walls, gravity=args.gravity, dim=args.dim)
    io.write_network(out, net, overwrite=args.overwrite)
    emit(network_summary(out), args.json, title=f"nullstress import-lammps -> {out}")
    return 0
