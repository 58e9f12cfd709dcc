"""The silo's walls: an inner cylinder and a flat bottom plate with a circular orifice (SPEC §4).

The closest-point functions are plain scalar functions, compiled by each backend like
:mod:`siloflow.physics.contact`. Each returns (overlap δ, n_x, n_y, n_z) with n the unit vector
from the closest wall point to the particle centre; δ ≤ 0 means no contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def cylinder_contact(x, y, z, radius, cylinder_radius):
    """Inner wall of a cylinder of radius R_c about the z axis.

    ρ = √(x² + y²); contact when R_c − ρ < r; n = −(x, y, 0)/ρ points inward.
    """
    rho = math.sqrt(x * x + y * y)
    overlap = radius - (cylinder_radius - rho)
    if overlap <= 0.0 or rho == 0.0:
        return -1.0, 0.0, 0.0, 0.0
    return overlap, -x / rho, -y / rho, 0.0


def plate_contact(x, y, z, radius, orifice_radius):
    """Zero-thickness plate at z = 0 covering ρ ≥ R (R = 0: the closed plate, a full disc).

    Closest plate point: (x, y, 0) when ρ ≥ R (a face contact, n = ±z), otherwise the rim point
    at radius R in the particle's azimuth (an edge contact, n along centre − rim point).
    """
    rho = math.sqrt(x * x + y * y)
    if rho >= orifice_radius:
        distance = abs(z)
        overlap = radius - distance
        if overlap <= 0.0:
            return -1.0, 0.0, 0.0, 0.0
        return overlap, 0.0, 0.0, (1.0 if z >= 0.0 else -1.0)
    if rho > 0.0:
        radial = (rho - orifice_radius) / rho  # negative: the rim lies outward of the centre
        dx = radial * x
        dy = radial * y
    else:
        # On the axis every rim point is equally close; their lateral pulls cancel.
        dx = 0.0
        dy = 0.0
    edge = orifice_radius - rho
    distance = math.sqrt(edge * edge + z * z)
    overlap = radius - distance
    if overlap <= 0.0 or distance == 0.0:
        return -1.0, 0.0, 0.0, 0.0
    if rho > 0.0:
        return overlap, dx / distance, dy / distance, z / distance
    return overlap, 0.0, 0.0, (1.0 if z >= 0.0 else -1.0)


@dataclass(frozen=True)
class Silo:
    """Walls of a cylindrical silo with a flat bottom plate and a circular orifice (SI units).

    cylinder_radius   R_c (m); None for no cylinder wall.
    orifice_radius    R (m) of the hole in the plate at z = 0; 0 makes a closed plate.
    orifice_open      False keeps the plate closed (a full disc) until the orifice is opened.
    plate             False for no bottom plate at all.
    outlet_z          a particle whose centre falls below this height (m) has left the silo and is
                      handed to the caller; None puts it 10 r_b below the plate (set by the engine).
    """

    cylinder_radius: float | None = None
    orifice_radius: float = 0.0
    orifice_open: bool = False
    plate: bool = True
    outlet_z: float | None = None

    def __post_init__(self):
        if self.cylinder_radius is not None and not (math.isfinite(self.cylinder_radius) and self.cylinder_radius > 0):
            raise ValueError(f"silo: cylinder_radius = {self.cylinder_radius!r} must be positive (m)")
        if not (math.isfinite(self.orifice_radius) and self.orifice_radius >= 0):
            raise ValueError(f"silo: orifice_radius = {self.orifice_radius!r} must be zero or positive (m)")
        if self.cylinder_radius is not None and self.orifice_radius >= self.cylinder_radius:
            raise ValueError(f"silo: orifice_radius = {self.orifice_radius!r} must be smaller than "
                             f"cylinder_radius = {self.cylinder_radius!r}")
        if self.outlet_z is not None and not (math.isfinite(self.outlet_z) and self.outlet_z < 0):
            raise ValueError(f"silo: outlet_z = {self.outlet_z!r} must be below the plate (negative, m)")

    @classmethod
    def none(cls) -> Silo:
        """No walls at all (free particles)."""
        return cls(cylinder_radius=None, plate=False)

    @property
    def effective_orifice_radius(self) -> float:
        """The hole radius the particles see now: 0 while the orifice is closed."""
        return self.orifice_radius if self.orifice_open else 0.0
