"""The compiled kernels against the brute-force float64 reference (tests/reference/dem.py)."""

import numpy as np
import pytest
from conftest import dense_random_packing
from reference.dem import ReferenceDEM, forces, system_of
from scipy.spatial.distance import cdist

import siloflow as sf


def packing_in_hopper(n, walls, radii_table, rng):
    """Dense random spheres (as dense_random_packing) inside a hopper silo: the cone from the
    orifice up to the cylinder, and the cylinder above; centres inside, many overlapping a wall."""
    spacing = 0.75 * 2 * max(radii_table)
    reach = int(np.ceil(walls.cylinder_radius / spacing))
    axis = spacing * np.arange(-reach, reach + 1)
    z = -0.4 * spacing + spacing * np.arange(int(np.ceil(4 * n / len(axis) ** 2)) + 4)
    grid = np.stack(np.meshgrid(axis, axis, z, indexing="ij"), -1).reshape(-1, 3)
    grid = grid + spacing * rng.uniform(-0.15, 0.15, grid.shape)
    height = (walls.cylinder_radius - walls.orifice_radius) / np.tan(np.radians(walls.hopper_half_angle))
    wall_radius = walls.orifice_radius + (walls.cylinder_radius - walls.orifice_radius) * np.clip(grid[:, 2] / height,
                                                                                                   0, 1)
    pos = grid[np.hypot(grid[:, 0], grid[:, 1]) < wall_radius][:n]
    assert len(pos) == n
    return pos, rng.choice(np.asarray(radii_table), n)


# (hopper half-angle, orifice open) and the walls a dense packing then touches
GEOMETRIES = {"flat": (0.0, True, {0, 1}), "hopper open": (30.0, True, {0, 2}),
              "hopper closed": (30.0, False, {0, 1, 2})}


def silo_engine(rng, n=300, orifice_open=True, clamp_normal=False, species=None, model="linear", hopper=0.0, **kw):
    species = species or sf.SpeciesTable.paper()
    r_b = species.radius[0]
    walls = sf.Silo(cylinder_radius=4.0 * r_b, orifice_radius=1.5 * r_b, orifice_open=orifice_open,
                    hopper_half_angle=hopper)
    if hopper:
        pos, radii = packing_in_hopper(n, walls, species.radius, rng)
    else:
        pos, radii = dense_random_packing(n, np.array([-3.2, -3.2, -0.6]) * r_b, species.radius, rng)
    vel = rng.normal(0, 0.2, (n, 3))
    omega = rng.normal(0, 20.0, (n, 3))
    material = sf.Material(youngs_modulus=1.2e8, clamp_normal=clamp_normal, contact_model=model)
    return sf.Engine(pos, radii=radii, species_table=species, material=material, walls=walls, velocities=vel,
                     angular_velocities=omega, health_checks=False, **kw)  # a cube of deep overlaps, cut by the walls


def by_key(rows):
    return {(int(a), int(b)): (f, c, o, s) for a, b, f, c, o, s in rows}


def engine_rows(c):
    return by_key(zip(c.pairs[:, 0], c.pairs[:, 1], c.pair_force, c.pair_point, c.pair_overlap, c.pair_spring)), \
        by_key(zip(c.wall_pairs[:, 0], c.wall_pairs[:, 1], c.wall_force, c.wall_point, c.wall_overlap,
                   c.wall_spring))


def assert_same_contacts(engine_contacts, reference_rows, scale_force, scale_length, rtol, springs=True):
    got = engine_contacts
    want = by_key(reference_rows)
    assert set(got) == set(want)
    for key, (f, c, o, s) in want.items():
        gf, gc, go, gs = got[key]
        np.testing.assert_allclose(gf, f, rtol=0, atol=rtol * scale_force)
        np.testing.assert_allclose(gc, c, rtol=0, atol=rtol * scale_length)
        np.testing.assert_allclose(go, o, rtol=0, atol=rtol * scale_length)
        if springs:
            np.testing.assert_allclose(gs, s, rtol=0, atol=rtol * scale_length)


def listed(engine):
    """The engine's neighbour list as an (N, N) matrix by id order: row i, column j when j is in
    i's row (each entry once)."""
    ids, entries = engine.ids, engine.neighbour_list()
    assert np.isin(entries, ids).all()
    got = np.zeros((ids.size, ids.size), bool)
    got[np.searchsorted(ids, entries[:, 0]), np.searchsorted(ids, entries[:, 1])] = True
    assert got.sum() == len(entries)
    return got


def test_neighbour_list_equals_all_pairs_within_cutoff(rng):
    engine = silo_engine(rng, n=400)
    n, ids = engine.n, engine.ids
    pos, r = engine.positions, engine.radii
    dist = cdist(pos, pos)
    np.fill_diagonal(dist, np.inf)
    within = dist < r[:, None] + r[None, :] + engine.skin
    want = within & (ids[:, None] < ids[None, :])  # each pair once, in the row of the lower id
    got = listed(engine)
    assert want.sum() > 2 * n  # dense enough to matter
    np.testing.assert_array_equal(got, want)


PAPER, RATIO_2 = sf.SpeciesTable.paper(), sf.SpeciesTable((1 / 64, 1 / 128))


@pytest.mark.parametrize("species, geometry, model, device", [
    *[(species, geometry, model, "cpu") for model in ("linear", "hertz_mindlin")
      for species, geometry in ((PAPER, "flat"), (RATIO_2, "flat"), (PAPER, "hopper open"), (PAPER, "hopper closed"))],
    (PAPER, "hopper open", "linear", "gpu"), (PAPER, "hopper closed", "hertz_mindlin", "gpu")],
    ids=lambda v: f"{v.count} species" if isinstance(v, sf.SpeciesTable) else str(v))
def test_forces_equal_reference_on_dense_polydisperse_configuration(rng, species, geometry, model, device):
    hopper, orifice_open, touched = GEOMETRIES[geometry]
    engine = silo_engine(rng, species=species, model=model, hopper=hopper, orifice_open=orifice_open, device=device)
    sys = system_of(engine)
    force, torque, _, _, pairs, walls = forces(sys, engine.positions, engine.velocities,
                                               engine.angular_velocities, {}, {}, update=False)
    assert len(pairs) > 300 and {w[1] for w in walls} == touched
    if geometry == "hopper open":  # some touch the orifice rim, the cone's edge
        assert any(w[1] == 2 and np.hypot(*engine.positions[w[0], :2]) < engine.walls.orifice_radius for w in walls)
    # (springs not compared: the engine reports them as stored, the reference after a capped evaluation)
    assert_same_contacts(engine_rows(engine.contacts())[1], walls, np.abs(force).max(), species.radius[-1], 1e-10,
                         springs=False)
    scale = np.abs(force).max()
    np.testing.assert_allclose(engine.forces, force, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(engine.torques, torque, rtol=0, atol=1e-12 * np.abs(torque).max())


@pytest.mark.parametrize("clamp, model, geometry, device", [(False, "linear", "flat", "cpu"),
                                                           (True, "linear", "flat", "cpu"),
                                                           (False, "hertz_mindlin", "flat", "cpu"),
                                                           (False, "hertz_mindlin", "hopper open", "cpu"),
                                                           (True, "linear", "hopper closed", "cpu"),
                                                           (False, "hertz_mindlin", "hopper open", "gpu")])
def test_many_steps_with_history_match_reference(rng, clamp, model, geometry, device):
    species = sf.SpeciesTable.paper()
    hopper, orifice_open, _ = GEOMETRIES[geometry]
    engine = silo_engine(rng, n=150 if device == "cpu" else 100, clamp_normal=clamp, model=model, hopper=hopper,
                         orifice_open=orifice_open, device=device)  # the CUDA simulator is slow
    sys = system_of(engine)
    ref = ReferenceDEM(sys, engine.positions, engine.velocities, engine.angular_velocities)
    for _ in range(60):
        engine.step(1)
        ref.step()
    pairs, walls = engine_rows(engine.contacts())
    force_scale = np.abs(ref.force).max()
    length = species.radius[-1]
    assert any(np.linalg.norm(s) > 0 for *_, s in ref.pairs), "springs must have grown"
    assert_same_contacts(pairs, ref.pairs, force_scale, length, 1e-10)
    assert_same_contacts(walls, ref.walls, force_scale, length, 1e-10)
    np.testing.assert_allclose(engine.positions, ref.pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(engine.forces, ref.force, rtol=0, atol=1e-10 * force_scale)


@pytest.mark.parametrize("device", ["cpu", "gpu"])
def test_a_wall_that_appears_between_builds_is_felt(rng, device):
    """The CPU visits only the walls within reach, marked at each build: closing the hopper's lid
    between builds must mark it at once (the reference sees every wall at every step)."""
    engine = silo_engine(rng, n=150 if device == "cpu" else 100, hopper=30.0, orifice_open=True, device=device)
    sys = system_of(engine)
    ref = ReferenceDEM(sys, engine.positions, engine.velocities, engine.angular_velocities)
    for step in range(40):
        if step == 20:
            rebuilds = engine.rebuilds
            engine.close_orifice()
            sys["silo"] = engine.walls
            assert engine.rebuilds == rebuilds  # (no build in between: the marks are refreshed)
        engine.step(1)
        ref.step()
    assert any(wall == 1 for _, wall, *_ in ref.walls), "the lid must be touched"
    pairs, walls = engine_rows(engine.contacts())
    force_scale = np.abs(ref.force).max()
    assert_same_contacts(walls, ref.walls, force_scale, engine.species_table.radius[-1], 1e-10)
    np.testing.assert_allclose(engine.forces, ref.force, rtol=0, atol=1e-10 * force_scale)


def test_removed_particles_leave_the_list_and_the_forces(rng):
    """A removal is cut off in the rebuild's own sort: the list is then every pair within the
    cutoff among those left, no spring names a removed particle, and the steps that follow are
    the reference's without them."""
    engine = silo_engine(rng, n=300)
    engine.step(20)  # springs
    gone = rng.choice(engine.ids, 50, replace=False)
    engine.remove(gone)
    np.testing.assert_array_equal(engine.ids, np.setdiff1d(np.arange(300), gone))
    a, n = engine.backend.arrays, engine.n  # (the CPU's slot bookkeeping)
    assert n == 250 and np.all(a.slot_of[gone] == -1) and np.all(a.slot_of[a.ids[:n]] == np.arange(n))
    ids, r = engine.ids, engine.radii
    dist = cdist(engine.positions, engine.positions)
    np.fill_diagonal(dist, np.inf)
    want = (dist < r[:, None] + r[None, :] + engine.skin) & (ids[:, None] < ids[None, :])
    np.testing.assert_array_equal(listed(engine), want)
    pairs, springs = engine.springs()
    assert len(pairs) > 100 and not set(pairs.ravel().tolist()) & set(gone.tolist())

    ref = ReferenceDEM(system_of(engine), engine.positions, engine.velocities, engine.angular_velocities)
    ref.force, ref.torque = engine.forces, engine.torques  # (those of the step they left in)
    ref.springs = {(int(i), int(j)): s for (i, j), s in zip(pairs, springs)}
    wall_springs = engine.wall_springs
    ref.wall_springs = {(int(engine.ids[k]), w): wall_springs[k, w] for k in range(n)
                        for w in range(wall_springs.shape[1]) if wall_springs[k, w].any()}
    for _ in range(30):
        engine.step(1)
        ref.step()
    force_scale = np.abs(ref.force).max()
    length = engine.species_table.radius[-1]
    pair_rows, wall_rows = engine_rows(engine.contacts())
    assert_same_contacts(pair_rows, ref.pairs, force_scale, length, 1e-10)
    np.testing.assert_allclose(engine.positions, ref.pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(engine.forces, ref.force, rtol=0, atol=1e-10 * force_scale)
