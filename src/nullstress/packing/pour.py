"""Packs poured under gravity by LAMMPS (``lammps_inputs/pour.lmp``), settled to a measured static state.

The protocol lives in the LAMMPS scripts (``pack_setup.lmp``, ``settle_chunk.lmp``, ``pack_output.lmp``);
this module validates parameters, turns them into the scripts' variables, drives them (one rank, in
process, through :class:`nullstress.engine.Simulation`; or P ranks through ``mpirun`` and dumps) and
returns the :class:`ContactNetwork` with every protocol parameter in its metadata.

Sign conventions and notation: ``docs/conventions.md``. Static means: max |net force| < ``ftol`` m g and
kinetic energy per grain < ``ketol`` m g d (measured in LAMMPS), and the residual recomputed in Python from
the extracted contact forces below ``ftol`` (:meth:`ContactNetwork.max_residual`).
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import InputError, SettleError
from ..network import ContactNetwork

__all__ = ["PourParams", "parse_radii", "pour", "lammps_variables"]

PROTOCOLS = ("bulk", "rain")  # rain: packing.rain (grains a batch at a time, §3 physical deposition)


def parse_radii(spec: str):
    """``"uniform:0.2"`` | ``"bidisperse:1.4"`` | ``"mono"`` -> ``(dmin, dmax, bidisperse)``, mean diameter 1.

    Uniform: diameters uniform in ``[1 - w, 1 + w]``. Bidisperse ``r``: diameters ``2/(1+r)`` and
    ``2r/(1+r)`` with probability 1/2 each (number-mean diameter 1).
    """
    s = str(spec).strip().lower()
    kind, _, val = s.partition(":")
    usage = f"--radii {spec!r}: expected uniform:W (0 <= W < 1), bidisperse:R (R >= 1) or mono"
    try:
        x = float(val) if val else None
    except ValueError:
        raise InputError(usage) from None
    if kind == "mono" and x is None:
        return 1.0, 1.0, 0
    if kind == "uniform":
        w = 0.2 if x is None else x
        if not 0 <= w < 1:
            raise InputError(f"--radii {spec}: the half-width must be in [0, 1) so that radii stay > 0; "
                             f"e.g. uniform:0.2 (diameters 0.8..1.2)")
        return 1.0 - w, 1.0 + w, 0
    if kind == "bidisperse":
        r = 1.4 if x is None else x
        if not r >= 1:
            raise InputError(f"--radii {spec}: the size ratio must be >= 1 (and radii > 0), e.g. bidisperse:1.4")
        return 2.0 / (1.0 + r), 2.0 * r / (1.0 + r), 1
    raise InputError(usage)


@dataclass
class PourParams:
    """Parameters of a pour (all recorded in the network metadata).

    Attributes
    ----------
    dim : 2 or 3
    grains : number of grains N >= 1
    friction : Coulomb coefficient mu >= 0 (0: no tangential force at all)
    seed : random seed of insertion and radii
    width : channel width in mean diameters (None: 20 in 2D, 8 in 3D)
    stiffness : kappa = k_n d / (m g) (d, m of a mean-diameter grain)
    radii : see :func:`parse_radii`
    sides : "walls" (flat side walls) or "periodic"
    protocol : "bulk" (pour the whole cloud at once onto a flat floor)
    gravity, density, restitution : lj units; normal restitution of two mean grains
    ftol, ketol : static criteria (relative to m g and m g d)
    max_steps : step budget of the settle; None (default): 1e6 x max(1, sqrt(kappa / 1e4)), since the time
        step is a fixed fraction of the contact time ~ 1/sqrt(kappa)
    """

    dim: int = 2
    grains: int = 300
    friction: float = 0.0
    seed: int = 1
    width: float | None = None
    stiffness: float = 1e4
    radii: str = "uniform:0.2"
    sides: str = "walls"
    protocol: str = "bulk"
    gravity: float = 1.0
    density: float = 1.0
    restitution: float = 0.1
    ftol: float = 1e-6
    ketol: float = 1e-10
    max_steps: int | None = None

    def validated(self) -> "PourParams":
        """A copy with defaults filled in; raises :class:`InputError` on bad input."""
        p = type(self)(**asdict(self))
        if p.dim not in (2, 3):
            raise InputError(f"--dim {p.dim}: expected 2 (disks) or 3 (spheres)")
        if int(p.grains) != p.grains or p.grains < 1:
            raise InputError(f"--grains {p.grains}: expected a whole number of grains >= 1")
        p.grains = int(p.grains)
        if not (p.friction >= 0 and math.isfinite(p.friction)):
            raise InputError(f"--friction {p.friction}: expected a Coulomb coefficient mu >= 0 (0: frictionless)")
        if not (p.stiffness > 0 and math.isfinite(p.stiffness)):
            raise InputError(f"--stiffness {p.stiffness}: expected kappa = k_n d/(m g) > 0, e.g. 1e4")
        if p.sides not in ("walls", "periodic"):
            raise InputError(f"--sides {p.sides!r}: expected 'walls' or 'periodic'")
        if p.protocol not in PROTOCOLS:
            raise InputError(f"--protocol {p.protocol!r}: expected one of {', '.join(PROTOCOLS)}")
        dmin, dmax, _ = parse_radii(p.radii)
        if p.width is None:
            p.width = 20.0 if p.dim == 2 else 8.0
        if not (p.width > dmax):
            raise InputError(f"--width {p.width}: narrower than the largest grain (diameter {dmax:g}); "
                             f"expected a width > {dmax:g} mean diameters")
        for name in ("gravity", "density", "ftol", "ketol"):
            if not getattr(p, name) > 0:
                raise InputError(f"{name}={getattr(p, name)}: expected > 0")
        if not 0 < p.restitution < 1:
            raise InputError(f"restitution={p.restitution}: expected 0 < e < 1")
        if p.max_steps is None:
            p.max_steps = int(1_000_000 * max(1.0, math.sqrt(p.stiffness / 1e4)))
        if int(p.max_steps) < 1:
            raise InputError(f"max_steps={p.max_steps}: expected >= 1")
        p.seed = int(p.seed)
        if not 0 < p.seed < 900_000_000:
            raise InputError(f"--seed {p.seed}: expected 0 < seed < 900000000 (LAMMPS random seeds are positive)")
        return p


def lammps_variables(p: PourParams) -> dict:
    """The ``pack_setup.lmp`` variables for these parameters."""
    dmin, dmax, bi = parse_radii(p.radii)
    return {"dim": p.dim, "grains": p.grains, "seed": p.seed, "width": float(p.width),
            "periodic": int(p.sides == "periodic"), "kappa": float(p.stiffness), "mu": float(p.friction),
            "dmin": dmin, "dmax": dmax, "bidisperse": bi, "density": float(p.density), "g": float(p.gravity),
            "restitution": float(p.restitution), "ftol": float(p.ftol), "ketol": float(p.ketol),
            "max_steps": int(p.max_steps)}


def _metadata(p: PourParams, lvars: dict, kn, kt, dt, steps, wall, version, nprocs, python_s=None):
    md = {f"param_{k}": v for k, v in lvars.items()}
    md.update({"protocol": p.protocol, "dim": p.dim, "grains": p.grains, "friction": float(p.friction),
               "stiffness": float(p.stiffness), "k_n": float(kn), "k_t": float(kt) if p.friction > 0 else 0.0,
               "gravity": float(p.gravity), "density": float(p.density), "dt": float(dt), "seed": p.seed,
               "radii": p.radii, "sides": p.sides, "width": float(p.width), "restitution": float(p.restitution),
               "ftol": float(p.ftol), "ketol": float(p.ketol), "max_steps": int(p.max_steps),
               "tangential_law": "linear_history" if p.friction > 0 else "none",
               "normal_law": "hooke", "damping": "mass_velocity", "lammps_steps": int(steps),
               "wall_time_s": float(wall), "lammps_version": str(version), "nprocs": int(nprocs),
               "lammps_script": "lammps_inputs/pour.lmp"})
    if python_s is not None:
        md["python_time_s"] = float(python_s)
    return md


def pour(params: PourParams | None = None, *, log=None, progress=None, nprocs: int = 1, dumps=None,
         **kw) -> ContactNetwork:
    """Pour and settle a pack in LAMMPS; return its contact network.

    Parameters
    ----------
    params : PourParams, or keyword arguments of it
    log : path or None
        LAMMPS log file (beside the output file); ``None``: a temporary file, deleted.
    progress : callable(step, phase, ke_mgd, max_force_mg) or None
        Called after every settle chunk.
    nprocs : int
        1: LAMMPS in this process. P > 1: ``mpirun -np P lmp -in pour.lmp`` and dumps read back.
    dumps : str or None
        Prefix of the final LAMMPS dumps (``.atoms.dump``, ``.contacts.dump``, ``.walls.dump``).

    Returns
    -------
    ContactNetwork
        With ``metadata`` holding every protocol parameter (see :func:`_metadata`).

    Raises
    ------
    InputError
        Bad parameters. :class:`SettleError` if not static within ``max_steps``.
    """
    p = (params or PourParams(**kw)).validated()
    lvars = lammps_variables(p)
    if int(nprocs) < 1:
        raise InputError(f"--np {nprocs}: expected a number of MPI ranks >= 1")
    tmpdir = tempfile.TemporaryDirectory(prefix="nullstress-pour-")
    try:
        logp = Path(log) if log else Path(tmpdir.name) / "log.lammps"
        t0 = time.perf_counter()
        if int(nprocs) == 1:
            return _pour_inprocess(p, lvars, logp, progress, dumps, t0)
        return _pour_mpi(p, lvars, logp, progress, dumps, int(nprocs), tmpdir.name, t0)
    finally:
        tmpdir.cleanup()


def _pour_inprocess(p, lvars, logp, progress, dumps, t0):
    from .. import engine
    with engine.Simulation(log=logp) as sim:
        sim.run_file(engine.INPUTS / "pack_setup.lmp", {**lvars, "python_driver": 1}, stage="setup")
        _check_inserted(int(sim.lmp.get_natoms()), p)
        t_set = time.perf_counter()
        rep = sim.settle(progress=progress)
        t_run = time.perf_counter()
        kn, kt, dt = sim._num("kn"), sim._num("kt"), sim._num("dt")
        wall = time.perf_counter() - t0
        md = _metadata(p, lvars, kn, kt, dt, rep.steps, wall, sim.version, 1)
        net = sim.extract(metadata=md)
        if dumps:
            sim.write_dumps(dumps)
        t_end = time.perf_counter()
        # share of the time not spent in LAMMPS runs (set-up parsing, extraction, checks): benchmarks/pack.py
        md["python_time_s"] = float((t_set - t0) + (t_end - t_run))
        md["wall_time_s"] = float(t_end - t0)
        return net.replace(metadata=md)


def _check_inserted(n, p):
    if n < p.grains:
        raise InputError(f"LAMMPS inserted only {n} of {p.grains} grains (create_atoms random ran out of tries): "
                         f"use a wider channel (--width) or fewer grains")


def _pour_mpi(p, lvars, logp, progress, dumps, nprocs, tmp, t0):
    import re
    from .. import engine, io
    prefix = dumps or str(Path(tmp) / "pack")
    steps, wall = engine.run_lmp_mpi(nprocs, {**lvars, "python_driver": 0, "write_dumps": 1, "dumps": prefix},
                                     logp, progress=progress)
    text = logp.read_text(errors="replace")
    m = re.search(r"^nullstress-params kn (\S+) kt (\S+) etan \S+ dt (\S+) inserted (\d+)", text, re.M)
    kn, kt, dt, n = float(m.group(1)), float(m.group(2)), float(m.group(3)), int(m.group(4))
    _check_inserted(n, p)
    ver = re.search(r"^LAMMPS \((.*)\)", text, re.M)
    with engine.Simulation() as sim:
        version = sim.version
    net = io.read_lammps_dumps(prefix + ".atoms.dump", prefix + ".contacts.dump", prefix + ".walls.dump",
                               gravity=p.gravity, dim=p.dim)
    md = _metadata(p, lvars, kn, kt, dt, steps, time.perf_counter() - t0, version, nprocs)
    if ver:
        md["lammps_version_string"] = ver.group(1)
    net = net.replace(metadata=md)
    res = net.max_residual()
    if not res < p.ftol:
        raise SettleError(f"LAMMPS on {nprocs} ranks stopped as static after {steps} steps, but the residual "
                          f"recomputed from its dumps is {res:.3g} mg (needed < {p.ftol:g})")
    return net
