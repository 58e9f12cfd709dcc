import hashlib
from pathlib import Path

import numpy as np
import pytest

import siloflow as sf


def dense_random_packing(n, box, radii_table, rng, fraction=0.75):
    """Random polydisperse spheres in a box, pushed together so many overlap (for oracle tests).

    Centres on a jittered cubic lattice whose spacing is ``fraction`` of the largest diameter.
    """
    spacing = fraction * 2 * max(radii_table)
    side = int(np.ceil(n ** (1 / 3)))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    pos = box + spacing * (grid + rng.uniform(-0.15, 0.15, grid.shape))
    radii = rng.choice(np.asarray(radii_table), n)
    return pos, radii


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def paper_species():
    return sf.SpeciesTable.paper()


def gas_in_cylinder(n, cylinder_radius, radii_table, rng, spacing_factor=1.3, z0=None):
    """Non-overlapping spheres on a jittered lattice inside a cylinder, above z = z0."""
    r_max = max(radii_table)
    spacing = spacing_factor * 2 * r_max
    jitter = 0.5 * (spacing - 2 * r_max)
    ticks = np.arange(-cylinder_radius + r_max + jitter, cylinder_radius - r_max - jitter + 1e-12, spacing)
    xy = np.array([(x, y) for x in ticks for y in ticks if np.hypot(x, y) < cylinder_radius - r_max - jitter])
    layers = int(np.ceil(n / len(xy)))
    z0 = r_max + jitter if z0 is None else z0
    grid = np.array([(x, y, z0 + k * spacing) for k in range(layers) for x, y in xy])[:n]
    pos = grid + rng.uniform(-jitter, jitter, grid.shape) * 0.999
    return pos, rng.choice(np.asarray(radii_table), n)


def file_tree(root: Path) -> dict:
    """Every path under ``root`` (but a run's lock file) with the SHA-256 of each file's bytes: two
    trees are equal when nothing was created, changed or removed."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(root.rglob("*")) if p.name != ".lock"}
