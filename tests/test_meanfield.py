"""Mean-field stress (paper §4): dual bases, τ, the null-stress law, λ, predicted response, on exact lattices."""
import json

import numpy as np
import pytest

from nullstress import InputError
from nullstress import meanfield as mf
from nullstress import stress as st
from nullstress.network import ContactNetwork, Support, SupportKind
from nullstress.packing import lattices as L


# ---------------------------------------------------------------------------------------------- helpers
def propagate(net, sup, load=None):
    """Independent top-down solve (paper §4) with the dual basis, one grain at a time (test sizes only)."""
    b = mf.dual_basis(net, sup)
    F = np.array(net.body_forces if load is None else load, float)
    f = np.zeros(net.n_contacts)
    fw = np.zeros(net.n_walls)
    below = sup.supporters(net)
    for a in np.argsort(sup.order)[::-1]:
        if sup.order[a] < 0:
            continue
        fa = b.duals[a] @ F[a]
        for g in range(net.dim):
            if sup.kind[a, g] == SupportKind.CONTACT:
                f[sup.index[a, g]] = fa[g]
                if below[a, g] >= 0:
                    F[below[a, g]] += fa[g] * b.directions[a, g]
            else:
                fw[sup.index[a, g]] = fa[g]
    out = net.with_forces(f, fw)
    if load is not None:
        out = out.replace(body_forces=load)
    return out


def fcc_stack(n, layers):
    """Close-packed spheres, ABC stacking, periodic in x and y, each resting on the 3 below (fixed layer 0).

    Supports at ``sin θ = 1/√3`` from the vertical: ``λ = tan²θ / 2 = 1/4`` (paper §4.2).
    """
    a1, a2 = np.array([1.0, 0.0]), np.array([0.5, np.sqrt(3) / 2])
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    base = ii.ravel()[:, None] * a1 + jj.ravel()[:, None] * a2
    shift = (a1 + a2) / 3.0
    dz = np.sqrt(2.0 / 3.0)
    pos = np.concatenate([np.column_stack([base + (k % 3) * shift, np.full(len(base), k * dz)])
                          for k in range(layers)])
    Lbox = np.array([n, n * np.sqrt(3) / 2])
    # orthogonal periodic box needs the oblique lattice mapped: keep n even so the sheared cell tiles it
    pos[:, 0] = pos[:, 0] - np.floor(pos[:, 1 - 1] * 0 + pos[:, 0] / Lbox[0]) * Lbox[0]
    m = len(base)
    pairs, kind, index = [], np.full((len(pos), 3), SupportKind.NONE, np.int8), -np.ones((len(pos), 3), np.int64)
    for k in range(1, layers):
        up = np.arange(k * m, (k + 1) * m)
        dn = np.arange((k - 1) * m, k * m)
        dxy = pos[up, None, :2] - pos[None, dn, :2]
        dxy[..., 0] -= Lbox[0] * np.round((dxy[..., 0] - 0.5 * dxy[..., 1] / np.sqrt(3) * 0) / Lbox[0])
        dxy[..., 1] -= Lbox[1] * np.round(dxy[..., 1] / Lbox[1])
        dxy[..., 0] -= Lbox[0] * np.round(dxy[..., 0] / Lbox[0])
        near = np.abs(np.hypot(dxy[..., 0], dxy[..., 1]) - 1 / np.sqrt(3)) < 1e-9
        assert np.all(near.sum(axis=1) == 3)
        r, c = np.nonzero(near)
        start = len(pairs)
        pairs += list(zip(dn[c], up[r]))
        kind[up] = SupportKind.CONTACT
        index[up] = (start + np.arange(len(r))).reshape(m, 3)
    fixed = np.arange(len(pos)) < m
    net = ContactNetwork.from_arrays(pos, np.full(len(pos), 0.5), fixed=fixed, pairs=pairs, gravity=1.0,
                                     box_lo=[0, 0, -0.5], box_hi=[Lbox[0], Lbox[1], layers * dz],
                                     periodic=[True, True, False])
    assert np.abs(net.overlaps).max() < 1e-9, "fcc stack geometry is not exactly touching"
    order = np.where(fixed, -1, np.arange(len(pos)))
    return net, Support(order, kind, index, "sequential")


def rotate_network(net, theta):
    """The same pack rotated by ``theta`` (2D): every vector rotated, nothing else changed."""
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, -s], [s, c]])
    rot = lambda v: np.asarray(v) @ R.T  # noqa: E731
    return net.replace(positions=rot(net.positions), normals=rot(net.normals), branch_vectors=rot(net.branch_vectors),
                       tangential_forces=rot(net.tangential_forces), body_forces=rot(net.body_forces),
                       wall_normals=rot(net.wall_normals), wall_tangential_forces=rot(net.wall_tangential_forces),
                       box_lo=[-100.0, -100.0], box_hi=[100.0, 100.0], periodic=[False, False]), R


# ---------------------------------------------------------------------------------------------- dual basis
def test_pocket_disk_dual_basis_gives_w_over_2cos():
    th = 0.4
    net, sup = L.pocket_disk(theta=th)
    b = mf.dual_basis(net, sup)
    W = -net.body_forces[0, 1]
    assert b.valid.tolist() == [True, False, False]
    np.testing.assert_allclose(b.duals[0] @ b.directions[0].T, np.eye(2), atol=1e-14)
    f = b.duals[0] @ np.array([0.0, -W])
    np.testing.assert_allclose(f, W / (2 * np.cos(th)), rtol=1e-14)


def test_dual_basis_rejects_foreign_support():
    net, sup = L.pocket_disk()
    bad = Support(sup.order[:2], sup.kind[:2], sup.index[:2])
    with pytest.raises(InputError, match="expected shape"):
        mf.dual_basis(net, bad)


# ---------------------------------------------------------------------------------------------- triangular
def test_triangular_lambda_third_rays_30_and_mean_field_exact():
    net, sup = L.triangular_lattice(8, 9)
    f, _ = L.triangular_lattice_forces(net)
    n2 = propagate(net, sup)
    np.testing.assert_allclose(n2.normal_forces, f, atol=1e-12)  # the helper reproduces the closed form
    gt = mf.geometric_tensor(n2, sup, "all")
    ax = mf.axial(gt.tau)
    assert ax.lam == pytest.approx(1 / 3, abs=1e-14)
    assert ax.cone_half_angle_deg == pytest.approx(30.0, abs=1e-12)
    assert ax.deviation < 1e-14
    ns = mf.null_stress(gt.tau)
    assert ns.hyperbolic
    np.testing.assert_allclose(ns.angles_deg, [-30.0, 30.0], atol=1e-12)
    # one grain per cell: exact on any region, whatever the load (gravity plus a horizontal push)
    load = n2.body_forces + np.where(n2.fixed, 0.0, 0.3)[:, None] * [1.0, 0.0]
    n3 = propagate(net, sup, load)
    for n_ in (n2, n3):
        for reg in st.slab_regions(n_, 5) + [st.kernel_region(n_, [4.0, 4.3], 0.9)]:
            m = mf.mean_field(n_, sup, reg)
            assert m.ansatz_ratio < 1e-13, reg.name
        # and the null-stress law holds for the measured (Love) stress of every slab
        for reg in st.slab_regions(n_, 3):
            assert mf.violation(st.love_stress(n_, reg), ns.u) < 1e-13


def test_triangular_green_function_is_the_two_predicted_rays():
    """A unit force on a lattice grain travels down the two lattice lines (§4.1): two rays at ±30°."""
    nx, ny = 16, 6
    net, sup = L.triangular_lattice(nx, ny)
    src = nx * ny + 7                      # a grain of the top layer
    for force in ([0.0, -1.0], [0.4, -1.0]):
        load = np.zeros((net.n_grains, 2))
        load[src] = force
        g = propagate(net, sup, load)
        reac = st.applied_forces(g)[g.fixed]     # reaction of the floor grains
        xs = g.positions[g.fixed, 0]
        h = g.positions[src, 1] - g.positions[0, 1]
        pred = mf.predict_rays(mf.geometric_tensor(g, sup, "all").tau, h, force, x0=g.positions[src, 0])
        np.testing.assert_allclose(np.sort(pred.offsets), [-h / np.sqrt(3), h / np.sqrt(3)], atol=1e-12)
        for off, Fk in zip(pred.offsets, pred.floor_forces):
            hit = np.argmin(np.abs(xs - (g.positions[src, 0] + off)))
            np.testing.assert_allclose(-reac[hit], Fk, atol=1e-12)   # the floor grain receives the ray's force
        assert np.count_nonzero(np.abs(reac).sum(axis=1) > 1e-12) == 2
        # the smoothed profile carries the whole vertical load
        x = np.linspace(-30, 30, 6001)
        prof = pred.profile(x, 0.5)
        assert np.trapezoid(prof, x) == pytest.approx(-force[1], rel=1e-9)


# ---------------------------------------------------------------------------------------------- square, sheared
def test_square_lattice_sigma_xy_zero_and_axes_characteristics():
    net, sup = L.square_lattice(6, 5, sides="left")
    n2 = propagate(net, sup)
    f, fw = L.square_lattice_forces(net)
    np.testing.assert_allclose(n2.normal_forces, f, atol=1e-12)
    assert n2.max_residual() < 1e-12
    box = st.box_region(n2, n2.box_lo, n2.box_hi)
    s = st.love_stress(n2, box)
    assert s[1, 1] > 0 and abs(s[0, 1]) < 1e-14 * s[1, 1] and abs(s[1, 0]) < 1e-14 * s[1, 1]
    ns = mf.null_stress(mf.geometric_tensor(n2, sup, "all").tau)
    assert ns.u[0, 0] == 0 and ns.u[1, 1] == 0 and ns.u[0, 1] != 0   # sigma:u = 2 u^xy sigma^xy
    np.testing.assert_allclose(ns.angles_deg, [0.0, 90.0], atol=1e-12)


@pytest.mark.parametrize("shear", [0.3, -0.2])
def test_sheared_square_characteristics_along_the_springs(shear):
    net, sup = L.sheared_square_lattice(5, 5, shear=shear)
    n2 = propagate(net, sup)
    ns = mf.null_stress(mf.geometric_tensor(n2, sup, "all").tau)
    springs = np.array([[shear, np.sqrt(1 - shear**2)], [1.0, 0.0]])   # vertical and horizontal bonds
    for e in ns.directions:
        assert np.min(np.abs(springs[:, 0] * e[1] - springs[:, 1] * e[0])) < 1e-12
    np.testing.assert_allclose(np.sort(ns.angles_deg), np.sort([-np.degrees(np.arcsin(shear)), 90.0]), atol=1e-10)


def test_u_from_minors_annihilates_the_span_factor_two():
    """``sigma:u = 0`` for every ``sigma = F_1 sigma_1 + F_2 sigma_2``: fails if ``u^xy`` is the full minor."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        tau = rng.normal(size=(2, 2, 2))
        tau = tau + np.swapaxes(tau, 1, 2)
        ns = mf.null_stress(tau)
        for F in rng.normal(size=(5, 2)):
            sig = np.einsum("k,kij->ij", F, tau)
            assert abs(np.sum(sig * ns.u)) < 1e-12 * np.linalg.norm(sig) * np.linalg.norm(ns.u)
        wrong = ns.u.copy()
        wrong[0, 1] = wrong[1, 0] = 2 * ns.u[0, 1]
        assert abs(np.sum(sig * wrong)) > 1e-6 * np.linalg.norm(sig) * np.linalg.norm(wrong)
        # the characteristics are the rank-one stresses e e^T in that span
        if ns.hyperbolic:
            for e in ns.directions:
                assert abs(e @ ns.u @ e) < 1e-12 * np.linalg.norm(ns.u)


# ---------------------------------------------------------------------------------------------- buckled (Fig. 3)
def _buckled(load, ncy=5):
    """Fig. 3 lattice (lattices.buckled_square_lattice, on a corner, 8° buckle) under a uniform load on its top."""
    net, sup = L.buckled_square_lattice(3, ncy, np.radians(8.0))
    K = net.metadata["K"]
    lev, site = np.arange(net.n_grains) // K, np.arange(net.n_grains) % K
    bf = np.zeros_like(net.body_forces)
    bf[lev == lev.max()] = load
    return propagate(net, sup, bf), sup, lev, site


def test_buckled_lattice_bottom_forces_oscillate_under_vertical_load():
    for buckle, oscillates in ((np.radians(8.0), True), (0.0, False)):
        net, sup = L.buckled_square_lattice(3, 4, buckle)
        n2 = propagate(net, sup)                                   # its own weight: a vertical load
        assert n2.max_residual() < 1e-12
        fl = np.nonzero(n2.fixed)[0]
        fl = fl[np.argsort(n2.positions[fl, 0])]
        F = -st.applied_forces(n2)[fl]                             # force the pack puts on each bottom site
        np.testing.assert_allclose(F[:, 1], F[:, 1].mean(), rtol=1e-12)   # each site carries the mean weight
        if oscillates:
            assert np.abs(F[:, 0]).min() > 0.05 * np.abs(F[:, 1]).mean()
            assert np.all(np.sign(F[:-1, 0]) == -np.sign(F[1:, 0]))      # left, right, left, ...
        else:
            np.testing.assert_allclose(F[:, 0], 0.0, atol=1e-12)


@pytest.mark.parametrize("load", [(0.0, -1.0), (1.0, 0.0), (0.4, -1.0)])
def test_buckled_lattice_mean_field_exact_over_whole_cells_only(load):
    """§4: with four grains per cell the F_alpha differ, yet the measured (Love) stress is rho Fbar tau over
    any region of whole cells (2 sites across, here two levels or one level holding half of the bonds of
    two), and not over partial cells (1 or 3 sites across)."""
    n2, sup, lev, site = _buckled(load)
    F = mf.dual_basis(n2, sup).passed_forces
    assert np.ptp(F[lev == 4], axis=0).max() > 0.1                  # the mean field is not trivially exact

    def err(w):
        m = mf.mean_field(n2, sup, st.Region("r", w.astype(float), 1.0))
        return np.linalg.norm(m.sigma_love - m.sigma_meanfield) / np.linalg.norm(m.sigma_meanfield), m

    for w in ((lev >= 3) & (lev < 5), (lev >= 2) & (lev < 8), (lev >= 3) & (lev < 5) & (site < 2),
              (lev == 4) & (site >= 2) & (site < 4)):
        e, _ = err(w)
        assert e < 1e-13
    for w in ((lev >= 3) & (lev < 5) & (site < 1), (lev >= 3) & (lev < 5) & (site < 3)):
        assert err(w)[0] > 0.02
    # the paper's Ansatz inequality, with each contact at its supported grain, is a different and
    # stricter diagnostic: nonzero even over whole cells, but depth-independent there
    ratios = [err((lev >= a) & (lev < a + 2))[1].ansatz_ratio for a in range(1, lev.max() - 1)]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-9)
    assert 0 < ratios[0] < 0.05


# ---------------------------------------------------------------------------------------------- 3D axial
def test_fcc_stack_lambda_quarter():
    net, sup = fcc_stack(6, 5)
    n2 = propagate(net, sup)
    assert n2.max_residual() < 1e-12
    ax = mf.axial(mf.geometric_tensor(n2, sup, "all").tau)
    assert ax.lam == pytest.approx(0.25, abs=1e-13)
    np.testing.assert_allclose(ax.lambda_axes, [0.25, 0.25], atol=1e-13)
    assert ax.cone_half_angle_deg == pytest.approx(np.degrees(np.arctan(0.5)), abs=1e-10)
    assert mf.mean_field(n2, sup, "all").ansatz_ratio < 1e-13


# ---------------------------------------------------------------------------------------------- invariances
def _jiggled_triangular(rng):
    """Triangular lattice with random positive loads: a pack whose F_alpha all differ."""
    net, sup = L.triangular_lattice(6, 5)
    load = net.body_forces * rng.uniform(0.5, 2.0, size=(net.n_grains, 1))
    load[:, 0] = np.where(net.fixed, 0.0, rng.normal(scale=0.1, size=net.n_grains))
    return propagate(net, sup, load), sup


def test_rotation_covariance_of_tau_and_stress(rng):
    n2, sup = _jiggled_triangular(rng)
    reg = st.Region("all", (~n2.fixed).astype(float), 1.0)
    tau = mf.geometric_tensor(n2, sup, reg).tau
    sig = st.love_stress(n2, reg)
    m = mf.mean_field(n2, sup, reg)
    nr, R = rotate_network(n2, 0.7)
    tau_r = mf.geometric_tensor(nr, sup, reg).tau
    np.testing.assert_allclose(tau_r, np.einsum("ak,bi,cj,kij->abc", R, R, R, tau), atol=1e-13)
    np.testing.assert_allclose(st.love_stress(nr, reg), R @ sig @ R.T, atol=1e-12)
    mr = mf.mean_field(nr, sup, reg)
    np.testing.assert_allclose(mr.sigma_meanfield, R @ m.sigma_meanfield @ R.T, atol=1e-12)
    assert mr.ansatz_ratio == pytest.approx(m.ansatz_ratio, rel=1e-10)


def test_relabelling_invariance(rng):
    n2, sup = _jiggled_triangular(rng)
    perm = rng.permutation(n2.n_grains)
    np_ = n2.permuted(perm)
    sp = Support(sup.order[perm], sup.kind[perm], sup.index[perm], sup.rule)
    for reg in (lambda n: st.slab_regions(n, 3)[1], lambda n: st.kernel_region(n, [3.0, 2.5], 0.7)):
        a, b = mf.mean_field(n2, sup, reg(n2)), mf.mean_field(np_, sp, reg(np_))
        np.testing.assert_allclose(a.tau, b.tau, atol=1e-13)
        np.testing.assert_allclose(a.sigma_support, b.sigma_support, atol=1e-12)
        np.testing.assert_allclose(a.sigma_love, b.sigma_love, atol=1e-12)
        assert a.ansatz_ratio == pytest.approx(b.ansatz_ratio, rel=1e-10, abs=1e-14)


# ---------------------------------------------------------------------------------------------- predicted response
def test_floor_profile_3d_ring_sum_rule_and_negative_interior():
    lam, h, w = 0.25, 20.0, 1.0
    r = np.linspace(0, 25, 2501)
    p = mf.floor_profile_3d(lam, h, r, w)
    assert 2 * np.pi * np.trapezoid(p * r, r) == pytest.approx(1.0, abs=2e-3)
    assert r[np.argmax(p)] == pytest.approx(np.sqrt(lam) * h, abs=0.6)      # the ring, smoothed
    assert p[r < 0.5 * np.sqrt(lam) * h].max() < 0                          # ∂_t of the 2+1 Green function
    assert np.abs(p[r > np.sqrt(lam) * h + 6 * w]).max() < 1e-6 * p.max()   # Gaussian tail only


def test_floor_profile_2d_peaks_and_sum():
    tau = mf.geometric_tensor(*L.triangular_lattice(6, 3), "all").tau
    x = np.linspace(-20, 20, 8001)
    p = mf.floor_profile_2d(tau, 10.0, x, 0.5)
    assert np.trapezoid(p, x) == pytest.approx(1.0, rel=1e-9)
    peaks = x[1:-1][(p[1:-1] > p[:-2]) & (p[1:-1] > p[2:])]
    np.testing.assert_allclose(peaks, [-10 / np.sqrt(3), 10 / np.sqrt(3)], atol=0.01)


def test_bad_input_raises():
    with pytest.raises(InputError, match="two-dimensional"):
        mf.null_stress(np.zeros((3, 3, 3)))
    with pytest.raises(InputError, match="width"):
        mf.floor_profile_3d(0.2, 1.0, [0.0], 0.0)
    net, sup = L.pocket_disk()
    with pytest.raises(InputError, match="region"):
        mf.geometric_tensor(net, sup, "nowhere")


# ---------------------------------------------------------------------------------------------- CLI
def test_cli_meanfield_json(tmp_path, capsys):
    from nullstress import io
    from nullstress.cli import main
    net, sup = L.triangular_lattice(8, 8)
    p = tmp_path / "tri.h5"
    io.write_network(p, propagate(net, sup), support=sup)
    assert main(["meanfield", str(p), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("lambda", "rho", "tau", "angles_deg", "ansatz_ratio", "slabs"):
        assert key in s
    assert s["lambda"] == pytest.approx(1 / 3, abs=1e-12)
    np.testing.assert_allclose(s["angles_deg"], [-30, 30], atol=1e-9)
    assert s["ansatz_ratio"] < 1e-12
    assert main(["meanfield", str(p)]) == 0
    assert "per slab" in capsys.readouterr().out
    assert main(["meanfield", str(tmp_path / "missing.h5")]) == 2


def test_predicted_floor_bins_sum_rule_and_ring():
    tau3 = mf.geometric_tensor(*fcc_stack(6, 3), "all").tau      # λ = 1/4
    edges = np.concatenate([[0.0], np.arange(0.5, 12, 1.0)])
    with pytest.raises(InputError, match="bin edge"):
        mf.predicted_floor_bins(tau3, 10.0, np.arange(0.0, 12.0, 1.0))   # ring at r = 5.0 on an edge
    p = mf.predicted_floor_bins(tau3, 10.0, edges)
    assert p.sum() == pytest.approx(1.0, abs=1e-12)
    ring = np.searchsorted(edges, 5.0) - 1
    assert p[ring] > 0 and np.all(p[:ring] < 0) and np.all(p[ring + 1:] == 0)
    tau2 = mf.geometric_tensor(*L.triangular_lattice(6, 3), "all").tau
    e2 = np.arange(-10.5, 11.0, 1.0)
    q = mf.predicted_floor_bins(tau2, 6 * np.sqrt(3), e2)          # rays at ±6
    np.testing.assert_allclose(q[[4, 16]], [0.5, 0.5], atol=1e-12)
    assert q.sum() == pytest.approx(1.0)


def test_cli_meanfield_on_a_forceless_sequential_pack(tmp_path, capsys):
    """A geometric pack without forces: the command propagates the self-weight first (paper §4)."""
    from nullstress import io
    from nullstress.cli import main
    net, sup = L.triangular_lattice(8, 8)
    p = tmp_path / "geo.h5"
    io.write_network(p, net, support=sup)                           # all forces zero
    assert main(["meanfield", str(p), "--json", "--slabs", "2"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["forces"] == "propagated" and s["ansatz_ratio"] < 1e-12 and len(s["slabs"]) == 2


def test_ensure_forces_propagates_or_solves():
    net, sup = L.pocket_disk(theta=0.5)
    W = -net.body_forces[0, 1]
    for s_, how in ((sup, "propagated"), (None, "solved (isostatic)")):
        n2, h = mf.ensure_forces(net, s_)
        assert h == how
        np.testing.assert_allclose(n2.normal_forces, W / (2 * np.cos(0.5)), rtol=1e-12)
    assert mf.ensure_forces(n2, sup)[1] == "file"
