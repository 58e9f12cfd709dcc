"""Free surface and bulk solid fraction of a bed in a cylinder (SPEC §6), from particle arrays."""

from __future__ import annotations

import math

import numpy as np


def _column_weights(cylinder_radius: float, column: float, sub: int = 8):
    """Square columns of edge ``column`` covering the disc, and the fraction of each inside it."""
    n = int(math.ceil(cylinder_radius / column))
    edges = np.arange(-n, n + 1) * column
    fine = (np.arange(sub) + 0.5) / sub * column
    x = (edges[:-1, None] + fine[None, :]).reshape(-1)
    inside = (x[:, None] ** 2 + x[None, :] ** 2 <= cylinder_radius**2).reshape(2 * n, sub, 2 * n, sub)
    return n, inside.mean(axis=(1, 3))


def free_surface(positions, radii, cylinder_radius: float, column: float) -> tuple[float, float]:
    """Height of the free surface (m): (mean over the cross-section, highest point).

    The disc that the centres can reach, radius R_c − ``column``/2 (``column`` is about a particle
    diameter), is cut into square columns of edge ``column``; the surface in a column is its
    highest sphere top z + r (0 if the column is empty), and the mean is weighted by the area of
    each column inside that disc, so a crater counts with its true volume. Only spheres above the
    plate (z ≥ 0) count. The second value is the paper's estimator, the top of the highest sphere.
    """
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    keep = pos[:, 2] >= 0
    pos, rad = pos[keep], rad[keep]
    if pos.shape[0] == 0:
        return 0.0, 0.0
    n, weight = _column_weights(cylinder_radius - 0.5 * column, column)
    ix = np.clip(np.floor(pos[:, 0] / column).astype(np.int64) + n, 0, 2 * n - 1)
    iy = np.clip(np.floor(pos[:, 1] / column).astype(np.int64) + n, 0, 2 * n - 1)
    top = np.zeros((2 * n, 2 * n))
    np.maximum.at(top, (ix, iy), pos[:, 2] + rad)
    return float(np.sum(weight * top) / np.sum(weight)), float(np.max(pos[:, 2] + rad))


def volume_below(z_centre, radius, height):
    """Volume (m³) of each sphere below the plane z = ``height``: π (r + s)² (2r − s)/3,
    s = clip(height − z, −r, r)."""
    s = np.clip(height - np.asarray(z_centre, dtype=float), -radius, radius)
    return np.pi * (radius + s) ** 2 * (2 * radius - s) / 3.0


def slab_solid_fraction(positions, radii, cylinder_radius: float, z_low: float, z_high: float) -> float:
    """Solid fraction of the horizontal slab z_low < z < z_high of the cylinder: the exact volume
    of the spheres inside the slab over π R_c² (z_high − z_low)."""
    if not z_high > z_low:
        raise ValueError(f"slab: z_high = {z_high!r} must exceed z_low = {z_low!r}")
    z = np.asarray(positions, dtype=float)[:, 2]
    r = np.asarray(radii, dtype=float)
    inside = volume_below(z, r, z_high) - volume_below(z, r, z_low)
    return float(inside.sum() / (math.pi * cylinder_radius**2 * (z_high - z_low)))
