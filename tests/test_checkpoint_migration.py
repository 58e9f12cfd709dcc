"""Checkpoints of version 1 (the flat record) resume with this version to the bytes that the version
that wrote them would have written: settling, the opening, the discharge, a branched run.

The checkpoints and the digests of the uninterrupted runs' outputs are in tests/data/checkpoint_v1
(made by its make.py with siloflow at commit e33d8ef).
"""

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

from siloflow.experiments import SiloRun, read_checkpoint
from siloflow.experiments.checkpoint import VERSION, migrate
from siloflow.experiments.state import RunState

DATA = Path(__file__).parent / "data" / "checkpoint_v1"
EXPECTED = json.loads((DATA / "expected.json").read_text())
CASES = [(run, name) for run, names in EXPECTED["cases"].items() for name in names]
_spec = importlib.util.spec_from_file_location("make_v1", DATA / "make.py")
make_v1 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_v1)


@pytest.mark.parametrize("run, checkpoint", CASES, ids=[f"{r}-{c[11:-4].lstrip('0') or '0'}" for r, c in CASES])
def test_a_version_1_checkpoint_resumes_to_the_bytes_of_the_version_that_wrote_it(tmp_path, run, checkpoint):
    directory = tmp_path / run
    (directory / "checkpoints").mkdir(parents=True)
    shutil.copy(DATA / run / "config.toml", directory / "config.toml")
    shutil.copy(DATA / run / checkpoint, directory / "checkpoints" / checkpoint)
    SiloRun.resume(directory, threads=1).run()
    first = EXPECTED["snapshots_at"][f"{run}/{checkpoint}"]
    expected = {k: v for k, v in EXPECTED["digests"][run].items()
                if not k.startswith("snapshots/") or int(Path(k).stem) >= first}
    assert make_v1.digests(directory, first) == expected
    assert "W_f_0" not in (directory / "flow.csv").read_text()  # the columns the run started with
    newest = sorted((directory / "checkpoints").glob("checkpoint-*.npz"))[-1]
    assert RunState.from_json(read_checkpoint(newest)[1]["state"]).phase == "done"


def test_the_migration_gives_this_version_s_record():
    _, record = read_checkpoint(DATA / "run" / EXPECTED["cases"]["run"][-1])
    assert VERSION == 2 and sorted(record) == ["config", "state", "tables"]
    state = RunState.from_json(record["state"])
    assert state.phase == "discharge" and state.row > 0
    assert set(state.operations) == {"flow_rate", "free_surface"}
    old = {"phase": "discharge", "row": 3, "flow_rows": 3, "settle_rows": 9, "snapshots": 4, "mass_out": 0.5,
           "surface": [[0.1, 0.2]], "settling": {}, "wall_time": 1.0, "discharge_start_step": 10,
           "reinserted_mass": 0.0, "reinserted_count": 0, "clogged": None}  # before last_outflow and tables
    new = migrate(old, 1)
    assert sorted(new) == ["state"]
    state = RunState.from_json(new["state"])
    assert state.operations == {"flow_rate": {"mass_out": 0.5, "last_outflow": 0.0},
                                "free_surface": {"surface": [[0.1, 0.2]]}}
    assert state.thread_steps == {} and state.rng is None and state.flow_rows == 3


def test_a_branch_of_a_version_1_bed_discharges_as_the_version_that_wrote_it(tmp_path):
    """A sweep's settled bed of version 1 branches with this version: the branch has the new
    columns (W_f_k) and, without them, the bytes of the earlier version's branch."""
    from siloflow.experiments import config_from_dict
    from siloflow.io import RunDirectory

    opening = next(name for name in EXPECTED["cases"]["run"]
                   if RunState.from_json(read_checkpoint(DATA / "run" / name)[1]["state"]).at_opening)
    bed = tmp_path / "bed"
    (bed / "checkpoints").mkdir(parents=True)
    shutil.copy(DATA / "run" / "config.toml", bed / "config.toml")
    shutil.copy(DATA / "run" / opening, bed / "checkpoints" / opening)
    config = config_from_dict(RunDirectory(DATA / "branch").config_data(), "branch")
    SiloRun.branch(bed, config, tmp_path / "branch", threads=1).run()
    flow = tmp_path / "branch" / "flow.csv"
    lines = flow.read_text().splitlines(keepends=True)
    species = config.species_table().count
    assert lines[0].rstrip("\n").split(",")[-species:] == [f"W_f_{k}" for k in range(species)]
    flow.write_text("".join(",".join(line.rstrip("\n").split(",")[:-species]) + "\n" for line in lines))
    first = EXPECTED["snapshots_at"][f"run/{opening}"]
    expected = {k: v for k, v in EXPECTED["digests"]["branch"].items()
                if not k.startswith("snapshots/") or int(Path(k).stem) >= first}
    assert make_v1.digests(tmp_path / "branch", first) == expected
