"""import-lammps: dumps written by LAMMPS itself (`nullstress pack --dump`, or pour.lmp run by hand) read back
into the same network; geometric contacts without a contact dump; clear errors on foreign files."""
import json
import subprocess

import numpy as np
import pytest

from nullstress import FormatError, InputError, engine, io
from nullstress.cli import main


@pytest.fixture(scope="module")
def dumped(tmp_path_factory):
    d = tmp_path_factory.mktemp("dumps")
    f = d / "pack.h5"
    assert main(["pack", "--grains", "80", "--width", "9", "--seed", "3", "--friction", "0.4", "--dump",
                 "--out", str(f)]) == 0
    return d, f


@pytest.mark.lammps
def test_round_trip_through_lammps_dumps(dumped, capsys):
    d, f = dumped
    for k in ("atoms", "contacts", "walls"):
        assert (d / f"pack.{k}.dump").exists()
    out = d / "imported.h5"
    assert main(["import-lammps", "--dump", str(d / "pack.atoms.dump"), "--contacts", str(d / "pack.contacts.dump"),
                 "--walls", str(d / "pack.walls.dump"), "--json", "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    a, b = io.read_network(f), io.read_network(out)
    assert s["contacts"] == a.n_contacts and s["wall_contacts"] == a.n_walls
    assert np.array_equal(a.ids, b.ids) and np.array_equal(a.pairs, b.pairs)
    assert np.array_equal(a.wall_grains, b.wall_grains) and a.wall_names == b.wall_names
    # %.17g dumps: the same doubles
    for name in ("positions", "radii", "masses", "body_forces", "normals", "branch_vectors", "normal_forces",
                 "tangential_forces", "wall_normals", "wall_normal_forces", "wall_tangential_forces"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=1e-13, atol=1e-13), name
    assert b.max_residual() < 1e-6


@pytest.mark.lammps
def test_geometric_contacts_without_a_contact_dump(dumped, tmp_path):
    d, f = dumped
    net = io.read_lammps_dumps(d / "pack.atoms.dump")
    a = io.read_network(f)
    # every force-bearing contact overlaps; a static pack has no overlapping pair without force
    assert {tuple(p) for p in a.pairs} == {tuple(p) for p in net.pairs}
    assert np.all(net.normal_forces == 0) and net.n_walls == 0


@pytest.mark.lammps
def test_hand_run_of_pour_lmp_imports(tmp_path):
    """`lmp -in lammps_inputs/pour.lmp` by hand (periodic sides) gives dumps that import into a static
    network, and the geometric contacts across the periodic boundary are the force-bearing ones."""
    prefix = tmp_path / "hand"
    cmd = [str(engine.lmp_path()), "-in", str(engine.INPUTS / "pour.lmp"), "-var", "inputs", str(engine.INPUTS),
           "-var", "grains", "50", "-var", "width", "8", "-var", "periodic", "1", "-var", "write_dumps", "1", "-var", "dumps", str(prefix),
           "-log", str(tmp_path / "log.lammps"), "-screen", "none"]
    subprocess.run(cmd, check=True, timeout=300)
    net = io.read_lammps_dumps(f"{prefix}.atoms.dump", f"{prefix}.contacts.dump", f"{prefix}.walls.dump")
    assert net.n_grains == 50 and net.max_residual() < 1e-6
    assert set(net.wall_names) == {"floor"} and net.periodic.tolist() == [True, False]
    across = np.abs(net.positions[net.pairs[:, 1], 0] - net.positions[net.pairs[:, 0], 0]) > 4
    assert across.any()  # some contacts wrap around the periodic boundary
    geo = io.read_lammps_dumps(f"{prefix}.atoms.dump")
    assert np.array_equal(geo.pairs, net.pairs)
    # the same script driven from Python (nullstress pack) gives the same pack
    from nullstress.packing.pour import pour
    py = pour(dim=2, grains=50, width=8, sides="periodic", seed=1)
    assert py.metadata["lammps_steps"] == net.metadata["lammps_step"]
    assert np.array_equal(py.pairs, net.pairs)
    assert np.allclose(py.positions, net.positions, rtol=0, atol=1e-12)


def test_bad_dumps(tmp_path, capsys):
    bad = tmp_path / "bad.dump"
    bad.write_text("ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n1\nITEM: BOX BOUNDS ff ff pp\n0 1\n0 1\n0 1\n"
                   "ITEM: ATOMS id type x y z\n1 1 0.5 0.5 0\n")
    with pytest.raises(FormatError, match="radius"):
        io.read_lammps_dumps(bad)
    with pytest.raises(InputError, match="does not exist"):
        io.read_lammps_dumps(tmp_path / "nope.dump")
    assert main(["import-lammps", "--dump", str(bad), "--out", str(tmp_path / "x.h5")]) == 2
    assert "radius" in capsys.readouterr().err and not (tmp_path / "x.h5").exists()


@pytest.mark.lammps
def test_write_lammps_dumps_round_trip(dumped, tmp_path):
    """A network written as LAMMPS dumps by nullstress reads back to the same numbers (17 digits)."""
    _, f = dumped
    a = io.read_network(f)
    paths = io.write_lammps_dumps(tmp_path / "w", a, timestep=7)
    b = io.read_lammps_dumps(*paths)
    assert np.array_equal(a.pairs, b.pairs) and np.array_equal(a.wall_grains, b.wall_grains)
    for name in ("positions", "radii", "masses", "normals", "normal_forces", "tangential_forces",
                 "wall_normals", "wall_normal_forces", "wall_tangential_forces"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-14), name
    with pytest.raises(InputError, match="--overwrite"):
        io.write_lammps_dumps(tmp_path / "w", a)
