"""The LAMMPS guard of tests/conftest.py does what the markers promise (run on a throw-away suite).

The inner suite gets a copy of the real conftest.py, helpers.py and lammps_guard/. Its unmarked tests try
to start LAMMPS in the three ways the package does (an ``engine.Simulation``, the ``lmp`` launcher, a
``nullstress`` subprocess) and its ``lammps``-but-not-``mpi`` test launches two ranks; every attempt is
refused before anything starts, so this test itself starts no LAMMPS and needs no marker.
"""
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

HERE = Path(__file__).resolve().parent

INNER = textwrap.dedent('''\
    import subprocess
    import sys

    import pytest

    from nullstress import engine


    def test_unmarked_simulation(tmp_path):
        with engine.Simulation(log=tmp_path / "x.log"):
            pass


    def test_unmarked_lmp():
        subprocess.run([str(engine.lmp_path()), "-h"], capture_output=True)


    def test_unmarked_cli_subprocess(tmp_path):
        r = subprocess.run([sys.executable, "-m", "nullstress", "pack", "--grains", "20", "--width", "6",
                            "--out", str(tmp_path / "p.h5")], capture_output=True, text=True)
        assert r.returncode == 2          # the error is swallowed here; the guard still fails the test


    @pytest.mark.lammps
    def test_two_ranks_without_mpi_marker():
        subprocess.run([str(engine.mpirun_path()), "-np", "2", "true"], capture_output=True)


    def test_pure():
        assert engine.lammps_module().__name__ == "lammps"   # importing lammps is not starting it
    ''')


def test_unmarked_lammps_starts_fail_and_name_the_marker(tmp_path):
    suite = tmp_path / "suite"
    suite.mkdir()
    for name in ("conftest.py", "helpers.py"):
        shutil.copy(HERE / name, suite / name)
    shutil.copytree(HERE / "lammps_guard", suite / "lammps_guard")
    (suite / "test_inner.py").write_text(INNER)
    xml = tmp_path / "inner.xml"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "ignore",
                        f"--junitxml={xml}", str(suite)], capture_output=True, text=True, cwd=suite, timeout=300)
    assert "4 failed, 1 passed" in r.stdout, r.stdout
    failures = {case.get("name"): case.find("failure").get("message")
                for case in ET.parse(xml).getroot().iter("testcase") if case.find("failure") is not None}
    assert failures.keys() == {"test_unmarked_simulation", "test_unmarked_lmp", "test_unmarked_cli_subprocess",
                               "test_two_ranks_without_mpi_marker"}
    for name in ("test_unmarked_simulation", "test_unmarked_lmp", "test_unmarked_cli_subprocess"):
        assert "not marked @pytest.mark.lammps" in failures[name], failures[name]
    assert "subprocess" in failures["test_unmarked_cli_subprocess"]
    assert "not marked @pytest.mark.mpi" in failures["test_two_ranks_without_mpi_marker"]
    assert not (suite / "p.h5").exists()
