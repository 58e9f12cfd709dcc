"""Cost per particle-step from 1e3 to 1e6 particles, and thread scaling.

Beds: the N lowest particles of the settled 20,000-particle bed of benchmarks/engine.py for
N ≤ 20,000; for larger N, copies of that bed side by side on one plate (pitch 2 R_c + 2 r_b,
no cylinder), timed during their first 0.01-0.02 s, while they are still dense beds.

    python benchmarks/scaling.py [--sizes 1000 10000 100000 1000000] [--threads 1 2] [--steps 1000]

Prints ns per particle-step, PSPS, contacts per particle and memory per particle, and writes
benchmarks/results/scaling.json (and scaling.png when matplotlib is installed).
"""

from __future__ import annotations

import argparse
import json
import resource

import numba
import numpy as np
from engine import DT, RESULTS, measure, problem, settled_bed

import siloflow as sf


def bed(n):
    pos, radii = settled_bed(20_000)
    species, material, walls = problem()
    if n <= len(pos):
        keep = np.argsort(pos[:, 2], kind="stable")[:n]
        return pos[keep], radii[keep], walls
    copies = int(np.ceil(n / len(pos)))
    side = int(np.ceil(np.sqrt(copies)))
    pitch = 2 * walls.cylinder_radius + 2 * species.radius[0]
    shifts = [(pitch * (k % side), pitch * (k // side), 0.0) for k in range(copies)]
    tiled = np.concatenate([pos + s for s in shifts])[:n]
    return tiled, np.concatenate([radii] * copies)[:n], sf.Silo(cylinder_radius=None)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000, 1_000_000])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args(argv)
    species, material, _ = problem()
    rows = []
    for n in args.sizes:
        pos, radii, walls = bed(n)
        for threads in args.threads:
            numba.set_num_threads(threads)
            engine = sf.Engine(pos, radii=radii, species_table=species, material=material, walls=walls, dt=DT,
                               threads=threads)
            engine.step(10)
            psps, wall, rebuilds = measure(engine, args.steps, chunk=args.steps)
            row = dict(n=n, threads=threads, psps=psps, ns_per_particle_step=1e9 / psps, wall_s=wall,
                       rebuilds=rebuilds, contacts_per_particle=2 * len(engine.contacts().pairs) / engine.n,
                       engine_bytes_per_particle=engine.memory_bytes / n,
                       peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
            rows.append(row)
            print(f"N={n:>9,}  threads={threads}  {row['ns_per_particle_step']:6.1f} ns/particle-step  "
                  f"PSPS={psps:.3g}  contacts/particle={row['contacts_per_particle']:.2f}  "
                  f"engine={row['engine_bytes_per_particle']:.0f} B/particle  rebuilds={rebuilds}  "
                  f"peak RSS={row['peak_rss_mib']:.0f} MiB", flush=True)
            del engine
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "scaling.json").write_text(json.dumps(rows, indent=1))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return rows
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for threads in args.threads:
        sel = [r for r in rows if r["threads"] == threads]
        ax.loglog([r["n"] for r in sel], [r["ns_per_particle_step"] for r in sel], "o-", label=f"{threads} thread(s)")
    ax.set_xlabel("particles N")
    ax.set_ylabel("wall time per particle-step (ns)")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(RESULTS / "scaling.png", dpi=120)
    return rows


if __name__ == "__main__":
    main()
