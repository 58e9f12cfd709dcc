"""Coarse-graining: continuum fields from particle snapshots (SPEC §7). Reads snapshots only."""

from .fields import Accumulator, Frame, coarse_grain, derive, frame_from_snapshot
from .grids import AxisymmetricGrid, CartesianGrid, parse_grid
from .kernels import Kernel

__all__ = ["Kernel", "AxisymmetricGrid", "CartesianGrid", "parse_grid", "Frame", "frame_from_snapshot",
           "Accumulator", "coarse_grain", "derive"]
