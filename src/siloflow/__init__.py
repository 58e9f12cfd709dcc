"""siloflow: discrete element simulation of polydisperse granular flow out of a silo."""

from ._threading import threading_info  # first: fixes the threading layer before any kernel runs
from .engine import DEVICES, GRAVITY, Contacts, Engine, EngineState, NumericalError, resolve_device
from .geometry import Silo
from .physics import ContactTable, Material, SpeciesTable, youngs_modulus_for_time_step

__version__ = "0.1.0"
__all__ = ["Engine", "EngineState", "Contacts", "GRAVITY", "DEVICES", "Silo", "SpeciesTable", "Material", "ContactTable",
           "youngs_modulus_for_time_step", "threading_info", "resolve_device", "NumericalError", "__version__"]
