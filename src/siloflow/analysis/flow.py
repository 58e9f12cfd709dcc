"""Flow-rate analysis of ``flow.csv``: steady-state window, block averages, W_f and W_r (docs/experiment.md)."""

from __future__ import annotations

import math

import numpy as np

from ..io.rundir import read_table  # noqa: F401  (the tables' reader, here for analysis users)


def block_average(values, blocks: int) -> tuple[float, float]:
    """Mean of ``values`` and its uncertainty from ``blocks`` equal consecutive blocks:
    the standard deviation of the block means over √blocks (rows that do not fill a block are
    left out of the blocks, not of the mean). NaN uncertainty with fewer than two blocks."""
    x = np.asarray(values, dtype=float)
    mean = float(np.mean(x)) if x.size else math.nan
    size = x.size // blocks
    if blocks < 2 or size == 0:
        return mean, math.nan
    means = x[: size * blocks].reshape(blocks, size).mean(axis=1)
    return mean, float(np.std(means, ddof=1) / math.sqrt(blocks))


def steady_window(w, blocks: int = 5) -> tuple[int, int] | None:
    """Rows [i0, i1) over which the series ``w`` (e.g. W_f per row) is steady, or None.

    The reference level is the median of the middle half of the series, the noise σ the standard
    deviation of the rows there. The series smoothed by a running mean over k rows enters the
    band |w̄ − level| ≤ 2.5 σ/√k at i0 (after the start-up transient) and leaves it for good
    after i1 − 1 (a silo that runs empty). The window must hold at least 2 × ``blocks`` rows.
    """
    w = np.asarray(w, dtype=float)
    n = w.size
    if n < 4 * blocks:
        return None
    middle = w[n // 4: 3 * n // 4]
    level, sigma = float(np.median(middle)), float(np.std(middle))
    if level <= 0:
        return None
    k = max(3, n // (4 * blocks))
    smooth = np.convolve(w, np.ones(k) / k, mode="same")
    inside = np.abs(smooth - level) <= 2.5 * max(sigma, 1e-12 * level) / math.sqrt(k)
    inside[: k // 2] = False  # the running mean is biased where it is cut off
    inside[n - k // 2:] = False
    hits = np.flatnonzero(inside)
    if hits.size == 0:
        return None
    i0, i1 = int(hits[0]), int(hits[-1]) + 1
    return (i0, i1) if i1 - i0 >= 2 * blocks else None


def fit_slope(t, y) -> float:
    """Slope of the least-squares line through (t, y); NaN with fewer than two points."""
    t = np.asarray(t, dtype=float)
    return float(np.polyfit(t, y, 1)[0]) if t.size >= 2 else math.nan


def steady_rows(table: dict[str, np.ndarray], blocks: int = 5, surface: bool = True) -> tuple[int, int] | None:
    """Rows [i0, i1) where W_f and (with ``surface``, if present) W_r are both steady
    (:func:`steady_window`), holding at least 2 × ``blocks`` rows; None if there are none."""
    names = ("W_f", "W_r") if surface else ("W_f",)
    windows = [steady_window(table[name], blocks) for name in names if name in table]
    i0 = max((win[0] for win in windows if win), default=0)
    i1 = min((win[1] for win in windows if win), default=0)
    return (i0, i1) if all(windows) and i1 - i0 >= 2 * blocks else None


def summarize_flow(table: dict[str, np.ndarray], cylinder_radius: float, density: float,
                   blocks: int = 5, surface: bool = True) -> dict:
    """Steady-state summary of a discharge table (columns t, W_f, h_s, phi_bulk, ...).

    The window is where both W_f and (if present) the per-row W_r are steady (:func:`steady_rows`;
    the free surface starts to move later than the outlet flow). W_f: block average of the per-row outlet flow over the steady window (its mean is exactly
    Δmass_out / Δt). W_r = v_s π R_c² ρ_p φ_bulk per block, v_s = −(slope of the mean
    free-surface height h_s fitted in the block), φ_bulk the block mean; mean and uncertainty
    over the blocks; ``W_r_stationary`` says whether the first and last ⌊blocks/2⌋ blocks of W_r
    agree within 3σ (a surface that still accelerates does not). ``phi_bulk_rate`` is dφ_bulk/dt over the window and ``dilation_flow``
    = −ρ_p π R_c² ⟨h_s⟩ dφ_bulk/dt the flow rate that a dilating bed hides from W_r (an
    estimate: the whole bed taken to dilate at the slab's rate); W_f ≈ W_r + dilation_flow. ``stationary`` compares the window's two halves (|Δ| ≤ 3 σ_Δ). With
    ``surface=False`` (reinsert mode: the free surface does not descend) only W_f is summarised.
    """
    t, w = table["t"], table["W_f"]
    out: dict = {"rows": int(t.size), "blocks": blocks}
    rows = steady_rows(table, blocks, surface)
    out["steady"] = rows is not None
    if rows is None:
        return out
    i0, i1 = rows
    size = (i1 - i0) // blocks
    out["window"] = [float(t[i0] - (t[1] - t[0])), float(t[i1 - 1])]  # row i covers (t_i − Δ, t_i]
    mean, err = block_average(w[i0:i1], blocks)
    out["W_f"] = {"mean": mean, "uncertainty": err, "unit": "kg/s"}
    half = (i1 - i0) // 2
    halves = [block_average(w[i0 + k * half: i0 + (k + 1) * half], max(2, blocks // 2)) for k in range(2)]
    gap = abs(halves[0][0] - halves[1][0])
    out["stationary"] = bool(gap <= 3 * math.hypot(halves[0][1], halves[1][1]))
    if not surface:
        return out
    area = math.pi * cylinder_radius**2
    v_s, phi, w_r = [], [], []
    for b in range(blocks):
        rows = slice(i0 + b * size, i0 + (b + 1) * size)
        v = -fit_slope(t[rows], table["h_s"][rows])
        p = float(np.mean(table["phi_bulk"][rows]))
        v_s.append(v)
        phi.append(p)
        w_r.append(v * area * density * p)
    for name, values, unit in (("W_r", w_r, "kg/s"), ("v_s", v_s, "m/s"), ("phi_bulk", phi, "")):
        out[name] = {"mean": float(np.mean(values)),
                     "uncertainty": float(np.std(values, ddof=1) / math.sqrt(blocks)), "unit": unit}
    # the surface of a tall bed starts to descend after the outlet flow and accelerates for a while
    half = blocks // 2
    early, late = np.mean(w_r[:half]), np.mean(w_r[-half:])
    spread = float(np.std(w_r, ddof=1)) * math.sqrt(2 / half)
    out["W_r_stationary"] = bool(abs(late - early) <= 3 * spread)
    # a bed that dilates while it drains descends slower than its mass falls: W_r misses
    # −ρ_p π R_c² h_s dφ_bulk/dt (the whole bed taken to dilate at the slab's rate)
    rate = fit_slope(t[i0:i1], table["phi_bulk"][i0:i1])
    out["phi_bulk_rate"] = {"mean": rate, "unit": "1/s"}
    out["dilation_flow"] = {"mean": -density * area * float(np.mean(table["h_s"][i0:i1])) * rate, "unit": "kg/s"}
    return out
