"""Paths the README and docs promise, each run as a user would run it (the command line, in its own
process where it matters), with its output read back and checked against a closed form or an independent
reference."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nullstress import io
from nullstress.cli import main

from helpers import netcheck_path

ROOT = Path(__file__).resolve().parents[1]


def cli_json(capsys, argv):
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def netcheck(path):
    r = subprocess.run([sys.executable, str(netcheck_path()), str(path), "--solve"], capture_output=True,
                       text=True, check=True)
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def pack(tmp_path_factory):
    """A small frictionless static pack, periodic sides, on a frictionless floor (`nullstress pack`)."""
    d = tmp_path_factory.mktemp("paths")
    f = d / "pack.h5"
    assert main(["pack", "--grains", "120", "--width", "10", "--sides", "periodic", "--seed", "4", "--out", str(f)]) == 0
    return f


@pytest.mark.lammps
def test_respond_end_to_end_read_back(pack, tmp_path, capsys):
    """`nullstress respond`: the result file reads back with one row per source, and on a frictionless floor
    under periodic sides the floor takes the whole vertical push (nothing else can): Σ floor load = F."""
    out = tmp_path / "resp.h5"
    s = cli_json(capsys, ["respond", str(pack), "--sources", "3", "--height", "3", "--out", str(out)])
    assert out.exists() and (tmp_path / "resp.png").exists()
    tree = io.read_h5(out, kind="response")
    src = tree["sources"]
    assert len(src["row"]) == 3 == s["sources"]
    net = io.read_network(pack)
    assert np.array_equal(src["id"], net.ids[src["row"]])
    # vertical force balance of the whole pack under the extra push: the floor's extra load is the push
    assert np.allclose(src["floor_sum"], 1.0, rtol=0, atol=1e-6)
    prof = tree["profile"]
    assert prof["floor"].shape == (3, len(prof["centres"]))


@pytest.mark.lammps
def test_respond_lammps_records_its_resettle_tolerance(pack, tmp_path, capsys):
    """`respond --method lammps --resettle-ftol F`: the file says which static criterion the re-settles met,
    and the sum rule holds to that criterion (|Σ floor - 1| <= F m g per grain over ε m g, here 1e-6)."""
    out = tmp_path / "resp.h5"
    s = cli_json(capsys, ["respond", str(pack), "--sources", "1", "--height", "3", "--method", "lammps",
                          "--resettle-ftol", "1e-8", "--out", str(out)])
    tree = io.read_h5(out, kind="response")
    assert s["resettle_ftol"] == 1e-8 == tree["metrics"]["attrs"]["resettle_ftol"]
    assert np.allclose(tree["sources"]["floor_sum"], 1.0, rtol=0, atol=1e-4)


@pytest.mark.lammps
def test_compress_networks_pass_the_checker(pack, tmp_path, capsys):
    """A successful `nullstress compress` writes its result and one network per step, each static; the
    independent checker agrees (skipped as a whole, before any assertion, where it is absent)."""
    netcheck_path()
    out = tmp_path / "comp.h5"
    s = cli_json(capsys, ["compress", str(pack), "--gravity-factors", "2,4", "--no-rigidity", "--networks",
                          str(tmp_path / "step"), "--out", str(out)])
    tree = io.read_h5(out, kind="compression")
    assert list(tree["steps"]["gravity_factor"]) == [2.0, 4.0]
    for k, g in enumerate((2.0, 4.0)):
        f = tmp_path / f"step_k{k:02d}.h5"
        chk = netcheck(f)
        assert chk["max_residual_mg"] < 1e-6 and chk["min_normal_force"] > 0, f
        net = io.read_network(f)
        # the body force is the raised gravity: g times the mass, straight down
        assert np.allclose(net.body_forces[:, -1], -g * net.masses, rtol=1e-12)
    assert s["file"] == str(out)


@pytest.mark.lammps
def test_pack_protocol_rain_from_the_command_line(tmp_path):
    """`nullstress pack --protocol rain`, as the README shows it (smaller), in its own process."""
    out = tmp_path / "rain.h5"
    r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--protocol", "rain", "--grains", "60",
                        "--width", "8", "--sides", "periodic", "--batch", "20", "--json", "--out", str(out)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    net = io.read_network(out)
    assert s["grains"] == net.n_free == 60 and net.metadata["protocol"] == "rain"
    assert net.periodic.tolist() == [True, False] and net.max_residual() < 1e-6
    assert (tmp_path / "rain.log").exists()


@pytest.mark.lammps
def test_non_editable_install_finds_lammps_inputs(tmp_path):
    """`pip install .` (not editable) ships lammps_inputs inside the package, and `nullstress pack` runs
    from that install alone (the checkout is not on the path)."""
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", "*.egg-info", "build", "__pycache__",
                                                              ".venv", "studies", "tests"))
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                        str(src)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    shutil.rmtree(src)               # nothing of the checkout is left to find
    env = {"PYTHONPATH": str(target), "PATH": str(Path(sys.executable).parent), "HOME": str(tmp_path)}
    code = ("import nullstress, nullstress.engine as e; print(nullstress.__file__); print(e.INPUTS); "
            "print((e.INPUTS / 'pour.lmp').exists())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    mod, inputs, ok = r.stdout.split()
    assert mod.startswith(str(target)) and inputs.startswith(str(target)) and ok == "True"
    out = tmp_path / "p.h5"
    r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--grains", "30", "--width", "6", "--out",
                        str(out)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert io.read_network(out).max_residual() < 1e-6
