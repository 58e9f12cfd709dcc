"""The DEM engine: state arrays, neighbour search, contact history and the time step."""

from .engine import GRAVITY, Contacts, Engine, EngineState

__all__ = ["Engine", "EngineState", "Contacts", "GRAVITY"]
