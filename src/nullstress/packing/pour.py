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
import re
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import InputError, SettleError
from ..network import ContactNetwork

__all__ = ["PourParams", "PourRecord", "PourSession", "parse_radii", "pour", "pour_session", "load_session",
           "lammps_variables", "stiffness_ladder", "SETTLES"]

PROTOCOLS = ("bulk", "rain")  # rain: packing.rain (grains a batch at a time, §3 physical deposition)

#: settle routes after the pour's fall (``PourParams.settle``):
#: ``md``: damped dynamics (fall with contact damping, then fix viscous, then a static test: settle_chunk.lmp);
#: ``fire``: the same fall for ``fire_switch`` of its length, then FIRE energy minimisation (settle_fire.lmp),
#: then the same static test with the full force field. ``fire`` needs frictionless (conservative) contacts.
SETTLES = ("md", "fire")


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
    settle : "md" (damped dynamics, today's route) or "fire" (FIRE minimisation after the fall), see
        :data:`SETTLES`; "fire" needs ``friction == 0``
    from_stiffness : None, or the kappa to pour at before raising it to ``stiffness`` in steps of
        ``continuation_factor``, re-settling (re-minimising with "fire") after each step: stiffness
        continuation, the same deposition history with stiffer grains
    continuation_factor : ratio of two successive kappa of the continuation (> 1)
    fire_switch : fraction of the fall phase (``fallfac`` free-fall times of the top of the insertion cloud)
        run as real dynamics before FIRE takes over; 0.5: the top of the cloud has fallen its own height
    fire_maxiter : iteration budget of each FIRE minimisation (one per stage); 500000: the kappa = 1e6 stage
        of a 7400-disk continuation took 109-182 thousand iterations (studies/light_cone), and 200000 refused
        one seed of four. The budget only decides whether a pack is refused: LAMMPS on one rank is
        deterministic, so a pack that converges within both budgets is the same pack
    fire_tmax : FIRE's largest time step in units of the dynamics' time step (``min_modify tmax``); 10
    sort_every : LAMMPS's spatial sort of the atoms in memory every N steps (``atom_modify sort N 0.0``); 0
        (default): never, as every committed study's packs were made. N > 0 (1000 is LAMMPS's own default)
        makes the FIRE iterations of large packs 1.4-1.6x cheaper (benchmarks/README.md) but changes the order of
        the force sums, so the trajectory differs in round-off: another pack of the same ensemble, not this
        one bit for bit. Recorded in ``/metadata`` (``sort_every``)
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
    settle: str = "md"
    from_stiffness: float | None = None
    continuation_factor: float = 10.0
    fire_switch: float = 0.5
    fire_maxiter: int = 500_000
    fire_tmax: float = 10.0
    sort_every: int = 0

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
        _check_settle(p)
        return p


def _check_settle(p):
    """The settle route and the stiffness continuation (raises :class:`InputError` before LAMMPS starts)."""
    if p.settle not in SETTLES:
        raise InputError(f"--settle {p.settle!r}: expected one of {', '.join(SETTLES)}")
    if p.settle == "fire" and p.friction > 0:
        raise InputError(f"--settle fire minimises the energy, which needs frictionless contacts (the tangential "
                         f"springs carry history); got --friction {p.friction:g}: use --settle md")
    if p.from_stiffness is not None:
        k0 = p.from_stiffness
        if not (k0 > 0 and math.isfinite(k0)):
            raise InputError(f"--from-stiffness {k0}: expected the kappa to pour at, > 0, e.g. 1e4")
        if not k0 < p.stiffness:
            raise InputError(f"--from-stiffness {k0:g} with --stiffness {p.stiffness:g}: a continuation raises "
                             f"kappa, so expected --from-stiffness < --stiffness (or drop --from-stiffness)")
        p.from_stiffness = float(k0)
    if not (p.continuation_factor > 1 and math.isfinite(p.continuation_factor)):
        raise InputError(f"continuation_factor={p.continuation_factor}: expected a ratio > 1, e.g. 10")
    if not 0 < p.fire_switch <= 1:
        raise InputError(f"fire_switch={p.fire_switch}: expected a fraction of the fall phase in (0, 1]")
    if int(p.fire_maxiter) != p.fire_maxiter or p.fire_maxiter < 1:
        raise InputError(f"fire_maxiter={p.fire_maxiter}: expected a whole number of iterations >= 1")
    p.fire_maxiter = int(p.fire_maxiter)
    if not (p.fire_tmax >= 1 and math.isfinite(p.fire_tmax)):
        raise InputError(f"fire_tmax={p.fire_tmax}: expected FIRE's largest step in units of the time step, "
                         ">= 1 (default 10)")
    if int(p.sort_every) != p.sort_every or p.sort_every < 0:
        raise InputError(f"--sort-every {p.sort_every}: expected a whole number of steps >= 0 between two "
                         f"spatial sorts of the atoms (0: never, the default; e.g. 1000)")
    p.sort_every = int(p.sort_every)


def stiffness_ladder(p: PourParams) -> list:
    """The kappa of every stage of the pour: ``[stiffness]``, or the continuation ``[k0, k0 r, ..., stiffness]``."""
    if p.from_stiffness is None:
        return [float(p.stiffness)]
    ks = [float(p.from_stiffness)]
    while ks[-1] * p.continuation_factor < p.stiffness * (1 - 1e-12):
        ks.append(ks[-1] * p.continuation_factor)
    return ks + [float(p.stiffness)]


def lammps_variables(p: PourParams) -> dict:
    """The ``pack_setup.lmp`` variables for these parameters (``kappa`` is the final stiffness; a continuation
    pours at ``kappa_start``)."""
    dmin, dmax, bi = parse_radii(p.radii)
    return {"dim": p.dim, "grains": p.grains, "seed": p.seed, "width": float(p.width),
            "periodic": int(p.sides == "periodic"), "kappa": float(p.stiffness), "mu": float(p.friction),
            "dmin": dmin, "dmax": dmax, "bidisperse": bi, "density": float(p.density), "g": float(p.gravity),
            "restitution": float(p.restitution), "ftol": float(p.ftol), "ketol": float(p.ketol),
            "max_steps": int(p.max_steps), "settle": p.settle, "fire_switch": float(p.fire_switch),
            "fire_maxiter": int(p.fire_maxiter), "fire_tmax": float(p.fire_tmax),
            "sort_every": int(p.sort_every),
            "cont_factor": float(p.continuation_factor),
            "kappa_start": float(p.from_stiffness or 0.0)}


SETTLE_PROTOCOLS = {
    "md": "fall with contact damping for fallfac free-fall times, fix viscous until max|f| < ftol m g and "
          "KE < kevisc, then an undamped static test (lammps_inputs/settle_chunk.lmp)",
    "fire": "fall with contact damping for fire_switch of the md fall phase, FIRE minimisation of elastic plus "
            "gravitational energy (gravity as fix efield on a charge q = m, flat walls as fix addforce, contact "
            "damping off; "
            "lammps_inputs/settle_fire.lmp), then the md static test with the full force field",
}


@dataclass(frozen=True)
class PourRecord:
    """What LAMMPS reported about a pour; :meth:`metadata` turns it and the parameters into the network's
    ``/metadata`` (every protocol parameter, the settle route and the stiffness history by name).

    Attributes
    ----------
    kn, kt, dt : the contact law and time step of the final stiffness
    steps : LAMMPS steps, i.e. force evaluations (a FIRE iteration is one step of the timestep counter)
    wall_s : wall time so far
    version : LAMMPS version
    nprocs : MPI ranks
    stages : one dict per stiffness stage: ``kappa``, ``steps`` (force evaluations of the stage), ``fire_iterations``
    fall_steps : steps of real dynamics before the first FIRE minimisation (``settle="fire"``), else 0
    python_s : wall time outside LAMMPS runs, or None
    fire_stops : ``(kappa, fire_iterations)`` of every FIRE minimisation that was stopped and later resumed from a
        partial file (:func:`pour`'s ``partial_network``): the stage and its iterations at the stop. A resumed
        FIRE starts again with zero velocities and FIRE's initial time step and mixing (one reset of its state)
    """

    kn: float
    kt: float
    dt: float
    steps: int
    wall_s: float
    version: str
    nprocs: int = 1
    stages: tuple = ()
    fall_steps: int = 0
    python_s: float | None = None
    fire_stops: tuple = ()

    def metadata(self, p: PourParams, lvars: dict | None = None) -> dict:
        lvars = lammps_variables(p) if lvars is None else lvars
        md = {f"param_{k}": v for k, v in lvars.items()}
        md.update({"protocol": p.protocol, "dim": p.dim, "grains": p.grains, "friction": float(p.friction),
                   "stiffness": float(p.stiffness), "k_n": float(self.kn),
                   "k_t": float(self.kt) if p.friction > 0 else 0.0,
                   "gravity": float(p.gravity), "density": float(p.density), "dt": float(self.dt), "seed": p.seed,
                   "radii": p.radii, "sides": p.sides, "width": float(p.width), "restitution": float(p.restitution),
                   "ftol": float(p.ftol), "ketol": float(p.ketol), "max_steps": int(p.max_steps),
                   "tangential_law": "linear_history" if p.friction > 0 else "none",
                   "normal_law": "hooke", "damping": "mass_velocity", "lammps_steps": int(self.steps),
                   "wall_time_s": float(self.wall_s), "lammps_version": str(self.version),
                   "nprocs": int(self.nprocs), "lammps_script": "lammps_inputs/pour.lmp",
                   "settle": p.settle, "settle_protocol": SETTLE_PROTOCOLS[p.settle],
                   "force_evaluations": int(self.steps),
                   "stiffness_protocol": "continuation" if p.from_stiffness is not None else "direct",
                   "continuation_factor": float(p.continuation_factor), "sort_every": int(p.sort_every)})
        if p.from_stiffness is not None:
            md["from_stiffness"] = float(p.from_stiffness)
        if p.settle == "fire":
            md.update({"fire_switch": float(p.fire_switch), "fire_maxiter": int(p.fire_maxiter),
                       "fire_fall_steps": int(self.fall_steps),
                       "fire_iterations": int(sum(s.get("fire_iterations", 0) for s in self.stages))})
        if self.stages:
            md["stiffness_stages"] = [float(s["kappa"]) for s in self.stages]
            md["stage_steps"] = [int(s["steps"]) for s in self.stages]
            md["stage_fire_iterations"] = [int(s.get("fire_iterations", 0)) for s in self.stages]
        if self.fire_stops:   # FIRE minimisations stopped (the end of a sitting) and resumed from a partial file
            md["fire_stop_kappa"] = [float(k) for k, _ in self.fire_stops]
            md["fire_stop_iterations"] = [int(n) for _, n in self.fire_stops]
        if self.python_s is not None:
            md["python_time_s"] = float(self.python_s)
        return md


def _metadata(p: PourParams, lvars: dict, kn, kt, dt, steps, wall, version, nprocs, python_s=None):
    """``PourRecord(...).metadata(p, lvars)`` (kept for callers of the old positional form)."""
    return PourRecord(kn, kt, dt, steps, wall, version, nprocs, python_s=python_s).metadata(p, lvars)


@dataclass
class PourSession:
    """A live one-rank LAMMPS instance holding a settled pour (a context manager that closes it).

    Attributes
    ----------
    sim : nullstress.engine.Simulation
    network : ContactNetwork       the settled state, metadata from :class:`PourRecord`
    report : nullstress.engine.SettleReport of the last settle
    record : PourRecord
    """

    sim: object
    network: ContactNetwork
    report: object
    record: PourRecord

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.sim.close()
        return False

    def __iter__(self):  # sim, network, report = pour_session(...)
        return iter((self.sim, self.network, self.report))


def settle_pack(sim, p: PourParams, progress=None, on_stage=None, start: "ContinuationStart | None" = None,
                on_partial=None):
    """Settle the pour set up in ``sim`` (``pack_setup.lmp`` run) by ``p.settle``, through every stiffness stage.

    ``md``: :meth:`Simulation.settle` (fall, viscous, static test). ``fire``: ``fire_switch`` of the fall phase
    as dynamics (``progress`` after every chunk, phase 1), FIRE (``settle_fire.lmp``), then the static test
    (phase 3) with the full force field. A continuation then sets each next kappa (:func:`stiffness_ladder`,
    :meth:`Simulation.set_stiffness`) and settles again: FIRE again, or the viscous and static phases.
    Each stage has the budget ``p.max_steps``. The static criterion is checked in Python by ``settle``.
    ``on_stage(kappa, report, stages, fall_steps)`` is called after every stage but the last, in the static
    state of that stage (e.g. to keep the intermediate packs of a continuation, :func:`pour_session`).
    With ``start`` (:func:`continuation_start`, its pack loaded in ``sim``) the stages up to ``start.index``
    are the start's own and the settle begins by raising kappa to the next one; a partial ``start`` (a stage
    stopped inside its FIRE) is already at its stage's kappa, and the settle begins by that stage's FIRE, with
    what is left of its ``fire_maxiter``. ``on_partial(kappa, stages, fall, steps, fire_iterations)`` is called
    in the state where a FIRE stopped, by a signal (Ctrl-C, SIGTERM: the stop file ends it within 100
    iterations) or out of its budget, before the interruption or the :class:`SettleError` is raised:
    ``steps`` and ``fire_iterations`` are that stage's so far.

    Returns ``(SettleReport, stages, fall_steps)``; the steps of ``stages`` count from the start of ``sim``.

    Raises
    ------
    SettleError
        A stage is not static within its budget, or FIRE stops above ``ftol`` (its numbers in the message).
    """
    from .. import engine
    from ..errors import SettleError, Terminated
    stages, fall = [], 0
    ladder = stiffness_ladder(p)
    resume = start is not None and start.partial is not None
    first = 0 if start is None else start.index + (0 if resume else 1)
    if start is not None:
        fall = start.fall_steps
    for i, kappa in enumerate(ladder):
        if i < first:
            continue
        s0 = sim.step
        fire_it = 0
        before = start.partial if resume and i == first else {"steps": 0, "fire_iterations": 0}
        if i > 0 and not (resume and i == first):
            sim.set_stiffness(kappa)
        if p.settle == "fire":
            if i == 0 and not resume:
                fall = int(math.ceil(p.fire_switch * sim.number("fall_steps")))
                chunk = int(sim.number("chunk"))
                done = 0
                while done < fall:
                    n = min(chunk, fall - done)
                    sim.command(f"run {n}", "fall")
                    done += n
                    if progress is not None:
                        progress(sim.step, 1, sim.number("kerel"), sim.number("frel"))
            def budget(n):   # a resumed stage's FIRE gets what its earlier FIRE left of the stage's budget
                sim.commands(["variable fire_maxiter delete", f"variable fire_maxiter index {int(n)}"], "fire")
            if before["fire_iterations"]:
                budget(p.fire_maxiter - before["fire_iterations"])

            def stopped():   # the state where this FIRE stopped, handed on (the stage so far)
                if on_partial is not None:
                    sim.command("run 0", "partial")
                    on_partial(float(kappa), tuple(stages), fall, before["steps"] + int(sim.step - s0),
                               before["fire_iterations"] + int(sim.number("fire_iter")))
            f0 = sim.step
            try:
                with engine.following(sim.log, progress, p.gravity, f"kappa {kappa:g}"):
                    sim.run_file(engine.INPUTS / "settle_fire.lmp", stage="fire")
            except (KeyboardInterrupt, Terminated):
                # raised as LAMMPS returned: if it had started this FIRE, the stop file ended it and the script
                # went on to its end (the dynamics force field back)
                if sim.has_variable("fire_start") and sim.number("fire_start") >= f0:
                    stopped()
                raise
            finally:
                if before["fire_iterations"]:
                    budget(p.fire_maxiter)
            fire_it = int(sim.number("fire_iter"))
            fm = sim.number("fire_fmax")
            if not fm < p.ftol:
                stopped()
                raise SettleError(f"FIRE stopped after {before['fire_iterations'] + fire_it} iterations at kappa "
                                  f"{kappa:g} with max |net force| = {fm:.3g} m g (needed < {p.ftol:g}): raise "
                                  f"--fire-maxiter (now {p.fire_maxiter}), or use --settle md")
            sim.restart_settle(phase=3, extra_steps=p.max_steps)
        elif i > 0:
            sim.restart_settle(phase=2, extra_steps=p.max_steps)
        rep = sim.settle(progress=progress)
        stages.append({"kappa": float(kappa), "steps": before["steps"] + int(sim.step - s0),
                       "fire_iterations": before["fire_iterations"] + fire_it})
        if on_stage is not None and i < len(ladder) - 1:
            on_stage(float(kappa), rep, tuple(stages), fall)
    return rep, stages, fall


#: protocol variables that may differ between a continuation and the pack it continues from: budgets only
_BUDGETS = ("max_steps", "fire_maxiter", "kappa", "kappa_start")


@dataclass(frozen=True)
class ContinuationStart:
    """Where a continuation picks up (:func:`continuation_start`): the static pack of one earlier stage.

    Attributes
    ----------
    network : ContactNetwork   the pack at ``kappa`` (its metadata says how it was made)
    index : int                its place in :func:`stiffness_ladder` of the continuation
    kappa : float
    stages : tuple             the stages that made it (``kappa``, ``steps``, ``fire_iterations``)
    fall_steps : int           its fall before the first FIRE minimisation
    partial : dict or None     a stage stopped inside its FIRE minimisation (a ``FILE.partial.kappa<K>.h5``):
                               ``steps`` and ``fire_iterations`` of the stage at ``kappa`` so far; the
                               continuation resumes that FIRE instead of raising kappa
    fire_stops : tuple         ``(kappa, fire_iterations)`` of every earlier stop inside a FIRE (PourRecord)
    """

    network: ContactNetwork
    index: int
    kappa: float
    stages: tuple
    fall_steps: int
    partial: dict | None = None
    fire_stops: tuple = ()


#: the value a ``param_*`` that a file does not record had when it was written (options added later)
_UNRECORDED = {"sort_every": 0}


def continuation_start(p: PourParams, start: ContactNetwork, name: str = "the start pack") -> ContinuationStart:
    """Check that ``start`` is the static pack of an earlier stage of ``p``'s continuation and say where.

    ``start`` must be a frictionless pour (a frictional pack's tangential springs would be lost in the file),
    without fixed grains, at a kappa on ``p``'s ladder below ``p.stiffness``, made with the same protocol as
    that stage (:func:`stage_params`: every ``param_*`` of its metadata equal, budgets aside).

    A partial file (``/metadata/partial_stage``: a stage stopped inside its FIRE) may be at any stage of the
    ladder, the last too, and resumes on any number of ranks.

    Raises
    ------
    InputError
        With what differs, before LAMMPS starts.
    """
    p = p.validated()
    md = dict(start.metadata)
    if md.get("lammps_script") != "lammps_inputs/pour.lmp" or "stiffness" not in md:
        raise InputError(f"{name}: not a pack poured by nullstress pack (no pour metadata); expected the output "
                         f"of nullstress pack, e.g. a FILE.kappa<K>.h5 stage of --stages all")
    if float(md.get("friction", 0.0)) > 0 or p.friction > 0:
        raise InputError(f"{name}: a continuation from a file is for frictionless packs (a frictional pack's "
                         f"tangential springs are not in the file); got mu = {float(md.get('friction', 0)):g}")
    if start.fixed.any():
        raise InputError(f"{name}: has {int(start.fixed.sum())} fixed grains; a continuation from a file needs "
                         f"a pour on a flat floor")
    kappa = float(md["stiffness"])
    ladder = stiffness_ladder(p)
    partial = md.get("partial_stage") is not None   # a stage stopped inside its FIRE: any stage, the last too
    if partial and p.settle != "fire":
        raise InputError(f"{name}: a stage stopped inside its FIRE minimisation resumes only with --settle fire")
    hits = [i for i, k in enumerate(ladder if partial else ladder[:-1]) if abs(k - kappa) <= 1e-9 * k]
    if not hits:
        if partial:
            raise InputError(f"{name}: a FIRE stopped at kappa {kappa:g}, which is not a stage of this "
                             f"continuation ({', '.join(f'{k:g}' for k in ladder)}); expected the same command")
        raise InputError(f"{name}: its kappa {kappa:g} is not an earlier stage of this continuation "
                         f"({', '.join(f'{k:g}' for k in ladder)}); expected one of "
                         f"{', '.join(f'{k:g}' for k in ladder[:-1])} below --stiffness {p.stiffness:g}")
    want = lammps_variables(stage_params(p, kappa))
    for key, value in want.items():
        if key in _BUDGETS:
            continue
        have = md.get(f"param_{key}", _UNRECORDED.get(key))
        same = (have == value if isinstance(value, str) else
                have is not None and math.isclose(float(have), float(value), rel_tol=1e-12, abs_tol=0.0))
        if not same:
            raise InputError(f"{name}: poured with {key} = {have!r}, this continuation needs {key} = {value!r}; "
                             f"expected a stage of the same pour (or drop the option that changes {key})")
    ks = [float(k) for k in md.get("stiffness_stages", [] if partial else [kappa])]
    steps = [int(x) for x in md.get("stage_steps", [] if partial else [md.get("lammps_steps", 0)])]
    fire = md.get("stage_fire_iterations")
    if fire is None:   # files written before stage_fire_iterations: the total on the last stage
        fire = [0] * (len(ks) - 1) + [int(md.get("fire_iterations", 0))] if ks else []
    stages = tuple({"kappa": k, "steps": n, "fire_iterations": int(f)} for k, n, f in zip(ks, steps, fire))
    stops = tuple((float(k), int(n)) for k, n in zip(md.get("fire_stop_kappa", []),
                                                     md.get("fire_stop_iterations", [])))
    part = ({"steps": int(md["partial_steps"]), "fire_iterations": int(md["partial_fire_iterations"])}
            if partial else None)
    if part and part["fire_iterations"] >= p.fire_maxiter:   # (the budget of a stage counts its every FIRE)
        raise InputError(f"{name}: its stage has had {part['fire_iterations']} FIRE iterations, its whole budget "
                         f"--fire-maxiter {p.fire_maxiter}: raise --fire-maxiter above {part['fire_iterations']}")
    return ContinuationStart(start, hits[0], kappa, stages, int(md.get("fire_fall_steps", 0)), part, stops)


def stage_params(p: PourParams, kappa: float) -> PourParams:
    """The parameters of the pour that an intermediate stage of ``p``'s continuation is: the same protocol
    stopped at ``kappa`` (a direct pour at ``p.from_stiffness``, a shorter continuation above it)."""
    import dataclasses
    k0 = p.from_stiffness
    return dataclasses.replace(p, stiffness=float(kappa),
                               from_stiffness=None if k0 is None or kappa <= k0 else float(k0))


def pour_session(params: PourParams | None = None, *, log=None, progress=None, stage_networks=None,
                 start: ContactNetwork | None = None, partial_network=None, **kw) -> PourSession:
    """Pour and settle a pack in this process and keep the LAMMPS instance: the one in-process pour.

    Set-up (``pack_setup.lmp``), the insertion check, :func:`settle_pack`, the metadata record and the
    extraction, in that order; the caller owns ``session.sim`` (``with pour_session(p) as s: ...`` closes it),
    so responses and compressions are measured in exactly the settled state with its contact history.
    ``stage_networks(kappa, network)`` receives the static pack of every intermediate stage of a stiffness
    continuation, with the metadata of the pour it is (:func:`stage_params`; ``/metadata/stage_of`` is the
    final kappa): one continuation to 1e6 from 1e4 then also gives the packs at 1e4 and 1e5.
    ``start``: continue the continuation from this static pack of one of its earlier stages
    (:func:`continuation_start`) instead of pouring: its configuration is loaded and kappa raised from there
    (or, from a partial file, its stage's FIRE resumed). ``partial_network(kappa, network)``: see :func:`pour`.

    Raises
    ------
    InputError
        Bad parameters, or LAMMPS inserted fewer grains than asked. :class:`SettleError` if not static.
    """
    from .. import engine
    p = (params or PourParams(**kw)).validated()
    lvars = lammps_variables(p)
    st = None if start is None else continuation_start(p, start)
    t0 = time.perf_counter()
    sim = engine.Simulation(log=log)
    try:
        if st is None:
            sim.run_file(engine.INPUTS / "pack_setup.lmp", {**lvars, "python_driver": 1}, stage="setup")
        else:
            sim.load_network(st.network, variables={**lvars, "kappa": st.kappa, "kappa_start": 0.0,
                                                    "python_driver": 1}, stage="continue")
        _check_inserted(int(sim.lmp.get_natoms()), p)
        t_set = time.perf_counter()
        prior = () if st is None else st.stages
        stops = () if st is None else st.fire_stops
        # the start's steps: its finished stages, and the part of a stage it was stopped inside (partial)
        prior_steps = sum(s_["steps"] for s_ in prior) + (st.partial["steps"] if st and st.partial else 0)

        def keep(kappa, rep_k, stages_k, fall_k):
            pk = stage_params(p, kappa)
            rec_k = PourRecord(sim.number("kn"), sim.number("kt"), sim.number("dt"), prior_steps + rep_k.steps,
                               time.perf_counter() - t0, sim.version, 1, prior + stages_k, fall_k, fire_stops=stops)
            md_k = rec_k.metadata(pk)
            md_k["stage_of"] = float(p.stiffness)
            _mark_continued(md_k, st)
            stage_networks(kappa, sim.extract(metadata=md_k))

        def keep_partial(kappa, stages_k, fall_k, steps_k, fire_k):
            md_k = _partial_metadata(p, kappa, (sim.number("kn"), sim.number("kt"), sim.number("dt")),
                                     time.perf_counter() - t0, sim.version, 1, prior + stages_k, fall_k, stops,
                                     steps_k, fire_k, st)
            partial_network(kappa, sim.extract(metadata=md_k))

        rep, stages, fall = settle_pack(sim, p, progress, on_stage=keep if stage_networks else None, start=st,
                                        on_partial=keep_partial if partial_network and p.settle == "fire" else None)
        t_run = time.perf_counter()
        rec = PourRecord(sim.number("kn"), sim.number("kt"), sim.number("dt"), prior_steps + rep.steps, t_run - t0,
                         sim.version, 1, prior + tuple(stages), fall, fire_stops=stops)
        md = rec.metadata(p, lvars)
        net = sim.extract(metadata=md)
        t_end = time.perf_counter()
        # share of the time not spent in LAMMPS runs (set-up parsing, extraction, checks): benchmarks/pack.py
        rec = PourRecord(rec.kn, rec.kt, rec.dt, rec.steps, t_end - t0, rec.version, 1, rec.stages, fall,
                         python_s=(t_set - t0) + (t_end - t_run), fire_stops=stops)
        md = rec.metadata(p, lvars)
        _mark_continued(md, st)
        exits = int(sim.number("visc_budget_exits")) if sim.has_variable("visc_budget_exits") else 0
        if exits:   # the viscous phase reached its budget with balanced forces; the static test decided
            md["viscous_budget_exits"] = exits
        net = net.replace(metadata=md)
        return PourSession(sim, net, rep, rec)
    except BaseException:
        sim.close()
        raise


def _mark_continued(md: dict, st: "ContinuationStart | None") -> None:
    """Record in ``/metadata`` that a pour continued from the file of an earlier stage (``--continue``)."""
    if st is not None:
        md["continued_from_stiffness"] = float(st.kappa)
        md["continued_from_steps"] = int(sum(s_["steps"] for s_ in st.stages))
        if st.partial is not None:   # from inside that stage's FIRE (a partial file), not from its static pack
            md["continued_from_partial"] = 1
            md["continued_from_steps"] += int(st.partial["steps"])


def load_session(network: ContactNetwork, *, restart=None, log=None, phase: int = 2, max_steps=None):
    """A live one-rank LAMMPS instance holding ``network``'s pack, settled again: ``(Simulation, baseline)``.

    With ``restart`` (a restart file written by the pack step) the contact history is exact; otherwise the
    configuration is loaded (:meth:`Simulation.load_network`) with the protocol variables of its metadata
    (``param_*``) and re-settled from ``phase`` (2: viscous then static test; 3: static test only). For
    frictional packs the tangential history is rebuilt, so the returned baseline, not ``network``, is the
    state that later measurements are made about. The caller closes the simulation.
    """
    from .. import engine
    md = dict(network.metadata)
    lv = {k[6:]: v for k, v in md.items() if k.startswith("param_")}
    lv.pop("kappa_start", None)  # the pack is loaded at its final stiffness
    sim = (engine.Simulation.from_restart(restart, log=log, variables=lv) if restart is not None
           else engine.Simulation(log=log))
    try:
        if restart is None:
            sim.load_network(network, variables=lv)
        sim.restart_settle(phase=phase, extra_steps=max_steps)
        sim.settle()
        return sim, sim.extract(metadata=md)
    except BaseException:
        sim.close()
        raise


def pour(params: PourParams | None = None, *, log=None, progress=None, nprocs: int = 1, dumps=None,
         stage_networks=None, start: ContactNetwork | None = None, partial_network=None, **kw) -> ContactNetwork:
    """Pour and settle a pack in LAMMPS; return its contact network.

    Parameters
    ----------
    params : PourParams, or keyword arguments of it
    log : path or None
        LAMMPS log file (beside the output file); ``None``: a temporary file, deleted.
    progress : callable(step, phase, ke_mgd, max_force_mg) or None
        Called after every settle chunk.
    nprocs : int
        1: LAMMPS in this process (:func:`pour_session`). P > 1: ``mpirun -np P lmp -in pour.lmp`` (the same
        settle routes and continuation, written in the script) and dumps read back.
    dumps : str or None
        Prefix of the final LAMMPS dumps (``.atoms.dump``, ``.contacts.dump``, ``.walls.dump``).
    stage_networks : callable(kappa, ContactNetwork) or None
        Receives the static pack of every intermediate stage of a continuation (:func:`pour_session`).
    start : ContactNetwork or None
        Continue ``params``'s stiffness continuation from this static pack of one of its earlier stages
        (:func:`continuation_start`; e.g. a ``FILE.kappa<K>.h5`` of an interrupted ``--stages all`` run) instead
        of pouring. The result records ``continued_from_stiffness``; on one rank LAMMPS starts from the
        file's positions, so it is the same protocol but not bit for bit the uninterrupted run. A partial
        file (``partial_network``) resumes the FIRE minimisation of its stage.
    partial_network : callable(kappa, ContactNetwork) or None
        ``settle="fire"``: if this pour is stopped (Ctrl-C, SIGTERM) inside a FIRE minimisation, LAMMPS ends it
        within 100 iterations, and if a FIRE runs out of ``fire_maxiter``, this receives that stage so far (not
        static; ``/metadata/partial_stage``) before the interruption or the error is raised. Given as
        ``start``, it resumes that FIRE with the rest of the stage's ``fire_maxiter`` (``PourRecord.fire_stops``
        records every stop). On several ranks ``pour.lmp`` writes it (label ``partial``), on one rank Python.

    Returns
    -------
    ContactNetwork
        With ``metadata`` holding every protocol parameter (see :class:`PourRecord`).

    Raises
    ------
    InputError
        Bad parameters. :class:`SettleError` if not static within ``max_steps``.
    """
    p = (params or PourParams(**kw)).validated()
    lvars = lammps_variables(p)
    if int(nprocs) < 1:
        raise InputError(f"--np {nprocs}: expected a number of MPI ranks >= 1")
    st = None if start is None else continuation_start(p, start)
    tmpdir = tempfile.TemporaryDirectory(prefix="nullstress-pour-")
    try:
        logp = Path(log) if log else Path(tmpdir.name) / "log.lammps"
        t0 = time.perf_counter()
        if int(nprocs) == 1:
            with pour_session(p, log=logp, progress=progress, stage_networks=stage_networks, start=start,
                              partial_network=partial_network) as s:
                if dumps:
                    s.sim.write_dumps(dumps)
                return s.network
        return _pour_mpi(p, lvars, logp, progress, dumps, int(nprocs), tmpdir.name, t0, stage_networks, st,
                         partial_network)
    finally:
        tmpdir.cleanup()


def _check_inserted(n, p):
    if n < p.grains:
        raise InputError(f"LAMMPS inserted only {n} of {p.grains} grains (create_atoms random ran out of tries): "
                         f"use a wider channel (--width) or fewer grains")


def _mpi_log(p, text, lvars, st):
    """What a ``pour.lmp`` log of LAMMPS on several ranks says about the pour so far: the contact law of each
    stage, the stages finished (with the start file's own first), the fall steps and the stage dumps written."""
    m = re.search(r"^nullstress-params kn (\S+) kt (\S+) etan \S+ dt (\S+) inserted (\d+)", text, re.M)
    kn, kt, dt, n = float(m.group(1)), float(m.group(2)), float(m.group(3)), int(m.group(4))
    _check_inserted(n, p)
    laws = [(kn, kt, dt)]   # the contact law of each stage
    for ms in re.finditer(r"^nullstress-stiffness kappa \S+ kn (\S+) dt (\S+)", text, re.M):  # continuation
        kn, dt = float(ms.group(1)), float(ms.group(2))
        kt = kn * float(lvars.get("ktratio", 2 / 7))
        laws.append((kn, kt, dt))
    final_law = laws[-1]
    stages, last = [], 0
    fire = [int(x) for x in re.findall(r"^nullstress-fire kappa \S+ iterations (\d+)", text, re.M)]
    for k, ms in enumerate(re.finditer(r"^nullstress-stage kappa (\S+) step (\d+)", text, re.M)):
        stages.append({"kappa": float(ms.group(1)), "steps": int(ms.group(2)) - last,
                       "fire_iterations": fire[k] if k < len(fire) else 0})
        last = int(ms.group(2))
    fall = int(math.ceil(p.fire_switch * float(re.search(r"fall_steps (\d+)", text).group(1)))) \
        if p.settle == "fire" else 0
    prior = ()
    if st is not None:   # the start's own stages come first; laws[0] is the start's contact law
        prior, fall = st.stages, st.fall_steps
        if st.partial is None:
            laws = laws[1:]
        elif stages:     # a resumed FIRE (laws[0] is its stage's law): the stage's steps before the stop count
            stages[0] = {**stages[0], "steps": stages[0]["steps"] + st.partial["steps"],
                         "fire_iterations": stages[0]["fire_iterations"] + st.partial["fire_iterations"]}
    marks = re.findall(r"^nullstress-stage-dumps kappa (\S+) prefix (\S+)", text, re.M)
    out = {"laws": laws, "final_law": final_law, "stages": list(prior) + stages, "prior": prior, "fall": fall,
           "marks": marks, "stops": () if st is None else st.fire_stops, "partial": None}
    # stopped inside a FIRE (the stop file): the stage so far, counted from the last finished stage (or from
    # the stop this run resumed, if it is still that stage)
    mp = re.search(r"^nullstress-partial kappa (\S+) step (\d+) fire_iterations (\d+)", text, re.M)
    md = re.search(r"^nullstress-partial-dumps kappa \S+ prefix (\S+)", text, re.M)
    if mp and md:
        steps_k, fire_k = int(mp.group(2)) - last, int(mp.group(3))
        if st is not None and st.partial is not None and not stages:
            steps_k, fire_k = steps_k + st.partial["steps"], fire_k + st.partial["fire_iterations"]
        out["partial"] = {"kappa": float(mp.group(1)), "steps": steps_k, "fire_iterations": fire_k,
                          "prefix": md.group(1), "law": laws[len(stages)]}
    return out


def _read_dumps(prefix, p) -> ContactNetwork:
    """The pack in LAMMPS's dumps ``prefix.{atoms,contacts,walls}.dump`` (pack_output.lmp)."""
    from .. import io
    return io.read_lammps_dumps(prefix + ".atoms.dump", prefix + ".contacts.dump", prefix + ".walls.dump",
                                gravity=p.gravity, dim=p.dim)


def _mpi_pack(prefix, p, metadata, what) -> ContactNetwork:
    """The pack in LAMMPS's dumps ``prefix.*`` with ``metadata``, refused (``what``, the residual) unless it
    meets the static criterion recomputed in Python."""
    net = _read_dumps(prefix, p).replace(metadata=metadata)
    res = net.max_residual()
    if not res < p.ftol:
        raise SettleError(f"{what}, but the residual recomputed from its dumps is {res:.3g} mg "
                          f"(needed < {p.ftol:g})")
    return net


def _mpi_stage_networks(p, log, nprocs, t_wall, version, stage_networks, st):
    """Every earlier stage whose dumps LAMMPS wrote, as pour_session's keep() records it (the pour that stage
    is; its wall time is when LAMMPS wrote its dumps), handed to ``stage_networks(kappa, network)``."""
    import os
    prior = log["prior"]
    for k, (kap, pre) in enumerate(log["marks"]):
        kappa = float(kap)
        pk = stage_params(p, kappa)
        st_k = tuple(log["stages"][:len(prior) + k + 1])
        kn_k, kt_k, dt_k = log["laws"][k]
        rec_k = PourRecord(kn_k, kt_k, dt_k, sum(s_["steps"] for s_ in st_k),
                           os.path.getmtime(pre + ".atoms.dump") - t_wall, version, nprocs, st_k, log["fall"],
                           fire_stops=tuple(log["stops"]))
        md_k = rec_k.metadata(pk)
        md_k["stage_of"] = float(p.stiffness)
        _mark_continued(md_k, st)
        stage_networks(kappa, _mpi_pack(pre, p, md_k, f"LAMMPS on {nprocs} ranks: the kappa = {kappa:g} stage was "
                                                      f"static in LAMMPS"))


def _partial_metadata(p, kappa, law, wall, version, nprocs, done, fall, stops, steps, fire_iterations,
                      st) -> dict:
    """``/metadata`` of a stage stopped inside its FIRE (a partial file): that of the stage's pour
    (:func:`stage_params`; ``law`` = its ``(k_n, k_t, dt)``, ``done`` the finished stages, ``stops`` the earlier
    stops, this one added) with ``partial_stage`` (its kappa), ``partial_steps`` and ``partial_fire_iterations``
    (the stage so far); :func:`continuation_start` resumes it."""
    rec = PourRecord(*law, sum(s_["steps"] for s_ in done) + steps, wall, version, nprocs, tuple(done), fall,
                     fire_stops=tuple(stops) + ((float(kappa), int(fire_iterations)),))
    md = rec.metadata(stage_params(p, kappa))
    md.update({"stage_of": float(p.stiffness), "partial_stage": float(kappa), "partial_steps": int(steps),
               "partial_fire_iterations": int(fire_iterations)})
    _mark_continued(md, st)
    return md


def _mpi_partial(p, log, nprocs, t_wall, version, partial_network, st):
    """The stage LAMMPS was stopped in, inside its FIRE minimisation (``nullstress-partial`` in the log), handed
    to ``partial_network(kappa, network)``: not static, its metadata that of the stage's pour (:func:`stage_params`)
    with ``partial_stage`` (its kappa), ``partial_steps`` and ``partial_fire_iterations`` (the stage so far) and
    the stop among ``fire_stop_*``; :func:`continuation_start` resumes it."""
    import os
    part = log["partial"]
    md = _partial_metadata(p, part["kappa"], part["law"],
                           os.path.getmtime(part["prefix"] + ".atoms.dump") - t_wall, version, nprocs,
                           log["stages"], log["fall"], log["stops"], part["steps"], part["fire_iterations"], st)
    partial_network(part["kappa"], _read_dumps(part["prefix"], p).replace(metadata=md))


def _pour_mpi(p, lvars, logp, progress, dumps, nprocs, tmp, t0, stage_networks=None, st=None,
              partial_network=None):
    from .. import engine
    prefix = dumps or str(Path(tmp) / "pack")
    stage_prefix = str(Path(tmp) / "stage")   # the earlier stages' dumps (stage_dumps 1), read back below
    t_wall = time.time()
    extra = {}
    if st is not None:   # pour.lmp's from_data branch: load the start pack, raise kappa from there
        extra = {**engine.write_data_file(st.network, Path(tmp) / "start.data"), "from_data": 1,
                 "start_kappa": st.kappa}
        if st.partial is not None:   # ... or FIRE again at its kappa, with what is left of the stage's budget
            extra.update(resume_fire=1, fire_maxiter=max(1, int(p.fire_maxiter) - st.partial["fire_iterations"]))
    if partial_network is not None and p.settle == "fire":   # a stop ends FIRE and writes the stage so far
        extra.update(partial_prefix=str(Path(tmp) / "partial"))
    with engine.Simulation() as sim:
        version = sim.version
    try:
        steps, wall = engine.run_lmp_mpi(nprocs, {**lvars, "python_driver": 0, "write_dumps": 1, "dumps": prefix,
                                                  **({"stage_dumps": 1, "stage_prefix": stage_prefix}
                                                     if stage_networks else {}),
                                                  **extra},
                                         logp, progress=progress,
                                         stop_file=Path(tmp) / "stop" if "partial_prefix" in extra else None,
                                         label=f"kappa {st.kappa if st is not None else stiffness_ladder(p)[0]:g}")
    except BaseException:
        # interrupted (a signal, a timeout) or failed after some stages: the stages LAMMPS finished are whole
        # static packs in their dumps, which live in ``tmp`` and would go with it. Hand them on as a run that
        # ends normally does (``nullstress pack --stages all`` writes them, and --resume continues from there),
        # and the stage a stop ended inside its FIRE, as a partial file to resume from
        keeping = stage_networks is not None or partial_network is not None
        text = Path(logp).read_text(errors="replace") if keeping and Path(logp).exists() else ""
        if "nullstress-stage-dumps" in text or "nullstress-partial-dumps" in text:   # (else nothing to keep)
            try:
                log = _mpi_log(p, text, lvars, st)
                if stage_networks is not None:
                    _mpi_stage_networks(p, log, nprocs, t_wall, version, stage_networks, st)
                if partial_network is not None and log["partial"] is not None:
                    _mpi_partial(p, log, nprocs, t_wall, version, partial_network, st)
            except Exception as e:   # never hide why the run stopped
                import warnings
                warnings.warn(f"the finished stages of the interrupted run could not be kept: {e}", RuntimeWarning)
        raise
    text = logp.read_text(errors="replace")
    log = _mpi_log(p, text, lvars, st)
    kn, kt, dt = log["final_law"]
    stages, fall = log["stages"], log["fall"]
    steps += sum(s_["steps"] for s_ in log["prior"]) + (st.partial["steps"] if st and st.partial else 0)
    ver = re.search(r"^LAMMPS \((.*)\)", text, re.M)
    if stage_networks is not None:
        _mpi_stage_networks(p, log, nprocs, t_wall, version, stage_networks, st)
    md = PourRecord(kn, kt, dt, steps, time.perf_counter() - t0, version, nprocs, tuple(stages), fall,
                    fire_stops=tuple(log["stops"])).metadata(p, lvars)
    if ver:
        md["lammps_version_string"] = ver.group(1)
    _mark_continued(md, st)
    return _mpi_pack(prefix, p, md, f"LAMMPS on {nprocs} ranks stopped as static after {steps} steps")
