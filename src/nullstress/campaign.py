"""Campaigns: parameter sweeps of nullstress commands on signac + signac-flow, resumable, parallel, cluster-ready.

A campaign is a TOML spec (parameters, swept as a product, and operations) turned into a signac workspace:
one signac job per state point, one flow operation per campaign operation. Every operation runs a
``nullstress`` sub-command (or any program) in its own process group with a timeout; its JSON summary goes
to ``job.doc`` and its result is the command's own HDF5 file, written atomically. Reruns skip what is done;
a failing, crashing or hanging run fails that job only, with the reason recorded.

Stock signac-flow behaviour that is wrong for this work, and what this module does instead (issue 8):

- one failing operation aborts ``FlowProject.run``: operations never raise, they record the failure in
  ``job.doc["failures"]`` (error, count, seconds) and a precondition caps the retries;
- flow's timeout kills a wrapper shell only: each command runs in a new session and the whole process
  group is killed on expiry (``os.killpg``);
- there is no run lock: a per-job ``fcntl.flock`` lock stops two runners executing the same job, and the
  lock file names the process group of the run it guards so that a later runner kills orphans of a runner
  that was SIGKILLed;
- ``submit --pretend`` calls ``squeue``: :class:`PretendSlurmEnvironment` uses flow's ``FakeScheduler``;
- job ids hash the state point's JSON: parameters are normalised (``1`` and ``1.0``; ``0.1+0.2`` and
  ``0.3``) before the jobs are made.

Run as ``python -m nullstress.campaign exec OPERATION JOB_ID`` from inside a campaign directory, this module
is the flow entry point used by the job scripts that ``nullstress campaign submit`` writes.
"""
from __future__ import annotations

import contextlib
import ctypes
import csv
import fcntl
import io as _stdio
import itertools
import json
import math
import os
import shlex
import signal
import socket
import string
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, NullstressError

SPEC_NAME = "campaign.toml"
LOCK_NAME = ".nullstress.lock"
LOG_DIR = "logs"
ENV_NP = "NULLSTRESS_CAMPAIGN_NP"          # MPI ranks per LAMMPS run (run --np, or the job script)
ENV_JOB = "NULLSTRESS_CAMPAIGN_JOB"        # marks a run's processes, so orphans can be found safely
ENV_RUNNER = "NULLSTRESS_CAMPAIGN_RUNNER"  # pid of the `campaign run` process
SEED_KEY = "seed"
GROUP = "campaign"  # the flow group holding every operation: what `campaign submit` sends by default
TAIL_LINES = 20
TAIL_CHARS = 2000
SUMMARY_MAX_LIST = 16


# ============================================================================================ parameters
@dataclass(frozen=True)
class Parameter:
    """A state-point parameter: its type (``int``, ``float``, ``str`` or ``any``) and what it means."""
    name: str
    kind: str
    help: str = ""


# The parameters the built-in operations know, with the command-line flag each maps to.
PARAMETERS = {p.name: p for p in (
    Parameter("dim", "int", "dimension, 2 or 3"),
    Parameter("grains", "int", "number of grains"),
    Parameter("friction", "float", "Coulomb friction coefficient mu"),
    Parameter("seed", "int", "random seed (averaged over in reports)"),
    Parameter("width", "float", "box width, in grain diameters"),
    Parameter("stiffness", "float", "contact stiffness kappa"),
    Parameter("radii", "any", "grain size distribution: uniform:W, bidisperse:R or mono"),
    Parameter("sides", "str", "lateral boundaries: walls or periodic"),
    Parameter("max_steps", "int", "settle step budget of a LAMMPS pour"),
    Parameter("protocol", "str", "pour protocol (see `nullstress pack --help`)"),
    Parameter("settle", "str", "settle route of a LAMMPS pour: md or fire"),
    Parameter("from_stiffness", "float", "stiffness continuation of a LAMMPS pour: the kappa it starts from"),
    Parameter("floor", "any", "floor of a sequential pack (see `nullstress sequential --help`)"),
    Parameter("sources", "int", "number of perturbation sources of `respond`"),
    Parameter("force", "float", "perturbation force of `respond`, in units of mg"),
    Parameter("direction", "str", "push of `respond`: vertical or horizontal"),
    Parameter("height", "float", "source height of `respond`, in mean diameters"),
    Parameter("method", "str", "`respond` method: stiffness or lammps"),
    Parameter("strain_steps", "str", "`compress` target strains, 'S1,S2,...'"),
    Parameter("gravity_factors", "str", "`compress` gravity factors, 'G1,G2,...'"),
    Parameter("margin", "float", "`compress` bulk margin, in mean diameters (small 3D packs need < 3)"),
    Parameter("support", "str", "support rule of `meanfield`: sequential or lowest"),
)}


def _normalise(key, value, kind):
    """One parameter value in canonical form, so equal values give equal signac job ids.

    Integers stay ``int``; floats are rounded to 12 significant digits (``0.1+0.2 == 0.3``); an integer
    given where a float is expected becomes a float (``1 == 1.0``), a float with an integral value given
    where an integer is expected becomes an ``int``.
    """
    where = f"parameter '{key}'"
    if isinstance(value, (list, dict)):
        raise InputError(f"{where}: expected a scalar or a flat list of scalars, got {value!r}")
    if kind in ("int", "float") and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise InputError(f"{where}: expected a{'n integer' if kind == 'int' else ' number'}, "
                         f"got {value!r} ({type(value).__name__})")
    if kind == "int":
        if isinstance(value, float) and not value.is_integer():
            raise InputError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if kind == "float" or (kind == "any" and isinstance(value, (int, float)) and not isinstance(value, bool)):
        if not math.isfinite(value):
            raise InputError(f"{where}: expected a finite number, got {value!r}")
        x = float(f"{float(value):.12g}") + 0.0  # + 0.0 turns -0.0 into 0.0
        if kind == "any" and x.is_integer():  # untyped numbers: integral values are ints, 1 == 1.0
            return int(x)
        return x
    if kind == "str" and not isinstance(value, str):
        raise InputError(f"{where}: expected a string, got {value!r} ({type(value).__name__})")
    if not isinstance(value, (str, bool, int, float)):
        raise InputError(f"{where}: expected a string or a number, got {value!r}")
    return value


# ============================================================================================ operations
@dataclass(frozen=True)
class Operation:
    """A campaign operation: command templates, the file it produces and how to run it.

    Attributes
    ----------
    name : str
        Operation name, also the flow operation name.
    steps : tuple of tuple of str
        One or more argument templates. Fields ``{param}`` take state-point values; ``{out}`` is this
        operation's output file; ``{pack}`` is the current pack (``relax``'s output if the campaign relaxes,
        else ``pack``'s or ``sequential``'s); ``{<operation>}`` is that operation's output; ``{np}`` the MPI
        ranks; ``{python}`` this interpreter. A step starting with ``{python}`` runs as is; any other step is
        a ``nullstress`` sub-command.
    output : str
        File name inside the job directory. If no step writes ``{out}``, the steps' JSON summaries are
        written there (atomically) as one JSON object keyed by step.
    flags : tuple of (param, flag, step)
        State-point parameters passed as ``flag value`` when the state point has them, to every step
        (``step`` None) or to the step running that sub-command.
    mpi : bool
        Whether the operation runs LAMMPS on ``{np}`` ranks (so a job script reserves ``np`` cores for it).
    timeout, attempts : float or None, int or None
        Per-operation overrides of the campaign's values.
    """
    name: str
    steps: tuple
    output: str
    flags: tuple = ()
    mpi: bool = False
    timeout: float | None = None
    attempts: int | None = None

    def fields(self):
        """Names of all template fields used by the steps."""
        return {f for step in self.steps for item in step
                for _, f, _, _ in string.Formatter().parse(item) if f}


def _flags(*names, step=None):
    """(parameter, flag, step) triples: ``--name-with-dashes value``, on every step or only on ``step``."""
    return tuple((n, "--" + n.replace("_", "-"), step) for n in names)


# pack and sequential both make pack.h5: later operations do not care which one made it.
BUILTIN = {
    "pack": Operation("pack", (("pack", "--np", "{np}", "--out", "{out}", "--json"),), "pack.h5",
                      _flags("dim", "grains", "friction", "seed", "width", "stiffness", "radii", "sides",
                             "protocol", "max_steps", "settle", "from_stiffness"), mpi=True),
    "sequential": Operation("sequential", (("sequential", "--out", "{out}", "--json"),), "pack.h5",
                            _flags("dim", "grains", "width", "seed", "radii", "sides", "floor")),
    "relax": Operation("relax", (("relax", "{source}", "--out", "{out}", "--json"),), "relaxed.h5",
                       _flags("friction", "stiffness", "max_steps")),
    "solve": Operation("solve", (("solve", "{pack}", "--out", "{out}", "--json"),), "solved.h5"),
    "respond": Operation("respond", (("respond", "{pack}", "--out", "{out}", "--json"),), "response.h5",
                         _flags("sources", "force", "direction", "height", "method", "seed")),
    "compress": Operation("compress", (("compress", "{pack}", "--out", "{out}", "--json"),), "compressed.h5",
                          _flags("strain_steps", "gravity_factors", "margin")),
    # analyse: summaries only; the wrapper writes them to analysis.json. Uses the solved file if there is one.
    "analyse": Operation("analyse", (("info", "{network}", "--json"), ("contacts", "{pack}", "--json"),
                                     ("meanfield", "{network}", "--json")), "analysis.json",
                         _flags("support", step="meanfield") + (("friction", "--mu", "contacts"),)),
}
SOURCES = ("pack", "sequential")
SPECIAL_FIELDS = {"out", "np", "python", "pack", "source", "network"}


# ============================================================================================ spec
@dataclass
class CampaignSpec:
    """A validated campaign spec.

    Attributes
    ----------
    name : str
    parameters : dict
        Parameter name -> list of normalised values (a scalar in the TOML file is a one-value list).
    operations : list of Operation
        In execution order (dependencies first).
    timeout : float
        Seconds a single command may run before its process group is killed.
    attempts : int
        Tries of one operation on one job before it is left failed (``campaign run --retry-failed`` resets).
    np : int
        MPI ranks of each LAMMPS run (``campaign run --np`` overrides).
    report : dict
        ``metrics``: the summary keys shown in the Markdown table and the figure (default: all numeric).
    text : str
        The spec file's text, kept in the campaign directory.
    """
    name: str
    parameters: dict
    operations: list
    timeout: float = 3600.0
    attempts: int = 2
    np: int = 1
    report: dict = field(default_factory=dict)
    text: str = ""

    def state_points(self):
        """All state points: the product of the parameter lists, in spec order."""
        keys = list(self.parameters)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(self.parameters[k] for k in keys))]

    def operation(self, name):
        for op in self.operations:
            if op.name == name:
                return op
        raise InputError(f"operation '{name}' is not part of campaign '{self.name}'")

    def files(self):
        """Template file fields -> file names, for this set of operations."""
        out = {op.name: op.output for op in self.operations}
        names = set(out)
        src = next((n for n in SOURCES if n in names), None)
        if src:
            out["source"] = out[src]
            out["pack"] = out["relax"] if "relax" in names else out[src]
            out["network"] = out["solve"] if "solve" in names else out["pack"]
        return out

    def needs(self, op):
        """Names of the operations whose outputs ``op`` reads."""
        names = {o.name for o in self.operations}
        src = next((n for n in SOURCES if n in names), None)
        alias = {"source": [src], "pack": ["relax" if "relax" in names else src],
                 "network": ["solve" if "solve" in names else ("relax" if "relax" in names else src)]}
        deps = []
        for f in sorted(op.fields()):
            if f in alias:
                deps += alias[f]
            elif f in names:
                deps.append(f)
        return [d for d in dict.fromkeys(deps) if d and d != op.name]


_CAMPAIGN_KEYS = {"name": str, "operations": list, "timeout": (int, float), "attempts": int, "np": int}
_OPERATION_KEYS = {"command": list, "argv": list, "output": str, "mpi": bool, "timeout": (int, float),
                   "attempts": int}


def _check_type(where, value, types):
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        ok = False
    else:
        ok = isinstance(value, types)
    if not ok:
        names = " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))
        raise InputError(f"{where}: expected {names}, got {value!r} ({type(value).__name__})")


def _check_keys(where, table, allowed):
    for k in table:
        if k not in allowed:
            raise InputError(f"{where}: unknown key '{k}' (expected one of: {', '.join(sorted(allowed))})")


def _custom_operation(name, t, builtin):
    where = f"[operation.{name}]"
    _check_keys(where, t, _OPERATION_KEYS)
    for k, v in t.items():
        _check_type(f"{where} {k}", v, _OPERATION_KEYS[k])
    if ("command" in t) and ("argv" in t):
        raise InputError(f"{where}: give either 'command' (nullstress sub-command) or 'argv', not both")
    base = builtin
    if "command" in t or "argv" in t:
        if builtin is not None:
            raise InputError(f"{where}: '{name}' is a built-in operation; choose another name for a custom "
                             f"command")
        step = t.get("command", t.get("argv"))
        if not step or not all(isinstance(s, str) for s in step):
            raise InputError(f"{where} {'command' if 'command' in t else 'argv'}: expected a non-empty list "
                             f"of strings")
        if "output" not in t:
            raise InputError(f"{where}: missing key 'output' (the file name the operation produces)")
        base = Operation(name, (tuple(step),), t["output"], mpi=t.get("mpi", False))
        if "argv" in t:  # an argv step is run as given, marked by a leading '!' internally
            base = Operation(name, (("!",) + tuple(step),), t["output"], mpi=t.get("mpi", False))
    elif builtin is None:
        raise InputError(f"{where}: unknown operation '{name}' (built-ins: {', '.join(BUILTIN)}; a custom "
                         f"operation needs 'command' or 'argv' and 'output')")
    else:
        if "output" in t or "mpi" in t:
            raise InputError(f"{where}: 'output' and 'mpi' of built-in operation '{name}' are fixed")
    out = base.output
    if "/" in out or out.startswith(".") or not out:
        raise InputError(f"{where} output: expected a plain file name inside the job directory, got {out!r}")
    if "out" not in base.fields() and not out.endswith(".json"):
        raise InputError(f"{where} output: an operation whose command does not write {{out}} stores its "
                         f"JSON summary, so its output must end in .json (got {out!r})")
    timeout = t.get("timeout", base.timeout)
    if timeout is not None and timeout <= 0:
        raise InputError(f"{where} timeout: expected seconds > 0, got {timeout!r}")
    attempts = t.get("attempts", base.attempts)
    if attempts is not None and attempts < 1:
        raise InputError(f"{where} attempts: expected an integer >= 1, got {attempts!r}")
    return Operation(base.name, base.steps, base.output, base.flags, base.mpi,
                     None if timeout is None else float(timeout), attempts)


def parse_spec(data: dict, text: str = "", source: str = "spec") -> CampaignSpec:
    """Validate a campaign spec (the parsed TOML) before anything runs.

    Parameters
    ----------
    data : dict
        ``[campaign]`` (name, operations, timeout, attempts, np), ``[parameters]`` (name = value or list of
        values, swept as a product), optional ``[operation.NAME]`` tables (custom operations, or timeout /
        attempts of a built-in one) and ``[report]`` (metrics).
    text, source : str
        The file's text (kept in the campaign) and its name for messages.

    Raises
    ------
    InputError
        Naming the offending key: unknown section, parameter or operation, wrong type, empty sweep,
        a value listed twice, an operation whose input no other operation makes.
    """
    _check_keys(source, data, {"campaign", "parameters", "operation", "report"})
    camp = data.get("campaign")
    if not isinstance(camp, dict):
        raise InputError(f"{source}: missing [campaign] table (name, operations, timeout, attempts, np)")
    _check_keys("[campaign]", camp, _CAMPAIGN_KEYS)
    for k, v in camp.items():
        _check_type(f"[campaign] {k}", v, _CAMPAIGN_KEYS[k])
    ops_listed = camp.get("operations")
    if not ops_listed:
        raise InputError(f"[campaign] operations: expected a non-empty list of operations "
                         f"(built-ins: {', '.join(BUILTIN)})")
    if not all(isinstance(o, str) for o in ops_listed):
        raise InputError(f"[campaign] operations: expected a list of operation names, got {ops_listed!r}")
    if len(set(ops_listed)) != len(ops_listed):
        raise InputError(f"[campaign] operations: an operation is listed twice in {ops_listed!r}")
    tables = data.get("operation", {})
    _check_type("[operation]", tables, dict)
    for name in tables:
        if name not in ops_listed:
            raise InputError(f"[operation.{name}]: operation '{name}' is not in [campaign] operations")
    ops = []
    for name in ops_listed:
        t = tables.get(name, {})
        _check_type(f"[operation.{name}]", t, dict)
        if name not in BUILTIN and not t:
            raise InputError(f"[campaign] operations: unknown operation '{name}' (built-ins: "
                             f"{', '.join(BUILTIN)}; define a custom one in an [operation.{name}] table)")
        ops.append(_custom_operation(name, t, BUILTIN.get(name)))
    if sum(o.name in SOURCES for o in ops) > 1:
        raise InputError("[campaign] operations: 'pack' and 'sequential' both make pack.h5; choose one")
    outputs = {}
    for o in ops:
        if o.output in outputs:
            raise InputError(f"[operation.{o.name}] output: '{o.output}' is also the output of "
                             f"'{outputs[o.output]}'")
        outputs[o.output] = o.name
    names = {o.name for o in ops}

    for o in ops:
        need = {"source", "pack", "network"} & o.fields()
        if need and not (names & set(SOURCES)):
            raise InputError(f"[campaign] operations: '{o.name}' reads a pack; add 'pack' or 'sequential'")

    # parameters: known names and types; a parameter no operation uses is refused (it would be a typo).
    params = data.get("parameters", {})
    _check_type("[parameters]", params, dict)
    used = {}
    for o in ops:
        for p, _, _ in o.flags:
            used.setdefault(p, PARAMETERS[p].kind)
        for f in o.fields():
            if f in SPECIAL_FIELDS or f in names:
                continue
            if f in SOURCES or f in BUILTIN:
                raise InputError(f"[operation.{o.name}]: uses {{{f}}} but '{f}' is not in [campaign] "
                                 f"operations")
            if f not in params:
                raise InputError(f"[operation.{o.name}]: uses {{{f}}} but [parameters] has no '{f}'")
            used.setdefault(f, PARAMETERS[f].kind if f in PARAMETERS else "any")
    if "compress" in names and not {"strain_steps", "gravity_factors"} & set(params):
        raise InputError("[parameters]: operation 'compress' needs 'strain_steps' or 'gravity_factors' "
                         "(e.g. strain_steps = \"0.001,0.002,0.004\")")
    norm = {}
    for key, values in params.items():
        if key not in used:
            hint = f" ({PARAMETERS[key].help})" if key in PARAMETERS else ""
            takes = sorted(used) or ["none"]
            raise InputError(f"[parameters] {key}: unknown parameter{hint}: no operation of this campaign "
                             f"uses it (they take: {', '.join(takes)})")
        vals = values if isinstance(values, list) else [values]
        if not vals:
            raise InputError(f"[parameters] {key}: empty sweep; give at least one value")
        vals = [_normalise(key, v, used[key]) for v in vals]
        if len(set(map(repr, vals))) != len(vals):
            raise InputError(f"[parameters] {key}: a value appears twice after normalisation: {vals!r}")
        norm[key] = vals

    timeout = float(camp.get("timeout", 3600.0))
    if timeout <= 0:
        raise InputError(f"[campaign] timeout: expected seconds > 0, got {timeout!r}")
    attempts = camp.get("attempts", 2)
    if attempts < 1:
        raise InputError(f"[campaign] attempts: expected an integer >= 1, got {attempts!r}")
    np_ = camp.get("np", 1)
    if np_ < 1:
        raise InputError(f"[campaign] np: expected an integer >= 1, got {np_!r}")
    report = data.get("report", {})
    _check_type("[report]", report, dict)
    _check_keys("[report]", report, {"metrics"})
    metrics = report.get("metrics", [])
    _check_type("[report] metrics", metrics, list)
    spec = CampaignSpec(camp.get("name", "campaign"), norm, [], timeout, attempts, np_, dict(report), text)
    spec.operations = _order(spec, ops)
    return spec


def _order(spec, ops):
    """Dependencies first (a topological order), otherwise as listed."""
    spec.operations = ops
    done, order = set(), []
    pending = list(ops)
    while pending:
        for o in pending:
            if all(d in done for d in spec.needs(o)):
                order.append(o)
                done.add(o.name)
                pending.remove(o)
                break
        else:
            raise InputError(f"[campaign] operations: circular inputs among {[o.name for o in pending]}")
    return order


def load_spec(path) -> CampaignSpec:
    """Read and validate a TOML campaign spec; see :func:`parse_spec`."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"campaign spec {p}: cannot be read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"campaign spec {p}: not valid TOML ({exc})") from None
    return parse_spec(data, text, source=str(p))


# ============================================================================================ running one operation
def _render(item, ctx):
    try:
        return item.format(**ctx)
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(f"cannot fill template {item!r}: {exc}") from None


def _value_str(v):
    return repr(v) if isinstance(v, float) else str(v)


def command_lines(spec, op, sp, jobdir, np_=None):
    """The argv lists ``op`` runs for state point ``sp`` in ``jobdir``."""
    jobdir = Path(jobdir)
    np_ = int(np_ or current_np(spec))
    ctx = {k: _value_str(v) for k, v in sp.items()}
    ctx.update({k: str(jobdir / f) for k, f in spec.files().items()})
    ctx.update(out=str(jobdir / op.output), np=str(np_ if op.mpi else 1), python=sys.executable)
    lines = []
    for step in op.steps:
        if step[0] == "!":
            argv = [_render(s, ctx) for s in step[1:]]
        else:
            argv = [sys.executable, "-m", "nullstress"] + [_render(s, ctx) for s in step]
            for p, flag, only in op.flags:
                if p in sp and only in (None, step[0]):
                    argv += [flag, _value_str(sp[p])]
        lines.append(argv)
    return lines


def current_np(spec):
    """MPI ranks per LAMMPS run: ``$NULLSTRESS_CAMPAIGN_NP`` (set by ``run --np`` or a job script) or the spec."""
    v = os.environ.get(ENV_NP)
    return int(v) if v else spec.np


def _pdeathsig():
    """prctl(PR_SET_PDEATHSIG, SIGKILL) of this process, resolved before any fork (Linux only)."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    return lambda: prctl(1, signal.SIGKILL)  # 1 == PR_SET_PDEATHSIG


_SET_PDEATHSIG = _pdeathsig()


def _alive_group_of(job_id, pgid):
    """True if process group ``pgid`` exists and its leader is a run of job ``job_id`` (checked in /proc)."""
    try:
        env = Path(f"/proc/{int(pgid)}/environ").read_bytes()
    except (OSError, ValueError):
        return False
    return f"{ENV_JOB}={job_id}".encode() in env.split(b"\0")


@contextlib.contextmanager
def job_lock(job):
    """Hold the per-job lock (``fcntl.flock``); yield the open lock file, or None if another runner holds it.

    The kernel drops the lock when its holder dies, even by SIGKILL, so a killed runner never leaves the job
    locked. The lock file records the process group of the command being run, so that the next holder can
    kill what a killed runner left behind.
    """
    fd = os.open(os.path.join(job.path, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield None
            return
        try:
            with os.fdopen(os.dup(fd), "r+") as fh:
                yield fh
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def is_locked(job):
    """True while another process holds ``job``'s lock (the job is running)."""
    path = os.path.join(job.path, LOCK_NAME)
    if not os.path.exists(path):
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def _write_lock(fh, record):
    fh.seek(0)
    fh.truncate()
    fh.write(json.dumps(record))
    fh.flush()


def _clean_job(job, spec, op, fh):
    """Undo what an interrupted run left: kill its orphaned process group, delete ``*.part`` files and the
    stale output of ``op`` (it has no record in ``job.doc``, so it cannot be trusted)."""
    fh.seek(0)
    try:
        rec = json.loads(fh.read() or "{}")
    except json.JSONDecodeError:
        rec = {}
    pgid = rec.get("pgid")
    if pgid and _alive_group_of(job.id, pgid):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pgid, signal.SIGKILL)
    for part in Path(job.path).glob(".*.part"):
        with contextlib.suppress(FileNotFoundError):
            part.unlink()
    with contextlib.suppress(FileNotFoundError):
        os.unlink(job.fn(op.output))
    _write_lock(fh, {})


def _tail(path):
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.rstrip().splitlines()[-TAIL_LINES:])[-TAIL_CHARS:]


def _reason(stderr_tail, returncode):
    """One line saying why a command failed: its own error line (a LAMMPS ERROR if there is one)."""
    lines = [ln.strip() for ln in stderr_tail.splitlines() if ln.strip()]
    for pat in ("ERROR", "error:", "Error", "Traceback"):
        hits = [ln for ln in lines if pat in ln]
        if hits:
            return hits[-1] if pat != "Traceback" else lines[-1]
    if lines:
        return lines[-1]
    if returncode is not None and returncode < 0:
        return f"killed by signal {signal.Signals(-returncode).name}"
    return f"exit status {returncode}"


def _last_json(stdout_path):
    """The last line of a command's stdout that is a JSON object, or None."""
    try:
        lines = Path(stdout_path).read_text(errors="replace").splitlines()
    except OSError:
        return None
    for ln in reversed(lines):
        ln = ln.strip()
        if ln.startswith("{"):
            with contextlib.suppress(json.JSONDecodeError):
                obj = json.loads(ln)
                if isinstance(obj, dict):
                    return obj
    return None


def small_summary(obj, prefix=""):
    """Scalars and short lists of a JSON summary, flattened to ``a/b`` keys: what fits in ``job.doc``.

    (signac refuses dots in document keys: a dot in a key becomes ``_``.)
    """
    out = {}
    for k, v in (obj or {}).items():
        key = prefix + str(k).replace(".", "_")
        if isinstance(v, dict):
            out.update(small_summary(v, key + "/"))
        elif isinstance(v, (list, tuple)):
            if len(v) <= SUMMARY_MAX_LIST and all(isinstance(x, (int, float, str, bool)) or x is None
                                                  for x in v):
                out[key] = list(v)
        elif isinstance(v, (int, float, str, bool)) or v is None:
            out[key] = v
    return out


class _Failure(Exception):
    def __init__(self, reason, tail="", returncode=None):
        super().__init__(reason)
        self.reason, self.tail, self.returncode = reason, tail, returncode


def _run_command(argv, job, step_name, timeout, fh, record, limit=None):
    """Run one command in its own process group; kill the group on timeout or interruption."""
    logs = Path(job.path) / LOG_DIR
    logs.mkdir(exist_ok=True)
    out_path, err_path = logs / f"{step_name}.out", logs / f"{step_name}.err"
    env = dict(os.environ)
    env[ENV_JOB] = job.id
    env.setdefault("OMP_NUM_THREADS", "1")
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        err.write(f"$ {shlex.join(argv)}\n".encode())
        err.flush()
        proc = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL, cwd=job.path, env=env,
                                start_new_session=True, preexec_fn=_SET_PDEATHSIG)
    _write_lock(fh, dict(record, pgid=proc.pid, command=shlex.join(argv)))
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise _Failure(f"timed out after {limit or timeout:g} s (process group killed)", _tail(err_path)) from None
    except BaseException:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    # The command has exited; ranks or helpers it left in its group must not outlive it.
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    if rc != 0:
        tail = _tail(err_path)
        raise _Failure(_reason(tail, rc), tail, rc)
    return _last_json(out_path)


def execute(job, spec, op):
    """Run operation ``op`` on ``job``: never raises for a failing command, records success or failure.

    Success: ``job.doc["results"][op]`` holds the (small) JSON summary, seconds and the commands; failure:
    ``job.doc["failures"][op]`` holds ``error`` (one line), ``count``, ``seconds``, ``returncode`` and
    ``stderr`` (the tail). Returns "done", "failed" or "busy" (another runner holds the job).
    """
    if os.environ.get(ENV_RUNNER) and str(os.getpid()) != os.environ[ENV_RUNNER] and _SET_PDEATHSIG:
        _SET_PDEATHSIG()  # a pool worker of `campaign run` dies with its runner, and its command with it
    with job_lock(job) as fh:
        if fh is None:
            return "busy"
        if is_done(job, op):  # another runner finished it meanwhile
            return "done"
        _clean_job(job, spec, op, fh)
        record = {"pid": os.getpid(), "host": socket.gethostname(), "operation": op.name,
                  "started": time.time()}
        t0 = time.monotonic()
        summaries, cmds = {}, []
        try:
            timeout = op.timeout or spec.timeout
            for i, argv in enumerate(command_lines(spec, op, job.cached_statepoint, job.path)):
                step = op.name if len(op.steps) == 1 else f"{op.name}.{op.steps[i][0]}"
                cmds.append(shlex.join(argv))
                left = timeout - (time.monotonic() - t0)
                if left <= 0:
                    raise _Failure(f"timed out after {timeout:g} s (before step {step})")
                s = _run_command(argv, job, step, left, fh, record, limit=timeout)
                summaries[op.steps[i][0] if len(op.steps) > 1 else op.name] = s
            if "out" not in op.fields():
                _write_json(job.fn(op.output), summaries if len(op.steps) > 1 else (summaries[op.name] or {}))
            elif not os.path.exists(job.fn(op.output)):
                raise _Failure(f"the command exited normally but did not write {op.output}")
        except _Failure as exc:
            _record_failure(job, op, exc.reason, exc.tail, exc.returncode, time.monotonic() - t0, cmds)
            _clean_job(job, spec, op, fh)
            return "failed"
        except Exception as exc:  # a bug or an OS error: still this job only
            _record_failure(job, op, f"{type(exc).__name__}: {exc}", "", None, time.monotonic() - t0, cmds)
            _clean_job(job, spec, op, fh)
            return "failed"
        except BaseException:
            _clean_job(job, spec, op, fh)
            raise
        try:
            _record_success(job, op, summaries, cmds, time.monotonic() - t0)
        except Exception as exc:  # e.g. a summary job.doc cannot hold: the result is not trusted
            _record_failure(job, op, f"cannot record the result: {type(exc).__name__}: {exc}", "", None,
                            time.monotonic() - t0, cmds)
            _clean_job(job, spec, op, fh)
            return "failed"
        _write_lock(fh, {})
        return "done"


def _record_success(job, op, summaries, cmds, seconds):
    """Record a success in ``job.doc["results"]`` (and mark an earlier failure of ``op`` resolved)."""
    flat = {}
    for k, s in summaries.items():
        flat.update(small_summary(s, "" if len(summaries) == 1 else f"{k}/"))
    results = dict(job.doc.get("results", {}))
    results[op.name] = {"summary": flat, "seconds": round(seconds, 3),
                        "finished": time.time(), "commands": cmds}
    job.doc["results"] = results
    failures = dict(job.doc.get("failures", {}))
    if op.name in failures:
        failures[op.name] = dict(failures[op.name], resolved=True)
        job.doc["failures"] = failures


def _write_json(path, obj):
    from .io import atomic_output
    from .cli._common import _clean
    with atomic_output(path, overwrite=True) as tmp:
        Path(tmp).write_text(json.dumps(_clean(obj), indent=1))


def _record_failure(job, op, reason, tail, rc, seconds, cmds):
    failures = dict(job.doc.get("failures", {}))
    prev = failures.get(op.name, {})
    count = 0 if prev.get("resolved") else prev.get("count", 0)
    failures[op.name] = {"error": reason, "count": count + 1, "seconds": round(seconds, 3),
                         "returncode": rc, "stderr": tail, "commands": cmds, "time": time.time()}
    job.doc["failures"] = failures


def is_done(job, op):
    """Postcondition: the output exists and its summary is recorded (an output without record is stale)."""
    return os.path.exists(job.fn(op.output)) and op.name in job.doc.get("results", {})


def attempts_left(job, spec, op):
    f = job.doc.get("failures", {}).get(op.name)
    if not f or f.get("resolved"):
        return True
    return f.get("count", 0) < (op.attempts or spec.attempts)


# ============================================================================================ flow project
def _flow():
    import flow
    return flow


def project_class(spec):
    """A FlowProject subclass with one operation per campaign operation, conditions on their files."""
    flow = _flow()

    class NullstressCampaign(flow.FlowProject):
        """The flow project of one campaign spec (made at run time: the operations come from the spec)."""

    CampaignProject = NullstressCampaign
    # One group of all operations, so that one cluster job runs a state point's whole chain.
    chain = CampaignProject.make_group(name=GROUP)

    for op in spec.operations:
        needs = [spec.operation(n) for n in spec.needs(op)]

        def make(op=op, needs=needs):
            def operation(job):
                try:
                    execute(job, spec, op)
                except Exception as exc:  # never abort flow's run: the other jobs go on
                    print(f"nullstress campaign: job {job.id} operation {op.name}: {type(exc).__name__}: "
                          f"{exc}", file=sys.stderr)
            operation.__name__ = op.name
            operation.__doc__ = f"campaign operation {op.name}: {op.steps}"
            directives = {"np": (lambda job: current_np(spec)) if op.mpi else 1,
                          "walltime": (op.timeout or spec.timeout) / 3600.0}
            f = CampaignProject.operation(operation, name=op.name, directives=directives)
            f = chain(f)
            f = CampaignProject.pre(lambda job: all(is_done(job, n) for n in needs), tag=f"inputs:{op.name}")(f)
            f = CampaignProject.pre(lambda job: attempts_left(job, spec, op), tag=f"attempts:{op.name}")(f)
            f = CampaignProject.pre(lambda job: not is_locked(job), tag=f"unlocked:{op.name}")(f)
            CampaignProject.post(lambda job: is_done(job, op), tag=f"done:{op.name}")(f)
        make()
    return CampaignProject


def _entrypoint():
    return {"executable": sys.executable, "path": "-m nullstress.campaign"}


def find_root(path="."):
    """The campaign directory holding ``path`` (it has campaign.toml and a signac project)."""
    p = Path(path).resolve()
    for d in (p, *p.parents):
        if (d / SPEC_NAME).is_file() and (d / ".signac").is_dir():
            return d
    raise InputError(f"{path}: not inside a campaign directory (make one with `nullstress campaign init "
                     f"SPEC.toml DIR`)")


def open_campaign(directory, environment=None):
    """The (spec, FlowProject) of a campaign directory made by :func:`init_campaign`."""
    root = find_root(directory)
    spec = load_spec(root / SPEC_NAME)
    cls = project_class(spec)
    return spec, cls.get_project(str(root), entrypoint=_entrypoint(), environment=environment)


def init_campaign(spec_path, directory) -> dict:
    """Make (or extend) a campaign directory: validate the spec, keep it as campaign.toml, make the jobs.

    Re-running with the same spec is a no-op; a different spec in an existing campaign is refused.
    """
    spec = load_spec(spec_path)
    d = Path(directory)
    kept = d / SPEC_NAME
    if kept.exists() and kept.read_text() != spec.text:
        raise InputError(f"{d} already holds a campaign with a different spec ({kept}); use a new directory")
    if d.exists() and not kept.exists() and any(d.iterdir()):
        raise InputError(f"{d} exists and is not a campaign directory; choose an empty or new directory")
    d.mkdir(parents=True, exist_ok=True)
    flow = _flow()
    flow.FlowProject.init_project(str(d))
    if not kept.exists():
        from .io import atomic_output
        with atomic_output(kept, suffix=".toml.part") as tmp:
            Path(tmp).write_text(spec.text)
    tdir = d / "templates"
    tdir.mkdir(exist_ok=True)
    (tdir / TEMPLATE_NAME).write_text(SLURM_TEMPLATE)
    _, project = open_campaign(d)
    new = 0
    for sp in spec.state_points():
        job = project.open_job(sp)
        if not job in project:
            new += 1
        job.init()
    return {"directory": str(d.resolve()), "name": spec.name, "jobs": len(project),
            "new_jobs": new, "operations": [o.name for o in spec.operations],
            "parameters": {k: v if len(v) > 1 else v[0] for k, v in spec.parameters.items()}}


# ============================================================================================ status
def job_state(job, spec):
    """("done" | "failed" | "running" | "pending", detail) of one job."""
    results = job.doc.get("results", {})
    failures = job.doc.get("failures", {})
    done = [o.name for o in spec.operations if is_done(job, o)]
    if len(done) == len(spec.operations):
        return "done", ""
    if is_locked(job):
        return "running", ""
    for o in spec.operations:
        f = failures.get(o.name)
        if f and not f.get("resolved") and o.name not in results:
            left = (o.attempts or spec.attempts) - f.get("count", 0)
            more = f"; {left} attempt(s) left" if left > 0 else ""
            return "failed", f"{o.name} (attempt {f.get('count')}{more}): {f.get('error')}"
    nxt = next(o.name for o in spec.operations if o.name not in done)
    return "pending", f"next: {nxt}"


def campaign_status(directory) -> dict:
    """Counts of done / failed / running / pending jobs and, per job, its state and reason."""
    spec, project = open_campaign(directory)
    jobs = []
    for job in sorted(project, key=lambda j: _sp_key(spec, j.cached_statepoint)):
        st, detail = job_state(job, spec)
        jobs.append({"id": job.id, "state": st, "detail": detail, **job.cached_statepoint})
    counts = {s: sum(j["state"] == s for j in jobs) for s in ("done", "failed", "running", "pending")}
    return {"directory": str(Path(project.path)), "name": spec.name, "jobs": len(jobs), **counts,
            "operations": [o.name for o in spec.operations], "job_states": jobs}


def _sp_key(spec, sp):
    return tuple(_value_str(sp.get(k)) if isinstance(sp.get(k), str) else (0, sp.get(k))
                 for k in spec.parameters)


# ============================================================================================ run
def run_campaign(directory, parallel=1, np=None, progress=True, retry_failed=False, names=None) -> dict:
    """Run every eligible operation of every job with flow's ``FlowProject.run``.

    Parameters
    ----------
    directory : path
    parallel : int
        Jobs run at once (flow's ``run(np=parallel)``, a process pool).
    np : int or None
        MPI ranks of each LAMMPS run (default: the spec's ``np``).
    progress : bool
        Show a tqdm bar over jobs on stderr.
    retry_failed : bool
        Forget the failure counts first, so operations that used up their attempts are tried again.
    names : list of str or None
        Only these operations.
    """
    if parallel < 1:
        raise InputError(f"--parallel: expected an integer >= 1, got {parallel}")
    if np is not None and np < 1:
        raise InputError(f"--np: expected an integer >= 1, got {np}")
    spec, project = open_campaign(directory)
    if names:
        for n in names:
            spec.operation(n)
    if np is not None:
        os.environ[ENV_NP] = str(np)
    os.environ[ENV_RUNNER] = str(os.getpid())
    cores = os.cpu_count() or 1
    ranks = current_np(spec) if any(o.mpi for o in spec.operations) else 1
    if parallel * ranks > cores:
        print(f"nullstress campaign run: warning: {parallel} jobs x {ranks} ranks > {cores} cores; runs "
              f"will be slow", file=sys.stderr)
    jobs = list(project)
    if retry_failed:
        for job in jobs:
            if job.doc.get("failures"):
                job.doc["failures"] = {k: dict(v, resolved=True) for k, v in job.doc["failures"].items()}
    t0 = time.time()
    stop = threading.Event()
    bar_thread = None
    if progress and jobs:
        bar_thread = threading.Thread(target=_progress, args=(spec, project.path, jobs, t0, stop), daemon=True)
        bar_thread.start()
    try:
        project.run(np=parallel if parallel > 1 else None, names=list(names) if names else None)
    finally:
        stop.set()
        if bar_thread:
            bar_thread.join()
    st = campaign_status(directory)
    st["seconds"] = round(time.time() - t0, 2)
    return st


def _settled(doc, spec, t0):
    res, fail = doc.get("results", {}), doc.get("failures", {})
    if all(o.name in res for o in spec.operations):
        return True
    return any(o.name not in res and not f.get("resolved") and f.get("time", 0) >= t0
               for o in spec.operations for f in [fail.get(o.name, {})] if f)


def _progress(spec, root, jobs, t0, stop):
    """A tqdm bar over jobs: a job counts once all its operations are done, or one failed in this run."""
    from tqdm import tqdm
    docs = [os.path.join(j.path, "signac_job_document.json") for j in jobs]
    with tqdm(total=len(jobs), desc=f"campaign {spec.name}", unit="job", file=sys.stderr) as bar:
        while True:
            final = stop.is_set()
            n = 0
            for p in docs:
                with contextlib.suppress(OSError, json.JSONDecodeError):
                    with open(p) as fh:
                        n += _settled(json.load(fh), spec, t0)
            bar.update(n - bar.n)
            if final:
                return
            stop.wait(0.5)


# ============================================================================================ report
def _metrics(spec, job):
    out = {}
    for o in spec.operations:
        r = job.doc.get("results", {}).get(o.name)
        if not r:
            continue
        out[f"{o.name}.seconds"] = r.get("seconds")
        for k, v in r.get("summary", {}).items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None and math.isfinite(v):
                out[f"{o.name}.{k}"] = float(v)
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
        m = _metrics(spec, job)
        rows.append({"sp": sp, "state": st, "detail": detail, "metrics": m, "id": job.id})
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
            x = np.array([r["metrics"][name] for r in rs if name in r["metrics"]], float)
            g[f"{name}_mean"] = float(x.mean()) if x.size else math.nan
            # standard error of the mean over seeds; undefined for one value
            g[f"{name}_sem"] = float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan
            g[f"{name}_n"] = int(x.size)
        table.append(g)

    from .io import atomic_output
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
            "failed_jobs": [{"id": r["id"], "reason": r["detail"], **r["sp"]} for r in failed]}


def _fmt(x):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def _write_csv(path, cols, rows):
    from .io import atomic_output
    buf = _stdio.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: _fmt(r.get(c)) if isinstance(r.get(c), float) else r.get(c, "") for c in cols})
    with atomic_output(path, overwrite=True, suffix=".csv.part") as tmp:
        Path(tmp).write_text(buf.getvalue())


def _pm(mean, sem):
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.4g}" if not math.isfinite(sem) else f"{mean:.4g} ± {sem:.2g}"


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
    from .io import atomic_output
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


# ============================================================================================ submit
TEMPLATE_NAME = "nullstress-slurm.sh"
# flow's slurm.sh, plus what each operation will run. A LAMMPS operation starts its own ranks (`nullstress pack
# --np N` runs `mpirun -np N lmp ...`), so the np directive only reserves the cores (#SBATCH --ntasks=N); flow's
# `nranks` would put mpiexec in front of the Python operation itself, which is wrong here (issue 8).
SLURM_TEMPLATE = """\
{% extends "slurm.sh" %}
{% block tasks %}
#SBATCH --ntasks={{ resources.ncpu_tasks }}
#SBATCH --nodes=1
{% endblock tasks %}
{% block custom_content %}
# nullstress campaign: each LAMMPS run uses {{ campaign_np }} MPI rank(s) (mpirun -np {{ campaign_np }})
export NULLSTRESS_CAMPAIGN_NP={{ campaign_np }}
export OMP_NUM_THREADS=1
{% endblock custom_content %}
{% block pre_operation %}
{% for line in campaign_commands(operation) %}
# runs: {{ line }}
{% endfor %}
{% endblock pre_operation %}
"""


def _script_commands(spec, np_):
    """Template helper: the commands a submitted operation will run, with the MPI launch of LAMMPS ones."""
    def commands(operation):
        lines = []
        for job in operation._jobs:
            ops = spec.operations if operation.name == GROUP else [spec.operation(operation.name)]
            for op in ops:
                if is_done(job, op):
                    continue
                for argv in command_lines(spec, op, job.cached_statepoint, job.path, np_):
                    line = shlex.join(argv)
                    if op.mpi and np_ > 1:
                        line += f"   [LAMMPS: {mpirun_prefix(np_)} lmp ...]"
                    lines.append(line)
        return lines
    return commands


def mpirun_prefix(np_):
    """How a LAMMPS operation on ``np_`` ranks starts them (nullstress.engine.run_lmp_mpi)."""
    return f"mpirun -np {int(np_)}"


def _pretend_environment():
    from flow.environment import DefaultSlurmEnvironment
    from flow.scheduling.fake_scheduler import FakeScheduler

    class PretendSlurmEnvironment(DefaultSlurmEnvironment):
        """SLURM scripts without SLURM: flow's FakeScheduler instead of squeue/sbatch."""
        scheduler_type = FakeScheduler
    return PretendSlurmEnvironment


def submit_campaign(directory, pretend=True, template=None, np=None, partition=None, bundle=1,
                    parallel=False, names=None, num=None) -> str:
    """Submit the eligible operations to SLURM (or, with ``pretend``, return the job scripts).

    Each operation becomes ``python -m nullstress.campaign exec OP JOB_ID`` in a job script reserving
    ``np`` cores (``#SBATCH --ntasks``) for LAMMPS operations, which start ``mpirun -np N`` themselves.
    """
    from flow.environment import DefaultSlurmEnvironment
    if np is not None:
        if np < 1:
            raise InputError(f"--np: expected an integer >= 1, got {np}")
        os.environ[ENV_NP] = str(np)
    env = _pretend_environment() if pretend else DefaultSlurmEnvironment
    spec, project = open_campaign(directory, environment=env)
    ranks = current_np(spec)
    tmpl = template or TEMPLATE_NAME
    if tmpl == TEMPLATE_NAME and not (Path(project.path) / "templates" / TEMPLATE_NAME).exists():
        (Path(project.path) / "templates").mkdir(exist_ok=True)
        (Path(project.path) / "templates" / TEMPLATE_NAME).write_text(SLURM_TEMPLATE)
    kwargs = {"template": tmpl, "campaign_np": ranks, "campaign_commands": _script_commands(spec, ranks)}
    if partition:
        kwargs["partition"] = partition
    buf = _stdio.StringIO()
    import logging
    flog = logging.getLogger("flow.project")
    level = flog.level
    flog.setLevel(logging.ERROR)  # flow warns that nullstress ships no 'templates' package: true and harmless
    with contextlib.redirect_stdout(buf), contextlib.ExitStack() as stack:
        stack.callback(flog.setLevel, level)
        project.submit(pretend=pretend, bundle_size=bundle, parallel=parallel, names=names or [GROUP], num=num,
                       **kwargs)
    return buf.getvalue()


# ============================================================================================ flow entry point
def main():
    """``python -m nullstress.campaign exec OP JOB_ID`` (and flow's other sub-commands) in a campaign."""
    try:
        _, project = open_campaign(os.getcwd())
    except NullstressError as exc:
        print(f"nullstress.campaign: error: {exc}", file=sys.stderr)
        raise SystemExit(2)
    project.main()


if __name__ == "__main__":
    main()
