"""The contact law as plain scalar functions (SPEC §2).

These functions use only arithmetic and :mod:`math`, take and return scalars (tuples), and call
nothing else, so each backend compiles the very same source: ``numba.njit`` for the CPU,
``numba.cuda.jit(device=True)`` for the GPU. Vectors are passed as their three components.

Conventions: for a contact of particle i with body j (a particle or a wall), the unit normal
n points from j to i, the overlap δ > 0, and every force returned acts on i.
"""

import math


def contact_kinematics(nx, ny, nz, overlap, radius_i, radius_j,
                       vix, viy, viz, wix, wiy, wiz, vjx, vjy, vjz, wjx, wjy, wjz):
    """Lever arm of i and relative velocity at the contact point.

    The contact point is the middle of the overlap, c = x_i − (r_i − δ/2) n, so the lever arms
    are a_i = c − x_i = −(r_i − δ/2) n and a_j = c − x_j = (r_j − δ/2) n (each particle its own).
    v_rel = (v_i + ω_i × a_i) − (v_j + ω_j × a_j)  (m/s). For a wall pass v_j = ω_j = 0.

    Returns (a_ix, a_iy, a_iz, v_rel_x, v_rel_y, v_rel_z).
    """
    arm_i = -(radius_i - 0.5 * overlap)
    arm_j = radius_j - 0.5 * overlap
    aix = arm_i * nx
    aiy = arm_i * ny
    aiz = arm_i * nz
    ajx = arm_j * nx
    ajy = arm_j * ny
    ajz = arm_j * nz
    ux = vix + (wiy * aiz - wiz * aiy) - (vjx + (wjy * ajz - wjz * ajy))
    uy = viy + (wiz * aix - wix * aiz) - (vjy + (wjz * ajx - wjx * ajz))
    uz = viz + (wix * aiy - wiy * aix) - (vjz + (wjx * ajy - wjy * ajx))
    return aix, aiy, aiz, ux, uy, uz


def contact_force(nx, ny, nz, overlap, vrx, vry, vrz, xix, xiy, xiz,
                  k_n, gamma_n, k_t, gamma_t, mu, spring_dt, clamp_normal):
    """Linear spring-dashpot normal force and tangential spring with Coulomb friction on i.

    Normal (paper eq. 9 with SPEC's reading): F_n = (k_n δ − γ_n v_rel·n) n, optionally clamped
    at zero. Tangential: the stored spring ξ (m) is first rotated into the current tangent plane
    (normal part removed, former length kept), then advanced, ξ ← ξ + v_t spring_dt, with
    v_t = v_rel − (v_rel·n) n; F_t = −k_t ξ − γ_t v_t. If |F_t| > μ |F_n|, F_t is scaled to
    μ |F_n| and ξ reset to −(F_t + γ_t v_t)/k_t so that the spring agrees with the capped force.

    ``spring_dt`` is Δt in a time step and 0 to evaluate the force of a stored spring without
    advancing it. Units: k in N/m, γ in kg/s, forces in N.

    Returns (F_x, F_y, F_z, F_tx, F_ty, F_tz, ξ_x, ξ_y, ξ_z): the total force on i, its tangential
    part (for the torque a_i × F_t), and the new spring.
    """
    vn = vrx * nx + vry * ny + vrz * nz
    fn = k_n * overlap - gamma_n * vn
    if clamp_normal and fn < 0.0:
        fn = 0.0
    vtx = vrx - vn * nx
    vty = vry - vn * ny
    vtz = vrz - vn * nz

    # Rotate the spring into the tangent plane of the current normal, keeping its length.
    xi_n = xix * nx + xiy * ny + xiz * nz
    old_len2 = xix * xix + xiy * xiy + xiz * xiz
    px = xix - xi_n * nx
    py = xiy - xi_n * ny
    pz = xiz - xi_n * nz
    new_len2 = px * px + py * py + pz * pz
    if new_len2 > 0.0:
        scale = math.sqrt(old_len2 / new_len2)
        px *= scale
        py *= scale
        pz *= scale
    else:
        px = 0.0
        py = 0.0
        pz = 0.0

    sx = px + vtx * spring_dt
    sy = py + vty * spring_dt
    sz = pz + vtz * spring_dt
    ftx = -k_t * sx - gamma_t * vtx
    fty = -k_t * sy - gamma_t * vty
    ftz = -k_t * sz - gamma_t * vtz

    ft2 = ftx * ftx + fty * fty + ftz * ftz
    ft_max = mu * abs(fn)
    if ft2 > ft_max * ft_max:
        cap = ft_max / math.sqrt(ft2)
        ftx *= cap
        fty *= cap
        ftz *= cap
        if k_t > 0.0:
            sx = -(ftx + gamma_t * vtx) / k_t
            sy = -(fty + gamma_t * vty) / k_t
            sz = -(ftz + gamma_t * vtz) / k_t
        else:
            sx = 0.0
            sy = 0.0
            sz = 0.0

    return (fn * nx + ftx, fn * ny + fty, fn * nz + ftz, ftx, fty, ftz, sx, sy, sz)
