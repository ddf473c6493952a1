"""The finite-layer elastic reference: a point force inside an elastic layer on a rigid floor (paper §6.2, §6.4).

The paper's alternative to the light cone is elastic spreading (§6.2, §6.4): one broad peak under the
force. A source inside a pack of height ``H`` sits in a *finite* layer above a rigid floor, not on the
surface of a half-plane, so Flamant's profile is the wrong reference there. This module solves the same
geometry with finite elements (`scikit-fem <https://scikit-fem.readthedocs.io>`_, P2 triangles, plane
strain): a layer ``0 <= y <= H`` of width ``W`` with periodic sides, a free top, a rigid floor at ``y = 0``
and a downward point force ``F`` at ``(0, h)``; it returns the floor load profile in the units of
:mod:`nullstress.response`.

Periodic sides by symmetry: for a vertical force at ``x = 0`` in a medium that is symmetric under
``x -> -x`` (isotropic, or orthotropic with axes along x and y, as the packs' axial symmetry §4.2 implies),
the periodic solution is even about ``x = 0`` and, by periodicity, about ``x = ±W/2``. So the periodic layer
is exactly the strip ``|x| <= W/2`` with ``u_x = 0`` and no shear traction on its sides.

Floors: ``"stick"`` (``u = 0``, a bonded rigid floor) or ``"slip"`` (``u_y = 0``, no shear traction: a
frictionless floor, as under the frictionless packs). The floor load is the reaction ``(K u)_y`` at the
floor's degrees of freedom, divided by ``F``: it sums to 1 exactly (the side walls carry no vertical force
and the top is free).

Moduli in Voigt form ``(C11, C22, C12, C66)``: ``σxx = C11 εxx + C12 εyy``, ``σyy = C12 εxx + C22 εyy``,
``σxy = 2 C66 εxy``. Isotropic plane strain with Poisson ratio ``ν``: ``C11 = C22 = λ + 2μ``, ``C12 = λ``,
``C66 = μ``. Only ratios matter: with tractions and fixed displacements only, the stress is independent of
the overall modulus scale. :func:`affine_moduli` gives the anisotropic moduli of a pack from its own contact
stiffnesses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .network import ContactNetwork

__all__ = ["LayerResponse", "isotropic_moduli", "affine_moduli", "layer_response", "flamant_stress",
           "AxisymmetricLayerResponse", "axisymmetric_layer_response", "boussinesq_stress"]


@dataclass(frozen=True)
class LayerResponse:
    """Floor response of an elastic layer to a unit downward point force at ``(0, h)``.

    Attributes
    ----------
    h, height, width : float
        Source height, layer height ``H`` and (periodic) width ``W``, in the caller's length unit.
    moduli : (4,) float
        ``(C11, C22, C12, C66)``.
    floor : str
        ``"stick"`` or ``"slip"``.
    floor_offsets : (n, 1) float
        Horizontal position of each floor degree of freedom (the source is at 0).
    floor_loads : (n,) float
        Vertical floor reaction at each, over ``F`` (sums to 1).
    above_fraction : float
        ``∫_{y > h} |σ| dA / ∫ |σ| dA`` (Frobenius norm of the stress change): zero for a pure light cone.
    n_dofs : int
    solution : the displacement vector and the basis (for :meth:`stress_at`).
    """

    h: float
    height: float
    width: float
    moduli: np.ndarray
    floor: str
    floor_offsets: np.ndarray
    floor_loads: np.ndarray
    above_fraction: float
    n_dofs: int
    _u: np.ndarray = None
    _basis: object = None

    @property
    def floor_sum(self) -> float:
        return float(self.floor_loads.sum())

    def floor_profile(self, edges, samples_per_bin=40) -> np.ndarray:
        """The floor-load density binned on ``edges`` (units of ``h``), in the units of
        :func:`nullstress.response.bin_profile` (``p h / F`` per unit ``X``): the bin average of the floor
        traction ``-σyy(x, 0)`` (from :meth:`stress_at`), sampled ``samples_per_bin`` times per bin.

        Binning :attr:`floor_loads` directly aliases the P2 vertex and mid-side weights when a bin holds
        only a few floor nodes; the traction is smooth. Bins beyond ``±W/2`` are not allowed.
        """
        e = np.asarray(edges, float)
        if e.ndim != 1 or len(e) < 2 or np.any(np.diff(e) <= 0):
            raise InputError(f"edges: expected increasing bin edges in units of h, got {edges!r}")
        if np.max(np.abs(e)) * self.h > self.width / 2 * (1 + 1e-9):
            raise InputError(f"edges reach |x| = {np.max(np.abs(e)) * self.h:g}, beyond the half width "
                             f"{self.width / 2:g}: use edges within ±W/(2h) = ±{self.width / (2 * self.h):g}")
        k = int(samples_per_bin)
        t = (np.arange(k) + 0.5) / k                                  # midpoints of k sub-intervals per bin
        X = (e[:-1, None] + np.diff(e)[:, None] * t[None, :]).ravel()
        p = -self.stress_at(np.vstack([X * self.h, np.zeros_like(X)]))[1]
        return p.reshape(len(e) - 1, k).mean(axis=1) * self.h

    def stress_at(self, points) -> np.ndarray:
        """``(σxx, σyy, σxy)`` (3, n) at ``points`` (2, n), from the L2 projection of the stress on P2 (per unit F)."""
        from skfem.helpers import sym_grad
        C11, C22, C12, C66 = self.moduli

        def stress(w):
            e = sym_grad(w["u"])
            return C11 * e[0, 0] + C12 * e[1, 1], C12 * e[0, 0] + C22 * e[1, 1], 2 * C66 * e[0, 1]
        pts = np.asarray(points, float).copy()
        neg = pts[0] < 0
        pts[0] = np.abs(pts[0])                       # the solved half; σxy is odd under x -> -x
        val = _projected(self._basis, self._u, stress, (0, 1, 2), pts)
        val[2] = np.where(neg, -val[2], val[2])
        return val


def _projected(basis, u, stress, components, points) -> np.ndarray:
    """The ``components`` of ``stress(w) -> tuple`` (a form of the displacement ``u`` on ``basis``), each L2
    projected on P2 and probed at ``points`` (2, n): ``(len(components), n)``; one mass factorisation."""
    from skfem import Basis, BilinearForm, ElementTriP2, LinearForm, asm
    from scipy.sparse.linalg import splu
    sb = Basis(basis.mesh, ElementTriP2(), intorder=4)
    lu = splu(asm(BilinearForm(lambda a, v, w: a * v), sb).tocsc())
    uh, probe = basis.interpolate(u), sb.probes(np.asarray(points, float))
    return np.array([probe @ lu.solve(asm(LinearForm(lambda v, w, c=c: stress(w)[c] * v), sb, u=uh))
                     for c in components])


def isotropic_moduli(poisson: float, young: float = 1.0) -> np.ndarray:
    """Plane-strain ``(C11, C22, C12, C66)`` of an isotropic solid, Poisson ratio ``0 <= ν < 1/2``."""
    nu = float(poisson)
    if not 0.0 <= nu < 0.5:
        raise InputError(f"poisson={poisson!r}: expected 0 <= ν < 0.5 (plane strain)")
    lam = young * nu / ((1 + nu) * (1 - 2 * nu))
    mu = young / (2 * (1 + nu))
    return np.array([lam + 2 * mu, lam + 2 * mu, lam, mu])


def affine_moduli(network: ContactNetwork, margin: float = 3.0, k_n=None) -> np.ndarray:
    """Affine (Born) moduli ``(C11, C22, C12, C66)`` of a 2D pack's bulk from its own contact stiffnesses.

    ``C_ijkl = (1/V) Σ_c k_n R_c² n_i n_j n_k n_l`` over the bulk contacts (weights and volume of
    :func:`nullstress.stress.bulk_region`), the normal-spring part of the stiffness matrix of
    :mod:`nullstress.stiffness` under a uniform strain. The non-affine relaxation and the prestress term are
    left out, so these are upper bounds whose *anisotropy* (``C22/C11``, ``C12/C66``) comes from the
    contact fabric; the floor profile depends only on those ratios. ``C1112`` and ``C2212`` (zero for a
    pack symmetric under ``x -> -x``) are dropped.
    """
    from . import stiffness, stress
    if network.dim != 2:
        raise InputError(f"affine_moduli: expected a 2D pack (plane strain); got dim = {network.dim}")
    if network.n_contacts == 0:
        raise InputError("affine_moduli: the pack has no contacts")
    kn = stiffness.stiffness_parameters(network, k_n=k_n, k_t=0.0, friction=0.0)[0]
    reg = stress.bulk_region(network, margin)
    w = 0.5 * (reg.weights[network.pairs[:, 0]] + reg.weights[network.pairs[:, 1]])
    n = network.normals
    R2 = np.einsum("ck,ck->c", network.branch_vectors, network.branch_vectors)
    c = w * kn * R2 / reg.volume
    nx, ny = n[:, 0], n[:, 1]
    return np.array([np.sum(c * nx**4), np.sum(c * ny**4), np.sum(c * nx**2 * ny**2), np.sum(c * nx**2 * ny**2)])


def flamant_stress(x, depth, force=1.0):
    """Flamant's ``σyy`` (compression positive) at depth ``depth`` below a surface point force on a half-plane:
    ``(2F/π) D³ / (x² + D²)²`` (PHYSICS.md "Reference solutions")."""
    x = np.asarray(x, float)
    return 2.0 * force / np.pi * depth**3 / (x**2 + depth**2) ** 2


def boussinesq_stress(r, depth, force=1.0):
    """Boussinesq's ``σzz`` (compression positive) at depth ``depth`` and radius ``r`` below a surface point
    force on an elastic half-space: ``(3F/2π) D³ / (r² + D²)^(5/2)``, independent of Poisson's ratio."""
    r = np.asarray(r, float)
    return 3.0 * force / (2 * np.pi) * depth**3 / (r**2 + depth**2) ** 2.5


def _graded(lo, hi, centre, fine, coarse, growth=1.2):
    """Nodes on ``[lo, hi]`` including ``centre``, spacing ``fine`` there growing by ``growth`` up to ``coarse``."""
    def side(length):
        pts, s, x = [], fine, 0.0
        while x + s < length - 0.5 * min(s, coarse):
            x += s
            pts.append(x)
            s = min(s * growth, coarse)
        pts.append(length)
        return np.array(pts)
    left = centre - side(centre - lo)[::-1] if centre > lo else np.zeros(0)
    right = centre + side(hi - centre) if hi > centre else np.zeros(0)
    return np.concatenate([left, [centre], right])


def _check(height, h, width, cell, floor):
    for name, v in (("height", height), ("h", h), ("width", width), ("cell", cell)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"layer_response: {name}={v!r}; expected a positive finite length")
    if not h <= height:
        raise InputError(f"layer_response: source height h={h:g} above the layer top H={height:g}; expected h <= H")
    if floor not in ("stick", "slip"):
        raise InputError(f"layer_response: floor={floor!r}; expected 'stick' (bonded) or 'slip' (frictionless)")


def layer_response(height, h, width, *, poisson=0.3, moduli=None, floor="stick", cell=1.0, fine=None,
                   growth=1.2) -> LayerResponse:
    """Solve the layer of height ``H = height`` and periodic width ``W = width`` with a unit downward force at
    ``(0, h)`` (P2 triangles on a graded tensor mesh) and return its floor profile.

    Parameters
    ----------
    poisson : float
        Isotropic plane strain (ignored if ``moduli`` is given).
    moduli : (4,) float, optional
        ``(C11, C22, C12, C66)``, e.g. from :func:`affine_moduli`; must be positive definite.
    cell : float
        Element size far from the source (also capped at ``h/4`` so the floor profile is resolved).
    fine : float, optional
        Element size at the source (default ``cell/20``); the mesh grows geometrically by ``growth``.

    Raises
    ------
    InputError
        On non-positive lengths, ``h > H``, an unknown floor, or moduli that are not positive definite.
    """
    from skfem import Basis, BilinearForm, ElementTriP2, ElementVector, Functional, MeshTri, asm, condense, solve
    from skfem.helpers import sym_grad
    height, h, width, cell = float(height), float(h), float(width), float(cell)
    _check(height, h, width, cell, floor)
    C = isotropic_moduli(poisson) if moduli is None else np.asarray(moduli, float).reshape(-1)
    if C.shape != (4,) or not (C[0] > 0 and C[1] > 0 and C[3] > 0 and C[0] * C[1] > C[2] ** 2):
        raise InputError(f"moduli={moduli!r}: expected (C11, C22, C12, C66) with C11, C22, C66 > 0 and "
                         "C11 C22 > C12² (positive definite)")
    coarse = min(cell, h / 4.0)
    fine = coarse / 20.0 if fine is None else float(fine)
    # the half layer 0 <= x <= W/2 with u_x = 0 on x = 0 (the mirror plane) carries half the force
    xs = _graded(0.0, width / 2, 0.0, fine, coarse, growth)
    ys = _graded(0.0, height, h, fine, coarse, growth)
    mesh = MeshTri.init_tensor(xs, ys)
    ib = Basis(mesh, ElementVector(ElementTriP2()), intorder=4)
    C11, C22, C12, C66 = C

    def sig(e):
        return (C11 * e[0, 0] + C12 * e[1, 1], C12 * e[0, 0] + C22 * e[1, 1], 2 * C66 * e[0, 1])

    @BilinearForm
    def a(u, v, w):
        eu, ev = sym_grad(u), sym_grad(v)
        sxx, syy, sxy = sig(eu)
        return sxx * ev[0, 0] + syy * ev[1, 1] + 2 * sxy * ev[0, 1]

    K = asm(a, ib)
    f = np.zeros(ib.N)
    tol = 1e-9 * max(width, height)
    vtx = int(np.argmin(np.hypot(mesh.p[0], mesh.p[1] - h)))
    f[ib.nodal_dofs[1, vtx]] = -0.5                      # half the unit push, downward
    flo = ib.get_dofs(lambda x: np.abs(x[1]) < tol)
    sides = ib.get_dofs(lambda x: (np.abs(x[0] - width / 2) < tol) | (np.abs(x[0]) < tol))
    fixed_floor_y = flo.all("u^2")
    fixed = np.concatenate([fixed_floor_y, sides.all("u^1")] + ([flo.all("u^1")] if floor == "stick" else []))
    fixed = np.unique(fixed)
    u = solve(*condense(K, f, D=fixed))
    reaction = K @ u - f
    # mirror: a degree of freedom on x = 0 stands for both halves of its support, one at x > 0 for itself
    # and its image at -x
    xf = ib.doflocs[0, fixed_floor_y]
    rf = reaction[fixed_floor_y]
    on = np.abs(xf) < tol
    loads = np.concatenate([2 * rf[on], rf[~on], rf[~on]])
    offs = np.concatenate([xf[on], xf[~on], -xf[~on]])[:, None]

    uh = ib.interpolate(u)

    def snorm(w, above):
        s = sig(sym_grad(w["u"]))
        n = np.sqrt(s[0] ** 2 + s[1] ** 2 + 2 * s[2] ** 2)
        return n * (w.x[1] > h) if above else n

    tot = asm(Functional(lambda w: snorm(w, False)), ib, u=uh)
    up = asm(Functional(lambda w: snorm(w, True)), ib, u=uh)
    return LayerResponse(h, height, width, C, floor, offs, loads, float(up / tot), int(ib.N), u, ib)


# ------------------------------------------------------------------------------------ 3D: axisymmetric
@dataclass(frozen=True)
class AxisymmetricLayerResponse:
    """Floor response of a 3D elastic layer to a unit downward point force on its axis at height ``h``.

    The layer is the cylinder ``0 <= r <= radius``, ``0 <= z <= height`` (see :func:`axisymmetric_layer_response`).

    Attributes
    ----------
    h, height, radius : float
    poisson : float
    floor : str
        ``"stick"`` or ``"slip"``.
    floor_sum : float
        The floor's total vertical reaction over ``F`` (1 up to round-off: the side carries no vertical force).
    n_dofs : int
    """

    h: float
    height: float
    radius: float
    poisson: float
    floor: str
    floor_sum: float
    n_dofs: int
    _u: np.ndarray = None
    _basis: object = None

    def stress_at(self, points, components=(0, 1, 2, 3)) -> np.ndarray:
        """``(σrr, σzz, σθθ, σrz)`` (or the ``components`` of it) at ``points`` (2, n) = ``(r, z)``, ``r >= 0``,
        from the L2 projection of the stress on P2 (per unit F; compression negative)."""
        lam, mu = _lame(self.poisson)
        return _projected(self._basis, self._u, lambda w: _axi_stress(w["u"], w.x[0], lam, mu), components, points)

    def floor_profile(self, edges, samples_per_annulus=40) -> np.ndarray:
        """The floor traction ``-σzz(r, 0) h² / F`` averaged (area-weighted) over the radial annuli ``edges``
        (units of ``h``): the units of a pack's radial profile (:func:`nullstress.response.bin_profile`,
        3D), so ``Σ p π (b² − a²)`` is the share of the push on the annuli. Annuli beyond ``radius`` are
        not allowed."""
        e = np.asarray(edges, float)
        if e.ndim != 1 or len(e) < 2 or e[0] < 0 or np.any(np.diff(e) <= 0):
            raise InputError(f"edges: expected increasing radial edges >= 0 in units of h, got {edges!r}")
        if e[-1] * self.h > self.radius * (1 + 1e-9):
            raise InputError(f"edges reach r = {e[-1] * self.h:g}, beyond the radius {self.radius:g}: use edges "
                             f"within radius/h = {self.radius / self.h:g}")
        k = int(samples_per_annulus)
        t = (np.arange(k) + 0.5) / k
        R = (e[:-1, None] + np.diff(e)[:, None] * t[None, :])             # (n_annuli, k), units of h
        p = -self.stress_at(np.vstack([R.ravel() * self.h, np.zeros(R.size)]), components=(1,))[0].reshape(R.shape)
        return (p * R).mean(axis=1) * np.diff(e) * 2 / (e[1:] ** 2 - e[:-1] ** 2) * self.h ** 2


def _lame(poisson):
    """Lamé's ``(λ, μ)`` for Young's modulus 1 (those of :func:`isotropic_moduli`, whose plane-strain
    ``C12 = λ``, ``C66 = μ``)."""
    C = isotropic_moduli(poisson)
    return float(C[2]), float(C[3])


def _axi_stress(u, r, lam, mu):
    """``(σrr, σzz, σθθ, σrz)`` of the axisymmetric displacement ``u = (u_r, u_z)`` at radius ``r``."""
    g = u.grad
    err, ezz, ett, grz = g[0][0], g[1][1], u[0] / r, g[0][1] + g[1][0]
    tr = err + ezz + ett
    return lam * tr + 2 * mu * err, lam * tr + 2 * mu * ezz, lam * tr + 2 * mu * ett, mu * grz


def axisymmetric_layer_response(height, h, radius, *, poisson=0.3, floor="stick", cell=1.0, fine=None,
                                growth=1.2) -> AxisymmetricLayerResponse:
    """The 3D elastic reference of the light-cone ring: a unit downward point force on the axis of an
    isotropic elastic cylinder ``r <= radius``, ``0 <= z <= height``, at ``z = h`` above a rigid floor; free
    top; the side ``r = radius`` on rollers (``u_r = 0``, no shear traction), standing in for the mirror
    planes of a periodic square cell of side ``W`` with ``radius = W/2`` (exact for the 2D strip,
    :func:`layer_response`; for the square cell an approximation that matters only at ``r ≈ W/2``).

    Axisymmetric P2 triangles on a graded ``(r, z)`` tensor mesh: the weak form ``∫ σ:ε r dr dz`` with the
    hoop strain ``u_r/r``, ``u_r = 0`` on the axis; the point force enters as ``F/(2π)`` on the axis node.

    Raises
    ------
    InputError
        On non-positive lengths, ``h > height``, an unknown floor, or ``poisson`` outside ``[0, 1/2)``.
    """
    from skfem import Basis, BilinearForm, ElementTriP2, ElementVector, MeshTri, asm, condense, solve
    height, h, radius, cell = float(height), float(h), float(radius), float(cell)
    _check(height, h, 2 * radius, cell, floor)
    lam, mu = _lame(poisson)
    coarse = min(cell, h / 4.0)
    fine = coarse / 20.0 if fine is None else float(fine)
    mesh = MeshTri.init_tensor(_graded(0.0, radius, 0.0, fine, coarse, growth),
                               _graded(0.0, height, h, fine, coarse, growth))
    ib = Basis(mesh, ElementVector(ElementTriP2()), intorder=4)

    @BilinearForm
    def a(u, v, w):
        r = w.x[0]
        su, ev = _axi_stress(u, r, lam, mu), (v.grad[0][0], v.grad[1][1], v[0] / r, v.grad[0][1] + v.grad[1][0])
        return (su[0] * ev[0] + su[1] * ev[1] + su[2] * ev[2] + su[3] * ev[3]) * r

    K = asm(a, ib)
    f = np.zeros(ib.N)
    vtx = int(np.argmin(np.hypot(mesh.p[0], mesh.p[1] - h)))
    f[ib.nodal_dofs[1, vtx]] = -1.0 / (2 * np.pi)
    tol = 1e-9 * max(radius, height)
    flo = ib.get_dofs(lambda x: np.abs(x[1]) < tol)
    axis_side = ib.get_dofs(lambda x: (np.abs(x[0]) < tol) | (np.abs(x[0] - radius) < tol))
    fixed_floor_z = flo.all("u^2")
    fixed = np.unique(np.concatenate([fixed_floor_z, axis_side.all("u^1")]
                                     + ([flo.all("u^1")] if floor == "stick" else [])))
    u = solve(*condense(K, f, D=fixed))
    reaction = K @ u - f
    return AxisymmetricLayerResponse(h, height, radius, float(poisson), floor,
                                     float(2 * np.pi * reaction[fixed_floor_z].sum()), int(ib.N), u, ib)
