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
from .network import ContactNetwork, Support, minimum_image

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


# ---------------------------------------------------------------------------------------------- LAMMPS dumps
# Reading the dumps of a LAMMPS run (``nullstress import-lammps``; ``docs/lammps.md`` lists the script lines
# that write them). Per-atom dumps are read with MDAnalysis; local dumps (one row per contact) with numpy.

def _last_frame_header(path):
    """``(timestep, box_lo (3,), box_hi (3,), periodic (3,), item_line, first_data_line, n_rows)`` of the
    last frame of a LAMMPS text dump."""
    lines = Path(path).read_text().splitlines()
    starts = [k for k, ln in enumerate(lines) if ln.startswith("ITEM: TIMESTEP")]
    if not starts:
        raise FormatError(f"{path}: not a LAMMPS text dump (no 'ITEM: TIMESTEP' line)")
    k = starts[-1]
    step = int(lines[k + 1])
    n = int(lines[k + 3])
    bb = lines[k + 4].split()
    if bb[:3] != ["ITEM:", "BOX", "BOUNDS"]:
        raise FormatError(f"{path}: expected 'ITEM: BOX BOUNDS' at line {k + 5}; got {lines[k + 4]!r}")
    if "xy" in bb:
        raise FormatError(f"{path}: triclinic boxes are not supported; use an orthogonal box")
    flags = bb[3:6]
    lo = np.array([float(lines[k + 5 + a].split()[0]) for a in range(3)])
    hi = np.array([float(lines[k + 5 + a].split()[1]) for a in range(3)])
    periodic = np.array([f == "pp" for f in flags], bool)
    return step, lo, hi, periodic, lines[k + 8], lines, k + 9, n


def _table(path, names_expected=None):
    step, lo, hi, per, item, lines, first, n = _last_frame_header(path)
    cols = item.split()[2:]
    data = np.loadtxt(lines[first:first + n], ndmin=2) if n else np.zeros((0, len(cols)))
    if data.shape[1] != len(cols):
        raise FormatError(f"{path}: the header names {len(cols)} columns but rows have {data.shape[1]}")
    return step, lo, hi, per, cols, data


def read_lammps_dumps(atoms, contacts=None, walls=None, *, gravity=1.0, dim=None, metadata=None):
    """A :class:`ContactNetwork` from the last frame of LAMMPS dumps.

    Parameters
    ----------
    atoms : path
        Per-atom ``custom`` dump with ``id``, ``x y z`` and ``radius`` (and ``mass``, else unit density),
        read with MDAnalysis (``additional_columns`` keep ``x y z`` in double precision).
    contacts : path or None
        ``dump local`` with columns, in this order: ``patom1 patom2`` (compute property/local), then
        compute pair/local ``fx fy fz`` (normal force on patom1), optionally ``p1 p2 p3`` (tangential force on
        patom1) and ``p10 p11 p12`` (``x_i - x_j``). An optional leading ``index`` column is ignored.
        ``None``: contacts found geometrically (overlap > 0), with zero forces.
    walls : path or None
        Per-atom dump ``id f_NAME[1] ... f_NAME[7]`` for each ``fix NAME ... wall/gran ... contacts`` (touching
        flag, force on the grain, contact point on the wall); ``NAME`` becomes the wall label name.
    gravity : float
        Body force ``-m g`` along the vertical (last axis).
    dim : 2, 3 or None
        ``None``: 2 if every z coordinate is 0, else 3.

    Returns
    -------
    ContactNetwork
        Only touching, force-bearing contacts (when forces are given); sign conventions of docs/conventions.md.
    """
    import warnings
    try:
        import MDAnalysis as mda
    except ImportError:  # pragma: no cover
        raise InputError("reading LAMMPS dumps needs MDAnalysis: pip install MDAnalysis") from None
    atoms = Path(atoms)
    if not atoms.exists():
        raise InputError(f"{atoms} does not exist; expected a LAMMPS per-atom custom dump")
    step, lo, hi, periodic, item, _, _, _ = _last_frame_header(atoms)
    cols = item.split()[2:]
    need = [c for c in ("id", "x", "y", "z", "radius") if c not in cols]
    if need:
        raise FormatError(f"{atoms}: the dump lacks column(s) {', '.join(need)}; write it with "
                          f"`dump ID all custom N FILE id type x y z radius mass` (docs/lammps.md)")
    extra = ["x", "y", "z", "radius"] + (["mass"] if "mass" in cols else [])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(str(atoms), format="LAMMPSDUMP", additional_columns=extra)
        ts = u.trajectory[-1]
        ids = np.asarray(u.atoms.ids, np.int64)
        x3 = np.stack([np.asarray(ts.data[c], float) for c in ("x", "y", "z")], axis=1)
        radius = np.asarray(ts.data["radius"], float)
        mass = np.asarray(ts.data["mass"], float) if "mass" in extra else None
    order = np.argsort(ids, kind="stable")  # rows sorted by LAMMPS id
    ids, x3, radius = ids[order], x3[order], radius[order]
    mass = None if mass is None else mass[order]
    if dim is None:
        dim = 2 if np.all(x3[:, 2] == 0) else 3
    d = int(dim)
    if d not in (2, 3):
        raise InputError(f"dim={dim}: expected 2 or 3")
    x = x3[:, :d]
    if mass is None:
        mass = np.pi * radius**2 if d == 2 else 4 / 3 * np.pi * radius**3
    body = np.zeros((len(ids), d))
    body[:, -1] = -mass * float(gravity)
    box_lo, box_hi, per = lo[:d], hi[:d], periodic[:d]
    L = box_hi - box_lo
    kw = {}
    if contacts is not None:
        cstep, _, _, _, ccols, c = _table(contacts)
        if cstep != step:
            raise FormatError(f"{contacts}: last frame is step {cstep} but {atoms} ends at step {step}")
        if ccols and ccols[0] == "index":
            c = c[:, 1:]
        if c.shape[1] not in (5, 8, 11):
            raise FormatError(f"{contacts}: expected 5, 8 or 11 columns (patom1 patom2 fx fy fz [p1 p2 p3] "
                              f"[p10 p11 p12]); got {c.shape[1]} (see docs/lammps.md)")
        ii = np.searchsorted(ids, c[:, 0].astype(np.int64))
        jj = np.searchsorted(ids, c[:, 1].astype(np.int64))
        if len(c) and (ii.max() >= len(ids) or np.any(ids[ii] != c[:, 0]) or np.any(ids[jj] != c[:, 1])):
            raise FormatError(f"{contacts}: names atom ids absent from {atoms}")
        Fn = c[:, 2:5][:, :d]
        Ft = c[:, 5:8][:, :d] if c.shape[1] >= 8 else np.zeros((len(c), d))
        if c.shape[1] == 11:
            branch = -c[:, 8:11][:, :d]  # p10..p12 = x_i - x_j
        else:
            branch = x[jj] - x[ii]
            branch = minimum_image(branch, L, per)
        r = np.linalg.norm(branch, axis=1)
        ok = r > 0
        n = np.zeros_like(branch)
        n[ok] = branch[ok] / r[ok, None]
        fn = -np.einsum("ij,ij->i", Fn, n)  # normal force on i is -f n (docs/conventions.md)
        ov = radius[ii] + radius[jj] - r
        keep = ok & (ov > 0) & (fn > 0)
        # canonical order (i < j, sorted by i then j), as nullstress.engine extracts them
        sw = ii > jj
        ii, jj = np.where(sw, jj, ii), np.where(sw, ii, jj)
        s_ = np.where(sw, -1.0, 1.0)[:, None]
        branch, n, Ft = branch * s_, n * s_, Ft * s_
        keep = np.nonzero(keep)[0]
        keep = keep[np.lexsort((jj[keep], ii[keep]))]
        kw.update(pairs=np.stack([ii, jj], 1)[keep], branch_vectors=branch[keep], normals=n[keep],
                  overlaps=ov[keep], normal_forces=fn[keep], tangential_forces=Ft[keep])
    else:
        from scipy.spatial import cKDTree
        if len(ids):
            # candidate pairs within the largest contact distance (periodic axes wrapped into the box), then
            # overlap > 0 with minimum-image branch vectors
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
            pr = pr[ov > 0]
            pr = np.sort(pr, axis=1)
            kw["pairs"] = pr[np.lexsort((pr[:, 1], pr[:, 0]))]
    if walls is not None:
        wstep, _, _, _, wcols, w = _table(walls)
        if wstep != step:
            raise FormatError(f"{walls}: last frame is step {wstep} but {atoms} ends at step {step}")
        if "id" not in wcols:
            raise FormatError(f"{walls}: needs an id column (docs/lammps.md)")
        wid = w[:, wcols.index("id")].astype(np.int64)
        rows_all = np.searchsorted(ids, wid)
        names = []
        for ccol in wcols:
            if ccol.startswith("f_") and ccol.endswith("[1]"):
                names.append(ccol[2:-3])
        wg, wl, wn, wf, wt = [], [], [], [], []
        for label, name in enumerate(names):
            try:
                k = [wcols.index(f"f_{name}[{q}]") for q in range(1, 8)]
            except ValueError:
                raise FormatError(f"{walls}: fix {name} needs columns f_{name}[1] .. f_{name}[7]") from None
            a = w[:, k]
            t = a[:, 0] > 0
            rows = rows_all[t]
            F = a[t, 1:4][:, :d]
            v = a[t, 4:7][:, :d] - x[rows]
            nv = v / np.linalg.norm(v, axis=1)[:, None]
            f = -np.einsum("ij,ij->i", F, nv)
            good = f > 0
            wg.append(rows[good]); wl.append(np.full(good.sum(), label)); wn.append(nv[good])
            wf.append(f[good]); wt.append((F + f[:, None] * nv)[good])
        if names:
            kw.update(wall_grains=np.concatenate(wg), wall_labels=np.concatenate(wl),
                      wall_normals=np.concatenate(wn), wall_normal_forces=np.concatenate(wf),
                      wall_tangential_forces=np.concatenate(wt), wall_names=tuple(names))
    md = {"protocol": "import-lammps", "dim": d, "grains": int(len(ids)), "gravity": float(gravity),
          "lammps_step": int(step), "source_atoms": str(atoms), "source_contacts": str(contacts or ""),
          "source_walls": str(walls or "")}
    md.update(metadata or {})
    return ContactNetwork.from_arrays(x, radius, masses=mass, ids=ids, body_forces=body, box_lo=box_lo,
                                      box_hi=box_hi, periodic=per, metadata=md, **kw)


def write_lammps_dumps(prefix, network: ContactNetwork, *, timestep=0, overwrite=False):
    """Write ``network`` as the three LAMMPS dumps :func:`read_lammps_dumps` reads (and OVITO opens).

    ``PREFIX.atoms.dump`` (custom: id type x y z radius mass fx fy fz, fx.. = body force),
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
    atoms = np.column_stack([net.ids, np.ones(M), x3, net.radii, net.masses, pad(net.body_forces)])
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
