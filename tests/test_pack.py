"""LAMMPS packs under gravity: static by measurement, counting (paper §2), reproducibility, bad input, MPI.

Small packs (100-150 grains). The residual is recomputed from the written FILE, and the file is checked by
the independent /work/shared/tools/netcheck.py.
"""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from nullstress import InputError, SettleError, io
from nullstress.cli import main
from nullstress.packing.pour import PourParams, parse_radii, pour

from helpers import netcheck_path
FTOL = 1e-6


def netcheck(path):
    out = subprocess.run([sys.executable, str(netcheck_path()), str(path), "--solve"], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


CASES = {  # (dim, mu): pack parameters; the 3D frictionless one has periodic sides (ghost rows!)
    (2, 0.0): dict(grains=150, width=12),
    (2, 0.5): dict(grains=150, width=12),
    (3, 0.0): dict(grains=120, width=5, sides="periodic"),
    (3, 0.5): dict(grains=120, width=5),
}


@pytest.fixture(scope="module")
def packs(tmp_path_factory):
    d = tmp_path_factory.mktemp("packs")
    out = {}
    for (dim, mu), kw in CASES.items():
        f = d / f"pack{dim}d_mu{mu}.h5"
        io.write_network(f, pour(dim=dim, friction=mu, seed=2, **kw))
        out[dim, mu] = f
    return out


@pytest.mark.lammps
@pytest.mark.parametrize("dim,mu", list(CASES))
def test_pack_is_static_from_the_file(packs, dim, mu):
    f = packs[dim, mu]
    net = io.read_network(f)
    assert net.dim == dim and net.n_grains == CASES[dim, mu]["grains"]
    assert len(np.unique(net.ids)) == net.n_grains  # no ghost duplicates
    assert net.max_residual() < FTOL
    chk = netcheck(f)
    assert chk["max_residual_mg"] < FTOL and chk["normal_unit_err"] < 1e-12 and chk["min_normal_force"] > 0
    if mu == 0:
        assert np.all(net.tangential_forces == 0) and chk["max_tangential_over_normal"] == 0
    else:
        assert 0 < chk["max_tangential_over_normal"] <= mu * (1 + 1e-9)  # Coulomb
    md = net.metadata
    for k in ("protocol", "dim", "grains", "friction", "stiffness", "k_n", "k_t", "gravity", "density", "dt",
              "seed", "radii", "sides", "width", "lammps_steps", "wall_time_s", "lammps_version"):
        assert k in md, k
    # kappa = k_n d / (m g) with d, m of a mean grain (density 1, g 1, mean diameter 1)
    m = np.pi / 4 if dim == 2 else np.pi / 6
    assert np.isclose(md["k_n"], md["stiffness"] * m * md["gravity"] / 1.0)
    assert md["friction"] == mu and md["dim"] == dim and md["seed"] == 2
    # radii uniform within +-20% of the mean diameter
    assert 0.4 <= net.radii.min() and net.radii.max() <= 0.6


@pytest.mark.lammps
@pytest.mark.parametrize("dim", [2, 3])
def test_frictional_packs_are_hypostatic(packs, dim):
    """With friction, Z is clearly below the isostatic 2d of frictionless grains (paper §6.2).

    The lower bound is derived: a rigid frictional pack without soft modes needs at least as many force
    unknowns (d per contact: one normal, d - 1 tangential) as balance equations (d forces and d(d-1)/2
    torques per grain), so N_c + N_w >= M (d + 1) / 2 and the frictionless-count excess
    (N_c + N_w - d M) / M >= -(d - 1) / 2. The upper windows are measured: the contact_statistics study
    (quick, kappa = 1e4, mu = 0.5) gives excess -0.247 (2D, two 300-grain packs) and -0.547 (3D), and
    bulk Z 3.56 +- 0.04 and 4.64 +- 0.15, against the windows -0.2 and 2d - 0.5.
    """
    c = io.read_network(packs[dim, 0.5]).counts()
    assert c["Z_with_walls"] < 2 * dim - 0.5
    assert -(dim - 1) / 2 <= c["excess_per_grain"] < -0.2


@pytest.mark.lammps
def test_frictionless_excess_is_small_and_shrinks_with_kappa():
    """Paper §2: rigid frictionless grains are isostatic, N_c + N_w = d M; soft ones have extra contacts
    from overlaps, fewer as kappa grows."""
    ex = []
    for kappa in (1e3, 1e4):
        net = pour(dim=2, grains=150, width=12, seed=3, stiffness=kappa)
        assert net.max_residual() < FTOL
        ex.append(net.counts()["excess_per_grain"])
    assert 0 <= ex[1] < ex[0]
    assert ex[1] < 0.05


@pytest.mark.lammps
def test_same_seed_same_file(tmp_path):
    files = []
    for k in range(2):
        f = tmp_path / f"r{k}.h5"
        assert main(["pack", "--grains", "60", "--width", "8", "--seed", "11", "--friction", "0.3", "--out", str(f)]) == 0
        files.append(f)
    other = tmp_path / "other.h5"
    assert main(["pack", "--grains", "60", "--width", "8", "--seed", "12", "--friction", "0.3", "--out", str(other)]) == 0

    def contents(path):
        out = {}
        with h5py.File(path) as h:
            h.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
            for name in ("metadata",):
                for k, v in h[name].attrs.items():
                    if k not in ("wall_time_s", "python_time_s"):  # timings are the only thing allowed to differ
                        out[f"{name}@{k}"] = v
        return out
    a, b, c = (contents(f) for f in (*files, other))
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["grains/position"], c["grains/position"])


@pytest.mark.lammps
def test_radii_options():
    assert parse_radii("uniform:0.2") == (0.8, 1.2, 0)
    lo, hi, bi = parse_radii("bidisperse:1.4")
    assert bi == 1 and np.isclose(hi / lo, 1.4) and np.isclose((lo + hi) / 2, 1.0)
    assert parse_radii("mono") == (1.0, 1.0, 0)
    net = pour(dim=2, grains=60, width=8, seed=4, radii="bidisperse:1.4")
    assert set(np.round(2 * net.radii, 12)) == {round(lo, 12), round(hi, 12)}
    assert net.max_residual() < FTOL


BAD = [
    (["--dim", "4"], "expected 2 (disks) or 3"),
    (["--grains", "0"], ">= 1"),
    (["--friction", "-0.1"], "mu >= 0"),
    (["--radii", "uniform:1.5"], "radii stay > 0"),
    (["--radii", "bidisperse:0.5"], "ratio must be >= 1"),
    (["--radii", "lognormal"], "expected uniform:W"),
    (["--width", "1.1"], "narrower than the largest grain"),
    (["--stiffness", "0"], "kappa"),
]


@pytest.mark.parametrize("args,msg", BAD)
def test_bad_input_one_line_error_no_file(tmp_path, capsys, args, msg):
    out = tmp_path / "x.h5"
    assert main(["pack", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and err.startswith("nullstress pack: error:")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_bad_output_paths(tmp_path, capsys):
    assert main(["pack", "--out", str(tmp_path / "missing" / "x.h5")]) == 2
    assert "does not exist" in capsys.readouterr().err
    f = tmp_path / "exists.h5"
    f.write_bytes(b"keep")
    assert main(["pack", "--out", str(f)]) == 2
    assert "--overwrite" in capsys.readouterr().err and f.read_bytes() == b"keep"
    with pytest.raises(InputError):
        PourParams(grains=-3).validated()


@pytest.mark.lammps
def test_out_of_budget_says_how_far_it_got(tmp_path, capsys):
    with pytest.raises(SettleError, match=r"not static after \d+ steps .*phase .*max \|net force\|"):
        pour(dim=2, grains=40, width=8, max_steps=3000)
    assert main(["pack", "--grains", "40", "--width", "8", "--max-steps", "3000", "--out", str(tmp_path / "x.h5")]) == 2
    assert "not static" in capsys.readouterr().err and not (tmp_path / "x.h5").exists()


@pytest.mark.mpi
@pytest.mark.lammps
def test_two_mpi_ranks_make_a_static_pack(tmp_path, capsys):
    f = tmp_path / "mpi.h5"
    assert main(["pack", "--np", "2", "--grains", "60", "--width", "8", "--seed", "7", "--friction", "0.5",
                 "--json", "--out", str(f)]) == 0
    s = json.loads(capsys.readouterr().out)
    net = io.read_network(f)
    assert net.metadata["nprocs"] == 2 and s["grains"] == 60
    assert net.max_residual() < FTOL and netcheck(f)["max_residual_mg"] < FTOL
    log = (tmp_path / "mpi.log").read_text()
    assert "2 by 1 by 1 MPI processor grid" in log or "1 by 2 by 1 MPI processor grid" in log
