"""Coarse-grained and region-averaged stress: exact integrals, force balance, covariance, CLI."""
import json

import h5py
import numpy as np
import pytest

from nullstress import InputError
from nullstress import meanfield as mf
from nullstress import stress as st
from nullstress.network import ContactNetwork
from nullstress.packing import lattices as L


def balanced_with_friction(rng, periodic=True):
    """Triangular lattice with random normal and tangential forces and walls-free applied forces that balance
    every free grain exactly: a static state of an arbitrary frictional network."""
    net, _ = L.triangular_lattice(8, 6)
    if not periodic:
        net = net.replace(periodic=[False, False], box_lo=net.box_lo - [1.0, 0.0], box_hi=net.box_hi + [1.0, 0.0])
        direct = net.positions[net.pairs[:, 1]] - net.positions[net.pairs[:, 0]]
        keep = np.linalg.norm(direct - net.branch_vectors, axis=1) < 1e-9   # drop contacts across the old seam
        net = net.filter_contacts(keep)
    fn = rng.uniform(0.5, 2.0, net.n_contacts)
    t = rng.normal(scale=0.3, size=net.n_contacts)[:, None] * (net.normals @ np.array([[0, 1], [-1, 0]]))
    net = net.replace(normal_forces=fn, tangential_forces=t)
    bal = -(net.net_forces() - net.body_forces)           # minus the contact forces on each grain
    return net.replace(body_forces=np.where(net.fixed[:, None], 0.0, bal))


def sphere_pile(rng):
    """A small 3D cluster with arbitrary forces, walls included, balanced grain by grain."""
    pos = np.array([[0, 0, 0.5], [1, 0, 0.5], [0.5, 0.8, 0.5], [0.5, 0.3, 1.3], [1.2, 0.9, 1.4]], float)
    pairs = [[0, 1], [0, 2], [1, 2], [0, 3], [1, 3], [2, 3], [3, 4], [2, 4], [1, 4]]
    net = ContactNetwork.from_arrays(pos, np.full(5, 0.5), pairs=pairs, wall_grains=[0, 1, 2],
                                     wall_normals=np.tile([0, 0, -1.0], (3, 1)), wall_names=("floor",),
                                     box_lo=[-1, -1, 0], box_hi=[2.5, 2.5, 2.5])
    n = net.n_contacts
    t = rng.normal(scale=0.2, size=(n, 3))
    t -= (t * net.normals).sum(1, keepdims=True) * net.normals
    net = net.replace(normal_forces=rng.uniform(0.5, 2, n), tangential_forces=t,
                      wall_normal_forces=rng.uniform(1, 2, 3), wall_tangential_forces=[[0.1, 0, 0], [0, 0.2, 0], [0, 0, 0]])
    return net.replace(body_forces=-(net.net_forces() - net.body_forces))


@pytest.mark.parametrize("kernel", ["gaussian", "lucy"])
@pytest.mark.parametrize("periodic", [True, False])
def test_field_integral_is_the_contact_sum(rng, kernel, periodic):
    net = balanced_with_friction(rng, periodic)
    f = st.coarse_grain(net, 0.8, 40, kernel=kernel)
    S = st.contact_stresses(net)[2].sum(axis=0)
    assert not np.allclose(S, S.T)                     # tangential forces make the contact sum asymmetric
    np.testing.assert_allclose(f.integral(), S, rtol=1e-12, atol=1e-12 * np.abs(S).max())
    np.testing.assert_allclose(f.integral("density"), net.n_free, rtol=1e-12)
    np.testing.assert_allclose(f.integral("applied"), st.applied_forces(net).sum(0), atol=1e-10)


def test_field_integral_3d_with_walls(rng):
    net = sphere_pile(rng)
    for walls in ("point", "branch"):
        f = st.coarse_grain(net, 0.6, [16, 16, 16], walls=walls)
        np.testing.assert_allclose(f.integral(), st.contact_stresses(net, walls)[2].sum(0), rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("kernel", ["gaussian", "lucy"])
def test_divergence_balances_applied_force_to_second_order(rng, kernel):
    """``∂_j sigma^ij = Σ_a s_a φ(r - x_a)``: the error of the discrete identity falls as ``h²``."""
    net = balanced_with_friction(rng, periodic=False)
    errs = []
    for cells in (24, 48, 96):
        f = st.coarse_grain(net, 1.0, cells, kernel=kernel, quadrature=8)
        inner = (slice(1, -1),) * 2
        errs.append(np.linalg.norm((f.divergence() - f.applied)[inner]) / np.linalg.norm(f.applied[inner]))
    assert errs[-1] < 1e-2
    assert errs[0] / errs[1] > 3.0 and errs[1] / errs[2] > 3.0


def test_divergence_with_wall_point_forces_on_a_pile():
    """A triangular pile on a fixed floor under gravity: the applied density holds gravity and the floor
    reactions (point forces at the floor grains), and balances the divergence."""
    from test_meanfield import propagate
    net, sup = L.triangular_lattice(10, 6)
    n2 = propagate(net, sup)
    f = st.coarse_grain(n2, 1.0, 120, quadrature=8)
    inner = (slice(1, -1),) * 2
    err = np.linalg.norm((f.divergence() - f.applied)[inner]) / np.linalg.norm(f.applied[inner])
    assert err < 2e-3
    np.testing.assert_allclose(f.integral("applied"), 0.0, atol=1e-10)   # floor holds the weight


def test_box_love_stress_fractions_and_total(rng):
    net = balanced_with_friction(rng, periodic=False)
    big = st.box_region(net, net.box_lo - 1, net.box_hi + 1)
    np.testing.assert_allclose(st.love_stress(net, big) * big.volume, st.contact_stresses(net)[2].sum(0), atol=1e-12)
    # two boxes that split space at a height: every contact is shared by its length fraction
    y0 = 2.1
    lo, hi = net.box_lo - 1, net.box_hi + 1
    a = st.box_region(net, lo, [hi[0], y0])
    b = st.box_region(net, [lo[0], y0], hi)
    np.testing.assert_allclose(st.love_stress(net, a) * a.volume + st.love_stress(net, b) * b.volume,
                               st.contact_stresses(net)[2].sum(0), atol=1e-12)
    s, l, _ = st.contact_stresses(net)
    from nullstress.regions import _box_fraction
    fr = _box_fraction(s, l, a.lo, a.hi)
    cross = (s[:, 1] - y0) * (s[:, 1] + l[:, 1] - y0) < 0
    assert cross.any() and np.all((fr[cross] > 0) & (fr[cross] < 1))
    np.testing.assert_allclose(fr[cross], np.abs((y0 - s[cross, 1]) / l[cross, 1])
                               * (l[cross, 1] > 0) + (1 - np.abs((y0 - s[cross, 1]) / l[cross, 1])) * (l[cross, 1] < 0))


def test_field_rotation_covariance(rng):
    """Rotating the pack by a quarter turn rotates the field: sigma'(R x) = R sigma(x) R^T, on the same grid."""
    net = balanced_with_friction(rng, periodic=False)
    lo, hi = np.array([-2.0, -2.0]), np.array([14.0, 14.0])
    net = net.replace(box_lo=lo, box_hi=hi)
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    c = 0.5 * (lo + hi)
    rot = lambda v: v @ R.T  # noqa: E731
    nr = net.replace(positions=rot(net.positions - c) + c, normals=rot(net.normals),
                     branch_vectors=rot(net.branch_vectors), tangential_forces=rot(net.tangential_forces),
                     body_forces=rot(net.body_forces))
    f = st.coarse_grain(net, 0.9, 32, quadrature=6)
    g = st.coarse_grain(nr, 0.9, 32, quadrature=6)
    assert f.sigma.shape == g.sigma.shape
    # grid point (i, j) maps to (n-1-j, i) under the quarter turn about the centre
    want = np.einsum("ik,abkl,jl->abij", R, np.rot90(f.sigma, k=1, axes=(0, 1)), R)
    np.testing.assert_allclose(g.sigma, want, atol=1e-10 * np.abs(f.sigma).max())


def test_field_relabelling_invariance(rng):
    net = balanced_with_friction(rng, periodic=True)
    perm = rng.permutation(net.n_grains)
    a = st.coarse_grain(net, 0.8, 30, quadrature=4)
    b = st.coarse_grain(net.permuted(perm), 0.8, 30, quadrature=4)
    np.testing.assert_allclose(a.sigma, b.sigma, atol=1e-12 * np.abs(a.sigma).max())
    np.testing.assert_allclose(a.applied, b.applied, atol=1e-12)


def test_meanfield_fields_on_the_triangular_lattice():
    """On a one-grain-per-cell lattice the coarse-grained paper stress is ρ F̄ τ point by point."""
    from test_meanfield import propagate
    net, sup = L.triangular_lattice(10, 8)
    n2 = propagate(net, sup)
    grid = st.make_grid(n2, 40, 1.0)
    d = mf.meanfield_fields(n2, sup, grid, 1.0)
    ok = d["support_density"] > 0.2 * d["support_density"].max()
    np.testing.assert_allclose(d["sigma_meanfield"][ok], d["sigma_support"][ok], atol=1e-12 * np.abs(d["sigma_support"]).max())
    tri = mf.geometric_tensor(n2, sup, "all").tau
    np.testing.assert_allclose(d["tau"][ok], np.broadcast_to(tri, d["tau"][ok].shape), atol=1e-12)


def test_bad_inputs():
    net, _ = L.triangular_lattice(4, 3)
    with pytest.raises(InputError, match="kernel"):
        st.coarse_grain(net, 1.0, 10, kernel="box")
    with pytest.raises(InputError, match="width"):
        st.coarse_grain(net, -1.0, 10)
    with pytest.raises(InputError, match="periodic"):
        st.coarse_grain(net, 3.0, 10)          # cutoff beyond half the periodic width
    with pytest.raises(InputError, match="grid"):
        st.coarse_grain(net, 0.5, [1])


def test_cli_stress_writes_fields_and_pngs(tmp_path, capsys):
    from nullstress import io
    from nullstress.cli import main
    from test_meanfield import propagate
    net, sup = L.triangular_lattice(10, 6)
    p = tmp_path / "tri.h5"
    io.write_network(p, propagate(net, sup), support=sup)
    out = tmp_path / "f.h5"
    assert main(["stress", str(p), "--width", "1", "--grid", "40", "--png", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["integral_rel_error"] < 1e-12 and s["divergence_rel_error"] < 0.05
    assert s["violation_median"] < 1e-10                   # triangular: measured stress obeys sigma:u = 0
    with h5py.File(out) as f:
        assert f.attrs["format"] == "nullstress.stress"
        for k in ("sigma", "density", "applied", "divergence", "sigma_meanfield", "tau", "violation"):
            assert k in f["fields"]
        nx, ny = len(f["grid/x"]), len(f["grid/y"])
        assert f["fields/sigma"].shape == (nx, ny, 2, 2)
    assert (tmp_path / "f_szz.png").stat().st_size > 0 and (tmp_path / "f_sxz.png").stat().st_size > 0
    # refusing to overwrite: error, exit 2, nothing changed
    before = out.stat().st_mtime_ns
    assert main(["stress", str(p), "--width", "1", "--grid", "40", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.stat().st_mtime_ns == before
    assert main(["stress", str(p), "--width", "1", "--grid", "x", "--out", str(tmp_path / "g.h5")]) == 2
    assert not (tmp_path / "g.h5").exists()
