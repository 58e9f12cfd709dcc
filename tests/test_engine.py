"""Engine contracts: storage growth, threads, outlet hand-over, containment, input errors."""

import numba
import numpy as np
import pytest
from conftest import dense_random_packing, gas_in_cylinder

import siloflow as sf


def settling_silo(rng, n=300, **kw):
    species = sf.SpeciesTable.paper()
    r_b = species.radius[0]
    pos, radii = gas_in_cylinder(n, 8 * r_b, species.radius, rng, spacing_factor=1.05)
    walls = sf.Silo(cylinder_radius=8 * r_b, orifice_radius=3 * r_b)
    return sf.Engine(pos, radii=radii, species_table=species, material=sf.Material(youngs_modulus=1.2e8),
                     walls=walls, velocities=rng.normal(0, 0.3, (n, 3)), **kw)


def state(engine):
    c = engine.contacts()
    return [engine.positions, engine.velocities, engine.angular_velocities, engine.forces, c.pairs,
            c.pair_force, c.pair_spring, c.wall_spring]


def test_small_capacities_grow_without_losing_contacts(rng):
    seed = rng.integers(1 << 30)
    roomy = settling_silo(np.random.default_rng(seed))
    tight = settling_silo(np.random.default_rng(seed), neighbour_capacity=1)
    for _ in range(5):
        roomy.step(8000)
        tight.step(8000)
    assert tight.capacities["neighbours"] > 1
    assert len(tight.contacts().pairs) > tight.n // 2
    for a, b in zip(state(roomy), state(tight)):
        np.testing.assert_array_equal(a, b)


def test_result_does_not_depend_on_thread_count(rng):
    """1 thread, 2 threads, and the tuner, whose trials switch between them every few dozen steps."""
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs 2 threads")
    seed = rng.integers(1 << 30)
    one, two, tuned = (settling_silo(np.random.default_rng(seed), threads=t) for t in (1, 2, None))
    for engine in (one, two, tuned):
        engine.step(1500)
    assert one.thread_steps == {1: 1500} and two.thread_steps == {2: 1500}
    assert sorted(tuned.thread_steps) == [1, 2] and sum(tuned.thread_steps.values()) == 1500
    for engine in (two, tuned):
        for a, b in zip(state(one), state(engine)):
            np.testing.assert_array_equal(a, b)


def test_settling_bed_stays_inside_closed_silo(rng):
    engine = settling_silo(rng, n=400)
    r_c = engine.walls.cylinder_radius
    for _ in range(40):
        engine.step(1000)
        pos = engine.positions
        assert pos[:, 2].min() > 0
        assert np.hypot(pos[:, 0], pos[:, 1]).max() < r_c
    assert engine.n == 400
    # the bed rests on the plate
    assert len(engine.contacts().wall_pairs) > 20


def test_particles_below_outlet_are_handed_to_the_caller(rng):
    engine = settling_silo(rng, n=300)
    engine.step(30000)
    engine.open_orifice()
    seen = []

    def keep_count(eng, ids):
        assert np.all(eng.positions[np.searchsorted(eng.ids, ids), 2] < eng.outlet_z)
        seen.extend(ids.tolist())
        eng.remove(ids)

    total_mass = engine.masses.sum()
    while len(seen) < 10 and engine.time < 1.0:
        engine.run(0.05, on_outlet=keep_count)
    assert len(seen) >= 10 and len(set(seen)) == len(seen)
    assert engine.n == 300 - len(seen)
    assert engine.removed_mass + engine.masses.sum() == pytest.approx(total_mass, rel=1e-12)
    assert not set(seen) & set(engine.ids.tolist())


def test_relocated_particles_restart_at_rest_without_springs(rng):
    engine = settling_silo(rng, n=300)
    engine.step(30000)
    engine.open_orifice()

    def reinsert(eng, ids):
        top = eng.positions[:, 2].max() + 3 * max(eng.species_table.radius)
        new = np.array([[0.0, 0.0, top + 2.5 * k * max(eng.species_table.radius)] for k in range(len(ids))])
        eng.relocate(ids, new)

    engine.run(0.3, on_outlet=reinsert)
    assert engine.n == 300
    c = engine.contacts()
    assert np.all(engine.positions[:, 2] > engine.outlet_z)
    # each spring is stored once, in the row of the pair's lower id, and only for touching pairs
    a = engine.backend.arrays  # the CPU's storage
    touching = {tuple(p) for p in c.pairs}
    # (the whole row: a slot past the row's end must not keep a stale spring; a slot names its
    # neighbour and holds a spring when ξ ≠ 0)
    stored = [(int(a.ids[row]), int(a.hist_partner[row, h])) for row in range(engine.n)
              for h in range(a.hist_partner.shape[1]) if np.any(a.hist_xi[row, h] != 0.0)]
    assert set(stored) <= touching and all(i < j for i, j in stored) and len(set(stored)) == len(stored)
    assert all(a.hist_partner[row, a.hist_count[row]:].max(initial=-1) == -1 for row in range(engine.n))
    assert all(not a.hist_xi[row, a.hist_count[row]:].any() for row in range(engine.n))
    assert {tuple(p) for p in engine.state().spring_pairs} == touching
    assert len(c.pairs) > 0


@pytest.mark.parametrize("kwargs, message", [
    (dict(positions=[[0, 0, np.nan]], radii=[0.01]), "nan"),
    (dict(positions=[[0, 0]], radii=[0.01]), "shape"),
    (dict(positions=[[0, 0, 0]], radii=[-0.01]), "-0.01"),
    (dict(positions=[[0, 0, 0]], species=[3], species_table=sf.SpeciesTable((0.01,))), "index 3"),
    (dict(positions=[[0, 0, 0]], radii=[0.02], species_table=sf.SpeciesTable((0.01,))), "0.02"),
    (dict(positions=[[0, 0, 0]], radii=[0.01], dt=1.0), "dt = 1"),
    (dict(positions=[[0, 0, 0]], radii=[0.01], skin=0.0), "skin = 0.0"),
    (dict(positions=[[0, 0, 0]], radii=[0.01], velocities=[[0, 0]]), "velocities"),
])
def test_bad_input_is_refused_with_the_offending_value(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        sf.Engine(**kwargs)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("make, message", [
    (lambda: sf.Silo(cylinder_radius=0.1, orifice_radius=0.2), "orifice_radius = 0.2"),
    (lambda: sf.Silo(cylinder_radius=-1.0), "cylinder_radius = -1.0"),
    (lambda: sf.Material(restitution=1.5), "restitution = 1.5"),
    (lambda: sf.Material(friction=-0.1), "friction = -0.1"),
    (lambda: sf.SpeciesTable((0.01, 0.0)), "0.0"),
])
def test_bad_parameters_are_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_warns_for_a_coarse_time_step():
    probe = sf.Engine([[0, 0, 0]], radii=[0.01], material=sf.Material(youngs_modulus=1e8))
    t_c = probe.table.collision_time()
    with pytest.warns(UserWarning, match="t_c/20"):
        sf.Engine([[0, 0, 0]], radii=[0.01], material=sf.Material(youngs_modulus=1e8), dt=t_c / 10)
    with pytest.raises(ValueError, match="t_c/5"):
        sf.Engine([[0, 0, 0]], radii=[0.01], material=sf.Material(youngs_modulus=1e8), dt=t_c / 2)
    with pytest.warns(UserWarning):
        sf.Engine([[0, 0, 0]], radii=[0.01], material=sf.Material(youngs_modulus=1e8), dt=t_c / 2, force_dt=True)


def test_removing_unknown_ids_is_refused(rng):
    engine = settling_silo(rng, n=50)
    with pytest.raises(ValueError, match="id 50"):
        engine.remove([50])
    engine.remove([3])
    with pytest.raises(ValueError, match="id 3"):
        engine.remove([3])


def test_arrays_are_returned_in_id_order(rng):
    species = sf.SpeciesTable.paper()
    pos, radii = dense_random_packing(200, np.zeros(3), species.radius, rng, fraction=1.2)
    engine = sf.Engine(pos, radii=radii, species_table=species, material=sf.Material(youngs_modulus=1e8),
                       gravity=(0, 0, 0))
    assert engine.backend.read("ids").tolist() != list(range(200))  # internally sorted by cell
    np.testing.assert_array_equal(engine.positions, pos)
    np.testing.assert_array_equal(engine.radii, radii)


def test_restored_state_continues_bitwise(rng):
    """state() → from_state() mid-discharge, after removals and a size change: both runs agree exactly."""
    engine = settling_silo(rng, n=400)
    engine.step(6000)
    shrink = engine.ids[::3]
    engine.set_species(shrink, np.full(shrink.size, engine.species_table.count - 1))
    engine.open_orifice()
    engine.step(25000)
    saved = engine.state()
    assert engine.removed_count > 0 and len(saved.spring_pairs) > 50 and np.abs(saved.springs).max() > 0
    restored = sf.Engine.from_state(saved, species_table=engine.species_table, material=engine.material,
                                    walls=engine.walls)
    assert restored.walls.orifice_open and restored.time == engine.time
    for a, b in zip(state(engine), state(restored)):
        np.testing.assert_array_equal(a, b)
    engine.step(3000)
    restored.step(3000)
    assert restored.removed_count == engine.removed_count
    np.testing.assert_array_equal(engine.ids, restored.ids)
    for a, b in zip(state(engine), state(restored)):
        np.testing.assert_array_equal(a, b)


def test_set_species_changes_masses_and_keeps_touching_springs(rng):
    engine = settling_silo(rng, n=200)
    engine.step(4000)
    ids = engine.ids[:50]
    engine.set_species(ids[::-1], np.arange(50)[::-1] % engine.species_table.count)
    np.testing.assert_array_equal(engine.species[:50], np.arange(50) % engine.species_table.count)
    np.testing.assert_allclose(engine.masses[:50], engine.species_table.mass[np.arange(50) % 7])
    with pytest.raises(ValueError, match="index 9"):
        engine.set_species([0], [9])
