"""The DEM engine: state arrays, neighbour search, contact history and the time step."""

from .engine import (DEVICES, GRAVITY, MAX_OVERLAP_FRACTION, Contacts, Engine, EngineState, NumericalError,
                     resolve_device)

__all__ = ["Engine", "EngineState", "Contacts", "GRAVITY", "DEVICES", "resolve_device", "NumericalError",
           "MAX_OVERLAP_FRACTION"]
