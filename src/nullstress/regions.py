"""Where averages are taken: boxes, slabs, the bulk, kernels; one bulk region with one volume.

A :class:`Region` gives every grain a weight (its centre in the region), a volume, and a rule for weighting
contacts (the fraction of the branch inside a box, the kernel's line integral along it, or the mean of the
two grains' weights). Averages over a region are ``(1/V) Σ w (...)``: the paper's ``ρ = Σ w / V`` and its
stress ``(1/V) Σ_c w_c P_c^i l_c^j`` (§4, Eqs. (sigma.of.n), (tau)).

The bulk (:func:`bulk_region`) is the one region that ``meanfield`` (``ρ``, ``τ``, the mean-field and Love
stresses), ``contacts`` (number density, packing fraction) and ``compression`` (bulk pressure) share. Its
grains are :meth:`ContactNetwork.bulk_mask`; its number density is measured in the counting box of
:func:`counting_box`; and its volume is ``V = n_bulk / n``, the bulk grains' number over that density (the
volume those grains occupy, the sum of their Voronoi cells on average), so that ``ρ`` of the mean field is
the number density of the contact statistics, for the same pack, exactly.

Kernels (``"gaussian"``, ``"lucy"``) are the weight functions of kernel regions and of the coarse-grained
fields of :mod:`nullstress.stress`. This module imports only ``network`` and ``errors``: ``stress`` and
``meanfield`` both build on it, and neither imports the other's private parts.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .network import ContactNetwork, minimum_image

__all__ = ["KERNELS", "kernel_value", "kernel_cutoff", "Region", "box_region", "slab_regions", "bulk_region",
           "counting_box", "kernel_region", "region_contact_weights", "all_region"]

KERNELS = ("gaussian", "lucy")


# ---------------------------------------------------------------------------------------------- kernels
def kernel_cutoff(width: float, kernel: str = "gaussian") -> float:
    """Support radius of the kernel: ``4w`` for the (shifted) Gaussian, ``2w`` for Lucy."""
    _check_kernel(kernel, width)
    return 4.0 * width if kernel == "gaussian" else 2.0 * width


def _check_kernel(kernel, width):
    if kernel not in KERNELS:
        raise InputError(f"kernel {kernel!r} not recognised; it must be one of {', '.join(KERNELS)}")
    if not (np.isfinite(width) and width > 0):
        raise InputError(f"coarse-graining width must be a positive number; got {width!r}")


def kernel_value(r, width: float, dim: int, kernel: str = "gaussian"):
    """The continuous kernel ``φ(r)`` (normalised to integrate to 1 over ``R^d``, zero beyond the cutoff).

    The Gaussian is shifted down by its value at the cutoff ``4w`` so that it is continuous there (a
    jump, as in a plain truncation at ``3w``, spoils finite-difference divergences as ``h -> 0``); the
    shift and the truncation change its mass by ``~1e-3``, which the discrete kernels used for the fields
    and :func:`kernel_region` remove by renormalising.
    """
    _check_kernel(kernel, width)
    r = np.asarray(r, float)
    c = kernel_cutoff(width, kernel)
    if kernel == "gaussian":
        out = (2 * np.pi * width**2) ** (-dim / 2) * (np.exp(-0.5 * (r / width) ** 2) - np.exp(-0.5 * (c / width) ** 2))
    else:  # Lucy (1977), as in MercuryCG
        q = r / c
        norm = 5.0 / (np.pi * c**2) if dim == 2 else 105.0 / (16.0 * np.pi * c**3)
        out = norm * (1 + 3 * q) * (1 - q) ** 3
    return np.where(r < c, out, 0.0)


def _quadrature(q):
    """Gauss–Legendre points ``s`` in [0, 1] and weights (summing to 1) for line integrals along branches."""
    x, w = np.polynomial.legendre.leggauss(int(q))
    return 0.5 * (x + 1), 0.5 * w


# ---------------------------------------------------------------------------------------------- regions
@dataclass(frozen=True)
class Region:
    """Where an average is taken: grain weights, a volume, and how contacts are weighted.

    Attributes
    ----------
    name : str
    weights : (N,) float
        Weight of each grain (its centre) in the region: 0/1 for boxes and masks, ``φ(x_a - centre)`` for
        kernels (then ``volume`` is 1 and averages are densities).
    volume : float
    lo, hi : (d,) or None
        For box regions: each contact is weighted by the fraction of its branch inside the box.
    centre, width, kernel : for kernel regions: contacts weighted by the line integral of the kernel.
    """

    name: str
    weights: np.ndarray
    volume: float
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    centre: np.ndarray | None = None
    width: float | None = None
    kernel: str = "gaussian"
    kernel_norm: float = 1.0
    period: np.ndarray | None = None

    def contact_weights(self, starts, branches, quadrature=8):
        """(K,) weight of each segment ``starts -> starts + branches`` in the region."""
        if self.lo is not None:
            return _box_fraction(starts, branches, self.lo, self.hi)
        if self.centre is not None:
            s, w = _quadrature(quadrature)
            pts = starts[None] + s[:, None, None] * branches[None]
            phi = kernel_value(np.linalg.norm(_min_image(pts - self.centre, self.period), axis=-1), self.width,
                               starts.shape[1], self.kernel)
            return (w[:, None] * phi).sum(axis=0) / self.kernel_norm
        raise InputError(f"region {self.name!r} has grain weights only; use region_contact_weights")


def _min_image(dx, period):
    """:func:`~nullstress.network.minimum_image` with ``period`` the box length in periodic directions and
    ``inf`` elsewhere (how a :class:`Region` stores it)."""
    if period is None:
        return dx
    return minimum_image(dx, np.where(np.isfinite(period), period, 1.0), np.isfinite(period))


def _box_fraction(a, l, lo, hi):
    """Fraction of each segment ``a + s l`` (``0 <= s <= 1``) inside the box ``[lo, hi)`` (Liang–Barsky)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t0 = (lo - a) / l
        t1 = (hi - a) / l
    tmin = np.where(l == 0, np.where((a >= lo) & (a < hi), -np.inf, np.inf), np.minimum(t0, t1))
    tmax = np.where(l == 0, np.where((a >= lo) & (a < hi), np.inf, -np.inf), np.maximum(t0, t1))
    enter = np.clip(tmin.max(axis=1), 0, 1)
    leave = np.clip(tmax.min(axis=1), 0, 1)
    return np.maximum(leave - enter, 0.0)


def box_region(network: ContactNetwork, lo, hi, name="box") -> Region:
    """Grains with centres in ``[lo, hi)``, contacts by the fraction of their branch inside."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    if lo.shape != (network.dim,) or hi.shape != (network.dim,) or np.any(hi <= lo):
        raise InputError(f"box region needs lo < hi, each of shape ({network.dim},); got lo={lo}, hi={hi}")
    x = network.positions
    w = (np.all((x >= lo) & (x < hi), axis=1) & ~network.fixed).astype(float)
    vol = float(np.prod(hi - lo))
    # a region spanning a periodic direction has no edge there: branches crossing the seam count in full
    span = network.periodic & (lo <= network.box_lo) & (hi >= network.box_hi)
    lo = np.where(span, -np.inf, lo)
    hi = np.where(span, np.inf, hi)
    return Region(name, w, vol, lo=lo, hi=hi)


def slab_regions(network: ContactNetwork, n_slabs: int = 4, lo=None, hi=None) -> list:
    """``n_slabs`` horizontal slabs of equal thickness spanning the box horizontally.

    Vertically they span ``[lo, hi)``, by default from the lowest to the highest free-grain centre (the
    top bound nudged up so that the top grains are included).
    """
    v = network.vertical
    free = ~network.fixed
    if int(n_slabs) < 1 or not free.any():
        raise InputError(f"n_slabs={n_slabs}; expected >= 1 and a network with free grains")
    z = network.positions[free, v]
    lo = z.min() if lo is None else float(lo)
    hi = z.max() + 1e-9 * max(1.0, abs(z.max())) if hi is None else float(hi)
    edges = np.linspace(lo, hi, int(n_slabs) + 1)
    out = []
    for k in range(int(n_slabs)):
        blo = np.array(network.box_lo, float)
        bhi = np.array(network.box_hi, float)
        blo[v], bhi[v] = edges[k], edges[k + 1]
        out.append(box_region(network, blo, bhi, name=f"slab{k}"))
    return out


def kernel_region(network: ContactNetwork, centre, width: float, kernel: str = "gaussian") -> Region:
    """Grains weighted by ``φ(x_a - centre)``: averages become local densities (volume 1)."""
    centre = np.asarray(centre, float)
    _check_kernel(kernel, width)
    # renormalise for the truncated tail so that a uniform medium gives the exact density
    r = kernel_cutoff(width, kernel)
    q = np.linspace(0, r, 4001)
    shell = 2 * np.pi * q if network.dim == 2 else 4 * np.pi * q**2
    norm = float(np.trapezoid(kernel_value(q, width, network.dim, kernel) * shell, q))
    period = np.where(network.periodic, network.box_hi - network.box_lo, np.inf)
    if np.any(network.periodic & (2 * r >= period)):
        raise InputError(f"kernel cutoff {r:g} reaches round the periodic box {period}: use a smaller width")
    dist = np.linalg.norm(_min_image(network.positions - centre, period), axis=1)
    w = kernel_value(dist, width, network.dim, kernel) / norm
    w = np.where(network.fixed, 0.0, w)
    return Region("kernel", w, 1.0, centre=centre, width=float(width), kernel=kernel, kernel_norm=norm,
                  period=period)


def region_contact_weights(network: ContactNetwork, region: Region, starts, branches, grains=None):
    """Contact weights: box fraction, kernel line integral, or the mean of the two grains' weights."""
    if region.lo is not None or region.centre is not None:
        return region.contact_weights(starts, branches)
    i, j = grains
    wj = np.where(j >= 0, region.weights[np.maximum(j, 0)], region.weights[i])
    return 0.5 * (region.weights[i] + wj)



# ---------------------------------------------------------------------------------------------- the bulk
def counting_box(network: ContactNetwork, margin: float = 3.0) -> dict:
    """The bulk grains and the box in which their number density is counted:
    :meth:`ContactNetwork.counting_box` (the same numbers as :meth:`ContactNetwork.bulk_stats`)."""
    return network.counting_box(margin)


def bulk_region(network: ContactNetwork, margin: float = 3.0) -> Region:
    """The bulk: free grains at least ``margin`` diameters from walls, floor and free surface.

    Its volume is ``n_bulk / n`` with ``n`` the number density of :func:`counting_box`, so that the
    region's ``ρ = n_bulk / V`` is that number density. Contacts count by the mean of the weights of their
    two grains (the Love–Weber half-and-half partition), so a contact between a bulk grain and an outside
    one counts one half, as the volume of the bulk grains holds half of it.

    A pack too small for a counting box (fewer than 4 bulk grains, e.g. a few lattice cells) falls back to
    every free grain when fewer than two are bulk, and to the bounding box of the centres widened by one
    mean spacing ``(V_bbox / n)^{1/d}`` (an estimate with an error of one layer over the region size).
    """
    cb = counting_box(network, margin)
    b = cb["mask"]
    n = cb["number_density"]
    if np.isfinite(n) and n > 0:
        return Region("bulk", b.astype(float), float(b.sum() / n))
    if b.sum() < 2:
        b = ~network.fixed
    x = network.positions[b]
    ext = x.max(axis=0) - x.min(axis=0)
    ext = np.where(ext > 0, ext, network.mean_diameter)
    a = (np.prod(ext) / b.sum()) ** (1.0 / network.dim)
    return Region("bulk", b.astype(float), float(np.prod(ext + a)))


def all_region(network: ContactNetwork) -> Region:
    """Every free grain, over the whole simulation box."""
    return Region("all", (~network.fixed).astype(float), float(np.prod(network.box_hi - network.box_lo)))
