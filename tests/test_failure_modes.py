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
    proc = _cli(["pack", "--np", "2", "--grains", "300", "--stiffness", "1e6", "--out", str(out)],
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
        assert left == [] and not (tmp_path / "p.log").exists()   # a re-run needs no --overwrite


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


# ------------------------------------------------------------------------------------- 3-12: bad input
@pytest.fixture
def lattice(tmp_path):
    """A square lattice with its exact forces (no LAMMPS): a static network file."""
    net, sup = lattices.square_lattice(6, 5, sides="left")
    f, fw = lattices.square_lattice_forces(net)
    p = tmp_path / "lat.h5"
    io.write_network(p, net.with_forces(f, fw), support=sup)
    return p


def rc_of(argv):
    try:
        return main(argv)
    except SystemExit as exc:      # argparse's refusals
        return exc.code


def refused(capsys, argv, *words, unchanged=()):
    """``nullstress ARGV`` exits 2 with one line on stderr naming ``words``; the files ``unchanged`` are."""
    before = {p: (Path(p).read_bytes() if Path(p).exists() else None) for p in unchanged}
    rc = rc_of(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, (argv, err)
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)
    for p, b in before.items():
        assert (Path(p).read_bytes() if Path(p).exists() else None) == b, p
    return err


def test_outputs_follow_the_umask(lattice, tmp_path, capsys):
    """3: a result is created as any file would be under the umask (0644 under umask 022), not 0600."""
    old = os.umask(0o022)
    try:
        for cmd, out in ((["solve", str(lattice)], "s.h5"), (["stress", str(lattice), "--width", "1", "--grid", "8"], "f.h5")):
            assert main([*cmd, "--out", str(tmp_path / out)]) == 0
            assert (os.stat(tmp_path / out).st_mode & 0o777) == 0o644, out
        os.umask(0o077)
        assert main(["solve", str(lattice), "--out", str(tmp_path / "p.h5")]) == 0
        assert (os.stat(tmp_path / "p.h5").st_mode & 0o777) == 0o600
    finally:
        os.umask(old)
    capsys.readouterr()


def test_out_equal_to_an_input_is_refused(lattice, tmp_path, capsys):
    """4: --out naming an input, even with --overwrite, is refused and the input is left as it was."""
    link = tmp_path / "same.h5"
    link.symlink_to(lattice)
    for argv in (["stress", str(lattice), "--width", "1", "--grid", "8", "--out", str(lattice)],
                 ["stress", str(lattice), "--width", "1", "--grid", "8", "--out", str(link)],
                 ["respond", str(lattice), "--out", str(lattice)],
                 ["compress", str(lattice), "--gravity-factors", "2", "--out", str(lattice)],
                 ["relax", str(lattice), "--out", str(lattice)],
                 ["contacts", str(lattice), "--figure", str(tmp_path / "x.png"), "--overwrite"]):
        if argv[0] == "contacts":
            continue
        refused(capsys, [*argv, "--overwrite"], "input", unchanged=[lattice])
    dump = tmp_path / "a.dump"
    io.write_lammps_dumps(tmp_path / "a", io.read_network(lattice))
    dump = tmp_path / "a.atoms.dump"
    refused(capsys, ["import-lammps", "--dump", str(dump), "--out", str(dump), "--overwrite"], "input",
            unchanged=[dump])


def test_unwritable_output_folder_is_refused_before_any_work(lattice, tmp_path, capsys):
    """5: an output folder that cannot be written is refused at once (here /proc, unwritable even by root)."""
    for argv in (["pack", "--grains", "50", "--out", "/proc/pack.h5"],
                 ["relax", str(lattice), "--out", "/proc/r.h5"],
                 ["stress", str(lattice), "--width", "1", "--grid", "8", "--out", "/proc/f.h5"],
                 ["sequential", "--grains", "20", "--width", "6", "--out", "/proc/s.h5"]):
        t0 = time.monotonic()
        refused(capsys, argv, "not writable")
        assert time.monotonic() - t0 < 5    # before any LAMMPS time


def test_side_outputs_respect_overwrite(lattice, tmp_path, capsys):
    """6: --figure, the default OUT.png and pack's OUT.log are refused when they exist, unless --overwrite."""
    fig = tmp_path / "fig.png"
    fig.write_bytes(b"mine")
    refused(capsys, ["contacts", str(lattice), "--figure", str(fig)], "--overwrite", unchanged=[fig])
    refused(capsys, ["compress", str(lattice), "--gravity-factors", "2", "--figure", str(fig), "--out",
                     str(tmp_path / "c.h5")], "--overwrite", unchanged=[fig])
    png = tmp_path / "r.png"
    png.write_bytes(b"mine")
    refused(capsys, ["respond", str(lattice), "--out", str(tmp_path / "r.h5")], "--overwrite", unchanged=[png])
    log = tmp_path / "p.log"
    log.write_text("mine")
    refused(capsys, ["pack", "--grains", "50", "--out", str(tmp_path / "p.h5")], "--overwrite", unchanged=[log])
    for k in ("szz", "sxz"):
        (tmp_path / f"f_{k}.png").write_bytes(b"mine")
    refused(capsys, ["stress", str(lattice), "--width", "1", "--grid", "8", "--png", "--out", str(tmp_path / "f.h5")],
            "--overwrite", unchanged=[tmp_path / "f_szz.png"])
    assert not (tmp_path / "r.h5").exists() and not (tmp_path / "c.h5").exists() and not (tmp_path / "f.h5").exists()
    assert main(["contacts", str(lattice), "--figure", str(fig), "--overwrite"]) == 0
    assert fig.read_bytes() != b"mine"
    capsys.readouterr()


def _dumps(tmp_path, lattice):
    a, c, w = io.write_lammps_dumps(tmp_path / "d", io.read_network(lattice))
    return a, c, w


def _edit(path, dst, fn):
    lines = Path(path).read_text().splitlines()
    Path(dst).write_text("\n".join(fn(lines)) + "\n")
    return dst


def test_import_lammps_bad_files_get_one_line(lattice, tmp_path, capsys):
    """7, 8: every traceback and every silent acceptance of import-lammps: one line, exit 2, nothing written."""
    a, c, w = _dumps(tmp_path, lattice)
    out = tmp_path / "out.h5"
    assert main(["import-lammps", "--dump", str(a), "--contacts", str(c), "--walls", str(w), "--out", str(out)]) == 0
    out.unlink()
    capsys.readouterr()
    row = 9   # first data row of the single frame
    cases = {
        "short row": (a, lambda L: L[:row] + [" ".join(L[row].split()[:-2])] + L[row + 1:], "values"),
        "fewer rows": (a, lambda L: L[:-3], "truncated"),
        "truncated header": (a, lambda L: L[:5], "truncated"),
        "NaN coordinate": (a, lambda L: L[:row] + [" ".join(v if k != 2 else "nan" for k, v in
                                                         enumerate(L[row].split()))] + L[row + 1:], "non-finite"),
        "contact id not in atoms": (c, lambda L: L[:row] + ["999 " + " ".join(L[row].split()[1:])] + L[row + 1:],
                                    "999"),
        "NaN contact force": (c, lambda L: L[:row] + [" ".join(v if k != 3 else "nan" for k, v in
                                                            enumerate(L[row].split()))] + L[row + 1:], "non-finite"),
        "wall id not in atoms": (w, lambda L: L[:row] + ["999 " + " ".join(L[row].split()[1:])] + L[row + 1:], "999"),
        "walls dump missing a grain": (w, lambda L: L[:3] + [str(int(L[3]) - 1)] + L[4:row] + L[row + 1:], "missing"),
    }
    for name, (src, fn, word) in cases.items():
        bad = _edit(src, tmp_path / f"bad_{src.name}", fn)
        files = {"a": bad if src == a else a, "c": bad if src == c else c, "w": bad if src == w else w}
        refused(capsys, ["import-lammps", "--dump", str(files["a"]), "--contacts", str(files["c"]), "--walls",
                         str(files["w"]), "--out", str(out)], word)
        assert not out.exists(), name
    refused(capsys, ["import-lammps", "--dump", str(tmp_path), "--out", str(out)], "folder")
    refused(capsys, ["import-lammps", "--dump", str(lattice), "--out", str(out)], "HDF5")
    refused(capsys, ["import-lammps", "--dump", str(a), "--contacts", str(tmp_path / "nope.dump"), "--out",
                     str(out)], "does not exist")
    refused(capsys, ["import-lammps", "--dump", str(a), "--gravity", "nan", "--out", str(out)], "gravity")
    refused(capsys, ["import-lammps", "--dump", str(a), "--fixed-type", "7", "--out", str(out)], "type")
    assert not out.exists()


def test_bad_numbers_are_refused_before_any_work(lattice, tmp_path, capsys):
    """9-12: count --tol outside (0, 1), nan/inf/negative numbers, zero budgets, seeds out of range, a grid
    too large for memory, a figure that is not an image: one line each, nothing written."""
    o = str(tmp_path / "o.h5")
    L = str(lattice)
    for argv, word in (
            (["count", L, "--tol", "-1"], "--tol"), (["count", L, "--tol", "inf"], "--tol"),
            (["count", L, "--tol", "2"], "--tol"), (["count", L, "--tol", "0"], "--tol"),
            (["solve", L, "--tol", "1", "--out", o], "--tol"),
            (["meanfield", L, "--margin", "3"], "--margin"),           # 10: removed (analyse never used it)
            (["contacts", L, "--margin", "nan"], "--margin"), (["contacts", L, "--margin", "-1"], "--margin"),
            (["compress", L, "--gravity-factors", "2", "--margin", "nan", "--out", o], "--margin"),
            (["compress", L, "--gravity-factors", "2", "--max-steps", "0", "--out", o], "--max-steps"),
            (["respond", L, "--force", "inf", "--out", o], "--force"),
            (["respond", L, "--height", "0", "--out", o], "--height"),
            (["respond", L, "--bin", "0", "--out", o], "--bin"), (["respond", L, "--bin", "-1", "--out", o], "--bin"),
            (["respond", L, "--bin", "nan", "--out", o], "--bin"), (["respond", L, "--seed", "-1", "--out", o], "--seed"),
            (["respond", L, "--resettle-ftol", "1e-7", "--out", o], "--method lammps"),
            (["respond", L, "--method", "lammps", "--resettle-ftol", "0", "--out", o], "--resettle-ftol"),
            (["pack", "--fire-maxiter", "100", "--out", o], "--settle fire"),
            (["pack", "--width", "inf", "--out", o], "--width"), (["pack", "--grains", "0", "--out", o], "grains"), (["pack", "--friction", "nan", "--out", o], "--friction"),
            (["sequential", "--grains", "10", "--width", "6", "--seed", "-1", "--out", o], "--seed"),
            (["sequential", "--grains", "10", "--width", "6", "--seed", str(2**63), "--out", o], "--seed"),
            (["stress", L, "--width", "1", "--grid", "100000,100000", "--out", o], "GiB"),
            (["stress", L, "--width", "1e6", "--grid", "8", "--out", o], "GiB"),
            (["contacts", L, "--figure", str(tmp_path / "x.h5")], "--figure")):
        t0 = time.monotonic()
        refused(capsys, argv, word)
        assert time.monotonic() - t0 < 10, argv
        assert not Path(o).exists() and not (tmp_path / "x.h5").exists(), argv


@pytest.mark.lammps
@pytest.mark.mpi
def test_campaign_timeout_on_a_two_rank_pour_leaves_no_rank(tmp_path):
    """A campaign whose `pack --np 2` runs past its timeout: the job is reported as timed out and no mpirun,
    hydra_pmi_proxy or lmp of it survives (the campaign kills the command's group; the pour's MPI children
    die with it)."""
    spec = tmp_path / "spec.toml"
    spec.write_text('[campaign]\nname = "t"\noperations = ["pack"]\ntimeout = 15\nattempts = 1\nnp = 2\n\n'
                    '[parameters]\ndim = 2\ngrains = 300\nseed = 1\nstiffness = 1e6\n')  # a pour of minutes
    runs = tmp_path / "runs"
    env = _env(tmp_path)
    r = subprocess.run([sys.executable, "-m", "nullstress", "campaign", "init", str(spec), str(runs)], env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    seen = {}
    proc = _cli(["campaign", "run", str(runs)], env=env)
    while proc.poll() is None:     # collect every process of the run while it goes
        for k in _descendants(proc.pid):
            try:   # every name a pid has had: one first seen before its exec (python -> mpirun) gets both
                seen.setdefault(k, set()).add(Path(f"/proc/{k}/comm").read_text().strip())
            except OSError:
                pass
        time.sleep(0.1)
    out, err = proc.communicate()
    assert "timed out" in (out + err)
    names = sorted(n for ns in seen.values() for n in ns)
    n_lmp = sum("lmp" in ns for ns in seen.values())
    assert n_lmp >= 2 and "mpirun" in names, names     # the two ranks started before the timeout
    seen = set(seen)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and _ps_survivors(seen, str(tmp_path)):
        time.sleep(0.2)
    assert _ps_survivors(seen, str(tmp_path)) == []
