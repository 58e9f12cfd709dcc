"""Evaluation grids: an axisymmetric (r, z) grid for the silo and a Cartesian (x, y, z) grid.

Coordinates are any increasing arrays (m); :func:`parse_grid` builds uniform ones from a short
specification such as ``rz:64x256`` or ``xyz:40x40x120``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np


MAX_POINTS = 1e9  # a grid made from a spacing: more points than any field file could hold


def _axis(name: str, values) -> np.ndarray:
    values = np.ascontiguousarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size < 1 or not np.all(np.isfinite(values)):
        raise ValueError(f"grid axis {name} must be a 1-D array of finite values")
    if values.size > 1 and not np.all(np.diff(values) > 0):
        raise ValueError(f"grid axis {name} must be strictly increasing")
    return values


@dataclass(frozen=True, eq=False)
class AxisymmetricGrid:
    """Rings (r, z) about the silo axis; fields are exact azimuthal averages of the 3-D fields,
    with vectors and tensors in the cylindrical basis (e_r, e_θ, e_z) of each ring point."""
    r: np.ndarray
    z: np.ndarray
    components = ("r", "theta", "z")
    dims = ("r", "z")

    def __post_init__(self):
        object.__setattr__(self, "r", _axis("r", self.r))
        object.__setattr__(self, "z", _axis("z", self.z))
        if self.r[0] < 0:
            raise ValueError(f"grid radius must be ≥ 0, got {self.r[0]!r}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.r.size, self.z.size)

    def coords(self) -> dict:
        return {"r": self.r, "z": self.z}

    def describe(self) -> str:
        return f"rz:{self.r.size}x{self.z.size}"


@dataclass(frozen=True, eq=False)
class CartesianGrid:
    """Points (x, y, z); a slice is a grid with one value on an axis (e.g. y = [0])."""
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    components = ("x", "y", "z")
    dims = ("x", "y", "z")

    def __post_init__(self):
        for name in "xyz":
            object.__setattr__(self, name, _axis(name, getattr(self, name)))

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.x.size, self.y.size, self.z.size)

    def coords(self) -> dict:
        return {"x": self.x, "y": self.y, "z": self.z}

    def describe(self) -> str:
        return f"xyz:{self.x.size}x{self.y.size}x{self.z.size}"


def _centres(lo: float, hi: float, n: int) -> np.ndarray:
    """n cell centres spanning [lo, hi]."""
    edges = np.linspace(lo, hi, n + 1)
    return 0.5 * (edges[:-1] + edges[1:])


def parse_grid(spec: str, cylinder_radius: float, z_range: tuple[float, float],
               spacing: float | None = None) -> AxisymmetricGrid | CartesianGrid:
    """A grid from ``rz``, ``rz:NRxNZ``, ``xyz`` or ``xyz:NXxNYxNZ`` (also ``xz:NXxNZ``, the
    slice y = 0) over the silo: r ∈ [0, R_c], x, y ∈ [−R_c, R_c], z ∈ ``z_range``; without counts
    the points are ``spacing`` apart. Points are cell centres, except r, which starts on the axis."""
    match = re.fullmatch(r"(rz|xyz|xz)(?::(\d+(?:x\d+)*))?", spec.strip())
    if not match:
        raise ValueError(f"grid {spec!r} not understood: use rz, rz:NRxNZ, xz:NXxNZ or xyz:NXxNYxNZ")
    kind, counts = match.groups()
    z_lo, z_hi = z_range
    if not z_hi > z_lo:
        raise ValueError(f"grid height range [{z_lo!r}, {z_hi!r}] is empty")
    extent = {"r": cylinder_radius, "x": 2 * cylinder_radius, "y": 2 * cylinder_radius, "z": z_hi - z_lo}
    if counts is None:
        if spacing is None or not spacing > 0:
            raise ValueError(f"grid {spec!r} has no point counts: it needs a positive spacing, got {spacing!r}")
        total = math.prod(max(2.0, extent[a] / spacing) for a in kind)
        if total > MAX_POINTS:
            raise ValueError(f"grid {spec!r} with points {spacing:.3g} m apart would have {total:.3g} points, "
                             f"more than {MAX_POINTS:.0e}")
        n = [max(2, int(round(extent[a] / spacing))) for a in kind]
    else:
        n = [int(c) for c in counts.split("x")]
        if len(n) != len(kind) or min(n) < 1:
            raise ValueError(f"grid {spec!r} needs {len(kind)} positive counts (one per axis of {kind})")
    size = dict(zip(kind, n))
    z = _centres(z_lo, z_hi, size["z"])
    if kind == "rz":
        return AxisymmetricGrid(r=np.linspace(0.0, cylinder_radius, size["r"]), z=z)
    x = _centres(-cylinder_radius, cylinder_radius, size["x"])
    y = _centres(-cylinder_radius, cylinder_radius, size["y"]) if "y" in size else np.zeros(1)
    return CartesianGrid(x=x, y=y, z=z)
