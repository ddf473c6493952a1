"""What real dynamics does to a geometric pack: LAMMPS relaxation of a given configuration (paper §6.1).

A geometric sequential pack (:mod:`nullstress.packing.sequential`) has every grain at exact contact with its
``d`` supporters and no forces. :func:`relax` loads exactly those positions and radii into LAMMPS
(:meth:`nullstress.engine.Simulation.load_network`: the same side walls, the floor grains frozen), switches
on gravity and the pack contact law, settles with the measured static criterion of ``pour`` and extracts
the network. It then reports what moved: contacts broken and made (matched by LAMMPS atom-id pair, wall
contacts by atom id and wall name), the largest displacement in mean diameters, and how the support
structure changed (the §6.1 "lowest" support graph before and after, and the recorded sequential supports
if the input had them).

The settle: phase 1 runs ``fall_times`` free-fall times of one mean diameter under contact damping only
(the pack responds to its weight as real grains do), then the viscous and static-test phases of
``settle_chunk.lmp``, as for every pack.
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, SettleError
from ..network import ContactNetwork, Support, SupportKind

__all__ = ["RelaxResult", "relax", "contact_changes", "support_changes", "displacements"]


@dataclass
class RelaxResult:
    """A relaxed pack and what changed.

    Attributes
    ----------
    network : ContactNetwork
        The relaxed, static network (metadata: the relaxation's parameters and ``source_*``: the input's).
    support : Support
        Support graph of the relaxed network by the §6.1 ``lowest`` rule.
    report : dict
        Scalars: ``contacts_before`` / ``contacts_after`` / ``broken`` / ``made`` (grain-grain, free-fixed
        included), the same with ``wall_`` prefix, ``max_displacement_d``, ``mean_displacement_d``,
        ``support_changed_fraction``, loop counts before and after, settle steps and times.
    broken_pairs, made_pairs : (k, 2) int64
        LAMMPS atom ids of the grain-grain contacts broken and made.
    displacement : (N, d) float
        Displacement of every grain (minimum image), rows of ``network``.
    """

    network: ContactNetwork
    support: Support
    report: dict
    broken_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    made_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    displacement: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def groups(self) -> dict:
        """The ``/relax`` group of the output file (docs/format.md groups: arrays + ``attrs``)."""
        attrs = {k: v for k, v in self.report.items() if isinstance(v, (int, float, str, bool))}
        return {"relax": {"broken_pairs": self.broken_pairs, "made_pairs": self.made_pairs,
                          "displacement": self.displacement, "attrs": attrs}}


# ============================================================================================= matching
def _pair_keys(net: ContactNetwork):
    """Sorted atom-id pairs of the grain-grain contacts with at least one free end."""
    keep = ~(net.fixed[net.pairs[:, 0]] & net.fixed[net.pairs[:, 1]])
    ids = net.ids[net.pairs[keep]]
    return np.sort(ids, axis=1)


def _wall_keys(net: ContactNetwork):
    """(atom id, wall name) of the wall contacts of free grains."""
    keep = ~net.fixed[net.wall_grains]
    return {(int(i), net.wall_names[int(lab)]) for i, lab in zip(net.ids[net.wall_grains[keep]],
                                                               net.wall_labels[keep])}


def _rows_as_set(a):
    a = np.ascontiguousarray(a, np.int64)
    return a.view([("i", np.int64), ("j", np.int64)]).ravel()


def contact_changes(before: ContactNetwork, after: ContactNetwork) -> dict:
    """Contacts broken and made between two networks of the same grains, matched by atom-id pair.

    Contacts between two fixed grains are boundary-boundary and ignored. ``made - broken`` equals the
    change of the contact count exactly (each side is a set of unique keys).

    Returns
    -------
    dict with ``before``, ``after``, ``broken``, ``made``, ``kept`` (grain-grain), ``wall_before``,
    ``wall_after``, ``wall_broken``, ``wall_made``, and the arrays ``broken_pairs`` / ``made_pairs``.
    """
    kb, ka = _rows_as_set(_pair_keys(before)), _rows_as_set(_pair_keys(after))
    if len(np.unique(kb)) != len(kb) or len(np.unique(ka)) != len(ka):
        raise InputError("a network lists the same grain pair twice; contacts must be unique")
    broken = np.setdiff1d(kb, ka)
    made = np.setdiff1d(ka, kb)
    wb, wa = _wall_keys(before), _wall_keys(after)
    as2 = lambda s: s.view(np.int64).reshape(-1, 2)  # noqa: E731
    return {"before": len(kb), "after": len(ka), "broken": len(broken), "made": len(made),
            "kept": len(np.intersect1d(kb, ka)), "wall_before": len(wb), "wall_after": len(wa),
            "wall_broken": len(wb - wa), "wall_made": len(wa - wb),
            "broken_pairs": as2(broken), "made_pairs": as2(made)}


def displacements(before: ContactNetwork, after: ContactNetwork) -> np.ndarray:
    """(N, d) displacement of each grain of ``after`` from the grain with the same id in ``before``
    (minimum image in periodic directions)."""
    ob = np.argsort(before.ids)
    rows = ob[np.searchsorted(before.ids[ob], after.ids)]
    if not np.array_equal(before.ids[rows], after.ids):
        raise InputError("the two networks do not hold the same grains (atom ids differ)")
    u = after.positions - before.positions[rows]
    return after.minimum_image(u)


def _supporter_keys(net: ContactNetwork, sup: Support):
    """Per grain (by atom id) the frozenset of its supporters: atom ids, or wall names as strings."""
    other = sup.supporters(net)
    out = {}
    for r in np.nonzero(~net.fixed)[0]:
        keys = []
        for s in range(net.dim):
            k = sup.kind[r, s]
            if k == SupportKind.CONTACT:
                keys.append(int(net.ids[other[r, s]]))
            elif k == SupportKind.WALL:
                keys.append(net.wall_names[int(net.wall_labels[sup.index[r, s]])])
        out[int(net.ids[r])] = frozenset(keys)
    return out


def support_changes(before: ContactNetwork, after: ContactNetwork, recorded: Support | None = None) -> dict:
    """How the support structure changed: the §6.1 lowest-rule graph before and after, and its loops.

    Parameters
    ----------
    before, after : ContactNetwork
        The same grains (atom ids).
    recorded : Support, optional
        Supporters recorded at deposition (sequential packs): also compared with the relaxed lowest graph.

    Returns
    -------
    (dict, Support)
        The dict has ``support_changed`` / ``support_changed_fraction`` (free grains whose set of lowest-rule
    supporters differs), ``loops_before`` / ``loops_after`` / ``on_loops_before`` / ``on_loops_after``,
    and with ``recorded``: ``recorded_kept_fraction`` (grains whose recorded supporters are still their
    lowest-rule supporters after relaxation) and ``recorded_vs_lowest_before`` (the same before); the
        Support is the lowest-rule graph of ``after``.
    """
    from .. import isostatic
    sb = isostatic.support_graph(before, rule="lowest")
    sa = isostatic.support_graph(after, rule="lowest")
    kb, ka = _supporter_keys(before, sb), _supporter_keys(after, sa)
    common = sorted(set(kb) & set(ka))
    changed = sum(kb[i] != ka[i] for i in common)
    lb, la = isostatic.loop_statistics(before, sb), isostatic.loop_statistics(after, sa)
    out = {"support_changed": int(changed),
           "support_changed_fraction": float(changed / len(common)) if common else 0.0,
           "loops_before": lb["loops"], "loops_after": la["loops"],
           "on_loops_before": lb["on_loops"], "on_loops_after": la["on_loops"]}
    if recorded is not None:
        kr = _supporter_keys(before, recorded)
        out["recorded_kept_fraction"] = float(np.mean([kr[i] == ka[i] for i in common])) if common else 0.0
        out["recorded_vs_lowest_before"] = float(np.mean([kr[i] == kb[i] for i in common])) if common else 0.0
    return out, sa


# ============================================================================================= relax
def _diameters(net: ContactNetwork):
    """(dmin, dmax) of the protocol: from the radii spec in the metadata if it has one, else the grains."""
    from .pour import parse_radii
    spec = net.metadata.get("radii")
    if spec is not None:
        try:
            dmin, dmax, _ = parse_radii(spec)
            return dmin, dmax
        except InputError:
            pass
    d = 2 * net.radii[~net.fixed] if net.n_free else 2 * net.radii
    return float(d.min()), float(d.max())


def _clean_metadata(md):
    out = {}
    for k, v in md.items():
        if isinstance(v, (list, tuple, np.ndarray)) and len(v) > 64:
            continue  # long per-contact lists (e.g. degenerate_contact_index) stay in the source file
        out[f"source_{k}"] = v
    return out


def relax(network: ContactNetwork, *, friction: float = 0.0, stiffness: float = 1e4, recorded: Support | None = None,
          log=None, progress=None, ftol: float = 1e-6, ketol: float = 1e-10, max_steps: int = 1_000_000,
          fall_times: float = 5.0, restitution: float = 0.1) -> RelaxResult:
    """Relax a given pack in LAMMPS under gravity and the pack contact law; report what changed.

    Parameters
    ----------
    network : ContactNetwork
        The pack (e.g. ``packing.sequential.sequential(...)[0]``); fixed grains stay frozen.
    friction : float
        Coulomb coefficient ``mu >= 0`` (0: frictionless).
    stiffness : float
        ``kappa = k_n d / (m g)`` with ``d``, ``m`` of a mean-diameter grain.
    recorded : Support, optional
        The input's recorded supporters (``io.read_support``), compared with the relaxed support graph.
    log : path or None
        LAMMPS log file; ``None``: a temporary file.
    progress : callable(step, phase, ke_mgd, max_force_mg) or None
    ftol, ketol, max_steps :
        The static criterion and step budget, as ``pour``.
    fall_times : float
        Length of the contact-damping-only phase, in free-fall times of one mean diameter ``sqrt(2 d / g)``.
    restitution : float

    Returns
    -------
    RelaxResult

    Raises
    ------
    InputError
        Bad parameters. :class:`SettleError` if not static within ``max_steps``, or if the extracted network
        does not hold the same grains.
    """
    from .. import engine
    if not (friction >= 0 and math.isfinite(friction)):
        raise InputError(f"--friction {friction}: expected a Coulomb coefficient mu >= 0 (0: frictionless)")
    if not (stiffness > 0 and math.isfinite(stiffness)):
        raise InputError(f"--stiffness {stiffness}: expected kappa = k_n d/(m g) > 0, e.g. 1e4")
    if network.n_free < 1:
        raise InputError("the network has no free grain to relax")
    if not (fall_times >= 0 and ftol > 0 and ketol > 0 and int(max_steps) >= 1):
        raise InputError("fall_times >= 0, ftol > 0, ketol > 0 and max_steps >= 1 are expected")
    free = ~network.fixed
    g = float(np.abs(network.body_forces[free, -1]).sum() / network.masses[free].sum())
    if not g > 0:
        raise InputError("the network's body forces carry no weight: cannot infer gravity (expected -m g)")
    dmin, dmax = _diameters(network)
    md_in = dict(network.metadata)
    density = float(np.median(network.masses[free] / (np.pi * network.radii[free]**2 if network.dim == 2
                                                       else 4 / 3 * np.pi * network.radii[free]**3)))
    lvars = {"kappa": float(stiffness), "mu": float(friction), "dmin": dmin, "dmax": dmax, "g": g,
             "density": density, "restitution": float(restitution), "ftol": float(ftol), "ketol": float(ketol),
             "max_steps": int(max_steps), "python_driver": 1}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nullstress-relax-") as tmp:
        logp = Path(log) if log else Path(tmp) / "log.lammps"
        with engine.Simulation(log=logp) as sim:
            sim.load_network(network, variables=lvars)
            # phase 1 from now: the response to switching gravity on, under contact damping only
            dt = sim._num("dt")
            nfall = int(math.ceil(fall_times * math.sqrt(2 * 0.5 * (dmin + dmax) / g) / dt))
            sim.commands(["variable fall_steps delete", f"variable fall_steps equal {sim.step + nfall}"], "relax")
            rep = sim.settle(progress=progress)
            kn, kt = sim._num("kn"), sim._num("kt")
            raw = sim.extract()
            version = sim.version
    # boundary-boundary contacts (floor grain on floor grain or on the floor wall) carry no information
    keep_c = ~(raw.fixed[raw.pairs[:, 0]] & raw.fixed[raw.pairs[:, 1]])
    keep_w = ~raw.fixed[raw.wall_grains]
    after = raw.filter_contacts(keep_c, keep_w)
    if after.n_grains != network.n_grains or not np.array_equal(np.sort(after.ids), np.sort(network.ids)):
        raise SettleError(f"LAMMPS returned {after.n_grains} grains for {network.n_grains} loaded (a grain left "
                          f"the box?)")
    res = after.max_residual()
    if not res < ftol:
        raise SettleError(f"relaxed pack has residual {res:.3g} m g from its extracted forces (needed < {ftol:g})")
    ch = contact_changes(network, after)
    u = displacements(network, after)
    d0 = network.mean_diameter
    umag = np.linalg.norm(u[~after.fixed], axis=1) / d0
    sc, sup_after = support_changes(network, after, recorded)
    report = {"grains": int(after.n_free), "fixed": int(after.fixed.sum()),
              "contacts_before": ch["before"], "contacts_after": ch["after"], "broken": ch["broken"],
              "made": ch["made"], "kept": ch["kept"], "wall_contacts_before": ch["wall_before"],
              "wall_contacts_after": ch["wall_after"], "wall_broken": ch["wall_broken"],
              "wall_made": ch["wall_made"],
              "max_displacement_d": float(umag.max()), "mean_displacement_d": float(umag.mean()),
              "excess_before": int(network.counts()["excess_total"]),
              "excess_after": int(after.counts()["excess_total"]), **sc,
              "max_residual_mg": float(res), "min_normal_force": float(after.normal_forces.min())
              if after.n_contacts else float("nan"),
              "lammps_steps": int(rep.steps), "wall_time_s": float(time.perf_counter() - t0)}
    md = _clean_metadata(md_in)
    md.update({"protocol": "relax", "dim": after.dim, "grains": int(after.n_free), "friction": float(friction),
               "stiffness": float(stiffness), "k_n": float(kn), "k_t": float(kt) if friction > 0 else 0.0,
               "gravity": g, "density": density, "dt": float(dt), "restitution": float(restitution),
               "ftol": float(ftol), "ketol": float(ketol), "max_steps": int(max_steps), "fall_steps": nfall,
               "tangential_law": "linear_history" if friction > 0 else "none", "normal_law": "hooke",
               "damping": "mass_velocity", "lammps_steps": int(rep.steps), "lammps_version": str(version),
               "lammps_script": "lammps_inputs/load.lmp", "nprocs": 1,
               "wall_time_s": report["wall_time_s"]})
    md.update({f"relax_{k}": v for k, v in report.items() if k not in ("grains", "fixed", "lammps_steps",
                                                                        "wall_time_s")})
    return RelaxResult(after.replace(metadata=md), sup_after, report, ch["broken_pairs"], ch["made_pairs"], u)
