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

Each particle sums its own contacts from a full neighbour list (every pair in both rows), so
there are no atomics: the two views of a pair are exact mirror images (every operation is
negated exactly), which conserves momentum to rounding, and the result does not depend on the
number of threads.
"""

from __future__ import annotations

import math

import numba
from numba import prange

from ..geometry import silo as _silo
from ..physics import contact as _contact
from ..physics import rotation as _rotation

_jit = numba.njit(cache=True)
contact_kinematics = _jit(_contact.contact_kinematics)
contact_force = _jit(_contact.contact_force)
advance_quaternion = _jit(_rotation.advance_quaternion)
cylinder_contact = _jit(_silo.cylinder_contact)
plate_contact = _jit(_silo.plate_contact)

# Status codes of :func:`advance`.
DONE = 0
OUTLET = 1             # step completed, some particles are below the outlet
NEIGHBOUR_OVERFLOW = 2  # stopped after the drift: grow the neighbour list, rebuild, finish the step
HISTORY_OVERFLOW = 3    # stopped after the forces: grow the history, repair flagged rows, kick


@numba.njit(cache=True, inline="always")
def _pair(st, p, i, j, vi0, vi1, vi2, wi0, wi1, wi2, vj0, vj1, vj2, wj0, wj1, wj2, xi0, xi1, xi2, spring_dt):
    """Contact of slots i and j (touching assumed checked): overlap, normal, arm, forces, spring."""
    si = st.species[i]
    sj = st.species[j]
    ri = p.radius[si]
    rj = p.radius[sj]
    dx = st.pos[i, 0] - st.pos[j, 0]
    dy = st.pos[i, 1] - st.pos[j, 1]
    dz = st.pos[i, 2] - st.pos[j, 2]
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    overlap = ri + rj - d
    nx = dx / d
    ny = dy / d
    nz = dz / d
    ax, ay, az, ux, uy, uz = contact_kinematics(nx, ny, nz, overlap, ri, rj, vi0, vi1, vi2, wi0, wi1, wi2,
                                                vj0, vj1, vj2, wj0, wj1, wj2)
    f = contact_force(nx, ny, nz, overlap, ux, uy, uz, xi0, xi1, xi2, p.k_n[si, sj], p.gamma_n[si, sj],
                      p.k_t[si, sj], p.gamma_t[si, sj], p.mu[si, sj], spring_dt, p.clamp_normal)
    return overlap, nx, ny, nz, ax, ay, az, f


@numba.njit(cache=True, inline="always")
def _wall_geometry(p, wall, x, y, z, r):
    if wall == 0:
        if p.has_cylinder:
            return cylinder_contact(x, y, z, r, p.cylinder_radius)
    elif p.has_plate:
        return plate_contact(x, y, z, r, p.orifice_radius)
    return -1.0, 0.0, 0.0, 0.0


@numba.njit(cache=True, inline="always")
def _wall(p, wall, s, r, overlap, nx, ny, nz, v0, v1, v2, w0, w1, w2, xi0, xi1, xi2, spring_dt):
    ax, ay, az, ux, uy, uz = contact_kinematics(nx, ny, nz, overlap, r, 0.0, v0, v1, v2, w0, w1, w2,
                                                0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    f = contact_force(nx, ny, nz, overlap, ux, uy, uz, xi0, xi1, xi2, p.wall_k_n[wall, s],
                      p.wall_gamma_n[wall, s], p.wall_k_t[wall, s], p.wall_gamma_t[wall, s],
                      p.wall_mu[wall, s], spring_dt, p.clamp_normal)
    return ax, ay, az, f


@numba.njit(parallel=True, cache=True)
def kick_drift(st, p, n, half_kicks):
    """``half_kicks`` times v += ½Δt F/m and ω += ½Δt T/I, then drift x and q by Δt.

    Two half kicks (the previous step's second and this step's first) are applied as two
    additions, so a run split into several calls is bitwise the same as one long call.
    Returns (largest squared displacement since the last build, number of centres below the outlet).
    """
    # Arrays written inside prange are bound to locals: Numba drops stores made through a tuple
    # attribute (st.x[i] = ...) inside a parallel loop.
    pos, vel, omega, quat = st.pos, st.vel, st.omega, st.quat
    dt = p.dt
    max_disp2 = 0.0
    below = 0
    for i in prange(n):
        s = st.species[i]
        a = 0.5 * dt * p.inv_mass[s]
        b = 0.5 * dt * p.inv_inertia[s]
        for d in range(3):
            for _ in range(half_kicks):
                vel[i, d] += a * st.force[i, d]
                omega[i, d] += b * st.torque[i, d]
            pos[i, d] += dt * vel[i, d]
        q = advance_quaternion(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3],
                               omega[i, 0], omega[i, 1], omega[i, 2], dt)
        for d in range(4):
            quat[i, d] = q[d]
        dx = pos[i, 0] - st.pos_ref[i, 0]
        dy = pos[i, 1] - st.pos_ref[i, 1]
        dz = pos[i, 2] - st.pos_ref[i, 2]
        max_disp2 = max(max_disp2, dx * dx + dy * dy + dz * dz)
        if pos[i, 2] < p.outlet_z:
            below += 1
    return max_disp2, below


@numba.njit(parallel=True, cache=True)
def half_kick(st, p, n):
    """v += ½Δt F/m, ω += ½Δt T/I (the second half of a step)."""
    vel, omega = st.vel, st.omega
    for i in prange(n):
        s = st.species[i]
        a = 0.5 * p.dt * p.inv_mass[s]
        b = 0.5 * p.dt * p.inv_inertia[s]
        for d in range(3):
            vel[i, d] += a * st.force[i, d]
            omega[i, d] += b * st.torque[i, d]


@numba.njit(parallel=True, cache=True)
def compute_forces(st, p, n, update_history, only_flagged):
    """Total force and torque on every particle from its contacts, walls and gravity.

    With ``update_history`` the tangential springs are advanced by Δt and stored; contacts that
    opened lose their spring. A history row that does not fit is not written at all and its slot
    is flagged in ``row_overflow``; after growing the history, calling again with
    ``only_flagged`` recomputes exactly those rows (their springs are still the old ones).
    Returns the number of rows that did not fit.
    """
    force, torque, row_overflow = st.force, st.torque, st.row_overflow
    hist_partner, hist_xi, hist_count, wall_xi = st.hist_partner, st.hist_xi, st.hist_count, st.wall_xi
    thread_partner, thread_xi = st.thread_partner, st.thread_xi
    hist_cap = hist_partner.shape[1]
    spring_dt = p.dt if update_history else 0.0
    overflow = 0
    for i in prange(n):
        if only_flagged and row_overflow[i] == 0:
            continue
        tid = numba.get_thread_id()
        row = st.ids[i]
        si = st.species[i]
        ri = p.radius[si]
        mi = p.mass[si]
        xi_ = st.pos[i, 0]
        yi_ = st.pos[i, 1]
        zi_ = st.pos[i, 2]
        vi0 = st.vel[i, 0]
        vi1 = st.vel[i, 1]
        vi2 = st.vel[i, 2]
        wi0 = st.omega[i, 0]
        wi1 = st.omega[i, 1]
        wi2 = st.omega[i, 2]
        fx = mi * p.gx
        fy = mi * p.gy
        fz = mi * p.gz
        tx = 0.0
        ty = 0.0
        tz = 0.0
        n_hist = hist_count[row]
        n_new = 0
        for k in range(st.nbr_count[i]):
            j = st.nbr[i, k]
            rs = ri + p.radius[st.species[j]]
            dx = xi_ - st.pos[j, 0]
            dy = yi_ - st.pos[j, 1]
            dz = zi_ - st.pos[j, 2]
            if dx * dx + dy * dy + dz * dz >= rs * rs:
                continue
            partner = st.ids[j]
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for h in range(n_hist):
                if hist_partner[row, h] == partner:
                    s0 = hist_xi[row, h, 0]
                    s1 = hist_xi[row, h, 1]
                    s2 = hist_xi[row, h, 2]
                    break
            _, _, _, _, ax, ay, az, f = _pair(st, p, i, j, vi0, vi1, vi2, wi0, wi1, wi2,
                                              st.vel[j, 0], st.vel[j, 1], st.vel[j, 2],
                                              st.omega[j, 0], st.omega[j, 1], st.omega[j, 2],
                                              s0, s1, s2, spring_dt)
            fx += f[0]
            fy += f[1]
            fz += f[2]
            tx += ay * f[5] - az * f[4]
            ty += az * f[3] - ax * f[5]
            tz += ax * f[4] - ay * f[3]
            thread_partner[tid, n_new] = partner
            thread_xi[tid, n_new, 0] = f[6]
            thread_xi[tid, n_new, 1] = f[7]
            thread_xi[tid, n_new, 2] = f[8]
            n_new += 1

        # Walls: a fixed spring slot per wall; ξ = 0 when not touching.
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        p0 = 0.0
        p1 = 0.0
        p2 = 0.0
        for wall in range(2):
            overlap, nx, ny, nz = _wall_geometry(p, wall, xi_, yi_, zi_, ri)
            if overlap > 0.0:
                ax, ay, az, f = _wall(p, wall, si, ri, overlap, nx, ny, nz, vi0, vi1, vi2, wi0, wi1, wi2,
                                      wall_xi[row, wall, 0], wall_xi[row, wall, 1],
                                      wall_xi[row, wall, 2], spring_dt)
                fx += f[0]
                fy += f[1]
                fz += f[2]
                tx += ay * f[5] - az * f[4]
                ty += az * f[3] - ax * f[5]
                tz += ax * f[4] - ay * f[3]
                if wall == 0:
                    c0, c1, c2 = f[6], f[7], f[8]
                else:
                    p0, p1, p2 = f[6], f[7], f[8]

        force[i, 0] = fx
        force[i, 1] = fy
        force[i, 2] = fz
        torque[i, 0] = tx
        torque[i, 1] = ty
        torque[i, 2] = tz
        if update_history:
            if n_new <= hist_cap:
                for h in range(n_new):
                    hist_partner[row, h] = thread_partner[tid, h]
                    hist_xi[row, h, 0] = thread_xi[tid, h, 0]
                    hist_xi[row, h, 1] = thread_xi[tid, h, 1]
                    hist_xi[row, h, 2] = thread_xi[tid, h, 2]
                hist_count[row] = n_new
                wall_xi[row, 0, 0] = c0
                wall_xi[row, 0, 1] = c1
                wall_xi[row, 0, 2] = c2
                wall_xi[row, 1, 0] = p0
                wall_xi[row, 1, 1] = p1
                wall_xi[row, 1, 2] = p2
                row_overflow[i] = 0
            else:
                row_overflow[i] = 1
                overflow += 1
    return overflow


@numba.njit(parallel=True, cache=True)
def _gather_rows(a, order, buf, n):
    """a[k] ← a[order[k]] for k < n, through ``buf`` (at least as wide as a)."""
    width = a.shape[1]
    for k in prange(n):
        for d in range(width):
            buf[k, d] = a[order[k], d]
    for k in prange(n):
        for d in range(width):
            a[k, d] = buf[k, d]


@numba.njit(parallel=True, cache=True)
def _gather(a, order, buf, n):
    """a[k] ← a[order[k]] for k < n, through ``buf``."""
    for k in prange(n):
        buf[k] = a[order[k]]
    for k in prange(n):
        a[k] = buf[k]


@numba.njit(cache=True)
def permute(st, n):
    """Reorder the first n particle slots so that slot k receives old slot ``order[k]``."""
    for a in (st.pos, st.vel, st.omega, st.force, st.torque, st.quat):
        _gather_rows(a, st.order, st.scratch_f, n)
    for a in (st.species, st.ids, st.cell_of):
        _gather(a, st.order, st.scratch_i, n)


@numba.njit(parallel=True, cache=True)
def rebuild(st, p, n):
    """Sort the particles by cell and rebuild the neighbour list.

    Cells are cubes of edge ≥ 2 r_max + skin over the particles' bounding box, numbered with x
    fastest; a counting sort puts each cell's particles in consecutive slots. A pair (i, j) is a
    neighbour when |x_i − x_j| < r_i + r_j + skin. Returns the largest neighbour count; when it
    exceeds the capacity the list is incomplete and must be rebuilt after growing it.
    """
    lo0 = math.inf
    lo1 = math.inf
    lo2 = math.inf
    hi0 = -math.inf
    hi1 = -math.inf
    hi2 = -math.inf
    for i in prange(n):
        lo0 = min(lo0, st.pos[i, 0])
        lo1 = min(lo1, st.pos[i, 1])
        lo2 = min(lo2, st.pos[i, 2])
        hi0 = max(hi0, st.pos[i, 0])
        hi1 = max(hi1, st.pos[i, 1])
        hi2 = max(hi2, st.pos[i, 2])
    max_cells = st.cell_fill.shape[0]
    h = p.cell_size
    while True:
        nx = int((hi0 - lo0) / h) + 1
        ny = int((hi1 - lo1) / h) + 1
        nz = int((hi2 - lo2) / h) + 1
        if nx * ny * nz <= max_cells:
            break
        h *= 1.25  # a far outlier: coarser cells instead of a bigger table
    n_cells = nx * ny * nz
    inv_h = 1.0 / h
    cell_of, nbr, nbr_count, pos_ref = st.cell_of, st.nbr, st.nbr_count, st.pos_ref
    for i in prange(n):
        cx = min(int((st.pos[i, 0] - lo0) * inv_h), nx - 1)
        cy = min(int((st.pos[i, 1] - lo1) * inv_h), ny - 1)
        cz = min(int((st.pos[i, 2] - lo2) * inv_h), nz - 1)
        cell_of[i] = (cz * ny + cy) * nx + cx

    # Counting sort by cell (serial, O(N + cells)).
    start = st.cell_start
    for c in range(n_cells + 1):
        start[c] = 0
    for i in range(n):
        start[st.cell_of[i] + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = st.cell_fill
    for c in range(n_cells):
        fill[c] = start[c]
    for i in range(n):
        c = st.cell_of[i]
        st.order[fill[c]] = i
        fill[c] += 1
    permute(st, n)

    cap = st.nbr.shape[1]
    skin = p.skin
    most = 0
    for i in prange(n):
        c = st.cell_of[i]
        cx = c % nx
        cy = (c // nx) % ny
        cz = c // (nx * ny)
        ri = p.radius[st.species[i]] + skin
        x0 = st.pos[i, 0]
        x1 = st.pos[i, 1]
        x2 = st.pos[i, 2]
        count = 0
        for gz in range(max(cz - 1, 0), min(cz + 2, nz)):
            for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
                # The cells cx-1..cx+1 of one row are consecutive: one range of slots.
                row = (gz * ny + gy) * nx
                first = start[row + max(cx - 1, 0)]
                last = start[row + min(cx + 1, nx - 1) + 1]
                for j in range(first, last):
                    if j == i:
                        continue
                    cut = ri + p.radius[st.species[j]]
                    d0 = x0 - st.pos[j, 0]
                    d1 = x1 - st.pos[j, 1]
                    d2 = x2 - st.pos[j, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                        if count < cap:
                            nbr[i, count] = j
                        count += 1
        nbr_count[i] = min(count, cap)
        most = max(most, count)
        for d in range(3):
            pos_ref[i, d] = st.pos[i, d]
    return most


@numba.njit(cache=True)
def advance(st, p, n, n_steps, force_rebuild):
    """Run up to ``n_steps`` time steps. Returns (status, steps completed, rebuilds).

    On entry and on DONE/OUTLET the velocities are on-step and the forces belong to the
    positions. NEIGHBOUR_OVERFLOW and HISTORY_OVERFLOW leave the current step unfinished (not
    counted); the caller grows the storage and finishes it.
    """
    skin2 = (0.5 * p.skin) ** 2
    half_kicks = 1
    rebuilds = 0
    for step in range(n_steps):
        max_disp2, below = kick_drift(st, p, n, half_kicks)
        half_kicks = 2
        if force_rebuild or max_disp2 > skin2:
            force_rebuild = False
            rebuilds += 1
            if rebuild(st, p, n) > st.nbr.shape[1]:
                return NEIGHBOUR_OVERFLOW, step, rebuilds
        if compute_forces(st, p, n, True, False) > 0:
            return HISTORY_OVERFLOW, step, rebuilds
        if below > 0 or step == n_steps - 1:
            half_kick(st, p, n)
            return (OUTLET if below > 0 else DONE), step + 1, rebuilds
    return DONE, n_steps, rebuilds


@numba.njit(cache=True)
def count_contacts(st, p, n):
    """Number of touching particle pairs (each once) and of wall contacts."""
    pairs = 0
    walls = 0
    for i in range(n):
        ri = p.radius[st.species[i]]
        for k in range(st.nbr_count[i]):
            j = st.nbr[i, k]
            if st.ids[j] < st.ids[i]:
                continue
            rs = ri + p.radius[st.species[j]]
            d2 = 0.0
            for d in range(3):
                d2 += (st.pos[i, d] - st.pos[j, d]) ** 2
            if d2 < rs * rs:
                pairs += 1
        for wall in range(2):
            if _wall_geometry(p, wall, st.pos[i, 0], st.pos[i, 1], st.pos[i, 2], ri)[0] > 0.0:
                walls += 1
    return pairs, walls


@numba.njit(cache=True)
def _half_step_velocity(st, p, i, back):
    """v_{n+½} and ω_{n+½} of slot i, recovered from the on-step values: v − ½Δt F/m (back = ½)."""
    s = st.species[i]
    a = back * p.dt * p.inv_mass[s]
    b = back * p.dt * p.inv_inertia[s]
    return (st.vel[i, 0] - a * st.force[i, 0], st.vel[i, 1] - a * st.force[i, 1], st.vel[i, 2] - a * st.force[i, 2],
            st.omega[i, 0] - b * st.torque[i, 0], st.omega[i, 1] - b * st.torque[i, 1],
            st.omega[i, 2] - b * st.torque[i, 2])


@numba.njit(cache=True)
def fill_contacts(st, p, n, back, pair_ids, pair_force, pair_point, pair_overlap, pair_spring,
                  wall_ids, wall_force, wall_point, wall_overlap, wall_spring):
    """The contact list at the last force evaluation (the springs as stored, not advanced).

    Pairs once each with id_i < id_j: (id_i, id_j), force on i, contact point, overlap, spring
    (i's view). Walls: (id, wall), force on the particle, contact point, overlap, spring. The forces are re-evaluated with
    the half-step velocities that produced them.
    """
    kp = 0
    kw = 0
    for i in range(n):
        row = st.ids[i]
        s = st.species[i]
        ri = p.radius[s]
        vi = _half_step_velocity(st, p, i, back)
        for k in range(st.nbr_count[i]):
            j = st.nbr[i, k]
            partner = st.ids[j]
            if partner < row:
                continue
            rs = ri + p.radius[st.species[j]]
            d2 = 0.0
            for d in range(3):
                d2 += (st.pos[i, d] - st.pos[j, d]) ** 2
            if d2 >= rs * rs:
                continue
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for h in range(st.hist_count[row]):
                if st.hist_partner[row, h] == partner:
                    s0 = st.hist_xi[row, h, 0]
                    s1 = st.hist_xi[row, h, 1]
                    s2 = st.hist_xi[row, h, 2]
            vj = _half_step_velocity(st, p, j, back)
            overlap, _, _, _, ax, ay, az, f = _pair(st, p, i, j, vi[0], vi[1], vi[2], vi[3], vi[4], vi[5],
                                                    vj[0], vj[1], vj[2], vj[3], vj[4], vj[5], s0, s1, s2, 0.0)
            pair_ids[kp, 0] = row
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
        for wall in range(2):
            overlap, nx, ny, nz = _wall_geometry(p, wall, st.pos[i, 0], st.pos[i, 1], st.pos[i, 2], ri)
            if overlap <= 0.0:
                continue
            ax, ay, az, f = _wall(p, wall, s, ri, overlap, nx, ny, nz, vi[0], vi[1], vi[2], vi[3], vi[4], vi[5],
                                  st.wall_xi[row, wall, 0], st.wall_xi[row, wall, 1], st.wall_xi[row, wall, 2], 0.0)
            wall_ids[kw, 0] = row
            wall_ids[kw, 1] = wall
            for d in range(3):
                wall_force[kw, d] = f[d]
            wall_point[kw, 0] = st.pos[i, 0] + ax
            wall_point[kw, 1] = st.pos[i, 1] + ay
            wall_point[kw, 2] = st.pos[i, 2] + az
            wall_overlap[kw] = overlap
            for d in range(3):
                wall_spring[kw, d] = st.wall_xi[row, wall, d]
            kw += 1


@numba.njit(cache=True)
def forget_contacts(st, particle_ids):
    """Erase every spring of the given ids, and their partners' views of the same contacts."""
    for a in particle_ids:
        for h in range(st.hist_count[a]):
            b = st.hist_partner[a, h]
            w = 0
            for g in range(st.hist_count[b]):
                if st.hist_partner[b, g] != a:
                    st.hist_partner[b, w] = st.hist_partner[b, g]
                    for d in range(3):
                        st.hist_xi[b, w, d] = st.hist_xi[b, g, d]
                    w += 1
            st.hist_count[b] = w
        st.hist_count[a] = 0
        for wall in range(2):
            for d in range(3):
                st.wall_xi[a, wall, d] = 0.0
