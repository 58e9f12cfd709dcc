"""Silo walls and closest-point functions; knows nothing of the engine."""

from .silo import Silo, cylinder_contact, plate_contact

__all__ = ["Silo", "cylinder_contact", "plate_contact"]
