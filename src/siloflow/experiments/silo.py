"""The silo experiment: the paper's protocol with its measurements (docs/experiment.md).

A run lives in one directory, described by :class:`siloflow.io.RunDirectory` (config, resolved
values, settling.csv and flow.csv, snapshots/, checkpoints/, status, summary, log); the run
writes through it and holds its lock while it writes.

Everything happens on a grid of rows (the measurement interval, whole time steps): settling is
tested, flow rates are binned, snapshots and checkpoints are taken only at row ends, so a run is
a deterministic function of its configuration and a resumed run repeats the uninterrupted one.
Each checkpoint carries the configuration and the two tables as they stood, so that a resume can
check the first and restore the second exactly, whatever happened to the files since.
"""

from __future__ import annotations

import errno
import json
import math
import shutil
import time as wallclock
from pathlib import Path

import numba
import numpy as np

from ..analysis.flow import fit_slope, summarize_flow
from ..analysis.surface import dense_surface, free_surface, ring_edges, slab_solid_fraction
from .._threading import threading_info
from ..engine import Engine, NumericalError, resolve_device
from ..io.rundir import RunDirectory, RunDirectoryError, os_error_line
from ..io.snapshots import SnapshotSeries, SnapshotWriter
from .checkpoint import CheckpointError, checkpoints, latest_checkpoint, set_aside, write_checkpoint
from .config import Config, ConfigError, config_from_dict
from .gas import granular_gas, reentry_positions

PHASES = ("settle_monodisperse", "settle_polydisperse", "discharge", "done")
FLOW_COLUMNS = ("t", "W_f", "W_r", "v_s", "h_s", "h_max", "phi_bulk", "n_in_silo", "n_particles",
                "mass_in_silo", "mass_out", "E_kin", "E_rot", "E_pot", "no_outflow")
SETTLE_COLUMNS = ("t", "phase", "E_kin", "E_rot", "E_pot", "ratio")
HEADERS = {"settling.csv": ",".join(SETTLE_COLUMNS) + "\n", "flow.csv": ",".join(FLOW_COLUMNS) + "\n"}
ROW_COUNTERS = {"settling.csv": "settle_rows", "flow.csv": "flow_rows"}
# The packing criterion waits for E_kin/E_pot below this: a bed above it is still falling or bouncing.
SETTLE_PACKING_MAX_RATIO = 1e-3


class RunError(RuntimeError):
    """A run directory that cannot be created or resumed; the message says why in one line."""


class RunFinished(RunError):
    """``resume`` of a run that has ended: nothing to do, nothing changed."""


class _Silent:
    def start(self, run): ...
    def update(self, run, **values): ...
    def event(self, message: str): ...
    def stop(self): ...


def _new_state() -> dict:
    return {"phase": PHASES[0], "row": 0, "flow_rows": 0, "settle_rows": 0, "snapshots": 0, "reinserted_mass": 0.0,
            "reinserted_count": 0, "mass_out": 0.0, "surface": [], "settling": {}, "wall_time": 0.0,
            "discharge_start_step": None, "last_outflow": 0.0, "clogged": None}


def _run_state(record: dict) -> dict:
    """The run's own state in a checkpoint's record (less the config and tables it also carries)."""
    return {k: v for k, v in record.items() if k not in ("config", "tables")}


def _comparable(config: Config) -> dict:
    """What a config computes: all of it but the preset's name and the device it runs on."""
    data = config.model_dump(mode="json")
    data.pop("preset")
    data["numerics"].pop("device")
    return data


class SiloRun:
    """One run of the protocol in a directory; make it with :meth:`create`, :meth:`resume` or
    :meth:`branch`, then call :meth:`run`. A ``reporter`` (start, update, event, stop; see
    siloflow.cli) is told about progress and events. ``device`` ("cpu", "gpu", "auto") overrides
    ``numerics.device``; a run may resume on another device than the one it started on. The run
    holds the directory's lock from its making to the end of :meth:`run` (or :meth:`close`)."""

    def __init__(self, directory: RunDirectory, config: Config, engine: Engine | None, state: dict,
                 threads: int | None, reporter=None, device: str | None = None, tables: dict | None = None):
        self.files = directory
        self.directory = directory.path
        self.config = config
        self.engine = engine
        self.state = state
        self.threads = threads
        self.device = device or config.numerics.device
        self.species = config.species_table()
        self.rng = np.random.default_rng(config.seed)
        if "rng" in state:
            self.rng.bit_generator.state = state["rng"]
        self.row_steps = config.steps(config.measurements.interval)
        self.row_time = self.row_steps * config.time_step()
        interval = config.measurements.interval
        self.checkpoint_rows = max(1, round(config.output.checkpoint_interval / interval))
        self.snapshot_rows = round(config.output.snapshot_interval / interval) if config.output.snapshot_interval else 0
        self.reporter = reporter or _Silent()
        self.tables = dict(tables or HEADERS)  # the authoritative copy of the tables
        self._snapshots = SnapshotWriter(directory.file("snapshots"), {
            "config": config.to_toml(), "resolved": json.dumps(config.resolved())})
        self._thread_steps_before = dict(state.get("thread_steps", {}))
        self._made = False  # the directory was made for this run (removed if it fails before a checkpoint)

    # ------------------------------------------------------------------ creating / resuming
    @classmethod
    def create(cls, config: Config, directory: str | Path, force: bool = False, threads: int | None = None,
               reporter=None, device: str | None = None) -> SiloRun:
        """A new run in ``directory`` (refused if it holds a run, unless ``force``, which
        replaces only the files a run writes). Nothing is created when it is refused."""
        files = RunDirectory(directory)
        device = _check_device(device or config.numerics.device)
        _check_threads(threads)
        existing = _existing(files)
        if existing and not force:
            raise RunError(f"--out {files.path} already holds a run ({existing[0]}); pass --force to overwrite "
                           "it or --resume to continue it")
        made = _make(files)
        try:
            if force:
                files.remove_run_files()
            run = cls._start(files, config, threads, reporter, device)
            run._made = made
            return run
        except BaseException:
            _undo(files, made)
            raise

    @classmethod
    def _start(cls, files: RunDirectory, config: Config, threads, reporter, device: str) -> SiloRun:
        """Write the opening files of a new run into the locked, empty ``files``."""
        try:
            files.write_text("config.toml", config.to_toml())
            files.write_json("resolved.json", config.resolved())
            run = cls(files, config, None, _new_state(), threads, reporter, device)
            run._write_tables()
        except OSError as error:
            raise RunError(os_error_line(error, files.path)) from None
        run._log(f"created: N = {config.particles.count}, {len(run.species.radius)} species, "
                 f"dt = {config.time_step():.4g} s, device {device}")
        return run

    @classmethod
    def resume(cls, directory: str | Path, threads: int | None = None, reporter=None, device: str | None = None,
               restart: bool = False) -> SiloRun:
        """Continue the run in ``directory`` from its newest usable checkpoint.

        Checked before anything is touched: the run has not finished (else :class:`RunFinished`),
        config.toml is the configuration the checkpoint was made with (else refused, naming the
        changed keys), a checkpoint is left (else refused; with ``restart`` the run starts again
        and the files there are moved to ``previous-<time>/``). Then flow.csv and settling.csv
        are made exactly what the checkpoint recorded (rows after it cut, a file cut short or
        deleted restored; a file that disagrees is kept as ``*.replaced-<time>``), snapshots
        after it are removed (the run writes them again), and refused checkpoints renamed
        ``*.corrupt``."""
        files = RunDirectory(directory)
        where = f"--resume {files.path}"
        if not files.path.is_dir():
            raise RunError(f"{where}: no run there ({files.path} is not a directory)")
        if not files.is_run:
            raise RunError(f"{where}: no run there (config.toml is missing)")
        device = _check_device(device) if device else None
        _check_threads(threads)
        try:
            summary = files.summary()
        except RunDirectoryError as error:
            raise RunError(f"{where}: {error}") from None
        if summary is not None:  # read-only: this also answers on a read-only file system
            raise RunFinished(f"{where}: the run is finished (summary.json, {summary.get('steps', '?')} steps); "
                              "nothing to do")
        _lock(files)
        try:
            return cls._resume_locked(files, where, threads, reporter, device, restart)
        except BaseException:
            files.lock.release()
            raise

    @classmethod
    def _resume_locked(cls, files: RunDirectory, where: str, threads, reporter, device, restart: bool) -> SiloRun:
        try:
            config = config_from_dict(files.config_data(), str(files.file("config.toml")))
        except (ConfigError, RunDirectoryError) as error:
            raise RunError(f"{where}: {error}") from None
        device = device or _check_device(config.numerics.device)
        try:
            path, engine_state, record, refused = latest_checkpoint(files.checkpoints)
        except CheckpointError as error:
            if not restart:
                why = "it ended before its first checkpoint" if not checkpoints(files.checkpoints) else str(error)
                raise RunError(f"{where}: no checkpoint to resume from ({why}); pass --restart to start it again "
                               "(the files there are moved to previous-<time>/)") from None
            aside = files.move_aside()
            run = cls._start(files, config, threads, reporter, device)
            run._log(f"restarted: no checkpoint to resume from; the earlier files are in {aside.name}/")
            return run
        state = _run_state(record)
        _check_config(where, config, record, files)
        tables = _checked_tables(where, files, record)
        engine = _engine(engine_state, config, threads, device)
        run = cls(files, config, engine, state, threads, reporter, device, tables)
        for refused_path, reason in refused:
            run._log(f"refused {reason}; kept as {set_aside(refused_path).name}")
        for line in run._restore_tables():
            run._log(line)
        run._log(run._trim_snapshots(SnapshotSeries(files.path)))
        run._log(f"resumed from {path.name} (phase {state['phase']}, t = {engine.time:.6g} s) on the {engine.device}")
        run._log_threads()
        return run

    @classmethod
    def branch(cls, bed: str | Path, config: Config, directory: str | Path, threads: int | None = None,
               reporter=None, device: str | None = None) -> SiloRun:
        """A new run in ``directory`` whose discharge starts from the settled bed of the run in
        ``bed`` (one that stopped at the opening, see :meth:`run`). ``config`` may differ from the
        bed's only in what acts after the opening (``DISCHARGE_KEYS``), so that one settled bed
        serves a sweep over orifice radii exactly as the paper's protocol would for each."""
        bed_files, files = RunDirectory(bed), RunDirectory(directory)
        device = _check_device(device or config.numerics.device)
        _check_threads(threads)
        try:
            bed_config = config_from_dict(bed_files.config_data(), str(bed_files.file("config.toml")))
        except (ConfigError, RunDirectoryError, OSError) as error:
            raise RunError(f"bed {bed}: {error}") from None
        mismatch = _differences(_before_opening(bed_config), _before_opening(config))
        if mismatch:
            key, was, asked = mismatch[0]
            raise RunError(f"bed {bed} was settled with {key} = {was!r}, the run asks for {asked!r}")
        try:
            path, engine_state, record, _ = latest_checkpoint(bed_files.checkpoints)
        except CheckpointError:
            raise RunError(f"bed {bed} has no usable checkpoint: it has not settled yet") from None
        if not _at_opening(record):
            raise RunError(f"bed {bed} is not stopped at the opening of the orifice (phase {record['phase']}, "
                           f"row {record['row']})")
        existing = _existing(files)
        if existing:
            raise RunError(f"{files.path} already holds a run ({existing[0]}); resume it instead")
        tables = _checked_tables(f"bed {bed}", bed_files, record)
        tables["flow.csv"] = HEADERS["flow.csv"]  # no rows before the opening; this version's columns
        state = _run_state(record)
        state["wall_time"] = 0.0  # the branch's own stepping; the bed's is in the bed's directory
        state["thread_steps"] = {}
        engine = _engine(engine_state, config, threads, device)
        made = _make(files)
        try:
            run = cls(files, config, engine, state, threads, reporter, device, tables)
            files.write_text("config.toml", config.to_toml())
            files.write_json("resolved.json", config.resolved())
            run._write_tables()
            run._copy_snapshots(SnapshotSeries(bed_files.path))  # the bed's phases: cg knows the opening
            run._log(f"branched from the settled bed {bed} ({path.name}): R = {config.silo.orifice_radius:.4g} m, "
                     f"outlet {config.protocol.outlet_mode}")
            run._log_threads()
            run._checkpoint()
        except OSError as error:
            _undo(files, made)
            raise RunError(os_error_line(error, files.path)) from None
        except BaseException:
            _undo(files, made)
            raise
        return run

    def close(self) -> None:
        """Give up the directory's lock (the end of :meth:`run` does it)."""
        self.files.lock.release()

    # ------------------------------------------------------------------ files
    def _write_tables(self) -> None:
        for name, text in self.tables.items():
            self.files.write_text(name, text)

    def _restore_tables(self) -> list[str]:
        """Make each table on disk the checkpoint's; lines saying what was done."""
        lines = []
        for name, text in self.tables.items():
            on_disk = self.files.table_text(name)
            if on_disk == text:
                continue
            if on_disk is not None and on_disk.startswith(text):
                extra = on_disk.count("\n") - text.count("\n")
                lines.append(f"{name}: {extra} row(s) after the checkpoint cut")
            elif on_disk is None or text.startswith(on_disk):
                lines.append(f"{name}: {'missing' if on_disk is None else 'cut short'}; restored from the checkpoint")
            else:
                kept = self.files.file(f"{name}.replaced-{wallclock.strftime('%Y%m%d-%H%M%S')}")
                self.files.file(name).rename(kept)
                lines.append(f"{name} disagreed with the checkpoint: kept as {kept.name}, restored from the "
                             "checkpoint")
            self.files.write_text(name, text)
        return lines

    def _trim_snapshots(self, series: SnapshotSeries) -> str:
        """Make the run's snapshot series the checkpoint's first ``snapshots`` (a run written
        before keeps its ``snapshots.h5`` untouched; the ones the run keeps are copied out)."""
        count = self.state["snapshots"]
        if series.path.is_dir() or not series.exists:
            self._snapshots.keep_first(count)
        else:
            return self._copy_snapshots(series)
        have = [e["index"] for e in series.list()] if series.exists else []
        missing = sorted(set(range(count)) - set(have))
        return f"snapshots: {count} kept" + (f"; missing: {missing}" if missing else "")

    def _copy_snapshots(self, series: SnapshotSeries) -> str:
        """Copy the first ``snapshots`` of another series (a bed's, or a ``snapshots.h5``)."""
        count = self.state["snapshots"]
        self._snapshots.keep_first(0)
        if not series.exists:
            return f"snapshots: none to copy from {series.path}"
        try:
            for snapshot in series.list():
                if snapshot["index"] < count:
                    self._snapshots.copy_from(series, snapshot["index"])
        except ValueError as error:
            return f"snapshots: {error}; later snapshots are written from index {count} on"
        return f"snapshots: {count} copied from {series.path}" + (f" ({'; '.join(series.damaged)})"
                                                                   if series.damaged else "")

    def _append(self, name: str, values) -> None:
        line = ",".join(v if isinstance(v, str) else repr(float(v)) for v in values) + "\n"
        self.tables[name] += line
        self.state[ROW_COUNTERS[name]] += 1
        self.files.append_row(name, line)

    def _log(self, message: str) -> None:
        self.files.log(message)
        self.reporter.event(message)

    def _count_thread_steps(self) -> dict:
        """``state["thread_steps"]``, the steps run on each CPU thread count over the whole run
        (the sessions before this one, from the checkpoint, and this engine's), brought up to date."""
        steps = dict(self._thread_steps_before)
        for count, n in self.engine.thread_steps.items():
            steps[str(count)] = steps.get(str(count), 0) + n
        self.state["thread_steps"] = steps
        return steps

    def thread_report(self) -> dict:
        """How the run steps: the device; on the CPU the threading layer, its wait policy, the
        cores, the thread count asked for (None: chosen while running), the count in use and
        the steps run on each count."""
        steps = self._count_thread_steps()
        if self.engine.device != "cpu":
            return {"device": self.engine.device}
        info = threading_info()
        return {"device": "cpu", "layer": info["layer"], "wait_policy": info["wait_policy"], "cores": info["cores"],
                "threads_asked": self.engine.threads, "threads_now": self.engine.threads_used,
                "steps_by_threads": dict(steps)}

    def _log_threads(self) -> None:
        t = self.thread_report()
        if t["device"] == "cpu":
            how = (f"{t['threads_asked']} (asked for)" if t["threads_asked"] else
                   f"chosen while running by timing the steps (1 to {t['cores']})")
            self._log(f"CPU threads: {how}; {t['layer']} threading layer, wait policy {t['wait_policy']}")

    def _snapshot(self) -> None:
        e = self.engine
        particles, tables = snapshot_arrays(e, self.config.output.snapshot_contacts)
        opening = self.state["discharge_start_step"]
        extra = {} if opening is None else {"opening_time": opening * e.dt}
        self._snapshots.append(e.time, e.steps, self.state["phase"], particles, **tables,
                               index=self.state["snapshots"], **extra)
        self.state["snapshots"] += 1

    def _checkpoint(self) -> None:
        self._count_thread_steps()
        self.state["rng"] = self.rng.bit_generator.state
        record = {**self.state, "config": _comparable(self.config), "tables": self.tables}
        write_checkpoint(self.files.checkpoints, self.engine.state(), record, keep=self.config.output.keep_checkpoints)

    def _status(self, **values) -> None:
        self.files.write_json("status.json", {"phase": self.state["phase"], "time": self.engine.time,
                                              "steps": self.engine.steps, "particles": self.engine.n,
                                              "threads": self.thread_report(), **values})

    # ------------------------------------------------------------------ protocol
    def _gas(self) -> None:
        c = self.config
        positions, velocities = granular_gas(c.particles.count, c.gas_radius, c.silo.cylinder_radius,
                                             c.protocol.gas_solid_fraction, c.protocol.gas_speed, self.rng,
                                             floor=c.silo.silo().hopper_height)
        species = np.full(c.particles.count, self.species.index_of([c.gas_radius])[0])
        self.engine = Engine(positions, species=species, species_table=self.species,
                             material=c.material.material(), walls=c.silo.silo(), velocities=velocities,
                             dt=c.time_step(), skin=c.numerics.skin, gravity=(0.0, 0.0, -c.numerics.gravity),
                             threads=self.threads, force_dt=c.numerics.force_dt, device=self.device)
        self._log(f"granular gas: {c.particles.count} particles of r = {c.gas_radius:.4g} m up to "
                  f"z = {positions[:, 2].max():.3g} m")
        self._log_threads()

    def _energies(self) -> tuple[float, float, float]:
        energy = self.engine.energy()
        return energy["kinetic_translational"], energy["kinetic_rotational"], energy["gravitational"]

    def _advance(self) -> float:
        """One row of time steps; returns the wall time it took."""
        start = wallclock.perf_counter()
        self.engine.step(self.row_steps, on_outlet=self._outlet)
        self.engine.check_health()
        elapsed = wallclock.perf_counter() - start
        self.state["wall_time"] += elapsed
        return elapsed

    def _settle(self) -> None:
        phase = self.state["phase"]
        c = self.config.protocol
        max_rows = max(1, math.ceil(c.settle_max_time / self.row_time))
        while True:
            n = self.engine.n
            elapsed = self._advance()
            self.state["row"] += 1
            kinetic, rotational, potential = self._energies()
            ratio = (kinetic + rotational) / potential if potential > 0 else math.inf
            t = self.state["row"] * self.row_time
            self._append("settling.csv", (self.engine.time, phase, kinetic, rotational, potential, ratio))
            self.reporter.update(self, phase=phase, time=t, ratio=ratio, threshold=c.settle_threshold,
                                 psps=n * self.row_steps / max(elapsed, 1e-12), n_in_silo=self.engine.n)
            self._status(ratio=ratio)
            by_energy = ratio < c.settle_threshold
            by_packing = c.settle_criterion == "packing" and self._packing_held(ratio)
            if by_energy or by_packing or self.state["row"] >= max_rows:
                settled = by_energy or by_packing
                record = {"settled": settled, "duration": t, "ratio": ratio,
                          "criterion": "energy" if by_energy else "packing" if by_packing else None}
                if c.settle_criterion == "packing":
                    h_s, phi = self.state["packing"][-1]
                    record.update(h_s=h_s, phi_bulk=phi)
                    self.state["packing"] = []
                self.state["settling"][phase] = record
                if not settled:
                    self._log(f"{phase}: E_kin/E_pot = {ratio:.3g} still above {c.settle_threshold:g} after "
                              f"protocol.settle_max_time = {c.settle_max_time:g} s; going on")
                elif by_energy:
                    self._log(f"{phase}: settled in {t:.4g} s (E_kin/E_pot = {ratio:.3g})")
                else:
                    self._log(f"{phase}: settled in {t:.4g} s by its packing (h_s = {record['h_s']:.5g} m and "
                              f"φ_bulk = {record['phi_bulk']:.4f} held for {c.settle_window:g} s; "
                              f"E_kin/E_pot = {ratio:.3g})")
                return
            if self.state["row"] % self.checkpoint_rows == 0:
                self._checkpoint()

    def _packing_held(self, ratio: float) -> bool:
        """Whether the bed's free-surface height h_s and bulk solid fraction φ_bulk have each moved by
        less than their tolerance over the last ``protocol.settle_window``, in a bed no longer
        falling (E_kin/E_pot < :data:`SETTLE_PACKING_MAX_RATIO`). The history lives in the run's state,
        so a resumed run decides as the uninterrupted one."""
        c = self.config.protocol
        history = self.state.setdefault("packing", [])
        e = self.engine
        h_s, _, phi = self._packing(e.positions, e.radii)
        history.append([h_s, phi])
        rows = round(c.settle_window / self.row_time) + 1
        del history[:-rows]
        if len(history) < rows or not ratio < SETTLE_PACKING_MAX_RATIO:
            return False
        heights, fractions = np.array(history).T
        return bool(np.ptp(heights) < c.settle_height_tolerance and np.ptp(fractions) < c.settle_fraction_tolerance)

    def _reduce_sizes(self) -> None:
        """Every particle independently gets a species drawn uniformly from the table (docs/experiment.md)."""
        species = self.rng.integers(0, self.species.count, self.engine.n)
        self.engine.set_species(self.engine.ids, species.astype(np.int32))
        counts = np.bincount(species, minlength=self.species.count)
        self._log(f"size reduction: species counts {counts.tolist()}")

    def _outlet(self, engine: Engine, ids) -> None:
        if self.config.protocol.outlet_mode == "remove":
            engine.remove(ids)
            return
        ids = np.asarray(ids)
        leaving = np.isin(engine.ids, ids)
        radii = engine.radii
        self.state["reinserted_mass"] += float(engine.masses[leaving].sum())
        self.state["reinserted_count"] += int(leaving.sum())
        new = reentry_positions(engine.positions[~leaving], radii[~leaving], engine.velocities[~leaving],
                                radii[leaving], self.config.silo.cylinder_radius, self.surface_layer,
                                self.config.numerics.gravity, self.rng)
        engine.relocate(engine.ids[leaving], new)

    @property
    def surface_layer(self) -> float:
        """The rings' width and the layers' height of :func:`dense_surface` (m): one largest diameter."""
        return 2 * self.config.gas_radius

    def _packing(self, pos, radii) -> tuple[float, float, float]:
        """The free surface's mean and highest heights h_s, h_max (m) and the solid fraction φ_bulk
        of a slab under it (docs/experiment.md)."""
        c = self.config
        m = c.measurements
        h_s, h_max = free_surface(pos, radii, c.silo.cylinder_radius, self.surface_layer)
        # under the dense surface everywhere: a slab under the mean height would cut the crater
        edges = ring_edges(c.silo.cylinder_radius, self.surface_layer)
        z_high = float(dense_surface(pos, radii, edges, self.surface_layer).min()) - m.bulk_slab_offset
        z_low = max(0.0, z_high - m.bulk_slab_thickness)
        phi = slab_solid_fraction(pos, radii, c.silo.cylinder_radius, z_low, z_high) if z_high > z_low else 0.0
        return h_s, h_max, phi

    def _measure(self) -> dict:
        """One row of flow.csv (docs/experiment.md)."""
        e, c = self.engine, self.config
        pos, radii, masses = e.positions, e.radii, e.masses
        above = pos[:, 2] >= 0
        mass_in = float(masses[above].sum())
        mass_out = e.removed_mass + self.state["reinserted_mass"] + float(masses[~above].sum())
        h_s, h_max, phi = self._packing(pos, radii)
        m = c.measurements
        t = (e.steps - self.state["discharge_start_step"]) * e.dt
        surface = self.state["surface"] = (self.state["surface"] + [[t, h_s]])[-m.surface_window:]
        v_s = -fit_slope(*np.array(surface).T) if len(surface) >= 2 else 0.0
        previous = self.state["mass_out"]
        self.state["mass_out"] = mass_out
        kinetic, rotational, potential = self._energies()
        if mass_out > previous:
            self.state["last_outflow"] = t
        return dict(t=t, W_f=(mass_out - previous) / self.row_time,
                    W_r=v_s * math.pi * c.silo.cylinder_radius**2 * self.species.density * phi, v_s=v_s, h_s=h_s,
                    h_max=h_max, phi_bulk=phi, n_in_silo=int(above.sum()), n_particles=e.n, mass_in_silo=mass_in,
                    mass_out=mass_out, E_kin=kinetic, E_rot=rotational, E_pot=potential,
                    no_outflow=t - self.state["last_outflow"])

    def _discharge(self) -> None:
        c = self.config
        if self.state["discharge_start_step"] is None:
            self.engine.open_orifice()
            self.state["discharge_start_step"] = self.engine.steps
            self._log(f"orifice opened (R = {c.silo.orifice_radius:.4g} m)")
        rows = max(1, round(c.protocol.discharge_duration / self.row_time))
        clog_time = c.protocol.clog_time * c.resolved()["t_d"]
        self.state.setdefault("last_outflow", 0.0)  # a bed settled by an earlier version has none
        while self.state["row"] < rows:
            n = self.engine.n
            elapsed = self._advance()
            self.state["row"] += 1
            row = self._measure()
            self._append("flow.csv", [row[k] for k in FLOW_COLUMNS])
            self.reporter.update(self, phase="discharge", time=row["t"], duration=rows * self.row_time,
                                 psps=n * self.row_steps / max(elapsed, 1e-12), n_in_silo=row["n_in_silo"],
                                 W_f=row["W_f"])
            self._status(t_discharge=row["t"], n_in_silo=row["n_in_silo"], W_f=row["W_f"])
            empty = row["n_in_silo"] == 0 and c.protocol.outlet_mode == "remove"
            if row["no_outflow"] >= clog_time and not empty:
                self.state["clogged"] = {"last_outflow": self.state["last_outflow"], "detected": row["t"],
                                         "clog_time": clog_time}
                self._log(f"clogged: no outflow since t = {self.state['last_outflow']:.4g} s "
                          f"(protocol.clog_time = {c.protocol.clog_time:g} t_d = {clog_time:.3g} s); discharge stopped")
                self._snapshot()
                break
            if self.snapshot_rows and self.state["row"] % self.snapshot_rows == 0 and not empty:
                self._snapshot()
            if empty:
                self._log(f"silo empty at t = {row['t']:.4g} s")
                break
            if self.state["row"] % self.checkpoint_rows == 0 and self.state["row"] < rows:
                self._checkpoint()

    def _next_phase(self) -> None:
        self.state["phase"] = PHASES[PHASES.index(self.state["phase"]) + 1]
        self.state["row"] = 0
        self._checkpoint()

    def summary(self) -> dict:
        c = self.config
        flow = summarize_flow(self.files.table("flow.csv"), c.silo.cylinder_radius, self.species.density,
                              c.measurements.steady_blocks, surface=c.protocol.outlet_mode == "remove")
        return {"flow": flow, "settling": self.state["settling"], "clogged": self.state.get("clogged"),
                "discharged_mass": self.state["mass_out"],
                "particles_left": self.engine.n, "simulated_time": self.engine.time, "steps": self.engine.steps,
                "wall_time": self.state["wall_time"], "threads": self.thread_report(),
                "t_d": c.resolved()["t_d"], "orifice_radius": c.silo.orifice_radius,
                "cylinder_radius": c.silo.cylinder_radius, "outlet_mode": c.protocol.outlet_mode}

    @property
    def at_opening(self) -> bool:
        """Settled and stopped just before the orifice opens (see ``run(until="discharge")``)."""
        return _at_opening(self.state)

    def run(self, until: str | None = None) -> dict | None:
        """Run the protocol from wherever this run stands to the end and return the summary; with
        ``until="discharge"`` stop at the opening of the orifice (a settled bed for
        :meth:`branch`; the last checkpoint is that moment) and return None."""
        if until not in (None, "discharge"):
            raise ValueError(f"until = {until!r}: only 'discharge' (stop at the opening) is possible")
        if not self.files.lock.held:
            _lock(self.files)
        self.reporter.start(self)
        try:
            return self._run(until)
        except NumericalError as error:
            self._log(f"stopped: {error}")
            self._status(error=str(error))
            raise RunError(f"{self.directory}: {error}; the last checkpoint is intact") from None
        except OSError as error:
            if not self.files.path.is_dir():  # not a missing checkpoint: the directory itself is gone
                raise RunError(f"the run directory {self.directory} was removed while the run wrote to it") from None
            where = os_error_line(error, getattr(error, "filename", None) or self.directory)
            if checkpoints(self.files.checkpoints):
                fix = "free space" if error.errno == errno.ENOSPC else "fix that"
                raise RunError(f"{where}; the run stopped, its last checkpoint is intact ({fix}, then --resume)") \
                    from None
            if self._made:  # nothing worth keeping yet: leave no half-made directory behind
                _undo(self.files, True)
            raise RunError(f"{where}; the run stopped before its first checkpoint") from None
        except MemoryError:
            if checkpoints(self.files.checkpoints):
                raise  # the last checkpoint is intact
            _undo(self.files, self._made)  # nothing worth keeping yet: as if the run had not started
            done = "made for it, was removed" if self._made else "holds none of its files any more"
            raise RunError(f"out of memory before the first checkpoint of the run; {self.directory}, {done}") from None
        finally:
            self.reporter.stop()
            self.files.lock.release()

    def _run(self, until: str | None) -> dict | None:
        if self.engine is None:
            self._gas()
            self._snapshot()
            self._checkpoint()
        while self.state["phase"] != "done":
            phase = self.state["phase"]
            if until == phase and self.at_opening:
                self._status()
                self._log("stopped at the opening of the orifice (a settled bed)")
                return None
            if phase == "settle_monodisperse":
                self._settle()
                self._snapshot()
                self._reduce_sizes()
            elif phase == "settle_polydisperse":
                self._settle()
                self._snapshot()
            elif phase == "discharge":
                self._discharge()
            self._next_phase()
        summary = self.summary()
        self.files.write_json("summary.json", summary)
        self._status()
        flow = summary["flow"]
        if flow.get("steady"):
            self._log("done: " + ", ".join(f"{k} = {flow[k]['mean']:.4g} ± {flow[k]['uncertainty']:.2g} kg/s"
                                           for k in ("W_f", "W_r") if k in flow))
        else:
            self._log("done: no steady flow window found")
        if summary["threads"]["device"] == "cpu":
            shares = thread_shares(summary["threads"]["steps_by_threads"])
            self._log("stepped on " + ", ".join(f"{k} thread{'s' if k != '1' else ''} for {share:.0f} %"
                                                for k, share in shares) + " of the steps")
        return summary


DISCHARGE_KEYS = {"silo": ("orifice_radius",), "protocol": ("discharge_duration", "outlet_mode", "clog_time"),
                  "output": ("snapshot_interval", "keep_checkpoints", "snapshot_contacts"),
                  "measurements": ("surface_window", "bulk_slab_offset", "bulk_slab_thickness", "steady_blocks")}


def thread_shares(steps_by_threads: dict) -> list[tuple[str, float]]:
    """(thread count, % of the steps) from a run's ``steps_by_threads``, the largest share first."""
    total = max(sum(steps_by_threads.values()), 1)
    return [(k, 100 * v / total) for k, v in sorted(steps_by_threads.items(), key=lambda kv: -kv[1])]


def _check_device(device: str) -> str:
    """The device, or a RunError saying why it cannot be used (before anything is written)."""
    try:
        return resolve_device(device)
    except ValueError as error:
        raise RunError(str(error)) from None


def _check_threads(threads) -> None:
    """Refuse a thread count the engine would refuse, before anything is written."""
    if threads is not None and not (1 <= int(threads) <= numba.config.NUMBA_NUM_THREADS):
        raise RunError(f"--threads {threads}: this machine runs 1 to {numba.config.NUMBA_NUM_THREADS} threads")


def _existing(files: RunDirectory) -> list[str]:
    if files.path.exists() and not files.path.is_dir():
        raise RunError(f"--out {files.path} exists and is not a directory")
    return files.present()


def _make(files: RunDirectory) -> bool:
    """Create and lock the directory; True when it was made here (so a failure can remove it)."""
    try:
        made = files.make()
    except RunDirectoryError as error:
        raise RunError(str(error)) from None
    try:
        _lock(files)
    except BaseException:  # someone else's run: leave every file of it alone
        if made:
            shutil.rmtree(files.path, ignore_errors=True)
        raise
    return made


def _lock(files: RunDirectory) -> None:
    try:
        files.lock.acquire()
    except RunDirectoryError as error:
        raise RunError(str(error)) from None
    except OSError as error:
        raise RunError(os_error_line(error, files.path)) from None


def _undo(files: RunDirectory, made: bool) -> None:
    """After a failed start: remove the directory if it was made for this run, else what was written."""
    files.lock.release()
    try:
        if made:
            shutil.rmtree(files.path)
        else:
            files.remove_run_files()
            files.file(".lock").unlink(missing_ok=True)
    except OSError:
        pass


def _engine(engine_state, config: Config, threads, device: str) -> Engine:
    return Engine.from_state(engine_state, species_table=config.species_table(), material=config.material.material(),
                             walls=config.silo.silo(), gravity=(0.0, 0.0, -config.numerics.gravity), threads=threads,
                             skin=config.numerics.skin, device=device)


def _check_config(where: str, config: Config, record: dict, files: RunDirectory) -> None:
    """Refuse a config.toml that is not the one the checkpoint was made with (naming the keys)."""
    advice = "put it back, or start a new run with the new config"
    if "config" not in record:  # a checkpoint written before configs were recorded: the derived values must agree
        try:
            resolved = files.resolved()
        except RunDirectoryError:
            resolved = None
        if resolved is not None and resolved != json.loads(json.dumps(config.resolved())):
            raise RunError(f"{where}: config.toml does not give the run's resolved.json; {advice}")
        return
    recorded = record["config"]
    try:  # keys added to the config since the checkpoint was written take their defaults
        recorded = _comparable(config_from_dict(dict(recorded, preset=None), "the checkpoint's config"))
    except ConfigError:
        pass
    changed = _differences(recorded, _comparable(config))
    if changed:
        keys = ", ".join(f"{key} {was!r} → {now!r}" for key, was, now in changed[:4])
        more = f" and {len(changed) - 4} more" if len(changed) > 4 else ""
        raise RunError(f"{where}: config.toml was changed since the checkpoint ({keys}{more}); {advice}")


def _checked_tables(where: str, files: RunDirectory, record: dict) -> dict:
    """The tables as the checkpoint recorded them; for a checkpoint written before tables were
    recorded, the files cut to its rows (refused when a file has fewer)."""
    if "tables" in record:
        return dict(record["tables"])
    tables = {}
    for name, counter in ROW_COUNTERS.items():
        try:
            text = files.table_text(name)
        except RunDirectoryError as error:
            raise RunError(f"{where}: {error}") from None
        rows = record[counter]
        lines = (text or "").splitlines(keepends=True)
        if len(lines) < rows + 1:
            raise RunError(f"{where}: {name} has {max(0, len(lines) - 1)} row(s), the checkpoint needs {rows}: it was "
                           "cut or deleted (this checkpoint predates the tables' copy in checkpoints)")
        tables[name] = "".join(lines[: rows + 1])
    return tables


def _at_opening(state: dict) -> bool:
    return state["phase"] == "discharge" and state["discharge_start_step"] is None


def _before_opening(config: Config) -> dict:
    """The parts of a config that act before the orifice opens (all but ``DISCHARGE_KEYS``)."""
    data = config.model_dump()
    data.pop("preset")
    data["numerics"].pop("device")  # where it runs, not what it computes
    for section, keys in DISCHARGE_KEYS.items():
        for key in keys:
            data[section].pop(key)
    return data


def _differences(a: dict, b: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    """(dotted key, a's value, b's value) of every difference between nested dicts."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += _differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append((f"{prefix}{key}", x, y))
    return out


def snapshot_arrays(engine, contacts: bool = True) -> tuple[dict, dict]:
    """The engine's particles and (optionally) contacts as the arguments of
    :meth:`siloflow.io.SnapshotWriter.append`: (particles, {"contacts": ..., "wall_contacts": ...})."""
    e = engine
    particles = {"id": e.ids, "species": e.species, "radius": e.radii, "position": e.positions,
                 "velocity": e.velocities, "angular_velocity": e.angular_velocities, "orientation": e.orientations}
    if not contacts:
        return particles, {}
    c = e.contacts()
    return particles, {
        "contacts": dict(pair=c.pairs, force=c.pair_force, point=c.pair_point, overlap=c.pair_overlap,
                         spring=c.pair_spring),
        "wall_contacts": dict(pair=c.wall_pairs, force=c.wall_force, point=c.wall_point, overlap=c.wall_overlap,
                              spring=c.wall_spring)}


def run_directory_info(directory: str | Path) -> dict:
    """What a run directory holds: config, phase, progress, summary, snapshots, checkpoints. A
    damaged file is reported under ``problems`` instead of failing the whole."""
    files = RunDirectory(directory)
    try:
        files.require_run()
        config = config_from_dict(files.config_data(), str(files.file("config.toml")))
    except (RunDirectoryError, ConfigError) as error:
        raise RunError(str(error)) from None
    info: dict = {"directory": str(files.path), "config": config, "problems": []}
    for name, read in (("status", files.status), ("summary", files.summary), ("resolved", files.resolved)):
        try:
            value = read()
        except RunDirectoryError as error:
            info["problems"].append(str(error))
            continue
        if value is not None:
            info[name] = value
    series = files.snapshots
    if series.exists:
        try:
            info["snapshots"] = series.list()
        except ValueError as error:
            info["problems"].append(str(error))
        info["problems"] += series.damaged
    info["checkpoints"] = [p.name for p in checkpoints(files.checkpoints)]
    try:
        info["flow_rows"] = files.table_rows("flow.csv")
    except RunDirectoryError as error:
        info["problems"].append(str(error))
        info["flow_rows"] = 0
    return info
