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


# ---------------------------------------------------------------------------------------------- checked numbers
# argparse ``type=`` functions: a bad number is refused before any work, with one line saying what was expected.
def _number(text, kind=float):
    import argparse
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
    return v


def ranged(kind=float, lo=None, hi=None, lo_open=False, hi_open=False, what=None):
    """An argparse type: a finite ``kind`` in the interval given by ``lo``/``hi`` (open ends with ``*_open``)."""
    import argparse

    def parse(text):
        v = _number(text, kind)
        bad = ((lo is not None and (v <= lo if lo_open else v < lo))
               or (hi is not None and (v >= hi if hi_open else v > hi)))
        if bad:
            left = "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
            right = "" if hi is None else f"{'<' if hi_open else '<='} {hi:g}"
            rng = " and ".join(s for s in (left, right) if s)
            raise argparse.ArgumentTypeError(f"{text!r}: expected {what or ('an integer' if kind is int else 'a number')} "
                                             f"{rng}")
        return v
    parse.__name__ = what or kind.__name__
    return parse


finite = ranged(float)
positive = ranged(float, lo=0, lo_open=True)
nonnegative = ranged(float, lo=0)
positive_int = ranged(int, lo=1)
nonnegative_int = ranged(int, lo=0)
#: a random seed: what numpy's and LAMMPS's generators take without wrapping round
seed = ranged(int, lo=0, hi=2**63 - 1, what="a seed (integer)")
#: a relative tolerance
unit_open = ranged(float, lo=0, hi=1, lo_open=True, hi_open=True)

FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def figure_path(text):
    """An argparse type: a figure file name with a suffix matplotlib writes."""
    import argparse
    from pathlib import Path
    if Path(text).suffix.lower() not in FIGURE_SUFFIXES:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a figure file ending in "
                                         f"{', '.join(FIGURE_SUFFIXES)} (e.g. fig.png)")
    return text


def check_outputs(outputs, overwrite, inputs=()):
    """Check every output path (main file and side outputs) before any work: folder exists and is writable,
    no existing file without ``--overwrite``, none equal to an input. Returns the main output as a Path."""
    from ..io import check_output_path
    paths = [check_output_path(p, overwrite, inputs=inputs) for p in outputs if p]
    return paths[0] if paths else None


def refuse_tensile(net, path, command, why):
    """Refuse a network with tensile contacts in an analysis that assumes compressive ones."""
    import numpy as np
    from ..errors import InputError
    n = int(np.sum(net.normal_forces < 0) + np.sum(net.wall_normal_forces < 0))
    if n:
        raise InputError(f"{path} has {n} tensile contacts (normal force < 0, e.g. a cohesive or flowing state "
                         f"from import-lammps): {command} assumes compressive contacts ({why}); analyse it with "
                         f"'nullstress stress', 'solve', 'count' or 'info' instead")
