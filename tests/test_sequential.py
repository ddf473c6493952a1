"""Random sequential deposition (paper §3) and the channel soft mode (§2, Fig. 2): invariants and exact cases."""
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from nullstress import InputError, io
from nullstress.network import Support, SupportKind
from topdown_oracle import topdown
from nullstress.packing import sequential as seq

from helpers import netcheck_path


def _touching_pairs(net, tol=1e-10):
    """Independent neighbour search: every pair with surface gap < tol (minimum image), and the min gap."""
    P = net.positions.copy()
    L = net.box_hi - net.box_lo
    P[:, -1] -= P[:, -1].min()
    box = None
    if net.periodic.any():
        P[:, :-1] %= L[:-1]
        box = np.concatenate([L[:-1], [1e9]])
    pr = cKDTree(P, boxsize=box).query_pairs(2 * net.radii.max() + 1e-6, output_type="ndarray")
    dv = net.positions[pr[:, 1]] - net.positions[pr[:, 0]]
    dv -= net.periodic * L * np.round(dv / L)
    gap = np.linalg.norm(dv, axis=1) - net.radii[pr].sum(axis=1)
    not_floor = ~(net.fixed[pr[:, 0]] & net.fixed[pr[:, 1]])
    return pr[(gap < tol) & not_floor], gap[not_floor].min()


def _grain_supporters(net, sup):
    """(N, d) supporting rows, -1 for walls; fixed floor grains are rows too."""
    return sup.supporters(net)


CASES = [(2, "walls"), (2, "periodic"), (3, "walls"), (3, "periodic")]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}d-{c[1]}")
def pack(request):
    dim, sides = request.param
    n, w = (1500, 16) if dim == 2 else (1500, 7)
    return seq.sequential(dim, n, w, radii="uniform:0.2", seed=7, sides=sides, floor="rough")


def test_exactly_d_supporters_and_isostatic_count(pack):
    net, sup = pack
    d = net.dim
    free = ~net.fixed
    assert np.array_equal(sup.order >= 0, free)
    assert np.all(sup.kind[free] != SupportKind.NONE) and np.all(sup.index[free] >= 0)
    # the d supporting contacts of a grain are distinct and all involve that grain
    for k in range(d):
        g = free & (sup.kind[:, k] == SupportKind.CONTACT)
        assert np.all(np.any(net.pairs[sup.index[g, k]] == np.nonzero(g)[0][:, None], axis=1))
        w = free & (sup.kind[:, k] == SupportKind.WALL)
        assert np.array_equal(net.wall_grains[sup.index[w, k]], np.nonzero(w)[0])
    key = sup.kind.astype(np.int64) * 10**9 + sup.index
    assert all(len(set(r)) == d for r in key[free])
    # generic radii: every contact is a support, exactly isostatic with walls and floor counted (§2)
    c = net.counts()
    assert c["contacts"] + c["wall_contacts"] == d * c["grains"]
    assert c["excess_total"] == 0
    assert net.metadata["degenerate_contacts"] == 0 and net.metadata["degenerate_wall_contacts"] == 0


def test_order_is_topological(pack):
    net, sup = pack
    s = _grain_supporters(net, sup)
    free = ~net.fixed
    rows = np.repeat(np.nonzero(free)[0], net.dim)
    other = s[free].ravel()
    g = other >= 0
    earlier = net.fixed[other[g]] | (sup.order[other[g]] < sup.order[rows[g]])
    assert earlier.all()


def test_gravity_inside_supporter_cone(pack):
    net, sup = pack
    a = seq.self_weight_coefficients(net, sup)
    free = ~net.fixed
    assert np.all(a[free] > 0)
    # the shares balance the weight exactly: sum_k a_k n_k = -e_z
    _, nout = seq._supporting_normals(net, sup)
    cols = [0, 2] if net.dim == 2 else [0, 1, 2]
    tot = np.einsum("ik,ikc->ic", a[free], nout[free][:, :, cols])
    g = np.zeros(net.dim)
    g[-1] = -1
    assert np.abs(tot - g).max() < 1e-12


def test_no_overlap_and_exact_supports(pack):
    net, sup = pack
    touching, min_gap = _touching_pairs(net)
    assert min_gap > -1e-10
    assert np.abs(net.overlaps).max() < 1e-10 * net.mean_diameter
    # every geometric touch is a listed contact and vice versa
    listed = {tuple(p) for p in np.sort(net.pairs, axis=1)}
    assert {tuple(p) for p in np.sort(touching, axis=1)} == listed
    # wall contacts are exact: centre at one radius from its wall
    if net.n_walls:
        x = net.positions[net.wall_grains]
        ax = np.argmax(np.abs(net.wall_normals), axis=1)
        lo = net.wall_normals[np.arange(net.n_walls), ax] < 0
        dist = np.where(lo, x[np.arange(net.n_walls), ax] - net.box_lo[ax],
                        net.box_hi[ax] - x[np.arange(net.n_walls), ax])
        assert np.abs(dist - net.radii[net.wall_grains]).max() < 1e-10


def test_floor_grains_touch(pack):
    net, _ = pack
    f = net.fixed
    assert f.sum() == net.metadata["floor_grains"] > 0
    if net.dim == 2:
        # a chain resting on z = 0, each disk touching the next
        x, z, r = net.positions[f, 0], net.positions[f, 1], net.radii[f]
        assert np.allclose(z, r, atol=1e-12)
        dx = np.diff(x)
        assert np.allclose(np.hypot(dx, np.diff(z)), r[1:] + r[:-1], atol=1e-12)


def test_full_load_forces_balance_and_match_solver(pack):
    """Top-down solve (§4): the oracle balances every grain; the package's one kernel gives the same forces."""
    net, sup = pack
    fn, fw = topdown(net, sup)               # the slow independent oracle
    scale = max(np.abs(fn).max(), 1.0)
    res = net.with_forces(fn, fw).max_residual()
    assert res < 1e-10 * scale
    gn, gw = seq.full_load_forces(net, sup)
    assert np.abs(gn - fn).max(initial=0) < 1e-10 * scale and np.abs(gw - fw).max(initial=0) < 1e-10 * scale


def test_tensile_forces_under_full_load_2d():
    """Paper §3: positivity is not automatic. With frozen supports a disordered pack's full-weight forces
    alternate in sign and grow exponentially with depth, so deep down a contact's sign is a coin flip.

    Windows: deep bins tend to half tensile (the limit of sign-alternating forces whose amplitude grows
    faster than the load added per layer). Seeds 1-8 of this configuration gave deep-bin fractions
    0.43-0.48 (bin minimum), deep means 0.49-0.51, growth lengths 5.7-7.3 d and surface fractions
    0.03-0.10; the windows below sit outside that spread.
    """
    net, sup = seq.sequential(2, 6000, 60, seed=3, sides="periodic")
    prof = seq.full_load_profile(net, sup, bin_width=4.0)
    deep = (prof["depth"] > 30) & (prof["count"] > 50)
    assert deep.any() and np.all(prof["tensile_fraction"][deep] > 0.4)
    assert abs(prof["tensile_fraction"][deep].mean() - 0.5) < 0.05
    assert 4.0 < prof["growth_length"] < 10.0
    # near the surface the weight of a few layers is still carried compressively by most contacts
    assert prof["tensile_fraction"][0] < 0.2


def test_mono_lattice_floor_gives_triangular_crystal():
    net, sup = seq.sequential(2, 300, 15, radii="mono", seed=4, sides="periodic", floor="lattice")
    free = ~net.fixed
    _, nout = seq._supporting_normals(net, sup)
    ang = np.degrees(np.arctan2(nout[free, :, 0], -nout[free, :, 2]))
    assert np.allclose(np.sort(ang, axis=1), [-30.0, 30.0], atol=1e-9)
    # pocket disk: each supporter carries W / (2 cos 30 deg) of the grain's own weight
    shares = seq.self_weight_coefficients(net, sup)[free]
    assert np.allclose(shares, 1 / (2 * np.cos(np.pi / 6)), atol=1e-9)
    # rows of the triangular lattice: heights 1/2 + k sqrt(3)/2, x on the (half-)integer sites
    k = (net.positions[free, 1] - 0.5) / (np.sqrt(3) / 2)
    assert np.allclose(k, np.round(k), atol=1e-9)
    assert np.allclose(net.positions[free, 0] * 2, np.round(net.positions[free, 0] * 2), atol=1e-9)
    # the touching side neighbours are listed, horizontal, and reported as degenerate
    deg = np.asarray(net.metadata["degenerate_contact_index"], int)
    assert len(deg) == net.metadata["degenerate_contacts"] > 0
    assert np.allclose(np.abs(net.normals[deg, 0]), 1.0, atol=1e-12)
    assert net.counts()["excess_total"] == len(deg)
    # the crystal carries its full weight with positive forces
    fn, fw = seq.full_load_forces(net, sup)
    assert np.all(np.delete(fn, deg) > 0) and np.all(fn[deg] == 0)


def test_mono_3d_lattice_degenerate_sites_recorded():
    net, sup = seq.sequential(3, 600, 6, radii="mono", seed=2, sides="periodic", floor="lattice")
    touching, min_gap = _touching_pairs(net)
    assert min_gap > -1e-10
    assert len(touching) == net.n_contacts
    a = seq.self_weight_coefficients(net, sup)
    free = ~net.fixed
    assert np.all(a[free] > -1e-9)
    assert net.metadata["zero_share_supports"] == int((a[free].min(axis=1) < 1e-9).sum())


@pytest.mark.parametrize("dim", [2, 3])
def test_same_seed_same_pack(dim):
    w = 10 if dim == 2 else 6
    a, sa = seq.sequential(dim, 300, w, seed=11)
    b, sb = seq.sequential(dim, 300, w, seed=11)
    c, _ = seq.sequential(dim, 300, w, seed=12)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.pairs, b.pairs)
    assert np.array_equal(sa.kind, sb.kind) and np.array_equal(sa.index, sb.index)
    assert not np.array_equal(a.positions, c.positions)


@pytest.mark.parametrize("dim", [2, 3])
def test_relabelling_changes_nothing_physical(dim):
    net, sup = seq.sequential(dim, 400, 10 if dim == 2 else 6, seed=5, sides="periodic")
    perm = np.random.default_rng(0).permutation(net.n_grains)
    pn = net.permuted(perm)
    ps = Support(sup.order[perm], sup.kind[perm], sup.index[perm], sup.rule)
    assert pn.counts() == net.counts()
    a = seq.self_weight_coefficients(net, sup)
    b = seq.self_weight_coefficients(pn, ps)
    assert np.allclose(b[~pn.fixed], a[perm][~pn.fixed], rtol=0, atol=1e-12)
    f1, w1 = seq.full_load_forces(net, sup)
    f2, w2 = seq.full_load_forces(pn, ps)
    assert np.allclose(f1, f2, rtol=1e-12, atol=1e-12) and np.allclose(w1, w2, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kw, msg", [
    (dict(width=0.9), "below the largest grain diameter"),
    (dict(grains=0), "at least 1 grain"),
    (dict(floor="bumpy"), "floor='bumpy' not recognised"),
    (dict(sides="open"), "sides='open' not recognised"),
    (dict(radii="gauss:0.1"), "not recognised"),
    (dict(dim=4), "expected 2"),
])
def test_bad_input(kw, msg):
    args = dict(dim=2, grains=10, width=10)
    args.update(kw)
    with pytest.raises(InputError, match=msg):
        seq.sequential(**args)


# ------------------------------------------------------------------------------------------ channel soft mode
def test_channel_soft_mode_virtual_work():
    """Fig. 2: widening by delta keeps the topology; the lid moves by epsilon ~ delta, and the solver's
    wall/lid force ratio with gravity removed equals -epsilon/delta (virtual work of the soft mode)."""
    kw = dict(grains=40, width=6.0, radii="uniform:0.2", seed=1)
    r1 = seq.channel_soft_mode(delta=1e-7, **kw)
    r2 = seq.channel_soft_mode(delta=2e-7, **kw)
    assert r1["same_topology"] and r2["same_topology"]
    assert r1["epsilon"] != 0
    assert abs(r2["epsilon"] / r1["epsilon"] - 2) < 1e-3  # linear in delta
    (net, sup), _ = r1["packs"]
    # lid force F down on the top grain, no gravity; frozen-support solve
    load = np.zeros_like(net.body_forces)
    load[r1["top_grain"], -1] = -1.0
    fn, fw = seq.full_load_forces(net.replace(body_forces=load), sup)
    xhi = net.wall_names.index("xhi")
    fx = fw[net.wall_labels == xhi].sum()
    assert fx == pytest.approx(r1["ratio"], rel=1e-4)


def test_max_topology_delta():
    kw = dict(grains=30, width=5.0, seed=2)
    dmax = seq.max_topology_delta(rtol=1e-2, **kw)
    assert 0 < dmax < 5.0
    assert seq.channel_soft_mode(delta=dmax, **kw)["same_topology"]
    assert not seq.channel_soft_mode(delta=1.05 * dmax, **kw)["same_topology"]


# ------------------------------------------------------------------------------------------ CLI
def test_cli_writes_file_with_support(tmp_path, capsys):
    from nullstress.cli import main
    out = tmp_path / "seq.h5"
    rc = main(["sequential", "--dim", "2", "--grains", "500", "--width", "12", "--seed", "3", "--json",
               "--full-load", "--out", str(out)])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["grains"] == 500 and s["excess_total"] == 0
    assert 0 < s["full_load_tensile_fraction"] < 1 and len(s["full_load_tensile_by_depth"]) > 1
    net = io.read_network(out)
    sup = io.read_support(out)
    ref, rsup = seq.sequential(2, 500, 12, seed=3)
    assert np.array_equal(net.positions, ref.positions) and np.array_equal(sup.index, rsup.index)
    chk = json.loads(subprocess.run([sys.executable, str(netcheck_path()), str(out), "--solve"], check=True,
                                    capture_output=True, text=True).stdout)
    assert chk["excess_total"] == 0 and chk["normal_unit_err"] < 1e-12
    assert chk["indep_solve_residual_mg"] < 1e-6 and chk["support_keys"] == ["index", "kind", "order"]


@pytest.mark.parametrize("extra", [["--width", "0.5"], ["--grains", "0"], ["--floor", "bumpy"],
                                   ["--sides", "open"]])
def test_cli_bad_input_writes_nothing(tmp_path, capsys, extra):
    from nullstress.cli import main
    out = tmp_path / "bad.h5"
    args = {"--grains": "10", "--width": "10"}
    args.update(dict(zip(extra[::2], extra[1::2])))
    argv = ["sequential", "--out", str(out)] + [x for kv in args.items() for x in kv]
    assert main(argv) == 2
    assert "error" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("sides", ["walls", "periodic"])
@pytest.mark.parametrize("floor", ["rough", "lattice"])
def test_3d_floor_has_no_hole_a_grain_can_pass(sides, floor):
    net, _ = seq.sequential(3, 50, 7, radii="uniform:0.2", seed=3, sides=sides, floor=floor)
    hole = seq.floor_hole_radius(net, spacing=0.01)
    assert hole < net.radii[~net.fixed].min() - 0.02
    # floor grains do not overlap one another (minimum image in periodic directions)
    x, r = net.positions[net.fixed], net.radii[net.fixed]
    L = (net.box_hi - net.box_lo)[:2]
    dv = x[:, None, :2] - x[None, :, :2]
    dv -= net.periodic[:2] * L * np.round(dv / L)
    gap = np.linalg.norm(dv, axis=2) - (r[:, None] + r[None, :])
    np.fill_diagonal(gap, np.inf)
    assert gap.min() > -1e-12


def test_too_wide_size_distribution_for_3d_floor():
    with pytest.raises(InputError, match="fall through"):
        seq.sequential(3, 10, 8, radii="uniform:0.8")


def test_3d_first_layer_on_lattice_sits_in_hollows():
    """Equal spheres on a triangular layer of equal touching spheres: the first layer sits in the hollows,
    a regular tetrahedron with its three supporters, at height a/2 + a sqrt(2/3), supporters at
    arccos(sqrt(2/3)) = 35.26 deg from the vertical."""
    net, sup = seq.sequential(3, 60, 9, radii="mono", seed=1, sides="periodic", floor="lattice")
    a = 2 * net.radii[net.fixed][0]
    assert a == pytest.approx(1.0)
    s = sup.supporters(net)
    first = ~net.fixed & np.all(net.fixed[np.maximum(s, 0)] & (s >= 0), axis=1)
    assert first.sum() > 10
    assert np.allclose(net.positions[first, 2], a / 2 + a * np.sqrt(2 / 3), atol=1e-12)
    _, nout = seq._supporting_normals(net, sup)
    cos = -nout[first][:, :, 2]
    assert np.allclose(cos, np.sqrt(2 / 3), atol=1e-12)
    shares = seq.self_weight_coefficients(net, sup)[first]
    assert np.allclose(shares, 1 / (3 * np.sqrt(2 / 3)), atol=1e-12)  # W / (3 cos theta) each
