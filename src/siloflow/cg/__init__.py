"""Coarse-graining: continuum fields from particle snapshots (docs/coarse-graining.md). Reads snapshots only."""

from .fields import Fields, Frame, coarse_grain, derive, frame_from_snapshot
from .grids import AxisymmetricGrid, CartesianGrid, parse_grid
from .kernels import Gaussian, Kernel, Lucy, PaperGaussian, make_kernel
from .series import Source, coarse_grain_source, open_liggghts, open_run, suggested_spacing, write_fields

__all__ = ["Kernel", "Gaussian", "PaperGaussian", "Lucy", "make_kernel", "AxisymmetricGrid", "CartesianGrid", "parse_grid", "Frame",
           "frame_from_snapshot", "Fields", "coarse_grain", "derive", "Source", "open_run", "open_liggghts",
           "coarse_grain_source", "suggested_spacing", "write_fields"]
