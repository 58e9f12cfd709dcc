"""Per-contact physics and material tables; knows nothing of the engine."""

from .parameters import (CYLINDER_WALL, PLATE_WALL, WALL_NAMES, ContactTable, Material, collision_time,
                         hertz_linear_stiffness, normal_damping, youngs_modulus_for_time_step)
from .species import PAPER_BIG_RADIUS, STEEL_DENSITY, SpeciesTable

__all__ = ["SpeciesTable", "Material", "ContactTable", "CYLINDER_WALL", "PLATE_WALL", "WALL_NAMES",
           "collision_time", "hertz_linear_stiffness", "normal_damping", "youngs_modulus_for_time_step",
           "PAPER_BIG_RADIUS", "STEEL_DENSITY"]
