"""Bulk and shear moduli from the stiffness matrix (nullstress.moduli) against closed forms.

The triangular lattice of harmonic disks, fully periodic: spacing ``a`` (centre distance), spring ``k``,
overlap ``δ`` so that every one of the 6 neighbour contacts carries ``f = k δ``. Closed forms, derived here
(not from the module), for the three bond directions ``θ = 0, 60, 120°`` per site and site area
``A = √3 a² / 2``:

* unstressed (``f = 0``): the textbook central-force triangular network has Lamé constants
  ``λ = μ = √3 k / 4``, so ``B = λ + μ = √3 k / 2`` and ``G = μ = √3 k / 4`` (isotropic, by the six-fold
  symmetry), and every site is a centre of inversion, so the affine displacement leaves no net force: the
  non-affine relaxation is exactly zero.
* prestressed: the pressure is ``p = (1/(2A)) Σ_bonds f a = √3 f / a``; the Cauchy stress-strain
  coefficients are checked against a finite difference of the *exact* (nonlinear) contact stress of the
  deformed lattice, which uses none of the linearisation of the module.
"""
import math

import numpy as np
import pytest

from nullstress import InputError
from nullstress.moduli import affine_forces, love_stress, moduli, strain_response
from nullstress.network import ContactNetwork


def triangular(nx=6, ny=6, a=1.0, overlap=0.0, k=100.0, angle=0.0):
    """A fully periodic triangular lattice (ny even), rotated by ``angle`` only in its bond list (the box
    stays rectangular, so ``angle`` must be 0 here; rotations are tested through the strain instead)."""
    assert ny % 2 == 0
    pts = [[a * (i + 0.5 * (j % 2)), a * math.sqrt(3) / 2 * j] for j in range(ny) for i in range(nx)]
    x = np.array(pts)
    L = np.array([nx * a, ny * a * math.sqrt(3) / 2])
    r = np.full(len(x), (a + overlap) / 2)
    dx = x[None, :, :] - x[:, None, :]
    dx -= L * np.round(dx / L)
    dist = np.linalg.norm(dx, axis=2)
    i, j = np.nonzero(np.triu(np.abs(dist - a) < 1e-9, 1))
    net = ContactNetwork.from_arrays(x, r, box_lo=[0, 0], box_hi=L, periodic=[True, True],
                                     pairs=np.stack([i, j], 1), metadata={"k_n": k, "friction": 0.0})
    return net.replace(normal_forces=np.full(net.n_contacts, k * overlap))


def exact_stress(net, eps, k):
    """Contact stress Π of the affinely deformed lattice with the exact hooke law (no linearisation)."""
    F = np.eye(net.dim) + eps
    l = net.branch_vectors @ F.T
    R = np.linalg.norm(l, axis=1)
    n = l / R[:, None]
    i, j = net.pairs.T
    f = k * (net.radii[i] + net.radii[j] - R)
    V = np.prod(net.box_hi - net.box_lo) * np.linalg.det(F)
    return np.einsum("c,ck,cl->kl", f * R, n, n) / V


def test_lattice_is_static_and_six_coordinated():
    net = triangular(overlap=1e-3)
    assert net.n_contacts == 3 * net.n_grains
    assert np.abs(net.net_forces()).max() < 1e-12


def test_unstressed_triangular_closed_form():
    k = 100.0
    net = triangular(overlap=0.0, k=k)
    m = moduli(net, prestress=False)
    assert m.bulk == pytest.approx(math.sqrt(3) * k / 2, rel=1e-10)
    assert m.shear == pytest.approx(math.sqrt(3) * k / 4, rel=1e-10)
    # isotropic: both shear modes agree
    assert m.shear_modes[0] == pytest.approx(m.shear_modes[1], rel=1e-10)
    # affine: the relaxation changes nothing
    assert m.bulk_affine == pytest.approx(m.bulk, rel=1e-12)
    assert m.shear_affine == pytest.approx(m.shear, rel=1e-12)
    assert m.z == 6 and m.grains == net.n_grains


def test_triangular_affine_forces_vanish():
    """Every site is an inversion centre: the affine strain leaves no net force, no non-affine motion."""
    net = triangular(overlap=2e-3)
    for eps in (np.eye(2), np.array([[0, 0.5], [0.5, 0]]), np.diag([0.5, -0.5])):
        F = affine_forces(net, eps)
        assert np.abs(F).max() < 1e-12 * 100
        r = strain_response(net, eps)
        assert np.abs(r.nonaffine).max() < 1e-12
        np.testing.assert_allclose(r.stress_change, r.affine_stress_change, atol=1e-12)


@pytest.mark.parametrize("overlap", [1e-3, 1e-2])
def test_prestressed_triangular_against_exact_finite_difference(overlap):
    k, a = 100.0, 1.0
    net = triangular(overlap=overlap, k=k, a=a)
    f = k * overlap
    p = math.sqrt(3) * f / a
    assert np.trace(love_stress(net)) / 2 == pytest.approx(p, rel=1e-12)
    m = moduli(net)
    assert m.pressure == pytest.approx(p, rel=1e-12)
    h = 1e-6
    P0 = exact_stress(net, 0 * np.eye(2), k)
    # bulk: B = -dp / tr ε, central difference
    dp = (np.trace(exact_stress(net, h * np.eye(2), k)) - np.trace(exact_stress(net, -h * np.eye(2), k))) / 2 / 2
    B_fd = -dp / (2 * h)
    shear = np.array([[0, 0.5], [0.5, 0]])
    G_fd = -(exact_stress(net, h * shear, k)[0, 1] - exact_stress(net, -h * shear, k)[0, 1]) / (2 * h)
    pure = np.diag([0.5, -0.5])
    Pp, Pm = exact_stress(net, h * pure, k), exact_stress(net, -h * pure, k)
    G2_fd = -((Pp[0, 0] - Pp[1, 1]) - (Pm[0, 0] - Pm[1, 1])) / 2 / (2 * h)
    assert np.allclose(P0, p * np.eye(2), rtol=1e-12)
    assert m.bulk == pytest.approx(B_fd, rel=1e-7)
    assert m.shear_modes[0] == pytest.approx(G_fd, rel=1e-7)
    assert m.shear_modes[1] == pytest.approx(G2_fd, rel=1e-7)
    # and the closed forms these differences approach: B = √3k/2 + p/2, G = √3k/4 - 3p/4
    assert m.bulk == pytest.approx(math.sqrt(3) * k / 2 + p / 2, rel=1e-10)
    assert m.shear == pytest.approx(math.sqrt(3) * k / 4 - 3 * p / 4, rel=1e-10)


def disordered(seed=0, n=64, overlap=0.05, k=100.0):
    """A random periodic disk packing made static by a few Newton steps is beyond this test's scope; instead
    a randomly perturbed triangular lattice keeps every contact (perturbation << overlap) and is *not*
    static, which the non-affine relaxation does not need: the response is still the linear one."""
    rng = np.random.default_rng(seed)
    base = triangular(nx=8, ny=8, overlap=overlap, k=k)
    x = base.positions + rng.normal(scale=0.1 * overlap, size=base.positions.shape)
    r = base.radii * (1 + rng.uniform(-0.2, 0.2, size=len(base.radii)) * overlap)
    net = ContactNetwork.from_arrays(x, r, box_lo=base.box_lo, box_hi=base.box_hi, periodic=[True, True],
                                     pairs=base.pairs, metadata={"k_n": k, "friction": 0.0})
    i, j = net.pairs.T
    return net.replace(normal_forces=k * net.overlaps)


def test_disordered_unstressed_relaxation_lowers_the_moduli():
    """With f = 0, K is the (positive semi-definite) Hessian of the harmonic energy: the non-affine
    relaxation can only lower the energy, so G ≤ G_affine and B ≤ B_affine, strictly once disordered."""
    net = disordered()
    m = moduli(net, prestress=False)
    assert m.shear < m.shear_affine and m.bulk <= m.bulk_affine * (1 + 1e-12)
    assert m.shear > 0 and m.bulk > 0


def test_disordered_linear_response_matches_relaxed_finite_strain():
    """Independent of the stiffness matrix: minimise the exact harmonic energy (fixed contact list, f = 0
    reference so that the energy is Σ ½ k (R - R0)² with R0 the current lengths) at a finite small shear by
    scipy, and compare the stress change with the linear response."""
    from scipy.optimize import minimize

    k = 100.0
    net = disordered(seed=3)
    R0 = np.linalg.norm(net.branch_vectors, axis=1)
    i, j = net.pairs.T
    shear = np.array([[0, 0.5], [0.5, 0]])
    h = 1e-5
    F = np.eye(2) + h * shear
    l0 = net.branch_vectors @ F.T

    def energy(v):
        v = v.reshape(-1, 2)
        l = l0 + v[j] - v[i]
        R = np.linalg.norm(l, axis=1)
        e = R - R0
        g = (k * e / R)[:, None] * l
        G = np.zeros_like(v)
        np.add.at(G, j, g)
        np.add.at(G, i, -g)
        return 0.5 * k * np.sum(e**2), G.ravel()

    sol = minimize(energy, np.zeros(2 * net.n_grains), jac=True, method="L-BFGS-B",
                   options={"gtol": 1e-16, "ftol": 1e-30, "maxiter": 20000})
    v = sol.x.reshape(-1, 2)
    l = l0 + v[j] - v[i]
    R = np.linalg.norm(l, axis=1)
    fR = -k * (R - R0) * R
    n = l / R[:, None]
    V = np.prod(net.box_hi - net.box_lo) * np.linalg.det(F)
    dPi = np.einsum("c,ck,cl->kl", fR, n, n) / V
    m = moduli(net, prestress=False)
    assert -dPi[0, 1] / h == pytest.approx(m.shear_modes[0], rel=1e-3)


def test_bad_input_one_line():
    net = triangular(overlap=1e-3)
    walled = net.replace(periodic=[True, False])
    with pytest.raises(InputError, match="periodic in every direction"):
        moduli(walled)
    with pytest.raises(InputError, match="symmetric"):
        strain_response(net, np.array([[0, 1.0], [0, 0]]))
    with pytest.raises(InputError, match="expected a finite"):
        strain_response(net, np.eye(3))
    with pytest.raises(InputError, match="amplitude"):
        moduli(net, amplitude=-1)
    with pytest.raises(InputError, match="frictionless"):
        moduli(net.replace(tangential_forces=np.ones((net.n_contacts, 2))))
    for exc in (InputError,):
        try:
            moduli(walled)
        except exc as e:
            assert "\n" not in str(e)


def test_disordered_prestressed_against_relaxed_finite_strain():
    """The prestress terms in a disordered pack, independently of the stiffness matrix: balance a
    perturbed, polydisperse, compressed lattice by minimising its exact hooke energy Σ ½ k (a + b − R)²
    (scipy L-BFGS, fixed contact list), then shear it by ±h, minimise again, and compare the central
    difference of the exact contact stress with the linear response (prestress included)."""
    from scipy.optimize import minimize, newton_krylov

    k = 100.0
    base = disordered(seed=5, overlap=0.03)
    # dilute the bonds (z from 6 to about 4.6, each grain keeping at least 3) so that the relaxation is large
    rng = np.random.default_rng(7)
    keep = np.ones(base.n_contacts, bool)
    for c in rng.permutation(base.n_contacts):
        z = np.bincount(base.pairs[keep].ravel(), minlength=base.n_grains)
        if keep.sum() > 2.3 * base.n_grains and z[base.pairs[c]].min() > 3:
            keep[c] = False
    base = base.filter_contacts(keep)
    i, j = base.pairs.T
    rsum = base.radii[i] + base.radii[j]
    L0 = base.box_hi - base.box_lo

    def relax(eps, x0):
        F = np.eye(2) + eps
        X0 = x0 @ F.T
        lref = base.minimum_image(x0[j] - x0[i]) @ F.T  # the branch vectors, deformed with the box

        def energy(v):
            v = v.reshape(-1, 2)
            l = lref + v[j] - v[i]
            R = np.linalg.norm(l, axis=1)
            ov = rsum - R
            g = (-k * ov / R)[:, None] * l  # dE/dl
            G = np.zeros_like(v)
            np.add.at(G, j, g)
            np.add.at(G, i, -g)
            return 0.5 * k * np.sum(ov ** 2), G.ravel()

        # L-BFGS, then Newton-Krylov on the gradient (finite-difference Jacobian products: no Hessian code)
        sol = minimize(energy, np.zeros(x0.size), jac=True, method="L-BFGS-B",
                       options={"gtol": 1e-12, "ftol": 1e-30, "maxiter": 50000, "maxcor": 50})
        x = newton_krylov(lambda v: energy(v)[1], sol.x, f_tol=1e-12, method="lgmres")
        v = x.reshape(-1, 2)
        l = lref + v[j] - v[i]
        R = np.linalg.norm(l, axis=1)
        f = k * (rsum - R)
        n = l / R[:, None]
        V = np.prod(L0) * np.linalg.det(F)
        return X0 + v, np.einsum("c,ck,cl->kl", f * R, n, n) / V, np.abs(energy(x)[1]).max()

    x_bal, _, gmax = relax(np.zeros((2, 2)), base.positions)
    assert gmax < 1e-11
    net = ContactNetwork.from_arrays(x_bal, base.radii, box_lo=base.box_lo, box_hi=base.box_hi,
                                     periodic=[True, True], pairs=base.pairs, metadata={"k_n": k, "friction": 0.0})
    net = net.replace(normal_forces=k * net.overlaps)
    assert np.abs(net.net_forces()).max() < 1e-9 * k
    assert net.n_contacts < 2.35 * net.n_grains
    m = moduli(net)
    h = 1e-5
    for (eps, comb), G in zip([(np.array([[0, 0.5], [0.5, 0]]), lambda P: P[0, 1]),
                               (np.diag([0.5, -0.5]), lambda P: 0.5 * (P[0, 0] - P[1, 1]))], m.shear_modes):
        _, Pp, _ = relax(h * eps, x_bal)
        _, Pm, _ = relax(-h * eps, x_bal)
        assert -(comb(Pp) - comb(Pm)) / (2 * h) == pytest.approx(G, rel=1e-4)
    _, Pp, _ = relax(h * np.eye(2), x_bal)
    _, Pm, _ = relax(-h * np.eye(2), x_bal)
    assert -(np.trace(Pp) - np.trace(Pm)) / 2 / (2 * h) / 2 == pytest.approx(m.bulk, rel=1e-4)
    # the relaxation matters here: the affine shear modulus is measurably larger
    assert m.shear < 0.9 * m.shear_affine and m.bulk < m.bulk_affine
