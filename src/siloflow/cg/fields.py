"""Continuum fields from particle snapshots (docs/coarse-graining.md; paper §2.1, eqs. 3–8).

Per snapshot the *primary* fields are accumulated — they are linear in the particles:

    ρ = Σ m_i φ(r − x_i)                  density (kg/m³), and Σ V_i φ the solid fraction φ_s
    P = Σ m_i v_i φ                       momentum density (kg/(m² s))
    K = Σ m_i v_i ⊗ v_i φ                 momentum flux (Pa)
    σ^c = −Σ_pairs f_ij ⊗ r_ij ψ_ij − Σ_walls f_iw ⊗ (x_i − c_iw) ψ_iw     contact stress (Pa)
    t = Σ_walls f_iw φ(r − c_iw)           force density of the walls on the particles (N/m³)

and the same ρ_j, φ_j, P_j, K_j per species; they are averaged over the snapshots (and, on an
(r, z) grid, exactly over the azimuth). The velocity is V = P/ρ of the averages (0 where
φ_s < 1e-6).

The kinetic stresses are not linear in the particles. Two definitions are offered:

* ``instantaneous`` (the default, the paper's eq. 7): the fluctuation is taken against the
  velocity field of the same snapshot, v'_i = v_i(t) − V(r, t), so per snapshot
  σ^k = −(K − P⊗V) and s^j = −(K_j − P_j⊗V − V⊗P_j + ρ_j V⊗V) with that snapshot's fields, and
  these are averaged over the snapshots. On an (r, z) grid V(r, θ, z, t) depends on θ, so they are
  formed at points around each ring and averaged over them
  (:func:`~siloflow.cg.accumulate.accumulate_kinetic_axisymmetric`).
* ``mean-field``: σ^k = −(⟨K⟩ − ⟨P⟩⊗⟨V⟩) from the time averages, the fluctuation about the mean
  velocity field. It exceeds the instantaneous one by the snapshot-to-snapshot variance of the
  coarse-grained velocity, ⟨ρ⟩(⟨V V⟩ − ⟨V⟩⟨V⟩) to first order.

Either way Σ_j s^j = σ^k exactly, with v' relative to the global V (paper eq. 8). Stresses are tension-
positive; pressures p = −tr σ/3 are positive under compression. Tensors: first index = force (or
velocity) component, second = branch (or velocity) component. Uncertainties are standard errors
from block averages: the snapshots are split into B consecutive blocks, the derived fields are
formed per block, and their standard deviation over the blocks (ddof = 1) is divided by √B.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numba
import numpy as np
import xarray as xr

from .accumulate import (CHANNELS, EMPTY_SOLID_FRACTION, N_CHANNELS, N_PARTIAL_CHANNELS, PARTIAL_CHANNELS,
                         accumulate_axisymmetric, accumulate_cartesian, accumulate_kinetic_axisymmetric,
                         ring_points)
from .grids import AxisymmetricGrid, CartesianGrid
from .kernels import Kernel

MEMORY_LIMIT = 8 * 2**30  # bytes of per-frame fields a Fields object holds before it sums pairs of frames
INSTANTANEOUS, MEAN_FIELD = "instantaneous", "mean-field"  # the definitions of the kinetic stresses
KINETIC_DEFINITIONS = (INSTANTANEOUS, MEAN_FIELD)
ARC_SPACING = 0.5  # points of a ring for the instantaneous kinetic stresses: at most σ/2 of arc apart
SIGN_CONVENTION = ("stress is tension-positive (sigma = -sum f (x) branch psi for contacts); pressure p = -tr(sigma)/3 "
                   "is positive under compression; tensor index 1 = force/velocity component, index 2 = branch/velocity "
                   "component")


@dataclass(frozen=True, eq=False)
class Frame:
    """One configuration to coarse-grain (SI units).

    position, velocity (N, 3); radius (N,); species (N,) int indices into the species table
    (negative: a particle in no species, counted in the totals only) ``species_radius``,
    ``species_mass`` (S,), which the frame carries so that nothing has to be
    passed alongside it. ``mass`` (N,) defaults to species_mass[species]; given alone (LIGGGHTS
    dumps carry masses), the species' masses are the means over their particles. pair_index (M, 2)
    are row indices (not ids) of the two particles, pair_force (M, 3) the force on the first;
    wall_index (W,), wall_force (W, 3) on the particle, wall_point (W, 3) the contact point.
    ``has_contacts`` False: no contact data (the contact stress is then absent)."""
    time: float
    position: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    species: np.ndarray
    species_radius: np.ndarray
    species_mass: np.ndarray | None = None
    mass: np.ndarray | None = None
    pair_index: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    pair_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    wall_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    wall_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    wall_point: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    has_contacts: bool = True

    def __post_init__(self):
        n = len(self.position)
        species = np.asarray(self.species)
        n_species = len(self.species_radius)
        if species.shape != (n,) or (n and species.max() >= n_species):
            raise ValueError(f"frame at t = {self.time}: species must be {n} indices into its {n_species} species")
        if self.mass is None and (self.species_mass is None or (n and species.min() < 0)):
            raise ValueError(f"frame at t = {self.time}: give species_mass (or the particles' mass, "
                             f"if some particles have no species)")
        if self.species_mass is not None and len(self.species_mass) != n_species:
            raise ValueError(f"frame at t = {self.time}: {len(self.species_mass)} species masses for {n_species} species")
        if self.mass is None:
            object.__setattr__(self, "mass", np.asarray(self.species_mass, np.float64)[species])
        elif self.species_mass is None:
            known = species >= 0  # a negative species: a particle in no species (not resolved)
            counts = np.bincount(species[known], minlength=n_species)
            total = np.bincount(species[known], weights=np.asarray(self.mass)[known], minlength=n_species)
            object.__setattr__(self, "species_mass", np.where(counts > 0, total / np.maximum(counts, 1), np.nan))

    @property
    def volume(self) -> np.ndarray:
        return 4.0 / 3.0 * math.pi * self.radius**3

    def branches(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(start, vector, force) of every branch: pairs x_i → x_j (vector r_ij = x_i − x_j), walls
        x_i → c_iw (vector x_i − c_iw); σ^c = −Σ force ⊗ vector ψ."""
        i, j = self.pair_index[:, 0], self.pair_index[:, 1]
        k = self.wall_index
        start = np.concatenate([self.position[i], self.position[k]])
        vector = np.concatenate([self.position[i] - self.position[j], self.position[k] - self.wall_point])
        force = np.concatenate([self.pair_force, self.wall_force])
        return (np.ascontiguousarray(start, np.float64), np.ascontiguousarray(vector, np.float64),
                np.ascontiguousarray(force, np.float64))

    def contact_force(self) -> np.ndarray:
        """F_i: the total contact force on each particle (N, 3)."""
        total = np.zeros_like(self.position)
        np.add.at(total, self.pair_index[:, 0], self.pair_force)
        np.add.at(total, self.pair_index[:, 1], -self.pair_force)
        np.add.at(total, self.wall_index, self.wall_force)
        return total


def frame_from_snapshot(snapshot, species_mass: np.ndarray, species_radius: np.ndarray,
                        mass: np.ndarray | None = None) -> Frame:
    """A :class:`Frame` from a :class:`siloflow.io.Snapshot` and its species table: the mass (kg)
    and radius (m) of each species index; ``mass`` gives the particles' own masses instead (in the
    snapshot's order), as a LIGGGHTS dump does."""
    index = {int(v): k for k, v in enumerate(snapshot.id)}

    def rows(ids):
        try:
            return np.fromiter((index[int(v)] for v in ids.ravel()), np.int64, ids.size).reshape(ids.shape)
        except KeyError as error:
            raise ValueError(f"snapshot {snapshot.index}: contact names particle id {error.args[0]}, "
                             f"which is not in the snapshot") from None

    kwargs = dict(time=snapshot.time, position=snapshot.position, velocity=snapshot.velocity,
                  mass=None if mass is None else np.asarray(mass, np.float64), radius=snapshot.radius,
                  species=np.asarray(snapshot.species, np.int64), species_radius=np.asarray(species_radius, np.float64),
                  species_mass=None if species_mass is None else np.asarray(species_mass, np.float64))
    if snapshot.contacts is None:
        return Frame(**kwargs, has_contacts=False)
    walls = snapshot.wall_contacts
    return Frame(**kwargs, pair_index=rows(snapshot.contacts.pair), pair_force=snapshot.contacts.force,
                 wall_index=rows(walls.pair[:, 0]) if walls is not None else np.zeros(0, np.int64),
                 wall_force=walls.force if walls is not None else np.zeros((0, 3)),
                 wall_point=walls.point if walls is not None else np.zeros((0, 3)))


def accumulate_frame(frame: Frame, grid, kernel: Kernel, species_resolved: bool = True,
                     kinetic: str = INSTANTANEOUS) -> tuple[np.ndarray, np.ndarray]:
    """The primary fields of one frame: (channels [*grid.shape, 35], species [*grid.shape, S, 23])
    with the layout of :data:`siloflow.cg.accumulate.CHANNELS`; the frame's own kinetic stresses
    are in their channels with ``kinetic="instantaneous"`` (zero otherwise)."""
    kind, w, h, amplitude = kernel.params()
    n_species = frame.species_radius.size if species_resolved else 0
    internal = tuple(reversed(grid.shape))  # z first: one row per thread
    out = np.zeros(internal + (N_CHANNELS,))
    out_species = np.zeros(internal + (n_species, N_PARTIAL_CHANNELS))
    position = np.ascontiguousarray(frame.position, np.float64)
    order = np.argsort(position[:, 2], kind="stable")
    if frame.has_contacts:
        start, vector, force = frame.branches()
        points, point_force = np.ascontiguousarray(frame.wall_point, np.float64), np.ascontiguousarray(frame.wall_force, np.float64)
    else:
        start = vector = force = points = point_force = np.zeros((0, 3))
    low = np.minimum(start[:, 2], start[:, 2] - vector[:, 2])
    reach = float(np.abs(vector[:, 2]).max()) if len(vector) else 0.0
    branch_order = np.argsort(low, kind="stable")
    point_order = np.argsort(points[:, 2], kind="stable")
    table_x, table_w, series, terms, coefficients, series_scale = kernel.tables()
    common = (position, np.ascontiguousarray(frame.velocity, np.float64), np.ascontiguousarray(frame.mass, np.float64),
              np.ascontiguousarray(frame.volume, np.float64), np.ascontiguousarray(frame.species, np.int64), order,
              position[order, 2], start, vector, force, branch_order, low[branch_order], reach,
              points, point_force, point_order, points[point_order, 2], out.reshape(-1, N_CHANNELS),
              out_species.reshape(-1, N_PARTIAL_CHANNELS))
    if isinstance(grid, AxisymmetricGrid):
        threads = numba.get_num_threads()
        row_order = np.argsort(np.arange(grid.z.size) % threads, kind="stable")  # thread t: rows t, t + T, …
        accumulate_axisymmetric(kind, w, h, amplitude, grid.r, grid.z, row_order, table_x, table_w, series,
                                terms, coefficients, series_scale, *common)
        if kinetic == INSTANTANEOUS:
            accumulate_kinetic_axisymmetric(kind, w, h, amplitude, grid.r, grid.z, row_order,
                                            ring_points(grid.r, kernel.sigma, ARC_SPACING), *common[:7], *common[-2:])
    elif isinstance(grid, CartesianGrid):
        accumulate_cartesian(kind, w, h, amplitude, grid.x, grid.y, grid.z, table_x, table_w, *common)
        if kinetic == INSTANTANEOUS:  # point by point: the mean-field formula on this frame's own fields
            own = derive(out, out_species, frame.species_radius, MEAN_FIELD)
            out[..., CHANNELS["kinetic_stress"]] = own["kinetic_stress"].reshape(internal + (9,))
            if n_species:
                partial = np.moveaxis(own["partial_kinetic_stress"], 0, -3)  # species back after the grid
                out_species[..., PARTIAL_CHANNELS["partial_kinetic_stress"]] = partial.reshape(internal + (n_species, 9))
    else:
        raise TypeError(f"not a grid: {grid!r}")
    axes = tuple(range(len(internal) - 1, -1, -1))
    return (np.ascontiguousarray(out.transpose(axes + (len(internal),))),
            np.ascontiguousarray(out_species.transpose(axes + (len(internal), len(internal) + 1))))


def _tensor(values):
    return values.reshape(values.shape[:-1] + (3, 3))


def _outer(a, b):
    return a[..., :, None] * b[..., None, :]


def _pressure(stress):
    return -np.trace(stress, axis1=-2, axis2=-1) / 3.0


def derive(channels: np.ndarray, species: np.ndarray, species_radius: np.ndarray,
           kinetic: str = INSTANTANEOUS) -> dict[str, np.ndarray]:
    """Derived fields from (averaged) primary fields; arrays on the grid shape (+ species first
    for per-species fields, + (3,) or (3, 3) for vectors and tensors). The kinetic stresses are
    the averaged per-frame ones of their channels (``instantaneous``) or formed from the averaged
    ρ, P, K (``mean-field``)."""
    density = channels[..., CHANNELS["density"]]
    solid = channels[..., CHANNELS["solid_fraction"]]
    momentum = channels[..., CHANNELS["momentum"]]
    flux = _tensor(channels[..., CHANNELS["momentum_flux"]])
    filled = solid > EMPTY_SOLID_FRACTION
    velocity = np.where(filled[..., None], momentum / np.where(filled, density, 1.0)[..., None], 0.0)
    instantaneous = kinetic == INSTANTANEOUS
    kinetic = _tensor(channels[..., CHANNELS["kinetic_stress"]]) if instantaneous else -(flux - _outer(momentum, velocity))
    contact = _tensor(channels[..., CHANNELS["contact_stress"]])
    fields = {
        "density": density, "solid_fraction": solid, "momentum": momentum, "velocity": velocity,
        "momentum_flux": flux, "kinetic_stress": kinetic, "contact_stress": contact,
        "stress": contact + kinetic, "wall_force_density": channels[..., CHANNELS["wall_force_density"]],
        "kinetic_pressure": _pressure(kinetic), "contact_pressure": _pressure(contact),
        "pressure": _pressure(contact + kinetic),
    }
    if species.shape[-2] == 0:
        return fields
    part = np.moveaxis(species, -2, 0)  # species first
    rho_j = part[..., PARTIAL_CHANNELS["density"]]
    phi_j = part[..., PARTIAL_CHANNELS["solid_fraction"]]
    momentum_j = part[..., PARTIAL_CHANNELS["momentum"]]
    flux_j = _tensor(part[..., PARTIAL_CHANNELS["momentum_flux"]])
    filled_j = phi_j > EMPTY_SOLID_FRACTION
    if instantaneous:
        partial_kinetic = _tensor(part[..., PARTIAL_CHANNELS["partial_kinetic_stress"]])
    else:
        partial_kinetic = -(flux_j - _outer(momentum_j, velocity) - _outer(velocity, momentum_j)
                            + rho_j[..., None, None] * _outer(velocity, velocity))
    # cumulative over the species at least as large as species j (r ≥ r'; at r' = r_s: all of them)
    by_size = np.argsort(-np.asarray(species_radius), kind="stable")
    cumulative = np.empty_like(partial_kinetic)
    cumulative[by_size] = np.cumsum(partial_kinetic[by_size], axis=0)
    partial_pressure = _pressure(partial_kinetic)
    fields.update({
        "partial_density": rho_j, "partial_solid_fraction": phi_j, "partial_momentum": momentum_j,
        "partial_velocity": np.where(filled_j[..., None], momentum_j / np.where(filled_j, rho_j, 1.0)[..., None], 0.0),
        "partial_momentum_flux": flux_j, "partial_kinetic_stress": partial_kinetic,
        "cumulative_kinetic_stress": cumulative, "partial_kinetic_pressure": partial_pressure,
        "partial_kinetic_pressure_per_solid_fraction": np.where(filled_j, partial_pressure / np.where(filled_j, phi_j, 1.0), np.nan),
        "cumulative_kinetic_pressure": _pressure(cumulative),
    })
    return fields


UNITS = {"density": "kg/m^3", "solid_fraction": "1", "momentum": "kg/(m^2 s)", "velocity": "m/s",
         "momentum_flux": "Pa", "kinetic_stress": "Pa", "contact_stress": "Pa", "stress": "Pa",
         "wall_force_density": "N/m^3", "kinetic_pressure": "Pa", "contact_pressure": "Pa", "pressure": "Pa",
         "partial_density": "kg/m^3", "partial_solid_fraction": "1", "partial_momentum": "kg/(m^2 s)",
         "partial_velocity": "m/s", "partial_momentum_flux": "Pa", "partial_kinetic_stress": "Pa",
         "cumulative_kinetic_stress": "Pa", "partial_kinetic_pressure": "Pa",
         "partial_kinetic_pressure_per_solid_fraction": "Pa", "cumulative_kinetic_pressure": "Pa"}
DESCRIPTIONS = {
    "density": "rho = sum m phi", "solid_fraction": "sum V_i phi", "momentum": "P = sum m v phi",
    "velocity": "V = P/rho (0 where solid fraction < 1e-6)", "momentum_flux": "K = sum m v (x) v phi",
    "kinetic_stress": "sigma^k = -(K - P (x) V)", "contact_stress": "sigma^c (Goldhirsch, line integral along branches, walls included)",
    "stress": "sigma^c + sigma^k", "wall_force_density": "t = sum_wall f phi(r - c): force of the walls on the particles",
    "kinetic_pressure": "-tr(sigma^k)/3", "contact_pressure": "-tr(sigma^c)/3", "pressure": "-tr(sigma^c + sigma^k)/3",
    "partial_density": "rho_j", "partial_solid_fraction": "phi_j", "partial_momentum": "P_j",
    "partial_velocity": "P_j/rho_j", "partial_momentum_flux": "K_j",
    "partial_kinetic_stress": "s^j = -sum_(p in j) m v' (x) v' phi, v' = v - V (global V, paper eq. 8)",
    "cumulative_kinetic_stress": "sum of s^k over species with radius >= radius of species j",
    "partial_kinetic_pressure": "-tr(s^j)/3", "partial_kinetic_pressure_per_solid_fraction": "-tr(s^j)/(3 phi_j) (NaN where phi_j < 1e-6)",
    "cumulative_kinetic_pressure": "-tr(cumulative_kinetic_stress)/3",
}


_CONTACT_FIELDS = ("contact_stress", "contact_pressure", "stress", "pressure", "wall_force_density")
_KINETIC_FIELDS = ("kinetic_stress", "kinetic_pressure", "partial_kinetic_stress", "partial_kinetic_pressure",
                   "partial_kinetic_pressure_per_solid_fraction", "cumulative_kinetic_stress",
                   "cumulative_kinetic_pressure")


class Fields:
    """Coarse-grained fields on a grid, averaged over the frames given to :meth:`compute`.

    Built with a grid (:class:`~siloflow.cg.AxisymmetricGrid` or
    :class:`~siloflow.cg.CartesianGrid`) and a kernel (:class:`~siloflow.cg.Gaussian`,
    :class:`~siloflow.cg.PaperGaussian`, :class:`~siloflow.cg.Lucy`). ``kinetic`` names the
    definition of the kinetic stresses: ``"instantaneous"`` (the paper's, the default: formed per
    frame, then averaged) or ``"mean-field"`` (formed from the averaged ρ, P, K).
    ``compute(frame)`` returns the object itself; with ``reset=False`` the frame is added to those
    already computed. Every field of :data:`UNITS` is a read-only property, the average over the
    frames, and reading one before any compute is refused. :meth:`dataset` gives them all as an
    xarray Dataset, with uncertainties from a block count chosen there.

    Each frame's primary fields are kept (frame k goes to block ⌊k·B/n⌋ when the blocks are read);
    when holding them would pass ``memory_limit`` bytes, neighbouring frames are summed in pairs,
    and blocks are then made of those pairs.
    """

    def __init__(self, grid, kernel: Kernel, species_resolved: bool = True, memory_limit: int = MEMORY_LIMIT,
                 kinetic: str = INSTANTANEOUS):
        if not isinstance(grid, (AxisymmetricGrid, CartesianGrid)):
            raise TypeError(f"not a grid: {grid!r}")
        if not isinstance(kernel, Kernel):
            raise TypeError(f"not a kernel: {kernel!r} (use Gaussian(w), PaperGaussian(w) or Lucy(w))")
        if kinetic not in KINETIC_DEFINITIONS:
            raise ValueError(f"kinetic stress definition {kinetic!r} is not one of {', '.join(KINETIC_DEFINITIONS)}")
        self.grid, self.kernel, self.species_resolved = grid, kernel, bool(species_resolved)
        self.kinetic = kinetic
        self.memory_limit = memory_limit
        self._refuse_too_large(0)
        self._reset()

    def _reset(self):
        self._parts: list[tuple[np.ndarray, np.ndarray]] = []
        self._counts: list[int] = []
        self._times: list[float] = []
        self._species_radius = self._species_mass = None
        self._has_contacts = True
        self._mean = None

    def _frame_bytes(self, n_species: int) -> int:
        """The memory one frame's primary fields take."""
        return 8 * math.prod(self.grid.shape) * (N_CHANNELS + n_species * N_PARTIAL_CHANNELS)

    def _refuse_too_large(self, n_species: int):
        needed = self._frame_bytes(n_species)
        if needed > self.memory_limit:
            raise ValueError(f"grid {self.grid.describe()} with {n_species} species needs {needed / 2**30:.1f} GiB "
                             f"per frame: use a coarser grid or no per-species fields")

    def compute(self, frame: Frame, reset: bool = True) -> "Fields":
        """Coarse-grain ``frame``; with ``reset=False`` add it to the frames computed before
        (they must share its species table). Returns ``self``."""
        if reset:
            self._reset()
        elif self._times and (len(frame.species_radius) != len(self._species_radius)
                              or not np.allclose(frame.species_radius, self._species_radius, rtol=1e-12, equal_nan=True)):
            raise ValueError(f"frame at t = {frame.time} has species radii {list(frame.species_radius)}, "
                             f"the frames before it {list(self._species_radius)}")
        n_species = len(frame.species_radius) if self.species_resolved else 0
        self._refuse_too_large(n_species)
        self._parts.append(accumulate_frame(frame, self.grid, self.kernel, self.species_resolved, self.kinetic))
        self._counts.append(1)
        if len(self._parts) > 1 and len(self._parts) * self._frame_bytes(n_species) > self.memory_limit:
            self._merge_pairs()
        self._times.append(float(frame.time))
        self._species_radius = np.asarray(frame.species_radius, np.float64)
        self._species_mass = np.asarray(frame.species_mass, np.float64)
        self._has_contacts &= frame.has_contacts
        self._mean = None
        return self

    def _merge_pairs(self):
        parts, counts = [], []
        for k in range(0, len(self._parts), 2):
            if k + 1 < len(self._parts):
                parts.append((self._parts[k][0] + self._parts[k + 1][0], self._parts[k][1] + self._parts[k + 1][1]))
                counts.append(self._counts[k] + self._counts[k + 1])
            else:
                parts.append(self._parts[k])
                counts.append(self._counts[k])
        self._parts, self._counts = parts, counts

    @property
    def frames(self) -> int:
        """How many frames have been computed."""
        return len(self._times)

    @property
    def times(self) -> tuple[float, ...]:
        """The frames' times (s), in the order they were computed."""
        return tuple(self._times)

    @property
    def species_radius(self) -> np.ndarray:
        self._require("species_radius")
        return _read_only(self._species_radius)

    @property
    def species_mass(self) -> np.ndarray:
        self._require("species_mass")
        return _read_only(self._species_mass)

    def _require(self, name: str):
        if not self._times:
            raise RuntimeError(f"Fields.{name} cannot be read before compute(frame) has been called")

    def _blocks(self, blocks: int) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
        """Block sums of the primary fields and the frames per block: part p goes to block ⌊p·B/P⌋."""
        count = min(blocks, len(self._parts))
        sums = [np.zeros_like(self._parts[0][0]) for _ in range(count)]
        species = [np.zeros_like(self._parts[0][1]) for _ in range(count)]
        frames = np.zeros(count, np.int64)
        for p, ((channels, part_species), n) in enumerate(zip(self._parts, self._counts)):
            b = p * count // len(self._parts)
            sums[b] += channels
            species[b] += part_species
            frames[b] += n
        return sums, species, frames

    def _fields(self) -> dict[str, np.ndarray]:
        if self._mean is None:
            (channels,), (species,), frames = self._blocks(1)
            self._mean = derive(channels / frames[0], species / frames[0], self._species_radius, self.kinetic)
        return self._mean

    def _field(self, name: str) -> np.ndarray:
        self._require(name)
        if not self._has_contacts and name in _CONTACT_FIELDS:
            raise ValueError(f"{name} needs contact data, and a frame computed here has none")
        fields = self._fields()
        if name not in fields:
            raise ValueError(f"{name} is a per-species field: make the Fields with species_resolved=True")
        return _read_only(fields[name])

    def _description(self, name: str) -> str:
        if self.kinetic == INSTANTANEOUS and name in _KINETIC_FIELDS:
            return DESCRIPTIONS[name] + ", formed per snapshot with its own V, then averaged (paper eq. 7)"
        return DESCRIPTIONS[name]

    def dataset(self, blocks: int = 5, attributes: dict | None = None) -> xr.Dataset:
        """The averaged fields as an xarray Dataset, with ``<name>_uncertainty``: the standard error
        over ``blocks`` consecutive blocks of frames (at most one block per frame held; none with
        a single block)."""
        if not (isinstance(blocks, numbers.Integral) and blocks >= 1):
            raise ValueError(f"blocks must be a whole number ≥ 1, got {blocks!r}")
        self._require("dataset")
        sums, species, frames = self._blocks(blocks)
        mean = self._fields()
        n_blocks = len(frames)
        per_block = [derive(sums[b] / frames[b], species[b] / frames[b], self._species_radius, self.kinetic)
                     for b in range(n_blocks)] if n_blocks > 1 else []
        grid = self.grid
        dims = grid.dims
        coords = dict(grid.coords())
        coords["i"] = list(grid.components)
        coords["j"] = list(grid.components)
        if self.species_resolved:
            coords["species"] = np.arange(self._species_radius.size)
            coords["species_radius"] = ("species", self._species_radius)
            coords["species_mass"] = ("species", self._species_mass)
        variables = {}
        for name, values in mean.items():
            if not self._has_contacts and name in _CONTACT_FIELDS:
                continue
            lead = ("species",) if name.startswith(("partial_", "cumulative_")) else ()
            trail = {0: (), 1: ("i",), 2: ("i", "j")}[values.ndim - len(lead) - len(dims)]
            var_dims = lead + dims + trail
            attrs = {"units": UNITS[name], "description": self._description(name)}
            variables[name] = xr.Variable(var_dims, values, attrs)
            if per_block:
                spread = np.std([b[name] for b in per_block], axis=0, ddof=1) / math.sqrt(n_blocks)
                variables[f"{name}_uncertainty"] = xr.Variable(var_dims, spread, {
                    "units": UNITS[name], "description": f"standard error of {name} from {n_blocks} block averages"})
                if len(trail) < 2:  # scalars and vectors: the block values, for errors of what is formed from them
                    variables[f"{name}_block"] = xr.Variable(("block",) + var_dims, np.stack([b[name] for b in per_block]),
                                                             {"units": UNITS[name], "description": f"{name} per block"})
        for a, comp in enumerate(grid.components):
            variables[f"velocity_{comp}"] = xr.Variable(dims, mean["velocity"][..., a],
                                                        {"units": "m/s", "description": f"V_{comp}"})
            if per_block:
                variables[f"velocity_{comp}_block"] = xr.Variable(
                    ("block",) + dims, np.stack([b["velocity"][..., a] for b in per_block]),
                    {"units": "m/s", "description": f"V_{comp} per block"})
        ds = xr.Dataset(variables, coords=coords)
        for axis in dims:
            ds[axis].attrs["units"] = "m"
        ds.attrs.update({
            "title": "siloflow coarse-grained fields", "kernel": self.kernel.describe(),
            "kernel_name": self.kernel.name, "width": self.kernel.width, "cutoff": self.kernel.cutoff,
            "kernel_convention": self.kernel.convention, "kernel_sigma": self.kernel.sigma,
            "kinetic_stress": self.kinetic, "grid": grid.describe(), "basis": "cylindrical (r, theta, z) at each point" if dims == ("r", "z") else "Cartesian",
            "sign_convention": SIGN_CONVENTION, "snapshots": len(self._times), "blocks": n_blocks,
            "block_frames": [int(f) for f in frames],
            "time_first": min(self._times), "time_last": max(self._times),
            "averaging": ("primary fields (rho, P, K, sigma^c, per-species rho_j, P_j, K_j) averaged over snapshots"
                          + (" and exactly over the azimuth" if dims == ("r", "z") else "") + ", then V = P/rho; "
                          + ("kinetic and partial kinetic stresses formed per snapshot against that snapshot's V"
                             + (f" at {ARC_SPACING:g} sigma of arc around each ring" if dims == ("r", "z") else "")
                             + ", then averaged" if self.kinetic == INSTANTANEOUS else
                             "kinetic and partial kinetic stresses formed from the averaged rho, P, K")),
        })
        ds.attrs.update(attributes or {})
        return ds


def _read_only(values: np.ndarray) -> np.ndarray:
    view = values.view()
    view.flags.writeable = False
    return view


def _field_property(name: str) -> property:
    def get(self):
        return self._field(name)
    get.__doc__ = f"{DESCRIPTIONS[name]} ({UNITS[name]}), averaged over the frames computed (read-only)."
    return property(get)


for _name in UNITS:
    setattr(Fields, _name, _field_property(_name))


def coarse_grain(frame: Frame, grid, kernel: Kernel, species_resolved: bool = True,
                 kinetic: str = INSTANTANEOUS) -> xr.Dataset:
    """The fields of one frame as a Dataset (no time average, no uncertainties)."""
    return Fields(grid, kernel, species_resolved, kinetic=kinetic).compute(frame).dataset(blocks=1)
