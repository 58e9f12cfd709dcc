"""The engine's state: particle arrays, contact history, neighbour list and scratch space.

Arrays are grouped in named tuples so that compiled kernels take one argument per group.
Particle arrays are stored in *sorted* order (re-sorted by cell at every neighbour-list build);
``ids`` gives each slot's permanent particle id and ``slot_of`` the way back. Each slot's contact
history row moves with the particle and has one slot per neighbour slot: slot q holds the spring
with neighbour q (aligned at every build), so the force kernel reads and writes it without a
search. Partners are named by id, so a re-sort never rewrites them.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from ..geometry.silo import N_WALLS

MAX_CHUNKS = 16  # chunks of each colour in the force loop (siloflow.engine.cpu.balance_chunks)


class Arrays(NamedTuple):
    # particles (sorted slots, capacity rows; the first n are live)
    pos: np.ndarray          # (cap, 3) m
    vel: np.ndarray          # (cap, 3) m/s
    omega: np.ndarray        # (cap, 3) rad/s
    quat: np.ndarray         # (cap, 4) unit quaternion, scalar first
    force: np.ndarray        # (cap, 3) N, total force incl. gravity at the last evaluation
    torque: np.ndarray       # (cap, 3) N m
    pos_ref: np.ndarray      # (cap, 3) m, positions at the last neighbour-list build
    species: np.ndarray      # (cap,) int32
    ids: np.ndarray          # (cap,) int32 permanent id
    cell_of: np.ndarray      # (cap,) int32
    order: np.ndarray        # (cap,) int32 permutation scratch
    scratch_f: np.ndarray    # (cap, 4) float64 permutation scratch
    scratch_i: np.ndarray    # (cap,) int32 permutation scratch
    slot_of: np.ndarray      # (n_ids,) int32 slot of each id, -1 once removed
    # contact history per slot, in the row of the pair's lower id, slot q = neighbour q
    hist_partner: np.ndarray  # (cap, nbr_cap) int32 partner id (higher than the row's id), -1: none
    hist_xi: np.ndarray       # (cap, nbr_cap, 3) tangential spring ξ as the lower id sees it (m), 0: none
    hist_count: np.ndarray    # (cap,) int32 slots in use (= nbr_count once aligned)
    wall_xi: np.ndarray       # (cap, walls in use, 3) tangential spring with each wall (m)
    wall_near: np.ndarray     # (cap,) uint8: bit w set when wall w may be touched before the next build
    # neighbour list (half: each pair once, in the row of the lower id), sorted slots
    nbr: np.ndarray          # (cap, nbr_cap) int32
    nbr_count: np.ndarray    # (cap,) int32
    # cell list
    cell_start: np.ndarray   # (max_cells + 1,) int32
    cell_fill: np.ndarray    # (max_cells,) int32
    layers: np.ndarray       # (3,) int64: cells per z layer, number of z layers, chunks per colour (last build)
    chunk_start: np.ndarray  # (2 MAX_CHUNKS + 1,) int32: first slot of each chunk of the force loop, then the end
    # per-thread row buffers for aligning the history
    thread_partner: np.ndarray  # (threads, nbr_cap + padding) int32
    thread_xi: np.ndarray       # (threads, nbr_cap + padding, 3)


class Params(NamedTuple):
    """Everything constant between events: species and contact tables, walls, Δt, skin (the host's
    description, which each backend lays out for its device)."""
    radius: np.ndarray       # (S,) m
    mass: np.ndarray         # (S,) kg
    inv_mass: np.ndarray     # (S,) 1/kg
    inv_inertia: np.ndarray  # (S,) 1/(kg m^2)
    model: int               # contact model id (siloflow.physics.contact)
    pair_law: np.ndarray     # (S, S, LAW_COLUMNS): the law rows (siloflow.physics.contact.law_at)
    wall_law: np.ndarray     # (N_WALLS, S, LAW_COLUMNS): the same per wall and species
    walls: np.ndarray        # (WALL_PARAMETERS,): the walls (siloflow.geometry.silo.Silo.parameters)
    wall_ids: tuple          # (0, 1, …, Silo.walls_in_use − 1): the ids that can be touched. A tuple, so
                             # that its length is part of the kernels' types: each count compiles
                             # its own version, with the wall loop unrolled
    gx: float
    gy: float
    gz: float
    dt: float
    skin: float
    cell_size: float         # ≥ 2 r_max + skin
    clamp_normal: bool
    outlet_z: float
    domain_radius: float     # a centre farther from the axis has gone through the cylinder (inf: no check)


def allocate(capacity: int, n_ids: int, nbr_cap: int, n_walls: int = N_WALLS) -> Arrays:
    """Allocate every array of the state (nothing is allocated later, except on growth); a spring
    slot for each of the walls 0 … n_walls − 1 (Silo.walls_in_use)."""
    threads = numba.config.NUMBA_NUM_THREADS
    f = np.float64
    i32 = np.int32
    max_cells = 2 * capacity + 64
    return Arrays(
        pos=np.zeros((capacity, 3), f), vel=np.zeros((capacity, 3), f), omega=np.zeros((capacity, 3), f),
        quat=np.zeros((capacity, 4), f), force=np.zeros((capacity, 3), f), torque=np.zeros((capacity, 3), f),
        pos_ref=np.zeros((capacity, 3), f), species=np.zeros(capacity, i32), ids=np.zeros(capacity, i32),
        cell_of=np.zeros(capacity, i32), order=np.zeros(capacity, i32), scratch_f=np.zeros((capacity, 4), f),
        scratch_i=np.zeros(capacity, i32),
        slot_of=np.full(n_ids, -1, i32),
        hist_partner=np.full((capacity, nbr_cap), -1, i32), hist_xi=np.zeros((capacity, nbr_cap, 3), f),
        hist_count=np.zeros(capacity, i32), wall_xi=np.zeros((capacity, n_walls, 3), f),
        wall_near=np.zeros(capacity, np.uint8),
        nbr=np.zeros((capacity, nbr_cap), i32), nbr_count=np.zeros(capacity, i32),
        cell_start=np.zeros(max_cells + 1, i32), cell_fill=np.zeros(max_cells, i32), layers=np.zeros(3, np.int64),
        chunk_start=np.zeros(2 * MAX_CHUNKS + 1, i32),
        **thread_buffers(threads, nbr_cap),
    )


def thread_buffers(threads: int, nbr_cap: int) -> dict:
    """One row per thread for realigning a history row. Rows are padded by 128 bytes so that two
    threads never write the same cache line (false sharing cost a factor of two)."""
    return dict(thread_partner=np.zeros((threads, nbr_cap + 32), np.int32),
                thread_xi=np.zeros((threads, nbr_cap + 6, 3)))


def grow_neighbours(arrays: Arrays, nbr_cap: int) -> Arrays:
    """A copy of ``arrays`` with ``nbr_cap`` neighbour and history slots per particle (history
    entries kept; the list must be rebuilt, which realigns them)."""
    capacity, old = arrays.hist_partner.shape
    partner = np.full((capacity, nbr_cap), -1, np.int32)
    xi = np.zeros((capacity, nbr_cap, 3))
    partner[:, :old] = arrays.hist_partner
    xi[:, :old] = arrays.hist_xi
    return arrays._replace(nbr=np.zeros((capacity, nbr_cap), np.int32), hist_partner=partner, hist_xi=xi,
                           **thread_buffers(arrays.thread_partner.shape[0], nbr_cap))


def packed_slots(rows: np.ndarray, n_rows: int):
    """Entries (springs) packed into their rows from slot 0, in their given order within a row:
    (the order that sorts the entries by row, their rows in that order, their slots, the count of
    each row)."""
    order = np.argsort(rows, kind="stable")
    rows = rows[order]
    counts = np.bincount(rows, minlength=n_rows)
    slots = np.arange(rows.size) - np.repeat(np.cumsum(counts) - counts, counts)
    return order, rows, slots, counts


def memory_bytes(arrays: Arrays) -> int:
    return sum(a.nbytes for a in arrays)


def estimate_bytes(n: int, nbr_cap: int = 16) -> int:
    """Bytes the arrays of ``n`` particles take at first (those of a 1,000-particle state, scaled)."""
    sample = 1000
    return int(memory_bytes(allocate(capacity=sample, n_ids=sample, nbr_cap=nbr_cap)) * (n / sample))
