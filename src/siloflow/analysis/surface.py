"""Free surface and bulk solid fraction of a bed in a cylinder (docs/experiment.md), from particle arrays."""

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


DENSE_FRACTION = 0.3  # a layer is part of the dense bed above this solid fraction (half of φ_bulk ≈ 0.6)


def ring_edges(cylinder_radius: float, width: float) -> np.ndarray:
    """Edges (m) of rings about ``width`` (one largest diameter) wide over the disc that the
    centres of the largest spheres reach, radius R_c − width/2: a disc of radius 2 ``width`` on
    the axis (a ring as narrow there would hold a handful of spheres), then rings ``width`` wide,
    the outermost between ½ and 1½ widths. Centres beyond the reach (smaller spheres at the wall)
    count in the outermost ring, so that a ring's solid fraction by centres is the bed's, also at
    the wall."""
    reach = cylinder_radius - 0.5 * width
    rings = int(round(reach / width))
    if rings < 3:
        return np.array([0.0, reach])
    edges = np.arange(1, rings + 1) * width
    edges[0], edges[-1] = 0.0, reach
    return edges


def ring_of(x, y, edges: np.ndarray) -> np.ndarray:
    """The ring (see :func:`ring_edges`) that each point (x, y) lies in."""
    rho = np.hypot(np.asarray(x, float), np.asarray(y, float))
    return np.clip(np.searchsorted(edges, rho, side="right") - 1, 0, edges.size - 2)


def dense_surface(positions, radii, edges: np.ndarray, layer: float,
                  dense_fraction: float = DENSE_FRACTION) -> np.ndarray:
    """Height (m) of the centres at the top of the dense bed in each ring between ``edges``
    (:func:`ring_edges`).

    Each ring is cut into layers of height ``layer``; a layer's solid fraction f_k is the volume
    of the spheres whose centres lie in it over its volume. With k the highest layer where
    f_k ≥ ``dense_fraction``, the top is layer·(k + 1 + min(1, f_(k+1)/f_k)): the layer above
    counts by how full it is. 0 in a ring with no dense layer. Sparse particles above the bed (a
    rain of reinserted particles, a few perched on the surface) hardly raise it.
    """
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    keep = pos[:, 2] >= 0
    pos, rad = pos[keep], rad[keep]
    rings = edges.size - 1
    if pos.shape[0] == 0:
        return np.zeros(rings)
    ring = ring_of(pos[:, 0], pos[:, 1], edges)
    level = (pos[:, 2] / layer).astype(np.int64)
    solid = np.zeros((rings, int(level.max()) + 2))
    np.add.at(solid, (ring, level), 4.0 / 3.0 * np.pi * rad**3)
    fraction = solid / (np.pi * np.diff(edges**2)[:, None] * layer)
    top = np.zeros(rings)
    for k in range(rings):
        dense = np.flatnonzero(fraction[k] >= dense_fraction)
        if dense.size:
            d = dense[-1]
            top[k] = layer * (d + 1 + min(1.0, fraction[k, d + 1] / fraction[k, d]))
    return top
