"""The claims table of the studies, and the small helpers every ``studies/<name>/run.py`` shares.

Run as a script, it collects ``studies/*/results/results.json`` and prints one Markdown table
(claim | study | measured value ± error | expected | verdict) to stdout::

    python studies/claims.py

Imported by the run scripts (``sys.path`` gets ``studies/``), it gives them the uniform layout:
:func:`options` (``--quick``), :func:`load_spec` (the ``[quick]`` or ``[full]`` table of ``spec.toml``),
:func:`claim` and :func:`write_results` (``results/results.json``, ``results/results.md`` and the README's
section between ``<!-- results -->`` and ``<!-- /results -->``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import tomllib

import numpy as np
from pathlib import Path

STUDIES = Path(__file__).resolve().parent
VERDICTS = ("supported", "not supported", "partly", "inconclusive")
START, END = "<!-- results -->", "<!-- /results -->"


def options(description: str) -> argparse.Namespace:
    """Parse the one flag every study takes: ``--quick`` (the few-minute size)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help="the quick size of spec.toml (a few minutes)")
    return ap.parse_args()


def load_spec(study_dir: Path, quick: bool) -> dict:
    """The ``[quick]`` or ``[full]`` table of the study's ``spec.toml`` (plus ``size``)."""
    spec = tomllib.loads((Path(study_dir) / "spec.toml").read_text())
    size = "quick" if quick else "full"
    params = dict(spec[size])
    params["size"] = size
    return params


def _finite(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def claim(claim: str, measured: str, value, error, expected: str, verdict: str, note: str = "") -> dict:
    """One row of ``results.json``; ``verdict`` must be one of :data:`VERDICTS`."""
    if verdict not in VERDICTS:
        raise ValueError(f"verdict {verdict!r}: expected one of {VERDICTS}")
    return {"claim": claim, "measured": measured, "value": _finite(value), "error": _finite(error),
            "expected": expected, "verdict": verdict, "note": note}


def fit_power(x, y):
    """``y = A x^b`` over the points with ``y > 0`` (:func:`nullstress.contacts.power_law_fit`, unweighted,
    covariance scaled by the residuals): ``(b, stderr of b)``, or ``(nan, nan)`` with fewer than 3 points."""
    from nullstress.contacts import power_law_fit
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0)
    if ok.sum() < 3:
        return float("nan"), float("nan")
    fit = power_law_fit(x[ok], y[ok])
    return float(fit.beta), float(fit.beta_err)


def fmt(value, error=None) -> str:
    """``value ± error`` with a sensible number of digits."""
    if value is None:
        return "n/a"
    if error is None:
        return f"{value:.4g}"
    return f"{value:.4g} ± {error:.2g}"


def md_table(header, rows) -> str:
    """A Markdown table from a header list and rows of already formatted cells."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def write_results(study_dir: Path, name: str, claims: list, sections: str, figures=(), params=None,
                  seconds: float | None = None) -> dict:
    """Write ``results/results.json``, ``results/results.md`` and the README's results section.

    ``sections`` is Markdown (the study's own tables); ``figures`` are file names inside ``results/``.
    Files are written to a temporary name and renamed, so an interrupted run leaves the old ones.
    """
    study_dir = Path(study_dir)
    res = study_dir / "results"
    res.mkdir(exist_ok=True)
    doc = {"study": name, "size": (params or {}).get("size"), "params": params or {},
           "seconds": None if seconds is None else round(seconds, 1), "claims": claims}
    summary = md_table(["claim", "measured", "value ± error", "expected", "verdict"],
                       [[c["claim"], c["measured"], fmt(c["value"], c["error"]), c["expected"],
                         f"**{c['verdict']}**"] for c in claims])
    notes = "\n".join(f"- *{c['claim']}*: {c['note']}" for c in claims if c["note"])
    figs = "\n".join(f"![{f}](results/{f})" for f in figures)
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    size = doc["size"] or "?"
    body = (f"Size: **{size}** ({doc['seconds']} s, {when}); regenerate with `python studies/{name}/run.py"
            f"{' --quick' if size == 'quick' else ''}`.\n\n{summary}\n\n{notes}\n\n{sections}\n\n{figs}\n")
    _atomic_text(res / "results.json", json.dumps(doc, indent=1) + "\n")
    _atomic_text(res / "results.md", f"# {name}: results\n\n" + body.replace("](results/", "]("))
    readme = study_dir / "README.md"
    text = readme.read_text()
    if START in text and END in text:
        head, rest = text.split(START, 1)
        _, tail = rest.split(END, 1)
        _atomic_text(readme, f"{head}{START}\n{body}{END}{tail}")
    return doc


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def savefig(fig, study_dir: Path, name: str) -> str:
    """Save a matplotlib figure as ``results/<name>`` (atomic rename) and return the name."""
    res = Path(study_dir) / "results"
    res.mkdir(exist_ok=True)
    tmp = res / ("tmp_" + name)
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    os.replace(tmp, res / name)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return name


def collect(root: Path = STUDIES) -> list:
    """Every study's results.json (``studies/*/results/results.json``), sorted by study name."""
    docs = []
    for p in sorted(root.glob("*/results/results.json")):
        try:
            docs.append(json.loads(p.read_text()))
        except (OSError, json.JSONDecodeError) as e:
            print(f"warning: {p}: {e}", file=sys.stderr)
    return docs


def table(docs) -> str:
    """The claims table: claim | study | measured value ± error | expected | verdict."""
    rows = []
    for d in docs:
        for c in d.get("claims", []):
            size = d.get("size")
            study = f"[{d['study']}](studies/{d['study']}/)" + (f" ({size})" if size else "")
            rows.append([c["claim"], study, f"{c['measured']}: {fmt(c.get('value'), c.get('error'))}",
                         c["expected"], f"**{c['verdict']}**"])
    return md_table(["claim", "study", "measured value ± error", "expected", "verdict"], rows)


# ------------------------------------------------------------------ LAMMPS packs through a campaign
def campaign_jobs(study_dir: Path, name: str, parameters: dict, operations=("pack",), parallel: int = 2,
                  timeout: int = 900):
    """Run a ``nullstress.campaign`` and return ``[(state_point, job_directory)]`` for every job.

    ``parameters`` is the campaign's ``[parameters]`` table (lists are swept as a product, seeds included).
    The workspace is ``results/campaign_<name>_<hash of the spec>/`` (not committed): a rerun skips the
    operations already done, a killed run redoes only the unfinished jobs, and a failed job keeps its
    reason in its ``job.doc`` (reported here on stderr by the callers that miss its output).
    """
    from nullstress import campaign as camp
    import hashlib
    import signac

    res = Path(study_dir) / "results"
    res.mkdir(exist_ok=True)
    spec = {"campaign": {"name": name, "operations": list(operations), "timeout": timeout, "attempts": 2, "np": 1},
            "parameters": parameters}
    text = _toml(spec)
    # one workspace per spec: campaign init refuses a changed spec in an existing workspace, and a
    # changed spec must not reuse results made with other parameters
    directory = res / f"campaign_{name}_{hashlib.sha1(text.encode()).hexdigest()[:8]}"
    spec_path = res / f"campaign_{name}.toml"
    _atomic_text(spec_path, text)
    camp.init_campaign(spec_path, directory)
    camp.run_campaign(directory, parallel=parallel, progress=False)
    project = signac.get_project(str(directory))
    jobs = sorted(project, key=lambda j: sorted(j.statepoint().items()))
    return [(dict(j.statepoint()), Path(j.path), dict(j.doc)) for j in jobs]


def campaign_packs(study_dir: Path, name: str, parameters: dict, parallel: int = 2, timeout: int = 900):
    """Pour LAMMPS packs through :func:`campaign_jobs` (operation ``pack``): ``[(state_point, ContactNetwork)]``.

    A pour that failed is left out, with its recorded reason on stderr.
    """
    from nullstress.io import read_network

    out = []
    for sp, path, doc in campaign_jobs(study_dir, name, parameters, ("pack",), parallel, timeout):
        if (path / "pack.h5").exists():
            out.append((sp, read_network(path / "pack.h5")))
        else:
            print(f"warning: campaign {name}: job {sp} has no pack ({doc})", file=sys.stderr)
    return out


def _toml(spec: dict) -> str:
    """A two-level dict as TOML (strings, numbers, booleans and flat lists are all campaign specs need)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)
    lines = []
    for section, table in spec.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {val(v)}" for k, v in table.items()]
        lines.append("")
    return "\n".join(lines)


def update_readme(path: Path, text: str, start="<!-- claims -->", end="<!-- /claims -->") -> None:
    """Put ``text`` between the ``start`` and ``end`` markers of ``path`` (the top README's claims table)."""
    doc = Path(path).read_text()
    if start not in doc or end not in doc:
        raise SystemExit(f"{path}: markers {start} ... {end} not found; add them where the table goes")
    head, rest = doc.split(start, 1)
    _, tail = rest.split(end, 1)
    _atomic_text(Path(path), f"{head}{start}\n{text}\n{end}{tail}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="Collect every study's results/results.json into one claims table.")
    ap.add_argument("--readme", metavar="README.md", help="also write the table into this file between "
                    "<!-- claims --> and <!-- /claims --> (the top README)")
    a = ap.parse_args()
    t = table(collect())
    print(t)
    if a.readme:
        update_readme(Path(a.readme), t.replace("](studies/", "](studies/"))
