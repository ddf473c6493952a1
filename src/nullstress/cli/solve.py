"""``nullstress solve``: forces from geometry alone (paper §2, §4)."""
from __future__ import annotations

import numpy as np

from ._common import add_json, add_out, emit, unit_open

ORDER = 30


def register(sub):
    from ..isostatic import support_rule_names   # the registry of support rules: one place to add one
    p = sub.add_parser(
        "solve", help="compute contact forces from the pack's geometry alone (isostatic solver)",
        description="Solve the equilibrium equations A f = -load for the normal contact forces (paper §2). "
                    "Without --support: the sparse solve (unique if isostatic; min-norm if hyperstatic, which is "
                    "not the physical answer). With --support: the unidirectional top-down solve of §4 on the "
                    "support graph (sequential: the /support group recorded by deposition; lowest: each grain's "
                    "d lowest contacts, §6.1; lowest-acyclic: the same with its closed loops broken, or an error "
                    "if the pack admits no acyclic support graph). Writes a copy of IN.h5 with a /solution group; every other group "
                    "is left as it was. If the file already has forces (e.g. from LAMMPS), prints the "
                    "force-weighted median and 95th-percentile relative difference.")
    p.add_argument("file", metavar="IN.h5")
    p.add_argument("--support", choices=support_rule_names(), default=None,
                   help="use the unidirectional solve on this support graph instead of the sparse solve "
                        "(lowest-acyclic: the lowest rule with its loops broken, isostatic.lowest_acyclic; "
                        "lowest-exclusive: each contact supports one grain, solved as a square sparse system)")
    p.add_argument("--tol", type=unit_open, default=1e-6,
                   help="relative singular-value threshold of the rank count; default 1e-6")
    p.add_argument("--friction", choices=["auto", "yes", "no"], default="auto",
                   help="solve for tangential forces too (hyperstatic: min-norm); auto (default): yes when the "
                        "pack's metadata has friction > 0 or it carries tangential forces")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run_solve)


def _support(path, net, rule):
    from .. import io, isostatic
    rec = io.read_support(path) if rule == "sequential" else None
    if rule == "sequential" and rec is None:
        from ..errors import InputError
        raise InputError(f"{path} has no /support group (recorded supporters); use --support lowest")
    return isostatic.support_graph(net, rule, recorded=rec)


def run_solve(args):
    from .. import io, isostatic
    from ..errors import InputError, LoopError, UnderdeterminedError
    from ..io import check_output_path
    check_output_path(args.out, args.overwrite)   # the input itself is allowed: /solution is added, the rest kept
    net = io.read_network(args.file)
    ref = np.concatenate([net.normal_forces, net.wall_normal_forces])
    if args.support:
        sup = _support(args.file, net, args.support)
        solver = isostatic.support_solve if args.support == "lowest-exclusive" else isostatic.propagate
        try:
            res = solver(net, sup)
        except (LoopError, UnderdeterminedError, InputError) as exc:
            # the library names the loop or the rattlers; the command line user also needs the way out
            raise type(exc)(f"{str(exc).rstrip('.')}. The top-down solve needs every grain on d supporters "
                            f"and no loops; drop --support for the sparse global solve of this pack") from None
        group = res.to_tree(sup.rule)
        summary = {"status": res.status, "method": group["attrs"]["method"],
                   "support_rule": sup.rule, "levels": res.levels, "residual_mg": res.residual_mg,
                   "n_tensile": group["attrs"]["n_tensile"], "max_local_cond": res.max_local_cond,
                   "amplification": res.amplification}
        sol = np.concatenate([res.normal_forces, res.wall_normal_forces])
    else:
        fric = {"yes": True, "no": False}.get(args.friction)
        if fric is None:
            fric = float(net.metadata.get("friction", 0.0) or 0.0) > 0 or bool(np.any(net.tangential_forces != 0))
        res = isostatic.solve_forces(net, tol=args.tol, friction=fric)
        group = res.to_tree()
        summary = res.summary()
        sol = np.concatenate([res.normal_forces, res.wall_normal_forces])
    if np.any(ref > 0):
        cmp = isostatic.compare_forces(ref, sol)
        summary.update({"vs_file_median_rel": cmp["median_rel"], "vs_file_p95_rel": cmp["p95_rel"],
                        "vs_file_mean_rel": cmp["mean_rel"]})
    io.add_groups(args.file, args.out, {"solution": group}, overwrite=args.overwrite)
    summary["out"] = str(args.out)
    emit(summary, args.json, title=f"nullstress solve {args.file}")
    return 0
