"""``nullstress info FILE.h5``: the summary of any network file."""
from __future__ import annotations

from ._common import add_json, emit

ORDER = 20


def network_summary(path) -> dict:
    """Summary of a network file: counts, Z, excess, bulk packing fraction, residual, provenance."""
    from .. import io
    net = io.read_network(path)
    s = {"file": str(path)}
    s.update(net.summary())
    md = net.metadata
    for k in ("protocol", "friction", "stiffness", "seed", "lammps_steps", "wall_time_s", "partial_stage",
              "partial_fire_iterations", "fire_stop_iterations"):
        if k in md:
            s[k] = md[k]
    if "partial_stage" in md:   # FILE.partial.kappa<K>.h5: a stage stopped inside its FIRE (docs/format.md)
        s["static"] = False
    sup = io.read_support(path)
    if sup is not None:
        s["support_rule"] = sup.rule
    sol = io.read_solution(path)
    if sol is not None:
        s["solution_status"] = sol["attrs"].get("status")
    return s


def register(sub):
    p = sub.add_parser("info", help="summarise a network file",
                       description="Print grains, contacts, wall contacts, Z, isostatic excess, bulk packing "
                                   "fraction and the max force-balance residual / mg of a network file.")
    p.add_argument("file", metavar="FILE.h5")
    add_json(p)
    p.set_defaults(handler=run)


def run(args):
    emit(network_summary(args.file), args.json, title=f"nullstress network {args.file}")
    return 0
