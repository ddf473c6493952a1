"""Response experiments: references, metrics, and LAMMPS fix addforce as ground truth (small 2D packs)."""
import numpy as np
import pytest
from scipy.integrate import quad

from nullstress.errors import InputError
from nullstress import response as rs
from nullstress import stiffness as st
from nullstress.packing.pour import PourParams


# ------------------------------------------------------------------------------------------- pure numpy
def test_references_are_normalised_and_flamant_width():
    assert abs(quad(rs.flamant, -np.inf, np.inf)[0] - 1) < 1e-10
    assert abs(quad(lambda r: 2 * np.pi * r * rs.boussinesq(r), 0, np.inf)[0] - 1) < 1e-10
    edges = np.linspace(-3, 3, 601)
    c = 0.5 * (edges[1:] + edges[:-1])
    m = rs.profile_metrics(c, rs.flamant(c))
    assert abs(m["fwhm_over_h"] - rs.FLAMANT_FWHM) < 1e-3
    assert m["peaks_over_h"] == 0.0 and abs(m["two_peak_index"] - 1) < 1e-3
    r = np.linspace(0.0025, 2.9975, 600)        # 3D profiles are radial: FWHM = twice the half-maximum radius
    m3 = rs.profile_metrics(r, rs.boussinesq(r), dim=3)
    assert abs(m3["fwhm_over_h"] - rs.BOUSSINESQ_FWHM) < 1e-3


def test_two_peak_metrics_find_the_cone():
    c = np.linspace(-2.975, 2.975, 120)
    lam = 0.36
    p = np.exp(-(c - np.sqrt(lam)) ** 2 / 0.02) + np.exp(-(c + np.sqrt(lam)) ** 2 / 0.02)
    m = rs.profile_metrics(c, p)
    assert abs(m["peaks_over_h"] - 0.6) < 0.03 and abs(m["lambda_from_peaks"] - lam) < 0.04
    assert m["two_peak_index"] < 1e-3
    assert rs.width_exponent([1, 2, 4], [3, 6, 12]) == pytest.approx(1.0)
    assert rs.width_exponent([1, 4, 16], [1, 2, 4]) == pytest.approx(0.5)


def test_from_networks_recovers_a_known_change():
    from helpers import triangular
    net = triangular(12, 8)
    K = st.build(net)
    src = int(np.argmax(net.positions[:, 1]))
    push = np.array([0.0, -1e-3])
    F = np.zeros((net.n_grains, 2)); F[src] = push
    r = K.solve(F)
    after = net.with_forces(net.normal_forces + r.normal_forces, [])
    minus = net.with_forces(net.normal_forces - r.normal_forces, [])
    R = rs.from_networks(net, after, src, push, minus=minus)
    assert R.linearity < 1e-12 and R.contacts_changed == 0
    np.testing.assert_allclose(R.d_normal_forces, r.normal_forces, atol=1e-15)
    # a broken contact is counted
    R2 = rs.from_networks(net, net.filter_contacts(np.arange(net.n_contacts) != 5), src, push)
    assert R2.contacts_changed == 1


# ------------------------------------------------------------------------------------------- LAMMPS
@pytest.fixture(scope="module", params=[0.0, 0.5], ids=["frictionless", "mu0.5"])
def lammps_pack(request, tmp_path_factory):
    """A small settled periodic 2D pack kept in its LAMMPS instance, with the response of one source."""
    mu = request.param
    p = PourParams(dim=2, grains=160, friction=mu, width=14, sides="periodic", stiffness=1e4, seed=3)
    sim, base, rep = rs.pour_session(p, log=tmp_path_factory.mktemp("lmp") / "log.lammps")
    with sim:
        sources = rs.choose_sources(base, 1, height=4)
        timing = {}
        lmp = rs.lammps_responses(sim, base, sources, eps=1e-2, timing=timing)
    return mu, base, sources, lmp, rep, timing


def _rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.lammps
def test_lammps_response_is_linear(lammps_pack):
    mu, base, sources, lmp, rep, timing = lammps_pack
    for r in lmp:
        # |Δ(+ε) + Δ(-ε)| / |Δ(+ε)| is second order in ε: ε = 1e-2 m g gives ~1e-2
        assert r.linearity < 0.05
        assert r.contacts_changed == 0
        # sum rule: the floor gets the push, to the static tolerance (ftol m g per grain over ε m g)
        assert abs(r.floor_sum - 1) < 1e-2
    # a re-settle after a push costs less than the original settle
    assert max(timing["steps"]) < rep.steps


@pytest.mark.lammps
def test_stiffness_matrix_matches_lammps(lammps_pack):
    """The prestressed stiffness matrix reproduces fix addforce (frictionless and frictional) to well under
    the O(ε) nonlinearity; without the prestress term the frictionless answer is far off."""
    mu, base, sources, lmp, rep, timing = lammps_pack
    K = rs.stiffness_responses(base, sources, eps=1e-2)
    for a, b in zip(K, lmp):
        assert abs(a.floor_sum - 1) < 1e-9
        assert _rel(a.floor_loads, b.floor_loads) < 0.02
        assert _rel(a.d_normal_forces, b.d_normal_forces) < 0.03
    if mu == 0:
        K0 = rs.stiffness_responses(base, sources, eps=1e-2, prestress=False)
        assert min(_rel(a.floor_loads, b.floor_loads) for a, b in zip(K0, lmp)) > 0.1


def test_green_function_response_below_source_only():
    """The solver's Green function on a sequential lattice pack: nothing above the source, exact sum rule,
    and the same answer as the stiffness matrix of that (isostatic) lattice in the rigid limit."""
    from nullstress.packing.lattices import triangular_lattice
    net, sup = triangular_lattice(12, 10, angle=np.deg2rad(35))
    src = int(np.nonzero(net.positions[:, 1] > net.positions[:, 1].max() - 0.1)[0][6])
    push = np.array([0.0, -1.0])
    g = rs.green_function_response(net, src, push, support=sup)
    assert g.above_fraction == 0.0
    assert abs(g.floor_sum - 1) < 1e-10
    # isostatic network: forces are fixed by geometry, so any stiffness gives the same Δf (prestress off)
    net = net.replace(metadata={**net.metadata, "k_n": 1e4, "k_t": 0.0, "friction": 0.0})
    k = rs.stiffness_responses(net, [src], eps=1.0 / net.masses[src], prestress=False)[0]
    np.testing.assert_allclose(k.d_normal_forces, g.d_normal_forces, atol=1e-8)


# ------------------------------------------------------------------------------------------- Δσ maps
def _cut_loads(net, r, width, cells_per_d=4):
    L = net.box_hi - net.box_lo
    cells = [int(np.ceil(cells_per_d * L[k])) for k in range(net.dim)]
    fld = rs.delta_stress(net, r, width=width, cells=cells)
    v = net.vertical
    ys = net.positions[r.source, v]
    # walls="point": the floor's forces act at the centres of the grains touching it (fixed grains: theirs)
    wm, fx = rs.floor_contacts(net)
    y0 = max(net.positions[net.wall_grains[wm], v].max() if wm.any() else -np.inf,
             net.positions[net.fixed, v].max() if net.fixed.any() else -np.inf)
    cut = 4 * width   # gaussian cutoff: planes farther than this from the sources of Δb see all of them
    zs = fld.grid.axes[-1]
    below = zs[(zs > y0 + cut) & (zs < ys - cut)]
    above = zs[zs > ys + cut]
    return ([rs.cut_load(fld, z) / r.F for z in below], [rs.cut_load(fld, z) / r.F for z in above])


def test_delta_sigma_carries_the_push_across_every_cut():
    """Sum rule of the coarse-grained Δσ (∂_j Δσ^zj = Δb^z over a periodic plane): every horizontal plane
    between the source and the floor carries the push, the planes above the source carry nothing."""
    from helpers import triangular
    net = triangular(30, 20)
    top = np.nonzero(net.positions[:, 1] > net.positions[:, 1].max() - 0.1)[0]
    src = top[len(top) // 2]
    for push in ([0.0, -1.0], [0.4, -1.0]):
        eps_src = np.zeros((net.n_grains, 2)); eps_src[src] = push
        lr = st.build(net).solve(eps_src)
        r = rs.response_from_forces(net, src, np.array(push), lr.contact_force_changes, lr.wall_force_changes,
                                    lr.normal_forces, lr.wall_normal_forces)
        below, above = _cut_loads(net, r, 1.0, 2)
        Fz = -push[1] / np.linalg.norm(push)   # load along the vertical, over F
        assert len(below) >= 10
        np.testing.assert_allclose(below, Fz, atol=1e-3)
        np.testing.assert_allclose(above, 0.0, atol=1e-3)
    # delta_network reproduces every force-vector change exactly
    dn = rs.delta_network(net, r)
    np.testing.assert_allclose(-dn.normal_forces[:, None] * dn.normals + dn.tangential_forces,
                               lr.contact_force_changes, atol=1e-14)


@pytest.mark.lammps
def test_delta_sigma_sum_rule_on_lammps_pack(lammps_pack):
    """The same sum rule on the settled LAMMPS pack, for the stiffness response (exact balance) and for the
    fix addforce response (balanced to the static tolerance, as its floor sum)."""
    mu, base, sources, lmp, rep, timing = lammps_pack
    K = rs.stiffness_responses(base, sources, eps=1e-2)
    for r, tol in ((K[0], 2e-3), (lmp[0], 2e-2)):
        below, above = _cut_loads(base, r, 0.3, 6)
        assert len(below) >= 3
        np.testing.assert_allclose(below, 1.0, atol=tol)
        np.testing.assert_allclose(above, 0.0, atol=tol)


@pytest.mark.lammps
def test_resettle_tolerance_is_applied_and_restored(tmp_path):
    """``resettle_ftol``: the re-settles meet the tighter static criterion (measured on the extracted forces of
    the state LAMMPS ends in), the pack's own criterion is back afterwards, and the sum rule tightens with it
    (|Σ floor - 1| is bounded by ftol m g per grain over ε m g)."""
    p = PourParams(dim=2, grains=160, friction=0.0, width=14, sides="periodic", stiffness=1e4, seed=3)
    sim, base, rep = rs.pour_session(p, log=tmp_path / "log.lammps")
    with sim:
        src = rs.choose_sources(base, 1, height=4)
        (r,) = rs.lammps_responses(sim, base, src, eps=1e-2, resettle_ftol=1e-9)
        assert sim.extract().max_residual() < 1e-9
        assert sim.number("ftol") == 1e-6
        with pytest.raises(InputError, match="resettle_ftol"):
            rs.lammps_responses(sim, base, src, eps=1e-2, resettle_ftol=0.0)
    assert abs(r.floor_sum - 1) < 1e-5
    (k,) = rs.stiffness_responses(base, src, eps=1e-2)
    assert _rel(k.floor_loads, r.floor_loads) < 0.02


# ------------------------------------------------------------------------------------------- 3D frictional
@pytest.fixture(scope="module")
def lammps_pack_3d(tmp_path_factory):
    """150 frictional (mu = 0.5) spheres in a periodic 5 x 5 box, settled, with one source at height 3 d."""
    p = PourParams(dim=3, grains=150, friction=0.5, width=5, sides="periodic", stiffness=1e4, seed=3)
    sim, base, rep = rs.pour_session(p, log=tmp_path_factory.mktemp("lmp3") / "log.lammps")
    with sim:
        sources = rs.choose_sources(base, 1, height=3)
        lmp = rs.lammps_responses(sim, base, sources, eps=1e-2)
    return base, sources, lmp


@pytest.mark.lammps
def test_stiffness_matches_lammps_3d_frictional(lammps_pack_3d):
    """3D with tangential springs and rotations (3 per sphere): the stiffness matrix against fix addforce."""
    base, sources, lmp = lammps_pack_3d
    K = rs.stiffness_responses(base, sources, eps=1e-2)
    assert st.build(base).rotations
    for a, b in zip(K, lmp):
        assert b.linearity < 0.05 and b.contacts_changed == 0
        assert abs(a.floor_sum - 1) < 1e-9 and abs(b.floor_sum - 1) < 1e-2
        assert _rel(a.floor_loads, b.floor_loads) < 0.02
        assert _rel(a.d_normal_forces, b.d_normal_forces) < 0.03
        # and the Δσ sum rule in 3D (a periodic plane carries the push)
        below, above = _cut_loads(base, a, 0.2, 8)
        assert len(below) >= 2
        np.testing.assert_allclose(below, 1.0, atol=2e-3)
        np.testing.assert_allclose(above, 0.0, atol=2e-3)


def test_meanfield_lambda_of_a_network_without_grains_is_nan_without_warnings():
    """A frictional pack loses every grain to ``without_rattlers`` (fewer than d + 1 contacts each): its λ is
    nan, and no numpy warning about an empty mean reaches the study's stderr (response_3d printed dozens)."""
    import warnings
    from nullstress.network import ContactNetwork
    empty = ContactNetwork.from_arrays(np.zeros((0, 3)), np.zeros(0), gravity=1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lam = rs.meanfield_lambda(empty)
    assert np.isnan(lam)
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
