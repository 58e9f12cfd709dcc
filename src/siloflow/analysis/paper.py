"""The numbers the paper reads off its fields and flow rates (paper §3, SPEC §8).

Plain NumPy on arrays (or xarray fields on an (r, z) grid): profiles at the orifice and on the
axis, the transition height h_c, the Beverloo fit of W(D) and the √R fit of v_z(0).
"""

from __future__ import annotations

import math

import numpy as np


def orifice_profile(field, z: float = 0.0):
    """An (r, z) field on the plane of the orifice (linear interpolation between grid rows)."""
    return field.interp(z=z)


def axis_profile(field):
    """An (r, z) field on the axis r = 0 (the grid's first radius)."""
    if float(field["r"][0]) != 0.0:
        raise ValueError(f"the grid's first radius is {float(field['r'][0])!r}, not the axis")
    return field.isel(r=0)


def transition_height(z, pressure, z_min: float = 0.0, z_max: float = math.inf) -> float:
    """h_c: the height of the maximum of ``pressure``(z) for z_min ≤ z ≤ z_max (paper Fig. 8),
    refined by the parabola through the largest sample and its two neighbours."""
    z, p = np.asarray(z, float), np.asarray(pressure, float)
    above = np.flatnonzero((z >= z_min) & (z <= z_max) & np.isfinite(p))
    if above.size == 0:
        return math.nan
    k = above[np.argmax(p[above])]
    if 0 < k < z.size - 1 and z[k - 1] >= z_min:
        p0, p1, p2 = p[k - 1], p[k], p[k + 1]
        curvature = p0 - 2 * p1 + p2
        if curvature < 0 and p1 >= max(p0, p2):  # a maximum of the samples, not the end of the window
            shift = 0.5 * (p0 - p2) / curvature  # vertex offset in grid steps (uniform z)
            return float(z[k] + shift * (z[k + 1] - z[k]))
    return float(z[k])


def beverloo_fit(diameter, flow_rate, uncertainty, bulk_density: float, particle_diameter: float,
                 gravity: float = 10.0) -> dict:
    """Fit W = C ρ_b √g (D − k d)^{5/2} (Beverloo) to flow rates W(D) with uncertainties.

    Linear in D after W^{2/5} = a D + b with a = (C ρ_b √g)^{2/5}, b = −a k d: a weighted least
    squares (weights from the propagated σ of W^{2/5}); C = a^{5/2}/(ρ_b √g), k = −b/(a d), their
    uncertainties from the covariance of (a, b) (first order). ``residual`` is the rms of
    (W − W_fit)/σ. Needs at least two diameters (three for uncertainties).
    """
    D, W, dW = (np.asarray(x, float) for x in (diameter, flow_rate, uncertainty))
    if D.size < 2:
        raise ValueError(f"a Beverloo fit needs at least two apertures, got {D.size}")
    y = W ** 0.4
    sigma = np.where(np.isfinite(dW) & (dW > 0), 0.4 * W ** -0.6 * dW, np.nan)
    if np.all(np.isfinite(sigma)):
        weights = 1 / sigma
    else:
        weights = np.ones_like(y)
    if D.size >= 3:
        (a, b), cov = np.polyfit(D, y, 1, w=weights, cov="unscaled" if np.all(np.isfinite(sigma)) else True)
    else:
        a, b = np.polyfit(D, y, 1)
        cov = np.full((2, 2), np.nan)
    scale = bulk_density * math.sqrt(gravity)
    C = a ** 2.5 / scale
    k = -b / (a * particle_diameter)
    dC_da = 2.5 * a ** 1.5 / scale
    grad_k = np.array([b / (a ** 2 * particle_diameter), -1 / (a * particle_diameter)])
    fitted = C * scale * np.clip(D - k * particle_diameter, 0, None) ** 2.5
    residual = float(np.sqrt(np.mean(((W - fitted) / dW) ** 2))) if np.all(dW > 0) else math.nan
    return {"C": float(C), "C_uncertainty": float(dC_da * math.sqrt(cov[0, 0])),
            "k": float(k), "k_uncertainty": float(math.sqrt(grad_k @ cov @ grad_k)),
            "residual": residual, "bulk_density": bulk_density, "particle_diameter": particle_diameter,
            "fitted": fitted.tolist()}


def sqrt_fit(radius, velocity, uncertainty=None, gravity: float = 10.0) -> dict:
    """Fit v_z(0) = a √(g R) (paper Fig. 5: v_z(0) ∝ √R) by weighted least squares through the
    origin; ``a`` is dimensionless. Also the free power law v = c R^n (``exponent``)."""
    R, v = np.asarray(radius, float), np.abs(np.asarray(velocity, float))
    x = np.sqrt(gravity * R)
    s = np.ones_like(v) if uncertainty is None else np.asarray(uncertainty, float)
    s = np.where(np.isfinite(s) & (s > 0), s, np.nanmean(s[np.isfinite(s) & (s > 0)]) if np.any(s > 0) else 1.0)
    a = float(np.sum(x * v / s**2) / np.sum(x**2 / s**2))
    a_err = float(1 / math.sqrt(np.sum(x**2 / s**2)))
    exponent = float(np.polyfit(np.log(R), np.log(v), 1)[0]) if R.size >= 2 else math.nan
    relative = float(np.sqrt(np.mean((v / (a * x) - 1) ** 2)))
    return {"a": a, "a_uncertainty": a_err, "exponent": exponent, "relative_residual": relative}


def profile_residual(r, values, radius: float) -> dict:
    """How well an orifice profile follows v(0) √(1 − (r/R)²) (paper Fig. 5b): the amplitude v(0)
    by least squares over r < R and the rms residual relative to it."""
    r, v = np.asarray(r, float), np.asarray(values, float)
    inside = r < radius
    shape = np.sqrt(1 - (r[inside] / radius) ** 2)
    amplitude = float(np.sum(shape * v[inside]) / np.sum(shape**2))
    rms = float(np.sqrt(np.mean((v[inside] - amplitude * shape) ** 2)))
    return {"amplitude": amplitude, "relative_residual": rms / abs(amplitude) if amplitude else math.nan}
