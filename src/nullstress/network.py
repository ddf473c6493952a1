"""The contact network: the one type every nullstress module passes around.

Sign conventions are those of ``docs/conventions.md`` (binding for the whole package):

* ``d`` is the dimension; the vertical axis is the last coordinate; gravity points to ``-vertical``.
* Contact ``c`` joins rows ``i < j``; ``normals[c]`` is the unit vector from the centre of ``i`` to that of
  ``j``; ``branch_vectors[c] = x_j - x_i`` (minimum image).
* ``normal_forces[c] >= 0`` is compressive. The force of contact ``c`` on grain ``i`` is
  ``-f_c n_c + t_c`` and on grain ``j`` it is ``+f_c n_c - t_c``; ``tangential_forces[c]`` is ``t_c``.
* A wall contact pushes its grain away from the wall: force ``-f_w n_w + t_w`` with ``n_w`` pointing from
  the grain centre towards the contact point on the wall.
* Fixed grains (a rough floor, a frozen base) are boundary: they have no force balance of their own, and a
  contact between a free and a fixed grain counts as a boundary contact, like a wall.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Mapping

import numpy as np

from .errors import InputError

__all__ = ["ContactNetwork", "Support", "SupportKind"]


def _ro(a):
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def minimum_image(dx, lengths, periodic):
    """Minimum-image displacements: ``dx - L round(dx / L)`` along the periodic axes, ``dx`` elsewhere.

    ``dx`` is ``(..., k)``; ``lengths`` and ``periodic`` are ``(k,)`` (box lengths, and which axes wrap).
    The one place the package wraps displacements; :meth:`ContactNetwork.minimum_image` calls it.
    """
    dx = np.asarray(dx, float)
    lengths = np.asarray(lengths, float)
    return dx - np.asarray(periodic, bool) * lengths * np.round(dx / lengths)


def _check(name, a, shape, dtype=float):
    """Coerce ``a`` to ``dtype`` and check its shape; ``None`` in ``shape`` matches any length."""
    try:
        a = np.asarray(a, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: cannot be read as {np.dtype(dtype).name} ({exc})") from None
    if a.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, a.shape)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise InputError(f"{name}.shape={a.shape}; expected shape = {want}")
    return _ro(a)


@dataclass(frozen=True, eq=False)
class ContactNetwork:
    """Grains, their contacts and wall contacts, with forces. Immutable; build with :meth:`from_arrays`.

    Attributes
    ----------
    dim : int
        2 (disks) or 3 (spheres).
    positions : (M, d) float
        Grain centres, LAMMPS ``lj`` length units (mean diameter ~ 1).
    radii, masses : (M,) float
    ids : (M,) int64
        LAMMPS atom ids (1-based); rows are 0-based and are what every index array refers to.
    body_forces : (M, d) float
        Gravity plus any applied force on each grain.
    fixed : (M,) bool
        Boundary grains with no force balance of their own.
    box_lo, box_hi : (d,) float; periodic : (d,) bool
    pairs : (Nc, 2) int64
        Row indices ``i < j`` of touching, force-bearing grain pairs.
    normals, branch_vectors : (Nc, d) float
        Unit vector ``i -> j`` and ``x_j - x_i`` (minimum image).
    overlaps, normal_forces : (Nc,) float
        ``R_i + R_j - |l|`` (>= 0 for contacts) and the compressive normal force magnitude.
    tangential_forces : (Nc, d) float
        Tangential force of the contact on grain ``i`` (zero for frictionless packs).
    wall_grains : (Nw,) int64; wall_labels : (Nw,) int64; wall_normals : (Nw, d);
    wall_normal_forces : (Nw,); wall_tangential_forces : (Nw, d)
        Wall contacts; ``wall_names[label]`` names the wall (e.g. ``"floor"``, ``"xlo"``).
    metadata : dict
        Every protocol parameter, seed included (written to ``/metadata`` attrs).

    Examples
    --------
    The pocket disk (docs/conventions.md): a disk of weight ``W`` on two fixed disks, contact normals at 30° from
    the vertical, each contact carrying ``W / (2 cos 30°)``:

    >>> import numpy as np
    >>> th = np.deg2rad(30)
    >>> x = [[-2 * np.sin(th), 0], [2 * np.sin(th), 0], [0, 2 * np.cos(th)]]
    >>> net = ContactNetwork.from_arrays(x, [1, 1, 1], fixed=[True, True, False], pairs=[[2, 0], [2, 1]],
    ...                                  gravity=1.0)
    >>> net.pairs.tolist()                      # stored with i < j
    [[0, 2], [1, 2]]
    >>> c = net.counts()
    >>> c["grains"], c["wall_contacts"], c["excess_total"]    # contacts with fixed grains are boundary
    (1, 2, 0)
    >>> W = net.masses[2]
    >>> net.with_forces([W / (2 * np.cos(th))] * 2, []).max_residual() < 1e-14
    True
    """

    dim: int
    positions: np.ndarray
    radii: np.ndarray
    masses: np.ndarray
    ids: np.ndarray
    body_forces: np.ndarray
    fixed: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    periodic: np.ndarray
    pairs: np.ndarray
    normals: np.ndarray
    branch_vectors: np.ndarray
    overlaps: np.ndarray
    normal_forces: np.ndarray
    tangential_forces: np.ndarray
    wall_grains: np.ndarray
    wall_labels: np.ndarray
    wall_normals: np.ndarray
    wall_normal_forces: np.ndarray
    wall_tangential_forces: np.ndarray
    wall_names: tuple = ()
    metadata: Mapping = field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, positions, radii, *, masses=None, ids=None, body_forces=None, fixed=None,
                    box_lo=None, box_hi=None, periodic=None,
                    pairs=None, normals=None, branch_vectors=None, overlaps=None, normal_forces=None,
                    tangential_forces=None,
                    wall_grains=None, wall_labels=None, wall_normals=None, wall_normal_forces=None,
                    wall_tangential_forces=None, wall_names=(), metadata=None, gravity=None):
        """Validate and build a network. Missing contact geometry is derived from positions.

        ``normals``, ``branch_vectors`` and ``overlaps`` default to values computed from ``positions`` and
        ``radii`` (minimum image in periodic directions). Forces default to zero. ``pairs`` are reordered so
        that ``i < j`` (flipping normals, branch vectors and tangential forces with them). ``masses`` default
        to unit density (disc area in 2D, ball volume in 3D). With ``gravity=g`` and no ``body_forces``, the
        body force is ``-m g`` along the vertical.
        """
        positions = np.asarray(positions, dtype=float)
        if positions.ndim != 2 or positions.shape[1] not in (2, 3):
            raise InputError(f"positions.shape={positions.shape}; expected shape = (M, d) with d = 2 or 3")
        M, d = positions.shape
        radii = _check("radii", radii, (M,))
        if M and not np.all(radii > 0):
            raise InputError(f"radii must all be > 0; got min {radii.min():g}")
        if masses is None:
            masses = np.pi * radii**2 if d == 2 else 4.0 / 3.0 * np.pi * radii**3
        masses = _check("masses", masses, (M,))
        ids = _check("ids", np.arange(1, M + 1) if ids is None else ids, (M,), np.int64)
        if len(np.unique(ids)) != M:
            raise InputError("ids must be unique (LAMMPS atom ids)")
        if body_forces is None:
            body_forces = np.zeros((M, d))
            if gravity is not None:
                body_forces[:, -1] = -masses * float(gravity)
        body_forces = _check("body_forces", body_forces, (M, d))
        fixed = _check("fixed", np.zeros(M, bool) if fixed is None else fixed, (M,), bool)
        if box_lo is None:
            box_lo = (positions - radii[:, None]).min(axis=0) if M else np.zeros(d)
        if box_hi is None:
            box_hi = (positions + radii[:, None]).max(axis=0) if M else np.ones(d)
        box_lo = _check("box_lo", box_lo, (d,))
        box_hi = _check("box_hi", box_hi, (d,))
        periodic = _check("periodic", np.zeros(d, bool) if periodic is None else periodic, (d,), bool)
        if np.any(box_hi <= box_lo):
            raise InputError(f"box_hi must exceed box_lo; got lo={box_lo}, hi={box_hi}")

        pairs = _check("pairs", np.zeros((0, 2), np.int64) if pairs is None else np.reshape(pairs, (-1, 2)),
                       (None, 2), np.int64).copy()
        Nc = len(pairs)
        if Nc and (pairs.min() < 0 or pairs.max() >= M):
            raise InputError(f"pairs must index rows 0..{M - 1}; got range {pairs.min()}..{pairs.max()}")
        if Nc and np.any(pairs[:, 0] == pairs[:, 1]):
            raise InputError("pairs: a grain cannot touch itself")
        flip = pairs[:, 0] > pairs[:, 1]
        pairs[flip] = pairs[flip][:, ::-1]
        sgn = np.where(flip, -1.0, 1.0)[:, None]
        L = box_hi - box_lo
        if branch_vectors is None:
            branch_vectors = positions[pairs[:, 1]] - positions[pairs[:, 0]]
            branch_vectors = minimum_image(branch_vectors, L, periodic)
        else:
            branch_vectors = _check("branch_vectors", branch_vectors, (Nc, d)) * sgn
        branch_vectors = _check("branch_vectors", branch_vectors, (Nc, d))
        dist = np.linalg.norm(branch_vectors, axis=1)
        if Nc and np.any(dist == 0):
            raise InputError("branch_vectors: two contacting grains share a centre")
        normals = branch_vectors / dist[:, None] if normals is None else _check("normals", normals, (Nc, d)) * sgn
        normals = _check("normals", normals, (Nc, d))
        if overlaps is None:
            overlaps = radii[pairs[:, 0]] + radii[pairs[:, 1]] - dist
        overlaps = _check("overlaps", overlaps, (Nc,))
        normal_forces = _check("normal_forces", np.zeros(Nc) if normal_forces is None else normal_forces, (Nc,))
        tangential_forces = (np.zeros((Nc, d)) if tangential_forces is None
                             else _check("tangential_forces", tangential_forces, (Nc, d)) * sgn)
        tangential_forces = _check("tangential_forces", tangential_forces, (Nc, d))

        wall_grains = _check("wall_grains", np.zeros(0, np.int64) if wall_grains is None else wall_grains,
                             (None,), np.int64)
        Nw = len(wall_grains)
        if Nw and (wall_grains.min() < 0 or wall_grains.max() >= M):
            raise InputError(f"wall_grains must index rows 0..{M - 1}")
        wall_labels = _check("wall_labels", np.zeros(Nw, np.int64) if wall_labels is None else wall_labels,
                             (Nw,), np.int64)
        wall_normals = _check("wall_normals", np.zeros((0, d)) if wall_normals is None else wall_normals,
                              (Nw, d))
        wall_normal_forces = _check("wall_normal_forces",
                                    np.zeros(Nw) if wall_normal_forces is None else wall_normal_forces, (Nw,))
        wall_tangential_forces = _check("wall_tangential_forces", np.zeros((Nw, d))
                                        if wall_tangential_forces is None else wall_tangential_forces, (Nw, d))
        wall_names = tuple(str(s) for s in wall_names)
        if Nw and len(wall_names) <= wall_labels.max():
            wall_names = wall_names + tuple(f"wall{k}" for k in range(len(wall_names), wall_labels.max() + 1))
        return cls(int(d), _ro(positions), radii, masses, ids, body_forces, fixed, box_lo, box_hi, periodic,
                   _ro(pairs), normals, branch_vectors, overlaps, normal_forces, tangential_forces,
                   wall_grains, wall_labels, wall_normals, wall_normal_forces, wall_tangential_forces,
                   wall_names, dict(metadata or {}))

    def replace(self, **changes) -> "ContactNetwork":
        """A copy with some arrays replaced (validated again through :meth:`from_arrays`)."""
        kw = {k: getattr(self, k) for k in _FIELDS}
        kw.update(changes)
        return ContactNetwork.from_arrays(**kw)

    def with_forces(self, normal_forces, wall_normal_forces, tangential_forces=None,
                    wall_tangential_forces=None) -> "ContactNetwork":
        """A copy carrying other contact forces (e.g. a solver's) on the same geometry."""
        return self.replace(normal_forces=normal_forces, wall_normal_forces=wall_normal_forces,
                            tangential_forces=(np.zeros_like(self.tangential_forces)
                                               if tangential_forces is None else tangential_forces),
                            wall_tangential_forces=(np.zeros_like(self.wall_tangential_forces)
                                                    if wall_tangential_forces is None else wall_tangential_forces))

    # ------------------------------------------------------------------ sizes
    @property
    def n_grains(self) -> int:
        """All rows, fixed grains included."""
        return len(self.positions)

    @property
    def n_free(self) -> int:
        """``M``: grains with a force balance of their own."""
        return int((~self.fixed).sum())

    @property
    def n_contacts(self) -> int:
        return len(self.pairs)

    @property
    def n_walls(self) -> int:
        return len(self.wall_grains)

    @property
    def vertical(self) -> int:
        return self.dim - 1

    @property
    def mean_diameter(self) -> float:
        """Mean diameter of the free grains (of all grains if every grain is fixed); nan, without a numpy
        warning, for a network with no grains (e.g. a frictional pack after :meth:`without_rattlers`)."""
        if not len(self.radii):
            return float("nan")
        free = ~self.fixed
        return float(2 * self.radii[free].mean()) if free.any() else float(2 * self.radii.mean())

    @property
    def mean_weight(self) -> float:
        """Mean ``|body force|`` of the free grains: the unit of every residual."""
        free = ~self.fixed
        if not free.any():
            return 1.0
        w = float(np.linalg.norm(self.body_forces[free], axis=1).mean())
        return w if w > 0 else 1.0

    # ------------------------------------------------------------------ contact classes
    @property
    def internal_mask(self) -> np.ndarray:
        """(Nc,) bool: contacts between two free grains (the unknowns of the bulk problem)."""
        return ~(self.fixed[self.pairs[:, 0]] | self.fixed[self.pairs[:, 1]])

    @property
    def boundary_mask(self) -> np.ndarray:
        """(Nc,) bool: contacts between a free and a fixed grain (act like walls)."""
        fi, fj = self.fixed[self.pairs[:, 0]], self.fixed[self.pairs[:, 1]]
        return fi ^ fj

    def counts(self) -> dict:
        """Contact counting with walls counted (paper §2).

        ``N_c`` counts free-free contacts, ``N_w`` wall contacts plus free-fixed contacts; the isostatic
        excess per grain ``(N_c + N_w - d M) / M`` vanishes for rigid frictionless grains of generic sizes.
        """
        M = self.n_free
        Nc = int(self.internal_mask.sum())
        Nw = int(self.n_walls + self.boundary_mask.sum())
        d = self.dim
        return {"grains": M, "fixed": int(self.fixed.sum()), "contacts": Nc, "wall_contacts": Nw,
                "dM": d * M, "excess_total": Nc + Nw - d * M,
                "excess_per_grain": (Nc + Nw - d * M) / M if M else float("nan"),
                "Z": 2.0 * Nc / M if M else float("nan"),
                "Z_with_walls": (2.0 * Nc + Nw) / M if M else float("nan")}

    def coordination(self) -> np.ndarray:
        """(N,) int: contacts per grain, wall contacts and contacts with fixed grains included."""
        z = np.bincount(self.pairs.ravel(), minlength=self.n_grains)
        return z + np.bincount(self.wall_grains, minlength=self.n_grains)

    def minimum_image(self, dx, axes=None) -> np.ndarray:
        """Displacements ``dx`` (..., d) wrapped to the nearest periodic image of the box.

        ``axes`` (an index, slice or list) selects the box axes that the last dimension of ``dx`` holds, e.g.
        ``slice(0, d - 1)`` for horizontal offsets. Non-periodic axes are returned unchanged.
        """
        L = self.box_hi - self.box_lo
        per = np.asarray(self.periodic, bool)
        if axes is not None:
            L, per = L[axes], per[axes]
        return minimum_image(dx, L, per)

    # ------------------------------------------------------------------ bulk
    def bulk_mask(self, margin: float = 3.0) -> np.ndarray:
        """(N,) bool: free grains at least ``margin`` mean diameters from every wall, the floor (or the top
        of the fixed base) and the free surface.

        The free surface is the local top of the pile: the highest grain centre within a horizontal column
        ``2 margin`` diameters wide around each grain.
        """
        d0 = self.mean_diameter
        m = margin * d0
        x = self.positions
        v = self.vertical
        free = ~self.fixed
        ok = free.copy()
        for k in range(self.dim - 1):
            if not self.periodic[k]:
                ok &= (x[:, k] - self.box_lo[k] > m) & (self.box_hi[k] - x[:, k] > m)
        base = x[self.fixed, v].max() if self.fixed.any() else self.box_lo[v]
        ok &= x[:, v] - base > m
        # local free surface: max height per horizontal cell of width 2m
        if free.any():
            cell = max(2 * m, d0)
            idx = np.floor((x[:, : v] - self.box_lo[:v]) / cell).astype(np.int64)
            shape = np.maximum(idx.max(axis=0) + 1, 1) if len(idx) else np.ones(v, int)
            flat = np.ravel_multi_index(tuple(np.clip(idx, 0, shape - 1).T), tuple(shape))
            top = np.full(int(np.prod(shape)), -np.inf)
            np.maximum.at(top, flat[free], x[free, v])
            # a grain's surface is the highest top among its cell and its neighbours
            tops = top.reshape(tuple(shape))
            from scipy.ndimage import maximum_filter
            tops = maximum_filter(tops, size=3, mode="nearest").ravel()
            ok &= tops[flat] - x[:, v] > m
        return ok

    def counting_box(self, margin: float = 3.0) -> dict:
        """The bulk grains and the box in which their number density is counted (the one bulk volume).

        The counting box spans the whole box in periodic directions and, elsewhere (the vertical always), the
        extent of the bulk centres shrunk by one mean radius on each side; every free grain whose centre lies
        in it counts. A box whose faces do not pass through grain centres makes centre counting unbiased; the
        bounding box of the centres themselves would overestimate the density by about ``(k / (k - 1))^d`` for
        a region ``k`` grains across. The residual error is of order ``|spacing - mean diameter| / box
        length`` for a lattice, and the counting noise for a disordered pack.

        Returns
        -------
        dict
            ``mask`` (N,) bool bulk grains, ``n_bulk``; ``lo``, ``hi`` (d,) the counting box (``None`` with
            fewer than 4 bulk grains), ``inside`` (N,) bool grains counted, ``box_volume``, ``number_density``
            and ``packing_fraction`` (NaN with fewer than 4 bulk grains or an empty box).
        """
        b = self.bulk_mask(margin)
        nan = float("nan")
        out = {"mask": b, "n_bulk": int(b.sum()), "lo": None, "hi": None, "inside": np.zeros(self.n_grains, bool),
               "box_volume": nan, "number_density": nan, "packing_fraction": nan}
        if b.sum() < 4:
            return out
        rbar = 0.5 * self.mean_diameter
        per = np.asarray(self.periodic, bool)
        # periodic directions span the box, but the vertical never does: it is the pile's height range
        lo = np.where(per, self.box_lo, self.positions[b].min(axis=0) + rbar)
        hi = np.where(per, self.box_hi, self.positions[b].max(axis=0) - rbar)
        inside = np.all((self.positions >= lo) & (self.positions < hi), axis=1) & ~self.fixed
        out.update(lo=lo, hi=hi, inside=inside)
        vol_box = float(np.prod(hi - lo)) if np.all(hi > lo) else 0.0
        if vol_box > 0:
            vol = np.pi * self.radii**2 if self.dim == 2 else 4 / 3 * np.pi * self.radii**3
            out.update(box_volume=vol_box, number_density=float(inside.sum() / vol_box),
                       packing_fraction=float(vol[inside].sum() / vol_box))
        return out

    def bulk_stats(self, margin: float = 3.0) -> dict:
        """Mean coordination, number density and packing fraction in the bulk (see :meth:`bulk_mask`), counted
        in :meth:`counting_box`.

        Returns
        -------
        dict with ``bulk_grains``, ``Z_bulk`` (contacts per bulk grain, walls included), ``bulk_volume``,
        ``number_density`` and ``packing_fraction`` (NaN with fewer than 4 bulk grains).
        """
        cb = self.counting_box(margin)
        b = cb["mask"]
        z = self.coordination()
        return {"bulk_grains": cb["n_bulk"], "Z_bulk": float(z[b].mean()) if b.any() else float("nan"),
                "bulk_volume": cb["box_volume"], "number_density": cb["number_density"],
                "packing_fraction": cb["packing_fraction"]}

    # ------------------------------------------------------------------ forces
    def net_forces(self) -> np.ndarray:
        """(N, d): body force + contact forces + wall forces on each grain (zero for a static pack).

        Rows of fixed grains include the reaction of their contacts but are not a balance condition.
        """
        F = np.array(self.body_forces, dtype=float)
        fc = -self.normal_forces[:, None] * self.normals + self.tangential_forces  # on i (docs/conventions.md)
        np.add.at(F, self.pairs[:, 0], fc)
        np.add.at(F, self.pairs[:, 1], -fc)
        fw = -self.wall_normal_forces[:, None] * self.wall_normals + self.wall_tangential_forces
        np.add.at(F, self.wall_grains, fw)
        return F

    def residuals(self) -> np.ndarray:
        """(N,) per-grain ``|net force| / mean grain weight``; zero on fixed grains."""
        r = np.linalg.norm(self.net_forces(), axis=1) / self.mean_weight
        r[self.fixed] = 0.0
        return r

    def max_residual(self) -> float:
        r = self.residuals()
        return float(r.max()) if len(r) else 0.0

    # ------------------------------------------------------------------ subsets
    def filter(self, mask) -> "ContactNetwork":
        """A new network with only the grains where ``mask`` is true (and the contacts among them)."""
        mask = np.asarray(mask)
        if mask.dtype != bool:
            m = np.zeros(self.n_grains, bool)
            m[mask] = True
            mask = m
        if mask.shape != (self.n_grains,):
            raise InputError(f"mask.shape={mask.shape}; expected shape = ({self.n_grains},)")
        remap = -np.ones(self.n_grains, np.int64)
        remap[mask] = np.arange(mask.sum())
        kc = mask[self.pairs[:, 0]] & mask[self.pairs[:, 1]]
        kw = mask[self.wall_grains]
        return ContactNetwork.from_arrays(
            self.positions[mask], self.radii[mask], masses=self.masses[mask], ids=self.ids[mask],
            body_forces=self.body_forces[mask], fixed=self.fixed[mask], box_lo=self.box_lo, box_hi=self.box_hi,
            periodic=self.periodic, pairs=remap[self.pairs[kc]], normals=self.normals[kc],
            branch_vectors=self.branch_vectors[kc], overlaps=self.overlaps[kc],
            normal_forces=self.normal_forces[kc], tangential_forces=self.tangential_forces[kc],
            wall_grains=remap[self.wall_grains[kw]], wall_labels=self.wall_labels[kw],
            wall_normals=self.wall_normals[kw], wall_normal_forces=self.wall_normal_forces[kw],
            wall_tangential_forces=self.wall_tangential_forces[kw], wall_names=self.wall_names,
            metadata=self.metadata)

    def without_rattlers(self, min_contacts: int | None = None):
        """Drop free grains with fewer than ``min_contacts`` contacts (walls included), repeatedly, since
        removing one may leave a neighbour short too.

        ``min_contacts`` defaults to ``d + 1`` (a grain with fewer carries no determinate share of the load
        in an isostatic pack); counting (§2) of the force-bearing network uses 2. Returns
        ``(network, kept_rows)`` with ``kept_rows`` the rows of ``self`` that remain, in order.
        """
        need = self.dim + 1 if min_contacts is None else int(min_contacts)
        net, kept = self, np.arange(self.n_grains)
        while True:
            keep = net.fixed | (net.coordination() >= need)
            if keep.all():
                return net, kept
            net, kept = net.filter(keep), kept[keep]

    def filter_contacts(self, contact_mask, wall_mask=None) -> "ContactNetwork":
        """A new network with the same grains and only the selected contacts (e.g. force-bearing ones)."""
        kc = np.asarray(contact_mask, bool)
        kw = np.ones(self.n_walls, bool) if wall_mask is None else np.asarray(wall_mask, bool)
        return self.replace(pairs=self.pairs[kc], normals=self.normals[kc],
                            branch_vectors=self.branch_vectors[kc], overlaps=self.overlaps[kc],
                            normal_forces=self.normal_forces[kc], tangential_forces=self.tangential_forces[kc],
                            wall_grains=self.wall_grains[kw], wall_labels=self.wall_labels[kw],
                            wall_normals=self.wall_normals[kw], wall_normal_forces=self.wall_normal_forces[kw],
                            wall_tangential_forces=self.wall_tangential_forces[kw])

    def permuted(self, perm) -> "ContactNetwork":
        """The same physical network with grain rows relabelled: new row ``k`` is old row ``perm[k]``."""
        perm = np.asarray(perm, np.int64)
        inv = np.empty_like(perm)
        inv[perm] = np.arange(len(perm))
        return ContactNetwork.from_arrays(
            self.positions[perm], self.radii[perm], masses=self.masses[perm], ids=self.ids[perm],
            body_forces=self.body_forces[perm], fixed=self.fixed[perm], box_lo=self.box_lo, box_hi=self.box_hi,
            periodic=self.periodic, pairs=inv[self.pairs], normals=self.normals,
            branch_vectors=self.branch_vectors, overlaps=self.overlaps, normal_forces=self.normal_forces,
            tangential_forces=self.tangential_forces, wall_grains=inv[self.wall_grains],
            wall_labels=self.wall_labels, wall_normals=self.wall_normals,
            wall_normal_forces=self.wall_normal_forces, wall_tangential_forces=self.wall_tangential_forces,
            wall_names=self.wall_names, metadata=self.metadata)

    def summary(self, margin: float = 3.0) -> dict:
        """The numbers users ask for first: counts, Z, isostatic excess, bulk packing fraction, residual."""
        out = {"dim": self.dim}
        out.update(self.counts())
        out.update(self.bulk_stats(margin))
        out["max_residual_mg"] = self.max_residual()
        out["min_normal_force"] = float(self.normal_forces.min()) if self.n_contacts else 0.0
        return out

    def __repr__(self):
        return (f"ContactNetwork(dim={self.dim}, grains={self.n_grains} ({int(self.fixed.sum())} fixed), "
                f"contacts={self.n_contacts}, walls={self.n_walls})")


_FIELDS = ["positions", "radii", "masses", "ids", "body_forces", "fixed", "box_lo", "box_hi", "periodic",
           "pairs", "normals", "branch_vectors", "overlaps", "normal_forces", "tangential_forces",
           "wall_grains", "wall_labels", "wall_normals", "wall_normal_forces", "wall_tangential_forces",
           "wall_names", "metadata"]


class SupportKind(IntEnum):
    """What a slot of :attr:`Support.kind` names (stored as ``int8`` in arrays and in ``/support/kind``).

    ``CONTACT``: the grain-grain contact ``index`` into ``network.pairs`` (its other end may be a fixed
    grain, which ends a support path like a wall); ``WALL``: the wall contact ``index`` into
    ``network.wall_grains``; ``ANCHOR``: a virtual horizontal support along axis ``index``, for packs that
    can slide as a whole (``isostatic.lowest_acyclic``, ``isostatic.lowest_exclusive``); ``NONE``: no
    supporter (fixed grains, rattlers).
    """

    NONE = -1
    CONTACT = 0
    WALL = 1
    ANCHOR = 2


@dataclass(frozen=True, eq=False)
class Support:
    """Which contacts hold each grain up (paper §3, §6.1): the support graph of a pack.

    Attributes
    ----------
    order : (N,) int64
        Deposition (or processing) rank of each grain; ``-1`` for fixed grains. A valid support graph has
        every supporter of a grain earlier in this order.
    kind : (N, d) int8
        A :class:`SupportKind` per slot: ``CONTACT`` (``index`` into ``network.pairs``), ``WALL`` (``index``
        into ``network.wall_grains``), ``ANCHOR`` (a virtual horizontal support along axis ``index``) or
        ``NONE`` (fixed grains).
    index : (N, d) int64
        Contact or wall-contact index, as ``kind`` says; ``-1`` where ``kind == SupportKind.NONE``.
    rule : str
        The rule that chose the supporters: a name in ``nullstress.isostatic.SUPPORT_RULES`` (``"sequential"``:
        recorded by deposition; ``"lowest"``: paper §6.1; see :func:`nullstress.isostatic.support_graph`).

    Notes
    -----
    A contact between a free grain and a fixed (floor) grain is a grain-grain contact (``SupportKind.CONTACT``) whose
    other end is fixed: it ends a support path like a wall does.
    """

    order: np.ndarray
    kind: np.ndarray
    index: np.ndarray
    rule: str = "sequential"

    def __post_init__(self):
        order = _check("support.order", self.order, (None,), np.int64)
        N = len(order)
        d = np.asarray(self.kind).shape[1] if np.ndim(self.kind) == 2 else None
        kind = _check("support.kind", self.kind, (N, d), np.int8)
        index = _check("support.index", self.index, (N, d), np.int64)
        object.__setattr__(self, "order", order)
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "index", index)

    def supporters(self, network: ContactNetwork):
        """(N, d) int64: the row of the supporting grain, or ``-1`` for a wall or none."""
        out = -np.ones(self.index.shape, np.int64)
        g = self.kind == SupportKind.CONTACT
        c = self.index[g]
        rows = np.nonzero(g)[0]
        i, j = network.pairs[c, 0], network.pairs[c, 1]
        out[g] = np.where(i == rows, j, i)
        return out
