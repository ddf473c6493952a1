"""Invariants of ContactNetwork and the HDF5 round trip."""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

import nullstress as ns
from nullstress import io

from helpers import netcheck_path


def pocket(theta_deg=30.0):
    """A disk of radius 1 resting on two fixed disks, contact normals at theta from the vertical."""
    th = np.deg2rad(theta_deg)
    x = np.array([[-2 * np.sin(th), 0], [2 * np.sin(th), 0], [0, 2 * np.cos(th)]])
    net = ns.ContactNetwork.from_arrays(x, [1, 1, 1], fixed=[True, True, False], pairs=[[2, 0], [1, 2]],
                                        gravity=1.0, metadata={"protocol": "pocket", "seed": 3})
    W = net.masses[2]
    return net.with_forces([W / (2 * np.cos(th))] * 2, []), th


def random_net(rng, M=40, d=2):
    x = rng.uniform(0, 10, (M, d))
    r = rng.uniform(0.4, 0.6, M)
    pairs = np.array([(i, j) for i in range(M) for j in range(i + 1, M)
                      if np.linalg.norm(x[i] - x[j]) < r[i] + r[j]]).reshape(-1, 2)
    fn = rng.uniform(0, 1, len(pairs))
    wg = np.arange(0, M, 7)
    wn = np.zeros((len(wg), d)); wn[:, -1] = -1
    return ns.ContactNetwork.from_arrays(x, r, pairs=pairs, normal_forces=fn, wall_grains=wg, wall_normals=wn,
                                         wall_normal_forces=rng.uniform(0, 1, len(wg)), wall_names=["floor"],
                                         gravity=1.0, metadata={"seed": 1, "mu": 0.0, "note": {"a": [1, 2]}})


def test_pocket_disk_balance():
    for theta in (10.0, 30.0, 45.0):
        net, th = pocket(theta)
        assert net.max_residual() < 1e-14
        assert net.counts()["excess_total"] == 0   # one free disk, two boundary contacts: isostatic
    # a wrong force breaks balance visibly
    bad = net.with_forces(net.normal_forces * 1.01, [])
    assert bad.max_residual() > 1e-3


def test_arrays_read_only_and_pairs_ordered(rng):
    net = random_net(rng)
    assert np.all(net.pairs[:, 0] < net.pairs[:, 1])
    with pytest.raises(ValueError):
        net.positions[0, 0] = 1.0
    assert np.allclose(np.linalg.norm(net.normals, axis=1), 1)


def test_shape_errors_name_the_field():
    with pytest.raises(ns.InputError, match=r"radii.shape=\(2,\); expected shape = \(3,\)"):
        ns.ContactNetwork.from_arrays(np.zeros((3, 2)), [1, 1])
    with pytest.raises(ns.InputError, match="radii must all be > 0"):
        ns.ContactNetwork.from_arrays(np.zeros((2, 2)), [1, -1])


def test_relabelling_changes_nothing_physical(rng):
    net = random_net(rng)
    perm = rng.permutation(net.n_grains)
    p = net.permuted(perm)
    assert p.counts() == net.counts()
    np.testing.assert_allclose(np.sort(p.residuals()), np.sort(net.residuals()), rtol=1e-12)
    np.testing.assert_allclose(p.net_forces(), net.net_forces()[perm], atol=1e-12)


def test_filter_keeps_internal_contacts(rng):
    net = random_net(rng)
    mask = net.positions[:, 0] < 5
    sub = net.filter(mask)
    assert sub.n_grains == mask.sum()
    keep = mask[net.pairs[:, 0]] & mask[net.pairs[:, 1]]
    assert sub.n_contacts == keep.sum()
    np.testing.assert_allclose(np.sort(sub.normal_forces), np.sort(net.normal_forces[keep]))


def test_roundtrip_exact(tmp_path, rng):
    net = random_net(rng)
    path = io.write_network(tmp_path / "n.h5", net)
    back = io.read_network(path)
    for k in io._GRAIN_FIELDS.values():
        assert np.array_equal(getattr(back, k), getattr(net, k)), k
    for k in list(io._CONTACT_FIELDS.values()) + list(io._WALL_FIELDS.values()):
        assert np.array_equal(getattr(back, k), getattr(net, k)), k
    assert back.wall_names == net.wall_names
    assert back.metadata == net.metadata
    with h5py.File(path) as f:
        assert f.attrs["format"] == "nullstress.network" and f.attrs["version"] == 1 and f.attrs["units"] == "lj"


def test_write_refuses_existing_and_missing_folder(tmp_path, rng):
    net = random_net(rng)
    p = io.write_network(tmp_path / "n.h5", net)
    before = p.read_bytes()
    with pytest.raises(ns.InputError, match="--overwrite"):
        io.write_network(p, net)
    assert p.read_bytes() == before
    with pytest.raises(ns.InputError, match="does not exist"):
        io.write_network(tmp_path / "nope" / "n.h5", net)
    assert not list(tmp_path.glob(".*part"))


def test_read_rejects_foreign_and_broken(tmp_path, rng):
    foreign = tmp_path / "f.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    with pytest.raises(ns.FormatError, match="format"):
        io.read_network(foreign)
    txt = tmp_path / "t.h5"
    txt.write_text("hello")
    with pytest.raises(ns.FormatError, match="not an HDF5"):
        io.read_network(txt)
    p = io.write_network(tmp_path / "n.h5", random_net(rng))
    with h5py.File(p, "a") as f:
        del f["contacts/normal_force"]
    with pytest.raises(ns.FormatError, match="/contacts/normal_force"):
        io.read_network(p)


def test_netcheck_agrees(tmp_path):
    net, th = pocket(25.0)
    p = io.write_network(tmp_path / "pocket.h5", net)
    out = json.loads(subprocess.run([sys.executable, str(netcheck_path()), str(p), "--solve"], check=True,
                                    capture_output=True, text=True).stdout)
    assert out["max_residual_mg"] < 1e-12
    assert out["excess_total"] == 0
    assert out["indep_vs_file_forces_rel"] < 1e-12


def test_info_cli(tmp_path):
    net, _ = pocket()
    p = io.write_network(tmp_path / "pocket.h5", net)
    r = subprocess.run([sys.executable, "-m", "nullstress", "info", str(p), "--json"], capture_output=True,
                       text=True, check=True)
    s = json.loads(r.stdout)
    assert s["grains"] == 1 and s["wall_contacts"] == 2 and s["max_residual_mg"] < 1e-12
    bad = tmp_path / "bad.h5"
    bad.write_text("x")
    r = subprocess.run([sys.executable, "-m", "nullstress", "info", str(bad)], capture_output=True, text=True)
    assert r.returncode != 0 and "not an HDF5" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_without_rattlers_is_repeated_and_keeps_row_map():
    # a chain resting on a fixed grain: 0 (fixed) - 1 - 2 - 3; grain 3 has one contact, so once it goes, 2 has
    # one too, and so on: all free grains are rattlers at min_contacts = 2
    x = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0], [0.0, 3.0], [5.0, 0.5]])
    net = ns.ContactNetwork.from_arrays(x, [0.5] * 5, fixed=[True, False, False, False, False],
                                        pairs=[[0, 1], [1, 2], [2, 3]], wall_grains=[4, 4],
                                        wall_normals=[[0, -1], [1, 0]], gravity=1.0)
    kept_net, kept = net.without_rattlers(2)
    assert kept.tolist() == [0, 4]                      # grain 4 has two wall contacts and stays
    np.testing.assert_array_equal(kept_net.positions, net.positions[kept])
    assert kept_net.n_contacts == 0 and kept_net.n_walls == 2
    assert net.without_rattlers(3)[1].tolist() == [0]   # d + 1 = 3 contacts drops grain 4 too
