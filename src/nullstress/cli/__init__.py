"""The ``nullstress`` command line: thin over the library.

Each sub-command lives in a module of this package that defines ``register(subparsers)``; the module's
``ORDER`` (default 100) sets its place in ``--help``. Handlers return an exit code.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from ..errors import NullstressError, Terminated, sigterm_unwinds

EPILOG = """\
Start here:
  nullstress compare                      the built-in comparison: frictionless vs frictional packs
  nullstress pack --dim 2 --grains 300 --out pack.h5
  nullstress info pack.h5                 summary of any network file
Every command takes --help. Files are HDF5 (docs/format.md), LAMMPS units lj.
"""


class _Parser(argparse.ArgumentParser):
    """Bad arguments: one line (what was expected, and where the help is) and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="nullstress",
        description="Stress propagation through packed grains (Tkachenko & Witten 1999): LAMMPS packs, "
                    "isostatic force solves, mean-field null-stress analysis, response experiments.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    from .. import __version__
    parser.add_argument("--version", action="version", version=f"nullstress {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    mods = []
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "register"):
            mods.append(mod)
    for mod in sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.__name__)):
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:      # --help, --version (0) and bad arguments (2, one line already printed)
        return int(exc.code or 0)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 0 if argv is None and len(sys.argv) <= 1 else 2
    # SIGTERM unwinds like Ctrl-C: temporary folders, partial outputs and MPI ranks are cleaned up in finally
    with sigterm_unwinds():
        try:
            from ..io import sweep_stale_temp
            sweep_stale_temp()           # folders that a killed earlier run could not remove
            return int(args.handler(args) or 0)
        except NullstressError as exc:
            print(f"nullstress {args.command}: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"nullstress {args.command}: interrupted; nothing half-written was kept", file=sys.stderr)
            return 130
        except Terminated as exc:
            print(f"nullstress {args.command}: terminated (signal {exc.signum}); nothing half-written was kept",
                  file=sys.stderr)
            return 128 + exc.signum
