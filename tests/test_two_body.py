"""Two-body analytics of the contact law: restitution, contact time, oblique impacts."""

import math

import numpy as np
import pytest

import siloflow as sf
from siloflow.physics.parameters import collision_time

R_BIG = 0.01
R_SMALL = 0.006


def linear_contact_time(k, m_eff, gamma):
    """Duration of a linear spring-dashpot contact: π / √(k/m − (γ/2m)²)."""
    return math.pi / math.sqrt(k / m_eff - (gamma / (2 * m_eff)) ** 2)


def collide(radii, walls, x0, v0, material, steps_per_contact=1000, gravity=(0.0, 0.0, 0.0)):
    """Run until the bodies separate; return the engine and the number of steps in contact."""
    species = sf.SpeciesTable(tuple(sorted(set(radii), reverse=True)))
    probe = sf.Engine(x0, radii=radii, species_table=species, material=material, walls=walls)
    dt = probe.table.collision_time() / steps_per_contact
    engine = sf.Engine(x0, radii=radii, species_table=species, material=material, walls=walls, velocities=v0,
                       dt=dt, gravity=gravity)
    in_contact = 0
    touched = False
    for _ in range(200 * steps_per_contact):
        engine.step(1)
        c = engine.contacts()
        touching = len(c.pairs) + len(c.wall_pairs) > 0
        in_contact += touching
        touched |= touching
        if touched and not touching:
            return engine, in_contact
    raise AssertionError("the bodies did not separate")


@pytest.mark.parametrize("radii", [(R_BIG, R_BIG), (R_BIG, R_SMALL)])
def test_head_on_pair_restitution_and_contact_time(radii):
    material = sf.Material(youngs_modulus=1e8)
    gap = 1e-5
    x0 = [[0, 0, 0], [radii[0] + radii[1] + gap, 0, 0]]
    v0 = [[0.5, 0, 0], [-0.5, 0, 0]]
    engine, steps = collide(list(radii), None, x0, v0, material)
    v = engine.velocities
    restitution = (v[1, 0] - v[0, 0]) / 1.0
    assert restitution == pytest.approx(0.88, rel=2e-3)
    species = engine.species
    k = engine.table.k_n[species[0], species[1]]
    g = engine.table.gamma_n[species[0], species[1]]
    m = engine.species_table.mass[species]
    m_eff = m[0] * m[1] / (m[0] + m[1])
    assert steps * engine.dt == pytest.approx(linear_contact_time(k, m_eff, g), rel=1e-2)
    # momentum of the pair is conserved through the collision
    np.testing.assert_allclose((m[:, None] * v).sum(0), (m[:, None] * np.array(v0)).sum(0), atol=1e-15)


@pytest.mark.parametrize("wall", ["plate", "cylinder"])
@pytest.mark.parametrize("radius", [R_BIG, R_SMALL])
def test_head_on_wall_restitution_and_contact_time(wall, radius):
    material = sf.Material(youngs_modulus=1e8)
    if wall == "plate":
        walls = sf.Silo(cylinder_radius=None)
        x0, v0 = [[0, 0, radius + 1e-5]], [[0, 0, -0.5]]
        axis = 2
    else:
        walls = sf.Silo(cylinder_radius=0.1, plate=False)
        x0, v0 = [[0.1 - radius - 1e-5, 0, 0]], [[0.5, 0, 0]]
        axis = 0
    engine, steps = collide([radius], walls, x0, v0, material)
    assert -engine.velocities[0, axis] / v0[0][axis] == pytest.approx(0.88, rel=2e-3)
    k = engine.table.wall_k_n[0 if wall == "cylinder" else 1, 0]
    g = engine.table.wall_gamma_n[0 if wall == "cylinder" else 1, 0]
    assert steps * engine.dt == pytest.approx(linear_contact_time(k, engine.species_table.mass[0], g), rel=1e-2)


def test_clamped_normal_force_gives_slightly_higher_restitution():
    material = sf.Material(youngs_modulus=1e8, clamp_normal=True)
    x0 = [[0, 0, 0], [2 * R_BIG + 1e-5, 0, 0]]
    engine, _ = collide([R_BIG, R_BIG], None, x0, [[0.5, 0, 0], [-0.5, 0, 0]], material)
    v = engine.velocities
    assert (v[1, 0] - v[0, 0]) == pytest.approx(0.8829, abs=5e-4)


@pytest.mark.parametrize("clamp", [False, True])
def test_oblique_impact_on_plate_in_gross_sliding(clamp):
    mu, e, r = 0.3, 0.88, R_BIG
    material = sf.Material(youngs_modulus=1e8, friction=mu, restitution=e, clamp_normal=clamp)
    walls = sf.Silo(cylinder_radius=None)
    v_n, v_t = -0.5, 3.0
    species = sf.SpeciesTable((r,))
    probe = sf.Engine([[0, 0, r]], radii=[r], species_table=species, material=material, walls=walls)
    dt = probe.table.collision_time() / 1000
    engine = sf.Engine([[0, 0, r + 1e-6]], radii=[r], species_table=species, material=material, walls=walls,
                       velocities=[[v_t, 0, v_n]], dt=dt, gravity=(0, 0, 0))
    seen = 0
    while True:
        engine.step(1)
        c = engine.contacts()
        if len(c.wall_pairs) == 0:
            if seen:
                break
            continue
        seen += 1
        f = c.wall_force[0]
        normal = np.array([0.0, 0.0, 1.0])
        f_n = f @ normal
        f_t = f - f_n * normal
        assert np.linalg.norm(f_t) <= mu * abs(f_n) * (1 + 1e-12) + 1e-300
        assert abs(c.wall_spring[0] @ normal) <= 1e-12 * max(np.linalg.norm(c.wall_spring[0]), 1e-300)
    v = engine.velocities[0]
    w = engine.angular_velocities[0]
    if clamp:
        e = 0.8829  # the clamped contact ends when the force, not the overlap, vanishes (SPEC §2)
    assert v[2] == pytest.approx(e * abs(v_n), rel=2e-3)
    # rigid-body gross sliding: v_t' = v_t − μ(1+e)|v_n|,  ω' = (5/2) μ (1+e) |v_n| / r about +y
    assert v[0] == pytest.approx(v_t - mu * (1 + e) * abs(v_n), rel=1e-2)
    assert w[1] == pytest.approx(2.5 * mu * (1 + e) * abs(v_n) / r, rel=1e-2)


def test_rim_contact_normal_and_force():
    """A sphere resting on the orifice edge is pushed along (centre − rim point)."""
    r, orifice = R_BIG, 0.03
    walls = sf.Silo(cylinder_radius=None, orifice_radius=orifice, orifice_open=True)
    # centre inside the hole, 0.8 r from the rim point (orifice, 0, 0)
    direction = np.array([-0.6, 0.0, 0.8])
    centre = np.array([orifice, 0.0, 0.0]) + 0.8 * r * direction
    engine = sf.Engine([centre], radii=[r], species_table=sf.SpeciesTable((r,)),
                       material=sf.Material(youngs_modulus=1e8), walls=walls, gravity=(0, 0, 0))
    c = engine.contacts()
    assert c.wall_pairs.tolist() == [[0, 1]]
    assert c.wall_overlap[0] == pytest.approx(0.2 * r)
    k = engine.table.wall_k_n[1, 0]
    np.testing.assert_allclose(c.wall_force[0], k * 0.2 * r * direction, rtol=1e-12)
    np.testing.assert_allclose(c.wall_point[0], centre - (r - 0.1 * r) * direction, rtol=1e-12)
    engine.close_orifice()
    engine.step(1)
    c = engine.contacts()
    np.testing.assert_allclose(c.wall_force[0] / np.linalg.norm(c.wall_force[0]), [0, 0, 1], atol=1e-3)


def test_collision_time_rule_matches_paper_time_step():
    table = sf.ContactTable.build(sf.SpeciesTable.paper())
    assert table.time_step() == pytest.approx(6.3e-7, rel=2e-3)
    small = table.species.count - 1
    assert table.collision_time() == pytest.approx(
        collision_time(table.k_n[small, small], table.pair_mass[small, small]))
