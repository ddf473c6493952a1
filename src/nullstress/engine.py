"""The LAMMPS engine: the only module of nullstress that imports ``lammps``.

API for the modules that build on it (response, compression, relaxation)
-----------------------------------------------------------------------
``Simulation(log=PATH)`` is a context manager that owns one LAMMPS instance (one rank, this process). Its
log goes to ``log`` (a file beside the output), never to the terminal. Every LAMMPS failure becomes
:class:`nullstress.LammpsError` carrying LAMMPS's message, the script and the stage name.

>>> with Simulation(log="pack.log") as sim:                                   # doctest: +SKIP
...     sim.run_file(INPUTS / "pack_setup.lmp", {"dim": 2, "grains": 300, "python_driver": 1}, stage="setup")
...     report = sim.settle(progress=callback)        # loops settle_chunk.lmp until static, or SettleError
...     net = sim.extract(metadata={...})              # ContactNetwork, forces in docs/conventions.md signs
...     sim.add_force(rows=[17], vector=[0, -0.5])     # fix addforce on one grain (rows of ``net``)
...     sim.restart_settle()                           # viscous + static phases again, from the current state
...     sim.clear_force()
...     sim.write_restart("pack.restart")              # keeps contact history (linear_history)

Methods
    ``command(cmd, stage)`` / ``commands(list, stage)``  run LAMMPS commands.
    ``set_variables(dict)``  define index variables *before* a script, so they win over its defaults.
    ``run_file(path, variables, stage)``  run one of ``lammps_inputs/*.lmp``.
    ``minimize(args, stage)``  ``minimize args`` that SIGTERM or Ctrl-C ends within 100 iterations (a signal
        otherwise waits for LAMMPS to return; settle_fire.lmp does the same for the FIRE settle).
    ``settle(progress, max_steps)`` -> :class:`SettleReport`  loop ``settle_chunk.lmp`` until LAMMPS says
        static, then check the residual recomputed in Python from the extracted forces; raises SettleError.
    ``restart_settle(phase=2)``  set the settle state machine back (2: viscous first, 3: static test only)
        and move the step budget on, for re-settling after a perturbation.
    ``extract(metadata)`` -> ContactNetwork   per-atom arrays sliced to the local count (never ghost rows),
        sorted by atom id; only touching, force-bearing contacts; wall contacts from each wall fix.
    ``add_force(rows, vector, name)`` / ``clear_force(name)``  fix addforce on a group of grains; the
        applied force is included in ``body_forces`` of the next :meth:`extract`.
    ``set_gravity(g)``  change gravity (compression by weight; k_n stays, so kappa falls as 1/g);
        ``set_stiffness(kappa)`` re-issue the contact law of grains and walls with a new kappa at the current
        g (pair contact history kept, wall tangential history restarts, time step follows) -> new k_n.
    ``write_restart(path)`` / ``Simulation.from_restart(path, log)``  binary restart, history included.
    ``load_network(net, **law)``  build a simulation holding exactly the configuration of a ContactNetwork
        (positions, radii, masses, fixed grains frozen with fix setforce, flat walls where it had walls);
        for relaxing a geometric pack.
    ``write_dumps(prefix)``  the dumps ``nullstress import-lammps`` reads (see docs/lammps.md).
    ``variable(name)`` / ``number(name)``  value of a LAMMPS variable (str or float); e.g. ``kn``, ``kt``, ``dt``,
        ``kerel`` (KE per grain / m g d), ``frel`` (max |f| / m g), ``phase``, ``settled``.

Multi-rank runs do not go through this class: :func:`run_lmp_mpi` launches the wheel's ``lmp`` under the
mpich wheel's ``mpirun`` on the same scripts (``pour.lmp`` contains the settle loop and writes dumps) and
Python imports the dumps (``io.read_lammps_dumps``).

Units are LAMMPS ``lj``: mean diameter ~ 1, density 1, g = 1 by default. The dimensionless stiffness is
``kappa = k_n d / (m g)`` with ``d`` and ``m`` the diameter and mass of a mean-diameter grain.
"""
from __future__ import annotations

import contextlib
import ctypes
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, LammpsError, SettleError, Terminated
from .network import ContactNetwork

__all__ = ["INPUTS", "Simulation", "SettleReport", "preload_mpi", "lammps_module", "lammps_version",
           "run_lmp_mpi", "mpi_process", "mpirun_path", "lmp_path", "WALL_FIXES"]

#: folder of the LAMMPS scripts shipped with nullstress
INPUTS = Path(__file__).resolve().parents[2] / "lammps_inputs"
if not (INPUTS / "pour.lmp").exists():  # a non-editable install ships them as nullstress/lammps_inputs
    INPUTS = Path(__file__).resolve().parent / "lammps_inputs"

#: wall fix ids the pack scripts define, in label order (``wall_names`` of the network)
WALL_FIXES = ("floor", "xlo", "xhi", "ylo", "yhi")


def _misaligned(L, dx, dxij) -> int:
    """How many rows of ``dx = x_i - x_j`` (the ids of compute property/local) differ, after the minimum image
    of the periodic box, from pair/local's ``x_i - x_j`` (``dxij``)."""
    bx = L.extract_box()
    d = dx.shape[1]
    span = np.array(bx[1][:d], float) - np.array(bx[0][:d], float)
    per = np.array(bx[5][:d], bool)
    dx = dx.copy()
    dx[:, per] -= span[per] * np.round(dx[:, per] / span[per])
    return int((np.abs(dx - dxij).max(axis=1) > 1e-9 * (1.0 + span.max())).sum()) if len(dx) else 0


#: the two contact computes, re-created from physics.lmp's own argument variables (extract)
_CONTACT_COMPUTES = {"cprop": "compute cprop all property/local ${cprop_args}",
                     "cpl": "compute cpl all pair/local ${cpl_args}"}

_LAMMPS = None


# ---------------------------------------------------------------------------------------------- loading
def _mpich_file(name):
    try:
        files = importlib.metadata.files("mpich") or []
    except importlib.metadata.PackageNotFoundError:
        raise LammpsError("the 'mpich' wheel is not installed, and the lammps wheel needs its libmpi.so.12: "
                          "run `pip install lammps[mpi]` (or `pip install mpich`) in this environment",
                          stage="load") from None
    hits = [f for f in files if f.name == name]
    if not hits:
        raise LammpsError(f"the 'mpich' wheel lists no {name}; reinstall it with "
                          f"`pip install --force-reinstall mpich`", stage="load")
    return Path(os.path.realpath(hits[0].locate()))


def preload_mpi() -> Path:
    """Load ``libmpi.so.12`` from the mpich wheel with ``RTLD_GLOBAL`` so that ``import lammps`` works.

    The wheel's ``libmpi.so`` is a broken stub; the real library is ``libmpi.so.12`` (in ``<venv>/lib``).
    """
    path = _mpich_file("libmpi.so.12")
    if not path.exists():
        raise LammpsError(f"{path} (from the mpich wheel) does not exist; reinstall with "
                          f"`pip install --force-reinstall mpich`", stage="load")
    try:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except OSError as exc:
        raise LammpsError(f"cannot load {path}: {exc}", stage="load") from None
    return path


def lammps_module():
    """The ``lammps`` Python module, imported after :func:`preload_mpi`."""
    global _LAMMPS
    if _LAMMPS is None:
        preload_mpi()
        try:
            import lammps
        except ImportError as exc:
            raise LammpsError(f"cannot import lammps ({exc}): run `pip install lammps[mpi]`", stage="load") from None
        _LAMMPS = lammps
    return _LAMMPS


def lammps_version() -> str:
    """LAMMPS version string of the wheel, e.g. ``"22 Jul 2025 - Update 4 (20250722)"``."""
    with Simulation() as sim:
        return sim.version


def mpirun_path() -> Path:
    """The mpich wheel's ``mpirun``."""
    p = _mpich_file("mpirun")
    if not p.exists():
        raise LammpsError(f"mpirun of the mpich wheel not found at {p}", stage="mpirun")
    return p


def lmp_path() -> Path:
    """The wheel's ``lmp`` launcher (beside this Python)."""
    for cand in (Path(sys.executable).parent / "lmp", shutil.which("lmp")):
        if cand and Path(cand).exists():
            return Path(cand)
    raise LammpsError("the lammps wheel's `lmp` executable was not found beside python", stage="mpirun")


# ---------------------------------------------------------------------------------------------- results
@dataclass
class SettleReport:
    """How a settle ended.

    Attributes
    ----------
    steps : int          total LAMMPS steps so far (timestep counter)
    phase : int          1 fall, 2 viscous, 3 static test
    max_force_mg : float LAMMPS's max |net force| / mean grain weight
    ke_mgd : float       kinetic energy (translational + rotational) per grain / (m g d)
    residual_mg : float  max residual recomputed in Python from the extracted contact forces
    wall_time_s : float
    history : list of (step, phase, ke_mgd, max_force_mg)
    """

    steps: int
    phase: int
    max_force_mg: float
    ke_mgd: float
    residual_mg: float = float("nan")
    wall_time_s: float = 0.0
    history: list = field(default_factory=list)


def _fmt(v):
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return str(int(v))
    return str(v)


# ---------------------------------------------------------------------------------------------- Simulation
def write_data_file(net: ContactNetwork, path) -> dict:
    """Write ``net``'s configuration as a LAMMPS data file (atom style sphere: id type diameter density x y z)
    and return the ``load.lmp`` variables that place its walls and box (``data_file``, ``dim``, ``periodic``,
    ``width``, ``wall_*``). Velocities are not written (zero): the file holds a static pack.

    Fixed grains are not marked in the file (:meth:`Simulation.load_network` freezes them by id).
    """
    d = net.dim
    lo, hi = np.zeros(3), np.zeros(3)
    lo[:d], hi[:d] = net.box_lo, net.box_hi
    if d == 2:
        lo[2], hi[2] = -0.5, 0.5
    x3 = np.zeros((net.n_grains, 3))
    x3[:, :d] = net.positions
    # read_data turns a sphere's density into mass with the ball volume even in 2D
    dens = net.masses / (4 / 3 * np.pi * net.radii**3)
    with open(path, "w") as fh:
        fh.write("nullstress network\n\n")
        fh.write(f"{net.n_grains} atoms\n1 atom types\n\n")
        for k, a in enumerate("xyz"):
            fh.write(f"{float(lo[k])!r} {float(hi[k])!r} {a}lo {a}hi\n")
        fh.write("\nAtoms # sphere\n\n")
        for i in range(net.n_grains):  # small text file; one line per grain
            fh.write(f"{int(net.ids[i])} 1 {float(2 * net.radii[i])!r} {float(dens[i])!r} "
                     f"{float(x3[i, 0])!r} {float(x3[i, 1])!r} {float(x3[i, 2])!r}\n")
    per = net.periodic
    # walls where the pack had them: the floor at the bottom of the box, side walls at its edges
    v = {"dim": d, "data_file": str(path), "periodic": int(bool(per[0])),
         "width": float(net.box_hi[0] - net.box_lo[0]), "wall_floor": float(net.box_lo[-1]),
         "wall_xlo": float(net.box_lo[0]), "wall_xhi": float(net.box_hi[0])}
    if d == 3:
        v.update(wall_ylo=float(net.box_lo[1]), wall_yhi=float(net.box_hi[1]))
    return v


# ------------------------------------------------------------------------------ signals during a LAMMPS call
# Python runs a signal's handler only between bytecodes of the main thread, so a SIGTERM or Ctrl-C that comes
# while LAMMPS computes in this process (one `minimize` of a FIRE settle can take up to its whole iteration
# budget, tens of minutes) would wait for the call to return. Python's C-level handler also writes the signal's
# number to the wakeup fd (``signal.set_wakeup_fd``), from whichever thread the kernel chose, and ctypes
# releases the GIL during LAMMPS calls: a watcher thread reading that pipe creates each open Simulation's stop
# file, whose existence ends LAMMPS's minimisation within 100 iterations (``fix halt`` on ``is_file``, in
# settle_fire.lmp and every minimize here), and the pending handler then runs as soon as LAMMPS returns.
_STOP_FILES: set = set()
_STOP_LOCK = threading.Lock()
_WATCHING = []


def _watch_signals() -> bool:
    """Start the watcher once (from the main thread; only if no one else's wakeup fd, e.g. an asyncio loop's,
    is set). True if it runs."""
    import signal
    if _WATCHING:
        return True
    if threading.current_thread() is not threading.main_thread():
        return False
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        old = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except (ValueError, OSError):
        os.close(r), os.close(w)
        return False
    if old != -1:   # someone else's: leave it theirs
        signal.set_wakeup_fd(old)
        os.close(r), os.close(w)
        return False
    stopping = {int(signal.SIGTERM), int(signal.SIGINT)}

    def watch():
        while True:
            data = os.read(r, 64)
            if not data:
                return
            if stopping & set(data):
                with _STOP_LOCK:
                    for f in list(_STOP_FILES):
                        with contextlib.suppress(OSError):
                            f.touch()

    threading.Thread(target=watch, name="nullstress-signal-watch", daemon=True).start()
    _WATCHING.append(w)
    return True


def _forget_watcher():
    """In a forked child (campaign workers): the watcher thread did not come along; start afresh if needed."""
    import signal
    if _WATCHING:
        _WATCHING.clear()
        _STOP_FILES.clear()
        with contextlib.suppress(ValueError, OSError):
            signal.set_wakeup_fd(-1)


os.register_at_fork(after_in_child=_forget_watcher)


class Simulation:
    """One LAMMPS instance (this process, one rank) and the operations nullstress needs on it.

    Parameters
    ----------
    log : path or None
        LAMMPS log file; ``None`` discards the log. The screen output is always off.
    cmdargs : sequence of str
        Extra LAMMPS command-line arguments.

    Notes
    -----
    See the module docstring for the API. Per-atom arrays are always sliced to ``nlocal`` (with periodic
    boundaries LAMMPS's arrays also hold ghost rows, which would appear as phantom grains) and sorted by
    atom id (LAMMPS reorders atoms).
    """

    def __init__(self, log=None, cmdargs=()):
        lmp = lammps_module()
        self._mod = lmp
        self.log = None if log is None else Path(log)
        args = ["-log", str(self.log) if self.log else "none", "-screen", "none", "-nocite", *cmdargs]
        try:
            self.lmp = lmp.lammps(cmdargs=args)
        except Exception as exc:  # LAMMPS raises a bare Exception
            raise LammpsError(exc, stage="start") from None
        self.script = None
        self.variables = {}
        self._forces = {}
        self._law = None
        self.version = f"{self.lmp.version()}"
        # a signal during a LAMMPS call ends its minimisation early (see _watch_signals): the stop file is
        # created only then, and removed when the call returns (the pending handler raises right after)
        self._stop = None
        if _watch_signals():
            self._stop = Path(tempfile.gettempdir()) / f"nullstress-stop-{os.getpid()}-{id(self):x}"
            with _STOP_LOCK:
                _STOP_FILES.add(self._stop)
            self.commands([f"variable stop_file index {self._stop}", "variable stop_halt index 1"], "start")

    # -- context manager
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        if getattr(self, "lmp", None) is not None:
            self.lmp.close()
            self.lmp = None
        if getattr(self, "_stop", None) is not None:
            with _STOP_LOCK:
                _STOP_FILES.discard(self._stop)
            self._stop.unlink(missing_ok=True)
            self._stop = None

    def _returned(self):
        """Before and after every LAMMPS call: a stop file made during a call has done its work (the pending
        handler raises as soon as the call returns); one left from a signal between calls (whose exception a
        caller caught) must not stop the next minimisation."""
        if self._stop is not None:
            self._stop.unlink(missing_ok=True)

    # -- commands
    def command(self, cmd: str, stage: str = "command"):
        """Run one LAMMPS command; failures become :class:`LammpsError`."""
        self._returned()
        try:
            self.lmp.command(cmd)
        except Exception as exc:
            raise LammpsError(exc, script=self.script, stage=stage) from None
        finally:
            self._returned()

    def commands(self, cmds, stage: str = "command"):
        for c in cmds:
            self.command(c, stage)

    def minimize(self, args: str, stage: str = "minimize"):
        """``minimize args`` that a SIGTERM or Ctrl-C ends within 100 iterations (fix halt on the stop file,
        as settle_fire.lmp does; see :func:`_watch_signals`)."""
        halt = self._stop is not None
        if halt:
            self.commands([f"variable nullstress_halt equal is_file({self._stop})",
                           "fix nullstress_halt all halt 100 v_nullstress_halt > 0 error continue message no"], stage)
        try:
            self.command(f"minimize {args}", stage)
        finally:
            if halt and self.lmp is not None:
                self.command("unfix nullstress_halt", stage)

    def set_variables(self, variables: dict, stage: str = "variables"):
        """Define index variables before a script runs, so they override the script's defaults."""
        for k, v in (variables or {}).items():
            self.command(f"variable {k} index {_fmt(v)}", stage)
            self.variables[k] = v

    def run_file(self, path, variables=None, stage=None):
        """Run a LAMMPS input file (relative names are looked up in :data:`INPUTS`)."""
        path = Path(path)
        if not path.is_absolute() and not path.exists():
            path = INPUTS / path
        if not path.exists():
            raise InputError(f"LAMMPS input {path} does not exist")
        self.set_variables({"inputs": str(path.parent), **(variables or {})})
        old, self.script = self.script, str(path)
        self._returned()
        try:
            self.lmp.file(str(path))
        except Exception as exc:
            raise LammpsError(exc, script=str(path), stage=stage or path.stem) from None
        finally:
            self._returned()
            self.script = old if old else str(path)

    def variable(self, name: str):
        """Value of a variable: float for equal-style, str for string-like styles (index, string)."""
        try:
            v = self.lmp.extract_variable(name)  # the wrapper detects the style itself
        except Exception as exc:
            raise LammpsError(exc, script=self.script, stage="variable") from None
        if v is None:
            raise LammpsError(f"variable {name} is not defined", script=self.script, stage="variable")
        return v

    def number(self, name: str) -> float:
        """Value of a variable as a float (equal-style, or an index variable holding a number)."""
        return float(self.variable(name))

    _num = number  # kept: other modules call it

    @property
    def step(self) -> int:
        return int(self.lmp.get_thermo("step"))

    @property
    def dim(self) -> int:
        return int(self.lmp.extract_setting("dimension"))

    @property
    def nprocs(self) -> int:
        return int(self.lmp.extract_setting("world_size"))

    # -- settle
    def settle(self, progress=None, max_steps=None, stage="settle") -> SettleReport:
        """Loop ``settle_chunk.lmp`` until the static criterion holds, then check it in Python.

        Parameters
        ----------
        progress : callable(step, phase, ke_mgd, max_force_mg) or None
            Called after every chunk (a progress bar).
        max_steps : int or None
            Step budget (LAMMPS timestep counter); default the script's ``max_steps``.

        Returns
        -------
        SettleReport

        Raises
        ------
        SettleError
            If the budget runs out; the message says how far it got.
        """
        if max_steps is not None:
            self.command("variable max_steps delete", stage)
            self.command(f"variable max_steps equal {int(max_steps)}", stage)
        ftol = self._num("ftol")
        t0 = time.perf_counter()
        hist = []
        while True:
            self.run_file(INPUTS / "settle_chunk.lmp", stage=stage)
            step, phase = self.step, int(self.variable("phase"))
            ke, fm = self._num("kerel"), self._num("frel")
            hist.append((step, phase, ke, fm))
            if progress is not None:
                progress(step, phase, ke, fm)
            settled = int(self.variable("settled"))
            budget = int(self._num("max_steps"))   # settle_chunk.lmp extends it for a static test (static_reserve)
            if settled == 1:
                # static is measured, not assumed: recompute the residual from the extracted forces
                res = self.extract().max_residual()
                if res < ftol:
                    return SettleReport(step, phase, fm, ke, res, time.perf_counter() - t0, hist)
                self.command("variable settled string 0", stage)
                if step >= budget:
                    settled = -1
            if settled == -1:
                names = {1: "fall", 2: "viscous", 3: "static test"}
                raise SettleError(
                    f"not static after {step} steps (budget {budget}): phase {phase} ({names.get(phase)}), "
                    f"max |net force| = {fm:.3g} mg (needed < {ftol:g}), kinetic energy per grain = "
                    f"{ke:.3g} m g d (needed < {self._num('ketol'):g}); raise the budget (--max-steps) or "
                    f"loosen the pack (fewer grains, softer kappa)")

    def restart_settle(self, phase: int = 2, extra_steps=None, stage="resettle"):
        """Put the settle state machine back to ``phase`` (2: viscous, 3: static test) and extend the
        budget by ``extra_steps`` (default: the original budget) from the current step."""
        extra = int(extra_steps if extra_steps is not None else self.variables.get("max_steps", 1000000))
        if phase == 2:
            self.commands([f"fix visc all viscous {self._num('gammav')!r}",
                           f"fix vrot all viscous/sphere {self._num('gammar')!r}"], stage)
            if self.dim == 2:
                self.commands(["unfix e2d", "fix e2d all enforce2d"], stage)
        self.commands([f"variable phase string {int(phase)}", "variable settled string 0",
                       "variable max_steps delete", f"variable max_steps equal {self.step + extra}"], stage)

    # -- per-atom arrays
    def _atoms(self):
        L = self.lmp
        n = int(L.extract_global("nlocal"))
        if self.nprocs != 1:
            raise LammpsError("extract() works on one rank; multi-rank runs go through run_lmp_mpi + dumps",
                              stage="extract")
        ids = np.array(L.numpy.extract_atom("id")[:n], dtype=np.int64)
        order = np.argsort(ids, kind="stable")
        get = lambda name: np.array(L.numpy.extract_atom(name)[:n])[order]  # noqa: E731 -- local rows only
        return ids[order], order, get

    def _applied(self, ids, d):
        F = np.zeros((len(ids), d))
        for rows_ids, vec in self._forces.values():
            F[np.searchsorted(ids, rows_ids)] += vec
        return F

    def extract(self, metadata=None) -> ContactNetwork:
        """The current state as a :class:`ContactNetwork` (sign conventions of docs/conventions.md).

        Notes
        -----
        ``compute pair/local fx fy fz`` is the normal force on ``patom1`` (damping included); ``p1 p2 p3`` the
        tangential force on ``patom1``; ``p10..p12 = x_i - x_j``. With ``n = (x_j - x_i)/|...|`` the normal
        force on i is ``-f n``, so ``f = -F . n``. A wall fix's ``contacts`` array holds per atom
        ``[touching, fx, fy, fz, px, py, pz, r]`` with ``p`` the contact point on the wall: the wall normal
        is ``(p - x)/|p - x|`` and the wall force on the grain is ``-f_w n_w + t_w``.
        """
        lm = self._mod
        L = self.lmp
        d = self.dim
        ids, order, get = self._atoms()
        x = get("x")[:, :d]
        radius = get("radius")
        mass = get("rmass")
        g = self._num("g") if self.has_variable("g") else 1.0
        body = np.zeros((len(ids), d))
        body[:, -1] = -mass * g
        body += self._applied(ids, d)
        # grain-grain contacts: local rows of the two computes line up (both `cutoff radius`) only if both are
        # evaluated now, on the same neighbour list: checked row by row (x_i - x_j of the ids, minimum image, is
        # pair/local's p10..p12). Once, in CI (2026-12-22, after a restart), the rows named different pairs (65
        # "contacts" of wrong pairs instead of 152; not reproduced in 14 reruns; most likely the restart's
        # uninitialised pair cutoff, fixed in restart.lmp on 2026-12-25): so the two computes are
        # re-created and evaluated again, at most twice, before extract gives up
        for attempt in range(3):
            if attempt:
                for cid, cmd in _CONTACT_COMPUTES.items():
                    if L.has_id("compute", cid):
                        self.command(f"uncompute {cid}", "extract")
                    self.command(cmd, "extract")
            self.command("run 0 post no", "extract")  # make the local computes current for this state
            prop = L.numpy.extract_compute("cprop", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY)
            pl = L.numpy.extract_compute("cpl", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY)
            prop = np.zeros((0, 2)) if prop is None else np.array(prop).reshape(-1, 2)
            pl = np.zeros((0, 9)) if pl is None else np.array(pl).reshape(-1, 9)
            ii = np.searchsorted(ids, prop[:, 0].astype(np.int64))
            jj = np.searchsorted(ids, prop[:, 1].astype(np.int64))
            misaligned = _misaligned(L, x[ii] - x[jj], pl[:, 6:9][:, :d]) if len(prop) == len(pl) else len(pl)
            if not misaligned:
                break
            warnings.warn(f"extract: {misaligned} of {len(pl)} rows of compute property/local and pair/local named "
                          f"different pairs (attempt {attempt + 1}); re-creating both", RuntimeWarning, stacklevel=2)
        else:
            raise RuntimeError(f"extract: compute property/local and pair/local name different pairs ({misaligned} "
                               f"of {len(pl)} rows) three times; nothing extracted")
        Fn, Ft, dxij = pl[:, 0:3][:, :d], pl[:, 3:6][:, :d], pl[:, 6:9][:, :d]
        branch = -dxij  # x_j - x_i (LAMMPS gives x_i - x_j, minimum image)
        r = np.linalg.norm(branch, axis=1)
        ok = r > 0
        nrm = np.zeros_like(branch)
        nrm[ok] = branch[ok] / r[ok, None]
        fn = -np.einsum("ij,ij->i", Fn, nrm)
        overlap = radius[ii] + radius[jj] - r
        keep = ok & (overlap > 0) & (fn > 0)  # touching and force-bearing only
        # canonical order (i < j, sorted by i then j): independent of LAMMPS's neighbour-list order
        sw = ii > jj
        ii, jj = np.where(sw, jj, ii), np.where(sw, ii, jj)
        s_ = np.where(sw, -1.0, 1.0)[:, None]
        branch, nrm, Ft = branch * s_, nrm * s_, Ft * s_
        keep = np.nonzero(keep)[0]
        keep = keep[np.lexsort((jj[keep], ii[keep]))]
        # walls
        wg, wl, wn, wf, wt, names = [], [], [], [], [], []
        for name in WALL_FIXES:
            if not L.has_id("fix", name):
                continue
            label = len(names)
            names.append(name)
            a = np.array(L.numpy.extract_fix(name, lm.LMP_STYLE_ATOM, lm.LMP_TYPE_ARRAY)[: len(ids)])[order]
            touch = a[:, 0] > 0
            rows = np.nonzero(touch)[0]
            F = a[rows, 1:4][:, :d]
            v = a[rows, 4:7][:, :d] - x[rows]
            nv = v / np.linalg.norm(v, axis=1)[:, None]
            f = -np.einsum("ij,ij->i", F, nv)
            t = F + f[:, None] * nv
            good = f > 0
            wg.append(rows[good]); wl.append(np.full(good.sum(), label)); wn.append(nv[good])
            wf.append(f[good]); wt.append(t[good])
        box = L.extract_box()  # (lo, hi, xy, yz, xz, periodicity, box_change)
        box_lo, box_hi = np.array(box[0][:d], float), np.array(box[1][:d], float)
        periodic = np.array(box[5][:d], bool)
        cat = lambda lst, shape: np.concatenate(lst) if lst else np.zeros(shape)  # noqa: E731
        return ContactNetwork.from_arrays(
            x, radius, masses=mass, ids=ids, body_forces=body, fixed=self._fixed_mask(ids),
            box_lo=box_lo, box_hi=box_hi, periodic=periodic,
            pairs=np.stack([ii[keep], jj[keep]], axis=1), normals=nrm[keep], branch_vectors=branch[keep],
            overlaps=overlap[keep], normal_forces=fn[keep], tangential_forces=Ft[keep],
            wall_grains=cat(wg, (0,)).astype(np.int64), wall_labels=cat(wl, (0,)).astype(np.int64),
            wall_normals=cat(wn, (0, d)), wall_normal_forces=cat(wf, (0,)), wall_tangential_forces=cat(wt, (0, d)),
            wall_names=tuple(names), metadata=metadata)

    def has_variable(self, name) -> bool:
        """Whether LAMMPS has a variable ``name`` (scripts of an earlier commit may lack a newer one)."""
        try:
            self.variable(name)
            return True
        except LammpsError:
            return False

    def _fixed_mask(self, ids):
        fixed = getattr(self, "_fixed_ids", None)
        m = np.zeros(len(ids), bool)
        if fixed is not None and len(fixed):
            m[np.searchsorted(ids, fixed)] = True
        return m

    # -- perturbations
    def _rows_to_ids(self, rows):
        ids, _, _ = self._atoms()
        rows = np.atleast_1d(np.asarray(rows, np.int64))
        if rows.size and (rows.min() < 0 or rows.max() >= len(ids)):
            raise InputError(f"rows must be in 0..{len(ids) - 1}; got {rows.min()}..{rows.max()}")
        return ids[rows]

    def add_force(self, rows, vector, name="push", stage="add_force"):
        """Apply a constant force ``vector`` (d,) to each grain of ``rows`` (rows of :meth:`extract`).

        Uses ``fix addforce`` on a group made of those atom ids; re-adds ``enforce2d`` last in 2D. The
        force is active from the next run (runs here use ``pre yes``) and enters ``body_forces``.
        """
        d = self.dim
        vec = np.asarray(vector, float).reshape(-1)
        if vec.shape != (d,):
            raise InputError(f"vector.shape={vec.shape}; expected shape = ({d},)")
        sel = self._rows_to_ids(rows)
        if name in self._forces:
            self.clear_force(name)
        self.command(f"group g_{name} id " + " ".join(str(i) for i in sel), stage)
        v3 = [float(c) for c in vec] + [0.0] * (3 - d)
        self.command(f"fix f_{name} g_{name} addforce {v3[0]!r} {v3[1]!r} {v3[2]!r}", stage)
        if d == 2:
            self.commands(["unfix e2d", "fix e2d all enforce2d"], stage)
        self._forces[name] = (np.sort(sel), vec)

    def clear_force(self, name="push", stage="clear_force"):
        """Remove a force added by :meth:`add_force` (no-op if absent)."""
        if name in self._forces:
            self.commands([f"unfix f_{name}", f"group g_{name} delete"], stage)
            del self._forces[name]

    def set_gravity(self, g: float, stage="gravity"):
        """Change gravity to ``g`` (the weight unit of the settle criteria changes with it)."""
        d = self.dim
        vec = "0 -1 0" if d == 2 else "0 0 -1"
        self.commands(["unfix grav", f"fix grav all gravity {float(g)!r} vector {vec}",
                       "variable g delete", f"variable g equal {float(g)!r}"], stage)
        if d == 2:
            self.commands(["unfix e2d", "fix e2d all enforce2d"], stage)
        self.variables["g"] = float(g)

    def set_stiffness(self, kappa: float, stage="stiffness"):
        """Re-issue the contact law of grains and walls with ``kappa = k_n d / (m g)`` at the current g.

        Runs ``stiffen.lmp`` (``contact_law.lmp`` again with ``redefine = 1``): pair contact history is kept,
        the wall fixes are re-created (their tangential history restarts) and the time step follows the new
        contact time; the stiffness continuation of ``pour.lmp`` runs the same file.
        Returns the new ``k_n``.
        """
        kappa = float(kappa)
        if not kappa > 0:
            raise InputError(f"kappa={kappa}: expected > 0")
        self.commands(["variable kappa_next delete", f"variable kappa_next string {kappa!r}"], stage)
        self.run_file(INPUTS / "stiffen.lmp", stage=stage)
        self.variables["kappa"] = kappa
        return self._num("kn")

    # -- files
    def write_restart(self, path, stage="write_restart"):
        """Binary restart (atoms, contact history of pair granular and wall fixes)."""
        self.command(f"write_restart {path}", stage)

    def write_dumps(self, prefix, stage="dumps"):
        """Write ``prefix.atoms.dump``, ``prefix.contacts.dump``, ``prefix.walls.dump`` (pack_output.lmp)."""
        self.commands(["variable write_dumps delete", "variable write_dumps equal 1",
                       "variable dumps delete", f"variable dumps string {prefix}"], stage)
        self.run_file(INPUTS / "pack_output.lmp", stage=stage)

    @classmethod
    def from_restart(cls, path, log=None, variables=None):
        """A simulation continuing from a restart written by :meth:`write_restart` of a pack.

        Re-creates the contact law, walls, gravity, integrator and measurements with ``restart.lmp``;
        ``variables`` must repeat the pack's protocol variables (the network metadata has them).
        """
        sim = cls(log=log)
        sim.run_file(INPUTS / "restart.lmp", {"restart_file": str(path), **(variables or {})}, stage="restart")
        return sim

    def load_network(self, net: ContactNetwork, variables=None, stage="load"):
        """Load exactly the configuration of ``net``: positions, radii, masses, fixed grains, walls.

        Writes a LAMMPS data file (:func:`write_data_file`) and runs ``load.lmp`` with the protocol
        ``variables`` (kappa, mu, g, ...). Fixed grains are frozen (``fix setforce 0``, zero velocity) and
        excluded from integration.
        """
        import tempfile
        d = net.dim
        with tempfile.NamedTemporaryFile("w", suffix=".data", delete=False) as tmp:
            pass
        try:
            v = write_data_file(net, tmp.name)
            v.update(variables or {})
            self._fixed_ids = np.sort(net.ids[net.fixed])
            self.run_file(INPUTS / "load.lmp", v, stage=stage)
        finally:
            os.unlink(tmp.name)
        if net.fixed.any():
            self.command("group fixed id " + " ".join(str(i) for i in self._fixed_ids), stage)
            self.commands(["group mobile subtract all fixed", "velocity fixed set 0 0 0",
                           "fix freeze fixed setforce 0.0 0.0 0.0", "unfix integrate",
                           "fix integrate mobile nve/sphere" + (" disc" if d == 2 else "")], stage)
            if d == 2:
                self.commands(["unfix e2d", "fix e2d all enforce2d"], stage)


# ---------------------------------------------------------------------------------------------- MPI
_SETTLE_RE = re.compile(r"^nullstress-settle step (\d+) phase (\d) ke_mgd (\S+) fmax_mg (\S+)")
_STIFFNESS_RE = re.compile(r"^nullstress-stiffness kappa (\S+)")
#: the header of physics.lmp's ``thermo_style custom step atoms c_ke c_rke c_fmax c_mave c_rave``
_THERMO_HEAD_RE = re.compile(r"^\s*Step\s+Atoms\s+c_ke\s+c_rke\s+c_fmax\s+c_mave\s+c_rave\s*$")


class LogFollower:
    """Follows a LAMMPS log as it grows and reports progress from it: ``progress(step, phase, ke_mgd,
    max_force_mg)`` for every ``nullstress-settle`` report (``phase`` 1-3, settle_chunk.lmp) and for every thermo
    row of physics.lmp's ``thermo_style`` (``phase`` the label of the stage, ``"kappa 100000"`` after
    stiffen.lmp's ``nullstress-stiffness`` line, else ``label``). A FIRE minimisation reports nothing else:
    without its thermo rows a pour's progress stood still for the hours of a large stage.

    Thermo rows are totals (``thermo_modify norm no``), so ``ke_mgd = (c_ke + c_rke) / atoms / (c_mave g 2
    c_rave)`` and ``max_force_mg = c_fmax / (c_mave g)``, physics.lmp's ``kerel`` and ``frel`` (the units of
    the settle reports); ``flush yes`` writes each row as it comes. ``poll()``
    reads only what was added since the last call (complete lines; a log of a long run is never read again
    whole) and returns the last step seen; ``settle_step`` is the step of the last settle report.
    """

    def __init__(self, path, progress=None, gravity: float = 1.0, label: str | None = None):
        self.path, self.progress, self.gravity, self.label = Path(path), progress, float(gravity), label
        self.offset, self.rest, self.thermo, self.step, self.settle_step = 0, b"", False, 0, 0

    def poll(self) -> int:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return self.step
        self.offset += len(data)
        *lines, self.rest = (self.rest + data).split(b"\n")
        for ln in lines:
            self._line(ln.decode(errors="replace"))
        return self.step

    def _report(self, step, phase, ke, fm):
        self.step = step
        if self.progress is not None:
            self.progress(step, phase, ke, fm)

    def _line(self, ln: str):
        m = _SETTLE_RE.match(ln)
        if m:
            self.thermo, self.settle_step = False, int(m.group(1))
            self._report(self.settle_step, int(m.group(2)), float(m.group(3)), float(m.group(4)))
            return
        m = _STIFFNESS_RE.match(ln)
        if m:
            self.thermo, self.label = False, f"kappa {float(m.group(1)):g}"
            return
        if _THERMO_HEAD_RE.match(ln):
            self.thermo = True
            return
        if self.thermo:
            parts = ln.split()
            try:
                step, atoms, ke, rke, fmax, mave, rave = (float(x) for x in parts)
            except ValueError:   # not a row of 7 numbers: the run's table has ended
                self.thermo = False
                return
            mg = mave * self.gravity
            if mg > 0 and rave > 0 and atoms > 0:
                self._report(int(step), self.label or "run", (ke + rke) / atoms / (mg * 2.0 * rave), fmax / mg)


@contextlib.contextmanager
def following(log, progress, gravity: float = 1.0, label: str | None = None, every: float = 0.5):
    """A :class:`LogFollower` polled every ``every`` s by a daemon thread while the block runs (one long LAMMPS
    call in this process, e.g. a FIRE minimisation, reports its thermo rows as it goes); nothing without a log
    or a ``progress``."""
    if log is None or progress is None:
        yield None
        return
    fol = LogFollower(log, progress, gravity, label)
    fol.offset = Path(log).stat().st_size if Path(log).exists() else 0   # only what this block adds
    done = threading.Event()

    def run():
        while not done.wait(every):
            try:
                fol.poll()
            except Exception:   # a progress display that fails must not end the pour (the last poll reports it)
                return
    t = threading.Thread(target=run, name="nullstress-log-follow", daemon=True)
    t.start()
    try:
        yield fol
    finally:
        done.set()
        t.join()
        fol.poll()   # the rows written since the thread's last look (the minimisation's last row among them)


#: seconds a stopped MPI pour is given to end its FIRE minimisation and write the stage so far (well inside the
#: campaign runner's STOP_GRACE of 60 s, after which the whole process group is killed)
HALT_WAIT = 30.0


def run_lmp_mpi(nprocs: int, variables: dict, log, script="pour.lmp", progress=None, timeout=None, stop_file=None,
                label=None):
    """Run ``mpirun -np P lmp -in lammps_inputs/SCRIPT -var ...`` and follow its log.

    Parameters
    ----------
    nprocs : int
    variables : dict
        ``-var`` overrides (e.g. ``write_dumps=1, dumps=PREFIX``).
    log : path
        LAMMPS log file (the screen goes to ``/dev/null``).
    progress : callable(step, phase, ke_mgd, max_force_mg) or None
        Called for each settle chunk and each thermo row LAMMPS writes to its log (:class:`LogFollower`).
    label : str or None
        The phase reported with thermo rows before the log names a stage's kappa (e.g. ``"kappa 10000"``).
    stop_file : path or None
        Passed to the script as ``stop_file`` (with ``stop_halt 1``). If this process is interrupted (Ctrl-C,
        SIGTERM turned into an exception) while LAMMPS runs, the file is created and LAMMPS gets up to
        :data:`HALT_WAIT` seconds to end by itself (``pour.lmp`` stops its FIRE minimisation within 100
        iterations and writes the stage so far) before it is killed; the interruption is raised either way.

    Returns
    -------
    (steps, wall_time_s)

    Raises
    ------
    LammpsError
        With the ``ERROR`` line of the log if LAMMPS fails; :class:`SettleError` if it ran out of budget.
    """
    cmd = [str(mpirun_path()), "-np", str(int(nprocs)), str(lmp_path()), "-in", str(INPUTS / script),
           "-log", str(log), "-screen", "none", "-nocite", "-var", "inputs", str(INPUTS)]
    if stop_file is not None:
        Path(stop_file).unlink(missing_ok=True)
        variables = {**variables, "stop_halt": 1, "stop_file": str(stop_file)}
    for k, v in variables.items():
        cmd += ["-var", str(k), _fmt(v)]
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    fol = LogFollower(log, progress, float(variables.get("g", 1.0)), label)
    with mpi_process(cmd, env=env) as proc:
        try:
            while True:
                try:
                    proc.wait(timeout=0.3)
                    done = True
                except subprocess.TimeoutExpired:
                    done = False
                fol.poll()
                if done:
                    break
                if timeout is not None and time.perf_counter() - t0 > timeout:
                    raise LammpsError(f"mpirun did not finish within {timeout} s", script=script, stage="mpirun")
        except (KeyboardInterrupt, Terminated):
            # interrupted (Ctrl-C, SIGTERM): ask LAMMPS to stop by itself first
            if stop_file is not None and proc.poll() is None:
                Path(stop_file).touch()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=HALT_WAIT)
            raise
    err = proc.stderr_text
    text = Path(log).read_text(errors="replace") if Path(log).exists() else ""
    errs = [ln for ln in text.splitlines() if ln.startswith("ERROR")]
    if proc.returncode != 0 or errs:
        msg = errs[-1] if errs else (err.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
        if "not static" in msg:
            raise SettleError(msg.removeprefix("ERROR: "))
        raise LammpsError(msg, script=str(INPUTS / script), stage=f"mpirun -np {nprocs}")
    m = re.findall(r"^nullstress-static step (\d+)", text, re.M)
    return (int(m[-1]) if m else fol.settle_step), time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------- child processes
# ``mpirun`` starts ``hydra_pmi_proxy`` and the ``lmp`` ranks. They must never outlive the Python process that
# started them, however it ends: an exception or Ctrl-C (the ``finally`` of :func:`mpi_process` ends the whole
# process group), SIGTERM (the command line turns it into :class:`~nullstress.errors.Terminated`, so the same
# ``finally`` runs), or SIGKILL, which no handler sees: then ``PR_SET_PDEATHSIG`` makes the kernel send SIGTERM
# to ``mpirun`` (which ends its proxies and ranks), and a watchdog process that waits for the end of a pipe from
# the parent kills the process group in case anything survived.
_PR_SET_PDEATHSIG = 1
_WATCHDOG = (
    "import os, signal, sys, time\n"
    "pg = int(sys.argv[1])\n"
    "sys.stdin.buffer.read()\n"               # returns when the parent's end of the pipe closes
    "for sig in (signal.SIGTERM, signal.SIGKILL):\n"
    "    try:\n"
    "        os.killpg(pg, sig)\n"
    "    except (ProcessLookupError, PermissionError):\n"
    "        break\n"
    "    time.sleep(2.0)\n")


def _die_with_parent(parent_pid, sig=15):
    """``preexec_fn``: the kernel sends ``sig`` to this child when its parent dies (Linux prctl)."""
    def set_pdeathsig():
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - not Linux
            return
        if os.getppid() != parent_pid:     # the parent died before prctl took effect
            os.kill(os.getpid(), int(sig))
    return set_pdeathsig


def descendants(pid):
    """Process ids of every descendant of ``pid`` (Linux ``/proc``; empty elsewhere)."""
    out, todo = [], [int(pid)]
    while todo:
        p = todo.pop()
        kids = []
        with contextlib.suppress(OSError):
            for task in os.listdir(f"/proc/{p}/task"):
                with contextlib.suppress(OSError), open(f"/proc/{p}/task/{task}/children") as fh:
                    kids += [int(k) for k in fh.read().split()]
        out += kids
        todo += kids
    return out


def _end_group(pgid, grace=3.0, reap=None):
    """SIGTERM then, after ``grace`` seconds, SIGKILL to every process of group ``pgid`` and to every
    descendant of its leader (MPI ranks may sit in process groups of their own); ``reap()`` collects the
    leader's exit status (a zombie still counts as a member of its group)."""
    import signal
    kids = descendants(pgid)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for k in kids:
            with contextlib.suppress(OSError):
                os.kill(k, sig)
        try:
            os.killpg(pgid, sig)
        except (ProcessLookupError, PermissionError):
            return
        t = time.monotonic() + grace
        while time.monotonic() < t:
            if reap is not None:
                reap()
            try:
                os.killpg(pgid, 0)
            except (ProcessLookupError, PermissionError):
                return
            time.sleep(0.05)


class _Child(subprocess.Popen):
    stderr_text = ""


@contextlib.contextmanager
def mpi_process(cmd, env=None):
    """Start ``cmd`` (an ``mpirun`` line) in its own process group, tied to this process's life.

    Yields the :class:`subprocess.Popen`; on leaving (normally, by an exception, Ctrl-C or SIGTERM turned into
    an exception) every process of the group is ended, SIGTERM first, SIGKILL after 3 s. The child's stderr
    goes to a temporary file (no pipe to fill up); its text is ``proc.stderr_text`` after the block.
    """
    import tempfile
    errf = tempfile.TemporaryFile()
    proc = _Child(cmd, stdout=subprocess.DEVNULL, stderr=errf, stdin=subprocess.DEVNULL, env=env,
                  start_new_session=True, preexec_fn=_die_with_parent(os.getpid()))
    watchdog = None
    try:
        watchdog = subprocess.Popen([sys.executable, "-c", _WATCHDOG, str(proc.pid)], stdin=subprocess.PIPE,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    start_new_session=True)
    except OSError:  # pragma: no cover - the group is still ended by the finally below and PDEATHSIG
        watchdog = None
    try:
        yield proc
    finally:
        # mpirun still running: end it and its ranks; mpirun exited: end any rank it left behind
        _end_group(proc.pid, grace=3.0 if proc.poll() is None else 0.5, reap=proc.poll)
        with contextlib.suppress(Exception):
            proc.wait(timeout=5)
        if watchdog is not None:
            with contextlib.suppress(Exception):
                watchdog.stdin.close()
                watchdog.wait(timeout=5)
        with contextlib.suppress(Exception):
            errf.seek(0)
            proc.stderr_text = errf.read().decode(errors="replace")
        errf.close()
