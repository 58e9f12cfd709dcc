"""The GPU backend against the CPU backend.

Without a GPU the kernels run in numba's CUDA simulator (a subprocess, ``gpu_sim_check.py``, on
tens of particles) and are compiled to PTX for an H100 (sm_90) with the argument types the
simulator saw, so that typing errors the simulator would not catch still fail here. The hardware
tests run only where a GPU is visible.
"""

import json
import os
import subprocess
import sys
import types as pytypes
from pathlib import Path

import numpy as np
import pytest
from numba import types

from siloflow import Material, SpeciesTable
from siloflow.engine import Engine
from siloflow.geometry.silo import Silo

ROUNDING = 1e-12  # relative; the two backends sum the contact forces in different orders
QUANTITIES = ("positions", "velocities", "angular_velocities", "orientations", "forces", "torques")


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("gpu") / "sim.json"
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    result = subprocess.run([sys.executable, str(Path(__file__).with_name("gpu_sim_check.py")), str(out)], env=env,
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(out.read_text())


def assert_rounding(d: dict):
    assert d["same_ids"]
    for name in QUANTITIES:
        assert d[name] < ROUNDING, (name, d[name])


def test_steps_agree_with_the_cpu_step_by_step(sim):
    trace = sim["steps"]
    assert [row["steps"] for row in trace] == [1, 2, 3, 23, 63]
    for row in trace:
        assert_rounding(row)
        assert row["rebuilds"][0] == row["rebuilds"][1]
    assert trace[-1]["rebuilds"][0] >= 3  # the device rebuild ran inside the steps


def test_contacts_and_energy_agree(sim):
    c = sim["contacts"]
    assert c["same_contacts"] and c["pairs"] > 5
    assert c["pair_force"] < ROUNDING and c["pair_spring"] < ROUNDING
    cpu, gpu = sim["energy"]
    for key in cpu:
        assert gpu[key] == pytest.approx(cpu[key], rel=ROUNDING, abs=1e-15)


def test_the_two_copies_of_each_spring_are_opposite(sim):
    assert sim["antisymmetry"] < 1e-15


def test_engine_reports_the_device(sim):
    e = sim["engine"]
    assert e["device"] == "gpu" and e["n"] == 40
    assert e["capacities"]["neighbours"] == 32  # full rows: twice the CPU's 16
    assert e["memory_bytes"] > 40 * 1000


@pytest.mark.parametrize("written_on", ["gpu", "cpu"])
def test_checkpoints_resume_on_either_device(sim, written_on):
    r = sim[f"resume_{written_on}"]
    assert r["devices"] == ["cpu", "gpu"]
    assert r["same_device_identical"]  # bitwise on the device that wrote it
    assert_rounding(r["other_device"])


def test_neighbour_rows_grow_inside_a_step(sim):
    r = sim["overflow"]
    assert r["capacity"][1] > r["capacity"][0]
    assert_rounding(r)


def test_particles_leave_at_the_same_step(sim):
    r = sim["remove"]
    cpu, gpu = r["events"]
    assert cpu == gpu  # (steps, n, removed count, removed mass) after each call
    assert cpu[-1][2] > 0
    assert_rounding(r)


def test_reinserted_particles_follow_the_cpu(sim):
    r = sim["reinsert"]
    assert r["n"] == [24, 24]
    assert r["top"][0] > 0.1  # some were moved to the top
    assert_rounding(r)


def test_size_change_keeps_touching_contacts(sim):
    r = sim["species"]
    assert r["same_contacts"] and r["pairs"] > 0
    assert_rounding(r)


def _numba_type(described):
    kind = described[0]
    if kind == "array":
        from numba.np.numpy_support import from_dtype
        return types.Array(from_dtype(np.dtype(described[1])), described[2], "C")
    return {"int": types.int64, "float": types.float64, "bool": types.boolean}[kind]


def test_every_kernel_compiles_for_an_h100(sim, monkeypatch):
    from numba import cuda
    from numba.cuda import dispatcher

    from siloflow.engine import gpu
    # Device functions ask the current device for its compute capability; there is none here.
    monkeypatch.setattr(dispatcher, "get_current_device", lambda: pytypes.SimpleNamespace(compute_capability=(9, 0)))
    launches = sim["launches"]
    assert {"_kick_drift", "_forces", "_neighbours", "_align", "_scan", "_close", "_place", "_forget",
            "_contacts"} <= set(launches)
    for name, signatures in launches.items():
        for signature in signatures:
            argument_types = tuple(_numba_type(a) for a in signature)
            try:
                ptx, _ = cuda.compile_ptx(getattr(gpu, name).py_func, argument_types, cc=(9, 0))
            except Exception as err:
                if "nvrtc" in str(err).lower() or "libnvvm" in str(err).lower():
                    pytest.skip(f"no CUDA compiler libraries here: {err}")
                raise
            assert ".visible .entry" in ptx and "sm_90" in ptx


def test_device_setting_is_checked():
    from siloflow.engine.engine import resolve_device
    with pytest.raises(ValueError, match="device = 'tpu' must be one of"):
        resolve_device("tpu")
    assert resolve_device("cpu") == "cpu"
    from siloflow.engine import gpu
    if not gpu.available()[0]:
        assert resolve_device("auto") == "cpu"
        with pytest.raises(ValueError, match="device = 'gpu': no CUDA GPU is visible"):
            Engine(np.zeros((1, 3)), radii=[0.01], device="gpu")


# ------------------------------------------------------------------ on a real GPU only
def _real_gpu() -> bool:
    from siloflow.engine import gpu
    return gpu.available()[0] and not gpu.SIMULATED


@pytest.mark.skipif(not _real_gpu(), reason="no CUDA GPU visible: the hardware comparison runs on a GPU machine "
                                            "(the simulator tests above cover the kernels)")
def test_hardware_bed_agrees_with_the_cpu():
    rng = np.random.default_rng(11)
    table = SpeciesTable((0.010, 0.008, 0.006))
    n = 3000
    layer = int(np.sqrt(n / 20))
    grid = np.stack(np.meshgrid(np.arange(layer), np.arange(layer), np.arange(n // layer**2 + 1)), -1).reshape(-1, 3)
    positions = (grid[:n] - [layer / 2, layer / 2, 0]) * 0.021 + [0, 0, 0.011] + rng.normal(0, 1e-3, (n, 3))
    kw = dict(species=rng.integers(0, 3, n), species_table=table, material=Material(normal_stiffness=2e4),
              walls=Silo(cylinder_radius=0.021 * layer, orifice_radius=0.03))
    cpu, gpu = Engine(positions, **kw), Engine(positions, device="gpu", **kw)
    for engine in (cpu, gpu):
        engine.step(20)  # few enough that rounding differences have not grown (the flow is chaotic)
    assert np.abs(cpu.positions - gpu.positions).max() < ROUNDING * np.abs(cpu.positions).max()
    assert np.abs(cpu.velocities - gpu.velocities).max() < 1e-9 * np.abs(cpu.velocities).max()
    assert np.array_equal(cpu.contacts().pairs, gpu.contacts().pairs)


# ------------------------------------------------------------------ the device setting in runs and the CLI
@pytest.mark.skipif(_real_gpu(), reason="checks the message given where no GPU is visible")
def test_run_on_a_missing_gpu_is_one_line_and_writes_nothing(tmp_path, capsys):
    from siloflow.cli import main
    out = tmp_path / "run"
    assert main(["run", "--preset", "tiny", "--device", "gpu", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "device = 'gpu': no CUDA GPU is visible" in err
    assert not out.exists()


def test_config_names_the_device():
    from siloflow.experiments import ConfigError, config_from_dict
    assert config_from_dict({"preset": "tiny"}).numerics.device == "cpu"
    assert config_from_dict({"preset": "tiny", "numerics": {"device": "auto"}}).numerics.device == "auto"
    with pytest.raises(ConfigError, match="numerics.device"):
        config_from_dict({"preset": "tiny", "numerics": {"device": "tpu"}})


def test_device_does_not_stop_a_branch_from_a_bed():
    from siloflow.experiments import config_from_dict
    from siloflow.experiments.silo import _before_opening
    cpu = config_from_dict({"preset": "tiny"})
    gpu = config_from_dict({"preset": "tiny", "numerics": {"device": "gpu"}})
    assert _before_opening(cpu) == _before_opening(gpu)


def test_the_device_check_script_runs_small_in_the_simulator(tmp_path):
    script = Path(__file__).parents[1] / "benchmarks" / "gpu_check.py"
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    out = tmp_path / "check.json"
    result = subprocess.run([sys.executable, str(script), "--cache", str(tmp_path), "--check-size", "60",
                             "--check-steps", "12", "--sizes", "80", "--steps", "4", "--cpu-steps", "4",
                             "--json", str(out)], env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "(a) CPU vs GPU, N = 60" in result.stdout and "| 80 | paper (Y=120 GPa) |" in result.stdout
    data = json.loads(out.read_text())
    last = data["correctness"]["trace"][-1]
    assert last["steps"] == 12 and last["cpu_gpu"]["same_particles"]
    assert last["cpu_gpu"]["dx_m"] < 1e-12
    assert data["correctness"]["pairs"][0] == data["correctness"]["pairs"][1]
    assert [r["contacts"] for r in data["speed"]] == ["tiny (Y=120 MPa)", "paper (Y=120 GPa)"]
    assert all(r["gpu_psps"] > 0 and r["cpu_psps"] > 0 for r in data["speed"])


PROTOCOL_RUN = """
import sys
from siloflow.experiments import SiloRun, config_from_dict
from siloflow.experiments.config import R_B
data = {"seed": 3, "particles": {"count": 24}, "silo": {"cylinder_radius": 3 * R_B, "orifice_radius": 1.6 * R_B},
        "material": {"youngs_modulus": 1.2e5},
        "protocol": {"gas_solid_fraction": 0.3, "settle_threshold": 1e-3, "settle_max_time": 0.03,
                     "discharge_duration": 0.03},
        "output": {"snapshot_interval": 0.01, "checkpoint_interval": 0.01}}
SiloRun.create(config_from_dict(data, "micro", preset="tiny"), sys.argv[1], device=sys.argv[2]).run()
"""


@pytest.mark.slow
def test_the_protocol_on_the_gpu_writes_what_the_cpu_writes(tmp_path):
    """Gas, settling, size reduction, discharge, snapshots and checkpoints on the GPU backend
    (simulated: 24 very soft particles, about two minutes), against the same run on the CPU."""
    from siloflow.analysis import read_table
    from siloflow.io import list_snapshots
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    for device in ("cpu", "gpu"):
        result = subprocess.run([sys.executable, "-c", PROTOCOL_RUN, str(tmp_path / device), device], env=env,
                                capture_output=True, text=True, timeout=1200)
        assert result.returncode == 0, result.stderr[-3000:]
    assert "device gpu" in (tmp_path / "gpu" / "log.txt").read_text()
    for name in ("flow.csv", "settling.csv"):
        cpu, gpu = read_table(tmp_path / "cpu" / name), read_table(tmp_path / "gpu" / name)
        assert cpu.keys() == gpu.keys()
        for key in cpu:
            if np.asarray(cpu[key]).dtype.kind in "fi":
                np.testing.assert_allclose(gpu[key], cpu[key], rtol=1e-9, atol=1e-12, err_msg=f"{name}: {key}")
            else:  # phase names
                assert list(gpu[key]) == list(cpu[key])
    assert len(list_snapshots(tmp_path / "gpu" / "snapshots")) == len(list_snapshots(tmp_path / "cpu" / "snapshots"))
    assert json.loads((tmp_path / "gpu" / "summary.json").read_text())["flow"] == \
        json.loads((tmp_path / "cpu" / "summary.json").read_text())["flow"]


BLOW_UP = """
from siloflow import Engine, Material, NumericalError, Silo, SpeciesTable
for device in ("cpu", "gpu"):  # two spheres pressed together by 0.5 mm, k_n = 1e12 N/m, Δt = 1 ms
    engine = Engine([[-0.00975, 0, 0.5], [0.00975, 0, 0.5]], radii=[0.01] * 2, species_table=SpeciesTable((0.01,)),
                    device=device, material=Material(normal_stiffness=1e12), gravity=(0, 0, 0), dt=1e-3,
                    force_dt=True, walls=Silo(cylinder_radius=0.05, plate=False))
    try:
        engine.step(5)
    except NumericalError as error:
        print(device, error)
    else:
        print(device, "no fault")
"""


def test_a_blow_up_stops_both_backends_before_the_grid_is_built():
    """k_n = 1e12 N/m with Δt = 1 ms: the spheres fly out through the cylinder in one step; both
    backends stop with a NumericalError (the GPU's kick-drift raises FAULT; a NaN bounding box
    would hang its grid)."""
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    done = subprocess.run([sys.executable, "-W", "ignore", "-c", BLOW_UP], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in done.stdout.strip().splitlines())
    for device in ("cpu", "gpu"):
        assert lines[device].startswith("step ") and ("outside the cylinder" in lines[device]
                                                      or "not finite" in lines[device]), lines
