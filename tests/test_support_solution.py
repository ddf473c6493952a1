"""One result type for the solvers on a support graph, with a status that says what the forces are."""
import numpy as np
import pytest

from nullstress import isostatic as I
from nullstress.packing import sequential as seq


@pytest.fixture(scope="module")
def generic():
    return seq.sequential(2, 300, 15, seed=4, sides="walls")


@pytest.fixture(scope="module")
def crystal():
    """Equal disks on a lattice floor: a triangular crystal whose side neighbours touch without supporting
    (degenerate contacts), so the pack has more contact columns than its support graph uses."""
    return seq.sequential(2, 200, 10, radii="mono", seed=1, sides="walls", floor="lattice")


def test_generic_sequential_pack_is_isostatic_for_every_solver(generic):
    net, sup = generic
    assert net.counts()["excess_total"] == 0          # Maxwell count: N = d M exactly
    p = I.propagate(net, sup)
    q = I.support_solve(net, sup)
    for r in (p, q):
        assert r.status == "isostatic" and r.redundant == 0
        assert r.to_tree("sequential")["attrs"]["status"] == "isostatic"
        assert r.residual_mg < 1e-9
    assert np.abs(p.normal_forces - q.normal_forces).max() < 1e-9 * np.abs(p.normal_forces).max()


def test_redundant_contacts_make_a_support_subsystem(crystal):
    """The crystal's contacts outside the support graph are exactly its Maxwell excess ``N - d M``; the
    forces found on the supports are then those of a sub-pack, and no solver may call them "isostatic"."""
    net, sup = crystal
    excess = net.counts()["excess_total"]
    assert excess > 0
    p = I.propagate(net, sup)
    assert p.status == "support-subsystem" and p.redundant == excess
    B = I.LowestBasis(net)
    r = B.solve()
    assert r.status == "support-subsystem" and r.redundant == excess
    attrs = r.to_tree("lowest-exclusive")["attrs"]
    assert attrs["status"] == "support-subsystem" and attrs["redundant_contacts"] == excess
    assert r.residual_mg < 1e-9 and p.residual_mg < 1e-9
    assert set(I.STATUS) >= {p.status, r.status, I.solve_forces(net).status}
