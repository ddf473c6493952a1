"""A user's own LAMMPS run, imported with nothing lost.

The run is a script nobody here wrote for nullstress (``USER_SCRIPT``: periodic sides, a frozen base layer of
type 2, tilted gravity, a floor wall), ended by the dump lines of ``docs/lammps.md`` taken from the page AS
WRITTEN. The reference everywhere is LAMMPS's own per-atom force ``fx fy fz``: the network built from the
contact, wall and body forces must give the same net force on every free grain.
"""
import json
import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from nullstress import engine, io
from nullstress.cli import main

from helpers import netcheck_path

DOCS = Path(__file__).resolve().parents[1] / "docs" / "lammps.md"

USER_SCRIPT = """\
units           lj
dimension       2
atom_style      sphere
boundary        p fm p
comm_modify     vel yes
region          box block 0 12 0 30 -0.5 0.5
create_box      2 box
region          ins block 0 12 2 28 -0.5 0.5
create_atoms    1 random ${n} 4711 ins overlap 1.2 maxtry 500
variable        i loop 12
label           base
create_atoms    2 single $(v_i-0.5) 0.5 0.0
next            i
jump            SELF base
variable        dd atom 0.8+0.4*random(0,1,99)
set             type 1 diameter v_dd
set             type 2 diameter 1.0
set             group all density/disc 1.0
group           base type 2
group           mobile type 1
pair_style      granular
pair_coeff      * * ${law}
neighbor        0.3 bin
neigh_modify    delay 0 every 1 check yes
timestep        0.0005
fix             floor all wall/gran granular ${law} yplane 0 NULL contacts
fix             grav all gravity 1.0 vector 0.2 -0.98 0
fix             move mobile nve/sphere disc
fix             freeze base setforce 0 0 0
fix             2d all enforce2d
run             ${steps}
"""
HOOKE = "hooke 2000 0.5 tangential linear_history 1500 0.5 0.5 damping mass_velocity"
FRICTIONLESS = "hooke 2000 0.5 tangential linear_nohistory 0.0 0.0 damping mass_velocity"
JKR = "jkr 1000 0.5 0.3 5.0 tangential mindlin NULL 1.0 0.5 damping viscoelastic"
# `fix gravity 1.0 vector 0.2 -0.98 0` is g = 1 along the unit vector of (0.2, -0.98)
_n = math.hypot(0.2, -0.98)
GRAVITY = f"{0.2 / _n!r},{-0.98 / _n!r}"


def documented_lines(tag):
    """The ``docs/lammps.md`` code block marked ``<!-- nullstress-test: dump-lines TAG -->``, verbatim."""
    text = DOCS.read_text()
    marker = f"<!-- nullstress-test: dump-lines {tag} -->"
    assert marker in text, f"docs/lammps.md lost its {tag} dump lines"
    return text[text.index(marker):].split("```")[1]


def run_user(folder, law, tag, steps=20000, n=120):
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / "user.lmp"
    script.write_text(USER_SCRIPT + documented_lines(tag))
    cmd = [str(engine.lmp_path()), "-in", str(script), "-var", "n", str(n), "-var", "law", law,
           "-var", "steps", str(steps), "-log", str(folder / "log.lammps"), "-screen", "none", "-nocite"]
    r = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=300)
    log = (folder / "log.lammps").read_text()
    assert r.returncode == 0 and "ERROR" not in log, log[-2000:]
    return folder / "final.atoms.dump", folder / "final.contacts.dump", folder / "final.walls.dump"


def imp(capsys, dumps, out, *extra):
    a, c, w = dumps
    rc = main(["import-lammps", "--dump", str(a), "--contacts", str(c), "--walls", str(w), "--json",
               "--out", str(out), *extra])
    cap = capsys.readouterr()
    return rc, (json.loads(cap.out.strip().splitlines()[-1]) if rc == 0 else None), cap.err


def netcheck(path):
    r = subprocess.run([sys.executable, str(netcheck_path()), str(path)], capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def hooke(tmp_path_factory):
    return run_user(tmp_path_factory.mktemp("hooke"), HOOKE, "touching")


@pytest.fixture(scope="module")
def jkr(tmp_path_factory):
    base = tmp_path_factory.mktemp("jkr")
    return run_user(base / "cohesive", JKR, "cohesive"), run_user(base / "touching", JKR, "touching")


# ------------------------------------------------------------------------------- the documented lines
@pytest.mark.lammps
def test_documented_lines_import_strictly_with_tilted_gravity_and_a_frozen_base(hooke, tmp_path, capsys):
    """The lines of docs/lammps.md, appended to a user's script as the page says, run in LAMMPS (the `run 0`
    they need is in them) and import with --strict: the network's net force on every free grain equals
    LAMMPS's fx fy fz to rounding, with gravity tilted and the base layer frozen."""
    out = tmp_path / "net.h5"
    rc, s, err = imp(capsys, hooke, out, "--gravity", GRAVITY, "--fixed-type", "2", "--strict")
    assert rc == 0, err
    assert s["lammps_force_max_mismatch_mg"] < 1e-12
    assert s["fixed_grains"] == 12 and s["tensile_contacts"] == 0
    net = io.read_network(out)
    with h5py.File(out) as f:
        assert f.attrs["version"] == 1          # compressive only: still a version-1 file
    # body force m g along the tilted unit vector, not along the vertical
    free = ~net.fixed
    g = net.body_forces[free] / net.masses[free, None]
    assert np.allclose(g, [0.2 / math.hypot(0.2, 0.98), -0.98 / math.hypot(0.2, 0.98)], rtol=0, atol=1e-15)
    # --fixed-ids FILE marks the same grains
    ids = tmp_path / "base.txt"
    ids.write_text("# the base layer\n" + ",".join(str(i) for i in net.ids[net.fixed]) + "\n")
    rc, s2, err = imp(capsys, hooke, tmp_path / "ids.h5", "--gravity", GRAVITY, "--fixed-ids", str(ids),
                      "--strict")
    assert rc == 0, err
    assert np.array_equal(io.read_network(tmp_path / "ids.h5").fixed, net.fixed)


@pytest.mark.lammps
def test_strict_refuses_what_the_network_misses(hooke, tmp_path, capsys):
    """Vertical gravity for a tilted run, or the frozen base treated as free: the check sees it, --strict refuses
    and writes nothing; without --strict the mismatch is printed."""
    out = tmp_path / "x.h5"
    rc, _, err = imp(capsys, hooke, out, "--fixed-type", "2", "--strict")       # gravity 1 along -y
    assert rc == 2 and "--strict" in err and len(err.strip().splitlines()) == 1 and not out.exists()
    rc, s, err = imp(capsys, hooke, out, "--fixed-type", "2")
    # the horizontal component missed: m g sin(atan(0.2/0.98)) on each grain, the worst of them in m g
    assert rc == 0 and s["lammps_force_max_mismatch_mg"] > 0.1
    rc, _, err = imp(capsys, hooke, tmp_path / "y.h5", "--gravity", GRAVITY, "--strict")   # base not fixed
    assert rc == 2 and "atom" in err and not (tmp_path / "y.h5").exists()


@pytest.mark.lammps
def test_cohesive_pairs_kept_with_their_signs(jkr, tmp_path, capsys):
    """A JKR pile: tensile contacts and necks beyond touching distance are kept (file version 2), the net
    force matches LAMMPS's to rounding; the `cutoff radius` lines miss the necks, and the check says so."""
    cohesive, touching = jkr
    out = tmp_path / "c.h5"
    rc, s, err = imp(capsys, cohesive, out, "--gravity", GRAVITY, "--fixed-type", "2", "--strict")
    assert rc == 0, err
    assert s["tensile_contacts"] > 0 and s["contacts_beyond_touching"] > 0
    assert s["lammps_force_max_mismatch_mg"] < 1e-12
    with h5py.File(out) as f:
        assert f.attrs["version"] == 2
    net = io.read_network(out)                      # version 2 reads back
    assert int((net.normal_forces < 0).sum()) == s["tensile_contacts"]
    assert np.all(net.overlaps[net.overlaps <= 0] > -0.5)   # necks, not far pairs
    # the touching-only lines of the same run lose the necks: LAMMPS's force is not reproduced
    rc, s2, err = imp(capsys, touching, tmp_path / "t.h5", "--gravity", GRAVITY, "--fixed-type", "2")
    assert rc == 0 and s2["contacts_beyond_touching"] == 0
    assert s2["lammps_force_max_mismatch_mg"] > 1e-6
    # analyses that assume compressive contacts say so, naming the count
    for cmd in (["contacts", str(out)], ["respond", str(out), "--out", str(tmp_path / "r.h5")]):
        assert main(cmd) == 2
        e = capsys.readouterr().err
        assert f"{s['tensile_contacts']} tensile contacts" in e and len(e.strip().splitlines()) == 1
    assert not (tmp_path / "r.h5").exists()


# ------------------------------------------------------------------------------- dump variants
@pytest.fixture(scope="module")
def frictionless(tmp_path_factory):
    return run_user(tmp_path_factory.mktemp("frictionless"), FRICTIONLESS, "touching")


def _rewrite_contacts(src, dst, keep, index=False):
    lines = Path(src).read_text().splitlines()
    k = max(i for i, ln in enumerate(lines) if ln.startswith("ITEM: TIMESTEP"))
    out = lines[:k + 8]
    cols = lines[k + 8].split()[2:]
    out.append("ITEM: ENTRIES " + " ".join((["index"] if index else []) + [cols[q] for q in keep]))
    for r, ln in enumerate(lines[k + 9:]):
        v = ln.split()
        out.append(" ".join(([str(r + 1)] if index else []) + [v[q] for q in keep]))
    Path(dst).write_text("\n".join(out) + "\n")


@pytest.mark.lammps
def test_five_eight_and_indexed_contact_dumps(frictionless, tmp_path, capsys):
    """5 columns (branch vectors from the positions), 8 columns, and a leading index column give the same
    network as the 11 columns LAMMPS wrote; a contact dump of another timestep is refused."""
    a, c, w = frictionless
    ref = io.read_lammps_dumps(a, c, w, gravity=[float(v) for v in GRAVITY.split(",")], fixed_types=[2])
    for keep, index in ((range(5), False), (range(8), False), (range(11), True), (range(5), True)):
        alt = tmp_path / f"c{len(keep)}{'i' if index else ''}.dump"
        _rewrite_contacts(c, alt, list(keep), index=index)
        out = tmp_path / f"{alt.stem}.h5"
        rc, s, err = imp(capsys, (a, alt, w), out, "--gravity", GRAVITY, "--fixed-type", "2")
        assert rc == 0, err
        net = io.read_network(out)
        assert np.array_equal(net.pairs, ref.pairs)
        for name in ("normals", "normal_forces", "tangential_forces", "branch_vectors"):
            assert np.allclose(getattr(net, name), getattr(ref, name), rtol=0, atol=1e-12), (alt.name, name)
        assert s["lammps_force_max_mismatch_mg"] < 1e-9
    other = tmp_path / "step.dump"
    text = Path(c).read_text().splitlines()
    k = max(i for i, ln in enumerate(text) if ln.startswith("ITEM: TIMESTEP"))
    text[k + 1] = str(int(text[k + 1]) + 1)
    other.write_text("\n".join(text) + "\n")
    rc, _, err = imp(capsys, (a, other, w), tmp_path / "s.h5")
    assert rc == 2 and "same timestep" in err and not (tmp_path / "s.h5").exists()


@pytest.mark.lammps
def test_gravity_scalar_and_vector(frictionless, tmp_path, capsys):
    a, c, w = frictionless
    for g, expect in (("10", [0, -10]), ("0.5,-2", [0.5, -2]), ("0.5,-2,0", [0.5, -2])):
        out = tmp_path / f"g{g}.h5"
        assert main(["import-lammps", "--dump", str(a), "--out", str(out), "--gravity", g]) == 0
        net = io.read_network(out)
        assert np.allclose(net.body_forces, net.masses[:, None] * np.array(expect, float), rtol=1e-15, atol=0)
    capsys.readouterr()
    for g in ("nan", "inf", "-1", "1,2,3,4", "x", "0.1,0.2,0.3"):
        out = tmp_path / "bad.h5"
        assert rc_of(["import-lammps", "--dump", str(a), "--out", str(out), "--gravity", g]) == 2
        err = capsys.readouterr().err
        assert "gravity" in err and len(err.strip().splitlines()) == 1 and not out.exists(), (g, err)


def rc_of(argv):
    """The exit status of ``nullstress ARGV`` (argparse's refusals exit through SystemExit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


# ------------------------------------------------------------------------------- 3D, end to end
@pytest.fixture(scope="module")
def pack3d(tmp_path_factory):
    """The README's `nullstress pack --dim 3 --np 2 --dump`, then `import-lammps` on its dumps."""
    d = tmp_path_factory.mktemp("pack3d")
    f = d / "pack3d.h5"
    stem = d / "pack3d"
    out = d / "mine.h5"
    r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--dim", "3", "--grains", "60", "--width", "4",
                        "--np", "2", "--dump", "--out", str(f)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([sys.executable, "-m", "nullstress", "import-lammps", "--dump", f"{stem}.atoms.dump",
                        "--contacts", f"{stem}.contacts.dump", "--walls", f"{stem}.walls.dump", "--strict",
                        "--json", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return f, out, json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.lammps
@pytest.mark.mpi
def test_readme_3d_pack_on_two_ranks_then_import(pack3d):
    """The same network (wall contact points turned into normals in 3D), LAMMPS's own forces reproduced."""
    f, out, s = pack3d
    a, b = io.read_network(f), io.read_network(out)
    assert b.dim == 3 and np.array_equal(a.pairs, b.pairs) and np.array_equal(a.wall_grains, b.wall_grains)
    assert b.n_walls > 0 and set(b.wall_names) >= {"floor", "xlo", "xhi", "ylo", "yhi"}
    # a wall normal points from the grain centre to its wall: the floor's is -z, xlo's is -x, ...
    axis = {"floor": (2, -1), "xlo": (0, -1), "xhi": (0, 1), "ylo": (1, -1), "yhi": (1, 1)}
    for k, name in enumerate(b.wall_names):
        sel = b.wall_labels == k
        if sel.any():
            ax, sign = axis[name]
            e = np.zeros(3)
            e[ax] = sign
            assert np.allclose(b.wall_normals[sel], e, atol=1e-12), name
    assert s["lammps_force_max_mismatch_mg"] < 1e-6


@pytest.mark.lammps
@pytest.mark.mpi
def test_imported_files_pass_the_independent_checker(hooke, jkr, pack3d, tmp_path, capsys):
    """netcheck.py reads the balance from each imported file: its residual is LAMMPS's own net force (signed
    tensile forces included). Skipped as a whole, before any assertion, where the checker is absent."""
    netcheck_path()
    out = tmp_path / "h.h5"
    rc, s, err = imp(capsys, hooke, out, "--gravity", GRAVITY, "--fixed-type", "2")
    nc = netcheck(out)
    assert rc == 0 and nc["fixed"] == 12
    assert nc["max_residual_mg"] == pytest.approx(s["lammps_own_max_force_mg"], rel=1e-9)
    out = tmp_path / "c.h5"
    rc, s, err = imp(capsys, jkr[0], out, "--gravity", GRAVITY, "--fixed-type", "2")
    nc = netcheck(out)
    assert rc == 0 and nc["min_normal_force"] < 0
    assert nc["max_residual_mg"] == pytest.approx(s["lammps_own_max_force_mg"], rel=1e-9)
    nc = netcheck(pack3d[1])
    assert nc["max_residual_mg"] < 1e-6 and nc["dim"] == 3
