"""The finite-layer elastic reference (nullstress.elastic) against closed forms: the sum rule, Flamant's
half-plane for a shallow depth below a surface force on a deep layer, mesh convergence."""
import numpy as np
import pytest

from nullstress import elastic as E
from nullstress.errors import InputError


def binned(r, h, edges):
    x = r.floor_offsets[:, 0] / h
    s, _ = np.histogram(x, bins=edges, weights=r.floor_loads)
    return s / np.diff(edges)


@pytest.mark.parametrize("floor", ["stick", "slip"])
@pytest.mark.parametrize("moduli", [None, (3.0, 1.5, 0.4, 0.6)])
def test_floor_receives_the_force(floor, moduli):
    r = E.layer_response(8.0, 3.0, 20.0, poisson=0.25, moduli=moduli, floor=floor, cell=1.0)
    assert abs(r.floor_sum - 1.0) < 1e-10
    assert r.floor_loads.max() > 0


def test_flamant_limit_below_a_surface_force_on_a_deep_layer():
    # force on the free top of a layer 30 deep and 80 wide; 3 below it the floor and the sides are far
    H, D = 30.0, 3.0
    r = E.layer_response(H, H, 80.0, poisson=0.3, cell=2.0)
    x = np.array([0.0, 1.5, 3.0, -3.0])
    s = r.stress_at(np.array([x, np.full_like(x, H - D)]))
    assert np.allclose(-s[1], E.flamant_stress(x, D), rtol=0.03)


def test_mesh_convergence_of_the_floor_profile():
    # element size away from the source 1 d against 0.5 d (both below the cap h/4), profiles smoothed at
    # 0.5 d as in the light-cone study (nodal reactions binned directly alias the P2 vertex/midside weights)
    from nullstress import lightcone as LC
    X = LC.profile_grid(2.0, 201)
    p1, p2 = (LC.smooth_profile(r.floor_offsets, r.floor_loads, 6.0, X, 0.5)
              for r in (E.layer_response(12.0, 6.0, 24.0, poisson=0.3, cell=c) for c in (1.0, 0.5)))
    assert 0 < np.max(np.abs(p1 - p2)) < 0.01 * p2.max()


def test_floor_profile_from_the_traction_sums_to_the_force_and_matches_the_nodal_loads():
    # over the whole period the binned traction integrates to F (sum rule); on bins much wider than an
    # element it agrees with the binned nodal reactions, which alias on bins of a few nodes
    h, W = 5.0, 30.0
    r = E.layer_response(15.0, h, W, poisson=0.3, cell=0.5)
    e = np.linspace(-W / (2 * h), W / (2 * h), 7)                    # bins of 1 h = 10 elements
    p = r.floor_profile(e)
    assert abs(np.sum(p * np.diff(e)) - 1.0) < 2e-3
    assert np.allclose(p, binned(r, h, e), atol=0.01 * p.max())
    with pytest.raises(InputError):
        r.floor_profile(np.linspace(-4, 4, 9))                       # beyond ±W/2h = ±3


def test_poisson_ratio_matters_and_the_profile_is_single_peaked():
    e = np.linspace(-2.5, 2.5, 21)
    lo = binned(E.layer_response(10.0, 4.0, 24.0, poisson=0.1), 4.0, e)
    hi = binned(E.layer_response(10.0, 4.0, 24.0, poisson=0.45), 4.0, e)
    for p in (lo, hi):
        assert np.argmax(p) in (9, 10)           # one central peak
    assert np.max(np.abs(lo - hi)) > 0.02 * lo.max()


@pytest.mark.parametrize("kw", [dict(height=4.0, h=5.0, width=10.0), dict(height=4.0, h=2.0, width=-1.0),
                                dict(height=4.0, h=2.0, width=10.0, poisson=0.5),
                                dict(height=4.0, h=2.0, width=10.0, moduli=(1.0, 1.0, 2.0, 1.0)),
                                dict(height=4.0, h=2.0, width=10.0, floor="glue")])
def test_bad_input(kw):
    with pytest.raises(InputError):
        E.layer_response(**kw)


# ------------------------------------------------------------------ 3D: the axisymmetric layer
@pytest.mark.parametrize("floor", ["stick", "slip"])
def test_axisymmetric_floor_receives_the_force(floor):
    # the nodal reactions sum to F to round-off; the binned traction (an L2 projection of the stress) over the
    # whole floor converges to F with the mesh
    e = np.linspace(0.0, 2.0, 21)                                    # the whole floor, r <= radius = 2 h
    err = []
    for cell in (1.0, 0.25):
        r = E.axisymmetric_layer_response(12.0, 4.0, 8.0, poisson=0.3, floor=floor, cell=cell)
        assert abs(r.floor_sum - 1.0) < 1e-10
        err.append(abs(np.sum(r.floor_profile(e) * np.pi * np.diff(e ** 2)) - 1.0))
    assert max(err) < 1e-2 and err[1] < 1e-3


def test_boussinesq_limit_below_a_surface_force_on_a_deep_cylinder():
    # force on the free top of a cylinder 30 deep, radius 40; 3 below it the floor and the side are far
    H, D = 30.0, 3.0
    r = E.axisymmetric_layer_response(H, H, 40.0, poisson=0.3, cell=1.0)
    x = np.array([0.0, 1.5, 3.0, 4.5])
    s = r.stress_at(np.array([x, np.full_like(x, H - D)]))
    assert np.allclose(-s[1], E.boussinesq_stress(x, D), rtol=0.02)


def test_axisymmetric_mesh_convergence_and_poisson_dependence():
    e = np.linspace(0.0, 1.0, 11)
    p1, p2 = (E.axisymmetric_layer_response(12.0, 4.0, 8.0, poisson=0.3, cell=c).floor_profile(e) for c in (1.0, 0.5))
    assert 0 < np.max(np.abs(p1 - p2)) < 0.01 * p2.max()
    lo = E.axisymmetric_layer_response(12.0, 4.0, 8.0, poisson=0.1, cell=1.0).floor_profile(e)
    hi = E.axisymmetric_layer_response(12.0, 4.0, 8.0, poisson=0.45, cell=1.0).floor_profile(e)
    for p in (lo, hi):
        assert np.argmax(p) == 0 and np.all(np.diff(p) < 0)          # one central peak, falling outward
    assert np.max(np.abs(lo - hi)) > 0.02 * lo.max()                 # Poisson's ratio matters (as in 2D)


@pytest.mark.parametrize("kw", [dict(height=4.0, h=5.0, radius=10.0), dict(height=4.0, h=2.0, radius=-1.0),
                                dict(height=4.0, h=2.0, radius=10.0, poisson=0.5),
                                dict(height=4.0, h=2.0, radius=10.0, floor="glue")])
def test_axisymmetric_bad_input(kw):
    with pytest.raises(InputError):
        E.axisymmetric_layer_response(**kw)


def test_axisymmetric_profile_refuses_annuli_beyond_the_radius():
    r = E.axisymmetric_layer_response(6.0, 2.0, 4.0, poisson=0.3)
    with pytest.raises(InputError):
        r.floor_profile(np.linspace(0.0, 3.0, 7))                    # beyond radius / h = 2
