"""Light-cone statistics (nullstress.lightcone) against closed forms, the triangular crystal's exact rays, and a
seconds-long smoke test of the study's pipeline on a small LAMMPS pack (not a test of the verdicts)."""
import numpy as np
import pytest

from nullstress import lightcone as LC, response as rs
from nullstress.errors import InputError
from nullstress.packing import lattices as LT


def gauss(x, s):
    return np.exp(-0.5 * (x / s) ** 2) / (np.sqrt(2 * np.pi) * s)


def test_two_gaussian_peaks_closed_form():
    X = LC.profile_grid(2.0, 4001)
    a, s = 0.6, 0.08
    P = 0.5 * (gauss(X - a, s) + gauss(X + a, s))
    st = LC.profile_statistics(X, P, h=4.0)
    assert st["x_peak"] == pytest.approx(a, abs=1e-4)
    assert st["peak_width"] == pytest.approx(2 * np.sqrt(2 * np.log(2)) * s, rel=1e-3)
    dip = 2 * np.exp(-a**2 / (2 * s**2)) / (1 + np.exp(-2 * a**2 / s**2))
    assert st["dip_index"] == pytest.approx(dip, abs=1e-9)
    assert st["width_over_separation"] == pytest.approx(st["peak_width"] / (2 * a))
    assert st["peak_height"] == pytest.approx(0.5 * (gauss(0, s) + gauss(2 * a, s)) / 4.0, rel=1e-6)


def test_flamant_profile_is_one_central_peak():
    X = LC.profile_grid(3.0, 6001)
    st = LC.profile_statistics(X, rs.flamant(X), h=2.0)
    assert st["x_peak"] == 0.0 and st["dip_index"] == pytest.approx(1.0)
    assert st["peak_width"] == pytest.approx(rs.FLAMANT_FWHM, rel=1e-4)
    assert np.isnan(st["width_over_separation"])


def test_smoothing_conserves_the_load_and_is_scale_free():
    rng = np.random.default_rng(1)
    x = rng.uniform(-3, 3, 40)
    L = rng.normal(size=40)
    X = LC.profile_grid(4.0, 8001)
    for h in (2.0, 8.0):
        P = LC.smooth_profile(x[:, None], L, h, X, smooth=0.5)
        assert np.trapezoid(P, X) == pytest.approx(L.sum(), rel=1e-6)


def test_elastic_scaling_gives_the_elastic_exponents():
    # p(x) = F/h f(x/h) at every h: peak height ∝ h^-1, width/h constant
    X = LC.profile_grid(3.0, 601)
    prof = {h: np.tile(rs.flamant(X), (3, 1)) for h in (2.0, 4.0, 8.0, 16.0)}
    assert LC.depth_exponent(X, prof, "peak_height", n_boot=20).value == pytest.approx(-1.0, abs=1e-12)
    assert LC.depth_exponent(X, prof, "peak_width", n_boot=20).value == pytest.approx(0.0, abs=1e-12)


def test_profile_resolution_closed_form_and_the_gate():
    X = LC.profile_grid(3.0, 601)
    m = rs.flamant(X)
    d = 0.1 * np.sin(3 * X)
    # two packs m ± d: pointwise std(ddof=1) = √2 |d|, over √2 packs: the sem is |d|
    assert LC.profile_resolution(np.array([m + d, m - d])) == pytest.approx(np.linalg.norm(d) / np.linalg.norm(m))
    assert LC.profile_resolution(m[None, :]) == 0.0        # one profile: an exact arm
    # n packs of the same noise amplitude: E falls as 1/√n
    rng = np.random.default_rng(2)
    noise = rng.normal(size=(64, len(X)))
    e16 = LC.profile_resolution(m + 0.5 * noise[:16])
    e64 = LC.profile_resolution(m + 0.5 * noise)
    assert e16 / e64 == pytest.approx(2.0, rel=0.1)
    # the gate keeps the clean depths and drops the one whose mean the packs do not pin down
    prof = {2.0: np.tile(m, (4, 1)) + 1e-3 * noise[:4], 4.0: np.tile(m, (4, 1)) + 1e-3 * noise[4:8],
            8.0: np.tile(m, (4, 1)) + 5.0 * noise[8:12]}
    assert LC.resolved_heights(prof) == [2.0, 4.0]
    assert LC.profile_resolution(prof[8.0]) > LC.RESOLVED > LC.profile_resolution(prof[4.0])
    assert LC.rule_exponent(None, LC.WIDTH_EXPONENT, True) == "undecided"


def test_r1_is_decided_over_the_resolved_heights_only():
    ok, bad = (True, False, 0.1), (False, True, 0.1)
    noisy_on = (True, False, LC.RESOLVED)                  # on the cone, but unresolved: it does not count
    assert LC.r1_verdict([bad, bad, bad, noisy_on, noisy_on]) == "not supported"
    assert LC.r1_verdict([ok, ok, ok, (False, True, 0.9)]) == "supported"
    assert LC.r1_verdict([ok, bad, bad]) == "partly"
    assert LC.r1_verdict([bad, bad, noisy_on]) == "inconclusive"     # two resolved heights are too few
    st = {"dip_index": LC.Estimate(0.0, 0.0), "x_peak": LC.Estimate(0.6, 0.0)}
    assert LC.rule_cone_resolved(st, 0.1, 0.6)[:2] == (True, False)
    assert LC.rule_cone_resolved(st, LC.RESOLVED, 0.6)[:2] == (False, False)


def test_bootstrap_over_packs_matches_the_standard_error_of_a_mean():
    rng = np.random.default_rng(3)
    v = rng.normal(size=60)
    e = LC.bootstrap_packs(lambda idx: {"m": v[idx].mean()}, 60, n_boot=2000)["m"]
    assert e.value == pytest.approx(v.mean())
    assert e.sem == pytest.approx(v.std(ddof=1) / np.sqrt(60), rel=0.1)
    same = LC.bootstrap_packs(lambda idx: {"m": 1.0}, 5, n_boot=50)["m"]
    assert same.sem == 0.0


def test_crossing_depth_closed_form():
    z = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
    assert LC.crossing_depth(z, 5.0 / z) == pytest.approx(5.0)        # D = z0 / z crosses 1 at z0
    assert LC.crossing_depth(z, 0.5 / z) == 0.0
    assert LC.crossing_depth(z, 50.0 / z) == np.inf
    # D starting just below 1 and rising above it before it falls for good: the first crossing is 0, the last
    # the fall after the deepest D >= 1 (log-linear between 4 and 8: D = 2 -> 0.5 crosses 1 at sqrt(32))
    Dr = np.array([0.95, 1.5, 2.0, 0.5, 0.25])
    assert LC.crossing_depth(z, Dr) == 0.0
    assert LC.crossing_depth(z, Dr, last=True) == pytest.approx(np.sqrt(32.0))
    assert LC.crossing_depth(z, 0.5 / z, last=True) == 0.0 and LC.crossing_depth(z, 50.0 / z, last=True) == np.inf
    assert LC.crossing_depth(z, 5.0 / z, last=True) == pytest.approx(5.0)


def _paired_sources(h, depths, a, smooth, frac):
    """Two sources of one pack whose cut profiles at depth z are the same unit load at x = 0 plus and minus a
    dipole (+η at +s, −η at −s), far apart against the smoothing width w, with η = (a/z)/√2: their mean is the
    unit load alone and each deviates from it by ‖η(G_s − G_−s)‖/‖G‖ = √2 η = a/z, so D(z) = a/z and ℓ* = a."""
    from types import SimpleNamespace
    out = []
    for sign in (+1.0, -1.0):
        cuts = {}
        for fr in LC.lstar_depth_fractions(h, depths):
            z = fr * h
            w = max(smooth, frac * z)
            s, eta = 6.0 * w, (a / z) / np.sqrt(2.0)
            cuts[fr] = (np.array([0.0, s, -s]), np.array([1.0, sign * eta, -sign * eta]))
        w = max(smooth, frac * h)
        s, eta = 6.0 * w, (a / h) / np.sqrt(2.0)
        out.append(SimpleNamespace(h=h, cuts=cuts, floor_offsets=np.array([0.0, s, -s]),
                                   floor_loads=np.array([1.0, sign * eta, -sign * eta])))
    return out


def test_lstar_from_responses_closed_form():
    """ℓ* of cut profiles built so that D(z) = a/z exactly (up to Gaussian overlaps ~e^-36): ℓ* = a, D at every
    depth, every bootstrap resample of the packs the same (each pack holds both signs), so the error is 0."""
    depths, h, a = [1.0, 2.0, 4.0, 8.0, 12.0], 16.0, 5.0
    per_pack = [_paired_sources(h, depths, a, 0.5, 0.1) for _ in range(3)]
    ls, D, other = LC.lstar_from_responses(per_pack, depths, smooth=0.5, frac=0.1, X=LC.profile_grid(8.0, 1601),
                                           n_boot=50)
    assert ls.value == pytest.approx(a, rel=1e-6) and other.value == pytest.approx(a, rel=1e-6)   # one crossing
    assert ls.sem == pytest.approx(0.0, abs=1e-9)
    assert sorted(D) == depths + [h]                      # every cut depth above the floor, and the floor itself
    for z, d in D.items():
        assert d.value == pytest.approx(a / z, rel=1e-6)
    # a depth that one pack lacks (its source below the cut) is left out, not filled with the others
    short = per_pack[:2] + [_paired_sources(10.0, depths, a, 0.5, 0.1)]
    _, D2, _ = LC.lstar_from_responses(short, depths, smooth=0.5, frac=0.1, X=LC.profile_grid(8.0, 1601), n_boot=10)
    assert 12.0 not in D2 and 8.0 in D2


def test_ring_reference_tends_to_the_bare_ring_and_is_a_ring():
    """The smoothed, binned mean-field ring: in the fine limit (annuli of 0.01 h, smoothing 0.005 h) its peak is
    at √λ within one annulus; smoothed over a grain at h = 4 d it is still a ring (negative interior: index < 0)
    but peaks outside √λ (what the 3D rules' radius window is centred on)."""
    lam = 0.61
    _, fine = LC.ring_reference(lam, 40.0, np.linspace(0.0, 2.0, 201), smooth=0.2)
    assert abs(fine["peaks_over_h"] - np.sqrt(lam)) <= 0.01
    _, m = LC.ring_reference(lam, 4.0, np.linspace(0.0, 2.0, 21), smooth=1.0)
    assert m["two_peak_index"] < 0 < m["peaks_over_h"] - np.sqrt(lam)
    with pytest.raises(InputError):
        LC.ring_reference(-1.0, 4.0, np.linspace(0.0, 2.0, 21))


def test_lstar_slope_closed_form_and_error_propagation():
    """ℓ* = A (1/δZ)^s exactly gives slope s; with relative errors e of every ℓ*, the propagated error of a
    three-point least-squares slope is e sqrt(Σ w²)/Σ w² = e / sqrt(Σ w²), w = log x − mean(log x)."""
    from nullstress.stats import Estimate
    x = np.array([1.0, 3.0, 9.0])
    ls = [Estimate(2.0 * v ** 0.8, 0.1 * 2.0 * v ** 0.8, 8) for v in x]
    s, se = LC.lstar_slope(x, ls)
    w = np.log(x) - np.log(x).mean()
    assert s == pytest.approx(0.8) and se == pytest.approx(0.1 / np.sqrt(np.sum(w ** 2)))
    s2, se2 = LC.lstar_slope(x, ls[:2] + [Estimate(np.inf, np.nan, 8)])   # one ℓ* not bracketed
    assert s2 == pytest.approx(0.8) and np.isnan(se2)


def test_rule_ring_on_the_window_edges():
    """R6 at one height: a ring at r_ring is on; a central peak or a ring at half the radius is against; an
    interval that reaches into the window is neither."""
    from nullstress.stats import Estimate
    E = lambda v, e: Estimate(v, e, 5)   # noqa: E731
    assert LC.rule_ring(E(0.2, 0.05), E(0.75, 0.02), 0.75)[:2] == (True, False)
    assert LC.rule_ring(E(1.0, 0.05), E(0.0, 0.05), 0.75)[:2] == (False, True)
    assert LC.rule_ring(E(0.2, 0.05), E(0.375, 0.02), 0.75)[:2] == (False, True)
    assert LC.rule_ring(E(0.2, 0.05), E(0.75, 0.1), 0.75)[:2] == (False, False)


def test_triangular_crystal_has_two_rays_at_tan30():
    net, sup = LT.triangular_lattice(40, 20)
    X = LC.profile_grid(2.0, 401)
    for h in (4.0, 8.0):
        src = rs.choose_sources(net, 4, height=h, margin=0)
        R = [rs.green_function_response(net, int(s), rs.push_vector(net, int(s), 1e-2), support=sup) for s in src]
        st = LC.profile_statistics(X, LC.pack_mean_profiles([R], X, 0.5)[0], R[0].h)
        # rays from the source centre to the contact points on the fixed floor row (half a diameter lower)
        assert st["x_peak"] == pytest.approx(np.tan(np.pi / 6) * (R[0].h - 0.5 * np.cos(np.pi / 6) + 0.5) / R[0].h,
                                             abs=0.03)
        assert st["dip_index"] < 1e-3
        assert max(r.above_fraction for r in R) == 0.0


def test_bad_input():
    with pytest.raises(InputError):
        LC.profile_grid(2.0, 100)
    with pytest.raises(InputError):
        LC.profile_statistics(np.linspace(0, 1, 5), np.ones(5), 1.0)
    with pytest.raises(InputError):
        LC.pack_mean_profiles([[]], LC.profile_grid(), 0.5)
    with pytest.raises(InputError):
        LC.smooth_profile([0.0], [1.0], 1.0, LC.profile_grid(), smooth=0.0)


@pytest.mark.lammps
def test_pipeline_smoke_on_a_small_pack():
    from nullstress.packing.pour import PourParams, pour
    net = pour(PourParams(dim=2, grains=160, width=12.0, sides="periodic", friction=0.0, stiffness=1e4, seed=1))
    X = LC.profile_grid(2.0, 201)
    per_h = {}
    for h in (2.0, 4.0):
        src = rs.choose_sources(net, 4, height=h)
        R = rs.stiffness_responses(net, src, depth_fractions=(0.25, 0.5))
        assert max(abs(r.floor_sum - 1) for r in R) < 1e-9
        per_h[h] = np.repeat(LC.pack_mean_profiles([R], X, 0.5), 2, axis=0)
    e = LC.depth_exponent(X, per_h, "peak_height", n_boot=10)
    assert np.isfinite(e.value)
    sr = LC.stress_ratio(net, margin=2.0)
    assert sr["measured"] > 0 and sr["lambda"] > 0
    assert np.isfinite(LC.excess_coordination_bulk(net, margin=2.0))
    # the verdict `nullstress compare` can carry: JSON-safe, one of its three outcomes
    import json
    v = LC.compare_verdict([net, net], heights=(2.0, 4.0), sources=4, n_boot=10)
    assert v["verdict"] in ("light cone", "elastic", "undecided") and v["n_packs"] == 2
    json.dumps(v, allow_nan=False)


def test_above_share_on_the_crystal_closed_form():
    nx, ny = 10, 8
    net, _ = LT.triangular_lattice(nx, ny)
    for k in (1, 4, 7):
        src = k * nx + 3                        # grain 3 of layer k (layer 0: the fixed floor)
        # contacts join layers m and m - 1; both above the source when m - 1 > k
        assert LC.above_share(net, src) == pytest.approx((ny - k - 1) / ny)


def test_interior_share_of_boussinesq_is_its_closed_form():
    """Boussinesq's load on each annulus, as a density, summed back within r_in = 0.5 h: 1 - (1 + r_in²)^(-3/2)
    exactly (an exact profile has no spread over packs); two packs ± δ average back to it."""
    e = np.linspace(0.0, 2.0, 21)
    load = (1 + e[:-1] ** 2) ** -1.5 - (1 + e[1:] ** 2) ** -1.5
    dens = load / (np.pi * np.diff(e ** 2))
    s = LC.interior_share(dens[None, :], e, 0.5)
    assert abs(s.value - LC.boussinesq_share(0.5)) < 1e-12 and abs(LC.boussinesq_share(0.5) - (1 - 1.25 ** -1.5)) < 1e-15
    two = LC.interior_share(np.stack([dens + 0.1, dens - 0.1]), e, 0.5, n_boot=200)
    assert abs(two.value - LC.boussinesq_share(0.5)) < 1e-12 and two.sem > 0
    with pytest.raises(InputError):
        LC.interior_share(dens[None, :-1], e, 0.5)


def test_rule_share_and_r7_on_their_edges():
    E = LC.Estimate
    assert LC.rule_share(E(-0.1, 0.05, 5), 0.06) == "ring"              # -0.1 + 0.15 = 0.05 < 0.06
    assert LC.rule_share(E(-0.1, 0.06, 5), 0.06) == "undecided"         # 0.08 >= 0.06
    assert LC.rule_share(E(0.25, 0.05, 5), 0.09) == "elastic"           # 0.10 > 0.09
    assert LC.rule_share(E(0.2, float("nan"), 1), 0.09) == "undecided"  # one pack: no error bar, no verdict
    assert LC.r7_verdict(["ring", "undecided", "ring"]) == "supported"
    assert LC.r7_verdict(["elastic", "undecided"]) == "not supported"
    assert LC.r7_verdict(["ring", "elastic", "undecided"]) == "partly"  # the ring below, elastic deeper (§6.3)
    assert LC.r7_verdict(["elastic", "ring"]) == "inconclusive"
    assert LC.r7_verdict(["undecided"] * 3) == "inconclusive"


def test_r7_references_ring_negative_inside_elastic_positive():
    # the smoothed mean-field ring puts a net tension inside half its radius (paper §4.2's 3D solution is
    # negative inside the cone); the elastic layer a positive one, its nodal sum rule exact
    e = np.linspace(0.0, 2.0, 21)
    r_in, r_edge, s_mf = LC.ring_interior(0.6, 4.0, e)
    assert 0.3 < r_in < 0.6 and r_edge <= r_in and s_mf < 0
    sh = LC.elastic_shares_3d(12.0, 4.0, 8.0, r_edge, poissons=(0.1, 0.45), cell=1.0)
    assert set(sh) == {"ν=0.1 stick", "ν=0.45 stick", "ν=0.1 slip", "ν=0.45 slip"}
    assert all(0 < v < 1 for v in sh.values())


def test_r7_does_not_test_a_height_where_the_smoothed_ring_is_no_ring():
    # at h = 1 d the ring smoothed over one diameter is one central peak (as R6 skips it)
    e = np.linspace(0.0, 2.0, 21)
    assert LC.ring_interior(0.6, 1.0, e) is None
    out = LC.r7_height(np.ones((3, 20)), e, 0.6, 1.0, 10.0, 8.0, n_boot=20)
    assert out["outcome"] == "untestable" and LC.r7_verdict([out["outcome"]]) == "inconclusive"
