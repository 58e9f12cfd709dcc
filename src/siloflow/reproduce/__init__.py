"""Reproduce the paper: a sweep over orifice radii from one settled bed, coarse-grained and drawn
into the paper's figures and a report (``siloflow reproduce``)."""

from .plan import PLANS, Plan, PlanError, fields_name, make_plan, run_name
from .sweep import SweepOutcome, manifest, run_sweep

__all__ = ["PLANS", "Plan", "PlanError", "make_plan", "run_name", "fields_name", "run_sweep", "SweepOutcome",
           "manifest", "reproduce"]


def reproduce(plan: Plan, out, scheduler: str | None = None, workers: int | None = None, log=print) -> SweepOutcome:
    """Run (or continue) the sweep of ``plan`` in ``out`` and write its figures and report."""
    from ..report import build_report

    outcome = run_sweep(plan, out, scheduler=scheduler, workers=workers, log=log)
    outcome.report = build_report(outcome.directory, outcome.failed)
    return outcome
