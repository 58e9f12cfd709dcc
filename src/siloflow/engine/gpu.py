"""GPU backend: the time step as numba-cuda kernels, one thread per particle.

The per-contact physics is :mod:`siloflow.physics.contact` and the wall geometry
:mod:`siloflow.geometry.silo`, the very functions the CPU backend compiles, here compiled as CUDA
device functions; only the loops differ from :mod:`siloflow.engine.cpu`.

What differs from the CPU backend, and why
- **Full neighbour list.** Each pair is listed in both rows and evaluated by both threads, each
  summing only its own force: no atomics, and every sum has a fixed order, so a run is
  deterministic. Each side keeps its own copy of the tangential spring; the two copies are exact
  negatives of each other (the contact law is odd in n, v_rel and ξ, and IEEE rounding is
  symmetric under negation), so they agree with the CPU's single spring to rounding.
- **Layout.** Arrays are stored component-major, (3, cap) for vectors and (slots, cap) for the
  neighbour and history rows, so that the threads of a warp read consecutive addresses.
- **Rebuild on the device.** Bounding box (block reductions), cell of each particle, cell counts,
  exclusive prefix sum, scatter, then each cell's particles ordered by id, so the sorted order
  depends on the positions and ids only. Particle arrays and history rows are gathered into
  spare arrays, the list is built, and each history row is realigned by partner id.
- **No host round trip per step.** The host launches a batch of steps (two kernels each) and
  then reads a few device flags. The kick-drift kernel raises NEED (a particle moved more than
  skin/2 since the last build) and BELOW (a particle fell below the outlet) with the step's
  number; every kernel of a later step returns at once, so the batch stops there. The host then
  rebuilds the list (and finishes the step) or hands the particles to the caller, and goes on.

Step t (velocity Verlet, the same scheme and half-kick arithmetic as the CPU backend):
kick-drift(t) → forces(t), with the rebuild between the two when NEED names step t. The closing
half kick of a batch is its own kernel (a thread must not change its velocity while its
neighbours read it); when a particle crossed the outlet at step t, the kick-drift of step t+1
applies only that closing half kick.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import cuda

from ..geometry.silo import compile_walls
from ..physics.contact import compile_contact
from ..physics.rotation import advance_quaternion as _advance_quaternion
from .backend import DONE, NUMERICAL_FAULT, OUTLET
from .state import packed_slots

_device = cuda.jit(device=True)
advance_quaternion = _device(_advance_quaternion)
pair_contact, wall_contact = compile_contact(_device)
wall_geometry = compile_walls(_device)

SIMULATED = bool(numba.config.ENABLE_CUDASIM)
THREADS = 32 if SIMULATED else 128       # threads per block
SCAN_THREADS = 32 if SIMULATED else 1024  # the single block of the prefix sum
_kernel = cuda.jit(cache=not SIMULATED)

# Device flags (int64). Steps are numbered by the host; "never" is a step that never comes.
# BELOW, NEED: the first step of the batch with a particle below the outlet / beyond skin/2;
# OVERFLOW, MOST: a neighbour row did not fit, and the largest count; COUNT: a counter;
# FAULT: the first step with a position or velocity not finite, or a centre beyond DOMAIN_R;
# WALL_COUNT: a second counter.
BELOW, NEED, OVERFLOW, MOST, COUNT, FAULT, WALL_COUNT = range(7)
N_FLAGS = 8
NEVER = 2**62
# Rows of the per-species table and entries of the scalar table (the law and wall tables are in
# the layouts of siloflow.physics.contact and siloflow.geometry.silo).
RADIUS, MASS, INV_MASS, INV_INERTIA = range(4)
DT, GX, GY, GZ, SKIN, CELL, OUTLET_Z, CLAMP, DOMAIN_R, MODEL = range(10)
N_SCALARS = 10
# Grid (int64): cells along x, y, z and their number (the origin is the bounding box's low corner).
NX, NY, NZ, N_CELLS = range(4)


def available() -> tuple[bool, str]:
    """(True, "") when a CUDA GPU (or numba's simulator) can run the kernels, else (False, why)."""
    try:
        if cuda.is_available():
            return True, ""
    except Exception as error:  # a broken driver installation
        return False, f"CUDA is not usable: {error}"
    return False, "no CUDA GPU is visible (numba.cuda.is_available() is False)"


# --------------------------------------------------------------------------- device helpers
@_device
def _stopped(flags, t):
    """Step t comes after the step that stopped the batch (a particle below the outlet, or a
    rebuild due), or is the step whose drift went bad (nothing more runs on that state)."""
    return t > flags[BELOW] or t > flags[NEED] or t >= flags[FAULT]


@_device
def _add_contact(fx, fy, fz, tx, ty, tz, ax, ay, az, f):
    """The running sums of force and torque plus one contact's F (f[0:3]) and a × F_t (f[3:6])."""
    return (fx + f[0], fy + f[1], fz + f[2], tx + (ay * f[5] - az * f[4]), ty + (az * f[3] - ax * f[5]),
            tz + (ax * f[4] - ay * f[3]))


# --------------------------------------------------------------------------- the step
@_device
def _kick(i, vel, omega, force, torque, species, props, scalars):
    """v += ½Δt F/m, ω += ½Δt T/I for particle i."""
    s = species[i]
    a = 0.5 * scalars[DT] * props[INV_MASS, s]
    b = 0.5 * scalars[DT] * props[INV_INERTIA, s]
    for d in range(3):
        vel[d, i] += a * force[d, i]
        omega[d, i] += b * torque[d, i]


@_kernel
def _kick_drift(pos, vel, omega, quat, force, torque, pos_ref, species, props, scalars, n, half_kicks, t, flags):
    """``half_kicks`` × (v += ½Δt F/m, ω += ½Δt T/I), then x += Δt v and q ← exp(½Δt ω) q; raises
    NEED when the particle moved more than skin/2 since the last build and BELOW when it fell
    below the outlet. Right after a completed step that raised BELOW: only its closing half kick."""
    i = cuda.grid(1)
    if i >= n:
        return
    if t == flags[BELOW] + 1 and flags[BELOW] < flags[NEED]:
        _kick(i, vel, omega, force, torque, species, props, scalars)
        return
    if _stopped(flags, t):
        return
    for _ in range(half_kicks):
        _kick(i, vel, omega, force, torque, species, props, scalars)
    dt = scalars[DT]
    for d in range(3):
        pos[d, i] += dt * vel[d, i]
    q = advance_quaternion(quat[0, i], quat[1, i], quat[2, i], quat[3, i], omega[0, i], omega[1, i], omega[2, i], dt)
    for d in range(4):
        quat[d, i] = q[d]
    dx = pos[0, i] - pos_ref[0, i]
    dy = pos[1, i] - pos_ref[1, i]
    dz = pos[2, i] - pos_ref[2, i]
    half_skin = 0.5 * scalars[SKIN]
    if dx * dx + dy * dy + dz * dz > half_skin * half_skin:
        cuda.atomic.min(flags, NEED, t)
    if pos[2, i] < scalars[OUTLET_Z]:
        cuda.atomic.min(flags, BELOW, t)
    # as on the CPU: before a cell grid is built from these positions (a NaN would hang it)
    size = abs(pos[0, i]) + abs(pos[1, i]) + abs(pos[2, i]) + abs(vel[0, i]) + abs(vel[1, i]) + abs(vel[2, i])
    domain = scalars[DOMAIN_R]
    if not (size < math.inf and pos[0, i] * pos[0, i] + pos[1, i] * pos[1, i] <= domain * domain):
        cuda.atomic.min(flags, FAULT, t)


@_kernel
def _forces(pos, vel, omega, species, ids, force, torque, nbr, nbr_count, hist_partner, hist_xi, wall_xi, props,
            pair_law, wall_law, walls, scalars, n, update_history, t, flags):
    """Force and torque on particle i from all its neighbours and walls, plus gravity; with
    ``update_history`` its springs advance by Δt in place (slot q = neighbour q)."""
    i = cuda.grid(1)
    if i >= n or _stopped(flags, t) or flags[NEED] == t:  # the host rebuilds first, then calls again
        return
    clamp = scalars[CLAMP] != 0.0
    model = int(scalars[MODEL])
    spring_dt = scalars[DT] if update_history else 0.0
    si = species[i]
    ri = props[RADIUS, si]
    x0 = pos[0, i]
    x1 = pos[1, i]
    x2 = pos[2, i]
    vi0 = vel[0, i]
    vi1 = vel[1, i]
    vi2 = vel[2, i]
    wi0 = omega[0, i]
    wi1 = omega[1, i]
    wi2 = omega[2, i]
    fx = 0.0
    fy = 0.0
    fz = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for q in range(nbr_count[i]):
        j = nbr[q, i]
        sj = species[j]
        rj = props[RADIUS, sj]
        rs = ri + rj
        dx = x0 - pos[0, j]
        dy = x1 - pos[1, j]
        dz = x2 - pos[2, j]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= rs * rs:
            if update_history:  # an open contact loses its spring
                hist_partner[q, i] = -1
                hist_xi[q, 0, i] = 0.0
                hist_xi[q, 1, i] = 0.0
                hist_xi[q, 2, i] = 0.0
            continue
        _, _, _, _, ax, ay, az, f = pair_contact(model, pair_law[si, sj], dx, dy, dz, d2, ri, rj, vi0, vi1, vi2,
                                                 wi0, wi1, wi2, vel[0, j], vel[1, j], vel[2, j], omega[0, j],
                                                 omega[1, j], omega[2, j], hist_xi[q, 0, i], hist_xi[q, 1, i],
                                                 hist_xi[q, 2, i], spring_dt, clamp)
        fx, fy, fz, tx, ty, tz = _add_contact(fx, fy, fz, tx, ty, tz, ax, ay, az, f)
        if update_history:
            hist_partner[q, i] = ids[j]
            hist_xi[q, 0, i] = f[6]
            hist_xi[q, 1, i] = f[7]
            hist_xi[q, 2, i] = f[8]
    for wall in range(wall_xi.shape[0]):
        overlap, nx, ny, nz = wall_geometry(wall, x0, x1, x2, ri, walls)
        if overlap > 0.0:
            ax, ay, az, f = wall_contact(model, wall_law[wall, si], overlap, nx, ny, nz, ri, vi0, vi1, vi2, wi0, wi1,
                                         wi2, wall_xi[wall, 0, i], wall_xi[wall, 1, i], wall_xi[wall, 2, i],
                                         spring_dt, clamp)
            fx, fy, fz, tx, ty, tz = _add_contact(fx, fy, fz, tx, ty, tz, ax, ay, az, f)
            if update_history:
                wall_xi[wall, 0, i] = f[6]
                wall_xi[wall, 1, i] = f[7]
                wall_xi[wall, 2, i] = f[8]
        elif update_history:
            wall_xi[wall, 0, i] = 0.0
            wall_xi[wall, 1, i] = 0.0
            wall_xi[wall, 2, i] = 0.0
    m = props[MASS, si]
    force[0, i] = m * scalars[GX] + fx
    force[1, i] = m * scalars[GY] + fy
    force[2, i] = m * scalars[GZ] + fz
    torque[0, i] = tx
    torque[1, i] = ty
    torque[2, i] = tz


@_kernel
def _close(vel, omega, force, torque, species, props, scalars, n, t, final, flags):
    """The closing half kick of step t, the last of a batch, if that step completed and either a
    particle crossed the outlet in it or it is the last step asked for (``final``). t < 0: always
    (a step the host finished)."""
    i = cuda.grid(1)
    if i >= n:
        return
    if t >= 0 and not (t < flags[NEED] and t < flags[FAULT] and (flags[BELOW] == t or
                                                               (final and flags[BELOW] == NEVER))):
        return
    _kick(i, vel, omega, force, torque, species, props, scalars)


@_kernel
def _reset(flags):
    """Start a batch, a rebuild or a count: nothing stopped, nothing overflowed, counters zero."""
    if cuda.grid(1) == 0:
        flags[BELOW] = NEVER
        flags[NEED] = NEVER
        flags[OVERFLOW] = 0
        flags[MOST] = 0
        flags[COUNT] = 0
        flags[FAULT] = NEVER
        flags[WALL_COUNT] = 0


# --------------------------------------------------------------------------- the rebuild
@_kernel
def _clear_cells(cell_count, cell_fill, bounds):
    """Zero the cell counters (grid-stride: launched with one thread per particle)."""
    k = cuda.grid(1)
    for c in range(k, cell_count.shape[0], cuda.gridsize(1)):
        cell_count[c] = 0
        cell_fill[c] = 0
    if k == 0:
        for d in range(3):
            bounds[d] = math.inf
            bounds[3 + d] = -math.inf


@_kernel
def _bounds(pos, n, bounds):
    """Bounding box of the first n centres: a tree reduction per block, one atomic per block."""
    lo = cuda.shared.array((3, THREADS), numba.float64)
    hi = cuda.shared.array((3, THREADS), numba.float64)
    i = cuda.grid(1)
    k = cuda.threadIdx.x
    for d in range(3):
        lo[d, k] = pos[d, i] if i < n else math.inf
        hi[d, k] = pos[d, i] if i < n else -math.inf
    cuda.syncthreads()
    width = THREADS // 2
    while width > 0:
        if k < width:
            for d in range(3):
                lo[d, k] = min(lo[d, k], lo[d, k + width])
                hi[d, k] = max(hi[d, k], hi[d, k + width])
        cuda.syncthreads()
        width //= 2
    if k == 0:
        for d in range(3):
            cuda.atomic.min(bounds, d, lo[d, 0])
            cuda.atomic.max(bounds, 3 + d, hi[d, 0])


@_device
def _grid(bounds, cell_size, max_cells):
    """Cells of edge ≥ cell_size over the box (coarser when a far outlier would need too many)."""
    h = cell_size
    dx = bounds[3] - bounds[0]
    dy = bounds[4] - bounds[1]
    dz = bounds[5] - bounds[2]
    # the cell counts as floats: no extent, however large, overflows an integer
    while (math.floor(dx / h) + 1.0) * (math.floor(dy / h) + 1.0) * (math.floor(dz / h) + 1.0) > max_cells:
        h *= 1.25
    return int(dx / h) + 1, int(dy / h) + 1, int(dz / h) + 1, h


@_kernel
def _assign_cells(pos, ids, cell_of, cell_count, removed, bounds, grid, scalars, n, max_cells):
    """Cell of each particle (x fastest); a particle being removed goes to one extra cell after
    the last, so that the sort puts it at the end."""
    i = cuda.grid(1)
    if i >= n:
        return
    nx, ny, nz, h = _grid(bounds, scalars[CELL], max_cells)  # the same in every thread
    if i == 0:
        grid[NX] = nx
        grid[NY] = ny
        grid[NZ] = nz
        grid[N_CELLS] = nx * ny * nz
    if removed[ids[i]] != 0:
        c = nx * ny * nz
    else:
        inv_h = 1.0 / h
        cx = min(int((pos[0, i] - bounds[0]) * inv_h), nx - 1)
        cy = min(int((pos[1, i] - bounds[1]) * inv_h), ny - 1)
        cz = min(int((pos[2, i] - bounds[2]) * inv_h), nz - 1)
        c = (cz * ny + cy) * nx + cx
    cell_of[i] = c
    cuda.atomic.add(cell_count, c, 1)


@_kernel
def _scan(cell_count, cell_start, grid):
    """cell_start = exclusive prefix sum of cell_count over the cells and the extra cell (one
    block: each thread sums a run of cells, the run totals are scanned, each run is written)."""
    items = grid[N_CELLS] + 1
    k = cuda.threadIdx.x
    run = (items + SCAN_THREADS - 1) // SCAN_THREADS
    first = min(k * run, items)
    last = min(first + run, items)
    total = 0
    for c in range(first, last):
        total += cell_count[c]
    sums = cuda.shared.array(SCAN_THREADS, numba.int64)
    sums[k] = total
    cuda.syncthreads()
    if k == 0:
        acc = 0
        for m in range(SCAN_THREADS):
            v = sums[m]
            sums[m] = acc
            acc += v
        cell_start[items] = acc
    cuda.syncthreads()
    acc = sums[k]
    for c in range(first, last):
        cell_start[c] = acc
        acc += cell_count[c]


@_kernel
def _scatter(cell_of, cell_start, cell_fill, order, n):
    i = cuda.grid(1)
    if i >= n:
        return
    c = cell_of[i]
    order[cell_start[c] + cuda.atomic.add(cell_fill, c, 1)] = i


@_kernel
def _sort_cells(order, ids, cell_start, grid):
    """Within each cell, slots in ascending id (the scatter's order depends on thread timing).
    Grid-stride over the cells and the extra cell."""
    for c in range(cuda.grid(1), grid[N_CELLS] + 1, cuda.gridsize(1)):
        first = cell_start[c]
        for k in range(first + 1, cell_start[c + 1]):
            slot = order[k]
            key = ids[slot]
            m = k - 1
            while m >= first and ids[order[m]] > key:
                order[m + 1] = order[m]
                m -= 1
            order[m + 1] = slot


@_kernel
def _gather(order, pos, vel, omega, force, torque, quat, species, ids, cell_of, hist_count, wall_xi, hist_partner,
            hist_xi, spare_vec, spare_quat, spare_int, spare_wall, spare_partner, spare_xi, n):
    """Slot k of the spares ← slot order[k]: particles, wall springs and history rows."""
    k = cuda.grid(1)
    if k >= n:
        return
    src = order[k]
    for d in range(3):
        spare_vec[0, d, k] = pos[d, src]
        spare_vec[1, d, k] = vel[d, src]
        spare_vec[2, d, k] = omega[d, src]
        spare_vec[3, d, k] = force[d, src]
        spare_vec[4, d, k] = torque[d, src]
        for wall in range(wall_xi.shape[0]):
            spare_wall[wall, d, k] = wall_xi[wall, d, src]
    for d in range(4):
        spare_quat[d, k] = quat[d, src]
    spare_int[0, k] = species[src]
    spare_int[1, k] = ids[src]
    spare_int[2, k] = cell_of[src]
    count = hist_count[src]
    spare_int[3, k] = count
    for h in range(count):
        spare_partner[h, k] = hist_partner[h, src]
        for d in range(3):
            spare_xi[h, d, k] = hist_xi[h, d, src]


@_kernel
def _put_back(spare_vec, spare_quat, spare_int, spare_wall, pos, vel, omega, force, torque, quat, species, ids,
              cell_of, wall_xi, slot_of, n, n_live):
    """The gathered particles back in place; slots from n_live on are being removed."""
    k = cuda.grid(1)
    if k >= n:
        return
    for d in range(3):
        pos[d, k] = spare_vec[0, d, k]
        vel[d, k] = spare_vec[1, d, k]
        omega[d, k] = spare_vec[2, d, k]
        force[d, k] = spare_vec[3, d, k]
        torque[d, k] = spare_vec[4, d, k]
        for wall in range(wall_xi.shape[0]):
            wall_xi[wall, d, k] = spare_wall[wall, d, k]
    for d in range(4):
        quat[d, k] = spare_quat[d, k]
    species[k] = spare_int[0, k]
    ids[k] = spare_int[1, k]
    cell_of[k] = spare_int[2, k]
    slot_of[spare_int[1, k]] = k if k < n_live else -1


@_kernel
def _neighbours(pos, species, cell_of, cell_start, grid, nbr, nbr_count, pos_ref, props, scalars, n, flags):
    """Full list: every j ≠ i with |x_i − x_j| < r_i + r_j + skin, in cell order. A row that does
    not fit raises OVERFLOW (and MOST: the largest count)."""
    i = cuda.grid(1)
    if i >= n:
        return
    nx = grid[NX]
    ny = grid[NY]
    nz = grid[NZ]
    cap = nbr.shape[0]
    c = cell_of[i]
    cx = c % nx
    cy = (c // nx) % ny
    cz = c // (nx * ny)
    ri = props[RADIUS, species[i]] + scalars[SKIN]
    x0 = pos[0, i]
    x1 = pos[1, i]
    x2 = pos[2, i]
    count = 0
    for gz in range(max(cz - 1, 0), min(cz + 2, nz)):
        for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
            row = (gz * ny + gy) * nx
            for j in range(cell_start[row + max(cx - 1, 0)], cell_start[row + min(cx + 1, nx - 1) + 1]):
                if j == i:
                    continue
                cut = ri + props[RADIUS, species[j]]
                d0 = x0 - pos[0, j]
                d1 = x1 - pos[1, j]
                d2 = x2 - pos[2, j]
                if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                    if count < cap:
                        nbr[count, i] = j
                    count += 1
    nbr_count[i] = min(count, cap)
    if count > cap:
        cuda.atomic.max(flags, MOST, count)
        flags[OVERFLOW] = 1
    pos_ref[0, i] = x0
    pos_ref[1, i] = x1
    pos_ref[2, i] = x2


@_kernel
def _align(ids, nbr, nbr_count, hist_partner, hist_xi, hist_count, spare_int, spare_partner, spare_xi, n, flags):
    """History row k from its gathered old row: slot q gets the spring with neighbour q, found by
    partner id (none: partner −1, ξ = 0). After an overflow the old row is kept as it was (the
    list is rebuilt once it has grown)."""
    k = cuda.grid(1)
    if k >= n:
        return
    old = spare_int[3, k]
    if flags[OVERFLOW] != 0:
        for h in range(old):
            hist_partner[h, k] = spare_partner[h, k]
            for d in range(3):
                hist_xi[h, d, k] = spare_xi[h, d, k]
        hist_count[k] = old
        return
    for q in range(nbr_count[k]):
        partner = ids[nbr[q, k]]
        hist_partner[q, k] = -1
        for d in range(3):
            hist_xi[q, d, k] = 0.0
        for h in range(old):
            if spare_partner[h, k] == partner:
                hist_partner[q, k] = partner
                for d in range(3):
                    hist_xi[q, d, k] = spare_xi[h, d, k]
                break
    hist_count[k] = nbr_count[k]


# --------------------------------------------------------------------------- editing and reading
@_kernel
def _mark(ids_list, flag_of_id, value, m):
    k = cuda.grid(1)
    if k < m:
        flag_of_id[ids_list[k]] = value


@_kernel
def _forget(ids, hist_partner, hist_xi, hist_count, wall_xi, forget, n):
    """Erase the springs of flagged ids: their own and their partners' copies."""
    i = cuda.grid(1)
    if i >= n:
        return
    own = forget[ids[i]] != 0
    if own:
        for wall in range(wall_xi.shape[0]):
            for d in range(3):
                wall_xi[wall, d, i] = 0.0
    for h in range(hist_count[i]):
        partner = hist_partner[h, i]
        if own or (partner >= 0 and forget[partner] != 0):
            hist_partner[h, i] = -1
            for d in range(3):
                hist_xi[h, d, i] = 0.0


@_kernel
def _place(ids_list, new_pos, new_vel, slot_of, pos, vel, omega, force, torque, species, props, scalars, m):
    """Move particles (at the given velocities, not spinning, force = gravity until the next step)."""
    k = cuda.grid(1)
    if k >= m:
        return
    i = slot_of[ids_list[k]]
    mass = props[MASS, species[i]]
    for d in range(3):
        pos[d, i] = new_pos[d, k]
        vel[d, i] = new_vel[d, k]
        omega[d, i] = 0.0
        torque[d, i] = 0.0
    force[0, i] = mass * scalars[GX]
    force[1, i] = mass * scalars[GY]
    force[2, i] = mass * scalars[GZ]


@_kernel
def _set_species(ids_list, new_species, slot_of, species, m):
    k = cuda.grid(1)
    if k < m:
        species[slot_of[ids_list[k]]] = new_species[k]


@_kernel
def _collect_below(pos, ids, n, outlet_z, out, flags):
    i = cuda.grid(1)
    if i < n and pos[2, i] < outlet_z:
        out[cuda.atomic.add(flags, COUNT, 1)] = ids[i]


@_kernel
def _collect_springs(ids, hist_partner, hist_xi, hist_count, n, out_pairs, out_xi, flags):
    """Each spring once, from the row of the lower id: (id_i, id_j) and ξ as i sees it. With an
    empty output only counts them."""
    i = cuda.grid(1)
    if i >= n:
        return
    own = ids[i]
    for h in range(hist_count[i]):
        partner = hist_partner[h, i]
        if partner > own:
            k = cuda.atomic.add(flags, COUNT, 1)
            if k < out_pairs.shape[1]:
                out_pairs[0, k] = own
                out_pairs[1, k] = partner
                for d in range(3):
                    out_xi[d, k] = hist_xi[h, d, i]


@_device
def _half_step(i, vel, omega, force, torque, species, props, scalars, back):
    """v_{n+½} and ω_{n+½} of particle i from the on-step values: v − back Δt F/m (back = ½)."""
    s = species[i]
    a = back * scalars[DT] * props[INV_MASS, s]
    b = back * scalars[DT] * props[INV_INERTIA, s]
    return (vel[0, i] - a * force[0, i], vel[1, i] - a * force[1, i], vel[2, i] - a * force[2, i],
            omega[0, i] - b * torque[0, i], omega[1, i] - b * torque[1, i], omega[2, i] - b * torque[2, i])


@_device
def _contact_row(ids, force, point, overlap, spring, k, first, second, depth, f, s0, s1, s2, px, py, pz):
    """Row k of a contact table (when the table has one: a counting pass has none)."""
    if k >= ids.shape[0]:
        return
    ids[k, 0] = first
    ids[k, 1] = second
    overlap[k] = depth
    for d in range(3):
        force[k, d] = f[d]
    spring[k, 0] = s0
    spring[k, 1] = s1
    spring[k, 2] = s2
    point[k, 0] = px
    point[k, 1] = py
    point[k, 2] = pz


@_kernel
def _contacts(pos, vel, omega, force, torque, species, ids, nbr, nbr_count, hist_xi, wall_xi, props, pair_law,
              wall_law, walls, scalars, n, back, pair_ids, pair_force, pair_point, pair_overlap, pair_spring,
              wall_ids, wall_force, wall_point, wall_overlap, wall_spring, flags):
    """One row of each contact at the last force evaluation (springs as stored, not advanced),
    counted in COUNT and WALL_COUNT; rows past the tables' size are only counted."""
    i = cuda.grid(1)
    if i >= n:
        return
    model = int(scalars[MODEL])
    clamp = scalars[CLAMP] != 0.0
    si = species[i]
    ri = props[RADIUS, si]
    own = ids[i]
    vi = _half_step(i, vel, omega, force, torque, species, props, scalars, back)
    for q in range(nbr_count[i]):
        j = nbr[q, i]
        if ids[j] < own:  # each pair once, from the row of the lower id
            continue
        sj = species[j]
        rj = props[RADIUS, sj]
        dx = pos[0, i] - pos[0, j]
        dy = pos[1, i] - pos[1, j]
        dz = pos[2, i] - pos[2, j]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= (ri + rj) * (ri + rj):
            continue
        vj = _half_step(j, vel, omega, force, torque, species, props, scalars, back)
        overlap, _, _, _, ax, ay, az, f = pair_contact(model, pair_law[si, sj], dx, dy, dz, d2, ri, rj, vi[0], vi[1],
                                                       vi[2], vi[3], vi[4], vi[5], vj[0], vj[1], vj[2], vj[3], vj[4],
                                                       vj[5], hist_xi[q, 0, i], hist_xi[q, 1, i], hist_xi[q, 2, i],
                                                       0.0, clamp)
        _contact_row(pair_ids, pair_force, pair_point, pair_overlap, pair_spring, cuda.atomic.add(flags, COUNT, 1),
                     own, ids[j], overlap, f, hist_xi[q, 0, i], hist_xi[q, 1, i], hist_xi[q, 2, i],
                     pos[0, i] + ax, pos[1, i] + ay, pos[2, i] + az)
    for wall in range(wall_xi.shape[0]):
        overlap, nx, ny, nz = wall_geometry(wall, pos[0, i], pos[1, i], pos[2, i], ri, walls)
        if overlap <= 0.0:
            continue
        ax, ay, az, f = wall_contact(model, wall_law[wall, si], overlap, nx, ny, nz, ri, vi[0], vi[1], vi[2], vi[3],
                                     vi[4], vi[5], wall_xi[wall, 0, i], wall_xi[wall, 1, i], wall_xi[wall, 2, i],
                                     0.0, clamp)
        _contact_row(wall_ids, wall_force, wall_point, wall_overlap, wall_spring,
                     cuda.atomic.add(flags, WALL_COUNT, 1), own, wall, overlap, f, wall_xi[wall, 0, i],
                     wall_xi[wall, 1, i], wall_xi[wall, 2, i], pos[0, i] + ax, pos[1, i] + ay, pos[2, i] + az)


# --------------------------------------------------------------------------- the host side
def _blocks(n: int, threads: int = THREADS) -> int:
    return max(1, (int(n) + threads - 1) // threads)


class GpuBackend:
    """The engine's state on the GPU and the host calls that drive it (see
    :class:`siloflow.engine.backend.Backend`).

    Made from the host state (particle arrays in any slot order, first n rows) and the springs as
    a list of pairs; the list is built on the device at once. Slot order, neighbour rows and the
    history live on the device only; :meth:`read`, :meth:`springs` and :meth:`contacts` bring
    back what a reader needs (an array read twice without a change in between is fetched once).
    """

    uses_threads = False  # one GPU thread per particle: the CPU thread count plays no part
    n: int                # live particles
    start_attempts: int   # list builds the construction took

    def __init__(self, host, n: int, params, pairs: np.ndarray, springs: np.ndarray, neighbour_capacity: int):
        neighbour_capacity = 2 * int(neighbour_capacity)  # a full list: both directions of each pair
        self._fetched = {}
        cap = host.pos.shape[0]
        self.capacity = cap
        self.n = int(n)
        self.n_ids = host.slot_of.shape[0]
        self.max_cells = 2 * cap + 64
        self._t = 0
        self.flags = cuda.to_device(np.zeros(N_FLAGS, np.int64))
        self._host_flags = cuda.pinned_array(N_FLAGS, np.int64)  # read once per batch, never reallocated
        self._upload_params(params)
        rows = lambda a: cuda.to_device(np.ascontiguousarray(np.moveaxis(a, 0, -1)))  # noqa: E731  (cap, …) → (…, cap)
        self.pos, self.vel, self.omega = rows(host.pos), rows(host.vel), rows(host.omega)
        self.force, self.torque, self.quat = rows(host.force), rows(host.torque), rows(host.quat)
        self.pos_ref = cuda.to_device(np.zeros((3, cap)))
        self.species, self.ids = cuda.to_device(host.species.copy()), cuda.to_device(host.ids.copy())
        self.wall_xi = rows(host.wall_xi)
        self.slot_of = cuda.to_device(host.slot_of.copy())
        self.cell_of = cuda.device_array(cap, np.int32)
        self.order = cuda.device_array(cap, np.int32)
        self.cell_count = cuda.device_array(self.max_cells + 2, np.int32)
        self.cell_fill = cuda.device_array(self.max_cells + 2, np.int32)
        self.cell_start = cuda.device_array(self.max_cells + 3, np.int32)
        self.bounds = cuda.device_array(6, np.float64)
        self.grid = cuda.to_device(np.zeros(4, np.int64))
        self.flag_of_id = cuda.to_device(np.zeros(self.n_ids, np.int32))
        self.below = cuda.device_array(cap, np.int32)
        self.spare_vec = cuda.device_array((5, 3, cap), np.float64)
        self.spare_quat = cuda.device_array((4, cap), np.float64)
        self.spare_int = cuda.device_array((4, cap), np.int32)
        self.spare_wall = cuda.device_array(self.wall_xi.shape, np.float64)
        self.nbr_count = cuda.to_device(np.zeros(cap, np.int32))
        partner, xi, count = _packed_rows(host.slot_of, cap, pairs, springs)
        self._allocate_rows(max(int(neighbour_capacity), partner.shape[0]))
        self._load_rows(partner, xi, count)
        self.start_attempts = self.rebuild()

    # ---------------------------------------------------------------- set-up
    def _upload_params(self, params):
        self.props = cuda.to_device(np.stack([params.radius, params.mass, params.inv_mass, params.inv_inertia]))
        self.pair_law = cuda.to_device(params.pair_law)
        self.wall_law = cuda.to_device(params.wall_law)
        self.set_params(params)

    def set_params(self, params):
        """The scalar parameters (Δt, gravity, skin, model) and the walls: uploaded when the walls
        change (the species and law tables stay as they were made)."""
        scalars = np.zeros(N_SCALARS)
        scalars[[DT, GX, GY, GZ, SKIN, CELL, OUTLET_Z, CLAMP, DOMAIN_R, MODEL]] = (
            params.dt, params.gx, params.gy, params.gz, params.skin, params.cell_size, params.outlet_z,
            params.clamp_normal, params.domain_radius, params.model)
        self.scalars = cuda.to_device(scalars)
        self.walls = cuda.to_device(np.ascontiguousarray(params.walls, dtype=np.float64))
        self.outlet_z = float(params.outlet_z)

    def _allocate_rows(self, slots: int):
        cap = self.capacity
        self.nbr = cuda.device_array((slots, cap), np.int32)
        self.hist_partner = cuda.device_array((slots, cap), np.int32)
        self.hist_xi = cuda.device_array((slots, 3, cap), np.float64)
        self.hist_count = cuda.device_array(cap, np.int32)
        self.spare_partner = cuda.device_array((slots, cap), np.int32)
        self.spare_xi = cuda.device_array((slots, 3, cap), np.float64)

    def _load_rows(self, partner, xi, count):
        slots = self.neighbour_capacity
        full_partner = np.full((slots, self.capacity), -1, np.int32)
        full_xi = np.zeros((slots, 3, self.capacity))
        full_partner[: partner.shape[0]] = partner
        full_xi[: xi.shape[0]] = xi
        self.hist_partner.copy_to_device(full_partner)
        self.hist_xi.copy_to_device(full_xi)
        self.hist_count.copy_to_device(count)

    @property
    def neighbour_capacity(self) -> int:
        return self.nbr.shape[0]

    @property
    def half_list_capacity(self) -> int:
        """The capacity as the CPU's half list counts it (neighbours of higher id)."""
        return -(-self.neighbour_capacity // 2)

    @property
    def memory_bytes(self) -> int:
        return sum(a.nbytes for a in vars(self).values() if hasattr(a, "nbytes") and hasattr(a, "copy_to_host"))

    # ---------------------------------------------------------------- stepping
    def _next_step(self) -> int:
        self._t += 1
        return self._t

    def _flags(self) -> np.ndarray:
        return self.flags.copy_to_host(self._host_flags)

    def _rebuild_kernels(self, n: int, n_live: int):
        b = _blocks(n)
        _clear_cells[b, THREADS](self.cell_count, self.cell_fill, self.bounds)
        _bounds[b, THREADS](self.pos, n, self.bounds)
        _assign_cells[b, THREADS](self.pos, self.ids, self.cell_of, self.cell_count, self.flag_of_id, self.bounds,
                                  self.grid, self.scalars, n, self.max_cells)
        _scan[1, SCAN_THREADS](self.cell_count, self.cell_start, self.grid)
        _scatter[b, THREADS](self.cell_of, self.cell_start, self.cell_fill, self.order, n)
        _sort_cells[b, THREADS](self.order, self.ids, self.cell_start, self.grid)
        _gather[b, THREADS](self.order, self.pos, self.vel, self.omega, self.force, self.torque, self.quat,
                            self.species, self.ids, self.cell_of, self.hist_count, self.wall_xi, self.hist_partner,
                            self.hist_xi, self.spare_vec, self.spare_quat, self.spare_int, self.spare_wall,
                            self.spare_partner, self.spare_xi, n)
        _put_back[b, THREADS](self.spare_vec, self.spare_quat, self.spare_int, self.spare_wall, self.pos, self.vel,
                              self.omega, self.force, self.torque, self.quat, self.species, self.ids, self.cell_of,
                              self.wall_xi, self.slot_of, n, n_live)
        _neighbours[b, THREADS](self.pos, self.species, self.cell_of, self.cell_start, self.grid, self.nbr,
                                self.nbr_count, self.pos_ref, self.props, self.scalars, n_live, self.flags)
        _align[b, THREADS](self.ids, self.nbr, self.nbr_count, self.hist_partner, self.hist_xi, self.hist_count,
                           self.spare_int, self.spare_partner, self.spare_xi, n_live, self.flags)

    def _forces_kernel(self, t: int, update_history: bool):
        _forces[_blocks(self.n), THREADS](self.pos, self.vel, self.omega, self.species, self.ids, self.force,
                                          self.torque, self.nbr, self.nbr_count, self.hist_partner, self.hist_xi,
                                          self.wall_xi, self.props, self.pair_law, self.wall_law, self.walls,
                                          self.scalars, self.n, update_history, t, self.flags)

    def _close_kernel(self, t: int, final: bool):
        _close[_blocks(self.n), THREADS](self.vel, self.omega, self.force, self.torque, self.species, self.props,
                                         self.scalars, self.n, t, final, self.flags)

    def rebuild(self, by_id: bool = False, n_live: int | None = None) -> int:
        """Sort and rebuild now (growing the rows until every particle's neighbours fit); with
        ``n_live`` < n the particles flagged in ``flag_of_id`` are dropped. Returns the attempts.
        The sort (by cell, then id) depends on the positions and ids only, so ``by_id`` changes
        nothing."""
        self._fetched.clear()
        n_live = self.n if n_live is None else int(n_live)
        attempts = 0
        while True:
            _reset[1, 1](self.flags)
            self._rebuild_kernels(self.n, n_live)
            attempts += 1
            flags = self._flags()
            self.n = n_live
            if flags[OVERFLOW] == 0:
                return attempts
            self._grow(int(flags[MOST]))

    def _grow(self, most: int):
        """More neighbour and history slots (springs kept; the next rebuild realigns them)."""
        old = self.neighbour_capacity
        partner, xi, count = self.hist_partner, self.hist_xi, self.hist_count
        self._allocate_rows(int(most * 1.25) + 2)
        self.hist_partner[:old].copy_to_device(partner)
        self.hist_xi[:old].copy_to_device(xi)
        self.hist_count.copy_to_device(count)

    def compute_forces(self, update_history: bool, threads: int = 0):
        self._fetched.clear()
        _reset[1, 1](self.flags)
        self._forces_kernel(self._next_step(), update_history)

    def half_kick(self):
        self._close_kernel(-1, True)

    def advance(self, n_steps: int, threads: int = 0, batch: int = 16) -> tuple[int, int, int]:
        """Up to ``n_steps`` steps: (status, steps done, rebuild attempts). Steps are launched
        ``batch`` at a time; after each batch the host reads the flags, and a batch stopped by a
        due rebuild is resumed after it (never returns NEIGHBOUR_OVERFLOW: the rebuild grows the
        rows itself)."""
        self._fetched.clear()
        done = 0
        rebuilds = 0
        half_kicks = 1
        while done < n_steps:
            _reset[1, 1](self.flags)
            b = _blocks(self.n)
            first = self._t + 1
            count = min(batch, n_steps - done)
            for k in range(count):
                t = self._next_step()
                _kick_drift[b, THREADS](self.pos, self.vel, self.omega, self.quat, self.force, self.torque,
                                        self.pos_ref, self.species, self.props, self.scalars, self.n,
                                        half_kicks if k == 0 else 2, t, self.flags)
                self._forces_kernel(t, True)
            self._close_kernel(t, done + count == n_steps)
            flags = self._flags()
            if flags[FAULT] != NEVER:  # the state is not usable: stop before any rebuild
                return NUMERICAL_FAULT, done + int(flags[FAULT]) - first, rebuilds
            below, need = int(flags[BELOW]), int(flags[NEED])
            if need <= below and need != NEVER:  # step `need` waits for the list
                rebuilds += self.rebuild()
                self.compute_forces(True)
                done += need - first + 1
                if below == need or done == n_steps:
                    self.half_kick()
                    return (OUTLET if below == need else DONE), done, rebuilds
                half_kicks = 2
                continue
            if below != NEVER:
                return OUTLET, done + below - first + 1, rebuilds
            done += count
            half_kicks = 2
        return DONE, n_steps, rebuilds
    # ---------------------------------------------------------------- editing
    def _ids_on_device(self, ids: np.ndarray):
        return cuda.to_device(np.ascontiguousarray(ids, dtype=np.int32))

    def _flag_ids(self, ids_device, m: int, value: int):
        _mark[_blocks(m), THREADS](ids_device, self.flag_of_id, value, m)

    def _forget_flagged(self):
        _forget[_blocks(self.n), THREADS](self.ids, self.hist_partner, self.hist_xi, self.hist_count, self.wall_xi,
                                          self.flag_of_id, self.n)

    def remove(self, ids: np.ndarray) -> int:
        """Take out the particles with these (live, distinct) ids; returns the rebuild attempts."""
        m = len(ids)
        ids_device = self._ids_on_device(ids)
        self._flag_ids(ids_device, m, 1)
        self._forget_flagged()
        attempts = self.rebuild(n_live=self.n - m)  # the flagged ones are sorted to the end and cut off
        self._flag_ids(ids_device, m, 0)
        return attempts

    def relocate(self, ids: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> int:
        m = len(ids)
        ids_device = self._ids_on_device(ids)
        self._flag_ids(ids_device, m, 1)
        self._forget_flagged()
        self._flag_ids(ids_device, m, 0)
        _place[_blocks(m), THREADS](ids_device, cuda.to_device(np.ascontiguousarray(positions.T)),
                                    cuda.to_device(np.ascontiguousarray(velocities.T)), self.slot_of, self.pos,
                                    self.vel, self.omega, self.force, self.torque, self.species, self.props,
                                    self.scalars, m)
        return self.rebuild()

    def set_species(self, ids: np.ndarray, species: np.ndarray):
        """New species for these ids (the caller rebuilds the list)."""
        self._fetched.clear()
        m = len(ids)
        _set_species[_blocks(m), THREADS](self._ids_on_device(ids), cuda.to_device(species.astype(np.int32)),
                                          self.slot_of, self.species, m)

    # ---------------------------------------------------------------- reading
    def below_outlet(self) -> np.ndarray:
        """Sorted ids of the particles whose centre is below the outlet."""
        _reset[1, 1](self.flags)
        _collect_below[_blocks(self.n), THREADS](self.pos, self.ids, self.n, self.outlet_z, self.below, self.flags)
        count = int(self._flags()[COUNT])
        return np.sort(self.below.copy_to_host()[:count])

    def read(self, name: str) -> np.ndarray:
        """Particle array ``name`` (a host field name: "pos", "species", …, "ids"), first n rows in
        the device's slot order and the host layout (particles first)."""
        if name not in self._fetched:
            value = getattr(self, name).copy_to_host()
            self._fetched[name] = np.moveaxis(value, -1, 0)[: self.n] if value.ndim > 1 else value[: self.n]
        return self._fetched[name]

    def contacts(self, back: float) -> tuple[np.ndarray, ...]:
        """The contact tables (unsorted), each pair from the row of its lower id: a counting pass,
        then a pass that fills arrays of that size."""
        sizes = (0, 0)
        for _ in range(2):
            tables = [cuda.device_array((rows, width) if width else rows, dtype)
                      for rows in sizes for width, dtype in ((2, np.int64), (3, np.float64), (3, np.float64),
                                                             (0, np.float64), (3, np.float64))]
            _reset[1, 1](self.flags)
            _contacts[_blocks(self.n), THREADS](self.pos, self.vel, self.omega, self.force, self.torque, self.species,
                                                self.ids, self.nbr, self.nbr_count, self.hist_xi, self.wall_xi,
                                                self.props, self.pair_law, self.wall_law, self.walls, self.scalars,
                                                self.n, back, *tables, self.flags)
            flags = self._flags()
            sizes = (int(flags[COUNT]), int(flags[WALL_COUNT]))
        return tuple(t.copy_to_host() for t in tables)

    def springs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every stored spring once: (M, 2) ids (i < j, sorted) and (M, 3) ξ as i sees it."""
        empty = cuda.device_array((2, 0), np.int32)
        _reset[1, 1](self.flags)
        _collect_springs[_blocks(self.n), THREADS](self.ids, self.hist_partner, self.hist_xi, self.hist_count, self.n,
                                                   empty, cuda.device_array((3, 0)), self.flags)
        count = int(self._flags()[COUNT])
        pairs = cuda.device_array((2, max(count, 1)), np.int32)
        xi = cuda.device_array((3, max(count, 1)))
        _reset[1, 1](self.flags)
        _collect_springs[_blocks(self.n), THREADS](self.ids, self.hist_partner, self.hist_xi, self.hist_count, self.n,
                                                   pairs, xi, self.flags)
        pairs = pairs.copy_to_host()[:, :count].T.astype(np.int64)
        xi = xi.copy_to_host()[:, :count].T
        order = np.lexsort((pairs[:, 1], pairs[:, 0]))
        return pairs[order], xi[order]

    def spring_copies(self) -> tuple[float, float]:
        """(largest |ξ_ij + ξ_ji| over the two copies of each stored spring, largest |ξ|), in m;
        the first is inf when a spring has lost its other copy. A check of the full list."""
        ids, count = self.ids.copy_to_host()[: self.n].astype(np.int64), self.hist_count.copy_to_host()[: self.n]
        partner = self.hist_partner.copy_to_host()[:, : self.n].astype(np.int64)
        xi = self.hist_xi.copy_to_host()[:, :, : self.n]
        used = (np.arange(partner.shape[0])[:, None] < count[None, :]) & (partner >= 0)
        q, k = np.nonzero(used)
        if q.size == 0:
            return 0.0, 0.0
        values = xi[q, :, k]
        base = ids.max() + 1
        key, mirror = ids[k] * base + partner[q, k], partner[q, k] * base + ids[k]
        order = np.argsort(key)
        where = np.minimum(np.searchsorted(key[order], mirror), len(order) - 1)
        if not np.all(key[order][where] == mirror):
            return math.inf, float(np.abs(values).max())
        return float(np.abs(values + values[order][where]).max()), float(np.abs(values).max())


def _packed_rows(slot_of: np.ndarray, cap: int, pairs: np.ndarray, springs: np.ndarray):
    """History rows for the full list from springs given once per pair: the lower id's row gets
    (j, ξ), the higher's (i, −ξ), packed from slot 0 in each row (the first rebuild aligns them).
    Returns partner (slots, cap), ξ (slots, 3, cap) and the count per row."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    springs = np.asarray(springs, dtype=np.float64).reshape(-1, 3)
    order, rows, column, count = packed_slots(np.concatenate([slot_of[pairs[:, 0]], slot_of[pairs[:, 1]]]), cap)
    partner = np.concatenate([pairs[:, 1], pairs[:, 0]])[order]
    xi = np.concatenate([springs, -springs])[order]
    count = count.astype(np.int32)
    slots = int(count.max(initial=0))
    out_partner = np.full((slots, cap), -1, np.int32)
    out_xi = np.zeros((slots, 3, cap))
    out_partner[column, rows] = partner
    out_xi[column, :, rows] = xi
    return out_partner, out_xi, count
