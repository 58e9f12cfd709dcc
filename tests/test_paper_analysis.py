"""The fits and read-offs of the paper's analysis against data of known parameters."""

import math

import numpy as np
import pytest
import xarray as xr

from siloflow.analysis.paper import (axis_profile, beverloo_fit, orifice_profile, profile_residual, sqrt_fit,
                                     transition_height)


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


def test_profile_residual_and_the_field_read_offs():
    r = np.linspace(0, 0.1, 41)
    R = 0.06
    shape = np.where(r < R, np.sqrt(np.clip(1 - (r / R) ** 2, 0, None)), 0.0)
    fit = profile_residual(r, 1.7 * shape, R)
    assert fit["amplitude"] == pytest.approx(1.7) and fit["relative_residual"] < 1e-12
    assert profile_residual(r, 1.7 * (1 - (r / R) ** 2), R)["relative_residual"] > 0.05
    z = np.linspace(-0.02, 0.1, 13)
    field = xr.DataArray(np.add.outer(r, 10 * z), coords={"r": r, "z": z}, dims=("r", "z"))
    np.testing.assert_allclose(orifice_profile(field).values, r, atol=1e-15)
    np.testing.assert_allclose(axis_profile(field).values, 10 * z)
    with pytest.raises(ValueError, match="not the axis"):
        axis_profile(field.isel(r=slice(1, None)))
