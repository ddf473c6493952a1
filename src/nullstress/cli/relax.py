"""``nullstress relax``: what LAMMPS dynamics does to a given (e.g. geometric sequential) pack."""
from __future__ import annotations

from ._common import add_json, add_out, check_outputs, emit, finite, positive_int, refuse_tensile

ORDER = 16


def register(sub):
    p = sub.add_parser(
        "relax", help="relax a pack (e.g. a geometric sequential one) in LAMMPS and report what changed",
        description="Load the exact positions and radii of FILE.h5 into LAMMPS with the same side walls and its "
                    "fixed floor grains frozen, switch on gravity and the pack contact law, settle until max "
                    "|net force| < 1e-6 m g and KE per grain < 1e-10 m g d, and write the relaxed network with "
                    "its lowest-rule support graph (paper §6.1) and a /relax group. Prints the contacts broken "
                    "and made (matched by grain-id pair), the largest displacement / d and how the support "
                    "structure changed. The LAMMPS log goes to OUT.log.")
    p.add_argument("file", metavar="FILE.h5", help="network file to relax (its /support is compared if present)")
    p.add_argument("--friction", type=finite, default=0.0, metavar="MU",
                   help="Coulomb coefficient mu; 0 (default): frictionless")
    p.add_argument("--stiffness", type=finite, default=1e4, metavar="KAPPA",
                   help="kappa = k_n d / (m g); default 1e4")
    p.add_argument("--max-steps", type=positive_int, default=1_000_000, metavar="STEPS",
                   help="settle step budget; default 1000000")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run)


def run(args):
    from .. import io
    from ..packing.relax import relax
    from pathlib import Path
    # fail before spending LAMMPS time; the log respects --overwrite too, and neither may be the input
    out = check_outputs([args.out, Path(args.out).with_suffix(".log")], args.overwrite, inputs=[args.file])
    net = io.read_network(args.file)
    refuse_tensile(net, args.file, "relax", "it settles the pack in LAMMPS with a repulsive hooke law")
    recorded = io.read_support(args.file)
    if recorded is not None and recorded.rule != "sequential":
        recorded = None
    res = relax(net, friction=args.friction, stiffness=args.stiffness, recorded=recorded,
                log=out.with_suffix(".log"), max_steps=args.max_steps)
    io.write_network(out, res.network, support=res.support, groups=res.groups(), overwrite=args.overwrite)
    s = {"file": str(args.file), "out": str(out)}
    s.update(res.report)
    s["log"] = str(out.with_suffix(".log"))
    emit(s, args.json, title=f"nullstress relax {args.file} -> {out}")
    return 0
