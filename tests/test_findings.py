"""The criteria of the paper's findings (siloflow.analysis.findings) on synthetic data that
satisfies them and on data that does not; the dense surface and the re-entry of particles."""

import math

import numpy as np
import pytest

from siloflow.analysis import findings as F
from siloflow.analysis.surface import dense_surface, ring_edges, ring_of
from siloflow.experiments import reentry_positions

R_B = 1 / 64


def test_flow_balance_and_bulk_fraction():
    holds = F.flow_balance([10.0, 20.0], [0.5, 0.5], [10.5, 19.0], [0.5, 0.5])
    assert holds["verdict"] == F.HOLDS and holds["value"] == pytest.approx(1 / math.sqrt(0.5))
    fails = F.flow_balance([10.0, 20.0], [0.5, 0.5], [10.0, 17.0], [0.5, 0.5])
    assert fails["verdict"] == F.FAILS and fails["value"] == pytest.approx(3 / math.sqrt(0.5))
    assert F.flow_balance([math.nan], [1.0], [1.0], [1.0])["verdict"] == F.UNMEASURABLE
    assert F.bulk_fraction([0.59, 0.61, 0.60], [0.003] * 3)["verdict"] == F.HOLDS
    low = F.bulk_fraction([0.56, 0.57], [0.003] * 2)
    assert low["verdict"] == F.FAILS and low["value"] == pytest.approx(0.565)


def test_same_for_all_apertures():
    assert F.same_for_all([0.60, 0.62, 0.61], [0.005] * 3, "x")["verdict"] == F.HOLDS
    spread = F.same_for_all([0.5, 0.6, 0.7], [0.005] * 3, "x")
    assert spread["verdict"] == F.FAILS and spread["value"] == pytest.approx(0.1 / 0.6)
    assert spread["ratio_to_mean"] == pytest.approx([5 / 6, 1.0, 7 / 6])
    assert F.same_for_all([0.6, 0.7, 0.5], [0.1] * 3, "x")["verdict"] == F.UNMEASURABLE  # noise > tolerance
    assert F.same_for_all([0.6, 0.6], [0.0] * 2, "x")["verdict"] == F.UNMEASURABLE  # two apertures


def test_orifice_profiles_follow_the_square_root_and_collapse():
    x = np.linspace(0, 1, 41)
    exact = np.sqrt(1 - x**2)
    assert F.follows_sqrt_profile([(x, exact), (x, exact * 1.01)])["verdict"] == F.HOLDS
    parabola = F.follows_sqrt_profile([(x, exact), (x, 1 - x**2)])
    assert parabola["verdict"] == F.FAILS and parabola["per_aperture"][0] == pytest.approx(0, abs=1e-12)
    inside = x <= 0.9
    assert parabola["value"] == pytest.approx(np.sqrt(np.mean((1 - x[inside] ** 2 - exact[inside]) ** 2)))
    assert F.collapse([(x, exact), (x * 2, exact)], "y")["verdict"] == F.FAILS
    same = F.collapse([(x, exact), (x, exact + 0.01)], "y")
    assert same["verdict"] == F.HOLDS and same["value"] == pytest.approx(0.01 / math.sqrt(2))
    assert F.collapse([(x, exact)], "y")["verdict"] == F.UNMEASURABLE


def test_power_law_and_empty_annulus_of_the_centre_velocity():
    R = np.array([4.0, 5.0, 6.0, 7.0, 8.0]) * R_B
    d, g = 1.56 * R_B, 10.0
    root = 0.8 * np.sqrt(g * R)
    fit = F.power_law(R, root, 0.01 * root)
    assert fit["verdict"] == F.HOLDS and fit["value"] == pytest.approx(0.5, abs=1e-9)
    steep = 0.8 * np.sqrt(g) * R**0.8
    assert F.power_law(R, steep, 0.005 * steep)["verdict"] == F.FAILS
    assert F.power_law(R[:2], root[:2], root[:2] * 0.01)["verdict"] == F.UNMEASURABLE
    for k, verdict in ((1.5, F.HOLDS), (5.0, F.FAILS)):
        v = 0.7 * np.sqrt(g * (R - k * d / 2))
        annulus = F.empty_annulus(R, v, 0.002 * v, d, g)
        assert annulus["value"] == pytest.approx(k, rel=1e-9) and annulus["a"] == pytest.approx(0.7)
        assert annulus["verdict"] == verdict


def test_beverloo_constants_against_their_usual_ranges():
    assert F.beverloo_ranges(0.58, 0.02, 1.5, 0.2)["verdict"] == F.HOLDS
    assert F.beverloo_ranges(0.58, 0.02, 4.0, 0.2)["verdict"] == F.FAILS
    assert F.beverloo_ranges(0.40, 0.02, 1.5, 0.2)["verdict"] == F.FAILS
    assert F.beverloo_ranges(0.40, 0.1, 1.5, 0.2)["verdict"] == F.HOLDS  # within 2σ of the range
    assert F.beverloo_ranges(0.58, math.nan, 1.5, math.nan)["verdict"] == F.UNMEASURABLE


def test_contact_pressure_profile_near_the_outlet():
    R = 6 * R_B
    z = np.linspace(-R, 3 * R, 81)
    rising = 1000 * np.tanh(np.clip(z, 0, None) / R)
    judged = F.contact_pressure_profile(z, rising, np.full_like(z, 5.0), R)
    assert judged["monotonic"] and judged["vanishes"] and judged["outlet_ratio"] == 0.0
    bump = rising + 200 * np.exp(-((z - 0.5 * R) / (0.1 * R)) ** 2)
    assert not F.contact_pressure_profile(z, bump, np.full_like(z, 5.0), R)["monotonic"]
    assert not F.contact_pressure_profile(z, rising + 300, np.full_like(z, 5.0), R)["vanishes"]


def test_exponential_growth_ordering_and_equal_species():
    z = np.linspace(0, 1, 51)
    growth = F.exponential_growth(z, 3 * np.exp(-z / 0.2), 0.1, 0.9)
    assert growth["decay_length"] == pytest.approx(0.2) and growth["r2"] == pytest.approx(1.0)
    assert F.ordered([5.0, 4.0, 3.0], [0.1] * 3, increasing=False)["ordered"]
    assert F.ordered([5.0, 4.0, 4.1], [0.1] * 3, increasing=False)["ordered"]  # within 2σ
    assert F.ordered([5.0, 4.0, 4.5], [0.1] * 3, increasing=False)["inversions"] == 1
    species = np.vstack([1 + k * np.clip(0.5 - z, 0, None) for k in range(3)])  # equal from z = 0.5 up
    assert F.equal_above(z, species, 0.01) == pytest.approx(z[np.flatnonzero(z >= 0.5 - 0.01 / 2.2)[0]], abs=0.03)
    assert math.isnan(F.equal_above(z, species + np.arange(3)[:, None], 0.01))


def _bed(rng, cylinder, height, gas=300):
    """A bed without holes up to ``height``: a jittered cubic lattice of spacing 1.8 r_b over the
    disc the centres reach (φ ≈ 0.7; the spheres overlap a little, the surface only counts
    volumes); and a sparse rain of ``gas`` particles above it."""
    a = 1.8 * R_B
    axis = np.arange(-cylinder, cylinder, a)
    x, y, z = (g.ravel() for g in np.meshgrid(axis, axis, np.arange(R_B, height - R_B + 1e-9, a), indexing="ij"))
    keep = np.hypot(x, y) <= cylinder - R_B
    bed = np.column_stack([x[keep], y[keep], z[keep]]) + rng.uniform(-0.05, 0.05, (keep.sum(), 3)) * R_B
    bed[:, :2] *= np.minimum(1, (cylinder - R_B) / np.hypot(bed[:, 0], bed[:, 1]).clip(1e-12))[:, None]
    rho = (cylinder - R_B) * np.sqrt(rng.uniform(size=gas))
    angle = rng.uniform(0, 2 * np.pi, gas)
    rain = np.column_stack([rho * np.cos(angle), rho * np.sin(angle), rng.uniform(height + 8 * R_B, 3 * height, gas)])
    return np.vstack([bed, rain]), np.full(len(bed) + gas, R_B), len(bed)


def test_dense_surface_is_the_top_of_the_bed_not_of_the_rain(rng):
    cylinder, height = 12 * R_B, 20 * R_B
    pos, radii, n = _bed(rng, cylinder, height)
    edges = ring_edges(cylinder, 2 * R_B)
    assert edges[0] == 0 and edges[-1] == cylinder - R_B and edges[1] == 4 * R_B
    assert np.allclose(np.diff(edges)[1:-1], 2 * R_B)
    top = dense_surface(pos, radii, edges, 2 * R_B)
    assert np.all(np.abs(top - height) <= 2 * R_B)  # within one layer, whatever the rain above
    assert pos[:, 2].max() > 2.5 * height
    assert np.array_equal(ring_of([0.0, 5 * R_B, cylinder], [0.0, 0.0, 0.0], edges), [0, 1, edges.size - 2])


def test_reentry_spreads_over_the_cross_section_and_rests_at_the_dense_surface(rng):
    """Re-entry points: their radial histogram follows the area of the rings, and each rests
    within a layer of the dense surface, also in a crater and with loose particles above."""
    cylinder, height = 12 * R_B, 20 * R_B
    pos, radii, n = _bed(rng, cylinder, height)
    rho = np.hypot(pos[:, 0], pos[:, 1])
    crater = (rho < 5 * R_B) & (np.arange(pos.shape[0]) < n)
    pos[crater, 2] -= 8 * R_B * (1 - rho[crater] / (5 * R_B))  # a conical crater, 8 r_b deep
    edges = ring_edges(cylinder, 2 * R_B)
    new, new_radii, before = [], [], []
    for _ in range(15):  # as in a run: a few at a time, each batch on the surface the last one left
        radii_now = rng.uniform(0.5625, 1.0, 10) * R_B
        batch = reentry_positions(pos, radii, np.zeros_like(pos), radii_now, cylinder, 2 * R_B, 10.0, rng)
        top = dense_surface(np.vstack([pos, batch]), np.r_[radii, radii_now], edges, 2 * R_B)
        before.append(top[ring_of(batch[:, 0], batch[:, 1], edges)])
        pos, radii = np.vstack([pos, batch]), np.r_[radii, radii_now]
        new.append(batch)
        new_radii.append(radii_now)
    new, new_radii, top = np.vstack(new), np.concatenate(new_radii), np.concatenate(before)
    reach = np.hypot(new[:, 0], new[:, 1])
    assert np.all(reach + new_radii <= cylinder)
    counts = np.bincount(ring_of(new[:, 0], new[:, 1], edges), minlength=edges.size - 1)
    outer = np.r_[edges[:-1], np.inf]  # the last ring takes everything beyond its inner edge
    own_reach = (cylinder - new_radii)[:, None]  # each centre is uniform over the disc it can reach
    expected = np.sum(np.diff(np.minimum(outer[None, :], own_reach) ** 2, axis=1) / own_reach**2, axis=0)
    chi2 = np.sum((counts - expected) ** 2 / expected)
    assert chi2 < 20  # 4 degrees of freedom: p < 0.001
    # resting on the dense surface of their ring (its centres' top), out of the crater's ring
    rim = ring_of(new[:, 0], new[:, 1], edges) > 0
    assert np.all(np.abs(new[rim, 2] - top[rim] - R_B) <= 4 * R_B)
    assert new[:, 2].max() < height + 7 * R_B  # none on the rain
    in_crater = reach < 3 * R_B
    assert in_crater.any() and np.median(new[in_crater, 2]) < height - 2 * R_B  # into the crater, not on the rim
