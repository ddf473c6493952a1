"""Contact statistics: exact gaps of compressed square lattices, ideal-gas normalisation, Coulomb, fits."""
import numpy as np
import pytest

from nullstress import ContactNetwork, InputError
from nullstress.contacts import (force_distribution, gap_pairs, near_contacts, power_law_fit,
                                 predicted_delta_z, sliding_statistics, contact_statistics)


def square_lattice(n, ax, ay, R=0.5, mu=0.0, contacts="x"):
    """Periodic n x n square lattice of equal disks with spacings ax, ay; contacts along x if they overlap."""
    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    idx = ix * n + iy
    pos = np.column_stack([ix.ravel() * ax, iy.ravel() * ay]) + [0.5 * ax, 0.5 * ay]
    pairs = np.column_stack([idx.ravel(), np.roll(idx, -1, axis=0).ravel()]) if contacts == "x" else None
    return ContactNetwork.from_arrays(pos, np.full(n * n, R), box_lo=[0, 0], box_hi=[n * ax, n * ay],
                                      periodic=[True, True], pairs=pairs,
                                      normal_forces=None if pairs is None else np.ones(len(pairs)),
                                      metadata={"friction": mu})


def test_square_lattice_gaps_exact():
    ex, ey = 0.01, 0.03
    ax, ay = 1 - ex, 1 + ey
    n = 12
    net = square_lattice(n, ax, ay)
    gp = gap_pairs(net, h_max=0.5)
    N = n * n
    diag = np.hypot(ax, ay) - 1.0
    # every grain has 2 x-neighbours, 2 y-neighbours, 4 diagonal ones: N, N, 2N pairs
    for h, k in ((-ex, N), (ey, N), (diag, 2 * N)):
        sel = np.isclose(gp.gaps, h, atol=1e-12)
        assert sel.sum() == k
    assert len(gp.gaps) == 4 * N
    assert gp.in_network.sum() == N and np.allclose(gp.gaps[gp.in_network], -ex, atol=1e-12)


@pytest.mark.parametrize("eps", [0.004, 0.02])
def test_compressed_square_lattice_near_contacts(eps):
    """Compressing a lattice of spacing 1 + eps by a known strain gamma closes gaps at gamma = eps/(1+eps)."""
    n, a = 14, 1 + eps
    base = square_lattice(n, a, a, contacts=None)
    gamma = 0.4 * eps / (1 + eps)                   # partial compression: gap shrinks but stays open
    pos = base.positions * (1 - gamma)
    net = ContactNetwork.from_arrays(pos, base.radii, box_lo=[0, 0], box_hi=base.box_hi * (1 - gamma),
                                     periodic=[True, True], metadata={"friction": 0.0})
    h_exp = a * (1 - gamma) - 1.0
    gp = gap_pairs(net, 0.1)
    assert len(gp.gaps) == 2 * n * n and np.allclose(gp.gaps, h_exp, atol=1e-12)
    nc = near_contacts(net, h_max=0.1, bins=37, margin=3.0)   # no bin edge on the lattice gap
    assert nc.n_bulk > 0 and nc.Z_contacts == 0
    # Z(h) is a step of 4 at the lattice gap
    k = np.searchsorted(nc.h_edges, h_exp)
    assert np.all(nc.Z_cumulative[:k] == 0) and np.all(nc.Z_cumulative[k:] == 4)
    # pair correlation: the step's integral is 4 neighbours over the ideal count n 2 pi (sigma + h) dh
    dh = nc.h_edges[1] - nc.h_edges[0]
    assert nc.g.sum() * dh * nc.number_density * 2 * np.pi * (1 + h_exp) == pytest.approx(4, rel=1e-12)
    # number density of the lattice, up to the counting box's stated resolution |spacing - d| / height
    b = a * (1 - gamma)
    height = np.ptp(net.positions[net.bulk_mask(3.0), 1]) - 1.0
    assert nc.number_density == pytest.approx(1 / b**2, rel=abs(b - 1) / height + 1e-12)
    # affine prediction: nothing until the closing strain, then all 4 neighbours
    gc = h_exp / (1 + h_exp)
    assert nc.affine_delta_z(gc * (1 - 1e-9)) == 0
    assert nc.affine_delta_z(gc * (1 + 1e-9)) == 4


def test_gap_pairs_relabelling_invariant(rng):
    x = rng.uniform(0, 10, (300, 2))
    r = rng.uniform(0.4, 0.6, 300)
    net = ContactNetwork.from_arrays(x, r, box_lo=[0, 0], box_hi=[10, 10], periodic=[True, False])
    perm = rng.permutation(300)
    a, b = gap_pairs(net, 0.3), gap_pairs(net.permuted(perm), 0.3)
    ka = {tuple(p): h for p, h in zip(a.pairs.tolist(), a.gaps)}
    kb = {tuple(sorted((perm[i], perm[j]))): h for (i, j), h in zip(b.pairs.tolist(), b.gaps)}
    assert ka.keys() == kb.keys()
    assert np.allclose([ka[k] for k in ka], [kb[k] for k in ka], atol=1e-12)
    # brute force over all pairs with the minimum image in x only
    d = x[None] - x[:, None]
    d[..., 0] -= 10 * np.round(d[..., 0] / 10)
    h = np.linalg.norm(d, axis=-1) - r[None] - r[:, None]
    iu = np.triu_indices(300, 1)
    assert (h[iu] <= 0.3).sum() == len(a.gaps)


def test_ideal_gas_pair_correlation_is_one(rng):
    """Uncorrelated centres in a periodic box: g(h) = 1 within counting noise, for polydisperse radii."""
    L, N = 16.0, 4096
    x = rng.uniform(0, L, (N, 3))
    r = rng.uniform(0.4, 0.6, N)
    net = ContactNetwork.from_arrays(x, r, box_lo=[0, 0, 0], box_hi=[L] * 3, periodic=[True] * 3)
    nc = near_contacts(net, h_max=0.5, bins=5, margin=2.0)
    # expected neighbours per bulk grain in [0, h_max]: ~ n 4 pi <sigma^2> h_max ~ 6; Poisson error
    total = nc.Z_cumulative[-1] * nc.n_bulk
    g_all = (nc.g * np.diff(nc.h_edges)).sum() / 0.5
    assert abs(g_all - 1) < 3 / np.sqrt(total)


def test_predicted_delta_z_coefficients():
    # paper's 3D number: 6 phi g gamma ~ 4 gamma at phi = 0.6, g = 1 (section 6.3)
    assert predicted_delta_z(0.6, 1.0, 1e-3, 3) == pytest.approx(3.6e-3)
    assert predicted_delta_z(1.0, 1.0, 1.0, 2) == pytest.approx(2.0)
    # shell count: n g s_d sigma^(d-1) * (sigma gamma) with n = phi / (v_d R^d)
    for d, v, s in ((2, np.pi, 2 * np.pi), (3, 4 * np.pi / 3, 4 * np.pi)):
        R, phi, g, gam = 0.5, 0.7, 1.3, 1e-3
        n = phi / (v * R**d)
        assert predicted_delta_z(phi, g, gam, d, "shell") == pytest.approx(n * g * s * (2 * R) ** (d - 1) * 2 * R * gam)
    with pytest.raises(InputError):
        predicted_delta_z(0.6, 1, 1e-3, 3, "nope")


def test_sliding_fraction_closed_form(rng):
    net0 = square_lattice(6, 0.99, 1.05)
    s0 = sliding_statistics(net0)
    assert s0["sliding_fraction"] == 0 and s0["n_coulomb_violations"] == 0
    mu = 0.3
    base = square_lattice(6, 0.99, 1.05, mu=mu)
    Nc = base.n_contacts
    f = rng.uniform(0.5, 2.0, Nc)
    ratio = np.where(np.arange(Nc) % 4 == 0, 1.0, rng.uniform(0, 0.9, Nc))  # a quarter at the Coulomb limit
    t = np.zeros((Nc, 2))
    t[:, 1] = ratio * mu * f * np.where(np.arange(Nc) % 2, 1, -1)
    net = base.replace(normal_forces=f, tangential_forces=t)
    s = sliding_statistics(net)
    assert s["n_sliding"] == (np.arange(Nc) % 4 == 0).sum()
    assert s["n_coulomb_violations"] == 0 and s["max_coulomb_ratio"] == pytest.approx(1.0)
    bad = base.replace(normal_forces=f, tangential_forces=t * 1.01)
    assert sliding_statistics(bad)["n_coulomb_violations"] == s["n_sliding"]
    # a frictionless file with a tangential force is a violation, never "sliding"
    s_bad0 = sliding_statistics(net, mu=0.0)
    assert s_bad0["sliding_fraction"] == 0 and s_bad0["n_coulomb_violations"] == Nc


def test_force_distribution_exponential_tail(rng):
    f = rng.exponential(2.5, 20000)
    fd = force_distribution(f, tail_from=1.0)
    assert abs(fd["tail_rate"] - 1.0) < 3 * fd["tail_rate_err"]
    assert (fd["P"] * np.diff(fd["x_edges"])).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("beta", [0.5, 1.0])
def test_power_law_fit_recovers_exponent_and_error_bar_is_calibrated(rng, beta):
    g = np.logspace(-4, -1, 8)
    A, rel = 4.0, 0.08
    hits, betas = 0, []
    K = 400
    for _ in range(K):
        y = A * g**beta * np.exp(rel * rng.standard_normal(len(g)))
        fit = power_law_fit(g, y, y_err=rel * y)
        betas.append(fit.beta)
        hits += abs(fit.beta - beta) <= fit.beta_err
    # unbiased, and the 1-sigma bar covers the truth ~68% of the time (binomial sd ~ 2.3% at K = 400)
    assert abs(np.mean(betas) - beta) < 4 * fit.beta_err / np.sqrt(K)
    assert 0.61 < hits / K < 0.75
    # without errors: scaled covariance still covers
    y = A * g**beta * np.exp(rel * rng.standard_normal(len(g)))
    fit = power_law_fit(g, y)
    assert abs(fit.beta - beta) < 4 * fit.beta_err
    with pytest.raises(InputError):
        power_law_fit(g, -y)


def test_contact_statistics_keys():
    s = contact_statistics(square_lattice(12, 0.99, 1.05))
    for k in ("Z_bulk", "excess_per_grain", "sliding_fraction", "packing_fraction"):
        assert k in s
    assert s["Z_bulk"] == 2 and s["sliding_fraction"] == 0
    # unbiased counting box: error at most |spacing - d| / box height ~ 0.05 / 5
    assert s["packing_fraction"] == pytest.approx(np.pi / 4 / (0.99 * 1.05), rel=0.012)


def test_cli_contacts_json_and_errors(tmp_path, capsys):
    import json
    from nullstress import write_network
    from nullstress.cli import main
    p = tmp_path / "lat.h5"
    write_network(p, square_lattice(12, 0.99, 1.05))
    assert main(["contacts", str(p), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["Z_bulk"] == 2 and s["excess_per_grain"] == pytest.approx(-1.0)   # Z = 2 < 2d: 1 missing per grain
    assert s["sliding_fraction"] == 0 and len(s["near_contacts"]["g"]) == 10
    assert main(["contacts", str(tmp_path / "missing.h5")]) == 2
    out = tmp_path / "c.h5"
    assert main(["compress", str(p), "--strain-steps", "1e-3,abc", "--out", str(out)]) == 2
    assert "expected comma-separated numbers" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.lammps
@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_lammps_packs_obey_coulomb(mu):
    """Real LAMMPS pours: no tangential force at all for mu = 0; |t| <= mu f on every contact otherwise."""
    from nullstress.packing.pour import pour
    net = pour(dim=2, grains=100, width=10, friction=mu, seed=4)
    s = sliding_statistics(net)
    assert s["n_loaded"] == net.n_contacts and s["n_coulomb_violations"] == 0
    if mu == 0:
        assert s["sliding_fraction"] == 0 and not np.any(net.tangential_forces)
    else:
        assert np.any(net.tangential_forces) and s["max_coulomb_ratio"] <= 1 + 1e-9
        # walls obey the same law
        tw = np.linalg.norm(net.wall_tangential_forces, axis=1)
        assert np.all(tw <= mu * net.wall_normal_forces * (1 + 1e-9))
    st = contact_statistics(net)
    assert st["excess_per_grain"] >= -1e-12 if mu == 0 else st["excess_per_grain"] < 0


def test_depth_normalised_forces_remove_a_linear_gradient():
    """Forces growing linearly with depth (triangular lattice, exact): every slab ratio has mean 1, and
    with a slab of one row every force equals its slab mean."""
    from nullstress.packing.lattices import triangular_lattice, triangular_lattice_forces
    from nullstress.contacts import depth_normalised_forces
    net, _ = triangular_lattice(12, 20)
    f, fw = triangular_lattice_forces(net)
    net = net.with_forces(f, fw)
    x = depth_normalised_forces(net, slab=0.5)
    assert len(x) > 0 and np.allclose(x, 1.0, atol=1e-12)
    x2 = depth_normalised_forces(net, slab=4.0)
    assert x2.mean() == pytest.approx(1.0, rel=1e-12) and x2.std() > 0    # each slab averages to 1
