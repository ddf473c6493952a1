"""Shared pieces of the sub-commands: output options, summaries, JSON."""
from __future__ import annotations

import json
import math

import numpy as np


def add_out(p, required=True, help="output HDF5 file"):
    p.add_argument("--out", required=required, metavar="FILE.h5", help=help)
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")


def add_json(p):
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")


def _clean(v):
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def emit(summary: dict, as_json: bool, title: str | None = None):
    """Print ``summary`` as a one-screen table, or as one JSON object with ``--json``."""
    if as_json:
        print(json.dumps(_clean(summary)))
        return
    if title:
        print(title)
    width = max((len(k) for k in summary), default=0)
    for k, v in summary.items():
        if isinstance(v, float):
            s = f"{v:.6g}"
        elif isinstance(v, (list, tuple, np.ndarray)) and len(v) > 8:
            s = f"[{len(v)} values]"
        else:
            s = str(_clean(v))
        print(f"  {k:<{width}}  {s}")
