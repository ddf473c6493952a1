"""Every kind of network file the package writes passes the independent checker shared/tools/netcheck.py."""
import json
import subprocess
import sys

import numpy as np
import pytest

from helpers import netcheck_path
from nullstress import io
from nullstress.packing import lattices


def check(path, *extra):
    out = subprocess.run([sys.executable, str(netcheck_path()), str(path), "--solve", *extra], check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def cli(*args):
    r = subprocess.run([sys.executable, "-m", "nullstress", *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r


@pytest.mark.parametrize("build", [lambda: lattices.triangular_lattice(8, 6), lambda: lattices.pocket_disk(0.4),
                                   lambda: lattices.square_lattice(5, 4, sides="left")])
def test_lattice_files_and_their_solution(tmp_path, build):
    net, sup = build()
    src = io.write_network(tmp_path / "lat.h5", net, support=sup)
    cli("solve", src, "--support", "sequential", "--out", tmp_path / "solved.h5")
    r = check(tmp_path / "solved.h5")
    assert r["indep_solve_residual_mg"] < 1e-10
    # an isostatic lattice has one force state: the independent solve must be the package's to round-off
    if r["contacts"]:
        assert r["indep_vs_solution_rel"] < 1e-9
    else:  # only boundary contacts (pocket disk): each carries W / (2 cos theta)
        sol = io.read_solution(tmp_path / "solved.h5")
        f = np.concatenate([sol["normal_force"], sol["wall_normal_force"]])
        W = net.mean_weight
        np.testing.assert_allclose(f, W / (2 * np.cos(0.4)), rtol=1e-12)


@pytest.mark.lammps
def test_lammps_pack_solution_and_dump_import(tmp_path):
    pack = tmp_path / "pack.h5"
    cli("pack", "--grains", 120, "--width", 10, "--stiffness", 1e5, "--dump", "--out", pack)
    r = check(pack)
    assert r["max_residual_mg"] < 1e-5 and r["min_normal_force"] > 0
    cli("solve", pack, "--out", tmp_path / "solved.h5")
    r = check(tmp_path / "solved.h5")
    assert r["indep_solve_residual_mg"] < 1e-8
    stem = tmp_path / "pack"
    cli("import-lammps", "--dump", f"{stem}.atoms.dump", "--contacts", f"{stem}.contacts.dump",
        "--walls", f"{stem}.walls.dump", "--out", tmp_path / "imported.h5")
    r2 = check(tmp_path / "imported.h5")
    assert r2["max_residual_mg"] < 1e-5 and r2["contacts"] == check(pack)["contacts"]
    a, b = io.read_network(pack), io.read_network(tmp_path / "imported.h5")
    np.testing.assert_allclose(np.sort(a.normal_forces), np.sort(b.normal_forces), rtol=1e-6)
