"""Analysis of particle arrays and run tables (free surface, flow rates); independent of the engine."""

from .flow import block_average, fit_slope, read_table, steady_window, summarize_flow
from .surface import free_surface, slab_solid_fraction

__all__ = ["free_surface", "slab_solid_fraction", "read_table", "block_average", "fit_slope", "steady_window", "summarize_flow"]
