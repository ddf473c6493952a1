"""``nullstress compare``: the main job (frictionless vs frictional packs, response vs every prediction)."""
from __future__ import annotations

from ._common import emit

ORDER = 1


def register(sub):
    p = sub.add_parser(
        "compare", help="the main job: frictionless vs frictional LAMMPS packs, push response vs predictions",
        description="Pour 2D LAMMPS packs without and with friction, push grains at height h, and set the floor "
                    "response beside the isostatic Green function, the mean-field light cone (±√λ h) and the "
                    "elastic (Flamant) profile. With no arguments: 1000 disks, mu = 0 and 0.5, 3 seeds each, "
                    "24 sources per pack (a few minutes on 2 cores). Writes a report folder with "
                    "summary.md, summary.json, figures, the pack and response files.")
    p.add_argument("--out", default="compare-report", metavar="DIR", help="report folder; default compare-report")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report")
    p.add_argument("--dim", type=int, default=2, help="2 or 3; default 2")
    p.add_argument("--grains", type=int, default=None, metavar="N",
                   help="grains per pack; default 1000 (300 with --quick)")
    p.add_argument("--width", type=float, default=None, metavar="W",
                   help="periodic width; default 40 (30 with --quick)")
    p.add_argument("--frictions", default="0,0.5", metavar="MU,MU", help="Coulomb coefficients; default 0,0.5")
    p.add_argument("--seeds", default=None, metavar="S,S", help="seeds; default 1,2,3 (1 with --quick)")
    p.add_argument("--stiffness", type=float, default=1e4, metavar="KAPPA", help="kappa = k_n d/(m g); default 1e4")
    p.add_argument("--sources", type=int, default=None, metavar="K",
                   help="pushed grains per pack; default 24 (8 with --quick)")
    p.add_argument("--height", type=float, default=None, metavar="H",
                   help="source height above the floor; default 10 (7 with --quick)")
    p.add_argument("--force", type=float, default=1e-2, metavar="EPS", dest="eps",
                   help="push in units of the source's weight; default 0.01")
    p.add_argument("--lammps-check", type=int, default=1, metavar="K",
                   help="sources per friction re-settled in LAMMPS as ground truth; default 1 (0: none)")
    p.add_argument("--parallel", type=int, default=2, metavar="P", help="packs poured at once; default 2")
    p.add_argument("--quick", action="store_true",
                   help="a 2-minute smoke run: 300 grains, width 30, h = 7, the first seed, 8 sources (explicit "
                        "--grains/--width/--height/--seeds/--sources still win)")
    p.add_argument("--json", action="store_true", help="print the summary table as JSON")
    p.set_defaults(handler=run)


def _floats(s, name):
    from ..errors import InputError
    try:
        return tuple(float(x) for x in str(s).split(",") if x.strip())
    except ValueError:
        raise InputError(f"--{name} {s!r}: expected comma-separated numbers, e.g. 0,0.5") from None


#: what --quick changes, each only where the option was not given
QUICK = {"grains": 300, "width": 30.0, "height": 7.0, "sources": 8}
DEFAULTS = {"grains": 1000, "width": 40.0, "height": 10.0, "sources": 24, "seeds": "1,2,3"}


def _seeds(s):
    from ..errors import InputError
    try:
        return tuple(int(x) for x in str(s).split(",") if x.strip())
    except ValueError:
        raise InputError(f"--seeds {s!r}: expected comma-separated whole numbers, e.g. 1,2,3") from None


def config(args):
    """The :class:`CompareConfig` of the command line (``--quick`` fills only the options not given)."""
    from ..compare import CompareConfig
    val = {k: getattr(args, k) for k in DEFAULTS}
    for k in DEFAULTS:
        if val[k] is None:
            val[k] = QUICK.get(k, DEFAULTS[k]) if args.quick else DEFAULTS[k]
    seeds = _seeds(val["seeds"])
    if args.quick and args.seeds is None:
        seeds = seeds[:1]
    return CompareConfig(dim=args.dim, grains=val["grains"], width=val["width"],
                         frictions=_floats(args.frictions, "frictions"), seeds=seeds, stiffness=args.stiffness,
                         sources=val["sources"], height=val["height"], eps=args.eps,
                         lammps_check=args.lammps_check, parallel=args.parallel).validated()


def run(args):
    from ..compare import _table_metrics, check_output, compare
    from ..response import PROFILE_METRICS
    cfg = config(args)
    check_output(args.out, args.overwrite)
    s = compare(args.out, cfg, overwrite=args.overwrite, progress=not args.json)
    if args.json:
        emit({"table": s["table"], "lammps_checks": s["lammps_checks"], "wall_time_s": s["wall_time_s"]}, True)
        return 0
    tm = _table_metrics()
    cols = ["friction", "Z", "excess_per_grain", "lambda_geometry"] + [f"pooled_{k}" for k in tm] + \
        ["pooled_floor_abs_sum", "verdict"]
    print(f"nullstress compare -> {args.out}/summary.md")
    names = {"excess_per_grain": "excess/grain", "lambda_geometry": "λ geometry", "pooled_floor_abs_sum": "Σ|p|/F",
             **{f"pooled_{k}": PROFILE_METRICS[k].label for k in tm}}
    print("  " + "  ".join(f"{names.get(c, c):>14}" for c in cols[:-1]) + "  verdict")
    for row in s["table"]:
        vals = []
        for c in cols:
            v = row[c]
            vals.append(f"{v:>14.4g}" if isinstance(v, float) else f"{str(v):>14}")
        print("  " + "  ".join(vals[:-1]) + "  " + str(row["verdict"]))
    for row in s["table"]:
        lc = row.get("light_cone") or {}
        print(f"  light cone mu={row['friction']:g}: {lc.get('summary', 'not computed')}")
    for c in s["lammps_checks"]:
        print(f"  LAMMPS check mu={c['friction']:g} source {c['source']}: stiffness vs LAMMPS floor loads "
              f"differ by {c['stiffness_vs_lammps_rel']:.3g} (relative)")
    print(f"  wall time {s['wall_time_s']:.0f} s")
    return 0
