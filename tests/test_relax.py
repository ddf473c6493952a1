"""LAMMPS relaxation of given packs: a geometric sequential pack, and a pack that is already static."""
import json
import subprocess
import sys

import numpy as np
import pytest

from nullstress import InputError, io
from nullstress.cli import main
from nullstress.packing.relax import contact_changes, relax

from helpers import netcheck_path


@pytest.fixture(scope="module")
def seq():
    from nullstress.packing.sequential import sequential
    return sequential(2, 40, 8.0, seed=3)


@pytest.fixture(scope="module")
def relaxed(seq):
    net, sup = seq
    return relax(net, recorded=sup)


@pytest.mark.lammps
def test_relaxed_sequential_pack_is_static_with_the_same_grains(seq, relaxed):
    net, _ = seq
    after = relaxed.network
    assert np.array_equal(np.sort(after.ids), np.sort(net.ids))
    assert after.n_free == net.n_free and after.fixed.sum() == net.fixed.sum()
    assert np.allclose(np.sort(after.radii), np.sort(net.radii), rtol=1e-15, atol=0)
    assert after.max_residual() < 1e-6
    assert np.all(after.normal_forces > 0) and np.all(after.wall_normal_forces > 0)
    # the floor grains are frozen: they do not move at all
    assert np.all(relaxed.displacement[after.fixed] == 0)
    # the largest move, found here by matching grains on their LAMMPS ids (minimum image across periodic sides)
    start = dict(zip(net.ids.tolist(), net.positions))
    u = np.array([p - start[i] for i, p in zip(after.ids.tolist(), after.positions)])
    L, per = after.box_hi - after.box_lo, np.asarray(after.periodic, bool)
    u[:, per] -= L[per] * np.round(u[:, per] / L[per])
    assert relaxed.report["max_displacement_d"] == pytest.approx(
        np.linalg.norm(u[~after.fixed], axis=1).max() / net.mean_diameter, rel=1e-12)


@pytest.mark.lammps
def test_broken_and_made_counts_are_consistent(relaxed):
    r = relaxed.report
    assert r["made"] - r["broken"] == r["contacts_after"] - r["contacts_before"]
    assert r["kept"] + r["broken"] == r["contacts_before"] and r["kept"] + r["made"] == r["contacts_after"]
    assert r["wall_made"] - r["wall_broken"] == r["wall_contacts_after"] - r["wall_contacts_before"]
    assert len(relaxed.broken_pairs) == r["broken"] and len(relaxed.made_pairs) == r["made"]
    # the geometric pack was exactly isostatic and sequential: its recorded supporters are its lowest ones
    assert r["excess_before"] == 0 and r["loops_before"] == 0
    assert r["recorded_vs_lowest_before"] == 1.0


def test_contact_changes_of_a_network_with_itself_and_with_a_subset(seq):
    net, _ = seq
    c = contact_changes(net, net)
    assert c["broken"] == c["made"] == 0 and c["kept"] == c["before"]
    drop = np.zeros(net.n_contacts, bool)
    drop[::3] = True
    drop &= ~(net.fixed[net.pairs[:, 0]] & net.fixed[net.pairs[:, 1]])
    sub = net.filter_contacts(~drop)
    c = contact_changes(net, sub)
    assert c["broken"] == drop.sum() and c["made"] == 0
    # relabelling rows does not change what is matched (matching is by atom id)
    perm = np.random.default_rng(1).permutation(net.n_grains)
    c = contact_changes(net, sub.permuted(perm))
    assert c["broken"] == drop.sum() and c["made"] == 0


@pytest.mark.lammps
def test_relaxing_a_static_pack_changes_nothing():
    from nullstress.packing.rain import rain
    pack = rain(dim=2, grains=30, width=8.0, batch=10, seed=5)
    r = relax(pack)
    assert r.report["broken"] == 0 and r.report["made"] == 0
    assert r.report["wall_broken"] == 0 and r.report["wall_made"] == 0
    # already balanced under the same law: it stays put (overlaps ~ 1/kappa, far below a diameter)
    assert r.report["max_displacement_d"] < 1e-4
    assert r.report["support_changed"] == 0


@pytest.mark.lammps
def test_relax_cli_writes_a_checked_file(seq, tmp_path):
    net, sup = seq
    src = tmp_path / "seq.h5"
    io.write_network(src, net, support=sup)
    out = tmp_path / "rel.h5"
    assert main([ "relax", str(src), "--friction", "0", "--stiffness", "1e4", "--json", "--out", str(out)]) == 0
    back = io.read_network(out)
    assert back.metadata["protocol"] == "relax" and back.metadata["source_protocol"] == "sequential"
    g = io.read_group(out, "relax")
    assert g["attrs"]["made"] - g["attrs"]["broken"] == g["attrs"]["contacts_after"] - g["attrs"]["contacts_before"]
    assert io.read_support(out).rule == "lowest"
    chk = json.loads(subprocess.run([sys.executable, str(netcheck_path()), str(out), "--solve"], capture_output=True,
                                    text=True, check=True).stdout)
    assert chk["max_residual_mg"] < 1e-6 and chk["min_normal_force"] > 0


def test_relax_bad_input_writes_nothing(seq, tmp_path, capsys):
    net, sup = seq
    src = tmp_path / "seq.h5"
    io.write_network(src, net, support=sup)
    out = tmp_path / "rel.h5"
    assert main(["relax", str(src), "--stiffness", "-1", "--out", str(out)]) == 2
    assert "kappa" in capsys.readouterr().err and not out.exists()
    assert main(["relax", str(tmp_path / "missing.h5"), "--out", str(out)]) == 2
    assert not out.exists()
    with pytest.raises(InputError):
        relax(net, friction=-0.1)
