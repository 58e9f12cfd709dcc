"""Contact parameters per pair of species and per species and wall (SPEC §2, §3).

Everything a contact needs that depends only on the two bodies is computed here once, so the
inner loop never evaluates a power or a logarithm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .species import SpeciesTable

#: Wall ids, the index of each wall in the species×wall tables and in the wall contact list.
CYLINDER_WALL = 0
PLATE_WALL = 1
WALL_NAMES = ("cylinder", "plate")


@dataclass(frozen=True)
class Material:
    """Material and contact-law constants (SI units; defaults are the paper's, SPEC §2).

    youngs_modulus      Y (Pa) of the linearised Hertz stiffness.
    restitution         e_n, the normal coefficient of restitution of a head-on impact.
    friction            μ, particle–particle Coulomb coefficient.
    wall_friction       μ for particle–wall contacts; None means the same as ``friction``.
    impact_velocity     V_c (m/s), the impact speed at which the linear spring gives the Hertz
                        maximum overlap.
    normal_stiffness    if set, one k_n (N/m) for every pair and wall instead of the Hertz rule.
    tangential_ratio    k_t / k_n (2/7).
    tangential_damping_ratio  γ_t / γ_n (0.1).
    clamp_normal        clamp the normal force at zero (no attraction before separation).
    """

    youngs_modulus: float = 120e9
    restitution: float = 0.88
    friction: float = 0.5
    wall_friction: float | None = None
    impact_velocity: float = 2.77
    normal_stiffness: float | None = None
    tangential_ratio: float = 2.0 / 7.0
    tangential_damping_ratio: float = 0.1
    clamp_normal: bool = False

    def __post_init__(self):
        positive = {"youngs_modulus": self.youngs_modulus, "impact_velocity": self.impact_velocity}
        if self.normal_stiffness is not None:
            positive["normal_stiffness"] = self.normal_stiffness
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"material: {name} = {value!r} must be positive")
        if not (0 < self.restitution <= 1):
            raise ValueError(f"material: restitution = {self.restitution!r} must be in (0, 1]")
        nonneg = {"friction": self.friction, "tangential_ratio": self.tangential_ratio,
                  "tangential_damping_ratio": self.tangential_damping_ratio}
        if self.wall_friction is not None:
            nonneg["wall_friction"] = self.wall_friction
        for name, value in nonneg.items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"material: {name} = {value!r} must be zero or positive")


def hertz_linear_stiffness(youngs_modulus, effective_radius, effective_mass, impact_velocity):
    """Linearised Hertz stiffness (paper eq. 10, written correctly; SPEC §2), N/m.

    k_n = 16/15 √R_eff Y (15 m_eff V_c² / (16 √R_eff Y))^(1/5)
    """
    sqrt_r = np.sqrt(effective_radius)
    return (16.0 / 15.0 * sqrt_r * youngs_modulus
            * (15.0 * effective_mass * impact_velocity**2 / (16.0 * sqrt_r * youngs_modulus)) ** 0.2)


def normal_damping(stiffness, effective_mass, restitution):
    """γ_n = √(4 m_eff k_n) / √(1 + (π / ln e_n)²) in kg/s (paper eq. 11; SPEC §2).

    With it a head-on collision of the linear spring-dashpot has restitution exactly e_n;
    e_n = 1 gives γ_n = 0.
    """
    if restitution >= 1.0:
        return np.zeros_like(np.asarray(stiffness * effective_mass, dtype=float))
    return np.sqrt(4.0 * effective_mass * stiffness) / np.sqrt(1.0 + (np.pi / np.log(restitution)) ** 2)


def collision_time(stiffness, effective_mass):
    """The paper's contact time t_c = π √(m_eff / (2 k_n)) (s), which sets Δt = t_c/50 (SPEC §3)."""
    return np.pi * np.sqrt(effective_mass / (2.0 * stiffness))


@dataclass(frozen=True, eq=False)
class ContactTable:
    """Precomputed per-pair (species×species) and per-wall (wall×species) contact parameters.

    Arrays (float64): ``k_n``, ``gamma_n``, ``k_t``, ``gamma_t``, ``mu`` of shape (S, S), and
    ``wall_k_n`` … ``wall_mu`` of shape (2, S) with rows :data:`CYLINDER_WALL`, :data:`PLATE_WALL`.
    For a wall contact m_eff = m_i and R_eff = r_i (SPEC §2).
    """

    species: SpeciesTable
    material: Material
    k_n: np.ndarray
    gamma_n: np.ndarray
    k_t: np.ndarray
    gamma_t: np.ndarray
    mu: np.ndarray
    wall_k_n: np.ndarray
    wall_gamma_n: np.ndarray
    wall_k_t: np.ndarray
    wall_gamma_t: np.ndarray
    wall_mu: np.ndarray

    @classmethod
    def build(cls, species: SpeciesTable, material: Material = Material()) -> ContactTable:
        r = species.radii
        m = species.mass
        n_walls = len(WALL_NAMES)
        pair_mass = np.outer(m, m) / np.add.outer(m, m)
        pair_radius = np.outer(r, r) / np.add.outer(r, r)
        wall_mass = np.broadcast_to(m, (n_walls, species.count))
        wall_radius = np.broadcast_to(r, (n_walls, species.count))

        def law(mass, radius, mu):
            if material.normal_stiffness is not None:
                k_n = np.full(mass.shape, float(material.normal_stiffness))
            else:
                k_n = hertz_linear_stiffness(material.youngs_modulus, radius, mass, material.impact_velocity)
            gamma_n = normal_damping(k_n, mass, material.restitution)
            return (k_n, gamma_n, material.tangential_ratio * k_n,
                    material.tangential_damping_ratio * gamma_n, np.full(mass.shape, float(mu)))

        wall_mu = material.friction if material.wall_friction is None else material.wall_friction
        pair = law(pair_mass, pair_radius, material.friction)
        wall = law(wall_mass, wall_radius, wall_mu)
        arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (*pair, *wall)]
        for a in arrays:
            a.setflags(write=False)
        return cls(species, material, *arrays)

    @property
    def pair_mass(self) -> np.ndarray:
        m = self.species.mass
        return np.outer(m, m) / np.add.outer(m, m)

    @property
    def pair_law(self) -> np.ndarray:
        """(S, S, 5): k_n, γ_n, k_t, γ_t, μ of each pair side by side (the layout the kernels read)."""
        return np.ascontiguousarray(np.stack([self.k_n, self.gamma_n, self.k_t, self.gamma_t, self.mu], axis=-1))

    @property
    def wall_law(self) -> np.ndarray:
        """(walls, S, 5): the same for each wall and species."""
        return np.ascontiguousarray(np.stack([self.wall_k_n, self.wall_gamma_n, self.wall_k_t, self.wall_gamma_t,
                                              self.wall_mu], axis=-1))

    def collision_time(self, include_walls: bool = True) -> float:
        """Smallest t_c = π √(m_eff / (2 k_n)) over all pairs (and walls), s (SPEC §3)."""
        t = collision_time(self.k_n, self.pair_mass).min()
        if include_walls:
            t = min(t, collision_time(self.wall_k_n, self.species.mass[None, :]).min())
        return float(t)

    def time_step(self, fraction: float = 1.0 / 50.0) -> float:
        """Δt = t_c / 50 of the fastest contact (the paper's rule, 6.3e-7 s with its defaults)."""
        return fraction * self.collision_time()

    def check_time_step(self, dt: float, force: bool = False) -> list[str]:
        """Refuse Δt > t_c/5 (unless ``force``) and return a warning text when Δt > t_c/20."""
        t_c = self.collision_time()
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"time step dt = {dt!r} must be positive (s)")
        if dt > t_c / 5 and not force:
            raise ValueError(f"time step dt = {dt:.3g} s exceeds t_c/5 = {t_c / 5:.3g} s (unstable; "
                             "pass force=True to run anyway)")
        if dt > t_c / 20:
            return [f"time step dt = {dt:.3g} s exceeds t_c/20 = {t_c / 20:.3g} s; contacts are poorly resolved"]
        return []


def youngs_modulus_for_time_step(species: SpeciesTable, dt: float, material: Material = Material(),
                                 fraction: float = 1.0 / 50.0) -> float:
    """The Y (Pa) for which the Hertz rule gives Δt = ``fraction`` t_c (t_c ∝ Y^(-2/5))."""
    reference = ContactTable.build(species, material).time_step(fraction)
    return material.youngs_modulus * (reference / dt) ** 2.5
