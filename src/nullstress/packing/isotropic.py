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
against the distance to jamming. The gas is compressed above jamming, then brought down to each target
pressure by rescaling the box and minimising the energy with FIRE at constant box (the viscous relaxation
stops on the kinetic energy, not on force balance); the static criterion is relative to the contact
forces, there being no weight: ``max |net force| < ftol * mean contact force``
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

__all__ = ["NORMAL_LAWS", "IsotropicParams", "isotropic", "isotropic_series", "isotropic_variables", "periodic_residual",
           "pack_pressure"]

# normal contact law -> the exponent α of p ∝ (φ - φ_c)^α it gives near jamming (O'Hern, Silbert, Liu & Nagel,
# PRE 68, 011306 (2003): α = (exponent of f in the overlap)); isotropic_series aims its rescalings with it
NORMAL_LAWS = {"hooke": 1.0, "hertz": 1.5}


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
    normal : the normal contact law, ``"hooke"`` (``f = k_n δ``, every other route of the package) or
        ``"hertz"`` (``f = k_n sqrt(δ/d) δ`` between two mean grains, LAMMPS ``hertz`` with ``k_N = 2 k_n / d``;
        the fully periodic packs of :func:`isotropic_series` only, the Hertzian control of ``studies/jamming``)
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
    normal: str = "hooke"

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
        if p.normal not in NORMAL_LAWS:
            raise InputError(f"normal {p.normal!r}: expected one of {', '.join(NORMAL_LAWS)}")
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
              "iso_steps": int(p.iso_steps), "normal": p.normal})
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
    if p.normal != "hooke" and not periodic_only:
        raise InputError(f"normal {p.normal!r} is for the fully periodic packs only (the gravity settle and "
                         f"every response are hooke): use periodic_only=True or normal='hooke'")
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


def isotropic_series(pressures, *, params: IsotropicParams | None = None, log=None, phi_start=0.87,
                     fire_maxiter=100000, accept=1.3, tries=12, **kw) -> list:
    """One frictionless periodic pack at several pressures: static, fully periodic, gravity-free networks.

    The protocol of O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003) (§II: quench at fixed packing
    fraction, then step the packing fraction towards jamming): ``isotropic.lmp`` compresses the random
    gas to ``phi_start`` (above jamming) and relaxes it; then, from the highest target pressure down, the
    box and every grain are rescaled (``change_box ... remap``) to a packing fraction estimated from the
    law ``p ∝ (φ - φ_c)^α`` of the contact law (α = 1 harmonic, 3/2 Hertzian, :data:`NORMAL_LAWS`; a secant
    in ``p^(1/α)`` on the last two jammed states), and FIRE
    minimises the elastic energy at constant box (contact damping off, no drag, as ``settle_fire.lmp``)
    until ``max |net force| < ftol/10 * mean contact force``. A state is accepted once its pressure lies
    within a factor ``accept`` of the target; its measured pressure is what is recorded.

    Parameters
    ----------
    pressures : sequence of float
        Target pressures ``P d^(dim-1) / (m g)`` (``P / stiffness = p / k_n`` in 2D); any order.
    params : IsotropicParams, optional
        Everything else (``pressure`` and ``phi`` are ignored); ``**kw`` build one instead.
    log : path or None
        LAMMPS log file.
    phi_start : float
        Packing fraction of the first, over-compressed state (above jamming: 0.87 for 2D disks).
    fire_maxiter : int
        Iteration budget of each FIRE minimisation.
    accept, tries : float, int
        Acceptance factor on the pressure, and rescalings allowed per target.

    Returns
    -------
    list of ContactNetwork
        In the order of ``pressures``: periodic in every direction, no walls, zero body forces, metadata as
        :func:`isotropic` with ``periodic_only = True``, ``gravity = 0``, ``iso_phi`` (packing fraction),
        ``iso_pressure`` (LAMMPS virial, m g / d^(dim-1)), ``pressure_over_kn`` (:func:`pack_pressure` over
        ``k_n``) and ``static_residual`` (:func:`periodic_residual`).

    Raises
    ------
    InputError
        Bad parameters.
    SettleError
        The first state is not jammed, FIRE does not reach the criterion, or a target is not reached in
        ``tries`` rescalings.
    """
    P = np.atleast_1d(np.asarray(pressures, float))
    if P.size == 0 or not np.all(np.isfinite(P)) or not np.all(P > 0) or len(set(P.tolist())) != P.size:
        raise InputError(f"pressures {P.tolist()}: expected distinct values > 0 (P d^(dim-1)/(m g)), e.g. 1,3,10")
    if not 0.3 < phi_start < 1:
        raise InputError(f"phi_start {phi_start}: expected a packing fraction above jamming, e.g. 0.87 (2D)")
    if not accept > 1 or int(tries) < 1 or int(fire_maxiter) < 1:
        raise InputError(f"accept={accept}, tries={tries}, fire_maxiter={fire_maxiter}: expected accept > 1, "
                         f"tries >= 1, fire_maxiter >= 1")
    base = params or IsotropicParams(**kw)
    # the first relaxation only removes the kinetic energy (FIRE balances the forces): KE per grain < 1e-6 m g d
    base = IsotropicParams(**{**asdict(base), "pressure": float(P.max()), "phi": float(phi_start),
                              "ke_iso": max(base.ke_iso, 1e-6)}).validated()
    from .. import engine
    out = {}
    with tempfile.TemporaryDirectory(prefix="nullstress-iso-") as tmp:
        logp = Path(log) if log else Path(tmp) / "log.lammps"
        t0 = time.perf_counter()
        with engine.Simulation(log=logp) as sim:
            lv = isotropic_variables(base)
            sim.run_file(engine.INPUTS / "isotropic.lmp", {**lv, "python_driver": 1, "periodic_only": 1},
                         stage="isotropic")
            err = str(sim.variable("iso_error"))
            if err != "none":
                raise SettleError(f"isotropic compression to phi = {phi_start:g}: {err}")
            kn, d = sim.number("kn"), base.dim
            unit = sim.number("mref") * base.gravity / sim.number("dmean") ** (d - 1)  # m g / d^(dim-1)
            aexp = NORMAL_LAWS[base.normal]  # p ∝ (φ - φ_c)^aexp: p^(1/aexp) is linear in φ near jamming

            def q(x):
                return x ** (1.0 / aexp)
            # LAMMPS's k_N of the law: kn times isotropic.lmp's kn_factor (1 hooke, 2/d hertz), so that hooke
            # keeps kn to the last bit (a LAMMPS variable defined from v_kn holds it at 15 digits only, which
            # changes every FIRE path)
            k_law = kn * sim.number("kn_factor")
            sim.commands(["compute cprop all property/local patom1 patom2 cutoff radius",
                          "compute cpl all pair/local fx fy fz p1 p2 p3 p10 p11 p12 cutoff radius",
                          "unfix iso_visc", f"pair_coeff * * {base.normal} {k_law!r} 0.0 tangential "
                          "linear_nohistory 0.0 0.0 damping mass_velocity", "min_style fire", "min_modify norm max"],
                         "isotropic")
            state = _fire(sim, base, fire_maxiter)
            if state["p"] <= 0 or not state["residual"] < base.ftol:
                raise SettleError(f"the pack is not jammed at phi_start = {phi_start:g}: raise phi_start")
            state["fbar"] = _mean_force(sim)
            jammed = [state]   # (phi, p) of jammed states, for the secant
            phi_lo = 0.0       # highest packing fraction found unjammed
            for target in sorted(P.tolist(), reverse=True):
                tp = target * unit
                for attempt in range(int(tries) + 1):
                    if state["p"] > 0 and 1 / accept <= state["p"] / tp <= accept:
                        break
                    if attempt == tries:
                        raise SettleError(f"pressure {target:g} not reached in {tries} rescalings (last p = "
                                          f"{state['p'] / unit:.4g} at phi {state['phi']:.6f}): raise tries or accept")
                    ref = state if state["p"] > 0 else jammed[-1]
                    if len(jammed) >= 2 and abs(jammed[-1]["phi"] - jammed[-2]["phi"]) > 1e-9:
                        a, b = jammed[-2], jammed[-1]
                        slope = (q(b["p"]) - q(a["p"])) / (b["phi"] - a["phi"])
                    else:  # first step: jamming near 0.84 (2D) / 0.64 (3D)
                        slope = q(ref["p"]) / max(ref["phi"] - (0.84 if d == 2 else 0.64), 1e-3)
                    if not slope > 0:
                        slope = q(ref["p"]) / 1e-2
                    phi_new = ref["phi"] + (q(tp) - q(ref["p"])) / slope
                    if phi_new <= phi_lo:  # below a packing fraction already found unjammed: bisect
                        phi_new = 0.5 * (phi_lo + ref["phi"])
                    phi_new = min(max(phi_new, 0.3), ref["phi"] + 0.05)
                    s = (state["phi"] / phi_new) ** (1.0 / d)
                    sim.command(f"change_box all x scale {s!r} y scale {s!r}" + (f" z scale {s!r}" if d == 3 else "")
                                + " remap", "isotropic")
                    # tolerance on the force scale of the target: mean contact force ~ p (f/p of the reference)
                    state = _fire(sim, base, fire_maxiter, ref["fbar"] * tp / ref["p"])
                    if state["p"] > tp / accept ** 2 or (state["p"] > 0 and state["residual"] < base.ftol):
                        state["fbar"] = _mean_force(sim)
                        jammed.append(state)
                    else:  # unjammed, or relaxing towards it: treat as below jamming
                        phi_lo = max(phi_lo, state["phi"])
                        state["p"] = 0.0
                if not state["residual"] < base.ftol:  # aim again at this state's own mean contact force
                    state = {**state, **_fire(sim, base, fire_maxiter)}
                net = _periodic_net(sim)
                res = periodic_residual(net)
                if not res < base.ftol:
                    raise SettleError(f"the periodic pack at P = {target:g} is not static after FIRE: max |net "
                                      f"force| = {res:.3g} x the mean contact force (needed < {base.ftol:g}); "
                                      f"raise fire_maxiter")
                if not np.all(net.periodic):
                    raise SettleError(f"the box is not periodic in every direction ({net.periodic.tolist()})")
                L = net.box_hi - net.box_lo
                pp = IsotropicParams._pour(base, width=float(L[0]))
                md = PourRecord(kn, 0.0, sim.number("dt"), sim.step, time.perf_counter() - t0, sim.version,
                                1).metadata(pp, lv)
                md.update({"protocol": "isotropic", "periodic_only": True, "gravity": 0.0, "k_t": 0.0,
                           "normal_law": base.normal, "k_n_lammps": k_law,
                           "lammps_script": "lammps_inputs/isotropic.lmp", "iso_target": "pressure",
                           "iso_target_value": float(target), "iso_phi": float(state["phi"]),
                           "iso_pressure": float(state["p"] / unit), "iso_phi_start": float(phi_start),
                           "iso_box_x": float(L[0]), "iso_box_y": float(L[1]), "aspect": float(base.aspect),
                           "sides": "periodic", "pressure_over_kn": pack_pressure(net) / kn,
                           "fire_iterations": int(state["iters"]), "static_residual": res,
                           "static_criterion": "max |net force| < ftol * mean contact force (no gravity)",
                           "wall_time_s": float(time.perf_counter() - t0)})
                out[target] = net.replace(metadata=md)
    return [out[t] for t in P.tolist()]


def _mean_force(sim):
    net = _periodic_net(sim)
    return float(np.mean(net.normal_forces)) if net.n_contacts else 0.0


def _periodic_net(sim):
    """The current state without gravity (the engine's extract adds the weight ``-m g`` as body force)."""
    net = sim.extract()
    return net.replace(body_forces=np.zeros_like(net.body_forces))


def _fire(sim, p, maxiter, fscale=None):
    """FIRE at constant box to ``max |net force| < ftol/10 * fscale`` (``fscale``: a contact-force scale,
    default the current mean contact force). Returns the packing fraction, the contact pressure (LAMMPS
    units), the static residual (:func:`periodic_residual`), the iterations and whether FIRE converged.
    An unjammed state (its overlaps relax away) ends with a pressure far below the target; the caller
    decides."""
    sim.command("run 0 post no", "isotropic")
    net = _periodic_net(sim)
    if fscale is None:
        fscale = float(np.mean(net.normal_forces)) if net.n_contacts else 0.0
    s0 = sim.step
    if fscale > 0 and net.n_contacts:
        sim.command("velocity all set 0 0 0", "isotropic")
        sim.minimize(f"0.0 {0.1 * p.ftol * fscale!r} {int(maxiter)} {2 * int(maxiter)}", "isotropic")
        sim.command("velocity all set 0 0 0", "isotropic")
        net = _periodic_net(sim)
    V = float(np.prod(net.box_hi - net.box_lo))
    vol = np.pi * net.radii ** 2 if p.dim == 2 else 4 / 3 * np.pi * net.radii ** 3
    return {"phi": float(np.sum(vol) / V), "p": pack_pressure(net) if net.n_contacts else 0.0,
            "residual": periodic_residual(net), "iters": sim.step - s0,
            "converged": sim.step - s0 < int(maxiter)}
