"""CPU backend: the time step as Numba kernels, parallel over particles, no Python inside a step.

The per-contact physics is :mod:`siloflow.physics.contact` and the wall geometry
:mod:`siloflow.geometry.silo`, compiled here with ``numba.njit``; only the loops live here.

Scheme (velocity Verlet for translation; for spheres the same half kicks on ω are Fincham's
leap-frog, ω_{n+½} = ω_{n−½} + Δt T_n / I):

    v += ½Δt F/m, ω += ½Δt T/I            (in one pass with the previous step's second half kick)
    x += Δt v,    q ← exp(½Δt (0, ω)) ⊗ q
    [rebuild the neighbour list if some particle moved more than skin/2 since the last build]
    F, T ← contacts(x, v_{n+½}, ω_{n+½}) + m g   (tangential springs advanced once)
    v += ½Δt F/m, ω += ½Δt T/I

Each pair is listed once, in the row of its lower particle id, evaluated once and applied to both
particles (Newton's third law). Without atomics: the slots are sorted by cell, the rows are cut
into chunks of consecutive cells, and chunks of one colour (every other chunk) never touch the
same particle, so they run in parallel, one colour after the other (:func:`balance_chunks`).
Every sum has a fixed order, so the result does not depend on the number of threads.

The public kernels take the state and parameter tuples and hand plain arrays to parallel
kernels (``_*_loop``): inside a parallel loop Numba reference-counts every array taken from a
tuple attribute (atomic, slow) and drops stores made through one.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from .._threading import BARRIER_SPIN, available_cores
from ..geometry.silo import compile_wall_clearance, compile_walls
from ..physics.contact import compile_contact
from ..physics.rotation import advance_quaternion as _advance_quaternion
from .backend import DONE, NEIGHBOUR_OVERFLOW, NUMERICAL_FAULT, OUTLET
from .barrier import barrier, sync_words
from .state import Arrays, Params, grow_neighbours, memory_bytes, packed_slots

# error_model="numpy": no zero-division checks (branches) in the hot loops; a division by zero
# cannot happen where the kernels divide (d > 0 for touching pairs).
_jit = numba.njit(cache=True, error_model="numpy")
_inline = numba.njit(cache=True, error_model="numpy", inline="always")
_parallel = numba.njit(cache=True, error_model="numpy", parallel=True)
advance_quaternion = _jit(_advance_quaternion)
pair_contact, wall_contact = compile_contact(_jit, glue=_inline)
wall_geometry = compile_walls(_jit, glue=_inline)
wall_clearance = compile_wall_clearance(_inline)


@_inline
def _torque(ax, ay, az, f):
    """a × F_t for a lever arm a and a contact_force tuple f (F_t = f[3:6])."""
    return ay * f[5] - az * f[4], az * f[3] - ax * f[5], ax * f[4] - ay * f[3]


@_inline
def _add_contact(fx, fy, fz, tx, ty, tz, ax, ay, az, f):
    """The running sums of force and torque plus one contact's F (f[0:3]) and a × F_t."""
    t = _torque(ax, ay, az, f)
    return fx + f[0], fy + f[1], fz + f[2], tx + t[0], ty + t[1], tz + t[2]


@_inline
def _reset_force(force, torque, i, m, gx, gy, gz):
    """Force m g and zero torque on slot i: the start of its sums."""
    force[i, 0] = m * gx
    force[i, 1] = m * gy
    force[i, 2] = m * gz
    torque[i, 0] = 0.0
    torque[i, 1] = 0.0
    torque[i, 2] = 0.0


@_inline
def _clear_slot(hist_partner, hist_xi, i, q):
    """History slot q of row i holds no spring: partner −1, ξ = 0."""
    hist_partner[i, q] = -1
    hist_xi[i, q, 0] = 0.0
    hist_xi[i, q, 1] = 0.0
    hist_xi[i, q, 2] = 0.0


@_jit
def _kick_drift_share(lo, hi, pos, vel, omega, quat, force, torque, pos_ref, species, mass, inv_mass, inv_inertia,
                      half_kicks, dt, outlet_z, domain_r2, gx, gy, gz):
    """Kick-drift of slots lo … hi−1 (see :func:`kick_drift`); returns their (largest squared
    displacement, centres below the outlet, faults)."""
    max_disp2 = 0.0
    below = 0
    faults = 0
    for i in range(lo, hi):
        s = species[i]
        a = 0.5 * dt * inv_mass[s]
        b = 0.5 * dt * inv_inertia[s]
        for d in range(3):
            f = force[i, d]
            t = torque[i, d]
            v = vel[i, d]
            w = omega[i, d]
            if half_kicks >= 1:
                v += a * f
                w += b * t
            if half_kicks == 2:  # the second addition of its own (see the docstring)
                v += a * f
                w += b * t
            vel[i, d] = v
            omega[i, d] = w
            pos[i, d] += dt * v
        _reset_force(force, torque, i, mass[s], gx, gy, gz)  # the forces are used: start the next sums
        q = advance_quaternion(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3],
                               omega[i, 0], omega[i, 1], omega[i, 2], dt)
        for d in range(4):
            quat[i, d] = q[d]
        dx = pos[i, 0] - pos_ref[i, 0]
        dy = pos[i, 1] - pos_ref[i, 1]
        dz = pos[i, 2] - pos_ref[i, 2]
        max_disp2 = max(max_disp2, dx * dx + dy * dy + dz * dz)
        if pos[i, 2] < outlet_z:
            below += 1
        # A NaN or inf anywhere makes the sum fail the test; so does a centre far outside the
        # cylinder. Caught here, before the cell grid is built from the positions.
        size = abs(pos[i, 0]) + abs(pos[i, 1]) + abs(pos[i, 2]) + abs(vel[i, 0]) + abs(vel[i, 1]) + abs(vel[i, 2])
        if not (size < math.inf and pos[i, 0] * pos[i, 0] + pos[i, 1] * pos[i, 1] <= domain_r2):
            faults += 1
    return max_disp2, below, faults


@_jit
def _half_kick_share(lo, hi, vel, omega, force, torque, species, inv_mass, inv_inertia, dt):
    """v += ½Δt F/m, ω += ½Δt T/I for slots lo … hi−1."""
    for i in range(lo, hi):
        s = species[i]
        a = 0.5 * dt * inv_mass[s]
        b = 0.5 * dt * inv_inertia[s]
        for d in range(3):
            vel[i, d] += a * force[i, d]
            omega[i, d] += b * torque[i, d]


@_inline
def _chunks_of(worker, workers, layers):
    """The chunk pairs kk … end−1 of ``worker`` (chunks 2kk and 2kk + 1, one of each colour)."""
    per_colour = layers[2]
    return worker * per_colour // workers, (worker + 1) * per_colour // workers


@_inline
def _share(worker, workers, chunk_start, layers):
    """The slots lo … hi−1 of ``worker`` in the kick-drift and the half kick: those of its chunks,
    so that each thread steps the particles whose forces it sums."""
    first, end = _chunks_of(worker, workers, layers)
    return chunk_start[2 * first], chunk_start[2 * end]


@_parallel
def _kick_drift_loop(pos, vel, omega, quat, force, torque, pos_ref, species, mass, inv_mass, inv_inertia, chunk_start,
                     layers, half_kicks, dt, outlet_z, domain_r2, gx, gy, gz, workers):
    max_disp2 = 0.0
    below = 0
    faults = 0
    for worker in prange(workers):
        lo, hi = _share(worker, workers, chunk_start, layers)
        d2, b, f = _kick_drift_share(lo, hi, pos, vel, omega, quat, force, torque, pos_ref, species, mass, inv_mass,
                                     inv_inertia, half_kicks, dt, outlet_z, domain_r2, gx, gy, gz)
        max_disp2 = max(max_disp2, d2)
        below += b
        faults += f
    return max_disp2, below, faults


@_jit
def kick_drift(st, p, half_kicks, workers):
    """``half_kicks`` times v += ½Δt F/m and ω += ½Δt T/I, then drift x and q by Δt; the force and
    torque are then reset to gravity and zero, ready for :func:`compute_forces` with ``reset=False``
    (one pass over the particles fewer per step).

    Two half kicks (the previous step's second and this step's first) are applied as two
    additions, so a run split into several calls is bitwise the same as one long call.
    Returns (largest squared displacement since the last build, number of centres below the outlet,
    number of particles with a position or velocity that is not finite or a centre beyond
    ``Params.domain_radius``). (:func:`advance` runs the same inside its own parallel region.)
    """
    return _kick_drift_loop(st.pos, st.vel, st.omega, st.quat, st.force, st.torque, st.pos_ref, st.species, p.mass,
                            p.inv_mass, p.inv_inertia, st.chunk_start, st.layers, half_kicks, p.dt, p.outlet_z,
                            p.domain_radius ** 2, p.gx, p.gy, p.gz, workers)


@_parallel
def _half_kick_loop(vel, omega, force, torque, species, inv_mass, inv_inertia, chunk_start, layers, dt, workers):
    for worker in prange(workers):
        lo, hi = _share(worker, workers, chunk_start, layers)
        _half_kick_share(lo, hi, vel, omega, force, torque, species, inv_mass, inv_inertia, dt)


@_jit
def half_kick(st, p, workers):
    """v += ½Δt F/m, ω += ½Δt T/I (the second half of a step)."""
    _half_kick_loop(st.vel, st.omega, st.force, st.torque, st.species, p.inv_mass, p.inv_inertia, st.chunk_start,
                    st.layers, p.dt, workers)


@_jit
def _force_rows(first, last, pos, vel, omega, species, force, torque, nbr, nbr_count, hist_xi, wall_xi, wall_near,
                radius, model, pair_law, wall_law, walls, wall_ids, spring_dt, clamp, update_history):
    """The contact forces of rows first … last−1 added to both partners (see :func:`compute_forces`)."""
    for i in range(first, last):
        si = species[i]
        ri = radius[si]
        x0 = pos[i, 0]
        x1 = pos[i, 1]
        x2 = pos[i, 2]
        vi0 = vel[i, 0]
        vi1 = vel[i, 1]
        vi2 = vel[i, 2]
        wi0 = omega[i, 0]
        wi1 = omega[i, 1]
        wi2 = omega[i, 2]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        tx = 0.0
        ty = 0.0
        tz = 0.0
        # History slot q belongs to neighbour q (align_history): no search.
        for q in range(nbr_count[i]):
            j = nbr[i, q]
            sj = species[j]
            rj = radius[sj]
            rs = ri + rj
            dx = x0 - pos[j, 0]
            dy = x1 - pos[j, 1]
            dz = x2 - pos[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 >= rs * rs:
                if update_history:  # an open contact loses its spring
                    hist_xi[i, q, 0] = 0.0
                    hist_xi[i, q, 1] = 0.0
                    hist_xi[i, q, 2] = 0.0
                continue
            overlap, nx, ny, nz, ax, ay, az, f = pair_contact(
                model, pair_law[si, sj], dx, dy, dz, d2, ri, rj, vi0, vi1, vi2, wi0, wi1, wi2,
                vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2],
                hist_xi[i, q, 0], hist_xi[i, q, 1], hist_xi[i, q, 2], spring_dt, clamp)
            fx, fy, fz, tx, ty, tz = _add_contact(fx, fy, fz, tx, ty, tz, ax, ay, az, f)
            # Newton's third law; j's own lever arm a_j = (r_j − δ/2) n, torque a_j × (−F_t).
            arm = rj - 0.5 * overlap
            t = _torque(arm * nx, arm * ny, arm * nz, f)
            force[j, 0] -= f[0]
            force[j, 1] -= f[1]
            force[j, 2] -= f[2]
            torque[j, 0] -= t[0]
            torque[j, 1] -= t[1]
            torque[j, 2] -= t[2]
            if update_history:
                hist_xi[i, q, 0] = f[6]
                hist_xi[i, q, 1] = f[7]
                hist_xi[i, q, 2] = f[8]

        # Walls: one spring slot per wall, 0 when not touching; only the walls this particle can
        # reach before the next build (their springs are 0 otherwise). len(wall_ids) is known when
        # compiling: the loop is unrolled and each wall's dispatch folded (a count read at run
        # time cost the flat silo 6 % of its speed)
        near = wall_near[i]
        for wall in range(len(wall_ids)):
            if not near & (1 << wall):
                continue
            overlap, nx, ny, nz = wall_geometry(wall, x0, x1, x2, ri, walls)
            if overlap > 0.0:
                ax, ay, az, f = wall_contact(model, wall_law[wall, si], overlap, nx, ny, nz, ri, vi0, vi1, vi2, wi0,
                                             wi1, wi2, wall_xi[i, wall, 0], wall_xi[i, wall, 1], wall_xi[i, wall, 2],
                                             spring_dt, clamp)
                fx, fy, fz, tx, ty, tz = _add_contact(fx, fy, fz, tx, ty, tz, ax, ay, az, f)
                if update_history:
                    wall_xi[i, wall, 0] = f[6]
                    wall_xi[i, wall, 1] = f[7]
                    wall_xi[i, wall, 2] = f[8]
            elif update_history:
                wall_xi[i, wall, 0] = 0.0
                wall_xi[i, wall, 1] = 0.0
                wall_xi[i, wall, 2] = 0.0

        force[i, 0] += fx
        force[i, 1] += fy
        force[i, 2] += fz
        torque[i, 0] += tx
        torque[i, 1] += ty
        torque[i, 2] += tz


@_jit
def _colour_share(worker, workers, colour, pos, vel, omega, species, force, torque, nbr, nbr_count, hist_xi, wall_xi,
                  wall_near, chunk_start, layers, radius, model, pair_law, wall_law, walls, wall_ids, spring_dt, clamp,
                  update_history):
    """The rows of ``worker``'s chunks of one colour (the workers take their chunks at once, the
    two colours one after the other with a barrier between: :func:`balance_chunks`)."""
    first, end = _chunks_of(worker, workers, layers)
    for kk in range(first, end):
        k = 2 * kk + colour
        _force_rows(chunk_start[k], chunk_start[k + 1], pos, vel, omega, species, force, torque, nbr, nbr_count,
                    hist_xi, wall_xi, wall_near, radius, model, pair_law, wall_law, walls, wall_ids, spring_dt, clamp,
                    update_history)


@_parallel
def _forces_loop(pos, vel, omega, species, force, torque, nbr, nbr_count, hist_xi, wall_xi, wall_near, chunk_start,
                 layers, radius, mass, model, pair_law, wall_law, walls, wall_ids, gx, gy, gz, spring_dt, clamp,
                 update_history, reset, workers, sync, spin):
    for worker in prange(workers):
        if reset:
            lo, hi = _share(worker, workers, chunk_start, layers)
            for i in range(lo, hi):
                _reset_force(force, torque, i, mass[species[i]], gx, gy, gz)
            barrier(sync, workers, spin)
        for colour in range(2):
            _colour_share(worker, workers, colour, pos, vel, omega, species, force, torque, nbr, nbr_count, hist_xi,
                          wall_xi, wall_near, chunk_start, layers, radius, model, pair_law, wall_law, walls, wall_ids,
                          spring_dt, clamp, update_history)
            if colour == 0:
                barrier(sync, workers, spin)


@_jit
def compute_forces(st, p, update_history, workers, sync, spin, reset=True):
    """Total force and torque on every particle from its contacts, walls and gravity (``reset=False``:
    the sums start from the force and torque in place, as :func:`kick_drift` leaves them).

    Each pair is evaluated once, in the row of its lower id, and applied to both particles.
    With ``update_history`` the tangential springs are advanced by Δt and stored in place
    (the history row must be aligned with the neighbour row, see :func:`align_history`);
    contacts that opened lose their spring. ``workers``: the number of Numba threads (passed in:
    reading it inside a compiled function would keep the function out of the on-disk cache);
    ``sync`` and ``spin``: the state and the bound of the barrier between the colours
    (:mod:`siloflow.engine.barrier`).
    """
    spring_dt = p.dt if update_history else 0.0
    _forces_loop(st.pos, st.vel, st.omega, st.species, st.force, st.torque, st.nbr, st.nbr_count, st.hist_xi,
                 st.wall_xi, st.wall_near, st.chunk_start, st.layers, p.radius, p.mass, p.model, p.pair_law,
                 p.wall_law, p.walls, p.wall_ids, p.gx, p.gy, p.gz, spring_dt, p.clamp_normal, update_history,
                 reset, workers, sync, spin)


@_parallel
def _align_loop(ids, nbr, nbr_count, hist_partner, hist_xi, hist_count, thread_partner, thread_xi, n):
    for i in prange(n):
        tid = numba.get_thread_id()
        old = hist_count[i]
        for h in range(old):  # the row as it was, then rewritten in place
            thread_partner[tid, h] = hist_partner[i, h]
            thread_xi[tid, h, 0] = hist_xi[i, h, 0]
            thread_xi[tid, h, 1] = hist_xi[i, h, 1]
            thread_xi[tid, h, 2] = hist_xi[i, h, 2]
        for q in range(max(old, nbr_count[i])):  # past the new end too: no stale spring
            _clear_slot(hist_partner, hist_xi, i, q)
        for q in range(nbr_count[i]):
            partner = ids[nbr[i, q]]
            hist_partner[i, q] = partner
            for h in range(old):
                if thread_partner[tid, h] == partner:
                    hist_xi[i, q, 0] = thread_xi[tid, h, 0]
                    hist_xi[i, q, 1] = thread_xi[tid, h, 1]
                    hist_xi[i, q, 2] = thread_xi[tid, h, 2]
                    break
        hist_count[i] = nbr_count[i]


@_jit
def align_history(st, n):
    """Put each spring in the history slot of its neighbour: after this, slot q of row i names
    neighbour ``nbr[i, q]`` (partner id) and holds its spring, ξ = 0 when there is none (a zero
    spring and no spring are the same contact law). The force loop then reads and writes ξ only.

    Springs are found by partner id, so any earlier layout of a row (aligned with an older list,
    or packed as :meth:`Engine.from_state` writes it) is accepted; springs of pairs no longer in
    the list are dropped (they cannot touch: the list holds every pair within the skin).
    """
    _align_loop(st.ids, st.nbr, st.nbr_count, st.hist_partner, st.hist_xi, st.hist_count, st.thread_partner,
                st.thread_xi, n)


@_parallel
def _gather_rows(a, order, buf, n):
    """a[k] ← a[order[k]] for k < n, through ``buf`` (at least as wide as a)."""
    width = a.shape[1]
    for k in prange(n):
        for d in range(width):
            buf[k, d] = a[order[k], d]
    for k in prange(n):
        for d in range(width):
            a[k, d] = buf[k, d]


@_parallel
def _gather(a, order, buf, n):
    """a[k] ← a[order[k]] for k < n, through ``buf``."""
    for k in prange(n):
        buf[k] = a[order[k]]
    for k in prange(n):
        a[k] = buf[k]


@_jit
def _permute_history(st, n):
    """Move the history rows with their particles, in place, by following the permutation's cycles.

    Serial, but it touches each row once and needs one row of scratch space, not a second copy.
    """
    order = st.order
    done = st.scratch_i  # free once the gathers are done
    cap = st.hist_partner.shape[1]
    tmp_partner = np.empty(cap, np.int32)
    tmp_xi = np.empty((cap, 3))
    tmp_wall = np.empty((st.wall_xi.shape[1], 3))
    for k in range(n):
        done[k] = 0
    for first in range(n):
        if done[first] or order[first] == first:
            done[first] = 1
            continue
        tmp_count = st.hist_count[first]
        tmp_partner[:] = st.hist_partner[first]
        tmp_xi[:] = st.hist_xi[first]
        tmp_wall[:] = st.wall_xi[first]
        k = first
        while True:
            done[k] = 1
            src = order[k]
            if src == first:
                st.hist_count[k] = tmp_count
                st.hist_partner[k] = tmp_partner
                st.hist_xi[k] = tmp_xi
                st.wall_xi[k] = tmp_wall
                break
            st.hist_count[k] = st.hist_count[src]
            st.hist_partner[k] = st.hist_partner[src]
            st.hist_xi[k] = st.hist_xi[src]
            st.wall_xi[k] = st.wall_xi[src]
            k = src
    for k in range(n):
        done[k] = 0


@_parallel
def _slots_loop(ids, slot_of, n):
    for k in prange(n):
        slot_of[ids[k]] = k


@_jit
def permute(st, n):
    """Reorder the first n slots (particles and their history) so that slot k receives old slot
    ``order[k]``; ``order[:n]`` must be a permutation of 0 … n−1."""
    for a in (st.pos, st.vel, st.omega, st.force, st.torque, st.quat):
        _gather_rows(a, st.order, st.scratch_f, n)
    for a in (st.species, st.ids, st.cell_of):
        _gather(a, st.order, st.scratch_i, n)
    _permute_history(st, n)
    _slots_loop(st.ids, st.slot_of, n)


@_parallel
def _bounds_loop(pos, n):
    """(lo_x, lo_y, lo_z, hi_x, hi_y, hi_z) of the first n positions."""
    lo0 = math.inf
    lo1 = math.inf
    lo2 = math.inf
    hi0 = -math.inf
    hi1 = -math.inf
    hi2 = -math.inf
    for i in prange(n):
        lo0 = min(lo0, pos[i, 0])
        lo1 = min(lo1, pos[i, 1])
        lo2 = min(lo2, pos[i, 2])
        hi0 = max(hi0, pos[i, 0])
        hi1 = max(hi1, pos[i, 1])
        hi2 = max(hi2, pos[i, 2])
    return lo0, lo1, lo2, hi0, hi1, hi2


@_jit
def _cell_index(x, cells):
    """int(x) clamped to 0 … cells − 1 (a value not finite goes to cell 0): x ≥ 0 for every centre
    inside the box, so the clamp changes no cell of a sound state."""
    if not x >= 0.0:
        return 0
    if x >= cells - 1:
        return cells - 1
    return int(x)


@_parallel
def _cell_loop(pos, cell_of, ids, slot_of, drop, n, lo0, lo1, lo2, inv_h, nx, ny, nz):
    for i in prange(n):
        cx = _cell_index((pos[i, 0] - lo0) * inv_h, nx)
        cy = _cell_index((pos[i, 1] - lo1) * inv_h, ny)
        cz = _cell_index((pos[i, 2] - lo2) * inv_h, nz)
        cell_of[i] = (cz * ny + cy) * nx + cx
        if drop and slot_of[ids[i]] != i:  # removed: a cell past the last one
            cell_of[i] = nx * ny * nz


@_parallel
def _wall_reach_loop(pos, species, wall_xi, wall_near, radius, margin, walls, wall_ids, n):
    for i in prange(n):
        reach = radius[species[i]] + margin
        near = 0
        for wall in range(len(wall_ids)):
            if wall_clearance(wall, pos[i, 0], pos[i, 1], pos[i, 2], walls) < reach:
                near |= 1 << wall
            else:  # not touching (the last evaluation cleared it); cleared anyway, never read
                for d in range(3):
                    wall_xi[i, wall, d] = 0.0
        wall_near[i] = near


@_jit
def find_walls_in_reach(st, p, n, margin):
    """``wall_near``: bit w of slot i set when the clearance of wall w (:func:`wall_clearance`) is
    below r_i + ``margin``, the distance a centre may still move before the next build (skin/2 at
    a build; pass more, skin, between builds). The force loop visits only those walls."""
    _wall_reach_loop(st.pos, st.species, st.wall_xi, st.wall_near, p.radius, margin, p.walls, p.wall_ids, n)


@_parallel
def _neighbour_loop(pos, species, ids, cell_of, start, nbr, nbr_count, pos_ref, radius, skin, n, nx, ny, nz):
    cap = nbr.shape[1]
    most = 0
    for i in prange(n):
        c = cell_of[i]
        cx = c % nx
        cy = (c // nx) % ny
        cz = c // (nx * ny)
        ri = radius[species[i]] + skin
        x0 = pos[i, 0]
        x1 = pos[i, 1]
        x2 = pos[i, 2]
        own = ids[i]
        count = 0
        for gz in range(max(cz - 1, 0), min(cz + 2, nz)):
            for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
                # The cells cx-1..cx+1 of one row are consecutive: one range of slots.
                row = (gz * ny + gy) * nx
                first = start[row + max(cx - 1, 0)]
                last = start[row + min(cx + 1, nx - 1) + 1]
                for j in range(first, last):
                    if ids[j] <= own:  # half list: the lower id holds the pair
                        continue
                    cut = ri + radius[species[j]]
                    d0 = x0 - pos[j, 0]
                    d1 = x1 - pos[j, 1]
                    d2 = x2 - pos[j, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                        if count < cap:
                            nbr[i, count] = j
                        count += 1
        nbr_count[i] = min(count, cap)
        most = max(most, count)
        for d in range(3):
            pos_ref[i, d] = pos[i, d]
    return most


@_jit
def balance_chunks(st, n, nx, ny, n_cells):
    """Cut the slots (sorted by cell, x fastest, then y, then z) into the force loop's chunks:
    2K runs of consecutive cells, chunk k of colour k mod 2, each holding about the same work
    (1 + neighbour slots per row, summed over its rows), with K chunks of each colour.

    A row's partners lie in the cells at most D = nx·ny + nx + 1 indices away, so two chunks of
    one colour write no particle in common when the chunk between them spans at least 2D cells:
    K is the largest power of two up to MAX_CHUNKS for which every inner chunk can. A worker
    takes a run of consecutive chunk pairs (``_chunks_of``). The cuts depend on the state alone,
    never on the thread count, and so do the sums.
    """
    chunk_start = st.chunk_start
    wide = 2 * (nx * ny + nx + 1)  # the least width of an inner chunk, in cells
    per_colour = 1
    while 2 * per_colour <= (chunk_start.shape[0] - 1) // 2 and (4 * per_colour - 2) * wide <= n_cells:
        per_colour *= 2
    chunks = 2 * per_colour
    total = n
    for i in range(n):
        total += st.nbr_count[i]
    # the first cell at which the work before it reaches k/chunks of the total, k = 1 … chunks−1,
    # moved up or down where needed for the inner chunks' width
    start = st.cell_start
    cut = 1
    work = 0
    lowest = 0
    for c in range(n_cells + 1):
        while cut < chunks and (work * chunks >= cut * total or c == n_cells):
            highest = n_cells - (chunks - 1 - cut) * wide
            cell = min(max(c, lowest), highest)
            chunk_start[cut] = start[cell]
            lowest = cell + wide
            cut += 1
        if c < n_cells:
            for i in range(start[c], start[c + 1]):
                work += 1 + st.nbr_count[i]
    chunk_start[0] = 0
    chunk_start[chunks] = start[n_cells]
    st.layers[2] = per_colour


@_jit
def rebuild(st, p, n, drop=False):
    """Sort the particles by cell and rebuild the neighbour list.

    Cells are cubes of edge ≥ 2 r_max + skin over the particles' bounding box, numbered with x
    fastest; a counting sort puts each cell's particles in consecutive slots. With ``drop``, the
    slots whose id no longer points to them (``slot_of`` set to −1: removed particles) are sorted
    past the last cell and cut off: the live particles are then the first n − removed. A pair
    (i, j) is a neighbour when |x_i − x_j| < r_i + r_j + skin; it is listed once, in the row of the
    lower id. The walls within reach are marked (:func:`find_walls_in_reach`, with a margin of
    twice the skin/2 a centre may move). The history rows are then aligned with the new list
    (:func:`align_history`; springs of pairs not in it are dropped). Returns the largest
    neighbour count; when it exceeds the capacity the list is incomplete, the history is left as
    it was, and the list must be rebuilt after growing it.
    """
    lo0, lo1, lo2, hi0, hi1, hi2 = _bounds_loop(st.pos, n)
    if not (math.isfinite(hi0 - lo0) and math.isfinite(hi1 - lo1) and math.isfinite(hi2 - lo2)):
        # no particle (the box is inf … −inf), or a centre not finite (refused by the engine): one
        # cell at the origin, so that every cell index below is in range
        lo0 = lo1 = lo2 = hi0 = hi1 = hi2 = 0.0
    max_cells = st.cell_fill.shape[0]
    h = p.cell_size
    # a far outlier: coarser cells instead of a bigger table (sizes compared as floats, so that no
    # extent, however large, overflows an integer)
    while ((math.floor((hi0 - lo0) / h) + 1.0) * (math.floor((hi1 - lo1) / h) + 1.0)
           * (math.floor((hi2 - lo2) / h) + 1.0)) >= max_cells:  # (one more for the removed)
        h *= 1.25
    nx = int((hi0 - lo0) / h) + 1
    ny = int((hi1 - lo1) / h) + 1
    nz = int((hi2 - lo2) / h) + 1
    n_cells = nx * ny * nz
    _cell_loop(st.pos, st.cell_of, st.ids, st.slot_of, drop, n, lo0, lo1, lo2, 1.0 / h, nx, ny, nz)
    sorted_cells = n_cells + 1 if drop else n_cells

    # Counting sort by cell (serial, O(N + cells)); stable, so a sorted state stays as it is.
    start = st.cell_start
    fill = st.cell_fill
    cell_of = st.cell_of
    order = st.order
    for c in range(sorted_cells + 1):
        start[c] = 0
    for i in range(n):
        start[cell_of[i] + 1] += 1
    for c in range(sorted_cells):
        start[c + 1] += start[c]
    for c in range(sorted_cells):
        fill[c] = start[c]
    for i in range(n):
        c = cell_of[i]
        order[fill[c]] = i
        fill[c] += 1
    permute(st, n)
    live = start[n_cells]
    st.layers[0] = nx * ny
    st.layers[1] = nz
    most = _neighbour_loop(st.pos, st.species, st.ids, st.cell_of, start, st.nbr, st.nbr_count, st.pos_ref,
                           p.radius, p.skin, live, nx, ny, nz)
    find_walls_in_reach(st, p, live, p.skin)
    balance_chunks(st, live, nx, ny, n_cells)
    if most <= st.nbr.shape[1]:  # an incomplete list would drop springs: the caller grows it first
        align_history(st, live)
    return most


_REBUILD_DUE = -1  # (inside advance only) a step's drift is done and the list must be rebuilt first
_STATUS, _STEPS, _BELOW = 0, 1, 2  # what the team region leaves in its result array


@_jit
def _worker_steps(worker, workers, sync, spin, partial, result, pos, vel, omega, quat, force, torque, pos_ref,
                  species, nbr, nbr_count, hist_xi, wall_xi, wall_near, chunk_start, layers, radius, mass, inv_mass,
                  inv_inertia, model, pair_law, wall_law, walls, wall_ids, gx, gy, gz, dt, clamp, outlet_z, domain_r2,
                  skin2, n_steps, below_drifted):
    """One worker's part of up to ``n_steps`` steps (see :func:`advance`); three barriers per step:
    after the kick-drift (every worker then reads every worker's displacement, outlet and fault
    counts from ``partial`` and takes the same decision) and after each colour of the forces."""
    lo, hi = _share(worker, workers, chunk_start, layers)
    below = below_drifted
    for step in range(n_steps):
        if step > 0 or below_drifted < 0:
            d2, b, f = _kick_drift_share(lo, hi, pos, vel, omega, quat, force, torque, pos_ref, species, mass,
                                         inv_mass, inv_inertia, 1 if step == 0 else 2, dt, outlet_z, domain_r2, gx, gy,
                                         gz)
            partial[worker, 0] = d2
            partial[worker, 1] = b
            partial[worker, 2] = f
            barrier(sync, workers, spin)
            max_disp2 = 0.0
            below = 0
            faults = 0
            for other in range(workers):
                max_disp2 = max(max_disp2, partial[other, 0])
                below += int(partial[other, 1])
                faults += int(partial[other, 2])
            if faults > 0 or max_disp2 > skin2:
                if worker == 0:
                    result[_STATUS] = NUMERICAL_FAULT if faults > 0 else _REBUILD_DUE
                    result[_STEPS] = step
                    result[_BELOW] = below
                return
        for colour in range(2):
            _colour_share(worker, workers, colour, pos, vel, omega, species, force, torque, nbr, nbr_count, hist_xi,
                          wall_xi, wall_near, chunk_start, layers, radius, model, pair_law, wall_law, walls, wall_ids,
                          dt, clamp, True)
            barrier(sync, workers, spin)
        if below > 0 or step == n_steps - 1:
            _half_kick_share(lo, hi, vel, omega, force, torque, species, inv_mass, inv_inertia, dt)
            if worker == 0:
                result[_STATUS] = OUTLET if below > 0 else DONE
                result[_STEPS] = step + 1
            return


@_parallel
def _steps_loop(pos, vel, omega, quat, force, torque, pos_ref, species, nbr, nbr_count, hist_xi, wall_xi, wall_near,
                chunk_start, layers, radius, mass, inv_mass, inv_inertia, model, pair_law, wall_law, walls, wall_ids, gx,
                gy, gz, dt, clamp, outlet_z, domain_r2, skin2, n_steps, below_drifted, workers, sync, spin, partial,
                result):
    for worker in prange(workers):  # one iteration per thread: the workers run at once
        _worker_steps(worker, workers, sync, spin, partial, result, pos, vel, omega, quat, force, torque, pos_ref,
                      species, nbr, nbr_count, hist_xi, wall_xi, wall_near, chunk_start, layers, radius, mass, inv_mass,
                      inv_inertia, model, pair_law, wall_law, walls, wall_ids, gx, gy, gz, dt, clamp, outlet_z,
                      domain_r2, skin2, n_steps, below_drifted)


@_jit
def advance(st, p, n, n_steps, workers, sync, spin):
    """Run up to ``n_steps`` time steps. Returns (status, steps completed, rebuilds).

    The steps between two rebuilds run in one parallel region (:func:`_worker_steps`): per step
    a kick-drift, the forces of each colour of chunks, and the barriers between them
    (:mod:`siloflow.engine.barrier`, ``spin`` polls before a thread sleeps); a rebuild ends the
    region, runs here and the next region starts with the forces of the step that asked for it.

    On entry and on DONE/OUTLET the velocities are on-step and the forces belong to the
    positions. NEIGHBOUR_OVERFLOW leaves the current step unfinished (not counted); the caller
    grows the list, rebuilds it and finishes the step. NUMERICAL_FAULT leaves it unfinished too:
    the state is not usable (see :func:`kick_drift`).
    """
    partial = np.zeros((workers, 8))  # a cache line per worker
    result = np.zeros(3, np.int64)
    skin2 = (0.5 * p.skin) ** 2
    done = 0
    rebuilds = 0
    below_drifted = -1  # no step drifted yet
    while True:
        _steps_loop(st.pos, st.vel, st.omega, st.quat, st.force, st.torque, st.pos_ref, st.species, st.nbr,
                    st.nbr_count, st.hist_xi, st.wall_xi, st.wall_near, st.chunk_start, st.layers, p.radius, p.mass,
                    p.inv_mass, p.inv_inertia, p.model, p.pair_law, p.wall_law, p.walls, p.wall_ids, p.gx, p.gy, p.gz,
                    p.dt, p.clamp_normal, p.outlet_z, p.domain_radius ** 2, skin2, n_steps - done, below_drifted,
                    workers, sync, spin, partial, result)
        done += result[_STEPS]
        if result[_STATUS] != _REBUILD_DUE:
            return result[_STATUS], done, rebuilds
        rebuilds += 1
        if rebuild(st, p, n) > st.nbr.shape[1]:
            return NEIGHBOUR_OVERFLOW, done, rebuilds
        below_drifted = result[_BELOW]


@_jit
def count_contacts(st, p, n):
    """Number of touching particle pairs (each once) and of wall contacts."""
    pairs = 0
    walls = 0
    for i in range(n):
        ri = p.radius[st.species[i]]
        for k in range(st.nbr_count[i]):
            j = st.nbr[i, k]
            rs = ri + p.radius[st.species[j]]
            d2 = 0.0
            for d in range(3):
                d2 += (st.pos[i, d] - st.pos[j, d]) ** 2
            if d2 < rs * rs:
                pairs += 1
        for wall in range(len(p.wall_ids)):
            if wall_geometry(wall, st.pos[i, 0], st.pos[i, 1], st.pos[i, 2], ri, p.walls)[0] > 0.0:
                walls += 1
    return pairs, walls


@_jit
def _half_step_velocity(st, p, i, back):
    """v_{n+½} and ω_{n+½} of slot i, recovered from the on-step values: v − ½Δt F/m (back = ½)."""
    s = st.species[i]
    a = back * p.dt * p.inv_mass[s]
    b = back * p.dt * p.inv_inertia[s]
    return (st.vel[i, 0] - a * st.force[i, 0], st.vel[i, 1] - a * st.force[i, 1], st.vel[i, 2] - a * st.force[i, 2],
            st.omega[i, 0] - b * st.torque[i, 0], st.omega[i, 1] - b * st.torque[i, 1],
            st.omega[i, 2] - b * st.torque[i, 2])


@_jit
def fill_contacts(st, p, n, back, pair_ids, pair_force, pair_point, pair_overlap, pair_spring,
                  wall_ids, wall_force, wall_point, wall_overlap, wall_spring):
    """The contact list at the last force evaluation (the springs as stored, not advanced).

    Pairs once each with id_i < id_j: (id_i, id_j), force on i, contact point, overlap, spring
    (i's view). Walls: (id, wall), force on the particle, contact point, overlap, spring. The
    forces are re-evaluated with the velocities that produced them: v − back Δt F/m (back = ½
    after a step, 0 after a set-up evaluation that used the on-step velocities).
    """
    kp = 0
    kw = 0
    for i in range(n):
        own = st.ids[i]
        s = st.species[i]
        ri = p.radius[s]
        vi = _half_step_velocity(st, p, i, back)
        for k in range(st.nbr_count[i]):
            j = st.nbr[i, k]
            partner = st.ids[j]
            sj = st.species[j]
            rj = p.radius[sj]
            dx = st.pos[i, 0] - st.pos[j, 0]
            dy = st.pos[i, 1] - st.pos[j, 1]
            dz = st.pos[i, 2] - st.pos[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 >= (ri + rj) ** 2:
                continue
            s0, s1, s2 = st.hist_xi[i, k, 0], st.hist_xi[i, k, 1], st.hist_xi[i, k, 2]  # aligned: slot k
            vj = _half_step_velocity(st, p, j, back)
            overlap, _, _, _, ax, ay, az, f = pair_contact(p.model, p.pair_law[s, sj], dx, dy, dz, d2, ri, rj,
                                                           vi[0], vi[1], vi[2], vi[3], vi[4], vi[5],
                                                           vj[0], vj[1], vj[2], vj[3], vj[4], vj[5], s0, s1, s2, 0.0,
                                                           p.clamp_normal)
            pair_ids[kp, 0] = own
            pair_ids[kp, 1] = partner
            for d in range(3):
                pair_force[kp, d] = f[d]
            pair_point[kp, 0] = st.pos[i, 0] + ax
            pair_point[kp, 1] = st.pos[i, 1] + ay
            pair_point[kp, 2] = st.pos[i, 2] + az
            pair_overlap[kp] = overlap
            pair_spring[kp, 0] = s0
            pair_spring[kp, 1] = s1
            pair_spring[kp, 2] = s2
            kp += 1
        for wall in range(len(p.wall_ids)):
            overlap, nx, ny, nz = wall_geometry(wall, st.pos[i, 0], st.pos[i, 1], st.pos[i, 2], ri, p.walls)
            if overlap <= 0.0:
                continue
            ax, ay, az, f = wall_contact(p.model, p.wall_law[wall, s], overlap, nx, ny, nz, ri, vi[0], vi[1], vi[2],
                                         vi[3], vi[4], vi[5], st.wall_xi[i, wall, 0], st.wall_xi[i, wall, 1],
                                         st.wall_xi[i, wall, 2], 0.0, p.clamp_normal)
            wall_ids[kw, 0] = own
            wall_ids[kw, 1] = wall
            for d in range(3):
                wall_force[kw, d] = f[d]
                wall_spring[kw, d] = st.wall_xi[i, wall, d]
            wall_point[kw, 0] = st.pos[i, 0] + ax
            wall_point[kw, 1] = st.pos[i, 1] + ay
            wall_point[kw, 2] = st.pos[i, 2] + az
            wall_overlap[kw] = overlap
            kw += 1


@_parallel
def _forget_loop(ids, hist_partner, hist_xi, hist_count, wall_xi, forget, n):
    for i in prange(n):
        own = forget[ids[i]]
        if own:
            for wall in range(wall_xi.shape[1]):
                for d in range(3):
                    wall_xi[i, wall, d] = 0.0
        for g in range(hist_count[i]):
            if own or (hist_partner[i, g] >= 0 and forget[hist_partner[i, g]]):
                _clear_slot(hist_partner, hist_xi, i, g)  # in place: the row stays aligned


@_jit
def forget_contacts(st, n, forget):
    """Erase every spring of the particles whose id is flagged in ``forget`` (a bool per id):
    their own rows and their entries in their partners' rows."""
    _forget_loop(st.ids, st.hist_partner, st.hist_xi, st.hist_count, st.wall_xi, forget, n)


class CpuBackend:
    """The state in host memory and the kernels above that step it (see
    :class:`siloflow.engine.backend.Backend`; the slots are sorted by cell)."""

    uses_threads = True  # the Numba thread count matters (the engine's tuner chooses it)
    n: int               # live particles
    start_attempts: int  # list builds the construction took

    def __init__(self, arrays: Arrays, n: int, params: Params, pairs: np.ndarray, springs: np.ndarray,
                 neighbour_capacity: int):
        self.n = int(n)
        self.params = params
        self.arrays = arrays
        self._sync = sync_words()  # the barrier of the parallel regions (one region runs at a time)
        self._load_springs(np.asarray(pairs, np.int64).reshape(-1, 2), np.asarray(springs, float).reshape(-1, 3),
                           int(neighbour_capacity))
        self.start_attempts = self.rebuild()

    def _load_springs(self, pairs: np.ndarray, springs: np.ndarray, capacity: int):
        """Springs given once per pair (ids i < j, ξ as i sees it) packed from slot 0 of the lower
        id's row; the next rebuild puts each in its neighbour's slot (:func:`align_history`)."""
        a, n = self.arrays, self.n
        order, rows, column, counts = packed_slots(a.slot_of[pairs[:, 0]], n)
        capacity = max(capacity, int(counts.max(initial=0)))
        if capacity > a.nbr.shape[1]:
            a = self.arrays = grow_neighbours(a, capacity)
        a.hist_partner[:n] = -1
        a.hist_xi[:n] = 0.0
        a.hist_partner[rows, column] = pairs[order, 1]
        a.hist_xi[rows, column] = springs[order]
        a.hist_count[:n] = counts

    @property
    def neighbour_capacity(self) -> int:
        return self.arrays.nbr.shape[1]

    @property
    def half_list_capacity(self) -> int:
        """Slots per row for the neighbours of higher id (this list's own measure)."""
        return self.arrays.nbr.shape[1]

    @property
    def memory_bytes(self) -> int:
        return memory_bytes(self.arrays)

    # ---------------------------------------------------------------- stepping
    def rebuild(self, by_id: bool = False, removed: np.ndarray | None = None) -> int:
        """Rebuild (the slots in id order first with ``by_id``); with ``removed`` (ids), those
        particles are cut off in the same sort. Returns the attempts (the rows grow between)."""
        a, n = self.arrays, self.n
        if by_id:
            a.order[:n] = np.argsort(a.ids[:n], kind="stable")
            permute(a, n)
        most = rebuild(a, self.params, n, removed is not None)
        if removed is not None:
            a.slot_of[removed] = -1  # (the sort gave them slots past the live ones)
            self.n = n - len(removed)
        attempts = 1
        while most > self.arrays.nbr.shape[1]:
            self.arrays = grow_neighbours(self.arrays, int(most * 1.25) + 2)
            most = rebuild(self.arrays, self.params, self.n)
            attempts += 1
        return attempts

    def _workers(self, threads: int) -> int:
        numba.set_num_threads(min(threads, available_cores()))
        return numba.get_num_threads()

    def compute_forces(self, update_history: bool, threads: int):
        compute_forces(self.arrays, self.params, update_history, self._workers(threads), self._sync,
                       BARRIER_SPIN)

    def advance(self, n_steps: int, threads: int) -> tuple[int, int, int]:
        workers = self._workers(threads)
        status, done, rebuilds = advance(self.arrays, self.params, self.n, n_steps, workers, self._sync, BARRIER_SPIN)
        if status == NEIGHBOUR_OVERFLOW:  # finish the step after growing the list
            rebuilds += self.rebuild()
            compute_forces(self.arrays, self.params, True, workers, self._sync, BARRIER_SPIN)
            half_kick(self.arrays, self.params, workers)
            status = OUTLET  # that step's outlet count was not taken: the engine looks
            done += 1
        return status, done, rebuilds

    def set_params(self, params: Params):
        walls_changed = not np.array_equal(params.walls, self.params.walls)
        self.params = params
        if walls_changed:  # a wall that appears (the hopper's lid): who can reach it? (each centre
            # is within skin/2 of its place at the last build and moves less than skin/2 more)
            find_walls_in_reach(self.arrays, params, self.n, 2.0 * params.skin)

    # ---------------------------------------------------------------- editing
    def _forget(self, ids: np.ndarray):
        forget = np.zeros(self.arrays.slot_of.shape[0], np.bool_)
        forget[ids] = True
        forget_contacts(self.arrays, self.n, forget)

    def remove(self, ids: np.ndarray) -> int:
        # Cut off in the rebuild's own sort, not moved last by a permutation of their own first
        # (that moved every later slot and its history row); the alignment drops their springs.
        self.arrays.slot_of[ids] = -1
        return self.rebuild(removed=ids)

    def relocate(self, ids: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> int:
        a, p = self.arrays, self.params
        slots = a.slot_of[ids]
        self._forget(ids)
        a.pos[slots] = positions
        a.vel[slots] = velocities
        a.omega[slots] = 0.0
        a.torque[slots] = 0.0
        a.force[slots] = p.mass[a.species[slots]][:, None] * np.array([p.gx, p.gy, p.gz])
        return self.rebuild()

    def set_species(self, ids: np.ndarray, species: np.ndarray):
        self.arrays.species[self.arrays.slot_of[ids]] = species

    # ---------------------------------------------------------------- reading
    def below_outlet(self) -> np.ndarray:
        a, n = self.arrays, self.n
        return np.sort(a.ids[:n][a.pos[:n, 2] < self.params.outlet_z])

    def read(self, name: str) -> np.ndarray:
        return getattr(self.arrays, name)[: self.n]

    def springs(self) -> tuple[np.ndarray, np.ndarray]:
        a, n = self.arrays, self.n
        filled = (a.hist_partner[:n] >= 0) & (a.hist_xi[:n] != 0.0).any(axis=2)
        pairs = np.stack([np.repeat(a.ids[:n], filled.sum(axis=1)), a.hist_partner[:n][filled]],
                         axis=1).astype(np.int64)
        order = np.lexsort((pairs[:, 1], pairs[:, 0]))
        return pairs[order], a.hist_xi[:n][filled][order]

    def contacts(self, back: float) -> tuple[np.ndarray, ...]:
        n_pairs, n_walls = count_contacts(self.arrays, self.params, self.n)
        tables = (*contact_table(n_pairs), *contact_table(n_walls))
        fill_contacts(self.arrays, self.params, self.n, back, *tables)
        return tables


def contact_table(rows: int) -> tuple[np.ndarray, ...]:
    """Empty arrays of one table of :class:`siloflow.engine.Contacts`: ids, force, point, overlap, spring."""
    return (np.zeros((rows, 2), np.int64), np.zeros((rows, 3)), np.zeros((rows, 3)), np.zeros(rows),
            np.zeros((rows, 3)))
