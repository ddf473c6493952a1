"""Linear response of a static pack from its stiffness matrix (paper §6.2-§6.4).

A settled LAMMPS pack with the ``granular hooke`` normal law and the ``linear_history`` tangential law
answers a small extra force ``δF`` on its grains by small displacements ``u`` and rotations ``φ`` solving

    K q = δF,        q = (u_1, φ_1, u_2, φ_2, ...)  (free grains only; fixed grains do not move),

with ``K = -∂(contact forces and torques)/∂q`` evaluated in the current (prestressed) state. One sparse LU
factorisation of ``K`` then gives the response to any number of sources, one solve each.

Derivation (the incremental force law that LAMMPS integrates, linearised about the static state)
----------------------------------------------------------------------------------------------------
Contact ``c`` joins grain ``i`` (radius ``a``) and ``j`` (radius ``b``); ``n`` is the unit vector ``i -> j``,
``R = |x_j - x_i|``, ``P = I - n n``; ``f >= 0`` the compressive normal force and ``t`` the tangential force
on ``i`` (docs/conventions.md: the contact puts ``-f n + t`` on ``i`` and ``+f n - t`` on ``j``). Write
``du = u_j - u_i`` and ``w = a φ_i + b φ_j``.

* Normal law ``f = k_n δ``, ``δ = a + b - R``:  ``df = -k_n n·du``.
* The normal turns: ``dn = P du / R``. The force ``-f n`` on ``i`` therefore changes by ``-f dn = -(f/R) P du``.
  For a compressive ``f`` this is a *negative* (softening) geometric stiffness ``-(f/R) P`` on the relative
  displacement: a compressed pair buckles sideways more easily, exactly the Hessian term
  ``k_n δ ∂²δ/∂du²`` of ``½ k_n δ²``. ``R`` is the centre distance ``a + b - δ``, so the term is the same for
  grains of any radii ``a, b``: what the radii change is where the contact point sits (next item).
* The contact point is ``a n`` from ``i`` and ``-b n`` from ``j``. Its relative displacement (``j``'s material
  point minus ``i``'s) is ``Δ = du + n × w`` (a rigid rotation of ``i`` by ``φ_i`` moves its point by
  ``φ_i × a n``). The ``linear_history`` spring stores the tangential slip ``ξ`` of ``i`` relative to ``j``
  and puts ``t = -k_t ξ`` on ``i``, so ``dt = k_t P Δ``, plus the frame update by which LAMMPS projects the
  history onto the new tangent plane each step: ``dt_frame = -(t·dn) n = -n (t·du) / R``.
* Torques ``τ_i = a n × t`` and ``τ_j = b n × t`` (both arms point from the centre to the contact point),
  so ``dτ_i = a (dn × t + n × dt) = a [(k_t [n]× - [t]× P / R) du - k_t P w]`` and ``dτ_j = (b / a) dτ_i``.

Collecting, ``dF_i = A_u du + A_w w`` with ``A_u = k_n n n + (k_t - f/R) P - n t / R`` and ``A_w = k_t [n]×``;
``dF_j = -dF_i``. ``K`` is not symmetric when ``t != 0`` (the frame term), hence a general LU.

A flat wall is the same law with ``j`` fixed and ``R = ∞``: no geometric term, no frame term; ``n`` is the
wall normal (grain centre to contact point), ``du = -u_i``, ``w = a φ_i``. A contact with a fixed grain is an
ordinary contact whose fixed end has no degrees of freedom.

Frictionless packs (``friction == 0`` or ``k_t == 0``) carry no tangential force, so the rotations decouple
and are dropped. 2D packs are handled as 3D with one rotation (about ``z``) per disk.

Sliding contacts (``|t| = μ f``) would need a plastic incremental law; :func:`build` treats every contact as
sticking and reports how many sit within ``1e-6`` of the Coulomb limit (``StiffnessMatrix.n_sliding``).

Soft modes: rattlers and the free horizontal translation of a frictionless periodic pack make ``K``
singular. Rigid motions and rattler motions carry no force, so ``K`` is factorised with a tiny diagonal
shift ``η = regularisation × mean|diag K|``, the solution is refined against the unshifted ``K``, and the
relative residual ``|K q - δF| / |δF|`` is returned: a large residual means the load has a component on a
true soft mode (e.g. a horizontal push on a frictionless periodic pack resting on a frictionless floor).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import InputError, UnderdeterminedError
from .network import ContactNetwork

__all__ = ["StiffnessMatrix", "LinearResponse", "build", "stiffness_parameters"]


def _cross_matrix(v):
    """(n, 3, 3) matrices ``[v]×`` with ``[v]× w = v × w``."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1),
                     np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], 1)


def _pad3(a):
    """Embed 2D vectors in 3D (z = 0)."""
    a = np.asarray(a, float)
    if a.shape[-1] == 3:
        return a
    return np.concatenate([a, np.zeros(a.shape[:-1] + (1,))], axis=-1)


def stiffness_parameters(network: ContactNetwork, k_n=None, k_t=None, friction=None):
    """``(k_n, k_t, friction)`` from arguments, else from ``network.metadata``.

    Raises
    ------
    InputError
        If a value is neither given nor recorded in the metadata, or the pack's normal law is not hooke.
    """
    md = network.metadata
    law = md.get("normal_law", "hooke")
    if law != "hooke":
        raise InputError(f"the network's normal law is {law!r}: the stiffness matrix is for hooke contacts "
                         f"(f = k_n δ); make the pack with the hooke law")
    out = []
    for name, val, keys in (("k_n", k_n, ("k_n", "kn")), ("k_t", k_t, ("k_t", "kt")),
                            ("friction", friction, ("friction", "mu"))):
        if val is None:
            for k in keys:
                if k in md:
                    val = md[k]
                    break
        if val is None:
            if name == "k_t" and out[0] is not None and float(md.get("friction", md.get("mu", 0.0)) or 0) == 0:
                val = 0.0
            else:
                raise InputError(f"the network's metadata has no '{name}': pass {name}= explicitly (the LAMMPS "
                                 f"hooke/linear_history value used to make the pack)")
        out.append(float(val))
    if out[0] <= 0:
        raise InputError(f"k_n must be > 0; got {out[0]}")
    if out[1] < 0 or out[2] < 0:
        raise InputError(f"k_t and friction must be >= 0; got k_t={out[1]}, friction={out[2]}")
    return tuple(out)


@dataclass(frozen=True, eq=False)
class LinearResponse:
    """Response of a pack to one applied load, from :meth:`StiffnessMatrix.solve`.

    Attributes
    ----------
    displacements : (N, d) float
        Grain displacements (zero for fixed grains).
    rotations : (N, r) float
        Rotation increments (``r = 1`` in 2D, ``3`` in 3D; zeros for frictionless packs).
    normal_forces, tangential_forces : (Nc,), (Nc, d)
        Changes of the compressive normal force and of the tangential force on grain ``i``.
    wall_normal_forces, wall_tangential_forces : (Nw,), (Nw, d)
        Changes of every wall contact force.
    contact_force_changes, wall_force_changes : (Nc, d), (Nw, d)
        Change of the force *vector* each contact puts on its grain ``i`` (``-df n - f dn + dt``, the normal's
        turn included) and each wall contact on its grain (``-df_w n_w + dt_w``).
    residual : float
        ``|K q - δF| / |δF|`` against the unregularised matrix.
    """

    displacements: np.ndarray
    rotations: np.ndarray
    normal_forces: np.ndarray
    tangential_forces: np.ndarray
    wall_normal_forces: np.ndarray
    wall_tangential_forces: np.ndarray
    contact_force_changes: np.ndarray
    wall_force_changes: np.ndarray
    residual: float


@dataclass(eq=False)
class StiffnessMatrix:
    """The stiffness matrix of a pack and its LU factorisation. Build with :func:`build`.

    Attributes
    ----------
    network : ContactNetwork
    matrix : scipy.sparse.csc_matrix (n_dof, n_dof)
        ``K`` on the free degrees of freedom.
    dof : (N, d + r) int64
        Column of each grain's translation (first ``d``) and rotation (last ``r``) dofs; ``-1`` if fixed.
    k_n, k_t, friction : float
    rotations : bool
        Whether rotational dofs are included (frictional packs).
    prestress : bool
        Whether the geometric (prestress) terms were included.
    n_sliding : int
        Contacts (walls included) within ``1e-6`` relative of the Coulomb limit, treated as sticking.
    """

    network: ContactNetwork
    matrix: sp.csc_matrix
    dof: np.ndarray
    k_n: float
    k_t: float
    friction: float
    rotations: bool
    prestress: bool
    n_sliding: int
    regularisation: float = 1e-10
    _lu: object = field(default=None, repr=False)
    _map: tuple = field(default=None, repr=False)

    @property
    def n_dof(self) -> int:
        return self.matrix.shape[0]

    def factorize(self, solver=None):
        """LU of ``K + η I`` (done once; :meth:`solve` calls it) with ``solver`` (default :data:`SOLVER`):
        an object whose ``solve(b)`` takes (n_dof,) or (n_dof, k) right-hand sides."""
        if self._lu is None:
            K = self.matrix
            diag = np.abs(K.diagonal())
            eta = self.regularisation * (diag[diag > 0].mean() if np.any(diag > 0) else 1.0)
            self._eta = eta
            self._lu = factorise(K + eta * sp.identity(K.shape[0], format="csc"), solver)
        return self._lu

    def load_vector(self, forces, torques=None) -> np.ndarray:
        """(n_dof,) or (n_dof, k) right-hand side from per-grain forces (N, d[, k]) and torques (N, r[, k])."""
        net = self.network
        d = net.dim
        forces = np.asarray(forces, float)
        multi = forces.ndim == 3
        F = forces if multi else forces[..., None]
        if F.shape[:2] != (net.n_grains, d):
            raise InputError(f"forces.shape={forces.shape}; expected shape = ({net.n_grains}, {d}[, k])")
        b = np.zeros((self.n_dof, F.shape[2]))
        cols = self.dof[:, :d]
        ok = cols >= 0
        np.add.at(b, cols[ok], F[ok])
        if torques is not None:
            T = np.asarray(torques, float)
            T = T if T.ndim == 3 else T[..., None]
            r = self.dof.shape[1] - d
            if not self.rotations:
                if np.any(T):
                    raise InputError("this frictionless stiffness matrix has no rotational dofs: torques must be 0")
            else:
                cols = self.dof[:, d:]
                ok = cols >= 0
                if T.shape[:2] != (net.n_grains, r):
                    raise InputError(f"torques.shape={T.shape}; expected shape = ({net.n_grains}, {r}[, k])")
                np.add.at(b, cols[ok], T[ok])
        return b if multi else b[:, 0]

    def solve_dofs(self, b, refine=3):
        """``q`` with ``K q = b`` (regularised LU, then ``refine`` steps of iterative refinement)."""
        lu = self.factorize()
        b = np.asarray(b, float)
        q = lu.solve(b)
        for _ in range(refine):
            q = q + lu.solve(b - self.matrix @ q)
        nb = np.linalg.norm(b, axis=0)
        res = np.linalg.norm(b - self.matrix @ q, axis=0) / np.where(nb > 0, nb, 1.0)
        return q, res

    def solve(self, forces, torques=None, *, max_residual=1e-6):
        """Response to extra forces (N, d) (and torques) on the grains: displacements and force changes.

        ``forces`` of shape (N, d, k) (torques (N, r, k)) are k loads solved together (one multi-column solve
        of the stored factorisation); the result is then a list of k :class:`LinearResponse`.

        Raises
        ------
        UnderdeterminedError
            If the relative residual exceeds ``max_residual``: the load drives a soft mode of the pack.
        """
        multi = np.ndim(forces) == 3
        b = self.load_vector(forces, torques)
        q, res = self.solve_dofs(b)
        worst = float(np.max(res)) if np.size(res) else 0.0
        if worst > max_residual:
            raise UnderdeterminedError(
                f"the load has a component on a soft mode of the pack (relative residual {worst:.2e} > "
                f"{max_residual:g}); e.g. a horizontal push on a frictionless periodic pack on a frictionless "
                f"floor has no static answer. Push vertically, or use a frictional floor")
        if not multi:
            return self.forces_from_dofs(q, float(res))
        return [self.forces_from_dofs(q[:, c], float(res[c])) for c in range(q.shape[1])]

    def forces_from_dofs(self, q, residual=float("nan")) -> LinearResponse:
        """Contact and wall force changes for a dof vector ``q`` (see the module notes for the law)."""
        net = self.network
        d = net.dim
        qp = np.concatenate([[0.0], q])  # index 0 is a fixed dof
        idx = self.dof + 1
        disp = np.zeros((net.n_grains, 3))
        disp[:, :d] = qp[idx[:, :d]]
        rot = np.zeros((net.n_grains, 3))
        if self.rotations:
            rr = qp[idx[:, d:]]
            if d == 2:
                rot[:, 2] = rr[:, 0]
            else:
                rot[:] = rr
        (cn, ct, cw_n, cw_t) = self._map
        i, j = net.pairs[:, 0], net.pairs[:, 1]
        a, b_ = net.radii[i], net.radii[j]
        du = disp[j] - disp[i]
        w = a[:, None] * rot[i] + b_[:, None] * rot[j]
        dfn = np.einsum("ck,ck->c", cn[0], du)
        dft = np.einsum("ckl,cl->ck", ct[0], du) + np.einsum("ckl,cl->ck", ct[1], w)
        g = net.wall_grains
        dwn = np.einsum("ck,ck->c", cw_n, -disp[g])
        ww = net.radii[g][:, None] * rot[g]
        dwt = np.einsum("ckl,cl->ck", cw_t[0], -disp[g]) + np.einsum("ckl,cl->ck", cw_t[1], ww)
        n = _pad3(net.normals)
        R = np.linalg.norm(net.branch_vectors, axis=1)
        dn = (du - n * np.einsum("ck,ck->c", n, du)[:, None]) / R[:, None]
        geo = net.normal_forces[:, None] * dn if self.prestress else 0.0
        dFi = -dfn[:, None] * n - geo + dft
        dFw = -dwn[:, None] * _pad3(net.wall_normals) + dwt
        return LinearResponse(disp[:, :d], rot[:, 2:3] if d == 2 else rot, dfn, dft[:, :d], dwn, dwt[:, :d],
                              dFi[:, :d], dFw[:, :d], residual)


#: sparse LU back ends of :meth:`StiffnessMatrix.factorize`, fastest first (benchmarks/results/solvers.txt):
#: ``pardiso`` (Intel MKL through the optional ``pypardiso`` wheel), ``superlu`` (scipy, always there)
SOLVERS = ("pardiso", "superlu")


def _pardiso_available():
    try:
        import pypardiso  # noqa: F401
        return True
    except ImportError:
        return False


#: the default back end: ``pardiso`` where ``pypardiso`` is installed, else ``superlu``
SOLVER = "pardiso" if _pardiso_available() else "superlu"


class _Pardiso:
    """MKL Pardiso LU of a real general matrix (mtype 11), factorised once, solved many times."""

    def __init__(self, A):
        import pypardiso
        self.A = sp.csr_matrix(A)
        self.A.sort_indices()
        self.ps = pypardiso.PyPardisoSolver(mtype=11)
        self.ps.set_statistical_info_off()
        self.ps.factorize(self.A)

    def solve(self, b):
        return self.ps.solve(self.A, np.asarray(b, float))  # the stored factors (pypardiso checks A's hash)


def factorise(A, solver=None):
    """Sparse LU of ``A`` with ``solver`` (one of :data:`SOLVERS`; None: :data:`SOLVER`); ``.solve(b)`` on it.

    ``superlu`` is :func:`scipy.sparse.linalg.splu`; ``pardiso`` needs the ``pypardiso`` wheel (an
    :class:`InputError` says how to install it when asked for by name and absent).
    """
    solver = SOLVER if solver is None else solver
    if solver not in SOLVERS:
        raise InputError(f"solver={solver!r}: expected one of {', '.join(SOLVERS)}")
    if solver == "pardiso":
        if not _pardiso_available():
            raise InputError("solver='pardiso' needs the pypardiso wheel: `pip install pypardiso`, or use "
                             "solver='superlu'")
        return _Pardiso(A)
    # K has a symmetric pattern (and is symmetric when frictionless): minimum degree on A^T + A and a
    # preference for diagonal pivots halve SuperLU's fill against its default COLAMD order (frictional
    # sequential pack, 2D 1e4 grains: 5.7e6 -> 2.7e6 LU entries; 3D 2000 grains: 7.2e6 -> 5.2e6);
    # partial pivoting still steps in below a 0.1 diagonal ratio
    return spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                     options={"SymmetricMode": True})


def build(network: ContactNetwork, *, k_n=None, k_t=None, friction=None, prestress=True,
          regularisation=1e-10) -> StiffnessMatrix:
    """Assemble the stiffness matrix ``K`` of ``network`` in its current, prestressed state.

    Parameters
    ----------
    network : ContactNetwork
        A static pack; its contact forces are the prestress.
    k_n, k_t, friction : float, optional
        Contact law (LAMMPS ``hooke`` ``k_n`` and ``linear_history`` ``k_t``, Coulomb ``friction``); default
        from ``network.metadata`` (keys ``k_n``, ``k_t``, ``friction``).
    prestress : bool
        Include the geometric terms from the existing forces (``-(f/R) P`` and the tangential frame terms).
        Without them the response is the purely elastic one of an unstressed spring network.
    regularisation : float
        Relative diagonal shift used only to factorise (see the module notes).

    Returns
    -------
    StiffnessMatrix

    Notes
    -----
    See the module docstring for the derivation and signs. Assembly is vectorised: one ``12 × 12`` block per
    contact (3D embedding) scattered into a COO matrix.
    """
    k_n, k_t, mu = stiffness_parameters(network, k_n, k_t, friction)
    if mu == 0:
        k_t = 0.0  # a Coulomb cap of zero: no tangential force, whatever the spring constant
    net = network
    d = net.dim
    N = net.n_grains
    rotations = k_t > 0
    r = (1 if d == 2 else 3) if rotations else 0
    # dof numbering: free grains with at least one contact; rattlers (no contact at all) carry no force
    z = net.coordination()
    active = (~net.fixed) & (z > 0)
    nper = d + r
    dof = -np.ones((N, nper), np.int64)
    dof[active] = np.arange(active.sum() * nper).reshape(-1, nper)
    n_dof = int(active.sum() * nper)
    # 3D-embedded dof index per grain: 6 slots (u_x,u_y,u_z, φ_x,φ_y,φ_z); -1 where absent
    slot = -np.ones((N, 6), np.int64)
    slot[:, :d] = dof[:, :d]
    if rotations:
        if d == 2:
            slot[:, 5] = dof[:, d]
        else:
            slot[:, 3:] = dof[:, d:]

    I3 = np.eye(3)
    rows, cols, vals = [], [], []

    def scatter(grain_slots, B):
        """Add ``K = -B`` for blocks B (n, 6m, 6m) acting on the dofs listed in grain_slots (n, 6m)."""
        ri = np.broadcast_to(grain_slots[:, :, None], B.shape)
        ci = np.broadcast_to(grain_slots[:, None, :], B.shape)
        keep = (ri >= 0) & (ci >= 0) & (B != 0)
        rows.append(ri[keep]); cols.append(ci[keep]); vals.append(-B[keep])

    # ------------------------------------------------------------------ grain-grain contacts
    i, j = net.pairs[:, 0], net.pairs[:, 1]
    n = _pad3(net.normals)
    t = _pad3(net.tangential_forces) if rotations else np.zeros_like(n)
    f = net.normal_forces
    R = np.linalg.norm(net.branch_vectors, axis=1)
    a, b = net.radii[i], net.radii[j]
    nn = n[:, :, None] * n[:, None, :]
    P = I3 - nn
    nx = _cross_matrix(n)
    tx = _cross_matrix(t)
    geo = (f / R)[:, None, None] if prestress else np.zeros((len(f), 1, 1))
    nt = n[:, :, None] * t[:, None, :] / R[:, None, None] if prestress else np.zeros_like(P)
    A_u = k_n * nn + k_t * P - geo * P - nt                # dF_i / d(du)
    A_w = k_t * nx                                         # dF_i / dw
    C_u = k_t * nx - (np.einsum("ckl,clm->ckm", tx, P) / R[:, None, None] if prestress else 0.0)
    C_w = -k_t * P                                         # dτ_i / (a dw)
    Nc = len(f)
    B = np.zeros((Nc, 12, 12))
    aa, bb = a[:, None, None], b[:, None, None]
    # columns: u_i, φ_i, u_j, φ_j; du = u_j - u_i, w = a φ_i + b φ_j
    for rs, Mu, Mw in ((slice(0, 3), A_u, A_w), (slice(3, 6), aa * C_u, aa * C_w),
                       (slice(6, 9), -A_u, -A_w), (slice(9, 12), bb * C_u, bb * C_w)):
        B[:, rs, 0:3] = -Mu
        B[:, rs, 3:6] = aa * Mw
        B[:, rs, 6:9] = Mu
        B[:, rs, 9:12] = bb * Mw
    scatter(np.concatenate([slot[i], slot[j]], axis=1), B)
    # contact force maps (for forces_from_dofs): df = -k_n n·du; dt = k_t PΔ - n(t·du)/R, Δ = du + n×w
    cn = -k_n * n
    ct_u = k_t * P - nt
    ct_w = k_t * nx
    # ------------------------------------------------------------------ walls (flat, R = ∞), du = -u_i, w = a φ_i
    g = net.wall_grains
    nw = _pad3(net.wall_normals)
    nnw = nw[:, :, None] * nw[:, None, :]
    Pw = I3 - nnw
    nxw = _cross_matrix(nw)
    Aw_u = k_n * nnw + k_t * Pw
    Aw_w = k_t * nxw
    Cw_u = k_t * nxw
    Cw_w = -k_t * Pw
    ar = net.radii[g][:, None, None]
    Bw = np.zeros((len(g), 6, 6))
    Bw[:, 0:3, 0:3] = -Aw_u
    Bw[:, 0:3, 3:6] = ar * Aw_w
    Bw[:, 3:6, 0:3] = -ar * Cw_u
    Bw[:, 3:6, 3:6] = ar * ar * Cw_w
    scatter(slot[g], Bw)
    K = sp.coo_matrix((np.concatenate(vals) if vals else [], (np.concatenate(rows) if rows else [],
                       np.concatenate(cols) if cols else [])), shape=(n_dof, n_dof)).tocsc()
    K.sum_duplicates()
    # sliding census (treated as sticking)
    n_sliding = 0
    if mu > 0:
        tn = np.linalg.norm(net.tangential_forces, axis=1)
        twn = np.linalg.norm(net.wall_tangential_forces, axis=1)
        fw = net.wall_normal_forces
        n_sliding = int(np.sum((f > 0) & (tn >= (1 - 1e-6) * mu * f))
                        + np.sum((fw > 0) & (twn >= (1 - 1e-6) * mu * fw)))
    sm = StiffnessMatrix(net, K, dof, k_n, k_t, mu, rotations, prestress, n_sliding, regularisation)
    # wall maps act on (-u_i, a φ_i): dfw = -k_n n_w·(-u_i); dt_w = k_t P_w (-u_i) + k_t [n_w]× (a φ_i)
    sm._map = ((cn,), (ct_u, ct_w), -k_n * nw, (k_t * Pw, k_t * nxw))
    return sm
