"""Contact statistics of a pack: near-contact gaps, ``Z(h)``, sliding, force distribution, power laws.

The near-contact structure is what the paper's §6.3 estimate of compression-induced contacts rests on:
compressing a pack by a strain ``γ`` closes the gaps ``h = r_ij - R_i - R_j`` that are smaller than about
``γ (R_i + R_j)``, so the extra contacts per grain follow from the pair correlation at contact,
``δZ ≈ 6 φ g(2R) γ`` in 3D. This module measures the gaps and their pair correlation, the cumulative number
of near contacts ``Z(h)``, the affine prediction of ``δZ(γ)`` they imply, and the friction statistics of
§6.2 (sliding fraction, force distribution). Everything takes a :class:`~nullstress.network.ContactNetwork`
and returns plain arrays or a result object; nothing here runs LAMMPS.

Conventions are those of ``docs/conventions.md``. Lengths are in LAMMPS ``lj`` units (mean diameter ~ 1).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from math import gamma as _gamma_fn, pi

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError
from .network import ContactNetwork
from .regions import counting_box
from .stats import PowerLawFit, power_law_fit  # noqa: F401 - re-exported (the fit lives in stats)

__all__ = ["GapPairs", "NearContacts", "gap_pairs", "near_contacts", "predicted_delta_z",
           "sliding_statistics", "force_distribution", "power_law_fit", "PowerLawFit", "bulk_region",
           "contact_statistics", "depth_normalised_forces", "unit_ball_volume", "unit_sphere_area"]


# ---------------------------------------------------------------------------------------------- geometry
def unit_ball_volume(d: int) -> float:
    """Volume of the unit ball in ``d`` dimensions (π in 2D, 4π/3 in 3D)."""
    return pi ** (d / 2) / _gamma_fn(d / 2 + 1)


def unit_sphere_area(d: int) -> float:
    """Surface of the unit sphere in ``d`` dimensions, ``d`` times the ball volume (2π in 2D, 4π in 3D)."""
    return d * unit_ball_volume(d)


def _grain_volumes(network: ContactNetwork) -> np.ndarray:
    return unit_ball_volume(network.dim) * network.radii ** network.dim


def bulk_region(network: ContactNetwork, margin: float = 3.0) -> dict:
    """The bulk grains and their number density and packing fraction (:func:`nullstress.regions.bulk_region`).

    Returns
    -------
    dict with ``mask`` (N,) bool, ``n_bulk``, ``volume`` (the bulk region's volume ``n_bulk / n``),
    ``number_density`` ``n`` (grains per unit volume, counted in :func:`nullstress.regions.counting_box`) and
    ``packing_fraction``; the last three are NaN if fewer than 4 grains are in the bulk.
    """
    cb = counting_box(network, margin)
    n = cb["number_density"]
    vol = cb["n_bulk"] / n if np.isfinite(n) and n > 0 else float("nan")
    return {"mask": cb["mask"], "n_bulk": cb["n_bulk"], "volume": vol, "number_density": n,
            "packing_fraction": cb["packing_fraction"]}


# ---------------------------------------------------------------------------------------------- gaps
@dataclass(frozen=True)
class GapPairs:
    """Neighbouring grain pairs with their surface gaps.

    Attributes
    ----------
    pairs : (P, 2) int64
        Row indices ``i < j``.
    gaps : (P,) float
        ``h = |x_j - x_i| - R_i - R_j`` (minimum image); negative for overlapping grains.
    sigmas : (P,) float
        Contact distance ``R_i + R_j``.
    in_network : (P,) bool
        Whether the pair is one of ``network.pairs`` (a force-bearing contact).
    h_max : float
        Every pair with ``h <= h_max`` is listed.
    """

    pairs: np.ndarray
    gaps: np.ndarray
    sigmas: np.ndarray
    in_network: np.ndarray
    h_max: float

    @property
    def closing_strains(self) -> np.ndarray:
        """(P,) the affine (uniform) compressive strain that brings each pair into contact.

        Under ``x -> (1 - γ) x`` the centre distance ``σ + h`` becomes ``(1 - γ)(σ + h)``, which reaches
        ``σ`` at ``γ = h / (σ + h)``. Zero for pairs that already touch.
        """
        return np.clip(self.gaps / (self.sigmas + self.gaps), 0.0, None)


def gap_pairs(network: ContactNetwork, h_max: float = 0.5) -> GapPairs:
    """All grain pairs whose surface gap ``h = r_ij - R_i - R_j`` is at most ``h_max`` (lj lengths).

    A KD-tree (``scipy.spatial.cKDTree``) with a toroidal ``boxsize`` in the periodic directions finds the
    pairs in ``O(N log N)``; non-periodic directions get a box long enough that nothing wraps. Fixed grains
    are included (they are neighbours like any other).

    Raises
    ------
    InputError
        If ``h_max`` is negative or not finite.
    """
    if not np.isfinite(h_max) or h_max < 0:
        raise InputError(f"h_max={h_max!r}; expected a finite gap >= 0 in lj lengths (e.g. 0.5)")
    x = np.asarray(network.positions, float)
    M, d = x.shape
    if M < 2:
        z = np.zeros(0)
        return GapPairs(np.zeros((0, 2), np.int64), z, z, np.zeros(0, bool), float(h_max))
    R = network.radii
    rcut = 2.0 * R.max() + h_max
    L = network.box_hi - network.box_lo
    per = np.asarray(network.periodic, bool)
    # Shift into [0, L) in periodic directions; elsewhere pad so that the torus never closes within rcut.
    y = x - network.box_lo
    lo_np = y.min(axis=0)
    y = np.where(per, np.mod(y, L), y - lo_np)
    span = y.max(axis=0)
    box = np.where(per, L, span + 2.0 * rcut + 1.0)
    y = np.where(per, np.where(y >= box, 0.0, y), y)  # mod can return L for -0.0
    tree = cKDTree(y, boxsize=box)
    pr = tree.query_pairs(rcut, output_type="ndarray").astype(np.int64)
    if len(pr) == 0:
        z = np.zeros(0)
        return GapPairs(np.zeros((0, 2), np.int64), z, z, np.zeros(0, bool), float(h_max))
    pr.sort(axis=1)
    dv = x[pr[:, 1]] - x[pr[:, 0]]
    dv = network.minimum_image(dv)
    sig = R[pr[:, 0]] + R[pr[:, 1]]
    h = np.linalg.norm(dv, axis=1) - sig
    keep = h <= h_max
    pr, h, sig = pr[keep], h[keep], sig[keep]
    # membership in network.pairs by a single integer key per pair
    key = pr[:, 0] * M + pr[:, 1]
    nkey = network.pairs[:, 0].astype(np.int64) * M + network.pairs[:, 1]
    inn = np.isin(key, nkey)
    order = np.argsort(key)
    return GapPairs(pr[order], h[order], sig[order], inn[order], float(h_max))


@dataclass(frozen=True)
class NearContacts:
    """Near-contact structure of the bulk of a pack (result of :func:`near_contacts`).

    Attributes
    ----------
    h_edges : (B+1,) float
        Gap bin edges, from 0 to ``h_max`` (lj lengths).
    g : (B,) float
        Pair correlation of the gaps per bin, normalised so that an ideal gas of the same number density
        gives 1 (see Notes).
    Z_cumulative : (B+1,) float
        ``Z(h)``: mean number, per bulk grain, of contacts (network contacts and wall contacts) plus
        non-contact neighbours with gap ``<= h``, at each edge. ``Z_cumulative[0]`` is the contact number.
    Z_contacts : float
        Mean coordination of the bulk grains (walls counted), ``Z(0)``.
    n_bulk : int
    number_density, packing_fraction, mean_diameter : float
    dim : int
    closing_strains : (K,) float
        Sorted affine closing strains of the open near pairs that touch a bulk grain, each weighted
        as in ``Z(h)`` (see :meth:`affine_delta_z`).
    closing_weights : (K,) float
    n_unloaded_overlaps : int
        Overlapping pairs (``h <= 0``) that touch a bulk grain but are not force-bearing contacts of the
        network; left out of ``g`` and ``Z(h)``. Zero for a LAMMPS pack with a consistent contact list.
    """

    h_edges: np.ndarray
    g: np.ndarray
    Z_cumulative: np.ndarray
    Z_contacts: float
    n_bulk: int
    number_density: float
    packing_fraction: float
    mean_diameter: float
    dim: int
    closing_strains: np.ndarray = field(repr=False)
    closing_weights: np.ndarray = field(repr=False)
    n_unloaded_overlaps: int = 0

    @property
    def h_centres(self) -> np.ndarray:
        return 0.5 * (self.h_edges[1:] + self.h_edges[:-1])

    def g_contact(self, window: float | None = None) -> float:
        """``g(2R)``: the gap pair correlation averaged over ``0 < h <= window`` (default: the first bin).

        In jammed packs ``g`` diverges as ``h -> 0+`` (roughly ``h^{-1/2}``), so this number depends on the
        window; quote it with the window.
        """
        w = self.h_edges[1] if window is None else float(window)
        k = max(1, int(np.searchsorted(self.h_edges, w * (1 + 1e-12), side="right")) - 1)
        dh = np.diff(self.h_edges[: k + 1])
        return float((self.g[:k] * dh).sum() / dh.sum())

    def affine_delta_z(self, gamma) -> np.ndarray:
        """Affine prediction of the extra contacts per bulk grain at strain ``γ``.

        Counts the open neighbours whose closing strain ``h / (σ + h)`` is at most ``γ``: the contacts an
        affine compression by ``γ`` would create. Valid while ``γ (σ + h) <= h_max``.
        """
        gam = np.asarray(gamma, float)
        cw = np.concatenate([[0.0], np.cumsum(self.closing_weights)])
        return cw[np.searchsorted(self.closing_strains, gam, side="right")] / max(self.n_bulk, 1)

    def table(self) -> dict:
        """The near-contact table: bin edges and centres, ``g(h)``, ``Z(h)`` at the upper edges."""
        return {"h_lo": self.h_edges[:-1], "h_hi": self.h_edges[1:], "g": self.g,
                "Z_cumulative": self.Z_cumulative[1:]}


def near_contacts(network: ContactNetwork, h_max: float = 0.2, bins: int = 10, margin: float = 3.0,
                  gaps: GapPairs | None = None) -> NearContacts:
    """Gap distribution ``g(h)`` and cumulative near contacts ``Z(h)`` of the bulk grains.

    Parameters
    ----------
    network : ContactNetwork
    h_max : float
        Largest gap, lj lengths.
    bins : int
        Number of equal gap bins on ``(0, h_max]``.
    margin : float
        Bulk margin in mean diameters (:meth:`ContactNetwork.bulk_mask`).
    gaps : GapPairs, optional
        Precomputed :func:`gap_pairs` with ``h_max`` at least this one.

    Notes
    -----
    A pair ``(i, j)`` with one grain in the bulk counts once for that grain (twice if both are in the
    bulk), so ``Z(h)`` is a per-bulk-grain neighbour count. The pair correlation at gap ``h`` divides the
    counted neighbours per bulk grain in ``[h, h + dh)`` by the ideal-gas expectation
    ``n s_d (σ_ij + h)^{d-1} dh`` (``n`` bulk number density, ``s_d`` the unit sphere area, 2π in 2D and 4π
    in 3D); each pair carries its own ``σ_ij = R_i + R_j``, which makes the normalisation exact for
    polydisperse packs of uncorrelated grains. Network contacts (force-bearing) and wall contacts make
    ``Z(0)``; overlapping pairs without force are left out and counted in ``n_unloaded_overlaps``.
    """
    if bins < 1:
        raise InputError(f"bins={bins}; expected a positive number of gap bins")
    if gaps is None or gaps.h_max < h_max:
        gaps = gap_pairs(network, h_max)
    reg = bulk_region(network, margin)
    b = reg["mask"]
    nb = int(b.sum())
    d = network.dim
    edges = np.linspace(0.0, h_max, bins + 1)
    z = network.coordination()
    Z0 = float(z[b].mean()) if nb else float("nan")
    open_ = ~gaps.in_network & (gaps.gaps > 0) & (gaps.gaps <= h_max)
    # overlapping pairs that carry no force (a contact threshold or an unphysical file) are set aside
    n_odd = int((~gaps.in_network & (gaps.gaps <= 0) & (b[gaps.pairs[:, 0]] | b[gaps.pairs[:, 1]])).sum())
    p, h, s = gaps.pairs[open_], gaps.gaps[open_], gaps.sigmas[open_]
    wgt = b[p[:, 0]].astype(float) + b[p[:, 1]]      # bulk ends of each pair
    hc = h
    counts = np.histogram(hc, edges, weights=wgt)[0]
    n = reg["number_density"]
    ideal = n * unit_sphere_area(d) * (s + hc) ** (d - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        gh = np.histogram(hc, edges, weights=wgt / ideal)[0] / (nb * np.diff(edges))
        Zc = Z0 + np.concatenate([[0.0], np.cumsum(counts)]) / nb
    cs = gaps.closing_strains[open_]
    o = np.argsort(cs, kind="stable")
    return NearContacts(edges, gh, Zc, Z0, nb, n, reg["packing_fraction"], network.mean_diameter, d,
                        cs[o], wgt[o], n_odd)


def predicted_delta_z(phi, g_contact, gamma, dim: int, convention: str = "paper"):
    """The §6.3 estimate of compression-induced contacts per grain, ``δZ = c_d φ g(2R) γ``.

    Parameters
    ----------
    phi, g_contact, gamma : float or array
        Packing fraction, pair correlation at contact, strain.
    dim : int
    convention : {"paper", "shell"}
        ``"shell"``: count the neighbours in the shell that an affine strain ``γ`` closes (see Notes),
        ``c_d = d 2^d``: 8 in 2D, 24 in 3D. ``"paper"``: the paper's coefficient 6 in 3D and its 2D
        analogue 2, i.e. ``c_d = d 2^{d-2}``.

    Notes
    -----
    Paper §6.3. Neighbours of a grain at centre distance in ``[2R, 2R + δr]`` number
    ``n g(2R) s_d (2R)^{d-1} δr`` with ``n = φ / (v_d R^d)``, ``v_d`` the unit-ball volume and
    ``s_d = d v_d`` the unit-sphere area. Hence ``δZ = d 2^{d-1} φ g(2R) δr / R``: ``12 φ g δr/R`` in 3D
    and ``4 φ g δr/R`` in 2D. A strain ``γ`` shortens a contact distance ``2R`` by ``δr = 2Rγ``, giving
    ``24 φ g γ`` (3D) and ``8 φ g γ`` (2D): the ``"shell"`` convention. The paper writes
    ``δZ = 6 φ g(2R) δr / R ≈ 4 γ`` with ``δr / R = γ``, a coefficient one quarter of the shell count;
    the ``"paper"`` convention keeps that ratio in 2D, ``2 φ g(2R) γ``. For disks at ``φ ≈ 0.82`` with
    ``g ≈ 1`` this is ``≈ 1.6 γ`` (paper) or ``≈ 6.6 γ`` (shell), against ``≈ 4 γ`` (paper) in 3D.
    """
    if dim not in (2, 3):
        raise InputError(f"dim={dim}; expected 2 or 3")
    if convention == "shell":
        c = dim * 2.0 ** dim
    elif convention == "paper":
        c = dim * 2.0 ** (dim - 2)
    else:
        raise InputError(f"convention={convention!r}; expected 'paper' or 'shell'")
    return c * np.asarray(phi, float) * np.asarray(g_contact, float) * np.asarray(gamma, float)


# ---------------------------------------------------------------------------------------------- friction
def sliding_statistics(network: ContactNetwork, mu: float | None = None, threshold: float = 0.99,
                       tol: float = 1e-9) -> dict:
    """Fraction of sliding contacts ``|t| >= threshold μ f`` and the Coulomb check ``|t| <= μ f`` (§6.2).

    Only force-bearing grain-grain contacts (``f > 0``) count. ``μ`` defaults to
    ``network.metadata["friction"]``.

    Returns
    -------
    dict with ``mu``, ``n_loaded`` (contacts with ``f > 0``), ``n_sliding``, ``sliding_fraction``,
    ``near_coulomb_fraction`` (``|t| >= 0.9 μ f``), ``max_coulomb_ratio`` (``max |t| / (μ f)``; NaN for μ = 0), ``max_tangential_over_normal``
    (``max |t| / f``), ``n_coulomb_violations`` (``|t| > μ f (1 + tol) + tol·<f>``).

    Notes
    -----
    For ``μ = 0`` no contact can carry a tangential force; the sliding fraction is 0 by definition, and a
    non-zero tangential force is counted as a Coulomb violation.
    """
    if mu is None:
        if "friction" not in network.metadata:
            raise InputError("the network has no metadata 'friction': pass mu= explicitly")
        mu = network.metadata["friction"]
    mu = float(mu)
    if not np.isfinite(mu) or mu < 0:
        raise InputError(f"mu={mu!r}; expected a friction coefficient >= 0")
    f = network.normal_forces
    t = np.linalg.norm(network.tangential_forces, axis=1)
    load = f > 0
    fl, tl = f[load], t[load]
    n = int(load.sum())
    fmean = float(fl.mean()) if n else 1.0
    viol = tl > mu * fl * (1 + tol) + tol * fmean
    if mu > 0:
        slide = tl >= threshold * mu * fl
        ratio = float((tl / (mu * fl)).max()) if n else float("nan")
    else:
        slide = np.zeros(n, bool)
        ratio = float("nan")
    near = (tl >= 0.9 * mu * fl) if mu > 0 else np.zeros(n, bool)
    return {"mu": mu, "n_loaded": n, "n_sliding": int(slide.sum()),
            "sliding_fraction": float(slide.mean()) if n else float("nan"),
            "near_coulomb_fraction": float(near.mean()) if n else float("nan"),
            "max_coulomb_ratio": ratio,
            "max_tangential_over_normal": float((tl / fl).max()) if n else float("nan"),
            "n_coulomb_violations": int(viol.sum())}


def force_distribution(forces, bins: int = 30, x_max: float | None = None, tail_from: float = 1.0) -> dict:
    """``P(f / <f>)`` as a normalised histogram, with its tail fitted as ``P ∝ exp(-β x)``.

    Parameters
    ----------
    forces : (K,) float
        Normal force magnitudes; only ``f > 0`` count.
    bins : int
    x_max : float, optional
        Upper edge of the histogram in units of ``<f>`` (default: the largest force).
    tail_from : float
        The fit uses ``x = f / <f> > tail_from``.

    Returns
    -------
    dict with ``x_edges``, ``P`` (density, integrates to the fraction of forces below ``x_max``),
    ``mean_force``, ``tail_rate`` ``β`` with its standard error ``tail_rate_err``, ``n_tail``.

    Notes
    -----
    The tail rate is the maximum-likelihood estimate for an exponential excess over ``tail_from``:
    ``β = 1 / mean(x - x0)``, standard error ``β / sqrt(n_tail)``; it needs no binning.
    """
    f = np.asarray(forces, float)
    f = f[f > 0]
    if len(f) == 0:
        raise InputError("force_distribution: no positive forces; expected a loaded pack")
    fm = float(f.mean())
    x = f / fm
    top = float(x.max()) if x_max is None else float(x_max)
    edges = np.linspace(0.0, top, bins + 1)
    P = np.histogram(x, edges)[0] / (len(x) * np.diff(edges))
    ex = x[x > tail_from] - tail_from
    if len(ex) >= 2 and ex.mean() > 0:
        beta = 1.0 / ex.mean()
        err = beta / np.sqrt(len(ex))
    else:
        beta = err = float("nan")
    return {"x_edges": edges, "P": P, "mean_force": fm, "tail_rate": float(beta),
            "tail_rate_err": float(err), "n_tail": int(len(ex)), "tail_from": float(tail_from)}


def depth_normalised_forces(network: ContactNetwork, slab: float = 2.0, margin: float = 3.0) -> np.ndarray:
    """Bulk contact forces divided by the mean force of their depth slab, ``f / <f>(z)``.

    Under gravity the mean force grows with depth, so the global ``P(f / <f>)`` mixes depths; dividing each
    force by the mean over contacts whose midpoint lies in the same horizontal slab (``slab`` mean diameters
    thick) gives the distribution at fixed pressure. Only contacts touching a bulk grain are used.
    """
    if not slab > 0:
        raise InputError(f"slab={slab!r}; expected a slab thickness > 0 in mean diameters")
    b = network.bulk_mask(margin)
    i, j = network.pairs[:, 0], network.pairs[:, 1]
    use = (b[i] | b[j]) & (network.normal_forces > 0)
    if not use.any():
        return np.zeros(0)
    z = network.positions[i, -1] + 0.5 * network.branch_vectors[:, -1]
    k = np.floor((z[use] - z[use].min()) / (slab * network.mean_diameter)).astype(np.int64)
    f = network.normal_forces[use]
    mean = np.bincount(k, weights=f) / np.maximum(np.bincount(k), 1)
    return f / mean[k]


# ---------------------------------------------------------------------------------------------- summary
def contact_statistics(network: ContactNetwork, *, margin: float = 3.0, h_max: float = 0.2, bins: int = 10,
                       mu: float | None = None) -> dict:
    """Everything ``nullstress contacts`` prints: counts, bulk Z, excess, sliding, φ, P(f) tail, g, Z(h).

    Returns
    -------
    dict
        Scalars ``Z_bulk``, ``excess_per_grain`` (``(N_c + N_w - d M) / M``, §2), ``sliding_fraction``,
        ``packing_fraction`` (bulk, the unbiased counting box of :func:`bulk_region`), ``tail_rate`` (rate
        ``β`` of ``P(x) ∝ e^{-β x}`` for ``x = f / <f>(z) > 1``, bulk forces over their depth slab's mean,
        :func:`depth_normalised_forces`; ``tail_rate_global`` with the global mean), ``friction``, ``g_contact`` (first gap bin), ``tail_rate`` ... and under
        ``"near_contacts"`` the table of :meth:`NearContacts.table`, under ``"force_distribution"`` the
        histogram.
    """
    c = network.counts()
    bs = network.bulk_stats(margin)
    reg = bulk_region(network, margin)
    out = {"dim": network.dim, "grains": c["grains"], "contacts": c["contacts"], "wall_contacts": c["wall_contacts"],
           "Z": c["Z"], "Z_bulk": bs["Z_bulk"], "bulk_grains": bs["bulk_grains"],
           "excess_per_grain": c["excess_per_grain"], "packing_fraction": reg["packing_fraction"],
           "number_density": reg["number_density"]}
    md = network.metadata
    for k in ("friction", "stiffness", "k_n", "gravity", "seed"):
        if k in md:
            out[k] = md[k]
    if mu is None and "friction" not in md:
        mu = 0.0 if not np.any(network.tangential_forces) else None
    if mu is None and "friction" not in md:
        raise InputError("the network has tangential forces but no metadata 'friction': pass mu explicitly")
    sl = sliding_statistics(network, mu)
    out.update({"sliding_fraction": sl["sliding_fraction"], "n_sliding": sl["n_sliding"],
                "near_coulomb_fraction": sl["near_coulomb_fraction"],
                "max_coulomb_ratio": sl["max_coulomb_ratio"], "n_coulomb_violations": sl["n_coulomb_violations"]})
    nc = near_contacts(network, h_max=h_max, bins=bins, margin=margin)
    out["g_contact"] = nc.g_contact()
    out["g_contact_window"] = float(nc.h_edges[1])
    out["Z_near_at_h_max"] = float(nc.Z_cumulative[-1])
    if network.n_contacts and np.any(network.normal_forces > 0):
        fg = force_distribution(network.normal_forces)
        out.update({"mean_force": fg["mean_force"], "tail_rate_global": fg["tail_rate"],
                    "tail_rate_global_err": fg["tail_rate_err"]})
        loc = depth_normalised_forces(network, margin=margin)
        fd = force_distribution(loc) if len(loc) else fg
        out.update({"tail_rate": fd["tail_rate"], "tail_rate_err": fd["tail_rate_err"], "n_tail": fd["n_tail"]})
        out["force_distribution"] = {"x_edges": fd["x_edges"], "P": fd["P"]}
    out["near_contacts"] = nc.table()
    return out
