"""The paper's findings as numbers with uncertainties and a criterion each (paper §3).

Each function takes plain arrays (values read off the fields and the flow tables, with their
standard errors) and returns a dict with the measured ``value``, its ``uncertainty`` (NaN where
there is none), the ``criterion`` in words and a ``verdict``: :data:`HOLDS`, :data:`FAILS` or
:data:`UNMEASURABLE` (the data cannot decide), with the ``reason`` when it is the last.

The tests, at level :data:`ALPHA`:

* a tolerance, |d| ≤ t (:func:`within`): holds when every |d_i| is inside it at one-sided level α
  ((t − |d_i|)/σ_i ≥ q_{1−α}: each must be shown inside, an intersection–union test that needs no
  correction for testing several); fails when Holm's step-down over the one-sided tests of
  |d_i| > t rejects one at family-wise level α; else not measurable;
* a sign (:func:`signed`): holds when d/σ ≥ q_{1−α}, fails when d/σ ≤ −q_{1−α};
* monotonic steps (:func:`monotonic`): Holm over the steps the wrong way.

q is Student's t with the blocks' degrees of freedom (B − 1) where the σ come from B blocks
(t_{0.95, 4} = 2.13: "2σ" with five blocks), the normal quantile otherwise. The report
(``siloflow.report``) reads the fields and applies these.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

HOLDS, FAILS, UNMEASURABLE = "holds", "does not hold", "not measurable at this scale"
ALPHA = 0.05  # one-sided level of each test; family-wise level of Holm's correction

PHI_BULK_PAPER, PHI_BULK_TOLERANCE = 0.60, 0.02  # the paper's φ_bulk = 0.60 ± 0.02
FLOW_BALANCE_TOLERANCE = 0.05   # |W_r − W_f|/W_f: what Fig. 2a's lines on symbols can show
SEGREGATION_TOLERANCE = 0.10    # a species' share of the outflow against its share of the bed, relative
CLOSURE_TOLERANCE = 0.05        # 2π ∫ P_z r dr at the orifice against W_f, relative
TREND_TOLERANCE = 0.05          # change across the apertures of a quantity that should not depend on R
PROFILE_TOLERANCE = 0.05        # rms of v_z(r) about the kernel-smoothed A √(1 − (r/R)²), over A
PROFILE_EDGE = 0.8              # orifice profiles are judged for r/R ≤ 0.8 (the rim is the kernel's)
COLLAPSE_TOLERANCE = 0.05       # rms spread across R of collapsed orifice profiles
ANNULUS_RANGE = (0.0, 3.0)      # k of v_z(0) = a √(g (R − k d/2)): pure √R (0) up to Beverloo's usual 3
VANISHING = 0.1                 # the contact pressure at the outlet, relative to its largest value
PRESSURE_SPREAD_TOLERANCE = 0.2  # "nearly independent of the outlet size"
LOG_COLLAPSE_TOLERANCE = 0.2    # rms spread across R of ln(p_k/p_k(h_c)): a fifth, on a semi-log plot
DECAY_TOLERANCE = 0.2           # λ/R of the exponential growth, relative to its mean
LINEAR_R2 = 0.9                 # r² of a line through ln p_k
FREE_FALL_TOLERANCE = 0.25      # the axis' mean-field acceleration below h_c over g
KINETIC_TO_CONTACT = 0.01       # "several orders of magnitude": at least two
EQUAL_ACROSS_TYPES = 0.25            # species' values equal within 25 % of their mean above h_m
H_M_TREND_TOLERANCE = 0.2       # change of h_m across the apertures, relative to its mean
CUBE_TOLERANCE = 0.3            # |n − 3| in φ_j ∝ r_j^n (10 % of the exponent)
NO_UNCERTAINTY = "no uncertainty (the field files keep no per-block averages)"


def quantile(dof: float | None = None) -> float:
    """q_{1−α}: Student's t with ``dof`` degrees of freedom, or the normal quantile."""
    return float(stats.norm.ppf(1 - ALPHA) if dof is None else stats.t.ppf(1 - ALPHA, dof))


def _survival(x, dof):
    return stats.norm.sf(x) if dof is None else stats.t.sf(x, dof)


def holm(p) -> np.ndarray:
    """Holm's step-down adjusted p-values: p_(k) (m − k + 1), made monotonic, capped at 1."""
    p = np.asarray(p, float)
    order = np.argsort(p)
    adjusted = np.minimum(1.0, np.maximum.accumulate(p[order] * (p.size - np.arange(p.size))))
    out = np.empty_like(p)
    out[order] = adjusted
    return out


def combine(*verdicts: str) -> str:
    """Fails when any part fails, holds when every part holds, else not measurable."""
    if FAILS in verdicts:
        return FAILS
    return HOLDS if all(v == HOLDS for v in verdicts) else UNMEASURABLE


def _float(x):
    return float(x) if x is not None else math.nan


def outcome(value, uncertainty, criterion: str, verdict: str, reason: str = "", **detail) -> dict:
    """A row's result: ``value``, ``uncertainty``, ``criterion``, ``verdict`` (with ``reason``
    when not measurable: by default, :data:`NO_UNCERTAINTY` when there is none) and the details."""
    out = {"value": _float(value), "uncertainty": _float(uncertainty), "criterion": criterion, "verdict": verdict}
    if verdict == UNMEASURABLE:
        out["reason"] = reason or (NO_UNCERTAINTY if math.isnan(out["uncertainty"]) else
                                   "the uncertainty is too large to decide")
    return {**out, **detail}


def unmeasurable(criterion: str, reason: str, **detail) -> dict:
    return outcome(math.nan, math.nan, criterion, UNMEASURABLE, reason, **detail)


def _too_few(values, usable) -> str:
    """Why a fit over the apertures cannot be made: no uncertainties, or too few values."""
    if np.isfinite(np.asarray(values, float)).sum() >= 3:
        return NO_UNCERTAINTY
    return f"{int(np.sum(usable))} aperture(s) with a value and its uncertainty, 3 needed"


def within(deviation, sigma, tolerance: float, dof: float | None = None) -> dict:
    """|d_i| ≤ ``tolerance`` for every i (module docstring): ``verdict``, ``margin`` (t − |d_i|)/σ_i
    and ``p_exceeds``, Holm-adjusted p-values of |d_i| > t. σ_i = 0 decides on the value alone;
    a missing σ makes it not measurable."""
    d, s = np.atleast_1d(np.asarray(deviation, float)), np.atleast_1d(np.asarray(sigma, float))
    s = np.broadcast_to(s, d.shape)
    if d.size == 0 or not np.all(np.isfinite(d)):
        return {"verdict": UNMEASURABLE, "reason": "not every aperture (or species) has a value", "margin": [],
                "p_exceeds": []}
    if not np.all(np.isfinite(s)):
        return {"verdict": UNMEASURABLE, "reason": NO_UNCERTAINTY, "margin": [], "p_exceeds": []}
    gap = tolerance - np.abs(d)
    with np.errstate(divide="ignore", invalid="ignore"):
        margin = np.where(s > 0, gap / np.where(s > 0, s, 1.0), np.where(gap >= 0, np.inf, -np.inf))
    p = holm(_survival(-margin, dof))
    if np.all(margin >= quantile(dof)):
        verdict = HOLDS
    elif np.any(p < ALPHA):
        verdict = FAILS
    else:
        verdict = UNMEASURABLE
    out = {"verdict": verdict, "margin": margin.tolist(), "p_exceeds": p.tolist()}
    if verdict == UNMEASURABLE:
        out["reason"] = ("outside the tolerance, but within its uncertainty" if np.any(gap < 0) else
                         "inside the tolerance, but not by enough for its uncertainty")
    return out


def signed(value: float, sigma: float, dof: float | None = None) -> str:
    """Whether ``value`` > 0: holds when value/σ ≥ q_{1−α}, fails when ≤ −q_{1−α}."""
    if not (math.isfinite(value) and math.isfinite(sigma)):
        return UNMEASURABLE
    z = value / sigma if sigma > 0 else math.copysign(math.inf, value)
    return HOLDS if z >= quantile(dof) else FAILS if z <= -quantile(dof) else UNMEASURABLE


def tolerance_row(value, uncertainty, deviations, sigmas, tolerance: float, criterion: str,
                  dof: float | None = None, **detail) -> dict:
    """A row whose verdict is :func:`within` of ``deviations`` (one per aperture or species)."""
    test = within(deviations, sigmas, tolerance, dof)
    return outcome(value, uncertainty, criterion, test["verdict"], test.get("reason", ""),
                   p_exceeds=test["p_exceeds"], **detail)


def relative_agreement(measured, measured_err, reference, reference_err, tolerance: float, criterion: str,
                       dof: float | None = None) -> dict:
    """d_i = m_i/r_i − 1 within ``tolerance`` for every i, σ_d = |m/r| √((σ_m/m)² + (σ_r/r)²);
    ``value`` is the d of largest |d|. ``p_different``: Holm-adjusted two-sided p-values of m = r
    (a difference the data resolve, even inside the tolerance)."""
    m, dm, r, dr = (np.asarray(x, float) for x in (measured, measured_err, reference, reference_err))
    ok = np.isfinite(m) & np.isfinite(r) & (r != 0)
    if not ok.any():
        return unmeasurable(criterion, "no value to compare")
    m, dm, r, dr = m[ok], dm[ok], r[ok], dr[ok]
    d = m / r - 1
    sigma = np.abs(m / r) * np.hypot(dm / m, dr / r)
    worst = int(np.argmax(np.abs(d)))
    with np.errstate(divide="ignore", invalid="ignore"):
        p_equal = holm(2 * _survival(np.abs(d) / sigma, dof)) if np.all(sigma > 0) else np.full(d.size, np.nan)
    return tolerance_row(d[worst], sigma[worst], d, sigma, tolerance, criterion, dof, relative_difference=d.tolist(),
                         relative_uncertainty=sigma.tolist(), p_different=p_equal.tolist())


def bulk_fraction(phi, phi_err) -> dict:
    """The mean φ_bulk over the apertures against the paper's 0.60 ± 0.02 (the paper's own range:
    the measured mean must fall inside it)."""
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
    return outcome(mean, error, criterion, verdict)


def line_fit(x, y, sigma) -> tuple[float, float, np.ndarray, float]:
    """Weighted least squares y = a x + b: (a, b, covariance of (a, b), χ²/dof). The covariance
    is widened by χ²/dof when that exceeds 1 (a poor fit)."""
    x, y, s = (np.asarray(v, float) for v in (x, y, sigma))
    (a, b), cov = np.polyfit(x, y, 1, w=1 / s, cov="unscaled")
    reduced = float(np.sum(((y - a * x - b) / s) ** 2) / max(x.size - 2, 1))
    return float(a), float(b), cov * max(1.0, reduced), reduced


def no_trend(x, values, errors, tolerance: float, criterion: str, variable: str) -> dict:
    """A quantity that should not depend on the aperture: the weighted line y = c₁ x + c₀ (x = 1/R
    or R); ``value`` is its change over the apertures relative to the mean,
    c₁ (max x − min x)/ȳ, within ``tolerance`` (:func:`within`). Needs three apertures."""
    x, y, dy = (np.asarray(v, float) for v in (x, values, errors))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(dy) & (dy > 0)
    if ok.sum() < 3:
        return unmeasurable(criterion, _too_few(y, ok), values=y.tolist())
    slope, _, cov, reduced = line_fit(x[ok], y[ok], dy[ok])
    mean = float(np.average(y[ok], weights=dy[ok] ** -2))
    span = float(x[ok].max() - x[ok].min())
    change, sigma = slope * span / mean, math.sqrt(cov[0, 0]) * span / abs(mean)
    return tolerance_row(change, sigma, change, sigma, tolerance, criterion, values=y.tolist(),
                         uncertainties=dy.tolist(), mean=mean, slope=slope, variable=variable,
                         reduced_chi2=reduced)


def standard_deviation(samples) -> np.ndarray:
    """The sample standard deviation along the first axis over the finite samples (NaN where
    fewer than two are)."""
    samples = np.asarray(samples, float)
    finite = np.isfinite(samples)
    count = finite.sum(axis=0)
    mean = np.where(finite, samples, 0.0).sum(axis=0) / np.maximum(count, 1)
    square = (np.where(finite, samples - mean, 0.0) ** 2).sum(axis=0) / np.maximum(count - 1, 1)
    return np.where(count >= 2, np.sqrt(square), np.nan)


def spread_across(curves, log: bool = False) -> float:
    """rms over the common abscissa of the standard deviation across the rows of ``curves``
    (one per aperture, all on the same abscissa); of their logarithm with ``log`` (abscissae
    where fewer than two are positive are left out)."""
    y = np.asarray(curves, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.log(np.where(y > 0, y, np.nan)) if log else y
    spread = standard_deviation(y)
    return float(np.sqrt(np.mean(spread[np.isfinite(spread)] ** 2)))


def smallness(value, sigma, tolerance: float, criterion: str, dof: float | None = None, **detail) -> dict:
    """A non-negative quantity (a spread, an rms) at most ``tolerance``."""
    return tolerance_row(value, sigma, value, sigma, tolerance, criterion, dof, **detail)


def empty_annulus(radius, velocity, error, diameter: float, gravity: float) -> dict:
    """v_z(0) ∝ √R with Beverloo's empty annulus, v_z(0) = a √(g (R − k d/2)) (paper §3: "v_z(R) ∼
    √R"): linear as v² = α R + β, k = −2β/(α d), σ_k from the weighted fit's covariance. Holds
    when k lies in :data:`ANNULUS_RANGE` (0: √R itself) within q σ_k and the fit is acceptable
    (χ² probability ≥ α); fails when the fit is poor or k is outside by more than q σ_k; else not
    measurable (q σ_k exceeds the range's width). Beside it: the free exponent n of v ∝ Rⁿ
    and the n the fitted annulus implies at the apertures' geometric mean (½ R/(R − k d/2))."""
    low, high = ANNULUS_RANGE
    criterion = (f"k of v_z(0) = a √(g (R − k d/2)) in {low:g} ≤ k ≤ {high:g} within q σ_k (k = 0: v_z(0) ∝ √R), "
                 f"χ² probability of the fit ≥ {ALPHA:g}")
    R, v, dv = (np.asarray(x, float) for x in (radius, velocity, error))
    ok = np.isfinite(v) & np.isfinite(dv) & (dv > 0) & (v > 0)
    if ok.sum() < 3:
        return unmeasurable(criterion, _too_few(v, ok))
    R, v, dv = R[ok], v[ok], dv[ok]
    alpha, beta, cov, reduced = line_fit(R, v**2, 2 * v * dv)
    k = -2 * beta / (alpha * diameter)
    grad = np.array([2 * beta / (alpha**2 * diameter), -2 / (alpha * diameter)])
    sigma = float(math.sqrt(grad @ cov @ grad))
    probability = float(stats.chi2.sf(reduced * (R.size - 2), R.size - 2))
    n, _, n_cov, _ = line_fit(np.log(R), np.log(v), dv / v)
    centre = float(np.exp(np.mean(np.log(R))))
    detail = {"a": math.sqrt(alpha / gravity) if alpha > 0 else math.nan, "exponent": n,
              "exponent_uncertainty": math.sqrt(n_cov[0, 0]),
              "annulus_exponent": 0.5 * centre / (centre - k * diameter / 2), "fit_probability": probability}
    q = quantile()
    if probability < ALPHA:
        return outcome(k, sigma, criterion, FAILS, **detail)
    if q * sigma > high - low:
        return outcome(k, sigma, criterion, UNMEASURABLE, f"q σ_k = {q * sigma:.2g} exceeds the range's width",
                       **detail)
    inside = low - q * sigma <= k <= high + q * sigma
    return outcome(k, sigma, criterion, HOLDS if inside else FAILS, **detail)


def beverloo_ranges(C: float, C_err: float, k: float, k_err: float) -> dict:
    """Beverloo's C and k of W = C ρ_b √g (D − k d)^{5/2} against their usual ranges,
    0.5 ≤ C ≤ 0.7 and 1 ≤ k ≤ 3, within 2σ (the paper fits neither). ``value`` is C."""
    criterion = "Beverloo's C and k in the usual ranges 0.5 ≤ C ≤ 0.7, 1 ≤ k ≤ 3 (within 2σ); the paper fits neither"
    if not (math.isfinite(C_err) and math.isfinite(k_err)):
        return unmeasurable(criterion, "fewer than three apertures with a steady W_f")
    inside = (0.5 - 2 * C_err <= C <= 0.7 + 2 * C_err) and (1 - 2 * k_err <= k <= 3 + 2 * k_err)
    return outcome(C, C_err, criterion, HOLDS if inside else FAILS, k=k, k_uncertainty=k_err)


def monotonic(steps, step_errors, total: float, total_error: float, dof: float | None = None) -> dict:
    """A profile that should change one way: ``steps`` between neighbouring grid rows, signed so
    that the expected way is positive, and the ``total`` change over the range. Fails when Holm
    over the one-sided tests of a step the wrong way rejects one (``wrong_way``: the steps it
    rejects) or when the total goes the wrong way (:func:`signed`); holds when no step does and
    the total is shown positive; else not measurable."""
    s, ds = np.asarray(steps, float), np.asarray(step_errors, float)
    if s.size == 0 or not np.all(np.isfinite(ds)):
        return {"verdict": UNMEASURABLE, "wrong_way": [], "largest_wrong_step_sigma": math.nan}
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(ds > 0, s / np.where(ds > 0, ds, 1.0), np.where(s >= 0, np.inf, -np.inf))
    rejected = holm(_survival(-z, dof)) < ALPHA
    overall = signed(total, total_error, dof)
    verdict = FAILS if rejected.any() else overall
    return {"verdict": verdict, "wrong_way": np.flatnonzero(rejected).tolist(),
            "largest_wrong_step_sigma": float(max(0.0, -z.min()))}


def exponential_growth(z, pressure, z_low: float, z_high: float) -> dict:
    """ln p(z) fitted by a line over z_low ≤ z ≤ z_high: the decay length λ (p ∝ e^(−z/λ), NaN
    unless p falls with z) and the fit's coefficient of determination r²."""
    z, p = np.asarray(z, float), np.asarray(pressure, float)
    inside = (z >= z_low) & (z <= z_high) & np.isfinite(p) & (p > 0)
    if inside.sum() < 4:
        return {"decay_length": math.nan, "r2": math.nan}
    slope, intercept = np.polyfit(z[inside], np.log(p[inside]), 1)
    residual = np.log(p[inside]) - (slope * z[inside] + intercept)
    total = np.sum((np.log(p[inside]) - np.mean(np.log(p[inside]))) ** 2)
    return {"decay_length": float(-1 / slope) if slope < 0 else math.nan,
            "r2": float(1 - np.sum(residual**2) / total) if total > 0 else math.nan}


def proportional(radius, height, error, diameter: float, criterion: str) -> dict:
    """h = a R + b with h ∝ R: the intercept b within one ``diameter`` (:func:`within`) and the
    slope a > 0 (:func:`signed`). ``value`` is b/d. Needs three apertures with an uncertainty."""
    R, h, dh = (np.asarray(x, float) for x in (radius, height, error))
    ok = np.isfinite(h) & np.isfinite(dh) & (dh > 0)
    if ok.sum() < 3:
        return unmeasurable(criterion, _too_few(h, ok))
    a, b, cov, reduced = line_fit(R[ok], h[ok], dh[ok])
    test = within(b, math.sqrt(cov[1, 1]), diameter)
    verdict = combine(test["verdict"], signed(a, math.sqrt(cov[0, 0])))
    return outcome(b / diameter, math.sqrt(cov[1, 1]) / diameter, criterion, verdict,
                   test.get("reason", "the slope a is not resolved"), slope=a, slope_uncertainty=math.sqrt(cov[0, 0]),
                   reduced_chi2=reduced)


def log_slope(radius, values) -> float:
    """The slope of ln y against ln r (least squares), NaN unless every y > 0."""
    r, y = np.asarray(radius, float), np.asarray(values, float)
    if not np.all(np.isfinite(y) & (y > 0)):
        return math.nan
    return float(np.polyfit(np.log(r), np.log(y), 1)[0])


def equal_above(z, per_species, tolerance: float = EQUAL_ACROSS_TYPES) -> float:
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
