"""The paper's findings as numbers with uncertainties and a criterion each (paper §3).

Each function takes plain arrays (profiles read off the fields, rows of the flow tables) and
returns a dict with the measured ``value``, its ``uncertainty`` (NaN where there is none), the
``criterion`` in words and a ``verdict``: :data:`HOLDS`, :data:`FAILS` or :data:`UNMEASURABLE`
(the data cannot decide: too few apertures, or an uncertainty larger than the tolerance the
criterion allows). The report (``siloflow.report``) reads the fields and applies these.
"""

from __future__ import annotations

import math

import numpy as np

HOLDS, FAILS, UNMEASURABLE = "holds", "does not hold", "not measurable at this scale"

PHI_BULK_PAPER, PHI_BULK_TOLERANCE = 0.60, 0.02  # the paper's φ_bulk = 0.60 ± 0.02
SPREAD_TOLERANCE = 0.05       # relative spread of quantities that should be the same for all R
PROFILE_TOLERANCE = 0.05      # rms of a profile about √(1 − (r/R)²), relative to its centre value
PROFILE_EDGE = 0.9            # profiles are compared for r/R ≤ 0.9 (the kernel smooths the rim)
VANISHING = 0.1               # the contact pressure at the outlet, relative to its largest value
PRESSURE_SPREAD_TOLERANCE = 0.2  # "nearly independent of R"
EQUAL_SPECIES = 0.25          # species' p_j/φ_j equal within 25 % above h_m


def _result(value, uncertainty, criterion: str, verdict: str, **detail) -> dict:
    return {"value": _float(value), "uncertainty": _float(uncertainty), "criterion": criterion,
            "verdict": verdict, **detail}


def _float(x):
    return float(x) if x is not None else math.nan


def unmeasurable(criterion: str, reason: str, **detail) -> dict:
    return _result(math.nan, math.nan, criterion, UNMEASURABLE, reason=reason, **detail)


def flow_balance(w_f, w_f_err, w_r, w_r_err) -> dict:
    """W_f = W_r within 2σ for every aperture; ``value`` is the largest |W_f − W_r|/σ,
    σ = √(σ_f² + σ_r²)."""
    criterion = "|W_f − W_r| ≤ 2σ for every aperture (steady window of the remove runs)"
    w_f, w_f_err, w_r, w_r_err = (np.asarray(x, float) for x in (w_f, w_f_err, w_r, w_r_err))
    ok = np.isfinite(w_f) & np.isfinite(w_r) & (np.hypot(w_f_err, w_r_err) > 0)
    if not ok.any():
        return unmeasurable(criterion, "no aperture with a steady W_f and W_r")
    z = (w_f[ok] - w_r[ok]) / np.hypot(w_f_err[ok], w_r_err[ok])
    relative = (w_r[ok] - w_f[ok]) / w_f[ok]
    worst = float(np.max(np.abs(z)))
    return _result(worst, math.nan, criterion, HOLDS if worst <= 2 else FAILS, per_aperture_sigma=z.tolist(),
                   relative_difference=relative.tolist())


def bulk_fraction(phi, phi_err) -> dict:
    """The mean φ_bulk over the apertures against the paper's 0.60 ± 0.02."""
    criterion = f"|φ_bulk − {PHI_BULK_PAPER}| ≤ {PHI_BULK_TOLERANCE} (the paper's 0.60 ± 0.02)"
    phi, phi_err = np.asarray(phi, float), np.asarray(phi_err, float)
    ok = np.isfinite(phi)
    if not ok.any():
        return unmeasurable(criterion, "no aperture with a steady φ_bulk")
    mean = float(np.mean(phi[ok]))
    spread = float(np.std(phi[ok], ddof=1) / math.sqrt(ok.sum())) if ok.sum() > 1 else math.nan
    own = float(np.sqrt(np.nansum(phi_err[ok] ** 2)) / ok.sum())
    error = math.hypot(spread, own) if math.isfinite(spread) else own
    verdict = HOLDS if abs(mean - PHI_BULK_PAPER) <= PHI_BULK_TOLERANCE else FAILS
    return _result(mean, error, criterion, verdict)


def same_for_all(values, errors, criterion_name: str) -> dict:
    """Values that should be the same for every aperture: ``value`` is their relative spread
    (standard deviation over mean); holds when it is at most :data:`SPREAD_TOLERANCE`. Not
    measurable with fewer than three values, or when their mean relative uncertainty exceeds
    the tolerance (the spread would be noise)."""
    criterion = f"{criterion_name}: spread (std/mean) ≤ {SPREAD_TOLERANCE:g} over the apertures"
    values, errors = np.asarray(values, float), np.asarray(errors, float)
    ok = np.isfinite(values)
    if ok.sum() < 3:
        return unmeasurable(criterion, f"{int(ok.sum())} aperture(s) with a value, 3 needed",
                             values=values.tolist())
    mean = float(np.mean(values[ok]))
    spread = float(np.std(values[ok], ddof=1) / abs(mean))
    noise = float(np.nanmean(np.abs(errors[ok] / values[ok]))) if np.isfinite(errors[ok]).any() else math.nan
    detail = {"values": values.tolist(), "mean": mean, "mean_relative_uncertainty": noise,
              "ratio_to_mean": (values / mean).tolist()}
    if math.isfinite(noise) and noise > SPREAD_TOLERANCE:
        return _result(spread, math.nan, criterion, UNMEASURABLE, reason=f"the values' own uncertainty "
                       f"({noise:.2g}) exceeds the tolerance", **detail)
    return _result(spread, math.nan, criterion, HOLDS if spread <= SPREAD_TOLERANCE else FAILS, **detail)


def profile_rms(x, ratio) -> float:
    """rms of ``ratio`` (a profile over its value at r = 0) about √(1 − x²), for x = r/R ≤ 0.9."""
    x, ratio = np.asarray(x, float), np.asarray(ratio, float)
    inside = (x <= PROFILE_EDGE) & np.isfinite(ratio)
    return float(np.sqrt(np.mean((ratio[inside] - np.sqrt(1 - x[inside] ** 2)) ** 2)))


def follows_sqrt_profile(profiles: list[tuple]) -> dict:
    """v_z(r)/v_z(0) against r/R follows √(1 − (r/R)²) for every aperture: ``value`` is the
    largest rms (:func:`profile_rms`); ``profiles`` are (r/R, v(r)/v(0)) pairs."""
    criterion = f"rms of v_z(r)/v_z(0) − √(1 − (r/R)²) for r/R ≤ {PROFILE_EDGE:g} ≤ {PROFILE_TOLERANCE:g}, every R"
    if not profiles:
        return unmeasurable(criterion, "no velocity profile at the orifice")
    rms = [profile_rms(x, y) for x, y in profiles]
    worst = max(rms)
    return _result(worst, math.nan, criterion, HOLDS if worst <= PROFILE_TOLERANCE else FAILS, per_aperture=rms)


def collapse(profiles: list[tuple], name: str, upto: float = PROFILE_EDGE, variable: str = "r/R") -> dict:
    """Profiles y(x) of several apertures that should collapse onto one curve (x = r/R, or
    z/R): each is interpolated onto 19 points 0 ≤ x ≤ ``upto``; ``value`` is the rms over x of
    the standard deviation across the apertures."""
    criterion = f"{name}: rms over {variable} ≤ {upto:g} of the spread across R ≤ {SPREAD_TOLERANCE:g}"
    if len(profiles) < 2:
        return unmeasurable(criterion, f"{len(profiles)} aperture(s), 2 needed")
    grid = np.linspace(0, upto, 19)
    curves = np.array([np.interp(grid, np.asarray(x, float), np.asarray(y, float)) for x, y in profiles])
    spread = float(np.sqrt(np.mean(np.std(curves, axis=0, ddof=1) ** 2)))
    return _result(spread, math.nan, criterion, HOLDS if spread <= SPREAD_TOLERANCE else FAILS)


def power_law(radius, velocity, error) -> dict:
    """v_z(0) ∝ R^n by weighted least squares of ln v on ln R (σ_ln v = σ_v/v); holds when n
    is within 2σ_n of 1/2 (the paper's √R), not measurable when σ_n > 0.25."""
    criterion = "|n − 1/2| ≤ 2σ_n in v_z(0) ∝ Rⁿ"
    R, v, dv = (np.asarray(x, float) for x in (radius, velocity, error))
    ok = np.isfinite(v) & (v > 0) & np.isfinite(dv) & (dv > 0)
    if ok.sum() < 3:
        return unmeasurable(criterion, f"{int(ok.sum())} aperture(s) with v_z(0) and its uncertainty, 3 needed")
    (n, _), cov = np.polyfit(np.log(R[ok]), np.log(v[ok]), 1, w=v[ok] / dv[ok], cov="unscaled")
    chi2 = float(np.sum(((np.log(v[ok]) - np.polyval([n, _], np.log(R[ok]))) * v[ok] / dv[ok]) ** 2))
    scale = max(1.0, chi2 / max(ok.sum() - 2, 1))  # a poor fit widens the uncertainty
    sigma = float(math.sqrt(cov[0, 0] * scale))
    if sigma > 0.25:
        return _result(n, sigma, criterion, UNMEASURABLE, reason="σ_n > 0.25: the apertures span too little")
    return _result(n, sigma, criterion, HOLDS if abs(n - 0.5) <= 2 * sigma else FAILS)


def empty_annulus(radius, velocity, error, diameter: float, gravity: float) -> dict:
    """Beverloo's empty annulus in the centre velocity, v_z(0) = a √(g (R − k d/2)): linear in
    R as v² = α R + β, so k = −2β/(α d); uncertainties from the weighted fit's covariance.
    ``value`` is k; holds when k is within 2σ of the usual range 1–3 of Beverloo's k."""
    criterion = "k of v_z(0) = a √(g (R − k d/2)) in the usual range 1 ≤ k ≤ 3 (within 2σ)"
    R, v, dv = (np.asarray(x, float) for x in (radius, velocity, error))
    ok = np.isfinite(v) & np.isfinite(dv) & (dv > 0)
    if ok.sum() < 3:
        return unmeasurable(criterion, f"{int(ok.sum())} aperture(s), 3 needed")
    y, dy = v[ok] ** 2, 2 * v[ok] * dv[ok]
    (alpha, beta), cov = np.polyfit(R[ok], y, 1, w=1 / dy, cov="unscaled")
    k = -2 * beta / (alpha * diameter)
    grad = np.array([2 * beta / (alpha**2 * diameter), -2 / (alpha * diameter)])
    sigma = float(math.sqrt(grad @ cov @ grad))
    a = math.sqrt(alpha / gravity) if alpha > 0 else math.nan
    verdict = HOLDS if (1 - 2 * sigma) <= k <= (3 + 2 * sigma) else FAILS
    return _result(k, sigma, criterion, verdict, a=a)


def beverloo_ranges(C: float, C_err: float, k: float, k_err: float) -> dict:
    """Beverloo's C and k of W = C ρ_b √g (D − k d)^{5/2} against their usual ranges,
    0.5 ≤ C ≤ 0.7 and 1 ≤ k ≤ 3, within 2σ (the paper fits neither). ``value`` is C."""
    criterion = "Beverloo's C and k in the usual ranges 0.5 ≤ C ≤ 0.7, 1 ≤ k ≤ 3 (within 2σ); the paper fits neither"
    if not (math.isfinite(C_err) and math.isfinite(k_err)):
        return unmeasurable(criterion, "fewer than three apertures with a steady W_f")
    inside = (0.5 - 2 * C_err <= C <= 0.7 + 2 * C_err) and (1 - 2 * k_err <= k <= 3 + 2 * k_err)
    return _result(C, C_err, criterion, HOLDS if inside else FAILS, k=k, k_uncertainty=k_err)


def contact_pressure_profile(z, pressure, error, radius: float) -> dict:
    """The contact pressure on the axis over 0 ≤ z ≤ 2R: ``drops`` is the largest fall of p_c
    from one grid row to the next going up, in units of its uncertainty (none above 2σ:
    monotonic), ``outlet_ratio`` p_c(0)/max p_c (vanishes: ≤ :data:`VANISHING`)."""
    z, p, dp = (np.asarray(x, float) for x in (z, pressure, error))
    inside = (z >= 0) & (z <= 2 * radius) & np.isfinite(p)
    z, p, dp = z[inside], p[inside], np.where(np.isfinite(dp[inside]), dp[inside], 0.0)
    fall = p[:-1] - p[1:]
    sigma = np.hypot(dp[:-1], dp[1:])
    drops = float(np.max(np.where(sigma > 0, fall / np.where(sigma > 0, sigma, 1), np.where(fall > 0, np.inf, 0))))
    top = float(np.max(p))
    return {"drops_sigma": max(drops, 0.0), "outlet_ratio": float(p[0] / top) if top > 0 else math.nan,
            "monotonic": bool(drops <= 2), "vanishes": bool(top > 0 and p[0] / top <= VANISHING)}


def exponential_growth(z, pressure, z_low: float, z_high: float) -> dict:
    """ln p_k(z) fitted by a line over z_low ≤ z ≤ z_high (above h_c, below the bed's surface
    layer): the decay length λ (p ∝ e^(−z/λ)) and the fit's coefficient of determination r²."""
    z, p = np.asarray(z, float), np.asarray(pressure, float)
    inside = (z >= z_low) & (z <= z_high) & np.isfinite(p) & (p > 0)
    if inside.sum() < 4:
        return {"decay_length": math.nan, "r2": math.nan}
    slope, intercept = np.polyfit(z[inside], np.log(p[inside]), 1)
    residual = np.log(p[inside]) - (slope * z[inside] + intercept)
    total = np.sum((np.log(p[inside]) - np.mean(np.log(p[inside]))) ** 2)
    return {"decay_length": float(-1 / slope) if slope < 0 else math.nan,
            "r2": float(1 - np.sum(residual**2) / total) if total > 0 else math.nan}


def ordered(values, errors, increasing: bool) -> dict:
    """Whether ``values`` (one per species, largest radius first) fall (``increasing=False``)
    or rise with the species index, allowing steps the wrong way within 2σ; ``inversions``
    counts the significant wrong-way steps."""
    v, dv = np.asarray(values, float), np.asarray(errors, float)
    step = np.diff(v) if increasing else -np.diff(v)
    sigma = np.hypot(dv[:-1], dv[1:])
    sigma = np.where(np.isfinite(sigma), sigma, 0.0)
    inversions = int(np.sum(step < -2 * sigma))
    return {"inversions": inversions, "ordered": inversions == 0}


def equal_above(z, per_species, tolerance: float = EQUAL_SPECIES) -> float:
    """h_m: the lowest height above which every species' value (rows: species; columns: z) is
    within ``tolerance`` of their mean at every z (NaN if that never holds at the top)."""
    z = np.asarray(z, float)
    values = np.asarray(per_species, float)
    mean = np.mean(values, axis=0)
    close = np.all(np.abs(values - mean) <= tolerance * np.abs(mean), axis=0) & np.isfinite(mean) & (mean > 0)
    if not close[-1]:
        return math.nan
    k = close.size - 1
    while k > 0 and close[k - 1]:
        k -= 1
    return float(z[k])
