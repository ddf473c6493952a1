"""``nullstress contacts``: contact statistics (Z, excess, sliding fraction, P(f), near contacts)."""
from __future__ import annotations

from ._common import add_json, emit
from .compress import _check_png

ORDER = 60


def register(sub):
    c = sub.add_parser("contacts", help="contact statistics: Z, excess, sliding fraction, P(f), near contacts",
                       description="Bulk Z, isostatic excess, sliding fraction (|t| >= 0.99 mu f), packing fraction, "
                                   "force distribution tail, gap pair correlation g(h) and cumulative near "
                                   "contacts Z(h) of a network file.")
    c.add_argument("file", metavar="PACK.h5")
    c.add_argument("--margin", type=float, default=3.0, help="bulk margin in mean diameters (default 3)")
    c.add_argument("--h-max", type=float, default=0.2, help="largest gap of the near-contact table (default 0.2)")
    c.add_argument("--bins", type=int, default=10, help="gap bins (default 10)")
    c.add_argument("--mu", type=float, default=None, help="friction coefficient (default: the file's metadata)")
    c.add_argument("--figure", metavar="FIG.png", help="P(f/<f>) and Z(h)")
    add_json(c)
    c.set_defaults(handler=run_contacts)


def run_contacts(args):
    from .. import contacts, io
    _check_png(args.figure, True)
    net = io.read_network(args.file)
    st = contacts.contact_statistics(net, margin=args.margin, h_max=args.h_max, bins=args.bins, mu=args.mu)
    if args.figure:
        contacts_figure(net, st, args.figure)
    if args.json:
        emit(st, True)
        return 0
    table = st.pop("near_contacts")
    st.pop("force_distribution", None)
    emit(st, False, title=f"nullstress contacts {args.file}")
    print("  near contacts (bulk):   h_lo      h_hi       g(h)      Z(h_hi)")
    for a, b, g, z in zip(table["h_lo"], table["h_hi"], table["g"], table["Z_cumulative"]):
        print(f"  {'':22}{a:8.4f}  {b:8.4f}  {g:9.4g}  {z:9.4f}")
    return 0


def contacts_figure(net, st, path):
    import numpy as np
    from .. import plots
    fig, (a1, a2) = plots.figure(1, 2, figsize=(8, 3.5))
    fd = st.get("force_distribution")
    if fd is not None:
        x = 0.5 * (fd["x_edges"][1:] + fd["x_edges"][:-1])
        ok = fd["P"] > 0
        a1.semilogy(x[ok], fd["P"][ok], "o")
        if np.isfinite(st.get("tail_rate", np.nan)):
            a1.semilogy(x, np.exp(-st["tail_rate"] * (x - 1)) * np.interp(1, x, fd["P"]), "k--",
                        label=f"exp(-{st['tail_rate']:.2f} f/<f>)")
            a1.legend(fontsize=7)
    a1.set_xlabel("f / <f>")
    a1.set_ylabel("P(f / <f>)")
    t = st["near_contacts"]
    a2.plot(np.concatenate([[0], t["h_hi"]]), np.concatenate([[st["Z_bulk"]], t["Z_cumulative"]]), "o-")
    a2.set_xlabel("gap h / lj")
    a2.set_ylabel("Z(h), bulk")
    plots.save(fig, path)
