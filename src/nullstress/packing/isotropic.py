"""The isotropic-compression control: a frictionless pack with no gravity-deposition history.

Grains are placed at random in a fully periodic box with no gravity, compressed isotropically by LAMMPS
``fix deform`` until a target pressure (or packing fraction) and relaxed; then the vertical is made
non-periodic, a flat floor (wall fix ``floor``, as ``physics.lmp``) is put under the lowest grain, gravity
is turned on and the pack is settled with :meth:`nullstress.engine.Simulation.settle` to the static
criterion of :func:`nullstress.packing.pour.pour`. The protocol lives in ``lammps_inputs/isotropic.lmp``
(runnable by hand with ``lmp -in``); this module validates parameters, drives the script in process and
returns the :class:`ContactNetwork` with the same metadata keys as a pour (``protocol = "isotropic"``).

The question it answers (paper §6.4): does the light cone of a point load need the anisotropic
contact fabric that gravity deposition builds, or does a jammed isotropic fabric, loaded the same way,
respond the same?
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import InputError, SettleError
from ..network import ContactNetwork
from .pour import PourParams, PourRecord, lammps_variables

__all__ = ["IsotropicParams", "isotropic", "isotropic_variables"]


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
              params: IsotropicParams | None = None, **kw) -> ContactNetwork:
    """Compress a frictionless pack isotropically, give it a floor, load it by gravity and settle it.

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
