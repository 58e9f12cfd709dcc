"""Coarse-graining: continuum fields from particle snapshots (SPEC §7). Reads snapshots only."""

from .fields import Accumulator, Frame, coarse_grain, derive, frame_from_snapshot
from .grids import AxisymmetricGrid, CartesianGrid, parse_grid
from .kernels import Kernel
from .series import Source, coarse_grain_source, open_liggghts, open_run, parse_length, write_fields

__all__ = ["Kernel", "AxisymmetricGrid", "CartesianGrid", "parse_grid", "Frame", "frame_from_snapshot",
           "Accumulator", "coarse_grain", "derive", "Source", "open_run", "open_liggghts", "coarse_grain_source",
           "parse_length", "write_fields"]
