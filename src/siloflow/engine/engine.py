"""The public engine: build a state from arrays, step it, read it back."""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass

import numba
import numpy as np

from ..geometry.silo import WALL_NAMES, Silo
from ..physics.contact import K_N
from ..physics.parameters import ContactTable, Material, elastic_energy
from ..physics.species import SpeciesTable
from .._threading import available_cores
from .backend import DONE, NUMERICAL_FAULT, Backend
from .cpu import CpuBackend
from .state import Params, allocate
from .tuning import ThreadTuner

GRAVITY = (0.0, 0.0, -10.0)  # m/s^2, the paper's g along −z
DEVICES = ("cpu", "gpu", "auto")
# Deepest overlap allowed, as a fraction of the smaller radius (of the particle, for a wall). A
# head-on impact at the design speed V_c overlaps 0.4 % of r_b with the paper's Young's modulus,
# 7 % with the tiny preset's; a quarter means the contact law no longer holds the particles apart.
MAX_OVERLAP_FRACTION = 0.25


class NumericalError(ArithmeticError):
    """The state went bad (a value not finite, an overlap or a position no contact law allows);
    the message is one line: the step, the particle, the likely cause and the Δt it would need."""


def resolve_device(device: str) -> str:
    """"cpu" or "gpu" for a ``device`` setting: "gpu" needs numba-cuda and a visible CUDA GPU,
    "auto" takes the GPU when there is one."""
    if device not in DEVICES:
        raise ValueError(f"device = {device!r} must be one of {', '.join(map(repr, DEVICES))}")
    if device == "cpu":
        return "cpu"
    try:
        from . import gpu
    except ImportError as error:
        ok, why = False, f"numba-cuda is not installed (pip install 'siloflow[cuda]'): {error}"
    else:
        ok, why = gpu.available()
    if ok:
        return "gpu"
    if device == "auto":
        return "cpu"
    raise ValueError(f"device = 'gpu': {why}")


@dataclass(frozen=True, eq=False)
class Contacts:
    """Contacts at the last force evaluation (SI units; forces act on the first body).

    pairs        (M, 2) particle ids (i < j);  pair_force (M, 3) force on i;  pair_point (M, 3)
                 contact point;  pair_overlap (M,) δ;  pair_spring (M, 3) tangential spring ξ
                 as i sees it (j would see −ξ).
    wall_pairs   (K, 2) (particle id, wall id: 0 cylinder, 1 plate, 2 cone; see
                 :mod:`siloflow.geometry.silo`);  wall_force, wall_point,
                 wall_overlap, wall_spring likewise.
    """

    pairs: np.ndarray
    pair_force: np.ndarray
    pair_point: np.ndarray
    pair_overlap: np.ndarray
    pair_spring: np.ndarray
    wall_pairs: np.ndarray
    wall_force: np.ndarray
    wall_point: np.ndarray
    wall_overlap: np.ndarray
    wall_spring: np.ndarray


@dataclass(frozen=True, eq=False)
class EngineState:
    """Everything a run needs to continue exactly, by particle id and independent of the
    neighbour list (SI units). Made by :meth:`Engine.state`, used by :meth:`Engine.from_state`.

    ids (N,) int, species (N,) int, positions, velocities, angular_velocities (N, 3),
    orientations (N, 4), forces, torques (N, 3) at the last evaluation; spring_pairs (M, 2)
    (i < j ids) and springs (M, 3) the tangential springs as i sees them; wall_springs (N, W, 3)
    per particle and wall (W = Silo.walls_in_use: 2 for the flat silo, 3 with a hopper); steps
    (time = steps × dt), dt, orifice_open, removed_mass, removed_count, forces_from_half_step,
    neighbour_capacity, history_capacity (the same: a spring slot per neighbour slot; kept so that
    checkpoints keep their layout).
    """

    ids: np.ndarray
    species: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray
    orientations: np.ndarray
    forces: np.ndarray
    torques: np.ndarray
    spring_pairs: np.ndarray
    springs: np.ndarray
    wall_springs: np.ndarray
    steps: int
    dt: float
    orifice_open: bool
    removed_mass: float
    removed_count: int
    forces_from_half_step: bool
    neighbour_capacity: int
    history_capacity: int

    ARRAYS = ("ids", "species", "positions", "velocities", "angular_velocities", "orientations", "forces",
              "torques", "spring_pairs", "springs", "wall_springs")
    SCALARS = ("steps", "dt", "orifice_open", "removed_mass", "removed_count",
               "forces_from_half_step", "neighbour_capacity", "history_capacity")


def table_fields(c: Contacts, kind: str):
    names = ("pairs", "pair_force", "pair_point", "pair_overlap", "pair_spring")
    if kind == "wall":
        names = ("wall_pairs", "wall_force", "wall_point", "wall_overlap", "wall_spring")
    return [getattr(c, k) for k in names]


def _read_only_copy(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flags.writeable = False
    return a


def _as_vectors(name, value, n, width):
    if value is None:
        return np.zeros((n, width))
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (n, width):
        raise ValueError(f"{name}: shape {a.shape} should be ({n}, {width})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: value {float(a[~np.isfinite(a)].flat[0])} is not finite")
    return a


def _rows(value, n: int, name: str) -> np.ndarray:
    """``value`` as n rows of 3 (one per id), or a ValueError naming both shapes."""
    a = np.asarray(value, dtype=float)
    if a.size != 3 * n:
        raise ValueError(f"{name}: shape {a.shape} should be ({n}, 3), one row per id")
    return a.reshape(n, 3)


class Engine:
    """DEM of polydisperse frictional spheres, optionally inside a silo (docs/engine.md).

    Parameters (SI units)
    positions           (N, 3) particle centres, m.
    species / radii     (N,) species index into ``species_table``, or radii (m). With radii and
                        no table, the table is made of the distinct radii.
    species_table       :class:`SpeciesTable`; its density sets the masses.
    material            :class:`Material` (contact-law constants).
    walls               :class:`Silo` (default: no walls).
    velocities, angular_velocities  (N, 3), default 0;  orientations (N, 4) unit quaternions
                        (scalar first), default identity.
    dt                  time step, s; default t_c/50 of the fastest contact (docs/engine.md).
    skin                Verlet skin, m; default 0.2 × the smallest radius.
    gravity             m/s^2.
    threads             CPU threads; default None: chosen while the engine runs, by timing its
                        steps on 1 … all cores (:mod:`siloflow.engine.tuning`). The results do
                        not depend on the thread count.
    neighbour_capacity  initial neighbour slots per particle (each with its contact-spring slot);
                        grows by itself when a particle needs more. The GPU's rows list every
                        neighbour (not only the higher ids) and start with twice as many.
    ids                 (N,) distinct non-negative particle ids; default 0 … N−1 in the order given.
    device              "cpu" (default), "gpu" (numba-cuda; the state stays on the GPU and only
                        what is read comes back) or "auto" (the GPU when one is visible).
    health_checks       refuse a state in which particles overlap by more than
                        MAX_OVERLAP_FRACTION of the smaller radius or a centre lies outside the
                        silo (beyond the cylinder or the cone, or below the closed bottom), and
                        stop stepping (NumericalError) when a centre gets beyond R_c + 2 r_max or a
                        particle goes through a closed wall (see :meth:`check_health`). False only
                        for synthetic states such as the kernel tests' dense packings; values that
                        are not finite are always refused.
    force_dt            allow dt > t_c/5, and a gravity with g Δt² > MAX_GRAVITY_STEP r_min
                        (:meth:`siloflow.ContactTable.gravity_problem`).

    Every array read from the engine is in ascending id order. The CPU and GPU backends compile
    the same contact law (:mod:`siloflow.physics.contact`) and agree to rounding; on either device
    a run is deterministic.
    """

    _backend: Backend  # holds the state from _start on (made from the host arrays _setup fills)

    def __init__(self, positions, *, species=None, radii=None, species_table: SpeciesTable | None = None,
                 material: Material = Material(), walls: Silo | None = None, velocities=None,
                 angular_velocities=None, orientations=None, dt: float | None = None, skin: float | None = None,
                 gravity=GRAVITY, threads: int | None = None, force_dt: bool = False,
                 neighbour_capacity: int = 16, ids=None, device: str = "cpu", health_checks: bool = True):
        device = resolve_device(device)
        self._setup(positions=positions, species=species, radii=radii, species_table=species_table,
                    material=material, walls=walls, velocities=velocities, angular_velocities=angular_velocities,
                    orientations=orientations, dt=dt, skin=skin, gravity=gravity, threads=threads,
                    force_dt=force_dt, neighbour_capacity=neighbour_capacity, ids=ids, health_checks=health_checks)
        if self.health_checks and (problem := self._outside_walls(self._arrays.ids[: self._n],
                                                                  self._arrays.pos[: self._n], at_start=True)):
            raise ValueError(f"positions: {problem}")
        self._start(device, np.zeros((0, 2), np.int64), np.zeros((0, 3)), int(neighbour_capacity))
        self._forces(update_history=False)
        problem = self._health(running=False)
        if problem:
            raise ValueError(f"initial state refused: {problem}")

    def _setup(self, *, positions, species, radii, species_table, material, walls, velocities, angular_velocities,
               orientations, dt, skin, gravity, threads, force_dt, neighbour_capacity, ids, health_checks):
        """Check the input and fill the host arrays (the backend is made from them by _start). An
        empty state (N = 0) is accepted only from :meth:`from_state` (``force_dt``)."""
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or (pos.shape[0] == 0 and not force_dt):
            raise ValueError(f"positions: shape {pos.shape} should be (N, 3) with N >= 1")
        n = pos.shape[0]
        pos = _as_vectors("positions", pos, n, 3)
        if (species is None) == (radii is None):
            raise ValueError("give exactly one of species= (indices) or radii= (m)")
        if radii is not None:
            radii = np.asarray(radii, dtype=np.float64)
            if radii.shape != (n,):
                raise ValueError(f"radii: shape {radii.shape} should be ({n},)")
            bad = radii[~(np.isfinite(radii) & (radii > 0))]
            if bad.size:
                raise ValueError(f"radii: value {float(bad[0])!r} must be positive (m)")
            if species_table is None:
                species_table = SpeciesTable(tuple(np.unique(radii)[::-1]))
            species = species_table.index_of(radii)
        elif species_table is None:
            raise ValueError("species= needs species_table=")
        species = np.asarray(species)
        if species.shape != (n,) or not np.issubdtype(species.dtype, np.integer):
            raise ValueError(f"species: shape {species.shape} and dtype {species.dtype} should be ({n},) integers")
        if n and (species.min() < 0 or species.max() >= species_table.count):
            bad = species[(species < 0) | (species >= species_table.count)][0]
            raise ValueError(f"species: index {int(bad)} is not in the table of {species_table.count} species")

        self.species_table = species_table
        self.material = material
        self.table = ContactTable.build(species_table, material)
        self.walls = walls if walls is not None else Silo.none()
        if dt is None:
            dt = self.table.time_step()
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise ValueError(f"dt = {dt!r} must be a time step in seconds") from None
        for message in self.table.check_time_step(dt, force=force_dt):
            warnings.warn(message, stacklevel=3)
        r_min = min(species_table.radius)
        r_max = max(species_table.radius)
        skin = 0.2 * r_min if skin is None else float(skin)
        if not (math.isfinite(skin) and skin > 0):
            raise ValueError(f"skin = {skin!r} must be positive (m)")
        try:
            g = tuple(float(x) for x in gravity)
        except (TypeError, ValueError):
            g = ()
        if len(g) != 3 or not all(math.isfinite(x) for x in g):
            raise ValueError(f"gravity = {gravity!r} must be three finite numbers (m/s^2)")
        if not force_dt and (problem := self.table.gravity_problem(math.hypot(*g), dt)):
            raise ValueError(f"gravity = {gravity!r}: {problem} (pass force_dt=True to run anyway)")
        if threads is not None and not (1 <= int(threads) <= numba.config.NUMBA_NUM_THREADS):
            raise ValueError(f"threads = {threads!r} must be between 1 and {numba.config.NUMBA_NUM_THREADS}")
        self.threads = None if threads is None else int(threads)
        self.thread_steps: dict[int, int] = {}  # CPU steps run on each thread count
        self._r_max = r_max
        self.health_checks = bool(health_checks)
        self._orifice_was_open = False  # since the last health check (see _plate_closed)
        self._base_params = dict(
            radius=species_table.radii, mass=species_table.mass, inv_mass=1.0 / species_table.mass,
            inv_inertia=1.0 / species_table.inertia, model=self.table.model, pair_law=self.table.pair_law,
            wall_law=self.table.wall_law, gx=g[0], gy=g[1], gz=g[2],
            dt=float(dt), skin=skin, cell_size=2.0 * r_max + skin, clamp_normal=bool(material.clamp_normal))
        self._set_walls(self.walls)

        try:
            whole = int(neighbour_capacity) == neighbour_capacity
        except (TypeError, ValueError, OverflowError):  # NaN, inf, not a number
            whole = False
        if not whole or neighbour_capacity < 1:
            raise ValueError(f"neighbour_capacity = {neighbour_capacity!r} must be a positive integer")
        if ids is None:
            ids = np.arange(n)
        ids = np.asarray(ids)
        if ids.shape != (n,) or not np.issubdtype(ids.dtype, np.integer) or (n and ids.min() < 0) \
                or np.unique(ids).size != n:
            raise ValueError(f"ids: {n} distinct non-negative integers are needed")
        self._arrays = allocate(capacity=n, n_ids=int(ids.max(initial=-1)) + 1, nbr_cap=int(neighbour_capacity),
                                n_walls=self.walls.walls_in_use)
        a = self._arrays
        a.pos[:] = pos
        a.vel[:] = _as_vectors("velocities", velocities, n, 3)
        a.omega[:] = _as_vectors("angular_velocities", angular_velocities, n, 3)
        if orientations is None:
            a.quat[:, 0] = 1.0
        else:
            q = _as_vectors("orientations", orientations, n, 4)
            norm = np.linalg.norm(q, axis=1)
            if np.any(norm == 0):
                raise ValueError("orientations: a quaternion is zero")
            a.quat[:] = q / norm[:, None]
        a.species[:] = species
        a.ids[:] = ids
        a.slot_of[ids] = np.arange(n, dtype=np.int32)
        self._n = n
        self._alive = a.slot_of >= 0  # by id (the backend keeps the slots)
        self._species_of_id = np.full(a.slot_of.size, -1, np.int64)
        self._species_of_id[ids] = species
        self._above_plate = np.zeros(a.slot_of.size, np.bool_)  # by id: z >= 0 at the last health check
        self._above_plate[ids] = pos[:, 2] >= 0.0
        self.steps = 0
        self.rebuilds = 0
        self.removed_mass = 0.0
        self.removed_count = 0
        self._fault: str | None = None

    def _start(self, device: str, spring_pairs, springs, neighbour_capacity: int):
        """Hand the host arrays and these springs to a backend on ``device``, which builds its list;
        from then on the backend holds the state. ``neighbour_capacity``: slots per particle for
        the neighbours of higher id (the GPU's rows list every neighbour and take twice as many)."""
        if device == "gpu":
            from .gpu import GpuBackend as backend
        else:
            backend = CpuBackend
        self.device = device
        self._backend = backend(self._arrays, self._n, self._params, spring_pairs, springs, neighbour_capacity)
        del self._arrays  # the backend's now
        self.rebuilds += self._backend.start_attempts
        uses_threads = self._backend.uses_threads
        self._tuner = ThreadTuner(available_cores()) if self.threads is None and uses_threads else None

    # ----------------------------------------------------------------- configuration
    def _set_walls(self, walls: Silo):
        if walls.outlet_z is not None:
            outlet = walls.outlet_z
        elif walls.plate:
            outlet = -10.0 * self._r_max
        else:
            outlet = -math.inf
        self.walls = walls
        domain = math.inf
        if walls.cylinder_radius is not None and self.health_checks:
            domain = walls.cylinder_radius + 2.0 * self._r_max
        self._params = Params(**self._base_params, walls=walls.parameters(),
                              wall_ids=tuple(range(walls.walls_in_use)), outlet_z=float(outlet), domain_radius=domain)
        self._orifice_was_open |= not self._plate_closed()
        if getattr(self, "_backend", None) is not None:
            self._backend.set_params(self._params)

    def _plate_closed(self) -> bool:
        """Whether the bottom is a closed wall now: a plate (or the hopper's lid) without a hole."""
        w = self.walls
        return w.plate and (not w.orifice_open or w.orifice_radius == 0.0)

    def open_orifice(self):
        """Open the hole in the bottom plate (takes effect at the next step)."""
        self._set_walls(dataclasses.replace(self.walls, orifice_open=True))

    def close_orifice(self):
        self._set_walls(dataclasses.replace(self.walls, orifice_open=False))

    @property
    def dt(self) -> float:
        return self._params.dt

    @property
    def skin(self) -> float:
        return self._params.skin

    @property
    def outlet_z(self) -> float:
        return self._params.outlet_z

    # ----------------------------------------------------------------- stepping
    @property
    def threads_used(self) -> int:
        """The CPU threads the engine steps with now: ``threads``, or the count its tuner chose
        (all of Numba's threads when the backend does not use them)."""
        if self._tuner is not None:
            return self._tuner.best
        return self.threads or numba.config.NUMBA_NUM_THREADS

    def _rebuild(self):
        """Rebuild the neighbour list, growing its rows until every particle's neighbours fit."""
        self.rebuilds += self._backend.rebuild()

    def _forces(self, update_history: bool):
        self._forces_from_half_step = update_history
        self._backend.compute_forces(update_history, self.threads_used)

    def step(self, n_steps: int = 1, on_outlet=None) -> None:
        """Advance ``n_steps`` time steps.

        Particles whose centre falls below the outlet height are handed to ``on_outlet(engine,
        ids)`` after the step in which they crossed it; it may :meth:`remove` or :meth:`relocate`
        them. Without a callback they are removed.
        """
        if int(n_steps) != n_steps or n_steps < 0:
            raise ValueError(f"n_steps = {n_steps!r} must be a non-negative integer")
        if self._fault:
            raise NumericalError(self._fault)
        remaining = int(n_steps)
        while remaining > 0 and self._n > 0:
            status, done, rebuilds = self._advance(remaining)
            if status == NUMERICAL_FAULT:
                self.steps += done
                self._fault = f"step {self.steps + 1}: {self._health()}"
                raise NumericalError(self._fault)
            self.rebuilds += rebuilds
            if done:
                self._forces_from_half_step = True
            self.steps += done
            remaining -= done
            if status != DONE:
                ids = self._backend.below_outlet()
                if ids.size:
                    if self.health_checks and not self._orifice_was_open and self._above_plate[ids].any():
                        self._fault = (f"step {self.steps}: particle {ids[self._above_plate[ids]][0]} went through the "
                                       f"closed bottom {self._bottom_name()} and fell below the outlet "
                                       f"(z < {self.outlet_z:.3g} m): {self._cause()}")
                        raise NumericalError(self._fault)
                    (on_outlet or Engine.remove)(self, ids)

    def _advance(self, remaining: int) -> tuple[int, int, int]:
        """Up to ``remaining`` steps, with the thread count (and for no more steps than) the tuner's
        current segment asks for; its wall time goes back to the tuner."""
        n = self._n
        threads, steps = (self.threads_used, remaining) if self._tuner is None else self._tuner.plan(n)
        steps = min(steps, remaining)
        start = time.perf_counter()
        status, done, rebuilds = self._backend.advance(steps, threads)
        if self._tuner is not None:
            self._tuner.record(done, float(done) * n, time.perf_counter() - start)
        if self._backend.uses_threads:
            self.thread_steps[threads] = self.thread_steps.get(threads, 0) + done
        return status, done, rebuilds

    @property
    def time(self) -> float:
        """Simulated time, s (steps × Δt)."""
        return self.steps * self.dt

    def run(self, duration: float, on_outlet=None) -> None:
        """Advance by ``duration`` seconds (rounded to whole steps)."""
        if not (math.isfinite(duration) and duration >= 0):
            raise ValueError(f"duration = {duration!r} must be zero or positive (s)")
        self.step(int(round(duration / self.dt)), on_outlet=on_outlet)

    def check_health(self) -> None:
        """Raise :class:`NumericalError` if a position or velocity is not finite, a particle went
        through a closed wall (a centre beyond the cylinder or the hopper's cone, or below the
        closed bottom when it was above it at the last check and the orifice stayed closed), or
        two particles (or a particle and a wall) overlap by more than MAX_OVERLAP_FRACTION of the
        smaller radius (with ``health_checks`` False only the first). The stepping kernels catch
        values that are not finite and centres beyond R_c + 2 r_max at every step, and a step
        that hands the outlet a particle that went through the closed bottom; this looks at the
        rest (vectorised over the particles, and one pass over the contacts): call it every
        so many steps (the experiments do at every measurement row)."""
        if not self._fault:
            problem = self._health()
            if problem:
                self._fault = f"step {self.steps}: {problem}"
            else:  # the new reference for the next check's crossings of the closed bottom
                self._above_plate[self._backend.read("ids")] = self._backend.read("pos")[:, 2] >= 0.0
                self._orifice_was_open = not self._plate_closed()
        if self._fault:
            raise NumericalError(self._fault)

    def _too_long(self) -> str:
        t_c = self.table.collision_time()
        return (f"Δt = {self.dt:.3g} s is {self.dt / t_c:.2g} t_c (t_c = {t_c:.3g} s); "
                f"Δt ≤ t_c/50 = {t_c / 50:.3g} s resolves every contact")

    def _cause(self) -> str:
        """The likely cause of a blow-up, with the value behind it: a time step too long for the
        contact stiffness (Δt against t_c) or for the gravity (g Δt² against the smallest radius),
        else impacts faster than the speed V_c the contact law was made for."""
        g = math.sqrt(self._params.gx ** 2 + self._params.gy ** 2 + self._params.gz ** 2)
        if self.dt > self.table.collision_time() / 20:
            return f"the time step is too long for the contact stiffness: {self._too_long()}"
        if problem := self.table.gravity_problem(g, self.dt):
            return f"gravity {g:.3g} m/s^2 is too strong for the time step: {problem}"
        vel = self._backend.read("vel")
        fastest = float(np.sqrt(np.max(np.sum(vel**2, axis=1), initial=0.0)))
        return (f"an impact faster than the contact law was made for (material.impact_velocity = "
                f"{self.material.impact_velocity:g} m/s; the fastest particle moves at {fastest:.3g} m/s under "
                f"gravity {g:.3g} m/s^2)")

    def _bottom_name(self) -> str:
        return "lid" if self.walls.has_hopper else "plate"

    def _outside_walls(self, ids: np.ndarray, pos: np.ndarray, at_start: bool = False) -> str:
        """'' or which particle lies beyond a wall: a centre farther than R_c from the axis (at
        z ≥ the cylinder's bottom), outside the hopper's cone (ρ > R + z (R_c − R)/H for
        0 ≤ z < H), or below the closed bottom (z < 0): at the start, any; while running, one that
        was above it at the last check with the orifice closed since. Vectorised, O(N)."""
        w = self.walls
        if pos.shape[0] == 0:
            return ""
        z = pos[:, 2]
        rho = np.hypot(pos[:, 0], pos[:, 1])
        verb = "is outside the silo, beyond" if at_start else "went through"
        if w.cylinder_radius is not None:
            r_c = w.cylinder_radius
            beyond = (rho > r_c) & (z >= w.hopper_height if w.has_hopper else True)
            if beyond.any():
                i = int(np.flatnonzero(beyond)[np.argmax(rho[beyond])])
                return (f"particle {ids[i]} {verb} the cylinder wall: its centre is {rho[i] - r_c:.3g} m beyond it "
                        f"(R_c = {r_c:.4g} m)")
        if w.has_hopper:
            height, r_o = w.hopper_height, w.orifice_radius
            cone = r_o + z * (w.cylinder_radius - r_o) / height
            beyond = (z >= 0.0) & (z < height) & (rho > cone)
            if beyond.any():
                i = int(np.flatnonzero(beyond)[np.argmax((rho - cone)[beyond])])
                return (f"particle {ids[i]} {verb} the hopper's cone: its centre is {rho[i] - cone[i]:.3g} m outside it "
                        f"(ρ = {rho[i]:.4g} m at z = {z[i]:.4g} m)")
        if self._plate_closed():
            below = z < 0.0
            if not at_start:
                below &= self._above_plate[ids] & (not self._orifice_was_open)
            if below.any():
                i = int(np.flatnonzero(below)[np.argmin(z[below])])
                return (f"particle {ids[i]} {verb} the closed bottom {self._bottom_name()}: its centre is "
                        f"{-z[i]:.3g} m below it (z = 0)")
        return ""

    def _health(self, running: bool = True) -> str:
        """'' when the state is sound, else one line: which particle, what, and (``running``) the
        likely cause (:meth:`_cause`)."""
        ids, pos, vel = (self._backend.read(name) for name in ("ids", "pos", "vel"))
        cause = f": {self._cause()}" if running else ""

        bad = ~np.all(np.isfinite(pos) & np.isfinite(vel), axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            return f"particle {ids[i]} has a position or velocity that is not finite ({self._too_long()})"
        if not self.health_checks:
            return ""
        rho = np.hypot(pos[:, 0], pos[:, 1])
        if (rho > self._params.domain_radius).any():
            i = int(np.argmax(rho))
            return (f"particle {ids[i]} is {rho[i] - self.walls.cylinder_radius:.3g} m outside the cylinder wall "
                    f"(R_c = {self.walls.cylinder_radius:.4g} m)" + (f": {self._too_long()}" if running else ""))
        if running and (problem := self._outside_walls(ids, pos)):
            return problem + cause
        c = self.contacts()
        radius = self.species_table.radii
        species = self._species_of_id
        pair = c.pair_overlap / np.minimum(radius[species[c.pairs[:, 0]]], radius[species[c.pairs[:, 1]]])
        wall = c.wall_overlap / radius[species[c.wall_pairs[:, 0]]]
        for ratio, pair_ids, kind in ((pair, c.pairs, "pair"), (wall, c.wall_pairs, "wall")):
            if (ratio > MAX_OVERLAP_FRACTION).any():
                k = int(np.argmax(ratio))
                what = f"particle {pair_ids[k, 1]}" if kind == "pair" else f"the {WALL_NAMES[pair_ids[k, 1]]} wall"
                return (f"particle {pair_ids[k, 0]} overlaps {what} by {ratio[k]:.2f} of the smaller radius "
                        f"(limit {MAX_OVERLAP_FRACTION}){cause}")
        return ""

    # ----------------------------------------------------------------- editing
    def _checked_ids(self, ids) -> np.ndarray:
        """The distinct ids, sorted, each of a particle in the engine."""
        ids = np.unique(np.asarray(ids, dtype=np.int64))
        bad = ids[(ids < 0) | (ids >= self._alive.size)]
        if bad.size == 0:
            bad = ids[~self._alive[ids]]
        if bad.size:
            raise ValueError(f"particle id {int(bad[0])} is not in the engine")
        return ids

    def remove(self, ids) -> None:
        """Take particles out (their contacts are forgotten on both sides)."""
        ids = self._checked_ids(ids)
        if ids.size == 0:
            return
        self.removed_mass += float(self.species_table.mass[self._species_of_id[ids]].sum())
        self.removed_count += ids.size
        self._alive[ids] = False
        self.rebuilds += self._backend.remove(ids)
        self._n -= ids.size

    def relocate(self, ids, positions, velocities=None) -> None:
        """Move particles to new positions (at rest unless ``velocities``), erasing their contacts.

        Their force is reset to gravity alone until the next step computes it. A new position
        whose centre is closer to another particle's than (r_i + r_j)(1 − MAX_OVERLAP_FRACTION)
        is refused (ValueError naming both ids), before anything moves.
        """
        checked = self._checked_ids(ids)
        if checked.size != np.asarray(ids).size:
            raise ValueError("relocate: ids must be distinct")
        order = np.argsort(np.asarray(ids).reshape(-1))
        pos = _as_vectors("positions", _rows(positions, checked.size, "positions")[order], checked.size, 3)
        vel = _as_vectors("velocities", None if velocities is None
                          else _rows(velocities, checked.size, "velocities")[order], checked.size, 3)
        self._refuse_overlaps(checked, pos)
        self.rebuilds += self._backend.relocate(checked, pos, vel)
        self._above_plate[checked] = pos[:, 2] >= 0.0

    def _refuse_overlaps(self, moved: np.ndarray, pos: np.ndarray) -> None:
        """ValueError if a new position (of the sorted ids ``moved``) lies on another particle:
        centres closer than (r_i + r_j)(1 − MAX_OVERLAP_FRACTION), against the particles left in
        place and among the moved ones. A KD-tree over the moved particles only."""
        from scipy.spatial import cKDTree

        radius = self.species_table.radii
        keep = 1.0 - MAX_OVERLAP_FRACTION
        r_moved = radius[self._species_of_id[moved]]
        tree = cKDTree(pos)
        for i, j in sorted(tree.query_pairs(2 * keep * float(r_moved.max()))):
            if np.linalg.norm(pos[i] - pos[j]) < keep * (r_moved[i] + r_moved[j]):
                raise ValueError(f"relocate: the new positions of particles {int(moved[i])} and {int(moved[j])} "
                                 f"overlap (centres {np.linalg.norm(pos[i] - pos[j]):.3g} m apart)")
        ids = self._backend.read("ids")
        others = ~np.isin(ids, moved)
        if not others.any():
            return
        ids, centres = ids[others], self._backend.read("pos")[others]
        r_others = radius[self._species_of_id[ids]]
        reach = keep * (float(r_moved.max()) + float(r_others.max()))
        distance, _ = tree.query(centres, distance_upper_bound=reach)
        near = np.flatnonzero(np.isfinite(distance))  # the few within reach of a moved particle
        if near.size == 0:
            return
        gap = np.linalg.norm(centres[near, None, :] - pos[None, :, :], axis=2)  # (near, moved)
        bad = np.argwhere(gap < keep * (r_others[near, None] + r_moved[None, :]))
        if bad.size:
            k, i = bad[np.lexsort((bad[:, 0], bad[:, 1]))[0]]
            raise ValueError(f"relocate: the new position of particle {int(moved[i])} lies on particle "
                             f"{int(ids[near[k]])} (centres {gap[k, i]:.3g} m apart, radii "
                             f"{r_moved[i]:.3g} and {r_others[near[k]]:.3g} m)")

    def set_species(self, ids, species) -> None:
        """Change the species (radius, mass, inertia) of particles, e.g. the paper's size reduction.

        Contacts are kept where the particles still touch. Forces are re-evaluated at once with
        the new radii and masses (springs are not advanced), as at set-up.
        """
        checked = self._checked_ids(ids)
        species = np.asarray(species).reshape(-1)
        if species.shape != checked.shape or not np.issubdtype(species.dtype, np.integer):
            raise ValueError(f"species: {checked.size} integer indices are needed, one per distinct id")
        bad = species[(species < 0) | (species >= self.species_table.count)]
        if bad.size:
            raise ValueError(f"species: index {int(bad[0])} is not in the table of {self.species_table.count} species")
        species = species[np.argsort(np.asarray(ids).reshape(-1))]  # in the order of the sorted ids
        self._species_of_id[checked] = species
        self._backend.set_species(checked, species)
        self._rebuild()
        self._forces(update_history=False)

    # ----------------------------------------------------------------- state
    def state(self) -> EngineState:
        """The full state, by id (see :class:`EngineState`).

        The particles are first put back in id order and the neighbour list rebuilt, exactly as
        :meth:`from_state` does, so that this run continued and a run restored from the returned
        state sum every force in the same order and stay bitwise identical.
        """
        self.rebuilds += self._backend.rebuild(by_id=True)
        pairs, springs = self._backend.springs()
        capacity = self._backend.half_list_capacity
        return EngineState(
            ids=self.ids, species=self.species, positions=self.positions, velocities=self.velocities,
            angular_velocities=self.angular_velocities, orientations=self.orientations, forces=self.forces,
            torques=self.torques, spring_pairs=pairs, springs=springs, wall_springs=self.wall_springs,
            steps=self.steps, dt=self.dt, orifice_open=self.walls.orifice_open, removed_mass=self.removed_mass,
            removed_count=self.removed_count, forces_from_half_step=self._forces_from_half_step,
            neighbour_capacity=capacity, history_capacity=capacity)

    @classmethod
    def from_state(cls, state: EngineState, *, species_table: SpeciesTable, material: Material = Material(),
                   walls: Silo | None = None, gravity=GRAVITY, threads: int | None = None,
                   skin: float | None = None, device: str = "cpu", health_checks: bool = True) -> Engine:
        """An engine that continues ``state`` exactly (same species table, material, walls and
        gravity as the run that made it; the orifice is as it was then), on either device: a
        state written by the CPU backend continues on the GPU and the other way round (to
        rounding: the two sum the contact forces in different orders)."""
        device = resolve_device(device)
        walls = dataclasses.replace(walls if walls is not None else Silo.none(), orifice_open=state.orifice_open)
        engine = cls.__new__(cls)
        engine._setup(positions=state.positions, species=state.species, radii=None, species_table=species_table,
                      material=material, walls=walls, velocities=state.velocities,
                      angular_velocities=state.angular_velocities, orientations=state.orientations, dt=state.dt,
                      skin=skin, gravity=gravity, threads=threads, force_dt=True,
                      neighbour_capacity=state.neighbour_capacity, ids=state.ids, health_checks=health_checks)
        a = engine._arrays
        slots = a.slot_of[np.asarray(state.ids)]
        a.quat[slots] = state.orientations  # as stored, not renormalised
        a.force[slots] = state.forces
        a.torque[slots] = state.torques
        wall_springs = np.asarray(state.wall_springs, dtype=np.float64)
        if wall_springs.shape[1:] != a.wall_xi.shape[1:]:
            raise ValueError(f"state: wall springs of shape {wall_springs.shape} do not fit a silo of "
                             f"{a.wall_xi.shape[1]} walls")
        a.wall_xi[slots] = wall_springs
        engine.steps = int(state.steps)
        engine.removed_mass = float(state.removed_mass)
        engine.removed_count = int(state.removed_count)
        engine._forces_from_half_step = bool(state.forces_from_half_step)
        engine._start(device, np.asarray(state.spring_pairs, dtype=np.int64).reshape(-1, 2),
                      np.asarray(state.springs, dtype=np.float64).reshape(-1, 3), int(state.neighbour_capacity))
        problem = engine._health(running=False)
        if problem:
            raise ValueError(f"state refused: {problem}")
        return engine

    # ----------------------------------------------------------------- reading
    @property
    def n(self) -> int:
        """Number of particles in the engine."""
        return self._n

    def _by_id(self, name: str) -> np.ndarray:
        order = np.argsort(self._backend.read("ids"), kind="stable")
        return self._backend.read(name)[order].copy()

    @property
    def ids(self) -> np.ndarray:
        return np.flatnonzero(self._alive)

    @property
    def positions(self) -> np.ndarray:
        return self._by_id("pos")

    @property
    def velocities(self) -> np.ndarray:
        return self._by_id("vel")

    @property
    def angular_velocities(self) -> np.ndarray:
        return self._by_id("omega")

    @property
    def orientations(self) -> np.ndarray:
        return self._by_id("quat")

    @property
    def forces(self) -> np.ndarray:
        """Total force on each particle at the last evaluation, gravity included (N)."""
        return self._by_id("force")

    @property
    def torques(self) -> np.ndarray:
        return self._by_id("torque")

    @property
    def species(self) -> np.ndarray:
        return self._by_id("species")

    @property
    def wall_springs(self) -> np.ndarray:
        """(N, W, 3) tangential spring ξ of each particle with each wall w < W = Silo.walls_in_use
        (m; zero where there is none)."""
        return self._by_id("wall_xi")

    def springs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every stored tangential spring between two particles once: (M, 2) ids (i < j, sorted)
        and (M, 3) ξ as i sees it (m; j would see −ξ). Copies."""
        return self._backend.springs()

    def neighbour_list(self) -> np.ndarray:
        """Every entry of the Verlet neighbour list (the pairs closer than r_i + r_j + skin at its
        last build) as (M, 2) ids, (the row's particle, its neighbour), sorted. On the CPU each pair
        is listed once, in the row of the lower id; on the GPU twice, once in each row."""
        ids = self._backend.read("ids").astype(np.int64)
        nbr, count = self._backend.read("nbr"), self._backend.read("nbr_count")
        rows = np.repeat(np.arange(ids.size), count)
        columns = np.arange(rows.size) - np.repeat(np.cumsum(count) - count, count)
        pairs = np.stack([ids[rows], ids[nbr[rows, columns]]], axis=1)
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]

    @property
    def radii(self) -> np.ndarray:
        return self.species_table.radii[self.species]

    @property
    def masses(self) -> np.ndarray:
        return self.species_table.mass[self.species]

    def contacts(self) -> Contacts:
        """Every contact at the last force evaluation (see :class:`Contacts`)."""
        out = Contacts(*self._backend.contacts(0.5 if self._forces_from_half_step else 0.0))
        order = np.lexsort((out.pairs[:, 1], out.pairs[:, 0]))
        wall_order = np.lexsort((out.wall_pairs[:, 1], out.wall_pairs[:, 0]))
        return Contacts(*(x[order] for x in table_fields(out, "pair")),
                        *(x[wall_order] for x in table_fields(out, "wall")))

    def energy(self) -> dict[str, float]:
        """Energies (J): translational and rotational kinetic, gravitational (from z = 0 along g),
        and the elastic energy of the normal springs summed over contacts (½ k_n δ² for the linear
        law, (2/5) K_n δ^{5/2} for Hertz–Mindlin)."""
        m = self.masses
        inertia = self.species_table.inertia[self.species]
        pos = self.positions
        g = np.array([self._params.gx, self._params.gy, self._params.gz])
        c = self.contacts()
        species = self._species_of_id
        k_pair = self.table.pair_law[species[c.pairs[:, 0]], species[c.pairs[:, 1]], K_N]
        k_wall = self.table.wall_law[c.wall_pairs[:, 1], species[c.wall_pairs[:, 0]], K_N]
        model = self.table.model
        return {
            "kinetic_translational": float(0.5 * np.sum(m * np.sum(self.velocities**2, axis=1))),
            "kinetic_rotational": float(0.5 * np.sum(inertia * np.sum(self.angular_velocities**2, axis=1))),
            "gravitational": float(-np.sum(m * (pos @ g))),
            "elastic": float(np.sum(elastic_energy(model, k_pair, c.pair_overlap))
                             + np.sum(elastic_energy(model, k_wall, c.wall_overlap))),
        }

    @property
    def parameters(self) -> Params:
        """The constants the kernels step with (:class:`siloflow.engine.state.Params`: species and
        contact-law tables, walls, gravity, Δt, skin; SI units), its arrays as read-only copies."""
        return Params(*(_read_only_copy(v) if isinstance(v, np.ndarray) else v for v in self._params))

    @property
    def backend(self) -> Backend:
        """The backend that holds the state (:class:`siloflow.engine.backend.Backend`; on the CPU
        a :class:`~siloflow.engine.cpu.CpuBackend`, whose ``arrays`` are its slot-ordered storage),
        for the tests and benchmarks of one backend's storage and kernels. A call made on it
        directly bypasses the engine's own records (ids, step count, the thread tuner)."""
        return self._backend

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the engine's arrays (on the GPU: its device arrays)."""
        return self._backend.memory_bytes

    @property
    def capacities(self) -> dict[str, int]:
        """Slots per particle of the neighbour list (each with its contact-spring slot; on the GPU
        a row lists every neighbour, on the CPU only those of higher id)."""
        return {"neighbours": self._backend.neighbour_capacity}


__all__ = ["Engine", "EngineState", "Contacts", "GRAVITY", "NumericalError", "MAX_OVERLAP_FRACTION"]
