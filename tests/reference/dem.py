"""A slow, obviously-correct float64 DEM written straight from SPEC §2–4, for testing only.

All pairs are tested (O(N²)); contacts are handled one by one with NumPy vectors; springs live
in dictionaries keyed by particle ids. Nothing here is shared with the package's kernels.
"""

from __future__ import annotations

import numpy as np

WALLS = ("cylinder", "plate")


def wall_contacts(x, r, cylinder_radius, orifice_radius, plate):
    """List of (wall id, overlap, unit normal) for a particle at x with radius r."""
    out = []
    rho = np.hypot(x[0], x[1])
    if cylinder_radius is not None and rho > 0:
        overlap = r - (cylinder_radius - rho)
        if overlap > 0:
            out.append((0, overlap, -np.array([x[0], x[1], 0.0]) / rho))
    if plate:
        if rho >= orifice_radius:
            closest = np.array([x[0], x[1], 0.0])
        elif rho > 0:
            closest = np.array([x[0], x[1], 0.0]) * orifice_radius / rho
        else:
            closest = None
        if closest is not None:
            branch = x - closest
            dist = np.linalg.norm(branch)
            if 0 < dist < r:
                out.append((1, r - dist, branch / dist))
    return out


def contact(n, overlap, r_i, r_j, v_i, w_i, v_j, w_j, spring, k_n, g_n, k_t, g_t, mu, spring_dt, clamp):
    """One contact as SPEC §2 states it. Returns (force on i, tangential force, lever arm, spring)."""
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
    f_t = -k_t * spring - g_t * v_t
    limit = mu * np.linalg.norm(f_n)
    if np.linalg.norm(f_t) > limit:
        f_t = limit * f_t / np.linalg.norm(f_t)
        spring = -(f_t + g_t * v_t) / k_t if k_t > 0 else np.zeros(3)
    return f_n + f_t, f_t, c_minus_xi, spring


def forces(sys, pos, vel, omega, springs, wall_springs, update=True):
    """Forces, torques, new springs and the contact list.

    ``sys`` holds: ids, species, radius (per species), mass (per species), tables k_n … mu (S, S)
    and wall_k_n … wall_mu (2, S), gravity, dt, clamp, cylinder_radius, orifice_radius, plate.
    """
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
            params = [sys[k][si, sj] for k in ("k_n", "gamma_n", "k_t", "gamma_t", "mu")]
            f, f_t, arm_i, s = contact(nrm, overlap, r[i], r[j], vel[i], omega[i], vel[j], omega[j],
                                       springs.get(key, np.zeros(3)), *params, spring_dt, sys["clamp"])
            arm_j = (r[j] - overlap / 2) * nrm
            force[i] += f
            force[j] -= f
            torque[i] += np.cross(arm_i, f_t)
            torque[j] += np.cross(arm_j, -f_t)
            new_springs[key] = s
            pairs.append((ids[i], ids[j], f, pos[i] + arm_i, overlap, s))
        for wall, overlap, nrm in wall_contacts(pos[i], r[i], sys["cylinder_radius"], sys["orifice_radius"],
                                                sys["plate"]):
            s_i = sys["species"][i]
            params = [sys["wall_" + k][wall, s_i] for k in ("k_n", "gamma_n", "k_t", "gamma_t", "mu")]
            key = (ids[i], wall)
            f, f_t, arm_i, s = contact(nrm, overlap, r[i], 0.0, vel[i], omega[i], np.zeros(3), np.zeros(3),
                                       wall_springs.get(key, np.zeros(3)), *params, spring_dt, sys["clamp"])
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
    p = engine._params
    sys.update(ids=engine.ids, species=engine.species, radius=engine.species_table.radii,
               mass=engine.species_table.mass, gravity=(p.gx, p.gy, p.gz), dt=engine.dt, clamp=p.clamp_normal,
               cylinder_radius=p.cylinder_radius if p.has_cylinder else None, orifice_radius=p.orifice_radius,
               plate=p.has_plate)
    return sys
