"""The conical hopper: geometry of its walls, a bed that settles in it, a discharge through it."""

import math

import numpy as np
import pytest
from conftest import gas_in_cylinder

import siloflow as sf
from siloflow.geometry import CONE, CYLINDER, PLATE, wall_geometry
from siloflow.geometry.silo import wall_clearance


def hopper(angle=30.0, orifice_open=False, r_b=0.01, cylinder=6.0, orifice=2.5):
    """A hopper silo of R_c = ``cylinder`` r_b and R = ``orifice`` r_b."""
    return sf.Silo(cylinder_radius=cylinder * r_b, orifice_radius=orifice * r_b, hopper_half_angle=angle,
                   orifice_open=orifice_open)


def test_hopper_height_and_refusals():
    silo = hopper(30.0)
    assert silo.hopper_height == pytest.approx(3.5 * 0.01 / math.tan(math.radians(30)))
    assert hopper(0.0).hopper_height == 0.0
    for angle in (-5.0, 90.0, math.nan):
        with pytest.raises(ValueError, match="hopper_half_angle"):
            hopper(angle)


def test_walls_seen_from_inside_the_hopper():
    """Face, rim and lid contacts, and the concave junctions that belong to one face only."""
    r = 0.005
    silo = hopper(30.0, orifice_open=True)
    walls = silo.parameters()
    theta = math.radians(30.0)
    inward = np.array([-math.cos(theta), 0.0, math.sin(theta)])  # the cone's normal, into the silo
    foot = np.array([0.04, 0.0, (0.04 - 0.025) / math.tan(theta)])
    centre = foot + 0.8 * r * inward
    overlap, *n = wall_geometry(CONE, *centre, r, walls)
    assert overlap == pytest.approx(0.2 * r) and np.allclose(n, inward)
    # just under the rim of the open orifice: an edge contact along (centre − rim point)
    rim = np.array([0.025, 0.0, 0.0])
    centre = rim + 0.9 * r * np.array([-0.6, 0.0, -0.8])
    overlap, *n = wall_geometry(CONE, *centre, r, walls)
    assert overlap == pytest.approx(0.1 * r) and np.allclose(n, [-0.6, 0.0, -0.8])
    assert wall_geometry(PLATE, *centre, r, walls)[0] < 0  # no plate under an open hopper
    # closed: the lid covers the orifice, and the rim is a concave corner (the lid's and the cone's faces)
    closed = hopper(30.0).parameters()
    assert wall_geometry(CONE, *centre, r, closed)[0] < 0
    overlap, *n = wall_geometry(PLATE, 0.01, 0.0, 0.6 * r, r, closed)
    assert overlap == pytest.approx(0.4 * r) and np.allclose(n, [0, 0, 1])
    # below the top of the cone the cylinder's face is not there; above it the cone's is not
    top = silo.hopper_height
    assert wall_geometry(CYLINDER, 0.06 - 0.5 * r, 0.0, top - 0.2 * r, r, walls)[0] < 0
    assert wall_geometry(CYLINDER, 0.06 - 0.5 * r, 0.0, top + 0.2 * r, r, walls)[0] == pytest.approx(0.5 * r)
    assert wall_geometry(CONE, 0.06 - 0.5 * r, 0.0, top + 2 * r, r, walls)[0] < 0


def inside_the_silo(silo, positions):
    """Whether each centre above the orifice lies inside the silo's walls."""
    rho = np.hypot(positions[:, 0], positions[:, 1])
    z = positions[:, 2]
    radius = silo.orifice_radius + (silo.cylinder_radius - silo.orifice_radius) * np.clip(z / silo.hopper_height, 0, 1)
    return (z < 0) | (rho < radius)


@pytest.mark.parametrize("silo", [hopper(30.0), hopper(30.0, orifice_open=True), hopper(60.0, orifice_open=True),
                                  sf.Silo(cylinder_radius=0.06, orifice_radius=0.025, orifice_open=True),
                                  sf.Silo(cylinder_radius=0.06)], ids=["lid", "rim", "wide", "flat", "closed"])
def test_wall_clearance_bounds_the_distance_and_moves_no_faster_than_the_centre(rng, silo):
    """The force loop skips the walls whose clearance exceeds r + the distance a centre can still
    move: that is safe only if the clearance never exceeds the distance to the face and changes by
    at most |Δx|."""
    walls = silo.parameters()
    top = silo.hopper_height + 0.03
    points = np.c_[rng.uniform(-0.065, 0.065, (4000, 2)), rng.uniform(-0.02, top, 4000)]
    reach = 1.0  # a sphere this large touches every face whose foot it has: overlap = reach − distance
    touched = 0
    for wall in range(silo.walls_in_use):
        for x in points:
            overlap = wall_geometry(wall, *x, reach, walls)[0]
            if overlap > 0.0:
                touched += 1
                assert wall_clearance(wall, *x, walls) <= reach - overlap + 1e-12
        step = rng.normal(size=(len(points), 3)) * 0.003
        before = np.array([wall_clearance(wall, *x, walls) for x in points])
        after = np.array([wall_clearance(wall, *x, walls) for x in points + step])
        finite = np.isfinite(before)
        assert np.all(np.abs(after - before)[finite] <= np.linalg.norm(step, axis=1)[finite] + 1e-12)
    assert touched > 2000


def test_a_bed_settles_in_the_hopper_and_leaves_only_through_the_orifice(rng):
    species = sf.SpeciesTable.paper()
    r_b = species.radius[0]
    silo = hopper(30.0, r_b=r_b, cylinder=8.0, orifice=4.0)
    n = 400
    pos, radii = gas_in_cylinder(n, silo.cylinder_radius, species.radius, rng, spacing_factor=1.05,
                                 z0=silo.hopper_height + 2 * r_b)
    engine = sf.Engine(pos, radii=radii, species_table=species, material=sf.Material(youngs_modulus=1.2e8),
                       walls=silo, velocities=rng.normal(0, 0.1, (n, 3)))
    touched = set()
    for _ in range(150):  # settling with the orifice closed, until E_kin < 1e-3 E_pot (at most 1.5 s)
        engine.run(0.01)
        assert inside_the_silo(silo, engine.positions).all()
        touched |= set(engine.contacts().wall_pairs[:, 1].tolist())
        energy = engine.energy()
        if energy["kinetic_translational"] < 1e-3 * energy["gravitational"]:
            break
    else:
        raise AssertionError("the bed did not settle in 1.5 s")
    assert engine.n == n and engine.positions[:, 2].min() > 0
    assert touched == {CYLINDER, PLATE, CONE}

    engine.open_orifice()
    left = []

    def leave(engine, ids):
        left.extend(ids.tolist())
        engine.remove(ids)

    above = set(engine.ids.tolist())
    crossed = 0
    for _ in range(100):  # 0.5 s of discharge
        engine.run(0.005, on_outlet=leave)
        pos = engine.positions
        assert inside_the_silo(silo, pos).all()
        # those that went below the plate in these 0.005 s are under the hole (a step of < r_b/2 aside)
        now_below = np.isin(engine.ids, list(above)) & (pos[:, 2] < 0)
        assert (np.hypot(pos[now_below, 0], pos[now_below, 1]) < silo.orifice_radius + 0.5 * r_b).all()
        crossed += int(now_below.sum())
        above -= set(engine.ids[now_below].tolist())
    assert len(left) > 50 and engine.n == n - len(left) and crossed >= len(left)
