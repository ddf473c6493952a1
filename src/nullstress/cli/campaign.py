"""``nullstress campaign init|run|status|report|submit``: parameter sweeps on signac + signac-flow."""
from __future__ import annotations

import sys

from ._common import add_json, emit

ORDER = 90

EPILOG = """\
  nullstress campaign init examples/campaign_quick.toml quick
  nullstress campaign run quick --parallel 2 --np 1
  nullstress campaign status quick
  nullstress campaign report quick          # quick/report/summary.{csv,md}, figure.png
  nullstress campaign submit quick --pretend --np 4
Spec format and cluster use: docs/campaign.md."""


def register(sub):
    p = sub.add_parser("campaign", help="run parameter sweeps (signac workspaces), resumable and parallel",
                       description="Campaigns: a TOML spec of parameters (lists swept as a product) and "
                                   "operations, one signac job per state point. Reruns skip done work; "
                                   "a failing job fails alone, with its reason recorded.",
                       epilog=EPILOG, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    s = p.add_subparsers(dest="campaign_command", metavar="ACTION")
    s.required = True

    q = s.add_parser("init", help="validate a spec and make the campaign directory and its jobs")
    q.add_argument("spec", metavar="SPEC.toml")
    q.add_argument("directory", metavar="DIR")
    add_json(q)
    q.set_defaults(handler=_init)

    q = s.add_parser("run", help="run every pending operation (skips done work)")
    q.add_argument("directory", metavar="DIR")
    q.add_argument("--parallel", type=int, default=1, metavar="N", help="jobs at once (default 1)")
    q.add_argument("--np", type=int, default=None, metavar="P",
                   help="MPI ranks of each LAMMPS run (default: the spec's np)")
    q.add_argument("--operation", action="append", default=None, metavar="NAME",
                   help="only this operation (repeatable)")
    q.add_argument("--retry-failed", action="store_true",
                   help="try again operations that used up their attempts")
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json(q)
    q.set_defaults(handler=_run)

    q = s.add_parser("status", help="done / failed (with reason) / running / pending jobs")
    q.add_argument("directory", metavar="DIR")
    add_json(q)
    q.set_defaults(handler=_status)

    q = s.add_parser("report", help="tables (CSV, Markdown) of means and standard errors over seeds, figure")
    q.add_argument("directory", metavar="DIR")
    q.add_argument("--out", metavar="FOLDER", default=None, help="report folder (default DIR/report)")
    q.add_argument("--no-figure", action="store_true")
    add_json(q)
    q.set_defaults(handler=_report)

    q = s.add_parser("submit", help="submit the pending operations to SLURM (--pretend prints the scripts)")
    q.add_argument("directory", metavar="DIR")
    q.add_argument("--pretend", action="store_true", help="print the job scripts, submit nothing")
    q.add_argument("--template", default=None,
                   help="flow template (default nullstress-slurm.sh, kept in DIR/templates; or slurm.sh)")
    q.add_argument("--np", type=int, default=None, metavar="P", help="MPI ranks of each LAMMPS run")
    q.add_argument("--partition", default=None)
    q.add_argument("--bundle", type=int, default=1, metavar="K", help="operations per cluster job")
    q.add_argument("--parallel", action="store_true", help="run a bundle's operations at once")
    q.add_argument("--operation", action="append", default=None, metavar="NAME")
    q.add_argument("--num", type=int, default=None, help="submit at most this many operations")
    q.set_defaults(handler=_submit)


def _init(args):
    from .. import campaign
    s = campaign.init_campaign(args.spec, args.directory)
    emit(s, args.json, title=f"nullstress campaign {s['name']} in {s['directory']}")
    return 0


def _print_states(st):
    emit({k: st[k] for k in ("directory", "name", "jobs", "done", "failed", "running", "pending",
                             "operations") if k in st}, False, title=f"nullstress campaign {st['name']}")
    for j in st["job_states"]:
        if j["state"] != "done":
            params = " ".join(f"{k}={v}" for k, v in j.items() if k not in ("id", "state", "detail"))
            print(f"  {j['state']:<8} {j['id'][:8]}  {params}  {j['detail']}")


def _run(args):
    from .. import campaign
    st = campaign.run_campaign(args.directory, parallel=args.parallel, np=args.np,
                               progress=not args.no_progress and not args.json,
                               retry_failed=args.retry_failed, names=args.operation)
    if args.json:
        emit(st, True)
    else:
        _print_states(st)
        print(f"  seconds   {st['seconds']}")
    return 0 if st["failed"] == 0 else 1


def _status(args):
    from .. import campaign
    st = campaign.campaign_status(args.directory)
    if args.json:
        emit(st, True)
    else:
        _print_states(st)
    return 0


def _report(args):
    from .. import campaign
    r = campaign.campaign_report(args.directory, out=args.out, figure=not args.no_figure)
    if args.json:
        emit(r, True)
        return 0
    emit({k: v for k, v in r.items() if k != "failed_jobs"}, False, title=f"nullstress campaign report {r['name']}")
    for f in r["failed_jobs"]:
        print(f"  failed {f['id'][:8]}  {f['reason']}")
    return 0


def _submit(args):
    from .. import campaign
    out = campaign.submit_campaign(args.directory, pretend=args.pretend, template=args.template, np=args.np,
                                   partition=args.partition, bundle=args.bundle, parallel=args.parallel,
                                   names=args.operation, num=args.num)
    sys.stdout.write(out)
    return 0
