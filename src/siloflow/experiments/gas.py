"""Initial conditions and particle placement: the granular gas, drops on the pile and
the re-entry of particles that left (reinsert mode, docs/experiment.md)."""

from __future__ import annotations

import math

import numpy as np

from ..analysis.surface import dense_surface, ring_edges, ring_of
from .config import GAS_GAP, MAX_GAS_SOLID_FRACTION, gas_layer


def granular_gas(count: int, radius: float, cylinder_radius: float, solid_fraction: float, speed: float,
                 rng: np.random.Generator, floor: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``count`` non-overlapping spheres of ``radius`` at random in the cylinder, above z = ``floor``
    (the plate, or the top of a hopper).

    Sites of a cubic lattice of spacing a = 2 r (1 + g), g = GAS_GAP, filled at random with
    probability φ / φ_lattice (φ_lattice = (4/3 π r³)/a³, every site filled) from the bottom up;
    each centre is jittered uniformly by less than g r per axis, so two centres stay at least
    a − 2 g r = 2 r apart and no sphere touches the wall or the plate. Velocities are normal
    with standard deviation ``speed`` per component (m/s). Vectorised: O(N) for any N.
    Returns positions and velocities, (N, 3) each.
    """
    if not 0 < solid_fraction <= MAX_GAS_SOLID_FRACTION:
        raise ValueError(f"gas solid fraction {solid_fraction!r} must be in (0, {MAX_GAS_SOLID_FRACTION:.3f}]")
    layer = gas_layer(radius, cylinder_radius)
    if len(layer) == 0:
        raise ValueError(f"spheres of radius {radius!r} m do not fit in a cylinder of radius {cylinder_radius!r} m")
    spacing = 2 * radius * (1 + GAS_GAP)
    fill = solid_fraction / MAX_GAS_SOLID_FRACTION
    layers = math.ceil(count / (fill * len(layer)))
    sites = layers * len(layer)
    chosen = np.sort(rng.choice(sites, size=count, replace=False))
    level, site = np.divmod(chosen, len(layer))
    z0 = floor + radius * (1 + GAS_GAP)
    positions = np.column_stack([layer[site], z0 + spacing * level])
    positions += rng.uniform(-1.0, 1.0, positions.shape) * (0.999 * GAS_GAP * radius)
    velocities = rng.normal(0.0, speed, positions.shape) if speed > 0 else np.zeros_like(positions)
    return positions, velocities


def drop_on_pile(positions: np.ndarray, radii: np.ndarray, new_radii: np.ndarray, cylinder_radius: float,
                 rng: np.random.Generator, z_min: float = 0.0, loose: np.ndarray | None = None,
                 tries: int = 20) -> np.ndarray:
    """Positions for new spheres placed one by one at random (x, y) in the cylinder, each as low
    as it can be without touching a sphere already there (resting on the pile, docs/experiment.md).

    For a new sphere of radius r at (x, y): z = max over pile spheres j with horizontal distance
    d_j < r + r_j of z_j + √((r + r_j)² − d_j²), and at least z_min + r; then 1e-3 r higher.
    (x, y) is uniform over the disc the centres reach, so the drops spread over the whole
    cross-section. ``loose`` marks spheres that are not part of the pile (in flight, or loose
    above the dense bed): a new sphere does not rest on them, and a position that would touch one
    is drawn again (up to ``tries`` times, then it rests on them too). Resting on loose spheres
    would stack each drop on the previous ones and grow a heap of particles above the bed.
    """
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    flying = np.zeros(len(pos), bool) if loose is None else np.asarray(loose, bool)
    out = np.empty((len(new_radii), 3))
    for k, r in enumerate(np.asarray(new_radii, dtype=float)):
        reach = cylinder_radius - r
        for attempt in range(tries + 1):
            rho = reach * math.sqrt(rng.uniform())
            angle = rng.uniform(0, 2 * math.pi)
            x, y = rho * math.cos(angle), rho * math.sin(angle)
            d2 = (pos[:, 0] - x) ** 2 + (pos[:, 1] - y) ** 2
            touch = d2 < (rad + r) ** 2
            support = touch if attempt == tries else touch & ~flying
            z = z_min + r
            if np.any(support):
                z = max(z, float(np.max(pos[support, 2] + np.sqrt((rad[support] + r) ** 2 - d2[support]))))
            z += 1e-3 * r
            hit = touch & flying
            if attempt == tries or not np.any((pos[hit, 2] - z) ** 2 + d2[hit] < (rad[hit] + r) ** 2):
                break
        out[k] = x, y, z
        pos = np.vstack([pos, out[k]])
        rad = np.append(rad, r)
        flying = np.append(flying, False)
    return out


def reentry_positions(positions, radii, velocities, new_radii, cylinder_radius: float, layer: float,
                      gravity: float, rng: np.random.Generator) -> np.ndarray:
    """Where particles that left through the outlet re-enter, at rest (reinsert mode, docs/experiment.md):
    at (x, y) uniform over the cross-section, resting on the dense bed (:func:`drop_on_pile`).

    Loose spheres are not part of the pile: those faster than a free fall over ``layer`` (in
    flight) and those more than half a layer above the dense surface of their ring
    (:func:`~siloflow.analysis.surface.dense_surface`, rings and layers ``layer`` wide). A drop
    resting on them would start a heap of loose particles that grows above the bed.
    """
    positions = np.asarray(positions, dtype=float)
    loose = np.linalg.norm(velocities, axis=1) > math.sqrt(2 * gravity * layer)
    edges = ring_edges(cylinder_radius, layer)
    top = dense_surface(positions, radii, edges, layer)
    loose |= positions[:, 2] > top[ring_of(positions[:, 0], positions[:, 1], edges)] + 0.5 * layer
    return drop_on_pile(positions, radii, new_radii, cylinder_radius, rng, loose=loose)
