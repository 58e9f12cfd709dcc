"""The DEM engine: state arrays, neighbour search, contact history and the time step."""

from .engine import DEVICES, GRAVITY, Contacts, Engine, EngineState, resolve_device

__all__ = ["Engine", "EngineState", "Contacts", "GRAVITY", "DEVICES", "resolve_device"]
