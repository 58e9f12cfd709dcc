"""siloflow: discrete element simulation of polydisperse granular flow out of a silo."""

from . import _threading  # noqa: F401  (sets the threading layer first)
from .engine import DEVICES, GRAVITY, Contacts, Engine, EngineState
from .geometry import Silo
from .physics import ContactTable, Material, SpeciesTable, youngs_modulus_for_time_step

__version__ = "0.1.0"
__all__ = ["Engine", "EngineState", "Contacts", "GRAVITY", "DEVICES", "Silo", "SpeciesTable", "Material", "ContactTable",
           "youngs_modulus_for_time_step", "__version__"]
