"""nullstress: numerical experiments on how force travels through packed grains.

Built around Tkachenko & Witten, Phys. Rev. E 60, 687 (1999). The core type is :class:`ContactNetwork`;
conventions are fixed in ``docs/conventions.md`` and the file format in ``docs/format.md``.
"""
from .errors import (FormatError, InputError, LammpsError, LoopError, NullstressError, SettleError,
                     UnderdeterminedError)
from .network import ContactNetwork, Support
from .io import read_network, read_support, write_network

__version__ = "0.1.0"

__all__ = ["ContactNetwork", "Support", "read_network", "read_support", "write_network", "NullstressError",
           "InputError", "FormatError", "LammpsError", "SettleError", "UnderdeterminedError", "LoopError"]
