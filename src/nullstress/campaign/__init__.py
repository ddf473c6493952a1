"""Campaigns: parameter sweeps of nullstress commands on signac + signac-flow, resumable, parallel, cluster-ready.

A campaign is a TOML spec (parameters, swept as a product, and operations) turned into a signac workspace:
one signac job per state point, one flow operation per campaign operation. Every operation runs a
``nullstress`` sub-command (or any program) in its own process group with a timeout; its JSON summary goes
to ``job.doc`` and its result is the command's own HDF5 file, written atomically. Reruns skip what is done;
a failing, crashing or hanging run fails that job only, with the reason recorded.

Stock signac-flow behaviour that is wrong for this work, and what this package does instead:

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

Run as ``python -m nullstress.campaign exec OPERATION JOB_ID`` from inside a campaign directory, this package
(its ``__main__``) is the flow entry point used by the job scripts that ``nullstress campaign submit`` writes.

The package: :mod:`~nullstress.campaign.spec` (the TOML spec and its checks), :mod:`~nullstress.campaign.process`
(process groups, timeouts, locks, failure records), :mod:`~nullstress.campaign.project` (the signac-flow
project: init, status, run, submit), :mod:`~nullstress.campaign.report` and :mod:`~nullstress.campaign.slurm`.
Everything is re-exported here: ``from nullstress import campaign; campaign.run_campaign(...)``.
"""
from __future__ import annotations

from .spec import (
    BUILTIN,
    CampaignSpec,
    ENV_JOB,
    ENV_NP,
    ENV_RUNNER,
    GROUP,
    LOCK_NAME,
    LOG_DIR,
    Operation,
    PARAMETERS,
    Parameter,
    SEED_KEY,
    SOURCES,
    SPECIAL_FIELDS,
    SPEC_NAME,
    SUMMARY_MAX_LIST,
    TAIL_CHARS,
    TAIL_LINES,
    command_lines,
    current_np,
    load_spec,
    parse_spec,
    to_toml,
)
from .process import (
    attempts_left,
    execute,
    is_done,
    is_locked,
    job_lock,
    small_summary,
)
from .project import (
    campaign_status,
    find_root,
    init_campaign,
    job_state,
    open_campaign,
    project_class,
    run_campaign,
    submit_campaign,
)
from .report import (
    campaign_report,
)
from .slurm import (
    SLURM_TEMPLATE,
    TEMPLATE_NAME,
    install_template,
    mpirun_prefix,
    submit,
)

__all__ = [
    "BUILTIN",
    "CampaignSpec",
    "ENV_JOB",
    "ENV_NP",
    "ENV_RUNNER",
    "GROUP",
    "LOCK_NAME",
    "LOG_DIR",
    "Operation",
    "PARAMETERS",
    "Parameter",
    "SEED_KEY",
    "SOURCES",
    "SPECIAL_FIELDS",
    "SPEC_NAME",
    "SUMMARY_MAX_LIST",
    "TAIL_CHARS",
    "TAIL_LINES",
    "command_lines",
    "current_np",
    "load_spec",
    "parse_spec",
    "to_toml",
    "attempts_left",
    "execute",
    "is_done",
    "is_locked",
    "job_lock",
    "small_summary",
    "campaign_status",
    "find_root",
    "init_campaign",
    "job_state",
    "open_campaign",
    "project_class",
    "run_campaign",
    "submit_campaign",
    "campaign_report",
    "SLURM_TEMPLATE",
    "TEMPLATE_NAME",
    "install_template",
    "mpirun_prefix",
    "submit",
]
