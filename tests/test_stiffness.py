"""The stiffness matrix against closed-form cases and exact invariants (pure numpy, fast)."""
import numpy as np
import pytest
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

import nullstress as ns
from nullstress import response as rs
from nullstress import stiffness as st

from helpers import triangular


def column(M=5, mu=0.0, kn=1e3, gap=1e-3):
    """M unit disks stacked on a floor wall, overlaps ``gap`` set so that f = k_n * overlap is the weight."""
    x = np.zeros((M, 2))
    x[:, 1] = 0.5 + np.arange(M) * (1 - gap)
    net = ns.ContactNetwork.from_arrays(
        x, np.full(M, 0.5), pairs=[[k, k + 1] for k in range(M - 1)], wall_grains=[0], wall_normals=[[0, -1]],
        wall_names=["floor"], gravity=1.0,
        metadata={"k_n": kn, "k_t": 2 / 7 * kn, "friction": mu, "gravity": 1.0})
    W = net.masses[0]
    return net.with_forces(W * np.arange(M - 1, 0, -1), [W * M])


def overlapping_net(rng, M=30, d=2, kn=50.0):
    """Random frictionless grains with real overlaps and f = k_n overlap (not in balance: K is local)."""
    x = rng.uniform(0, 4, (M, d))
    r = rng.uniform(0.45, 0.6, M)
    t = cKDTree(x)
    pairs = np.array(sorted(p for p in t.query_pairs(1.2) if np.linalg.norm(x[p[0]] - x[p[1]]) < r[p[0]] + r[p[1]]))
    net = ns.ContactNetwork.from_arrays(x, r, pairs=pairs, gravity=1.0,
                                        metadata={"k_n": kn, "k_t": 0.0, "friction": 0.0, "gravity": 1.0})
    return net.with_forces(kn * net.overlaps, [])


def harmonic_forces(x, net, kn):
    """Net contact force on each grain of a frictionless Hooke network at positions x."""
    i, j = net.pairs[:, 0], net.pairs[:, 1]
    l = x[j] - x[i]
    R = np.linalg.norm(l, axis=1)
    n = l / R[:, None]
    f = kn * (net.radii[i] + net.radii[j] - R)
    F = np.zeros_like(x)
    np.add.at(F, i, -f[:, None] * n)
    np.add.at(F, j, f[:, None] * n)
    return F


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_column_carries_the_push_exactly(mu):
    net = column(mu=mu)
    K = st.build(net)
    assert K.rotations == (mu > 0)
    F = np.zeros((net.n_grains, 2))
    F[-1, 1] = -1.0
    r = K.solve(F)
    np.testing.assert_allclose(r.normal_forces, 1.0, rtol=1e-10)
    np.testing.assert_allclose(r.wall_normal_forces, 1.0, rtol=1e-10)
    # springs in series: grain k (from the floor) sinks by (k+1) F / k_n
    np.testing.assert_allclose(r.displacements[:, 1], -np.arange(1, 6) / K.k_n, rtol=1e-10)
    assert np.abs(r.tangential_forces).max() < 1e-12 and np.abs(r.rotations).max() < 1e-12


@pytest.mark.parametrize("theta", [np.pi / 6, np.pi / 4, 1.2])
def test_pocket_disk(theta):
    """A unit push down on the pocket disk, with and without the prestress term, against closed forms.

    The free disk sits on two fixed disks at centre distance D, normals n_{1,2} = (∓sin θ, -cos θ) (from the
    free disk to each supporter), each contact carrying the prestress f0 = W / (2 cos θ) and no overlap.
    Moving the free disk by u changes, for each contact, the overlap by n·u and turns the normal by
    δn = -(I - n nᵀ) u / D, so the contact force on the disk, -f n, changes by
    -k_n n nᵀ u + (f0 / D)(I - n nᵀ) u. Summed over both contacts, the stiffness (external load = K u) is

        K = 2 k_n diag(sin²θ, cos²θ) - 2 (f0 / D) diag(cos²θ, sin²θ).

    For the load (0, -1): u_x = 0 and u_y = -1 / (2 k_n cos²θ - 2 (f0/D) sin²θ), so each normal force grows by
    δf = k_n (n·u) = -k_n cos θ u_y = [1 / (2 cos θ)] / (1 - ε tan²θ),  with ε = f0 / (k_n D).
    Without prestress δf = 1 / (2 cos θ) exactly; with it the relative correction is

        δf · 2 cos θ - 1 = ε tan²θ / (1 - ε tan²θ)  > 0:

    compressive prestress softens the disk's transverse motion, it sinks further and both contacts take more.
    """
    from nullstress.packing.lattices import pocket_disk, pocket_disk_forces
    net, _ = pocket_disk(theta)
    kn = 1e4
    f0, _ = pocket_disk_forces(net)
    net = net.with_forces(f0, []).replace(metadata={**net.metadata, "k_n": kn, "k_t": 0.0, "friction": 0.0})
    F = np.zeros((3, 2))
    F[0, 1] = -1.0
    # without prestress: the statically determinate answer W / (2 cos θ), exactly
    r = st.build(net, prestress=False).solve(F)
    np.testing.assert_allclose(r.normal_forces, 1 / (2 * np.cos(theta)), rtol=1e-12)
    # with prestress: the closed form above, sign included
    rp = st.build(net).solve(F)
    D = np.linalg.norm(net.positions[1] - net.positions[0])
    et2 = f0[0] / (kn * D) * np.tan(theta) ** 2
    corr = rp.normal_forces * 2 * np.cos(theta) - 1
    np.testing.assert_allclose(corr, et2 / (1 - et2), rtol=1e-8)
    np.testing.assert_allclose(rp.displacements[0], [0, -1 / (2 * kn * np.cos(theta) ** 2 - 2 * f0[0] / D * np.sin(theta) ** 2)],
                               rtol=1e-10, atol=1e-15)
    # and still exact balance including the turned normals: the fixed grains receive the push
    assert abs(rp.contact_force_changes[:, 1].sum() - 1.0) < 1e-12   # on the free disk (row i = 0)


@pytest.mark.parametrize("d", [2, 3])
def test_frictionless_matrix_is_the_hessian(rng, d):
    """K (prestress included) equals the finite-difference Jacobian of the Hooke forces: the sign of f/R."""
    kn = 50.0
    net = overlapping_net(rng, M=25 if d == 2 else 30, d=d, kn=kn)
    K = st.build(net, regularisation=0)
    active = K.dof[:, 0] >= 0
    x0 = np.array(net.positions)
    h = 1e-6
    J = np.zeros((K.n_dof, K.n_dof))
    for g in np.nonzero(active)[0]:
        for a in range(d):
            xp, xm = x0.copy(), x0.copy()
            xp[g, a] += h
            xm[g, a] -= h
            dF = (harmonic_forces(xp, net, kn) - harmonic_forces(xm, net, kn)) / (2 * h)
            J[:, K.dof[g, a]] = -dF[active].ravel()
    A = K.matrix.toarray()
    assert np.abs(A - J).max() < 1e-5 * np.abs(J).max()
    # the geometric term matters here: without it the matrices differ at order f/R
    A0 = st.build(net, prestress=False).matrix.toarray()
    assert np.abs(A0 - J).max() > 1e-2 * np.abs(net.normal_forces).max()


def test_frictional_matrix_symmetric_without_tangential_prestress():
    """With t = 0 the incremental law is conservative (springs on Δ plus -(f/R) P), so K = K^T."""
    net = triangular(8, 6, mu=0.5)
    net = net.with_forces(np.linspace(0.1, 1.0, net.n_contacts), [])
    K = st.build(net).matrix
    assert K.shape[0] == 3 * net.n_free
    assert abs(K - K.T).max() < 1e-12 * abs(K).max()
    # a tangential prestress breaks the symmetry through the frame term n t / R
    tf = np.zeros((net.n_contacts, 2))
    tf[:, :] = 0.05 * np.stack([-net.normals[:, 1], net.normals[:, 0]], 1)
    Kt = st.build(net.with_forces(net.normal_forces, [], tangential_forces=tf)).matrix
    assert abs(Kt - Kt.T).max() > 1e-3


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_sum_rule_and_linearity_on_lattice(mu):
    net = triangular(16, 10, mu=mu)
    K = st.build(net)
    src = np.argmax(net.positions[:, 1] - 1e-3 * np.abs(net.positions[:, 0] - 8))
    F1 = np.zeros((net.n_grains, 2)); F1[src] = [0.0, -1.0]
    F2 = np.zeros((net.n_grains, 2)); F2[src + 3] = [0.3, -0.7]
    r1, r2, r12 = K.solve(F1), K.solve(F2), K.solve(2 * F1 - F2)
    np.testing.assert_allclose(r12.normal_forces, 2 * r1.normal_forces - r2.normal_forces, atol=1e-10)
    # the fixed floor grains receive exactly the applied force (both components)
    fx = net.fixed[net.pairs[:, 0]] | net.fixed[net.pairs[:, 1]]
    on_floor = np.where(net.fixed[net.pairs[fx, 0]][:, None], r2.contact_force_changes[fx],
                        -r2.contact_force_changes[fx])
    np.testing.assert_allclose(on_floor.sum(axis=0), F2[src + 3], atol=1e-10)


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_multi_column_solve_equals_single_solves(mu):
    """k loads solved as one (N, d, k) block give the k single-load responses (linear algebra, not a copy of
    the code path: the single solves are the reference), and stiffness_responses (blocks of sources) gives
    the same floor loads as one source at a time."""
    net = triangular(16, 10, mu=mu)
    K = st.build(net)
    rng = np.random.default_rng(3)
    F = rng.normal(size=(net.n_grains, 2, 5)) * (~net.fixed)[:, None, None]
    block = K.solve(F)
    assert len(block) == 5
    for c in range(5):
        one = K.solve(F[:, :, c])
        np.testing.assert_allclose(block[c].normal_forces, one.normal_forces, rtol=0, atol=1e-10)
        np.testing.assert_allclose(block[c].displacements, one.displacements, rtol=0, atol=1e-12)
    src = [int(i) for i in np.nonzero(~net.fixed)[0][-40:]]   # more sources than one block of columns
    many = rs.stiffness_responses(net, src, matrix=K)
    for s_, r in zip(src[::7], many[::7]):
        r1 = rs.stiffness_responses(net, [s_], matrix=K)[0]
        assert r.source == s_ == r1.source
        np.testing.assert_allclose(r.floor_loads, r1.floor_loads, rtol=0, atol=1e-10)


def test_flamant_on_triangular_half_plane():
    """A point force on the surface of a deep close-packed spring lattice (isotropic elastic): the load on a
    horizontal cut at depth D << depth of the layer follows Flamant's σ_zz in shape and scale."""
    net = triangular(100, 60)
    top = np.nonzero(net.positions[:, 1] > net.positions[:, 1].max() - 0.1)[0]
    src = top[len(top) // 2]
    r = rs.stiffness_responses(net, [src], depth_fractions=(0.25,))[0]
    off, load = r.cuts[0.25]
    D = 0.25 * r.h
    assert abs(load.sum() - 1) < 1e-10
    X = off[:, 0] / D
    order = np.argsort(X)
    cdf = np.cumsum(load[order])
    Xs = X[order]
    flam = 0.5 + (np.arctan(Xs) + Xs / (1 + Xs**2)) / np.pi   # ∫ Flamant
    inside = np.abs(Xs) < 2
    # lattice discreteness puts whole bonds on one side: allow one bond's share at X ~ 0 (~ 1/(π D))
    assert np.abs(cdf - flam)[inside].max() < 0.5 / D + 0.01
    edges = np.linspace(-3, 3, 31)
    m = rs.profile_metrics(0.5 * (edges[1:] + edges[:-1]), rs.bin_profile(off, load, D, 2, edges))
    assert abs(m["fwhm_over_h"] / rs.FLAMANT_FWHM - 1) < 0.05


def test_missing_parameters_and_soft_modes():
    net = column().replace(metadata={"gravity": 1.0})
    with pytest.raises(ns.InputError, match="k_n"):
        st.build(net)
    # frictionless periodic lattice on a frictionless floor wall: a horizontal push has no static answer
    lat = triangular(10, 6)
    low = lat.fixed
    lat = ns.ContactNetwork.from_arrays(
        lat.positions, lat.radii, pairs=lat.pairs, box_lo=lat.box_lo, box_hi=lat.box_hi, periodic=lat.periodic,
        wall_grains=np.nonzero(low)[0], wall_normals=np.tile([0.0, -1.0], (low.sum(), 1)), wall_names=["floor"],
        gravity=1.0, metadata=lat.metadata)
    K = st.build(lat)
    F = np.zeros((lat.n_grains, 2))
    F[-1, 0] = 1.0
    with pytest.raises(ns.UnderdeterminedError, match="soft mode"):
        K.solve(F)
    both = np.stack([np.zeros_like(F), F], axis=2)
    both[-1, :, 0] = [0.0, -1.0]
    with pytest.raises(ns.UnderdeterminedError, match="soft mode"):   # one bad column refuses the block
        K.solve(both)
    F[-1] = [0.0, -1.0]
    r = K.solve(F)   # vertical is fine: the translation mode carries no force
    assert abs(r.wall_normal_forces.sum() - 1) < 1e-9


@pytest.mark.parametrize("d,mu", [(2, 0.0), (2, 0.5), (3, 0.5)])
def test_solvers_agree_on_the_same_matrix(d, mu):
    """Every sparse LU back end solves the same K (a geometric sequential pack, paper §3) stably, and they
    agree to 1e-10; the SuperLU fallback is always there.

    Forward agreement is bounded by cond(A) x machine epsilon, and K of an isostatic pack has soft directions
    (cond ~ 1/regularisation), so the 1e-10 agreement is asserted on K with a unit elastic foundation
    (``K + mean(diag K) I / 10``, cond ~ 1e2) and, on the nearly singular ``K + 1e-8 I`` the solvers really
    get, the normwise backward error |A x - b| / (|A| |x| + |b|), which a stable LU keeps near 1e-16.
    """
    import scipy.sparse as sp
    from nullstress.packing.sequential import sequential
    net = sequential(d, 400 if d == 2 else 300, 10.0 if d == 2 else 5.0, seed=3, sides="periodic")[0]
    K = st.build(net, k_n=1.0, k_t=2 / 7, friction=mu, prestress=False).matrix
    eye = sp.identity(K.shape[0], format="csc")
    B = np.random.default_rng(7).standard_normal((K.shape[0], 5))
    assert "superlu" in st.SOLVERS
    names = [n for n in st.SOLVERS if n != "pardiso" or _has("pypardiso")]
    A = (K + 1e-8 * eye).tocsc()
    nA = spla.norm(A, 1)
    for name in names:
        x = st.factorise(A, name).solve(B)
        back = np.linalg.norm(A @ x - B, 1, axis=0) / (nA * np.linalg.norm(x, 1, axis=0) + np.linalg.norm(B, 1, axis=0))
        assert back.max() < 1e-14, name
    A = (K + 0.1 * K.diagonal().mean() * eye).tocsc()
    ref = spla.spsolve(A, B)  # scipy's default path (another ordering)
    for name in names:
        x = st.factorise(A, name).solve(B)
        assert np.max(np.linalg.norm(x - ref, axis=0) / np.linalg.norm(ref, axis=0)) < 1e-10, name
    with pytest.raises(ns.InputError, match="expected one of"):
        st.factorise(A, "cholmod")


def _has(module):
    try:
        __import__(module)
        return True
    except ImportError:
        return False
