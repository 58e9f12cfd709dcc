"""Species table: the radii of the particle types and what follows from them (docs/engine.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STEEL_DENSITY = 7520.0  # kg/m^3, the paper's particle material
PAPER_BIG_RADIUS = 1.0 / 64.0  # m, r_b


@dataclass(frozen=True)
class SpeciesTable:
    """Radii of the particle species and their density.

    ``radius[s]`` in m, ``density`` in kg/m^3. Mass m = ρ 4/3 π r³ (kg), moment of inertia
    I = 2/5 m r² (kg m²), both per species. The table is ordered as given; the paper's table is
    ordered from the largest to the smallest radius.
    """

    radius: tuple[float, ...]
    density: float = STEEL_DENSITY

    def __post_init__(self):
        radii = tuple(float(r) for r in np.atleast_1d(np.asarray(self.radius, dtype=float)))
        if not radii:
            raise ValueError("species table: at least one radius is needed")
        for r in radii:
            if not (math.isfinite(r) and r > 0):
                raise ValueError(f"species table: radius {r!r} must be a positive finite number (m)")
        if len(set(radii)) != len(radii):
            raise ValueError(f"species table: radii {radii!r} must be distinct")
        if not (math.isfinite(self.density) and self.density > 0):
            raise ValueError(f"species table: density {self.density!r} must be positive (kg/m^3)")
        object.__setattr__(self, "radius", radii)

    @classmethod
    def paper(cls, big_radius: float = PAPER_BIG_RADIUS, count: int = 7,
              smallest_fraction: float = 9.0 / 16.0, density: float = STEEL_DENSITY) -> SpeciesTable:
        """The paper's polydispersity: ``count`` radii evenly spaced from r_b down to 9/16 r_b.

        docs/engine.md reads the paper's statements as (7 types, largest r_b, smallest r_b/2 + r_b/16).
        """
        if count < 1:
            raise ValueError(f"species count {count!r} must be at least 1")
        if not 0 < smallest_fraction <= 1:
            raise ValueError(f"smallest_fraction {smallest_fraction!r} must be in (0, 1]")
        if count == 1:
            return cls((big_radius,), density)
        return cls(tuple(np.linspace(big_radius, smallest_fraction * big_radius, count)), density)

    @property
    def count(self) -> int:
        return len(self.radius)

    @property
    def radii(self) -> np.ndarray:
        """Radii as a float64 array (m)."""
        return np.array(self.radius, dtype=np.float64)

    @property
    def mass(self) -> np.ndarray:
        """m = ρ 4/3 π r³ per species (kg)."""
        return self.density * 4.0 / 3.0 * np.pi * self.radii**3

    @property
    def inertia(self) -> np.ndarray:
        """I = 2/5 m r² per species (kg m²), a solid sphere."""
        return 0.4 * self.mass * self.radii**2

    @property
    def median_radius(self) -> float:
        """r_m: the middle entry of the table (the paper's Fig. 7)."""
        return self.radius[(self.count - 1) // 2]

    def index_of(self, radii) -> np.ndarray:
        """Species index of each radius in ``radii``; every radius must be in the table (rel. 1e-9)."""
        radii = np.asarray(radii, dtype=np.float64)
        table = self.radii
        idx = np.abs(radii[..., None] - table).argmin(axis=-1)
        bad = np.abs(table[idx] - radii) > 1e-9 * table[idx]
        if np.any(bad):
            raise ValueError(f"radius {float(radii[bad].flat[0])} is not in the species table {self.radius}")
        return idx.astype(np.int32)
