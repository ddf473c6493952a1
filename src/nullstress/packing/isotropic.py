"""The isotropic-compression control: a frictionless pack with no gravity-deposition history.

Grains are placed at random in a fully periodic box with no gravity, compressed isotropically by LAMMPS
``fix deform`` until a target pressure (or packing fraction) and relaxed; then the vertical is made
non-periodic, a flat floor (wall fix ``floor``, as ``physics.lmp``) is put under the lowest grain, gravity
is turned on and the pack is settled with :meth:`nullstress.engine.Simulation.settle` to the static
criterion of :func:`nullstress.packing.pour.pour`. The protocol lives in ``lammps_inputs/isotropic.lmp``
(runnable by hand with ``lmp -in``); this module validates parameters, drives the script in process and
returns the :class:`ContactNetwork` with the same metadata keys as a pour (``protocol = "isotropic"``).

``periodic_only=True`` (and :func:`isotropic_series`, several pressures on one pack) stops before the floor
opens and returns the compressed, fully periodic, gravity-free state itself: the jamming calibration of
O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003), in which ``z - z_c`` and the moduli are measured
against the distance to jamming. That state is brought to force balance by FIRE at constant box (the
viscous relaxation alone leaves net forces of order the drag), and its static criterion is relative to the
contact forces, there being no weight: ``max |net force| < ftol * mean contact force``
(:func:`periodic_residual`). Contacts across both periodic boundaries are kept (minimum-image branch
vectors, :meth:`ContactNetwork.minimum_image`).

The question it answers (paper §6.4): does the light cone of a point load need the anisotropic
contact fabric that gravity deposition builds, or does a jammed isotropic fabric, loaded the same way,
respond the same?
"""
from __future__ import annotations

import math
import tempfile

import numpy as np
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import InputError, SettleError
from ..network import ContactNetwork
from .pour import PourParams, PourRecord, lammps_variables

__all__ = ["IsotropicParams", "isotropic", "isotropic_series", "isotropic_variables", "periodic_residual",
           "pack_pressure"]


@dataclass
class IsotropicParams:
    """Parameters of the isotropic control (all recorded in the network metadata).

    Attributes
    ----------
    dim : 2 or 3
    grains : number of grains N
    seed : random seed of positions and radii
    stiffness : kappa = k_n d / (m g) (d, m of a mean-diameter grain), the pour definition
    pressure : target isotropic pressure P d^(dim-1) / (m g) of the compression (used when phi is None);
        10 is about the mean pressure of a 20 d deep gravity pack (rho g H / 2)
    phi : target packing fraction instead of a pressure (it must jam there), or None
    aspect : box height / width (the compression keeps it)
    radii : see :func:`nullstress.packing.pour.parse_radii`
    gravity, density, restitution, ftol, ketol, max_steps : as :class:`PourParams` (max_steps None: the
        pour's default, growing as sqrt(kappa))
    erate : slow-compression strain rate per lj time unit; plo : accept the relaxed pressure once
        >= plo * pressure; ke_iso : relaxed once KE per grain < ke_iso m g d; iso_steps : compression budget
    """

    dim: int = 2
    grains: int = 300
    seed: int = 1
    stiffness: float = 1e4
    pressure: float = 10.0
    phi: float | None = None
    aspect: float = 0.5
    radii: str = "uniform:0.2"
    gravity: float = 1.0
    density: float = 1.0
    restitution: float = 0.1
    ftol: float = 1e-6
    ketol: float = 1e-10
    max_steps: int | None = None
    erate: float = 2e-3
    plo: float = 0.5
    ke_iso: float = 1e-10
    iso_steps: int = 2_000_000

    def validated(self) -> "IsotropicParams":
        """A copy with checked values; raises :class:`InputError` on bad input."""
        p = type(self)(**asdict(self))
        # dim, grains, stiffness, radii, gravity, ..., seed: the pour's checks, and its kappa-scaled step budget
        p.max_steps = self._pour(p).validated().max_steps
        p.dim, p.grains, p.seed = int(p.dim), int(p.grains), int(p.seed)
        if p.phi is not None and not 0.3 < p.phi < 1:
            raise InputError(f"--phi {p.phi}: expected a packing fraction in (0.3, 1) above jamming "
                             f"(about 0.84 for 2D polydisperse disks), or none and a --pressure")
        if p.phi is None and not (p.pressure > 0 and math.isfinite(p.pressure)):
            raise InputError(f"--pressure {p.pressure}: expected P d^(dim-1)/(m g) > 0, e.g. 10")
        if not (p.aspect > 0 and math.isfinite(p.aspect)):
            raise InputError(f"--aspect {p.aspect}: expected box height / width > 0, e.g. 0.5")
        if not p.erate > 0 or not 0 < p.plo <= 1 or not p.ke_iso > 0 or int(p.iso_steps) < 1:
            raise InputError(f"erate={p.erate}, plo={p.plo}, ke_iso={p.ke_iso}, iso_steps={p.iso_steps}: expected "
                             f"erate > 0, 0 < plo <= 1, ke_iso > 0, iso_steps >= 1")
        return p

    @staticmethod
    def _pour(p, width=20.0) -> PourParams:
        """The equivalent pour parameters (frictionless, periodic sides) for the shared variables/metadata."""
        return PourParams(dim=p.dim, grains=p.grains, friction=0.0, seed=p.seed, width=width,
                          stiffness=p.stiffness, radii=p.radii, sides="periodic", protocol="bulk",
                          gravity=p.gravity, density=p.density, restitution=p.restitution, ftol=p.ftol,
                          ketol=p.ketol, max_steps=p.max_steps)


def isotropic_variables(p: IsotropicParams) -> dict:
    """The ``isotropic.lmp`` variables for these parameters (those of pour, plus the compression ones)."""
    v = lammps_variables(IsotropicParams._pour(p))
    v.pop("width")  # set by the compression
    v.update({"pressure": float(p.pressure), "phi": float(p.phi or 0.0), "aspect": float(p.aspect),
              "erate": float(p.erate), "plo": float(p.plo), "ke_iso": float(p.ke_iso),
              "iso_steps": int(p.iso_steps)})
    return v


def isotropic(dim=2, grains=300, seed=1, stiffness=1e4, pressure=10.0, phi=None, *, log=None, progress=None,
              params: IsotropicParams | None = None, periodic_only=False, **kw) -> ContactNetwork:
    """Compress a frictionless pack isotropically, give it a floor, load it by gravity and settle it.

    With ``periodic_only=True`` it stops after the compression and returns the fully periodic,
    gravity-free, force-balanced state instead (as :func:`isotropic_series` with one pressure).

    Parameters
    ----------
    dim, grains, seed, stiffness, pressure, phi
        See :class:`IsotropicParams` (``phi`` given: compress to that packing fraction instead).
    log : path or None
        LAMMPS log file; ``None``: a temporary file, deleted.
    progress : callable(step, phase, ke_mgd, max_force_mg) or None
        Called after every chunk of the final settle.
    params : IsotropicParams, optional
        All parameters at once (then the others are ignored); ``**kw`` go to :class:`IsotropicParams`.

    Returns
    -------
    ContactNetwork
        Static under gravity on a flat floor, periodic sides, with the pour metadata keys
        (``protocol = "isotropic"``, ``friction = 0``, ``k_t = 0``, ...) plus ``iso_phi`` and
        ``iso_pressure`` (packing fraction and relaxed pressure of the compressed periodic state),
        ``iso_steps`` (steps of the compression) and ``settle_steps``.

    Raises
    ------
    InputError
        Bad parameters, or the pack is not jammed at ``phi`` (relaxed pressure below ``pjam``).
    SettleError
        The compression ran out of ``iso_steps``, or the loaded pack is not static within ``max_steps``.
    """
    p = (params or IsotropicParams(dim=dim, grains=grains, seed=seed, stiffness=stiffness, pressure=pressure,
                                   phi=phi, **kw)).validated()
    if periodic_only:
        if p.phi is not None:
            raise InputError("periodic_only compresses to a pressure: give --pressure, not --phi")
        return isotropic_series([p.pressure], params=p, log=log)[0]
    from .. import engine
    lv = isotropic_variables(p)
    with tempfile.TemporaryDirectory(prefix="nullstress-iso-") as tmp:
        logp = Path(log) if log else Path(tmp) / "log.lammps"
        t0 = time.perf_counter()
        with engine.Simulation(log=logp) as sim:
            sim.run_file(engine.INPUTS / "isotropic.lmp", {**lv, "python_driver": 1}, stage="isotropic")
            err = str(sim.variable("iso_error"))
            if err != "none":  # the script stops there instead of quitting (quit would end this process)
                if "not jammed" in err:
                    raise InputError(f"isotropic compression: {err}")
                raise SettleError(f"isotropic compression: {err}")
            iso = {k: sim.number(k) for k in ("iso_phi_c", "iso_P_c", "iso_steps_c", "iso_lx", "iso_ly",
                                              "iso_lz", "iso_relaxes")}
            width = sim.number("width")
            rep = sim.settle(progress=progress)
            kn, kt, dt = sim.number("kn"), sim.number("kt"), sim.number("dt")
            pp = IsotropicParams._pour(p, width=width)
            md = PourRecord(kn, kt, dt, rep.steps, time.perf_counter() - t0, sim.version, 1).metadata(pp, lv)
            md.update({"protocol": "isotropic", "k_t": 0.0, "lammps_script": "lammps_inputs/isotropic.lmp",
                       "iso_target": "phi" if p.phi is not None else "pressure",
                       "iso_target_value": float(p.phi if p.phi is not None else p.pressure),
                       "iso_phi": iso["iso_phi_c"], "iso_pressure": iso["iso_P_c"],
                       "iso_steps": int(iso["iso_steps_c"]), "iso_relaxes": int(iso["iso_relaxes"]),
                       "iso_box_x": iso["iso_lx"], "iso_box_y": iso["iso_ly"],
                       "aspect": float(p.aspect), "erate": float(p.erate),
                       "settle_steps": int(rep.steps - iso["iso_steps_c"]), "residual_mg": float(rep.residual_mg)})
            net = sim.extract(metadata=md)
            md["wall_time_s"] = float(time.perf_counter() - t0)
            return net.replace(metadata=md)


def pack_pressure(net: ContactNetwork) -> float:
    """Contact (virial) pressure ``p = Σ_c f_c |l_c| / (d V)`` of a periodic pack, LAMMPS units (force per
    length in 2D, per area in 3D): the trace of the Love stress ``(1/V) Σ_c f_c l_c ⊗ n_c``."""
    V = float(np.prod(net.box_hi - net.box_lo))
    return float(np.sum(net.normal_forces * np.linalg.norm(net.branch_vectors, axis=1)) / (net.dim * V))


def periodic_residual(net: ContactNetwork) -> float:
    """``max |net force| / mean contact force`` over the grains with contacts: the static criterion of a
    pack without gravity (there is no weight to measure the residual against). Rattlers carry no force."""
    if net.n_contacts == 0:
        return float("inf")
    F = net.net_forces()
    z = net.coordination()
    return float(np.max(np.linalg.norm(F[z > 0], axis=1)) / np.mean(net.normal_forces))


_FIRE = ("min_style fire", "min_modify norm max")


def isotropic_series(pressures, *, params: IsotropicParams | None = None, log=None, fire_maxiter=200000,
                     **kw) -> list:
    """Compress one frictionless periodic pack through increasing target pressures; a static,
    fully periodic, gravity-free :class:`ContactNetwork` at each.

    Parameters
    ----------
    pressures : increasing sequence of float
        Target pressures ``P d^(dim-1) / (m g)`` (the compression continues from one to the next; each is
        accepted once the relaxed pressure is ``>= plo * P``, so the recorded ``iso_pressure`` is the
        measured one).
    params : IsotropicParams, optional
        Everything else (``pressure`` and ``phi`` are ignored); ``**kw`` build one instead.
    log : path or None
        LAMMPS log file.
    fire_maxiter : int
        Iteration budget of the FIRE minimisation at constant box after each relaxation.

    Returns
    -------
    list of ContactNetwork
        Periodic in every direction, no walls, zero body forces, metadata as :func:`isotropic` with
        ``periodic_only = True``, ``gravity = 0``, ``iso_pressure`` (LAMMPS virial, m g / d^(dim-1)),
        ``pressure_over_kn`` (the contact pressure of :func:`pack_pressure` over ``k_n``, i.e. ``p d / k_n``
        in 2D units where d ~ 1) and ``static_residual`` (:func:`periodic_residual`).

    Raises
    ------
    InputError
        Bad parameters, or pressures not positive and increasing.
    SettleError
        A compression ran out of ``iso_steps``, or FIRE did not reach ``max |net force| < ftol * mean
        contact force``.
    """
    pressures = [float(x) for x in np.atleast_1d(np.asarray(pressures, float))]
    if not pressures or not all(x > 0 and math.isfinite(x) for x in pressures) or \
            any(b <= a for a, b in zip(pressures, pressures[1:])):
        raise InputError(f"pressures {pressures}: expected one or more increasing values > 0, e.g. 1,3,10")
    base = params or IsotropicParams(**kw)
    base = IsotropicParams(**{**asdict(base), "pressure": pressures[0], "phi": None}).validated()
    from .. import engine
    out = []
    with tempfile.TemporaryDirectory(prefix="nullstress-iso-") as tmp:
        logp = Path(log) if log else Path(tmp) / "log.lammps"
        t0 = time.perf_counter()
        with engine.Simulation(log=logp) as sim:
            lv = isotropic_variables(base)
            for k, P in enumerate(pressures):
                if k == 0:
                    sim.run_file(engine.INPUTS / "isotropic.lmp", {**lv, "python_driver": 1, "periodic_only": 1},
                                 stage="isotropic")
                else:  # index variables are set once: delete, then define the new target and budget
                    sim.commands(["variable pressure delete", "variable iso_steps delete",
                                  "variable iso_resume delete"], "isotropic")
                    sim.run_file(engine.INPUTS / "isotropic.lmp",
                                 {"pressure": P, "iso_resume": 1, "iso_steps": sim.step + int(base.iso_steps)},
                                 stage="isotropic")
                err = str(sim.variable("iso_error"))
                if err != "none":
                    raise SettleError(f"isotropic compression to P = {P:g}: {err}")
                out.append(_extract_periodic(sim, base, lv, P, t0, fire_maxiter, first=(k == 0)))
    return out


def _extract_periodic(sim, p, lv, P, t0, fire_maxiter, first):
    """FIRE at constant box (drag off), zero velocities, then the periodic network (zero body forces)."""
    iso = {k: sim.number(k) for k in ("iso_phi_c", "iso_P_c", "iso_steps_c", "iso_lx", "iso_ly", "iso_lz",
                                      "iso_relaxes")}
    kn, dt = sim.number("kn"), sim.number("dt")
    if first:  # the contact computes physics.lmp would define (engine.Simulation.extract reads them)
        sim.commands(["compute cprop all property/local patom1 patom2 cutoff radius",
                      "compute cpl all pair/local fx fy fz p1 p2 p3 p10 p11 p12 cutoff radius"], "isotropic")
    net = sim.extract()
    fbar = float(np.mean(net.normal_forces)) if net.n_contacts else 1.0
    sim.commands(["unfix iso_visc", *_FIRE, "velocity all set 0 0 0",
                  f"minimize 0.0 {0.1 * p.ftol * fbar!r} {int(fire_maxiter)} {2 * int(fire_maxiter)}",
                  "velocity all set 0 0 0", f"fix iso_visc all viscous {sim.number('gammav')!r}"], "isotropic")
    if p.dim == 2:  # enforce2d last again
        sim.commands(["unfix iso_e2d", "fix iso_e2d all enforce2d"], "isotropic")
    pp = IsotropicParams._pour(p, width=iso["iso_lx"])
    md = PourRecord(kn, 0.0, dt, sim.step, time.perf_counter() - t0, sim.version, 1).metadata(pp, lv)
    net = sim.extract()
    net = net.replace(body_forces=np.zeros_like(net.body_forces))
    res = periodic_residual(net)
    md.update({"protocol": "isotropic", "periodic_only": True, "gravity": 0.0, "k_t": 0.0,
               "lammps_script": "lammps_inputs/isotropic.lmp", "iso_target": "pressure",
               "iso_target_value": float(P), "iso_phi": iso["iso_phi_c"], "iso_pressure": iso["iso_P_c"],
               "iso_steps": int(iso["iso_steps_c"]), "iso_relaxes": int(iso["iso_relaxes"]),
               "iso_box_x": iso["iso_lx"], "iso_box_y": iso["iso_ly"], "aspect": float(p.aspect),
               "erate": float(p.erate), "sides": "periodic", "pressure_over_kn": pack_pressure(net) / kn,
               "static_residual": res, "static_criterion": "max |net force| < ftol * mean contact force",
               "wall_time_s": float(time.perf_counter() - t0)})
    if not np.all(net.periodic):
        raise SettleError(f"the compressed box is not periodic in every direction ({net.periodic.tolist()})")
    if not res < p.ftol:
        raise SettleError(f"the compressed periodic pack at P = {P:g} is not static after FIRE: max |net force| "
                          f"= {res:.3g} x the mean contact force (needed < {p.ftol:g}); raise fire_maxiter")
    return net.replace(metadata=md)
