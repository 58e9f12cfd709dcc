"""The silo benchmark (``siloflow bench``) and its LIGGGHTS twin: problem, beds, rows, peer input."""

import json
import math
import re
import shutil

import numpy as np
import pytest

from siloflow import cli
from siloflow import bench
from siloflow.bench import liggghts as peer
from siloflow.physics.parameters import collision_time

N = 500  # two or three layers: a bed that settles in seconds


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("bench-cache")


@pytest.fixture(scope="module")
def bed(cache):
    return bench.settled_bed(N, cache)


@pytest.fixture(scope="module")
def flow(cache, bed):
    return bench.discharging_bed(N, cache)


def test_problem_is_the_documented_one():
    problem = bench.BenchProblem.standard()
    table = problem.table
    r_b = problem.big_radius
    assert problem.walls.cylinder_radius == pytest.approx(16 * r_b)
    assert problem.walls.orifice_radius == pytest.approx(5 * r_b)
    # one k_n for every pair and wall; Δt = t_c/50 of the lightest pair
    assert np.ptp(table.k_n) == 0 and np.all(table.wall_k_n == table.k_n[0, 0])
    assert table.k_n[0, 0] == pytest.approx(2.11e5, rel=1e-3)
    lightest = problem.species.mass.min() / 2
    assert collision_time(table.k_n[0, 0], lightest) / 50 == pytest.approx(1e-5, rel=1e-12)
    assert table.time_step() == pytest.approx(1e-5, rel=1e-12)
    np.testing.assert_allclose(table.k_t, 2 / 7 * table.k_n)
    np.testing.assert_allclose(table.mu, 0.5)
    # e_n = 0.88 for every pair: γ_n = √(4 m k) / √(1 + (π/ln e)²)
    expected = np.sqrt(4 * table.pair_mass * table.k_n) / np.sqrt(1 + (np.pi / np.log(0.88)) ** 2)
    np.testing.assert_allclose(table.gamma_n, expected)
    assert problem.skin == pytest.approx(0.2 * min(problem.species.radius))


def test_settled_bed_is_settled_inside_the_silo_and_cached(bed, cache):
    positions, radii = bed.positions, bed.radii
    problem = bench.BenchProblem.standard()
    assert positions.shape == (N, 3) and set(np.unique(radii)) <= set(problem.species.radii)
    rho = np.hypot(positions[:, 0], positions[:, 1])
    assert np.all(rho + radii <= problem.walls.cylinder_radius * (1 + 1e-3))
    assert np.all(positions[:, 2] - radii > -1e-3 * problem.big_radius)
    assert not bed.orifice_open and bed.velocities is None
    engine = problem.engine(bed)
    assert engine.n == N and len(engine.contacts().pairs) > N // 2  # resting on each other, not a gas
    # at rest from these positions the bed barely moves: E_kin after 0.01 s ≪ E_pot
    engine.run(0.01)
    e = engine.energy()
    assert (e["kinetic_translational"] + e["kinetic_rotational"]) < 1e-4 * e["gravitational"]
    path = cache / "bench" / f"bed-{N}-seed1.npz"
    stamp = path.stat().st_mtime_ns
    again = bench.settled_bed(N, cache)
    assert path.stat().st_mtime_ns == stamp  # read back, not remade
    np.testing.assert_array_equal(again.positions, positions)


def test_discharging_bed_is_the_settled_bed_flowing(bed, flow):
    problem = bench.BenchProblem.standard()
    assert flow.orifice_open and flow.n <= N and flow.velocities.shape == (flow.n, 3)
    assert set(np.unique(flow.radii)) <= set(problem.species.radii)
    rho = np.hypot(flow.positions[:, 0], flow.positions[:, 1])
    # 0.2 s after the opening the particles above the orifice fall, those far from it still rest
    above = (rho < problem.walls.orifice_radius) & (flow.positions[:, 2] < 4 * problem.big_radius)
    far = rho > problem.walls.cylinder_radius - 2 * problem.big_radius
    assert -flow.velocities[above, 2].mean() > 0.3
    assert np.abs(flow.velocities[far]).max() < 0.3 * -flow.velocities[above, 2].mean()


def test_rows_count_particle_steps_and_what_left(bed, flow, cache):
    rows = bench.run_bench([N], steps=60, repeats=2, cache=cache, threads=[1], tuned=False)
    assert [(r["phase"], r["repeat"]) for r in rows] == [("settled bed", 0), ("discharge", 0),
                                                          ("settled bed", 1), ("discharge", 1)]
    for r in rows:
        assert r["code"] == "siloflow" and r["steps"] == 60 and r["workers"] == 1
        assert r["threads"] == 1 and r["thread_steps"] == {1: 60}
        assert r["n"] == (N if r["phase"] == "settled bed" else flow.n)
        # each call's particles count as the mean of its start and end: between the particles
        # at the end and at the start (equal to their mean only if none left, or all in one call)
        rate = r["steps"] / r["wall_s"]
        assert r["particles_end"] * rate * (1 - 1e-12) <= r["psps"] <= r["n"] * rate * (1 + 1e-12)
        if r["particles_end"] == r["n"]:
            assert r["psps"] == pytest.approx(r["particles"] * rate)
        assert 0 < r["particles_end"] <= r["n"] and r["memory_mib"] > 0 and r["rebuilds"] >= 0
        assert math.isfinite(r["kinetic_energy"])
    bed_row, discharge_row = rows[:2]
    assert bed_row["particles_end"] == N
    # the discharge moves: far more kinetic energy than the closed bed
    assert discharge_row["kinetic_energy"] > 100 * bed_row["kinetic_energy"]
    assert rows[2:] == [dict(r, repeat=1, psps=q["psps"], wall_s=q["wall_s"], peak_rss_mib=q["peak_rss_mib"])
                        for r, q in zip(rows[:2], rows[2:])]  # a repeat starts from the same bed
    assert bench.ratios(rows) == []  # no peer, no ratio
    fake = [dict(r, code="liggghts", psps=r["psps"] / 2) for r in rows] + rows
    for ratio in bench.ratios(fake):
        assert ratio["peer"] == "liggghts" and ratio["ratios"] == {"siloflow 1t": pytest.approx(2.0)}


def test_plate_mesh_covers_the_plate_but_the_hole():
    def area(stl):
        vertices = [list(map(float, line.split()[1:])) for line in stl.splitlines() if line.startswith("vertex")]
        tri = np.array(vertices).reshape(-1, 3, 3)
        assert np.all(tri[:, :, 2] == 0)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        assert np.all(cross[:, 2] > 0)  # every facet counter-clockwise seen from above: normal +z
        return 0.5 * cross[:, 2].sum()

    half, hole, segments = 0.3, 0.08, 96
    polygon = 0.5 * segments * hole**2 * math.sin(2 * math.pi / segments)  # vertices on the circle
    assert area(peer.plate_stl(half, hole, segments)) == pytest.approx((2 * half) ** 2 - polygon, rel=1e-9)


def test_liggghts_input_carries_the_same_problem(flow, tmp_path):
    positions, radii = flow.positions, flow.radii
    problem = bench.BenchProblem.standard()
    s = problem.species.count
    law = peer.law_matrices(problem)
    table = problem.table
    for name, (pair, wall) in {"kn": (table.k_n, table.wall_k_n), "gamman_abs": (table.gamma_n, table.wall_gamma_n),
                               "gammat_abs": (table.gamma_t, table.wall_gamma_t), "kt": (table.k_t, table.wall_k_t),
                               "coefficientFriction": (table.mu, table.wall_mu)}.items():
        m = law[name]
        assert m.shape == (s + 1, s + 1)
        np.testing.assert_array_equal(m, m.T)
        np.testing.assert_array_equal(m[:s, :s], pair)
        np.testing.assert_array_equal(m[:s, s], wall[1])
    script = peer.input_script(problem, 500, "discharge", True, s + 1)
    assert f"timestep {problem.dt:.9g}" in script and f"neighbor {problem.skin:.9g} bin" in script
    assert "neigh_modify delay 0" in script and "gravity 10.0 vector 0.0 0.0 -1.0" in script
    assert "plate_open.stl" in script and script.rstrip().endswith("run 500")
    closed = peer.input_script(problem, 500, "settled bed", False, s + 1)
    assert "zplane 0.0" in closed and ".stl" not in closed
    peer.write_data(tmp_path / "bed.data", flow, problem, 1.0)
    lines = (tmp_path / "bed.data").read_text().splitlines()
    a, v = lines.index("Atoms"), lines.index("Velocities")
    atoms = np.array([list(map(float, line.split())) for line in lines[a + 2:v - 1]])
    velocities = np.array([list(map(float, line.split())) for line in lines[v + 2:]])
    assert atoms.shape == (flow.n, 7) and velocities.shape == (flow.n, 7)
    np.testing.assert_array_equal(atoms[:, 2], 2 * radii)  # 17 digits: exact
    np.testing.assert_array_equal(atoms[:, 4:], positions)
    np.testing.assert_array_equal(velocities[:, 1:4], flow.velocities)
    np.testing.assert_array_equal(velocities[:, 4:], flow.angular_velocities)
    np.testing.assert_array_equal(atoms[:, 1] - 1, problem.species.index_of(radii))
    assert f"{problem.outlet_z:.9g} 1 zlo zhi" in lines


LOG = """\
Setting up run at Mon Dec 14 01:01:38 2026
Memory usage per processor = 9.70708 Mbytes
    Step    Atoms         KinEng          c_rke
      10     1000      1.7675924   0.1
    2010      998      2.4003759   0.2
Loop time of 0.5 on 2 procs for 2000 steps with 998 atoms, finish time Mon Dec 14 01:01:39 2026
Neighbor list builds = 7
siloflow-phase discharge
Memory usage per processor = 10 Mbytes
    Step    Atoms         KinEng          c_rke
    2010      998      2.4003759   0.2
    2510      990      3.0   0.5
Loop time of 0.25 on 2 procs for 500 steps with 990 atoms, finish time Mon Dec 14 01:01:39 2026
Neighbor list builds = 3
"""


def test_liggghts_log_is_read_per_marked_run():
    rows = peer.parse_log(LOG, 1000)
    assert len(rows) == 1
    row = rows[0]
    assert row["phase"] == "discharge" and row["particles"] == 994 and row["particles_end"] == 990
    assert row["psps"] == pytest.approx(994 * 500 / 0.25)
    assert row["rebuilds"] == 3 and row["memory_mib"] == 20 and row["kinetic_energy"] == pytest.approx(3.5)


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="LIGGGHTS is not installed (Debian package liggghts)")
def test_liggghts_runs_the_same_motion(bed, flow, cache, tmp_path):
    rows = bench.run_bench([N], steps=200, peer="liggghts", cache=cache, workdir=tmp_path)
    by = {(r["code"], r["phase"]): r for r in rows}
    for phase in bench.PHASES:
        ours, theirs = by["siloflow", phase], by["liggghts", phase]
        assert theirs["steps"] == 200 and theirs["workers"] == 2 and theirs["n"] == ours["n"]
        assert abs(theirs["particles_end"] - ours["particles_end"]) <= 2
        # the same bed under the same law: the same kinetic energy after the same steps (LIGGGHTS
        # removes a particle past the outlet at its next neighbour build, and its orifice is a 96-gon)
        assert theirs["kinetic_energy"] == pytest.approx(ours["kinetic_energy"], rel=0.02)
    (ratio_bed, ratio_discharge) = bench.ratios(rows)
    assert ratio_bed["peer"] == "liggghts" and ratio_bed["ratios"]["siloflow"] > 0


def test_tuned_and_fixed_thread_counts_alternate_and_are_compared(bed, flow, cache):
    rows = bench.run_bench([N], steps=40, cache=cache, threads=[1, 2], phases=["settled bed"])
    assert [(bench.variant(r), r["threads"]) for r in rows] == [("siloflow", None), ("siloflow 1t", 1),
                                                                  ("siloflow 2t", 2)]
    tuned = rows[0]
    assert sum(tuned["thread_steps"].values()) == 40 and set(tuned["thread_steps"]) <= {1, 2}
    (summary,) = bench.ratios(rows)
    assert summary["peer"] is None and summary["ratios"] == {}
    assert summary["speedups"]["siloflow 1t"] == 1.0
    assert summary["speedups"]["siloflow 2t"] == pytest.approx(rows[2]["psps"] / rows[1]["psps"])


def test_cli_bench_json_and_errors(cache, capsys, monkeypatch):
    failing = shutil.which("false")  # a "LIGGGHTS" that exits with status 1 and writes no log
    monkeypatch.setenv("SILOFLOW_CACHE", str(cache))
    assert cli.main(["bench", "--sizes", str(N), "--steps", "30", "--json", "--threads", "1"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    rows = [r for r in lines if r.get("kind") != "ratio"]
    assert [(r["phase"], r["threads"]) for r in rows] == [(phase, t) for t in (None, 1) for phase in bench.PHASES]
    assert [r["phase"] for r in lines if r.get("kind") == "ratio"] == list(bench.PHASES)
    monkeypatch.setattr(peer.shutil, "which", lambda name: None)
    assert cli.main(["bench", "--sizes", str(N), "--steps", "30", "--peer", "liggghts"]) == 0
    captured = capsys.readouterr()
    assert "LIGGGHTS (liggghts) is not installed" in captured.err
    assert "settled bed" in captured.out and "liggghts" not in captured.out
    for argv, message in ((["bench", "--sizes", "0"], "'0' is not a number of particles"),
                          (["bench", "--sizes", "ten"], "'ten' is not a number of particles")):
        assert cli.main(argv) == 2  # a usage error: one line, as every refusal
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert message in line
    assert cli.main(["bench", "--sizes", str(N), "--steps", "0"]) == 2
    assert "--steps 0: must be a whole number, at least 1" in capsys.readouterr().err
    assert cli.main(["bench", "--sizes", str(N), "--threads", "1,0"]) == 2
    assert "--threads 0: must be a whole number" in capsys.readouterr().err
    monkeypatch.setattr(peer, "find_liggghts", lambda: (failing, failing))
    assert cli.main(["bench", "--sizes", str(N), "--steps", "30", "--peer", "liggghts"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "LIGGGHTS failed in" in err[-1] and "exit status 1" in err[-1]


def test_hopper_mesh_is_the_cone_and_cylinder_facing_inward():
    problem = bench.hopper_problem()
    silo, top = problem.walls, 1.0
    facets = re.findall(r"facet normal (\S+) (\S+) (\S+)\nouter loop\nvertex (.*)\nvertex (.*)\nvertex (.*)\n",
                        peer.hopper_stl(silo, top, segments=720))
    area, inward = 0.0, 0
    for *normal, a, b, c in facets:
        a, b, c = (np.array(v.split(), dtype=float) for v in (a, b, c))
        area += 0.5 * np.linalg.norm(np.cross(b - a, c - a))
        centre = (a + b + c) / 3
        inward += np.dot(np.array(normal, dtype=float), [-centre[0], -centre[1], 0.0]) > 0
    slant = math.hypot(silo.cylinder_radius - silo.orifice_radius, silo.hopper_height)
    cone = math.pi * (silo.cylinder_radius + silo.orifice_radius) * slant
    cylinder = 2 * math.pi * silo.cylinder_radius * (top - silo.hopper_height)
    assert area == pytest.approx(cone + cylinder, rel=1e-4) and inward == len(facets) == 4 * 720
    script = peer.hertz_input_script(problem.material, problem.dt, problem.skin, 200, 8)
    assert "model hertz tangential history" in script and "youngsModulus peratomtype " + "120000000 " * 7 in script


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="LIGGGHTS is not installed (Debian package liggghts)")
def test_liggghts_hertz_mindlin_hopper_runs_the_same_motion(bed, cache, tmp_path):
    """Hertz–Mindlin in the hopper from the same discharging bed: LIGGGHTS's `hertz` with the cone
    as a mesh, siloflow with its analytic cone (benchmarks/liggghts_hopper.py at N = 20,000)."""
    result = peer.compare_hopper(N, 200, tmp_path, cache)
    assert result["kinetic_liggghts"] == pytest.approx(result["kinetic_siloflow"], rel=0.03)
    assert result["left_siloflow"] == result["left_liggghts"] and len(result["left_siloflow"]) > 0
