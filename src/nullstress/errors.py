"""Exceptions of nullstress. Every error a user can cause says what was expected and how to fix it."""
import contextlib


class NullstressError(Exception):
    """Base class of all errors raised by nullstress."""


class InputError(NullstressError, ValueError):
    """A parameter or input file is not what was expected."""


class FormatError(InputError):
    """An HDF5 file does not follow the nullstress network schema (docs/format.md)."""


class LammpsError(NullstressError, RuntimeError):
    """LAMMPS failed. Carries LAMMPS's own message, the input script and the stage."""

    def __init__(self, message, script=None, stage=None):
        self.lammps_message = str(message)
        self.script = script
        self.stage = stage
        where = []
        if script:
            where.append(f"script {script}")
        if stage:
            where.append(f"stage '{stage}'")
        prefix = f"LAMMPS failed ({', '.join(where)}): " if where else "LAMMPS failed: "
        super().__init__(prefix + self.lammps_message)


class SettleError(NullstressError, RuntimeError):
    """A pack did not reach the static criterion within its step budget."""


class UnderdeterminedError(NullstressError, ArithmeticError):
    """The equilibrium equations have soft modes: geometry cannot fix the forces."""


class LoopError(NullstressError, ArithmeticError):
    """A support graph has a closed loop, so the unidirectional (top-down) solve is impossible."""


class Terminated(BaseException):
    """The process received SIGTERM. Raised by the command line's signal handler so that every ``finally``
    (temporary folders, partial outputs, MPI child processes) runs, as it does for Ctrl-C."""

    def __init__(self, signum=15):
        self.signum = int(signum)
        super().__init__(f"terminated by signal {self.signum}")


@contextlib.contextmanager
def sigterm_unwinds():
    """Within the block, SIGTERM raises :class:`Terminated` (in the main thread), so every ``finally`` and
    ``with`` (temporary folders, partial outputs, MPI child processes) runs as for Ctrl-C. The command line and
    the ``benchmarks/`` scripts run under it; the previous handler comes back on exit."""
    import signal
    import threading

    def _raise(signum, frame):
        raise Terminated(signum)

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def run_unwinding(main, prog: str) -> int:
    """``main()`` under :func:`sigterm_unwinds`, for scripts (``benchmarks/``): on SIGTERM its ``finally`` blocks
    run, one line goes to stderr and the exit status is 128 + the signal, as for the command line."""
    import sys
    with sigterm_unwinds():
        try:
            return int(main() or 0)
        except Terminated as exc:
            print(f"{prog}: terminated (signal {exc.signum}); its temporary folders were removed", file=sys.stderr)
            return 128 + exc.signum
