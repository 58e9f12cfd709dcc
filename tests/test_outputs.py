"""Outputs and their readers: gas, free surface, flow analysis, snapshots, VTU, checkpoints."""

import dataclasses
import math

import h5py
import meshio
import numpy as np
import pytest
from scipy.spatial import cKDTree

from siloflow import EngineState
from siloflow.analysis import block_average, free_surface, slab_solid_fraction, steady_window, summarize_flow
from siloflow.experiments import CheckpointError, drop_on_pile, granular_gas, read_checkpoint, write_checkpoint
from siloflow.experiments.checkpoint import latest_checkpoint, set_aside
from siloflow.io import SnapshotSeries, SnapshotWriter, list_snapshots, read_snapshot, snapshot_to_vtu

R_B = 1 / 64


def test_paper_sized_gas_is_random_non_overlapping_and_inside(rng):
    n, cylinder = 393_216, 64 * R_B
    pos, vel = granular_gas(n, R_B, cylinder, 0.2, 0.1, rng)
    assert pos.shape == (n, 3) and vel.shape == (n, 3)
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) + R_B <= cylinder) and np.all(pos[:, 2] >= R_B)
    pairs = cKDTree(pos).query_pairs(2 * R_B * (1 - 1e-12))
    assert len(pairs) == 0
    height = pos[:, 2].max()
    solid = n * 4 / 3 * math.pi * R_B**3 / (math.pi * cylinder**2 * height)
    assert solid == pytest.approx(0.2, rel=0.05)
    assert abs(vel.std() - 0.1) < 0.002 and abs(vel.mean()) < 0.002
    again, _ = granular_gas(n, R_B, cylinder, 0.2, 0.1, np.random.default_rng(99))
    assert not np.array_equal(again, pos)


def test_drop_on_pile_rests_on_the_pile_without_overlap(rng):
    cylinder = 6 * R_B
    pos, _ = granular_gas(300, R_B, cylinder, 0.3, 0.0, rng)
    radii = np.full(300, R_B)
    new_radii = rng.uniform(0.6, 1.0, 20) * R_B
    new = drop_on_pile(pos, radii, new_radii, cylinder, rng)
    allpos, allrad = np.vstack([pos, new]), np.r_[radii, new_radii]
    d = np.linalg.norm(allpos[:, None] - allpos[None], axis=-1) - (allrad[:, None] + allrad[None])
    np.fill_diagonal(d, np.inf)
    assert d.min() > 0
    gaps = np.minimum(d[300:].min(axis=1), new[:, 2] - new_radii)  # on a sphere or on the plate
    assert np.all(gaps < 2e-3 * R_B)
    assert np.all(np.hypot(new[:, 0], new[:, 1]) + new_radii <= cylinder)


def test_free_surface_of_a_flat_layer_and_a_crater(rng):
    cylinder, n = 10 * R_B, 3000
    rho = (cylinder - R_B) * np.sqrt(rng.uniform(size=n))  # centres fill the reachable disc
    angle = rng.uniform(0, 2 * np.pi, n)
    pos = np.column_stack([rho * np.cos(angle), rho * np.sin(angle), rng.uniform(0.25, 0.3, n)])
    radii = np.full(n, R_B)
    mean, top = free_surface(pos, radii, cylinder, 2 * R_B)
    assert top == pytest.approx(pos[:, 2].max() + R_B)
    assert 0.3 + R_B - 0.01 < mean <= 0.3 + R_B
    crater = pos.copy()
    centre = rho < 5 * R_B
    crater[centre, 2] -= 0.1
    lower, _ = free_surface(crater, radii, cylinder, 2 * R_B)
    drop = 0.1 * (5 / 9) ** 2  # the crater's share of the reachable disc; columns on its rim stay high
    assert 0.5 * drop < mean - lower < drop


def test_slab_solid_fraction_is_the_exact_sphere_volume():
    r, cylinder = 0.01, 0.1
    slab = math.pi * cylinder**2 * 0.02
    whole = 4 / 3 * math.pi * r**3
    assert slab_solid_fraction([[0, 0, 0.1]], [r], cylinder, 0.09, 0.11) == pytest.approx(whole / slab)
    assert slab_solid_fraction([[0, 0, 0.09]], [r], cylinder, 0.09, 0.11) == pytest.approx(0.5 * whole / slab)
    cap = math.pi * (0.005) ** 2 * (3 * r - 0.005) / 3  # cap of height r/2
    assert slab_solid_fraction([[0, 0, 0.085]], [r], cylinder, 0.09, 0.11) == pytest.approx(cap / slab)


def test_block_average_and_the_steady_window(rng):
    x = np.repeat(np.arange(5.0), 10)
    mean, err = block_average(x, 5)
    assert mean == 2.0 and err == pytest.approx(np.std(np.arange(5.0), ddof=1) / math.sqrt(5))
    rows = 200
    t = 0.01 * np.arange(1, rows + 1)
    w = np.where(t < 0.3, 20 * t / 0.3, 20.0) + rng.normal(0, 2, rows)
    i0, i1 = steady_window(w, 5)
    assert 0.2 < t[i0] < 0.45 and i1 > rows - 10
    assert steady_window(np.zeros(100), 5) is None


def test_flow_summary_of_a_constant_discharge(rng):
    rows, dt, area_density = 100, 0.01, math.pi * 0.2**2 * 7520
    t = dt * np.arange(1, rows + 1)
    w_f = 30 + rng.normal(0, 3, rows)
    phi = 0.6
    h_s = 1.0 - t * 30 / (area_density * phi)
    table = {"t": t, "W_f": w_f, "h_s": h_s, "phi_bulk": np.full(rows, phi)}
    s = summarize_flow(table, 0.2, 7520, 5)
    assert s["steady"] and s["stationary"]
    assert abs(s["W_f"]["mean"] - 30) < 4 * s["W_f"]["uncertainty"] and s["W_f"]["uncertainty"] < 1
    assert s["W_r"]["mean"] == pytest.approx(30, rel=1e-9)


def random_snapshot(rng, n=50, m=80, k=10):
    particles = {"id": rng.permutation(200)[:n], "species": rng.integers(0, 7, n), "radius": rng.uniform(0.01, 0.02, n),
                 "position": rng.normal(size=(n, 3)), "velocity": rng.normal(size=(n, 3)),
                 "angular_velocity": rng.normal(size=(n, 3)), "orientation": rng.normal(size=(n, 4))}
    def table(rows):
        return {"pair": rng.integers(0, 200, (rows, 2)), "force": rng.normal(size=(rows, 3)),
                "point": rng.normal(size=(rows, 3)), "overlap": rng.uniform(0, 1e-4, rows),
                "spring": rng.normal(size=(rows, 3))}
    return particles, table(m), table(k)


def test_snapshots_round_trip_with_contacts(tmp_path, rng):
    path = tmp_path / "snapshots"
    writer = SnapshotWriter(path, {"config": "x = 1"})
    written = []
    for k in range(3):
        particles, contacts, walls = random_snapshot(rng, m=0 if k == 1 else 80)
        writer.append(0.1 * k, 100 * k, "discharge", particles, contacts, walls)
        written.append((particles, contacts, walls))
    writer.append(0.3, 300, "done", written[0][0])
    assert sorted(p.name for p in path.iterdir()) == [f"{k:06d}.h5" for k in range(4)]  # one file each
    assert [e["time"] for e in list_snapshots(path)] == [0.0, 0.1, 0.2, 0.3]
    for k, (particles, contacts, walls) in enumerate(written):
        s = read_snapshot(path, k)
        assert (s.time, s.step, s.phase) == (0.1 * k, 100 * k, "discharge")
        for name, value in particles.items():
            np.testing.assert_array_equal(getattr(s, name), value)
        for table, ref in ((s.contacts, contacts), (s.wall_contacts, walls)):
            for name, value in ref.items():
                np.testing.assert_array_equal(getattr(table, name), value)
    assert read_snapshot(path).contacts is None
    writer.keep_first(2)
    assert len(list_snapshots(path)) == 2
    with pytest.raises(ValueError, match="is not in .* holds 2: 0 to 1"):
        read_snapshot(path, 5)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="unreadable HDF5"):
        read_snapshot(tmp_path / "junk.h5")
    # a damaged file in a series is left out (and named); the others still read
    (path / "000002.h5").write_bytes(b"garbage")
    series = SnapshotSeries(path)
    assert [e["index"] for e in series.list()] == [0, 1] and "000002.h5" in series.damaged[0]


def test_snapshots_of_the_earlier_single_file_format_still_read(tmp_path, rng):
    """Runs written before kept every snapshot in one snapshots.h5 (format version 1)."""
    particles, contacts, walls = random_snapshot(rng)
    with h5py.File(tmp_path / "snapshots.h5", "w") as f:
        f.attrs["format"], f.attrs["version"], f.attrs["config"] = "siloflow.snapshots", 1, "x = 1"
        root = f.create_group("snapshots")
        for k in range(2):
            g = root.create_group(f"{k:06d}")
            g.attrs["time"], g.attrs["step"], g.attrs["phase"] = 0.5 * k, 10 * k, "discharge"
            for name, value in particles.items():
                g.create_dataset(name, data=value)
            for table, ref in (("contacts", contacts), ("wall_contacts", walls)):
                for name, value in ref.items():
                    g.create_dataset(f"{table}/{name}", data=value)
    for source in (tmp_path, tmp_path / "snapshots.h5"):  # the run directory or the file
        assert [(e["index"], e["time"]) for e in list_snapshots(source)] == [(0, 0.0), (1, 0.5)]
        s = read_snapshot(source, -1)
        assert s.index == 1 and s.step == 10
        np.testing.assert_array_equal(s.position, particles["position"])
        np.testing.assert_array_equal(s.contacts.force, contacts["force"])


def test_vtu_export_reads_back(tmp_path, rng):
    particles, contacts, walls = random_snapshot(rng)
    contacts["pair"] = np.sort(rng.choice(particles["id"], (80, 2)), axis=1)
    SnapshotWriter(tmp_path / "s").append(0.5, 5, "discharge", particles, contacts, walls)
    snapshot = read_snapshot(tmp_path / "s")
    files = snapshot_to_vtu(snapshot, tmp_path / "s.vtu", tmp_path / "c.vtu")
    assert [f.name for f in files] == ["s.vtu", "c.vtu"]
    mesh = meshio.read(tmp_path / "s.vtu")
    np.testing.assert_allclose(mesh.points, particles["position"])
    np.testing.assert_allclose(mesh.point_data["radius"], particles["radius"])
    lines = meshio.read(tmp_path / "c.vtu").cells_dict["line"]
    np.testing.assert_array_equal(particles["id"][lines], contacts["pair"])


def engine_state(rng, steps):
    n, m = 30, 40
    return EngineState(ids=np.arange(n), species=rng.integers(0, 7, n), positions=rng.normal(size=(n, 3)),
                       velocities=rng.normal(size=(n, 3)), angular_velocities=rng.normal(size=(n, 3)),
                       orientations=rng.normal(size=(n, 4)), forces=rng.normal(size=(n, 3)),
                       torques=rng.normal(size=(n, 3)), spring_pairs=rng.integers(0, n, (m, 2)),
                       springs=rng.normal(size=(m, 3)), wall_springs=rng.normal(size=(n, 2, 3)), steps=steps,
                       dt=1e-5, orifice_open=True, removed_mass=0.25, removed_count=3,
                       forces_from_half_step=True, neighbour_capacity=16, history_capacity=8)


def test_checkpoints_round_trip_and_damage_is_refused(tmp_path, rng):
    states = [engine_state(rng, steps) for steps in (100, 200, 300)]
    for s in states:
        write_checkpoint(tmp_path, s, {"phase": "discharge", "steps": s.steps}, keep=2)
    files = sorted(tmp_path.glob("checkpoint-*.npz"))
    assert [f.name for f in files] == ["checkpoint-000000000200.npz", "checkpoint-000000000300.npz"]
    state, run = read_checkpoint(files[-1])
    assert run == {"phase": "discharge", "steps": 300}
    for name in EngineState.ARRAYS:
        np.testing.assert_array_equal(getattr(state, name), getattr(states[-1], name))
    for name in EngineState.SCALARS:
        assert getattr(state, name) == getattr(states[-1], name)

    data = bytearray(files[-1].read_bytes())
    files[-1].write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        read_checkpoint(files[-1])
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside an array
    files[-1].write_bytes(data)
    with pytest.raises(CheckpointError, match="checkpoint .*checkpoint-000000000300.npz"):
        read_checkpoint(files[-1])
    path, state, run, refused = latest_checkpoint(tmp_path)
    assert path == files[0] and run["steps"] == 200 and [r[0] for r in refused] == [files[-1]]
    assert "000300" in refused[0][1] and files[-1].exists()  # looking changes nothing
    set_aside(refused[0][0])
    assert (tmp_path / "checkpoint-000000000300.npz.corrupt").exists()
    bad = dataclasses.replace(states[0], steps=400, velocities=np.full_like(states[0].velocities, np.nan))
    with pytest.raises(CheckpointError, match="step 400 not written: velocities holds a value that is not finite"):
        write_checkpoint(tmp_path, bad, {"phase": "discharge"}, keep=2)
    assert not list(tmp_path.glob("*400*"))
