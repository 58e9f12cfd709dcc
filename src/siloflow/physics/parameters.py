"""Contact parameters per pair of species and per species and wall (docs/engine.md).

Everything a contact needs that depends only on the two bodies is computed here once, so the
inner loop never evaluates a power or a logarithm.
"""

from __future__ import annotations

import functools
import math
import typing
from dataclasses import dataclass, field, fields

import numpy as np

from ..geometry.silo import N_WALLS
from .contact import CONTACT_MODELS, HERTZ_MINDLIN
from .species import SpeciesTable

# Upper bounds of the material constants: beyond them no solid exists and the contact tables
# overflow (k_n, t_c and the forces leave the float64 range).
MAX_YOUNGS_MODULUS = 1e13     # Pa: about ten times diamond's (1.2e12 Pa), the stiffest solid
MAX_NORMAL_STIFFNESS = 1e15   # N/m
MAX_IMPACT_VELOCITY = 1e4     # m/s: above the speed of sound in steel (about 6e3 m/s)
# Largest g Δt² / r_min: the distance gravity adds to a particle's step at every step, over the
# smallest radius. At Δt = t_c/50 gravity alone then carries a particle g t_c²/2 = 1250 g Δt² =
# 0.125 r_min in one contact time, half the deepest overlap the engine accepts (a quarter of the
# radius): beyond it no contact can hold a particle up.
MAX_GRAVITY_STEP = 1e-4


@dataclass(frozen=True)
class Constant:
    """The declaration of one material constant, the one place its bounds are written: the
    config's ``[material]`` keys (:class:`siloflow.experiments.config.MaterialConfig`) are made
    from these, and :class:`Material` checks its values against them.

    description  the key's description in the config (None: none).
    unit         SI unit of the value ('' for a pure number).
    gt ge lt le  the open (gt, lt) and closed (ge, le) bounds of the value's domain; a value must
                 also be finite.
    most         largest physical value (in ``unit``), beyond which no solid exists and the contact
                 tables overflow; refused as "not physical".
    choices      the values a name may take (then no bounds).
    """

    description: str | None = None
    unit: str = ""
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    most: float | None = None
    choices: tuple[str, ...] | None = None

    def problem(self, value) -> str:
        """'' when ``value`` is allowed, else why not, as a phrase after "name = value"."""
        if self.choices is not None:
            return "" if value in self.choices else f"must be one of {', '.join(map(repr, self.choices))}"
        if self.gt is None and self.ge is None and self.lt is None and self.le is None:
            return ""
        inside = (math.isfinite(value) and (self.gt is None or value > self.gt) and (self.ge is None or value >= self.ge)
                  and (self.lt is None or value < self.lt) and (self.le is None or value <= self.le))
        if not inside:
            return f"must be {self.domain()}"
        if self.most is not None and value > self.most:
            return f"{self.unit} is not physical (at most {self.most:g} {self.unit})"
        return ""

    def domain(self) -> str:
        """The bounds in words: "positive", "zero or positive", "in (0, 1]", "at most 3" ..."""
        low = f"({self.gt:g}" if self.gt is not None else f"[{self.ge:g}" if self.ge is not None else ""
        high = f"{self.lt:g})" if self.lt is not None else f"{self.le:g}]" if self.le is not None else ""
        if low and high:
            return f"in {low}, {high}"
        if low:
            words = {"(0": "positive", "[0": "zero or positive"}
            return words.get(low, f"{'more than' if low[0] == '(' else 'at least'} {low[1:]}")
        return f"{'less than' if high[-1] == ')' else 'at most'} {high[:-1]}"


def _constant(default, **declaration):
    """A :class:`Material` field with its default and its :class:`Constant` declaration."""
    return field(default=default, metadata={"constant": Constant(**declaration)})


@dataclass(frozen=True)
class Material:
    """Material and contact-law constants (SI units; defaults are the paper's, docs/engine.md).

    Each field's unit and bounds are declared with it (:class:`Constant`, :meth:`constants`).

    contact_model       "linear" (the paper's spring-dashpot, docs/engine.md) or "hertz_mindlin"
                        (:func:`hertz_mindlin_law`).
    youngs_modulus      Y (Pa): of the linearised Hertz stiffness (linear), or of the particles
                        (Hertz–Mindlin; the walls are of the same material).
    poisson_ratio       ν, Hertz–Mindlin only: E* = Y / (2 (1 − ν²)), G* = Y / (4 (2 − ν)(1 + ν)).
    restitution         e_n, the normal coefficient of restitution of a head-on impact.
    friction            μ, particle–particle Coulomb coefficient.
    wall_friction       μ for particle–wall contacts; None means the same as ``friction``.
    impact_velocity     V_c (m/s), the impact speed at which the linear spring gives the Hertz
                        maximum overlap; for Hertz–Mindlin the speed whose Hertzian contact time
                        sets Δt.
    normal_stiffness    linear only: one k_n (N/m) for every pair and wall instead of the Hertz rule.
    tangential_ratio    linear only: k_t / k_n (2/7).
    tangential_damping_ratio  linear only: γ_t / γ_n (0.1).
    clamp_normal        clamp the normal force at zero (no attraction before separation).
    """

    contact_model: str = _constant("linear", choices=tuple(CONTACT_MODELS), description=(
        "the paper's linear spring-dashpot, or Hertz–Mindlin (docs/engine.md)"))
    youngs_modulus: float = _constant(120e9, unit="Pa", gt=0, most=MAX_YOUNGS_MODULUS, description="Y (Pa)")
    poisson_ratio: float = _constant(0.3, gt=-1, lt=0.5, description="ν (Hertz–Mindlin only)")
    restitution: float = _constant(0.88, gt=0, le=1)
    friction: float = _constant(0.5, ge=0)
    wall_friction: float | None = _constant(None, ge=0, description="default: friction")
    impact_velocity: float = _constant(2.77, unit="m/s", gt=0, most=MAX_IMPACT_VELOCITY, description="V_c (m/s)")
    normal_stiffness: float | None = _constant(None, unit="N/m", gt=0, most=MAX_NORMAL_STIFFNESS, description=(
        "one k_n (N/m) for all contacts instead of Hertz (linear only)"))
    tangential_ratio: float = _constant(2.0 / 7.0, ge=0, description="k_t / k_n (linear only)")
    tangential_damping_ratio: float = _constant(0.1, ge=0, description="γ_t / γ_n (linear only)")
    clamp_normal: bool = _constant(False)

    @classmethod
    @functools.cache
    def constants(cls) -> dict[str, tuple[object, object, Constant]]:
        """name: (type, default, :class:`Constant`) of every field, in field order."""
        types = typing.get_type_hints(cls)
        return {f.name: (types[f.name], f.default, f.metadata["constant"]) for f in fields(cls)}

    def __post_init__(self):
        for name, (_, default, constant) in self.constants().items():
            value = getattr(self, name)
            if value is None and default is None:  # an optional constant left unset
                continue
            if problem := constant.problem(value):
                raise ValueError(f"material: {name} = {value!r} {problem}")
            if name == "contact_model" and value != "linear" and self.normal_stiffness is not None:
                raise ValueError(f"material: normal_stiffness = {self.normal_stiffness!r} sets a linear spring; "
                                 f"contact_model = {value!r} takes its stiffness from youngs_modulus")

    @property
    def model(self) -> int:
        """The model id of :mod:`siloflow.physics.contact` (LINEAR or HERTZ_MINDLIN)."""
        return CONTACT_MODELS[self.contact_model]

    @property
    def effective_modulus(self) -> float:
        """E* = Y / (2 (1 − ν²)) of two bodies of this material (Pa)."""
        return self.youngs_modulus / (2.0 * (1.0 - self.poisson_ratio**2))

    @property
    def effective_shear_modulus(self) -> float:
        """G* = G / (2 (2 − ν)) with G = Y / (2 (1 + ν)), of two bodies of this material (Pa)."""
        return self.youngs_modulus / (4.0 * (2.0 - self.poisson_ratio) * (1.0 + self.poisson_ratio))


def hertz_linear_stiffness(youngs_modulus, effective_radius, effective_mass, impact_velocity):
    """Linearised Hertz stiffness (paper eq. 10, written correctly; docs/engine.md), N/m.

    k_n = 16/15 √R_eff Y (15 m_eff V_c² / (16 √R_eff Y))^(1/5)
    """
    sqrt_r = np.sqrt(effective_radius)
    return (16.0 / 15.0 * sqrt_r * youngs_modulus
            * (15.0 * effective_mass * impact_velocity**2 / (16.0 * sqrt_r * youngs_modulus)) ** 0.2)


def normal_damping(stiffness, effective_mass, restitution):
    """γ_n = √(4 m_eff k_n) / √(1 + (π / ln e_n)²) in kg/s (paper eq. 11; docs/engine.md).

    With it a head-on collision of the linear spring-dashpot has restitution exactly e_n;
    e_n = 1 gives γ_n = 0.
    """
    if restitution >= 1.0:
        return np.zeros_like(np.asarray(stiffness * effective_mass, dtype=float))
    return np.sqrt(4.0 * effective_mass * stiffness) / np.sqrt(1.0 + (np.pi / np.log(restitution)) ** 2)


def collision_time(stiffness, effective_mass):
    """The paper's contact time t_c = π √(m_eff / (2 k_n)) (s), which sets Δt = t_c/50 (docs/engine.md)."""
    return np.pi * np.sqrt(effective_mass / (2.0 * stiffness))


def hertz_contact_time(effective_modulus, effective_radius, effective_mass, impact_velocity):
    """Duration of an elastic Hertzian impact at speed v (s):
    t_c = 2.868 (m*² / (R* E*² v))^(1/5) (Johnson 1985, §11.4), with F_n = (4/3) E* √R* δ^{3/2}."""
    return 2.868 * (effective_mass**2 / (effective_radius * effective_modulus**2 * impact_velocity)) ** 0.2


def tsuji_damping(restitution: float) -> float:
    """The c of Tsuji's damping γ_n = c √(m* S_n), S_n = 2 E* √(R* δ), as LIGGGHTS's `hertz`
    computes it: c = 2 √(5/6) |ln e| / √(ln² e + π²). With this damping a head-on Hertzian impact
    rebounds with e_n at every speed; integrating m ẍ = −K x^{3/2} − γ_n(x) ẋ to 1e-9 gives e_n to
    7e-6 for e_n from 0.1 to 0.99."""
    if restitution >= 1.0:
        return 0.0
    log_e = math.log(restitution)
    return 2.0 * math.sqrt(5.0 / 6.0) * abs(log_e) / math.sqrt(log_e**2 + math.pi**2)


def hertz_mindlin_law(effective_modulus, effective_shear_modulus, effective_radius, effective_mass,
                      restitution, friction):
    """Law rows (…, 5) of Hertz–Mindlin with Tsuji's damping, in the layout of
    :func:`siloflow.physics.contact.law_at` (the stiffnesses over √δ, the dampings over δ^¼):

    F_n = (4/3) E* √(R* δ) δ − γ_n v_n,   γ_n = c √(m* S_n),  S_n = 2 E* √(R* δ)
    k_t = S_t = 8 G* √(R* δ),              γ_t = c √(m* S_t)
    c = :func:`tsuji_damping` (e_n); the tangential spring keeps its history and its force is capped
    at μ |F_n| as LIGGGHTS caps it (:func:`siloflow.physics.contact.contact_force`, ``spring_cap``).
    The damping terms are those of LIGGGHTS's `hertz` with `tangential_damping on`.
    """
    c = tsuji_damping(float(restitution))
    sqrt_r = np.sqrt(effective_radius)
    k_n = 4.0 / 3.0 * effective_modulus * sqrt_r
    k_t = 8.0 * effective_shear_modulus * sqrt_r
    gamma_n = c * np.sqrt(effective_mass * 2.0 * effective_modulus * sqrt_r)
    gamma_t = c * np.sqrt(effective_mass * k_t)
    return np.stack(np.broadcast_arrays(k_n, gamma_n, k_t, gamma_t, np.full(np.shape(k_n), float(friction))),
                    axis=-1)


def elastic_energy(model: int, k_n, overlap):
    """Energy of the normal springs (J): ½ k_n δ² (linear), (2/5) K_n δ^{5/2} (Hertz–Mindlin, with
    K_n the law row's first column)."""
    if model == HERTZ_MINDLIN:
        return 0.4 * k_n * overlap**2.5
    return 0.5 * k_n * overlap**2


def _effective(values: np.ndarray) -> np.ndarray:
    """a_i a_j / (a_i + a_j) for every pair of species: m_eff or R_eff, (S, S)."""
    return np.outer(values, values) / np.add.outer(values, values)


@dataclass(frozen=True, eq=False)
class ContactTable:
    """Precomputed per-pair (species×species) and per-wall (wall×species) contact parameters.

    ``pair_law`` (S, S, LAW_COLUMNS) and ``wall_law`` (N_WALLS, S, LAW_COLUMNS), float64, are the
    one table layout both backends read (:func:`siloflow.physics.contact.law_at`), rows of the
    wall table indexed by :mod:`siloflow.geometry.silo`'s wall ids; ``model`` is the contact model
    id. For a wall contact m_eff = m_i and R_eff = r_i (docs/engine.md). The columns are also readable by
    name: ``k_n``, ``gamma_n``, ``k_t``, ``gamma_t``, ``mu`` (S, S) and ``wall_k_n`` … ``wall_mu``.
    """

    species: SpeciesTable
    material: Material
    pair_law: np.ndarray
    wall_law: np.ndarray

    @classmethod
    def build(cls, species: SpeciesTable, material: Material = Material()) -> ContactTable:
        r = species.radii
        m = species.mass
        pair_mass = _effective(m)
        pair_radius = _effective(r)
        wall_mass = np.broadcast_to(m, (N_WALLS, species.count))
        wall_radius = np.broadcast_to(r, (N_WALLS, species.count))

        def law(mass, radius, mu):
            if material.model == HERTZ_MINDLIN:
                return hertz_mindlin_law(material.effective_modulus, material.effective_shear_modulus, radius,
                                         mass, material.restitution, mu)
            if material.normal_stiffness is not None:
                k_n = np.full(mass.shape, float(material.normal_stiffness))
            else:
                k_n = hertz_linear_stiffness(material.youngs_modulus, radius, mass, material.impact_velocity)
            gamma_n = normal_damping(k_n, mass, material.restitution)
            return np.stack([k_n, gamma_n, material.tangential_ratio * k_n,
                             material.tangential_damping_ratio * gamma_n, np.full(mass.shape, float(mu))], axis=-1)

        wall_mu = material.friction if material.wall_friction is None else material.wall_friction
        tables = [np.ascontiguousarray(law(pair_mass, pair_radius, material.friction), dtype=np.float64),
                  np.ascontiguousarray(law(wall_mass, wall_radius, wall_mu), dtype=np.float64)]
        for a in tables:
            a.setflags(write=False)
        return cls(species, material, *tables)

    COLUMNS = ("k_n", "gamma_n", "k_t", "gamma_t", "mu")

    def __getattr__(self, name):
        """``k_n`` … ``mu`` and ``wall_k_n`` … ``wall_mu``: one column of the law tables."""
        table, column = ("wall_law", name[5:]) if name.startswith("wall_") else ("pair_law", name)
        if column in ContactTable.COLUMNS:
            return self.__dict__[table][..., ContactTable.COLUMNS.index(column)]
        raise AttributeError(name)

    @property
    def model(self) -> int:
        return self.material.model

    @property
    def pair_mass(self) -> np.ndarray:
        return _effective(self.species.mass)

    def collision_time(self, include_walls: bool = True) -> float:
        """Smallest contact time over all pairs (and walls), s: t_c = π √(m_eff / (2 k_n)) for the
        linear law (docs/engine.md), the Hertzian time at V_c (:func:`hertz_contact_time`) for
        Hertz–Mindlin."""
        m = self.species.mass
        if self.model == HERTZ_MINDLIN:
            r = self.species.radii
            e_star, v = self.material.effective_modulus, self.material.impact_velocity
            t = hertz_contact_time(e_star, _effective(r), self.pair_mass, v).min()
            if include_walls:
                t = min(t, hertz_contact_time(e_star, r, m, v).min())
            return float(t)
        t = collision_time(self.k_n, self.pair_mass).min()
        if include_walls:
            t = min(t, collision_time(self.wall_k_n, m[None, :]).min())
        return float(t)

    def time_step(self, fraction: float = 1.0 / 50.0) -> float:
        """Δt = t_c / 50 of the fastest contact (the paper's rule, 6.3e-7 s with its defaults)."""
        return fraction * self.collision_time()

    def time_step_problem(self, dt: float) -> str:
        """'' when the time step Δt (s) is stable, Δt ≤ t_c/5 (t_c of the fastest contact,
        :meth:`collision_time`), else why not, in one phrase naming Δt and the limit."""
        t_c = self.collision_time()
        if dt > t_c / 5:
            return f"Δt = {dt:.3g} s > t_c/5 = {t_c / 5:.3g} s, unstable"
        return ""

    def check_time_step(self, dt: float, force: bool = False) -> list[str]:
        """Refuse a Δt that is not positive, and one above t_c/5 (:meth:`time_step_problem`; unless
        ``force``); return a warning text when Δt > t_c/20."""
        t_c = self.collision_time()
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"time step dt = {dt!r} must be positive (s)")
        if not force and (problem := self.time_step_problem(dt)):
            raise ValueError(f"dt = {dt!r} gives {problem} (pass force=True to run anyway)")
        if dt > t_c / 20:
            return [f"time step dt = {dt:.3g} s exceeds t_c/20 = {t_c / 20:.3g} s; contacts are poorly resolved"]
        return []

    def gravity_problem(self, gravity: float, dt: float) -> str:
        """'' when gravity |g| (m/s^2) is safe with the time step Δt (s), else why not: g Δt², the
        distance (m) gravity adds to a particle's step at every step, must not exceed
        MAX_GRAVITY_STEP r_min (r_min the smallest radius, m)."""
        r_min = float(self.species.radii.min())
        step = abs(float(gravity)) * float(dt) ** 2
        if not step <= MAX_GRAVITY_STEP * r_min:
            return (f"g Δt² = {step:.3g} m per step (Δt = {dt:.3g} s) is {step / r_min:.2g} r_min (r_min = "
                    f"{r_min:.3g} m), more than {MAX_GRAVITY_STEP:g} r_min: the time step is too long for this "
                    f"gravity, which would push the particles through each other and the walls "
                    f"(g ≤ {MAX_GRAVITY_STEP * r_min / dt**2:.3g} m/s^2)")
        return ""


def youngs_modulus_for_time_step(species: SpeciesTable, dt: float, material: Material = Material(),
                                 fraction: float = 1.0 / 50.0) -> float:
    """The Y (Pa) for which the Hertz rule (or, for Hertz–Mindlin, the Hertzian contact time) gives
    Δt = ``fraction`` t_c (t_c ∝ Y^(-2/5) for both)."""
    reference = ContactTable.build(species, material).time_step(fraction)
    return material.youngs_modulus * (reference / dt) ** 2.5
