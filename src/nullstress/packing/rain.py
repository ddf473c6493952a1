"""Rain: physical sequential deposition in LAMMPS (paper §3, §6.1).

Grains fall a few at a time, well apart, onto a pile that is nearly at rest and free to rearrange, as real
frictionless grains do when a new arrival would otherwise pull on a contact (paper §3: "adding a grain can
violate positivity ... and rearrange the network"). The protocol lives in the LAMMPS scripts
(``lammps_inputs/rain_setup.lmp``, ``rain_batch.lmp``, ``rain_release.lmp``, looped by ``rain.lmp``):

* each batch of ``batch`` grains is placed in stratified slots (rows of slots across the width, neighbours
  at least ``(1 + slotgap) dmax`` apart, one random offset per slot), the lowest row ``drop`` mean diameters
  above the top of the pile, at rest;
* the batch runs until its grains have had ``fallfac`` free-fall times to land and the kinetic energy of the
  whole system is below ``kebatch * nb m g d`` (``nb`` grains in the batch);
* grains whose top lies more than ``freeze`` mean diameters below the top of the pile are then frozen:
  removed from time integration, their force set to zero and, for frictionless grains, their mutual pairs
  dropped from the neighbour list, so that a batch costs ``O(width * freeze)`` instead of ``O(N)``;
* after the last batch every grain is released and the pack settles with the engine's measured static
  criterion (the viscous and static-test phases of ``settle_chunk.lmp``), exactly as ``pour``.

Sign conventions: ``docs/conventions.md``. Every contact force of a frictionless rain pack is a LAMMPS
contact force, hence compressive; :func:`rain` checks it together with the static residual.
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, SettleError
from ..network import ContactNetwork
from .pour import PourParams, PourRecord, lammps_variables, parse_radii

__all__ = ["RainParams", "from_pour_params", "rain", "rain_variables", "pack_statistics", "contact_angles", "compare_packs",
           "support_report", "freezing_check"]


@dataclass
class RainParams(PourParams):
    """Parameters of a rain pack (all recorded in the network metadata).

    Attributes
    ----------
    dim, grains, friction, seed, width, stiffness, radii, sides, gravity, density, restitution, ftol,
    ketol, max_steps
        As :class:`nullstress.packing.pour.PourParams` (``max_steps``: budget of the final settle).
    batch : int
        Grains per batch (default 20).
    drop : float
        Height of the lowest row of a batch above the top of the pile, in mean diameters (default 2.5).
    slotgap : float
        Neighbours of a batch start at least ``(1 + slotgap) dmax`` apart (default 0.5).
    kebatch : float
        A batch is settled once the kinetic energy is below ``kebatch * nb m g d`` (default 1e-2).
    freeze : float
        Depth below the top of the pile, in mean diameters, beyond which grains are frozen during growth;
        0 never freezes (default 10).
    fallfac : float
        A batch lasts at least ``fallfac`` free-fall times from its top row to the pile (default 1).
    batch_steps : int
        Step budget of one batch (default 400000).
    """

    batch: int = 20
    drop: float = 2.5
    slotgap: float = 0.5
    kebatch: float = 1e-2
    freeze: float = 10.0
    fallfac: float = 1.0
    batch_steps: int = 400_000
    protocol: str = "rain"

    def validated(self) -> "RainParams":
        """A copy with defaults filled in; raises :class:`InputError` on bad input."""
        p = super().validated()  # every pour check (dim, N, mu, radii, width, ...)
        if p.settle != "md" or p.from_stiffness is not None:
            raise InputError("rain settles by damped dynamics at one stiffness: expected settle='md' and no "
                             "from_stiffness (drop --settle / --from-stiffness)")
        if int(p.batch) != p.batch or p.batch < 1:
            raise InputError(f"--batch {p.batch}: expected a whole number of grains per batch >= 1, e.g. 20")
        p.batch = int(p.batch)
        if not (p.drop > 0 and math.isfinite(p.drop)):
            raise InputError(f"drop={p.drop}: expected a drop height > 0 mean diameters, e.g. 2.5")
        if not p.slotgap >= 0:
            raise InputError(f"slotgap={p.slotgap}: expected >= 0 (gap between slots in largest diameters)")
        if not p.kebatch > 0:
            raise InputError(f"kebatch={p.kebatch}: expected a kinetic energy per batch grain > 0, e.g. 1e-2")
        if not (p.freeze >= 0 and math.isfinite(p.freeze)):
            raise InputError(f"--freeze {p.freeze}: expected a depth >= 0 mean diameters (0: never freeze)")
        if 0 < p.freeze < 3:
            raise InputError(f"--freeze {p.freeze}: a depth below 3 diameters would freeze the grains the "
                             f"arriving batch rests on; use >= 3 (default 10) or 0 (never)")
        if not p.fallfac > 0:
            raise InputError(f"fallfac={p.fallfac}: expected > 0")
        if int(p.batch_steps) < 1:
            raise InputError(f"batch_steps={p.batch_steps}: expected >= 1")
        _, dmax, _ = parse_radii(p.radii)
        inner = p.width - (0 if p.sides == "periodic" else dmax)
        if inner < (1 + p.slotgap) * dmax:
            raise InputError(f"--width {p.width}: no insertion slot of {(1 + p.slotgap) * dmax:g} diameters "
                             f"fits; widen the channel or lower slotgap")
        return p


def from_pour_params(p: PourParams, **rain) -> RainParams:
    """The rain parameters of a pour parameter set (``nullstress pack --protocol rain``), plus rain options.

    Every field of :class:`PourParams` except ``protocol`` carries over; ``rain`` sets ``batch``, ``freeze``, ...
    """
    common = {k: v for k, v in asdict(p).items() if k != "protocol"}
    return RainParams(**common, **rain)


def rain_variables(p: RainParams) -> dict:
    """The ``rain_setup.lmp`` variables for these (validated) parameters."""
    v = lammps_variables(p)
    v.update({"batch": p.batch, "drop": float(p.drop), "slotgap": float(p.slotgap), "kebatch": float(p.kebatch),
              "freeze": float(p.freeze), "fallfac": float(p.fallfac), "batch_steps": int(p.batch_steps)})
    return v


def _metadata(p, lvars, kn, kt, dt, steps, version, nprocs):
    """The pour's metadata record (:class:`~nullstress.packing.pour.PourRecord`) plus the rain parameters."""
    md = PourRecord(kn, kt, dt, steps, 0.0, version, nprocs).metadata(p, lvars)
    del md["wall_time_s"]  # set by the caller once the pack is out
    md.update({"protocol": "rain", "batch": p.batch, "drop": float(p.drop), "slotgap": float(p.slotgap),
               "kebatch": float(p.kebatch), "freeze": float(p.freeze), "fallfac": float(p.fallfac),
               "batch_steps": int(p.batch_steps), "lammps_script": "lammps_inputs/rain.lmp"})
    return md


def rain(params: RainParams | None = None, *, log=None, progress=None, batch_progress=None, nprocs: int = 1,
         dumps=None, **kw) -> ContactNetwork:
    """Rain grains onto a floor in LAMMPS a batch at a time, then settle to a static pack.

    Parameters
    ----------
    params : RainParams, or keyword arguments of it
    log : path or None
        LAMMPS log file (beside the output file); ``None``: a temporary file, deleted.
    progress : callable(step, phase, ke_mgd, max_force_mg) or None
        Called after every chunk of the final settle (as :func:`nullstress.packing.pour.pour`).
    batch_progress : callable(batch, n_batches, grains_in, ke_batch) or None
        Called after every batch (one rank only).
    nprocs : int
        1: LAMMPS in this process. P > 1: ``mpirun -np P lmp -in rain.lmp`` and dumps read back.
    dumps : str or None
        Prefix of the final LAMMPS dumps.

    Returns
    -------
    ContactNetwork
        Metadata: every protocol parameter, ``rain_steps`` / ``settle_steps`` / ``lammps_steps``,
        ``rain_time_s`` / ``wall_time_s``, ``batches``, ``max_frozen`` (largest number of frozen grains).

    Raises
    ------
    InputError
        Bad parameters. :class:`SettleError` if a batch or the final settle runs out of budget.
    """
    p = (params or RainParams(**kw)).validated()
    lvars = rain_variables(p)
    if int(nprocs) < 1:
        raise InputError(f"--np {nprocs}: expected a number of MPI ranks >= 1")
    with tempfile.TemporaryDirectory(prefix="nullstress-rain-") as tmp:
        logp = Path(log) if log else Path(tmp) / "log.lammps"
        if int(nprocs) == 1:
            return _rain_inprocess(p, lvars, logp, progress, batch_progress, dumps)
        return _rain_mpi(p, lvars, logp, progress, dumps, int(nprocs), tmp)


def _rain_inprocess(p, lvars, logp, progress, batch_progress, dumps):
    from .. import engine
    t0 = time.perf_counter()
    n_batches = -(-p.grains // p.batch)
    max_frozen = 0
    with engine.Simulation(log=logp) as sim:
        sim.run_file(engine.INPUTS / "rain_setup.lmp", {**lvars, "python_driver": 1}, stage="rain setup")
        for b in range(n_batches):
            sim.run_file(engine.INPUTS / "rain_batch.lmp", stage=f"rain batch {b + 1}")
            done = int(sim.variable("rain_done"))
            if done == -1:
                raise SettleError(f"rain batch {b + 1} of {n_batches} did not settle below KE = {p.kebatch:g} "
                                  f"m g d per batch grain within {p.batch_steps} steps: raise batch_steps, or "
                                  f"use a smaller batch")
            if done == -2:
                raise SettleError(f"rain batch {b + 1}: the pile outgrew the LAMMPS box; this pack is looser "
                                  f"than phi_est assumes")
            max_frozen = max(max_frozen, int(sim._num("nfrozen")))
            if batch_progress is not None:
                batch_progress(b + 1, n_batches, int(sim.lmp.get_natoms()), sim._num("kebrel"))
        if int(sim.lmp.get_natoms()) != p.grains or done != 1:
            raise SettleError(f"rain inserted {int(sim.lmp.get_natoms())} of {p.grains} grains")
        rain_steps = sim.step
        t_rain = time.perf_counter() - t0
        sim.run_file(engine.INPUTS / "rain_release.lmp", stage="rain release")
        rep = sim.settle(progress=progress)
        md = _metadata(p, lvars, sim._num("kn"), sim._num("kt"), sim._num("dt"), rep.steps, sim.version, 1)
        md.update({"rain_steps": int(rain_steps), "settle_steps": int(rep.steps - rain_steps),
                   "rain_time_s": float(t_rain), "batches": n_batches, "max_frozen": max_frozen})
        net = sim.extract()
        if dumps:
            sim.write_dumps(dumps)
        md["wall_time_s"] = float(time.perf_counter() - t0)
    return _checked(net.replace(metadata=md), p)


def _rain_mpi(p, lvars, logp, progress, dumps, nprocs, tmp):
    import re
    from .. import engine, io
    t0 = time.perf_counter()
    prefix = dumps or str(Path(tmp) / "rain")
    steps, _ = engine.run_lmp_mpi(nprocs, {**lvars, "python_driver": 0, "write_dumps": 1, "dumps": prefix},
                                  logp, script="rain.lmp", progress=progress, label="rain")
    text = logp.read_text(errors="replace")
    m = re.search(r"^nullstress-params kn (\S+) kt (\S+) etan \S+ dt (\S+)", text, re.M)
    frozen = [int(x) for x in re.findall(r"^nullstress-rain batch \d+ .* frozen (\d+)", text, re.M)]
    with engine.Simulation() as sim:
        version = sim.version
    net = io.read_lammps_dumps(prefix + ".atoms.dump", prefix + ".contacts.dump", prefix + ".walls.dump",
                               gravity=p.gravity, dim=p.dim)
    md = _metadata(p, lvars, float(m.group(1)), float(m.group(2)), float(m.group(3)), steps, version, nprocs)
    md.update({"batches": len(frozen), "max_frozen": max(frozen, default=0),
               "wall_time_s": float(time.perf_counter() - t0)})
    return _checked(net.replace(metadata=md), p)


def _checked(net: ContactNetwork, p: RainParams) -> ContactNetwork:
    """The rain promise, measured: static from the file's own forces, and (frictionless) all compressive."""
    if net.n_free != p.grains:
        raise SettleError(f"rain pack has {net.n_free} grains; expected {p.grains}")
    res = net.max_residual()
    if not res < p.ftol:
        raise SettleError(f"rain pack stopped as static, but its residual from the extracted forces is "
                          f"{res:.3g} m g (needed < {p.ftol:g})")
    if net.n_contacts and net.normal_forces.min() <= 0:
        raise SettleError(f"rain pack has a non-compressive contact force {net.normal_forces.min():.3g}")
    return net


# ============================================================================================= analysis
def contact_angles(network: ContactNetwork) -> np.ndarray:
    """(Nc,) angle of each free-free contact normal from the vertical, folded to [0, 90] degrees."""
    n = network.normals[network.internal_mask]
    return np.degrees(np.arccos(np.clip(np.abs(n[:, network.vertical]), 0.0, 1.0)))


def _angle_histogram(network, bins):
    a = contact_angles(network)
    h, _ = np.histogram(a, bins=bins)
    return (h / max(len(a), 1)).tolist()


def support_report(network: ContactNetwork) -> dict:
    """The paper's §6.1 support graph (each grain's ``d`` lowest contacts) and its loops.

    Returns ``isostatic.loop_statistics`` of ``support_graph(network, rule="lowest")`` without the example loop.
    """
    from .. import isostatic
    sup = isostatic.support_graph(network, rule="lowest")
    st = isostatic.loop_statistics(network, sup)
    st.pop("example_loop", None)
    return st


def pack_statistics(network: ContactNetwork, margin: float = 3.0, bins=None, support=None) -> dict:
    """Numbers to compare packs by protocol: bulk packing fraction, Z, isostatic excess, contact angles.

    Parameters
    ----------
    network : ContactNetwork
    margin : float
        Bulk margin in mean diameters (:meth:`ContactNetwork.bulk_mask`).
    bins : array of angle bin edges in degrees; default 0, 10, ..., 90.
    support : Support, optional
        For the geometric tensor (paper §4): default the §6.1 ``lowest`` rule.

    Returns
    -------
    dict with ``packing_fraction``, ``Z_bulk``, ``Z``, ``excess_per_grain`` (paper §2: ``(N_c + N_w - d M)/M``),
    ``angle_bins``, ``angle_histogram`` (fraction of free-free contacts per bin), ``mean_angle_deg``,
    ``fabric_vertical`` (mean ``n_y^2``; 1/d for an isotropic fabric), ``min_normal_force``, and from the
    bulk geometric tensor ``τ`` (§4.2) ``lambda_geometry = τ^011/τ^000`` with ``tau_axial_deviation``.
    """
    bins = np.arange(0, 91, 10) if bins is None else np.asarray(bins, float)
    c = network.counts()
    b = network.bulk_stats(margin)
    a = contact_angles(network)
    nv = network.normals[network.internal_mask][:, network.vertical]
    return {"grains": c["grains"], "packing_fraction": b["packing_fraction"], "Z_bulk": b["Z_bulk"],
            "Z": c["Z"], "excess_per_grain": c["excess_per_grain"], "excess_total": c["excess_total"],
            "angle_bins": bins.tolist(), "angle_histogram": _angle_histogram(network, bins),
            "mean_angle_deg": float(a.mean()) if len(a) else float("nan"),
            "fabric_vertical": float((nv**2).mean()) if len(nv) else float("nan"),
            "min_normal_force": float(network.normal_forces.min()) if network.n_contacts else float("nan"),
            **_tensor_stats(network, support)}


def _tensor_stats(network, support):
    from .. import isostatic, meanfield
    try:
        sup = support if support is not None else isostatic.support_graph(network, rule="lowest")
        ax = meanfield.axial(meanfield.geometric_tensor(network, sup, "bulk").tau)
        return {"lambda_geometry": float(ax.lam), "tau_axial_deviation": float(ax.deviation)}
    except Exception:  # noqa: BLE001 - too small a bulk, or no supporters: reported as missing
        return {"lambda_geometry": float("nan"), "tau_axial_deviation": float("nan")}


def compare_packs(a: ContactNetwork, b: ContactNetwork, labels=("rain", "sequential"), margin: float = 3.0) -> dict:
    """Side-by-side :func:`pack_statistics` and the total-variation distance of the contact-angle histograms."""
    sa, sb = pack_statistics(a, margin), pack_statistics(b, margin)
    tv = 0.5 * float(np.abs(np.subtract(sa["angle_histogram"], sb["angle_histogram"])).sum())
    return {labels[0]: sa, labels[1]: sb, "angle_tv_distance": tv}


def freezing_check(params: RainParams | None = None, **kw) -> dict:
    """Rain the same pack with freezing (``params.freeze``) and without (``freeze = 0``): what changes.

    Returns
    -------
    dict with the :func:`pack_statistics` and wall time of both, and the differences of packing fraction,
    Z and excess per grain.
    """
    p = (params or RainParams(**kw)).validated()
    if p.freeze == 0:
        raise InputError("freezing_check needs freeze > 0 (the depth to compare against no freezing)")
    q = RainParams(**{**asdict(p), "freeze": 0.0})
    out = {}
    for name, par in (("frozen", p), ("free", q)):
        net = rain(par)
        s = pack_statistics(net)
        s["wall_time_s"] = net.metadata["wall_time_s"]
        s["rain_time_s"] = net.metadata["rain_time_s"]
        s["max_frozen"] = net.metadata["max_frozen"]
        out[name] = s
    for k in ("packing_fraction", "Z", "Z_bulk", "excess_per_grain"):
        out[f"delta_{k}"] = out["frozen"][k] - out["free"][k]
    return out
