"""Conservation laws of the integrated system."""

import numpy as np
import pytest
from conftest import dense_random_packing, gas_in_cylinder

import siloflow as sf


@pytest.mark.parametrize("model, hopper", [("linear", 0.0), ("hertz_mindlin", 0.0), ("hertz_mindlin", 30.0)])
def test_energy_conserved_without_damping_and_friction(rng, model, hopper):
    """Elastic, frictionless spheres in a closed silo under gravity: E_kin + E_pot + E_el constant
    (with a hopper: the gas starts above the cone and falls into it)."""
    species = sf.SpeciesTable.paper()
    r_b = species.radius[0]
    n = 400
    walls = sf.Silo(cylinder_radius=5.0 * r_b, orifice_radius=2.0 * r_b, hopper_half_angle=hopper)
    pos, radii = gas_in_cylinder(n, 5.0 * r_b, species.radius, rng, spacing_factor=1.1,
                                 z0=walls.hopper_height + 2 * r_b)
    material = sf.Material(youngs_modulus=1.2e8, restitution=1.0, friction=0.0, contact_model=model)
    engine = sf.Engine(pos, radii=radii, species_table=species, material=material, walls=walls,
                       velocities=rng.normal(0, 1.0, (n, 3)))
    e0 = sum(engine.energy().values())
    collisions, previous = 0, set()
    for k in range(2000):
        engine.step(20)
        current = {tuple(p) for p in engine.contacts().pairs}
        collisions += len(current - previous)
        previous = current
        if k % 50 == 0:
            assert abs(sum(engine.energy().values()) - e0) < 5e-3 * e0
    assert abs(sum(engine.energy().values()) - e0) < 5e-3 * e0
    assert collisions > 2000
    assert engine.energy()["kinetic_rotational"] == 0.0


@pytest.mark.parametrize("model, device", [("linear", "cpu"), ("hertz_mindlin", "cpu"), ("hertz_mindlin", "gpu")])
def test_momentum_conserved_without_walls_and_gravity(rng, model, device):
    species = sf.SpeciesTable.paper()
    r_b = species.radius[0]
    n, steps = (300, 500) if device == "cpu" else (64, 40)  # the CUDA simulator is slow
    pos, radii = dense_random_packing(n, np.zeros(3), species.radius, rng, fraction=0.8)
    vel = rng.normal(0, 0.3, (n, 3))
    omega = rng.normal(0, 30, (n, 3))
    engine = sf.Engine(pos, radii=radii, species_table=species,
                       material=sf.Material(youngs_modulus=1.2e8, contact_model=model), velocities=vel,
                       angular_velocities=omega, gravity=(0, 0, 0), health_checks=False, device=device)

    def momenta():
        m = engine.masses[:, None]
        inertia = engine.species_table.inertia[engine.species][:, None]
        linear = (m * engine.velocities).sum(0)
        angular = (np.cross(engine.positions, m * engine.velocities) + inertia * engine.angular_velocities).sum(0)
        return linear, angular

    p0, l0 = momenta()
    scale_p = (engine.masses * np.linalg.norm(engine.velocities, axis=1)).sum()
    scale_l = scale_p * r_b * 10
    assert len(engine.contacts().pairs) > 0.75 * n  # a compressed cluster that flies apart
    engine.step(steps)
    p1, l1 = momenta()
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-13 * scale_p)
    # the midpoint contact point and each particle's own lever arm also conserve angular momentum
    np.testing.assert_allclose(l1, l0, rtol=0, atol=1e-12 * scale_l)


def test_quaternions_stay_unit_and_follow_constant_spin():
    omega = np.array([3.0, -2.0, 6.0])
    engine = sf.Engine([[0, 0, 0]], radii=[0.01], material=sf.Material(youngs_modulus=1e8),
                       angular_velocities=[omega], gravity=(0, 0, 0))
    engine.step(1000)
    q = engine.orientations[0]
    assert abs(np.linalg.norm(q) - 1) < 1e-14
    angle = np.linalg.norm(omega) * engine.steps * engine.dt
    axis = omega / np.linalg.norm(omega)
    want = np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]
    np.testing.assert_allclose(q * np.sign(q[0] * want[0]), want, atol=1e-11)
