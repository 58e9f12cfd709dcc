"""A slow, obviously-correct float64 DEM written straight from docs/engine.md, for testing only.

All pairs are tested (O(N²)); contacts are handled one by one with NumPy vectors; springs live
in dictionaries keyed by particle ids. Nothing here is shared with the package's kernels.
"""

from __future__ import annotations

import numpy as np

WALLS = ("cylinder", "plate", "cone")
INF = np.inf


def wall_segments(silo):
    """The walls in the meridian plane (ρ, z): (wall id, start, end, start is an edge, end is an
    edge). A contact counts where the closest point is inside a segment, or at an end that is an
    edge (the orifice rim, convex); at any other end (a concave junction) the neighbouring face
    takes it."""
    out = []
    radius, hole = silo.cylinder_radius, silo.orifice_radius
    if silo.hopper_half_angle > 0:
        height = (radius - hole) / np.tan(np.radians(silo.hopper_half_angle))
        out.append((0, (radius, height), (radius, INF), False, False))
        out.append((2, (hole, 0.0), (radius, height), silo.orifice_open, False))
        if not silo.orifice_open:
            out.append((1, (0.0, 0.0), (hole, 0.0), False, False))
        return out
    if radius is not None:
        out.append((0, (radius, -INF), (radius, INF), False, False))
    if silo.plate:
        start = hole if silo.orifice_open else 0.0
        out.append((1, (start, 0.0), (INF, 0.0), True, False))
    return out


def closest_on_segment(point, start, end):
    """(closest point, 'inside' | 'start' | 'end') of a segment in the plane (ends may be infinite)."""
    point, start, end = (np.array(v, dtype=float) for v in (point, start, end))
    if np.isinf(start).any() or np.isinf(end).any():  # a half-line or a line, axis-aligned
        axis = 0 if start[0] != end[0] else 1
        lo, hi = sorted((start[axis], end[axis]))
        closest = point.copy()
        closest[1 - axis] = start[1 - axis]
        if point[axis] < lo:
            closest[axis] = lo
            return closest, ("start" if start[axis] == lo else "end")
        if point[axis] > hi:
            closest[axis] = hi
            return closest, ("end" if end[axis] == hi else "start")
        return closest, "inside"
    direction = end - start
    t = np.dot(point - start, direction) / np.dot(direction, direction)
    if t < 0:
        return start, "start"
    if t > 1:
        return end, "end"
    return start + t * direction, "inside"


def wall_contacts(x, r, silo):
    """List of (wall id, overlap, unit normal) for a particle at x with radius r."""
    out = []
    rho = np.hypot(x[0], x[1])
    if rho == 0:
        raise ValueError("a centre on the axis has no azimuth")
    radial = np.array([x[0], x[1], 0.0]) / rho
    for wall, start, end, start_edge, end_edge in wall_segments(silo):
        (c_rho, c_z), where = closest_on_segment((rho, x[2]), start, end)
        if (where == "start" and not start_edge) or (where == "end" and not end_edge):
            continue
        if wall == 0:  # the cylinder is one-sided: a centre beyond it is pushed back in
            if r - (c_rho - rho) > 0:
                out.append((wall, r - (c_rho - rho), -radial))
            continue
        branch = x - (c_rho * radial + np.array([0.0, 0.0, c_z]))
        dist = np.linalg.norm(branch)
        if 0 < dist < r:
            out.append((wall, r - dist, branch / dist))
    return out


def hertz_mindlin(overlap, r_eff, m_eff, youngs, poisson, restitution):
    """(k_n, γ_n, k_t, γ_t) of Hertz–Mindlin at overlap δ, from the material (LIGGGHTS's `hertz`)."""
    e_star = youngs / (2 * (1 - poisson**2))
    g_star = youngs / (2 * (1 + poisson)) / (2 * (2 - poisson))
    beta = np.log(restitution) / np.sqrt(np.log(restitution) ** 2 + np.pi**2)
    s_n = 2 * e_star * np.sqrt(r_eff * overlap)
    s_t = 8 * g_star * np.sqrt(r_eff * overlap)
    k_n = 4 / 3 * e_star * np.sqrt(r_eff * overlap)
    damping = -2 * np.sqrt(5 / 6) * beta
    return k_n, damping * np.sqrt(s_n * m_eff), s_t, damping * np.sqrt(s_t * m_eff)


def contact(n, overlap, r_i, r_j, v_i, w_i, v_j, w_j, spring, k_n, g_n, k_t, g_t, mu, spring_dt, clamp,
            spring_cap=False):
    """One contact as docs/engine.md states it (``spring_cap``: Coulomb's cap on the spring force alone, as
    LIGGGHTS's `tangential_history`). Returns (force on i, tangential force, lever arm, spring)."""
    c_minus_xi = -(r_i - overlap / 2) * n
    c_minus_xj = (r_j - overlap / 2) * n
    v_rel = (v_i + np.cross(w_i, c_minus_xi)) - (v_j + np.cross(w_j, c_minus_xj))
    v_n = np.dot(v_rel, n) * n
    v_t = v_rel - v_n
    f_n = k_n * overlap * n - g_n * v_n
    if clamp and np.dot(f_n, n) < 0:
        f_n = np.zeros(3)
    length = np.linalg.norm(spring)
    spring = spring - np.dot(spring, n) * n
    if np.linalg.norm(spring) > 0:
        spring = spring * length / np.linalg.norm(spring)
    spring = spring + v_t * spring_dt
    limit = mu * np.linalg.norm(f_n)
    if spring_cap:
        f_t = -k_t * spring
        if np.linalg.norm(f_t) > limit * (1 - 1e-12):  # at the cap to rounding: slipping
            f_t = limit * f_t / np.linalg.norm(f_t)
            return f_n + f_t, f_t, c_minus_xi, -f_t / k_t
        f_t = f_t - g_t * v_t
        return f_n + f_t, f_t, c_minus_xi, spring
    f_t = -k_t * spring - g_t * v_t
    if np.linalg.norm(f_t) > limit:
        f_t = limit * f_t / np.linalg.norm(f_t)
        spring = -(f_t + g_t * v_t) / k_t if k_t > 0 else np.zeros(3)
    return f_n + f_t, f_t, c_minus_xi, spring


def forces(sys, pos, vel, omega, springs, wall_springs, update=True):
    """Forces, torques, new springs and the contact list.

    ``sys`` holds: ids, species, radius (per species), mass (per species), tables k_n … mu (S, S)
    and wall_k_n … wall_mu (walls, S) used by the linear law, gravity, dt, clamp, silo (the walls),
    and for Hertz–Mindlin (``hertz`` true) the material: youngs, poisson, restitution.
    """

    def law(prefix, row, column, overlap, r_eff, m_eff):
        mu = sys[prefix + "mu"][row, column]
        if sys["hertz"]:
            return (*hertz_mindlin(overlap, r_eff, m_eff, sys["youngs"], sys["poisson"], sys["restitution"]), mu)
        return (*(sys[prefix + k][row, column] for k in ("k_n", "gamma_n", "k_t", "gamma_t")), mu)

    n = len(pos)
    spring_dt = sys["dt"] if update else 0.0
    r = sys["radius"][sys["species"]]
    m = sys["mass"][sys["species"]]
    force = m[:, None] * np.asarray(sys["gravity"])[None, :]
    torque = np.zeros((n, 3))
    new_springs, new_wall_springs, pairs, walls = {}, {}, [], []
    ids = sys["ids"]
    for i in range(n):
        for j in range(i + 1, n):
            branch = pos[i] - pos[j]
            dist = np.linalg.norm(branch)
            if dist >= r[i] + r[j]:
                continue
            nrm = branch / dist
            overlap = r[i] + r[j] - dist
            si, sj = sys["species"][i], sys["species"][j]
            key = (ids[i], ids[j])
            params = law("", si, sj, overlap, r[i] * r[j] / (r[i] + r[j]), m[i] * m[j] / (m[i] + m[j]))
            f, f_t, arm_i, s = contact(nrm, overlap, r[i], r[j], vel[i], omega[i], vel[j], omega[j],
                                       springs.get(key, np.zeros(3)), *params, spring_dt, sys["clamp"], sys["hertz"])
            arm_j = (r[j] - overlap / 2) * nrm
            force[i] += f
            force[j] -= f
            torque[i] += np.cross(arm_i, f_t)
            torque[j] += np.cross(arm_j, -f_t)
            new_springs[key] = s
            pairs.append((ids[i], ids[j], f, pos[i] + arm_i, overlap, s))
        for wall, overlap, nrm in wall_contacts(pos[i], r[i], sys["silo"]):
            params = law("wall_", wall, sys["species"][i], overlap, r[i], m[i])
            key = (ids[i], wall)
            f, f_t, arm_i, s = contact(nrm, overlap, r[i], 0.0, vel[i], omega[i], np.zeros(3), np.zeros(3),
                                       wall_springs.get(key, np.zeros(3)), *params, spring_dt, sys["clamp"],
                                       sys["hertz"])
            force[i] += f
            torque[i] += np.cross(arm_i, f_t)
            new_wall_springs[key] = s
            walls.append((ids[i], wall, f, pos[i] + arm_i, overlap, s))
    if not update:
        new_springs, new_wall_springs = springs, wall_springs
    return force, torque, new_springs, new_wall_springs, pairs, walls


class ReferenceDEM:
    """Velocity Verlet (and the same half kicks on ω) driven by :func:`forces`."""

    def __init__(self, sys, pos, vel, omega):
        self.sys = sys
        self.pos, self.vel, self.omega = (np.array(a, dtype=float) for a in (pos, vel, omega))
        self.springs, self.wall_springs = {}, {}
        s = sys["species"]
        self.mass = sys["mass"][s][:, None]
        self.inertia = (0.4 * sys["mass"] * sys["radius"] ** 2)[s][:, None]
        self.force, self.torque, *_ = forces(sys, self.pos, self.vel, self.omega, {}, {}, update=False)
        self.pairs, self.walls = [], []

    def step(self):
        dt = self.sys["dt"]
        self.vel += 0.5 * dt * self.force / self.mass
        self.omega += 0.5 * dt * self.torque / self.inertia
        self.pos += dt * self.vel
        (self.force, self.torque, self.springs, self.wall_springs,
         self.pairs, self.walls) = forces(self.sys, self.pos, self.vel, self.omega, self.springs, self.wall_springs)
        self.vel += 0.5 * dt * self.force / self.mass
        self.omega += 0.5 * dt * self.torque / self.inertia


def system_of(engine):
    """The reference's description of an engine's system (tables, walls, ids)."""
    t = engine.table
    sys = {k: getattr(t, k) for k in ("k_n", "gamma_n", "k_t", "gamma_t", "mu", "wall_k_n", "wall_gamma_n",
                                      "wall_k_t", "wall_gamma_t", "wall_mu")}
    p, material = engine.parameters, engine.material
    sys.update(ids=engine.ids, species=engine.species, radius=engine.species_table.radii,
               mass=engine.species_table.mass, gravity=(p.gx, p.gy, p.gz), dt=engine.dt, clamp=p.clamp_normal,
               silo=engine.walls, hertz=material.contact_model == "hertz_mindlin", youngs=material.youngs_modulus,
               poisson=material.poisson_ratio, restitution=material.restitution)
    return sys
