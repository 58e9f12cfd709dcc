"""Figures and the HTML report of a reproduction, from its results on disk (never the engine)."""

from .figures import CAPTIONS, FIGURES
from .html import build_report, draw_figures
from .results import SweepResults, load_results, tables

__all__ = ["FIGURES", "CAPTIONS", "build_report", "draw_figures", "SweepResults", "load_results", "tables"]
