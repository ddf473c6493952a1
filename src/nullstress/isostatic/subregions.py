"""Maxwell counting in random compact subregions (paper §2)."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..network import ContactNetwork

__all__ = ["subregion_counts"]


def subregion_counts(network: ContactNetwork, radii, n_regions: int = 200, seed: int = 0, margin: float = 1.0):
    """Counting in random compact subregions (paper §2): ``N_0 = M' d - N_int`` against ``N_ext / 2``.

    Parameters
    ----------
    radii : sequence of float
        Region radii in mean diameters (discs in 2D, balls in 3D).
    n_regions : int
        Random regions per radius, centres uniform in the bulk (``network.bulk_mask(margin)``'s bounding box
        shrunk by the radius).
    seed : int

    Returns
    -------
    list of dict
        Per radius: ``r``, ``regions``, means of ``M'``, ``N_int``, ``N_ext``, ``N_0``, and mean and standard
        deviation of ``N_0 - N_ext / 2`` (zero on average for an isostatic pack, §2).
    """
    rng = np.random.default_rng(seed)
    d0 = network.mean_diameter
    d = network.dim
    bulk = network.bulk_mask(margin)
    if bulk.sum() < 2:
        raise InputError("subregion_counts: the pack has no bulk grains; use a larger pack or a smaller margin")
    lo = network.positions[bulk].min(axis=0)
    hi = network.positions[bulk].max(axis=0)
    free = ~network.fixed
    pi, pj = network.pairs[:, 0], network.pairs[:, 1]
    out = []
    for r in np.atleast_1d(radii):
        R = float(r) * d0
        a, b = lo + R, hi - R
        if np.any(b <= a):
            continue
        c = rng.uniform(a, b, size=(n_regions, d))
        rows = []
        for cc in c:
            dx = network.positions - cc
            dx = network.minimum_image(dx)
            ins = free & (np.einsum("ij,ij->i", dx, dx) <= R * R)
            ii, jj = ins[pi], ins[pj]
            Mp = int(ins.sum())
            Nint = int((ii & jj).sum())
            Next = int((ii ^ jj).sum() + ins[network.wall_grains].sum())
            rows.append((Mp, Nint, Next, Mp * d - Nint))
        A = np.array(rows, float)
        x = A[:, 3] - A[:, 2] / 2
        out.append({"r": float(r), "regions": len(A), "M_prime": float(A[:, 0].mean()),
                    "N_int": float(A[:, 1].mean()), "N_ext": float(A[:, 2].mean()), "N_0": float(A[:, 3].mean()),
                    "N0_minus_half_Next_mean": float(x.mean()), "N0_minus_half_Next_std": float(x.std(ddof=1)),
                    "N0_minus_half_Next_stderr": float(x.std(ddof=1) / np.sqrt(len(x)))})
    return out
