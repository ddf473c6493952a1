"""Files: the versioned HDF5 network format (``docs/format.md``), atomic writes, and LAMMPS dumps.

Network files are version 1 (compressive contacts only) or 2 (signed normal forces: tensile contacts of a
cohesive or flowing state, kept by ``import-lammps``). Outputs are checked before any work
(:func:`check_output_path`: folder writable, no overwrite without ``overwrite``, never an input) and are
created with the mode the umask gives a new file.

LAMMPS's 1-based atom ids are converted to 0-based rows here and nowhere else; ``/grains/id`` keeps them.
Every file is written to a temporary name in the target folder and renamed into place, so a crash or a kill
never leaves a half-written result and never destroys an existing one.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from .errors import FormatError, InputError
from .network import ContactNetwork, Support, minimum_image

__all__ = ["FORMAT", "VERSION", "NETWORK_VERSIONS", "network_version", "write_network", "read_network", "read_support", "read_solution",
           "read_group", "add_groups", "atomic_output", "check_output_path", "write_h5", "read_h5", "sweep_stale_temp",
           "DumpFrame", "read_dump", "build_network", "force_check", "gravity_vector", "read_ids",
           "read_lammps_dumps", "write_lammps_dumps"]

FORMAT = "nullstress.network"
#: network files: version 1 holds compressive contacts only (normal forces >= 0); version 2 has the same
#: groups and may hold tensile ones (normal forces < 0: cohesion, damping of separating pairs). A network is
#: written as version 2 only if it has a tensile contact, so files of compressive packs stay version 1.
NETWORK_VERSIONS = (1, 2)
#: result files (response, stress, compression)
VERSION = 1

_GRAIN_FIELDS = {"id": "ids", "position": "positions", "radius": "radii", "mass": "masses",
                 "body_force": "body_forces", "fixed": "fixed"}
_CONTACT_FIELDS = {"pair": "pairs", "normal": "normals", "branch": "branch_vectors", "overlap": "overlaps",
                   "normal_force": "normal_forces", "tangential_force": "tangential_forces"}
_WALL_FIELDS = {"grain": "wall_grains", "normal": "wall_normals", "normal_force": "wall_normal_forces",
                "tangential_force": "wall_tangential_forces", "label": "wall_labels"}


def _version():
    try:
        from importlib.metadata import version
        return version("nullstress")
    except Exception:  # pragma: no cover - running from a source tree
        return "0+unknown"


# ---------------------------------------------------------------------------------------------- paths
def check_output_path(path, overwrite=False, inputs=()) -> Path:
    """Refuse an output path before any work: its folder missing or not writable, a folder in its place, an
    existing file without ``overwrite``, or the same file as one of ``inputs`` (even with ``overwrite``)."""
    p = Path(path)
    if not p.parent.exists():
        raise InputError(f"output folder {p.parent} does not exist: create it first or choose another --out")
    if p.is_dir():
        raise InputError(f"{p} is a folder; expected a file name")
    for q in inputs or ():
        if q and _same_file(p, q):
            raise InputError(f"{p} is also an input ({q}): writing it would destroy the input; choose another "
                             f"output name")
    if p.exists() and not overwrite:
        raise InputError(f"{p} already exists: pass --overwrite to replace it, or choose another --out")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=p.parent)
    except OSError as exc:
        raise InputError(f"output folder {p.parent} is not writable ({exc.strerror}): choose another --out") from None
    os.close(fd)
    os.unlink(probe)
    return p


def _same_file(a, b):
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def _umask_mode():
    """File mode a newly created file gets under the current umask (0o666 & ~umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_output(path, overwrite=False, suffix=None):
    """Yield a temporary path beside ``path``; on success rename it into place, on failure delete it."""
    p = check_output_path(path, overwrite)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=suffix or ".part", dir=p.parent or ".")
    os.close(fd)
    try:
        yield Path(tmp)
        if p.exists() and not overwrite:  # appeared meanwhile
            raise InputError(f"{p} appeared while writing: pass --overwrite to replace it")
        os.chmod(tmp, _umask_mode())   # mkstemp makes 0600; a result follows the umask like any new file
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# ---------------------------------------------------------------------------------------------- temp folders
_TEMP_KINDS = ("pour", "rain", "relax", "iso", "compress")


def _referenced_paths():
    """Every path an accessible process has open, its working folder, and its command-line words."""
    refs = set()
    for pid in os.listdir("/proc") if os.path.isdir("/proc") else ():
        if not pid.isdigit():
            continue
        base = f"/proc/{pid}"
        with contextlib.suppress(OSError):
            refs.add(os.readlink(f"{base}/cwd"))
        with contextlib.suppress(OSError):
            for fd in os.listdir(f"{base}/fd"):
                with contextlib.suppress(OSError):
                    refs.add(os.readlink(f"{base}/fd/{fd}"))
        with contextlib.suppress(OSError):
            with open(f"{base}/cmdline", "rb") as fh:
                refs.update(w.decode(errors="replace") for w in fh.read().split(b"\0") if w)
    return refs


def sweep_stale_temp(min_age_s=120.0, root=None):
    """Remove ``nullstress-<kind>-*`` temporary folders that a killed run left behind; return their paths.

    A folder is stale when it belongs to this user, has not changed for ``min_age_s`` seconds, and no running
    process has a file open in it, works in it, or names it on its command line (so a concurrent run's folder
    is never touched). Called by the command line at every start.
    """
    root = Path(root or tempfile.gettempdir())
    try:
        cands = [p for k in _TEMP_KINDS for p in root.glob(f"nullstress-{k}-*")]
    except OSError:
        return []
    now = time.time()
    uid = os.getuid()
    old = []
    for p in cands:
        with contextlib.suppress(OSError):
            st = p.lstat()
            if p.is_dir() and not p.is_symlink() and st.st_uid == uid and now - st.st_mtime >= min_age_s:
                old.append(p)
    if not old:
        return []
    refs = _referenced_paths()
    removed = []
    for p in old:
        name = str(p)
        if any(r == name or r.startswith(name + os.sep) for r in refs):
            continue
        shutil.rmtree(p, ignore_errors=True)
        if not p.exists():
            removed.append(p)
    return removed


# ---------------------------------------------------------------------------------------------- attrs
def _attr_value(v):
    if isinstance(v, (str, bool, int, float, np.integer, np.floating, np.bool_)):
        return v
    if isinstance(v, np.ndarray) and v.dtype.kind in "biuf":
        return v
    if isinstance(v, Path):
        return str(v)
    return "json:" + json.dumps(v, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))


def _from_attr(v):
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str) and v.startswith("json:"):
        return json.loads(v[5:])
    if isinstance(v, np.generic):
        return v.item()
    return v


def _write_attrs(obj, attrs):
    for k, v in (attrs or {}).items():
        obj.attrs[str(k)] = _attr_value(v)


def _read_attrs(obj):
    return {k: _from_attr(v) for k, v in obj.attrs.items()}


def _write_tree(group, tree):
    """Write a nested dict: arrays become datasets, dicts become groups, key ``"attrs"`` becomes attributes."""
    for k, v in tree.items():
        if k == "attrs":
            _write_attrs(group, v)
        elif isinstance(v, dict):
            _write_tree(group.require_group(k), v)
        else:
            a = np.asarray(v)
            if a.dtype.kind == "U":
                a = a.astype(h5py.string_dtype())
            group.create_dataset(k, data=a)


def _read_tree(group):
    out = {"attrs": _read_attrs(group)}
    for k, v in group.items():
        if isinstance(v, h5py.Group):
            out[k] = _read_tree(v)
        else:
            a = v[()]
            if isinstance(a, bytes):
                a = a.decode()
            elif isinstance(a, np.ndarray) and a.dtype.kind == "O":
                a = np.array([s.decode() if isinstance(s, bytes) else s for s in a.ravel()]).reshape(a.shape)
            out[k] = a
    return out


# ---------------------------------------------------------------------------------------------- network
def _network_tree(net: ContactNetwork):
    g = {k: getattr(net, a) for k, a in _GRAIN_FIELDS.items()}
    c = {k: getattr(net, a) for k, a in _CONTACT_FIELDS.items()}
    w = {k: getattr(net, a) for k, a in _WALL_FIELDS.items()}
    w["attrs"] = {"names": json.dumps(list(net.wall_names))}
    return {"grains": g, "box": {"lo": net.box_lo, "hi": net.box_hi, "periodic": net.periodic},
            "contacts": c, "walls": w, "metadata": {"attrs": dict(net.metadata)}}


def support_tree(support: Support):
    return {"order": support.order, "kind": support.kind, "index": support.index,
            "attrs": {"rule": support.rule}}


def network_version(network: ContactNetwork) -> int:
    """2 if ``network`` has a tensile contact (grain or wall normal force < 0), else 1 (docs/format.md)."""
    tensile = bool(np.any(network.normal_forces < 0) or np.any(network.wall_normal_forces < 0))
    return 2 if tensile else 1


def write_network(path, network: ContactNetwork, *, support: Support | None = None, solution=None,
                  groups=None, overwrite=False, lammps_version=None):
    """Write ``network`` (and optionally ``/support``, ``/solution`` and other groups) atomically.

    ``solution`` and each value of ``groups`` is a nested dict of arrays (key ``"attrs"`` for attributes).
    """
    with atomic_output(path, overwrite, suffix=".h5.part") as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = network_version(network)
            f.attrs["dim"] = network.dim
            f.attrs["units"] = "lj"
            f.attrs["nullstress_version"] = _version()
            f.attrs["lammps_version"] = str(lammps_version or network.metadata.get("lammps_version", "none"))
            _write_tree(f, _network_tree(network))
            if support is not None:
                _write_tree(f.create_group("support"), support_tree(support))
            if solution is not None:
                _write_tree(f.create_group("solution"), solution)
            for name, tree in (groups or {}).items():
                _write_tree(f.create_group(name), tree)
    return Path(path)


def add_groups(src, dst, groups: dict, overwrite=False):
    """Copy ``src`` to ``dst`` atomically, replacing or adding top-level ``groups`` and keeping the rest."""
    _open_checked(src).close()
    with atomic_output(dst, overwrite=overwrite or Path(src).resolve() == Path(dst).resolve(),
                       suffix=".h5.part") as tmp:
        with h5py.File(src, "r") as fin, h5py.File(tmp, "w") as fout:
            for k, v in fin.attrs.items():
                fout.attrs[k] = v
            for k in fin:
                if k not in groups:
                    fin.copy(fin[k], fout, name=k)
            for name, tree in groups.items():
                if isinstance(tree, Support):
                    tree = support_tree(tree)
                _write_tree(fout.create_group(name), tree)
    return Path(dst)


def _open_checked(path):
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} does not exist; expected a nullstress network file (.h5)")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise FormatError(f"{p} is not an HDF5 file ({exc}); expected a nullstress network file "
                          f"written by 'nullstress pack' or 'nullstress import-lammps'") from None
    fmt = _from_attr(f.attrs.get("format", ""))
    if fmt != FORMAT:
        f.close()
        raise FormatError(f"{p}: attribute format={fmt!r}; expected {FORMAT!r} (is this a nullstress network file?)")
    ver = int(f.attrs.get("version", -1))
    if ver not in NETWORK_VERSIONS:
        f.close()
        raise FormatError(f"{p}: format version {ver}; this nullstress reads versions "
                          f"{', '.join(map(str, NETWORK_VERSIONS))}: upgrade nullstress to read it")
    return f


def _need(f, path, name, p):
    if name not in f:
        raise FormatError(f"{p}: missing dataset /{name}; see docs/format.md for the schema")
    return f[name][()]


def read_network(path) -> ContactNetwork:
    """Read and validate a network file. Errors name the field that is wrong."""
    p = Path(path)
    with _open_checked(p) as f:
        d = int(f.attrs["dim"])
        kw = {}
        for k, a in _GRAIN_FIELDS.items():
            if k == "fixed" and "grains/fixed" not in f:
                continue
            kw[a] = _need(f, p, f"grains/{k}", p)
        for k, a in _CONTACT_FIELDS.items():
            kw[a] = _need(f, p, f"contacts/{k}", p)
        for k, a in _WALL_FIELDS.items():
            kw[a] = _need(f, p, f"walls/{k}", p)
        names = json.loads(_from_attr(f["walls"].attrs.get("names", "[]")))
        box = {k: _need(f, p, f"box/{k}", p) for k in ("lo", "hi", "periodic")}
        meta = _read_attrs(f["metadata"]) if "metadata" in f else {}
    pos = kw.pop("positions")
    if pos.ndim != 2 or pos.shape[1] != d:
        raise FormatError(f"{p}: /grains/position has shape {pos.shape}; expected (N, {d}) for dim={d}")
    try:
        return ContactNetwork.from_arrays(pos, kw.pop("radii"), box_lo=box["lo"], box_hi=box["hi"],
                                          periodic=box["periodic"], wall_names=names, metadata=meta, **kw)
    except InputError as exc:
        raise FormatError(f"{p}: {exc}") from None


def read_support(path) -> Support | None:
    """The ``/support`` group as a :class:`Support`, or ``None`` if the file has none."""
    with _open_checked(path) as f:
        if "support" not in f:
            return None
        g = f["support"]
        return Support(g["order"][()], g["kind"][()], g["index"][()], str(_from_attr(g.attrs.get("rule", "sequential"))))


def read_group(path, name):
    """A top-level group as a nested dict (``"attrs"`` holds attributes), or ``None``."""
    with _open_checked(path) as f:
        return _read_tree(f[name]) if name in f else None


def read_solution(path):
    return read_group(path, "solution")


# ---------------------------------------------------------------------------------------------- result files
def write_h5(path, tree: dict, *, kind: str, overwrite=False):
    """Write a result file (response, stress fields, compression, ...) atomically.

    Root attrs carry ``format="nullstress.<kind>"``, ``version`` and ``nullstress_version``.
    """
    with atomic_output(path, overwrite, suffix=".h5.part") as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = f"nullstress.{kind}"
            f.attrs["version"] = VERSION
            f.attrs["units"] = "lj"
            f.attrs["nullstress_version"] = _version()
            _write_tree(f, tree)
    return Path(path)


def read_h5(path, kind=None) -> dict:
    """Read any nullstress HDF5 file as a nested dict; check ``format`` if ``kind`` is given."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} does not exist")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise FormatError(f"{p} is not an HDF5 file ({exc})") from None
    with f:
        fmt = _from_attr(f.attrs.get("format", ""))
        if kind is not None and fmt != f"nullstress.{kind}":
            raise FormatError(f"{p}: format={fmt!r}; expected 'nullstress.{kind}'")
        return _read_tree(f)


# ---------------------------------------------------------------------------------------------- LAMMPS dumps
# Reading the dumps of a LAMMPS run (``nullstress import-lammps``; ``docs/lammps.md`` lists the script lines
# that write them) in two steps: :func:`read_dump` reads the last frame of one text dump and checks it (every
# row complete, every number finite); :func:`build_network` turns the three frames into a network.

@dataclass(frozen=True)
class DumpFrame:
    """The last frame of a LAMMPS text dump (``dump custom`` per atom or ``dump local``).

    ``lo``, ``hi``, ``periodic`` are the three box axes as LAMMPS writes them; ``data`` has one row per atom or
    entry and one column per name in ``columns``.
    """
    path: Path
    step: int
    lo: np.ndarray
    hi: np.ndarray
    periodic: np.ndarray
    columns: tuple
    data: np.ndarray

    def has(self, *names):
        return all(n in self.columns for n in names)

    def col(self, name):
        return self.data[:, self.columns.index(name)]


def _dump_text(path, what):
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} does not exist; expected {what}")
    if p.is_dir():
        raise InputError(f"{p} is a folder; expected {what}")
    raw = p.read_bytes()
    if raw[:8] == b"\x89HDF\r\n\x1a\n":
        raise FormatError(f"{p} is an HDF5 file; expected {what} (a LAMMPS text dump, docs/lammps.md)")
    try:
        return raw.decode()
    except UnicodeDecodeError:
        raise FormatError(f"{p} is not a text file; expected {what} (a LAMMPS text dump; binary and "
                          f"compressed dumps are not read)") from None


def read_dump(path, what="a LAMMPS text dump") -> DumpFrame:
    """The last frame of a LAMMPS text dump, checked: a complete header, as many rows as its ``NUMBER OF``
    line says, each with one finite number per column. Errors name the line and the fix."""
    p = Path(path)
    lines = _dump_text(p, what).splitlines()
    starts = [k for k, ln in enumerate(lines) if ln.startswith("ITEM: TIMESTEP")]
    if not starts:
        raise FormatError(f"{p}: not a LAMMPS text dump (no 'ITEM: TIMESTEP' line); expected {what}")
    k = starts[-1]
    if len(lines) < k + 9:
        raise FormatError(f"{p}: the last frame (line {k + 1}) ends inside its header: the dump is truncated; "
                          f"let LAMMPS finish writing it, or drop the incomplete frame")
    try:
        step = int(lines[k + 1])
        n = int(lines[k + 3])
    except ValueError:
        raise FormatError(f"{p}: lines {k + 2} and {k + 4} must hold the timestep and the number of rows") from None
    bb = lines[k + 4].split()
    if bb[:3] != ["ITEM:", "BOX", "BOUNDS"]:
        raise FormatError(f"{p}: expected 'ITEM: BOX BOUNDS' at line {k + 5}; got {lines[k + 4]!r}")
    if "xy" in bb:
        raise FormatError(f"{p}: triclinic boxes are not supported; use an orthogonal box")
    try:
        b = np.array([[float(v) for v in lines[k + 5 + a].split()[:2]] for a in range(3)])
    except ValueError:
        b = np.zeros((0, 2))
    if b.shape != (3, 2):
        raise FormatError(f"{p}: lines {k + 6}-{k + 8} must hold the box bounds 'lo hi' of x, y and z")
    item = lines[k + 8].split()
    if item[:2] not in (["ITEM:", "ATOMS"], ["ITEM:", "ENTRIES"]):
        raise FormatError(f"{p}: expected 'ITEM: ATOMS ...' or 'ITEM: ENTRIES ...' at line {k + 9}")
    cols = tuple(item[2:])
    rows = lines[k + 9:k + 9 + n]
    if len(rows) < n:
        raise FormatError(f"{p}: the last frame has {len(rows)} rows but its header says {n} "
                          f"(NUMBER OF ATOMS/ENTRIES): the dump is truncated; let LAMMPS finish writing it")
    split = [r.split() for r in rows]
    for q, r in enumerate(split):
        if len(r) != len(cols):
            raise FormatError(f"{p}: line {k + 10 + q} has {len(r)} values but the header names {len(cols)} "
                              f"columns ({' '.join(cols)}): the row is cut short or the file was edited")
    try:
        data = np.array(split, float).reshape(n, len(cols))
    except ValueError:
        bad = next(q for q, r in enumerate(split) if not all(_is_float(v) for v in r))
        raise FormatError(f"{p}: line {k + 10 + bad} holds a value that is not a number: {rows[bad]!r}") from None
    finite = np.isfinite(data)
    if not finite.all():
        q, c = np.argwhere(~finite)[0]
        raise FormatError(f"{p}: line {k + 10 + q}, column {cols[c]} is {data[q, c]}: LAMMPS wrote a "
                          f"non-finite number (an unstable run?); expected finite values everywhere")
    periodic = np.array([f == "pp" for f in bb[3:6]] + [False] * (3 - len(bb[3:6])), bool)
    return DumpFrame(p, step, b[:, 0].copy(), b[:, 1].copy(), periodic, cols, data)


def _is_float(v):
    try:
        float(v)
        return True
    except ValueError:
        return False


def gravity_vector(gravity, dim) -> np.ndarray:
    """The acceleration of gravity as a ``(dim,)`` vector: a number ``g >= 0`` means ``-g`` along the last
    axis (the vertical); a sequence is the vector itself, ``(gx, gy[, gz])`` in the box axes (in 2D a third
    component must be 0), as ``fix gravity G vector X Y Z`` gives ``G (X, Y, Z) / |(X, Y, Z)|``."""
    d = int(dim)
    g = np.atleast_1d(np.asarray(gravity, float)).ravel() if not isinstance(gravity, str) else None
    if g is None or g.size == 0 or not np.all(np.isfinite(g)):
        raise InputError(f"gravity {gravity!r}: expected a finite number G >= 0 (body force -m G along the "
                         f"vertical) or a vector gx,gy[,gz], e.g. --gravity 1 or --gravity 0.438,0,-0.899")
    if g.size == 1:
        if g[0] < 0:
            raise InputError(f"gravity {g[0]:g}: a number is the magnitude g >= 0 (pointing down the last "
                             f"axis); give a vector gx,gy[,gz] for any other direction")
        v = np.zeros(d)
        v[-1] = -g[0]
        return v
    if g.size == d:
        return g.copy()
    if g.size == 3 and d == 2:
        if g[2] != 0:
            raise InputError(f"gravity {tuple(g)}: a 2D run has no z component; expected gx,gy (or gx,gy,0)")
        return g[:2].copy()
    raise InputError(f"gravity {tuple(g)}: expected 1 or {d} components for a {d}D run")


def read_ids(path) -> np.ndarray:
    """LAMMPS atom ids from a text file (whitespace- or comma-separated integers, ``#`` comments)."""
    text = _dump_text(path, "a text file of LAMMPS atom ids")
    words = [w for ln in text.splitlines() for w in ln.split("#")[0].replace(",", " ").split()]
    try:
        ids = np.array([int(w) for w in words], np.int64)
    except ValueError:
        raise InputError(f"{path}: expected LAMMPS atom ids (integers separated by spaces, commas or "
                         f"newlines)") from None
    if not len(ids):
        raise InputError(f"{path}: holds no atom id; expected the LAMMPS ids of the frozen grains")
    return ids


def _rows_of(ids, wanted, src, atoms):
    """Rows of ``wanted`` LAMMPS ids in the sorted ``ids``; error naming an id that is absent."""
    w = np.asarray(wanted, np.int64)
    r = np.searchsorted(ids, w)
    r = np.minimum(r, max(len(ids) - 1, 0))
    bad = (ids[r] != w) if len(ids) else np.ones(len(w), bool)
    if bad.any():
        raise FormatError(f"{src}: names atom id {int(w[bad][0])} ({int(bad.sum())} ids in all) that is not in "
                          f"{atoms}: the dumps must come from the same run and timestep")
    return r


def build_network(atoms: DumpFrame, contacts: DumpFrame | None = None, walls: DumpFrame | None = None, *,
                  gravity=1.0, dim=None, fixed_types=(), fixed_ids=(), metadata=None) -> ContactNetwork:
    """A :class:`ContactNetwork` from the last frames of LAMMPS dumps (:func:`read_dump`).

    Every interacting pair of the contact dump is kept: compressive (``normal_force > 0``), tensile
    (``< 0``: cohesion, or the damping of a separating pair) and pairs beyond touching distance whose force is
    nonzero (cohesive necks); a row is dropped only if its force is zero and the grains do not overlap (a
    neighbour-list pair that does not interact). Sign conventions of ``docs/format.md``: the force of
    contact ``c`` on grain ``i`` is ``-f_c n_c + t_c``. See :func:`read_lammps_dumps` for the columns.
    """
    cols = atoms.columns
    need = [c for c in ("id", "x", "y", "z", "radius") if c not in cols]
    if need:
        raise FormatError(f"{atoms.path}: the dump lacks column(s) {', '.join(need)}; write it with "
                          f"`write_dump all custom FILE id type x y z radius mass fx fy fz` (docs/lammps.md)")
    ids = atoms.col("id").astype(np.int64)
    order = np.argsort(ids, kind="stable")  # rows sorted by LAMMPS id
    a = atoms.data[order]
    ids = ids[order]
    if len(ids) == 0:
        raise FormatError(f"{atoms.path}: the last frame has no atoms")
    if np.any(np.diff(ids) == 0):
        dup = int(ids[1:][np.diff(ids) == 0][0])
        raise FormatError(f"{atoms.path}: atom id {dup} appears twice in the last frame; expected one row per atom")
    x3 = a[:, [cols.index(c) for c in ("x", "y", "z")]]
    radius = a[:, cols.index("radius")]
    if np.any(radius <= 0):
        raise FormatError(f"{atoms.path}: atom {int(ids[radius <= 0][0])} has radius "
                          f"{radius[radius <= 0][0]:g}; expected radii > 0 (atom_style sphere)")
    if dim is None:
        dim = 2 if np.all(x3[:, 2] == 0) else 3
    if dim not in (2, 3):
        raise InputError(f"dim={dim}: expected 2 or 3")
    d = int(dim)
    if d == 2 and np.any(x3[:, 2] != 0):
        raise InputError(f"{atoms.path}: --dim 2 but some z coordinates are nonzero (up to "
                         f"{np.abs(x3[:, 2]).max():g}); drop --dim or pass --dim 3")
    x = x3[:, :d]
    if "mass" in cols:
        mass = a[:, cols.index("mass")]
        if np.any(mass <= 0):
            raise FormatError(f"{atoms.path}: atom {int(ids[mass <= 0][0])} has mass <= 0; expected masses > 0")
    else:
        mass = np.pi * radius**2 if d == 2 else 4 / 3 * np.pi * radius**3
    gvec = gravity_vector(gravity, d)
    body = mass[:, None] * gvec[None, :]
    box_lo, box_hi, per = atoms.lo[:d], atoms.hi[:d], atoms.periodic[:d]
    L = box_hi - box_lo
    fixed = np.zeros(len(ids), bool)
    ftypes = [int(t) for t in (fixed_types or ())]
    if ftypes:
        if "type" not in cols:
            raise FormatError(f"{atoms.path}: --fixed-type needs a 'type' column in the atom dump "
                              f"(write_dump all custom FILE id type x y z ...)")
        ty = a[:, cols.index("type")].astype(np.int64)
        for t in ftypes:
            if not np.any(ty == t):
                raise InputError(f"--fixed-type {t}: no atom of type {t} in {atoms.path} (types present: "
                                 f"{', '.join(str(v) for v in np.unique(ty))})")
            fixed |= ty == t
    if fixed_ids is not None and len(fixed_ids):
        fixed[_rows_of(ids, fixed_ids, "--fixed-ids", atoms.path)] = True
    if fixed.all():
        raise InputError("every grain is marked fixed (--fixed-type/--fixed-ids): nothing is left to balance")
    kw = {}
    for other in (contacts, walls):
        if other is not None and other.step != atoms.step:
            raise FormatError(f"{other.path}: last frame is step {other.step} but {atoms.path} ends at step "
                              f"{atoms.step}; write all dumps at the same timestep (docs/lammps.md)")
    if contacts is not None:
        c = contacts.data
        ccols = contacts.columns
        if ccols and ccols[0] == "index":
            c = c[:, 1:]
        if c.shape[1] not in (5, 8, 11):
            raise FormatError(f"{contacts.path}: expected 5, 8 or 11 columns (patom1 patom2 fx fy fz [p1 p2 p3] "
                              f"[p10 p11 p12]); got {c.shape[1]} (see docs/lammps.md)")
        ii = _rows_of(ids, c[:, 0], contacts.path, atoms.path)
        jj = _rows_of(ids, c[:, 1], contacts.path, atoms.path)
        if np.any(ii == jj):
            raise FormatError(f"{contacts.path}: a row pairs atom {int(c[ii == jj][0, 0])} with itself")
        Fn = c[:, 2:5][:, :d]
        Ft = c[:, 5:8][:, :d] if c.shape[1] >= 8 else np.zeros((len(c), d))
        geo = x[jj] - x[ii]
        geo = minimum_image(geo, L, per)
        branch = geo
        if c.shape[1] == 11:
            # p10..p12 = x_i - x_j; pair/local writes zeros for a listed pair that does not interact
            branch = np.where(np.any(c[:, 8:11] != 0, axis=1)[:, None], -c[:, 8:11][:, :d], geo)
        r = np.linalg.norm(branch, axis=1)
        if np.any(r == 0):
            raise FormatError(f"{contacts.path}: atoms {int(c[r == 0][0, 0])} and {int(c[r == 0][0, 1])} share a "
                              f"centre; expected distinct positions")
        n = branch / r[:, None]
        fn = -np.einsum("ij,ij->i", Fn, n)  # normal force on i is -f n (docs/format.md), signed
        ov = radius[ii] + radius[jj] - r
        interacting = (ov > 0) | np.any(Fn != 0, axis=1) | np.any(Ft != 0, axis=1)
        # canonical order (i < j, sorted by i then j), as nullstress.engine extracts them
        sw = ii > jj
        ii, jj = np.where(sw, jj, ii), np.where(sw, ii, jj)
        s_ = np.where(sw, -1.0, 1.0)[:, None]
        branch, n, Ft = branch * s_, n * s_, Ft * s_
        keep = np.nonzero(interacting)[0]
        keep = keep[np.lexsort((jj[keep], ii[keep]))]
        pr = np.stack([ii, jj], 1)[keep]
        if len(pr) > 1 and np.any(np.all(np.diff(pr, axis=0) == 0, axis=1)):
            raise FormatError(f"{contacts.path}: a pair of atoms appears twice; with several MPI ranks set "
                              f"`newton on` (the default) so that each pair is listed once")
        kw.update(pairs=pr, branch_vectors=branch[keep], normals=n[keep], overlaps=ov[keep],
                  normal_forces=fn[keep], tangential_forces=Ft[keep])
    else:
        kw["pairs"] = _geometric_pairs(x, radius, box_lo, per, L)
    if walls is not None:
        kw.update(_wall_contacts(walls, ids, x, d, atoms.path))
    md = {"protocol": "import-lammps", "dim": d, "grains": int(len(ids)), "gravity": float(np.linalg.norm(gvec)),
          "gravity_vector": [float(v) for v in gvec], "lammps_step": int(atoms.step),
          "source_atoms": str(atoms.path), "source_contacts": str(contacts.path if contacts else ""),
          "source_walls": str(walls.path if walls else ""), "fixed_grains": int(fixed.sum())}
    md.update(metadata or {})
    return ContactNetwork.from_arrays(x, radius, masses=mass, ids=ids, body_forces=body, fixed=fixed,
                                      box_lo=box_lo, box_hi=box_hi, periodic=per, metadata=md, **kw)


def _geometric_pairs(x, radius, box_lo, per, L):
    """Pairs with overlap > 0 (minimum image on periodic axes), sorted."""
    from scipy.spatial import cKDTree
    # candidate pairs within the largest contact distance (periodic axes wrapped into the box)
    xs = x - box_lo
    xs = np.where(per, np.mod(xs, np.where(per, L, 1.0)), xs)
    if per.any():
        # non-periodic axes get a box far larger than the data so they never wrap
        span = np.where(per, L, 4.0 * (np.ptp(xs, axis=0) + L + 1.0))
        xs = np.where(per, xs, xs - xs.min(axis=0))
        tree = cKDTree(xs, boxsize=span)
    else:
        tree = cKDTree(xs)
    pr = tree.query_pairs(2 * radius.max(), output_type="ndarray")
    b = x[pr[:, 1]] - x[pr[:, 0]]
    b = minimum_image(b, L, per)
    ov = radius[pr[:, 0]] + radius[pr[:, 1]] - np.linalg.norm(b, axis=1)
    pr = np.sort(pr[ov > 0], axis=1)
    return pr[np.lexsort((pr[:, 1], pr[:, 0]))]


def _wall_contacts(walls: DumpFrame, ids, x, d, atoms_path):
    wcols = walls.columns
    if "id" not in wcols:
        raise FormatError(f"{walls.path}: needs an id column (docs/lammps.md)")
    w = walls.data
    wid = w[:, wcols.index("id")].astype(np.int64)
    rows_all = _rows_of(ids, wid, walls.path, atoms_path)
    if len(np.unique(wid)) != len(ids):
        missing = np.setdiff1d(ids, wid)
        raise FormatError(f"{walls.path}: has rows for {len(np.unique(wid))} of the {len(ids)} atoms of "
                          f"{atoms_path} (atom {int(missing[0]) if len(missing) else int(wid[0])} "
                          f"{'missing' if len(missing) else 'twice'}); write it with `write_dump all custom ...`")
    names = [cc[2:-3] for cc in wcols if cc.startswith("f_") and cc.endswith("[1]")]
    if not names:
        raise FormatError(f"{walls.path}: no f_NAME[1] .. f_NAME[7] columns of a `fix NAME all wall/gran ... "
                          f"contacts`; see docs/lammps.md")
    wg, wl, wn, wf, wt = [], [], [], [], []
    for label, name in enumerate(names):
        try:
            k = [wcols.index(f"f_{name}[{q}]") for q in range(1, 8)]
        except ValueError:
            raise FormatError(f"{walls.path}: fix {name} needs columns f_{name}[1] .. f_{name}[7]") from None
        a = w[:, k]
        t = a[:, 0] > 0
        rows = rows_all[t]
        F = a[t, 1:4][:, :d]
        v = a[t, 4:7][:, :d] - x[rows]
        dist = np.linalg.norm(v, axis=1)
        if np.any(dist == 0):
            raise FormatError(f"{walls.path}: atom {int(wid[t][dist == 0][0])} touches wall {name} at its "
                              f"centre; expected the contact point on the wall (f_{name}[5..7])")
        nv = v / dist[:, None]
        f = -np.einsum("ij,ij->i", F, nv)   # signed: < 0 is a tensile (cohesive) wall contact
        wg.append(rows); wl.append(np.full(len(rows), label)); wn.append(nv)
        wf.append(f); wt.append(F + f[:, None] * nv)
    return dict(wall_grains=np.concatenate(wg), wall_labels=np.concatenate(wl), wall_normals=np.concatenate(wn),
                wall_normal_forces=np.concatenate(wf), wall_tangential_forces=np.concatenate(wt),
                wall_names=tuple(names))


def force_check(network: ContactNetwork, atoms: DumpFrame) -> dict | None:
    """Compare the network's net force on every free grain (contacts + walls + body force) with LAMMPS's own
    per-atom force ``fx fy fz`` of the atom dump; ``None`` if the dump has no such columns.

    Returns ``max_mismatch_mg`` (the worst ``|F_network - F_lammps|`` in mean grain weights), the atom id where
    it occurs, the median, and ``lammps_max_force_mg`` (LAMMPS's own largest net force, for scale). What the
    network does not carry shows up here: torques (rolling and twisting resistance) do not, but any force
    outside pair, wall/gran and gravity does (``fix addforce``, a second pair style, a drag).
    """
    if not atoms.has("fx", "fy", "fz"):
        return None
    ids = atoms.col("id").astype(np.int64)
    rows = _rows_of(network.ids, ids, atoms.path, atoms.path)
    F_l = np.zeros((network.n_grains, network.dim))
    F_l[rows] = np.stack([atoms.col(c) for c in ("fx", "fy", "fz")], axis=1)[:, :network.dim]
    free = ~network.fixed
    mis = np.linalg.norm(network.net_forces() - F_l, axis=1)[free] / network.mean_weight
    own = np.linalg.norm(F_l, axis=1)[free] / network.mean_weight
    k = int(np.argmax(mis))
    return {"max_mismatch_mg": float(mis[k]), "median_mismatch_mg": float(np.median(mis)),
            "worst_atom_id": int(network.ids[free][k]), "lammps_max_force_mg": float(own.max())}


def read_lammps_dumps(atoms, contacts=None, walls=None, *, gravity=1.0, dim=None, metadata=None, fixed_types=(),
                      fixed_ids=()):
    """A :class:`ContactNetwork` from the last frame of LAMMPS dumps (:func:`read_dump` + :func:`build_network`).

    Parameters
    ----------
    atoms : path
        Per-atom ``custom`` dump with ``id``, ``x y z`` and ``radius`` (and ``mass``, else unit density;
        ``type`` for ``fixed_types``; ``fx fy fz`` for :func:`force_check`).
    contacts : path or None
        ``dump local`` with columns, in this order: ``patom1 patom2`` (compute property/local), then
        compute pair/local ``fx fy fz`` (normal force on patom1), optionally ``p1 p2 p3`` (tangential force on
        patom1) and ``p10 p11 p12`` (``x_i - x_j``). An optional leading ``index`` column is ignored.
        ``None``: contacts found geometrically (overlap > 0), with zero forces.
    walls : path or None
        Per-atom dump ``id f_NAME[1] ... f_NAME[7]`` for each ``fix NAME ... wall/gran ... contacts`` (touching
        flag, force on the grain, contact point on the wall); ``NAME`` becomes the wall label name.
    gravity : float or sequence
        ``g`` (body force ``-m g`` along the vertical, the last axis) or the acceleration vector
        (:func:`gravity_vector`).
    dim : 2, 3 or None
        ``None``: 2 if every z coordinate is 0, else 3.
    fixed_types, fixed_ids : sequences of int
        LAMMPS atom types and ids of frozen grains (``fix freeze``, a base layer): boundary, not balanced.

    Returns
    -------
    ContactNetwork
        Every interacting pair (normal forces signed, < 0 tensile); ``docs/format.md`` sign conventions.
    """
    a = read_dump(atoms, "a LAMMPS per-atom custom dump (id x y z radius ...)")
    c = None if contacts is None else read_dump(contacts, "a LAMMPS local dump of contacts")
    w = None if walls is None else read_dump(walls, "a LAMMPS per-atom dump of wall/gran contacts")
    return build_network(a, c, w, gravity=gravity, dim=dim, fixed_types=fixed_types, fixed_ids=fixed_ids,
                         metadata=metadata)


def write_lammps_dumps(prefix, network: ContactNetwork, *, timestep=0, overwrite=False):
    """Write ``network`` as the three LAMMPS dumps :func:`read_lammps_dumps` reads (and OVITO opens).

    ``PREFIX.atoms.dump`` (custom: id type x y z radius mass fx fy fz; ``fx fy fz`` the net force on the grain,
    as LAMMPS writes it, so that :func:`force_check` holds exactly; type 2 for fixed grains, 1 for the others,
    so that ``--fixed-type 2`` marks them again),
    ``PREFIX.contacts.dump`` (local: patom1 patom2, normal force on patom1 ``-f n``, tangential force on
    patom1 ``t``, ``x_i - x_j``) and ``PREFIX.walls.dump`` (per atom, 7 columns per wall: touching, force on
    the grain, contact point ``x + r n_w``). Columns as LAMMPS writes them for ``nullstress pack --dump``;
    numbers with 17 significant digits, so a round trip is exact to the last bit of the doubles.
    Each file is written atomically. Returns the three paths.
    """
    net = network
    d = net.dim
    lo = np.zeros(3)
    hi = np.zeros(3)
    lo[:d], hi[:d] = net.box_lo, net.box_hi
    if d == 2:
        lo[2], hi[2] = -0.5, 0.5
    per = list(net.periodic) + ([True] if d == 2 else [])
    flags = " ".join("pp" if p else "ff" for p in per)
    bounds = "".join(f"{lo[k]:.17g} {hi[k]:.17g}\n" for k in range(3))

    def head(kind, n):
        what = "ATOMS" if kind == "atoms" else "ENTRIES"
        count = "NUMBER OF ATOMS" if kind == "atoms" else "NUMBER OF ENTRIES"
        return f"ITEM: TIMESTEP\n{int(timestep)}\nITEM: {count}\n{n}\nITEM: BOX BOUNDS {flags}\n{bounds}ITEM: {what} "

    def pad(a):
        out = np.zeros((len(a), 3))
        out[:, :d] = a
        return out

    def write(path, text):
        with atomic_output(path, overwrite, suffix=".dump.part") as tmp:
            Path(tmp).write_text(text)
        return Path(path)

    M = net.n_grains
    x3 = pad(net.positions)
    atoms = np.column_stack([net.ids, np.where(net.fixed, 2, 1), x3, net.radii, net.masses, pad(net.net_forces())])
    fmt_a = ["%d", "%d"] + ["%.17g"] * 8
    Fn = pad(-net.normal_forces[:, None] * net.normals)  # normal force on i (docs/conventions.md)
    cont = np.column_stack([net.ids[net.pairs[:, 0]], net.ids[net.pairs[:, 1]], Fn, pad(net.tangential_forces),
                            pad(-net.branch_vectors)]) if net.n_contacts else np.zeros((0, 11))
    fmt_c = ["%d", "%d"] + ["%.17g"] * 9
    names = list(net.wall_names) or []
    wall = np.zeros((M, 1 + 7 * len(names)))
    wall[:, 0] = net.ids
    for label, name in enumerate(names):
        sel = net.wall_labels == label
        rows = net.wall_grains[sel]
        if len(np.unique(rows)) != len(rows):
            raise InputError(f"wall {name!r}: a grain has two contacts with it; a fix wall/gran array holds one")
        F = -net.wall_normal_forces[sel, None] * net.wall_normals[sel] + net.wall_tangential_forces[sel]
        c = 1 + 7 * label
        wall[rows, c] = 1.0
        wall[rows, c + 1:c + 4] = pad(F)
        wall[rows, c + 4:c + 7] = x3[rows] + pad(net.radii[rows, None] * net.wall_normals[sel])
    wcols = " ".join(["id"] + [f"f_{n}[{q}]" for n in names for q in range(1, 8)])
    fmt_w = ["%d"] + ["%.17g"] * (7 * len(names))

    def rows_text(a, fmt):
        return "".join(" ".join(f % v for f, v in zip(fmt, r)) + "\n" for r in a)

    pa = write(f"{prefix}.atoms.dump",
               head("atoms", M) + "id type x y z radius mass fx fy fz\n" + rows_text(atoms, fmt_a))
    pc = write(f"{prefix}.contacts.dump", head("local", len(cont)) +
               "c_cprop[1] c_cprop[2] " + " ".join(f"c_cpl[{q}]" for q in range(1, 10)) + "\n" + rows_text(cont, fmt_c))
    pw = write(f"{prefix}.walls.dump", head("atoms", M) + wcols + "\n" + rows_text(wall, fmt_w))
    return pa, pc, pw
