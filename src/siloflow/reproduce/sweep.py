"""A reproduction as a graph of independent tasks on ``dask.distributed``.

    DIR/plan.toml               the plan (a re-run with another plan is refused)
    DIR/runs/bed/               the settled bed every discharge starts from
    DIR/runs/R<R>rb-remove/     a discharge in remove mode: W_f(t), W_r(t) (Fig. 2)
    DIR/runs/R<R>rb-reinsert/   a long discharge in reinsert mode: the snapshots of the fields
    DIR/fields/R<R>rb-w<w>rb.nc the time-averaged fields of one reinsert run and width
    DIR/figures/                Figs. 2-12 as PNG and SVG
    DIR/report.html             one self-contained page: figures, tables, plan, versions

The bed is settled once; the discharges of all apertures start from it (their configurations
differ only after the opening). Tasks are skipped when their output exists, so running the same
command again continues an interrupted sweep; a failed task is reported with its error and the
others go on.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numba

from ..io.durable import write_atomic
from .plan import Plan, PlanError, fields_name, make_plan, run_name
from .tasks import coarse_grain, discharge, settle_bed


@dataclass
class SweepOutcome:
    """What a sweep did: finished tasks (name → result) and failed ones (name → error line)."""
    directory: Path
    done: dict = field(default_factory=dict)
    failed: dict = field(default_factory=dict)
    report: Path | None = None


def _client(scheduler: str | None, workers: int):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, ValueError) as error:  # TimeoutError is an OSError; a malformed address a ValueError
            raise PlanError(f"--scheduler {scheduler}: no Dask scheduler answers there ({error})") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def prepare(plan: Plan, out: str | Path) -> Path:
    """Create ``out`` with the plan, or check that the sweep already there has the same plan."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise PlanError(f"--out {out} exists and is not a directory")
    saved = out / "plan.toml"
    if saved.exists():
        if make_plan(path=saved) != plan:
            raise PlanError(f"--out {out} holds a sweep of another plan ({saved}); use a new --out")
    else:
        out.mkdir(parents=True, exist_ok=True)
        _write(saved, plan.to_toml())
    _write(out / "sweep.json", json.dumps(manifest(plan), indent=2) + "\n")
    return out


def _write(path: Path, text: str) -> None:
    write_atomic(path, text.encode())


def manifest(plan: Plan) -> dict:
    """What the report needs to find and read a sweep's results (``sweep.json``)."""
    config = plan.base_config()
    species = config.species_table()
    return {"apertures": plan.apertures, "reference_apertures": plan.reference_apertures(), "widths": plan.widths,
            "kernel": plan.kernel, "kinetic": plan.kinetic,
            "big_radius": config.particles.big_radius, "species_radius": list(species.radius),
            "density": species.density, "gravity": config.numerics.gravity,
            "cylinder_radius": config.silo.cylinder_radius, "particles": config.particles.count,
            "runs": [{"aperture": a, "mode": mode, "path": f"runs/{run_name(a, mode)}"} for a, mode in plan.discharges()],
            "fields": [{"aperture": a, "width": w, "path": f"fields/{fields_name(a, w)}"}
                       for a, w in plan.field_tasks()]}


def run_sweep(plan: Plan, out: str | Path, scheduler: str | None = None, workers: int | None = None,
              log: Callable[[str], None] = print) -> SweepOutcome:
    """Run (or continue) every task of ``plan`` under ``out`` on a Dask cluster: a LocalCluster
    with ``workers`` single-threaded worker processes (default: one per core), or the cluster at
    ``scheduler``. On the LocalCluster each task runs cores/workers Numba threads (the bed, which
    runs alone, every core); on another cluster every core of its worker's machine."""
    from dask.distributed import as_completed

    cores = min(os.cpu_count() or 1, numba.config.NUMBA_NUM_THREADS)  # NUMBA_NUM_THREADS caps every task
    workers = workers or cores
    if workers < 1:
        raise PlanError(f"--workers {workers!r} must be at least 1")
    remote = _client(scheduler, workers) if scheduler else None  # refused before anything is written
    try:
        out = prepare(plan, out)
    except BaseException:
        if remote:
            remote[0].close()
        raise
    threads = max(1, cores // workers) if scheduler is None else None  # remote workers: all their cores
    r_b = plan.big_radius
    runs, fields = out / "runs", out / "fields"
    outcome = SweepOutcome(out)
    client, cluster = remote or _client(None, workers)
    try:
        futures, after = {}, {}

        def submit(name, function, *args, needs=None):
            futures[name] = client.submit(function, *args, futures[needs] if needs else None, key=name, pure=False)
            after[name] = needs

        futures["bed"] = client.submit(settle_bed, plan, runs / "bed", cores if scheduler is None else None,
                                       key="bed", pure=False)
        for a, mode in plan.discharges():
            submit(run_name(a, mode), discharge, plan, runs / "bed", runs / run_name(a, mode), a, mode, threads,
                   needs="bed")
        for a, w in plan.field_tasks():
            submit(fields_name(a, w), coarse_grain, runs / run_name(a, "reinsert"), fields / fields_name(a, w),
                   w * r_b, plan.grid, plan.blocks, threads, plan.kernel, plan.kinetic, needs=run_name(a, "reinsert"))
        start = time.perf_counter()
        for future in as_completed(list(futures.values())):
            name = future.key
            stamp = f"[{time.perf_counter() - start:7.1f} s] {name}:"
            if future.status == "error":
                error = future.exception()
                outcome.failed[name] = f"{type(error).__name__}: {error}"
                log(f"{stamp} FAILED ({outcome.failed[name]})")
                continue
            result = future.result()
            outcome.done[name] = result
            if result.get("clogged"):
                log(f"{stamp} clogged" + ("" if result.get("skipped") else f" (in {result['task_time']:.1f} s)"))
            else:
                log(f"{stamp} " + ("already done" if result.get("skipped") else f"done in {result['task_time']:.1f} s"))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    for name in outcome.failed:  # a task whose input failed carries its input's error: say so
        if after.get(name) in outcome.failed:
            outcome.failed[name] = f"not run: {after[name]} failed"
    return outcome

