"""Comparing two force lists contact by contact (e.g. LAMMPS's and a solver's)."""
from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["compare_forces"]


def _weighted_quantile(x, w, q):
    o = np.argsort(x)
    cw = np.cumsum(w[o])
    return float(x[o][np.searchsorted(cw, q * cw[-1])]) if len(x) else float("nan")


def compare_forces(reference, candidate) -> dict:
    """Force-weighted relative difference of two force lists (e.g. LAMMPS's and the solver's).

    Parameters
    ----------
    reference, candidate : (K,) arrays
        Normal forces on the same contacts (and wall contacts); only contacts with ``reference > 0`` count.

    Returns
    -------
    dict
        ``median_rel`` and ``p95_rel``: quantiles of ``|candidate - reference| / reference`` weighted by
        ``reference`` (so that the contacts carrying the load dominate); ``mean_rel``:
        ``sum |candidate - reference| / sum reference``; ``contacts`` compared.
    """
    ref = np.asarray(reference, float)
    can = np.asarray(candidate, float)
    if ref.shape != can.shape:
        raise InputError(f"compare_forces: shapes differ ({ref.shape} vs {can.shape})")
    m = ref > 0
    r = np.abs(can[m] - ref[m]) / ref[m]
    return {"median_rel": _weighted_quantile(r, ref[m], 0.5), "p95_rel": _weighted_quantile(r, ref[m], 0.95),
            "mean_rel": float(np.abs(can[m] - ref[m]).sum() / ref[m].sum()) if m.any() else float("nan"),
            "contacts": int(m.sum())}
