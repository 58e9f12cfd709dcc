"""Coarse-graining speed: all fields of one dense snapshot on an axisymmetric (r, z) grid.

The snapshot is a dense random polydisperse packing (the paper's 7 species, a jittered cubic
lattice of spacing 1.36 r_b filling a cylinder: 2.6 contacts per particle, every overlapping pair
a contact with a Hooke force plus a tangential part): its counts, not its physics, set the cost. Each size is
timed at each width (the first call per grid compiles and is not timed; the second is).

    python benchmarks/cg.py                                   # 100,000 in R_c = 32 r_b, 64 x 256
    python benchmarks/cg.py --sizes 393216 --cylinder 64 --grid 128x256
    python benchmarks/cg.py --sizes 100000 --widths 0.5 2 --json
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numba
import numpy as np
from scipy.spatial import cKDTree

from siloflow.cg import Accumulator, Frame, Kernel, parse_grid

R_B = 1 / 64
RADII = np.linspace(R_B, 9 / 16 * R_B, 7)


def dense_snapshot(n: int, cylinder_rb: float, rng, spacing_rb: float = 1.36) -> Frame:
    spacing = spacing_rb * R_B
    cylinder = cylinder_rb * R_B
    ticks = np.arange(-cylinder + R_B, cylinder - R_B, spacing)
    xy = np.array([(x, y) for x in ticks for y in ticks if math.hypot(x, y) < cylinder - R_B])
    layers = math.ceil(n / len(xy))
    pos = np.concatenate([np.c_[xy, np.full(len(xy), R_B + k * spacing)] for k in range(layers)])[:n]
    pos = pos + rng.uniform(-0.08, 0.08, pos.shape) * R_B
    species = rng.integers(0, RADII.size, n)
    radius = RADII[species]
    pairs = cKDTree(pos).query_pairs(2 * R_B, output_type="ndarray")
    branch = pos[pairs[:, 0]] - pos[pairs[:, 1]]
    distance = np.linalg.norm(branch, axis=1)
    overlap = radius[pairs[:, 0]] + radius[pairs[:, 1]] - distance
    pairs, branch, distance, overlap = pairs[overlap > 0], branch[overlap > 0], distance[overlap > 0], overlap[overlap > 0]
    normal = branch / distance[:, None]
    force = 4e5 * overlap[:, None] * normal + rng.normal(0, 1, branch.shape) * (4e4 * overlap)[:, None]
    rho = np.hypot(pos[:, 0], pos[:, 1])
    walls = np.nonzero(rho + radius > cylinder - 0.2 * R_B)[0]
    wall_point = np.c_[pos[walls, :2] * (cylinder / rho[walls])[:, None], pos[walls, 2]]
    return Frame(time=0.0, position=pos, velocity=rng.normal(0, 0.05, (n, 3)), mass=7520 * 4 / 3 * np.pi * radius**3,
                 radius=radius, species=species, species_radius=RADII, pair_index=pairs, pair_force=force,
                 wall_index=walls, wall_force=-4e3 * np.c_[pos[walls, :2] / rho[walls, None], np.zeros(len(walls))],
                 wall_point=wall_point)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[100_000])
    p.add_argument("--cylinder", type=float, default=32.0, help="silo radius in r_b")
    p.add_argument("--grid", default="64x256", help="NRxNZ")
    p.add_argument("--widths", type=float, nargs="+", default=[0.5, 2.0], help="w in r_b")
    p.add_argument("--spacing", type=float, default=1.36, help="lattice spacing in r_b (sets the contact count)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    rng = np.random.default_rng(1)
    rows = []
    for n in args.sizes:
        frame = dense_snapshot(n, args.cylinder, rng, args.spacing)
        top = float(frame.position[:, 2].max() + R_B)
        grid = parse_grid(f"rz:{args.grid}", args.cylinder * R_B, (0.0, top), R_B)
        for width in args.widths:
            kernel = Kernel("gaussian", width * R_B)
            timings = []
            for repeat in range(2):  # the first includes compilation
                accumulator = Accumulator(grid, kernel, RADII, expected=1, blocks=1)
                start = time.perf_counter()
                accumulator.add(frame)
                accumulate = time.perf_counter() - start
                accumulator.dataset()
                timings.append((accumulate, time.perf_counter() - start))
            row = {"particles": n, "contacts": len(frame.pair_index), "wall_contacts": len(frame.wall_index),
                   "grid": grid.describe(), "width_rb": width, "threads": numba.get_num_threads(),
                   "accumulate_s": round(timings[1][0], 3), "total_s": round(timings[1][1], 3),
                   "first_call_s": round(timings[0][1], 3)}
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                print(f"N = {n:>7,}  contacts {row['contacts']:>9,}  {row['grid']}  w = {width:g} r_b  "
                      f"{row['threads']} threads: {row['total_s']:.2f} s per snapshot "
                      f"(fields {row['accumulate_s']:.2f} s; first call {row['first_call_s']:.1f} s)", flush=True)


if __name__ == "__main__":
    main()
