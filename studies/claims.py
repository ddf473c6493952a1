"""The claims tables of the studies, and the small helpers every ``studies/<name>/run.py`` shares.

Run as a script, it collects ``studies/*/results/results.json`` and prints two Markdown tables to stdout::

    python studies/claims.py                    # print
    python studies/claims.py --readme README.md # also write them into the top README

*Verification*: identities and code checks (a sum rule, an exact lattice, stiffness response = LAMMPS, a
count that holds by construction). *Claims*: statements of the paper that could come out either way, each
with the number of independent packs, an error over packs, the expected value and where it comes from (a
section of the paper, the jamming literature cited, or this project's own earlier trial), and a verdict
taken by a rule stated in the study's README before the run (:func:`window_verdict`).

Rows that a later study decides (the light cone: ``studies/light_cone``) are listed in ``superseded.toml``
next to this file: their numbers stay, their verdict cell points to the study that decides them.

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
VERDICTS = ("supported", "not supported", "partly", "inconclusive", "superseded")
KINDS = ("claim", "verification")
SUPERSEDED = STUDIES / "superseded.toml"
START, END = "<!-- results -->", "<!-- /results -->"


def options(description: str, extra=()) -> argparse.Namespace:
    """Parse the flags every study takes: ``--quick`` (the few-minute size) and ``--cached`` (analyse the
    packs its campaigns have made so far, pouring nothing; studies without campaigns ignore it); ``extra``:
    ``[(flag, help)]`` of a study's own switches."""
    ap = argparse.ArgumentParser(description=description)
    for flag, text in extra:
        ap.add_argument(flag, action="store_true", help=text)
    ap.add_argument("--quick", action="store_true", help="the quick size of spec.toml (a few minutes)")
    ap.add_argument("--cached", action="store_true",
                    help="pour nothing: analyse the packs the study's campaigns have finished so far (the "
                         "results then say how many packs each row has)")
    return ap.parse_args()


def control_options(doc: str, study_dir: Path, packs: int, quick_packs: int, argv=None):
    """The flags of a control script over N independent packs (seeds 1..N): ``--quick`` (spec's quick size)
    and ``--packs N`` (default ``packs``, or ``quick_packs`` with --quick; the README states the default).
    Returns ``(spec, N, stem_suffix)``: the suffix is "" at the README's size, else ``_<size>_<N>``, so that
    another size never overwrites the committed results."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"the quick size of spec.toml, {quick_packs} packs")
    ap.add_argument("--packs", type=int, default=None, metavar="N",
                    help=f"packs (seeds 1..N); default {packs} (the README's), {quick_packs} with --quick")
    a = ap.parse_args(argv)
    if a.packs is not None and a.packs < 2:
        ap.error(f"--packs {a.packs}: expected N >= 2 (errors are over packs)")
    p = load_spec(study_dir, a.quick)
    n = a.packs or (quick_packs if a.quick else packs)
    return p, n, "" if (p["size"] == "full" and a.packs is None) else f"_{p['size']}_{n}"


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


def claim(claim: str, measured: str, value, error, expected: str, verdict: str, note: str = "", *,
          kind: str = "claim", packs: int | None = None, source: str = "", rule: str = "",
          superseded_by: str | None = None) -> dict:
    """One row of ``results.json``.

    ``verdict`` is one of :data:`VERDICTS`, ``kind`` one of :data:`KINDS`. A ``claim`` row says over how
    many independent ``packs`` its ``error`` was taken (standard error or bootstrap over packs, never over
    the sources or contacts of one pack), where its ``expected`` value comes from (``source``) and the
    verdict ``rule`` that was applied (stated in the study's README before the run).
    """
    if verdict not in VERDICTS:
        raise ValueError(f"verdict {verdict!r}: expected one of {VERDICTS}")
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: expected one of {KINDS}")
    verdict, why = min_packs(kind, packs, verdict)
    if why:
        note = why + ("; " + note if note else "")
    return {"claim": claim, "measured": measured, "value": _finite(value), "error": _finite(error),
            "expected": expected, "verdict": verdict, "note": note, "kind": kind,
            "packs": None if packs is None else int(packs), "source": source, "rule": rule,
            "superseded_by": superseded_by}


MIN_PACKS = 3


def min_packs(kind, packs, verdict):
    """A claim decided on fewer than :data:`MIN_PACKS` independent packs is shown ``inconclusive``: its
    standard error over packs is too uncertain to decide. Returns ``(verdict, why)``."""
    if kind == "claim" and packs is not None and packs < MIN_PACKS and verdict in ("supported", "not supported",
                                                                                   "partly"):
        return "inconclusive", f"{verdict} on {packs} pack(s), fewer than {MIN_PACKS}: shown inconclusive"
    return verdict, ""


def window_verdict(value, error, lo=-math.inf, hi=math.inf, k: float = 3.0) -> str:
    """The verdict of a measured ``value ± error`` against the expected window ``[lo, hi]``.

    ``supported`` if the whole interval ``value ± k·error`` lies inside the window, ``not supported`` if it
    lies wholly outside, ``inconclusive`` otherwise (and when there is no error, i.e. fewer than two packs).
    A value outside the window is never supported, whatever its error. ``k = 3``: with a handful of packs
    the standard error is itself uncertain by ~40 %, and three of them keep a false verdict rare.
    """
    if value is None or not math.isfinite(value):
        return "inconclusive"
    if error is None or not math.isfinite(error):
        return "inconclusive"
    a, b = value - k * error, value + k * error
    if lo <= a and b <= hi:
        return "supported"
    if b < lo or a > hi:
        return "not supported"
    return "inconclusive"


def mean_sem(values):
    """Mean and standard error over independent units (packs), :func:`nullstress.stats.mean_sem`, as
    ``(value, sem)`` with ``sem = None`` for fewer than two units (no error over packs)."""
    from nullstress.stats import mean_sem as _ms
    e = _ms(list(np.ravel(np.asarray(values, float))))
    return e.value, (e.sem if math.isfinite(e.sem) else None)


def fit_power(x, y):
    """``y = A x^b`` over the points with ``x, y > 0`` (:func:`nullstress.stats.power_law_fit`, unweighted,
    covariance scaled by the residuals): ``(b, stderr of b)``, or ``(nan, nan)`` with fewer than 3 points."""
    from nullstress.stats import power_law_fit
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0)
    if ok.sum() < 3:
        return float("nan"), float("nan")
    fit = power_law_fit(x[ok], y[ok])
    return float(fit.beta), float(fit.beta_err)


def solver_agreement(net) -> dict:
    """The isostatic solver's forces against LAMMPS's on one frictionless pack: ``{solver, diff, diff_median}``
    (mean and median relative difference, grain and wall contacts together, ``isostatic.compare_forces``); a
    pack whose load excites a soft mode gets the error's name as ``solver`` and NaN differences, and the
    study goes on."""
    from nullstress import isostatic as I
    from nullstress.errors import NullstressError
    try:
        sol = I.solve_forces(net)
    except NullstressError as e:
        return {"solver": type(e).__name__, "diff": float("nan"), "diff_median": float("nan")}
    cmp = I.compare_forces(np.concatenate([net.normal_forces, net.wall_normal_forces]),
                           np.concatenate([sol.normal_forces, sol.wall_normal_forces]))
    return {"solver": sol.status, "diff": cmp["mean_rel"], "diff_median": cmp["median_rel"]}


def fmt(value, error=None) -> str:
    """``value ± error`` with a sensible number of digits: ``n/a`` for a missing or non-finite value, the value
    alone when the error is missing or not finite (one pack: no error bar to show, never ``± nan``)."""
    if value is None or not math.isfinite(value):
        return "n/a"
    if error is None or not math.isfinite(error):
        return f"{value:.4g}"
    return f"{value:.4g} ± {error:.2g}"


def md_table(header, rows) -> str:
    """A Markdown table from a header list and rows of already formatted cells."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def write_results(study_dir: Path, name: str, claims: list, sections: str, figures=(), params=None,
                  seconds: float | None = None, when: str | None = None) -> dict:
    """Write ``results/results.json``, ``results/results.md`` and the README's results section.

    ``sections`` is Markdown (the study's own tables); ``figures`` are file names inside ``results/``.
    Files are written to a temporary name and renamed, so an interrupted run leaves the old ones.
    """
    study_dir = Path(study_dir)
    res = study_dir / "results"
    res.mkdir(exist_ok=True)
    doc = {"study": name, "size": (params or {}).get("size"), "params": params or {},
           "seconds": None if seconds is None else round(seconds, 1), "claims": claims,
           "sections": sections, "figures": list(figures)}
    summary = md_table(["claim", "kind", "packs", "measured", "value ± error", "expected (source)", "verdict"],
                       [[c["claim"], c.get("kind", "claim"), "" if c.get("packs") is None else c["packs"],
                         c["measured"], fmt(c["value"], c["error"]),
                         c["expected"] + (f" ({c['source']})" if c.get("source") else ""),
                         f"**{c['verdict']}**"] for c in claims])
    notes = "\n".join(f"- *{c['claim']}*: " + " ".join(x for x in (
        f"Rule: {c['rule']}." if c.get("rule") else "", c["note"]) if x) for c in claims
        if c["note"] or c.get("rule"))
    figs = "\n".join(f"![{f}](results/{f})" for f in figures)
    when = when or time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    size = doc["size"] or "?"
    body = (f"Size: **{size}** ({doc['seconds']} s, {when}); regenerate with `python studies/{name}/run.py"
            f"{' --quick' if size == 'quick' else ''}`.\n\n{summary}\n\n{notes}\n\n{sections}\n\n{figs}\n")
    atomic_text(res / "results.json", json.dumps(doc, indent=1) + "\n")
    atomic_text(res / "results.md", f"# {name}: results\n\n" + body.replace("](results/", "]("))
    readme = study_dir / "README.md"
    text = readme.read_text()
    if START in text and END in text:
        head, rest = text.split(START, 1)
        _, tail = rest.split(END, 1)
        atomic_text(readme, f"{head}{START}\n{body}{END}{tail}")
    return doc


def _sections_of(study_dir: Path, doc: dict) -> tuple:
    """``(sections, figures)`` of a written results file: stored in results.json since 2026-12-24; for an
    older one, read back from results/results.md (its body is the summary table, the notes, the sections, the
    figures, in that order, as :func:`write_results` writes them)."""
    if "sections" in doc:
        return doc["sections"], doc.get("figures", [])
    body = (Path(study_dir) / "results" / "results.md").read_text()
    blocks = body.split("\n\n")
    i = next(k for k, b in enumerate(blocks) if b.startswith("| claim |"))
    j = i + 1
    if j < len(blocks) and blocks[j].startswith("- *"):
        j += 1
    rest = blocks[j:]
    figs = []
    if rest and all(line.startswith("![") for line in rest[-1].strip().splitlines()):
        figs = [line.split("](", 1)[1].rstrip(")") for line in rest[-1].strip().splitlines()]
        rest = rest[:-1]
    return "\n\n".join(rest).strip("\n"), figs


def replace_rows(study_dir: Path, match, rows: list, extra_seconds: float = 0.0, label: str = "") -> dict:
    """Rewrite a study's committed results with the claim rows for which ``match(row)`` is true replaced by
    ``rows`` (at the first matched row's place), everything else as it was: for a part of a study re-decided
    from its own committed files when the rest's packs are not on this disk (the light cone's 3D arm). Writes
    like :func:`write_results`; ``extra_seconds`` is added to the recorded run time, and the results' date keeps
    the full run's and adds when the ``label``-led rows were rewritten."""
    study_dir = Path(study_dir)
    doc = json.loads((study_dir / "results" / "results.json").read_text())
    old = doc["claims"]
    at = next((k for k, c in enumerate(old) if match(c)), len(old))
    kept = [c for c in old if not match(c)]
    claims = kept[:at] + list(rows) + kept[at:]
    sections, figs = _sections_of(study_dir, doc)
    sec = None if doc.get("seconds") is None else doc["seconds"] + extra_seconds
    import re
    head = (study_dir / "results" / "results.md").read_text()
    m = re.search(r"^Size: \*\*[^*]+\*\* \([^,]+, ([^)]+)\)", head, re.M)
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    when = f"{m.group(1).split('; ')[0]}; rows {label} rewritten {now}" if m else now
    return write_results(study_dir, doc["study"], claims, sections, figs, params=doc["params"], seconds=sec, when=when)


def atomic_text(path: Path, text: str) -> None:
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
    """Every study's results.json (``studies/*/results/results.json``), sorted by study name, with the
    entries of ``superseded.toml`` applied (:func:`apply_superseded`)."""
    docs = []
    for p in sorted(root.glob("*/results/results.json")):
        try:
            docs.append(json.loads(p.read_text()))
        except (OSError, json.JSONDecodeError) as e:
            print(f"warning: {p}: {e}", file=sys.stderr)
    return apply_superseded(docs, root / SUPERSEDED.name)


def apply_superseded(docs, path: Path = SUPERSEDED) -> list:
    """Re-file rows as ``superseded.toml`` says (a list of ``[[row]]`` tables).

    Each entry names a ``study`` and the start of a ``claim``; it may set ``kind`` (verification / claim),
    ``packs`` (for rows written before the field existed), ``verdict``, ``superseded_by`` (a study folder)
    and ``why``. The measured numbers are never changed. An entry that matches no row is an error, so a
    stale entry cannot hide.
    """
    path = Path(path)
    entries = tomllib.loads(path.read_text()).get("row", []) if path.exists() else []
    _apply_entries(docs, entries, path)
    for d in docs:   # the minimum-pack rule, also on rows written before claim() applied it (after the entries:
        for c in d.get("claims", []):   # a pack count set there counts too)
            v, why = min_packs(c.get("kind", "claim"), c.get("packs"), c["verdict"])
            if why:
                c["verdict"], c["why"] = v, why
    return docs


def _apply_entries(docs, entries, path):
    for e in entries:
        hits = [c for d in docs if d.get("study") == e["study"] for c in d.get("claims", [])
                if c["claim"].startswith(e["claim"])]
        if not hits:
            raise SystemExit(f"{path}: entry {e['study']!r} / {e['claim'][:60]!r} matches no row of the committed "
                             "results; remove it or correct its claim text")
        for c in hits:
            for key in ("kind", "packs", "verdict", "superseded_by", "source"):
                if key in e:
                    c[key] = e[key]
            if "superseded_by" in e and "verdict" not in e:
                c["verdict"] = "superseded"
            if e.get("why"):
                c["why"] = e["why"]
    return docs


def rows_of(docs, kind: str) -> list:
    """``[(doc, row)]`` of one kind; rows without a ``kind`` field are claims."""
    return [(d, c) for d in docs for c in d.get("claims", []) if c.get("kind", "claim") == kind]


def _verdict_cell(c) -> str:
    v = f"**{c['verdict']}**"
    if c.get("superseded_by"):
        v += f" by [{c['superseded_by']}](studies/{c['superseded_by']}/)"
    if c.get("why"):
        v += f" ({c['why']}; superseded.toml)"
    return v


def _study_cell(d) -> str:
    return f"[{d['study']}](studies/{d['study']}/) ({d.get('size') or '?'})"


def table(docs, kind: str = "claim") -> str:
    """One of the two tables: ``kind="claim"`` (with packs and the source of the expected value) or
    ``kind="verification"``."""
    if kind == "verification":
        rows = [[c["claim"], _study_cell(d), f"{c['measured']}: {fmt(c.get('value'), c.get('error'))}",
                 c["expected"], _verdict_cell(c)] for d, c in rows_of(docs, "verification")]
        return md_table(["check", "study (size)", "measured", "target", "verdict"], rows)
    rows = []
    for d, c in rows_of(docs, "claim"):
        packs = c.get("packs")
        exp = c["expected"] + (f" ({c['source']})" if c.get("source") else "")
        rows.append([c["claim"], _study_cell(d), "?" if packs is None else str(packs),
                     f"{c['measured']}: {fmt(c.get('value'), c.get('error'))}", exp, _verdict_cell(c)])
    return md_table(["claim", "study (size)", "packs", "measured value ± error over packs",
                     "expected (source)", "verdict"], rows)


def tables(docs) -> str:
    """Both tables, as the README carries them."""
    n = {k: len(rows_of(docs, k)) for k in KINDS}
    count = {v: sum(c["verdict"] == v for _, c in rows_of(docs, "claim")) for v in VERDICTS}
    tally = ", ".join(f"{count[v]} {v}" for v in VERDICTS if count[v])
    return (f"### Claims ({n['claim']} rows: {tally})\n\n"
            "Errors are standard errors (or bootstrap) over independent packs; `packs` says how many. A verdict is "
            "taken by the rule stated in the study's README (`claims.window_verdict`: supported only if the whole "
            "value ± 3 errors lies inside the expected window; a claim decided on fewer than 3 packs is shown "
            "inconclusive). *superseded* rows keep their numbers; the study named decides the statement.\n\n"
            + table(docs, "claim")
            + f"\n\n### Verification ({n['verification']} rows: identities and code checks)\n\n"
            + table(docs, "verification"))


# ------------------------------------------------------------------ LAMMPS packs through a campaign
def campaign_jobs(study_dir: Path, name: str, parameters: dict, operations=("pack",), parallel: int = 2,
                  timeout: int = 900, run: bool = True):
    """Run a ``nullstress.campaign`` and return ``[(state_point, job_directory)]`` for every job.

    ``parameters`` is the campaign's ``[parameters]`` table (lists are swept as a product, seeds included).
    The workspace is ``results/campaign_<name>_<hash of the spec>/`` (not committed): a rerun skips the
    operations already done, a killed run redoes only the unfinished jobs, and a failed job keeps its
    reason in its ``job.doc`` (reported here on stderr by the callers that miss its output).
    ``run=False`` runs and writes nothing: the jobs as they are (an unfinished job has no output yet; no
    workspace for this spec, no jobs).
    """
    from nullstress import campaign as camp
    import hashlib
    import signac

    res = Path(study_dir) / "results"
    spec = {"campaign": {"name": name, "operations": list(operations), "timeout": timeout, "attempts": 2, "np": 1},
            "parameters": parameters}
    text = camp.to_toml(spec)
    # one workspace per spec: campaign init refuses a changed spec in an existing workspace, and a
    # changed spec must not reuse results made with other parameters
    directory = res / f"campaign_{name}_{hashlib.sha1(text.encode()).hexdigest()[:8]}"
    if not run and not directory.exists():
        return []
    if run:
        res.mkdir(exist_ok=True)
        spec_path = res / f"campaign_{name}.toml"
        atomic_text(spec_path, text)
        camp.init_campaign(spec_path, directory)
        # a study script stopped by SIGTERM (the end of a sitting) unwinds like the command line: the runner
        # asks its pour to stop and gives it STOP_GRACE to keep the stages it finished; without this the
        # script died at once and the pour was killed with it (PR_SET_PDEATHSIG), its stage dumps unread
        from nullstress.errors import sigterm_unwinds
        with sigterm_unwinds():
            camp.run_campaign(directory, parallel=parallel, progress=False)
    project = signac.get_project(str(directory))
    jobs = sorted(project, key=lambda j: sorted(j.statepoint().items()))
    return [(dict(j.statepoint()), Path(j.path), dict(j.doc)) for j in jobs]


def job_failure(doc: dict, operation: str = "pack") -> str:
    """Why a campaign job has no output: the last line of its recorded error (not its whole stderr), else
    "not run yet"."""
    err = str(doc.get("failures", {}).get(operation, {}).get("error", "")).strip()
    return err.splitlines()[-1] if err else "not run yet"


def campaign_packs(study_dir: Path, name: str, parameters: dict, parallel: int = 2, timeout: int = 900,
                   run: bool = True):
    """Pour LAMMPS packs through :func:`campaign_jobs` (operation ``pack``): ``[(state_point, ContactNetwork)]``.

    A pour that failed is left out, with its recorded reason on stderr.
    """
    from nullstress.io import read_network

    out = []
    for sp, path, doc in campaign_jobs(study_dir, name, parameters, ("pack",), parallel, timeout, run):
        if (path / "pack.h5").exists():
            out.append((sp, read_network(path / "pack.h5")))
        else:
            print(f"warning: campaign {name}: job {sp} has no pack ({job_failure(doc)})", file=sys.stderr)
        # `stages = "all"`: the earlier stages of a continuation (nullstress pack --stages all), each with the
        # state point of the pour it is (its own stiffness; `stage_of` the job's final kappa). A stage file is
        # a finished static pack (written whole) even while, or if, the later stages are still running or fail
        for f in sorted(path.glob("pack.kappa*.h5")):
            net = read_network(f)
            out.append(({**sp, "stiffness": float(net.metadata["stiffness"]), "stage_of": float(sp["stiffness"])},
                        net))
    return out


def campaign_seconds(study_dir: Path, name: str, parameters: dict, operation: str = "pack", timeout: int = 900) -> float:
    """The recorded wall seconds of ``operation`` summed over a campaign's jobs (what the pours cost, however
    many sittings and parallel slots they took); runs nothing."""
    return jobs_seconds(campaign_jobs(study_dir, name, parameters, (operation,), timeout=timeout, run=False), operation)


def jobs_seconds(jobs, operation: str = "pack") -> float:
    """The recorded wall seconds of ``operation`` summed over ``jobs`` (:func:`campaign_jobs`' list)."""
    return float(sum(doc.get("results", {}).get(operation, {}).get("seconds", 0.0) for _, _, doc in jobs))


def update_readme(path: Path, text: str, start="<!-- claims -->", end="<!-- /claims -->") -> None:
    """Put ``text`` between the ``start`` and ``end`` markers of ``path`` (the top README's claims table)."""
    doc = Path(path).read_text()
    if start not in doc or end not in doc:
        raise SystemExit(f"{path}: markers {start} ... {end} not found; add them where the table goes")
    head, rest = doc.split(start, 1)
    _, tail = rest.split(end, 1)
    atomic_text(Path(path), f"{head}{start}\n{text}\n{end}{tail}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="Collect every study's results/results.json into one claims table.")
    ap.add_argument("--readme", metavar="README.md", help="also write the table into this file between "
                    "<!-- claims --> and <!-- /claims --> (the top README)")
    a = ap.parse_args()
    t = tables(collect())
    print(t)
    if a.readme:
        update_readme(Path(a.readme), t)
