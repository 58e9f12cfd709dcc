"""The force loop in plain C against the Numba loop, per contact, on one thread.

``benchmarks/c/force_loop.c`` is the CPU backend's force evaluation (linear law, flat silo)
transcribed to C and compiled with ``gcc -O3 -march=native``. Both run on the same arrays (the
bench problem's bed after 10 steps, so that the neighbour list and the springs are those of a
run), one thread, ``--repeats`` evaluations each, alternating. The forces must agree to rounding;
the times say what is Numba's and what is the algorithm's.

    python benchmarks/force_loop_c.py [--size 20000] [--phase "settled bed"] [--repeats 200]

Prints ns per particle, per touching pair and per neighbour slot for each, and their ratio.
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from siloflow.bench import BenchProblem, benchmark_beds
from siloflow.engine import cpu

SOURCE = Path(__file__).parent / "c" / "force_loop.c"


def compile_c(workdir: Path) -> ctypes.CDLL:
    library = workdir / "force_loop.so"
    subprocess.run(["gcc", "-O3", "-march=native", "-shared", "-fPIC", str(SOURCE), "-o", str(library), "-lm"],
                   check=True)
    lib = ctypes.CDLL(str(library))
    lib.forces.restype = ctypes.c_int64
    return lib


def pointer(a: np.ndarray):
    assert a.flags.c_contiguous
    return a.ctypes.data_as(ctypes.c_void_p)


def c_forces(lib, st, p, n, gravity, force, torque) -> int:
    cap = st.nbr.shape[1]
    return lib.forces(
        ctypes.c_int64(n), ctypes.c_int64(cap), pointer(st.pos), pointer(st.vel), pointer(st.omega),
        pointer(st.species), pointer(st.ids), pointer(st.nbr), pointer(st.nbr_count), pointer(st.hist_partner),
        pointer(st.hist_xi), pointer(st.wall_xi), ctypes.c_int64(len(p.radius)), pointer(p.radius), pointer(p.mass),
        pointer(np.ascontiguousarray(p.pair_law)), pointer(np.ascontiguousarray(p.wall_law)), pointer(p.walls),
        pointer(gravity), ctypes.c_double(p.dt), ctypes.c_int(int(p.clamp_normal)), pointer(force), pointer(torque))


def copy_state(st):
    return st._replace(**{name: getattr(st, name).copy() for name in ("hist_partner", "hist_xi", "wall_xi",
                                                                       "force", "torque")})


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=20_000)
    parser.add_argument("--phase", default="settled bed", choices=["settled bed", "discharge"])
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)

    problem = BenchProblem.standard()
    bed = benchmark_beds(args.size, [args.phase])[args.phase]
    engine = problem.engine(bed, threads=1)
    engine.step(10)
    backend = engine.backend
    st, p, n = backend.arrays, backend.params, backend.n
    assert p.model == 0 and len(p.wall_ids) == 2, "the C loop is the linear law in the flat silo"
    gravity = np.array([p.gx, p.gy, p.gz])
    numba.set_num_threads(1)

    # the same evaluation from the same springs in both
    a, b = copy_state(st), copy_state(st)
    cpu.compute_forces(a, p, True, 1, backend._sync, 0)
    force_c, torque_c = np.zeros((n, 3)), np.zeros((n, 3))
    lib = compile_c(Path(tempfile.mkdtemp()))
    touching = c_forces(lib, b, p, n, gravity, force_c, torque_c)
    scale = np.abs(a.force[:n]).max()
    print(f"N = {n:,} ({args.phase}): {touching:,} touching pairs ({2 * touching / n:.2f} contacts per particle), "
          f"{int(st.nbr_count[:n].sum()):,} neighbour slots ({st.nbr_count[:n].mean():.2f} per particle)")
    print(f"C against Numba: largest force difference {np.abs(force_c - a.force[:n]).max() / scale:.1e} of the "
          f"largest force, springs {np.abs(b.hist_xi - a.hist_xi).max():.1e} m")

    times = {"numba": [], "C": []}
    for _ in range(args.repeats):
        start = time.perf_counter()
        cpu.compute_forces(a, p, True, 1, backend._sync, 0)
        times["numba"].append(time.perf_counter() - start)
        start = time.perf_counter()
        c_forces(lib, b, p, n, gravity, force_c, torque_c)
        times["C"].append(time.perf_counter() - start)
    slots = int(st.nbr_count[:n].sum())
    best = {}
    for code, t in times.items():
        best[code] = np.median(t)
        print(f"{code:>6}: {1e9 * best[code] / n:6.1f} ns per particle, {1e9 * best[code] / touching:6.1f} ns per "
              f"touching pair, {1e9 * best[code] / slots:5.1f} ns per neighbour slot (median of {args.repeats})")
    print(f"Numba / C = {best['numba'] / best['C']:.2f}")


if __name__ == "__main__":
    main()
