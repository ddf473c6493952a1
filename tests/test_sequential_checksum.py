"""Bit-identity of random sequential deposition across refactors of its compiled loop.

The checksums were computed from the deposition code as it stood before the loop was split into kernels
with a geometry record (commit d61a094); any change of the deposited positions, radii, contacts, normals
or support records, down to the last bit, changes them. They are a regression reference, not physics:
the physics of the deposition is tested in ``test_sequential.py``.
"""
import hashlib

import numpy as np
import pytest

from nullstress.packing.sequential import sequential

CASES = {
    (2, 400, 20.0, "uniform:0.2", 3, "walls", "rough"):
        "020f66215be35909b6314a80ce699726d23b81880af7e220474bc8b2ab450c1b",
    (2, 400, 20.0, "bidisperse:1.4", 5, "periodic", "rough"):
        "e0e56eee98f5d70a847cf8b497290b30d797a06ce89e85375edcb2b22bb4d3db",
    (2, 200, 10.0, "mono", 1, "walls", "lattice"):
        "07718f37980a21b6390c2f7e8b94969430fdbfc1dea09f7fa0a8403ac42435dd",
    (3, 300, 6.0, "uniform:0.2", 2, "periodic", "rough"):
        "fe0f48f888d49b644b614fc42c867ac13b0750664c1e39214d838becba144998",
    (3, 300, 6.0, "uniform:0.1", 4, "walls", "rough"):
        "9df8ad0518b309061d87b40e8997cda9170839e31b453ded9dc1a0f0acecdb5d",
    (3, 200, 5.0, "mono", 0, "walls", "lattice"):
        "051a61b5cca5e1d07ac94b1e67632829620e1d7322683fe5fec60c9ba85522be",
}


def _digest(net, sup):
    h = hashlib.sha256()
    for a in (net.positions, net.radii, net.pairs, net.normals, net.branch_vectors, net.wall_grains,
              net.wall_normals, sup.order, sup.kind, sup.index):
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("case", list(CASES), ids=lambda c: f"{c[0]}d-{c[3]}-{c[5]}-{c[6]}")
def test_pack_is_bit_identical_to_the_reference(case):
    dim, n, w, radii, seed, sides, floor = case
    net, sup = sequential(dim, n, w, radii=radii, seed=seed, sides=sides, floor=floor)
    assert _digest(net, sup) == CASES[case]
