"""Compiled accumulation of the primary coarse-grained fields of one snapshot onto a grid.

Parallel over grid rows (one z value each): a row gathers the particles and branches whose support
reaches it (they are sorted by height, so a binary search finds them) and adds their contributions
to its own points only, so threads never write to the same memory and need no atomics. The cost
is proportional to (particles + branches × nodes) × grid points inside the kernel's support.

Channels of ``out[point, channel]`` (``CHANNELS``) and of ``out_species[point·S + species, channel]``
(``PARTIAL_CHANNELS``), points numbered with z slowest; vectors and tensors are in the grid's basis — (x, y, z) for a Cartesian
grid, (r, θ, z) of the evaluation point for an axisymmetric one; tensors row-major, first index the
force (or velocity) component, second the branch (or velocity) component.

The ``kinetic_stress`` channels (and ``partial_kinetic_stress`` per species) hold the snapshot's
own kinetic stresses, which are not linear in the particles: σ^k = −(K − P⊗P/ρ) with this
snapshot's ρ, P, K. On a Cartesian grid they follow from the other channels point by point
(``siloflow.cg.fields.accumulate_frame``); on an (r, z) grid :func:`accumulate_kinetic_axisymmetric`
forms them at points spread around each ring and averages them over the ring.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .kernels import GAUSSIAN, NODE_COUNTS, kernel_value, quadrature_rule, ring_moments, segment_integral

CHANNELS = {"density": 0, "solid_fraction": 1, "momentum": slice(2, 5), "momentum_flux": slice(5, 14),
            "contact_stress": slice(14, 23), "wall_force_density": slice(23, 26), "kinetic_stress": slice(26, 35)}
N_CHANNELS = 35
PARTIAL_CHANNELS = {"density": 0, "solid_fraction": 1, "momentum": slice(2, 5), "momentum_flux": slice(5, 14),
                    "partial_kinetic_stress": slice(14, 23)}
N_PARTIAL_CHANNELS = 23
_MOMENTUM, _FLUX, _STRESS, _WALL, _KINETIC = 2, 5, 14, 23, 26
_PARTIAL_KINETIC = 14
EMPTY_SOLID_FRACTION = 1e-6  # below this solid fraction the velocity field is set to 0


@nb.njit(cache=True, inline="always")
def _window(sorted_z, lo, hi):
    return np.searchsorted(sorted_z, lo, side="left"), np.searchsorted(sorted_z, hi, side="right")


@nb.njit(cache=True, inline="always")
def _ring_rows(r_grid, point, z, h2):
    """For a point source at ``point`` seen from the grid row at height z: dz = z − z_p, its ρ,
    cos α, sin α, and the radii [lo, hi) of the row within the support h."""
    dz = z - point[2]
    reach = math.sqrt(max(h2 - dz * dz, 0.0))
    rho, ca, sa = _basis(point[0], point[1])
    lo, hi = _window(r_grid, rho - reach, rho + reach)
    return dz, rho, ca, sa, lo, hi


@nb.njit(cache=True, inline="always")
def _basis(x, y):
    """ρ, cos α, sin α of the point (x, y); on the z axis any basis works (M₁ = M₂ = 0 there)."""
    rho = math.sqrt(x * x + y * y)
    if rho == 0.0:
        return 0.0, 1.0, 0.0
    return rho, x / rho, y / rho


@nb.njit(cache=True, inline="always")
def _add_ring_products(target, index, base, rr, tt, rt, tr, rz, tz, zr, zt, zz, m0, m1, m2, scale):
    """Ring average of scale·f⊗b in the cylindrical basis of the ring, from the products of f and b
    in the basis of the source point (rr = f_r b_r, rt = f_r b_θ, …): the odd moments of the even
    kernel vanish, cos² → (M₀+M₂)/2, sin² → (M₀−M₂)/2."""
    cc = 0.5 * (m0 + m2) * scale
    ss = 0.5 * (m0 - m2) * scale
    c1 = m1 * scale
    c0 = m0 * scale
    target[index, base + 0] += rr * cc + tt * ss
    target[index, base + 1] += rt * cc - tr * ss
    target[index, base + 2] += rz * c1
    target[index, base + 3] += tr * cc - rt * ss
    target[index, base + 4] += rr * ss + tt * cc
    target[index, base + 5] += tz * c1
    target[index, base + 6] += zr * c1
    target[index, base + 7] += zt * c1
    target[index, base + 8] += zz * c0


@nb.njit(cache=True, inline="always")
def _add_ring_tensor(target, index, base, fr, ft, fz, br, bt, bz, m0, m1, m2, scale):
    """:func:`_add_ring_products` of f and b (each in the basis of the source point)."""
    _add_ring_products(target, index, base, fr * br, ft * bt, fr * bt, ft * br, fr * bz, ft * bz, fz * br, fz * bt,
                       fz * bz, m0, m1, m2, scale)


@nb.njit(cache=True, inline="always")
def _add_particle(target, index, m, volume, v1, v2, v3, m0, m1, m2):
    """A particle's density, volume, momentum and momentum flux with ring moments M₀, M₁, M₂
    (on a Cartesian grid all three are φ, and the ring formulas reduce to the plain products)."""
    target[index, 0] += m * m0
    target[index, 1] += volume * m0
    target[index, _MOMENTUM + 0] += m * v1 * m1
    target[index, _MOMENTUM + 1] += m * v2 * m1
    target[index, _MOMENTUM + 2] += m * v3 * m0
    _add_ring_tensor(target, index, _FLUX, v1, v2, v3, v1, v2, v3, m0, m1, m2, m)


_SAMPLES = 7  # samples along a branch to bracket where it enters and leaves a ring's support


@nb.njit(cache=True)
def _ring_gap(r, z, sx, sy, sz, bx, by, bz, s, h2):
    """(distance from the ring (r, z) to the branch point at s)² − h²: negative inside the support."""
    x = sx - s * bx
    y = sy - s * by
    dr = r - math.sqrt(x * x + y * y)
    dz = z - (sz - s * bz)
    return dr * dr + dz * dz - h2


@nb.njit(cache=True)
def _support_intervals(r, z, sx, sy, sz, bx, by, bz, h2, intervals, samples):
    """The parts of s ∈ [0, 1] where the branch is inside the support of the ring (r, z), written
    as (start, end) pairs into ``intervals``; returns their number. The ends are bracketed on
    _SAMPLES points and found by the Illinois variant of regula falsi, so the kernel's jump at the
    edge of its support falls on an end of a quadrature interval, not inside it (an interval
    narrower than the sampling may be missed; it holds at most e^(−κ²/2) of the peak). ``samples``
    holds ρ(s) and (z − z(s))² at the _SAMPLES points (:func:`_branch_samples`), which do not depend on r."""
    count = 0
    previous = (r - samples[0, 0]) ** 2 + samples[0, 1] - h2
    inside_from = 0.0 if previous < 0.0 else -1.0
    for k in range(1, _SAMPLES):
        s_hi = k / (_SAMPLES - 1)
        current = (r - samples[k, 0]) ** 2 + samples[k, 1] - h2
        if (previous < 0.0) != (current < 0.0):
            a, fa, b, fb = s_hi - 1.0 / (_SAMPLES - 1), previous, s_hi, current
            side = 0
            root = b
            for _ in range(60):
                previous_root = root
                root = (a * fb - b * fa) / (fb - fa)
                f_root = _ring_gap(r, z, sx, sy, sz, bx, by, bz, root, h2)
                if f_root == 0.0 or abs(root - previous_root) < 1e-12:
                    break
                if (f_root < 0.0) == (fa < 0.0):
                    a, fa = root, f_root
                    if side == -1:
                        fb *= 0.5
                    side = -1
                else:
                    b, fb = root, f_root
                    if side == 1:
                        fa *= 0.5
                    side = 1
            if current < 0.0:
                inside_from = root
            else:
                intervals[2 * count] = inside_from
                intervals[2 * count + 1] = root
                count += 1
                inside_from = -1.0
        previous = current
    if inside_from >= 0.0:
        intervals[2 * count] = inside_from
        intervals[2 * count + 1] = 1.0
        count += 1
    return count


@nb.njit(cache=True)
def _branch_samples(z, sx, sy, sz, bx, by, bz, samples):
    """ρ(s) and (z − z(s))² at the _SAMPLES points s = k/(_SAMPLES − 1) of a branch, seen from the row z."""
    for k in range(_SAMPLES):
        s = k / (_SAMPLES - 1)
        x = sx - s * bx
        y = sy - s * by
        samples[k, 0] = math.sqrt(x * x + y * y)
        samples[k, 1] = (z - (sz - s * bz)) ** 2


_MAX_NODES = int(NODE_COUNTS.max())
_NODE_COLUMNS = 12  # ρ, z − z_q, weight, then the nine products of f and b in the basis at the node


@nb.njit(cache=True, inline="always")
def _branch_nodes(nodes, rule, s_lo, span, z, sx, sy, sz, bx, by, bz, fx, fy, fz, table_x, table_w):
    """The Gauss–Legendre nodes of ``rule`` on s ∈ [s_lo, s_lo + span] of a branch, as rows of
    ``nodes``: the node's ρ, z − z_node, the weight −span·w_q (σ^c = −f ⊗ b ψ) and f ⊗ b in the
    cylindrical basis of the node, (r, θ, z) × (r, θ, z). Returns the number of nodes."""
    for q in range(NODE_COUNTS[rule]):
        s = s_lo + span * table_x[rule, q]
        rho, ca, sa = _basis(sx - s * bx, sy - s * by)
        fr = ca * fx + sa * fy
        ft = -sa * fx + ca * fy
        br = ca * bx + sa * by
        bt = -sa * bx + ca * by
        nodes[q, 0] = rho
        nodes[q, 1] = z - (sz - s * bz)
        nodes[q, 2] = -span * table_w[rule, q]
        nodes[q, 3] = fr * br
        nodes[q, 4] = ft * bt
        nodes[q, 5] = fr * bt
        nodes[q, 6] = ft * br
        nodes[q, 7] = fr * bz
        nodes[q, 8] = ft * bz
        nodes[q, 9] = fz * br
        nodes[q, 10] = fz * bt
        nodes[q, 11] = fz * bz
    return NODE_COUNTS[rule]


@nb.njit(cache=True, inline="always")
def _add_branch_nodes(total, nodes, count, kind, w, h, amplitude, r, table_x, table_w, series, terms, coefficients,
                      series_scale):
    """Add the nodes' contact stress on the ring r to ``total`` (1, 9): the ring average of
    weight·f ⊗ b with f, b in the basis of each node (:func:`_add_ring_products`)."""
    for q in range(count):
        m0, m1, m2 = ring_moments(kind, w, h, amplitude, r, nodes[q, 0], nodes[q, 1], table_x, table_w, series,
                                  terms, coefficients, series_scale)
        if m0 == 0.0:
            continue
        _add_ring_products(total, 0, 0, nodes[q, 3], nodes[q, 4], nodes[q, 5], nodes[q, 6], nodes[q, 7], nodes[q, 8],
                           nodes[q, 9], nodes[q, 10], nodes[q, 11], m0, m1, m2, nodes[q, 2])


@nb.njit(cache=True, parallel=True)
def accumulate_axisymmetric(kind, w, h, amplitude, r_grid, z_grid, row_order, table_x, table_w, series, terms, coefficients,
                            series_scale, position, velocity, mass, volume, species, order, z_sorted,
                            branch_start, branch_vector, branch_force, branch_order, low_sorted, branch_reach,
                            point_position, point_force, point_order, point_z_sorted, out, out_species):
    """Add one snapshot to ``out[iz·n_r + ir, :]`` and ``out_species[(iz·n_r + ir)·S + s, :]`` on
    the (r, z) grid (flat arrays: views of a shared array inside the parallel loop would make the
    threads contend for its reference count). Rows are taken in ``row_order`` (interleaved, so
    that the threads' equal shares of rows hold equal shares of the bed).

    Particles: position/velocity (N, 3), mass, volume (N,), species (N,) (negative: not resolved),
    ``order`` sorts them by z, ``z_sorted`` their heights in that order. Branches (pair and wall
    contacts): the segment from ``branch_start`` to ``branch_start − branch_vector`` carrying
    ``branch_force`` (σ^c −= f ⊗ b ψ); ``branch_order`` sorts them by their lowest z, ``low_sorted``
    in that order; ``branch_reach`` is the largest z extent. Point forces (wall contact points,
    sorted by ``point_order``, heights ``point_z_sorted``) give the wall force density Σ f φ(r − c).

    A branch's line integral is Gauss–Legendre along the part of it inside the support of each
    ring. When the whole branch is inside (a bound: the farthest corner of a parallelogram that
    holds the branch's (ρ, z)), the part is [0, 1] and the nodes, with f and b in their bases, are computed once for
    the row instead of once per ring."""
    h2 = h * h
    n_r = r_grid.shape[0]
    n_species = out_species.shape[0] // (n_r * z_grid.shape[0])
    for j in nb.prange(row_order.shape[0]):
        iz = row_order[j]
        z = z_grid[iz]
        first, last = _window(z_sorted, z - h, z + h)
        for k in range(first, last):
            i = order[k]
            dz, rho, ca, sa, lo, hi = _ring_rows(r_grid, position[i], z, h2)
            vr = ca * velocity[i, 0] + sa * velocity[i, 1]
            vt = -sa * velocity[i, 0] + ca * velocity[i, 1]
            vz = velocity[i, 2]
            m = mass[i]
            s = species[i]
            for ir in range(lo, hi):
                m0, m1, m2 = ring_moments(kind, w, h, amplitude, r_grid[ir], rho, dz, table_x, table_w, series,
                                          terms, coefficients, series_scale)
                if m0 == 0.0:
                    continue
                point = iz * n_r + ir
                _add_particle(out, point, m, volume[i], vr, vt, vz, m0, m1, m2)
                if 0 <= s < n_species:
                    _add_particle(out_species, point * n_species + s, m, volume[i], vr, vt, vz, m0, m1, m2)
        intervals = np.empty(2 * _SAMPLES)
        whole = np.empty((_MAX_NODES, _NODE_COLUMNS))
        part = np.empty((_MAX_NODES, _NODE_COLUMNS))
        total = np.empty((1, 9))
        samples = np.empty((_SAMPLES, 2))
        first, last = _window(low_sorted, z - h - branch_reach, z + h)
        for k in range(first, last):
            c = branch_order[k]
            sx, sy, sz = branch_start[c, 0], branch_start[c, 1], branch_start[c, 2]
            bx, by, bz = branch_vector[c, 0], branch_vector[c, 1], branch_vector[c, 2]
            fx, fy, fz = branch_force[c, 0], branch_force[c, 1], branch_force[c, 2]
            if min(sz, sz - bz) - h >= z or max(sz, sz - bz) + h <= z:
                continue
            # ρ(s) is convex along the branch: its largest value is at an end, the smallest at the
            # point of the branch's (x, y) projection closest to the axis
            length2 = bx * bx + by * by + bz * bz
            length_xy = bx * bx + by * by
            closest = min(max((sx * bx + sy * by) / length_xy, 0.0), 1.0) if length_xy > 0.0 else 0.0
            rho_min = math.hypot(sx - closest * bx, sy - closest * by)
            rho_max = max(math.hypot(sx, sy), math.hypot(sx - bx, sy - by))
            gap = max(0.0, min(sz, sz - bz) - z, z - max(sz, sz - bz))
            reach = math.sqrt(max(h2 - gap * gap, 0.0))
            lo, hi = _window(r_grid, rho_min - reach, rho_max + reach)
            # the branch's (ρ, z) lies in the parallelogram of its ends' (ρ, z) and the same shifted
            # by −b in ρ, b = L_xy²/(8 ρ_min) bounding how far ρ(s) falls below its chord (ρ'' ≤ L_xy²/ρ)
            rho_start = math.hypot(sx, sy)
            rho_end = math.hypot(sx - bx, sy - by)
            bulge = length_xy / (8.0 * rho_min) if rho_min > 0.0 else h
            dz_start2 = (z - sz) * (z - sz)
            dz_end2 = (z - sz + bz) * (z - sz + bz)
            whole_rule = quadrature_rule(0.5 * length2 / (w * w)) if kind == 0 else NODE_COUNTS.size - 1
            whole_count = 0  # the nodes on [0, 1], made at the first ring that needs them
            sampled = False
            for ir in range(lo, hi):
                r = r_grid[ir]
                for a in range(9):
                    total[0, a] = 0.0
                farthest_start = max(abs(r - rho_start), abs(r - rho_start + bulge))
                farthest_end = max(abs(r - rho_end), abs(r - rho_end + bulge))
                if max(farthest_start * farthest_start + dz_start2, farthest_end * farthest_end + dz_end2) < h2:
                    if whole_count == 0:
                        whole_count = _branch_nodes(whole, whole_rule, 0.0, 1.0, z, sx, sy, sz, bx, by, bz,
                                                    fx, fy, fz, table_x, table_w)
                    _add_branch_nodes(total, whole, whole_count, kind, w, h, amplitude, r, table_x, table_w,
                                      series, terms, coefficients, series_scale)
                else:
                    if not sampled:
                        _branch_samples(z, sx, sy, sz, bx, by, bz, samples)
                        sampled = True
                    n_intervals = _support_intervals(r, z, sx, sy, sz, bx, by, bz, h2, intervals, samples)
                    for piece in range(n_intervals):
                        s_lo = intervals[2 * piece]
                        span = intervals[2 * piece + 1] - s_lo
                        rule = quadrature_rule(0.5 * span * span * length2 / (w * w)) if kind == 0 else NODE_COUNTS.size - 1
                        count = _branch_nodes(part, rule, s_lo, span, z, sx, sy, sz, bx, by, bz, fx, fy, fz,
                                              table_x, table_w)
                        _add_branch_nodes(total, part, count, kind, w, h, amplitude, r, table_x, table_w,
                                          series, terms, coefficients, series_scale)
                point = iz * n_r + ir
                for a in range(9):
                    out[point, _STRESS + a] += total[0, a]
        first, last = _window(point_z_sorted, z - h, z + h)
        for k in range(first, last):
            p = point_order[k]
            dz, rho, ca, sa, lo, hi = _ring_rows(r_grid, point_position[p], z, h2)
            fr = ca * point_force[p, 0] + sa * point_force[p, 1]
            ft = -sa * point_force[p, 0] + ca * point_force[p, 1]
            for ir in range(lo, hi):
                m0, m1, m2 = ring_moments(kind, w, h, amplitude, r_grid[ir], rho, dz, table_x, table_w, series,
                                          terms, coefficients, series_scale)
                out[iz * n_r + ir, _WALL + 0] += fr * m1
                out[iz * n_r + ir, _WALL + 1] += ft * m1
                out[iz * n_r + ir, _WALL + 2] += point_force[p, 2] * m0


@nb.njit(cache=True, parallel=True)
def accumulate_cartesian(kind, w, h, amplitude, x_grid, y_grid, z_grid, table_x, table_w,
                         position, velocity, mass, volume, species, order, z_sorted,
                         branch_start, branch_vector, branch_force, branch_order, low_sorted, branch_reach,
                         point_position, point_force, point_order, point_z_sorted, out, out_species):
    """As :func:`accumulate_axisymmetric` on a Cartesian grid: ``out[(iz·n_y + iy)·n_x + ix, :]``. The Gaussian's
    line integral is exact (erf); Lucy's uses Gauss–Legendre (:func:`~.kernels.segment_integral`)."""
    h2 = h * h
    n_x, n_y = x_grid.shape[0], y_grid.shape[0]
    n_species = out_species.shape[0] // (n_x * n_y * z_grid.shape[0])
    for iz in nb.prange(z_grid.shape[0]):
        z = z_grid[iz]
        first, last = _window(z_sorted, z - h, z + h)
        for k in range(first, last):
            i = order[k]
            dz = z - position[i, 2]
            reach = math.sqrt(max(h2 - dz * dz, 0.0))
            y_lo, y_hi = _window(y_grid, position[i, 1] - reach, position[i, 1] + reach)
            x_lo, x_hi = _window(x_grid, position[i, 0] - reach, position[i, 0] + reach)
            vx, vy, vz = velocity[i, 0], velocity[i, 1], velocity[i, 2]
            m = mass[i]
            s = species[i]
            for iy in range(y_lo, y_hi):
                dy = y_grid[iy] - position[i, 1]
                for ix in range(x_lo, x_hi):
                    dx = x_grid[ix] - position[i, 0]
                    phi = kernel_value(kind, w, h, amplitude, dx * dx + dy * dy + dz * dz)
                    if phi == 0.0:
                        continue
                    point = (iz * n_y + iy) * n_x + ix
                    _add_particle(out, point, m, volume[i], vx, vy, vz, phi, phi, phi)
                    if 0 <= s < n_species:
                        _add_particle(out_species, point * n_species + s, m, volume[i], vx, vy, vz, phi, phi, phi)
        first, last = _window(low_sorted, z - h - branch_reach, z + h)
        for k in range(first, last):
            c = branch_order[k]
            sx, sy, sz = branch_start[c, 0], branch_start[c, 1], branch_start[c, 2]
            bx, by, bz = branch_vector[c, 0], branch_vector[c, 1], branch_vector[c, 2]
            if min(sz, sz - bz) - h >= z or max(sz, sz - bz) + h <= z:
                continue
            y_lo, y_hi = _window(y_grid, min(sy, sy - by) - h, max(sy, sy - by) + h)
            x_lo, x_hi = _window(x_grid, min(sx, sx - bx) - h, max(sx, sx - bx) + h)
            for iy in range(y_lo, y_hi):
                for ix in range(x_lo, x_hi):
                    psi = segment_integral(kind, w, h, amplitude, x_grid[ix] - sx, y_grid[iy] - sy, z - sz,
                                           bx, by, bz, table_x, table_w)
                    if psi != 0.0:
                        _add_ring_tensor(out, (iz * n_y + iy) * n_x + ix, _STRESS, branch_force[c, 0],
                                         branch_force[c, 1], branch_force[c, 2], bx, by, bz, psi, psi, psi, -1.0)
        first, last = _window(point_z_sorted, z - h, z + h)
        for k in range(first, last):
            p = point_order[k]
            px, py, pz = point_position[p, 0], point_position[p, 1], point_position[p, 2]
            y_lo, y_hi = _window(y_grid, py - h, py + h)
            x_lo, x_hi = _window(x_grid, px - h, px + h)
            for iy in range(y_lo, y_hi):
                for ix in range(x_lo, x_hi):
                    d2 = (x_grid[ix] - px) ** 2 + (y_grid[iy] - py) ** 2 + (z - pz) ** 2
                    phi = kernel_value(kind, w, h, amplitude, d2)
                    if phi != 0.0:
                        for a in range(3):
                            out[(iz * n_y + iy) * n_x + ix, _WALL + a] += point_force[p, a] * phi


MIN_RING_POINTS = 128  # points on every ring, whatever its radius (small rings need them, see below)


def ring_points(r_grid: np.ndarray, sigma: float, arc_spacing: float) -> np.ndarray:
    """Q(r) points per ring for the azimuthal average of the kinetic stresses: at most
    ``arc_spacing``·σ of arc apart and at least :data:`MIN_RING_POINTS`. Against a brute-force
    average over 32,768 azimuths of random polydisperse frames with the paper's kernel (σ/2 of
    arc), the error was at most 6e-3 of the largest component at a ring and about 1e-3 typically;
    it falls only as the first power of the spacing, because of the kernel's jump at its cutoff
    (1.8 % of its peak for the paper's kernel; with the σ = w kernel cut at 4σ, 0.03 %, the errors
    were below 1e-4)."""
    return np.maximum(MIN_RING_POINTS, np.ceil(2.0 * math.pi * r_grid / (arc_spacing * sigma))).astype(np.int64)


_POINT_COLUMNS = 11  # Σ V φ, then ρ, P (x, y, z), K (xx, yy, zz, xy, xz, yz) at one point of a ring
_PARTIAL_COLUMNS = 10  # ρ_j, P_j, K_j


@nb.njit(cache=True, inline="always")
def _add_point(buffer, row, base, m, vx, vy, vz, phi):
    """ρ, P and the six components of K of one particle at ``buffer[row, base:base + 10]``."""
    buffer[row, base + 0] += m * phi
    buffer[row, base + 1] += m * vx * phi
    buffer[row, base + 2] += m * vy * phi
    buffer[row, base + 3] += m * vz * phi
    buffer[row, base + 4] += m * vx * vx * phi
    buffer[row, base + 5] += m * vy * vy * phi
    buffer[row, base + 6] += m * vz * vz * phi
    buffer[row, base + 7] += m * vx * vy * phi
    buffer[row, base + 8] += m * vx * vz * phi
    buffer[row, base + 9] += m * vy * vz * phi


@nb.njit(cache=True, inline="always")
def _fluctuation_stress(buffer, row, base, vx, vy, vz, out, index, offset, c, s, weight):
    """Add weight × s in the cylindrical basis (e_r = (c, s, 0), e_θ = (−s, c, 0)) to
    ``out[index, offset:offset + 9]``, with s = −(K − P⊗V − V⊗P + ρ V⊗V) from the ρ, P, K
    at ``buffer[row, base:]`` and the velocity V: the kinetic stress of those particles about V."""
    rho = buffer[row, base]
    px, py, pz = buffer[row, base + 1], buffer[row, base + 2], buffer[row, base + 3]
    xx = -(buffer[row, base + 4] - 2.0 * px * vx + rho * vx * vx)
    yy = -(buffer[row, base + 5] - 2.0 * py * vy + rho * vy * vy)
    zz = -(buffer[row, base + 6] - 2.0 * pz * vz + rho * vz * vz)
    xy = -(buffer[row, base + 7] - px * vy - vx * py + rho * vx * vy)
    xz = -(buffer[row, base + 8] - px * vz - vx * pz + rho * vx * vz)
    yz = -(buffer[row, base + 9] - py * vz - vy * pz + rho * vy * vz)
    rr = c * c * xx + 2.0 * c * s * xy + s * s * yy
    tt = s * s * xx - 2.0 * c * s * xy + c * c * yy
    rt = c * s * (yy - xx) + (c * c - s * s) * xy
    rz = c * xz + s * yz
    tz = -s * xz + c * yz
    out[index, offset + 0] += weight * rr
    out[index, offset + 1] += weight * rt
    out[index, offset + 2] += weight * rz
    out[index, offset + 3] += weight * rt
    out[index, offset + 4] += weight * tt
    out[index, offset + 5] += weight * tz
    out[index, offset + 6] += weight * rz
    out[index, offset + 7] += weight * tz
    out[index, offset + 8] += weight * zz


@nb.njit(cache=True, parallel=True)
def accumulate_kinetic_axisymmetric(kind, w, h, amplitude, r_grid, z_grid, row_order, points_per_ring,
                                    position, velocity, mass, volume, species, order, z_sorted, out, out_species):
    """Add one snapshot's kinetic stresses, azimuthally averaged, to the ``kinetic_stress``
    channels of ``out`` and the ``partial_kinetic_stress`` channels of ``out_species`` (layouts as
    in :func:`accumulate_axisymmetric`).

    At Q = ``points_per_ring[ir]`` points θ_q = 2π q/Q of the ring (r, z) the snapshot's ρ, Σ V φ,
    P and K, and the ρ_j, P_j, K_j of each species, are summed over the particles within the
    support; there V = P/ρ (0 where the solid fraction is below 1e-6), σ^k = −(K − P⊗V) and
    s^j = −(K_j − P_j⊗V − V⊗P_j + ρ_j V⊗V) (paper eqs. 7–8), so Σ_j s^j = σ^k at every point.
    Their mean over the Q points, in the cylindrical basis of each point, is the ring's value:
    the trapezoidal rule, which converges fast for a smooth periodic integrand."""
    h2 = h * h
    n_r = r_grid.shape[0]
    n_species = out_species.shape[0] // (n_r * z_grid.shape[0])
    q_max = 0
    for ir in range(n_r):
        q_max = max(q_max, points_per_ring[ir])
    columns = _POINT_COLUMNS + _PARTIAL_COLUMNS * n_species
    for j in nb.prange(row_order.shape[0]):
        iz = row_order[j]
        z = z_grid[iz]
        first, last = _window(z_sorted, z - h, z + h)
        count = last - first
        rho_of = np.empty(count)
        for k in range(count):
            i = order[first + k]
            rho_of[k] = math.sqrt(position[i, 0] ** 2 + position[i, 1] ** 2)
        by_rho = np.argsort(rho_of)
        rho_sorted = rho_of[by_rho]
        buffer = np.empty((q_max, columns))
        for ir in range(n_r):
            r = r_grid[ir]
            n_points = points_per_ring[ir]
            step = 2.0 * math.pi / n_points
            buffer[:n_points, :] = 0.0
            lo, hi = _window(rho_sorted, r - h, r + h)
            for k in range(lo, hi):
                i = order[first + by_rho[k]]
                rho = rho_sorted[k]
                dz = z - position[i, 2]
                near2 = (r - rho) ** 2 + dz * dz
                if near2 >= h2:
                    continue
                alpha = math.atan2(position[i, 1], position[i, 0])
                product = r * rho
                # the arc of the ring inside the support, |θ − α| < half:
                # cos(θ − α) > (r² + ρ² + dz² − h²)/(2rρ)
                q_lo, q_hi = 0, n_points - 1
                half = math.pi
                if product > 0.0:
                    threshold = 1.0 + (near2 - h2) / (2.0 * product)
                    if threshold > -1.0:
                        half = math.acos(min(threshold, 1.0))
                        q_lo = int(math.floor((alpha - half) / step))
                        q_hi = int(math.ceil((alpha + half) / step))
                        if q_hi - q_lo + 1 > n_points:
                            q_lo, q_hi = 0, n_points - 1
                            half = math.pi
                m = mass[i]
                vx, vy, vz = velocity[i, 0], velocity[i, 1], velocity[i, 2]
                s = species[i]
                for q in range(q_lo, q_hi + 1):
                    row = q % n_points
                    theta = step * q
                    d2 = near2 + 2.0 * product * (1.0 - math.cos(theta - alpha))
                    # the share of the point's cell [θ − step/2, θ + step/2] inside the arc: the
                    # kernel's jump at the edge of its support then costs O(step²), not O(step)
                    share = 1.0
                    if half < math.pi:
                        share = max(0.0, min(theta + 0.5 * step, alpha + half)
                                    - max(theta - 0.5 * step, alpha - half)) / step
                    phi = share * kernel_value(kind, w, math.inf, amplitude, d2) if kind == GAUSSIAN else \
                        kernel_value(kind, w, h, amplitude, d2)
                    if phi == 0.0:
                        continue
                    buffer[row, 0] += volume[i] * phi
                    _add_point(buffer, row, 1, m, vx, vy, vz, phi)
                    if 0 <= s < n_species:
                        _add_point(buffer, row, _POINT_COLUMNS + _PARTIAL_COLUMNS * s, m, vx, vy, vz, phi)
            point = iz * n_r + ir
            weight = 1.0 / n_points
            for row in range(n_points):
                c, sn = math.cos(step * row), math.sin(step * row)
                rho = buffer[row, 1]
                vx = vy = vz = 0.0
                if buffer[row, 0] > EMPTY_SOLID_FRACTION:
                    vx, vy, vz = buffer[row, 2] / rho, buffer[row, 3] / rho, buffer[row, 4] / rho
                _fluctuation_stress(buffer, row, 1, vx, vy, vz, out, point, _KINETIC, c, sn, weight)
                for sp in range(n_species):
                    _fluctuation_stress(buffer, row, _POINT_COLUMNS + _PARTIAL_COLUMNS * sp, vx, vy, vz,
                                        out_species, point * n_species + sp, _PARTIAL_KINETIC, c, sn, weight)

