"""Hertz–Mindlin in a conical hopper: siloflow against LIGGGHTS 3.8 from the same state.

The problem (siloflow.bench.hopper_problem): the benchmark's 7 species and silo
(R_c = 16 r_b, orifice 5 r_b, outlet 10 r_b below it) with a hopper of half-angle 30°,
Hertz–Mindlin with Y = 120 MPa, ν = 0.3, e = 0.88, μ = 0.5 (walls too), Δt = 1e-5 s, skin
0.2 r_min. The bed (bench.hopper_bed, cached in ~/.cache/siloflow/bench): the benchmark's settled
bed lifted into the cylinder, settled in the hopper with the orifice closed, then discharged for
0.25 s. From it, without contact history, both codes run the same steps: siloflow with its
analytic cone, LIGGGHTS with `pair_style gran model hertz tangential history` and the cone and
cylinder as one STL mesh (siloflow.bench.liggghts.hopper_stl, 360 segments). Compared: the kinetic energy
after the steps and the particles that left.

    python benchmarks/liggghts_hopper.py [--n 20000] [--steps 200] [--ranks 2]

Exit status 0 when the energies agree within 3 % and the same particles left.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from siloflow.bench import compare_hopper

RESULTS = Path(__file__).parent / "results"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=20_000)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--ranks", type=int, default=2)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="siloflow-hopper-") as scratch:
        result = compare_hopper(args.n, args.steps, Path(scratch), ranks=args.ranks,
                                log=lambda s: print(s, file=sys.stderr, flush=True))
    ours, theirs = result["kinetic_siloflow"], result["kinetic_liggghts"]
    result["kinetic_difference"] = ours / theirs - 1
    result["same_particles_left"] = result["left_siloflow"] == result["left_liggghts"]
    print(f"N = {result['n']:,}, {args.steps} steps from the same discharging hopper bed (Hertz–Mindlin)")
    print(f"  kinetic energy   siloflow {ours:.6g} J   LIGGGHTS {theirs:.6g} J   "
          f"difference {100 * result['kinetic_difference']:+.2f} %")
    print(f"  particles left   siloflow {len(result['left_siloflow'])}   LIGGGHTS {len(result['left_liggghts'])}   "
          f"same ids: {result['same_particles_left']}")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "liggghts_hopper.json").write_text(json.dumps(result, indent=1))
    return 0 if abs(result["kinetic_difference"]) < 0.03 and result["same_particles_left"] else 1


if __name__ == "__main__":
    sys.exit(main())
