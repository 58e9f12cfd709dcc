"""Nothing a run has written is lost: kills at any write, resumes that check first, one lock, health.

The small run is benchmarks/kill_points.py's (120 particles, a second or two per run).
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import file_tree

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import kill_points  # noqa: E402

from siloflow.cg import open_run  # noqa: E402
from siloflow.experiments import RunError, RunFinished, SiloRun, config_from_dict, read_checkpoint  # noqa: E402
from siloflow.io import RunDirectory, list_snapshots  # noqa: E402


def small(**changes):
    data = json.loads(json.dumps(kill_points.CONFIG))
    data["output"]["checkpoint_interval"] = 0.04  # one in the middle of the discharge
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return config_from_dict(data, "small", preset="tiny")


class StopAt:
    """A reporter that interrupts the run (as Ctrl-C would) once the discharge passes ``t``."""

    def __init__(self, t):
        self.t = t

    def start(self, run): ...
    def event(self, message): ...
    def stop(self): ...

    def update(self, run, **v):
        if v["phase"] == "discharge" and v["time"] > self.t:
            raise KeyboardInterrupt


def same_results(a: Path, b: Path) -> None:
    assert kill_points.outputs(a) == kill_points.outputs(b)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An uninterrupted run and one interrupted in the middle of its discharge (4 rows written,
    the last checkpoint after 2)."""
    root = tmp_path_factory.mktemp("crash")
    SiloRun.create(small(), root / "reference", threads=1).run()
    with pytest.raises(KeyboardInterrupt):
        SiloRun.create(small(), root / "interrupted", threads=1, reporter=StopAt(0.07)).run()
    return root / "reference", root / "interrupted"


@pytest.fixture
def interrupted(runs, tmp_path):
    shutil.copytree(runs[1], tmp_path / "run")
    return tmp_path / "run"


@pytest.mark.skipif(shutil.which("strace") is None, reason="strace is not installed (.ci/run installs it)")
def test_kills_at_sampled_write_points_resume_byte_identical(tmp_path):
    """SIGKILL at snapshot, checkpoint, table, status and summary writes (and twice: in the resume
    too); every resumed run's tables, summary and snapshots are byte-identical to the
    uninterrupted run's. benchmarks/kill_points.py sweeps every point."""
    result = kill_points.sweep(tmp_path, count=10, twice=2, workers=2, log=lambda line: None)
    assert result["tried"] == 12 and result["missed"] == 0
    assert result["failures"] == []


@pytest.mark.skipif(shutil.which("strace") is None, reason="strace is not installed (.ci/run installs it)")
def test_a_kill_while_the_resume_trims_the_snapshots(runs, interrupted):
    """The snapshot taken after the checkpoint is removed by the resume (its first unlink): killed
    right there, the run still resumes to the uninterrupted run's results."""
    after = [e["index"] for e in list_snapshots(interrupted) if e["step"] > read_checkpoint(
        sorted((interrupted / "checkpoints").glob("checkpoint-*.npz"))[-1])[0].steps]
    assert after, "the fixture should leave a snapshot after its last checkpoint"
    assert kill_points.run_driver(interrupted, "resume", inject=("unlink", 1)) in (-9, 137)
    assert (interrupted / "snapshots" / f"{after[-1]:06d}.h5").exists()  # killed before it went
    kill_points.run_driver(interrupted, "resume")
    same_results(runs[0], interrupted)


def test_the_interrupted_run_resumes_to_the_same_results(runs, interrupted):
    SiloRun.resume(interrupted, threads=1).run()
    same_results(runs[0], interrupted)


@pytest.mark.parametrize("damage", ["cut mid-row", "deleted", "settling deleted", "edited"])
def test_tables_are_made_what_the_checkpoint_recorded(runs, interrupted, damage):
    """A flow.csv cut short (a power loss), deleted or edited, a deleted settling.csv: the resumed
    run has the tables of the uninterrupted run, never a gap; an edited file is kept aside."""
    flow = interrupted / "flow.csv"
    if damage == "cut mid-row":  # in the second row, which the checkpoint had
        lines = flow.read_bytes().splitlines(keepends=True)
        flow.write_bytes(b"".join(lines[:2]) + lines[2][:20])
    elif damage == "deleted":
        flow.unlink()
    elif damage == "settling deleted":
        (interrupted / "settling.csv").unlink()
    else:
        lines = flow.read_text().splitlines(keepends=True)
        flow.write_text("".join([lines[0], lines[1].replace(",", ",9", 1), *lines[2:]]))
    SiloRun.resume(interrupted, threads=1).run()
    same_results(runs[0], interrupted)
    assert bool(list(interrupted.glob("flow.csv.replaced-*"))) == (damage == "edited")
    log = (interrupted / "log.txt").read_text()
    assert ("restored from the checkpoint" in log) and "Traceback" not in log


def test_a_changed_config_is_refused_naming_the_key(interrupted):
    config = interrupted / "config.toml"
    config.write_text(config.read_text().replace("youngs_modulus = 12000000.0", "youngs_modulus = 13000000.0"))
    before = file_tree(interrupted)
    with pytest.raises(RunError, match=r"config.toml was changed since the checkpoint \(material.youngs_modulus "
                                       r"12000000.0 → 13000000.0\)"):
        SiloRun.resume(interrupted)
    assert file_tree(interrupted) == before


def test_resuming_a_finished_run_changes_nothing(runs, tmp_path):
    directory = tmp_path / "finished"
    shutil.copytree(runs[0], directory)
    shutil.rmtree(directory / "checkpoints")  # even with its checkpoints gone
    before = file_tree(directory)
    with pytest.raises(RunFinished, match="the run is finished"):
        SiloRun.resume(directory)
    done = subprocess.run([sys.executable, "-m", "siloflow.cli", "run", "--resume", str(directory)],
                          capture_output=True, text=True)
    assert done.returncode == 0 and "nothing to do" in done.stdout
    assert file_tree(directory) == before


def test_no_checkpoint_left_is_refused_until_a_restart_is_asked_for(runs, interrupted):
    for path in (interrupted / "checkpoints").glob("checkpoint-*.npz"):
        path.write_bytes(path.read_bytes()[:500])
    before = file_tree(interrupted)
    for _ in range(2):  # refused, and refused again: nothing was renamed or deleted
        with pytest.raises(RunError, match="no checkpoint to resume from .*pass --restart"):
            SiloRun.resume(interrupted)
        assert file_tree(interrupted) == before
    SiloRun.resume(interrupted, threads=1, restart=True).run()
    same_results(runs[0], interrupted)
    (aside,) = interrupted.glob("previous-*")  # the old files, damaged checkpoints included, moved here
    assert file_tree(aside) == before


def test_one_process_at_a_time(interrupted, tmp_path):
    """While a process writes the run, a second --resume or a run --force is refused."""
    holder = RunDirectory(interrupted).lock
    holder.acquire()
    try:
        before = file_tree(interrupted)
        with pytest.raises(RunError, match="is in use by siloflow process"):
            SiloRun.resume(interrupted)
        config = tmp_path / "small.toml"
        config.write_text(small().to_toml())
        for args in (["--resume", str(interrupted)], [str(config), "--out", str(interrupted), "--force"]):
            done = subprocess.run([sys.executable, "-m", "siloflow.cli", "run", *args], capture_output=True, text=True)
            assert done.returncode == 2 and "is in use by siloflow process" in done.stderr, done.stderr
            assert len(done.stderr.strip().splitlines()) == 1
        assert file_tree(interrupted) == before
    finally:
        holder.release()
    SiloRun.resume(interrupted, threads=1).close()  # free again


def test_the_opening_is_recorded_in_each_discharge_snapshot(runs, tmp_path):
    """cg counts time from the opening even when the snapshots before it are gone (after a damaged
    series, or a branch from a bed whose snapshots were not kept)."""
    directory = tmp_path / "run"
    shutil.copytree(runs[0], directory)
    times = open_run(directory, t_min=0.0).times
    entries = list_snapshots(directory)
    assert all("opening_time" in e for e in entries if e["phase"] == "discharge")
    for e in entries:
        if e["phase"] != "discharge":
            (directory / "snapshots" / f"{e['index']:06d}.h5").unlink()
    assert open_run(directory, t_min=0.0).times == times and times[0] == pytest.approx(0.02, abs=1e-4)


@pytest.mark.filterwarnings("ignore:time step")
def test_a_blow_up_stops_the_run_with_one_line_and_the_checkpoints_stay_good(tmp_path):
    """Δt = t_c (numerics.force_dt): the contacts cannot hold the particles apart."""
    t_c = small().resolved()["collision_time"]
    config = small(numerics={"dt": t_c, "force_dt": True})
    with pytest.raises(RunError, match=r"step \d+: particle \d+ overlaps .* Δt = .* is 1 t_c .*; the last checkpoint is "
                                       "intact"):
        SiloRun.create(config, tmp_path / "run").run()
    for path in (tmp_path / "run" / "checkpoints").glob("checkpoint-*.npz"):
        state, _ = read_checkpoint(path)
        assert np.all(np.isfinite(state.positions)) and np.all(np.isfinite(state.velocities))
    assert "stopped: step" in (tmp_path / "run" / "log.txt").read_text()
    assert "error" in json.loads((tmp_path / "run" / "status.json").read_text())


def test_an_exploding_stiffness_never_crashes_the_process(tmp_path):
    """k_n = 1e12 N/m with a forced Δt used to end in a segfault inside the step."""
    config = tmp_path / "stiff.toml"
    config.write_text(small(material={"normal_stiffness": 1e12}, numerics={"dt": 2e-4, "force_dt": True}).to_toml())
    done = subprocess.run([sys.executable, "-m", "siloflow.cli", "run", str(config), "--out", str(tmp_path / "run"),
                           "--plain"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 2, done.stderr
    warning, error = done.stderr.strip().splitlines()  # Δt was forced: a warning line, then the stop
    assert warning.startswith("siloflow: warning: time step") and error.startswith("siloflow: error:")
    assert "outside the cylinder wall" in error and "t_c" in error and "the last checkpoint is intact" in error


def test_a_run_written_before_resumes(runs, interrupted):
    """A run of the earlier layout (all snapshots in one snapshots.h5; checkpoints without the
    config and tables) resumes: its snapshots are copied into snapshots/, the file is left as it was."""
    import h5py

    from siloflow.experiments import write_checkpoint

    with h5py.File(interrupted / "snapshots.h5", "w") as legacy:
        legacy.attrs["format"], legacy.attrs["version"] = "siloflow.snapshots", 1
        for path in sorted((interrupted / "snapshots").glob("*.h5")):
            with h5py.File(path, "r") as f:
                for key, value in f.attrs.items():
                    if key not in ("format", "version"):
                        legacy.attrs[key] = value
                f.copy(f["snapshots"][path.stem], legacy.require_group("snapshots"), name=path.stem)
    shutil.rmtree(interrupted / "snapshots")
    for path in sorted((interrupted / "checkpoints").glob("checkpoint-*.npz")):
        state, record = read_checkpoint(path)
        path.unlink()
        write_checkpoint(path.parent, state, {k: v for k, v in record.items() if k not in ("config", "tables")}, keep=9)
    legacy = file_tree(interrupted)["snapshots.h5"]
    SiloRun.resume(interrupted, threads=1).run()
    same_results(runs[0], interrupted)
    assert file_tree(interrupted)["snapshots.h5"] == legacy


def test_the_cell_grid_takes_any_finite_extent(tmp_path):
    """Without the health checks, positions of 1e33 m (finite) once overflowed the cell counts and
    crashed the process in the rebuild; the grid now only coarsens."""
    script = """
from siloflow import Engine, Material, Silo, SpeciesTable
engine = Engine([[-0.00975, 0, 0.5], [0.00975, 0, 0.5]], radii=[0.01] * 2, species_table=SpeciesTable((0.01,)),
                material=Material(normal_stiffness=1e12), gravity=(0, 0, 0), dt=1e-3, force_dt=True,
                walls=Silo(cylinder_radius=0.05, plate=False), health_checks=False)
engine.step(5)
print(abs(engine.positions[:, 0]).max())
"""
    done = subprocess.run([sys.executable, "-W", "ignore", "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert float(done.stdout) > 1e30


def test_keys_added_since_a_checkpoint_take_their_defaults(tmp_path):
    """A checkpoint written before the contact model and the hopper existed resumes under a
    config that leaves them at their defaults, and is refused when one is set."""
    from siloflow.experiments.silo import _check_config, _comparable
    config = config_from_dict({"preset": "tiny"})
    recorded = _comparable(config)
    for section, key in (("material", "contact_model"), ("material", "poisson_ratio"), ("silo", "hopper_half_angle")):
        del recorded[section][key]
    _check_config("run", config, {"config": recorded}, RunDirectory(tmp_path))
    hopper = config_from_dict({"preset": "tiny", "silo": {"hopper_half_angle": 30.0}})
    with pytest.raises(RunError, match=r"silo.hopper_half_angle 0.0 → 30.0"):
        _check_config("run", hopper, {"config": recorded}, RunDirectory(tmp_path))
