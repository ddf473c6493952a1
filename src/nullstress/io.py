"""Files: the versioned HDF5 network format (``docs/format.md``) and atomic writes.

LAMMPS's 1-based atom ids are converted to 0-based rows here and nowhere else; ``/grains/id`` keeps them.
Every file is written to a temporary name in the target folder and renamed into place, so a crash or a kill
never leaves a half-written result and never destroys an existing one.
"""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import h5py
import numpy as np

from .errors import FormatError, InputError
from .network import ContactNetwork, Support

__all__ = ["FORMAT", "VERSION", "write_network", "read_network", "read_support", "read_solution",
           "read_group", "add_groups", "atomic_output", "check_output_path", "write_h5", "read_h5"]

FORMAT = "nullstress.network"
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
def check_output_path(path, overwrite=False) -> Path:
    """Refuse an output path whose folder is missing, or that exists without ``overwrite``."""
    p = Path(path)
    if not p.parent.exists():
        raise InputError(f"output folder {p.parent} does not exist: create it first or choose another --out")
    if p.exists() and not overwrite:
        raise InputError(f"{p} already exists: pass --overwrite to replace it, or choose another --out")
    if p.is_dir():
        raise InputError(f"{p} is a folder; expected a file name")
    return p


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
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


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


def write_network(path, network: ContactNetwork, *, support: Support | None = None, solution=None,
                  groups=None, overwrite=False, lammps_version=None):
    """Write ``network`` (and optionally ``/support``, ``/solution`` and other groups) atomically.

    ``solution`` and each value of ``groups`` is a nested dict of arrays (key ``"attrs"`` for attributes).
    """
    with atomic_output(path, overwrite, suffix=".h5.part") as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = VERSION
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
    if ver != VERSION:
        f.close()
        raise FormatError(f"{p}: format version {ver}; this nullstress reads version {VERSION}")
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
