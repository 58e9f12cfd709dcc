"""The fits and read-offs of the paper's analysis against data of known parameters."""

import math

import numpy as np
import pytest
import xarray as xr

from siloflow.analysis.paper import (axis_band, axis_profile, beverloo_fit, block_estimate, bootstrap_estimate,
                                     kernel_sigma, near_axis, orifice_profile, peak, smoothed_sqrt_profile, sqrt_fit,
                                     sqrt_profile_fit, transition_height)


def test_beverloo_fit_recovers_c_and_k_within_its_uncertainties():
    rng = np.random.default_rng(4)
    C, k, rho_b, d, g = 0.58, 1.5, 4500.0, 0.025, 10.0
    D = np.linspace(0.12, 0.4, 8)
    exact = C * rho_b * math.sqrt(g) * (D - k * d) ** 2.5
    sigma = 0.01 * exact
    fit = beverloo_fit(D, exact, sigma, rho_b, d, g)
    assert fit["C"] == pytest.approx(C, rel=1e-10) and fit["k"] == pytest.approx(k, rel=1e-9)
    pulls_C, pulls_k = [], []
    for _ in range(200):
        fit = beverloo_fit(D, exact + sigma * rng.standard_normal(D.size), sigma, rho_b, d, g)
        pulls_C.append((fit["C"] - C) / fit["C_uncertainty"])
        pulls_k.append((fit["k"] - k) / fit["k_uncertainty"])
    # the stated uncertainties are the actual scatter (first-order propagation)
    assert 0.8 < np.std(pulls_C) < 1.2 and 0.8 < np.std(pulls_k) < 1.2
    assert abs(np.mean(pulls_C)) < 0.3 and abs(np.mean(pulls_k)) < 0.3
    with pytest.raises(ValueError, match="at least two apertures, got 1"):
        beverloo_fit([0.1], [1.0], [0.1], rho_b, d)


def test_sqrt_fit_of_the_centre_velocity():
    R = np.array([0.05, 0.07, 0.09, 0.12])
    fit = sqrt_fit(R, -0.9 * np.sqrt(10 * R), 0.01 * np.ones(4))
    assert fit["a"] == pytest.approx(0.9) and fit["exponent"] == pytest.approx(0.5)
    assert fit["relative_residual"] < 1e-12
    assert fit["a_uncertainty"] == pytest.approx(0.01 / math.sqrt(np.sum(10 * R)))


def test_transition_height_is_the_vertex_of_the_maximum():
    z = np.linspace(-0.05, 0.3, 36)
    p = 5.0 - (z - 0.0731) ** 2  # a parabola: the refinement is exact
    assert transition_height(z, p) == pytest.approx(0.0731, abs=1e-12)
    below = np.exp(-((z + 0.02) / 0.05) ** 2)  # a maximum below the orifice does not count
    assert transition_height(z, below) == pytest.approx(z[z >= 0][0], abs=0.02)
    assert math.isnan(transition_height(z, np.full(z.size, np.nan)))
    rising = np.exp(z)  # the largest value at the end of the window: no refinement beyond it
    assert transition_height(z, rising, z_max=0.2) == pytest.approx(z[z <= 0.2][-1])


def test_transition_height_and_value_of_a_peak():
    z = np.linspace(-0.05, 0.3, 36)
    assert peak(z, 5.0 - (z - 0.0731) ** 2) == pytest.approx((0.0731, 5.0), abs=1e-12)
    assert all(math.isnan(x) for x in peak(z, np.full(z.size, np.nan)))


def test_the_smoothed_square_root_profile_and_its_fit():
    r = np.linspace(0, 0.1, 41)
    R, sigma = 0.06, 0.006
    shape = smoothed_sqrt_profile(r, R, sigma)
    np.testing.assert_allclose(smoothed_sqrt_profile(r, R, 0.0), np.sqrt(np.clip(1 - (r / R) ** 2, 0, None)) * (r < R))
    # a convolution keeps the flux: 2π ∫ s r dr = 2π R²/3, the rim is smeared beyond R, the centre lowered
    fine = np.linspace(0, R + 6 * sigma, 4001)
    assert np.trapezoid(smoothed_sqrt_profile(fine, R, sigma) * fine, fine) == pytest.approx(R**2 / 3, rel=1e-3)
    assert shape[0] < 1 and shape[r > R].max() > 0.01
    fit = sqrt_profile_fit(r, 1.7 * shape, R, sigma)
    assert fit["amplitude"] == pytest.approx(1.7) and fit["relative_residual"] < 1e-12
    unsmoothed = sqrt_profile_fit(r, 1.7 * shape, R, 0.0)  # the smoothing read as a departure from the shape
    assert unsmoothed["relative_residual"] > 10 * fit["relative_residual"] + 1e-3
    assert sqrt_profile_fit(r, 1.7 * (1 - (r / R) ** 2), R, sigma)["relative_residual"] > 0.05
    assert kernel_sigma({"width": 0.01, "kernel_convention": "paper"}) == pytest.approx(0.01 * math.sqrt(2))
    assert kernel_sigma({"width": 0.01, "kernel_convention": "standard-deviation"}) == 0.01
    assert kernel_sigma({"width": 0.01, "kernel_name": "gaussian"}) == 0.01  # files that do not say


def test_the_field_read_offs():
    r = np.linspace(0, 0.1, 41)
    z = np.linspace(-0.02, 0.1, 13)
    field = xr.DataArray(np.add.outer(r, 10 * z), coords={"r": r, "z": z}, dims=("r", "z"))
    np.testing.assert_allclose(orifice_profile(field).values, r, atol=1e-15)
    np.testing.assert_allclose(axis_profile(field).values, 10 * z)
    with pytest.raises(ValueError, match="not the axis"):
        axis_profile(field.isel(r=slice(1, None)))
    # the band r ≤ R/4 weighs each column by its annulus: the mean of r over a disc of radius b is 2b/3
    band = axis_band(field, 0.4)
    np.testing.assert_allclose(band.values, 10 * z + 2 * 0.1 / 3, atol=2e-4)
    assert axis_band(field, 0.001).values == pytest.approx(10 * z)  # narrower than a step: the axis column
    squared = xr.DataArray(np.add.outer(r**2, z), coords={"r": r, "z": z}, dims=("r", "z"))
    np.testing.assert_allclose(axis_band(squared.transpose("z", "r"), 0.4).values, axis_band(squared, 0.4).values)
    assert near_axis(xr.Dataset({"f": field}), 0.04)["r"].size == 5  # the columns that reach r ≤ 0.01 m


def _blocks(rng, mean, sigma, blocks=5):
    """Block averages about ``mean`` with independent noise of standard deviation ``sigma`` per block."""
    return mean[None] + sigma * rng.standard_normal((blocks,) + mean.shape)


def test_standard_errors_from_blocks_and_from_a_block_bootstrap():
    rng = np.random.default_rng(3)
    z = np.linspace(0, 1, 101)
    profile = np.exp(-((z - 0.4) / 0.1) ** 2)
    pulls, boot = [], []
    for _ in range(200):  # the mean of the profile over 0.3 ≤ z ≤ 0.5 (correlated rows) and its maximum
        blocks = _blocks(rng, np.tile(profile, (2, 1)), 0.05)
        blocks += 0.05 * rng.standard_normal((5, 1, 1))  # noise shared by every row of a block
        ds = xr.Dataset({"p": (("r", "z"), blocks.mean(0)), "p_block": (("block", "r", "z"), blocks)},
                        coords={"r": [0.0, 0.1], "z": z}, attrs={"blocks": 5})
        value, sigma, count = block_estimate(lambda get: float(get("p").isel(r=0).sel(z=slice(0.3, 0.5)).mean()), ds)
        truth = float(np.mean(profile[(z >= 0.3) & (z <= 0.5)]))
        pulls.append((value - truth) / sigma)
        height, spread, _ = bootstrap_estimate(lambda get: peak(z, get("p").isel(r=0).values)[0], ds, samples=50)
        boot.append((height - 0.4, spread))
    assert count == 5
    # five blocks: the pulls follow Student's t with 4 degrees of freedom (standard deviation √2)
    assert 1.2 < np.std(pulls) < 1.65 and abs(np.mean(pulls)) < 0.2
    errors, spreads = np.array(boot).T
    assert 0.6 < np.std(errors) / np.median(spreads) < 1.6
    ds = xr.Dataset({"p": (("r", "z"), np.tile(profile, (2, 1)))}, coords={"r": [0.0, 0.1], "z": z})
    value, sigma, count = block_estimate(lambda get: float(get("p").max()), ds)  # no blocks kept
    assert count == 0 and value == pytest.approx(1.0) and math.isnan(sigma)
