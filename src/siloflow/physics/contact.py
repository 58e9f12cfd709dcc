"""The contact law as plain scalar functions (docs/engine.md).

These functions use only arithmetic and :mod:`math`, take and return scalars (tuples), and each
backend compiles the very same source: ``numba.njit`` for the CPU, ``numba.cuda.jit(device=True)``
for the GPU. :func:`compile_contact` does that for a backend and returns the two functions its
loops call, :func:`pair_contact` and :func:`wall_contact`, so the glue between geometry and law is
written once. Vectors are passed as their three components.

The law of a contact is a row of ``LAW_COLUMNS`` numbers (one table layout for both devices, made
by :class:`siloflow.physics.parameters.ContactTable`) and the model id ``LINEAR`` or
``HERTZ_MINDLIN``; :func:`law_at` turns them into the stiffnesses and dampings at overlap δ.

Conventions: for a contact of particle i with body j (a particle or a wall), the unit normal
n points from j to i, the overlap δ > 0, and every force returned acts on i.
"""

import math

#: Contact models (``Material.contact_model``).
LINEAR = 0
HERTZ_MINDLIN = 1
CONTACT_MODELS = {"linear": LINEAR, "hertz_mindlin": HERTZ_MINDLIN}
#: Columns of a law row. Linear: k_n (N/m), γ_n (kg/s), k_t (N/m), γ_t (kg/s), μ. Hertz–Mindlin:
#: the same quantities divided by √δ (stiffnesses, N/m^1.5) and by δ^¼ (dampings, kg/(s m^¼)).
K_N, GAMMA_N, K_T, GAMMA_T, MU = range(5)
LAW_COLUMNS = 5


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
                  k_n, gamma_n, k_t, gamma_t, mu, spring_dt, clamp_normal, spring_cap):
    """Spring-dashpot normal force and tangential spring with Coulomb friction on i.

    Normal (paper eq. 9 as docs/engine.md reads it): F_n = (k_n δ − γ_n v_rel·n) n, optionally clamped
    at zero. Tangential: the stored spring ξ (m) is first rotated into the current tangent plane
    (normal part removed, former length kept), then advanced, ξ ← ξ + v_t spring_dt, with
    v_t = v_rel − (v_rel·n) n; F_t = −k_t ξ − γ_t v_t. Coulomb's cap, without ``spring_cap``
    (docs/engine.md): if |F_t| > μ |F_n|, F_t is scaled to μ |F_n| and ξ reset to −(F_t + γ_t v_t)/k_t so
    that the spring agrees with the capped force. With ``spring_cap`` (as LIGGGHTS caps it): if
    the spring's force |k_t ξ| ≥ μ |F_n|, F_t = μ |F_n| along −ξ, undamped, and ξ = −F_t/k_t. The
    second keeps ξ bounded where k_t and γ_t vanish with δ (Hertz–Mindlin: the first would make
    ξ ∝ δ^{−1/4} at the first touch).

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
    ft_max = mu * abs(fn)
    if spring_cap:
        ftx = -k_t * sx
        fty = -k_t * sy
        ftz = -k_t * sz
        fs2 = ftx * ftx + fty * fty + ftz * ftz
        # a spring left at the cap (to rounding) still slips: re-evaluating a stored spring
        # (spring_dt = 0) then gives the force of the step that stored it
        if fs2 > ft_max * ft_max * (1.0 - 1e-12):
            cap = ft_max / math.sqrt(fs2)
            ftx *= cap
            fty *= cap
            ftz *= cap
            inv_k_t = -1.0 / k_t  # one division, not three (a sliding contact takes this branch)
            sx = ftx * inv_k_t
            sy = fty * inv_k_t
            sz = ftz * inv_k_t
        else:
            ftx -= gamma_t * vtx
            fty -= gamma_t * vty
            ftz -= gamma_t * vtz
        return (fn * nx + ftx, fn * ny + fty, fn * nz + ftz, ftx, fty, ftz, sx, sy, sz)

    ftx = -k_t * sx - gamma_t * vtx
    fty = -k_t * sy - gamma_t * vty
    ftz = -k_t * sz - gamma_t * vtz

    ft2 = ftx * ftx + fty * fty + ftz * ftz
    if ft2 > ft_max * ft_max:
        cap = ft_max / math.sqrt(ft2)
        ftx *= cap
        fty *= cap
        ftz *= cap
        if k_t > 0.0:
            inv_k_t = -1.0 / k_t  # (as above)
            sx = (ftx + gamma_t * vtx) * inv_k_t
            sy = (fty + gamma_t * vty) * inv_k_t
            sz = (ftz + gamma_t * vtz) * inv_k_t
        else:
            sx = 0.0
            sy = 0.0
            sz = 0.0

    return (fn * nx + ftx, fn * ny + fty, fn * nz + ftz, ftx, fty, ftz, sx, sy, sz)


def law_at(model, law, overlap):
    """(k_n, γ_n, k_t, γ_t, μ) of a law row at overlap δ (m).

    Linear: the row itself. Hertz–Mindlin: k_n = K_n √δ, k_t = K_t √δ, γ_n = Γ_n δ^¼, γ_t = Γ_t δ^¼,
    so that F_n = K_n δ^{3/2} − Γ_n δ^¼ v_n, the damping of Tsuji et al. (1992) (see
    :func:`siloflow.physics.parameters.hertz_mindlin_law`).
    """
    if model == HERTZ_MINDLIN:
        root = math.sqrt(overlap)
        quarter = math.sqrt(root)
        return law[K_N] * root, law[GAMMA_N] * quarter, law[K_T] * root, law[GAMMA_T] * quarter, law[MU]
    return law[K_N], law[GAMMA_N], law[K_T], law[GAMMA_T], law[MU]


def compile_contact(jit, glue=None):
    """:func:`pair_contact` and :func:`wall_contact` compiled with ``glue`` (default ``jit``), the
    functions they call with ``jit`` (``numba.njit`` or ``numba.cuda.jit(device=True)``)."""
    kinematics = jit(contact_kinematics)
    force = jit(contact_force)
    coefficients = jit(law_at)

    def pair_contact(model, law, dx, dy, dz, d2, ri, rj, vi0, vi1, vi2, wi0, wi1, wi2, vj0, vj1, vj2,
                     wj0, wj1, wj2, xi0, xi1, xi2, spring_dt, clamp):
        """Contact of sphere i with sphere j, given x_i − x_j = (dx, dy, dz) and d2 = |x_i − x_j|² <
        (r_i + r_j)²: n = (x_i − x_j)/d, δ = r_i + r_j − d. Returns (δ, n_x, n_y, n_z, a_ix, a_iy,
        a_iz, f) with a_i i's lever arm and f the :func:`contact_force` tuple."""
        d = math.sqrt(d2)
        inv_d = 1.0 / d
        nx = dx * inv_d
        ny = dy * inv_d
        nz = dz * inv_d
        overlap = ri + rj - d
        ax, ay, az, ux, uy, uz = kinematics(nx, ny, nz, overlap, ri, rj, vi0, vi1, vi2, wi0, wi1, wi2,
                                            vj0, vj1, vj2, wj0, wj1, wj2)
        k_n, gamma_n, k_t, gamma_t, mu = coefficients(model, law, overlap)
        f = force(nx, ny, nz, overlap, ux, uy, uz, xi0, xi1, xi2, k_n, gamma_n, k_t, gamma_t, mu, spring_dt,
                  clamp, model == HERTZ_MINDLIN)
        return overlap, nx, ny, nz, ax, ay, az, f

    def wall_contact(model, law, overlap, nx, ny, nz, r, v0, v1, v2, w0, w1, w2, xi0, xi1, xi2, spring_dt,
                     clamp):
        """Contact of a sphere of radius r with a wall at rest, given the overlap and the normal
        from :func:`siloflow.geometry.silo.wall_geometry`. Returns (a_x, a_y, a_z, f)."""
        ax, ay, az, ux, uy, uz = kinematics(nx, ny, nz, overlap, r, 0.0, v0, v1, v2, w0, w1, w2,
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        k_n, gamma_n, k_t, gamma_t, mu = coefficients(model, law, overlap)
        f = force(nx, ny, nz, overlap, ux, uy, uz, xi0, xi1, xi2, k_n, gamma_n, k_t, gamma_t, mu, spring_dt,
                  clamp, model == HERTZ_MINDLIN)
        return ax, ay, az, f

    glue = glue or jit
    return glue(pair_contact), glue(wall_contact)
