"""Mean-field stress (paper §4): dual bases, the geometric tensor τ, the null-stress law, the wave speed.

Notation and signs: ``docs/conventions.md``. Grain ``α`` rests on ``d`` supporting contacts (the :class:`Support`
graph); ``n_αγ`` is the unit vector from ``α`` towards supporter ``γ`` (for a wall, towards the contact
point), ``R_αγ`` the branch length (the grain radius for a wall). The force ``α`` passes down,
``F_α = Σ_γ f_αγ n_αγ``, decomposes on its supports through the dual basis,
``f_αγ = <F_α | n_αγ>_α`` = row ``γ`` of the inverse of the matrix whose columns are the ``n_αγ``.

* Geometric tensor (Eq. (tau)): ``τ^kij = avg_α Σ_γ <n_αγ|^k n^i_αγ n^j_αγ R_αγ``; ``ρ`` the number density.
* Constitutive law (Eq. (constitutive)): ``sigma^ij = ρ F̄^k τ^kij``.
* Ansatz ratio (the validity inequality of §4): ``|Σ <F_α - F̄|n> n n R| / |Σ <F̄|n> n n R|`` (Frobenius).
* 2D (§4.1): ``sigma_k = τ^k..`` span the allowed stresses; ``u`` from their 2×2 minors with
  ``u^xy`` *half* the minor (the double sum counts it twice; docs/conventions.md), ``sigma:u = 0``. Characteristic
  directions ``e`` satisfy ``e·u·e = 0``; angles are measured from the downward vertical, positive towards
  ``+x``, so a ray from height ``h`` reaches the floor at offset ``h tan θ``.
* Axial symmetry (§4.2): ``λ = τ^011 / τ^000`` (index 0 vertical), cone half-angle ``atan √λ``.

The "vertical" index 0 of the paper is the *last* coordinate here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .network import ContactNetwork, Support, SupportKind
from .regions import Region, all_region, bulk_region, slab_regions
from . import stress as _stress
from .stress import Grid, coarse_grain, deposit, love_stress

__all__ = ["DualBasis", "dual_basis", "GeometricTensor", "geometric_tensor", "MeanField", "mean_field",
           "NullStress", "null_stress", "violation", "Axial", "axial", "RayResponse", "predict_rays",
           "floor_profile_2d", "floor_profile_3d", "predicted_floor_bins", "ensure_forces", "analyse",
           "resolve_region", "meanfield_fields", "to_tree"]


# ---------------------------------------------------------------------------------------------- dual basis
@dataclass
class DualBasis:
    """Supporting directions of every grain and their dual basis (paper §4, the scalar product <.|.>_α).

    Attributes
    ----------
    directions : (N, d, d)
        ``directions[α, γ]`` is the unit vector ``n_αγ`` towards supporter ``γ``.
    duals : (N, d, d)
        ``duals[α, γ] · F = <F | n_αγ>_α``; ``duals[α] @ directions[α].T`` is the identity.
    lengths : (N, d)
        ``R_αγ``.
    forces : (N, d)
        The normal forces the network carries on those supporting contacts.
    valid : (N,) bool
        Free grains with ``d`` supporters whose directions are linearly independent.
    """

    directions: np.ndarray
    duals: np.ndarray
    lengths: np.ndarray
    forces: np.ndarray
    valid: np.ndarray

    @property
    def passed_forces(self) -> np.ndarray:
        """(N, d) ``F_α = Σ_γ f_αγ n_αγ``: the force each grain passes to its supporters."""
        return np.einsum("ag,agk->ak", self.forces, self.directions)

    def nnR(self) -> np.ndarray:
        """(N, d, d, d) ``n^i_αγ n^j_αγ R_αγ`` indexed ``[α, γ, i, j]``."""
        n = self.directions
        return n[..., :, None] * n[..., None, :] * self.lengths[..., None, None]

    def grain_tau(self) -> np.ndarray:
        """(N, d, d, d) per-grain ``Σ_γ <n_αγ|^k n^i n^j R`` indexed ``[α, k, i, j]`` (zero where invalid)."""
        t = np.einsum("agk,agij->akij", self.duals, self.nnR())
        t[~self.valid] = 0.0
        return t

    def grain_stress(self, F) -> np.ndarray:
        """(N, d, d) ``Σ_γ <F_α|n_αγ> n^i n^j R`` for forces ``F`` (N, d) or one force (d,)."""
        F = np.broadcast_to(np.asarray(F, float), self.lengths.shape)
        f = np.einsum("agk,ak->ag", self.duals, F)
        s = np.einsum("ag,agij->aij", f, self.nnR())
        s[~self.valid] = 0.0
        return s


def dual_basis(network: ContactNetwork, support: Support, cond_max: float = 1e8) -> DualBasis:
    """Batched dual bases of every grain's supporting contacts.

    Parameters
    ----------
    network, support
        ``support.kind``/``support.index`` name each grain's ``d`` supporting contacts.
    cond_max : float
        Grains whose unit supporting directions span a volume ``|det| < 1 / cond_max`` are marked invalid
        (degenerate supports).

    Returns
    -------
    DualBasis

    Notes
    -----
    Paper §4: ``f_αγ = <F_α | n_αγ>_α`` with ``<n_αγ | n_αγ'>_α = δ_γγ'``. With ``A_α`` the ``d × d`` matrix
    whose columns are the ``n_αγ``, ``F = A f`` and so ``f = A^{-1} F``: the dual vectors are the rows of
    ``A^{-1}``. One batched ``numpy.linalg`` call: cost ``O(M d^3)``.
    """
    N, d = network.n_grains, network.dim
    kind, index = np.asarray(support.kind), np.asarray(support.index)
    if kind.shape != (N, d):
        raise InputError(f"support.kind.shape={kind.shape}; expected shape = ({N}, {d}) for this network "
                         f"(was the support graph built for another file?)")
    n = np.zeros((N, d, d))
    R = np.zeros((N, d))
    f = np.zeros((N, d))
    g = kind == SupportKind.CONTACT
    if g.any():
        c = index[g]
        if c.max() >= network.n_contacts or c.min() < 0:
            raise InputError(f"support.index names contact {c.max()}; the network has {network.n_contacts}")
        rows = np.nonzero(g)[0]
        sgn = np.where(network.pairs[c, 0] == rows, 1.0, -1.0)  # normals point i -> j; we want α -> γ
        n[g] = sgn[:, None] * network.normals[c]
        R[g] = np.linalg.norm(network.branch_vectors[c], axis=1)
        f[g] = network.normal_forces[c]
    w = kind == SupportKind.WALL
    if w.any():
        c = index[w]
        if c.max() >= network.n_walls or c.min() < 0:
            raise InputError(f"support.index names wall contact {c.max()}; the network has {network.n_walls}")
        rows = np.nonzero(w)[0]
        n[w] = network.wall_normals[c]
        R[w] = network.radii[rows]  # centre to contact point (overlap neglected)
        f[w] = network.wall_normal_forces[c]
    valid = np.all(kind != SupportKind.NONE, axis=1) & ~network.fixed
    A = np.swapaxes(n, 1, 2)  # columns are the supporting directions
    A_ok = np.where(valid[:, None, None], A, np.eye(d))
    # columns are unit vectors, so |det A| is the volume they span: a cheap stand-in for 1 / condition number
    det = np.abs(np.linalg.det(A_ok))
    valid &= np.isfinite(det) & (det > 1.0 / cond_max)
    A_ok[~valid] = np.eye(d)
    D = np.linalg.inv(A_ok)
    D[~valid] = 0.0
    return DualBasis(n, D, R, f, valid)


# ---------------------------------------------------------------------------------------------- regions
def resolve_region(network: ContactNetwork, region) -> Region:
    """``"bulk"``, ``"all"`` or a :class:`Region` (from ``regions.box_region`` / ``slab_regions`` / ``kernel_region``)."""
    if isinstance(region, Region):
        if region.weights.shape != (network.n_grains,):
            raise InputError(f"region weights have shape {region.weights.shape}; expected ({network.n_grains},)")
        return region
    if region == "bulk":
        return bulk_region(network)
    if region == "all":
        return all_region(network)
    raise InputError(f"region={region!r}; expected 'bulk', 'all' or a Region (regions.box_region, slab_regions, "
                     f"kernel_region)")


# ---------------------------------------------------------------------------------------------- tau
@dataclass
class GeometricTensor:
    """``tau`` (d, d, d) indexed ``[k, i, j]``, number density ``rho``, and the grains averaged over."""

    tau: np.ndarray
    rho: float
    weight: float
    volume: float
    n_grains: int
    region: str


def geometric_tensor(network: ContactNetwork, support: Support, region="bulk", basis: DualBasis | None = None):
    """The geometric tensor ``τ^kij`` and number density ``ρ`` of a region (paper Eq. (tau)).

    Parameters
    ----------
    network, support
    region : "bulk", "all" or Region
        Grain weights; ``τ`` is their weighted mean of ``Σ_γ <n_αγ|^k n^i n^j R``; ``ρ = Σ w / V``.
    basis : DualBasis, optional
        Reuse a computed :func:`dual_basis`.

    Returns
    -------
    GeometricTensor
    """
    basis = dual_basis(network, support) if basis is None else basis
    reg = resolve_region(network, region)
    w = np.where(basis.valid, reg.weights, 0.0)
    W = float(w.sum())
    if W <= 0:
        raise InputError(f"region {reg.name!r} holds no supported free grain: choose a larger region")
    tau = np.einsum("a,akij->kij", w, basis.grain_tau()) / W
    return GeometricTensor(tau, W / reg.volume, W, reg.volume, int(np.count_nonzero(w)), reg.name)


# ---------------------------------------------------------------------------------------------- mean field
@dataclass
class MeanField:
    """Measured and mean-field stress of one region (paper §4).

    ``sigma_support``: the paper's stress (support contacts, assigned to the supported grain);
    ``sigma_meanfield = ρ F̄^k τ^kij``; ``sigma_love``: Love stress of all contacts (tangential included),
    each contact shared by its grains (or by its branch fraction in a box region);
    ``ansatz_ratio`` = |sigma_support - sigma_meanfield| / |sigma_meanfield| (the paper's validity
    inequality); ``meanfield_error`` = |sigma_love - sigma_meanfield| / |sigma_meanfield|.

    The two differ: the Ansatz ratio puts each contact at its supported grain, so a soft-mode force
    oscillation between neighbouring rows shows in it even over whole cells of a periodic lattice, where
    the Love stress is exactly the mean-field one (Fig. 3 lattice, tests). Under a load gradient (gravity)
    ``meanfield_error`` also holds the half-bond offset between the two assignments, ``O(bond / region)``.
    """

    region: str
    tau: np.ndarray
    rho: float
    force_mean: np.ndarray
    sigma_support: np.ndarray
    sigma_meanfield: np.ndarray
    sigma_love: np.ndarray
    ansatz_ratio: float
    n_grains: int
    meanfield_error: float = float("nan")


def mean_field(network: ContactNetwork, support: Support, region="bulk", basis: DualBasis | None = None) -> MeanField:
    """Mean-field stress ``ρ F̄^k τ^kij`` beside the measured stress, and the Ansatz ratio, for a region.

    Notes
    -----
    ``F_α`` is taken from the network's forces on the supporting contacts, ``F_α = Σ_γ f_αγ n_αγ``; for a
    unidirectional solve this is the external plus incoming force of the paper. Then
    ``V sigma_support = Σ_α w_α Σ_γ <F_α|n> n n R`` exactly, and replacing ``F_α`` by the weighted mean
    ``F̄`` gives ``V ρ F̄^k τ^kij`` (Eq. (constitutive)). The ratio is the paper's validity inequality.
    """
    basis = dual_basis(network, support) if basis is None else basis
    reg = resolve_region(network, region)
    gt = geometric_tensor(network, support, reg, basis)
    w = np.where(basis.valid, reg.weights, 0.0)
    F = basis.passed_forces
    Fbar = (w[:, None] * F).sum(axis=0) / gt.weight
    s_sup = np.einsum("a,aij->ij", w, basis.grain_stress(F)) / reg.volume
    s_mf = gt.rho * np.einsum("k,kij->ij", Fbar, gt.tau)
    nm = np.linalg.norm(s_mf)
    ratio = float(np.linalg.norm(s_sup - s_mf) / nm) if nm > 0 else float("nan")
    s_love = love_stress(network, reg)
    err = float(np.linalg.norm(s_love - s_mf) / nm) if nm > 0 else float("nan")
    return MeanField(reg.name, gt.tau, gt.rho, Fbar, s_sup, s_mf, s_love, ratio, gt.n_grains, err)


# ---------------------------------------------------------------------------------------------- 2D null stress
@dataclass
class NullStress:
    """The 2D null-stress law of ``τ`` (paper §4.1).

    Attributes
    ----------
    sigma1, sigma2 : (2, 2)   ``[sigma_k]^ij = τ^kij``
    u : (2, 2)                symmetric; ``sigma^ij u^ij = 0`` for every ``sigma = F_1 sigma_1 + F_2 sigma_2``
    angles_deg : (2,)         characteristic directions from the downward vertical (NaN if elliptic)
    directions : (2, 2)       unit downward vectors along them
    hyperbolic : bool         ``det u < 0``: two real characteristics
    """

    sigma1: np.ndarray
    sigma2: np.ndarray
    u: np.ndarray
    angles_deg: np.ndarray
    directions: np.ndarray
    hyperbolic: bool


def _u_tensor(s1, s2):
    """``u`` from the 2×2 minors of ``(sigma^xx, sigma^yy, sigma^xy)`` of ``s1, s2`` (paper, eq. after (null)).

    Works on stacks: ``s1, s2`` of shape ``(..., 2, 2)``.
    """
    a1, b1, c1 = s1[..., 0, 0], s1[..., 1, 1], s1[..., 0, 1]
    a2, b2, c2 = s2[..., 0, 0], s2[..., 1, 1], s2[..., 0, 1]
    uxx = b1 * c2 - c1 * b2          # |s1yy s2yy; s1xy s2xy|
    uyy = c1 * a2 - a1 * c2          # |s1xy s2xy; s1xx s2xx|
    mxy = a1 * b2 - b1 * a2          # |s1xx s2xx; s1yy s2yy|: coefficient of sigma^xy in the determinant
    u = np.empty(s1.shape)
    u[..., 0, 0], u[..., 1, 1] = uxx, uyy
    u[..., 0, 1] = u[..., 1, 0] = 0.5 * mxy  # sigma^ij u^ij counts u^xy twice (paper §4.1; docs/conventions.md)
    return u


def _characteristics(u):
    """Null directions of the quadratic form ``u`` as downward unit vectors and angles from the vertical."""
    lam, V = np.linalg.eigh(u)
    if not (lam[0] < 0 < lam[1]) and not (np.isclose(lam[0], 0) or np.isclose(lam[1], 0)):
        return np.full(2, np.nan), np.full((2, 2), np.nan), False
    a, b = np.sqrt(max(lam[1], 0.0)), np.sqrt(max(-lam[0], 0.0))
    if a == 0 and b == 0:  # u = 0: the law constrains nothing, so there are no characteristics
        return np.full(2, np.nan), np.full((2, 2), np.nan), False
    E = np.array([a * V[:, 0] + b * V[:, 1], a * V[:, 0] - b * V[:, 1]])
    E /= np.linalg.norm(E, axis=1, keepdims=True)
    E *= np.where(E[:, 1] > 0, -1.0, 1.0)[:, None]  # point downwards
    # angle from the downward vertical; a horizontal characteristic is +90°
    th = np.degrees(np.arctan2(E[:, 0], -E[:, 1]))
    th = np.where(th <= -90 + 1e-12, th + 180, th)
    E[np.isclose(np.abs(th), 90.0)] = np.abs(E[np.isclose(np.abs(th), 90.0)])
    order = np.argsort(th)
    return th[order], E[order], bool(lam[0] < 0 < lam[1])


def null_stress(tau) -> NullStress:
    """The null-stress tensor ``u`` and the characteristic directions of a 2D geometric tensor (§4.1)."""
    tau = np.asarray(tau, float)
    if tau.shape != (2, 2, 2):
        raise InputError(f"tau.shape={tau.shape}; the null-stress law is two-dimensional: expected (2, 2, 2)")
    s1, s2 = tau[0], tau[1]
    u = _u_tensor(s1, s2)
    th, E, hyp = _characteristics(u)
    return NullStress(s1, s2, u, th, E, hyp)


def violation(sigma, u) -> np.ndarray:
    """Normalised violation ``|sigma:u| / (|sigma| |u|)`` (Frobenius), vectorised over leading axes."""
    sigma = np.asarray(sigma, float)
    u = np.asarray(u, float)
    num = np.abs(np.einsum("...ij,...ij->...", sigma, u))
    den = np.linalg.norm(sigma, axis=(-2, -1)) * np.linalg.norm(u, axis=(-2, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / den, np.nan)


# ---------------------------------------------------------------------------------------------- axial
@dataclass
class Axial:
    """``λ = τ^011 / τ^000`` of the axisymmetric part of ``τ`` (paper §4.2).

    ``deviation`` = |τ - τ_axi| / |τ|, with ``τ_axi`` the projection on ``n n n``, ``n δ`` and
    ``δ n + n δ`` (``n`` vertical); ``lambda_axes`` the raw ``τ^0aa / τ^000`` per horizontal axis.
    """

    lam: float
    cone_half_angle_deg: float
    deviation: float
    lambda_axes: np.ndarray
    tau_axisymmetric: np.ndarray


def axial(tau) -> Axial:
    """Wave speed squared ``λ``, cone half-angle ``atan √λ`` and the deviation of ``τ`` from axial symmetry.

    Examples
    --------
    Monodisperse disks stacked on a flat floor, each on two supporters at ±30° (paper §4.2): ``λ = tan² 30°``.

    >>> from nullstress.packing.lattices import triangular_lattice
    >>> net, sup = triangular_lattice(8, 8)
    >>> ax = axial(geometric_tensor(net, sup).tau)
    >>> round(ax.lam, 12), round(ax.cone_half_angle_deg, 9)
    (0.333333333333, 30.0)
    """
    tau = np.asarray(tau, float)
    d = tau.shape[0]
    if tau.shape != (d, d, d) or d not in (2, 3):
        raise InputError(f"tau.shape={tau.shape}; expected (d, d, d) with d = 2 or 3")
    nv = np.zeros(d)
    nv[-1] = 1.0
    I = np.eye(d)
    B = [np.einsum("k,i,j->kij", nv, nv, nv), np.einsum("k,ij->kij", nv, I),
         np.einsum("ki,j->kij", I, nv) + np.einsum("kj,i->kij", I, nv)]
    M = np.array([[np.sum(a * b) for b in B] for a in B])
    c = np.linalg.solve(M, [np.sum(a * tau) for a in B])
    t_axi = sum(ci * b for ci, b in zip(c, B))
    nt = np.linalg.norm(tau)
    dev = float(np.linalg.norm(tau - t_axi) / nt) if nt > 0 else float("nan")
    v = d - 1
    lam = float(t_axi[v, 0, 0] / t_axi[v, v, v]) if t_axi[v, v, v] != 0 else float("nan")
    lam_axes = np.array([tau[v, a, a] / tau[v, v, v] for a in range(d - 1)]) if tau[v, v, v] != 0 else np.full(d - 1, np.nan)
    cone = float(np.degrees(np.arctan(np.sqrt(lam)))) if lam >= 0 else float("nan")
    return Axial(lam, cone, dev, lam_axes, t_axi)


# ---------------------------------------------------------------------------------------------- predicted response
@dataclass
class RayResponse:
    """2D continuum response of a null-stress medium to a point force (paper §4.1, §6.4).

    The force ``F`` at height ``h`` above the floor splits as ``F = a_ξ e_ξ + a_η e_η`` along the downward
    characteristic directions; each part travels unchanged along its ray and reaches the floor at
    ``x0 + h tan θ``. ``floor_forces[k]`` is the force ray ``k`` delivers to the floor (``a_k e_k``).
    """

    angles_deg: np.ndarray
    directions: np.ndarray
    amplitudes: np.ndarray
    offsets: np.ndarray
    floor_forces: np.ndarray
    height: float
    x0: float

    def profile(self, x, width: float, component: int = 1):
        """Floor load per unit length at ``x``, smoothed by a Gaussian of standard deviation ``width``.

        ``component=1`` gives the downward load ``-F^y`` delivered (integrates to ``-F^y``), ``0`` the
        horizontal force ``F^x``. Rays that never reach the floor (horizontal) are left out.
        """
        x = np.asarray(x, float)
        if not width > 0:
            raise InputError(f"width must be > 0 (got {width}); the bare profile is a sum of delta peaks")
        out = np.zeros_like(x)
        sgn = -1.0 if component == 1 else 1.0
        for off, Fk in zip(self.offsets, self.floor_forces):
            if np.isfinite(off):
                out += sgn * Fk[component] * np.exp(-0.5 * ((x - self.x0 - off) / width) ** 2) / (np.sqrt(2 * np.pi) * width)
        return out


def predict_rays(tau_or_angles, height: float, force=(0.0, -1.0), x0: float = 0.0) -> RayResponse:
    """Two-ray response of a 2D null-stress medium: peaks at ``h tan θ_ξ`` and ``h tan θ_η``.

    Parameters
    ----------
    tau_or_angles : (2, 2, 2) geometric tensor, or the two characteristic angles in degrees
    height : float
        Height ``h`` of the source above the floor.
    force : (2,)
        The applied force (default unit downward).
    """
    a = np.asarray(tau_or_angles, float)
    if a.shape == (2, 2, 2):
        ns = null_stress(a)
        if not ns.hyperbolic and not np.all(np.isfinite(ns.angles_deg)):
            raise InputError("tau gives an elliptic u (det u > 0): no real characteristics, no ray response")
        th, E = ns.angles_deg, ns.directions
    elif a.shape == (2,):
        th = a
        t = np.radians(a)
        E = np.stack([np.sin(t), -np.cos(t)], axis=1)
    else:
        raise InputError(f"expected tau (2, 2, 2) or two angles in degrees; got shape {a.shape}")
    if not height >= 0:
        raise InputError(f"height must be >= 0; got {height}")
    F = np.asarray(force, float)
    amp = np.linalg.solve(E.T, F)  # F = Σ a_k e_k
    with np.errstate(over="ignore"):
        off = np.where(np.isclose(np.abs(th), 90.0), np.inf, height * np.tan(np.radians(th)))
    return RayResponse(np.asarray(th), E, amp, off, amp[:, None] * E, float(height), float(x0))


def floor_profile_2d(tau_or_angles, height, x, width, force=(0.0, -1.0), x0=0.0, component=1):
    """Predicted 2D floor load profile at ``x`` for a point force at ``(x0, height)`` (see :func:`predict_rays`)."""
    return predict_rays(tau_or_angles, height, force, x0).profile(x, width, component)


def floor_profile_3d(lam: float, height: float, r, width: float, force: float = 1.0, n_k: int | None = None):
    """Predicted 3D floor pressure ``p(r)`` (per unit area) under a vertical point force, smoothed.

    The axisymmetric medium obeys ``∂_t² sigma^00 = λ ∇_a² sigma^00`` with depth ``t`` as time (§4.2). A
    vertical point force gives the initial data ``sigma^00 = F δ²(r)``, ``∂_t sigma^00 = -∂_a sigma^a0 = 0``,
    so ``sigma^00 = F ∂_t G`` with the 2+1 Green function ``G = θ(ct - r) / (2π c √(c²t² - r²))``,
    ``c = √λ``: a ring at ``r = √λ h`` with a negative interior, total load ``F``. Smoothed by a 2D Gaussian
    of width ``w`` it is the Hankel integral
    ``p(r) = (F / 2π) ∫_0^∞ k J_0(k r) cos(c k h) exp(-k² w² / 2) dk``, evaluated by quadrature.

    Returns
    -------
    p : array like ``r``, with ``2π ∫ p(r) r dr = force``.
    """
    from scipy.special import j0
    if not (width > 0 and lam >= 0 and height >= 0):
        raise InputError(f"need width > 0, lam >= 0, height >= 0; got width={width}, lam={lam}, height={height}")
    r = np.asarray(r, float)
    c = np.sqrt(lam)
    kmax = 9.0 / width
    span = c * height + float(np.max(np.abs(r), initial=0.0)) + width
    from scipy.integrate import simpson
    # ~16 points per radian of the fastest oscillation, Simpson's rule
    n = int(n_k or max(2001, int(np.ceil(kmax * span * 16.0 / np.pi)) + 1))
    n += (n + 1) % 2
    k = np.linspace(0.0, kmax, n)
    integrand = k * np.cos(c * k * height) * np.exp(-0.5 * (k * width) ** 2)
    p = simpson(j0(np.multiply.outer(r, k)) * integrand, x=k, axis=-1)
    return force * p / (2 * np.pi)


def predicted_floor_bins(tau, height: float, bins, force=None):
    """Predicted floor load per bin per unit applied force, binned like ``isostatic.floor_profile``.

    Parameters
    ----------
    tau : (d, d, d)
        Geometric tensor of the pack (bulk).
    height : float
        Source height above the floor, in the units of ``bins`` (``floor_profile`` uses mean diameters).
    bins : array
        2D: edges of the signed horizontal offset; 3D: edges of the radial distance.
    force : (d,), optional
        2D only (default straight down); 3D is for a vertical force.

    Returns
    -------
    (len(bins) - 1,) array
        2D: each ray's downward load ``a_k e_k^y`` in the bin holding ``h tan θ_k``. 3D: the exact annulus
        integral of ``sigma^00 = ∂_t G`` (§4.2, 2+1 wave equation, ``c = √λ``, ``t = h``): the load within
        radius ``R`` is ``C(R) = 1 - c t / √(c²t² - R²)`` inside the cone and 1 beyond, so annuli inside
        the cone are negative, the annulus holding ``r = c t`` carries the positive ring, and annuli
        outside nothing; bins from 0 sum to 1.
    """
    tau = np.asarray(tau, float)
    bins = np.asarray(bins, float)
    d = tau.shape[0]
    out = np.zeros(len(bins) - 1)
    if d == 2:
        F = np.array([0.0, -1.0]) if force is None else np.asarray(force, float)
        rr = predict_rays(tau, height, F / max(abs(F[1]), 1e-300))
        for off, Fk in zip(rr.offsets, rr.floor_forces):
            k = np.searchsorted(bins, off, side="right") - 1
            if np.isfinite(off) and 0 <= k < len(out):
                out[k] += -Fk[1]
        return out
    ct = np.sqrt(axial(tau).lam) * float(height)
    if ct > 0 and np.any(np.abs(bins - ct) < 1e-9 * ct):
        raise InputError(f"the predicted ring r = {ct:g} lies on a bin edge, where the binned Green function is "
                         f"singular: shift the bins")
    # load within radius R: C(R) = 1 - ct / sqrt(c²t² - R²) inside the cone, 1 beyond (∂_t of ∫ G dA)
    with np.errstate(divide="ignore", invalid="ignore"):
        C = np.where(bins < ct, 1.0 - ct / np.sqrt(np.maximum(ct**2 - bins**2, 1e-300)), 1.0)
    C = np.where(bins < 0, 0.0, C)
    return np.diff(C)


# ---------------------------------------------------------------------------------------------- summary
def ensure_forces(network: ContactNetwork, support: Support | None = None):
    """The network itself if it carries forces, else its self-weight forces: ``(network, how)``.

    A geometric pack (e.g. fresh from sequential deposition) has no forces. They come from the
    unidirectional solve on ``support`` (paper §4, ``how="propagated"``), or, if the support graph has
    loops (§6.1) or is not given, from ``isostatic.solve_forces`` (``how="solved (<status>)"``).
    """
    if np.any(network.normal_forces) or np.any(network.wall_normal_forces):
        return network, "file"
    from . import isostatic
    from .errors import LoopError
    if support is not None:
        try:
            r = isostatic.propagate(network, support)
            return network.with_forces(r.normal_forces, r.wall_normal_forces), "propagated"
        except LoopError:
            pass
    r = isostatic.solve_forces(network)
    return network.with_forces(r.normal_forces, r.wall_normal_forces), f"solved ({r.status})"


def analyse(network: ContactNetwork, support: Support, n_slabs: int = 4, margin: float = 3.0) -> dict:
    """Everything ``nullstress meanfield`` prints: τ, ρ, λ, angles, Ansatz ratio, bulk and per slab.

    A network without forces (e.g. fresh from geometric deposition) gets its self-weight forces first
    (:func:`ensure_forces`; ``"forces"`` in the result says how). The bulk is
    :func:`nullstress.regions.bulk_region` with ``margin`` mean diameters. ``support_loop_grains`` counts the
    grains on closed loops of the support graph; with any, ``lambda_defined`` is False: the paper's λ (§4)
    presumes forces passed down a loop-free graph, and a report must not average it (the value is kept).
    """
    from . import isostatic
    network, forces = ensure_forces(network, support)
    basis = dual_basis(network, support)
    on_loops = int(isostatic.loop_statistics(network, support).get("on_loops", 0))
    out = {"dim": network.dim, "support_rule": support.rule, "forces": forces,
           "supported_grains": int(basis.valid.sum()), "free_grains": network.n_free,
           "support_loop_grains": on_loops,
           # §4's λ is the mean field of forces passed down a loop-free support graph; on a graph with loops
           # it is a number of the geometry only, and averaging it over packs means nothing
           "lambda_defined": on_loops == 0}

    def one(region):
        mf = mean_field(network, support, region, basis)
        ax = axial(mf.tau)
        s = {"region": mf.region, "region_grains": mf.n_grains, "rho": mf.rho, "tau": mf.tau, "lambda": ax.lam,
             "cone_half_angle_deg": ax.cone_half_angle_deg, "axial_deviation": ax.deviation,
             "ansatz_ratio": mf.ansatz_ratio, "meanfield_error": mf.meanfield_error, "force_mean": mf.force_mean, "sigma_support": mf.sigma_support,
             "sigma_meanfield": mf.sigma_meanfield, "sigma_love": mf.sigma_love}
        if network.dim == 2:
            ns = null_stress(mf.tau)
            s["angles_deg"] = ns.angles_deg
            s["hyperbolic"] = ns.hyperbolic
            s["u"] = ns.u
            s["violation_love"] = float(violation(mf.sigma_love, ns.u))
        else:
            s["angles_deg"] = np.array([-ax.cone_half_angle_deg, ax.cone_half_angle_deg])
        return s

    bulk = one(bulk_region(network, margin))
    out.update({k: v for k, v in bulk.items() if k != "region"})
    out["slabs"] = [one(r) for r in slab_regions(network, n_slabs)]
    return out


# ---------------------------------------------------------------------------------------------- fields
def meanfield_fields(network: ContactNetwork, support, grid: Grid, width: float, kernel: str = "gaussian"):
    """Coarse-grained paper stress, τ, F̄ and ``ρ F̄^k τ^kij`` on ``grid`` (paper Eqs. (sigma.of.n), (constitutive)).

    Each grain's ``Σ_γ <n|^k n n R`` and ``F_α`` are deposited at its centre (the paper's
    ``δ(x_α - x)``), so ``ρτ`` and ``ρF̄`` are kernel averages and ``sigma_meanfield = (ρF̄)^k (ρτ)^kij / ρ``.
    """
    d = network.dim
    b = dual_basis(network, support)
    v = b.valid
    F = b.passed_forces
    vals = np.hstack([np.ones((v.sum(), 1)), F[v], b.grain_tau()[v].reshape(-1, d**3),
                      b.grain_stress(F)[v].reshape(-1, d * d)])
    dep = np.moveaxis(deposit(grid, network.positions[v], vals, width, kernel), 0, -1)
    rho = dep[..., 0]
    ok = rho > 1e-3 * rho.max()
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(ok, 1.0 / rho, np.nan)
    Fbar = dep[..., 1:1 + d] * inv[..., None]
    rtau = dep[..., 1 + d:1 + d + d**3].reshape(grid.shape + (d, d, d))
    tau = rtau * inv[..., None, None, None]
    s_sup = dep[..., 1 + d + d**3:].reshape(grid.shape + (d, d))
    s_mf = np.einsum("...k,...kij->...ij", Fbar, rtau)
    return {"sigma_support": s_sup, "sigma_meanfield": s_mf, "tau": tau, "force_mean": Fbar,
            "support_density": rho}


def to_tree(network: ContactNetwork, width: float, cells, *, kernel="gaussian", walls="point", support=None,
                source=""):
    """:func:`nullstress.stress.to_tree` plus, with a ``support``, the mean-field fields of §4.

    Adds ``sigma_support``, ``sigma_meanfield``, ``tau``, ``force_mean`` (:func:`meanfield_fields`) and, in
    2D, ``violation`` = ``|sigma:u| / (|sigma| |u|)`` with ``u`` from the local ``τ`` (§4.1), NaN where the
    support density is under half its maximum; the summary gains ``violation_median`` and ``support_rule``.
    """
    f = coarse_grain(network, width, cells, kernel=kernel, walls=walls)
    tree, summary = _stress.to_tree(network, width, cells, kernel=kernel, walls=walls, source=source, field=f)
    if support is None:
        return tree, summary
    fields = tree["fields"]
    mfd = meanfield_fields(network, support, f.grid, width, kernel)
    fields.update({k: v for k, v in mfd.items() if k != "support_density"})
    if network.dim == 2:
        u = _u_tensor(mfd["tau"][..., 0, :, :], mfd["tau"][..., 1, :, :])
        vio = violation(0.5 * (f.sigma + np.swapaxes(f.sigma, -1, -2)), u)
        vio = np.where(mfd["support_density"] > 0.5 * np.nanmax(mfd["support_density"]), vio, np.nan)
        fields["violation"] = vio
        summary["violation_median"] = float(np.nanmedian(vio)) if np.isfinite(vio).any() else float("nan")
    summary["support_rule"] = support.rule
    tree["summary"]["attrs"].update({k: summary[k] for k in ("violation_median", "support_rule") if k in summary})
    return tree, summary
