"""Orientation quaternions as plain scalar functions (compiled by each backend, like contact.py)."""

import math


def advance_quaternion(q0, q1, q2, q3, wx, wy, wz, dt):
    """Rotate the unit quaternion q by ω (rad/s, space frame) held constant over dt.

    This is the exact solution of q̇ = ½ (0, ω) ⊗ q over the step, q ← exp(½ Δt (0, ω)) ⊗ q,
    followed by renormalisation so that q stays a unit quaternion to rounding.
    Returns the new (q0, q1, q2, q3), q0 being the scalar part.
    """
    w = math.sqrt(wx * wx + wy * wy + wz * wz)
    half_angle = 0.5 * w * dt
    c = math.cos(half_angle)
    if w > 0.0:
        s = math.sin(half_angle) / w
    else:
        s = 0.5 * dt
    r0 = c
    r1 = s * wx
    r2 = s * wy
    r3 = s * wz
    n0 = r0 * q0 - r1 * q1 - r2 * q2 - r3 * q3
    n1 = r0 * q1 + r1 * q0 + r2 * q3 - r3 * q2
    n2 = r0 * q2 - r1 * q3 + r2 * q0 + r3 * q1
    n3 = r0 * q3 + r1 * q2 - r2 * q1 + r3 * q0
    norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    return n0 / norm, n1 / norm, n2 / norm, n3 / norm
