"""Compiled accumulation of the primary coarse-grained fields of one snapshot onto a grid.

Parallel over grid rows (one z value each): a row gathers the particles and branches whose support
reaches it (they are sorted by height, so a binary search finds them) and adds their contributions
to its own points only, so threads never write to the same memory and need no atomics. The cost
is proportional to (particles + branches × nodes) × grid points inside the kernel's support.

Channels of ``out[iz, ..., channel]`` (``CHANNELS``) and of ``out_species[iz, ..., species, channel]``
(``SPECIES_CHANNELS``); vectors and tensors are in the grid's basis — (x, y, z) for a Cartesian
grid, (r, θ, z) of the evaluation point for an axisymmetric one; tensors row-major, first index the
force (or velocity) component, second the branch (or velocity) component.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .kernels import NODE_COUNTS, kernel_value, quadrature_rule, ring_moments, segment_integral

CHANNELS = {"density": 0, "solid_fraction": 1, "momentum": slice(2, 5), "momentum_flux": slice(5, 14),
            "contact_stress": slice(14, 23), "wall_force_density": slice(23, 26)}
N_CHANNELS = 26
SPECIES_CHANNELS = {"density": 0, "solid_fraction": 1, "momentum": slice(2, 5), "momentum_flux": slice(5, 14)}
N_SPECIES_CHANNELS = 14
_MOMENTUM, _FLUX, _STRESS, _WALL = 2, 5, 14, 23


@nb.njit(cache=True, inline="always")
def _window(sorted_z, lo, hi):
    return np.searchsorted(sorted_z, lo, side="left"), np.searchsorted(sorted_z, hi, side="right")


@nb.njit(cache=True, inline="always")
def _basis(x, y):
    """ρ, cos α, sin α of the point (x, y); on the z axis any basis works (M₁ = M₂ = 0 there)."""
    rho = math.sqrt(x * x + y * y)
    if rho == 0.0:
        return 0.0, 1.0, 0.0
    return rho, x / rho, y / rho


@nb.njit(cache=True, inline="always")
def _add_ring_tensor(target, base, fr, ft, fz, br, bt, bz, m0, m1, m2, scale):
    """Ring average of scale·f⊗b in the cylindrical basis of the ring, with f, b in the basis of the
    source point: the odd moments of the even kernel vanish, cos² → (M₀+M₂)/2, sin² → (M₀−M₂)/2."""
    cc = 0.5 * (m0 + m2) * scale
    ss = 0.5 * (m0 - m2) * scale
    c1 = m1 * scale
    c0 = m0 * scale
    target[base + 0] += fr * br * cc + ft * bt * ss
    target[base + 1] += fr * bt * cc - ft * br * ss
    target[base + 2] += fr * bz * c1
    target[base + 3] += ft * br * cc - fr * bt * ss
    target[base + 4] += fr * br * ss + ft * bt * cc
    target[base + 5] += ft * bz * c1
    target[base + 6] += fz * br * c1
    target[base + 7] += fz * bt * c1
    target[base + 8] += fz * bz * c0


@nb.njit(cache=True, inline="always")
def _add_tensor(target, base, fx, fy, fz, bx, by, bz, scale):
    target[base + 0] += fx * bx * scale
    target[base + 1] += fx * by * scale
    target[base + 2] += fx * bz * scale
    target[base + 3] += fy * bx * scale
    target[base + 4] += fy * by * scale
    target[base + 5] += fy * bz * scale
    target[base + 6] += fz * bx * scale
    target[base + 7] += fz * by * scale
    target[base + 8] += fz * bz * scale


_SAMPLES = 17  # samples along a branch to bracket where it enters and leaves a ring's support


@nb.njit(cache=True)
def _ring_gap(r, z, sx, sy, sz, bx, by, bz, s, h2):
    """(distance from the ring (r, z) to the branch point at s)² − h²: negative inside the support."""
    x = sx - s * bx
    y = sy - s * by
    dr = r - math.sqrt(x * x + y * y)
    dz = z - (sz - s * bz)
    return dr * dr + dz * dz - h2


@nb.njit(cache=True)
def _support_intervals(r, z, sx, sy, sz, bx, by, bz, h2, intervals):
    """The parts of s ∈ [0, 1] where the branch is inside the support of the ring (r, z), written
    as (start, end) pairs into ``intervals``; returns their number. The ends are bracketed on
    _SAMPLES points and found by the Illinois variant of regula falsi, so the kernel's jump at the
    edge of its support falls on an end of a quadrature interval, not inside it (an interval
    narrower than the sampling may be missed; it holds at most e^(−κ²/2) of the peak)."""
    count = 0
    previous = _ring_gap(r, z, sx, sy, sz, bx, by, bz, 0.0, h2)
    inside_from = 0.0 if previous < 0.0 else -1.0
    for k in range(1, _SAMPLES):
        s_hi = k / (_SAMPLES - 1)
        current = _ring_gap(r, z, sx, sy, sz, bx, by, bz, s_hi, h2)
        if (previous < 0.0) != (current < 0.0):
            a, fa, b, fb = s_hi - 1.0 / (_SAMPLES - 1), previous, s_hi, current
            side = 0
            root = b
            for _ in range(60):
                root = (a * fb - b * fa) / (fb - fa)
                f_root = _ring_gap(r, z, sx, sy, sz, bx, by, bz, root, h2)
                if f_root == 0.0 or b - a < 1e-14:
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


@nb.njit(cache=True, parallel=True)
def accumulate_axisymmetric(kind, w, h, amplitude, r_grid, z_grid, table_x, table_w,
                            position, velocity, mass, volume, species, order,
                            branch_start, branch_vector, branch_force, branch_order, branch_low, branch_reach,
                            point_position, point_force, point_order, out, out_species):
    """Add one snapshot to ``out[iz, ir, :]`` and ``out_species[iz, ir, s, :]`` on the (r, z) grid.

    Particles: position/velocity (N, 3), mass, volume (N,), species (N,) (negative: not resolved),
    ``order`` sorts them by z. Branches (pair and wall contacts): the segment from ``branch_start``
    to ``branch_start − branch_vector`` carrying ``branch_force`` (σ^c −= f ⊗ b ψ); ``branch_order``
    sorts them by their lowest z ``branch_low``; ``branch_reach`` is the largest z extent. Point
    forces (wall contact points) give the wall force density Σ f φ(r − c)."""
    h2 = h * h
    n_species = out_species.shape[2]
    z_sorted = position[order, 2]
    low_sorted = branch_low[branch_order]
    point_z_sorted = point_position[point_order, 2]
    for iz in nb.prange(z_grid.shape[0]):
        z = z_grid[iz]
        row = out[iz]
        row_species = out_species[iz]
        first, last = _window(z_sorted, z - h, z + h)
        for k in range(first, last):
            i = order[k]
            dz = z - position[i, 2]
            reach = math.sqrt(max(h2 - dz * dz, 0.0))
            rho, ca, sa = _basis(position[i, 0], position[i, 1])
            vr = ca * velocity[i, 0] + sa * velocity[i, 1]
            vt = -sa * velocity[i, 0] + ca * velocity[i, 1]
            vz = velocity[i, 2]
            m = mass[i]
            s = species[i]
            lo, hi = _window(r_grid, rho - reach, rho + reach)
            for ir in range(lo, hi):
                m0, m1, m2 = ring_moments(kind, w, h, amplitude, r_grid[ir], rho, dz, table_x, table_w)
                if m0 == 0.0:
                    continue
                target = row[ir]
                target[0] += m * m0
                target[1] += volume[i] * m0
                target[_MOMENTUM + 0] += m * vr * m1
                target[_MOMENTUM + 1] += m * vt * m1
                target[_MOMENTUM + 2] += m * vz * m0
                _add_ring_tensor(target, _FLUX, vr, vt, vz, vr, vt, vz, m0, m1, m2, m)
                if 0 <= s < n_species:
                    part = row_species[ir, s]
                    part[0] += m * m0
                    part[1] += volume[i] * m0
                    part[_MOMENTUM + 0] += m * vr * m1
                    part[_MOMENTUM + 1] += m * vt * m1
                    part[_MOMENTUM + 2] += m * vz * m0
                    _add_ring_tensor(part, _FLUX, vr, vt, vz, vr, vt, vz, m0, m1, m2, m)
        intervals = np.empty(2 * _SAMPLES)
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
            lo, hi = _window(r_grid, rho_min - h, rho_max + h)
            for ir in range(lo, hi):
                r = r_grid[ir]
                n_intervals = _support_intervals(r, z, sx, sy, sz, bx, by, bz, h2, intervals)
                for piece in range(n_intervals):
                    s_lo = intervals[2 * piece]
                    span = intervals[2 * piece + 1] - s_lo
                    rule = quadrature_rule(0.5 * span * span * length2 / (w * w)) if kind == 0 else NODE_COUNTS.size - 1
                    for q in range(NODE_COUNTS[rule]):
                        s_q = s_lo + span * table_x[rule, q]
                        rho, ca, sa = _basis(sx - s_q * bx, sy - s_q * by)
                        m0, m1, m2 = ring_moments(kind, w, h, amplitude, r, rho, z - (sz - s_q * bz), table_x, table_w)
                        if m0 != 0.0:
                            _add_ring_tensor(row[ir], _STRESS, ca * fx + sa * fy, -sa * fx + ca * fy, fz,
                                             ca * bx + sa * by, -sa * bx + ca * by, bz, m0, m1, m2,
                                             -span * table_w[rule, q])
        first, last = _window(point_z_sorted, z - h, z + h)
        for k in range(first, last):
            p = point_order[k]
            dz = z - point_position[p, 2]
            reach = math.sqrt(max(h2 - dz * dz, 0.0))
            rho, ca, sa = _basis(point_position[p, 0], point_position[p, 1])
            fr = ca * point_force[p, 0] + sa * point_force[p, 1]
            ft = -sa * point_force[p, 0] + ca * point_force[p, 1]
            lo, hi = _window(r_grid, rho - reach, rho + reach)
            for ir in range(lo, hi):
                m0, m1, m2 = ring_moments(kind, w, h, amplitude, r_grid[ir], rho, dz, table_x, table_w)
                row[ir, _WALL + 0] += fr * m1
                row[ir, _WALL + 1] += ft * m1
                row[ir, _WALL + 2] += point_force[p, 2] * m0


@nb.njit(cache=True, parallel=True)
def accumulate_cartesian(kind, w, h, amplitude, x_grid, y_grid, z_grid, table_x, table_w,
                         position, velocity, mass, volume, species, order,
                         branch_start, branch_vector, branch_force, branch_order, branch_low, branch_reach,
                         point_position, point_force, point_order, out, out_species):
    """As :func:`accumulate_axisymmetric` on a Cartesian grid: ``out[iz, iy, ix, :]``. The Gaussian's
    line integral is exact (erf); Lucy's uses Gauss–Legendre (:func:`~.kernels.segment_integral`)."""
    h2 = h * h
    n_species = out_species.shape[3]
    z_sorted = position[order, 2]
    low_sorted = branch_low[branch_order]
    point_z_sorted = point_position[point_order, 2]
    for iz in nb.prange(z_grid.shape[0]):
        z = z_grid[iz]
        plane = out[iz]
        plane_species = out_species[iz]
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
                    target = plane[iy, ix]
                    target[0] += m * phi
                    target[1] += volume[i] * phi
                    target[_MOMENTUM + 0] += m * vx * phi
                    target[_MOMENTUM + 1] += m * vy * phi
                    target[_MOMENTUM + 2] += m * vz * phi
                    _add_tensor(target, _FLUX, vx, vy, vz, vx, vy, vz, m * phi)
                    if 0 <= s < n_species:
                        part = plane_species[iy, ix, s]
                        part[0] += m * phi
                        part[1] += volume[i] * phi
                        part[_MOMENTUM + 0] += m * vx * phi
                        part[_MOMENTUM + 1] += m * vy * phi
                        part[_MOMENTUM + 2] += m * vz * phi
                        _add_tensor(part, _FLUX, vx, vy, vz, vx, vy, vz, m * phi)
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
                        _add_tensor(plane[iy, ix], _STRESS, branch_force[c, 0], branch_force[c, 1],
                                    branch_force[c, 2], bx, by, bz, -psi)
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
                            plane[iy, ix, _WALL + a] += point_force[p, a] * phi
