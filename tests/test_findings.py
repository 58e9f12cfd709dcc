"""The criteria of the paper's findings (siloflow.analysis.findings) on synthetic data that
satisfies them and on data that does not, the findings table of a synthetic sweep whose fields
are built to satisfy the paper (and of one built not to); the dense surface and the re-entry of
particles."""

import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from siloflow.analysis import findings as F
from siloflow.analysis.paper import axis_band, smoothed_sqrt_profile
from siloflow.analysis.surface import dense_surface, ring_edges, ring_of
from siloflow.experiments import reentry_positions
from siloflow.report.results import SweepResults, tables

R_B = 1 / 64


def test_holm_and_the_tolerance_test():
    assert F.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    inside = F.within([0.01, -0.02], [0.005, 0.005], 0.05)  # (0.05 − |d|)/σ ≥ 6 > 1.645
    assert inside["verdict"] == F.HOLDS
    outside = F.within([0.01, 0.09], [0.005, 0.005], 0.05)  # 8σ beyond the tolerance
    assert outside["verdict"] == F.FAILS and outside["p_exceeds"][1] < F.ALPHA
    assert F.within([0.04], [0.02], 0.05)["verdict"] == F.UNMEASURABLE  # inside, but not by q σ
    assert F.within([0.06], [0.02], 0.05)["verdict"] == F.UNMEASURABLE  # outside, but within the noise
    assert F.within([0.06], [0.0], 0.05)["verdict"] == F.FAILS  # exact values decide alone
    assert F.within([0.01], [math.nan], 0.05)["verdict"] == F.UNMEASURABLE
    # one of twenty apertures 2.2σ beyond the tolerance is what chance gives: Holm does not reject it
    many = F.within([0.05 + 0.022] + [0.0] * 19, [0.01] * 20, 0.05)
    assert many["verdict"] == F.UNMEASURABLE
    # five blocks: Student's t with 4 degrees of freedom (2.13) instead of the normal 1.645
    assert F.within([0.03], [0.011], 0.05)["verdict"] == F.HOLDS
    assert F.within([0.03], [0.011], 0.05, dof=4)["verdict"] == F.UNMEASURABLE
    assert F.signed(3.0, 1.0) == F.HOLDS and F.signed(-3.0, 1.0) == F.FAILS and F.signed(1.0, 1.0) == F.UNMEASURABLE


def test_flow_balance_and_bulk_fraction():
    criterion = "W_r/W_f − 1"
    holds = F.relative_agreement([10.1, 19.6], [0.05, 0.1], [10.0, 20.0], [0.05, 0.1], 0.05, criterion)
    assert holds["verdict"] == F.HOLDS and holds["value"] == pytest.approx(-0.02)
    # a resolved difference inside the tolerance: the agreement holds, the p-value says it is resolved
    resolved = F.relative_agreement([10.2], [0.01], [10.0], [0.01], 0.05, criterion)
    assert resolved["verdict"] == F.HOLDS and resolved["p_different"][0] < 1e-6
    fails = F.relative_agreement([10.0, 17.0], [0.1, 0.2], [10.0, 20.0], [0.1, 0.2], 0.05, criterion)
    assert fails["verdict"] == F.FAILS and fails["value"] == pytest.approx(-0.15)
    noisy = F.relative_agreement([10.0, 18.5], [0.5, 1.0], [10.0, 20.0], [0.5, 1.0], 0.05, criterion, dof=4)
    assert noisy["verdict"] == F.UNMEASURABLE
    assert F.relative_agreement([math.nan], [1.0], [1.0], [1.0], 0.05, criterion)["verdict"] == F.UNMEASURABLE
    assert F.bulk_fraction([0.59, 0.61, 0.60], [0.003] * 3)["verdict"] == F.HOLDS
    low = F.bulk_fraction([0.56, 0.57], [0.003] * 2)
    assert low["verdict"] == F.FAILS and low["value"] == pytest.approx(0.565)


def test_a_quantity_without_a_trend_in_the_aperture():
    R = np.array([4.0, 5.0, 6.0, 7.0, 8.0]) * R_B
    flat = F.no_trend(1 / R, np.full(5, 0.6), np.full(5, 0.003), 0.05, "x", "1/R")
    assert flat["verdict"] == F.HOLDS and flat["value"] == pytest.approx(0, abs=1e-12)
    # an empty annulus: 0.6 (1 − 1.5 d/2R)^{3/2} falls by a third from R = 8 to 4 r_b
    annulus = 0.6 * (1 - 1.5 * 1.56 * R_B / (2 * R)) ** 1.5
    trend = F.no_trend(1 / R, annulus, np.full(5, 0.003), 0.05, "x", "1/R")
    assert trend["verdict"] == F.FAILS and trend["value"] < -0.2
    assert F.no_trend(1 / R, annulus, np.full(5, 0.2), 0.05, "x", "1/R")["verdict"] == F.UNMEASURABLE
    assert F.no_trend(1 / R[:2], annulus[:2], [0.01] * 2, 0.05, "x", "1/R")["verdict"] == F.UNMEASURABLE


def test_orifice_profiles_follow_the_smoothed_square_root_and_collapse():
    x = np.linspace(0, 1, 41)
    exact = np.sqrt(1 - x**2)
    assert F.spread_across([exact, exact]) == 0.0
    assert F.spread_across([exact, exact + 0.01]) == pytest.approx(0.01 / math.sqrt(2))
    assert F.spread_across([exact + 0.1, 2 * (exact + 0.1)], log=True) == pytest.approx(math.log(2) / math.sqrt(2))
    assert F.smallness(0.01, 0.002, 0.05, "x")["verdict"] == F.HOLDS
    assert F.smallness(0.2, 0.002, 0.05, "x")["verdict"] == F.FAILS


def test_the_centre_velocity_against_the_root_of_the_aperture_with_its_empty_annulus():
    R = np.array([4.0, 5.0, 6.0, 7.0, 8.0]) * R_B
    d, g = 1.56 * R_B, 10.0
    root = 0.8 * np.sqrt(g * R)  # k = 0: √R itself
    fit = F.empty_annulus(R, root, 0.005 * root, d, g)
    assert fit["verdict"] == F.HOLDS and fit["value"] == pytest.approx(0, abs=1e-6)
    assert fit["exponent"] == pytest.approx(0.5) and fit["a"] == pytest.approx(0.8)
    annulus = 0.7 * np.sqrt(g * (R - 1.5 * d / 2))  # a free exponent of about 0.6, and the paper's claim
    fit = F.empty_annulus(R, annulus, 0.005 * annulus, d, g)
    assert fit["verdict"] == F.HOLDS and fit["value"] == pytest.approx(1.5, rel=1e-6)
    assert fit["exponent"] > 0.55 and fit["annulus_exponent"] == pytest.approx(fit["exponent"], abs=0.02)
    wide = 0.7 * np.sqrt(g * (R - 5.0 * d / 2))  # k = 5: beyond Beverloo's range
    assert F.empty_annulus(R, wide, 0.002 * wide, d, g)["verdict"] == F.FAILS
    linear = 0.8 * g**0.5 * R / R[0] ** 0.5  # v ∝ R: v² is not a line in R
    assert F.empty_annulus(R, linear, 0.005 * linear, d, g)["verdict"] == F.FAILS
    noisy = F.empty_annulus(R, root, 0.2 * root, d, g)
    assert noisy["verdict"] == F.UNMEASURABLE
    assert F.empty_annulus(R[:2], root[:2], root[:2] * 0.01, d, g)["verdict"] == F.UNMEASURABLE


def test_beverloo_constants_against_their_usual_ranges():
    assert F.beverloo_ranges(0.58, 0.02, 1.5, 0.2)["verdict"] == F.HOLDS
    assert F.beverloo_ranges(0.58, 0.02, 4.0, 0.2)["verdict"] == F.FAILS
    assert F.beverloo_ranges(0.40, 0.02, 1.5, 0.2)["verdict"] == F.FAILS
    assert F.beverloo_ranges(0.40, 0.1, 1.5, 0.2)["verdict"] == F.HOLDS  # within 2σ of the range
    assert F.beverloo_ranges(0.58, math.nan, 1.5, math.nan)["verdict"] == F.UNMEASURABLE


def test_monotonic_profiles():
    steps = np.full(30, 1.0)
    assert F.monotonic(steps, np.full(30, 0.5), 30.0, 3.0)["verdict"] == F.HOLDS
    dip = steps.copy()
    dip[10] = -5.0  # 10σ the wrong way
    assert F.monotonic(dip, np.full(30, 0.5), 25.0, 3.0)["wrong_way"] == [10]
    assert F.monotonic(dip, np.full(30, 0.5), 25.0, 3.0)["verdict"] == F.FAILS
    small = steps.copy()
    small[10] = -1.2  # 2.4σ: one of thirty steps, within what chance gives
    assert F.monotonic(small, np.full(30, 0.5), 25.0, 3.0)["verdict"] == F.HOLDS
    assert F.monotonic(steps * 0.01, np.full(30, 0.5), 0.3, 3.0)["verdict"] == F.UNMEASURABLE  # no change shown
    assert F.monotonic(-steps, np.full(30, 0.5), -30.0, 3.0)["verdict"] == F.FAILS


def test_exponential_growth_proportional_heights_and_species_slopes():
    z = np.linspace(0, 1, 51)
    growth = F.exponential_growth(z, 3 * np.exp(-z / 0.2), 0.1, 0.9)
    assert growth["decay_length"] == pytest.approx(0.2) and growth["r2"] == pytest.approx(1.0)
    R = np.array([4.0, 5.0, 6.5, 8.0]) * R_B
    d = 1.56 * R_B
    scaled = F.proportional(R, 0.9 * R + 0.2 * d, np.full(4, 0.1 * R_B), d, "h")
    assert scaled["verdict"] == F.HOLDS and scaled["slope"] == pytest.approx(0.9)
    offset = F.proportional(R, 0.5 * R + 4 * R_B, np.full(4, 0.1 * R_B), d, "h")
    assert offset["verdict"] == F.FAILS and offset["value"] == pytest.approx(4 / 1.56)
    assert F.proportional(R, 0.9 * R, np.full(4, 3 * R_B), d, "h")["verdict"] == F.UNMEASURABLE
    radius = R_B * (0.5 + np.arange(7, 0, -1) / 16)
    assert F.log_slope(radius, radius**3) == pytest.approx(3)
    assert math.isnan(F.log_slope(radius, radius - radius[3]))


def test_equal_species_above_a_height():
    z = np.linspace(0, 1, 51)
    species = np.vstack([1 + k * np.clip(0.5 - z, 0, None) for k in range(3)])  # equal from z = 0.5 up
    assert F.equal_above(z, species, 0.01) == pytest.approx(z[np.flatnonzero(z >= 0.5 - 0.01 / 2.2)[0]], abs=0.03)
    assert math.isnan(F.equal_above(z, species + np.arange(3)[:, None], 0.01))


TYPE_RADII = R_B * (0.5 + np.arange(7, 0, -1) / 16)
BLOCKS, RHO, G = 5, 7520.0, 10.0
BROKEN = frozenset({"segregated", "dip", "parabola", "linear speed", "bump", "p_c with R", "h_c fixed", "width shift",
                    "species peak", "hot", "slow fall", "small hot", "h_m with R", "squares"})


def _fields(R: float, width: float, rng, broken=frozenset(), noise: float = 0.003) -> xr.Dataset:
    """Fields of one aperture built to satisfy the paper (each name in ``broken`` breaks one
    part): φ rises and −v_z falls with z; at the orifice −v_z = v_c s(r), s the smoothed √ profile;
    below h_c = 0.9 R the grains fall freely; p_k = P (z/h_c) e^(1 − z/h_c) (a peak at h_c, a tail
    of length ∝ R); p_c rises from 0 at the outlet to the same bulk value for every R; φ_j ∝ r_j³,
    p_j ∝ r_j² below z_m = 24 r_b and equal above. Blocks are the fields times 1 + noise·N(0, 1)."""
    step = R_B / 2
    r = np.arange(0, 16 * R_B + 1e-9, step)
    z = np.arange(-2 * R_B, 64 * R_B + 1e-9, step)
    top = 60 * R_B
    rr, zz = np.meshgrid(r, z, indexing="ij")
    up = np.clip(zz, 0, None)
    sigma = width * math.sqrt(2)  # the paper's convention
    h_c = (5 * R_B if "h_c fixed" in broken else 0.9 * R) + (4 * (width - R_B / 2) if "width shift" in broken else 0)
    radial = (1 - (r / R) ** 2).clip(0) if "parabola" in broken else smoothed_sqrt_profile(r, R, sigma)
    shape = radial[:, None] * np.ones_like(zz)
    phi_axis = 0.6 - 0.25 * np.exp(-up / (0.7 * R)) - (0.05 * np.exp(-((zz - 3 * R) / R_B) ** 2) if "dip" in broken else 0)
    phi = np.where(zz <= top, phi_axis, 0.0) * np.where(zz >= 0, 1.0, shape)
    v_h = 0.3 * math.sqrt(G * R) * ((R / (4 * R_B)) ** 0.5 if "linear speed" in broken else 1)
    g = 0.4 * G if "slow fall" in broken else G
    speed = np.where(zz <= h_c, np.sqrt(v_h**2 + 2 * g * (h_c - np.minimum(zz, h_c))), v_h * np.exp(-(zz - h_c) / (2 * R)))
    v_z = -speed * shape
    amplitude = 0.1 * (1e4 if "hot" in broken else 1)

    def kinetic(height):
        return amplitude * (up / height) * np.exp(1 - up / height) * np.exp(-(rr / R) ** 2)

    p_k = kinetic(h_c)
    bump = 0.5 * np.exp(-((zz - 0.3 * R) / (0.1 * R)) ** 2) if "bump" in broken else 0
    p_c = 1e4 * (R / (4 * R_B) if "p_c with R" in broken else 1) * (np.tanh(up / (0.5 * R)) + bump) * (zz <= top)
    cube = TYPE_RADII ** (2 if "squares" in broken else 3)
    weight = TYPE_RADII ** (-1.0 if "small hot" in broken else 2.0)
    z_m = 3 * R if "h_m with R" in broken else 24 * R_B
    mix = 1 / (1 + np.exp(-(zz - z_m) / R_B))
    p_j = p_k[None] * (weight[:, None, None] / weight.sum() * (1 - mix[None]) + mix[None] / TYPE_RADII.size)
    if "species peak" in broken:  # below z_m the largest species peaks 4 r_b higher
        p_j[0] = kinetic(h_c + 4 * R_B) * p_j[0] / np.where(p_k > 0, p_k, 1.0) * (1 - mix) + p_j[0] * mix
    phi_j = phi[None] * (cube / cube.sum())[:, None, None]
    by_size = np.argsort(-TYPE_RADII, kind="stable")
    cumulative = np.empty_like(p_j)
    cumulative[by_size] = np.cumsum(p_j[by_size], axis=0)
    variables = {}
    for name, mean in {"solid_fraction": phi, "density": RHO * phi, "velocity_z": v_z, "kinetic_pressure": p_j.sum(0),
                       "contact_pressure": p_c, "partial_solid_fraction": phi_j, "partial_density": RHO * phi_j,
                       "partial_kinetic_pressure": p_j, "cumulative_kinetic_pressure": cumulative}.items():
        dims = ("species", "r", "z") if mean.ndim == 3 else ("r", "z")
        wiggle = rng.standard_normal((BLOCKS,) + mean.shape)
        blocks = mean * (1 + noise * (wiggle - wiggle.mean(axis=0)))
        variables |= {name: (dims, mean), f"{name}_block": (("block",) + dims, blocks),
                      f"{name}_uncertainty": (dims, np.std(blocks, axis=0, ddof=1) / math.sqrt(BLOCKS))}
    momentum = np.zeros(phi_j.shape + (3,))
    excess = 1 + 0.5 * (TYPE_RADII < 0.6 * R_B) * ("segregated" in broken)  # the smallest species' outflow
    momentum[..., 2] = RHO * phi_j * v_z * excess[:, None, None]
    wiggle = rng.standard_normal((BLOCKS,) + momentum.shape)
    variables |= {"partial_momentum": (("species", "r", "z", "i"), momentum),
                  "partial_momentum_block": (("block", "species", "r", "z", "i"),
                                             momentum * (1 + noise * (wiggle - wiggle.mean(axis=0))))}
    return xr.Dataset(variables, coords={"r": r, "z": z, "species": np.arange(7), "i": ["r", "theta", "z"]},
                      attrs={"blocks": BLOCKS, "width": width, "kernel_convention": "paper",
                             "kinetic_stress": "instantaneous"})


def _synthetic_sweep(broken=frozenset(), apertures=(4.0, 5.0, 6.5, 8.0), widths=(0.5, 1.0, 2.0)) -> SweepResults:
    """Four apertures with fields of the finest width, the widest (8 r_b) with every width; the
    reinsert runs' W_f the fields' flux through the orifice, the remove runs' W_r = W_f."""
    rng = np.random.default_rng(7)
    main = apertures[-1]
    results = SweepResults(directory=Path("."), manifest={}, big_radius=R_B, species_radius=TYPE_RADII, density=RHO,
                           gravity=G, cylinder_radius=16 * R_B, t_d=math.sqrt(2 * R_B / G), apertures=list(apertures),
                           reference_apertures=[main, 6.5, 5.0], widths=list(widths))
    for a in apertures:
        for w in widths if a == main else widths[:1]:
            results.fields[(a, w)] = _fields(a * R_B, w * R_B, rng, broken)
        at = (results.fields[(a, widths[0])]["density"] * results.fields[(a, widths[0])]["velocity_z"]).interp(z=0.0)
        W = -2 * math.pi * np.trapezoid(at.values * at["r"].values, at["r"].values)
        W_f = W * (1 + 4 * R_B / (a * R_B)) if "closure" in broken else W
        W_r = 1.2 * W_f if "closure" in broken else W_f
        results.summary[(a, "reinsert")] = {"flow": {"W_f": {"mean": W_f, "uncertainty": 0.002 * W}, "blocks": 5}}
        results.summary[(a, "remove")] = {"flow": {"W_f": {"mean": W_f, "uncertainty": 0.003 * W},
                                                   "W_r": {"mean": W_r, "uncertainty": 0.003 * W},
                                                   "phi_bulk": {"mean": 0.6, "uncertainty": 0.002},
                                                   "W_r_stationary": True, "blocks": 5}}
    return results


@pytest.fixture(scope="module")
def synthetic_tables():
    return {name: {f["number"]: f for f in tables(_synthetic_sweep(broken))["findings"]}
            for name, broken in (("paper", frozenset()), ("broken", BROKEN | {"closure"}))}


def test_fields_built_to_satisfy_the_paper_satisfy_its_findings(synthetic_tables):
    found = synthetic_tables["paper"]
    assert set(found) == {"1a", "1b", "1c", "2a", "2b", "3a", "3b", "3c", "3d", "3e", "3f", "4a", "4b", "4c", "5a",
                          "5b", "5c", "5d", "5e", "5f", "5g", "6a", "6b", "6c", "6d", "6e", "6f"}
    for number, f in found.items():
        assert f["criterion"] and f["quantity"] and f["figure"], f
        assert (f["verdict"] == F.UNMEASURABLE) == ("reason" in f), f
        if number not in ("3e", "6d"):  # no Beverloo flow rate; p_j, not p_j/φ_j, equal above h_m
            assert f["verdict"] == F.HOLDS, f
    assert found["6d"]["verdict"] == F.FAILS  # equal p_j are unequal p_j/φ_j: the two readings differ
    assert found["5c"]["slope"] == pytest.approx(0.9, rel=0.02) and abs(found["5c"]["value"]) < 0.2
    # the band r ≤ R/4 falls at s̄ times the speed the fields are built with (s the smoothed √ profile
    # of the fields at z = 0, the same at every height), so its acceleration is s̄² g; R = 4 r_b deviates most
    r = np.arange(0, 16 * R_B + 1e-9, R_B / 2)
    shape = xr.DataArray(smoothed_sqrt_profile(r, 4 * R_B, math.sqrt(2) * R_B / 2), coords={"r": r}, dims="r")
    assert found["5g"]["value"] == pytest.approx(float(axis_band(shape, 4 * R_B)) ** 2, rel=0.005)
    assert found["6a"]["value"] == pytest.approx(2, abs=0.01) and found["6b"]["value"] == pytest.approx(-1, abs=0.01)
    assert found["6f"]["value"] == pytest.approx(3, abs=1e-6)
    assert found["6c"]["value"] == pytest.approx(24 / 8, abs=0.1)  # z_m = 24 r_b, R = 8 r_b
    assert found["3a"]["value"] < 1e-3 and found["2b"]["value"] == pytest.approx(0, abs=1e-9)


def test_fields_built_not_to_satisfy_the_paper_fail_its_findings(synthetic_tables):
    found = synthetic_tables["broken"]
    failing = {"1a": "W_r = 1.2 W_f", "1c": "the smallest species' outflow 1.5 times its share",
               "2a": "W ∝ (1 + 4 r_b/R) R²", "2b": "W_f is not the fields' flux", "3a": "a parabola",
               "3d": "v_z(0) ∝ R", "3f": "a dip of φ at z = 3R", "4a": "a bump of p_c near the outlet",
               "4b": "bulk p_c ∝ R", "5b": "λ = 5 r_b for every R", "5c": "h_c = 5 r_b", "5d": "h_c + 4 (w − r_b/2)",
               "5e": "the largest species peaks 4 r_b higher", "5f": "max p_k about a tenth of max p_c", "5g": "a = 0.4 g",
               "6a": "p_j ∝ 1/r_j", "6e": "h_m = 3R", "6f": "φ_j ∝ r_j²"}
    for number, why in failing.items():
        assert found[number]["verdict"] == F.FAILS, (why, found[number])


def test_fields_without_block_averages_give_values_and_say_what_they_cannot_test():
    results = _synthetic_sweep(widths=(0.5,))
    for key, ds in results.fields.items():
        results.fields[key] = ds.drop_vars([name for name in ds.data_vars if name.endswith("_block")])
    t = tables(results)
    found = {f["number"]: f for f in t["findings"]}
    assert all(math.isnan(e["h_c_uncertainty"]) and math.isfinite(e["h_c"]) for e in t["transition"])
    for number in ("2b", "3b", "3f", "4b", "5a", "5c", "5f", "5g", "6a", "6f"):
        assert found[number]["verdict"] == F.UNMEASURABLE and F.NO_UNCERTAINTY in found[number]["reason"], \
            found[number]
    assert found["5d"]["reason"] == "fewer than two widths"
    # the centre velocity keeps the σ of the axis column: the empty-annulus fit still decides
    assert all(r["v_c_uncertainty"] > 0 for r in t["apertures"]) and found["3d"]["verdict"] == F.HOLDS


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
