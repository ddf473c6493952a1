"""The signac / signac-flow project of a campaign: init, status, run, submit."""
from __future__ import annotations

import contextlib
import json
import os
import sys
import signal
import threading
import time
from pathlib import Path


from ..errors import InputError
from .process import STOP_GRACE, attempts_left, doc_error, execute, is_done, is_locked, running_detail
from .slurm import _pretend_environment, install_template, submit
from .spec import ENV_NP, ENV_RUNNER, GROUP, SPEC_NAME, _value_str, current_np, load_spec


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
                          # the timeout, and the grace a timed-out command gets to stop by itself
                          "walltime": ((op.timeout or spec.timeout) + STOP_GRACE) / 3600.0}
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
    if d.exists() and not d.is_dir():
        raise InputError(f"{d} is a file: the campaign directory must be a new or empty folder; choose another DIR")
    kept = d / SPEC_NAME
    if kept.exists() and kept.read_text() != spec.text:
        raise InputError(f"{d} already holds a campaign with a different spec ({kept}); use a new directory")
    if d.exists() and not kept.exists() and any(d.iterdir()):
        raise InputError(f"{d} exists and is not a campaign directory; choose an empty or new directory")
    d.mkdir(parents=True, exist_ok=True)
    flow = _flow()
    flow.FlowProject.init_project(str(d))
    if not kept.exists():
        from ..io import atomic_output
        with atomic_output(kept, suffix=".toml.part") as tmp:
            Path(tmp).write_text(spec.text)
    install_template(d)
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
    """("done" | "failed" | "running" | "pending", detail) of one job (failed, with the reason, if its job
    document cannot be read)."""
    err = doc_error(job)
    if err:
        return "failed", err
    results = job.doc.get("results", {})
    failures = job.doc.get("failures", {})
    done = [o.name for o in spec.operations if is_done(job, o)]
    if len(done) == len(spec.operations):
        return "done", ""
    if is_locked(job):
        return "running", running_detail(job)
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
    jobs, broken = [], []
    for job in project:
        err = doc_error(job)
        (broken if err else jobs).append(job)
        if err:
            print(f"nullstress campaign run: skipping {err}", file=sys.stderr)
    if retry_failed:
        for job in jobs:
            if job.doc.get("failures"):
                job.doc["failures"] = {k: dict(v, resolved=True) for k, v in job.doc["failures"].items()}
    _workers_die_on_sigterm()
    t0 = time.time()
    stop = threading.Event()
    bar_thread = None
    if progress and jobs:
        bar_thread = threading.Thread(target=_progress, args=(spec, project.path, jobs, t0, stop), daemon=True)
        bar_thread.start()
    try:
        if jobs:
            project.run(jobs=jobs, np=parallel if parallel > 1 else None, names=list(names) if names else None)
    finally:
        stop.set()
        if bar_thread:
            bar_thread.join()
    st = campaign_status(directory)
    st["seconds"] = round(time.time() - t0, 2)
    return st


_AT_FORK = []


def _workers_die_on_sigterm():
    """flow's process pool ends with ``Pool.terminate()``, which SIGTERMs its workers and joins them. A worker
    forked from the command line inherits its SIGTERM handler (raise ``Terminated``, for clean unwinding),
    and one was seen blocked for ever in the pool's task queue after it (``campaign run --parallel 2``,
    py-spy: parent in ``Pool._terminate_pool`` joining, worker in ``SimpleQueue.get``). Workers get the
    default action instead: a job's command dies with its worker (``PR_SET_PDEATHSIG``) and the next run
    cleans what a killed job left (``process._clean_job``)."""
    if not _AT_FORK:
        os.register_at_fork(after_in_child=lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL))
        _AT_FORK.append(True)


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


# ============================================================================================ submit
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
    return submit(spec, project, pretend=pretend, template=template, partition=partition, bundle=bundle,
                  parallel=parallel, names=names, num=num)
