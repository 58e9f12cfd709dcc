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


def touching(engine) -> bool:
    """Whether the bodies overlap (from the positions: cheaper than the contact list)."""
    x, r, walls = engine.positions, engine.radii, engine.walls
    if len(x) == 2:
        return bool(np.linalg.norm(x[0] - x[1]) < r[0] + r[1])
    rho = np.hypot(x[0, 0], x[0, 1])
    return bool((walls.plate and abs(x[0, 2]) < r[0])
                or (walls.cylinder_radius is not None and walls.cylinder_radius - rho < r[0]))


def collide(radii, walls, x0, v0, material, steps_per_contact=1000, gravity=(0.0, 0.0, 0.0), device="cpu",
            contact_time=None):
    """Run until the bodies separate; return the engine and the number of steps in contact.
    Δt = ``contact_time`` (default the table's t_c) / ``steps_per_contact``."""
    species = sf.SpeciesTable(tuple(sorted(set(radii), reverse=True)))
    if contact_time is None:
        contact_time = sf.ContactTable.build(species, material).collision_time()
    engine = sf.Engine(x0, radii=radii, species_table=species, material=material, walls=walls, velocities=v0,
                       dt=contact_time / steps_per_contact, gravity=gravity, device=device, force_dt=True)
    in_contact = 0
    touched = False
    for _ in range(200 * steps_per_contact):
        engine.step(1)
        now = touching(engine)
        in_contact += now
        touched |= now
        if touched and not now:
            return engine, in_contact
    raise AssertionError("the bodies did not separate")


@pytest.mark.parametrize("radii, device", [((R_BIG, R_BIG), "cpu"), ((R_BIG, R_SMALL), "cpu"),
                                           ((R_BIG, R_SMALL), "gpu")])
def test_head_on_pair_restitution_and_contact_time(radii, device):
    material = sf.Material(youngs_modulus=1e8)
    gap = 1e-5
    x0 = [[0, 0, 0], [radii[0] + radii[1] + gap, 0, 0]]
    v0 = [[0.5, 0, 0], [-0.5, 0, 0]]
    engine, steps = collide(list(radii), None, x0, v0, material, steps_per_contact=1000 if device == "cpu" else 200,
                            device=device)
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
    """The wall's friction (0.3) rules the impact, not the particles' (0.9)."""
    mu, e, r = 0.3, 0.88, R_BIG
    material = sf.Material(youngs_modulus=1e8, friction=0.9, wall_friction=mu, restitution=e, clamp_normal=clamp)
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
        e = 0.8829  # the clamped contact ends when the force, not the overlap, vanishes (docs/engine.md)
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


# ---------------------------------------------------------------------------------------- Hertz–Mindlin
HERTZ = dict(contact_model="hertz_mindlin", youngs_modulus=1e8, poisson_ratio=0.3)


def hertz_time(radii, density, youngs, poisson, speed):
    """t_c = 2.868 (m*² / (R* E*² v))^(1/5) of an elastic Hertzian impact (one radius: on a wall)."""
    e_star = youngs / (2 * (1 - poisson**2))
    masses = [4 / 3 * math.pi * r**3 * density for r in radii]
    if len(radii) == 1:
        r_eff, m_eff = radii[0], masses[0]
    else:
        r_eff = radii[0] * radii[1] / (radii[0] + radii[1])
        m_eff = masses[0] * masses[1] / (masses[0] + masses[1])
    return 2.868 * (m_eff**2 / (r_eff * e_star**2 * speed)) ** 0.2


def hertz_pair(radii, speed, restitution, device, steps=1000):
    gap = 1e-6
    x0 = [[0, 0, 0], [radii[0] + radii[1] + gap, 0, 0]]
    v0 = [[speed / 2, 0, 0], [-speed / 2, 0, 0]]
    material = sf.Material(**HERTZ, restitution=restitution)
    t_c = hertz_time(radii, sf.SpeciesTable((R_BIG,)).density, 1e8, 0.3, speed)
    engine, in_contact = collide(list(radii), None, x0, v0, material, steps, device=device, contact_time=t_c)
    v = engine.velocities
    return engine, in_contact * engine.dt / t_c, (v[1, 0] - v[0, 0]) / speed


@pytest.mark.parametrize("radii, device", [((R_BIG, R_BIG), "cpu"), ((R_BIG, R_SMALL), "cpu"),
                                           ((R_BIG, R_SMALL), "gpu")])
def test_hertz_head_on_pair_contact_time_and_restitution(radii, device):
    steps = 1000 if device == "cpu" else 250
    _, time_ratio, elastic = hertz_pair(radii, 1.0, 1.0, device, steps)
    assert time_ratio == pytest.approx(1.0, rel=1e-2)
    assert elastic == pytest.approx(1.0, rel=1e-3)
    for speed in (0.2, 2.0):  # Tsuji's damping: the same restitution at every speed
        _, _, restitution = hertz_pair(radii, speed, 0.88, device, steps)
        assert restitution == pytest.approx(0.88, rel=1e-2)


@pytest.mark.parametrize("wall, radius", [("plate", R_BIG), ("plate", R_SMALL), ("cylinder", R_BIG),
                                          ("cone", R_SMALL)])
def test_hertz_head_on_wall_contact_time_and_restitution(wall, radius):
    speed = 0.5
    normal = np.array([0.0, 0.0, 1.0])
    walls = sf.Silo(cylinder_radius=None)
    x0 = [0, 0, radius + 1e-6]
    if wall == "cylinder":
        walls, normal = sf.Silo(cylinder_radius=0.1, plate=False), np.array([-1.0, 0, 0])
        x0 = [0.1 - radius - 1e-6, 0, 0]
    elif wall == "cone":  # onto the middle of the cone face, along its normal
        walls = sf.Silo(cylinder_radius=0.1, orifice_radius=0.03, hopper_half_angle=30.0, orifice_open=True)
        angle = math.radians(30.0)
        normal = np.array([-math.cos(angle), 0.0, math.sin(angle)])
        foot = np.array([0.065, 0.0, 0.035 / math.tan(angle)])
        x0 = foot + (radius + 1e-6) * normal
    for restitution in (1.0, 0.88):
        material = sf.Material(**HERTZ, restitution=restitution)
        t_c = hertz_time([radius], sf.SpeciesTable((R_BIG,)).density, 1e8, 0.3, speed)
        species = sf.SpeciesTable((radius,))
        engine = sf.Engine([x0], radii=[radius], species_table=species, material=material, walls=walls,
                           velocities=[-speed * normal], dt=t_c / 1000, gravity=(0, 0, 0))
        in_contact, touched, in_contact_now = 0, False, False
        while not touched or in_contact_now:
            engine.step(1)
            in_contact_now = len(engine.contacts().wall_pairs) > 0
            in_contact += in_contact_now
            touched |= in_contact_now
        rebound = engine.velocities[0] @ normal / speed
        if restitution == 1.0:
            assert in_contact * engine.dt == pytest.approx(t_c, rel=1e-2)
        assert rebound == pytest.approx(restitution, rel=1e-2)


def oblique_reference(r, material, v_n, v_t, dt):
    """A sphere hitting the plate z = 0 with velocity (v_t, 0, −v_n), integrated from the
    Hertz–Mindlin equations (LIGGGHTS's `hertz` with history) with velocity Verlet at step dt:
    δ = r − z, F_n = (4/3) E* √(r δ) δ − c √(m S_n) v_z, S_n = 2 E* √(r δ); the spring ξ grows
    with the contact point's sliding speed u = v_x − ω L (L = r − δ/2), F_t = −k_t ξ − c √(m k_t) u,
    k_t = 8 G* √(r δ), capped at μ |F_n|; I ω̇ = −L F_t. Returns (v_x, v_z, ω) after separation."""
    m = 4 / 3 * math.pi * r**3 * sf.SpeciesTable((r,)).density
    inertia = 0.4 * m * r * r
    e_star = material.youngs_modulus / (2 * (1 - material.poisson_ratio**2))
    g_star = material.youngs_modulus / (4 * (2 - material.poisson_ratio) * (1 + material.poisson_ratio))
    log_e = math.log(material.restitution)
    c = 2 * math.sqrt(5 / 6) * abs(log_e) / math.sqrt(log_e**2 + math.pi**2)
    z, vx, vz, w, xi = r, v_t, -v_n, 0.0, 0.0

    def forces(z, vx, vz, w, xi):
        delta = r - z
        if delta <= 0:
            return 0.0, 0.0, 0.0, 0.0
        root = math.sqrt(r * delta)
        f_n = 4 / 3 * e_star * root * delta - c * math.sqrt(m * 2 * e_star * root) * vz
        k_t = 8 * g_star * root
        gamma_t = c * math.sqrt(m * k_t)
        lever = r - delta / 2
        u = vx - w * lever
        xi = xi + u * dt
        if k_t * abs(xi) > material.friction * abs(f_n):  # the spring slips: Coulomb's force, undamped
            f_t = -math.copysign(material.friction * abs(f_n), xi)
            xi = -f_t / k_t
        else:
            f_t = -k_t * xi - gamma_t * u
        return f_n, f_t, -lever * f_t, xi

    f_n, f_t, torque, _ = forces(z, vx, vz, w, xi)
    touched = False
    while True:
        vx += 0.5 * dt * f_t / m
        vz += 0.5 * dt * f_n / m
        w += 0.5 * dt * torque / inertia
        z += dt * vz
        f_n, f_t, torque, xi = forces(z, vx, vz, w, xi)
        if z >= r:
            xi = 0.0
        vx += 0.5 * dt * f_t / m
        vz += 0.5 * dt * f_n / m
        w += 0.5 * dt * torque / inertia
        touched |= z < r
        if touched and z >= r:
            return vx, vz, w


def oblique_impact(r, material, v_n, v_t, dt):
    """The engine's sphere on the plate: (v_x, v_z, ω_y) after separation."""
    engine = sf.Engine([[0, 0, r]], radii=[r], species_table=sf.SpeciesTable((r,)), material=material,
                       walls=sf.Silo(cylinder_radius=None), velocities=[[v_t, 0, -v_n]], dt=dt, gravity=(0, 0, 0),
                       force_dt=True)
    touched = False
    while True:
        engine.step(1)
        now = engine.positions[0, 2] < r
        touched |= now
        if touched and not now:
            v, w = engine.velocities[0], engine.angular_velocities[0]
            return v[0], v[2], w[1]


# stiffer than HERTZ: the overlap (0.5 % of r) barely shortens the lever arm r − δ/2, which the
# rigid-body formulas take as r
OBLIQUE = dict(HERTZ, youngs_modulus=1e10, restitution=0.88, friction=0.3)


@pytest.mark.parametrize("tangent", [3.0, 5.0, 8.0])
def test_hertz_oblique_impact_gross_sliding_follows_rigid_body_formulas(tangent):
    """Chung & Ooi (2011) tests 3–4: past tan θ = (7/2) μ (1 + e) the contact slides throughout, and
    v_t' = v_t − μ (1 + e) v_n, ω' = (5/2) μ (1 + e) v_n / r, v_n' = e v_n (rebound angle atan(v_t'/v_n'))."""
    material = sf.Material(**OBLIQUE)
    r, v_n = R_BIG, 0.5
    v_t = tangent * v_n
    dt = hertz_time([r], sf.SpeciesTable((r,)).density, 1e10, 0.3, v_n) / 1000
    vx, vz, w = oblique_impact(r, material, v_n, v_t, dt)
    mu, e = 0.3, 0.88
    assert vz == pytest.approx(e * v_n, rel=1e-2)
    assert vx == pytest.approx(v_t - mu * (1 + e) * v_n, rel=1e-2)
    assert w == pytest.approx(2.5 * mu * (1 + e) * v_n / r, rel=1e-2)
    assert math.atan2(vx, vz) == pytest.approx(math.atan2(v_t - mu * (1 + e) * v_n, e * v_n), rel=1e-2)


@pytest.mark.parametrize("tangent", [0.1, 0.3, 0.6, 1.0, 1.5])
def test_hertz_oblique_impact_sticking_matches_a_fine_integration(tangent):
    """Below the gross-sliding angle the tangential spring matters (sticking, then micro-slip): the
    engine at t_c/500 against the same two-body equations at t_c/20,000."""
    material = sf.Material(**OBLIQUE)
    r, v_n = R_BIG, 0.5
    v_t = tangent * v_n
    t_c = hertz_time([r], sf.SpeciesTable((r,)).density, 1e10, 0.3, v_n)
    vx, vz, w = oblique_impact(r, material, v_n, v_t, t_c / 500)
    ref_vx, ref_vz, ref_w = oblique_reference(r, material, v_n, v_t, t_c / 20000)
    assert vz == pytest.approx(ref_vz, rel=1e-2)
    assert vx == pytest.approx(ref_vx, abs=1e-2 * v_t)
    assert w * r == pytest.approx(ref_w * r, abs=1e-2 * v_t)
    # the contact point's rebound angle (negative for small incidence: the spring's recoil)
    assert math.atan2(vx - w * r, vz) == pytest.approx(math.atan2(ref_vx - ref_w * r, ref_vz), abs=1e-2)


def test_hertz_time_step_rule_uses_the_hertzian_contact_time():
    species = sf.SpeciesTable.paper()
    table = sf.ContactTable.build(species, sf.Material(**HERTZ))
    smallest = min(species.radius)
    assert table.collision_time() == pytest.approx(hertz_time([smallest, smallest], species.density, 1e8, 0.3, 2.77))
    with pytest.raises(ValueError, match="normal_stiffness"):
        sf.Material(**HERTZ, normal_stiffness=1e5)
