"""The tasks of a reproduction, each a plain function that a Dask worker (or the caller) runs.

Every task is idempotent: it looks at what its directory or file already holds, skips finished
work, resumes an interrupted run from its newest checkpoint and starts only what is missing. A
directory holding a run of a different configuration is refused rather than overwritten.
"""

from __future__ import annotations

import time
from pathlib import Path

import numba

import xarray as xr

from ..cg import coarse_grain_source, make_kernel, open_run, suggested_spacing, write_fields
from ..experiments import Config, RunError, SiloRun, config_from_dict
from ..experiments.checkpoint import checkpoints
from ..io.rundir import RunDirectory
from .plan import Plan


def _check_same(files: RunDirectory, config: Config) -> None:
    existing = config_from_dict(files.config_data(), str(files.file("config.toml")))
    if existing.model_dump(exclude={"preset"}) != config.model_dump(exclude={"preset"}):
        raise RunError(f"{files.path} holds a run of another configuration; use a new --out")


def settle_bed(plan: Plan, directory: str | Path, threads: int | None = None) -> dict:
    """Gas, settling, size reduction and settling again (docs/experiment.md), stopped at the opening."""
    files = RunDirectory(directory)
    start = time.perf_counter()
    config = plan.base_config()
    if files.is_run:
        _check_same(files, config)
        run = SiloRun.resume(directory, threads=threads, restart=True)  # the sweep's own directory
        if run.at_opening:
            run.close()
            return {"task": "bed", "skipped": True}
    else:
        run = SiloRun.create(config, directory, threads=threads)
    run.run(until="discharge")
    return {"task": "bed", "skipped": False, "task_time": time.perf_counter() - start}


def discharge(plan: Plan, bed: str | Path, directory: str | Path, aperture: float, mode: str,
              threads: int | None = None, _after: object = None) -> dict:
    """One discharge from the settled bed with orifice radius ``aperture`` (r_b) in ``mode``
    ("remove" or "reinsert"); returns its summary. ``_after`` only orders the task after the bed's."""
    files = RunDirectory(directory)
    start = time.perf_counter()
    config = plan.discharge_config(aperture, mode)
    if files.is_run:
        _check_same(files, config)
    summary = files.summary()
    if summary is not None:
        return {**summary, "task": files.path.name, "skipped": True}
    if checkpoints(files.checkpoints):
        run = SiloRun.resume(directory, threads=threads)
    else:
        files.move_aside()  # a branch interrupted before its first checkpoint: start it again
        run = SiloRun.branch(bed, config, directory, threads=threads)
    summary = run.run()
    return {**summary, "task": files.path.name, "skipped": False, "task_time": time.perf_counter() - start}


def _made_as(path: Path, kernel, kinetic: str) -> bool:
    """Whether the fields at ``path`` were made with this kernel and kinetic-stress definition
    (files of other definitions are the sweep's own, made before, and are made again)."""
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            attrs = ds.attrs
            return (attrs.get("kernel_name") == kernel.name and attrs.get("kinetic_stress") == kinetic
                    and attrs.get("width") == kernel.width)
    except (OSError, ValueError):
        return False


def coarse_grain(run_directory: str | Path, path: str | Path, width: float, grid: str = "rz", blocks: int = 5,
                 threads: int | None = None, kernel: str = "paper-gaussian", kinetic: str = "instantaneous",
                 _after: object = None) -> dict:
    """Time-averaged fields of a discharge's steady window (the whole discharge after its first
    quarter when no steady window was found) with the kernel ``kernel`` of width ``width`` (m, in
    the kernel's convention) and the kinetic stresses by ``kinetic``, to ``path``; nothing for a
    discharge that clogged. A file there already is kept if it was made the same way."""
    path = Path(path)
    chosen = make_kernel(kernel, width)
    if path.exists() and _made_as(path, chosen, kinetic):
        return {"task": path.name, "skipped": True}
    start = time.perf_counter()
    if threads:
        numba.set_num_threads(threads)
    files = RunDirectory(run_directory)
    summary = files.summary()
    if summary is None:
        raise RunError(f"{files.path} has no summary.json: its discharge has not finished")
    if summary.get("clogged"):  # no flow to average: the report says why the fields are not there
        return {"task": path.name, "skipped": True, "clogged": True}
    t_min = None if summary["flow"].get("steady") else 0.25 * files.config_data()["protocol"]["discharge_duration"]
    source = open_run(run_directory, t_min=t_min)
    dataset = coarse_grain_source(source, chosen, grid, suggested_spacing(chosen, source.big_radius), blocks=blocks,
                                  kinetic=kinetic)
    dataset.attrs["steady_window"] = int(bool(summary["flow"].get("steady")))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_fields(dataset, path, force=True)
    return {"task": path.name, "skipped": False, "task_time": time.perf_counter() - start,
            "snapshots": len(source.times)}
