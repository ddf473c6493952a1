"""The LAMMPS guard of the test suite (see tests/conftest.py), also loaded as ``sitecustomize`` by the Python
subprocesses of a guarded test: conftest.py puts this folder first on their PYTHONPATH and sets

* ``NULLSTRESS_TEST_GUARD``: ``no-lammps`` (the test carries no ``lammps`` marker: constructing a LAMMPS
  instance, ``lammps.lammps(...)``, and launching ``lmp`` / ``mpirun`` are refused; importing the module is
  allowed) or ``one-rank`` (``lammps`` but no ``mpi`` marker: launching
  ``mpirun -np N`` with N > 1 is refused);
* ``NULLSTRESS_TEST_GUARD_REPORT``: a file to which each refusal is appended. conftest.py reads it after the
  test and turns it into a failure naming the marker, even if the subprocess swallowed the error.
"""
import os
import sys

LAUNCHERS = {"lmp", "lmp_serial", "lmp_mpi", "mpirun", "mpiexec"}
MPI_LAUNCHERS = {"mpirun", "mpiexec"}


def message(what, mode):
    if mode == "one-rank":
        return (f"{what}: the test launches several MPI ranks but is not marked @pytest.mark.mpi; "
                f"add the marker")
    return (f"{what}: the test starts LAMMPS but is not marked @pytest.mark.lammps; add the marker "
            f"(and @pytest.mark.mpi if it launches several ranks), so that `pytest -m 'not lammps'` starts none")


def refused_launch(args, mode):
    """What a ``subprocess.Popen(args)`` call would start that ``mode`` forbids, or None."""
    argv = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
    if not argv:
        return None
    argv = [os.fsdecode(a) if isinstance(a, (bytes, os.PathLike)) else str(a) for a in argv]
    prog = os.path.basename(argv[0].split()[0]) if argv[0].strip() else ""
    if mode == "no-lammps" and prog in LAUNCHERS:
        return f"launching {' '.join(argv[:3])}"
    if mode == "one-rank" and prog in MPI_LAUNCHERS:
        for flag in ("-np", "-n"):
            if flag in argv[:-1]:
                n = argv[argv.index(flag) + 1]
                if not n.isdigit() or int(n) > 1:
                    return f"launching {' '.join(argv[:3])}"
    return None


def _install(mode, report):
    import importlib.abc
    import subprocess

    def refuse(what):
        msg = message(what, mode)
        try:
            with open(report, "a") as fh:
                fh.write(msg + "\n")
        except OSError:
            pass
        return msg

    if mode == "no-lammps":
        def refused_lammps(*args, **kwargs):
            raise RuntimeError(refuse("constructing lammps.lammps in a subprocess"))

        class NoLammps(importlib.abc.MetaPathFinder):
            """Lets ``import lammps`` succeed but replaces its ``lammps`` class by a refusal."""

            def find_spec(self, name, path=None, target=None):
                if name != "lammps":
                    return None
                for finder in sys.meta_path:
                    if not isinstance(finder, NoLammps) and hasattr(finder, "find_spec"):
                        spec = finder.find_spec(name, path, target)
                        if spec is not None:
                            break
                else:
                    return None
                real = spec.loader

                class Loader(importlib.abc.Loader):
                    def create_module(self, spec):
                        return real.create_module(spec)

                    def exec_module(self, module):
                        real.exec_module(module)
                        module.lammps = refused_lammps

                spec.loader = Loader()
                return spec

        sys.meta_path.insert(0, NoLammps())

    class GuardedPopen(subprocess.Popen):
        def __init__(self, args, *a, **kw):
            what = refused_launch(args, mode)
            if what:
                raise OSError(refuse(what + " in a subprocess"))
            super().__init__(args, *a, **kw)

    subprocess.Popen = GuardedPopen


def _chain():
    """Run the environment's own sitecustomize (further down sys.path), if it has one."""
    import importlib.machinery
    import importlib.util
    here = os.path.basename(os.path.dirname(os.path.abspath(__file__)))
    rest = [p for p in sys.path if os.path.basename(os.path.abspath(p or ".")) != here]   # skip guard copies
    spec = importlib.machinery.PathFinder.find_spec("sitecustomize", rest)
    if spec is not None and spec.loader is not None:
        spec.loader.exec_module(importlib.util.module_from_spec(spec))


if __name__ == "sitecustomize" and not getattr(sys, "_nullstress_test_guard", False):
    sys._nullstress_test_guard = True   # once per process, even if a nested suite put a second copy on the path
    if os.environ.get("NULLSTRESS_TEST_GUARD") and os.environ.get("NULLSTRESS_TEST_GUARD_REPORT"):
        _install(os.environ["NULLSTRESS_TEST_GUARD"], os.environ["NULLSTRESS_TEST_GUARD_REPORT"])
    _chain()
