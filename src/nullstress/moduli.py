"""Bulk and shear moduli of a periodic frictionless pack from its stiffness matrix (linear response).

The standard route of the jamming literature (O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003), §IV;
Ellenbroek, van Hecke & van Saarloos, PRE 80, 061307 (2009)): apply a small homogeneous strain ``ε`` to the
periodic box and every grain (the affine displacement ``u_i = ε x_i``, so each contact's branch vector
``l_c`` changes by ``ε l_c``), let the grains relax by the non-affine displacements ``v`` that restore force
balance, and measure the change of the stress. In the linear regime

    K v = F_aff,        F_aff = force on the grains from the affine displacement alone,

with ``K`` the prestressed stiffness matrix of :func:`nullstress.stiffness.build` (its derivation, and the
periodic images through the minimum-image branch vectors, are in that module). The relative displacement of
contact ``c`` is ``du = ε l + v_j - v_i``, and with ``R = |l|``, ``n = l / R``, ``P = I - n n``:

    dR = n·du,   dn = P du / R,   df = -k_n dR            (the hooke normal law, f = k_n (a + b - R))

The stress is the contact (Love) stress, compressive positive, ``Π = (1/V) Σ_c f_c R_c n_c ⊗ n_c`` (its trace
over ``d`` is the pressure; the paper's §2 σ with the opposite sign). Its change under the strain is

    dΠ = (1/V) Σ_c [ (df R + f dR) n ⊗ n + f R (dn ⊗ n + n ⊗ dn) ] - Π tr ε

(the last term: the volume grows by ``tr ε``). The moduli are the Cauchy stress-strain coefficients:

    B = -dp / tr ε                      (ε = e I: an isotropic dilation),
    G = -dΠ_xy / γ                      (ε_xy = ε_yx = γ / 2: shear),
    G = -(dΠ_xx - dΠ_yy) / (2 γ)        (ε = diag(γ/2, -γ/2): pure shear),

``G`` reported as the mean over the ``d (d + 1) / 2 - 1`` independent shear modes (2D: the two above).
With prestress they carry corrections of order the pressure: for the triangular lattice of harmonic disks
(spring ``k``, pressure ``p``) ``B = √3 k / 2 + p / 2`` and ``G = √3 k / 4 - 3 p / 4`` (tests/test_moduli.py
derives these). ``prestress=False`` drops every term in ``f`` (the unstressed spring network of the same
contacts, as in Ellenbroek et al.'s ``f = 0`` reference).

Rattlers and grains with fewer than ``d + 1`` contacts are removed first (repeatedly): such a grain has no
positive stiffness of its own (with prestress a two-contact disk is unstable sideways) and carries no stress.
The free translations of the periodic box leave ``K`` singular; ``F_aff`` has no component on them (every
contact puts opposite forces on its two grains), so the regularised solve of :class:`StiffnessMatrix` is
exact on the rest and its residual is checked.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .network import ContactNetwork
from . import stiffness as S

__all__ = ["StrainResponse", "Moduli", "affine_forces", "strain_response", "moduli", "periodic_excess", "love_stress",
           "shear_modes"]


@dataclass(frozen=True, eq=False)
class StrainResponse:
    """Linear response of a periodic pack to a homogeneous strain ``ε`` (:func:`strain_response`).

    Attributes
    ----------
    strain : (d, d) float
        The applied (symmetric) strain.
    stress_change : (d, d) float
        ``dΠ`` with the non-affine relaxation.
    affine_stress_change : (d, d) float
        ``dΠ`` of the affine displacement alone.
    nonaffine : (N, d) float
        Non-affine displacements ``v`` (zero for removed and fixed grains).
    affine_forces : (N, d) float
        Unbalanced force of the affine displacement on each grain.
    residual : float
        Residual ``|K v - F_aff| / max(|F_aff|, 1e-9 k_n |ε| <R> sqrt(N_c))`` (0 when ``F_aff = 0``).
    """

    strain: np.ndarray
    stress_change: np.ndarray
    affine_stress_change: np.ndarray
    nonaffine: np.ndarray
    affine_forces: np.ndarray
    residual: float


@dataclass(frozen=True)
class Moduli:
    """Bulk and shear moduli (LAMMPS units: force per length in 2D, per area in 3D), :func:`moduli`.

    ``bulk``, ``shear``: with the non-affine relaxation; ``bulk_affine``, ``shear_affine``: affine only;
    ``shear_modes``: ``G`` of each independent shear mode; ``pressure``: ``tr Π / d``; ``k_n``; ``grains``
    and ``contacts`` of the rattler-free network; ``z``: its mean contact number ``2 N_c / N``;
    ``z_iso``: the isostatic count of a frictionless periodic pack, ``2 (d (N - 1) + 1) / N`` (``d N`` force
    balances less ``d`` free translations, plus one contact to carry the pressure); ``prestress``.
    """

    bulk: float
    shear: float
    bulk_affine: float
    shear_affine: float
    shear_modes: tuple
    pressure: float
    k_n: float
    grains: int
    contacts: int
    z: float
    z_iso: float
    prestress: bool

    @property
    def ratio(self) -> float:
        """``G / B``."""
        return self.shear / self.bulk

    def as_dict(self) -> dict:
        return {"bulk": self.bulk, "shear": self.shear, "bulk_affine": self.bulk_affine,
                "shear_affine": self.shear_affine, "shear_modes": list(self.shear_modes),
                "pressure": self.pressure, "k_n": self.k_n, "grains": self.grains, "contacts": self.contacts,
                "z": self.z, "z_iso": self.z_iso, "prestress": self.prestress, "ratio": self.ratio}


def _check_periodic(net: ContactNetwork):
    if not isinstance(net, ContactNetwork):
        raise InputError(f"expected a ContactNetwork; got {type(net).__name__}")
    if not np.all(net.periodic) or net.n_walls or np.any(net.fixed):
        raise InputError("moduli need a pack periodic in every direction without walls or fixed grains "
                         f"(periodic {np.asarray(net.periodic).tolist()}, {net.n_walls} wall contacts, "
                         f"{int(np.sum(net.fixed))} fixed); make one with "
                         "nullstress.packing.isotropic.isotropic(..., periodic_only=True)")
    if np.any(net.tangential_forces):
        raise InputError("moduli are for frictionless packs: the network has tangential forces")
    if net.n_contacts == 0:
        raise InputError("the network has no contacts: it is not jammed")


def _strain(net, strain):
    e = np.asarray(strain, float)
    d = net.dim
    if e.shape != (d, d) or not np.all(np.isfinite(e)):
        raise InputError(f"strain.shape={e.shape}; expected a finite ({d}, {d}) matrix")
    if not np.allclose(e, e.T, rtol=0, atol=1e-14 * max(1.0, np.abs(e).max())):
        raise InputError("strain must be symmetric (an antisymmetric part is a rotation, no stress change)")
    return e


def love_stress(net: ContactNetwork) -> np.ndarray:
    """``Π = (1/V) Σ_c f_c l_c ⊗ n_c`` (compressive positive), (d, d); ``V`` the periodic box volume."""
    V = float(np.prod(net.box_hi - net.box_lo))
    R = np.linalg.norm(net.branch_vectors, axis=1)
    return np.einsum("c,ck,cl->kl", net.normal_forces * R, net.normals, net.normals) / V


def _contact_terms(net, du, k_n, prestress):
    """``df`` and ``dn`` of every contact for relative displacements ``du`` (Nc, d)."""
    n = net.normals
    R = np.linalg.norm(net.branch_vectors, axis=1)
    dR = np.einsum("ck,ck->c", n, du)
    dn = (du - n * dR[:, None]) / R[:, None]
    df = -k_n * dR
    return df, dR, dn, R


def affine_forces(net: ContactNetwork, strain, *, k_n=None, prestress=True) -> np.ndarray:
    """(N, d) force change on each grain when every branch vector changes by ``ε l`` (no relaxation):
    ``-df n - f dn`` on ``i`` and the opposite on ``j`` (docs/conventions.md)."""
    _check_periodic(net)
    e = _strain(net, strain)
    k_n = S.stiffness_parameters(net, k_n=k_n, k_t=0.0, friction=0.0)[0]
    return _force_change(net, net.branch_vectors @ e.T, k_n, prestress)


def _force_change(net, du, k_n, prestress):
    df, _, dn, _ = _contact_terms(net, du, k_n, prestress)
    fi = -df[:, None] * net.normals - (net.normal_forces[:, None] * dn if prestress else 0.0)
    F = np.zeros((net.n_grains, net.dim))
    np.add.at(F, net.pairs[:, 0], fi)
    np.add.at(F, net.pairs[:, 1], -fi)
    return F


def _stress_change(net, du, e, k_n, prestress):
    V = float(np.prod(net.box_hi - net.box_lo))
    df, dR, dn, R = _contact_terms(net, du, k_n, prestress)
    n = net.normals
    f = net.normal_forces if prestress else np.zeros(net.n_contacts)
    radial = df * R + f * dR
    d_nn = np.einsum("ck,cl->ckl", dn, n)
    dP = (np.einsum("c,ck,cl->kl", radial, n, n)
          + np.einsum("c,ckl->kl", f * R, d_nn + np.transpose(d_nn, (0, 2, 1)))) / V
    if prestress:
        dP = dP - love_stress(net) * np.trace(e)
    return dP


def strain_response(net: ContactNetwork, strain, *, k_n=None, prestress=True, stiffness=None,
                    max_residual=1e-8) -> StrainResponse:
    """Linear response of a rattler-free periodic frictionless pack to the homogeneous strain ``strain``.

    ``stiffness`` may be a :class:`nullstress.stiffness.StiffnessMatrix` of ``net`` already built (one
    factorisation serves every strain; :func:`moduli` does that). Raises :class:`InputError` on a network
    that is not periodic in every direction, frictional, or without contacts, and
    :class:`nullstress.errors.UnderdeterminedError` if the relaxation drives a soft mode (residual above
    ``max_residual``): remove rattlers first (:func:`moduli` does).
    """
    _check_periodic(net)
    e = _strain(net, strain)
    sm = stiffness or S.build(net, k_n=k_n, k_t=0.0, friction=0.0, prestress=prestress)
    k_n = sm.k_n
    l = net.branch_vectors
    F = _force_change(net, l @ e.T, k_n, prestress)
    b = sm.load_vector(F)
    # F_aff sums to zero (each contact puts opposite forces on its two grains): remove the rounding that
    # would project on the free translations, the null space of K
    b = (b.reshape(-1, net.dim) - b.reshape(-1, net.dim).mean(axis=0)).ravel()
    nb = float(np.linalg.norm(b))
    # the residual relative to the scale of the affine force, k_n |ε| <R> sqrt(N_c): an inversion-symmetric
    # lattice has F_aff = 0 up to rounding, whose relative residual would mean nothing
    scale = max(nb, 1e-9 * k_n * float(np.linalg.norm(e)) * float(np.mean(np.linalg.norm(l, axis=1)))
                * np.sqrt(net.n_contacts))
    v = np.zeros((net.n_grains, net.dim))
    res = 0.0
    if nb > 0:
        q, r = sm.solve_dofs(b)
        res = float(r) * nb / scale
        if res > max_residual:
            raise S.UnderdeterminedError(
                f"the non-affine relaxation drives a soft mode (relative residual {res:.2e} > {max_residual:g}): "
                f"remove grains with fewer than d + 1 contacts first (ContactNetwork.without_rattlers)")
        qp = np.concatenate([[0.0], q])
        v = qp[sm.dof[:, :net.dim] + 1]
        act = sm.dof[:, 0] >= 0  # the free translation of the periodic box: fixed by a zero mean
        v[act] -= v[act].mean(axis=0)
    du = l @ e.T + v[net.pairs[:, 1]] - v[net.pairs[:, 0]]
    return StrainResponse(e, _stress_change(net, du, e, k_n, prestress),
                          _stress_change(net, l @ e.T, e, k_n, prestress), v, F, res)


def shear_modes(d: int):
    """The independent unit shear strains of dimension ``d`` and the stress combination that gives ``G``
    for each: ``[(ε, f(dΠ))]``, ``G = -f(dΠ) / γ`` at amplitude ``γ``."""
    modes = []
    for a in range(d):
        for b in range(a + 1, d):
            e = np.zeros((d, d)); e[a, b] = e[b, a] = 0.5
            modes.append((e, lambda P, a=a, b=b: P[a, b]))
    for a in range(d - 1):
        e = np.zeros((d, d)); e[a, a], e[a + 1, a + 1] = 0.5, -0.5
        modes.append((e, lambda P, a=a: 0.5 * (P[a, a] - P[a + 1, a + 1])))
    return modes


def periodic_excess(net: ContactNetwork):
    """``(core, z, z_iso)``: the rattler-free network (grains with fewer than ``d + 1`` contacts removed,
    repeatedly), its contact number ``z = 2 N_c / N`` and the isostatic count of a frictionless periodic pack
    ``z_iso = 2 (d (N - 1) + 1) / N`` (see :class:`Moduli`). Any normal law: the count is geometric."""
    core, _ = net.without_rattlers(net.dim + 1)
    N, d = core.n_grains, core.dim
    if N == 0:
        return core, 0.0, float("nan")
    return core, 2.0 * core.n_contacts / N, 2.0 * (d * (N - 1) + 1) / N


def moduli(net: ContactNetwork, *, k_n=None, prestress=True, amplitude=1.0) -> Moduli:
    """Bulk and shear moduli of a periodic frictionless pack (linear response; see the module notes).

    Grains with fewer than ``d + 1`` contacts are removed first (repeatedly). ``amplitude`` only scales
    the linear problem (the result does not depend on it).
    """
    _check_periodic(net)
    if not (amplitude > 0 and np.isfinite(amplitude)):
        raise InputError(f"amplitude {amplitude}: expected a strain amplitude > 0")
    core, z, z_iso = periodic_excess(net)
    if core.n_contacts == 0 or core.n_grains < 2:
        raise InputError("no grain keeps d + 1 contacts: the pack is not jammed")
    sm = S.build(core, k_n=k_n, k_t=0.0, friction=0.0, prestress=prestress)
    d = core.dim
    iso = strain_response(core, amplitude * np.eye(d), prestress=prestress, stiffness=sm)
    bulk = -np.trace(iso.stress_change) / d / (d * amplitude)
    bulk_aff = -np.trace(iso.affine_stress_change) / d / (d * amplitude)
    gs, gas = [], []
    for e, comb in shear_modes(d):
        r = strain_response(core, amplitude * e, prestress=prestress, stiffness=sm)
        gs.append(-comb(r.stress_change) / amplitude)
        gas.append(-comb(r.affine_stress_change) / amplitude)
    N, Nc = core.n_grains, core.n_contacts
    return Moduli(float(bulk), float(np.mean(gs)), float(bulk_aff), float(np.mean(gas)), tuple(map(float, gs)),
                  float(np.trace(love_stress(core)) / d), float(sm.k_n), int(N), int(Nc), z, z_iso, bool(prestress))
