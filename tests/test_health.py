"""The engine refuses to lose particles and bad input is refused with one line: a particle that
goes through a closed wall stops the run with the cause, an engine without particles steps and
reads back, a gravity too strong for Δt, a non-physical material or a benchmark size that cannot
fit is refused naming the value, and the Python API refuses what the command line refuses."""

import math
import re
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import siloflow as sf
from siloflow.bench import run_bench
from siloflow.cli import main
from siloflow.experiments import ConfigError, config_from_dict
from siloflow.physics.parameters import MAX_GRAVITY_STEP

R = 0.01                          # m
TABLE = sf.SpeciesTable((R,))
SOFT = sf.Material(youngs_modulus=1e8)
R_C = 0.1                         # m


def one_particle(position, velocity, walls, gravity=(0.0, 0.0, 0.0), **kw):
    return sf.Engine([position], radii=[R], species_table=TABLE, material=SOFT, walls=walls,
                     velocities=[velocity], gravity=gravity, threads=1, **kw)


def tiny(**sections):
    data = {"particles": {"count": 400}, "protocol": {"discharge_duration": 0.05, "settle_max_time": 0.1}}
    for name, values in sections.items():
        data[name] = {**data.get(name, {}), **values}
    return data


# ------------------------------------------------------------------ particles through closed walls
def test_a_particle_through_the_closed_plate_in_one_step_stops_the_engine():
    """From 1.5 r above the closed plate to 1.5 r below it in one step (no contact before or
    after): the health check names the plate, the particle and the likely cause."""
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03)
    engine = one_particle([0.05, 0.0, 1.5 * R], [0.0, 0.0, 0.0], walls)
    engine.relocate([0], [[0.05, 0.0, 1.5 * R]], [[0.0, 0.0, -3 * R / engine.dt]])
    engine.step(1)
    assert -2 * R < engine.positions[0, 2] < -R  # between the plate and the outlet
    with pytest.raises(sf.NumericalError) as error:
        engine.check_health()
    line = str(error.value)
    assert "\n" not in line
    assert line.startswith("step 1: particle 0 went through the closed bottom plate")
    assert "impact faster than the contact law was made for" in line and "the fastest particle moves at" in line


def test_a_gravity_that_pushes_particles_through_the_plate_stops_the_engine_naming_it():
    """g = 1e8 m/s² (forced past the refusal): the particles fall through the closed plate and
    below the outlet within the first steps; the step that hands them to the outlet stops."""
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03)
    pos = [[x, 0.0, 2 * R] for x in (-0.05, -0.02, 0.02, 0.05)]
    engine = sf.Engine(pos, radii=[R] * 4, species_table=TABLE, material=SOFT, walls=walls, gravity=(0, 0, -1e8),
                       force_dt=True, threads=1)
    with pytest.raises(sf.NumericalError, match=r"^step \d+: particle \d went through the closed bottom plate and "
                                                r"fell below the outlet .*gravity 1e\+08 m/s\^2 is too strong for the "
                                                r"time step: g Δt² = .* m per step"):
        engine.step(1000)
    assert engine.n == 4  # none was taken out
    with pytest.raises(sf.NumericalError):  # and it stays stopped
        engine.step(1)


def test_a_particle_through_the_cylinder_wall_stops_the_engine():
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03)
    engine = one_particle([R_C - 1.5 * R, 0.0, 0.05], [0.0, 0.0, 0.0], walls)
    engine.relocate([0], [[R_C - 1.5 * R, 0.0, 0.05]], [[3 * R / engine.dt, 0.0, 0.0]])
    engine.step(1)
    with pytest.raises(sf.NumericalError, match=r"^step 1: particle 0 went through the cylinder wall: its centre is "
                                                r"0\.015 m beyond it"):
        engine.check_health()


def test_a_particle_through_the_hopper_cone_stops_the_engine():
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03, hopper_half_angle=45.0)
    z = 0.5 * walls.hopper_height
    cone = 0.03 + z  # ρ of the cone at z (45°)
    start = cone - 1.5 * R * math.sqrt(2)
    engine = one_particle([start, 0.0, z], [0.0, 0.0, 0.0], walls)
    engine.relocate([0], [[start, 0.0, z]], [[3 * R * math.sqrt(2) / engine.dt, 0.0, 0.0]])
    engine.step(1)
    with pytest.raises(sf.NumericalError, match=r"^step 1: particle 0 went through the hopper's cone"):
        engine.check_health()


def test_particles_through_the_open_orifice_are_not_a_blow_up():
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03, orifice_open=True)
    engine = one_particle([0.0, 0.0, 2 * R], [0.0, 0.0, -1.0], walls, gravity=(0.0, 0.0, -10.0))
    engine.check_health()
    engine.run(0.05)
    assert -0.1 < engine.positions[0, 2] < 0  # below the plate, through the hole, above the outlet
    engine.check_health()
    engine.close_orifice()  # below the plate already: not a crossing
    engine.check_health()
    engine.run(0.1)
    assert engine.n == 0  # left through the outlet
    engine.check_health()


def test_a_relocated_particle_is_not_a_crossing():
    """Reinsertion: a particle below the open orifice put back on top, then the orifice closed."""
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03, orifice_open=True)
    engine = one_particle([0.0, 0.0, -2 * R], [0.0, 0.0, 0.0], walls)
    engine.check_health()
    engine.close_orifice()
    engine.relocate([0], [[0.0, 0.0, 0.05]])
    engine.check_health()
    engine.relocate([0], [[0.0, 0.0, -5 * R]])  # and put below again: placed there, not a crossing
    engine.step(1)
    engine.check_health()


def test_a_run_whose_particles_go_through_the_closed_plate_stops_with_one_line(tmp_path):
    """The tiny protocol on 400 particles with g = 8e3 m/s² (accepted, but the gas falls at
    60 m/s): it used to lose half its particles through the closed plate before the overlaps
    were seen; now the first one through stops it."""
    path = tmp_path / "fall.toml"
    path.write_text('preset = "tiny"\n[particles]\ncount = 400\n[numerics]\ngravity = 8e3\n'
                    '[protocol]\ndischarge_duration = 0.05\nsettle_max_time = 0.1\n')
    done = subprocess.run([sys.executable, "-m", "siloflow.cli", "run", str(path), "--out", str(tmp_path / "run"),
                           "--threads", "1", "--plain"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 2, done.stderr[-2000:]
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("siloflow: error:") and "went through the closed bottom plate" in line
    assert "impact faster than the contact law" in line and "the last checkpoint is intact" in line


# ------------------------------------------------------------------ no particles
EMPTY = textwrap.dedent("""
    import numpy as np, siloflow as sf
    r = 0.01
    walls = sf.Silo(cylinder_radius=0.1, orifice_radius=0.03)
    pos = [[x, 0.0, 0.02] for x in (-0.05, 0.0, 0.05)]
    engine = sf.Engine(pos, radii=[r] * 3, species_table=sf.SpeciesTable((r,)), walls=walls, threads=1,
                       material=sf.Material(youngs_modulus=1e8))
    engine.step(5)
    engine.remove(engine.ids)
    engine.step(5)
    engine.run(0.001)
    engine.check_health()
    engine.open_orifice()
    engine.step(5)
    assert engine.n == 0 and engine.positions.shape == (0, 3) and engine.contacts().pairs.shape == (0, 2)
    assert engine.energy() == dict(kinetic_translational=0.0, kinetic_rotational=0.0, gravitational=0.0,
                                   elastic=0.0)
    state = engine.state()
    again = sf.Engine.from_state(state, species_table=engine.species_table, material=engine.material, walls=walls,
                                 threads=1)
    again.step(5)
    again.check_health()
    assert again.n == 0 and again.steps == engine.steps
    print("ok")
""")


def test_an_engine_without_particles_steps_and_reads_back():
    """It used to end in a segfault in the rebuild (the bounding box of no particle is inf … −inf)."""
    done = subprocess.run([sys.executable, "-c", EMPTY], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


# ------------------------------------------------------------------ refused at the start
@pytest.mark.parametrize("gravity", [1e4, 1e8, 1e20, 1e100, 1e308])
def test_a_gravity_too_strong_for_the_time_step_is_refused_by_the_config(gravity):
    with pytest.raises(ConfigError) as error:
        config_from_dict(tiny(numerics={"gravity": gravity}), "fall.toml", preset="tiny")
    line = str(error.value)
    assert "\n" not in line and line.startswith(f"fall.toml: numerics.gravity = {gravity!r} m/s^2: g Δt² = ")
    assert f"more than {MAX_GRAVITY_STEP:g} r_min" in line


def test_the_paper_gravity_is_accepted():
    for preset in ("tiny", "small", "paper"):
        config_from_dict({}, preset=preset)


def test_a_gravity_too_strong_for_the_time_step_is_refused_by_the_engine():
    walls = sf.Silo(cylinder_radius=R_C)
    with pytest.raises(ValueError, match=r"^gravity = \(0, 0, -100000000\.0\): g Δt² = .* r_min"):
        one_particle([0.0, 0.0, 0.05], [0.0, 0.0, 0.0], walls, gravity=(0, 0, -1e8))


@pytest.mark.parametrize("key, value", [("youngs_modulus", 1e308), ("youngs_modulus", 1e14),
                                        ("normal_stiffness", 1e300), ("impact_velocity", 1e200)])
def test_a_non_physical_material_is_refused_with_one_line(key, value):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow on the way
        with pytest.raises(ConfigError) as error:
            config_from_dict(tiny(material={key: value}), "m.toml", preset="tiny")
        with pytest.raises(ValueError, match=f"^material: {key} = {re.escape(repr(value))} .* is not physical"):
            sf.Material(**{key: value})
    assert str(error.value).startswith(f"m.toml: material: {key} = {value!r} ") and "not physical" in str(error.value)


def test_a_benchmark_size_that_cannot_fit_is_refused(capsys):
    with pytest.raises(ValueError, match=r"^bench: size 1,000,000,000,000,000 needs about .* GiB, this machine has"):
        run_bench([10**15], steps=10)
    assert main(["bench", "--sizes", "1e15"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("siloflow: error: bench: size 1,000,000,000,000,000 needs about")
    assert len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------ the Python API
WALLS = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03)
GOOD = dict(positions=[[0.0, 0.0, 0.02], [0.03, 0.0, 0.02]], radii=[R, R], species_table=TABLE, material=SOFT,
            walls=WALLS, threads=1)


@pytest.mark.parametrize("change, message", [
    (dict(radii=[-R, R]), r"^radii: value -0\.01 must be positive"),
    (dict(radii=[math.nan, R]), r"^radii: value nan must be positive"),
    (dict(radii=[-R, R], species_table=None), r"^radii: value -0\.01 must be positive"),
    (dict(radii=[[R, R]]), r"^radii: shape \(1, 2\) should be \(2,\)"),
    (dict(positions=[[0.5, 0.0, 0.02], [0.03, 0.0, 0.02]]), r"^positions: particle 0 is outside the silo, beyond "
                                                            r"the cylinder wall: its centre is 0\.4 m beyond it"),
    (dict(positions=[[0.0, 0.0, -0.5], [0.03, 0.0, 0.02]]), r"^positions: particle 0 is outside the silo, beyond "
                                                            r"the closed bottom plate: its centre is 0\.5 m below it"),
    (dict(positions=[[0.0, math.nan, 0.02], [0.03, 0.0, 0.02]]), r"^positions: value nan is not finite"),
    (dict(positions=[0.0, 0.0, 0.02]), r"^positions: shape \(3,\) should be \(N, 3\)"),
    (dict(positions=[[0.0, 0.0], [0.0, 0.0]]), r"^positions: shape \(2, 2\) should be \(N, 3\)"),
    (dict(velocities=[[0.0, 0.0, math.inf], [0.0, 0.0, 0.0]]), r"^velocities: value inf is not finite"),
    (dict(velocities=[[0.0, 0.0, 0.0]]), r"^velocities: shape \(1, 3\) should be \(2, 3\)"),
    (dict(angular_velocities=[[0.0, 0.0, math.nan], [0.0, 0.0, 0.0]]), r"^angular_velocities: value nan"),
    (dict(dt=0.0), r"dt = 0\.0 must be positive"),
    (dict(dt=-1e-6), r"dt = -1e-06 must be positive"),
    (dict(dt=math.nan), r"dt = nan must be positive"),
    (dict(dt="soon"), r"^dt = 'soon' must be a time step"),
    (dict(gravity=(0.0, 0.0, math.nan)), r"^gravity = \(0\.0, 0\.0, nan\) must be three finite numbers"),
    (dict(gravity=(0.0, 1.0)), r"^gravity = \(0\.0, 1\.0\) must be three finite numbers"),
    (dict(neighbour_capacity=math.nan), r"^neighbour_capacity = nan must be a positive integer"),
])
def test_the_engine_refuses_garbage_naming_the_argument(change, message):
    kw = dict(GOOD, **change)
    with pytest.raises(ValueError, match=message) as error:
        sf.Engine(kw.pop("positions"), **kw)
    assert "\n" not in str(error.value)


def test_particles_below_the_open_orifice_are_accepted():
    """A bed restored mid-discharge has particles below the plate: with the orifice open that is
    their place."""
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03, orifice_open=True)
    engine = one_particle([0.0, 0.0, -0.05], [0.0, 0.0, 0.0], walls)
    engine.check_health()
    assert np.all(np.isfinite(engine.positions))


# ------------------------------------------------------------------ relocate refuses what cannot be placed
def four_in_a_row():
    walls = sf.Silo(cylinder_radius=R_C, orifice_radius=0.03)
    pos = [[x, 0.0, 2 * R] for x in (-0.05, -0.02, 0.02, 0.05)]
    return sf.Engine(pos, radii=[R] * 4, species_table=TABLE, material=SOFT, walls=walls, threads=1)


@pytest.mark.parametrize("ids, positions, message", [
    ([0, 1], [0.0, 0.0, 0.05], r"^positions: shape \(3,\) should be \(2, 3\)"),
    ([0], [[0.0, 0.0, 0.05], [0.0, 0.0, 0.08]], r"^positions: shape \(2, 3\) should be \(1, 3\)"),
    ([0], [[0.02, 0.0, 2 * R]], r"^relocate: the new position of particle 0 lies on particle 2 "),
    ([1], [[0.02 + R, 0.0, 2 * R]], r"^relocate: the new position of particle 1 lies on particle 2 "),
    ([0, 1], [[0.0, 0.0, 0.05], [0.0, 0.0, 0.05 + R]], r"^relocate: the new positions of particles 0 and 1 overlap"),
], ids=["one position for two ids", "two positions for one id", "onto a centre", "half a radius apart",
        "onto each other"])
def test_relocate_refuses_bad_shapes_and_overlaps_at_once(ids, positions, message):
    engine = four_in_a_row()
    before = engine.positions
    with pytest.raises(ValueError, match=message) as error:
        engine.relocate(ids, positions)
    assert "\n" not in str(error.value)
    assert np.array_equal(engine.positions, before)  # nothing moved
    engine.relocate([0], [[0.0, 0.0, 0.05]])  # free space, and touching within the tolerance, are accepted
    engine.relocate([1], [[0.0, 0.0, 0.05 + 1.95 * R]])  # overlapping by 0.05 R
    engine.step(10)
    engine.check_health()
