"""The paper's protocol as phases (docs/experiment.md): granular gas, two settling phases with the
size reduction between them, discharge. Each phase is a loop of rows; what is measured and
written at each row is the driver's operations (siloflow.experiments.operations), not the phase's.
A phase says what opens it (:meth:`Phase.begin`), the values a row starts with, when a row ends
it (:meth:`Phase.ending`, a reason or None) and what closes it (:meth:`Phase.end`).
"""

from __future__ import annotations

import math

import numpy as np

from ..engine import Engine
from .gas import granular_gas
from .measurements import packing

# The packing criterion waits for E_kin/E_pot below this: a bed above it is still falling or bouncing.
SETTLE_PACKING_MAX_RATIO = 1e-3


class Phase:
    name = ""
    table = ""  # the table of its rows
    columns: tuple[str, ...] = ()  # the columns of it that the phase gives (the row's time)

    def begin(self, run) -> None: ...

    def row_values(self, run) -> dict:
        return {}

    def ending(self, run, values: dict) -> str | None:
        raise NotImplementedError

    def end(self, run, reason: str, values: dict) -> None: ...

    def progress(self, run, values: dict) -> dict:
        return {"phase": self.name}

    def status(self, values: dict) -> dict:
        return {}


def make_gas(run) -> None:
    """The granular gas of one species (the largest) in the cylinder, and the engine around it."""
    c = run.config
    positions, velocities = granular_gas(c.particles.count, c.gas_radius, c.silo.cylinder_radius,
                                         c.protocol.gas_solid_fraction, c.protocol.gas_speed, run.rng,
                                         floor=c.silo.silo().hopper_height)
    species = np.full(c.particles.count, run.species.index_of([c.gas_radius])[0])
    run.engine = Engine(positions, species=species, species_table=run.species, material=c.material.material(),
                        walls=c.silo.silo(), velocities=velocities, dt=c.time_step(), skin=c.numerics.skin,
                        gravity=(0.0, 0.0, -c.numerics.gravity), threads=run.threads, force_dt=c.numerics.force_dt,
                        device=run.device)
    run.log(f"granular gas: {c.particles.count} particles of r = {c.gas_radius:.4g} m up to "
            f"z = {positions[:, 2].max():.3g} m")


class Settle(Phase):
    """Rows until E_kin/E_pot < ``protocol.settle_threshold`` (or the packing holds, see
    :meth:`packing_held`), at most ``protocol.settle_max_time``; ``reduce`` draws every particle's
    species uniformly from the table at the end (the size reduction)."""

    table, columns = "settling.csv", ("t", "phase")

    def __init__(self, name: str, reduce: bool = False):
        self.name, self.reduce = name, reduce

    def row_values(self, run):
        return {"t": run.engine.time, "phase": self.name}

    def ending(self, run, values):
        c = run.config.protocol
        ratio = values["ratio"]
        t = run.state.row * run.row_time
        by_energy = ratio < c.settle_threshold
        by_packing = c.settle_criterion == "packing" and self.packing_held(run, ratio)
        if not (by_energy or by_packing or run.state.row >= math.ceil(c.settle_max_time / run.row_time)):
            return None
        settled = by_energy or by_packing
        record = {"settled": settled, "duration": t, "ratio": ratio,
                  "criterion": "energy" if by_energy else "packing" if by_packing else None}
        if c.settle_criterion == "packing":
            h_s, phi = run.state.packing[-1]
            record.update(h_s=h_s, phi_bulk=phi)
            run.state.packing = []
        run.state.settling[self.name] = record
        return "settled" if settled else "max_time"

    def packing_held(self, run, ratio: float) -> bool:
        """Whether the bed's free-surface height h_s and bulk solid fraction φ_bulk have each moved by
        less than their tolerance over the last ``protocol.settle_window``, in a bed no longer
        falling (E_kin/E_pot < :data:`SETTLE_PACKING_MAX_RATIO`). The history lives in the run's state,
        so a resumed run decides as the uninterrupted one."""
        c = run.config.protocol
        history = run.state.packing
        e = run.engine
        h_s, _, phi = packing(run.config, e.positions, e.radii)
        history.append([h_s, phi])
        rows = round(c.settle_window / run.row_time) + 1
        del history[:-rows]
        if len(history) < rows or not ratio < SETTLE_PACKING_MAX_RATIO:
            return False
        heights, fractions = np.array(history).T
        return bool(np.ptp(heights) < c.settle_height_tolerance and np.ptp(fractions) < c.settle_fraction_tolerance)

    def end(self, run, reason, values):
        c = run.config.protocol
        record, ratio = run.state.settling[self.name], values["ratio"]
        if reason == "max_time":
            run.log(f"{self.name}: E_kin/E_pot = {ratio:.3g} still above {c.settle_threshold:g} after "
                    f"protocol.settle_max_time = {c.settle_max_time:g} s; going on")
        elif record["criterion"] == "energy":
            run.log(f"{self.name}: settled in {record['duration']:.4g} s (E_kin/E_pot = {ratio:.3g})")
        else:
            run.log(f"{self.name}: settled in {record['duration']:.4g} s by its packing (h_s = {record['h_s']:.5g} m "
                    f"and φ_bulk = {record['phi_bulk']:.4f} held for {c.settle_window:g} s; E_kin/E_pot = {ratio:.3g})")
        if self.reduce:  # every particle independently gets a species drawn uniformly from the table
            species = run.rng.integers(0, run.species.count, run.engine.n)
            run.engine.set_species(run.engine.ids, species.astype(np.int32))
            counts = np.bincount(species, minlength=run.species.count)
            run.log(f"size reduction: species counts {counts.tolist()}")

    def progress(self, run, values):
        return dict(phase=self.name, time=run.state.row * run.row_time, ratio=values["ratio"],
                    threshold=run.config.protocol.settle_threshold, psps=run.speed, n_in_silo=run.engine.n)

    def status(self, values):
        return {"ratio": values["ratio"]}


class Discharge(Phase):
    """Opens the orifice and runs ``protocol.discharge_duration``; stops early when no mass has left
    for ``protocol.clog_time`` t_d (clogged) or, in remove mode, when the silo is empty."""

    name = "discharge"
    table, columns = "flow.csv", ("t",)

    def begin(self, run):
        if run.state.discharge_start_step is None:
            run.engine.open_orifice()
            run.state.discharge_start_step = run.engine.steps
            run.log(f"orifice opened (R = {run.config.silo.orifice_radius:.4g} m)")

    def rows(self, run) -> int:
        return max(1, round(run.config.protocol.discharge_duration / run.row_time))

    def row_values(self, run):
        e = run.engine
        return {"t": (e.steps - run.state.discharge_start_step) * e.dt}

    def ending(self, run, values):
        c = run.config
        clog_time = c.protocol.clog_time * c.resolved()["t_d"]
        empty = values["n_in_silo"] == 0 and c.protocol.outlet_mode == "remove"
        if values["no_outflow"] >= clog_time and not empty:
            run.state.clogged = {"last_outflow": values["last_outflow"], "detected": values["t"],
                                 "clog_time": clog_time}
            return "clogged"
        if empty:
            return "empty"
        return "duration" if run.state.row >= self.rows(run) else None

    def end(self, run, reason, values):
        if reason == "clogged":
            clogged, c = run.state.clogged, run.config.protocol
            run.log(f"clogged: no outflow since t = {clogged['last_outflow']:.4g} s (protocol.clog_time = "
                    f"{c.clog_time:g} t_d = {clogged['clog_time']:.3g} s); discharge stopped")
        elif reason == "empty":
            run.log(f"silo empty at t = {values['t']:.4g} s")

    def progress(self, run, values):
        return dict(phase=self.name, time=values["t"], duration=self.rows(run) * run.row_time, psps=run.speed,
                    n_in_silo=values["n_in_silo"], W_f=values["W_f"])

    def status(self, values):
        return {"t_discharge": values["t"], "n_in_silo": values["n_in_silo"], "W_f": values["W_f"]}


def paper_protocol() -> dict[str, Phase]:
    """The phases by name, in order (``PHASES`` less "done")."""
    phases = [Settle("settle_monodisperse", reduce=True), Settle("settle_polydisperse"), Discharge()]
    return {p.name: p for p in phases}
