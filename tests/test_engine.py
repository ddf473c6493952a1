"""The LAMMPS engine: loading, errors, logs, extraction against LAMMPS's own forces, perturbations, restarts.

Small packs (100 grains, 2D) so the whole file runs in seconds. Nothing here mocks LAMMPS.
"""
import time

import numpy as np
import pytest

from nullstress import LammpsError, engine
from nullstress.packing.pour import PourParams, lammps_variables

PARAMS = dict(dim=2, grains=100, width=10, seed=5)


def test_preload_uses_the_real_libmpi():
    path = engine.preload_mpi()
    assert path.name == "libmpi.so.12" and path.exists()
    assert engine.lammps_module().__name__ == "lammps"


@pytest.mark.lammps
def test_lammps_error_carries_message_script_and_stage(tmp_path):
    with engine.Simulation(log=tmp_path / "x.log") as sim:
        with pytest.raises(LammpsError) as ei:
            sim.command("no_such_command 1 2", stage="probe")
        assert "Unknown command" in ei.value.lammps_message
        assert ei.value.stage == "probe"
        bad = tmp_path / "bad.lmp"
        bad.write_text("units lj\nfix 1 all nve\n")
        with pytest.raises(LammpsError) as ei:
            sim.run_file(bad, stage="bad-script")
        assert ei.value.script == str(bad) and ei.value.stage == "bad-script"
        assert "ERROR" in str(ei.value)
    # the log went to the file, not the terminal
    assert "LAMMPS" in (tmp_path / "x.log").read_text()


_SIGNAL_DURING_MINIMIZE = """
import os, signal, threading
from nullstress import engine
from nullstress.errors import Terminated, sigterm_unwinds
SETUP = ["units lj", "atom_style atomic", "lattice fcc 0.8", "region b block 0 6 0 6 0 6", "create_box 1 b",
         "create_atoms 1 box", "mass 1 1.0", "displace_atoms all random 0.05 0.05 0.05 1234",
         "pair_style lj/cut 2.5", "pair_coeff 1 1 1.0 1.0", "thermo 1000000", "variable st equal step",
         "min_style fire"]
with sigterm_unwinds(), engine.Simulation() as sim:
    sim.commands(SETUP)
    stop = sim._stop
    threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM)).start()
    try:
        sim.minimize("0.0 0.0 {maxiter} {maxeval}")   # tolerances 0: only the budget (or the signal) ends it
        print("not terminated", int(sim.number("st")))
    except Terminated:
        print("terminated", int(sim.number("st")))
    s0 = int(sim.number("st"))
    sim.minimize("0.0 0.0 300 600")                 # usable again: the whole budget, the stop file gone
    print("after", int(sim.number("st")) - s0, stop.exists())
print("closed", stop.exists())
"""


@pytest.mark.lammps
def test_a_signal_ends_a_long_minimisation_promptly():
    """Python runs a signal handler only when LAMMPS returns; a SIGTERM during a FIRE minimisation (one call of
    up to its whole budget in settle fire) ends it within 100 iterations, raises Terminated there, and leaves
    the simulation usable and no stop file behind. Budget 100 000 iterations (minutes); the signal after 1 s."""
    import subprocess
    import sys
    code = _SIGNAL_DURING_MINIMIZE.format(maxiter=100_000, maxeval=200_000)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    kind, step = lines[0].split()
    assert kind == "terminated" and 0 < int(step) < 50_000, out.stdout
    assert lines[1] == "after 300 False" and lines[2] == "closed False", out.stdout


@pytest.mark.lammps
def test_a_signal_ends_a_long_minimisation_in_a_forked_child_too():
    """Campaign workers are forked from a process whose watcher thread does not come along: the child starts
    its own, so the same SIGTERM ends its minimisation early too."""
    import subprocess
    import sys
    body = _SIGNAL_DURING_MINIMIZE.format(maxiter=100_000, maxeval=200_000)
    code = ("import os\nfrom nullstress import engine\nengine.Simulation().close()   # the parent's watcher\n"
            "pid = os.fork()\nif pid == 0:\n" + "".join(f"    {line}\n" for line in body.splitlines())
            + "    os._exit(0)\nos.waitpid(pid, 0)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    kind, step = out.stdout.split("\n")[0].split()
    assert kind == "terminated" and 0 < int(step) < 50_000, out.stdout


@pytest.fixture(scope="module")
def settled(tmp_path_factory):
    """A settled frictional 2D pack kept open: (simulation, network, params)."""
    d = tmp_path_factory.mktemp("engine")
    p = PourParams(friction=0.5, **PARAMS).validated()
    sim = engine.Simulation(log=d / "log.lammps")
    sim.run_file("pack_setup.lmp", {**lammps_variables(p), "python_driver": 1}, stage="setup")
    rep = sim.settle()
    yield sim, sim.extract(), p, rep, d
    sim.close()


@pytest.mark.lammps
def test_extracted_forces_reproduce_lammps_net_forces(settled):
    """Contacts + walls + gravity summed in Python equal LAMMPS's per-atom force, grain by grain."""
    sim, net, p, rep, _ = settled
    ids, order, get = sim._atoms()
    f_lammps = get("f")[:, :2]
    assert np.array_equal(ids, net.ids)
    diff = np.abs(net.net_forces() - f_lammps).max() / net.mean_weight
    assert diff < 1e-9
    assert rep.residual_mg < p.ftol and rep.ke_mgd < p.ketol and rep.max_force_mg < p.ftol
    # contacts are touching and force-bearing, normals are unit vectors i -> j
    assert np.all(net.overlaps > 0) and np.all(net.normal_forces > 0)
    assert np.allclose(np.linalg.norm(net.normals, axis=1), 1, atol=1e-14)
    assert np.all(np.einsum("ij,ij->i", net.normals, net.branch_vectors) > 0)
    # Coulomb: |t| <= mu f
    assert np.all(np.linalg.norm(net.tangential_forces, axis=1) <= 0.5 * net.normal_forces * (1 + 1e-9))


@pytest.mark.lammps
def test_push_one_grain_and_resettle_obeys_the_sum_rule(settled):
    """A grain pushed down by F: re-settled, static again, and the walls carry the weight plus F (sum rule)."""
    sim, net, p, rep, _ = settled
    top = int(np.argmax(net.positions[:, 1]))
    F = np.array([0.0, -2.0]) * net.mean_weight
    sim.add_force([top], F, name="push")
    sim.restart_settle(phase=2)
    sim.settle()
    pushed = sim.extract()
    sim.clear_force("push")
    assert pushed.max_residual() < p.ftol
    assert np.allclose(pushed.body_forces[top], net.body_forces[top] + F)
    wall_total = (-pushed.wall_normal_forces[:, None] * pushed.wall_normals + pushed.wall_tangential_forces).sum(0)
    # each grain balances to ftol m g, so the totals agree to M ftol m g
    tol = pushed.n_grains * p.ftol * net.mean_weight
    assert np.allclose(wall_total, -pushed.body_forces.sum(0), rtol=0, atol=tol)
    assert np.isclose(wall_total[1] + net.body_forces.sum(0)[1], -F[1], rtol=0, atol=tol)


def _through_restart(sim, p, path):
    """The network of ``sim``'s state as a fresh simulation reads it back from ``write_restart``."""
    sim.write_restart(path)
    with engine.Simulation.from_restart(path, log=path.with_suffix(".log"), variables=lammps_variables(p)) as sim2:
        return sim2.extract()


@pytest.mark.lammps
def test_restart_keeps_positions_and_contact_history(settled, tmp_path):
    sim, _, p, _, _ = settled
    sim.restart_settle(phase=3)
    sim.settle()
    a = sim.extract()
    b = _through_restart(sim, p, tmp_path / "pack.restart")
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.pairs, b.pairs)
    # the tangential springs (linear_history) survive the restart
    assert np.abs(a.tangential_forces).max() > 1e-3 * a.mean_weight
    assert np.allclose(a.tangential_forces, b.tangential_forces, rtol=0, atol=1e-12)
    assert b.max_residual() < p.ftol


@pytest.mark.lammps
def test_restart_of_a_periodic_pack_keeps_the_contacts_across_the_boundary(tmp_path):
    """read_restart leaves pair granular's global cutoff unset (it is a pair_style setting the file does not
    hold); restart.lmp sets it again. Without that the neighbour cutoff was uninitialised memory, mostly 0:
    no ghost atoms, and this periodic pack came back with 154 of its 166 contacts."""
    p = PourParams(friction=0.5, sides="periodic", **PARAMS).validated()
    with engine.Simulation(log=tmp_path / "p.log") as sim:
        sim.run_file("pack_setup.lmp", {**lammps_variables(p), "python_driver": 1}, stage="setup")
        sim.settle()
        a = sim.extract()
        b = _through_restart(sim, p, tmp_path / "periodic.restart")
    # the pack has contacts across the periodic boundary (branch vector shorter than the raw separation)
    raw = a.positions[a.pairs[:, 1]] - a.positions[a.pairs[:, 0]]
    assert (np.abs(raw[:, 0]) > p.width / 2).sum() >= 3
    assert np.array_equal(a.pairs, b.pairs)
    assert np.allclose(a.tangential_forces, b.tangential_forces, rtol=0, atol=1e-12)
    assert np.allclose(a.normal_forces, b.normal_forces, rtol=1e-9, atol=1e-12)


@pytest.mark.lammps
def test_load_network_is_exact_and_static_when_frictionless(tmp_path):
    from nullstress.packing.pour import pour
    p = PourParams(**PARAMS).validated()
    net = pour(p)
    lv = {k: v for k, v in lammps_variables(p).items() if k not in ("width", "periodic", "dim")}
    with engine.Simulation(log=tmp_path / "load.log") as sim:
        sim.load_network(net, lv)
        loaded = sim.extract()
    assert np.array_equal(loaded.ids, net.ids)
    assert np.array_equal(loaded.positions, net.positions)
    assert np.allclose(loaded.masses, net.masses, rtol=1e-14)
    assert np.array_equal(loaded.pairs, net.pairs) and loaded.n_walls == net.n_walls
    # frictionless forces depend on geometry only: the same forces, up to the velocity damping dropped
    assert np.allclose(loaded.normal_forces, net.normal_forces, rtol=1e-4, atol=1e-5)


@pytest.mark.lammps
def test_softer_contacts_resettle_with_larger_overlaps(tmp_path):
    """Hooke law f = k_n overlap: after kappa -> kappa/2 and a re-settle, the same load sits on about twice
    the overlap (force per contact from the same weight), and the pack is static again."""
    p = PourParams(**PARAMS).validated()
    with engine.Simulation(log=tmp_path / "k.log") as sim:
        sim.run_file("pack_setup.lmp", {**lammps_variables(p), "python_driver": 1}, stage="setup")
        sim.settle()
        a = sim.extract()
        kn0 = sim._num("kn")
        kn1 = sim.set_stiffness(p.stiffness / 2)
        assert np.isclose(kn1, kn0 / 2)
        sim.restart_settle(phase=2)
        sim.settle()
        b = sim.extract()
    assert b.max_residual() < p.ftol
    # each contact obeys its law exactly: f = k_n overlap (frictionless, static: no damping left)
    assert np.allclose(a.normal_forces, kn0 * a.overlaps, rtol=1e-4)
    assert np.allclose(b.normal_forces, kn1 * b.overlaps, rtol=1e-4)
    assert np.isclose(b.overlaps.mean() / a.overlaps.mean(), 2.0, rtol=0.2)


@pytest.mark.lammps
def test_extract_checks_that_the_two_contact_computes_name_the_same_pairs(settled):
    """extract pairs compute property/local's ids with pair/local's forces row by row; the row check must see
    aligned rows as aligned (0) and a shift of the rows by one as misaligned (every row of a disordered pack)."""
    sim, *_ = settled
    lm, L = sim._mod, sim.lmp
    sim.extract()                         # evaluated now, by extract itself
    prop = np.array(L.numpy.extract_compute("cprop", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY)).reshape(-1, 2)
    pl = np.array(L.numpy.extract_compute("cpl", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY)).reshape(-1, 9)
    ids, _, get = sim._atoms()
    x = get("x")[:, :2]
    dx = x[np.searchsorted(ids, prop[:, 0].astype(np.int64))] - x[np.searchsorted(ids, prop[:, 1].astype(np.int64))]
    assert len(pl) > 100
    assert engine._misaligned(L, dx, pl[:, 6:8]) == 0
    assert engine._misaligned(L, np.roll(dx, 1, axis=0), pl[:, 6:8]) == len(pl)


@pytest.mark.lammps
def test_extract_recreates_the_contact_computes_when_their_rows_disagree(settled, monkeypatch):
    """The retry path: a first check that reports misaligned rows makes extract re-create both computes (from
    physics.lmp's argument variables) and extract again, with a warning; the network is the same as before."""
    sim, *_ = settled
    ref = sim.extract()
    real, calls = engine._misaligned, []

    def once(L, dx, dxij):
        calls.append(1)
        return 3 if len(calls) == 1 else real(L, dx, dxij)
    monkeypatch.setattr(engine, "_misaligned", once)
    with pytest.warns(RuntimeWarning, match="re-creating both"):
        again = sim.extract()
    assert len(calls) == 2
    assert np.array_equal(again.pairs, ref.pairs) and np.array_equal(again.normal_forces, ref.normal_forces)
    monkeypatch.setattr(engine, "_misaligned", lambda L, dx, dxij: 1)
    with pytest.raises(RuntimeError, match="three times"):
        sim.extract()


def test_log_follower_reads_each_line_once_as_the_log_grows(tmp_path):
    """LogFollower reads only what a log gained, keeps a half-written line until its end arrives, and turns
    thermo rows into physics.lmp's kerel and frel (totals: KE per grain over m g d, max |f| over m g)."""
    log = tmp_path / "x.log"
    seen = []
    fol = engine.LogFollower(log, lambda *a: seen.append(a), gravity=2.0, label="kappa 1e+04")
    assert fol.poll() == 0 and seen == []   # no log yet
    head = "   Step        Atoms         c_ke          c_rke          c_fmax         c_mave         c_rave    \n"
    row = "      1000         100   4.0            1.0            0.5            0.25           0.5    \n"
    log.write_text("LAMMPS (22 Jul 2025)\n" + head + row[:20])
    fol.poll()
    assert seen == []   # the row is not whole yet
    with open(log, "a") as f:
        f.write(row[20:] + "Loop time of 1 on 1 procs\nnullstress-stiffness kappa 100000 kn 7 dt 1 step 1000\n"
                + "nullstress-settle step 1500 phase 3 ke_mgd 1.0e-12 fmax_mg 3.0e-07\n" + head
                + row.replace("1000", "2000", 1))
    assert fol.poll() == 2000 and fol.settle_step == 1500
    ke, fm = (4.0 + 1.0) / 100 / (0.25 * 2.0 * 2 * 0.5), 0.5 / (0.25 * 2.0)
    assert seen == [(1000, "kappa 1e+04", pytest.approx(ke), pytest.approx(fm)), (1500, 3, 1e-12, 3e-7),
                    (2000, "kappa 100000", pytest.approx(ke), pytest.approx(fm))]
    fol.poll()
    assert len(seen) == 3   # nothing read twice


def test_a_failing_progress_callback_does_not_stop_the_block_it_follows(tmp_path, monkeypatch):
    """engine.following: a progress display that raises ends the follower thread quietly (no uncaught thread
    error, no traceback beside a pour's progress); the block (a pour's FIRE call) runs to its end, and the error
    comes out of the block's last poll, in the caller's thread."""
    import threading
    uncaught = []
    monkeypatch.setattr(threading, "excepthook", lambda args: uncaught.append(args.exc_type))
    log = tmp_path / "x.log"
    head = "   Step        Atoms         c_ke          c_rke          c_fmax         c_mave         c_rave    \n"
    row = "      1000         100   4.0            1.0            0.5            0.25           0.5    \n"
    log.write_text("")
    calls, body_done = [], []

    def broken(*a):
        calls.append(a)
        raise ValueError("display gone")

    with pytest.raises(ValueError, match="display gone"):
        with engine.following(log, broken, every=0.01):
            log.write_text(head + row)
            t0 = time.time()
            while not calls and time.time() - t0 < 10:   # the thread reads the row and its callback fails
                time.sleep(0.01)
            with open(log, "a") as f:
                f.write(row.replace("1000", "2000", 1))
            time.sleep(0.1)                               # the thread has ended: it reads no more
            assert len(calls) == 1
            body_done.append(True)
    assert body_done == [True] and [c[0] for c in calls] == [1000, 2000]   # the last poll read the new row
    assert uncaught == []
