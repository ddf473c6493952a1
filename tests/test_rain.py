"""Rain packs (physical sequential deposition in LAMMPS): static, compressive, netcheck-clean, reproducible."""
import json
import subprocess
import sys

import numpy as np
import pytest

from nullstress import InputError, io
from nullstress.packing.rain import RainParams, compare_packs, pack_statistics, rain, support_report

from helpers import netcheck_path
SMALL = dict(dim=2, grains=120, width=10.0, batch=10, seed=4, freeze=4.0)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    batches = []
    net = rain(**SMALL, batch_progress=lambda b, n, g, ke: batches.append((b, n, g, ke)))
    path = tmp_path_factory.mktemp("rain") / "rain.h5"
    io.write_network(path, net)
    return net, path, batches


@pytest.mark.lammps
def test_rain_pack_is_static_from_the_file(small):
    net, path, _ = small
    back = io.read_network(path)
    assert back.n_free == SMALL["grains"]
    # force balance recomputed from the stored forces, against the pour criterion
    assert back.max_residual() < 1e-6
    assert back.metadata["protocol"] == "rain"


@pytest.mark.lammps
def test_rain_frictionless_forces_are_all_compressive(small):
    net, _, _ = small
    assert net.n_contacts > SMALL["grains"]        # a connected pile, not a gas
    assert np.all(net.normal_forces > 0)
    assert np.all(net.wall_normal_forces > 0)
    assert np.all(net.overlaps > 0)
    assert np.all(net.tangential_forces == 0)      # mu = 0: no tangential law at all


@pytest.mark.lammps
def test_rain_netcheck_passes(small):
    _, path, _ = small
    out = subprocess.run([sys.executable, str(netcheck_path()), str(path), "--solve"], capture_output=True, text=True,
                         check=True)
    r = json.loads(out.stdout)
    assert r["grains"] == SMALL["grains"]
    assert r["max_residual_mg"] < 1e-6
    assert r["min_normal_force"] > 0
    assert r["indep_solve_residual_mg"] < 1e-8


@pytest.mark.lammps
def test_rain_batches_and_freezing(small):
    net, _, batches = small
    md = net.metadata
    nb = -(-SMALL["grains"] // SMALL["batch"])
    assert [b[0] for b in batches] == list(range(1, nb + 1))
    assert [b[2] for b in batches] == [min(SMALL["batch"] * k, SMALL["grains"]) for k in range(1, nb + 1)]
    # every batch settled below the criterion before the next came
    assert all(b[3] < md["kebatch"] for b in batches)
    # a pile ~12 d high frozen below 4 d: grains were frozen, and all were released for the final settle
    assert md["max_frozen"] > 0
    assert md["settle_steps"] > 0 and md["rain_steps"] > 0


@pytest.mark.lammps
def test_rain_statistics_are_consistent(small):
    net, _, _ = small
    s = pack_statistics(net)
    assert abs(sum(s["angle_histogram"]) - 1) < 1e-12
    assert 0 <= s["mean_angle_deg"] <= 90
    c = net.counts()
    assert s["excess_total"] == c["contacts"] + c["wall_contacts"] - 2 * c["grains"]
    # relabelling the grains changes none of the statistics
    perm = np.random.default_rng(0).permutation(net.n_grains)
    s2 = pack_statistics(net.permuted(perm))
    for k in ("Z", "excess_per_grain", "mean_angle_deg", "fabric_vertical"):
        assert s2[k] == pytest.approx(s[k], rel=1e-12)
    cmp = compare_packs(net, net.permuted(perm))
    assert cmp["angle_tv_distance"] < 1e-12
    lo = support_report(net)
    assert lo["grains"] == SMALL["grains"]
    assert lo["on_loops"] == sum(k * v for k, v in lo["loop_sizes"].items())


@pytest.mark.lammps
def test_rain_is_reproducible():
    a = rain(dim=2, grains=24, width=8.0, batch=8, seed=9)
    b = rain(dim=2, grains=24, width=8.0, batch=8, seed=9)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.radii, b.radii)
    c = rain(dim=2, grains=24, width=8.0, batch=8, seed=10)
    assert not np.array_equal(a.radii, c.radii)


@pytest.mark.parametrize("bad", [dict(batch=0), dict(grains=0), dict(width=1.5), dict(freeze=1.0),
                                 dict(kebatch=0.0), dict(sides="open"), dict(drop=-1.0)])
def test_rain_bad_input(bad):
    with pytest.raises(InputError):
        RainParams(**{**SMALL, **bad}).validated()


def test_rain_params_from_pour_params():
    from nullstress.packing.pour import PourParams
    from nullstress.packing.rain import from_pour_params
    p = from_pour_params(PourParams(dim=3, grains=50, width=5.0, seed=7, friction=0.3), batch=5)
    assert (p.dim, p.grains, p.width, p.seed, p.friction, p.batch) == (3, 50, 5.0, 7, 0.3, 5)
    assert p.validated().freeze == 10.0
