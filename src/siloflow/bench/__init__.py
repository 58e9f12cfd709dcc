"""``siloflow bench``: the fixed silo benchmark (:mod:`.problem`), timed in siloflow and in LIGGGHTS
side by side (:mod:`.timing`, :mod:`.liggghts`). It drives the engine like the experiments do
and is used by nothing else in the package."""

from .liggghts import PeerFailed, PeerMissing, compare_hopper, find_liggghts, run_liggghts
from .problem import (BLOCK, PHASES, SIZES, Bed, BenchProblem, benchmark_beds, check_size, default_cache,
                      discharging_bed, hopper_bed, hopper_problem, lattice_in_cylinder, settle, settled_bed,
                      stacked_blocks)
from .timing import ratios, run_bench, run_siloflow, time_steps, variant

__all__ = ["BLOCK", "PHASES", "SIZES", "Bed", "BenchProblem", "benchmark_beds", "check_size", "default_cache",
           "discharging_bed", "hopper_bed", "hopper_problem", "lattice_in_cylinder", "settle", "settled_bed", "stacked_blocks",
           "PeerFailed", "PeerMissing", "compare_hopper", "find_liggghts", "run_liggghts", "ratios", "run_bench",
           "run_siloflow", "time_steps", "variant"]
