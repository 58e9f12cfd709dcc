"""Orientation quaternions as plain scalar functions (compiled by each backend, like contact.py)."""

import math


def advance_quaternion(q0, q1, q2, q3, wx, wy, wz, dt):
    """Rotate the unit quaternion q by ω (rad/s, space frame) held constant over dt.

    This is the exact solution of q̇ = ½ (0, ω) ⊗ q over the step, q ← exp(½ Δt (0, ω)) ⊗ q,
    followed by renormalisation so that q stays a unit quaternion to rounding. The rotation keeps
    |q| = 1 to rounding, so one Newton step for 1/|q|, q ← q (3 − |q|²)/2, renormalises it to
    rounding as well (error O((|q|² − 1)²)), without the square root and divisions of q/|q|, the
    cost of this function.
    Returns the new (q0, q1, q2, q3), q0 being the scalar part.
    """
    w2 = wx * wx + wy * wy + wz * wz
    x2 = 0.25 * w2 * dt * dt  # (half angle)²
    if x2 < 1e-4:
        # Taylor series of cos x and sin(x)/x, exact to rounding for x < 1e-2 (next term < 1e-21).
        c = 1.0 - x2 * (0.5 - x2 * (1.0 / 24.0 - x2 / 720.0))
        s = 0.5 * dt * (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 / 5040.0)))
    else:
        w = math.sqrt(w2)
        c = math.cos(0.5 * w * dt)
        s = math.sin(0.5 * w * dt) / w
    r0 = c
    r1 = s * wx
    r2 = s * wy
    r3 = s * wz
    n0 = r0 * q0 - r1 * q1 - r2 * q2 - r3 * q3
    n1 = r0 * q1 + r1 * q0 + r2 * q3 - r3 * q2
    n2 = r0 * q2 - r1 * q3 + r2 * q0 + r3 * q1
    n3 = r0 * q3 + r1 * q2 - r2 * q1 + r3 * q0
    scale = 1.5 - 0.5 * (n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    return n0 * scale, n1 * scale, n2 * scale, n3 * scale
