"""The run driver: operations with triggers, a measurement added as one class, the flow per species."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import kill_points  # noqa: E402

from siloflow.analysis import read_table  # noqa: E402
from siloflow.experiments import FLOW_COLUMNS, RunError, SiloRun, config_from_dict  # noqa: E402
from siloflow.experiments.operations import Event, Measurement, On, Operation, Periodic  # noqa: E402


def small(**changes):
    data = json.loads(json.dumps(kill_points.CONFIG))
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return config_from_dict(data, "small", preset="tiny")


class Below(Measurement):
    """n_below: the particles under z = 0; keeps the most seen in its state."""

    name = "below"

    def __init__(self):
        self.most = 0

    def columns(self, run):
        return ("n_below",)

    def measure(self, run, row):
        n = int(np.sum(run.engine.positions[:, 2] < 0))
        self.most = max(self.most, n)
        return {"n_below": n}

    def state(self):
        return {"most": self.most}

    def restore(self, data):
        self.most = data["most"] if data else 0

    def summarize(self, run, table, rows):
        return {"n_below_most": self.most}


class Seen(Operation):
    trigger = On("row", "end", phases=("discharge",)) | On("next")

    def __init__(self):
        self.events = []

    def __call__(self, run, event, values):
        self.events.append((event.kind, event.phase, event.reason, run.state.row))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    directory = tmp_path_factory.mktemp("silo") / "run"
    seen = Seen()
    summary = SiloRun.create(small(), directory, threads=1, operations=[Below(), seen]).run()
    return directory, summary, seen


def test_a_measurement_is_one_class_registered_on_the_driver(finished, tmp_path):
    directory, summary, _ = finished
    flow = read_table(directory / "flow.csv")
    header = (directory / "flow.csv").read_text().splitlines()[0].split(",")
    assert header[:len(FLOW_COLUMNS)] == list(FLOW_COLUMNS) and header[-1] == "n_below"
    assert summary["flow"]["n_below_most"] == flow["n_below"].max()
    resumed = tmp_path / "again"
    shutil.copytree(directory, resumed)
    (resumed / "summary.json").unlink()
    with pytest.raises(RunError, match="flow.csv has the column n_below, which no measurement"):
        SiloRun.resume(resumed, threads=1)


def test_the_flow_per_species_adds_up_to_the_outlet_flow(finished):
    directory, summary, _ = finished
    flow = read_table(directory / "flow.csv")
    species = [flow[f"W_f_{k}"] for k in range(7)]
    np.testing.assert_allclose(np.sum(species, axis=0), flow["W_f"], rtol=1e-12, atol=1e-12)
    assert all(np.all(w >= -1e-12) for w in species) and sum(w.sum() for w in species) > 0


def test_the_flow_per_species_is_summarised_over_the_steady_window():
    from siloflow.analysis.flow import steady_rows, summarize_flow
    from siloflow.experiments.measurements import FlowBySpecies

    rng = np.random.default_rng(1)
    n, t = 200, np.arange(1, 201) * 0.01
    table = {"t": t, "W_f": 10 + rng.normal(0, 0.5, n)}
    for k in range(7):
        table[f"W_f_{k}"] = table["W_f"] / 7
    rows = steady_rows(table, 5, surface=False)
    assert rows is not None and summarize_flow(table, 0.1, 2500.0, 5, surface=False)["steady"]

    class Run:
        config = small()
        species = config.species_table()

    out = FlowBySpecies().summarize(Run(), table, rows)["W_f_by_species"]
    assert [s["species"] for s in out] == list(range(7))
    np.testing.assert_allclose(sum(s["mean"] for s in out), np.mean(table["W_f"][rows[0]:rows[1]]), rtol=1e-12)
    assert FlowBySpecies().summarize(Run(), table, None) == {}


def test_triggers_choose_the_events(finished):
    _, _, seen = finished
    discharge = [e for e in seen.events if e[1] == "discharge" and e[0] != "next"]
    rows = [e for e in discharge if e[0] == "row"]
    assert [e[3] for e in rows] == list(range(1, len(rows) + 1))
    assert discharge[-1] == ("end", "discharge", "duration", len(rows) + 1)
    assert [e[1] for e in seen.events if e[0] == "next"] == ["gas", "settle_monodisperse", "settle_polydisperse",
                                                             "discharge"]

    class Run:
        class state:
            row = 4
    periodic = Periodic(2, ("discharge",), ends=("duration",))
    assert periodic(Run, Event("row", "discharge")) and not periodic(Run, Event("row", "settle_polydisperse"))
    assert periodic(Run, Event("end", "discharge", "duration")) and not periodic(Run, Event("end", "discharge",
                                                                                            "clogged"))
    assert not Periodic(0)(Run, Event("row", "discharge")) and not Periodic(3)(Run, Event("row", "discharge"))


def test_a_run_resumed_in_the_discharge_repeats_the_added_measurement(tmp_path):
    """Interrupted in the middle of the discharge, the run resumed with the same operations writes
    the same tables and summary as the uninterrupted one (the measurement's state is in the checkpoint)."""
    class Stop:
        def start(self, run): ...
        def event(self, message): ...
        def stop(self): ...

        def update(self, run, **v):
            if v["phase"] == "discharge" and v["time"] > 0.07:
                raise KeyboardInterrupt

    directory = tmp_path / "run"
    config = small(output={"checkpoint_interval": 0.04})
    with pytest.raises(KeyboardInterrupt):
        SiloRun.create(config, directory, threads=1, reporter=Stop(), operations=[Below()]).run()
    SiloRun.resume(directory, threads=1, operations=[Below()]).run()
    full = tmp_path / "full"
    SiloRun.create(config, full, threads=1, operations=[Below()]).run()
    assert kill_points.outputs(directory) == kill_points.outputs(full)


def test_the_flow_per_species_counts_the_particles_put_back_in_reinsert_mode(tmp_path):
    SiloRun.create(small(protocol={"outlet_mode": "reinsert"}), tmp_path / "run", threads=1).run()
    flow = read_table(tmp_path / "run" / "flow.csv")
    species = np.sum([flow[f"W_f_{k}"] for k in range(7)], axis=0)
    np.testing.assert_allclose(species, flow["W_f"], rtol=1e-12, atol=1e-12)
    assert flow["n_particles"][-1] == 120 and flow["mass_out"][-1] > 0
