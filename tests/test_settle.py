"""Settle routes of a LAMMPS pour: FIRE minimisation after the fall, stiffness continuation, bad combinations.

Small frictionless packs (60-150 disks). Every route must reach the unchanged static criterion (max |net force|
< 1e-6 m g recomputed from the extracted forces, KE per grain < 1e-10 m g d), checked here against closed
forms that do not go through the package's residual: the floor carries the whole weight (global balance),
and every contact force is the hooke law k_n * overlap of the final stiffness (kappa m g / d).
"""
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from nullstress import InputError, io
from nullstress.cli import main
from nullstress.packing.pour import PourParams, pour, pour_session, stiffness_ladder

from helpers import netcheck_path

FTOL = 1e-6
# f = k_n * overlap holds at rest up to the contact damping of the velocities the static test leaves (forces
# below the criterion, ~1e-7 m g, drive velocities ~1e-7 sqrt(g d)): of the order of the criterion, FTOL m g for
# a mean disk (m = pi/4), not round-off
F_REST = FTOL * math.pi / 4
SMALL = dict(dim=2, grains=120, width=12, seed=4)


def _floor_balance(net):
    """|sum of wall vertical forces - total weight| / (N m g): the global balance of a static pile."""
    d = net.dim
    wf = -net.wall_normal_forces[:, None] * net.wall_normals + net.wall_tangential_forces  # wall force on grain
    weight = -net.body_forces[:, -1].sum()
    return abs(wf[:, d - 1].sum() - weight) / weight


def _mref(kappa):  # k_n = kappa m g / d for a mean disk (d = 1, density 1, g = 1): m = pi/4
    return kappa * math.pi / 4


@pytest.mark.lammps
def test_fire_reaches_the_static_criterion_with_the_full_force_field(tmp_path):
    with pour_session(PourParams(settle="fire", **SMALL), log=tmp_path / "fire.log") as s:
        net, rep = s.network, s.report
        # checked after FIRE by dynamics with fix gravity and fix wall/gran (the static test, phase 3)
        assert rep.phase == 3 and rep.ke_mgd < 1e-10 and rep.residual_mg < FTOL
    assert net.max_residual() < FTOL
    assert _floor_balance(net) < FTOL  # the walls carry the weight: sum_i f_wall,y = N m g
    md = net.metadata
    assert md["settle"] == "fire" and md["fire_iterations"] > 0 and md["stiffness_protocol"] == "direct"
    assert md["lammps_steps"] == md["force_evaluations"] >= md["fire_fall_steps"] + md["fire_iterations"]
    # frictionless hooke at rest: f = k_n * overlap on every contact (no damping left, no tangential force)
    kn = _mref(1e4)
    assert md["k_n"] == pytest.approx(kn, rel=1e-12)
    np.testing.assert_allclose(net.normal_forces, kn * net.overlaps, rtol=1e-6, atol=F_REST)
    log = (tmp_path / "fire.log").read_text()
    assert "min_style" not in log or "fire" in log
    assert "Minimization stats" in log


@pytest.mark.lammps
def test_fire_and_md_make_the_same_kind_of_pack():
    # one small pair only (the statistics over seeds are in benchmarks/results/settle_stats_N500.txt)
    a = pour(PourParams(settle="md", **SMALL))
    b = pour(PourParams(settle="fire", **SMALL))
    assert a.n_grains == b.n_grains
    # both isostatic up to rattlers and a few excess contacts: excess per grain within 0.05 of each other
    assert abs(a.summary()["excess_per_grain"] - b.summary()["excess_per_grain"]) < 0.05
    assert b.metadata["lammps_steps"] < a.metadata["lammps_steps"]


@pytest.mark.lammps
def test_continuation_raises_kappa_in_steps_and_says_so(tmp_path):
    p = PourParams(settle="fire", stiffness=1e5, from_stiffness=1e3, continuation_factor=10, **SMALL)
    assert stiffness_ladder(p.validated()) == [1e3, 1e4, 1e5]
    net = pour(p)
    md = net.metadata
    assert md["stiffness_protocol"] == "continuation" and md["from_stiffness"] == 1e3
    assert md["stiffness_stages"] == [1e3, 1e4, 1e5] and len(md["stage_steps"]) == 3
    assert sum(md["stage_steps"]) == md["lammps_steps"]
    assert md["stiffness"] == 1e5 and md["k_n"] == pytest.approx(_mref(1e5), rel=1e-12)
    # the pack holds the final law: f = k_n(1e5) * overlap, and the walls carry the weight
    np.testing.assert_allclose(net.normal_forces, _mref(1e5) * net.overlaps, rtol=1e-6, atol=F_REST)
    assert net.max_residual() < FTOL and _floor_balance(net) < FTOL
    f = tmp_path / "cont.h5"
    io.write_network(f, net)
    back = io.read_network(f).metadata
    assert back["stiffness_stages"] == [1e3, 1e4, 1e5] and back["settle"] == "fire"
    out = subprocess.run([sys.executable, str(netcheck_path()), str(f)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.lammps
def test_md_continuation_is_static_at_the_final_kappa():
    net = pour(PourParams(settle="md", stiffness=1e4, from_stiffness=1e3, grains=60, width=8, seed=2))
    assert net.metadata["stiffness_stages"] == [1e3, 1e4] and net.max_residual() < FTOL
    np.testing.assert_allclose(net.normal_forces, _mref(1e4) * net.overlaps, rtol=1e-6, atol=F_REST)


@pytest.mark.lammps
@pytest.mark.parametrize("ranks", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_stage_files_are_the_shorter_pours(tmp_path, capsys, ranks):
    """`--stages all`: the earlier stages of one continuation are, bit for bit, the packs that the direct
    pour at k0 and the shorter continuation would make on the same number of ranks (one decomposition is
    deterministic; two ranks: pour.lmp's stage dumps, read back), static by the recomputed residual, with
    their own metadata."""
    f = tmp_path / "lad.h5"
    common = ["--np", str(ranks), "--grains", "60", "--width", "8", "--seed", "5", "--settle", "fire"]
    assert main(["pack", *common, "--stiffness", "1e5", "--from-stiffness", "1e3", "--stages", "all",
                 "--json", "--out", str(f)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["stage_files"] == [str(tmp_path / "lad.kappa1e+03.h5"), str(tmp_path / "lad.kappa1e+04.h5")]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["lad.h5", "lad.kappa1e+03.h5", "lad.kappa1e+04.h5",
                                                         "lad.log"]   # any stage dumps stay in a temporary folder
    for k, extra in ((1e3, []), (1e4, ["--from-stiffness", "1e3"])):
        g = tmp_path / f"ref{k:g}.h5"
        assert main(["pack", *common, "--stiffness", f"{k:g}", *extra, "--json", "--out", str(g)]) == 0
        capsys.readouterr()
        a, b = io.read_network(tmp_path / f"lad.kappa{k:.0e}.h5"), io.read_network(g)
        assert np.array_equal(a.pairs, b.pairs) and np.array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.normal_forces, b.normal_forces)
        assert a.metadata["stiffness"] == k and a.metadata["stage_of"] == 1e5 and a.metadata["nprocs"] == ranks
        for key in ("stiffness_protocol", "stiffness_stages", "k_n", "lammps_steps"):
            assert a.metadata[key] == b.metadata[key], key
        assert a.max_residual() < FTOL
    assert io.read_network(f).metadata["stiffness_stages"] == [1e3, 1e4, 1e5]


@pytest.mark.lammps
@pytest.mark.parametrize("ranks", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_continue_from_a_stage_is_the_uninterrupted_continuation(tmp_path, capsys, ranks):
    """`--continue FILE.kappa1e+04.h5 --stiffness 1e5` picks the continuation up from its stage file: the same
    stiffened minimum as the uninterrupted 1e3 -> 1e5 run (positions to 1e-8 d, the same contacts), static by
    the recomputed residual, with the whole stage history. One rank reloads the file's positions exactly and
    repeats the same FIRE iterations; two ranks decompose a reloaded box differently (round-off only)."""
    f = tmp_path / "lad.h5"
    common = ["--grains", "60", "--width", "8", "--seed", "5", "--settle", "fire"]
    assert main(["pack", *common, "--stiffness", "1e5", "--from-stiffness", "1e3", "--stages", "all",
                 "--json", "--out", str(f)]) == 0
    capsys.readouterr()
    g = tmp_path / "cont.h5"
    assert main(["pack", "--continue", str(tmp_path / "lad.kappa1e+04.h5"), "--stiffness", "1e5",
                 "--np", str(ranks), "--json", "--out", str(g)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["continued_from"] == str(tmp_path / "lad.kappa1e+04.h5")
    a, b = io.read_network(f), io.read_network(g)
    assert np.array_equal(a.pairs, b.pairs)
    assert np.abs(a.positions - b.positions).max() < 1e-8
    assert b.max_residual() < FTOL and abs(_floor_balance(b)) < 10 * FTOL
    ma, mb = a.metadata, b.metadata
    assert mb["continued_from_stiffness"] == 1e4 and mb["continued_from_file"] == s["continued_from"]
    assert mb["stiffness_stages"] == [1e3, 1e4, 1e5] and mb["stage_steps"][:2] == ma["stage_steps"][:2]
    assert mb["lammps_steps"] == sum(mb["stage_steps"]) and mb["nprocs"] == ranks
    for key in ("from_stiffness", "stiffness_protocol", "k_n", "fire_fall_steps", "seed", "grains"):
        assert ma[key] == mb[key], key
    if ranks == 1:
        assert mb["stage_fire_iterations"] == ma["stage_fire_iterations"]


@pytest.mark.lammps
@pytest.mark.parametrize("ranks", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_interrupted_continuation_keeps_its_stages_and_resumes(tmp_path, ranks):
    """SIGTERM after the kappa = 1e4 stage: the log goes, the finished stage files stay (whole packs, recorded
    as stages of the 1e6 pour on its ranks) and the message says how to go on; the same command refuses to
    pour over them; with --resume it continues from the stiffest and ends at the uninterrupted pack. One rank
    writes each stage file as the stage ends; on two ranks a finished stage is in LAMMPS's dumps (in a
    temporary folder) until the pour ends, so the signal comes once LAMMPS has written those dumps."""
    import signal
    import time
    common = [sys.executable, "-m", "nullstress", "pack", "--grains", "60", "--width", "8", "--seed", "5",
              "--settle", "fire", "--stiffness", "1e6", "--from-stiffness", "1e3", "--stages", "all",
              "--np", str(ranks)]
    ref = tmp_path / "ref.h5"
    subprocess.run([*common, "--out", str(ref)], check=True, capture_output=True)
    run = tmp_path / "run"
    run.mkdir()
    out, log = run / "r.h5", run / "r.log"

    def stage_done():
        if ranks == 1:
            return (run / "r.kappa1e+04.h5").exists()
        return log.exists() and "nullstress-stage-dumps kappa 10000" in log.read_text(errors="replace")
    proc = subprocess.Popen([*common, "--out", str(out)], stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not stage_done():
        assert proc.poll() is None and time.time() - t0 < 120, "the 1e4 stage never ended"
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode != 0
    # the signal may come inside a FIRE, whose stage so far is kept too (its own test below); it is
    # removed here, so that --resume goes on from the stiffest finished stage, as from a stop outside FIRE
    partial = sorted(run.glob("r.partial.kappa*.h5"))
    assert len(partial) <= 1
    for q in partial:
        q.unlink()
    kept = sorted(q.name for q in run.iterdir())
    assert "r.log" not in kept and "r.h5" not in kept and "r.kappa1e+03.h5" in kept and "r.kappa1e+04.h5" in kept
    assert "--resume continues from the last" in err
    for name in kept:   # each kept stage is a whole static pack
        net = io.read_network(run / name)
        assert net.max_residual() < FTOL
        assert net.metadata["stage_of"] == 1e6 and net.metadata["nprocs"] == ranks
    again = subprocess.run([*common, "--out", str(out)], capture_output=True, text=True)
    assert again.returncode == 2 and "pass --resume" in again.stderr.strip().splitlines()[-1]
    assert sorted(q.name for q in run.iterdir()) == kept   # the refusal changed nothing
    subprocess.run([*common, "--out", str(out), "--resume"], check=True, capture_output=True)
    a, b = io.read_network(ref), io.read_network(out)
    last = max(float(n.split("kappa")[1][:-3]) for n in kept)
    assert b.metadata["continued_from_stiffness"] == last and b.metadata["stiffness_stages"] == [1e3, 1e4, 1e5, 1e6]
    assert np.array_equal(a.pairs, b.pairs) and np.abs(a.positions - b.positions).max() < 1e-8
    assert b.max_residual() < FTOL


@pytest.mark.lammps
@pytest.mark.parametrize("ranks", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_pour_stopped_inside_its_fire_keeps_the_stage_so_far_and_resumes_it(tmp_path, ranks):
    """SIGTERM while the kappa = 1e5 stage minimises: LAMMPS ends its FIRE within 100 iterations and that stage
    so far is kept as r.partial.kappa1e+05.h5 (not static, the stop recorded; on two ranks pour.lmp writes its
    dumps, on one Python extracts it), beside the finished 1e4 stage; a run without --resume is refused and
    changes nothing; --resume resumes that FIRE and ends static (recomputed residual, the floor carries the
    weight, f = k_n overlap at 1e5), with the stop in its history and the stage's iterations before and after
    it counted once, and the partial file gone."""
    import signal
    import time
    common = [sys.executable, "-m", "nullstress", "pack", "--grains", "400", "--width", "20", "--seed", "5",
              "--settle", "fire", "--stiffness", "1e5", "--from-stiffness", "1e4", "--stages", "all",
              "--np", str(ranks)]
    out, log, part = tmp_path / "r.h5", tmp_path / "r.log", tmp_path / "r.partial.kappa1e+05.h5"
    proc = subprocess.Popen([*common, "--out", str(out)], stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not (log.exists() and "nullstress-stiffness kappa 100000" in log.read_text(errors="replace")):
        assert proc.poll() is None and time.time() - t0 < 120, "the 1e5 stage never began"
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode != 0 and "--resume goes on from it" in err
    kept = sorted(q.name for q in tmp_path.iterdir())
    assert kept == ["r.kappa1e+04.h5", "r.partial.kappa1e+05.h5"]
    stage, stopped = io.read_network(tmp_path / kept[0]), io.read_network(part)
    md = stopped.metadata
    assert stage.max_residual() < FTOL and not stopped.max_residual() < FTOL   # minimised half-way
    n_stop = md["partial_fire_iterations"]
    assert md["partial_stage"] == 1e5 and md["stiffness"] == 1e5 and md["nprocs"] == ranks and 0 < n_stop
    assert md["fire_stop_kappa"] == [1e5] and md["fire_stop_iterations"] == [n_stop]
    assert md["stiffness_stages"] == [1e4] and md["stage_steps"] == stage.metadata["stage_steps"]
    assert json.loads(subprocess.run([sys.executable, netcheck_path(), str(part)], capture_output=True,
                                     text=True, check=True).stdout)["grains"] == 400
    info = json.loads(subprocess.run([sys.executable, "-m", "nullstress", "info", str(part), "--json"],
                                     capture_output=True, text=True, check=True).stdout)
    assert info["static"] is False and info["partial_stage"] == 1e5   # what `nullstress info` tells a user
    bad = subprocess.run([*common, "--out", str(out)], capture_output=True, text=True)
    assert bad.returncode == 2 and "pass --resume" in bad.stderr.strip().splitlines()[-1]
    assert sorted(q.name for q in tmp_path.iterdir()) == kept   # nothing written or changed
    subprocess.run([*common, "--resume", "--out", str(out)], check=True, capture_output=True)
    b = io.read_network(out)
    mb = b.metadata
    assert b.max_residual() < FTOL and abs(_floor_balance(b)) < 10 * FTOL
    np.testing.assert_allclose(b.normal_forces, _mref(1e5) * b.overlaps, rtol=1e-6, atol=F_REST)
    assert mb["continued_from_partial"] == 1 and mb["continued_from_file"] == str(part)
    assert mb["fire_stop_kappa"] == [1e5] and mb["fire_stop_iterations"] == [n_stop]
    assert mb["stiffness_stages"] == [1e4, 1e5] and mb["stage_steps"][0] == md["stage_steps"][0]
    assert mb["stage_fire_iterations"][1] > n_stop and mb["lammps_steps"] == sum(mb["stage_steps"])
    assert not part.exists() and (tmp_path / "r.kappa1e+04.h5").exists()


@pytest.mark.lammps
@pytest.mark.parametrize("ranks", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_fire_out_of_its_budget_keeps_the_stage_so_far_for_a_larger_budget(tmp_path, ranks):
    """A FIRE stage that runs out of --fire-maxiter is refused with its numbers, and that stage so far is kept
    (r.partial.kappa1e+04.h5: the first stage, after the fall); --resume with the same budget is refused before
    LAMMPS (the stage's budget counts its every FIRE), with a larger one it resumes that FIRE and ends static,
    the stop and the whole stage's iterations recorded."""
    common = [sys.executable, "-m", "nullstress", "pack", "--grains", "200", "--width", "14", "--seed", "2",
              "--settle", "fire", "--stiffness", "1e5", "--from-stiffness", "1e4", "--stages", "all",
              "--np", str(ranks), "--out", str(tmp_path / "r.h5")]
    first = subprocess.run([*common, "--fire-maxiter", "2000"], capture_output=True, text=True)
    assert first.returncode != 0 and "FIRE stopped after 2000 iterations" in first.stderr.strip().splitlines()[-1]
    part = tmp_path / "r.partial.kappa1e+04.h5"
    md = io.read_network(part).metadata
    assert md["partial_stage"] == 1e4 and md["partial_fire_iterations"] == 2000 and "stiffness_stages" not in md
    assert md["fire_fall_steps"] > 0
    same = subprocess.run([*common, "--fire-maxiter", "2000", "--resume"], capture_output=True, text=True)
    assert same.returncode == 2 and "raise --fire-maxiter above 2000" in same.stderr.strip().splitlines()[-1]
    subprocess.run([*common, "--fire-maxiter", "500000", "--resume"], check=True, capture_output=True)
    b = io.read_network(tmp_path / "r.h5")
    mb = b.metadata
    assert b.max_residual() < FTOL and abs(_floor_balance(b)) < 10 * FTOL
    assert mb["fire_stop_kappa"] == [1e4] and mb["fire_stop_iterations"] == [2000]
    assert mb["stage_fire_iterations"][0] > 2000 and mb["fire_fall_steps"] == md["fire_fall_steps"]
    assert mb["stiffness_stages"] == [1e4, 1e5] and mb["lammps_steps"] == sum(mb["stage_steps"])
    assert io.read_network(tmp_path / "r.kappa1e+04.h5").max_residual() < FTOL and not part.exists()


@pytest.mark.lammps
@pytest.mark.parametrize("ranks", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_progress_goes_on_through_every_fire_stage(tmp_path, ranks):
    """A FIRE minimisation is one LAMMPS call that prints no settle report: its progress comes from its thermo
    rows in the log (engine.LogFollower). Each stage of a continuation reports steps inside its FIRE, labelled
    with its kappa, with max |f| in m g falling to the criterion: among each stage's reports is the value its
    FIRE ended on (the log's nullstress-fire line), and the steps never go back within a run."""
    seen = []
    net = pour(PourParams(settle="fire", stiffness=1e5, from_stiffness=1e4, **SMALL),
               log=tmp_path / "p.log", nprocs=ranks, progress=lambda *a: seen.append(a))
    md = net.metadata
    fall, its = md["fire_fall_steps"], md["stage_fire_iterations"]
    by_stage = {}
    for step, phase, ke, fm in seen:
        if isinstance(phase, str):
            by_stage.setdefault(phase, []).append((step, fm))
    assert sorted(by_stage) == ["kappa 10000", "kappa 100000"], by_stage.keys()
    first = [s for s, _ in by_stage["kappa 10000"]]
    assert max(first) > fall + 0.5 * its[0]   # inside the first FIRE, not only the fall
    steps = [a[0] for a in seen]
    assert steps == sorted(steps)
    log = (tmp_path / "p.log").read_text()
    ends = [float(x) for x in re.findall(r"^nullstress-fire kappa \S+ iterations \d+ fmax_mg (\S+)", log, re.M)]
    assert len(ends) == 2
    for (k, rows), end in zip(sorted(by_stage.items(), key=lambda kv: float(kv[0].split()[1])), ends):
        fm = [f for _, f in rows]   # (on two ranks the stage's label also covers its md static test after FIRE)
        assert any(f == pytest.approx(end, rel=1e-3) for f in fm) and min(fm) < FTOL < max(fm), k


@pytest.fixture(scope="module")
def start_packs(tmp_path_factory):
    """A small frictionless fire pour at kappa 1e3 and a frictional md pour: files to --continue from."""
    d = tmp_path_factory.mktemp("starts")
    base = ["pack", "--grains", "40", "--width", "8", "--seed", "3", "--stiffness", "1e3"]
    assert main([*base, "--settle", "fire", "--out", str(d / "soft.h5")]) == 0
    assert main([*base, "--friction", "0.5", "--out", str(d / "frict.h5")]) == 0
    return d


BAD_CONTINUE = [
    (["--continue", "frict.h5", "--stiffness", "1e4"], "for frictionless packs"),
    (["--continue", "soft.h5", "--stiffness", "1e3"], "expected --stiffness > 1000"),
    (["--continue", "soft.h5", "--stiffness", "1e4", "--grains", "50"], "drop --grains"),
    (["--continue", "soft.h5", "--stiffness", "1e4", "--from-stiffness", "1e2"], "drop --from-stiffness"),
    (["--continue", "soft.h5", "--stiffness", "1e4", "--protocol", "rain"], "drop --protocol"),
    (["--continue", "soft.h5", "--stiffness", "1e4", "--sort-every", "1000"], "drop --sort-every"),
]


@pytest.mark.lammps
@pytest.mark.parametrize("args,msg", BAD_CONTINUE)
def test_bad_continue_one_line_error_before_lammps(start_packs, tmp_path, capsys, args, msg):
    capsys.readouterr()
    args = [str(start_packs / a) if a.endswith(".h5") else a for a in args]
    assert main(["pack", *args, "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and err.startswith("nullstress pack: error:")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.lammps
def test_continue_from_a_direct_pour(start_packs, tmp_path, capsys):
    """A direct pour at 1e3 continued to 1e4 is the continuation 1e3 -> 1e4 (same ladder and history)."""
    capsys.readouterr()
    assert main(["pack", "--continue", str(start_packs / "soft.h5"), "--stiffness", "1e4",
                 "--out", str(tmp_path / "c.h5")]) == 0
    assert main(["pack", "--grains", "40", "--width", "8", "--seed", "3", "--settle", "fire", "--stiffness", "1e4",
                 "--from-stiffness", "1e3", "--out", str(tmp_path / "ref.h5")]) == 0
    a, b = io.read_network(tmp_path / "ref.h5"), io.read_network(tmp_path / "c.h5")
    assert np.array_equal(a.pairs, b.pairs) and np.abs(a.positions - b.positions).max() < 1e-8
    assert b.metadata["stiffness_stages"] == [1e3, 1e4] and b.metadata["stiffness_protocol"] == "continuation"
    assert b.max_residual() < FTOL


@pytest.mark.lammps
def test_continuation_of_a_file_that_predates_sort_every(start_packs):
    """A pack written before --sort-every existed records no param_sort_every: it was unsorted (0), so an
    unsorted continuation may start from it and a sorted one may not."""
    from nullstress.packing.pour import continuation_start
    net = io.read_network(start_packs / "soft.h5")
    assert net.metadata["param_sort_every"] == 0 and net.metadata["sort_every"] == 0
    for key in ("param_sort_every", "sort_every"):
        del net.metadata[key]
    base = dict(grains=40, width=8, seed=3, settle="fire", stiffness=1e4, from_stiffness=1e3)
    assert continuation_start(PourParams(**base), net).kappa == 1e3
    with pytest.raises(InputError, match="poured with sort_every = 0, this continuation needs sort_every = 1000"):
        continuation_start(PourParams(**base, sort_every=1000), net)


@pytest.mark.lammps
def test_sorted_pour_is_static_and_another_pack_of_the_ensemble(tmp_path):
    """--sort-every N sorts the atoms in LAMMPS (atom_modify sort N): the continuation still meets the static
    criterion with the full force field, f = k_n overlap at the final kappa, the floor carries the weight; the
    sort reaches LAMMPS (the summation order changes, so the pack is not the unsorted one bit for bit)."""
    kw = dict(settle="fire", stiffness=1e5, from_stiffness=1e4, **SMALL)
    plain = pour(PourParams(**kw))
    net = pour(PourParams(**kw, sort_every=100), log=tmp_path / "sorted.log")
    assert net.max_residual() < FTOL and _floor_balance(net) < FTOL
    np.testing.assert_allclose(net.normal_forces, _mref(1e5) * net.overlaps, rtol=1e-6, atol=F_REST)
    assert net.metadata["sort_every"] == 100 and net.metadata["param_sort_every"] == 100
    assert plain.metadata["sort_every"] == 0
    assert "atom_modify     map array sort 100 0.0" in (tmp_path / "sorted.log").read_text()
    assert not (plain.n_grains == net.n_grains and np.array_equal(plain.positions, net.positions))
    assert abs(plain.summary()["excess_per_grain"] - net.summary()["excess_per_grain"]) < 0.05


@pytest.mark.lammps
@pytest.mark.parametrize("ranks", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_continuation_of_a_sorted_pour_sorts(tmp_path, ranks):
    """A continuation from a stage of a sorted pour (what --resume and --continue run: load.lmp, on one rank or
    in pour.lmp's from_data branch) sorts as its pour did, so the file's recorded sort_every is what ran; it
    ends static at the new kappa."""
    kw = dict(settle="fire", sort_every=100, **SMALL)
    start = pour(PourParams(**kw, stiffness=1e4), nprocs=ranks)
    log = tmp_path / "cont.log"
    net = pour(PourParams(**kw, stiffness=1e5, from_stiffness=1e4), start=start, log=log, nprocs=ranks)
    text = log.read_text()
    assert "read_data" in text and "atom_modify     map array sort 100 0.0" in text   # load.lmp's line
    assert "map array sort 0 0.0" not in text
    assert net.metadata["sort_every"] == 100 and net.metadata["continued_from_stiffness"] == 1e4
    assert net.max_residual() < FTOL and _floor_balance(net) < FTOL


@pytest.mark.lammps
def test_continue_takes_a_fire_budget(start_packs, tmp_path, capsys):
    """--fire-maxiter is a budget, which a continuation may change: with --continue of a FIRE pack it needs no
    --settle (the settle is the file's) and is the budget of the new stages (too small here: refused)."""
    capsys.readouterr()
    out = tmp_path / "c.h5"
    assert main(["pack", "--continue", str(start_packs / "soft.h5"), "--stiffness", "1e4", "--fire-maxiter", "20",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("nullstress pack: error: FIRE stopped after 20 iterations at kappa 10000 ")
    assert not out.exists()


BAD = [
    (["--stages", "all"], "give --from-stiffness KAPPA0"),
    (["--settle", "fire", "--friction", "0.5"], "needs frictionless contacts"),
    (["--stiffness", "1e4", "--from-stiffness", "1e5"], "expected --from-stiffness < --stiffness"),
    (["--stiffness", "1e4", "--from-stiffness", "1e4"], "expected --from-stiffness < --stiffness"),
    (["--from-stiffness", "-1"], "expected the kappa to pour at, > 0"),
    (["--protocol", "rain", "--settle", "fire"], "apply to --protocol bulk"),
    (["--protocol", "isotropic", "--from-stiffness", "1e3"], "apply to --protocol bulk"),
    (["--fire-maxiter", "1000"], "iteration budget of --settle fire"),
    (["--settle", "fire", "--fire-maxiter", "0"], "--fire-maxiter"),
    (["--resume"], "add --stages all"),
    (["--continue", "missing.h5", "--resume", "--stiffness", "1e5"], "give one of them"),
    (["--sort-every", "-1"], "--sort-every -1: expected a whole number of steps >= 0"),
    (["--protocol", "isotropic", "--sort-every", "1000"], "isotropic.lmp never sorts"),
]


@pytest.mark.parametrize("args,msg", BAD)
def test_bad_combinations_one_line_error_before_lammps(tmp_path, capsys, args, msg):
    out = tmp_path / "x.h5"
    assert main(["pack", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and err.startswith("nullstress pack: error:")
    assert list(tmp_path.iterdir()) == []  # not even a LAMMPS log: nothing started


@pytest.mark.lammps
def test_fire_budget_refuses_the_pack(tmp_path, capsys):
    """A FIRE minimisation that misses the static criterion within --fire-maxiter refuses the pack with its
    numbers and the flag that fixes it, and writes no network."""
    out = tmp_path / "x.h5"
    assert main(["pack", "--grains", "60", "--width", "8", "--seed", "5", "--settle", "fire",
                 "--fire-maxiter", "20", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("nullstress pack: error: FIRE stopped after 20 iterations")
    assert "raise --fire-maxiter (now 20)" in err
    assert not out.exists()


def test_bad_settle_in_the_library():
    with pytest.raises(InputError, match="--settle 'sd': expected one of md, fire"):
        PourParams(settle="sd").validated()
    with pytest.raises(InputError, match="fire_switch"):
        PourParams(settle="fire", fire_switch=0).validated()
    with pytest.raises(InputError, match="continuation_factor"):
        PourParams(from_stiffness=1e3, continuation_factor=1).validated()
    assert stiffness_ladder(PourParams(stiffness=3e6, from_stiffness=1e4).validated()) == [1e4, 1e5, 1e6, 3e6]


@pytest.mark.lammps
@pytest.mark.mpi
def test_fire_continuation_on_two_ranks(tmp_path, capsys):
    f = tmp_path / "mpi.h5"
    assert main(["pack", "--np", "2", "--grains", "60", "--width", "8", "--seed", "7", "--settle", "fire",
                 "--stiffness", "1e5", "--from-stiffness", "1e4", "--json", "--out", str(f)]) == 0
    json.loads(capsys.readouterr().out)
    net = io.read_network(f)
    md = net.metadata
    assert md["nprocs"] == 2 and md["settle"] == "fire" and md["stiffness_stages"] == [1e4, 1e5]
    assert md["fire_iterations"] > 0 and net.max_residual() < FTOL and _floor_balance(net) < FTOL
    np.testing.assert_allclose(net.normal_forces, _mref(1e5) * net.overlaps, rtol=1e-6, atol=F_REST)
    log = (tmp_path / "mpi.log").read_text()
    assert "nullstress-fire kappa 100000 iterations" in log and "MPI processor grid" in log


@pytest.mark.lammps
def test_fire_on_a_rough_floor_of_fixed_grains_keeps_them_fixed():
    """Polydisperse grains on fixed floor grains (a geometric sequential pack, paper §3, loaded as is):
    FIRE with the weight as fix addforce must not move the floor (fix freeze re-issued after it)."""
    from nullstress import engine
    from nullstress.packing.sequential import sequential
    net = sequential(2, 150, 10.0, seed=2, sides="walls", floor="rough")[0]
    with engine.Simulation() as sim:
        sim.load_network(net, variables={"kappa": 1e4, "mu": 0.0, "dmin": 0.8, "dmax": 1.2, "python_driver": 1})
        sim.run_file(engine.INPUTS / "settle_fire.lmp", stage="fire")
        assert sim.number("fire_iter") > 0 and sim.number("fire_fmax") < FTOL
        sim.restart_settle(phase=3, extra_steps=20000)
        rep = sim.settle()
        out = sim.extract()
    assert rep.residual_mg < FTOL and rep.ke_mgd < 1e-10
    assert np.array_equal(out.positions[net.fixed], net.positions[net.fixed])
    free = ~out.fixed
    np.testing.assert_allclose(out.normal_forces, _mref(1e4) * out.overlaps, rtol=1e-6, atol=1e-8)
    assert out.n_grains == net.n_grains and free.sum() == 150


@pytest.mark.lammps
def test_viscous_phase_at_its_budget_with_balanced_forces_goes_to_the_static_test():
    # kevisc unreachable: the viscous phase of a re-settle never ends by its KE exit; its forces are balanced
    # (a static pack), so at the budget settle_chunk.lmp hands over to the static test, which decides
    from nullstress import engine
    from nullstress.errors import SettleError
    net = pour(PourParams(grains=60, width=8, seed=3))
    lv = {k[6:]: v for k, v in net.metadata.items() if k.startswith("param_")}
    with engine.Simulation() as sim:
        sim.load_network(net, variables={**lv, "kevisc": 1e-40})
        sim.restart_settle(phase=2, extra_steps=3000)
        rep = sim.settle()
        assert rep.phase == 3 and rep.residual_mg < FTOL and rep.ke_mgd < 1e-10
        assert int(sim.number("visc_budget_exits")) == 1
    # negative control: forces that cannot balance (an unreachable ftol) are refused at the budget, no hand-over
    with engine.Simulation() as sim:
        sim.load_network(net, variables={**lv, "kevisc": 1e-40, "ftol": 1e-30})
        sim.restart_settle(phase=2, extra_steps=3000)
        with pytest.raises(SettleError, match="phase 2"):
            sim.settle()
        assert int(sim.number("visc_budget_exits")) == 0
