"""The fixed silo benchmark behind ``siloflow bench``: engine throughput on a dense settled bed.

The problem (also built for LIGGGHTS by :mod:`siloflow.bench.liggghts`):

* the paper's 7 species (r_b = 1/64 m down to 9/16 r_b, equal number fractions, ρ = 7520 kg/m³);
* a silo of radius 16 r_b, flat bottom at z = 0, orifice 5 r_b, particles leave 10 r_b below it;
* a linear spring-dashpot with one k_n for every pair and wall, chosen so that Δt = 1e-5 s is
  t_c/50 of the smallest pair (t_c = π √(m_eff / 2k_n), docs/engine.md: k_n = 2.11e5 N/m),
  e_n = 0.88 for every pair (γ_n from m_eff), k_t = 2/7 k_n, γ_t = 0.1 γ_n, μ = 0.5;
  Verlet skin 0.2 r_min = 1.76 mm;
* beds of N = 20,000 and 100,000 particles, settled with the orifice closed
  (:func:`settled_bed`), and the same beds 0.2 s after the orifice opened, when the flow is
  established and particles are leaving (:func:`discharging_bed`); both are made once and
  cached on disk because they take minutes.

Two phases are timed, each from its bed (positions and velocities, no contact history, so that a
peer code starts from exactly the same state): "settled bed" (orifice closed) and "discharge"
(orifice open). PSPS = particle-steps per second = Σ particles × steps / wall seconds of stepping,
compilation and set-up excluded.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..engine import Engine
from ..engine.state import estimate_bytes
from ..geometry import Silo
from ..physics import Material, SpeciesTable
from ..physics.parameters import ContactTable

TIME_STEP = 1e-5             # s
SILO_RADIUS = 16.0           # in r_b
ORIFICE_RADIUS = 5.0         # in r_b
DISCHARGE_START = 0.2        # s between opening the orifice and the discharge bed
SIZES = (20_000, 100_000)
PHASES = ("settled bed", "discharge")
BLOCK = 20_000               # larger beds are stacks of the settled BLOCK-particle bed
HOPPER_DISCHARGE = 0.25      # s between opening the hopper's orifice and its bed


@dataclass(frozen=True, eq=False)
class Bed:
    """The particles a phase starts from (SI units): velocities None means at rest."""

    positions: np.ndarray
    radii: np.ndarray
    orifice_open: bool = False
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.radii)


@dataclass(frozen=True)
class BenchProblem:
    """Species, contact law and walls of the benchmark (SI units)."""

    species: SpeciesTable
    material: Material
    walls: Silo
    dt: float

    @classmethod
    def standard(cls) -> BenchProblem:
        species = SpeciesTable.paper()
        smallest_pair_mass = species.mass.min() / 2.0
        # t_c = π √(m_eff / 2 k_n) = 50 Δt for the lightest pair
        k_n = smallest_pair_mass * math.pi**2 / (2.0 * (50.0 * TIME_STEP) ** 2)
        material = Material(normal_stiffness=k_n, restitution=0.88, friction=0.5, tangential_ratio=2.0 / 7.0)
        r_b = species.radius[0]
        walls = Silo(cylinder_radius=SILO_RADIUS * r_b, orifice_radius=ORIFICE_RADIUS * r_b,
                     outlet_z=-10.0 * r_b)
        return cls(species, material, walls, TIME_STEP)

    @property
    def big_radius(self) -> float:
        return float(self.species.radius[0])

    @property
    def skin(self) -> float:
        """The Verlet skin both codes use, 0.2 r_min (m)."""
        return 0.2 * float(min(self.species.radius))

    @property
    def outlet_z(self) -> float:
        """Height below which a particle has left, 10 r_b under the plate (m)."""
        return self.walls.outlet_z

    @property
    def table(self) -> ContactTable:
        return ContactTable.build(self.species, self.material)

    def silo(self, orifice_open: bool) -> Silo:
        return dataclasses.replace(self.walls, orifice_open=orifice_open)

    def engine(self, bed: Bed, threads: int | None = None, walls: Silo | None = None, device: str = "cpu") -> Engine:
        """An engine of this problem started from ``bed`` (walls: the silo, its orifice as the bed
        says, unless given) on ``device``."""
        return Engine(bed.positions, radii=bed.radii, species_table=self.species, material=self.material,
                      walls=walls or self.silo(bed.orifice_open), velocities=bed.velocities,
                      angular_velocities=bed.angular_velocities, dt=self.dt, skin=self.skin, threads=threads,
                      device=device)


def default_cache() -> Path:
    """Where settled beds are kept: $SILOFLOW_CACHE, else $XDG_CACHE_HOME/siloflow, else ~/.cache/siloflow."""
    if os.environ.get("SILOFLOW_CACHE"):
        return Path(os.environ["SILOFLOW_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "siloflow"


def lattice_in_cylinder(n: int, cylinder_radius: float, big_radius: float, rng) -> np.ndarray:
    """n centres on a jittered hexagonal lattice (spacing 2.02 r_b, layers 2.02 r_b apart)
    filling the cylinder from the plate up."""
    a = 2.02 * big_radius
    reach = cylinder_radius - 1.01 * big_radius
    k = int(reach / a) + 1
    ii, jj = np.meshgrid(np.arange(-2 * k, 2 * k + 1), np.arange(-2 * k, 2 * k + 1))
    x = a * (ii + 0.5 * jj)
    y = a * (math.sqrt(3) / 2) * jj
    inside = np.hypot(x, y) <= reach
    layer = np.c_[x[inside], y[inside]]
    z = 1.01 * big_radius + a * np.arange(int(math.ceil(n / len(layer))))
    pos = np.concatenate([np.c_[layer, np.full(len(layer), zk)] for zk in z])[:n]
    return pos + rng.uniform(-0.005, 0.005, pos.shape) * big_radius


def settle(engine: Engine, max_time: float, ratio_wanted: float = 1e-4, log=None) -> float:
    """Step in 0.02 s pieces until E_kin/E_pot < ratio_wanted or ``max_time`` of simulated time
    has passed; returns the last ratio."""
    start, t0 = time.perf_counter(), engine.time
    ratio = math.inf
    while engine.time - t0 < max_time - 1e-12:
        engine.run(0.02)
        e = engine.energy()
        ratio = (e["kinetic_translational"] + e["kinetic_rotational"]) / e["gravitational"]
        if log:
            log(f"settling N={engine.n}: t = {engine.time - t0:.2f} s, E_kin/E_pot = {ratio:.1e}, "
                f"{time.perf_counter() - start:.0f} s wall")
        if ratio < ratio_wanted:
            break
    return ratio


def _cached(path: Path, stamp: np.ndarray) -> dict | None:
    if path.exists():
        data = dict(np.load(path))
        if "stamp" in data and data["stamp"].shape == stamp.shape and np.allclose(data["stamp"], stamp):
            return data
    return None


def _store(path: Path, **arrays) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial.npz")
    np.savez(partial, **arrays)
    partial.replace(path)  # a reader never sees half a file


def _stamp(seed: int, *more: float) -> np.ndarray:
    """What a cached bed was made with: k_n, R_c, the seed (and for the discharge its start)."""
    problem = BenchProblem.standard()
    return np.array([problem.material.normal_stiffness, problem.walls.cylinder_radius, seed, *more])


def check_size(n) -> None:
    """Refuse a benchmark size that is not a whole number of particles ≥ 1, or whose engine
    arrays (:func:`siloflow.engine.state.estimate_bytes`) and beds (positions, radii, velocities
    and angular velocities of two phases: 2 × 80 bytes per particle) would not fit in memory."""
    from ..experiments.config import physical_memory

    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"bench: size {n!r} must be a positive number of particles")
    need = estimate_bytes(int(n)) + 2 * 80 * int(n)
    have = physical_memory()
    if need > have:
        raise ValueError(f"bench: size {int(n):,} needs about {need / 2**30:.3g} GiB, this machine has "
                         f"{have / 2**30:.3g} GiB")


def settled_bed(n: int, cache: Path | None = None, seed: int = 1, threads: int | None = None, log=None,
                device: str = "cpu") -> Bed:
    """A settled N-particle bed of the benchmark (at rest, orifice closed), made once and cached.

    N ≤ 20,000: a jittered lattice with random species settles from rest with the orifice closed
    (E_kin/E_pot < 1e-4, at most 1.5 s). Larger N: copies of the settled 20,000-particle bed
    (without the 0.5 % highest particles) stacked 1.5 r_b apart settle in the same way (at most
    0.5 s). The file also records k_n and the seed; a cached bed of another problem is remade.
    ``device``: where the settling runs (the bed does not depend on it beyond rounding).
    """
    check_size(n)
    problem = BenchProblem.standard()
    cache = Path(cache) if cache is not None else default_cache()
    path = cache / "bench" / f"bed-{n}-seed{seed}.npz"
    stamp = _stamp(seed)
    if (data := _cached(path, stamp)) is not None:
        return Bed(data["positions"], data["radii"])
    rng = np.random.default_rng(seed)
    r_b = problem.big_radius
    if n <= BLOCK:
        pos = lattice_in_cylinder(n, problem.walls.cylinder_radius, r_b, rng)
        radii = rng.choice(problem.species.radii, n)
        max_time = 1.5
    else:
        stack = stacked_blocks(settled_bed(BLOCK, cache, seed, threads, log, device), n)
        pos, radii = stack.positions, stack.radii
        max_time = 0.5
    engine = problem.engine(Bed(pos, radii), threads, device=device)
    settle(engine, max_time, log=log)
    _store(path, positions=engine.positions, radii=engine.radii, stamp=stamp)
    return Bed(engine.positions, engine.radii)


def stacked_blocks(block: Bed, n: int) -> Bed:
    """n particles from copies of ``block`` (without its 0.5 % highest particles) stacked 1.5 r_b
    apart, from the plate up: a dense bed, not yet settled."""
    r_b = BenchProblem.standard().big_radius
    top = np.quantile(block.positions[:, 2], 0.995)
    keep = block.positions[:, 2] <= top
    copies = int(math.ceil(n / keep.sum()))
    pos = np.concatenate([block.positions[keep] + [0.0, 0.0, k * (top + 1.5 * r_b)] for k in range(copies)])[:n]
    return Bed(pos, np.concatenate([block.radii[keep]] * copies)[:n])


def discharging_bed(n: int, cache: Path | None = None, seed: int = 1, threads: int | None = None,
                    log=None, device: str = "cpu") -> Bed:
    """The settled bed :data:`DISCHARGE_START` = 0.2 s after the orifice opened (the particles that
    left removed), with its velocities: the start of the "discharge" phase. Made once and cached."""
    problem = BenchProblem.standard()
    cache = Path(cache) if cache is not None else default_cache()
    path = cache / "bench" / f"flow-{n}-seed{seed}.npz"
    stamp = _stamp(seed, DISCHARGE_START)
    if (data := _cached(path, stamp)) is None:
        engine = problem.engine(settled_bed(n, cache, seed, threads, log, device), threads, device=device)
        engine.open_orifice()
        if log:
            log(f"discharging N={n} for {DISCHARGE_START} s (once; cached in {path.parent})")
        engine.run(DISCHARGE_START)
        data = dict(positions=engine.positions, radii=engine.radii, velocities=engine.velocities,
                    angular_velocities=engine.angular_velocities, stamp=stamp)
        _store(path, **data)
    return Bed(data["positions"], data["radii"], True, data["velocities"], data["angular_velocities"])


def hopper_problem() -> BenchProblem:
    """The benchmark's species and silo with a hopper of half-angle 30° and Hertz–Mindlin
    (Y = 120 MPa, ν = 0.3, e = 0.88, μ = 0.5 for pairs and walls), Δt = 1e-5 s (t_c/84 at V_c):
    the problem siloflow and LIGGGHTS's `hertz` run side by side (:func:`hopper_bed`)."""
    flat = BenchProblem.standard()
    material = Material(contact_model="hertz_mindlin", youngs_modulus=1.2e8, poisson_ratio=0.3, restitution=0.88,
                        friction=0.5)
    walls = dataclasses.replace(flat.walls, hopper_half_angle=30.0)
    return BenchProblem(flat.species, material, walls, TIME_STEP)


def hopper_bed(n: int, cache: Path | None = None, seed: int = 1, log=None) -> Bed:
    """The settled benchmark bed lifted above the hopper, settled in it with the orifice closed
    (E_kin/E_pot < 1e-4, at most 1 s), then discharged for HOPPER_DISCHARGE s (particles are
    leaving), with its velocities. Made once and cached."""
    problem = hopper_problem()
    cache = Path(cache) if cache is not None else default_cache()
    path = cache / "bench" / f"hopper-{n}-seed{seed}.npz"
    stamp = _stamp(seed, HOPPER_DISCHARGE, problem.material.youngs_modulus, problem.walls.hopper_half_angle)
    if (data := _cached(path, stamp)) is None:
        flat = settled_bed(n, cache, seed, log=log)
        engine = problem.engine(Bed(flat.positions + [0.0, 0.0, problem.walls.hopper_height], flat.radii))
        settle(engine, 1.0, log=log)
        engine.open_orifice()
        engine.run(HOPPER_DISCHARGE)
        data = dict(positions=engine.positions, radii=engine.radii, velocities=engine.velocities,
                    angular_velocities=engine.angular_velocities, stamp=stamp)
        _store(path, **data)
    return Bed(data["positions"], data["radii"], True, data["velocities"], data["angular_velocities"])


def benchmark_beds(n: int, phases=PHASES, cache: Path | None = None, seed: int = 1, threads: int | None = None,
                   log=None, device: str = "cpu") -> dict[str, Bed]:
    """The bed each phase starts from."""
    make = {"settled bed": settled_bed, "discharge": discharging_bed}
    return {phase: make[phase](n, cache, seed, threads, log, device) for phase in phases}
