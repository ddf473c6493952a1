"""`nullstress compare` refuses bad input before any work (one line, exit 2, nothing written), run as a user
would; and `--quick` shrinks only what was not given explicitly. Nothing here starts LAMMPS."""
import subprocess
import sys

import pytest

from nullstress.cli import build_parser
from nullstress.cli.compare import config

NS = [sys.executable, "-m", "nullstress", "compare"]


def run(*args, cwd):
    return subprocess.run(NS + list(map(str, args)), capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize("args, says", [
    (["--force", "0"], "--force 0.0: expected a finite push > 0"),
    (["--force", "inf"], "--force inf"),
    (["--height", "nan"], "--height nan: expected a finite source height > 0"),
    (["--lammps-check", "-1"], "--lammps-check -1: expected a whole number of sources from 0"),
    (["--lammps-check", "9", "--sources", "8"], "--lammps-check 9"),
    (["--parallel", "0"], "--parallel 0: expected >= 1"),
    (["--parallel", "-2"], "--parallel -2: expected >= 1"),
    (["--seeds", "-1"], "--seeds (-1,)"),
    (["--grains", "0"], "--grains 0"),
    (["--width", "inf"], "--width inf"),
])
def test_bad_numbers_are_refused_before_any_pour(tmp_path, args, says):
    r = run("--quick", "--out", tmp_path / "rep", *args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], r.stderr
    assert "--sources" not in lines[0] or "--lammps-check" in lines[0]
    assert not (tmp_path / "rep").exists() and list(tmp_path.iterdir()) == []


def test_out_an_existing_file_is_refused_and_kept(tmp_path):
    f = tmp_path / "report"
    f.write_text("mine")
    r = run("--quick", "--out", f, cwd=tmp_path)
    assert r.returncode == 2 and "is a file" in r.stderr and "Traceback" not in r.stderr
    assert f.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_quick_keeps_explicit_options():
    p = build_parser()
    q = config(p.parse_args(["compare", "--quick"]))
    assert (q.grains, q.width, q.height, q.sources, q.seeds) == (300, 30.0, 7.0, 8, (1,))
    e = config(p.parse_args(["compare", "--quick", "--grains", "400", "--width", "32", "--height", "8",
                             "--sources", "5", "--seeds", "4,5"]))
    assert (e.grains, e.width, e.height, e.sources, e.seeds) == (400, 32.0, 8.0, 5, (4, 5))
    d = config(p.parse_args(["compare"]))
    assert (d.grains, d.width, d.height, d.sources, d.seeds) == (1000, 40.0, 10.0, 24, (1, 2, 3))


def test_bad_config():
    from nullstress import InputError
    from nullstress.compare import CompareConfig
    with pytest.raises(InputError, match="width"):
        CompareConfig(width=10, height=10).validated()
    with pytest.raises(InputError, match="frictions"):
        CompareConfig(frictions=(-1.0,)).validated()
