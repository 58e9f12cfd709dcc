"""The compiled kernels against the brute-force float64 reference (tests/reference/dem.py)."""

import numpy as np
import pytest
from conftest import dense_random_packing
from reference.dem import ReferenceDEM, forces, system_of
from scipy.spatial.distance import cdist

import siloflow as sf


def silo_engine(rng, n=300, orifice_open=True, clamp_normal=False, species=None, **kw):
    species = species or sf.SpeciesTable.paper()
    r_b = species.radius[0]
    pos, radii = dense_random_packing(n, np.array([-3.2, -3.2, -0.6]) * r_b, species.radius, rng)
    walls = sf.Silo(cylinder_radius=4.0 * r_b, orifice_radius=1.5 * r_b, orifice_open=orifice_open)
    vel = rng.normal(0, 0.2, (n, 3))
    omega = rng.normal(0, 20.0, (n, 3))
    material = sf.Material(youngs_modulus=1.2e8, clamp_normal=clamp_normal)
    return sf.Engine(pos, radii=radii, species_table=species, material=material, walls=walls, velocities=vel,
                     angular_velocities=omega, health_checks=False, **kw)  # a cube of deep overlaps, cut by the walls


def by_key(rows):
    return {(int(a), int(b)): (f, c, o, s) for a, b, f, c, o, s in rows}


def engine_rows(c):
    return by_key(zip(c.pairs[:, 0], c.pairs[:, 1], c.pair_force, c.pair_point, c.pair_overlap, c.pair_spring)), \
        by_key(zip(c.wall_pairs[:, 0], c.wall_pairs[:, 1], c.wall_force, c.wall_point, c.wall_overlap,
                   c.wall_spring))


def assert_same_contacts(engine_contacts, reference_rows, scale_force, scale_length, rtol):
    got = engine_contacts
    want = by_key(reference_rows)
    assert set(got) == set(want)
    for key, (f, c, o, s) in want.items():
        gf, gc, go, gs = got[key]
        np.testing.assert_allclose(gf, f, rtol=0, atol=rtol * scale_force)
        np.testing.assert_allclose(gc, c, rtol=0, atol=rtol * scale_length)
        np.testing.assert_allclose(go, o, rtol=0, atol=rtol * scale_length)
        np.testing.assert_allclose(gs, s, rtol=0, atol=rtol * scale_length)


def test_neighbour_list_equals_all_pairs_within_cutoff(rng):
    engine = silo_engine(rng, n=400)
    a = engine._arrays
    n = engine.n
    pos = a.pos[:n]
    r = engine.species_table.radii[a.species[:n]]
    dist = cdist(pos, pos)
    np.fill_diagonal(dist, np.inf)
    within = dist < r[:, None] + r[None, :] + engine.skin
    ids = a.ids[:n]
    want = within & (ids[:, None] < ids[None, :])  # each pair once, in the row of the lower id
    got = np.zeros_like(want)
    for i in range(n):
        got[i, a.nbr[i, : a.nbr_count[i]]] = True
    assert want.sum() > 2 * n  # dense enough to matter
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("species", [sf.SpeciesTable.paper(), sf.SpeciesTable((1 / 64, 1 / 128))],
                         ids=["paper 16:9", "ratio 2"])
def test_forces_equal_reference_on_dense_polydisperse_configuration(rng, species):
    engine = silo_engine(rng, species=species)
    sys = system_of(engine)
    force, torque, _, _, pairs, walls = forces(sys, engine.positions, engine.velocities,
                                               engine.angular_velocities, {}, {}, update=False)
    assert len(pairs) > 300 and {w[1] for w in walls} == {0, 1}
    scale = np.abs(force).max()
    np.testing.assert_allclose(engine.forces, force, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(engine.torques, torque, rtol=0, atol=1e-12 * np.abs(torque).max())


@pytest.mark.parametrize("clamp", [False, True])
def test_many_steps_with_history_match_reference(rng, clamp):
    species = sf.SpeciesTable.paper()
    engine = silo_engine(rng, n=150, clamp_normal=clamp)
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
