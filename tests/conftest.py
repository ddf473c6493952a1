"""Fixtures shared by the suite, and the guard that makes the markers mean what they say.

Markers (declared in pyproject.toml):

* ``lammps``: the test starts LAMMPS (a ``Simulation``, the ``lmp`` launcher, or a ``nullstress`` subprocess
  that does either). ``pytest -m "not lammps"`` therefore starts no LAMMPS.
* ``mpi``: the test launches several MPI ranks (``mpirun -np N``, N > 1).

The guard enforces both. While a test without ``lammps`` sets up and runs, constructing a LAMMPS instance
(``lammps.lammps``, as ``nullstress.engine.Simulation`` does) and any launch of ``lmp`` / ``mpirun`` are
refused, in this process and in its Python subprocesses (through ``tests/lammps_guard/sitecustomize.py``);
a test marked ``lammps`` but not ``mpi`` may not launch more than one rank. A refused start fails the test
with a message naming the missing marker, even if the code under test caught the error.

Shared helper functions live in ``tests/helpers.py`` (``from helpers import ...``).
"""
import importlib.util
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

_GUARD_DIR = Path(__file__).resolve().parent / "lammps_guard"
_spec = importlib.util.spec_from_file_location("nullstress_test_guard", _GUARD_DIR / "sitecustomize.py")
guard = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(guard)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def _mode(item):
    if item.get_closest_marker("lammps") is None:
        return "no-lammps"
    if item.get_closest_marker("mpi") is None:
        return "one-rank"
    return None


class _Guard:
    """Patches for one test phase; ``refusals`` collects what was refused, here or in a subprocess."""

    def __init__(self, mode):
        self.mode = mode
        self.refusals = []
        fd, self.report = tempfile.mkstemp(prefix="nullstress-guard-", suffix=".txt")
        os.close(fd)
        self.mp = pytest.MonkeyPatch()

    def refuse(self, what):
        msg = guard.message(what, self.mode)
        self.refusals.append(msg)
        return msg

    def __enter__(self):
        import subprocess

        from nullstress import engine
        from nullstress.errors import LammpsError

        mp, outer = self.mp, self
        if self.mode == "no-lammps":
            real_module = engine.lammps_module

            def refused_lammps(*args, **kwargs):
                raise LammpsError(outer.refuse("nullstress.engine constructs a LAMMPS instance"), stage="test guard")

            class RefusingModule:
                """The lammps module with its ``lammps`` class (the LAMMPS instance) replaced by a refusal."""

                def __init__(self, module):
                    self._module = module

                def __getattr__(self, name):
                    return refused_lammps if name == "lammps" else getattr(self._module, name)

            mp.setattr(engine, "lammps_module", lambda: RefusingModule(real_module()))
            if "lammps" in sys.modules:  # a direct lammps.lammps(...) outside engine
                mp.setattr(sys.modules["lammps"], "lammps", refused_lammps)

        class GuardedPopen(subprocess.Popen):
            def __init__(self, args, *a, **kw):
                what = guard.refused_launch(args, outer.mode)
                if what:
                    raise OSError(outer.refuse(what))
                super().__init__(args, *a, **kw)

        mp.setattr(subprocess, "Popen", GuardedPopen)
        mp.setenv("NULLSTRESS_TEST_GUARD", self.mode)
        mp.setenv("NULLSTRESS_TEST_GUARD_REPORT", self.report)
        mp.setenv("PYTHONPATH", os.pathsep.join([str(_GUARD_DIR), *filter(None, [os.environ.get("PYTHONPATH")])]))
        return self

    def __exit__(self, *exc):
        self.mp.undo()
        try:
            self.refusals += [ln for ln in Path(self.report).read_text().splitlines() if ln.strip()]
        finally:
            os.unlink(self.report)
        return False


def _guarded(item, phase):
    mode = _mode(item)
    if mode is None:
        return (yield)
    g = _Guard(mode)
    try:
        with g:
            result = yield
    except BaseException:
        if not g.refusals:
            raise
        result = None   # the refusal below replaces the error it caused
    if g.refusals:
        pytest.fail(f"{item.nodeid} ({phase}): {g.refusals[0]}", pytrace=False)
    return result


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    return (yield from _guarded(item, "setup"))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    return (yield from _guarded(item, "call"))
