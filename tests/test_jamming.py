"""Periodic, gravity-free jammed packs (nullstress.packing.isotropic.isotropic_series, periodic_only).

One small LAMMPS series (200 bidisperse disks at two pressures, ~10 s) shared by the tests; bad input is
checked without LAMMPS. Static criterion without gravity: max |net force| < ftol * mean contact force,
recomputed here from the arrays (and from the written file), not taken from the metadata.
"""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from nullstress import InputError, io
from nullstress.moduli import moduli, periodic_excess
from nullstress.packing.isotropic import IsotropicParams, isotropic, isotropic_series

from helpers import netcheck_path

PRESSURES = [3.0, 30.0]          # m g / d; p / k_n = P / kappa in 2D
KAPPA = 1e4


@pytest.fixture(scope="module")
def series():
    prm = IsotropicParams(dim=2, grains=200, seed=4, stiffness=KAPPA, radii="bidisperse:1.4", aspect=1.0)
    return isotropic_series(PRESSURES, params=prm)


def balance(positions, pairs, normals, fn, n):
    """max |Σ contact forces| / mean contact force over grains with contacts (docs/conventions.md signs)."""
    F = np.zeros((n, positions.shape[1]))
    np.add.at(F, pairs[:, 0], -fn[:, None] * normals)
    np.add.at(F, pairs[:, 1], fn[:, None] * normals)
    z = np.bincount(pairs.ravel(), minlength=n)
    return np.linalg.norm(F[z > 0], axis=1).max() / fn.mean()


@pytest.mark.lammps
def test_static_periodic_gravity_free(series):
    for net in series:
        md = net.metadata
        assert md["protocol"] == "isotropic" and md["periodic_only"] and md["gravity"] == 0.0
        # the minimiser's hooke k_n is the pour's to the last bit (a 15-digit rounding of it changed every
        # FIRE path and the committed jamming numbers)
        assert md["normal_law"] == "hooke" and md["k_n_lammps"] == md["k_n"]
        assert np.all(net.periodic) and net.n_walls == 0 and not np.any(net.fixed)
        assert np.all(net.body_forces == 0)
        assert np.all(net.normal_forces > 0) and np.all(net.tangential_forces == 0)
        res = balance(net.positions, net.pairs, net.normals, net.normal_forces, net.n_grains)
        assert res < md["ftol"] == 1e-6
        assert res == pytest.approx(md["static_residual"], rel=1e-6)


@pytest.mark.lammps
def test_pressures_reached_and_jammed(series):
    """Each state's contact pressure is within the acceptance factor 1.3 of its target, and the
    rattler-free network has at least the isostatic count; more pressure, more contacts (z − z_c > 0
    growing: O'Hern et al., PRE 68, 011306 (2003))."""
    dz = []
    for P, net in zip(PRESSURES, series):
        V = np.prod(net.box_hi - net.box_lo)
        p = np.sum(net.normal_forces * np.linalg.norm(net.branch_vectors, axis=1)) / (2 * V)
        assert p / net.metadata["k_n"] == pytest.approx(net.metadata["pressure_over_kn"], rel=1e-12)
        assert 1 / 1.3 <= (p / net.metadata["k_n"]) / (P / KAPPA) <= 1.3
        core, _ = net.without_rattlers(3)
        N = core.n_grains
        z_iso = 2 * (2 * (N - 1) + 1) / N
        dz.append(2 * core.n_contacts / N - z_iso)
        assert dz[-1] >= 0
        assert 0.83 < net.metadata["iso_phi"] < 0.87
    assert dz[1] > dz[0]
    assert series[1].metadata["iso_phi"] > series[0].metadata["iso_phi"]


@pytest.mark.lammps
def test_contacts_cross_both_periodic_boundaries(series):
    """The branch vectors are the minimum images: some contacts cross x, some cross y, all are short."""
    for net in series:
        raw = net.positions[net.pairs[:, 1]] - net.positions[net.pairs[:, 0]]
        np.testing.assert_allclose(net.branch_vectors, net.minimum_image(raw), atol=1e-12)
        crossing = np.abs(raw - net.branch_vectors) > 1e-9
        assert crossing[:, 0].any() and crossing[:, 1].any()
        i, j = net.pairs.T
        assert np.all(np.linalg.norm(net.branch_vectors, axis=1) < net.radii[i] + net.radii[j])


@pytest.mark.lammps
def test_written_file_netcheck_and_balance(series, tmp_path):
    """The file passes the independent checker's geometric checks (its residual is per mean body force,
    zero without gravity, so it is NaN there), and the balance read back from the file holds."""
    path = tmp_path / "jam.h5"
    io.write_network(path, series[0])
    out = subprocess.run([sys.executable, str(netcheck_path()), str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout.replace("NaN", "null"))
    assert rep["walls"] == 0 and rep["grains"] == series[0].n_grains
    assert rep["normal_unit_err"] < 1e-12 and rep["min_normal_force"] > 0
    assert rep["max_tangential_over_normal"] == 0
    with h5py.File(path) as f:
        x = f["grains/position"][()]
        pair, n, fn = f["contacts/pair"][()], f["contacts/normal"][()], f["contacts/normal_force"][()]
        assert np.all(f["grains/body_force"][()] == 0)
    assert balance(x, pair.astype(int), n, fn, len(x)) < 1e-6
    back = io.read_network(path)
    assert np.all(back.periodic) and back.metadata["periodic_only"]


@pytest.mark.lammps
def test_moduli_of_a_jammed_pack(series):
    """The non-affine relaxation lowers G far below its affine value near jamming (O'Hern et al. 2003,
    §IV) and B below its affine value; B stays of order k_n. G itself may be of either sign in one small
    pack at fixed box shape (Dagois-Bohy et al., PRL 109, 095703 (2012): finite packings can be unstable
    to shear), so only its bound is tested; far from jamming it is positive."""
    ms = [moduli(net) for net in series]
    for m in ms:
        assert 0 < m.bulk <= m.bulk_affine
        assert m.shear < 0.5 * m.shear_affine
        assert m.bulk > 0.1 * m.k_n
    assert ms[1].shear > 0 and ms[1].shear > ms[0].shear


def test_bad_input_one_line():
    for bad in ([], [-1.0], [1.0, 1.0], [float("nan")]):
        with pytest.raises(InputError, match="expected distinct values > 0") as e:
            isotropic_series(bad)
        assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="phi_start"):
        isotropic_series([1.0], phi_start=1.5)
    with pytest.raises(InputError, match="accept"):
        isotropic_series([1.0], accept=0.5)
    with pytest.raises(InputError, match="not --phi"):
        isotropic(periodic_only=True, phi=0.85)
    with pytest.raises(InputError, match="--radii"):
        isotropic_series([1.0], radii="bogus")


def test_cli_periodic_only_needs_isotropic(tmp_path):
    out = tmp_path / "x.h5"
    r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--periodic-only", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode != 0
    assert "--periodic-only applies to --protocol isotropic" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.iterdir())


# ---------------------------------------------------------------- the Hertzian control (studies/jamming addendum)

@pytest.fixture(scope="module")
def hertz_series():
    prm = IsotropicParams(dim=2, grains=200, seed=4, stiffness=KAPPA, radii="bidisperse:1.4", aspect=1.0,
                          normal="hertz")
    return isotropic_series(PRESSURES, params=prm)


@pytest.mark.lammps
def test_hertz_contact_forces_follow_the_hertz_law(hertz_series):
    """Every contact force of the Hertzian pack is LAMMPS's ``k_N sqrt(R_eff δ) δ`` with ``k_N = 2 k_n / d``
    (so ``k_n sqrt(δ/d) δ`` between two mean grains), δ and R_eff recomputed from the radii and the
    minimum-image branch vectors; and the pack is static by the periodic criterion."""
    for net in hertz_series:
        md = net.metadata
        assert md["normal_law"] == "hertz"
        dmean = float(np.mean(np.unique(np.round(2 * net.radii, 12))))  # bidisperse: the two diameters' mean
        assert md["k_n_lammps"] == pytest.approx(2 * md["k_n"] / dmean, rel=1e-12)
        i, j = net.pairs.T
        a, b = net.radii[i], net.radii[j]
        delta = a + b - np.linalg.norm(net.branch_vectors, axis=1)
        reff = a * b / (a + b)
        np.testing.assert_allclose(net.normal_forces, md["k_n_lammps"] * np.sqrt(reff * delta) * delta, rtol=1e-8)
        assert not np.allclose(net.normal_forces, md["k_n"] * delta, rtol=0.1)  # not the hooke law
        assert balance(net.positions, net.pairs, net.normals, net.normal_forces, net.n_grains) < 1e-6


@pytest.mark.lammps
def test_hertz_pack_is_further_from_jamming_at_the_same_pressure(series, hertz_series):
    """At p/k_n << 1 a Hertzian contact needs a larger overlap for the same force (δ/d = (f/(k_n d))^(2/3)
    against f/(k_n d)), so at the same pressure the Hertzian pack is denser and has more contacts above the
    isostatic count than the harmonic one of the same seed (O'Hern et al. 2003: z − z_c ∝ Δφ^(1/2) for both)."""
    for h, k in zip(hertz_series, series):
        assert 1 / 1.3 <= h.metadata["pressure_over_kn"] / k.metadata["pressure_over_kn"] <= 1.3 ** 2
        assert h.metadata["iso_phi"] > k.metadata["iso_phi"]
        _, zh, zih = periodic_excess(h)
        _, zk, zik = periodic_excess(k)
        assert zh - zih > zk - zik > 0


@pytest.mark.lammps
def test_hertz_file_passes_netcheck_and_reads_back(hertz_series, tmp_path):
    """The Hertzian pack's file passes the independent checker and keeps its contact law on reading back."""
    path = tmp_path / "hertz.h5"
    io.write_network(path, hertz_series[1])
    out = subprocess.run([sys.executable, str(netcheck_path()), str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout.replace("NaN", "null"))
    assert rep["normal_unit_err"] < 1e-12 and rep["min_normal_force"] > 0 and rep["max_tangential_over_normal"] == 0
    back = io.read_network(path)
    assert back.metadata["normal_law"] == "hertz" and back.metadata["k_n_lammps"] == hertz_series[1].metadata["k_n_lammps"]


@pytest.mark.lammps
def test_stiffness_matrix_refuses_a_hertz_pack(hertz_series):
    with pytest.raises(InputError, match="hooke"):
        moduli(hertz_series[0])


def test_periodic_excess_counts_the_rattler_free_network():
    """periodic_excess is the count moduli() reports: a 4 x 4 periodic square lattice (every grain 4
    contacts, N_c = 2N) has z = 4 and z_iso = 2 (2 (N − 1) + 1) / N."""
    from nullstress.network import ContactNetwork
    n = 4
    x = np.array([[i, j] for j in range(n) for i in range(n)], float)
    pairs = [(a, (a // n) * n + (a % n + 1) % n) for a in range(n * n)] + [(a, (a + n) % (n * n)) for a in range(n * n)]
    net = ContactNetwork.from_arrays(x, np.full(n * n, 0.505), box_lo=[0, 0], box_hi=[n, n], periodic=[True, True],
                                     pairs=np.array(pairs), metadata={"k_n": 1.0, "friction": 0.0})
    core, z, z_iso = periodic_excess(net)
    assert core.n_grains == 16 and z == 4.0 and z_iso == pytest.approx(2 * (2 * 15 + 1) / 16)


def test_hertz_bad_input_one_line_before_lammps(tmp_path):
    """A normal law that is not known, or hertz on a route that is hooke (the gravity settle), is refused
    before LAMMPS starts, through the library and the CLI (one line, exit 2, nothing written)."""
    with pytest.raises(InputError, match="expected one of hooke, hertz"):
        IsotropicParams(normal="linear").validated()
    with pytest.raises(InputError, match="periodic_only"):
        isotropic(grains=50, normal="hertz")
    out = tmp_path / "p.h5"
    r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--protocol", "isotropic", "--normal", "hertz",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--periodic-only" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.lammps
def test_hand_run_refuses_hertz_with_gravity(tmp_path):
    """By hand, ``lmp -in isotropic.lmp -var normal hertz`` without periodic_only stops with its ERROR line."""
    from nullstress import engine
    cmd = [str(engine.lmp_path()), "-in", str(engine.INPUTS / "isotropic.lmp"), "-var", "inputs", str(engine.INPUTS),
           "-var", "normal", "hertz", "-var", "grains", "20", "-log", "none"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode != 0 and "ERROR: normal hertz is for the periodic jamming packs only" in r.stdout
