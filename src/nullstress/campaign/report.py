"""The report of a campaign: per-group means ± standard errors, CSV, Markdown and a figure."""
from __future__ import annotations

import csv
import io as _stdio
import math
import sys
from pathlib import Path


from ..stats import Estimate, mean_sem
from .process import doc_error
from .project import _sp_key, job_state, open_campaign
from .spec import SEED_KEY


# ============================================================================================ report
def _metrics(spec, job):
    out = {}
    for o in spec.operations:
        r = job.doc.get("results", {}).get(o.name)
        if not r:
            continue
        out[f"{o.name}.seconds"] = r.get("seconds")
        summ = r.get("summary", {})
        for k, v in summ.items():
            if summ.get(f"{k}_defined") is False:
                continue  # e.g. meanfield's λ on a support graph with loops: undefined, never averaged
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None and math.isfinite(v):
                out[f"{o.name}.{k}"] = float(v)
    return out


def _undefined(spec, job):
    """Metrics a job's summaries declare undefined (``<name>_defined = false``), as ``op.name`` keys."""
    out = []
    for o in spec.operations:
        summ = (job.doc.get("results", {}).get(o.name) or {}).get("summary", {})
        out += [f"{o.name}.{k[:-len('_defined')]}" for k, v in summ.items() if k.endswith("_defined") and v is False]
    return out


def campaign_report(directory, out=None, figure=True) -> dict:
    """Aggregate the results: mean and standard error over seeds, grouped by the other swept parameters.

    Writes ``report/summary.csv`` (one row per group: ``<metric>_mean``, ``<metric>_sem``, ``<metric>_n``),
    ``report/jobs.csv`` (one row per job, with its state and reason), ``report/summary.md`` (the table, the
    constant parameters and the failed jobs with their reasons) and ``report/figure.png``.
    """
    spec, project = open_campaign(directory)
    outdir = Path(out) if out else Path(project.path) / "report"
    outdir.mkdir(parents=True, exist_ok=True)
    swept = [k for k, v in spec.parameters.items() if len(v) > 1 and k != SEED_KEY]
    const = {k: v[0] for k, v in spec.parameters.items() if len(v) == 1}
    rows, failed = [], []
    for job in sorted(project, key=lambda j: _sp_key(spec, j.cached_statepoint)):
        sp = job.cached_statepoint
        st, detail = job_state(job, spec)
        ok = doc_error(job) is None  # a job whose document cannot be read is reported failed, with why
        m = _metrics(spec, job) if ok else {}
        rows.append({"sp": sp, "state": st, "detail": detail, "metrics": m, "id": job.id,
                     "undefined": _undefined(spec, job) if ok else []})
        if st == "failed":
            failed.append(rows[-1])
    metric_names = sorted({k for r in rows for k in r["metrics"]})
    groups = {}
    for r in rows:
        groups.setdefault(tuple(r["sp"].get(k) for k in swept), []).append(r)
    table = []
    for key, rs in groups.items():
        g = dict(zip(swept, key))
        g.update(jobs=len(rs), done=sum(r["state"] == "done" for r in rs),
                 failed=sum(r["state"] == "failed" for r in rs))
        for name in metric_names:
            # mean and standard error over seeds (no error bar for one value)
            e = mean_sem([r["metrics"][name] for r in rs if name in r["metrics"]])
            g[f"{name}_mean"], g[f"{name}_sem"], g[f"{name}_n"] = e.value, e.sem, e.n
        table.append(g)
    undefined = [(r, name) for r in rows for name in r["undefined"]]

    from ..io import atomic_output
    cols = swept + ["jobs", "done", "failed"] + [f"{n}_{s}" for n in metric_names for s in ("mean", "sem", "n")]
    _write_csv(outdir / "summary.csv", cols, table)
    jcols = ["id"] + list(spec.parameters) + ["state", "reason"] + metric_names
    _write_csv(outdir / "jobs.csv", jcols, [{"id": r["id"], **r["sp"], "state": r["state"],
                                             "reason": r["detail"], **r["metrics"]} for r in rows])
    shown = [m for m in spec.report.get("metrics", [])] or \
        [m for m in metric_names if not m.endswith(".seconds")][:8] or metric_names[:8]
    for m in shown:
        if m not in metric_names:
            print(f"nullstress campaign report: warning: metric '{m}' not found in any result "
                  f"(have: {', '.join(metric_names) or 'none'})", file=sys.stderr)
    shown = [m for m in shown if m in metric_names]
    md = _markdown(spec, const, swept, shown, table, failed, len(rows), len(metric_names))
    if undefined:
        md += ("\nUndefined, so not averaged (e.g. λ on a support graph with closed loops, paper §4):\n\n"
               + "\n".join(f"- `{name}` of job `{r['id'][:8]}` ("
                            + ", ".join(f"{k} = {v}" for k, v in r["sp"].items()) + ")" for r, name in undefined)
               + "\n")
    with atomic_output(outdir / "summary.md", overwrite=True, suffix=".md.part") as tmp:
        Path(tmp).write_text(md)
    fig_path = None
    if figure and shown and table:
        fig_path = outdir / "figure.png"
        _figure(fig_path, spec, swept, shown, table)
    return {"directory": str(project.path), "name": spec.name, "jobs": len(rows),
            "done": sum(r["state"] == "done" for r in rows), "failed": len(failed), "groups": len(table),
            "metrics": len(metric_names), "csv": str(outdir / "summary.csv"), "jobs_csv": str(outdir / "jobs.csv"),
            "markdown": str(outdir / "summary.md"), "figure": str(fig_path) if fig_path else None,
            "failed_jobs": [{"id": r["id"], "reason": r["detail"], **r["sp"]} for r in failed],
            "undefined": [{"id": r["id"], "metric": name} for r, name in undefined]}


def _fmt(x):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def _write_csv(path, cols, rows):
    from ..io import atomic_output
    buf = _stdio.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: _fmt(r.get(c)) if isinstance(r.get(c), float) else r.get(c, "") for c in cols})
    with atomic_output(path, overwrite=True, suffix=".csv.part") as tmp:
        Path(tmp).write_text(buf.getvalue())


def _pm(mean, sem):
    return "–" if not math.isfinite(mean) else f"{Estimate(mean, sem):.4g}"


def _markdown(spec, const, swept, shown, table, failed, njobs, nmetrics):
    lines = [f"# Campaign `{spec.name}`", "",
             f"{njobs} jobs; operations: {', '.join(o.name for o in spec.operations)}. "
             f"Mean ± standard error over `{SEED_KEY}` (n = seeds with a result)."]
    if const:
        lines += ["", "Constant parameters: " + ", ".join(f"`{k} = {v}`" for k, v in const.items()) + "."]
    lines += [""]
    head = swept + ["jobs", "done", "failed"] + [f"{m} (n)" for m in shown]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in table:
        cells = [_fmt(g[k]) for k in swept] + [str(g["jobs"]), str(g["done"]), str(g["failed"])]
        cells += [f"{_pm(g[m + '_mean'], g[m + '_sem'])} ({g[m + '_n']})" for m in shown]
        lines.append("| " + " | ".join(cells) + " |")
    if nmetrics > len(shown):
        lines += ["", f"All {nmetrics} metrics are in `summary.csv`; per job in `jobs.csv`."]
    lines += ["", f"## Failed jobs ({len(failed)})", ""]
    if failed:
        lines += ["| job | parameters | reason |", "|---|---|---|"]
        for r in failed:
            params = ", ".join(f"{k}={v}" for k, v in r["sp"].items() if k not in const)
            reason = r["detail"].replace("|", "\\|").replace("\n", " ")
            lines.append(f"| `{r['id'][:8]}` | {params} | {reason} |")
    else:
        lines.append("None.")
    return "\n".join(lines) + "\n"


def _figure(path, spec, swept, shown, table):
    """Mean ± standard error of each shown metric against the first swept numeric parameter."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..io import atomic_output
    xkey = next((k for k in swept if all(isinstance(v, (int, float)) for v in spec.parameters[k])), None)
    others = [k for k in swept if k != xkey]
    n = len(shown)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
    series = {}
    for g in table:
        series.setdefault(tuple(g[k] for k in others), []).append(g)
    for ax, m in zip(axes.flat, shown):
        for key, gs in series.items():
            gs = sorted(gs, key=lambda g: g[xkey] if xkey else 0)
            x = [g[xkey] if xkey else i for i, g in enumerate(gs)]
            y = [g[m + "_mean"] for g in gs]
            e = [g[m + "_sem"] if math.isfinite(g[m + "_sem"]) else 0.0 for g in gs]
            label = ", ".join(f"{k}={v}" for k, v in zip(others, key)) or None
            ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=label)
        ax.set_xlabel(xkey or "group")
        ax.set_ylabel(m)
        if len(series) > 1:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(f"campaign {spec.name}: mean ± s.e. over seeds")
    fig.tight_layout()
    with atomic_output(path, overwrite=True, suffix=".png.part") as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
