"""siloflow: discrete element simulation of polydisperse granular flow out of a silo.

The names below are loaded on first use (PEP 562), so that ``import siloflow.cg`` (or io,
analysis) reads snapshots without importing the engine: ``siloflow.Engine`` imports
:mod:`siloflow.engine` when it is first asked for. Only the threading set-up runs at once.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import TYPE_CHECKING


def _command_line() -> bool:
    """Whether this process is ``siloflow`` or ``python -m siloflow.cli``."""
    argv = getattr(sys, "orig_argv", [])
    return ["-m", "siloflow.cli"] in (argv[k:k + 2] for k in range(len(argv))) or \
        os.path.basename(sys.argv[0] if sys.argv else "") == "siloflow"


if TYPE_CHECKING:
    from .engine import DEVICES, GRAVITY, Contacts, Engine, EngineState, NumericalError, resolve_device
    from .geometry import Silo
    from .physics import ContactTable, Material, SpeciesTable, youngs_modulus_for_time_step

__version__ = "0.1.0"

_LAZY = {  # name → the subpackage that defines it
    **dict.fromkeys(["Engine", "EngineState", "Contacts", "GRAVITY", "DEVICES", "resolve_device", "NumericalError"],
                    "engine"),
    "Silo": "geometry",
    **dict.fromkeys(["SpeciesTable", "Material", "ContactTable", "youngs_modulus_for_time_step"], "physics"),
}
_SUBPACKAGES = ("engine", "geometry", "physics", "io", "cg", "analysis", "experiments", "report", "reproduce", "bench")

__all__ = ["Engine", "EngineState", "Contacts", "GRAVITY", "DEVICES", "Silo", "SpeciesTable", "Material", "ContactTable",
           "youngs_modulus_for_time_step", "threading_info", "resolve_device", "NumericalError", "__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    elif name in _SUBPACKAGES:  # ``siloflow.engine`` after a bare ``import siloflow``, as before
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__) | set(_SUBPACKAGES))


# Last, so that nothing is left to fail after it: under a tight ulimit -v the Numba import may take
# the address space to its edge. The command line keeps 32 MiB of it back (mapped, never touched)
# until then, so that it can still load itself and say in one line what failed.
_START_ERROR: BaseException | None = None  # the command line names it in one line
_reserve = None
if _command_line():
    import argparse  # noqa: F401
    import mmap
    import resource  # noqa: F401
    import warnings  # noqa: F401
    try:
        _reserve = mmap.mmap(-1, 32 << 20)
    except (OSError, MemoryError):
        pass
try:  # fixes the threading layer before any kernel runs (cg's too)
    from ._threading import threading_info
except (MemoryError, ImportError, OSError, KeyboardInterrupt) as _error:  # a tight ulimit -v, or Ctrl-C
    if not _command_line():
        raise
    _START_ERROR = _error
finally:
    if _reserve is not None:
        _reserve.close()
    del _reserve
