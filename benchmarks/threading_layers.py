"""Numba threading layers and thread counts on a settled bed, alone and next to a competing process.

For each N, each layer and each thread count, a fresh process (the layer is fixed once a process
has launched a parallel kernel) loads the settled bed of ``siloflow bench`` (7 species, silo
16 r_b, one k_n with Δt = 1e-5 s; beds cached in ~/.cache/siloflow), steps it 10 times (compiled
kernels come from Numba's cache), then times ``--steps`` steps. It reports particle-steps per
second, resident memory before and after the timed steps, and the seconds from its last line of
output to the end of the process (a layer that spins in its finalisation shows here). Each case
runs once alone and once next to one CPU-bound process (a pure-Python loop) started just before
it. "omp-spin" is OpenMP with libgomp's own spin count (300,000 polls, for libgomp and the engine's
barrier) instead of siloflow's bound of a few thousand. The
row "default" is what ``import siloflow`` chooses by itself: no layer and no thread count given.

    python benchmarks/threading_layers.py                              # N = 2,000 and 20,000, every layer
    python benchmarks/threading_layers.py --sizes 20000 --layers omp default --threads 2
    python benchmarks/threading_layers.py --env OMP_WAIT_POLICY=active   # an extra variable for every case
    python benchmarks/threading_layers.py --layers omp default --threads 1 --repeats 3   # side by side

Writes benchmarks/results/threading_layers.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
LAYERS = ("tbb", "omp", "workqueue")
# "omp-spin": OpenMP with libgomp's own spin count (GOMP_SPINCOUNT=300000 is its default when
# OMP_WAIT_POLICY is not set; the engine's barrier follows it), instead of siloflow's bounded one
VARIANTS = {"omp-spin": ("omp", {"GOMP_SPINCOUNT": "300000"})}
CHILD_TIMEOUT = 900.0  # s: a collapsed case is reported as such, not waited for forever


def _child(n: int, threads: int | None, steps: int) -> None:
    """Time one case in this process; the last line printed is its JSON row."""
    import numba
    import psutil

    import siloflow  # noqa: F401  (its threading settings, before any kernel runs)
    from siloflow.bench import BenchProblem, settled_bed, time_steps

    process = psutil.Process()
    engine = BenchProblem.standard().engine(settled_bed(n), threads)
    engine.step(10)
    rss_before = process.memory_info().rss / 2**20
    psps, wall, rebuilds, _ = time_steps(engine, steps, chunk=max(steps // 10, 1))
    print(json.dumps(dict(n=n, layer=numba.threading_layer(), threads=engine.threads_used, psps=psps, wall_s=wall,
                          rebuilds=rebuilds, rss_before_mib=rss_before,
                          rss_after_mib=process.memory_info().rss / 2**20)), flush=True)


def _competitor() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def run_case(n: int, layer: str, threads: int | None, steps: int, compete: bool, env: dict) -> dict:
    """One case in a child process: its row, with the seconds from its last output to its exit."""
    numba_layer, extra = VARIANTS.get(layer, (layer, {}))
    child_env = dict(os.environ, **env, **extra)
    child_env.pop("NUMBA_THREADING_LAYER", None)
    if layer != "default":
        child_env["NUMBA_THREADING_LAYER"] = numba_layer
    command = [sys.executable, __file__, "--child", str(n), str(threads or 0), str(steps)]
    other = _competitor() if compete else None
    try:
        start = time.monotonic()
        child = subprocess.Popen(command, env=child_env, stdout=subprocess.PIPE, text=True)
        watchdog = threading.Timer(CHILD_TIMEOUT, child.kill)
        watchdog.start()
        last_line, last_time = "", start
        try:
            for line in child.stdout:  # EOF when the child has closed its output, i.e. at exit
                if line.strip():
                    last_line, last_time = line, time.monotonic()
            child.wait()
        finally:
            watchdog.cancel()
        exit_s = time.monotonic() - last_time
    finally:
        if other is not None:
            other.kill()
            other.wait()
    row = dict(n=n, layer=layer, threads=threads, compete=compete, env=env, exit_s=exit_s,
               returncode=child.returncode)
    try:
        measured = json.loads(last_line)
    except json.JSONDecodeError:
        return dict(row, psps=None, error=f"no result (exit code {child.returncode})")
    row.update({k: v for k, v in measured.items() if k not in ("n", "threads", "layer")},
               layer_used=measured["layer"], threads_used=measured["threads"])
    return row


def show(row: dict) -> None:
    case = f"N={row['n']:>6,}  {row['layer']:<9}  threads={row['threads'] or 'auto':<4}  " \
           f"{'competing' if row['compete'] else 'alone':<9}"
    if row.get("psps") is None:
        print(f"{case}  {row['error']}", flush=True)
        return
    print(f"{case}  ({row['layer_used']}, {row['threads_used']} used)  PSPS={row['psps']:.3g}  "
          f"RSS {row['rss_before_mib']:.0f} -> {row['rss_after_mib']:.0f} MiB  "
          f"exit {row['exit_s']:.2f} s after the last output", flush=True)


def main(argv=None):
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        n, threads, steps = (int(x) for x in sys.argv[2:5])
        return _child(n, threads or None, steps)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[2_000, 20_000])
    choices = [*LAYERS, *VARIANTS, "default"]
    parser.add_argument("--layers", nargs="+", default=choices, choices=choices)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                        help="thread counts for the named layers (the default row chooses its own)")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=1, help="run every case this many times, in turn")
    parser.add_argument("--alone-only", action="store_true", help="skip the runs next to a competing process")
    parser.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                        help="an environment variable for every case (repeatable)")
    args = parser.parse_args(argv)
    env = dict(item.split("=", 1) for item in args.env)
    from siloflow.bench import settled_bed
    rows = []
    for n in args.sizes:
        settled_bed(n, log=lambda s: print(s, file=sys.stderr))  # made once, before any timing
        for repeat in range(args.repeats):
            for layer in args.layers:
                for threads in ([None] if layer == "default" else args.threads):
                    for compete in ([False] if args.alone_only else [False, True]):
                        row = dict(run_case(n, layer, threads, args.steps, compete, env), repeat=repeat)
                        rows.append(row)
                        show(row)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "threading_layers.json").write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
