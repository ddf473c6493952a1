"""Failure modes of the command line, each run as a user would run it: a command started as its own process,
signalled or given bad input, and what it leaves behind checked from outside (``ps``, the folder, the exit code).

A bad input always gives one line on stderr saying what was expected, a non-zero exit and nothing written.
"""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from nullstress import io
from nullstress.cli import main
from nullstress.packing import lattices

MPI_NAMES = ("mpirun", "mpiexec", "hydra_pmi_proxy", "lmp")


def _descendants(pid):
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in os.listdir(f"/proc/{p}/task") if os.path.isdir(f"/proc/{p}/task") else ():
            try:
                kids = [int(k) for k in Path(f"/proc/{p}/task/{task}/children").read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


def _ps_survivors(pids, marker):
    """Lines of ``ps`` naming an MPI process that is one of ``pids`` or mentions ``marker`` (a test folder)."""
    text = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True, check=True).stdout
    hits = []
    for line in text.splitlines():
        pid, _, args = line.strip().partition(" ")
        if not any(n in args for n in MPI_NAMES):
            continue
        if int(pid) in pids or marker in args:
            hits.append(line.strip())
    return hits


def _cli(args, env=None, **kw):
    return subprocess.Popen([sys.executable, "-m", "nullstress", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _env(tmp):
    env = dict(os.environ)
    env["TMPDIR"] = str(tmp)   # the command's temporary folders go here, so the test sees exactly its own
    return env


# ------------------------------------------------------------------------------------- 1, 2: signals
@pytest.mark.lammps
@pytest.mark.mpi
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=["TERM", "INT", "KILL"])
def test_killed_pack_leaves_no_mpi_process_and_no_temp_folder(tmp_path, sig):
    """`nullstress pack --np 2 ... & kill -SIG $PID`: mpirun, hydra_pmi_proxy and both lmp ranks die with it;
    SIGTERM and SIGINT also remove the temporary folder, and a SIGKILL's folder is swept by the next start."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "p.h5"
    proc = _cli(["pack", "--np", "2", "--grains", "300", "--max-steps", "5000000", "--out", str(out)],
                env=_env(tmp))
    t0 = time.monotonic()
    kids = []
    while time.monotonic() - t0 < 120:      # until both ranks run
        kids = _descendants(proc.pid)
        names = [Path(f"/proc/{k}/comm").read_text().strip() if os.path.exists(f"/proc/{k}/comm") else ""
                 for k in kids]
        if names.count("lmp") >= 2 and list(tmp.glob("nullstress-pour-*")):
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    else:
        pytest.fail("the two lmp ranks never started")
    time.sleep(1.0)
    kids = _descendants(proc.pid)
    assert len(kids) >= 3          # mpirun, hydra_pmi_proxy, two ranks (plus the rank wrappers)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and _ps_survivors(set(kids), str(tmp_path)):
        time.sleep(0.2)
    assert _ps_survivors(set(kids), str(tmp_path)) == []
    assert not out.exists()
    left = list(tmp.glob("nullstress-*"))
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
        assert left   # nothing can clean up after SIGKILL...
        old = time.time() - 3600
        for p in left:
            os.utime(p, (old, old))
        # ...but the next start of any command sweeps the stale folder
        q = _cli(["info", str(tmp_path / "missing.h5")], env=_env(tmp))
        q.communicate(timeout=60)
        assert list(tmp.glob("nullstress-*")) == []
    else:
        assert proc.returncode == (143 if sig == signal.SIGTERM else 130), err
        assert "nothing half-written was kept" in err
        assert left == []


def test_sweep_keeps_folders_in_use(tmp_path):
    """A folder another process works in, or holds a file open in, is never swept, however old."""
    busy, held, stale, fresh = (tmp_path / f"nullstress-pour-{k}" for k in ("busy", "held", "stale", "fresh"))
    for p in (busy, held, stale, fresh):
        p.mkdir()
    old = time.time() - 3600
    (held / "log.lammps").write_text("x")
    fh = open(held / "log.lammps")
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], cwd=busy)
    try:
        for p in (busy, held, stale):
            os.utime(p, (old, old))
        removed = io.sweep_stale_temp(root=tmp_path)
        assert removed == [stale]
        assert busy.exists() and held.exists() and fresh.exists() and not stale.exists()
    finally:
        sleeper.kill()
        sleeper.wait()
        fh.close()
