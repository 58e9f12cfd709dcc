"""Engine throughput on the standard silo benchmark, for 1 and 2 threads.

The problem and the beds are those of ``siloflow bench`` (siloflow.bench: 7 species,
silo 16 r_b, orifice 5 r_b, one k_n with Δt = 1e-5 s = t_c/50, e_n = 0.88, μ = 0.5; beds cached in
~/.cache/siloflow). This script adds the thread count as a parameter and keeps the rows in
benchmarks/results/engine.json. The side-by-side run with LIGGGHTS is
``siloflow bench --peer liggghts``.

    python benchmarks/engine.py                      # N = 20,000 and 100,000, 2 and 1 threads
    python benchmarks/engine.py --sizes 20000 --threads 2 --json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from siloflow.bench import run_bench

RESULTS = Path(__file__).parent / "results"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[20_000, 100_000])
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    args = parser.parse_args(argv)
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    rows = []

    def show(row):
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            print(f"N={row['n']:>8,}  threads={row['workers']}  {row['phase']:<12}  PSPS={row['psps']:.3g}  "
                  f"wall={row['wall_s']:.1f} s  rebuilds={row['rebuilds']}  "
                  f"contacts/particle={row['contacts_per_particle']:.2f}  "
                  f"engine={row['memory_mib'] * 2**20 / row['n']:.0f} B/particle  "
                  f"peak RSS={row['peak_rss_mib']:.0f} MiB", flush=True)

    for n in args.sizes:
        run_bench([n], args.steps, threads=args.threads, tuned=False, log=log, on_row=show)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "engine.json").write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
