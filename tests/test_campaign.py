"""Campaigns on signac + signac-flow: spec validation, resume after SIGKILL, failures that stay local, the run
lock, timeouts that stop (SIGTERM) and then kill the whole process group, reports with failed jobs, SLURM
scripts from submit --pretend.

Most operations here are tiny: a pocket disk (the closed-form three-disk network of tests/test_network.py)
written by a helper script, then the real ``nullstress info`` on it. The LAMMPS tests pour a 60-grain 2D pack.
"""
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

import nullstress as ns
from nullstress import campaign as cp
from nullstress import io

NS = [sys.executable, "-m", "nullstress"]

# Writes the pocket disk of angle THETA to OUT through io.write_network (atomic: a .part file, then rename).
# While the file HOLD exists it sits inside the atomic write, so a test can kill it midway; it records its pid,
# and appends "seed pid runner" to RUNS so a test can count executions and tell which runner made each. A SIGTERM
# ends it at once (as the default action does), after it appends "seed" to RUNS.term: who was asked to stop.
MAKE = textwrap.dedent('''\
    import os, signal, sys, time
    out, theta, seed, hold, runs = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
    def asked_to_stop(*_):
        with open(runs + ".term", "a") as fh:
            fh.write(f"{seed}\\n")
        os._exit(143)
    signal.signal(signal.SIGTERM, asked_to_stop)
    with open(runs, "a") as fh:  # first, before the imports (seconds on a loaded machine)
        fh.write(f"{seed} {os.getpid()} {os.environ.get('NULLSTRESS_CAMPAIGN_RUNNER', '-')}\\n")
    import numpy as np
    import nullstress as ns
    from nullstress import io
    th = np.deg2rad(theta)
    x = np.array([[-2 * np.sin(th), 0], [2 * np.sin(th), 0], [0, 2 * np.cos(th)]])
    net = ns.ContactNetwork.from_arrays(x, [1, 1, 1], fixed=[True, True, False], pairs=[[2, 0], [1, 2]],
                                        gravity=1.0, metadata={"protocol": "pocket", "seed": seed})
    W = net.masses[2]
    net = net.with_forces([W / (2 * np.cos(th))] * 2, [])   # the pocket-disk closed form
    sys.stderr.write("making:   0%| 0/2\\rmaking:  50%| 1/2\\r")   # a progress bar's last state, as tqdm leaves it
    sys.stderr.flush()
    with io.atomic_output(out) as tmp:
        io.write_network(tmp, net, overwrite=True)
        t0 = time.time()
        while os.path.exists(hold) and os.path.exists(hold + f".{seed}") and time.time() - t0 < 60:
            time.sleep(0.05)
    print('{"W": %r, "theta": %r}' % (float(W), theta))
''')


def pocket_spec(tmp_path, seeds=(1, 2, 3), theta=30.0, extra="", timeout=30, attempts=2, probe_file=None,
                make_timeout=None):
    (tmp_path / "make.py").write_text(MAKE)
    probe = "{make}" if probe_file is None else "{file}"
    spec = textwrap.dedent(f'''\
        [campaign]
        name = "pocket"
        operations = ["make", "probe"]
        timeout = {timeout}
        attempts = {attempts}

        [parameters]
        theta = {theta!r}
        seed = {list(seeds)!r}
        {extra}

        [operation.make]
        argv = ["{{python}}", "{tmp_path / 'make.py'}", "{{out}}", "{{theta}}", "{{seed}}",
                "{tmp_path / 'hold'}", "{tmp_path / 'runs.txt'}"]
        output = "net.h5"
        {"" if make_timeout is None else f"timeout = {make_timeout!r}"}

        [operation.probe]
        command = ["info", "{probe}", "--json"]
        output = "info.json"
        ''')
    p = tmp_path / "spec.toml"
    p.write_text(spec)
    return p


def cli(*args, check=True, **kw):
    r = subprocess.run(NS + ["campaign", *map(str, args)], capture_output=True, text=True, timeout=120, **kw)
    if check and r.returncode not in (0, 1):
        raise AssertionError(f"campaign {args} exited {r.returncode}:\n{r.stdout}\n{r.stderr}")
    return r


def jobs_by_seed(directory):
    spec, project = cp.open_campaign(directory)
    return {job.cached_statepoint["seed"]: job for job in project}


def runs(tmp_path):
    p = tmp_path / "runs.txt"
    return [int(ln.split()[0]) for ln in p.read_text().split("\n") if ln] if p.exists() else []


def runner_of(pid, runners):
    """The ancestor of a live process ``pid`` among ``runners`` (Linux /proc), or None."""
    try:
        while pid > 1 and pid not in runners:
            pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return pid if pid in runners else None


def pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


# ------------------------------------------------------------------------------------------ spec validation
BASE = {"campaign": {"name": "v", "operations": ["pack", "solve"]},
        "parameters": {"dim": 2, "grains": 60, "friction": [0.0, 0.5], "seed": [1, 2]}}


def with_(section, key, value):
    d = json.loads(json.dumps(BASE))
    d[section][key] = value
    return d


@pytest.mark.parametrize("data, key", [
    (with_("parameters", "frction", [0.1]), r"\[parameters\] frction: unknown parameter"),
    (with_("parameters", "floor", "flat"), r"\[parameters\] floor: unknown parameter"),  # sequential's, not pack's
    (with_("parameters", "grains", "60"), r"parameter 'grains': expected an integer"),
    (with_("parameters", "grains", [60, 70.5]), r"parameter 'grains': expected an integer"),
    (with_("parameters", "friction", [0.0, True]), r"parameter 'friction': expected a number"),
    (with_("parameters", "seed", []), r"\[parameters\] seed: empty sweep"),
    (with_("parameters", "friction", [1, 1.0]), r"\[parameters\] friction: a value appears twice"),
    (with_("parameters", "radii", [[0.2]]), r"parameter 'radii': expected a scalar"),
    (with_("campaign", "operations", ["pack", "solv"]), r"unknown operation 'solv'"),
    (with_("campaign", "operations", ["solve"]), r"'solve' reads a pack"),
    (with_("campaign", "operations", ["pack", "sequential"]), r"'pack' and 'sequential' both"),
    (with_("campaign", "timeout", "10"), r"\[campaign\] timeout: expected int or float"),
    (with_("campaign", "attempts", 0), r"\[campaign\] attempts: expected an integer >= 1"),
    (with_("campaign", "retries", 3), r"\[campaign\]: unknown key 'retries'"),
    ({**BASE, "parameter": {}}, r"unknown key 'parameter'"),
    ({**BASE, "operation": {"solve": {"output": "x.h5"}}}, r"\[operation.solve\]: 'output' and 'mpi'"),
    ({**BASE, "operation": {"relax": {"timeout": 5}}}, r"\[operation.relax\]: operation 'relax' is not in"),
])
def test_spec_errors_name_the_key(data, key):
    with pytest.raises(ns.InputError, match=key):
        cp.parse_spec(data)


def test_spec_product_order_and_normalisation():
    d = with_("parameters", "friction", [0, 0.1 + 0.2, 0.5])
    d["parameters"]["seed"] = [1, 2.0]
    spec = cp.parse_spec(d)
    sps = spec.state_points()
    assert len(sps) == 3 * 2
    assert {type(sp["friction"]) for sp in sps} == {float} and {type(sp["seed"]) for sp in sps} == {int}
    assert sorted({sp["friction"] for sp in sps}) == [0.0, 0.3, 0.5]
    assert [o.name for o in spec.operations] == ["pack", "solve"]
    # the command line of a state point: flags for the parameters it has, the pack as solve's input
    pack, solve = (cp.command_lines(spec, o, sps[1], "/j", np_=3)[0] for o in spec.operations)
    assert pack[3:] == ["pack", "--np", "3", "--out", "/j/pack.h5", "--json", "--dim", "2", "--grains", "60",
                        "--friction", "0.0", "--seed", "2"]
    assert solve[3:] == ["solve", "/j/pack.h5", "--out", "/j/solved.h5", "--json"]
    # a continuation that keeps its stages resumes from them when a job runs again after an interruption
    d = with_("parameters", "stages", "all")
    d["parameters"].update(settle="fire", from_stiffness=1e3, stiffness=1e5)
    spec = cp.parse_spec(d)
    pack = cp.command_lines(spec, spec.operations[0], spec.state_points()[0], "/j")[0]
    assert pack[-1] == "--resume" and pack[pack.index("--stages") + 1] == "all"


def test_equal_values_make_equal_jobs(tmp_path):
    """1 and 1.0, 0.1+0.2 and 0.3 are one state point: the same signac job ids."""
    ids = []
    for k, (fr, seed) in enumerate([("0.30000000000000004", "1"), ("0.3", "1.0")]):
        spec = tmp_path / f"s{k}.toml"
        spec.write_text(f'[campaign]\noperations=["pack"]\n[parameters]\nfriction=[{fr}]\nseed=[{seed}]\n')
        cp.init_campaign(spec, tmp_path / f"c{k}")
        ids.append(sorted(j.id for j in cp.open_campaign(tmp_path / f"c{k}")[1]))
    assert ids[0] == ids[1] and len(ids[0]) == 1


def test_init_refuses_bad_spec_before_anything_is_made(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text('[campaign]\noperations = ["pack"]\n[parameters]\ngrains = []\n')
    r = cli("init", spec, tmp_path / "c", check=False)
    assert r.returncode == 2 and "[parameters] grains: empty sweep" in r.stderr
    assert not (tmp_path / "c").exists()


# ------------------------------------------------------------------------------------------ running
def test_run_resume_and_closed_form(tmp_path):
    """A campaign runs every job; a rerun executes nothing; the results are the pocket disk's closed form."""
    cli("init", pocket_spec(tmp_path, theta=[10.0, 30.0], seeds=[1, 2]), tmp_path / "c")
    r = cli("run", tmp_path / "c", "--parallel", "2", "--json")
    st = json.loads(r.stdout.splitlines()[-1])
    assert (st["jobs"], st["done"], st["failed"], st["pending"]) == (4, 4, 0, 0), r.stderr
    assert sorted(runs(tmp_path)) == [1, 1, 2, 2]
    spec, project = cp.open_campaign(tmp_path / "c")
    for job in project:
        s = job.doc["results"]["probe"]["summary"]
        assert s["grains"] == 1 and s["wall_contacts"] == 2 and s["excess_total"] == 0   # isostatic pocket
        assert s["max_residual_mg"] < 1e-12
        th = np.deg2rad(job.cached_statepoint["theta"])
        assert s["min_normal_force"] == pytest.approx(job.doc["results"]["make"]["summary"]["W"] / (2 * np.cos(th)),
                                                      rel=1e-12)
        assert json.loads(Path(job.fn("info.json")).read_text())["grains"] == 1
    cli("run", tmp_path / "c")
    assert len(runs(tmp_path)) == 4  # nothing redone


def test_status_of_a_running_job_says_what_it_is_doing(tmp_path):
    """`campaign status` of a running job names its step, for how long it has run, and the last progress its
    command reported (the bar's state at the end of logs/<step>.err)."""
    (tmp_path / "hold").touch()
    (tmp_path / "hold.1").touch()   # seed 1 sits inside its atomic write until hold.1 is removed
    cli("init", pocket_spec(tmp_path, seeds=[1, 2]), tmp_path / "c")
    jobs = jobs_by_seed(tmp_path / "c")
    runner = subprocess.Popen(NS + ["campaign", "run", str(tmp_path / "c"), "--parallel", "1", "--no-progress"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while not list(Path(jobs[1].path).glob(".*.part")):
            assert time.time() - t0 < 60 and runner.poll() is None, "the job never got going"
            time.sleep(0.05)
        st = json.loads(cli("status", tmp_path / "c", "--json").stdout)
    finally:
        (tmp_path / "hold").unlink()
        runner.wait(timeout=60)
    by_seed = {j["seed"]: j for j in st["job_states"]}
    assert by_seed[1]["state"] == "running" and by_seed[2]["state"] != "running"
    assert re.fullmatch(r"make for \d+ min \d\d s: making:  50%\| 1/2", by_seed[1]["detail"]), by_seed[1]["detail"]


def test_sigkill_midway_then_resume_redoes_only_that_job(tmp_path):
    (tmp_path / "hold").touch()
    (tmp_path / "hold.3").touch()   # seed 3 sits inside its atomic write until hold.3 is removed
    cli("init", pocket_spec(tmp_path), tmp_path / "c")
    jobs = jobs_by_seed(tmp_path / "c")
    runner = subprocess.Popen(NS + ["campaign", "run", str(tmp_path / "c"), "--parallel", "3", "--no-progress"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while not (all("results" in jobs[s].doc for s in (1, 2)) and list(Path(jobs[3].path).glob(".*.part"))):
            assert time.time() - t0 < 60 and runner.poll() is None, "the jobs never got going"
            time.sleep(0.05)
    finally:
        runner.send_signal(signal.SIGKILL)
        runner.wait()
    assert list(Path(jobs[3].path).glob(".*.part")) and not Path(jobs[3].fn("net.h5")).exists()
    killed_pid = int((tmp_path / "runs.txt").read_text().split("\n")[runs(tmp_path).index(3)].split()[1])
    t0 = time.time()
    while pid_alive(killed_pid):  # the command dies with its runner (PR_SET_PDEATHSIG), not orphaned
        assert time.time() - t0 < 5, "the killed runner's command is still running"
        time.sleep(0.05)
    made = {s: jobs[s].doc["results"]["make"]["finished"] for s in (1, 2)}
    st = json.loads(cli("status", tmp_path / "c", "--json").stdout)
    assert {j["seed"]: j["state"] for j in st["job_states"]} == {1: "pending", 2: "pending", 3: "pending"}

    (tmp_path / "hold.3").unlink()
    before = runs(tmp_path)
    assert sorted(before) == [1, 2, 3]
    cli("run", tmp_path / "c", "--no-progress")
    assert runs(tmp_path)[len(before):] == [3]   # only the killed job's operation is done again
    for s, t in made.items():
        assert jobs[s].doc["results"]["make"]["finished"] == t
    assert all("probe" in j.doc["results"] for j in jobs.values())
    assert not list((tmp_path / "c").rglob("*.part"))
    assert ns.read_network(jobs[3].fn("net.h5")).max_residual() < 1e-12  # a complete file


def test_broken_input_fails_that_job_only_and_report_says_why(tmp_path):
    good = tmp_path / "good.h5"
    net = ns.ContactNetwork.from_arrays([[0.0, 0.0], [0.0, 2.0]], [1, 1], fixed=[True, False], pairs=[[0, 1]],
                                        gravity=1.0)
    ns.write_network(good, net.with_forces([net.masses[1]], []))
    (tmp_path / "broken.h5").write_text("not an HDF5 file")
    spec = pocket_spec(tmp_path, seeds=[1], probe_file=True,
                       extra=f'file = ["{good}", "{tmp_path / "broken.h5"}"]', attempts=2)
    cli("init", spec, tmp_path / "c")
    r = cli("run", tmp_path / "c", "--no-progress")
    assert r.returncode == 1 and "failed" in r.stdout
    spec, project = cp.open_campaign(tmp_path / "c")
    by_file = {Path(j.cached_statepoint["file"]).name: j for j in project}
    assert by_file["good.h5"].doc["results"]["probe"]["summary"]["max_residual_mg"] < 1e-12
    f = by_file["broken.h5"].doc["failures"]["probe"]
    assert f["count"] == 1 and f["returncode"] == 2 and f["seconds"] > 0
    assert f["error"].startswith("nullstress info: error:") and "broken.h5" in f["error"]
    assert "make" in by_file["broken.h5"].doc["results"]   # the operation before it succeeded and stays
    # capped retries: a second run tries once more, a third does not; --retry-failed starts over
    cli("run", tmp_path / "c", "--no-progress")
    cli("run", tmp_path / "c", "--no-progress")
    assert by_file["broken.h5"].doc["failures"]["probe"]["count"] == 2
    st = json.loads(cli("status", tmp_path / "c", "--json").stdout)
    assert (st["done"], st["failed"]) == (1, 1)
    bad = next(j for j in st["job_states"] if j["state"] == "failed")
    assert bad["detail"].startswith("probe (attempt 2)") and "nullstress info: error:" in bad["detail"]
    cli("run", tmp_path / "c", "--no-progress", "--retry-failed")
    assert by_file["broken.h5"].doc["failures"]["probe"]["count"] == 1

    rep = json.loads(cli("report", tmp_path / "c", "--json").stdout)
    assert (rep["jobs"], rep["done"], rep["failed"]) == (2, 1, 1)
    assert rep["failed_jobs"][0]["id"] == by_file["broken.h5"].id
    md = Path(rep["markdown"]).read_text()
    assert "## Failed jobs (1)" in md and by_file["broken.h5"].id[:8] in md and "nullstress info: error:" in md
    rows = Path(rep["jobs_csv"]).read_text().splitlines()
    assert sum(",failed," in r for r in rows) == 1 and sum(",done," in r for r in rows) == 1


def test_report_mean_and_standard_error_over_seeds(tmp_path):
    """W of the pocket disk is pi r^2 = pi for every seed; min_normal_force = pi / (2 cos theta)."""
    cli("init", pocket_spec(tmp_path, theta=[0.0, 60.0], seeds=[1, 2, 3]), tmp_path / "c")
    cli("run", tmp_path / "c", "--parallel", "2", "--no-progress")
    rep = json.loads(cli("report", tmp_path / "c", "--json").stdout)
    assert (rep["groups"], rep["done"], rep["failed"]) == (2, 6, 0)
    import csv
    rows = list(csv.DictReader(open(rep["csv"])))
    for row in rows:
        th = np.deg2rad(float(row["theta"]))
        assert int(row["probe.min_normal_force_n"]) == 3
        assert float(row["probe.min_normal_force_mean"]) == pytest.approx(np.pi / (2 * np.cos(th)), rel=1e-5)
        assert float(row["probe.min_normal_force_sem"]) < 1e-12  # equal for every seed, up to round-off
        assert float(row["probe.seed_mean"]) == 2.0
        assert float(row["probe.seed_sem"]) == pytest.approx(np.std([1, 2, 3], ddof=1) / np.sqrt(3), rel=1e-5)
    assert Path(rep["figure"]).stat().st_size > 1000 and Path(rep["markdown"]).exists()


def test_two_runners_never_run_the_same_job(tmp_path):
    (tmp_path / "hold").touch()
    for s in (1, 2, 3, 4):
        (tmp_path / f"hold.{s}").touch()
    cli("init", pocket_spec(tmp_path, seeds=[1, 2, 3, 4]), tmp_path / "c")
    a, b = (subprocess.Popen(NS + ["campaign", "run", str(tmp_path / "c"), "--no-progress"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(2))
    t0, holders = time.time(), set()
    while holders != {a.pid, b.pid} and time.time() - t0 < 30:
        # which runner each held (still running) make belongs to: its ancestor among the two runners
        holders = {runner_of(int(ln.split()[1]), {a.pid, b.pid})
                   for ln in (tmp_path / "runs.txt").read_text().splitlines() if ln} if runs(tmp_path) else set()
        time.sleep(0.05)
    # the runners really overlapped: each held a job at the same moment (else the test proves nothing)
    assert holders == {a.pid, b.pid}, f"the two runners never held a job at the same time ({holders})"
    time.sleep(0.3)
    # Every make holds until its hold file goes, and each runner runs one job at a time: two makes alive at
    # once, one started by each runner, is the overlap the lock has to survive.
    started = [ln.split() for ln in (tmp_path / "runs.txt").read_text().splitlines() if ln]
    assert len(started) == 2, started
    assert {int(r[2]) for r in started} == {a.pid, b.pid}
    assert all(pid_alive(int(r[1])) for r in started)
    for s in (1, 2, 3, 4):
        (tmp_path / f"hold.{s}").unlink()
    for p in (a, b):
        p.wait(timeout=60)
    assert sorted(runs(tmp_path)) == [1, 2, 3, 4]  # each job made exactly once
    st = json.loads(cli("status", tmp_path / "c", "--json").stdout)
    assert st["done"] == 4


def test_timeout_stops_then_kills_the_process_group(tmp_path):
    (tmp_path / "hold").touch()
    (tmp_path / "hold.1").touch()
    # only the make has the short timeout: the probe (`nullstress info`) has 30 s. The timeout leaves the
    # unheld make of seed 2 (about 1 s of imports on an idle machine, several on a loaded one) time to finish.
    cli("init", pocket_spec(tmp_path, seeds=[1, 2], make_timeout=6.0), tmp_path / "c")
    cli("run", tmp_path / "c", "--no-progress")
    jobs = jobs_by_seed(tmp_path / "c")
    f = jobs[1].doc["failures"]["make"]
    assert f["error"] == "timed out after 6 s (stopped by SIGTERM, then its process group killed)"
    assert 5.9 < f["seconds"] < 20
    # it was asked to stop (SIGTERM: a pour then keeps the stage it was minimising, tests/test_settle.py) before
    # the group was killed
    assert (tmp_path / "runs.txt.term").read_text().split() == ["1"]
    pid = int((tmp_path / "runs.txt").read_text().split("\n")[runs(tmp_path).index(1)].split()[1])
    assert not pid_alive(pid)
    assert "probe" in jobs[2].doc["results"] and not list((tmp_path / "c").rglob("*.part"))


# ------------------------------------------------------------------------------------------ submit
def test_submit_pretend_writes_a_slurm_script(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[campaign]\nname = "mpi"\noperations = ["pack", "solve"]\ntimeout = 5400\n'
                    '[parameters]\ndim = 2\ngrains = 60\nfriction = [0.0, 0.5]\nseed = 1\n')
    cli("init", spec, tmp_path / "c")
    r = cli("submit", tmp_path / "c", "--pretend", "--np", "4")
    assert r.returncode == 0, r.stderr
    scripts = ["#!/bin/bash" + s for s in r.stdout.split("#!/bin/bash")[1:]]
    assert len(scripts) == 2
    spec_, project = cp.open_campaign(tmp_path / "c")
    for script, job in zip(scripts, sorted(project, key=lambda j: r.stdout.index(j.id))):
        lines = script.splitlines()
        sbatch = [ln for ln in lines if ln.startswith("#SBATCH")]
        assert "#SBATCH --ntasks=4" in sbatch and "#SBATCH --nodes=1" in sbatch
        assert "#SBATCH -t 03:02:00" in sbatch  # pack + solve, 1.5 h each and STOP_GRACE (60 s) after each
        first_cmd = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
        assert max(i for i, ln in enumerate(lines) if ln.startswith("#SBATCH")) < first_cmd
        assert f"cd {project.path}" in script and "export NULLSTRESS_CAMPAIGN_NP=4" in script
        assert "mpirun -np 4" in script
        assert f"-m nullstress.campaign run -o campaign -j {job.id}" in script
        runs_ = [ln for ln in lines if ln.startswith("# runs:")]
        assert len(runs_) == 2 and "pack --np 4 --out" in runs_[0] and f"--friction {job.cached_statepoint['friction']!r}" in runs_[0]
        assert subprocess.run(["bash", "-n"], input=script, text=True).returncode == 0
    # flow's stock template works too
    r = cli("submit", tmp_path / "c", "--pretend", "--template", "slurm.sh")
    assert r.returncode == 0 and r.stdout.count("#SBATCH --ntasks=1") == 2


def test_job_script_command_runs_the_chain(tmp_path):
    """The line a job script runs (flow's entry point in this package) runs one state point's operations."""
    cli("init", pocket_spec(tmp_path, seeds=[1, 2]), tmp_path / "c")
    jobs = jobs_by_seed(tmp_path / "c")
    r = subprocess.run([sys.executable, "-m", "nullstress.campaign", "run", "-o", "campaign", "-j", jobs[2].id],
                       cwd=tmp_path / "c", capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert set(jobs[2].doc["results"]) == {"make", "probe"} and "results" not in jobs[1].doc
    assert runs(tmp_path) == [2]


# ------------------------------------------------------------------------------------------ LAMMPS
def ladder_spec(tmp_path, kappa):
    """A one-job campaign: a 60-disk FIRE continuation from kappa 1e3 to ``kappa`` keeping every stage."""
    spec = tmp_path / "s.toml"
    spec.write_text(textwrap.dedent(f'''\
        [campaign]
        name = "ladder"
        operations = ["pack"]
        timeout = 300
        [parameters]
        dim = 2
        grains = 60
        width = 8.0
        seed = 5
        settle = "fire"
        from_stiffness = 1e3
        stiffness = {kappa:g}
        stages = "all"
        '''))
    return spec


def stop_after_the_1e4_stage(proc, logs):
    """SIGTERM to ``proc`` (a runner) once its job's two-rank pour (``logs()``: [its pack.log], when there is one)
    has written the kappa 1e4 stage's dumps; then the stages LAMMPS finished must be whole static stage files
    in the job, with no pack.h5 and nothing of the job's process group alive."""
    t0 = time.time()
    while not ((found := logs()) and found[0].exists()
               and "nullstress-stage-dumps kappa 10000" in found[0].read_text(errors="replace")):
        assert proc.poll() is None and time.time() - t0 < 120, "LAMMPS never wrote the 1e4 stage"
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=120)
    job = found[0].parent
    kept = sorted(q.name for q in job.glob("pack.kappa*.h5"))
    assert kept[:2] == ["pack.kappa1e+03.h5", "pack.kappa1e+04.h5"] and not (job / "pack.h5").exists()
    for name in kept:
        assert io.read_network(job / name).max_residual() < 1e-6
    lock = json.loads((job / ".nullstress.lock").read_text() or "{}")
    assert not lock.get("pgid") or not pid_alive(lock["pgid"])


@pytest.mark.lammps
def test_interrupted_continuation_job_resumes_from_its_stages(tmp_path):
    """A `stages = "all"` pour job cut off after its 1e4 stage (what a killed run leaves: the finished stage
    files, a partial log, no pack.h5 and no result) runs again from that stage file, not from the pour, and
    ends at the same pack as the uninterrupted job."""
    cli("init", ladder_spec(tmp_path, 1e5), tmp_path / "c")
    cli("run", tmp_path / "c", "--no-progress")
    _, project = cp.open_campaign(tmp_path / "c")
    (job,) = list(project)
    whole = io.read_network(job.fn("pack.h5"))
    assert "continued_from_stiffness" not in whole.metadata
    # the state of a run killed during its last stage
    Path(job.fn("pack.h5")).unlink()
    Path(job.fn("pack.log")).write_text("partial\n")
    del job.doc["results"]
    cli("run", tmp_path / "c", "--no-progress")
    again = io.read_network(job.fn("pack.h5"))
    assert again.metadata["continued_from_stiffness"] == 1e4
    assert again.metadata["stiffness_stages"] == [1e3, 1e4, 1e5]
    assert np.array_equal(whole.pairs, again.pairs) and np.abs(whole.positions - again.positions).max() < 1e-8
    assert sorted(q.name for q in Path(job.path).glob("pack.kappa*.h5")) == ["pack.kappa1e+03.h5",
                                                                            "pack.kappa1e+04.h5"]


@pytest.mark.lammps
@pytest.mark.mpi
def test_stopped_campaign_keeps_the_stages_its_mpi_pour_finished(tmp_path):
    """SIGTERM to the runner while a `stages = "all"` pour runs on two ranks: the runner asks the command to
    stop (SIGTERM) before it kills the group, so the stages LAMMPS finished (in its dumps until the pour
    ends) become stage files, whole static packs; nothing of the job keeps running; the next run continues
    from the stiffest of them."""
    cli("init", ladder_spec(tmp_path, 1e6), tmp_path / "c")
    _, project = cp.open_campaign(tmp_path / "c")
    (job,) = list(project)
    env = {**os.environ, "NULLSTRESS_CAMPAIGN_NP": "2"}
    runner = subprocess.Popen(NS + ["campaign", "run", str(tmp_path / "c"), "--no-progress"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stop_after_the_1e4_stage(runner, lambda: [Path(job.fn("pack.log"))])
    cli("run", tmp_path / "c", "--no-progress", env=env)
    again = io.read_network(job.fn("pack.h5"))
    assert again.metadata["continued_from_stiffness"] >= 1e4
    assert again.metadata["stiffness_stages"] == [1e3, 1e4, 1e5, 1e6] and again.max_residual() < 1e-6


@pytest.mark.lammps
@pytest.mark.mpi
def test_stopped_study_script_keeps_the_stages_its_mpi_pour_finished(tmp_path):
    """The same stop for a study script (studies/claims.campaign_jobs, as light_cone's pour_3d.py runs its seeds):
    SIGTERM to the script must reach the runner as it does from the command line. Before, the script died at
    once, PR_SET_PDEATHSIG killed its pour with it, and the 1e5 stage of the 3D arm's seed 1 (1.3e6 FIRE
    iterations) was left in LAMMPS's dumps."""
    params = tomllib.loads(ladder_spec(tmp_path, 1e6).read_text())["parameters"]
    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parents[1] / 'studies')!r}); "
              f"import claims as C; C.campaign_jobs({str(tmp_path)!r}, 'ladder', {params!r}, parallel=1, timeout=300)")
    env = {**os.environ, "NULLSTRESS_CAMPAIGN_NP": "2"}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    stop_after_the_1e4_stage(proc, lambda: list(tmp_path.glob("results/campaign_ladder_*/workspace/*/pack.log")))


@pytest.mark.lammps
def test_lammps_pack_campaign_with_a_failing_pour(tmp_path):
    """A 60-grain 2D pour per job; a step budget of 10 makes LAMMPS stop short: that job fails with the
    command's message, the other finishes, and its pack balances to the settle criterion."""
    spec = tmp_path / "s.toml"
    spec.write_text(textwrap.dedent('''\
        [campaign]
        name = "pour"
        operations = ["pack", "probe"]
        timeout = 120
        [parameters]
        dim = 2
        grains = 60
        max_steps = [10, 1000000]
        seed = 1
        [operation.probe]
        command = ["info", "{pack}", "--json"]
        output = "info.json"
        '''))
    cli("init", spec, tmp_path / "c")
    r = cli("run", tmp_path / "c", "--parallel", "2", "--no-progress", "--json")
    st = json.loads(r.stdout.splitlines()[-1])
    assert (st["done"], st["failed"]) == (1, 1), r.stderr
    spec_, project = cp.open_campaign(tmp_path / "c")
    jobs = {j.cached_statepoint["max_steps"]: j for j in project}
    f = jobs[10].doc["failures"]["pack"]
    assert f["error"].startswith("nullstress pack: error: not static after") and f["count"] == 1
    assert not Path(jobs[10].fn("pack.h5")).exists() and not list(Path(jobs[10].path).glob(".*.part"))
    s = jobs[1000000].doc["results"]["pack"]["summary"]
    assert s["grains"] == 60 and s["max_residual_mg"] < 1e-5
    assert jobs[1000000].doc["results"]["probe"]["summary"]["contacts"] == s["contacts"]
    rep = json.loads(cli("report", tmp_path / "c", "--json").stdout)
    assert rep["failed_jobs"][0]["reason"].startswith("pack (attempt 1; 1 attempt(s) left): nullstress pack")


@pytest.mark.lammps
def test_sequential_relax_solve_chain(tmp_path):
    """Built-in operations chained on real commands: geometric deposition, LAMMPS relaxation, solve."""
    spec = tmp_path / "chain.toml"
    spec.write_text(textwrap.dedent("""\
        [campaign]
        name = "chain"
        operations = ["sequential", "relax", "solve"]
        [parameters]
        dim = 2
        grains = 50
        width = 8
        seed = [1, 2]
        friction = 0.0
        stiffness = 1e4
        sides = "periodic"
        """))
    ws = tmp_path / "ws"
    cp.init_campaign(spec, ws)
    cp.run_campaign(ws, parallel=1, progress=False)
    st = cp.campaign_status(ws)
    assert st["done"] == 2 and st["failed"] == 0, st
    for f in ws.glob("workspace/*/relaxed.h5"):
        net = ns.read_network(f)
        assert net.max_residual() < 1e-5          # relaxed by LAMMPS to the static criterion
        assert net.metadata["friction"] == 0.0 and net.metadata["stiffness"] == 1e4
    assert len(list(ws.glob("workspace/*/solved.h5"))) == 2
