"""siloflow: discrete element simulation of polydisperse granular flow out of a silo.

The names below are loaded on first use (PEP 562), so that ``import siloflow.cg`` (or io,
analysis) reads snapshots without importing the engine: ``siloflow.Engine`` imports
:mod:`siloflow.engine` when it is first asked for. Only the threading set-up runs at once.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ._threading import threading_info  # first: fixes the threading layer before any kernel runs (cg's too)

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
