"""Cost per particle-step over N, and thread scaling.

Beds: the N lowest particles of the settled 20,000-particle bed of ``siloflow bench`` for
N ≤ 20,000; for larger N, copies of that bed side by side on one plate (pitch 2 R_c + 2 r_b,
no cylinder), timed during their first steps, while they are still dense beds. The contact law,
Δt and skin are the benchmark's (siloflow.bench).

    python benchmarks/scaling.py [--sizes 10000 20000 50000 100000] [--threads 1 2] [--steps 500] [--repeats 3]

The thread counts alternate (``--repeats`` times, each a fresh engine) so that a drift of the
host's speed hits all alike. Prints ns per particle-step, PSPS, contacts and memory per
particle, then per N the median PSPS of each count and its ratio to the first count; writes
benchmarks/results/scaling.json and scaling.png.
"""

from __future__ import annotations

import argparse
import json
import resource
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from siloflow import Silo
from siloflow.bench import Bed, BenchProblem, settled_bed, time_steps

RESULTS = Path(__file__).parent / "results"


def bed(n, problem):
    block = settled_bed(20_000)
    pos, radii = block.positions, block.radii
    walls = problem.walls
    if n <= len(pos):
        keep = np.argsort(pos[:, 2], kind="stable")[:n]
        return pos[keep], radii[keep], walls
    copies = int(np.ceil(n / len(pos)))
    side = int(np.ceil(np.sqrt(copies)))
    pitch = 2 * walls.cylinder_radius + 2 * problem.big_radius
    shifts = [(pitch * (k % side), pitch * (k // side), 0.0) for k in range(copies)]
    tiled = np.concatenate([pos + s for s in shifts])[:n]
    return tiled, np.concatenate([radii] * copies)[:n], Silo(cylinder_radius=None)


def plot(rows, threads, path):
    fig = Figure(figsize=(5.5, 3.8))
    ax = fig.add_subplot()
    for t in threads:
        sizes = sorted({r["n"] for r in rows})
        cost = [np.median([r["ns_per_particle_step"] for r in rows if r["threads"] == t and r["n"] == n])
                for n in sizes]
        ax.semilogx(sizes, cost, "o-", label=f"{t} thread(s)")
    ax.set_xlabel("particles N")
    ax.set_ylabel("wall time per particle-step (ns)")
    ax.set_ylim(bottom=0)
    ax.set_title("siloflow CPU engine, dense 7-species bed", fontsize=10)
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 20_000, 50_000, 100_000])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    problem = BenchProblem.standard()
    rows = []
    for n in args.sizes:
        pos, radii, walls = bed(n, problem)
        for threads in [t for _ in range(args.repeats) for t in args.threads]:
            engine = problem.engine(Bed(pos, radii), threads, walls)
            engine.step(10)
            psps, wall, rebuilds, _ = time_steps(engine, args.steps, chunk=args.steps)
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
    for n in args.sizes:
        median = {t: float(np.median([r["psps"] for r in rows if r["n"] == n and r["threads"] == t]))
                  for t in args.threads}
        first = args.threads[0]
        print(f"N={n:>9,}  median PSPS " + "  ".join(
            f"{t} thread(s) {median[t]:.3g} ({median[t] / median[first]:.2f}x)" for t in args.threads), flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "scaling.json").write_text(json.dumps(rows, indent=1))
    plot(rows, args.threads, RESULTS / "scaling.png")
    return rows


if __name__ == "__main__":
    main()
