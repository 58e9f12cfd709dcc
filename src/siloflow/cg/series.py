"""Coarse-graining a series of snapshots: a siloflow run (``snapshots/``) or LIGGGHTS dumps.

Time in a siloflow run is counted from the opening of the orifice, as in ``flow.csv``: each
discharge snapshot records the time of the opening (in runs written before it did, the opening
is the time of the last snapshot of the ``settle_polydisperse`` phase). Without ``t_min``/``t_max`` the steady window of ``summary.json`` is used when
the run has one, else every snapshot of the phase.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import xarray as xr

from importlib.metadata import version
from ..io.liggghts import list_liggghts_frames, read_liggghts
from ..io.durable import durable_file, refuse_unless_regular, require_space
from ..io.rundir import RunDirectory
from ..io.snapshots import SnapshotSeries
from .fields import INSTANTANEOUS, Fields, Frame, frame_from_snapshot
from .grids import parse_grid
from .kernels import Kernel

@dataclass(frozen=True, eq=False)
class Source:
    """The snapshots chosen for averaging, with what the grid needs: ``load(k)`` gives the k-th
    chosen snapshot as a :class:`~siloflow.cg.Frame` with its time."""
    path: Path
    times: list[float]
    load: Callable[[int], Frame]
    species_radius: np.ndarray
    cylinder_radius: float
    big_radius: float
    z_range: tuple[float, float]
    window: tuple[float, float]
    description: str

    def frames(self):
        for k in range(len(self.times)):
            yield self.load(k)


def _window(times, t_min, t_max, default=(-math.inf, math.inf)) -> tuple[list[int], tuple[float, float]]:
    lo = default[0] if t_min is None else t_min
    hi = default[1] if t_max is None else t_max
    if lo > hi:
        raise ValueError(f"--t-min {lo!r} is after --t-max {hi!r}")
    return [k for k, t in enumerate(times) if lo <= t <= hi], (lo, hi)


def open_run(source: str | Path, t_min: float | None = None, t_max: float | None = None,
             phase: str = "discharge") -> Source:
    """Select the snapshots of ``phase`` with t_min ≤ t ≤ t_max from a run directory, its
    ``snapshots/`` or a snapshots.h5 file (a one-line ValueError when there is none)."""
    for name, value in (("--t-min", t_min), ("--t-max", t_max)):
        if value is not None and not math.isfinite(value):
            raise ValueError(f"{name} {value!r} must be a finite time (s)")
    source = Path(source)
    if not source.exists():
        raise ValueError(f"{source} does not exist")
    series = SnapshotSeries(source)
    path = series.path
    attributes = series.attributes()
    config = tomllib.loads(str(attributes["config"]))
    resolved = json.loads(str(attributes["resolved"]))
    entries = series.list()
    settled = [e["time"] for e in entries if e["phase"] == "settle_polydisperse"]
    recorded = [e["opening_time"] for e in entries if "opening_time" in e]
    opening = recorded[0] if recorded else settled[-1] if settled else 0.0
    chosen = [e for e in entries if e["phase"] == phase]
    if not chosen:
        phases = sorted({e["phase"] for e in entries})
        raise ValueError(f"{path} has no snapshot of phase {phase!r} (it has: {', '.join(phases) or 'none'})")
    default = (-math.inf, math.inf)
    run = RunDirectory(path.parent)
    summary = run.summary() if phase == "discharge" and run.is_run else None
    if summary:
        steady = summary.get("flow", {})
        if steady.get("steady") and steady.get("window"):
            default = tuple(steady["window"])
    keep, window = _window([e["time"] - opening for e in chosen], t_min, t_max, default)
    if not keep:
        raise ValueError(f"no {phase} snapshot in {path} between t = {window[0]:.6g} s and {window[1]:.6g} s "
                         f"after the opening")
    chosen = [chosen[k] for k in keep]
    species_radius = np.asarray(resolved["species"]["radius"])
    species_mass = np.asarray(resolved["species"]["mass"])
    big = float(species_radius.max())

    def load(k):
        snapshot = series.read(chosen[k]["index"])
        return replace(frame_from_snapshot(snapshot, species_mass, species_radius), time=snapshot.time - opening)

    first = series.read(chosen[0]["index"])
    top = float((first.position[:, 2] + first.radius).max()) if len(first.radius) else big
    bottom = -min(config["silo"].get("outlet_depth", 4 * big), 4 * big)
    return Source(path=path, times=[e["time"] - opening for e in chosen], load=load, species_radius=species_radius,
                  cylinder_radius=float(config["silo"]["cylinder_radius"]), big_radius=big, z_range=(bottom, top),
                  window=window, description=f"{phase} snapshots {[e['index'] for e in chosen]}, time from the "
                                             f"opening of the orifice at t = {opening:.6g} s")


def open_liggghts(particles: str | Path, pairs: str | Path | None = None, walls: str | Path | None = None,
                  timestep: float | None = None, t_min: float | None = None, t_max: float | None = None,
                  cylinder_radius: float | None = None) -> Source:
    """The frames of a LIGGGHTS particle dump (with the contacts of the same steps from the pair
    and wall dumps; see :func:`siloflow.io.liggghts.read_liggghts`). Species are LIGGGHTS types;
    the cylinder radius for the grid defaults to the particles' largest distance from the axis
    plus their radius."""
    frames = list_liggghts_frames(particles)
    if not frames:
        raise ValueError(f"{particles} holds no frame")
    first, first_mass = read_liggghts(particles, None, None, frames[0][0], timestep=timestep)
    if first.id.size == 0:  # its species and extent set the fields' tables and grid
        raise ValueError(f"{particles}: frame {frames[0][0]} (step {frames[0][1]}) holds no particle")
    times = [s if timestep is None else s * timestep for _, s, _ in frames]
    keep, window = _window(times, t_min, t_max)
    if not keep:
        raise ValueError(f"no frame of {particles} between t = {window[0]:.6g} and {window[1]:.6g}")
    n_species = int(first.species.max()) + 1
    species_radius = np.array([first.radius[first.species == s].mean() if (first.species == s).any() else np.nan
                               for s in range(n_species)])

    def load(k):
        snapshot, mass = read_liggghts(particles, pairs, walls, frames[keep[k]][0], timestep=timestep)
        return frame_from_snapshot(snapshot, None, species_radius, mass=mass)

    rho = np.hypot(first.position[:, 0], first.position[:, 1]) + first.radius
    big = float(first.radius.max())
    return Source(path=Path(particles), times=[times[k] for k in keep], load=load, species_radius=species_radius,
                  cylinder_radius=float(cylinder_radius or rho.max()), big_radius=big,
                  z_range=(float((first.position[:, 2] - first.radius).min()),
                           float((first.position[:, 2] + first.radius).max())),
                  window=window, description=f"LIGGGHTS frames {[frames[k][0] for k in keep]}"
                                             + ("" if timestep else " (time = step)"))


def suggested_spacing(kernel: Kernel, big_radius: float) -> float:
    """min(σ, r_b)/2 (m), σ the kernel's standard deviation: the grid spacing the command line and
    the reproduction use by default, fine enough to resolve the kernel and a particle."""
    return 0.5 * min(kernel.sigma, big_radius)


def coarse_grain_source(source: Source, kernel: Kernel, grid: str = "rz", spacing: float | None = None,
                        blocks: int = 5, species_resolved: bool = True,
                        progress: Callable[[int, int], None] | None = None, kinetic: str = INSTANTANEOUS) -> xr.Dataset:
    """Time-averaged fields of the selected snapshots (see :class:`~siloflow.cg.Fields`) on the grid
    ``grid`` (:func:`~siloflow.cg.parse_grid`) over the silo; a grid without counts (``rz``, ``xyz``)
    has its points ``spacing`` (m) apart, which must then be given (see :func:`suggested_spacing`)."""
    if spacing is None and ":" not in grid:
        raise ValueError(f"grid {grid!r} has no point counts: give its spacing (e.g. suggested_spacing(kernel, r_b))")
    if spacing is not None and not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"grid spacing must be a positive length, got {spacing!r}")
    fields = Fields(parse_grid(grid, source.cylinder_radius, source.z_range, spacing), kernel,
                    species_resolved=species_resolved, kinetic=kinetic)
    for k, frame in enumerate(source.frames()):
        fields.compute(frame, reset=False)
        if progress:
            progress(k + 1, len(source.times))
    return fields.dataset(blocks, {
        "source": str(source.path), "selection": source.description, "siloflow_version": version("siloflow"),
        "t_min": source.window[0], "t_max": source.window[1], "big_radius": source.big_radius,
    })


def write_fields(dataset: xr.Dataset, path: str | Path, force: bool = False) -> Path:
    """Write ``dataset`` as NetCDF-4 (h5netcdf): to a temporary file first, then renamed, so an
    existing file is replaced only by a complete one (and only with ``force``)."""
    path = Path(path)
    refuse_unless_regular(path)
    if path.exists() and not force:
        raise ValueError(f"{path} exists; pass --force to overwrite it")
    if not path.parent.is_dir():
        raise ValueError(f"{path.parent} is not a directory")
    require_space(path.parent, dataset.nbytes)
    with durable_file(path, unique=True) as tmp:
        dataset.to_netcdf(tmp, engine="h5netcdf")
    return path
