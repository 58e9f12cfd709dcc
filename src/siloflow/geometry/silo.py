"""The silo's walls: an inner cylinder, a flat bottom plate with a circular orifice (docs/engine.md) or a
conical hopper down to the orifice, and the lid that closes the orifice.

The closest-point functions are plain scalar functions, compiled by each backend like
:mod:`siloflow.physics.contact` (:func:`compile_walls`). Each returns (overlap δ, n_x, n_y, n_z)
with n the unit vector from the closest wall point to the particle centre; δ ≤ 0 means no
contact. A wall is identified by its id (``CYLINDER``, ``PLATE``, ``CONE``), the index of its row
in the wall law table, of its spring slot and of the wall contact list; ``N_WALLS`` counts them.
The walls in use and their sizes are a vector in the layout of ``WALL_PARAMETERS``, made by
:meth:`Silo.parameters` and read by both backends.

Junctions that are concave seen from inside (cylinder–cone, cone–lid, cylinder–plate) are not
contacts of their own: each face counts a contact only while the foot of the perpendicular from
the centre lies on it, so a sphere in such a corner touches the two faces. The orifice rim, the
only convex edge, is a contact of the plate (flat bottom) or of the cone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Wall ids.
CYLINDER, PLATE, CONE = range(3)
N_WALLS = 3
WALL_NAMES = ("cylinder", "plate", "cone")
#: Entries of the wall parameter vector (Silo.parameters). PLATE_HOLE: radius of the hole in the
#: plate (0 when closed); PLATE_OUTER: outer radius of the plate (inf for the flat bottom, the
#: orifice radius for the hopper's lid); CONE_RIM: 1 when the cone ends in an open orifice.
(HAS_CYLINDER, CYLINDER_RADIUS, CYLINDER_BOTTOM, HAS_PLATE, PLATE_HOLE, PLATE_OUTER, HAS_CONE, CONE_BOTTOM_RADIUS,
 CONE_TOP_RADIUS, CONE_HEIGHT, CONE_RIM) = range(11)
WALL_PARAMETERS = 11


def cylinder_contact(x, y, z, radius, cylinder_radius, bottom_z):
    """Inner wall of a cylinder of radius R_c about the z axis, for z ≥ ``bottom_z``.

    ρ = √(x² + y²); contact when R_c − ρ < r; n = −(x, y, 0)/ρ points inward. Below ``bottom_z``
    (the top of a hopper) the foot of the perpendicular is off the face: no contact.
    """
    rho = math.sqrt(x * x + y * y)
    overlap = radius - (cylinder_radius - rho)
    if overlap <= 0.0 or rho == 0.0 or z < bottom_z:
        return -1.0, 0.0, 0.0, 0.0
    return overlap, -x / rho, -y / rho, 0.0


def plate_contact(x, y, z, radius, orifice_radius, outer_radius):
    """Zero-thickness plate at z = 0 covering R ≤ ρ ≤ R_out (R = 0: the closed plate, a full disc).

    Closest plate point: (x, y, 0) when ρ ≥ R (a face contact, n = ±z), otherwise the rim point
    at radius R in the particle's azimuth (an edge contact, n along centre − rim point). Beyond
    R_out (the hopper's lid meets the cone there) no contact.
    """
    rho = math.sqrt(x * x + y * y)
    if rho > outer_radius:
        return -1.0, 0.0, 0.0, 0.0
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


def cone_contact(x, y, z, radius, bottom_radius, top_radius, height, rim):
    """Inner face of a cone frustum from the orifice rim (ρ = R, z = 0) up to the cylinder
    (ρ = R_c, z = H), the hopper of half-angle θ = atan((R_c − R)/H) from the vertical.

    In the meridian plane the face is the segment P0 = (R, 0) → P1 = (R_c, H), unit tangent
    u = (P1 − P0)/L. The foot of the perpendicular is P0 + t u, t = (ρ − R, z)·u: for 0 ≤ t ≤ L
    a face contact; t > L is the cylinder's (no contact here); t < 0 is the rim point P0 (an
    edge contact) when ``rim`` (open orifice), the lid's otherwise. n = (centre − closest
    point)/distance, the meridian direction turned to the particle's azimuth.
    """
    rho = math.sqrt(x * x + y * y)
    length = math.sqrt((top_radius - bottom_radius) ** 2 + height * height)
    u_rho = (top_radius - bottom_radius) / length
    u_z = height / length
    t = (rho - bottom_radius) * u_rho + z * u_z
    if t > length or (t < 0.0 and not rim):
        return -1.0, 0.0, 0.0, 0.0
    t = max(t, 0.0)
    d_rho = rho - (bottom_radius + t * u_rho)
    d_z = z - t * u_z
    distance = math.sqrt(d_rho * d_rho + d_z * d_z)
    overlap = radius - distance
    if overlap <= 0.0 or distance == 0.0:
        return -1.0, 0.0, 0.0, 0.0
    if rho > 0.0:
        lateral = d_rho / (rho * distance)
        return overlap, lateral * x, lateral * y, d_z / distance
    # On the axis every point of a ring is equally close; their lateral pulls cancel.
    return overlap, 0.0, 0.0, (1.0 if d_z >= 0.0 else -1.0)


def compile_walls(jit, glue=None):
    """:func:`wall_geometry` compiled with ``glue`` (default ``jit``), the wall functions it calls
    with ``jit`` (``numba.njit`` or ``cuda.jit(device=True)``)."""
    cylinder = jit(cylinder_contact)
    plate = jit(plate_contact)
    cone = jit(cone_contact)

    def geometry(wall, x, y, z, r, walls):
        """(δ, n_x, n_y, n_z) of a sphere with wall ``wall`` (an id) of the walls ``walls`` (a vector
        in the WALL_PARAMETERS layout); δ = −1 when that wall is absent or not touched."""
        if wall == CYLINDER:
            if walls[HAS_CYLINDER] != 0.0:
                return cylinder(x, y, z, r, walls[CYLINDER_RADIUS], walls[CYLINDER_BOTTOM])
        elif wall == PLATE:
            if walls[HAS_PLATE] != 0.0:
                return plate(x, y, z, r, walls[PLATE_HOLE], walls[PLATE_OUTER])
        elif walls[HAS_CONE] != 0.0:
            return cone(x, y, z, r, walls[CONE_BOTTOM_RADIUS], walls[CONE_TOP_RADIUS], walls[CONE_HEIGHT],
                        walls[CONE_RIM] != 0.0)
        return -1.0, 0.0, 0.0, 0.0

    return (glue or jit)(geometry)


def compile_wall_clearance(jit):
    """:func:`wall_clearance` compiled with ``jit``."""

    def clearance(wall, x, y, z, walls):
        """A lower bound of the distance (m) from the point (x, y, z) to wall ``wall``, that changes
        by at most |Δx| when the point moves by Δx (inf when that wall is absent).

        Cylinder: R_c − ρ; plate (or lid): |z|, the distance to its plane; cone: the distance to
        its generating line in the meridian plane, |(ρ − R) u_z − z u_ρ|. Each is the distance to
        a surface that contains the face (or, for R_c − ρ, its lower bound), so a sphere of radius
        r whose centre has clearance c cannot touch that wall before it has moved c − r: a
        backend skips the walls a particle cannot reach before its next neighbour-list build.
        """
        if wall == CYLINDER:
            if walls[HAS_CYLINDER] != 0.0:
                return walls[CYLINDER_RADIUS] - math.sqrt(x * x + y * y)
        elif wall == PLATE:
            if walls[HAS_PLATE] != 0.0:
                return abs(z)
        elif walls[HAS_CONE] != 0.0:
            rise = walls[CONE_TOP_RADIUS] - walls[CONE_BOTTOM_RADIUS]
            length = math.sqrt(rise * rise + walls[CONE_HEIGHT] * walls[CONE_HEIGHT])
            return abs((math.sqrt(x * x + y * y) - walls[CONE_BOTTOM_RADIUS]) * walls[CONE_HEIGHT] - z * rise) / length
        return math.inf

    return jit(clearance)


#: The same, as plain Python (for readers and tests).
wall_geometry = compile_walls(lambda f: f)
wall_clearance = compile_wall_clearance(lambda f: f)


@dataclass(frozen=True)
class Silo:
    """Walls of a cylindrical silo with a flat bottom plate or a conical hopper and a circular
    orifice at z = 0 (SI units; the angle in degrees).

    cylinder_radius   R_c (m); None for no cylinder wall.
    orifice_radius    R (m) of the hole in the plate at z = 0; 0 makes a closed plate.
    orifice_open      False keeps the orifice closed (a full disc, or the hopper's lid) until it
                      is opened.
    plate             False for no bottom at all.
    outlet_z          a particle whose centre falls below this height (m) has left the silo and is
                      handed to the caller; None puts it 10 r_b below the orifice (set by the engine).
    hopper_half_angle θ (degrees from the vertical, 0 < θ < 90): a cone joins the cylinder at
                      z = H = (R_c − R)/tan θ to the orifice; 0 is the flat plate (docs/engine.md).
    """

    cylinder_radius: float | None = None
    orifice_radius: float = 0.0
    orifice_open: bool = False
    plate: bool = True
    outlet_z: float | None = None
    hopper_half_angle: float = 0.0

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
        if not (math.isfinite(self.hopper_half_angle) and 0 <= self.hopper_half_angle < 90):
            raise ValueError(f"silo: hopper_half_angle = {self.hopper_half_angle!r} must be 0 (flat bottom) or "
                             "between 0 and 90 degrees from the vertical")
        if self.has_hopper and (self.cylinder_radius is None or not self.plate):
            raise ValueError(f"silo: hopper_half_angle = {self.hopper_half_angle!r} needs a cylinder and a bottom")

    @classmethod
    def none(cls) -> Silo:
        """No walls at all (free particles)."""
        return cls(cylinder_radius=None, plate=False)

    @property
    def effective_orifice_radius(self) -> float:
        """The hole radius the particles see now: 0 while the orifice is closed."""
        return self.orifice_radius if self.orifice_open else 0.0

    @property
    def has_hopper(self) -> bool:
        return self.hopper_half_angle > 0

    @property
    def hopper_height(self) -> float:
        """H = (R_c − R) / tan θ, the height where the cone meets the cylinder (m); 0 when flat."""
        if not self.has_hopper:
            return 0.0
        return (self.cylinder_radius - self.orifice_radius) / math.tan(math.radians(self.hopper_half_angle))

    @property
    def walls_in_use(self) -> int:
        """1 + the highest wall id this silo has: the ids a loop over walls must visit (the flat
        silo's cone, the last id, is never there)."""
        return N_WALLS if self.has_hopper else PLATE + 1

    def parameters(self) -> np.ndarray:
        """The walls as the vector both backends read (layout ``WALL_PARAMETERS``)."""
        p = np.zeros(WALL_PARAMETERS)
        p[HAS_CYLINDER] = self.cylinder_radius is not None
        p[CYLINDER_RADIUS] = self.cylinder_radius or 0.0
        p[CYLINDER_BOTTOM] = self.hopper_height if self.has_hopper else -math.inf
        if self.has_hopper:
            # the plate is the lid over the orifice, there only while it is closed
            p[HAS_PLATE] = not self.orifice_open
            p[PLATE_HOLE] = 0.0
            p[PLATE_OUTER] = self.orifice_radius
            p[HAS_CONE] = 1.0
            p[CONE_BOTTOM_RADIUS] = self.orifice_radius
            p[CONE_TOP_RADIUS] = self.cylinder_radius
            p[CONE_HEIGHT] = self.hopper_height
            p[CONE_RIM] = self.orifice_open
        else:
            p[HAS_PLATE] = self.plate
            p[PLATE_HOLE] = self.effective_orifice_radius
            p[PLATE_OUTER] = math.inf
        return p
