"""``nullstress count``: the counting report of paper §2."""
from __future__ import annotations

from ._common import add_json, emit
from .solve import _support

ORDER = 31


def register(sub):
    from ..isostatic import support_rule_names   # the registry of support rules: one place to add one
    q = sub.add_parser(
        "count", help="count constraints: rank, soft modes, self-stress, Z, isostatic excess",
        description="The counting report of paper §2: free grains M, contacts N_c, wall and fixed-grain contacts "
                    "N_w, d M, the rank of the equilibrium matrix, soft modes d M - rank, states of self-stress "
                    "N - rank, Z and the excess per grain. --support lowest adds the loop statistics of the "
                    "support graph (§6.1).")
    q.add_argument("file", metavar="IN.h5")
    q.add_argument("--friction", action="store_true", help="count tangential forces as unknowns too")
    q.add_argument("--support", choices=support_rule_names(), default=None,
                   help="also report loops and rise statistics of this support graph (lowest-acyclic: also how "
                        "many grains deviate from the lowest rule, and how many it could place)")
    q.add_argument("--tol", type=float, default=1e-6,
                   help="relative singular-value threshold of the rank count; default 1e-6")
    add_json(q)
    q.set_defaults(handler=run_count)


def run_count(args):
    from .. import io, isostatic
    net = io.read_network(args.file)
    rep = {"file": str(args.file)}
    rep.update(isostatic.count(net, friction=args.friction, tol=args.tol))
    if args.support == "lowest-acyclic":
        sup, ac = isostatic.lowest_acyclic(net, strict=False)     # a stall is a finding here, not an error
        rep.update({f"acyclic_{k}": v for k, v in ac.items() if k != "anchors"})
        rep["acyclic_anchors"] = len(ac["anchors"])
    elif args.support:
        sup = _support(args.file, net, args.support)
    if args.support:
        st = isostatic.loop_statistics(net, sup)
        rep.update({f"support_{k}": v for k, v in st.items()})
    emit(rep, args.json, title=f"nullstress count {args.file}")
    return 0
