"""Engine throughput: a dense, settled 7-species bed in a silo of radius 16 r_b, R = 5 r_b.

Y is chosen so that Δt = t_c/50 = 1e-5 s (SPEC §3). For each N the bed is made once (a jittered
lattice that settles under gravity with the orifice closed) and cached in benchmarks/results/.
Then, for each thread count, it times the closed bed and the discharge and prints particle-steps
per second (PSPS = Σ particles × steps / wall seconds, after warm-up, compilation excluded),
neighbour rebuilds and memory.

    python benchmarks/engine.py                      # N = 20,000 and 100,000, 1 and 2 threads
    python benchmarks/engine.py --sizes 20000 --threads 2 --json

The cost per particle-step from 1e3 to 1e6 particles is measured by benchmarks/scaling.py.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numba
import numpy as np

import siloflow as sf

RESULTS = Path(__file__).parent / "results"
DT = 1e-5


def problem(silo_radius_rb=16.0, orifice_rb=5.0):
    species = sf.SpeciesTable.paper()
    r_b = species.radius[0]
    material = sf.Material(youngs_modulus=sf.youngs_modulus_for_time_step(species, DT))
    walls = sf.Silo(cylinder_radius=silo_radius_rb * r_b, orifice_radius=orifice_rb * r_b)
    return species, material, walls


def lattice_in_cylinder(n, cylinder_radius, r_b, rng):
    """Centres on a jittered simple-hexagonal lattice of spacing 2.02 r_b inside the cylinder."""
    a = 2.02 * r_b
    reach = cylinder_radius - 1.01 * r_b
    k = int(reach / a) + 1
    ii, jj = np.meshgrid(np.arange(-2 * k, 2 * k + 1), np.arange(-2 * k, 2 * k + 1))
    x = a * (ii + 0.5 * jj)
    y = a * (np.sqrt(3) / 2) * jj
    inside = np.hypot(x, y) <= reach
    layer = np.c_[x[inside], y[inside]]
    layers = int(np.ceil(n / len(layer)))
    z = 1.01 * r_b + a * np.arange(layers)
    pos = np.concatenate([np.c_[layer, np.full(len(layer), zk)] for zk in z])[:n]
    return pos + rng.uniform(-0.005, 0.005, pos.shape) * r_b


def _settle(engine, log, label, max_time, ratio_wanted=1e-4):
    start = time.perf_counter()
    while engine.time < max_time:
        engine.run(0.02)
        e = engine.energy()
        ratio = (e["kinetic_translational"] + e["kinetic_rotational"]) / e["gravitational"]
        log(f"  settling {label}: t={engine.time:.2f} s, E_kin/E_pot={ratio:.1e}, "
            f"{time.perf_counter() - start:.0f} s wall")
        if ratio < ratio_wanted:
            break


def settled_bed(n, silo_radius_rb=16.0, seed=1, log=print):
    """Positions and radii of a settled bed (cached in benchmarks/results/).

    Up to 20,000 particles: a jittered lattice with random species settles from rest. Larger
    beds stack copies of the settled 20,000-particle bed (without the particles still bouncing
    above its surface) and settle again. Settling stops when
    E_kin < 1e-4 E_pot (or after 1.5 s for the first kind, 0.1 s for the second).
    """
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"bed_{n}_{silo_radius_rb:g}rb.npz"
    if path.exists():
        data = np.load(path)
        return data["positions"], data["radii"]
    species, material, walls = problem(silo_radius_rb)
    rng = np.random.default_rng(seed)
    r_b = species.radius[0]
    if n <= 20_000:
        pos = lattice_in_cylinder(n, walls.cylinder_radius, r_b, rng)
        radii = rng.choice(species.radii, n)
        max_time = 1.5
    else:
        block_pos, block_radii = settled_bed(20_000, silo_radius_rb, seed, log)
        # the bed without the few particles still bouncing above its surface
        top = np.quantile(block_pos[:, 2], 0.995)
        keep = block_pos[:, 2] <= top
        block_pos, block_radii = block_pos[keep], block_radii[keep]
        height = top + 1.5 * r_b
        copies = int(np.ceil(n / len(block_pos)))
        pos = np.concatenate([block_pos + [0.0, 0.0, k * height] for k in range(copies)])[:n]
        radii = np.concatenate([block_radii] * copies)[:n]
        max_time = 0.1
    engine = sf.Engine(pos, radii=radii, species_table=species, material=material, walls=walls, dt=DT)
    _settle(engine, log, f"N={n}", max_time)
    np.savez(path, positions=engine.positions, radii=engine.radii)
    return engine.positions, engine.radii


def measure(engine, steps, chunk):
    """Run ``steps`` steps in chunks; returns (PSPS, wall s, rebuilds)."""
    rebuilds = engine.rebuilds
    particle_steps = 0
    start = time.perf_counter()
    for _ in range(steps // chunk):
        n = engine.n
        engine.step(chunk)
        particle_steps += chunk * (n + engine.n) / 2
    wall = time.perf_counter() - start
    return particle_steps / wall, wall, engine.rebuilds - rebuilds


def run_case(n, threads, steps, silo_radius_rb=16.0, log=print):
    species, material, walls = problem(silo_radius_rb)
    pos, radii = settled_bed(n, silo_radius_rb, log=log)
    numba.set_num_threads(threads)
    engine = sf.Engine(pos, radii=radii, species_table=species, material=material, walls=walls, dt=DT,
                       threads=threads)
    engine.step(10)  # compilation (cached on disk after the first run) and first rebuild
    rows = []
    bed_psps, bed_wall, bed_rebuilds = measure(engine, steps, chunk=steps)
    rows.append(dict(n=n, threads=threads, phase="settled bed", psps=bed_psps, wall_s=bed_wall, steps=steps,
                     rebuilds=bed_rebuilds))
    engine.open_orifice()
    engine.run(0.02)  # let the flow start
    psps, wall, rebuilds = measure(engine, steps, chunk=max(steps // 10, 1))
    rows.append(dict(n=n, threads=threads, phase="discharge", psps=psps, wall_s=wall, steps=steps,
                     rebuilds=rebuilds, left=n - engine.n))
    for row in rows:
        row.update(contacts_per_particle=2 * len(engine.contacts().pairs) / engine.n,
                   engine_bytes_per_particle=engine.memory_bytes / n,
                   peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                   capacities=engine.capacities)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[20_000, 100_000])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    args = parser.parse_args(argv)
    log = (lambda s: print(s, file=sys.stderr)) if args.json else print
    rows = []
    for n in args.sizes:
        radius = 16.0
        for threads in args.threads:
            for row in run_case(n, threads, args.steps, radius, log=log):
                row["silo_radius_rb"] = round(radius, 2)
                rows.append(row)
                if args.json:
                    print(json.dumps(row), flush=True)
                else:
                    print(f"N={row['n']:>8,}  threads={row['threads']}  {row['phase']:<12}  "
                          f"PSPS={row['psps']:.3g}  wall={row['wall_s']:.1f} s  rebuilds={row['rebuilds']}  "
                          f"contacts/particle={row['contacts_per_particle']:.2f}  "
                          f"engine={row['engine_bytes_per_particle']:.0f} B/particle  "
                          f"peak RSS={row['peak_rss_mib']:.0f} MiB  {row['capacities']}", flush=True)
    out = RESULTS / "engine.json"
    out.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
