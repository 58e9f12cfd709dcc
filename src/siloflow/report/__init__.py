"""Figures and the HTML report of a reproduction, from its results on disk (never the engine);
the convergence view of several sweeps and the validation folder that keeps them."""

from .convergence import build_convergence, convergence_json, load_sweep_tables
from .figures import CAPTIONS, FIGURES
from .html import build_report, draw_figures
from .results import SweepResults, load_results, tables
from .validation import ValidationError, collect_sweep, collected_sweeps, rebuild, validate

__all__ = ["FIGURES", "CAPTIONS", "build_report", "draw_figures", "SweepResults", "load_results", "tables",
           "build_convergence", "convergence_json", "load_sweep_tables", "ValidationError", "collect_sweep",
           "collected_sweeps", "rebuild", "validate"]
