"""Running one operation of one job: process groups, timeouts, the per-job lock, failure records."""
from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import os
import shlex
import signal
import socket
import subprocess
import time
from pathlib import Path

from .spec import ENV_JOB, ENV_RUNNER, LOCK_NAME, LOG_DIR, SUMMARY_MAX_LIST, TAIL_CHARS, TAIL_LINES, command_lines


# ============================================================================================ running one operation
def _pdeathsig():
    """prctl(PR_SET_PDEATHSIG, SIGKILL) of this process, resolved before any fork (Linux only)."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    return lambda: prctl(1, signal.SIGKILL)  # 1 == PR_SET_PDEATHSIG


_SET_PDEATHSIG = _pdeathsig()

#: seconds a stopped runner gives its command to stop by itself (SIGTERM) before it kills the command's group
#: (a 2e4-sphere pour on two ranks halts LAMMPS within 100 FIRE iterations and writes its finished stages)
STOP_GRACE = 60.0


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


def running_detail(job) -> str:
    """What a running job is doing, for ``campaign status``: the step its runner recorded in the job's lock, for
    how long, and the last progress its command reported (the end of ``logs/<step>.err`` after its last carriage
    return or newline: the state of a progress bar, e.g. a pour's step, stage and max |f|); "" when the lock
    holds no record yet."""
    try:
        rec = json.loads(Path(job.path, LOCK_NAME).read_text() or "{}")
    except (OSError, json.JSONDecodeError):
        return ""
    step = rec.get("step") or rec.get("operation")
    if not step:
        return ""
    out = str(step)
    if isinstance(rec.get("started"), (int, float)):
        s = max(0, int(time.time() - rec["started"]))
        out += f" for {s // 3600} h {s % 3600 // 60:02d} min" if s >= 3600 else f" for {s // 60} min {s % 60:02d} s"
    try:
        with open(Path(job.path) / LOG_DIR / f"{step}.err", "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            tail = f.read().decode(errors="replace")
    except OSError:
        return out
    segs = [x.strip() for x in tail.replace("\r", "\n").split("\n") if x.strip() and not x.startswith("$ ")]
    return out + (f": {segs[-1][-200:]}" if segs else "")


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
    out = Path(op.output)
    # the command refuses an existing log too. The stage files of `pack --stages all` (FILE.kappa<K>.h5, each
    # written whole as its stage finishes) stay: the re-run (`pack --resume`) continues from the stiffest
    for stale in (op.output, str(out.with_suffix(".log"))):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(job.fn(stale))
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


def _stop_group(proc):
    """Stop a command as it stops itself, then make sure nothing of its process group outlives it.

    SIGTERM to the group, up to ``STOP_GRACE`` for the command to end (a pour halts LAMMPS and keeps the stage
    files it finished and the stage it was minimising, also on several MPI ranks), then SIGKILL to the group.
    Used both when the runner is stopped and when the command runs out of its timeout.
    """
    try:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=STOP_GRACE)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _run_command(argv, job, step_name, timeout, fh, record, limit=None):
    """Run one command in its own process group; stop it (``_stop_group``) on timeout or interruption."""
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
    _write_lock(fh, dict(record, pgid=proc.pid, command=shlex.join(argv), step=step_name))
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        _stop_group(proc)
        raise _Failure(f"timed out after {limit or timeout:g} s (stopped by SIGTERM, then its process group "
                       "killed)", _tail(err_path)) from None
    except BaseException:
        _stop_group(proc)   # the runner is stopped (Ctrl-C, SIGTERM)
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
    from ..io import atomic_output
    from ..cli._common import _clean
    with atomic_output(path, overwrite=True) as tmp:
        Path(tmp).write_text(json.dumps(_clean(obj), indent=1))


def _record_failure(job, op, reason, tail, rc, seconds, cmds):
    failures = dict(job.doc.get("failures", {}))
    prev = failures.get(op.name, {})
    count = 0 if prev.get("resolved") else prev.get("count", 0)
    failures[op.name] = {"error": reason, "count": count + 1, "seconds": round(seconds, 3),
                         "returncode": rc, "stderr": tail, "commands": cmds, "time": time.time()}
    job.doc["failures"] = failures


def doc_error(job):
    """``None`` if the job's ``signac_job_document.json`` reads as JSON; else one line naming the job, what is
    wrong (e.g. a file truncated by a full disk or a kill mid-write) and what to do."""
    p = job.fn("signac_job_document.json")
    if not os.path.exists(p):
        return None
    try:
        with open(p, "rb") as fh:
            json.loads(fh.read().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:  # json.JSONDecodeError is a ValueError
        return (f"job {job.id}: its job document {p} is not valid JSON ({exc}); restore it, or delete it to "
                f"redo the job")
    except OSError as exc:
        return f"job {job.id}: its job document {p} cannot be read ({exc.strerror})"
    return None


def is_done(job, op):
    """Postcondition: the output exists and its summary is recorded (an output without record is stale)."""
    return os.path.exists(job.fn(op.output)) and op.name in job.doc.get("results", {})


def attempts_left(job, spec, op):
    f = job.doc.get("failures", {}).get(op.name)
    if not f or f.get("resolved"):
        return True
    return f.get("count", 0) < (op.attempts or spec.attempts)
