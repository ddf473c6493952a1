"""Lattice builders: exact geometry, valid sequential support graphs, exact closed-form forces."""
import numpy as np
import pytest

from nullstress import InputError
from nullstress.network import SupportKind
from nullstress.packing import lattices as L

BUILDERS = {
    "pocket": lambda: L.pocket_disk(0.4),
    "pocket_narrow": lambda: L.pocket_disk(0.2),
    "square": lambda: L.square_lattice(4, 3),
    "square_left": lambda: L.square_lattice(4, 3, "left"),
    "sheared": lambda: L.sheared_square_lattice(4, 3, -0.3),
    "buckled": lambda: L.buckled_square_lattice(2, 2, 0.2),
    "triangular": lambda: L.triangular_lattice(5, 4),
    "triangular40": lambda: L.triangular_lattice(5, 4, np.radians(40)),
    "hexagonal": lambda: L.hexagonal_lattice(5, 4),
}


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_geometry_exact_and_support_sequential(name):
    net, sup = BUILDERS[name]()
    # every listed contact touches exactly
    assert np.abs(net.overlaps).max() < 1e-12
    free = np.nonzero(~net.fixed)[0]
    # every free grain has d supporters that are its own contacts, all earlier in the order
    assert np.all(sup.kind[free] != SupportKind.NONE)
    s = sup.supporters(net)
    for r in free:
        for k in range(net.dim):
            if sup.kind[r, k] == SupportKind.CONTACT:
                assert r in net.pairs[sup.index[r, k]]
                q = s[r, k]
                assert net.fixed[q] or sup.order[q] < sup.order[r]
            else:
                assert net.wall_grains[sup.index[r, k]] == r
    # gravity on free grains only, unit diameter
    assert np.allclose(net.body_forces[free, -1], -np.pi / 4)
    assert net.mean_diameter == pytest.approx(1.0)


def test_pocket_closed_form_balances():
    for th in (0.1, 0.5, 1.2):
        net, _ = L.pocket_disk(th)
        f, fw = L.pocket_disk_forces(net)
        assert f == pytest.approx(np.full(2, (np.pi / 4) / (2 * np.cos(th))))
        assert net.with_forces(f, fw).max_residual() < 1e-14


def test_square_closed_form_is_balanced_and_vertical():
    net, _ = L.square_lattice(3, 5)
    f, fw = L.square_lattice_forces(net)
    assert net.with_forces(f, fw).max_residual() < 1e-14
    # the contact under the bottom grain of a column carries the whole column (floor wall)
    assert fw[:3] == pytest.approx(5 * np.pi / 4)


def test_triangular_closed_form_linear_in_depth():
    for ang in (np.pi / 6, 0.8):
        net, _ = L.triangular_lattice(4, 6, ang)
        f, fw = L.triangular_lattice_forces(net)
        assert net.with_forces(f, fw).max_residual() < 1e-13
        # contacts under the top layer carry w / (2 cos), under the bottom layer 6 times that
        assert f.max() / f.min() == pytest.approx(6.0)


def test_counts_of_lattices():
    net, _ = L.hexagonal_lattice(5, 4)
    c = net.counts()
    assert c["excess_total"] == 5 * 4            # one side contact per grain
    net, _ = L.square_lattice(4, 3, "left")
    assert net.counts()["excess_total"] == 0
    net, _ = L.buckled_square_lattice(2, 3, 0.2)
    assert net.counts()["excess_total"] == 0    # every grain on exactly two supporters
    net, _ = L.square_lattice(4, 3, "both")
    assert net.counts()["excess_total"] == 3    # one per row: the chain between the two side walls


def test_bad_parameters_raise():
    with pytest.raises(InputError, match="theta"):
        L.pocket_disk(2.0)
    with pytest.raises(InputError, match="shear"):
        L.sheared_square_lattice(3, 3, 0.6)
    with pytest.raises(InputError, match="angle"):
        L.triangular_lattice(4, 3, 0.3)
    with pytest.raises(InputError, match="buckle"):
        L.buckled_square_lattice(2, 2, 0.3)
    with pytest.raises(InputError, match="nx"):
        L.square_lattice(0, 3)


def test_buckled_lattice_bottom_row_alternates_wide_and_narrow():
    net, _ = L.buckled_square_lattice(3, 2, 0.15)
    fl = np.nonzero(net.fixed)[0]
    x = np.sort(net.positions[fl, 0])
    gaps = np.diff(np.r_[x, x[0] + net.box_hi[0] - net.box_lo[0]])
    assert np.allclose(gaps[::2], 2 * np.sin(np.pi / 4 + 0.15)) or np.allclose(gaps[::2], 2 * np.sin(np.pi / 4 - 0.15))
    assert not np.isclose(gaps[0], gaps[1])
    assert np.allclose(net.positions[fl, 1], net.positions[fl[0], 1])   # a flat row
