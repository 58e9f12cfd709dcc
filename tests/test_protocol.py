"""The silo protocol end to end on a small bed: phases, measurements, reinsertion, kill and resume."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from siloflow.analysis import read_table
from siloflow.experiments import SiloRun, config_from_dict, read_checkpoint
from siloflow.experiments.config import R_B
from siloflow.io import list_snapshots, read_snapshot

MICRO = {
    "seed": 3,
    "particles": {"count": 500},
    "silo": {"cylinder_radius": 7 * R_B, "orifice_radius": 3.5 * R_B},
    "protocol": {"gas_solid_fraction": 0.38, "settle_threshold": 1e-5, "discharge_duration": 0.3},
    "output": {"snapshot_interval": 0.05, "checkpoint_interval": 0.05},
}


def micro(**changes):
    data = json.loads(json.dumps(MICRO))
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return config_from_dict(data, "micro", preset="tiny")


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    directory = tmp_path_factory.mktemp("runs") / "reference"
    run = SiloRun.create(micro(), directory)
    summary = run.run()
    return directory, run, summary


def test_the_protocol_runs_in_order_and_each_phase_does_its_job(finished):
    directory, run, summary = finished
    config = run.config
    for name in ("config.toml", "resolved.json", "settling.csv", "flow.csv", "snapshots", "summary.json",
                 "status.json", "log.txt"):
        assert (directory / name).exists(), name
    settling = read_table(directory / "settling.csv")
    phases = list(dict.fromkeys(settling["phase"]))
    assert phases == ["settle_monodisperse", "settle_polydisperse"]
    for phase in phases:  # each settling phase ends when, and only when, the criterion is met
        ratio = settling["ratio"][settling["phase"] == phase]
        assert ratio[-1] < config.protocol.settle_threshold and np.all(ratio[:-1] >= config.protocol.settle_threshold)
        assert summary["settling"][phase]["settled"]
    snapshots = list_snapshots(directory / "snapshots")
    assert [s["phase"] for s in snapshots[:3]] == ["settle_monodisperse", "settle_monodisperse",
                                                   "settle_polydisperse"]
    gas, settled, reduced = (read_snapshot(directory / "snapshots", k) for k in range(3))
    assert np.all(gas.radius == R_B) and np.all(settled.radius == R_B)
    counts = np.bincount(reduced.species, minlength=7)
    assert np.all(counts > 30) and reduced.radius.min() == pytest.approx(9 / 16 * R_B)
    np.testing.assert_allclose(reduced.radius, config.species_table().radii[reduced.species])
    assert len(reduced.contacts.pair) > reduced.id.size  # a settled bed: more than one contact per particle
    assert np.all(settled.position[:, 2] < gas.position[:, 2].max())
    assert summary["particles_left"] < config.particles.count  # the orifice opened and particles left
    assert (directory / "status.json").exists() and json.loads((directory / "status.json").read_text())["phase"] == "done"


def test_mass_is_conserved_at_every_row_in_remove_mode(finished):
    directory, run, _ = finished
    flow = read_table(directory / "flow.csv")
    total = float(np.sum(run.species.mass[read_snapshot(directory / "snapshots", 2).species]))
    np.testing.assert_allclose(flow["mass_in_silo"] + flow["mass_out"], total, rtol=1e-12)
    assert flow["mass_out"][-1] > 0 and np.all(np.diff(flow["mass_out"]) >= -1e-12)
    np.testing.assert_allclose(np.cumsum(flow["W_f"]) * (flow["t"][1] - flow["t"][0]), flow["mass_out"], rtol=1e-9)
    assert np.all(np.diff(flow["n_particles"]) <= 0)
    assert flow["t"][-1] == pytest.approx(run.config.protocol.discharge_duration, abs=run.row_time)


def test_existing_run_is_refused_without_force(finished, tmp_path):
    directory, run, _ = finished
    before = (directory / "flow.csv").read_text()
    with pytest.raises(Exception, match="already holds a run"):
        SiloRun.create(run.config, directory)
    assert (directory / "flow.csv").read_text() == before


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "siloflow.cli", "run", *args, "--threads", "1", "--plain"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def test_a_run_killed_mid_discharge_resumes_to_the_same_final_state(finished, tmp_path):
    reference_dir, run, _ = finished
    config_file = tmp_path / "micro.toml"
    config_file.write_text(run.config.to_toml())
    directory = tmp_path / "killed"
    process = _cli(str(config_file), "--out", str(directory))
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.poll() is None:
        status = directory / "status.json"
        try:
            state = json.loads(status.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            state = {}
        if state.get("phase") == "discharge" and state.get("t_discharge", 0) > 0.17:
            break
        time.sleep(0.05)
    assert process.poll() is None, "the run ended before it could be killed"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    flow_rows = len((directory / "flow.csv").read_text().splitlines()) - 1
    assert 0 < flow_rows < 30

    resumed = _cli("--resume", str(directory))
    output, _ = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, output
    assert "resumed from checkpoint" in output
    assert (directory / "flow.csv").read_text() == (reference_dir / "flow.csv").read_text()
    assert (directory / "settling.csv").read_text() == (reference_dir / "settling.csv").read_text()
    final = [sorted((d / "checkpoints").glob("checkpoint-*.npz"))[-1] for d in (reference_dir, directory)]
    (a, run_a), (b, run_b) = (read_checkpoint(p) for p in final)
    for name in a.ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.steps == b.steps and a.removed_mass == b.removed_mass
    summary = json.loads((directory / "summary.json").read_text())  # both sessions' steps, each counted once
    assert summary["threads"]["steps_by_threads"] == {"1": a.steps}
    assert len(list_snapshots(directory / "snapshots")) == len(list_snapshots(reference_dir / "snapshots"))
    last = [read_snapshot(d / "snapshots") for d in (reference_dir, directory)]
    np.testing.assert_array_equal(last[0].position, last[1].position)
    np.testing.assert_array_equal(last[0].contacts.force, last[1].contacts.force)


def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_one(finished, tmp_path):
    import shutil
    reference_dir, run, _ = finished
    directory = tmp_path / "copy"
    shutil.copytree(reference_dir, directory)
    newest = sorted((directory / "checkpoints").glob("checkpoint-*.npz"))[-1]
    newest.write_bytes(newest.read_bytes()[:1000])
    (directory / "summary.json").unlink()  # as if killed just before the end
    resumed = SiloRun.resume(directory)
    assert "refused checkpoint" in (directory / "log.txt").read_text()
    assert (directory / "checkpoints" / (newest.name + ".corrupt")).exists()
    resumed.run()
    assert (directory / "flow.csv").read_text() == (reference_dir / "flow.csv").read_text()


def test_cli_info_config_and_vtu_export(finished, tmp_path, capsys):
    import meshio

    from siloflow.cli import main
    directory, run, summary = finished
    assert main(["info", str(directory)]) == 0
    text = capsys.readouterr().out
    assert "phase      done" in text and "settle_monodisperse settled True" in text
    assert f"flow rows  {summary['flow']['rows']}" in text
    threads = summary["threads"]  # every step is accounted to the thread count it ran on
    assert threads["device"] == "cpu" and sum(threads["steps_by_threads"].values()) == summary["steps"]
    assert "threads    chosen while running; steps by thread count" in text and f"{threads['layer']} layer" in text
    log = (directory / "log.txt").read_text()
    assert "CPU threads: chosen while running" in log and "of the steps" in log
    assert main(["config", "--preset", "paper"]) == 0
    assert "count = 393216" in capsys.readouterr().out
    out = tmp_path / "last.vtu"
    assert main(["export-vtu", str(directory), "--out", str(out), "--contacts"]) == 0
    last = read_snapshot(directory / "snapshots")
    mesh = meshio.read(out)
    np.testing.assert_array_equal(mesh.point_data["id"], last.id)
    assert (tmp_path / "last-contacts.vtu").exists()
    assert main(["export-vtu", str(directory), "--out", str(out)]) == 2  # exists: refused without --force
    assert "exists" in capsys.readouterr().err
    assert main(["info", str(tmp_path)]) == 2


def test_the_packing_criterion_ends_settling_once_surface_and_fraction_hold(finished, tmp_path):
    """With an energy threshold no bed reaches, each settling phase ends when h_s and φ_bulk have
    held within their tolerances for the window; the bed it leaves packs as the energy criterion's."""
    config = micro(protocol={"settle_criterion": "packing", "settle_threshold": 1e-12})
    run = SiloRun.create(config, tmp_path / "packing")
    run.run(until="discharge")
    settling = read_table(tmp_path / "packing" / "settling.csv")
    _, energy_run, energy_summary = finished
    reference = read_table(energy_run.files.path / "settling.csv")
    p = config.protocol
    for phase in ("settle_monodisperse", "settle_polydisperse"):
        record = run.state["settling"][phase]
        assert record["settled"] and record["criterion"] == "packing"
        ratio = settling["ratio"][settling["phase"] == phase]
        assert 1e-12 < ratio[-1] < 1e-3  # ended by the packing, in a bed no longer falling
        assert len(ratio) < np.sum(reference["phase"] == phase)  # sooner than E_kin < 1e-5 E_pot
        assert record["duration"] >= p.settle_window
    h_s, _, phi = run._packing(run.engine.positions, run.engine.radii)
    h_energy, _, phi_energy = energy_run._packing(*_settled_bed(energy_run))
    assert abs(phi - phi_energy) < 0.02 and abs(h_s - h_energy) < 0.5 * R_B


def _settled_bed(run):
    """Positions and radii of the finished run's bed at the opening (its last settling snapshot)."""
    snapshot = [s for s in list_snapshots(run.files.path / "snapshots") if s["phase"] == "settle_polydisperse"][-1]
    bed = read_snapshot(run.files.path / "snapshots", snapshot["index"])
    return bed.position, bed.radius


@pytest.mark.slow
def test_tiny_preset_reaches_a_steady_flow_where_w_f_and_w_r_agree(tmp_path):
    """The whole tiny preset (about two minutes on two cores): python -m pytest -m slow."""
    from siloflow.experiments import load_config
    summary = SiloRun.create(load_config(preset="tiny"), tmp_path / "tiny").run()
    flow = summary["flow"]
    assert all(s["settled"] for s in summary["settling"].values())
    assert flow["steady"] and flow["stationary"]
    gap = abs(flow["W_f"]["mean"] - flow["W_r"]["mean"])
    assert gap < 2 * np.hypot(flow["W_f"]["uncertainty"], flow["W_r"]["uncertainty"])
    assert flow["W_f"]["uncertainty"] < 0.1 * flow["W_f"]["mean"]
