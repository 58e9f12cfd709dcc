"""Operations: what the driver does between batches of time steps, each chosen by a trigger.

A protocol is a sequence of phases, each a loop of rows (one row: the measurement interval of
Engine steps). After each row the driver fires events, in this order:

    stepped   the row's steps are done (health checks)
    measure   measurements put their values for the row into one dict
    row       the phase goes on (tables, progress, status, periodic snapshots and checkpoints)
    end       the row ended the phase, with a reason (tables, ..., the phase's last snapshot)

and ``begin`` when a process starts stepping, ``next`` once a phase is over and the run stands
at the start of the following one (the event names the phase that ended; a checkpoint). Every operation registered on the driver is offered every
event; its :class:`Trigger` says whether it acts, in the order the operations were registered.
Operations run only between engine calls, never inside a time step.

An operation that keeps state across rows (a running sum) gives it in :meth:`Operation.state`
and takes it back in :meth:`Operation.restore`; the checkpoint stores it under the operation's
``name`` (see :class:`~siloflow.experiments.state.RunState`), so a resumed run repeats the
uninterrupted one.
"""

from __future__ import annotations

from dataclasses import dataclass

from .._threading import threading_info

STEPPING = ("settle_monodisperse", "settle_polydisperse", "discharge")


@dataclass(frozen=True)
class Event:
    """``kind`` (above) in ``phase`` ("gas" for the making of the granular gas); ``reason`` says
    why an ``end`` ended the phase ("settled", "max_time", "clogged", "empty", "duration", "made")."""

    kind: str
    phase: str
    reason: str | None = None


class Trigger:
    """Whether an operation acts on an event; ``a | b`` acts when either does."""

    def __call__(self, run, event: Event) -> bool:
        raise NotImplementedError

    def __or__(self, other: Trigger) -> Trigger:
        return AnyOf(self, other)


class AnyOf(Trigger):
    def __init__(self, *triggers: Trigger):
        self.triggers = triggers

    def __call__(self, run, event: Event) -> bool:
        return any(t(run, event) for t in self.triggers)


class On(Trigger):
    """Events of these ``kinds`` in these ``phases`` (None: any), ending for these ``reasons`` (None: any)."""

    def __init__(self, *kinds: str, phases: tuple[str, ...] | None = None, reasons: tuple[str, ...] | None = None):
        self.kinds, self.phases, self.reasons = kinds, phases, reasons

    def __call__(self, run, event: Event) -> bool:
        return (event.kind in self.kinds and (self.phases is None or event.phase in self.phases)
                and (self.reasons is None or event.reason in self.reasons))


class Periodic(Trigger):
    """Every ``rows`` rows of a phase in ``phases`` (``rows`` 0: never), on ``row`` events and on
    ``end`` events whose reason is in ``ends`` (the last row of a phase that ran its course)."""

    def __init__(self, rows: int, phases: tuple[str, ...] = STEPPING, ends: tuple[str, ...] = ()):
        self.rows, self.phases, self.ends = rows, phases, ends

    def __call__(self, run, event: Event) -> bool:
        if not self.rows or event.phase not in self.phases:
            return False
        if event.kind != "row" and not (event.kind == "end" and event.reason in self.ends):
            return False
        return run.state.row % self.rows == 0


class Operation:
    """Something done at the events its ``trigger`` chooses. ``name`` keys its state in the
    checkpoint (leave it empty for an operation without state)."""

    name = ""
    trigger: Trigger = On()

    def attach(self, run) -> None:
        """Called once the run has its config and state (before :meth:`restore`)."""

    def __call__(self, run, event: Event, values: dict) -> None:
        """Act on ``event``; ``values`` are the row's measured values (empty outside rows)."""

    def outlet(self, run, engine, leaving) -> None:
        """Particles (the boolean mask ``leaving`` over the engine's particles) pass the outlet;
        called before they are removed or put back, only when some leave."""

    def state(self) -> dict | None:
        return None

    def restore(self, data: dict | None) -> None:
        """Take back what :meth:`state` gave (None: a run that had no state for this operation)."""


class Measurement(Operation):
    """Columns of a table, measured at each row of the phases of ``trigger``. :meth:`measure`
    returns {column: value} and may read the values measured before it in the row; a flow
    measurement may add to the summary's ``flow`` in :meth:`summarize`. A run writes the columns
    its table's header names, so a run resumed from an older version keeps its columns."""

    table = "flow.csv"
    trigger: Trigger = On("measure", phases=("discharge",))

    def columns(self, run) -> tuple[str, ...]:
        return ()

    def measure(self, run, row: dict) -> dict:
        raise NotImplementedError

    def summarize(self, run, table: dict, rows: tuple[int, int] | None) -> dict:
        """Entries of ``summary["flow"]`` from the flow table; ``rows`` [i0, i1) the steady window."""
        return {}

    def __call__(self, run, event: Event, values: dict) -> None:
        values.update(self.measure(run, values))


class Table(Operation):
    """Appends one row to the table ``name`` (its header names the columns) at each row of ``phases``."""

    def __init__(self, name: str, phases: tuple[str, ...]):
        self.table = name
        self.trigger = On("row", "end", phases=phases)

    def __call__(self, run, event: Event, values: dict) -> None:
        run.append(self.table, [values[k] for k in run.columns(self.table)])


class HealthCheck(Operation):
    """The engine's checks of its state (NumericalError on a blow-up) after every row's steps."""

    trigger = On("stepped")

    def __call__(self, run, event, values):
        run.engine.check_health()


class Progress(Operation):
    """Tells the reporter about each row (``reporter.update(run, phase=..., time=..., ...)``)."""

    trigger = On("row", "end", phases=STEPPING)

    def __call__(self, run, event, values):
        run.reporter.update(run, **run.protocol[event.phase].progress(run, values))


class Status(Operation):
    """Rewrites status.json at each row: phase, time, steps, particles, threads and the phase's values."""

    trigger = On("row", "end", phases=STEPPING)

    def __call__(self, run, event, values):
        self.write(run, **run.protocol[event.phase].status(values))

    @staticmethod
    def write(run, **values) -> None:
        e = run.engine
        run.files.write_json("status.json", {"phase": run.state.phase, "time": e.time, "steps": e.steps,
                                             "particles": e.n, "threads": run.thread_report(), **values})


class Snapshots(Operation):
    """A snapshot every ``rows`` rows of the discharge (but not of a silo that ran empty), at the
    end of the gas and of each settling phase, and when a discharge clogs."""

    def __init__(self, rows: int):
        self.trigger = (Periodic(rows, ("discharge",), ends=("duration",))
                        | On("end", phases=("gas", "settle_monodisperse", "settle_polydisperse"))
                        | On("end", phases=("discharge",), reasons=("clogged",)))

    def __call__(self, run, event, values):
        run._snapshot()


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


class Checkpoints(Operation):
    """A checkpoint every ``rows`` rows of a phase that goes on, and at the start of each phase."""

    def __init__(self, rows: int):
        self.trigger = Periodic(rows) | On("next")

    def __call__(self, run, event, values):
        run._checkpoint()


class ThreadReport(Operation):
    """The steps run on each CPU thread count over the whole run (the processes before this one,
    from the checkpoint, and this engine's); logs the threading when a process starts stepping."""

    trigger = On("begin")

    def attach(self, run) -> None:
        self.before = dict(run.state.thread_steps)

    def count(self, run) -> dict:
        steps = dict(self.before)
        for count, n in run.engine.thread_steps.items():
            steps[str(count)] = steps.get(str(count), 0) + n
        run.state.thread_steps = steps
        return steps

    def report(self, run) -> dict:
        """The device; on the CPU the threading layer, its wait policy, the cores, the thread count
        asked for (None: chosen while running), the count in use and the steps run on each count."""
        steps = self.count(run)
        e = run.engine
        if e.device != "cpu":
            return {"device": e.device}
        info = threading_info()
        return {"device": "cpu", "layer": info["layer"], "wait_policy": info["wait_policy"], "cores": info["cores"],
                "threads_asked": e.threads, "threads_now": e.threads_used, "steps_by_threads": dict(steps)}

    def __call__(self, run, event, values):
        t = self.report(run)
        if t["device"] == "cpu":
            how = (f"{t['threads_asked']} (asked for)" if t["threads_asked"] else
                   f"chosen while running by timing the steps (1 to {t['cores']})")
            run.log(f"CPU threads: {how}; {t['layer']} threading layer, wait policy {t['wait_policy']}")


def thread_shares(steps_by_threads: dict) -> list[tuple[str, float]]:
    """(thread count, % of the steps) from a run's ``steps_by_threads``, the largest share first."""
    total = max(sum(steps_by_threads.values()), 1)
    return [(k, 100 * v / total) for k, v in sorted(steps_by_threads.items(), key=lambda kv: -kv[1])]
