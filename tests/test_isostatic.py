"""The isostatic solver against closed forms and invariants (paper §2, §4, §6.1)."""
import numpy as np
import pytest

from nullstress import ContactNetwork, InputError, LoopError, Support, UnderdeterminedError
from nullstress.network import SupportKind
from topdown_oracle import topdown
from nullstress import isostatic as I
from nullstress.packing import lattices as L


# ----------------------------------------------------------------------------------------- helpers
def stacked_pack(n_floor=12, layers=8, seed=1, periodic=True):
    """A small exact sequential pack: each new disk touches two neighbouring disks of the layer below.

    Floor disks (fixed, random radii, random gaps) sit on a line; every later layer puts one disk of random
    radius on each neighbouring pair of the layer below (upper intersection of the two contact circles),
    skipping it if it would overlap any disk already placed. Every grain has exactly its two supporters as
    contacts, so the pack is isostatic and the deposition order is a valid sequential support order.
    """
    rng = np.random.default_rng(seed)
    r0 = rng.uniform(0.45, 0.55, n_floor)
    gaps = rng.uniform(0.15, 0.35, n_floor)
    x0 = np.cumsum(np.r_[0, (r0[:-1] + r0[1:]) + gaps[:-1]])
    Lx = x0[-1] + r0[-1] + r0[0] + gaps[-1]
    pos = [np.array([x, 0.5]) for x in x0]
    rad = list(r0)
    sups = [None] * n_floor
    prev = list(range(n_floor))

    def mi(dx):
        dx = np.array(dx, float)
        if periodic:
            dx[..., 0] -= Lx * np.round(dx[..., 0] / Lx)
        return dx

    def place(a, b, r):
        pa = pos[a]
        pb = pa + mi(pos[b] - pa)
        D = np.linalg.norm(pb - pa)
        ra, rb = rad[a] + r, rad[b] + r
        t = (ra**2 - rb**2 + D**2) / (2 * D)
        h = np.sqrt(max(ra**2 - t**2, 0.0))
        e = (pb - pa) / D
        p = pa + t * e + h * np.array([-e[1], e[0]])
        dd = np.linalg.norm(np.stack([mi(q) for q in (np.array(pos) - p)]), axis=1) - (np.array(rad) + r)
        dd[[a, b]] = 1.0
        return p, dd.min()

    def fit(a, b):
        """Largest-gap placement of a disk on (a, b), shrinking it until it fits; None if it cannot."""
        D = np.linalg.norm(mi(pos[b] - pos[a]))
        rmin = max(0.5 * (D - rad[a] - rad[b]) + 1e-3, 0.3)
        if rmin > 0.7:
            return None
        r = max(rng.uniform(0.45, 0.55), rmin + 0.02)
        p, gap = place(a, b, r)
        if gap <= 1e-6:
            lo, hi = rmin, r
            for _ in range(50):
                r = 0.5 * (lo + hi)
                p, gap = place(a, b, r)
                lo, hi = (r, hi) if gap > 1e-6 else (lo, r)
            r = lo
            p, gap = place(a, b, r)
        return (p, r) if gap > 1e-6 else None

    for _l in range(layers):
        new = []
        for a, b in zip(prev, prev[1:] + ([prev[0]] if periodic else [])):
            got, sp_ = fit(a, b), (a, b)
            if got is None and new:          # rest on the disk just placed instead (a real deposit would)
                got, sp_ = fit(new[-1], b), (new[-1], b)
            if got is None:
                continue
            p, r = got
            if periodic:
                p[0] = p[0] % Lx
            pos.append(p)
            rad.append(r)
            sups.append(sp_)
            if sp_[0] != a:
                new[-1] = len(pos) - 1
            else:
                new.append(len(pos) - 1)
        if len(new) < 3:
            raise RuntimeError(f"stacked_pack: layer {_l} died out; try another seed")
        new.sort(key=lambda q: pos[q][0])
        prev = new
    pos = np.array(pos)
    rad = np.array(rad)
    N = len(pos)
    fixed = np.zeros(N, bool)
    fixed[:n_floor] = True
    pairs = []
    kind = np.full((N, 2), SupportKind.NONE, np.int8)
    index = -np.ones((N, 2), np.int64)
    for q in range(n_floor, N):
        for k, s in enumerate(sups[q]):
            kind[q, k] = SupportKind.CONTACT
            index[q, k] = len(pairs)
            pairs.append((s, q))
    order = np.where(fixed, -1, np.arange(N) - n_floor)
    net = ContactNetwork.from_arrays(pos, rad, fixed=fixed, pairs=pairs, gravity=1.0,
                                     box_lo=[0.0, 0.0], box_hi=[Lx, pos[:, 1].max() + 1],
                                     periodic=[periodic, False])
    assert np.abs(net.overlaps).max() < 1e-9
    return net, Support(order, kind, index, "sequential")


def rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def all_f(sol):
    return np.concatenate([sol.normal_forces, sol.wall_normal_forces])


def contact_stress(net, f):
    """Sum over grain-grain contacts of f n (x) l (paper §4, Eq. sigma.of.n without the volume)."""
    return np.einsum("c,ci,cj->ij", f, net.normals, net.branch_vectors)


# ----------------------------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("theta", [0.15, 0.6, 1.3])
def test_pocket_disk(theta):
    net, sup = L.pocket_disk(theta)
    exact, _ = L.pocket_disk_forces(net)
    s = I.solve_forces(net)
    assert s.status == "isostatic" and s.self_stress == 0 and s.soft_modes == 0
    assert rel(s.normal_forces, exact) < 1e-14
    p = I.propagate(net, sup)
    assert rel(p.normal_forces, exact) < 1e-14
    assert p.residual_mg < 1e-14


@pytest.mark.parametrize("sides", ["both", "left"])
def test_square_lattice_vertical_load_runs_down_columns(sides):
    nx, ny = 4, 5
    net, sup = L.square_lattice(nx, ny, sides)
    c = I.count(net)
    assert c["soft_modes"] == 0
    assert c["self_stress"] == (ny if sides == "both" else 0)
    s = I.solve_forces(net)
    assert s.status == ("hyperstatic" if sides == "both" else "isostatic")
    f, fw = L.square_lattice_forces(net)
    assert rel(all_f(s), np.concatenate([f, fw])) < 1e-12
    assert abs(contact_stress(net, s.normal_forces)[0, 1]) < 1e-12 * np.abs(f).max()
    p = I.propagate(net, sup)
    assert rel(np.concatenate([p.normal_forces, p.wall_normal_forces]), np.concatenate([f, fw])) < 1e-14


def test_square_lattice_horizontal_force_runs_along_its_row():
    nx, ny = 5, 4
    net, sup = L.square_lattice(nx, ny, "left")
    src = 2 * nx + 3                                   # row 2, column 3
    g = I.green_function(net, sup, src, [-1.0, 0.0])   # pushes left: compressive along the row
    # sigma^xx propagates along y = const: only the horizontal contacts left of the source, and xlo
    hor = np.abs(net.normals[:, 0]) > 0.5
    y = net.positions[net.pairs[:, 0], 1]
    xs = net.positions[net.pairs[:, 1], 0]
    on_row = hor & np.isclose(y, 2.5) & (xs <= 3.5)
    assert np.allclose(g.normal_forces[on_row], 1.0, rtol=0, atol=1e-15)
    assert np.all(g.normal_forces[~on_row] == 0.0)
    assert abs(contact_stress(net, g.normal_forces)[0, 1]) == 0.0


def test_triangular_lattice_exact_linear_forces():
    net, sup = L.triangular_lattice(6, 7)
    exact, _ = L.triangular_lattice_forces(net)
    s = I.solve_forces(net)
    assert s.status == "isostatic"
    assert rel(s.normal_forces, exact) < 1e-12
    p = I.propagate(net, sup)
    assert rel(p.normal_forces, exact) < 1e-14


def test_hexagonal_lattice_hyperstatic_self_stress_count():
    nx, ny = 6, 4
    net, sup = L.hexagonal_lattice(nx, ny)
    c = I.count(net)
    assert c["rank"] == 2 * nx * ny and c["soft_modes"] == 0
    assert c["self_stress"] == nx * ny
    assert c["rank_from_soft"] == c["rank_from_self_stress"]
    s = I.solve_forces(net)
    assert s.status == "hyperstatic" and s.self_stress == nx * ny
    assert s.residual_mg < 1e-12
    # the 4-contact exact forces (side contacts idle) also balance: they differ from min-norm by self-stress
    tri, _ = L.triangular_lattice(nx, ny)
    exact, _ = L.triangular_lattice_forces(tri)
    fe = np.zeros(net.n_contacts)
    fe[: len(exact)] = exact
    assert net.with_forces(fe, np.zeros(0)).max_residual() < 1e-13


def test_rhombus_lattices_propagate_equals_solve():
    for net, sup in (L.sheared_square_lattice(5, 4, -0.3, "left"), L.buckled_square_lattice(2, 3, 0.2)):
        s = I.solve_forces(net)
        assert s.status == "isostatic"
        p = I.propagate(net, sup)
        assert rel(np.r_[p.normal_forces, p.wall_normal_forces], all_f(s)) < 1e-12


def test_buckled_lattice_bottom_forces_oscillate_but_cells_average():
    # Fig. 3 and §4: under a vertical load the forces on the bottom sites alternate left and right, while
    # their vertical parts (the stress crossing the row) equal the mean weight per site
    ncx, ncy = 3, 2
    net, sup = L.buckled_square_lattice(ncx, ncy, 0.15)
    p = I.propagate(net, sup)
    pts, fb = I.boundary_forces(net, p.normal_forces, p.wall_normal_forces)
    fl = np.nonzero(net.fixed)[0]
    F = np.zeros((net.n_grains, 2))
    np.add.at(F, net.pairs[:, 0], -p.normal_forces[:, None] * net.normals)
    np.add.at(F, net.pairs[:, 1], p.normal_forces[:, None] * net.normals)
    Ff = F[fl[np.argsort(net.positions[fl, 0])]]
    assert np.all(np.sign(Ff[:-1, 0]) == -np.sign(Ff[1:, 0])) and np.abs(Ff[:, 0]).min() > 0.1
    w_per_site = -net.body_forces[~net.fixed, 1].sum() / len(fl)
    assert np.allclose(-Ff[:, 1], w_per_site, rtol=1e-13)
    # the unbuckled lattice (one grain per cell): no horizontal force at all
    net0, sup0 = L.buckled_square_lattice(ncx, ncy, 0.0)
    p0 = I.propagate(net0, sup0)
    _, fb0 = I.boundary_forces(net0, p0.normal_forces, p0.wall_normal_forces)
    F0 = np.zeros((net0.n_grains, 2))
    np.add.at(F0, net0.pairs[:, 1], p0.normal_forces[:, None] * net0.normals)
    np.add.at(F0, net0.pairs[:, 0], -p0.normal_forces[:, None] * net0.normals)
    assert np.abs(F0[net0.fixed, 0]).max() < 1e-13


# ----------------------------------------------------------------------------------------- random sequential
def test_propagate_equals_solve_forces_on_sequential_pack():
    net, sup = stacked_pack(14, 10, seed=3)
    c = I.count(net)
    assert c["excess_total"] == 0 and c["rank"] == c["dM"] and c["self_stress"] == 0
    assert c["square_lu_nonsingular"] is True
    s = I.solve_forces(net)
    assert s.status == "isostatic" and s.residual_mg < 1e-10
    p = I.propagate(net, sup)
    assert rel(p.normal_forces, s.normal_forces) < 1e-10
    qn, qw = topdown(net, sup)               # the slow independent oracle
    assert rel(qn, p.normal_forces) < 1e-13 and len(qw) == len(p.wall_normal_forces) == 0   # a fixed floor
    assert p.levels >= 10


def test_relabelling_invariance():
    net, sup = stacked_pack(14, 10, seed=1)
    rng = np.random.default_rng(0)
    perm = rng.permutation(net.n_grains)
    net2 = net.permuted(perm)
    sup2 = Support(sup.order[perm], sup.kind[perm], sup.index[perm], sup.rule)
    s1, s2 = I.solve_forces(net), I.solve_forces(net2)
    assert rel(s2.normal_forces, s1.normal_forces) < 1e-12
    p1, p2 = I.propagate(net, sup), I.propagate(net2, sup2)
    assert rel(p2.normal_forces, p1.normal_forces) < 1e-13
    assert I.count(net2)["rank"] == I.count(net)["rank"]


def test_green_function_linear_sum_rule_and_causal():
    net, sup = stacked_pack(14, 10, seed=0)
    free = np.nonzero(~net.fixed)[0]
    a, b = free[-3], free[len(free) // 2]
    fa, fb = np.array([0.3, -1.0]), np.array([-0.2, -0.7])
    ga = I.green_function(net, sup, a, fa)
    gb = I.green_function(net, sup, b, fb)
    gab = I.green_function(net, sup, [a, b], [2 * fa, -3 * fb])
    assert rel(gab.normal_forces, 2 * ga.normal_forces - 3 * gb.normal_forces) < 1e-13
    # sum rule: the boundary receives exactly the applied force
    for g, f in ((ga, fa), (gb, fb)):
        _, fbnd = I.boundary_forces(net, g.normal_forces, g.wall_normal_forces)
        assert np.allclose(fbnd.sum(axis=0), f, rtol=0, atol=1e-13)
    # nothing changes on contacts not reachable downward from the source
    tgt = sup.supporters(net)
    reach = {int(a)}
    stack = [int(a)]
    while stack:
        r = stack.pop()
        for q in tgt[r]:
            if q >= 0 and not net.fixed[q] and int(q) not in reach:
                reach.add(int(q))
                stack.append(int(q))
    reach = np.array(sorted(reach))
    used = np.zeros(net.n_contacts, bool)
    used[sup.index[reach][sup.kind[reach] == SupportKind.CONTACT]] = True
    assert np.all(ga.normal_forces[~used] == 0.0)
    assert np.count_nonzero(ga.normal_forces[used]) > 0


def test_floor_profile_sum_rule():
    net, sup = stacked_pack(14, 10, seed=4)
    free = np.nonzero(~net.fixed)[0]
    top = free[net.positions[free, 1] > np.percentile(net.positions[free, 1], 80)]
    prof = I.floor_profile(net, sup, top)
    assert prof["sum_rule"] < 1e-12
    assert prof["profile"].sum() == pytest.approx(1.0, abs=1e-12)


# ----------------------------------------------------------------------------------------- support graphs
def test_lowest_rule_recovers_lattice_support():
    net, sup = L.triangular_lattice(5, 4, np.radians(40))
    low = I.support_graph(net, "lowest")
    free = ~net.fixed
    assert all(set(low.index[r]) == set(sup.index[r]) for r in np.nonzero(free)[0])
    assert np.all(low.order[free] >= 0)
    st = I.loop_statistics(net, low)
    assert st["on_loops"] == 0 and st["max_rise"] == 0.0
    p = I.propagate(net, low)
    exact, _ = L.triangular_lattice_forces(net)
    assert rel(p.normal_forces, exact) < 1e-14


def arch():
    """Two free disks side by side, each on one fixed disk below-outside: a 2-loop under the lowest rule."""
    th = 0.5
    pos = np.array([[-0.5, 0.0], [0.5, 0.0], [-0.5 - np.sin(th), -np.cos(th)], [0.5 + np.sin(th), -np.cos(th)]])
    return ContactNetwork.from_arrays(pos, np.full(4, 0.5), fixed=[False, False, True, True],
                                      pairs=[[0, 1], [0, 2], [1, 3]], gravity=1.0)


def test_loops_are_found_and_refused():
    net = arch()
    c = I.count(net)
    assert c["soft_modes"] == 1 and c["self_stress"] == 0        # 3 contacts, 4 equations
    sup = I.support_graph(net, "lowest")
    st = I.loop_statistics(net, sup)
    assert st["on_loops"] == 2 and st["loop_sizes"] == {2: 1} and sorted(st["example_loop"]) == [0, 1]
    with pytest.raises(LoopError, match="loop"):
        I.propagate(net, sup)
    # symmetric gravity does not excite the soft mode: the arch stands, thrust w tan(theta)
    s = I.solve_forces(net)
    w = np.pi / 4
    assert s.normal_forces[0] == pytest.approx(w * np.tan(0.5), rel=1e-12)
    # an asymmetric load does: the error names the grains
    load = np.array(net.body_forces)
    load[0, 0] = 0.1
    with pytest.raises(UnderdeterminedError, match="soft mode"):
        I.solve_forces(net, load)


def test_flat_floor_periodic_sliding_mode_allowed():
    # a ring of touching disks on a flat frictionless floor, periodic in x: the row slides freely
    nx = 6
    pos = np.stack([np.arange(nx) + 0.5, np.full(nx, 0.5)], 1)
    pairs = np.stack([np.arange(nx), (np.arange(nx) + 1) % nx], 1)
    net = ContactNetwork.from_arrays(pos, np.full(nx, 0.5), pairs=pairs, box_lo=[0, 0], box_hi=[nx, 2],
                                     periodic=[True, False], wall_grains=np.arange(nx),
                                     wall_normals=np.tile([0.0, -1.0], (nx, 1)), wall_names=["floor"], gravity=1.0)
    c = I.count(net)
    assert c["soft_modes"] == 1 and c["self_stress"] == 1
    assert c["square_lu_nonsingular"] is False
    s = I.solve_forces(net)
    assert s.soft_modes == 1 and s.status == "hyperstatic"
    assert np.allclose(s.wall_normal_forces, np.pi / 4) and np.allclose(s.normal_forces, 0, atol=1e-14)
    load = np.array(net.body_forces)
    load[:, 0] = 0.01
    with pytest.raises(UnderdeterminedError):
        I.solve_forces(net, load)


def test_sequential_rule_needs_record_and_checks_it():
    net, sup = L.square_lattice(3, 3)
    with pytest.raises(InputError, match="recorded"):
        I.support_graph(net, "sequential")
    assert I.support_graph(net, "sequential", recorded=sup) is sup
    bad = Support(sup.order, sup.kind, np.roll(sup.index, 1, axis=0), sup.rule)
    with pytest.raises(InputError):
        I.support_graph(net, "sequential", recorded=bad)


# ----------------------------------------------------------------------------------------- friction, subregions
def test_friction_columns_counted():
    net, _ = L.pocket_disk(0.5)
    c = I.count(net, friction=True)
    assert c["unknowns"] == 4 and c["rank"] == 2 and c["self_stress"] == 2
    s = I.solve_forces(net, friction=True)
    assert s.status == "hyperstatic" and s.network(net).max_residual() < 1e-13


def test_subregion_counting_matches_lattice_coordination():
    # bulk of a Z=6 lattice: N_0 - N_ext/2 = M'(d - Z/2) = -M' exactly; Z=4: exactly 0
    hexa, _ = L.hexagonal_lattice(16, 14)
    tri, _ = L.triangular_lattice(16, 14)
    for r in I.subregion_counts(hexa, [2.0, 3.0], n_regions=20, margin=0.5):
        assert r["N0_minus_half_Next_mean"] == pytest.approx(-r["M_prime"], abs=1e-12)
    for r in I.subregion_counts(tri, [2.0, 3.0], n_regions=20, margin=0.5):
        assert r["N0_minus_half_Next_mean"] == 0.0 and r["N0_minus_half_Next_std"] == 0.0


def test_bad_inputs():
    net, sup = L.square_lattice(3, 3)
    with pytest.raises(InputError, match="load.shape"):
        I.solve_forces(net, np.zeros((2, 2)))
    with pytest.raises(InputError, match="rule"):
        I.support_graph(net, "highest")
    with pytest.raises(InputError, match="source"):
        I.green_function(L.triangular_lattice(4, 3)[0], L.triangular_lattice(4, 3)[1], 0, [0, -1])


# ----------------------------------------------------------------------------------------- CLI
def test_cli_solve_and_count(tmp_path, capsys):
    import json

    import h5py

    from nullstress import io
    from nullstress.cli import main
    net, sup = L.triangular_lattice(5, 4)
    f, fw = L.triangular_lattice_forces(net)
    src = tmp_path / "tri.h5"
    io.write_network(src, net.with_forces(f, fw), support=sup)
    out = tmp_path / "solved.h5"
    assert main(["solve", str(src), "--support", "sequential", "--json", "--out", str(out)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["vs_file_median_rel"] < 1e-12 and rep["n_tensile"] == 0
    sol = io.read_solution(out)
    assert set(sol["attrs"]) >= {"status", "method", "residual_mg", "self_stress", "soft_modes", "n_tensile",
                                 "support_rule"}
    assert rel(sol["normal_force"], f) < 1e-14
    with h5py.File(src) as a, h5py.File(out) as b:      # everything else left alone
        assert set(b) == set(a) | {"solution"}
        assert np.array_equal(a["contacts/normal_force"][()], b["contacts/normal_force"][()])
    assert io.read_support(out).rule == "sequential"
    assert main(["count", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["rank"] == rep["dM"] == 40 and rep["self_stress"] == 0
    # an error is one line, non-zero, and writes nothing
    bad = tmp_path / "bad.h5"
    assert main(["solve", str(tmp_path / "missing.h5"), "--out", str(bad)]) == 2
    assert not bad.exists()
    assert main(["solve", str(src), "--out", str(out)]) == 2     # exists without --overwrite
    assert "already exists" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------- LAMMPS
@pytest.mark.lammps
def test_solver_approaches_lammps_as_stiffness_grows():
    """2D frictionless LAMMPS packs: softer grains make more redundant contacts, and the geometric solve
    then differs more from LAMMPS's forces (the excess shrinks like the square root of the mean overlap)."""
    from nullstress.packing.pour import PourParams, pour
    rows = []
    for kappa in (1e3, 1e4):
        net = pour(PourParams(dim=2, grains=300, stiffness=kappa, seed=1))
        c = I.count(net)
        s = I.solve_forces(net)
        assert s.residual_mg < 1e-10
        cmp = I.compare_forces(np.r_[net.normal_forces, net.wall_normal_forces], all_f(s))
        ov = net.overlaps[net.normal_forces > 0].mean()
        rows.append((c["excess_total"], cmp["mean_rel"], ov, c["self_stress"]))
    (e3, d3, o3, k3), (e4, d4, o4, k4) = rows
    assert e3 > e4 > 0 and k3 > k4                  # hyperstatic, less so when stiffer
    assert d4 < d3                                   # the solve gets closer to LAMMPS
    assert o3 / o4 == pytest.approx(10, rel=0.3)     # mean overlap ~ 1 / kappa


# ----------------------------------------------------------------------------------------- sequential packs
@pytest.mark.parametrize("dim,grains,width", [(2, 400, 15), (3, 200, 5)])
def test_random_sequential_deposition_unidirectional_equals_sparse_solve(dim, grains, width):
    from nullstress.packing import sequential as seq
    net, sup = seq.sequential(dim, grains, width, seed=2)
    c = I.count(net)
    assert c["excess_total"] == 0 and c["unknowns"] == c["dM"]
    s = I.solve_forces(net)
    assert s.status == "isostatic"
    p = I.propagate(net, sup)
    # frozen sequential forces alternate in sign and grow with depth, yet both solves agree to round-off
    assert rel(np.r_[p.normal_forces, p.wall_normal_forces], all_f(s)) < 1e-10
    top = np.argmax(np.where(net.fixed, -np.inf, net.positions[:, -1]))
    g = I.green_function(net, sup, top, -np.eye(dim)[-1])
    _, fb = I.boundary_forces(net, g.normal_forces, g.wall_normal_forces)
    assert np.allclose(fb.sum(axis=0), -np.eye(dim)[-1], rtol=0, atol=1e-9 * max(1.0, g.amplification))


def test_triangular_lattice_point_force_travels_on_two_rays():
    # §4.2: a point force in a lattice with one grain per cell travels along the characteristics, here the
    # two bond directions at ±30 deg: the floor receives it at exactly two points, offsets ±h tan(30 deg)
    nx, ny = 16, 6
    net, sup = L.triangular_lattice(nx, ny)
    src = nx * ny + nx // 2                             # a grain of the top layer
    g = I.green_function(net, sup, src, [0.0, -1.0])
    on = np.abs(g.normal_forces) > 1e-12               # off the rays only round-off (bond directions are
    assert on.sum() == 2 * ny                           # parallel to within 1e-16, not exactly)
    assert np.allclose(g.normal_forces[on], 1 / (2 * np.cos(np.pi / 6)), rtol=1e-13)
    pts, fb = I.boundary_forces(net, g.normal_forces, g.wall_normal_forces)
    hit = np.abs(fb[:, 1]) > 1e-12
    dx = pts[hit, 0] - net.positions[src, 0]
    Lx = net.box_hi[0] - net.box_lo[0]
    dx = np.sort(dx - Lx * np.round(dx / Lx))
    h = net.positions[src, 1] - pts[hit, 1].mean()
    assert np.allclose(np.abs(dx), h * np.tan(np.pi / 6), rtol=1e-12) and dx[0] < 0 < dx[1]
    prof = I.floor_profile(net, sup, [src])
    assert (np.abs(prof["profile"]) > 1e-12).sum() == 2 and prof["sum_rule"] < 1e-14


# ----------------------------------------------------------------------------------------- lowest-acyclic
def side_by_side():
    """A 2-loop of the lowest rule: B (lower) and A (higher) touch at a point just above B's centre.

    A rests on fixed F1 below it and on B; B's two lowest contacts are fixed F2 below it and A, its third a
    fixed F3 up on its left. Physically A is the supported one: B must take F3 instead of A.
    """
    a = 0.1
    B = np.array([0.0, 0.0])
    A = B + [np.cos(a), np.sin(a)]
    F1, F2 = A + [0.0, -1.0], B + [0.0, -1.0]
    F3 = B + [-np.cos(0.3), np.sin(0.3)]
    pos = np.array([B, A, F1, F2, F3])
    return ContactNetwork.from_arrays(pos, np.full(5, 0.5), fixed=[False, False, True, True, True],
                                      pairs=[[0, 1], [1, 2], [0, 3], [0, 4]], gravity=1.0)


def test_lowest_acyclic_breaks_side_by_side_loop_physically():
    net = side_by_side()
    low = I.support_graph(net, "lowest")
    assert I.loop_statistics(net, low)["loop_sizes"] == {2: 1}
    sup, rep = I.lowest_acyclic(net)
    assert rep["loops_in_lowest"] == 1 and rep["deviated"] == 1 and rep["anchors"] == []
    assert set(sup.index[1]) == {0, 1}             # A keeps its lowest: the shared contact and F1
    assert set(sup.index[0]) == {2, 3}             # B gave the shared contact up for F3
    assert sup.order[0] < sup.order[1] and I.loop_statistics(net, sup)["on_loops"] == 0
    assert I.support_graph(net, "lowest-acyclic").index.tolist() == sup.index.tolist()
    p = I.propagate(net, sup)
    s = I.solve_forces(net)            # 4 contacts, 4 equations: the forces are unique
    assert s.status == "isostatic" and rel(p.normal_forces, s.normal_forces) < 1e-12 and p.residual_mg < 1e-13


@pytest.mark.parametrize("dim,grains,width", [(2, 400, 15), (3, 200, 5)])
def test_lowest_acyclic_equals_sparse_solve_on_sequential_pack(dim, grains, width):
    from nullstress.packing import sequential as seq
    net, _ = seq.sequential(dim, grains, width, seed=2)
    sup, rep = I.lowest_acyclic(net)
    assert rep["fraction_placed"] == 1.0 and rep["deviated"] <= rep["on_loops_in_lowest"]
    # a topological order: every free supporter comes earlier
    tgt = sup.supporters(net)
    ok = (tgt >= 0) & ~net.fixed[np.maximum(tgt, 0)]
    rows = np.nonzero(ok)[0]
    assert np.all(sup.order[tgt[ok]] < sup.order[rows])
    p = I.propagate(net, sup)
    s = I.solve_forces(net)
    assert rel(np.r_[p.normal_forces, p.wall_normal_forces], all_f(s)) < 1e-10


def test_lowest_acyclic_refuses_the_arch():
    net = arch()                                    # a genuine soft mode: no acyclic graph exists
    with pytest.raises(LoopError, match="no acyclic"):
        I.lowest_acyclic(net)
    sup, rep = I.lowest_acyclic(net, strict=False)
    assert rep["unsupported"] == 2 and rep["fraction_placed"] == 0.0 and np.all(sup.order[:2] == -2)


def test_periodic_flat_floor_row_is_anchored_and_sum_rule_holds():
    # a periodic row on a frictionless flat floor slides: the floor grips one grain (a virtual support)
    nx = 6
    pos = np.stack([np.arange(nx) + 0.5, np.full(nx, 0.5)], 1)
    net = ContactNetwork.from_arrays(pos, np.full(nx, 0.5), pairs=np.stack([np.arange(nx), (np.arange(nx) + 1) % nx], 1),
                                     box_lo=[0, 0], box_hi=[nx, 2], periodic=[True, False],
                                     wall_grains=np.arange(nx), wall_normals=np.tile([0.0, -1.0], (nx, 1)),
                                     wall_names=["floor"], gravity=1.0)
    assert I.translation_modes(net) == [0]
    sup, rep = I.lowest_acyclic(net)
    assert len(rep["anchors"]) == 1 and rep["fraction_placed"] == 1.0
    g = I.propagate(net, sup)
    assert np.allclose(g.wall_normal_forces, np.pi / 4, rtol=1e-14) and np.abs(g.anchor_force).max() < 1e-15
    # a sideways push travels along the row to the gripped grain; the floor takes the vertical part
    r = I.green_function(net, sup, 3, [0.3, -1.0])
    assert r.anchor_force == pytest.approx([0.3, 0.0], abs=1e-15)
    assert r.wall_normal_forces.sum() == pytest.approx(1.0, rel=1e-14) and r.residual_mg < 1e-14


def test_lowest_exclusive_and_support_solve_on_side_by_side_loop():
    net = side_by_side()
    sup, rep = I.lowest_exclusive(net)
    assert rep["shared_in_lowest"] == 1 and rep["augmenting_paths"] == 1 and rep["deviated"] == 1
    assert set(sup.index[1]) == {0, 1} and set(sup.index[0]) == {2, 3}     # the higher grain kept the contact
    a = I.support_solve(net, sup)
    p = I.propagate(net, sup)
    assert rel(a.normal_forces, p.normal_forces) < 1e-14 and a.residual_mg < 1e-14


def test_lowest_basis_equals_exact_solve_on_sequential_pack():
    from nullstress.packing import sequential as seq
    net, sup = seq.sequential(2, 300, 12, seed=3)
    B = I.LowestBasis(net)
    assert B.report["redundant"] == 0 and B.report["swaps"] == 0
    r = B.solve()
    p = I.propagate(net, sup)
    assert rel(np.r_[r.normal_forces, r.wall_normal_forces], np.r_[p.normal_forces, p.wall_normal_forces]) < 1e-9


@pytest.mark.lammps
@pytest.mark.parametrize("dim,width", [(2, 10), (3, 4)])
def test_lammps_pack_admits_no_acyclic_support_graph_but_a_lowest_basis(dim, width):
    """On a real frictionless LAMMPS pack the acyclic repair stalls: no grain left has d contacts with placed
    grains or walls, which (the search being complete) proves no acyclic support graph exists. The lowest
    basis still gives an isostatic reference whose Green function obeys the sum rule to round-off."""
    from nullstress.packing.pour import PourParams, pour
    net = pour(PourParams(dim=dim, grains=150, stiffness=1e4, seed=1, sides="periodic", width=width))
    with pytest.raises(LoopError, match="no acyclic"):
        I.support_graph(net, "lowest-acyclic")
    sup, rep = I.lowest_acyclic(net, strict=False)
    assert 0 < rep["fraction_placed"] < 1 and rep["on_loops_in_lowest"] > 0.1 * net.n_free
    placed = (sup.order >= 0) | net.fixed
    left = np.nonzero(~placed)[0]
    pi, pj = net.pairs[:, 0], net.pairs[:, 1]
    n_ok = (np.bincount(pi[placed[pj]], minlength=net.n_grains) + np.bincount(pj[placed[pi]], minlength=net.n_grains)
            + np.bincount(net.wall_grains, minlength=net.n_grains))
    assert np.all(n_ok[left] < net.dim)
    # the isostatic reference: rattlers out, then a basis of d M contact columns
    keep = net.coordination() >= net.dim
    net = net.filter(keep | net.fixed)
    assert I.translation_modes(net) == list(range(dim - 1))
    B = I.LowestBasis(net)
    assert B.report["kept"] == net.dim * net.n_free and B.report["exclusive_failed"] == 0
    g = B.solve()
    assert g.residual_mg < 1e-9 and abs(g.anchor_force[0]) < 1e-9 * net.mean_weight
    top = np.argsort(np.where(net.fixed, -np.inf, net.positions[:, -1]))[-5:]
    for s in top:
        F = np.zeros((net.n_grains, dim))
        F[s, -1] = -1.0
        r = I.green_function(net, B, s, F[s])
        _, fb = I.boundary_forces(net, r.normal_forces, r.wall_normal_forces)
        # round-off relative to the largest force (these frozen supports amplify: forces alternate in sign)
        tol = 1e-12 * max(1.0, r.amplification) * net.n_free
        assert np.allclose(fb.sum(axis=0), F[s], rtol=0, atol=tol) and np.abs(r.anchor_force).max() < tol
        assert r.residual_mg * net.mean_weight < tol
