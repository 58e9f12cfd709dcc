"""What a backend is: the interface :class:`~siloflow.engine.Engine` drives, the same on both
devices (:class:`siloflow.engine.cpu.CpuBackend`, :class:`siloflow.engine.gpu.GpuBackend`).

A backend is made as ``Backend(arrays, n, params, spring_pairs, springs, neighbour_capacity)``
from the host arrays (:class:`siloflow.engine.state.Arrays`, first n rows live, any slot order),
the parameters (:class:`siloflow.engine.state.Params`), the springs as a list of pairs ((M, 2)
ids i < j and (M, 3) ξ as i sees it, m) and the neighbour slots per particle for the neighbours
of higher id; it builds its list at once. From then on it owns the state: the engine reads it
back only through :meth:`Backend.read`, :meth:`Backend.springs` and :meth:`Backend.contacts`.

:class:`Backend` lists every member the engine uses; ``tests/test_backend_protocol.py`` checks
that both backends have them, with compatible signatures.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .state import Params

# Status codes of Backend.advance.
DONE = 0
OUTLET = 1              # step completed, some particles are below the outlet
NEIGHBOUR_OVERFLOW = 2  # (CPU kernels only) stopped after the drift: grow the list, rebuild, finish the step
NUMERICAL_FAULT = 3     # stopped after the drift: a position or velocity is not finite, or far outside


@runtime_checkable
class Backend(Protocol):
    """The state of the particles on one device and the calls that step, edit and read it."""

    n: int               # live particles
    start_attempts: int  # list builds the construction took (the rows grow between attempts)
    uses_threads: bool   # whether the CPU thread count given to advance and compute_forces matters

    @property
    def neighbour_capacity(self) -> int:
        """Slots per neighbour row, as this backend's list counts them (the GPU's rows list every
        neighbour, the CPU's only those of higher id)."""

    @property
    def half_list_capacity(self) -> int:
        """Slots per row counted as the CPU's half list does (neighbours of higher id): what a
        state records, so that a run continued on either device starts from the same rows."""

    @property
    def memory_bytes(self) -> int:
        """Bytes of the state's arrays (on the GPU: its device arrays)."""

    def advance(self, n_steps: int, threads: int) -> tuple[int, int, int]:
        """Up to ``n_steps`` steps: (status, steps completed, rebuild attempts). On return the
        velocities are on-step and the forces belong to the positions (unless NUMERICAL_FAULT)."""

    def rebuild(self, by_id: bool = False) -> int:
        """Sort by cell and rebuild the list (``by_id``: from the id order, as a new backend made
        from the same state would), growing the rows until they fit. Returns the attempts."""

    def compute_forces(self, update_history: bool, threads: int) -> None:
        """Forces and torques at the current positions (springs advanced by Δt if ``update_history``)."""

    def remove(self, ids: np.ndarray) -> int:
        """Take out these (live, distinct, sorted) ids and their springs; returns rebuild attempts."""

    def relocate(self, ids: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> int:
        """Move these ids (springs erased, ω = 0, force = gravity); returns rebuild attempts."""

    def set_species(self, ids: np.ndarray, species: np.ndarray) -> None:
        """New species for these ids (the caller rebuilds and evaluates the forces)."""

    def set_params(self, params: Params) -> None:
        """New parameters (the walls changed: the orifice opened or closed)."""

    def below_outlet(self) -> np.ndarray:
        """Sorted ids of the particles whose centre is below the outlet."""

    def read(self, name: str) -> np.ndarray:
        """Particle array ``name`` (a field of Arrays: "pos", "ids", "wall_xi", …), first n rows,
        in the backend's slot order (the same order for every name)."""

    def springs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every stored spring once: (M, 2) ids (i < j, sorted) and (M, 3) ξ as i sees it."""

    def contacts(self, back: float) -> tuple[np.ndarray, ...]:
        """The contact tables of :class:`siloflow.engine.Contacts` (unsorted), the forces evaluated
        with the velocities v − back Δt F/m that produced them."""
