"""Coarse-graining speed: all fields of one dense snapshot on an axisymmetric (r, z) grid.

The snapshot is a dense random polydisperse packing (the paper's 7 species, a jittered cubic
lattice of spacing 1.36 r_b filling a cylinder: 2.6 contacts per particle, every overlapping pair
a contact with a Hooke force plus a tangential part): its counts, not its physics, set the cost. Each size is
timed at each width (the first call per grid compiles and is not timed; the second is), with every
field, the per-species ones included.

    python benchmarks/cg.py                                   # 100,000 in R_c = 32 r_b, 64 x 256
    python benchmarks/cg.py --sizes 393216 --cylinder 64 --grid 128x256
    python benchmarks/cg.py --sizes 100000 --widths 0.5 2 --json
    python benchmarks/cg.py --grid xz:128x256                 # a Cartesian slice y = 0
    python benchmarks/cg.py --baseline HEAD~1                 # the same cases with that commit too
    python benchmarks/cg.py --kinetic mean-field instantaneous --kernel paper-gaussian

``--kinetic`` names the definitions of the kinetic stresses to time (the instantaneous one forms
them per snapshot at points around each ring; the mean-field one is the linear fields alone);
``--kernel`` is a kernel of ``siloflow.cg.make_kernel`` (widths in its own convention).

With ``--baseline REF`` each case runs in a fresh process for this checkout and for the commit REF
(checked out in a temporary git worktree), one after the other, and both times are printed side by
side; the fields of the two are compared too (largest difference over the largest value).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from scipy.spatial import cKDTree

R_B = 1 / 64
RADII = np.linspace(R_B, 9 / 16 * R_B, 7)
REPOSITORY = Path(__file__).resolve().parents[1]


def dense_snapshot(n: int, cylinder_rb: float, rng, spacing_rb: float = 1.36):
    from siloflow.cg import Frame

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


def _fields_of(frame, grid, width, kinetic, kernel_name):
    """Time one snapshot's fields: (seconds for the fields, seconds with the Dataset, the Dataset).
    Written for this version's API (Fields, make_kernel), the one before the kinetic definitions
    (which had only the mean-field one) and the one before that (Accumulator, Kernel)."""
    import inspect

    import siloflow.cg as cg

    if hasattr(cg, "Fields"):
        kernel = cg.make_kernel(kernel_name, width)
        chosen = {"kinetic": kinetic} if "kinetic" in inspect.signature(cg.Fields).parameters else {}
        fields = cg.Fields(grid, kernel, **chosen)
        start = time.perf_counter()
        fields.compute(frame)
        accumulate = time.perf_counter() - start
        dataset = fields.dataset(blocks=1)
    else:
        accumulator = cg.Accumulator(grid, cg.Kernel("gaussian", width), RADII, expected=1, blocks=1)
        start = time.perf_counter()
        accumulator.add(frame)
        accumulate = time.perf_counter() - start
        dataset = accumulator.dataset()
    return accumulate, time.perf_counter() - start, dataset


def measure(n: int, cylinder: float, grid_counts: str, width: float, spacing: float, kinetic: str, kernel: str,
            save: str | None = None) -> dict:
    """One case, timed twice in this process (the first call compiles)."""
    from siloflow.cg import parse_grid

    frame = dense_snapshot(n, cylinder, np.random.default_rng(1), spacing)
    top = float(frame.position[:, 2].max() + R_B)
    grid = parse_grid(grid_counts if ":" in grid_counts else f"rz:{grid_counts}", cylinder * R_B, (0.0, top), R_B)
    timings = [_fields_of(frame, grid, width * R_B, kinetic, kernel) for _ in range(2)]
    if save:
        timings[1][2].to_netcdf(save, engine="h5netcdf")
    return {"particles": n, "contacts": len(frame.pair_index), "wall_contacts": len(frame.wall_index),
            "grid": grid.describe(), "width_rb": width, "kernel": kernel, "kinetic": kinetic,
            "threads": numba.get_num_threads(),
            "accumulate_s": round(timings[1][0], 3), "total_s": round(timings[1][1], 3),
            "first_call_s": round(timings[0][1], 3)}


def _in_process(source: Path, args, n: int, width: float, kinetic: str, save: str) -> dict:
    """Run one case in a fresh Python whose siloflow is the one under ``source``/src."""
    env = {**os.environ, "PYTHONPATH": str(source / "src")}
    command = [sys.executable, __file__, "--worker", "--sizes", str(n), "--widths", str(width), "--cylinder",
               str(args.cylinder), "--grid", args.grid, "--spacing", str(args.spacing), "--kinetic", kinetic,
               "--kernel", args.kernel, "--save", save]
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"{source}: {done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _difference(a: str, b: str) -> float:
    """The largest difference of any field over its largest value, but for the ratios (velocities,
    per solid fraction), which amplify differences where a cell is nearly empty."""
    import xarray as xr

    with xr.open_dataset(a, engine="h5netcdf") as x, xr.open_dataset(b, engine="h5netcdf") as y:
        worst = 0.0
        for name in x.data_vars:
            if "velocity" in name or "per_solid_fraction" in name:
                continue
            u, v = x[name].values, y[name].values
            finite = np.isfinite(u) & np.isfinite(v)
            scale = np.abs(v[finite]).max() if finite.any() else 0.0
            if scale > 0:
                worst = max(worst, float(np.abs(u[finite] - v[finite]).max() / scale))
        return worst


def _print(row: dict, label: str = ""):
    print(f"{label}N = {row['particles']:>7,}  contacts {row['contacts']:>9,}  {row['grid']}  {row['kernel']} "
          f"w = {row['width_rb']:g} r_b  {row['kinetic']}  "
          f"{row['threads']} threads: {row['total_s']:.2f} s per snapshot "
          f"(fields {row['accumulate_s']:.2f} s; first call {row['first_call_s']:.1f} s)", flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[100_000])
    p.add_argument("--cylinder", type=float, default=32.0, help="silo radius in r_b")
    p.add_argument("--grid", default="64x256", help="NRxNZ (an (r, z) grid) or a full grid such as xz:128x256")
    p.add_argument("--widths", type=float, nargs="+", default=[0.5, 2.0], help="w in r_b")
    p.add_argument("--spacing", type=float, default=1.36, help="lattice spacing in r_b (sets the contact count)")
    p.add_argument("--kinetic", nargs="+", default=["instantaneous"], choices=["instantaneous", "mean-field"])
    p.add_argument("--kernel", default="gaussian", help="gaussian, paper-gaussian or lucy")
    p.add_argument("--baseline", help="a git commit to time side by side with this checkout")
    p.add_argument("--json", action="store_true")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--save", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        print(json.dumps(measure(args.sizes[0], args.cylinder, args.grid, args.widths[0], args.spacing, args.kinetic[0],
                                 args.kernel, args.save)))
        return
    if not args.baseline:
        for n in args.sizes:
            for width in args.widths:
                for kinetic in args.kinetic:
                    row = measure(n, args.cylinder, args.grid, width, args.spacing, kinetic, args.kernel)
                    print(json.dumps(row), flush=True) if args.json else _print(row)
        return
    with tempfile.TemporaryDirectory() as scratch:
        baseline = Path(scratch) / "baseline"
        subprocess.run(["git", "-C", str(REPOSITORY), "worktree", "add", "--detach", str(baseline), args.baseline],
                       check=True, capture_output=True)
        try:
            for n in args.sizes:
                for width, kinetic in ((w, k) for w in args.widths for k in args.kinetic):
                    before = _in_process(baseline, args, n, width, kinetic, f"{scratch}/before.nc")
                    after = _in_process(REPOSITORY, args, n, width, kinetic, f"{scratch}/after.nc")
                    difference = _difference(f"{scratch}/after.nc", f"{scratch}/before.nc")
                    if args.json:
                        print(json.dumps({"before": before, "after": after, "largest_difference": difference}), flush=True)
                    else:
                        _print(before, f"{args.baseline:>10}: ")
                        _print(after, f"{'this':>10}: ")
                        print(f"{'':>12}{before['total_s'] / after['total_s']:.2f}x faster; fields differ by at most "
                              f"{difference:.1e} of their largest value", flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPOSITORY), "worktree", "remove", "--force", str(baseline)],
                           check=False, capture_output=True)


if __name__ == "__main__":
    main()
