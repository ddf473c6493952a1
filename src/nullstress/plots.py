"""matplotlib figures shared by the commands: force-network pictures and atomic PNG writes."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .io import atomic_output


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def force_network(ax, network, *, max_width=3.0, color="k", title=None, show_grains=True):
    """Draw a 2D force network: each contact a segment between centres, width proportional to its force.

    For 3D networks the x-z projection is drawn. Tensile (negative) forces, e.g. from a solver, are red.
    """
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    v = network.vertical
    x = network.positions[:, [0, v]]
    i = network.pairs[:, 0]
    seg_a = x[i]
    seg_b = x[i] + network.branch_vectors[:, [0, v]]  # minimum image: no segments across the box
    f = network.normal_forces
    scale = np.abs(f).max() if len(f) and np.abs(f).max() > 0 else 1.0
    if show_grains and network.dim == 2 and network.n_grains <= 20000:
        circles = [Circle(p, r) for p, r in zip(x, network.radii)]
        pc = PatchCollection(circles, facecolor="0.92", edgecolor="0.75", linewidth=0.2)
        ax.add_collection(pc)
        fixed = network.fixed
        if fixed.any():
            ax.add_collection(PatchCollection([c for c, fx in zip(circles, fixed) if fx], facecolor="0.6",
                                              edgecolor="0.4", linewidth=0.2))
    colors = np.where(f >= 0, color, "tab:red")
    lc = LineCollection(np.stack([seg_a, seg_b], axis=1), linewidths=max_width * np.abs(f) / scale,
                        colors=list(colors))
    ax.add_collection(lc)
    lo, hi = network.box_lo[[0, v]], network.positions[:, v].max() + network.radii.max()
    ax.set_xlim(lo[0], network.box_hi[0])
    ax.set_ylim(lo[1], hi)
    ax.set_aspect("equal")
    ax.set_xlabel("x / d")
    ax.set_ylabel("z / d" if network.dim == 3 else "y / d")
    if title:
        ax.set_title(title)
    return ax


def save(fig, path, overwrite=True, dpi=130):
    """Write a figure atomically (temporary name, then rename) and close it."""
    plt = _plt()
    path = Path(path)
    with atomic_output(path, overwrite=overwrite, suffix=path.suffix + ".part") as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


def figure(*args, **kw):
    return _plt().subplots(*args, **kw)
