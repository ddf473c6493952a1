"""Compression-induced contacts and the rigidity length (paper §6.3).

The paper argues that compressing a frictionless pack by a strain ``γ`` adds ``δZ ≈ 6 φ g(2R) γ ≈ 4 γ``
contacts per grain (3D), linear in ``γ``; the jamming literature finds ``δZ ∝ γ^{1/2}``. This module
compresses a settled LAMMPS pack in steps (through :mod:`nullstress.engine`) and measures, at every step,
the strain, the bulk excess coordination, the packing fraction and the pressure; it fits ``δZ = A γ^β`` and
counts, in square (cubic) windows of growing size, the boundary forces a region leaves undetermined.

How a pack is compressed
------------------------
Under gravity, the overlap of a linear (Hooke) contact at depth ``H`` grows like ``m g H / k_n``: raising
the gravity ``g`` by a factor ``G`` at fixed stiffness is the same as lowering ``κ = k_n d / (m g)`` by
``G`` (the static state depends on ``g / k_n`` only, up to the time scale). Each step sets a gravity
factor, re-settles with the engine's measured static criterion (max net force and kinetic energy), and
extracts the network. ``--strain-steps`` are turned into gravity factors through the reference pack's
measured strain (mean over all contacts), ``G_k = γ_k / γ_ref``; each step then reports the strain it
actually reached.

Measured at every step (bulk = :meth:`ContactNetwork.bulk_mask`, counting box of
:func:`nullstress.contacts.bulk_region`):

* ``gamma_overlap``: mean overlap of the bulk grains' contacts over their contact distance
  ``<δ_c / (R_i + R_j)>``, an absolute strain (zero for rigid grains);
* ``gamma_height``: relative drop of the height of the pack's centre of mass, ``1 - H / H_first``;
* ``Z_bulk``, ``dZ = Z_bulk - 2d`` (bulk grains are ≥ ``margin`` diameters from every wall, so walls do
  not enter), and the whole-pack isostatic excess ``(N_c + N_w - d M) / M`` (§2, walls counted), whose
  double ``dZ_global`` is the coordination excess per grain (``gamma_overlap_all`` is its strain: the
  mean over all contacts). The whole-pack pair has no bulk sampling noise and an exact zero at
  isostaticity (surface grains rest on ``d`` contacts), so the main fit uses it; the bulk pair is fitted too;
* ``packing_fraction`` (bulk counting box) and ``pressure`` ``tr σ / d`` of the Love stress
  ``σ = V^{-1} Σ_c P_c ⊗ l_c`` over contacts whose midpoint is in the counting box.

Counting of subregions (§2)
---------------------------
A region of ``M'`` free grains with ``N_int`` internal contacts and ``N_ext`` contacts to the outside
(other grains, walls, fixed grains) needs ``N_0 = d M' - N_int`` boundary forces to be given before its
internal forces are fixed. Writing ``M' Z' = 2 N_int + N_ext`` and ``Z' = 2d + δZ`` gives exactly
``N_0 = ½ N_ext - ½ M' δZ``: with ``δZ`` the excess *coordination* (contacts per grain counted at both
ends), the paper's ``½ N_ext - M' δZ`` holds with ``δZ`` read as extra contacts per grain (``δZ/2``).
``N_0`` vanishes on average when ``M' δZ = N_ext``, i.e. at a window side ``ℓ* = (a / b) / δZ`` with
``N_ext ≈ a ℓ^{d-1}`` and ``M' ≈ b ℓ^d``: the rigidity length, ``∝ 1 / δZ``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contacts import bulk_region
from .regions import counting_box
from .stats import power_law_fit
from .errors import InputError
from .network import ContactNetwork

__all__ = ["compression_state", "bulk_pressure", "window_counts", "rigidity_length", "fit_delta_z",
           "gravity_factors_for_strains", "depth_profile", "compress", "compress_simulation", "pour_and_compress",
           "CompressionResult", "to_tree", "STATE_KEYS"]

STATE_KEYS = ("gravity_factor", "gravity", "gamma_overlap", "gamma_overlap_all", "gamma_height", "Z_bulk", "dZ",
              "excess_per_grain", "dZ_global",
              "packing_fraction", "pressure", "bulk_grains", "contacts", "wall_contacts", "max_residual_mg",
              "centre_height", "rigidity_length", "rigidity_length_measured")


# ---------------------------------------------------------------------------------------------- one state
def bulk_pressure(network: ContactNetwork, margin: float = 3.0) -> dict:
    """Love stress of the bulk counting box and its pressure ``tr σ / d``.

    ``σ^{ab} = V^{-1} Σ_c P_c^a l_c^b`` over contacts with their midpoint in the box of
    :func:`nullstress.regions.counting_box` (a box average: its own box volume), ``P_c = f_c n_c - t_c`` the force of ``i`` on ``j``
    (``docs/conventions.md``). Compression is positive.
    """
    cb = counting_box(network, margin)
    d = network.dim
    if not np.isfinite(cb["box_volume"]):
        return {"sigma": np.full((d, d), np.nan), "pressure": float("nan")}
    lo, hi = cb["lo"], cb["hi"]
    per = np.asarray(network.periodic, bool)
    i = network.pairs[:, 0]
    mid = network.positions[i] + 0.5 * network.branch_vectors
    L = network.box_hi - network.box_lo
    wrapped = np.mod(mid - network.box_lo, L)
    wrapped = np.where(wrapped >= L, 0.0, wrapped)          # mod of a tiny negative number rounds to L
    mid = np.where(per, network.box_lo + wrapped, mid)
    inside = np.all((mid >= lo) & (mid < hi), axis=1)
    P = network.normal_forces[:, None] * network.normals - network.tangential_forces
    sigma = np.einsum("ca,cb->ab", P[inside], network.branch_vectors[inside]) / cb["box_volume"]
    return {"sigma": sigma, "pressure": float(np.trace(sigma) / d)}


def compression_state(network: ContactNetwork, margin: float = 3.0, first: ContactNetwork | None = None) -> dict:
    """The numbers one compression step reports (see the module docstring for definitions).

    Parameters
    ----------
    network : ContactNetwork
        A settled pack; ``metadata["gravity"]`` is reported if present.
    margin : float
        Bulk margin in mean diameters.
    first : ContactNetwork, optional
        The first state of the series, for ``gamma_height`` (0 without it).
    """
    d = network.dim
    b = network.bulk_mask(margin)
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    cb = b[pi] | b[pj]
    sig = network.radii[pi] + network.radii[pj]
    strain = network.overlaps / sig
    gam = float(strain[cb].mean()) if cb.any() else float("nan")
    gam_all = float(strain.mean()) if len(strain) else float("nan")
    c = network.counts()
    bs = network.bulk_stats(margin)
    reg = bulk_region(network, margin)
    free = ~network.fixed
    H = float(np.average(network.positions[free, -1], weights=network.masses[free]))
    gh = 0.0
    if first is not None:
        H0 = float(np.average(first.positions[~first.fixed, -1], weights=first.masses[~first.fixed]))
        base = first.box_lo[-1] if not first.fixed.any() else first.positions[first.fixed, -1].max()
        gh = 1.0 - (H - base) / (H0 - base)
    return {"gravity": float(network.metadata.get("gravity", np.nan)),
            "gamma_overlap": gam, "gamma_overlap_all": gam_all, "gamma_height": float(gh),
            "Z_bulk": bs["Z_bulk"], "dZ": bs["Z_bulk"] - 2 * d,
            "excess_per_grain": c["excess_per_grain"], "dZ_global": 2 * c["excess_per_grain"], "packing_fraction": reg["packing_fraction"],
            "pressure": bulk_pressure(network, margin)["pressure"], "bulk_grains": bs["bulk_grains"],
            "contacts": c["contacts"], "wall_contacts": c["wall_contacts"],
            "max_residual_mg": network.max_residual(), "centre_height": H}


def depth_profile(network: ContactNetwork, slab: float = 2.0, margin: float = 3.0) -> dict:
    """Strain and excess coordination of the bulk grains by depth: one pack gives a range of ``γ``.

    Under gravity the overlap grows with depth, so slabs of bulk grains (``slab`` mean diameters thick,
    counted from the lowest bulk grain) sample ``δZ(γ)`` at several strains. Per slab: ``height`` (mean
    centre height), ``grains``, ``gamma`` (mean ``δ_c / (R_i + R_j)`` over the contacts of its grains,
    each contact once per grain) and ``dZ`` (mean coordination minus ``2d``).
    """
    if not slab > 0:
        raise InputError(f"slab={slab!r}; expected a slab thickness > 0 in mean diameters")
    b = network.bulk_mask(margin)
    if not b.any():
        raise InputError("depth_profile: no bulk grains; use a larger pack or a smaller margin")
    x = network.positions[:, -1]
    k = np.full(network.n_grains, -1, np.int64)
    k[b] = np.floor((x[b] - x[b].min()) / (slab * network.mean_diameter)).astype(np.int64)
    ns = int(k.max()) + 1
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    strain = network.overlaps / (network.radii[pi] + network.radii[pj])
    ends = np.concatenate([pi, pj])
    ke = k[ends]
    se = np.concatenate([strain, strain])
    ok = ke >= 0
    cnt = np.bincount(ke[ok], minlength=ns)
    gam = np.bincount(ke[ok], weights=se[ok], minlength=ns) / np.maximum(cnt, 1)
    z = network.coordination()
    g = np.bincount(k[b], minlength=ns)
    zs = np.bincount(k[b], weights=z[b], minlength=ns) / np.maximum(g, 1)
    hs = np.bincount(k[b], weights=x[b], minlength=ns) / np.maximum(g, 1)
    keep = g > 0
    return {"height": hs[keep], "grains": g[keep], "gamma": gam[keep], "dZ": zs[keep] - 2 * network.dim}


# ---------------------------------------------------------------------------------------------- windows
def window_counts(network: ContactNetwork, size: float, margin: float = 3.0, offsets: int = 2) -> dict:
    """Count every square (cubic) window of side ``size`` (lj lengths) tiling the bulk counting box (§2).

    The tiled-window form of §2's subregion counting, for the rigidity length: every grain counted once per
    tiling, linear cost. :func:`nullstress.isostatic.subregion_counts` samples random discs (balls) instead.

    A grain belongs to the window holding its centre; only free grains count in ``M'``. Windows that do not
    fit entirely in the counting box are dropped. ``offsets`` shifted tilings (by ``size / offsets``
    along every axis) are pooled. Linear cost: one ``floor`` per grain and one ``bincount`` per quantity.

    Returns
    -------
    dict of (W,) arrays over the windows: ``M`` (``M'``), ``N_int``, ``N_ext`` (grain contacts crossing the
    window edge, plus wall and fixed-grain contacts of its grains) and ``N_0 = d M' - N_int``.
    """
    if not size > 0:
        raise InputError(f"size={size!r}; expected a positive window side in lj lengths")
    d = network.dim
    reg = bulk_region(network, margin)
    b = reg["mask"]
    empty = {k: np.zeros(0, np.int64) for k in ("M", "N_int", "N_ext", "N_0")}
    if reg["n_bulk"] < 4:
        return empty
    rbar = 0.5 * network.mean_diameter
    per = np.asarray(network.periodic, bool)
    lo = np.where(per, network.box_lo, network.positions[b].min(axis=0) + rbar)
    hi = np.where(per, network.box_hi, network.positions[b].max(axis=0) - rbar)
    nwin = np.floor((hi - lo) / size).astype(np.int64)
    if np.any(nwin < 1):
        return empty
    free = ~network.fixed
    x = network.positions
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    out = {k: [] for k in empty}
    for s in range(offsets):
        shift = s * size / offsets
        # only shifts that keep at least one window in the box
        lo_s = lo + shift
        n_s = np.floor((hi - lo_s) / size).astype(np.int64)
        if np.any(n_s < 1):
            continue
        k = np.floor((x - lo_s) / size).astype(np.int64)
        ok = np.all((k >= 0) & (k < n_s), axis=1) & free
        w = np.where(ok, np.ravel_multi_index(tuple(np.clip(k, 0, n_s - 1).T), tuple(n_s)), -1)
        nw = int(np.prod(n_s))
        M = np.bincount(w[ok], minlength=nw)
        wi, wj = w[pi], w[pj]
        same = (wi == wj) & (wi >= 0)
        N_int = np.bincount(wi[same], minlength=nw)
        cross_i = (wi >= 0) & ~same
        cross_j = (wj >= 0) & ~same
        N_ext = np.bincount(wi[cross_i], minlength=nw) + np.bincount(wj[cross_j], minlength=nw)
        ww = w[network.wall_grains]
        N_ext = N_ext + np.bincount(ww[ww >= 0], minlength=nw)
        out["M"].append(M)
        out["N_int"].append(N_int)
        out["N_ext"].append(N_ext)
        out["N_0"].append(d * M - N_int)
    return {k: np.concatenate(v) if v else np.zeros(0, np.int64) for k, v in out.items()}


def rigidity_length(network: ContactNetwork, sizes=None, margin: float = 3.0, offsets: int = 2) -> dict:
    """Undetermined boundary forces against window size, and the size where they vanish (§6.3).

    Parameters
    ----------
    sizes : sequence of float, optional
        Window sides in lj lengths (default: 2, 3, ... up to the counting box's smallest side).

    Returns
    -------
    dict with ``sizes``, per size the window means ``M``, ``N_ext``, ``N_0`` and the number of windows; the
    bulk excess coordination ``dZ`` of the windows' grains (``(2 N_int + N_ext) / M' - 2d`` pooled over the
    largest size); ``length`` the scaling estimate ``ℓ* = (a / b) / dZ`` (``N_ext ≈ a ℓ^{d-1}``,
    ``M' ≈ b ℓ^d`` fitted over all sizes); ``length_measured``, the size where the mean ``N_0`` first
    reaches 0 (linear interpolation; NaN if it stays positive over the sizes available).
    """
    d = network.dim
    reg = bulk_region(network, margin)
    if reg["n_bulk"] < 4:
        raise InputError("rigidity_length: fewer than 4 bulk grains; use a larger pack or a smaller margin")
    rbar = 0.5 * network.mean_diameter
    b = reg["mask"]
    per = np.asarray(network.periodic, bool)
    lo = np.where(per, network.box_lo, network.positions[b].min(axis=0) + rbar)
    hi = np.where(per, network.box_hi, network.positions[b].max(axis=0) - rbar)
    side = float((hi - lo).min())
    if sizes is None:
        sizes = np.arange(2.0, np.floor(side) + 1e-9, 1.0) * network.mean_diameter
    sizes = np.asarray(sizes, float)
    rows = []
    for s in sizes:
        c = window_counts(network, s, margin, offsets)
        if len(c["M"]) == 0:
            continue
        rows.append((s, c["M"].mean(), c["N_ext"].mean(), c["N_0"].mean(), len(c["M"]),
                     c["M"].sum(), c["N_int"].sum(), c["N_ext"].sum()))
    if not rows:
        raise InputError(f"rigidity_length: no window of the sizes given fits in the bulk (side {side:.3g})")
    r = np.array(rows)
    out = {"sizes": r[:, 0], "M": r[:, 1], "N_ext": r[:, 2], "N_0": r[:, 3], "windows": r[:, 4].astype(int)}
    Mt, Nit, Net = r[-1, 5], r[-1, 6], r[-1, 7]
    dZ = (2 * Nit + Net) / Mt - 2 * d
    out["dZ"] = float(dZ)
    # scaling fit: a = <N_ext / l^{d-1}>, b = <M / l^d> (least squares through the origin)
    l = out["sizes"]
    a = float((out["N_ext"] * l ** (d - 1)).sum() / (l ** (2 * d - 2)).sum())
    bb = float((out["M"] * l**d).sum() / (l ** (2 * d)).sum())
    out["a"], out["b"] = a, bb
    out["length"] = float(a / (bb * dZ)) if dZ > 0 else float("inf")
    n0 = out["N_0"]
    k = np.nonzero(n0 <= 0)[0]
    if len(k) == 0:
        out["length_measured"] = float("nan")
    elif k[0] == 0:
        out["length_measured"] = float(l[0])
    else:
        j = k[0]
        out["length_measured"] = float(l[j - 1] + (l[j] - l[j - 1]) * n0[j - 1] / (n0[j - 1] - n0[j]))
    return out


# ---------------------------------------------------------------------------------------------- series
@dataclass
class CompressionResult:
    """A compression series: one row per step (``states``), the fit and the rigidity-length tables."""

    states: list
    fit: dict
    rigidity: list
    parameters: dict
    networks: list
    depth: list = None

    def table(self) -> dict:
        """Column arrays of ``states`` (keys of :data:`STATE_KEYS` that are present)."""
        keys = [k for k in STATE_KEYS if any(k in s for s in self.states)]
        return {k: np.array([s.get(k, np.nan) for s in self.states], float) for k in keys}

    def summary(self) -> dict:
        t = self.table()
        out = {"steps": len(self.states)}
        for k in ("gravity_factor", "gamma_overlap", "Z_bulk", "dZ", "excess_per_grain", "packing_fraction",
                  "pressure", "rigidity_length"):
            if k in t:
                out[k] = t[k].tolist()
        out.update({f"fit_{k}": v for k, v in self.fit.items()})
        out.update(self.parameters)
        return out


def fit_delta_z(gamma, dZ, dZ_err=None) -> dict:
    """Fit ``δZ = A γ^β`` over the points with ``γ > 0`` and ``δZ > 0`` (weighted least squares in log space).

    Without errors the covariance is scaled by the residual variance (needs 3 points). Returns the fit's
    ``A``, ``beta``, ``beta_err``, ``chi2``, ``dof`` and ``n_points``, or NaNs if too few points qualify.
    """
    g = np.asarray(gamma, float)
    z = np.asarray(dZ, float)
    ok = (g > 0) & (z > 0) & np.isfinite(g) & np.isfinite(z)
    err = None if dZ_err is None else np.asarray(dZ_err, float)[ok]
    need = 3 if err is None else 2
    if ok.sum() < need:
        return {"A": float("nan"), "beta": float("nan"), "beta_err": float("nan"), "n_points": int(ok.sum())}
    f = power_law_fit(g[ok], z[ok], err).as_dict()
    f["n_points"] = int(ok.sum())
    return f


def gravity_factors_for_strains(strains, gamma_ref: float):
    """Gravity factors ``G_k = γ_k / γ_ref`` that aim a linear-contact pack at the strains ``γ_k``."""
    s = np.asarray(strains, float)
    if s.ndim != 1 or len(s) == 0 or np.any(~(s > 0)):
        raise InputError(f"strain steps {strains!r}; expected a list of positive strains, e.g. 1e-4,1e-3,1e-2")
    if not gamma_ref > 0:
        raise InputError(f"the reference pack has strain {gamma_ref!r} (no overlapping contacts in the bulk): "
                         f"use --gravity-factors instead of --strain-steps")
    return s / gamma_ref


def _factors(ref_gamma, gravity_factors, strain_steps):
    if (gravity_factors is None) == (strain_steps is None):
        raise InputError("give exactly one of gravity_factors (e.g. 1,2,5,10) or strain_steps (e.g. 1e-3,1e-2)")
    if strain_steps is not None:
        return gravity_factors_for_strains(strain_steps, ref_gamma)
    f = np.asarray(gravity_factors, float)
    if f.ndim != 1 or len(f) == 0 or np.any(~(f > 0)) or np.any(~np.isfinite(f)):
        raise InputError(f"gravity factors {gravity_factors!r}; expected positive numbers, e.g. 1,2,5,10")
    return f


def compress_simulation(sim, reference: ContactNetwork, factors, *, margin: float = 3.0, rigidity: bool = True,
                        progress=None, max_steps=None) -> CompressionResult:
    """Compress the pack held by a live :class:`nullstress.engine.Simulation` by raising its gravity.

    ``reference`` is the settled state of ``sim`` (its metadata is the pack's). Step ``k`` sets gravity to
    ``g_0 G_k``, puts the settle state machine back to its viscous phase, settles to the engine's
    measured static criterion and extracts the network. The effective stiffness ``κ = k_n d / (m g)`` of
    step ``k`` is ``κ_0 / G_k``; both are recorded in the step's metadata.
    """
    md0 = dict(reference.metadata)
    g0 = float(md0.get("gravity", 1.0))
    kappa0 = float(md0.get("stiffness", np.nan))
    states, nets, rig, depth = [], [], [], []
    for k, G in enumerate(np.asarray(factors, float)):
        sim.set_gravity(g0 * G)
        sim.restart_settle(phase=2, extra_steps=max_steps)
        rep = sim.settle()
        md = {**md0, "gravity": g0 * G, "stiffness": kappa0 / G, "compression_gravity_factor": float(G),
              "compression_step": k, "lammps_steps": int(rep.steps)}
        net = sim.extract(metadata=md)
        st = compression_state(net, margin, first=reference)
        st["gravity_factor"] = float(G)
        if rigidity:
            try:
                rl = rigidity_length(net, margin=margin)
                st["rigidity_length"] = rl["length"]
                st["rigidity_length_measured"] = rl["length_measured"]
                rig.append(rl)
            except InputError:
                rig.append(None)
        try:
            depth.append(depth_profile(net, margin=margin))
        except InputError:
            depth.append(None)
        states.append(st)
        nets.append(net)
        if progress is not None:
            progress(k, len(factors), st)
    t = {key: np.array([s[key] for s in states]) for key in ("gamma_overlap", "dZ", "gamma_overlap_all", "dZ_global")}
    fit = fit_delta_z(t["gamma_overlap_all"], t["dZ_global"])
    fit.update({f"bulk_{k}": v for k, v in fit_delta_z(t["gamma_overlap"], t["dZ"]).items()})
    r0 = compression_state(reference, margin)
    params = {"margin": float(margin), "reference_gamma_overlap": r0["gamma_overlap"],
              "reference_gamma_overlap_all": r0["gamma_overlap_all"], "reference_dZ_global": r0["dZ_global"],
              "reference_gravity": g0, "reference_stiffness": kappa0, "dim": reference.dim,
              "friction": float(md0.get("friction", 0.0)), "grains": reference.n_grains,
              "seed": md0.get("seed", -1), "method": "gravity"}
    # pooled depth slabs of all steps: many strains from each pack (bulk Z - 2d against local strain)
    pg = np.concatenate([p["gamma"] for p in depth if p is not None] or [np.zeros(0)])
    pz = np.concatenate([p["dZ"] for p in depth if p is not None] or [np.zeros(0)])
    fit.update({f"slabs_{k}": v for k, v in fit_delta_z(pg, pz).items()})
    return CompressionResult(states, fit, rig, params, nets, depth)


def _pour_params(network: ContactNetwork):
    """The :class:`~nullstress.packing.pour.PourParams` recorded in a poured pack's metadata."""
    from dataclasses import fields
    from .packing.pour import PourParams
    md = network.metadata
    names = [f.name for f in fields(PourParams)]
    if "param_kappa" not in md or any(k not in md for k in ("dim", "grains", "seed")):
        raise InputError("the pack has no LAMMPS pour parameters in its metadata: compress needs a pack written "
                         "by 'nullstress pack' (in one process, --np 1)")
    return PourParams(**{k: md[k] for k in names if k in md})


def _load(network: ContactNetwork, log=None, max_steps=None):
    """A LAMMPS simulation holding ``network`` as stored, re-settled (static test only), and that reference
    state: ``(Simulation, ContactNetwork)`` (:func:`nullstress.packing.pour.load_session`)."""
    from .packing.pour import load_session
    _pour_params(network).validated()  # a pack with LAMMPS pour parameters, or a one-line error
    return load_session(network, log=log, phase=3, max_steps=max_steps)


def compress(network: ContactNetwork, *, gravity_factors=None, strain_steps=None, margin: float = 3.0,
             rigidity: bool = True, log=None, progress=None, max_steps=None) -> CompressionResult:
    """Compress a settled pack in steps and measure every step (paper §6.3).

    The pack is put into LAMMPS (loaded as stored, or its pour replayed and checked to reproduce it; see
    :func:`_load`), then compressed by :func:`compress_simulation`.

    Parameters
    ----------
    network : ContactNetwork
        A settled pack written by ``nullstress pack`` (its metadata carries the LAMMPS parameters).
    gravity_factors : sequence of float, optional
        Gravity at each step relative to the pack's (``> 0``).
    strain_steps : sequence of float, optional
        Target strains instead; turned into gravity factors by :func:`gravity_factors_for_strains`.
    margin : float
        Bulk margin in mean diameters.
    rigidity : bool
        Also run :func:`rigidity_length` on every state.
    log : path, optional
        LAMMPS log file.
    progress : callable, optional
        Called as ``progress(k, n, state)`` after each step.
    max_steps : int, optional
        Step budget of each re-settle (default: the pack's).

    Raises
    ------
    InputError
        For bad steps or a pack without protocol metadata; :class:`~nullstress.errors.SettleError` if a step
        does not reach the static criterion.
    """
    ref0 = compression_state(network, margin)
    factors = _factors(ref0["gamma_overlap_all"], gravity_factors, strain_steps)
    _pour_params(network)
    sim, ref = _load(network, log, max_steps)
    with sim:
        return compress_simulation(sim, ref, factors, margin=margin, rigidity=rigidity, progress=progress,
                                   max_steps=max_steps)


def pour_and_compress(params=None, *, gravity_factors=None, strain_steps=None, margin: float = 3.0,
                      rigidity: bool = True, log=None, progress=None, **kw):
    """Pour a pack (:func:`nullstress.packing.pour.pour` parameters) and compress it in the same LAMMPS run.

    Returns ``(reference_network, CompressionResult)``. Contact history (friction) is kept throughout.
    """
    import tempfile
    from pathlib import Path

    from .packing import pour as _pour

    p = (params or _pour.PourParams(**kw)).validated()
    with tempfile.TemporaryDirectory(prefix="nullstress-compress-") as tmp:
        logp = Path(log) if log else Path(tmp) / "log.lammps"
        with _pour.pour_session(p, log=logp) as session:
            sim, ref = session.sim, session.network
            ref0 = compression_state(ref, margin)
            factors = _factors(ref0["gamma_overlap_all"], gravity_factors, strain_steps)
            res = compress_simulation(sim, ref, factors, margin=margin, rigidity=rigidity, progress=progress)
    return ref, res


def to_tree(result: CompressionResult, source: str = "") -> dict:
    """The HDF5 tree of a compression file (``io.write_h5(kind="compression")``), see ``nullstress compress``."""
    tree = {"attrs": {"source": str(source), **{k: v for k, v in result.parameters.items()}},
            "steps": {**result.table(), "attrs": {}},
            "fit": {"attrs": {k: v for k, v in result.fit.items()}}}
    rig = {}
    for k, r in enumerate(result.rigidity):
        if r is None:
            continue
        rig[f"step{k:03d}"] = {"sizes": r["sizes"], "M": r["M"], "N_ext": r["N_ext"], "N_0": r["N_0"],
                              "windows": r["windows"],
                              "attrs": {"dZ": r["dZ"], "length": r["length"], "length_measured": r["length_measured"],
                                        "a": r["a"], "b": r["b"]}}
    if rig:
        tree["rigidity"] = rig
    dep = {f"step{k:03d}": {**p, "attrs": {}} for k, p in enumerate(result.depth or []) if p is not None}
    if dep:
        tree["depth"] = dep
    return tree
