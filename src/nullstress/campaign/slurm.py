"""SLURM job scripts of a campaign: the template, the commands it runs, pretend submission."""
from __future__ import annotations

import contextlib
import io as _stdio
import shlex
from pathlib import Path

from .spec import GROUP, command_lines, current_np
from .process import is_done


# ============================================================================================ submit
TEMPLATE_NAME = "nullstress-slurm.sh"
# flow's slurm.sh, plus what each operation will run. A LAMMPS operation starts its own ranks (`nullstress pack
# --np N` runs `mpirun -np N lmp ...`), so the np directive only reserves the cores (#SBATCH --ntasks=N); flow's
# `nranks` would put mpiexec in front of the Python operation itself, which is wrong here.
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


def install_template(directory):
    """Write the nullstress SLURM template into ``DIRECTORY/templates`` (flow reads templates from there)."""
    tdir = Path(directory) / "templates"
    tdir.mkdir(exist_ok=True)
    (tdir / TEMPLATE_NAME).write_text(SLURM_TEMPLATE)


def submit(spec, project, pretend=True, template=None, partition=None, bundle=1, parallel=False, names=None,
           num=None) -> str:
    """Submit the eligible operations of an opened campaign (or, with a pretend environment, return the job
    scripts); see :func:`nullstress.campaign.submit_campaign`."""
    ranks = current_np(spec)
    tmpl = template or TEMPLATE_NAME
    if tmpl == TEMPLATE_NAME and not (Path(project.path) / "templates" / TEMPLATE_NAME).exists():
        install_template(project.path)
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
