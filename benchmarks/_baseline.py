"""The code of an earlier commit, imported beside today's, so that a benchmark prints both in one run."""
import importlib.util
import pathlib
import subprocess
import sys
import tempfile

#: the commit before the redesign (one-file isostatic.py, one-loop sequential deposition)
BASELINE = "d61a094"


def baseline_module(relpath, name, commit=BASELINE):
    """``src/nullstress/<relpath>`` as it was at ``commit`` (``git show``), imported as module ``name``;
    None where git or the commit is unavailable (e.g. outside a checkout)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(["git", "-C", str(root), "show", f"{commit}:src/nullstress/{relpath}"],
                             check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = pathlib.Path(tempfile.gettempdir()) / f"nullstress_{pathlib.Path(relpath).stem}_{commit}.py"
    path.write_bytes(src)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod
