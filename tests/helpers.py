"""Helpers shared by the test modules: import them as ``from helpers import ...``.

``tests/`` is on ``sys.path`` under both ``pytest`` and ``python -m pytest`` (pytest's default ``prepend``
import mode inserts the folder of each rootless test module), while ``tests.<module>`` resolves only when the
current directory is the checkout. So shared code lives here, never in a ``test_*.py`` file.
"""
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

import nullstress as ns


def netcheck_path():
    """The independent checker shared/tools/netcheck.py (beside the checkout, as in CI), or skip."""
    here = Path(__file__).resolve()
    for p in (here.parents[2] / "shared" / "tools" / "netcheck.py", Path("/work/shared/tools/netcheck.py")):
        if p.exists():
            return p
    pytest.skip("shared/tools/netcheck.py is not beside the checkout")


def study_script(study, script):
    """A study's script (``studies/<study>/<script>.py``) as a module, its folder on ``sys.path`` (the scripts
    import their siblings by name, as when run from there). Two studies' siblings share names (``run``): the
    sibling modules a script imports are its own, bound in it, and are taken out of ``sys.modules`` again (any
    earlier module of that name put back), so the next study's ``import run`` finds its own."""
    folder = Path(__file__).resolve().parents[1] / "studies" / study
    names = {f.stem for f in folder.glob("*.py")}
    saved = {n: sys.modules.pop(n) for n in names if n in sys.modules}
    sys.path.insert(0, str(folder))
    try:
        spec = importlib.util.spec_from_file_location(f"{study}_{script}", folder / f"{script}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        for n in names:
            sys.modules.pop(n, None)
        sys.modules.update(saved)
    return mod


def triangular(nx, ny, kn=100.0, mu=0.0, floor="fixed"):
    """Close-packed spring lattice (spacing 1), periodic in x, on a row of fixed grains; zero prestress."""
    r, c = np.divmod(np.arange(nx * ny), nx)
    X = np.stack([c + 0.5 * (r % 2) + 0.25, 0.5 + r * np.sqrt(3) / 2], 1)
    pairs = cKDTree(X, boxsize=[float(nx), 1e9]).query_pairs(1 + 1e-9, output_type="ndarray")
    return ns.ContactNetwork.from_arrays(
        X, np.full(len(X), 0.5), pairs=pairs, fixed=X[:, 1] < 0.6, box_lo=[0, 0], box_hi=[nx, X[:, 1].max() + 1],
        periodic=[True, False], gravity=1.0,
        metadata={"k_n": kn, "k_t": 2 / 7 * kn, "friction": mu, "gravity": 1.0})
