"""``nullstress meanfield``: τ, ρ, λ, characteristics, Ansatz ratio (paper §4)."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._common import add_json, emit

ORDER = 50


def load_support(path, network, rule=None):
    """The file's ``/support`` if it matches ``rule`` (or no rule is asked), else ``isostatic.support_graph``."""
    from .. import io
    sup = io.read_support(path)
    if sup is not None and (rule is None or sup.rule == rule):
        return sup
    if rule == "sequential":
        raise InputError(f"{path} has no /support group recorded by deposition; use --support lowest (or another "
                         "rule) to build a support graph")
    from ..isostatic import support_graph
    return support_graph(network, rule=rule or "lowest")


def _fmt_tensor(t):
    return np.round(np.asarray(t, float), 6).tolist()


def register(sub):
    from ..isostatic import support_rule_names   # the registry of support rules: one place to add one
    p = sub.add_parser("meanfield", help="geometric tensor, wave speed, characteristics, Ansatz ratio",
                       description="Mean-field analysis of a pack (paper §4): the geometric tensor tau^kij, number "
                                   "density rho, lambda = tau^011/tau^000 and the cone half-angle, the 2D "
                                   "characteristic angles (from the downward vertical), and the Ansatz ratio "
                                   "|sigma - rho Fbar tau| / |rho Fbar tau|, in the bulk and per horizontal slab. "
                                   "Uses the file's /support, or builds one with the given rule.")
    p.add_argument("file", metavar="IN.h5")
    p.add_argument("--support", choices=support_rule_names(), default=None,
                   help="support rule (default: the file's /support, else 'lowest')")
    p.add_argument("--slabs", type=int, default=4, help="number of horizontal slabs (default 4)")
    p.add_argument("--margin", type=float, default=3.0, help="bulk margin in diameters (default 3)")
    add_json(p)
    p.set_defaults(handler=run_meanfield)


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
