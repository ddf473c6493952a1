"""The isotropic-compression control (issue 6): periodic fix-deform compression, then floor + gravity.

One small LAMMPS pack (200 disks, ~7 s) shared by the physics tests; bad input is checked without LAMMPS.
"""
import json
import subprocess
import sys

import numpy as np
import pytest

from nullstress import InputError, io
from nullstress.packing.isotropic import IsotropicParams, isotropic

from helpers import netcheck_path

PRESSURE = 10.0


@pytest.fixture(scope="module")
def pack(tmp_path_factory):
    log = tmp_path_factory.mktemp("iso") / "iso.log"
    return isotropic(dim=2, grains=200, seed=3, stiffness=1e4, pressure=PRESSURE, log=log)


def drop_rattlers(net):
    """Remove grains with fewer than d + 1 contacts (walls included), repeatedly (§2 counting)."""
    for _ in range(50):
        bad = (~net.fixed) & (net.coordination() < net.dim + 1)
        if not bad.any():
            return net
        net = net.filter(~bad)
    return net


@pytest.mark.lammps
def test_static_under_gravity(pack):
    md = pack.metadata
    assert md["protocol"] == "isotropic" and md["sides"] == "periodic" and md["gravity"] == 1.0
    # static: the residual recomputed from the extracted forces, as pour's criterion
    assert pack.max_residual() < md["ftol"]
    # the floor carries the whole weight (sum rule of the vertical balance), to ftol per grain
    v = pack.vertical
    floor_up = -np.sum(pack.wall_normal_forces * pack.wall_normals[:, v])
    weight = np.sum(pack.masses) * md["gravity"]
    assert abs(floor_up - weight) < md["ftol"] * pack.mean_weight * pack.n_grains
    assert set(pack.wall_names) == {"floor"}
    assert pack.periodic[0] and not pack.periodic[v]


@pytest.mark.lammps
def test_frictionless(pack):
    md = pack.metadata
    assert md["friction"] == 0 and md["k_t"] == 0 and md["tangential_law"] == "none"
    assert np.all(pack.tangential_forces == 0) and np.all(pack.wall_tangential_forces == 0)
    assert np.all(pack.normal_forces > 0)


@pytest.mark.lammps
def test_near_isostatic(pack):
    """Frictionless: N_c + N_w ≈ d M once rattlers are dropped (§2); soft grains give a small excess."""
    c = pack.counts()
    assert abs(c["excess_per_grain"]) < 0.1
    core = drop_rattlers(pack)
    excess = core.n_contacts + core.n_walls - core.dim * core.n_grains
    # a stable frictionless pack needs N >= d M' - 1 (the free horizontal translation of periodic sides);
    # at kappa = 1e4 the soft excess per grain is a few percent (δZ ~ sqrt(overlap), issue 6)
    assert excess >= -1
    assert excess / core.n_grains < 0.1


@pytest.mark.lammps
def test_compression_history(pack):
    """The compressed periodic state was jammed at the target pressure: phi near 2D random close packing.

    Windows: the pressure is the protocol's own acceptance criterion (``plo = 0.5`` of the target). The
    packing fraction is jamming's: frictionless disks of a few-percent polydispersity jam at
    phi_J ~ 0.84 (O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003): 0.842 for their bidisperse mix),
    the pressure P = 10 m g / d against k_n = 1e4 m g / d adds overlaps of order P / k_n ~ 1e-3 d, i.e.
    phi - phi_J ~ 1e-3, and the jamming point of a 200-disk system scatters by about 0.01 from sample to
    sample (O'Hern et al.'s width ~ N^-0.55). 0.82-0.87 is phi_J within those.
    """
    md = pack.metadata
    assert md["iso_pressure"] >= 0.5 * PRESSURE
    assert 0.82 < md["iso_phi"] < 0.87
    assert md["iso_steps"] > 0 and md["settle_steps"] > 0
    assert md["width"] == pytest.approx(pack.box_hi[0] - pack.box_lo[0], rel=1e-12)
    # k_n follows the pour definition kappa = k_n d / (m g) with d = 1, m = pi/4
    assert md["k_n"] == pytest.approx(1e4 * np.pi / 4, rel=1e-12)


@pytest.mark.lammps
def test_netcheck(pack, tmp_path):
    path = tmp_path / "iso.h5"
    io.write_network(path, pack)
    out = subprocess.run([sys.executable, str(netcheck_path()), str(path), "--solve"], capture_output=True,
                         text=True, check=True)
    rep = json.loads(out.stdout.strip().splitlines()[-1])
    assert rep["max_residual_mg"] < 1e-6 and rep["max_tangential_over_normal"] == 0


@pytest.mark.parametrize("bad", [dict(phi=0.2), dict(phi=1.2), dict(pressure=0.0), dict(pressure=float("inf")),
                                 dict(aspect=0.0), dict(grains=0), dict(dim=4), dict(stiffness=-1.0),
                                 dict(erate=0.0), dict(plo=2.0)])
def test_bad_input(bad):
    with pytest.raises(InputError):
        IsotropicParams(**bad).validated()


@pytest.mark.lammps
def test_unjammed_phi_is_refused(tmp_path):
    """Below jamming (phi = 0.6 in 2D) the relaxed periodic pack carries no pressure: no pack is made."""
    with pytest.raises(InputError, match="not jammed"):
        isotropic(grains=60, phi=0.6, log=tmp_path / "iso.log")


@pytest.mark.lammps
def test_pack_cli_isotropic_protocol(tmp_path):
    import json, subprocess, sys
    out = tmp_path / "iso.h5"
    r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--protocol", "isotropic", "--grains", "80",
                        "--json", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["protocol"] == "isotropic" and s["max_residual_mg"] < 1e-6
    r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--protocol", "isotropic", "--friction", "0.3",
                        "--out", str(tmp_path / "bad.h5")], capture_output=True, text=True)
    assert r.returncode == 2 and "frictionless" in r.stderr and not (tmp_path / "bad.h5").exists()
