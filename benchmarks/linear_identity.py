"""Trajectories of a 600-particle discharge, to check that a change of the engine kept the
linear law bitwise identical.

The run uses the public API only, so the same script runs on any commit: a jittered lattice of
the paper's 7 species in a silo of 8 r_b with an orifice of 3 r_b settles for 0.15 s with the
orifice closed, then discharges for 0.25 s; every 0.025 s the positions, velocities, angular
velocities and orientations (by id) are recorded.

    PYTHONPATH=<old tree>/src python benchmarks/linear_identity.py --out old.npz
    python benchmarks/linear_identity.py --out new.npz
    python benchmarks/linear_identity.py --compare old.npz new.npz
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import siloflow as sf
from siloflow.bench import lattice_in_cylinder

FIELDS = ("ids", "positions", "velocities", "angular_velocities", "orientations")


def run(n: int = 600, seed: int = 3) -> dict[str, np.ndarray]:
    species = sf.SpeciesTable.paper()
    r_b = species.radius[0]
    rng = np.random.default_rng(seed)
    pos = lattice_in_cylinder(n, 8.0 * r_b, r_b, rng)
    radii = species.radii[rng.integers(0, species.count, n)]
    walls = sf.Silo(cylinder_radius=8.0 * r_b, orifice_radius=3.0 * r_b)
    engine = sf.Engine(pos, radii=radii, species_table=species, material=sf.Material(youngs_modulus=1.2e8),
                       walls=walls, threads=2)
    frames = {}
    for k in range(16):
        if k == 6:
            engine.open_orifice()
        engine.run(0.025)
        for name in FIELDS:
            frames[f"{k}/{name}"] = getattr(engine, name)
    frames["removed"] = np.array([engine.removed_count])
    return frames


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    if sorted(a.files) != sorted(b.files):
        print("the two files hold different frames")
        return 1
    differing = [k for k in a.files if a[k].shape != b[k].shape or not np.array_equal(a[k], b[k])]
    print(f"{len(a.files)} arrays, {len(differing)} differ; particles left: {len(a['15/ids'])} "
          f"(removed {int(a['removed'][0])})")
    for k in differing[:10]:
        print(f"  {k}")
    return 1 if differing else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out")
    parser.add_argument("--compare", nargs=2, metavar=("A", "B"))
    args = parser.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    np.savez(args.out, **run())
    return 0


if __name__ == "__main__":
    sys.exit(main())
