"""The silo experiment: the paper's protocol (SPEC §5) with its measurements (SPEC §6).

A run lives in one directory:

    config.toml      the full input configuration (every key explicit)
    resolved.json    derived values: species radii, masses, contact tables, Δt, ...
    settling.csv     energies while the bed settles (one row per measurement interval)
    flow.csv         the discharge, one row per measurement interval (docs/output.md)
    snapshots.h5     particles and contacts (siloflow.io.snapshots)
    checkpoints/     the newest checkpoints (siloflow.experiments.checkpoint)
    status.json      phase, simulated time and speed, rewritten every row
    summary.json     steady-state flow rates, written at the end
    log.txt          one line per event

Everything happens on a grid of rows (the measurement interval, whole time steps): settling is
tested, flow rates are binned, snapshots and checkpoints are taken only at row ends, so a run is
a deterministic function of its configuration and a resumed run repeats the uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time as wallclock
from pathlib import Path

import numpy as np

from ..analysis.flow import fit_slope, read_table, summarize_flow
from ..analysis.surface import free_surface, slab_solid_fraction
from .._threading import threading_info
from ..engine import Engine, resolve_device
from ..io.snapshots import SnapshotWriter, check_file, list_snapshots
from .checkpoint import checkpoints, latest_checkpoint, write_checkpoint
from .config import Config, ConfigError, load_config
from .gas import drop_on_pile, granular_gas

PHASES = ("settle_monodisperse", "settle_polydisperse", "discharge", "done")
FLOW_COLUMNS = ("t", "W_f", "W_r", "v_s", "h_s", "h_max", "phi_bulk", "n_in_silo", "n_particles",
                "mass_in_silo", "mass_out", "E_kin", "E_rot", "E_pot")
SETTLE_COLUMNS = ("t", "phase", "E_kin", "E_rot", "E_pot", "ratio")
RUN_FILES = ("config.toml", "resolved.json", "settling.csv", "flow.csv", "snapshots.h5", "status.json",
             "summary.json", "log.txt")


class RunError(RuntimeError):
    """A run directory that cannot be created or resumed; the message says why in one line."""


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _keep_rows(path: Path, rows: int) -> None:
    """Cut a CSV file back to its header and first ``rows`` rows (rewritten atomically)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)[: rows + 1]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(lines))
    os.replace(tmp, path)


class _Silent:
    def start(self, run): ...
    def update(self, run, **values): ...
    def event(self, message: str): ...
    def stop(self): ...


class SiloRun:
    """One run of the protocol in a directory; make it with :meth:`create` or :meth:`resume`,
    then call :meth:`run`. A ``reporter`` (start, update, event, stop; see siloflow.cli) is told
    about progress and events. ``device`` ("cpu", "gpu", "auto") overrides ``numerics.device``;
    a run may resume on another device than the one it started on."""

    def __init__(self, directory: Path, config: Config, engine: Engine | None, state: dict,
                 threads: int | None, reporter=None, device: str | None = None):
        self.directory = directory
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
        self._snapshots: SnapshotWriter | None = None
        self._thread_steps_before = dict(state.get("thread_steps", {}))

    # ------------------------------------------------------------------ creating / resuming
    @classmethod
    def create(cls, config: Config, directory: str | Path, force: bool = False,
               threads: int | None = None, reporter=None, device: str | None = None) -> SiloRun:
        """A new run in ``directory`` (refused if it holds a run, unless ``force``, which
        replaces only the files a run writes)."""
        directory = Path(directory)
        _check_device(device or config.numerics.device)
        if directory.exists() and not directory.is_dir():
            raise RunError(f"--out {directory} exists and is not a directory")
        existing = [name for name in (*RUN_FILES, "checkpoints") if (directory / name).exists()]
        if existing and not force:
            raise RunError(f"--out {directory} already holds a run ({existing[0]}); pass --force to overwrite "
                           "it or --resume to continue it")
        directory.mkdir(parents=True, exist_ok=True)
        for name in existing:
            path = directory / name
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
        (directory / "config.toml").write_text(config.to_toml())
        _write_json(directory / "resolved.json", config.resolved())
        run = cls(directory, config, None, {"phase": PHASES[0], "row": 0, "flow_rows": 0, "settle_rows": 0,
                                            "snapshots": 0, "reinserted_mass": 0.0, "reinserted_count": 0,
                                            "mass_out": 0.0, "surface": [], "settling": {}, "wall_time": 0.0,
                                            "discharge_start_step": None}, threads, reporter, device)
        run._write_headers()
        run._log(f"created: N = {config.particles.count}, {len(run.species.radius)} species, "
                 f"dt = {config.time_step():.4g} s, device {_check_device(run.device)}")
        return run

    @classmethod
    def resume(cls, directory: str | Path, threads: int | None = None, reporter=None,
               device: str | None = None) -> SiloRun:
        """Continue the run in ``directory`` from its newest usable checkpoint."""
        directory = Path(directory)
        if not (directory / "config.toml").exists():
            raise RunError(f"--resume {directory}: no run there (config.toml is missing)")
        try:
            config = load_config(directory / "config.toml")
        except ConfigError as error:
            raise RunError(f"--resume {directory}: {error}") from None
        if not checkpoints(directory / "checkpoints"):
            run = cls.create(config, directory, force=True, threads=threads, reporter=reporter,
                             device=device)  # died before its first checkpoint
            run._log("resumed before the first checkpoint: started again")
            return run
        path, engine_state, state, refused = latest_checkpoint(directory / "checkpoints")
        engine = Engine.from_state(engine_state, species_table=config.species_table(),
                                   material=config.material.material(), walls=config.silo.silo(),
                                   gravity=(0.0, 0.0, -config.numerics.gravity), threads=threads,
                                   skin=config.numerics.skin, device=_check_device(device or config.numerics.device))
        run = cls(directory, config, engine, state, threads, reporter, device)
        for line in refused:
            run._log(f"refused {line}")
        _keep_rows(directory / "flow.csv", state["flow_rows"])
        _keep_rows(directory / "settling.csv", state["settle_rows"])
        snapshots = directory / "snapshots.h5"
        if snapshots.exists():
            try:
                check_file(snapshots)
                run._snapshots = SnapshotWriter(snapshots)
                run._snapshots.keep_first(state["snapshots"])
            except ValueError as error:
                damaged = snapshots.with_name(f"snapshots.damaged-{int(wallclock.time())}.h5")
                snapshots.rename(damaged)
                run._log(f"{error}: kept as {damaged.name}; later snapshots go to a new file")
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
        bed, directory = Path(bed), Path(directory)
        try:
            bed_config = load_config(bed / "config.toml")
        except ConfigError as error:
            raise RunError(f"bed {bed}: {error}") from None
        mismatch = _first_difference(_before_opening(bed_config), _before_opening(config))
        if mismatch:
            raise RunError(f"bed {bed} was settled with {mismatch[0]} = {mismatch[1]!r}, the run asks for "
                           f"{mismatch[2]!r}")
        if not checkpoints(bed / "checkpoints"):
            raise RunError(f"bed {bed} has no checkpoint: it has not settled yet")
        path, engine_state, state, _ = latest_checkpoint(bed / "checkpoints")
        if not _at_opening(state):
            raise RunError(f"bed {bed} is not stopped at the opening of the orifice (phase {state['phase']}, "
                           f"row {state['row']})")
        existing = [name for name in (*RUN_FILES, "checkpoints") if (directory / name).exists()]
        if existing:
            raise RunError(f"{directory} already holds a run ({existing[0]}); resume it instead")
        directory.mkdir(parents=True, exist_ok=True)
        engine = Engine.from_state(engine_state, species_table=config.species_table(),
                                   material=config.material.material(), walls=config.silo.silo(),
                                   gravity=(0.0, 0.0, -config.numerics.gravity), threads=threads,
                                   skin=config.numerics.skin, device=_check_device(device or config.numerics.device))
        state["wall_time"] = 0.0  # the branch's own stepping; the bed's is in the bed's directory
        state["thread_steps"] = {}
        run = cls(directory, config, engine, state, threads, reporter, device)
        (directory / "config.toml").write_text(config.to_toml())
        _write_json(directory / "resolved.json", config.resolved())
        run._write_headers()
        shutil.copyfile(bed / "settling.csv", directory / "settling.csv")
        if (bed / "snapshots.h5").exists():  # the bed's phases, so the opening time is known to cg
            shutil.copyfile(bed / "snapshots.h5", directory / "snapshots.h5")
            run._snapshots = SnapshotWriter(directory / "snapshots.h5")
            run._snapshots.keep_first(state["snapshots"])
        run._log(f"branched from the settled bed {bed} ({path.name}): R = {config.silo.orifice_radius:.4g} m, "
                 f"outlet {config.protocol.outlet_mode}")
        run._log_threads()
        run._checkpoint()
        return run

    # ------------------------------------------------------------------ files
    def _write_headers(self):
        (self.directory / "flow.csv").write_text(",".join(FLOW_COLUMNS) + "\n")
        (self.directory / "settling.csv").write_text(",".join(SETTLE_COLUMNS) + "\n")

    def _append(self, name: str, values) -> None:
        with open(self.directory / name, "a") as f:
            f.write(",".join(v if isinstance(v, str) else repr(float(v)) for v in values) + "\n")

    def _log(self, message: str) -> None:
        stamp = wallclock.strftime("%Y-%m-%d %H:%M:%S")
        with open(self.directory / "log.txt", "a") as f:
            f.write(f"{stamp} {message}\n")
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
        if self._snapshots is None:
            self._snapshots = SnapshotWriter(self.directory / "snapshots.h5", {
                "config": self.config.to_toml(), "resolved": json.dumps(self.config.resolved())})
        self._snapshots.append(e.time, e.steps, self.state["phase"], particles, **tables)
        self.state["snapshots"] += 1

    def _checkpoint(self) -> None:
        self._count_thread_steps()
        self.state["rng"] = self.rng.bit_generator.state
        write_checkpoint(self.directory / "checkpoints", self.engine.state(), self.state,
                         keep=self.config.output.keep_checkpoints)

    def _status(self, **values) -> None:
        _write_json(self.directory / "status.json", {"phase": self.state["phase"], "time": self.engine.time,
                                                      "steps": self.engine.steps, "particles": self.engine.n,
                                                      "threads": self.thread_report(), **values})

    # ------------------------------------------------------------------ protocol
    def _gas(self) -> None:
        c = self.config
        positions, velocities = granular_gas(c.particles.count, c.gas_radius, c.silo.cylinder_radius,
                                             c.protocol.gas_solid_fraction, c.protocol.gas_speed, self.rng)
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
            self.state["settle_rows"] += 1
            self.reporter.update(self, phase=phase, time=t, ratio=ratio, threshold=c.settle_threshold,
                                 psps=n * self.row_steps / max(elapsed, 1e-12), n_in_silo=self.engine.n)
            self._status(ratio=ratio)
            settled = ratio < c.settle_threshold
            if settled or self.state["row"] >= max_rows:
                self.state["settling"][phase] = {"settled": bool(settled), "duration": t, "ratio": ratio}
                if not settled:
                    self._log(f"{phase}: E_kin/E_pot = {ratio:.3g} still above {c.settle_threshold:g} after "
                              f"protocol.settle_max_time = {c.settle_max_time:g} s; going on")
                else:
                    self._log(f"{phase}: settled in {t:.4g} s (E_kin/E_pot = {ratio:.3g})")
                return
            if self.state["row"] % self.checkpoint_rows == 0:
                self._checkpoint()

    def _reduce_sizes(self) -> None:
        """Every particle independently gets a species drawn uniformly from the table (SPEC §5.3)."""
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
        positions = engine.positions
        # in flight: faster than a free fall over one largest diameter (the pile's surface is slower)
        speed = np.linalg.norm(engine.velocities[~leaving], axis=1)
        falling = speed > math.sqrt(4 * self.config.numerics.gravity * self.config.gas_radius)
        new = drop_on_pile(positions[~leaving], radii[~leaving], radii[leaving], self.config.silo.cylinder_radius,
                           self.rng, falling=falling)
        engine.relocate(engine.ids[leaving], new)

    def _measure(self) -> dict:
        """One row of flow.csv (SPEC §6)."""
        e, c = self.engine, self.config
        pos, radii, masses = e.positions, e.radii, e.masses
        above = pos[:, 2] >= 0
        mass_in = float(masses[above].sum())
        mass_out = e.removed_mass + self.state["reinserted_mass"] + float(masses[~above].sum())
        h_s, h_max = free_surface(pos, radii, c.silo.cylinder_radius, 2 * c.gas_radius)
        m = c.measurements
        z_high = h_s - m.bulk_slab_offset
        z_low = max(0.0, z_high - m.bulk_slab_thickness)
        phi = slab_solid_fraction(pos, radii, c.silo.cylinder_radius, z_low, z_high) if z_high > z_low else 0.0
        t = (e.steps - self.state["discharge_start_step"]) * e.dt
        surface = self.state["surface"] = (self.state["surface"] + [[t, h_s]])[-m.surface_window:]
        v_s = -fit_slope(*np.array(surface).T) if len(surface) >= 2 else 0.0
        previous = self.state["mass_out"]
        self.state["mass_out"] = mass_out
        kinetic, rotational, potential = self._energies()
        return dict(t=t, W_f=(mass_out - previous) / self.row_time,
                    W_r=v_s * math.pi * c.silo.cylinder_radius**2 * self.species.density * phi, v_s=v_s, h_s=h_s,
                    h_max=h_max, phi_bulk=phi, n_in_silo=int(above.sum()), n_particles=e.n, mass_in_silo=mass_in,
                    mass_out=mass_out, E_kin=kinetic, E_rot=rotational, E_pot=potential)

    def _discharge(self) -> None:
        c = self.config
        if self.state["discharge_start_step"] is None:
            self.engine.open_orifice()
            self.state["discharge_start_step"] = self.engine.steps
            self._log(f"orifice opened (R = {c.silo.orifice_radius:.4g} m)")
        rows = max(1, round(c.protocol.discharge_duration / self.row_time))
        while self.state["row"] < rows:
            n = self.engine.n
            elapsed = self._advance()
            self.state["row"] += 1
            row = self._measure()
            self._append("flow.csv", [row[k] for k in FLOW_COLUMNS])
            self.state["flow_rows"] += 1
            self.reporter.update(self, phase="discharge", time=row["t"], duration=rows * self.row_time,
                                 psps=n * self.row_steps / max(elapsed, 1e-12), n_in_silo=row["n_in_silo"],
                                 W_f=row["W_f"])
            self._status(t_discharge=row["t"], n_in_silo=row["n_in_silo"], W_f=row["W_f"])
            empty = row["n_in_silo"] == 0 and c.protocol.outlet_mode == "remove"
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
        flow = summarize_flow(read_table(self.directory / "flow.csv"), c.silo.cylinder_radius, self.species.density,
                              c.measurements.steady_blocks, surface=c.protocol.outlet_mode == "remove")
        return {"flow": flow, "settling": self.state["settling"],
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
        self.reporter.start(self)
        try:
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
            _write_json(self.directory / "summary.json", summary)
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
        finally:
            self.reporter.stop()


DISCHARGE_KEYS = {"silo": ("orifice_radius",), "protocol": ("discharge_duration", "outlet_mode"),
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


def _first_difference(a: dict, b: dict, prefix: str = ""):
    """(dotted key, a's value, b's value) of the first difference between nested dicts, or None."""
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            found = _first_difference(x, y, f"{prefix}{key}.")
            if found:
                return found
        elif x != y:
            return f"{prefix}{key}", x, y
    return None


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
    """What a run directory holds: config, phase, progress, summary, snapshots, checkpoints."""
    directory = Path(directory)
    if not (directory / "config.toml").exists():
        raise RunError(f"{directory}: not a siloflow run directory (config.toml is missing)")
    info: dict = {"directory": str(directory)}
    for name in ("status", "summary", "resolved"):
        path = directory / f"{name}.json"
        if path.exists():
            info[name] = json.loads(path.read_text())
    info["config"] = load_config(directory / "config.toml")
    snapshots = directory / "snapshots.h5"
    if snapshots.exists():
        try:
            info["snapshots"] = list_snapshots(snapshots)
        except ValueError as error:
            info["snapshots_error"] = str(error)
    info["checkpoints"] = [p.name for p in checkpoints(directory / "checkpoints")]
    flow = directory / "flow.csv"
    info["flow_rows"] = max(0, len(flow.read_text().splitlines()) - 1) if flow.exists() else 0
    return info
