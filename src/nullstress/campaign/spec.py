"""A campaign spec: its parameters, operations and checks (``campaign.toml``), and the commands they run."""
from __future__ import annotations

import itertools
import json
import math
import os
import string
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path


from ..errors import InputError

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
    """A state-point parameter: its type (``int``, ``float``, ``str`` or ``any``), what it means, and (``ok``,
    ``expect``) the values its command accepts, checked at ``campaign init`` so that no job fails for it later."""
    name: str
    kind: str
    help: str = ""
    ok: object = None       # callable(value) -> bool, on the normalised value
    expect: str = ""        # what ``ok`` wants, for the message


# The parameters the built-in operations know, with the command-line flag each maps to.
PARAMETERS = {p.name: p for p in (
    Parameter("dim", "int", "dimension, 2 or 3", lambda v: v in (2, 3), "2 or 3"),
    Parameter("grains", "int", "number of grains", lambda v: v >= 1, "a number of grains >= 1"),
    Parameter("friction", "float", "Coulomb friction coefficient mu", lambda v: v >= 0, "mu >= 0"),
    Parameter("seed", "int", "random seed (averaged over in reports)", lambda v: 0 <= v < 2**63,
              "a seed in 0 .. 2^63 - 1"),
    Parameter("width", "float", "box width, in grain diameters", lambda v: v > 0, "a width > 0"),
    Parameter("stiffness", "float", "contact stiffness kappa", lambda v: v > 0, "kappa > 0"),
    Parameter("radii", "any", "grain size distribution: uniform:W, bidisperse:R or mono"),
    Parameter("sides", "str", "lateral boundaries: walls or periodic"),
    Parameter("max_steps", "int", "settle step budget of a LAMMPS pour", lambda v: v >= 1, "a step budget >= 1"),
    Parameter("protocol", "str", "pour protocol (see `nullstress pack --help`)"),
    Parameter("settle", "str", "settle route of a LAMMPS pour: md or fire"),
    Parameter("fire_maxiter", "int", "FIRE iteration budget of each stage of a LAMMPS pour (settle fire)",
              lambda v: v >= 1, "an iteration budget >= 1"),
    Parameter("from_stiffness", "float", "stiffness continuation of a LAMMPS pour: the kappa it starts from"),
    Parameter("sort_every", "int", "LAMMPS spatial sort of the atoms every N steps in a pour (0: never, the "
              "default; the pack then differs in round-off)", lambda v: v >= 0, "a step count >= 0"),
    Parameter("stages", "str", "a continuation's earlier stages: final (only pack.h5) or all (also "
              "pack.kappa<K>.h5 for each earlier kappa)", lambda v: v in ("final", "all"), "final or all"),
    Parameter("floor", "any", "floor of a sequential pack (see `nullstress sequential --help`)"),
    Parameter("sources", "int", "number of perturbation sources of `respond`", lambda v: v >= 1, "sources >= 1"),
    Parameter("force", "float", "perturbation force of `respond`, in units of mg", lambda v: v > 0, "a force > 0"),
    Parameter("direction", "str", "push of `respond`: vertical or horizontal"),
    Parameter("height", "float", "source height of `respond`, in mean diameters", lambda v: v > 0, "a height > 0"),
    Parameter("method", "str", "`respond` method: stiffness or lammps"),
    Parameter("strain_steps", "str", "`compress` target strains, 'S1,S2,...'"),
    Parameter("gravity_factors", "str", "`compress` gravity factors, 'G1,G2,...'"),
    Parameter("margin", "float", "`compress` bulk margin, in mean diameters (small 3D packs need < 3)",
              lambda v: v >= 0, "a margin >= 0"),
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
                             "protocol", "max_steps", "settle", "fire_maxiter", "from_stiffness", "stages",
                             "sort_every"),
                      mpi=True),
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
        par = PARAMETERS.get(key)
        if par is not None and par.ok is not None:
            for v in vals:
                if not par.ok(v):
                    raise InputError(f"[parameters] {key} = {v!r}: expected {par.expect} ({par.help})")
        if len(set(map(repr, vals))) != len(vals):
            raise InputError(f"[parameters] {key}: a value appears twice after normalisation: {vals!r}")
        norm[key] = vals
    if "pack" in names:  # LAMMPS random seeds are positive and below 900000000 (nullstress pack --seed)
        for v in norm.get(SEED_KEY, []):
            if not 0 < v < 900000000:
                raise InputError(f"[parameters] {SEED_KEY} = {v!r}: expected 0 < seed < 900000000 for the "
                                 f"LAMMPS pour of operation 'pack'")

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


def to_toml(data: dict) -> str:
    """A campaign spec (or any dict of tables) as TOML text: the one TOML writer of the package.

    Values may be strings, booleans, finite numbers and flat lists of those; nested dicts become tables
    (``[operation.make]``). ``tomllib.loads(to_toml(d)) == d`` for every dict it accepts.
    """
    def val(v, where):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if not math.isfinite(v):
                raise InputError(f"{where} = {v!r}: expected a finite number (TOML for a campaign spec)")
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x, where) for x in v) + "]"
        raise InputError(f"{where}: {type(v).__name__} value {v!r}; expected a string, number, boolean or list")

    def key(k):
        k = str(k)
        return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)

    def table(d, path):
        lines = [f"{key(k)} = {val(v, '.'.join(path + [str(k)]))}" for k, v in d.items() if not isinstance(v, dict)]
        for k, v in d.items():
            if isinstance(v, dict):
                sub = path + [str(k)]
                lines += ["", "[" + ".".join(key(p) for p in sub) + "]", *table(v, sub)]
        return lines

    return "\n".join(table(data, [])).lstrip("\n") + "\n"


def load_spec(path) -> CampaignSpec:
    """Read and validate a TOML campaign spec; see :func:`parse_spec`."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"campaign spec {p} is a folder: expected a TOML file (see docs/campaign.md)")
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise InputError(f"campaign spec {p}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"campaign spec {p}: not UTF-8 text (byte {exc.start}); save it as UTF-8 TOML") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"campaign spec {p}: not valid TOML ({exc})") from None
    return parse_spec(data, text, source=str(p))


# ============================================================================================ commands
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
            if step[0] == "pack" and sp.get("stages") == "all":
                # a re-run after an interruption continues from the finished stage files (pack --resume)
                argv.append("--resume")
        lines.append(argv)
    return lines


def current_np(spec):
    """MPI ranks per LAMMPS run: ``$NULLSTRESS_CAMPAIGN_NP`` (set by ``run --np`` or a job script) or the spec."""
    v = os.environ.get(ENV_NP)
    return int(v) if v else spec.np
