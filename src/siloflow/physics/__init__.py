"""Per-contact physics and material tables; knows nothing of the engine."""

from .contact import CONTACT_MODELS, HERTZ_MINDLIN, LINEAR
from .parameters import (ContactTable, Material, collision_time, hertz_contact_time, hertz_linear_stiffness,
                         hertz_mindlin_law, normal_damping, tsuji_damping, youngs_modulus_for_time_step)
from .species import PAPER_BIG_RADIUS, STEEL_DENSITY, SpeciesTable

__all__ = ["SpeciesTable", "Material", "ContactTable", "CONTACT_MODELS", "LINEAR", "HERTZ_MINDLIN",
           "collision_time", "hertz_contact_time", "hertz_linear_stiffness", "hertz_mindlin_law", "normal_damping",
           "tsuji_damping", "youngs_modulus_for_time_step", "PAPER_BIG_RADIUS", "STEEL_DENSITY"]
