"""Silo walls and closest-point functions; knows nothing of the engine."""

from .silo import (CONE, CYLINDER, N_WALLS, PLATE, WALL_NAMES, Silo, cone_contact, cylinder_contact, plate_contact,
                   wall_geometry)

__all__ = ["Silo", "CYLINDER", "PLATE", "CONE", "N_WALLS", "WALL_NAMES", "cylinder_contact", "plate_contact",
           "cone_contact", "wall_geometry"]
