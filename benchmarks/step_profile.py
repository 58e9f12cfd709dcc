"""Where a CPU time step goes: the kernels of one step timed one by one on a bench bed.

The engine's compiled driver (``cpu.advance``) runs kick-drift, the neighbour-list rebuild when
due, and the force evaluation in one call; here the same kernels are called from Python, one
step at a time, each timed (a few microseconds of Python per call: negligible next to a step), each kernel its own
parallel region (the driver runs the steps between two rebuilds in one).

    python benchmarks/step_profile.py [--size 20000] [--phase discharge] [--threads 2] [--steps 400]

Prints the share of each kernel, ns per particle-step, rebuilds per step, and neighbour slots
and touching pairs per particle.
"""

from __future__ import annotations

import argparse
import time

import numba

from siloflow._threading import BARRIER_SPIN
from siloflow.bench import BenchProblem, benchmark_beds
from siloflow.engine import cpu

WARM_UP = 5  # steps run before the timing starts


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=20_000)
    parser.add_argument("--phase", default="discharge", choices=["settled bed", "discharge"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=400)
    args = parser.parse_args(argv)
    problem = BenchProblem.standard()
    bed = benchmark_beds(args.size, [args.phase])[args.phase]
    engine = problem.engine(bed, threads=args.threads)
    engine.step(20)
    backend = engine.backend
    numba.set_num_threads(args.threads)
    workers = numba.get_num_threads()
    st, p = backend.arrays, backend.params
    skin2 = (0.5 * p.skin) ** 2
    spent = dict(kick_drift=0.0, rebuild=0.0, forces=0.0, removal=0.0, half_kick=0.0)
    rebuilds, particle_steps, slots, pairs = 0, 0, 0, 0
    clock = time.perf_counter
    for step in range(-WARM_UP, args.steps):  # the first calls compile the kernels called here
        if step == 0:
            spent = dict.fromkeys(spent, 0.0)
            rebuilds, particle_steps, slots, pairs = 0, 0, 0, 0
            start = clock()
        n = backend.n
        t0 = clock()
        max_disp2, below, _ = cpu.kick_drift(st, p, 2 if step > -WARM_UP else 1, workers)
        t1 = clock()
        if max_disp2 > skin2:
            cpu.rebuild(st, p, n)
            rebuilds += 1
        t2 = clock()
        cpu.compute_forces(st, p, True, workers, backend._sync, BARRIER_SPIN, False)
        t3 = clock()
        spent["kick_drift"] += t1 - t0
        spent["rebuild"] += t2 - t1
        spent["forces"] += t3 - t2
        particle_steps += n
        if step % 50 == 0:
            slots += int(st.nbr_count[:n].sum())
            pairs += cpu.count_contacts(st, p, n)[0]
        if below:  # particles leave as in a run (the engine's removal)
            t5 = clock()
            backend.remove(backend.below_outlet())
            st = backend.arrays  # (a new tuple if the rows grew)
            spent["removal"] += clock() - t5
    t4 = clock()
    cpu.half_kick(st, p, workers)
    spent["half_kick"] = clock() - t4
    total = clock() - start
    samples = (args.steps + 49) // 50
    print(f"N = {args.size:,} {args.phase}, {workers} thread(s), {args.steps} steps, {rebuilds} rebuilds "
          f"({args.steps / max(rebuilds, 1):.1f} steps per rebuild); {slots / samples / n:.2f} neighbour slots and "
          f"{pairs / samples / n:.2f} touching pairs per particle (half list)")
    for name, seconds in spent.items():
        print(f"  {name:<11} {1e9 * seconds / particle_steps:7.1f} ns/particle-step  {100 * seconds / total:5.1f} %")
    print(f"  {'total':<11} {1e9 * total / particle_steps:7.1f} ns/particle-step  "
          f"({particle_steps / total / 1e6:.2f} M particle-steps/s)")


if __name__ == "__main__":
    main()
