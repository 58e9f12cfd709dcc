"""The run's own state: what a checkpoint stores besides the engine, the config and the tables.

:class:`RunState` is the typed record of where the protocol stands; each operation's own state
(a measurement's running sums, say) is in ``operations`` under the operation's name, so that an
operation added to the driver needs no field here. The checkpoint's record is
``{"state": RunState.to_json(), "config": ..., "tables": ...}``; records of older checkpoint
versions are brought to this one by :func:`siloflow.experiments.checkpoint.migrate`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

PHASES = ("settle_monodisperse", "settle_polydisperse", "discharge", "done")


@dataclass
class RunState:
    """Where a run stands. ``row`` counts the rows of the current phase, ``settle_rows`` and
    ``flow_rows`` those of settling.csv and flow.csv; ``discharge_start_step`` is the step at
    which the orifice opened (None before); ``reinserted_mass`` (kg) and ``reinserted_count``
    what the outlet put back on top (reinsert mode); ``wall_time`` (s) the stepping of this run's
    processes; ``thread_steps`` the steps run on each CPU thread count; ``rng`` the state of the
    run's NumPy generator; ``packing`` the [h_s, φ_bulk] history of the packing criterion."""

    phase: str = PHASES[0]
    row: int = 0
    settle_rows: int = 0
    flow_rows: int = 0
    snapshots: int = 0
    wall_time: float = 0.0
    discharge_start_step: int | None = None
    reinserted_mass: float = 0.0
    reinserted_count: int = 0
    settling: dict = field(default_factory=dict)
    clogged: dict | None = None
    packing: list = field(default_factory=list)
    thread_steps: dict = field(default_factory=dict)
    rng: dict | None = None
    operations: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> RunState:
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"the run state has keys this version does not know: {', '.join(unknown)}")
        return cls(**data)

    def __getitem__(self, name: str):  # read access by name, as the dict of version-1 records
        return getattr(self, name)

    @property
    def at_opening(self) -> bool:
        """Settled and stopped just before the orifice opens."""
        return self.phase == "discharge" and self.discharge_start_step is None
