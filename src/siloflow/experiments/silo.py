"""The silo experiment's driver: a run of the paper's protocol in a directory (docs/experiment.md).

A run lives in one directory, described by :class:`siloflow.io.RunDirectory` (config, resolved
values, settling.csv and flow.csv, snapshots/, checkpoints/, status, summary, log); the run
writes through it and holds its lock while it writes.

Everything happens on a grid of rows (the measurement interval, whole time steps): settling is
tested, flow rates are binned, snapshots and checkpoints are taken only at row ends, so a run is
a deterministic function of its configuration and a resumed run repeats the uninterrupted one.
Each checkpoint carries the configuration and the two tables as they stood, so that a resume can
check the first and restore the second exactly, whatever happened to the files since.

The driver runs the phases of :mod:`siloflow.experiments.protocol`; what happens at each row
(measurements, tables, progress, status, snapshots, checkpoints, health and thread reports) is
the operations registered on it (:mod:`siloflow.experiments.operations`,
:mod:`siloflow.experiments.measurements`).
"""

from __future__ import annotations

import errno
import json
import time as wallclock
from pathlib import Path

import numba
import numpy as np

from ..analysis.flow import steady_rows, summarize_flow
from ..engine import Engine, NumericalError, resolve_device
from ..io.rundir import RunDirectory, RunDirectoryError, copy_snapshots, os_error_line
from ..io.snapshots import SnapshotSeries, SnapshotWriter
from .checkpoint import CheckpointError, checkpoints, latest_checkpoint, set_aside, write_checkpoint
from .config import DISCHARGE_KEYS, Config, ConfigError, changes_since, config_from_dict  # noqa: F401
from .config import before_opening as _before_opening
from .config import comparable as _comparable
from .config import differences as _differences
from .gas import reentry_positions
from .measurements import measurements, packing, surface_layer
from .operations import (STEPPING, Checkpoints, Event, HealthCheck, Measurement, Operation, Progress, Snapshots,
                         Status, Table, ThreadReport, snapshot_arrays, thread_shares)
from .protocol import make_gas, paper_protocol
from .state import PHASES, RunState

# The columns of the tables in their documented order; a measurement's other columns follow.
FLOW_COLUMNS = ("t", "W_f", "W_r", "v_s", "h_s", "h_max", "phi_bulk", "n_in_silo", "n_particles",
                "mass_in_silo", "mass_out", "E_kin", "E_rot", "E_pot", "no_outflow")
SETTLE_COLUMNS = ("t", "phase", "E_kin", "E_rot", "E_pot", "ratio")
ORDER = {"settling.csv": SETTLE_COLUMNS, "flow.csv": FLOW_COLUMNS}
ROW_COUNTERS = {"settling.csv": "settle_rows", "flow.csv": "flow_rows"}


class RunError(RuntimeError):
    """A run directory that cannot be created or resumed; the message says why in one line."""


class RunFinished(RunError):
    """``resume`` of a run that has ended: nothing to do, nothing changed."""


class _Silent:
    def start(self, run): ...
    def update(self, run, **values): ...
    def event(self, message: str): ...
    def stop(self): ...


def _run_state(where: str, record: dict) -> RunState:
    """The run's own state in a checkpoint's record (which also carries the config and tables)."""
    try:
        return RunState.from_json(record["state"])
    except (KeyError, TypeError, ValueError) as error:
        raise RunError(f"{where}: the checkpoint's run state is damaged ({error})") from None


class SiloRun:
    """One run of the protocol in a directory; make it with :meth:`create`, :meth:`resume` or
    :meth:`branch`, then call :meth:`run`. A ``reporter`` (start, update, event, stop; see
    siloflow.cli) is told about progress and events. ``device`` ("cpu", "gpu", "auto") overrides
    ``numerics.device``; a run may resume on another device than the one it started on. The run
    holds the directory's lock from its making to the end of :meth:`run` (or :meth:`close`).

    ``operations`` are registered after the standard ones (siloflow.experiments.operations); a
    measurement among them adds its columns to the tables of a new run, and a resume of that run
    needs it again (a column that no measurement gives is refused)."""

    def __init__(self, directory: RunDirectory, config: Config, engine: Engine | None, state: RunState,
                 threads: int | None, reporter=None, device: str | None = None, tables: dict | None = None,
                 operations=()):
        self.files = directory
        self.directory = directory.path
        self.config = config
        self.engine = engine
        self.state = state
        self.threads = threads
        self.device = device or config.numerics.device
        self.species = config.species_table()
        self.rng = np.random.default_rng(config.seed)
        if state.rng is not None:
            self.rng.bit_generator.state = state.rng
        self.row_steps = config.steps(config.measurements.interval)
        self.row_time = self.row_steps * config.time_step()
        self.speed = 0.0  # particle steps per second of the last row
        interval = config.measurements.interval
        self.checkpoint_rows = max(1, round(config.output.checkpoint_interval / interval))
        self.snapshot_rows = round(config.output.snapshot_interval / interval) if config.output.snapshot_interval else 0
        self.reporter = reporter or _Silent()
        self.protocol = paper_protocol()
        self.operations: list[Operation] = []
        self._threads = ThreadReport()
        for operation in (HealthCheck(), *measurements(), Table("settling.csv", STEPPING[:2]),
                          Table("flow.csv", ("discharge",)), Progress(), Status(), Snapshots(self.snapshot_rows),
                          Checkpoints(self.checkpoint_rows), self._threads, *operations):
            self.add(operation)
        self.tables = dict(tables or self.headers())  # the authoritative copy of the tables
        self._snapshots = SnapshotWriter(directory.file("snapshots"), {
            "config": config.to_toml(), "resolved": json.dumps(config.resolved())})
        self._made = False  # the directory was made for this run (removed if it fails before a checkpoint)

    # ------------------------------------------------------------------ operations
    def add(self, operation: Operation) -> Operation:
        """Register an operation (after those registered before; see siloflow.experiments.operations)."""
        if operation.name and any(op.name == operation.name for op in self.operations):
            raise ValueError(f"an operation named {operation.name!r} is registered already")
        operation.attach(self)
        operation.restore(self.state.operations.get(operation.name) if operation.name else None)
        self.operations.append(operation)
        return operation

    def _fire(self, event: Event, values: dict | None = None) -> dict:
        values = {} if values is None else values
        for operation in self.operations:
            if operation.trigger(self, event):
                operation(self, event, values)
        return values

    def headers(self) -> dict[str, str]:
        """The header line of each table of a new run: the documented columns, then the other
        columns of the registered measurements in their order."""
        out = {}
        for name, order in ORDER.items():
            given = [c for p in self.protocol.values() if p.table == name for c in p.columns]
            given += [c for m in self.operations if isinstance(m, Measurement) and m.table == name
                      for c in m.columns(self)]
            columns = [c for c in order if c in given] + [c for c in dict.fromkeys(given) if c not in order]
            out[name] = ",".join(columns) + "\n"
        return out

    def columns(self, table: str) -> list[str]:
        """The columns of ``table`` as its header names them (a run resumed from an older version
        keeps the columns it started with)."""
        return self.tables[table].split("\n", 1)[0].split(",")

    # ------------------------------------------------------------------ creating / resuming
    @classmethod
    def create(cls, config: Config, directory: str | Path, force: bool = False, threads: int | None = None,
               reporter=None, device: str | None = None, operations=()) -> SiloRun:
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
            run = cls._start(files, config, threads, reporter, device, operations)
            run._made = made
            return run
        except BaseException:
            files.undo(made)
            raise

    @classmethod
    def _start(cls, files: RunDirectory, config: Config, threads, reporter, device: str, operations) -> SiloRun:
        """Write the opening files of a new run into the locked, empty ``files``."""
        try:
            files.write_text("config.toml", config.to_toml())
            files.write_json("resolved.json", config.resolved())
            run = cls(files, config, None, RunState(), threads, reporter, device, operations=operations)
            run._write_tables()
        except OSError as error:
            raise RunError(os_error_line(error, files.path)) from None
        run.log(f"created: N = {config.particles.count}, {len(run.species.radius)} species, "
                 f"dt = {config.time_step():.4g} s, device {device}")
        return run

    @classmethod
    def resume(cls, directory: str | Path, threads: int | None = None, reporter=None, device: str | None = None,
               restart: bool = False, operations=()) -> SiloRun:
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
            return cls._resume_locked(files, where, threads, reporter, device, restart, operations)
        except BaseException:
            files.lock.release()
            raise

    @classmethod
    def _resume_locked(cls, files: RunDirectory, where: str, threads, reporter, device, restart: bool,
                       operations) -> SiloRun:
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
            run = cls._start(files, config, threads, reporter, device, operations)
            run.log(f"restarted: no checkpoint to resume from; the earlier files are in {aside.name}/")
            return run
        state = _run_state(where, record)
        _check_config(where, config, record, files)
        tables = _checked_tables(where, files, record, state)
        engine = _engine(engine_state, config, threads, device)
        run = cls(files, config, engine, state, threads, reporter, device, tables, operations)
        run._check_columns(where)
        for refused_path, reason in refused:
            run.log(f"refused {reason}; kept as {set_aside(refused_path).name}")
        for line in files.restore_tables(run.tables):
            run.log(line)
        run.log(files.trim_snapshots(run._snapshots, state.snapshots))
        run.log(f"resumed from {path.name} (phase {state.phase}, t = {engine.time:.6g} s) on the {engine.device}")
        return run

    @classmethod
    def branch(cls, bed: str | Path, config: Config, directory: str | Path, threads: int | None = None,
               reporter=None, device: str | None = None, operations=()) -> SiloRun:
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
        state = _run_state(f"bed {bed}", record)
        if not state.at_opening:
            raise RunError(f"bed {bed} is not stopped at the opening of the orifice (phase {state.phase}, "
                           f"row {state.row})")
        existing = _existing(files)
        if existing:
            raise RunError(f"{files.path} already holds a run ({existing[0]}); resume it instead")
        tables = _checked_tables(f"bed {bed}", bed_files, record, state)
        state.wall_time = 0.0  # the branch's own stepping; the bed's is in the bed's directory
        state.thread_steps = {}
        engine = _engine(engine_state, config, threads, device)
        made = _make(files)
        try:
            run = cls(files, config, engine, state, threads, reporter, device, tables, operations)
            run.tables["flow.csv"] = run.headers()["flow.csv"]  # no rows before the opening; this version's columns
            files.write_text("config.toml", config.to_toml())
            files.write_json("resolved.json", config.resolved())
            run._write_tables()
            copy_snapshots(run._snapshots, SnapshotSeries(bed_files.path), state.snapshots)  # cg knows the opening
            run.log(f"branched from the settled bed {bed} ({path.name}): R = {config.silo.orifice_radius:.4g} m, "
                     f"outlet {config.protocol.outlet_mode}")
            run._checkpoint()
        except OSError as error:
            files.undo(made)
            raise RunError(os_error_line(error, files.path)) from None
        except BaseException:
            files.undo(made)
            raise
        return run

    def close(self) -> None:
        """Give up the directory's lock (the end of :meth:`run` does it)."""
        self.files.lock.release()

    # ------------------------------------------------------------------ files
    def _write_tables(self) -> None:
        for name, text in self.tables.items():
            self.files.write_text(name, text)

    def _check_columns(self, where: str) -> None:
        given = {c for p in self.protocol.values() for c in p.columns}
        given |= {c for m in self.operations if isinstance(m, Measurement) for c in m.columns(self)}
        for name in self.tables:
            unknown = [c for c in self.columns(name) if c not in given]
            if unknown:
                raise RunError(f"{where}: {name} has the column {unknown[0]}, which no measurement of this version "
                               "gives")

    def append(self, name: str, values) -> None:
        """One row of the table ``name``: to its copy for the checkpoints and to the file."""
        line = ",".join(v if isinstance(v, str) else repr(float(v)) for v in values) + "\n"
        self.tables[name] += line
        counter = ROW_COUNTERS[name]
        setattr(self.state, counter, getattr(self.state, counter) + 1)
        self.files.append_row(name, line)

    def log(self, message: str) -> None:
        """A line of log.txt, and an event for the reporter."""
        self.files.log(message)
        self.reporter.event(message)


    def thread_report(self) -> dict:
        """How the run steps (:meth:`siloflow.experiments.operations.ThreadReport.report`)."""
        return self._threads.report(self)

    def _snapshot(self) -> None:
        """Write the next snapshot of the series (the particles and, if asked for, the contacts)."""
        e = self.engine
        particles, tables = snapshot_arrays(e, self.config.output.snapshot_contacts)
        opening = self.state.discharge_start_step
        extra = {} if opening is None else {"opening_time": opening * e.dt}
        self._snapshots.append(e.time, e.steps, self.state.phase, particles, **tables,
                               index=self.state.snapshots, **extra)
        self.state.snapshots += 1

    def _checkpoint(self) -> None:
        """Write a checkpoint: the engine, the run's state (each operation's too), config and tables."""
        self._threads.count(self)
        self.state.rng = self.rng.bit_generator.state
        kept = {op.name: op.state() for op in self.operations if op.name}
        self.state.operations = {name: data for name, data in kept.items() if data is not None}
        record = {"state": self.state.to_json(), "config": _comparable(self.config), "tables": self.tables}
        write_checkpoint(self.files.checkpoints, self.engine.state(), record, keep=self.config.output.keep_checkpoints)

    # ------------------------------------------------------------------ protocol
    def _advance(self) -> None:
        """One row of time steps; ``speed`` is its particle steps per second."""
        n = self.engine.n
        start = wallclock.perf_counter()
        self.engine.step(self.row_steps, on_outlet=self._outlet)
        elapsed = wallclock.perf_counter() - start
        self.state.wall_time += elapsed
        self.speed = n * self.row_steps / max(elapsed, 1e-12)

    def _phase(self, phase) -> tuple[str, dict]:
        """Rows of ``phase`` until one ends it; the reason and that row's values."""
        phase.begin(self)
        while True:
            self._advance()
            self._fire(Event("stepped", phase.name))
            self.state.row += 1
            values = self._fire(Event("measure", phase.name), phase.row_values(self))
            reason = phase.ending(self, values)
            self._fire(Event("end" if reason else "row", phase.name, reason), values)
            if reason:
                return reason, values

    def _outlet(self, engine: Engine, ids) -> None:
        watchers = [op for op in self.operations if type(op).outlet is not Operation.outlet]
        remove = self.config.protocol.outlet_mode == "remove"
        if remove and not watchers:
            engine.remove(ids)
            return
        leaving = np.isin(engine.ids, np.asarray(ids))
        for op in watchers:
            op.outlet(self, engine, leaving)
        if remove:
            engine.remove(ids)
            return
        radii = engine.radii
        self.state.reinserted_mass += float(engine.masses[leaving].sum())
        self.state.reinserted_count += int(leaving.sum())
        new = reentry_positions(engine.positions[~leaving], radii[~leaving], engine.velocities[~leaving],
                                radii[leaving], self.config.silo.cylinder_radius, self.surface_layer,
                                self.config.numerics.gravity, self.rng)
        engine.relocate(engine.ids[leaving], new)

    @property
    def surface_layer(self) -> float:
        """The rings' width and the layers' height of :func:`dense_surface` (m): one largest diameter."""
        return surface_layer(self.config)

    def _packing(self, pos, radii) -> tuple[float, float, float]:
        """h_s, h_max (m) and φ_bulk (:func:`siloflow.experiments.measurements.packing`)."""
        return packing(self.config, pos, radii)

    def summary(self) -> dict:
        c = self.config
        table = self.files.table("flow.csv")
        surface = c.protocol.outlet_mode == "remove"
        flow = summarize_flow(table, c.silo.cylinder_radius, self.species.density, c.measurements.steady_blocks,
                              surface=surface)
        rows = steady_rows(table, c.measurements.steady_blocks, surface) if flow["steady"] else None
        for m in self.operations:  # the measurements whose columns the table has
            if isinstance(m, Measurement) and m.table == "flow.csv" and set(m.columns(self)) <= set(table):
                flow.update(m.summarize(self, table, rows))
        flow_rate = next(op for op in self.operations if op.name == "flow_rate")
        return {"flow": flow, "settling": self.state.settling, "clogged": self.state.clogged,
                "discharged_mass": flow_rate.mass_out,
                "particles_left": self.engine.n, "simulated_time": self.engine.time, "steps": self.engine.steps,
                "wall_time": self.state.wall_time, "threads": self.thread_report(),
                "t_d": c.resolved()["t_d"], "orifice_radius": c.silo.orifice_radius,
                "cylinder_radius": c.silo.cylinder_radius, "outlet_mode": c.protocol.outlet_mode}

    @property
    def at_opening(self) -> bool:
        """Settled and stopped just before the orifice opens (see ``run(until="discharge")``)."""
        return self.state.at_opening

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
            self.log(f"stopped: {error}")
            Status.write(self, error=str(error))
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
                self.files.undo(True)
            raise RunError(f"{where}; the run stopped before its first checkpoint") from None
        except MemoryError:
            if checkpoints(self.files.checkpoints):
                raise  # the last checkpoint is intact
            self.files.undo(self._made)  # nothing worth keeping yet: as if the run had not started
            done = "made for it, was removed" if self._made else "holds none of its files any more"
            raise RunError(f"out of memory before the first checkpoint of the run; {self.directory}, {done}") from None
        finally:
            self.reporter.stop()
            self.files.lock.release()

    def _run(self, until: str | None) -> dict | None:
        if self.engine is None:
            make_gas(self)
            self._fire(Event("begin", "gas"))
            self._fire(Event("end", "gas", "made"))
            self._fire(Event("next", "gas"))
        else:
            self._fire(Event("begin", self.state.phase))
        while self.state.phase != "done":
            if until == self.state.phase and self.at_opening:
                Status.write(self)
                self.log("stopped at the opening of the orifice (a settled bed)")
                return None
            phase = self.protocol[self.state.phase]
            phase.end(self, *self._phase(phase))
            self.state.phase = PHASES[PHASES.index(self.state.phase) + 1]
            self.state.row = 0
            self._fire(Event("next", phase.name))
        summary = self.summary()
        self.files.write_json("summary.json", summary)
        Status.write(self)
        flow = summary["flow"]
        if flow.get("steady"):
            self.log("done: " + ", ".join(f"{k} = {flow[k]['mean']:.4g} ± {flow[k]['uncertainty']:.2g} kg/s"
                                          for k in ("W_f", "W_r") if k in flow))
        else:
            self.log("done: no steady flow window found")
        if summary["threads"]["device"] == "cpu":
            shares = thread_shares(summary["threads"]["steps_by_threads"])
            self.log("stepped on " + ", ".join(f"{k} thread{'s' if k != '1' else ''} for {share:.0f} %"
                                               for k, share in shares) + " of the steps")
        return summary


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
    try:
        return files.existing()
    except RunDirectoryError as error:
        raise RunError(f"--out {error}") from None


def _make(files: RunDirectory) -> bool:
    """Create and lock the directory; True when it was made here (so a failure can remove it)."""
    try:
        return files.create()
    except RunDirectoryError as error:
        raise RunError(str(error)) from None


def _lock(files: RunDirectory) -> None:
    try:
        files.acquire()
    except RunDirectoryError as error:
        raise RunError(str(error)) from None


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
    changed = changes_since(record["config"], config)
    if changed:
        raise RunError(f"{where}: config.toml was changed since the checkpoint ({changed}); {advice}")


def _checked_tables(where: str, files: RunDirectory, record: dict, state: RunState) -> dict:
    """The tables as the checkpoint recorded them; for a checkpoint written before tables were
    recorded, the files cut to its rows (refused when a file has fewer)."""
    if "tables" in record:
        return dict(record["tables"])
    try:
        return files.tables_cut_to({name: getattr(state, counter) for name, counter in ROW_COUNTERS.items()})
    except RunDirectoryError as error:
        raise RunError(f"{where}: {error}") from None


def run_directory_info(directory: str | Path) -> dict:
    """What a run directory holds (:meth:`siloflow.io.RunDirectory.info`), its config validated."""
    files = RunDirectory(directory)
    try:
        info = files.info()
        info["config"] = config_from_dict(info["config"], str(files.file("config.toml")))
    except (RunDirectoryError, ConfigError) as error:
        raise RunError(str(error)) from None
    return info
