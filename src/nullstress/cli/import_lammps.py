"""``nullstress import-lammps``: turn the dumps of a user's own LAMMPS run into a network file."""
from __future__ import annotations

from ._common import add_json, add_out, emit, positive_int

ORDER = 11

#: the import check's threshold: LAMMPS's own static criterion (max |net force| < 1e-6 m g)
STRICT_MG = 1e-6


def _gravity(text):
    import argparse
    try:
        vals = [float(t) for t in str(text).split(",")]
    except ValueError:
        vals = []
    import math
    if not vals or not all(math.isfinite(v) for v in vals) or len(vals) not in (1, 2, 3) \
            or (len(vals) == 1 and vals[0] < 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected g >= 0 (along the downward vertical) or a vector "
                                         f"gx,gy[,gz], e.g. --gravity 1 or --gravity 0.438,0,-0.899")
    return vals[0] if len(vals) == 1 else vals


def register(sub):
    q = sub.add_parser(
        "import-lammps", help="turn dumps of your own LAMMPS run into a network file",
        description="Read the last frame of a per-atom custom dump (id x y z radius [mass type fx fy fz]) and "
                    "optionally a local dump of property/local patom1 patom2 + pair/local fx fy fz [p1 p2 p3] "
                    "[p10 p11 p12] and a per-atom dump of fix wall/gran ... contacts arrays; see docs/lammps.md "
                    "for the lines to add to your script. Every interacting pair is kept, tensile ones too (file "
                    "version 2, docs/format.md). Without --contacts, contacts are found geometrically "
                    "(overlap > 0) and carry no forces. With fx fy fz in the atom dump, the network's net "
                    "force on every free grain is compared with LAMMPS's and the worst mismatch printed.")
    q.add_argument("--dump", required=True, metavar="ATOMS", help="per-atom custom dump (last frame is used)")
    q.add_argument("--contacts", metavar="PAIRS", help="local dump of contacts with forces")
    q.add_argument("--walls", metavar="WALLS", help="per-atom dump of wall/gran contacts arrays")
    q.add_argument("--gravity", type=_gravity, default=1.0, metavar="G|GX,GY[,GZ]",
                   help="gravity of the run: g (body force -m g along the vertical, the last axis; default 1) or "
                        "the acceleration vector, e.g. 0.438,0,-0.899 for `fix gravity 1 vector 0.438 0 -0.899`")
    q.add_argument("--dim", type=int, choices=[2, 3], default=None,
                   help="dimension; default: 2 if every z is 0, else 3")
    q.add_argument("--fixed-type", type=positive_int, action="append", default=[], metavar="T",
                   help="atoms of LAMMPS type T are frozen (fix freeze, a base layer): boundary, not balanced; "
                        "repeat for several types (needs a type column)")
    q.add_argument("--fixed-ids", metavar="FILE",
                   help="text file of LAMMPS ids of frozen grains (separated by spaces, commas or newlines)")
    q.add_argument("--strict", action="store_true",
                   help=f"refuse the import unless the atom dump has fx fy fz and the network's net force matches "
                        f"LAMMPS's within {STRICT_MG:g} m g on every free grain")
    add_out(q)
    add_json(q)
    q.set_defaults(handler=run_import)


def run_import(args):
    from .. import io
    from ..errors import InputError
    from .info import network_summary
    inputs = [p for p in (args.dump, args.contacts, args.walls, args.fixed_ids) if p]
    out = io.check_output_path(args.out, args.overwrite, inputs=inputs)
    atoms = io.read_dump(args.dump, "a LAMMPS per-atom custom dump (id x y z radius ...)")
    contacts = None if args.contacts is None else io.read_dump(args.contacts, "a LAMMPS local dump of contacts")
    walls = None if args.walls is None else io.read_dump(args.walls, "a LAMMPS per-atom dump of wall/gran contacts")
    fixed_ids = io.read_ids(args.fixed_ids) if args.fixed_ids else ()
    net = io.build_network(atoms, contacts, walls, gravity=args.gravity, dim=args.dim,
                           fixed_types=args.fixed_type, fixed_ids=fixed_ids)
    check = io.force_check(net, atoms)
    if args.strict:
        if check is None:
            raise InputError(f"--strict: {args.dump} has no fx fy fz columns to check the import against; add "
                             f"them to the write_dump line (docs/lammps.md) or drop --strict")
        if not check["max_mismatch_mg"] <= STRICT_MG:
            raise InputError(f"--strict: the network's net force differs from LAMMPS's fx fy fz by up to "
                             f"{check['max_mismatch_mg']:.3g} m g (atom {check['worst_atom_id']}; needed <= "
                             f"{STRICT_MG:g}): some force is not in the dumps (see 'What the network does not "
                             f"carry' in docs/lammps.md), or the dumps are not of one state")
    io.write_network(out, net, overwrite=args.overwrite)
    s = network_summary(out)
    s["tensile_contacts"] = int((net.normal_forces < 0).sum())
    s["tensile_wall_contacts"] = int((net.wall_normal_forces < 0).sum())
    s["contacts_beyond_touching"] = int((net.overlaps <= 0).sum()) if args.contacts else 0
    s["fixed_grains"] = int(net.fixed.sum())
    if check is None:
        s["lammps_force_check"] = "not done: add fx fy fz to the atom dump (docs/lammps.md)"
    else:
        s["lammps_force_max_mismatch_mg"] = check["max_mismatch_mg"]
        s["lammps_force_median_mismatch_mg"] = check["median_mismatch_mg"]
        s["lammps_force_worst_atom_id"] = check["worst_atom_id"]
        s["lammps_own_max_force_mg"] = check["lammps_max_force_mg"]
    emit(s, args.json, title=f"nullstress import-lammps -> {out}")
    return 0
