"""The numbers the paper reads off its fields and flow rates (paper §3; docs/reproduce.md).

Plain NumPy on arrays (or xarray fields on an (r, z) grid): profiles at the orifice and on the
axis (the r = 0 column the figures draw, and the band r ≤ R/4 the findings read), the transition
height h_c, the Beverloo fit of W(D), the √R fit of v_z(0) and the kernel-smoothed √(1 − (r/R)²)
profile; and the standard errors of any quantity formed from the fields, from their per-block
averages (``<name>_block``, dimension ``block``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import i0e

from .findings import standard_deviation

AXIS_BAND = 0.25  # axis quantities are means over the disc r ≤ R/4
BOOTSTRAP_SAMPLES = 200


def orifice_profile(field, z: float = 0.0):
    """An (r, z) field on the plane of the orifice (linear interpolation between grid rows)."""
    return field.interp(z=z)


def axis_profile(field):
    """An (r, z) field on the axis r = 0 (the grid's first radius)."""
    _require_axis(field)
    return field.isel(r=0)


def _require_axis(field):
    if float(field["r"][0]) != 0.0:
        raise ValueError(f"the grid's first radius is {float(field['r'][0])!r}, not the axis")


def _band_weights(r, radius: float, band: float) -> np.ndarray:
    edge = band * radius
    middle = 0.5 * (r[1:] + r[:-1])
    low, high = np.clip(np.r_[0.0, middle], 0, edge), np.clip(np.r_[middle, np.inf], 0, edge)
    weights = high**2 - low**2
    if not weights.any():
        weights[0] = 1.0
    return weights


def axis_band(field, radius: float, band: float = AXIS_BAND):
    """The mean of an (r, z) field over the disc r ≤ band·R about the axis, weighted by area:
    column k stands for the annulus between its midpoints with its neighbours, clipped to
    [0, band·R] (weight (r_hi² − r_lo²)/2); NaN samples are left out. A band narrower than half a
    grid step is the axis column."""
    _require_axis(field)
    weights = _band_weights(field["r"].values, radius, band)
    columns = np.flatnonzero(weights > 0)
    part = field.isel(r=columns)
    values = np.moveaxis(part.values, part.get_axis_num("r"), -1)
    valid = np.isfinite(values)
    with np.errstate(invalid="ignore"):
        mean = np.where(valid, values, 0.0) @ weights[columns] / (valid @ weights[columns])
    return part.isel(r=0, drop=True).copy(data=mean)


def near_axis(ds, radius: float, band: float = AXIS_BAND):
    """The columns of a field file that :func:`axis_band` reads (the rest left out, so that
    quantities read on the axis are cheap to form again and again)."""
    return ds.isel(r=np.flatnonzero(_band_weights(ds["r"].values, radius, band) > 0))


def transition_height(z, pressure, z_min: float = 0.0, z_max: float = math.inf) -> float:
    """h_c: the height of the maximum of ``pressure``(z) for z_min ≤ z ≤ z_max (paper Fig. 8),
    refined by the parabola through the largest sample and its two neighbours (:func:`peak`)."""
    return peak(z, pressure, z_min, z_max)[0]


def peak(z, values, z_min: float = 0.0, z_max: float = math.inf) -> tuple[float, float]:
    """(height, value) of the maximum of ``values``(z) for z_min ≤ z ≤ z_max: the vertex of the
    parabola through the largest sample and its two neighbours when that sample is a maximum of
    three (uniform z), else the largest sample itself; (NaN, NaN) without a finite sample."""
    z, p = np.asarray(z, float), np.asarray(values, float)
    above = np.flatnonzero((z >= z_min) & (z <= z_max) & np.isfinite(p))
    if above.size == 0:
        return math.nan, math.nan
    k = above[np.argmax(p[above])]
    if 0 < k < z.size - 1 and z[k - 1] >= z_min:
        p0, p1, p2 = p[k - 1], p[k], p[k + 1]
        curvature = p0 - 2 * p1 + p2
        if curvature < 0 and p1 >= max(p0, p2):  # a maximum of the samples, not the end of the window
            shift = 0.5 * (p0 - p2) / curvature  # vertex offset in grid steps
            return float(z[k] + shift * (z[k + 1] - z[k])), float(p1 - 0.25 * (p0 - p2) * shift)
    return float(z[k]), float(p[k])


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


def kernel_sigma(attrs: dict) -> float:
    """σ (m), the per-axis standard deviation of a Gaussian kernel from a field file's attributes:
    ``width`` is σ in the "standard-deviation" convention, and the paper's w (φ ∝ e^(−|R|²/4w²),
    σ = √2 w) in the "paper" one (:func:`kernel_convention`)."""
    return float(attrs["width"]) * (math.sqrt(2) if kernel_convention(attrs) == "paper" else 1.0)


def kernel_convention(attrs: dict) -> str:
    """What a field file's ``width`` means: "paper" (the paper's w) or "standard-deviation" (σ);
    files without ``kernel_convention`` say it by the kernel's name."""
    if "kernel_convention" in attrs:
        return str(attrs["kernel_convention"])
    return "paper" if attrs.get("kernel_name") == "paper-gaussian" else "standard-deviation"


def smoothed_sqrt_profile(r, radius: float, sigma: float, nodes: int = 2000) -> np.ndarray:
    """√(1 − (r'/R)²) for r' < R (0 beyond) convolved over the plane with a Gaussian of standard
    deviation σ, at the radii ``r``: s(r) = ∫₀^R √(1 − r'²/R²) e^(−(r − r')²/2σ²) Ĩ₀(r r'/σ²) r' dr'/σ²
    (Ĩ₀ = e^(−x) I₀(x), the azimuthal integral), by the midpoint rule; a σ below two of its steps
    (σ = 0 included) gives the profile itself."""
    r = np.asarray(r, float)
    if sigma < 2 * radius / nodes:
        return np.sqrt(np.clip(1 - (r / radius) ** 2, 0, None)) * (r < radius)
    rp = (np.arange(nodes) + 0.5) * radius / nodes
    shape = np.sqrt(1 - (rp / radius) ** 2)
    kernel = np.exp(-((r[:, None] - rp[None, :]) ** 2) / (2 * sigma**2)) * i0e(r[:, None] * rp[None, :] / sigma**2)
    return (kernel * shape * rp).sum(axis=1) * (radius / nodes) / sigma**2


def sqrt_profile_fit(r, values, radius: float, sigma: float = 0.0, upto: float = 0.8) -> dict:
    """v(r) ≈ A s(r), s the √(1 − (r/R)²) profile smoothed by the kernel of standard deviation
    σ (:func:`smoothed_sqrt_profile`; paper Fig. 5b), by least squares over r/R ≤ ``upto``:
    the amplitude A (the centre value the kernel would not smooth) and the rms residual over A."""
    r, v = np.asarray(r, float), np.asarray(values, float)
    inside = (r <= upto * radius) & np.isfinite(v)
    shape = smoothed_sqrt_profile(r[inside], radius, sigma)
    amplitude = float(np.sum(shape * v[inside]) / np.sum(shape**2))
    rms = float(np.sqrt(np.mean((v[inside] - amplitude * shape) ** 2)))
    return {"amplitude": amplitude, "relative_residual": rms / abs(amplitude) if amplitude else math.nan}


def block_count(ds) -> int:
    """How many per-block averages a field file keeps (0 without ``<name>_block`` variables)."""
    return int(ds.attrs.get("blocks", 0)) if any(name.endswith("_block") for name in ds.data_vars) else 0


def _views(datasets, pick):
    """One getter per dataset: name → ``pick(ds, name)``."""
    return [lambda name, ds=ds: pick(ds, name) for ds in datasets]


def block_estimate(statistic, *datasets) -> tuple[np.ndarray, np.ndarray, int]:
    """A quantity formed from fields and its standard error from their blocks:
    ``statistic(get₁, get₂, …)`` (one getter per dataset, name → DataArray) on the averaged fields
    is the value; on block b of every dataset (``<name>_block``) it gives q_b, and
    σ = std(q_b)/√B. The blocks are consecutive stretches of time, so whatever correlates the
    grid rows within a block is in the spread. Returns (value, σ, B); σ is NaN without blocks."""
    value = np.asarray(statistic(*_views(datasets, lambda ds, name: ds[name])), float)
    blocks = min(block_count(ds) for ds in datasets)
    if blocks < 2:
        return value, np.full(value.shape, np.nan), blocks
    per_block = np.array([statistic(*_views(datasets, lambda ds, name, b=b: ds[f"{name}_block"].isel(block=b)))
                          for b in range(blocks)], float)
    return value, standard_deviation(per_block) / math.sqrt(blocks), blocks


def bootstrap_estimate(statistic, *datasets, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0):
    """As :func:`block_estimate`, with σ from a block bootstrap, for quantities that are not smooth
    in the fields (the height of a maximum): the statistic on the mean of B blocks drawn with
    replacement, ``samples`` times; σ is their standard deviation times √(B/(B − 1)) (the
    bootstrap's bias on a mean of B). NaN where more than half the draws give none."""
    value = np.asarray(statistic(*_views(datasets, lambda ds, name: ds[name])), float)
    blocks = min(block_count(ds) for ds in datasets)
    if blocks < 2:
        return value, np.full(value.shape, np.nan), blocks
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(samples):
        pick = rng.integers(0, blocks, blocks)
        draws.append(statistic(*_views(datasets, lambda ds, name: ds[f"{name}_block"].isel(block=pick).mean("block"))))
    draws = np.array(draws, float)
    sigma = standard_deviation(draws) * math.sqrt(blocks / (blocks - 1))
    return value, np.where(np.isfinite(draws).mean(axis=0) > 0.5, sigma, np.nan), blocks
