"""Compression-induced contacts (§6.3): subregion counting on lattices, and real LAMMPS compression."""
import numpy as np
import pytest

from nullstress import InputError
from nullstress.compression import (compress, fit_delta_z, gravity_factors_for_strains, pour_and_compress,
                                    rigidity_length, window_counts, compression_state, bulk_pressure)
from nullstress.packing.lattices import hexagonal_lattice, triangular_lattice


@pytest.mark.parametrize("builder, dZ", [(triangular_lattice, 0), (hexagonal_lattice, 2)])
@pytest.mark.parametrize("size", [2.0, 3.5, 6.0])
def test_window_counting_on_lattices(builder, dZ, size):
    """§2: N_0 = d M' - N_int equals ½ N_ext - ½ M' δZ window by window (Z = 4 and Z = 6 lattices)."""
    net, _ = builder(20, 24)
    c = window_counts(net, size)
    assert len(c["M"]) > 5 and np.all(c["M"] > 0)
    assert np.array_equal(2 * c["N_0"], c["N_ext"] - dZ * c["M"])


def test_rigidity_length_scales_as_inverse_dZ():
    """Dilute the side contacts of a hexagonal lattice: δZ = 2(1 - p), and the N_0 = 0 size grows as 1/δZ."""
    rng = np.random.default_rng(7)
    net, _ = hexagonal_lattice(40, 44)
    side = np.isclose(net.normals[:, 1], 0)
    out = []
    for p in (0.0, 0.5, 0.75):
        keep = ~side | (rng.random(net.n_contacts) >= p)
        r = rigidity_length(net.filter_contacts(keep), sizes=np.arange(2.0, 30.0))
        assert r["dZ"] == pytest.approx(2 * (1 - p), abs=0.08)
        # the measured crossing agrees with the scaling estimate a / (b δZ)
        assert r["length_measured"] == pytest.approx(r["length"], rel=0.1)
        out.append(r["length_measured"] * r["dZ"])
    lengths = np.array(out)
    assert np.ptp(lengths) / lengths.mean() < 0.2
    # an isostatic lattice never becomes determined
    r = rigidity_length(triangular_lattice(20, 24)[0])
    assert np.isnan(r["length_measured"]) and r["length"] == np.inf and np.all(r["N_0"] > 0)


def test_triangular_lattice_state_and_love_stress():
    """Exact forces of a 30-degree triangular lattice: isostatic, unstrained, and σxx/σyy = tan²30° (§4.2)."""
    from nullstress.packing.lattices import triangular_lattice_forces
    net, _ = triangular_lattice(12, 20)
    f, fw = triangular_lattice_forces(net)
    net = net.with_forces(f, fw)
    s = compression_state(net)
    assert s["gamma_overlap"] == pytest.approx(0, abs=1e-12) and s["dZ"] == 0 and s["excess_per_grain"] == 0
    sig = bulk_pressure(net)["sigma"]
    assert sig[0, 0] / sig[1, 1] == pytest.approx(1 / 3, rel=1e-12)
    assert sig[0, 1] == pytest.approx(0, abs=1e-12 * sig[1, 1])
    assert s["pressure"] > 0


def test_gravity_factors_for_strains():
    assert np.allclose(gravity_factors_for_strains([1e-3, 4e-3], 1e-3), [1, 4])
    with pytest.raises(InputError):
        gravity_factors_for_strains([1e-3], 0.0)
    with pytest.raises(InputError):
        gravity_factors_for_strains([-1.0], 1e-3)
    f = fit_delta_z([1e-3, 1e-2], [0.1, 0.2])      # two points, no errors: no fit
    assert np.isnan(f["beta"])


@pytest.mark.lammps
def test_compression_raises_Z_monotonically():
    """A 2D frictionless pack of 120 grains, gravity raised 1 -> 64: contacts only increase (§6.3)."""
    ref, res = pour_and_compress(dim=2, grains=120, width=10, seed=5, gravity_factors=[1, 4, 16, 64],
                                 rigidity=False)
    t = res.table()
    n_c = np.array([s["contacts"] + s["wall_contacts"] for s in res.states])
    assert np.all(np.diff(n_c) > 0)
    assert np.all(np.diff(t["excess_per_grain"]) > 0) and np.all(t["excess_per_grain"] >= 0)
    assert np.all(np.diff(t["gamma_overlap_all"]) > 0)
    # every step static to the measured criterion and frictionless: no tangential force at all
    ftol = ref.metadata["ftol"]
    for n in res.networks:
        assert n.max_residual() < ftol
        assert not np.any(n.tangential_forces)
    # the strain of a linear contact grows with g no faster than linearly (new contacts share the load)
    G = t["gravity_factor"]
    assert np.all(t["gamma_overlap_all"][1:] / t["gamma_overlap_all"][0] <= G[1:] * 1.05)


@pytest.mark.lammps
def test_compress_from_file_reproduces_reference(tmp_path):
    from nullstress import read_network, write_network
    from nullstress.packing.pour import pour
    net = pour(dim=2, grains=60, width=8, seed=2)
    write_network(tmp_path / "p.h5", net)
    back = read_network(tmp_path / "p.h5")
    res = compress(back, gravity_factors=[1.0, 8.0], rigidity=False)
    s0 = compression_state(net)
    # step 1 is the pack at its own gravity: same state
    assert res.states[0]["gamma_overlap_all"] == pytest.approx(s0["gamma_overlap_all"], rel=1e-4)
    assert res.states[0]["contacts"] == s0["contacts"]
    assert res.states[1]["excess_per_grain"] > s0["excess_per_grain"]
    with pytest.raises(InputError):
        compress(net.replace(metadata={}), gravity_factors=[2.0])


@pytest.mark.parametrize("builder, dZ", [(triangular_lattice, 0), (hexagonal_lattice, 2)])
def test_depth_profile_on_lattices(builder, dZ):
    from nullstress.compression import depth_profile
    net, _ = builder(12, 24)
    p = depth_profile(net, slab=2.0)
    assert len(p["dZ"]) >= 4 and np.all(p["dZ"] == dZ)
    assert np.all(np.abs(p["gamma"]) < 1e-12) and np.all(np.diff(p["height"]) > 0)
    assert p["grains"].sum() == net.bulk_mask(3.0).sum()


def test_compression_tree_roundtrip(tmp_path):
    """The compression file holds steps, fit, rigidity and depth groups (schema in cli/compress.py)."""
    from nullstress import io
    from nullstress.compression import CompressionResult, to_tree, depth_profile
    net, _ = hexagonal_lattice(20, 24)
    st = compression_state(net)
    st["gravity_factor"] = 1.0
    res = CompressionResult([st], {"A": 1.0, "beta": 0.5}, [rigidity_length(net)], {"dim": 2}, [net],
                            [depth_profile(net)])
    io.write_h5(tmp_path / "c.h5", to_tree(res, "x.h5"), kind="compression")
    t = io.read_h5(tmp_path / "c.h5", "compression")
    assert t["steps"]["dZ"][0] == 2 and t["fit"]["attrs"]["beta"] == 0.5
    assert np.all(t["depth"]["step000"]["dZ"] == 2) and t["rigidity"]["step000"]["attrs"]["dZ"] == 2
