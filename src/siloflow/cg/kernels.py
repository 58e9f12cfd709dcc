"""Coarse-graining kernels φ(R) and their integrals (docs/coarse-graining.md; paper §2.1, eqs. 3–8).

Three kernels, each normalised exactly over its (compact) support, ∫φ dV = 1:

* :class:`Gaussian` — the truncated Gaussian φ(R) = A exp(−|R|²/(2w²)) for |R| < c·w, with w the
  per-axis standard deviation (MercuryCG's convention, the library's default) and
  A = 1 / ((2π)^(3/2) σ³ [erf(κ/√2) − √(2/π) κ e^(−κ²/2)]), σ = w, κ = c (default 4);
* :class:`PaperGaussian` — the same function written as the paper writes it, φ(R) = A exp(−(|R|/2w)²)
  cut at |R| = 4w: a Gaussian of standard deviation σ = √2 w cut at κ = 2√2 standard deviations.
  Its w is the paper's: the paper's "w = r_b/2" is ``PaperGaussian(r_b / 2)`` = σ of 0.71 r_b;
* :class:`Lucy` — Lucy's polynomial φ(R) = 105/(16π h³) (1 + 3u)(1 − u)³, u = |R|/h < 1. Its per-axis
  standard deviation is h/√12, so h = √12 w gives the same w as the Gaussian.

The scalar functions below are Numba-compiled and take the kernel as four numbers
(kind, σ, h, A) and its tables; the :class:`Kernel` objects make them.
"""

from __future__ import annotations

import math
import numbers
from functools import cached_property

import numba as nb
import numpy as np

GAUSSIAN = 0
LUCY = 1
KINDS = {"gaussian": GAUSSIAN, "paper-gaussian": GAUSSIAN, "lucy": LUCY}
LUCY_CUTOFF = math.sqrt(12.0)  # h / w for Lucy's kernel (same per-axis standard deviation w)
PAPER_CUTOFF = 4.0  # the paper's kernel is cut at 4w
SQRT_HALF_PI = math.sqrt(0.5 * math.pi)
# what a kernel's width means: the per-axis standard deviation, or the paper's w (σ = √2 w)
STANDARD_DEVIATION, PAPER = "standard-deviation", "paper"


class Kernel:
    """A normalised coarse-graining kernel: :class:`Gaussian`, :class:`PaperGaussian` or :class:`Lucy`.

    width    w (m) in the kernel's ``convention``
    cutoff   c: the support radius is h = c·w
    sigma    σ (m), the per-axis standard deviation of the untruncated function
    """
    name: str
    kind: int
    convention: str = STANDARD_DEVIATION
    __slots__ = ("width", "cutoff", "__dict__")

    def __init__(self, width: float, cutoff: float):
        if not (isinstance(width, numbers.Real) and math.isfinite(width) and width > 0):
            raise ValueError(f"kernel width must be a positive length, got {width!r}")
        object.__setattr__(self, "width", float(width))
        object.__setattr__(self, "cutoff", float(cutoff))

    def __setattr__(self, name, value):
        raise AttributeError(f"{type(self).__name__} is immutable")

    def __eq__(self, other):
        return type(other) is type(self) and (other.width, other.cutoff) == (self.width, self.cutoff)

    def __hash__(self):
        return hash((type(self).__name__, self.width, self.cutoff))

    def __reduce__(self):  # pickled by its arguments (dask ships kernels to its workers)
        return (type(self), (self.width, self.cutoff) if type(self) is Gaussian else (self.width,))

    def __repr__(self):
        return f"{type(self).__name__}({self.width!r}" + (f", cutoff={self.cutoff!r})" if type(self) is Gaussian else ")")

    @property
    def sigma(self) -> float:
        """σ (m): the per-axis standard deviation (of the untruncated Gaussian)."""
        return self.width

    @property
    def support(self) -> float:
        """h = c·w (m): φ vanishes for |R| ≥ h."""
        return self.cutoff * self.width

    @property
    def kappa(self) -> float:
        """κ = h/σ: the cutoff in standard deviations."""
        return self.support / self.sigma

    @property
    def amplitude(self) -> float:
        """A (1/m³): the value of φ at R = 0."""
        h = self.support
        if self.kind == LUCY:
            return 105.0 / (16.0 * math.pi * h**3)
        kappa = self.kappa
        mass = math.erf(kappa / math.sqrt(2.0)) - math.sqrt(2.0 / math.pi) * kappa * math.exp(-0.5 * kappa**2)
        return 1.0 / ((2.0 * math.pi) ** 1.5 * self.sigma**3 * mass)

    def params(self) -> tuple[int, float, float, float]:
        """(kind, σ, h, A) as the compiled functions take them."""
        return self.kind, float(self.sigma), float(self.support), float(self.amplitude)

    @cached_property
    def _tables(self):  # in the instance's __dict__: made once per kernel
        nodes, weights = quadrature_table()
        scale = 2.0 / math.pi * self.amplitude * math.exp(-0.5 * self.kappa**2)
        return nodes, weights, series_table(self.kappa), series_terms(), series_coefficients(), scale

    def tables(self) -> tuple:
        """The quadrature rules and the cut-ring series (:func:`series_table`) as the compiled
        functions take them: (nodes, weights, series, terms, coefficients, (2/π) A e^(−κ²/2))."""
        return self._tables

    def __call__(self, distance) -> np.ndarray:
        """φ at the given distances |R| (m), vectorised (for tests and plots)."""
        d = np.asarray(distance, dtype=np.float64)
        return np.vectorize(lambda x: kernel_value(*self.params(), x * x))(d)

    def describe(self) -> str:
        if self.kind == LUCY:
            return f"Lucy, w = {self.width:.6g} m (h = √12 w = {self.support:.6g} m)"
        return f"truncated Gaussian, w = {self.width:.6g} m, cutoff {self.cutoff:g} w"


class Gaussian(Kernel):
    """The truncated Gaussian φ(R) = A exp(−|R|²/2w²) for |R| < h = c·w (c = ``cutoff``, 1–10,
    default 4), A normalising the truncated kernel exactly; w is the standard deviation."""
    name = "gaussian"
    kind = GAUSSIAN

    def __init__(self, width: float, cutoff: float = 4.0):
        if not (isinstance(cutoff, numbers.Real) and math.isfinite(cutoff) and 1.0 <= cutoff <= 10.0):
            raise ValueError(f"cutoff must be between 1 and 10 kernel widths, got {cutoff!r}")
        super().__init__(width, cutoff)


class PaperGaussian(Kernel):
    """The paper's kernel φ(R) = A exp(−(|R|/2w)²) for |R| < 4w, A normalising the truncated kernel
    exactly: a Gaussian of standard deviation σ = √2 w cut at 2√2 σ (paper §2.1)."""
    name = "paper-gaussian"
    kind = GAUSSIAN
    convention = PAPER

    def __init__(self, width: float):
        super().__init__(width, PAPER_CUTOFF)

    @property
    def sigma(self) -> float:
        return math.sqrt(2.0) * self.width

    def describe(self) -> str:
        return (f"truncated Gaussian exp(-(R/2w)^2) (the paper's convention), w = {self.width:.6g} m "
                f"(σ = √2 w = {self.sigma:.6g} m), cutoff 4 w")


class Lucy(Kernel):
    """Lucy's polynomial φ(R) = 105/(16π h³)(1 + 3u)(1 − u)³, u = |R|/h < 1, with h = √12 w, so that
    its per-axis standard deviation is w as for the Gaussian."""
    name = "lucy"
    kind = LUCY

    def __init__(self, width: float):
        super().__init__(width, LUCY_CUTOFF)


def make_kernel(name: str, width: float, cutoff: float | None = None) -> Kernel:
    """The kernel called ``name`` (``gaussian``, ``paper-gaussian`` or ``lucy``), as the command
    line names it."""
    if name not in KINDS:
        raise ValueError(f"unknown kernel {name!r}: choose one of {', '.join(KINDS)}")
    fixed = {"lucy": (Lucy, LUCY_CUTOFF, "√12 w"), "paper-gaussian": (PaperGaussian, PAPER_CUTOFF, "4 w")}
    if name in fixed:
        kernel, support, text = fixed[name]
        if cutoff is not None and not math.isclose(cutoff, support):
            raise ValueError(f"cutoff {cutoff!r} cannot be set for the {name} kernel (its support is {text})")
        return kernel(width)
    return Gaussian(width) if cutoff is None else Gaussian(width, cutoff)


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights mapped to [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


# Gauss–Legendre rules for integrands shaped like a Gaussian bump e^(−E t²) on [0, 1]: the rule
# NODE_COUNTS[k] errs by < 1e-8 (relative) for a fall E ≤ _FALL_LIMITS[k] across the interval
# (measured for every position of the bump's centre; tests/test_cg.py checks the moments).
NODE_COUNTS = np.array([4, 6, 8, 12, 16, 24])
_FALL_LIMITS = np.array([0.3, 2.0, 4.0, 12.5, 32.0, np.inf])


def quadrature_table() -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights on [0, 1] of each rule of NODE_COUNTS, rows padded with zeros."""
    nodes = np.zeros((NODE_COUNTS.size, NODE_COUNTS.max()))
    weights = np.zeros_like(nodes)
    for k, n in enumerate(NODE_COUNTS):
        nodes[k, :n], weights[k, :n] = gauss_legendre(int(n))
    return nodes, weights


@nb.njit(cache=True, inline="always")
def quadrature_rule(fall):
    """Index of the smallest rule good for a bump that falls by e^(−fall) across the interval."""
    for k in range(_FALL_LIMITS.shape[0] - 1):
        if fall <= _FALL_LIMITS[k]:
            return k
    return _FALL_LIMITS.shape[0] - 1


@nb.njit(cache=True, inline="always")
def kernel_value(kind, w, h, amplitude, distance_squared):
    """φ(R) for |R|² = distance_squared (1/m³)."""
    if distance_squared >= h * h:
        return 0.0
    if kind == GAUSSIAN:
        return amplitude * math.exp(-0.5 * distance_squared / (w * w))
    u = math.sqrt(distance_squared) / h
    v = 1.0 - u
    return amplitude * (1.0 + 3.0 * u) * v * v * v


@nb.njit(cache=True)
def _erf_difference(a, b):
    """erf(b) − erf(a) without cancellation when both are far in the same tail."""
    if a > 0.0:
        return math.erfc(a) - math.erfc(b)
    if b < 0.0:
        return math.erfc(-b) - math.erfc(-a)
    return math.erf(b) - math.erf(a)


@nb.njit(cache=True)
def segment_integral(kind, w, h, amplitude, ax, ay, az, bx, by, bz, table_x, table_w):
    """ψ = ∫₀¹ φ(a + s b) ds (1/m³): the kernel integrated along the branch from the particle centre
    x_i (s = 0) to x_i − b (s = 1), seen from r at offset a = r − x_i; b = r_ij = x_i − x_j for a pair
    (paper eq. 5).

    Gaussian: exact, including the truncation: with s₀ = −a·b/|b|² and d⊥ the distance from r to the
    line, ψ = A e^(−d⊥²/2w²) √(π/2) w/|b| [erf(|b|(s₂−s₀)/√2w) − erf(|b|(s₁−s₀)/√2w)] over the part
    [s₁, s₂] of [0, 1] within the support. Lucy: Gauss–Legendre (the rules of ``table_x``/``table_w``,
    :func:`quadrature_table`) on the same part, split where the branch passes closest to r (the
    integrand has a kink there).
    """
    length2 = bx * bx + by * by + bz * bz
    a2 = ax * ax + ay * ay + az * az
    if length2 == 0.0:
        return kernel_value(kind, w, h, amplitude, a2)
    s0 = -(ax * bx + ay * by + az * bz) / length2
    perpendicular2 = max(a2 - s0 * s0 * length2, 0.0)
    room = h * h - perpendicular2
    if room <= 0.0:
        return 0.0
    half = math.sqrt(room / length2)
    s1 = max(0.0, s0 - half)
    s2 = min(1.0, s0 + half)
    if s1 >= s2:
        return 0.0
    length = math.sqrt(length2)
    if kind == GAUSSIAN:
        scale = length / (math.sqrt(2.0) * w)
        return (amplitude * math.exp(-0.5 * perpendicular2 / (w * w)) * SQRT_HALF_PI * w / length
                * _erf_difference(scale * (s1 - s0), scale * (s2 - s0)))
    total = 0.0
    pieces = 2 if s1 < s0 < s2 else 1
    for piece in range(pieces):
        lo = s1 if piece == 0 else s0
        hi = (s0 if pieces == 2 else s2) if piece == 0 else s2
        rule = NODE_COUNTS.size - 1  # Lucy's polynomial in |R| is not a Gaussian bump: the finest rule
        for q in range(NODE_COUNTS[rule]):
            s = lo + (hi - lo) * table_x[rule, q]
            d2 = perpendicular2 + (s - s0) * (s - s0) * length2
            total += (hi - lo) * table_w[rule, q] * kernel_value(kind, w, h, amplitude, d2)
    return total


@nb.njit(cache=True)
def scaled_bessel_i012(k):
    """e^(−k) I₀(k), e^(−k) I₁(k), e^(−k) I₂(k) by their power series Σ (k/2)^(2m+n)/(m!(m+n)!).

    Used only for rings entirely inside the support, where k = rρ/w² ≤ κ²/4 (≤ 25 for κ ≤ 10): all
    terms are positive, so the series is exact to rounding."""
    if k == 0.0:
        return 1.0, 0.0, 0.0
    x = 0.25 * k * k
    t0 = 1.0
    t1 = 0.5 * k
    t2 = 0.125 * k * k
    s0 = t0
    s1 = t1
    s2 = t2
    m = 1
    while m < 200:
        t0 *= x / (m * m)
        t1 *= x / (m * (m + 1))
        t2 *= x / (m * (m + 2))
        s0 += t0
        s1 += t1
        s2 += t2
        if t0 < 1e-17 * s0:
            break
        m += 1
    scale = math.exp(-k)
    return s0 * scale, s1 * scale, s2 * scale


# --- ring moments of a cut ring as a series (Gaussian) ---------------------------------------------
#
# With D² = (r − ρ)² + dz², a = 2rρ/w², F = (h² − D²)/2w² and ε = F/a = (h² − D²)/(4rρ) (ε < 1 on a
# cut ring), t = sin(Δ/2) = √ε u turns the arc integral into
#
#     M_n = (2/π) A e^(−κ²/2) √ε ∫₀¹ e^(F(1 − u²)) c_n(εu²) (1 − εu²)^(−1/2) du,
#
# c₀ = 1, c₁ = cos Δ = 1 − 2x, (c₀ − c₂)/2 = sin²Δ = 4x(1 − x). Expanding in x = εu² gives
# M_n = (2/π) A e^(−κ²/2) √ε Σ_m γ_{n,m} ε^m g_m(F) with g_m(F) = e^F ∫₀¹ u^(2m) e^(−Fu²) du, a
# positive entire function of F alone (½ Σ_j F^j / ((m+½)(m+3/2)⋯(m+½+j))). g_m is tabulated once per
# kernel as Taylor polynomials of degree SERIES_DEGREE about the centres of cells 1/SERIES_CELLS wide
# in F ∈ [0, κ²/2]: every derivative of g_m is ≤ g_m, so the remainder is ≤ g_m (1/64)⁶/6! < 3e-14 g_m.
# The series is used for ε ≤ SERIES_MAX_EPSILON and stops when what is left is below SERIES_TOLERANCE of it.

SERIES_CELLS = 32  # cells per unit of F
SERIES_DEGREE = 5
SERIES_TERMS = 26
SERIES_MAX_EPSILON = 0.25
SERIES_TOLERANCE = 1e-12  # relative truncation of the series


def _binomial_series(exponent: float, n: int) -> np.ndarray:
    """Coefficients of (1 − x)^exponent."""
    c = np.ones(n)
    for m in range(1, n):
        c[m] = c[m - 1] * (m - 1 - exponent) / m
    return c


def series_coefficients() -> np.ndarray:
    """γ_{n,m} (3, SERIES_TERMS): rows M₀, M₁ and (M₀ − M₂)/2, without the factor (2/π) A e^(−κ²/2) √ε."""
    beta = _binomial_series(-0.5, SERIES_TERMS)   # (1 − x)^(−1/2)
    alpha = _binomial_series(0.5, SERIES_TERMS)   # (1 − x)^(1/2)
    first = beta.copy()
    first[1:] -= 2.0 * beta[:-1]                 # (1 − 2x)(1 − x)^(−1/2)
    half_difference = np.zeros(SERIES_TERMS)
    half_difference[1:] = 4.0 * alpha[:-1]       # 4x(1 − x)^(1/2)
    return np.array([beta, first, half_difference])


def series_terms() -> np.ndarray:
    """terms[e]: how many terms of the series leave less than SERIES_TOLERANCE of it for ε < 2^(−e)
    (the m-th term is at most 4 ε^m times the first)."""
    exponents = np.maximum(np.arange(64), 1)
    return np.minimum(np.ceil(np.log2(4.0 / SERIES_TOLERANCE) / exponents), SERIES_TERMS).astype(np.int64)


def _g_values(f: np.ndarray, orders: int) -> np.ndarray:
    """g_m(F) for m < orders at the points f, by the positive series ½ Σ_j F^j/((m+½)⋯(m+½+j))."""
    out = np.zeros((f.size, orders))
    for m in range(orders):
        term = np.full(f.size, 1.0 / (m + 0.5))
        total = term.copy()
        j = 1
        while np.any(term > 1e-18 * total):
            term = term * f / (m + 0.5 + j)
            total += term
            j += 1
        out[:, m] = 0.5 * total
    return out


def series_table(cutoff: float) -> np.ndarray:
    """Taylor coefficients of g_m about each cell centre F_c: table[cell, m, k] with
    g_m(F_c + δ) = Σ_k table[cell, m, k] δ^k. They follow from g_m' = g_m − g_{m+1}:
    g_m(F_c + δ) = e^δ Σ_i (−δ)^i/i! g_{m+i}(F_c)."""
    cells = int(math.ceil(0.5 * cutoff * cutoff * SERIES_CELLS)) + 1
    centres = (np.arange(cells) + 0.5) / SERIES_CELLS
    g = _g_values(centres, SERIES_TERMS + SERIES_DEGREE)
    table = np.zeros((cells, SERIES_TERMS, SERIES_DEGREE + 1))
    for k in range(SERIES_DEGREE + 1):
        for i in range(k + 1):
            table[:, :, k] += (-1.0) ** i / (math.factorial(i) * math.factorial(k - i)) * g[:, i:i + SERIES_TERMS]
    return table


@nb.njit(cache=True, fastmath=True)
def _cut_ring_series(series, terms, coefficients, scale, w, h, near2, product):
    """M₀, M₁, M₂ of a cut ring with ε ≤ SERIES_MAX_EPSILON from the tabulated series (see above);
    ``scale`` = (2/π) A e^(−κ²/2). The number of terms is read from ``terms`` (:func:`series_terms`)
    by ε's binary exponent, so that the loop has no test of its own to mispredict."""
    room = h * h - near2
    epsilon = 0.25 * room / product
    fall = 0.5 * room / (w * w)
    cell = min(int(fall * SERIES_CELLS), series.shape[0] - 1)
    delta = fall - (cell + 0.5) / SERIES_CELLS
    count = terms[min(-math.frexp(epsilon)[1], 63)]
    delta2 = delta * delta
    delta4 = delta2 * delta2
    m0 = 0.0
    m1 = 0.0
    half_difference = 0.0
    power = 1.0
    for m in range(count):
        # Estrin's scheme: three dependent steps instead of Horner's five
        g = ((series[cell, m, 0] + series[cell, m, 1] * delta) + delta2 * (series[cell, m, 2] + series[cell, m, 3] * delta)
             + delta4 * (series[cell, m, 4] + series[cell, m, 5] * delta)) * power
        m0 += coefficients[0, m] * g
        m1 += coefficients[1, m] * g
        half_difference += coefficients[2, m] * g
        power *= epsilon
    s = scale * math.sqrt(epsilon)
    return m0 * s, m1 * s, (m0 - 2.0 * half_difference) * s


@nb.njit(cache=True, inline="always")
def ring_moments(kind, w, h, amplitude, r, rho, dz, table_x, table_w, series, terms, coefficients, series_scale):
    """Azimuthal moments of φ between the ring (r, z) and a point at (ρ, z − dz):
    M_n = (1/2π) ∫ φ(R(Δ)) cos(nΔ) dΔ, n = 0, 1, 2, with |R|² = r² + ρ² − 2rρ cos Δ + dz² (1/m³).

    M₀ is the exact ring average of the 3-D kernel; M₁ and M₂ carry vectors and tensors into the
    cylindrical basis of the evaluation point. A ring entirely inside the support of the Gaussian
    has the closed form A e^(−((r−ρ)²+dz²)/2w²) e^(−k) I_n(k), k = rρ/w² (regular on the axis:
    M₁ = M₂ = 0 there). A ring cut by the support, |Δ| < θ_c, has the series of
    :func:`series_table` when sin²(θ_c/2) ≤ SERIES_MAX_EPSILON (all but the rings near the axis);
    the other cut rings, and Lucy's kernel, are integrated with Gauss–Legendre over [0, θ_c], the
    rule chosen (:func:`quadrature_rule`) from how far the Gaussian falls along the arc,
    (h² − |R(0)|²)/2w² (≤ κ²/2); Lucy's with the finest rule. ``series``, ``terms``, ``coefficients`` and
    ``series_scale`` = (2/π) A e^(−κ²/2) come from :meth:`Kernel.tables`.
    """
    near2 = (r - rho) * (r - rho) + dz * dz
    room = h * h - near2
    if room <= 0.0:
        return 0.0, 0.0, 0.0
    product = r * rho
    if kind == GAUSSIAN and room <= 4.0 * SERIES_MAX_EPSILON * product:
        return _cut_ring_series(series, terms, coefficients, series_scale, w, h, near2, product)
    return _ring_moments_quadrature(kind, w, h, amplitude, near2, product, table_x, table_w)


@nb.njit(cache=True)
def _ring_moments_quadrature(kind, w, h, amplitude, near2, product, table_x, table_w):
    """:func:`ring_moments` of a whole ring (Bessel closed form) or by Gauss–Legendre along the arc."""
    h2 = h * h
    far2 = near2 + 4.0 * product
    if far2 <= h2:
        if kind == GAUSSIAN:
            i0, i1, i2 = scaled_bessel_i012(product / (w * w))
            g = amplitude * math.exp(-0.5 * near2 / (w * w))
            return g * i0, g * i1, g * i2
        half_sine_edge = 1.0
        fall = 2.0 * product / (w * w)
    else:
        # sin(θ_c/2) from |R|² = h²: 4rρ sin²(θ_c/2) = h² − |R(0)|², exact for small arcs too
        half_sine_edge = min(1.0, math.sqrt(0.25 * (h2 - near2) / product))
        fall = 0.5 * (h2 - near2) / (w * w)
    rule = quadrature_rule(fall) if kind == GAUSSIAN else NODE_COUNTS.size - 1
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    if half_sine_edge <= 0.7:
        # in t = sin(Δ/2): dΔ = 2 dt/√(1 − t²), cos Δ = 1 − 2t² (no sine per node; the factor
        # 1/√(1 − t²) ≤ 1.4 is smooth on arcs up to 2 asin 0.7)
        for q in range(NODE_COUNTS[rule]):
            t = half_sine_edge * table_x[rule, q]
            value = table_w[rule, q] * kernel_value(kind, w, h, amplitude, near2 + 4.0 * product * t * t) / math.sqrt(1.0 - t * t)
            cosine = 1.0 - 2.0 * t * t
            m0 += value
            m1 += value * cosine
            m2 += value * (2.0 * cosine * cosine - 1.0)
        scale = 2.0 * half_sine_edge / math.pi
        return m0 * scale, m1 * scale, m2 * scale
    arc = 2.0 * math.asin(half_sine_edge)
    for q in range(NODE_COUNTS[rule]):
        half_sine = math.sin(0.5 * arc * table_x[rule, q])
        value = table_w[rule, q] * kernel_value(kind, w, h, amplitude, near2 + 4.0 * product * half_sine * half_sine)
        cosine = 1.0 - 2.0 * half_sine * half_sine
        m0 += value
        m1 += value * cosine
        m2 += value * (2.0 * cosine * cosine - 1.0)
    scale = arc / math.pi
    return m0 * scale, m1 * scale, m2 * scale
