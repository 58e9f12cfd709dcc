"""The GPU backend on a real GPU: correctness against the CPU, then speed. Prints one table.

    python benchmarks/gpu_check.py [--cache DIR] [--json FILE]

(a) Correctness: the benchmark's 20,000-particle discharging bed (``siloflow bench``'s, 0.2 s after
    the opening), 2,000 steps on the CPU and on the GPU from the same state. Reported: the largest
    position and velocity differences after 1, 10, 100, 1,000 and 2,000 steps, next to those of two
    CPU runs whose start differs by one unit in the last place of the positions (what rounding
    alone grows into in this chaotic flow); contact, wall-contact and particle counts; the largest
    |ξ_ij + ξ_ji| of the GPU's two copies of each spring.
(b) Speed: dense polydisperse beds of N = 100,000 and 393,216 (the settled benchmark bed; larger
    ones are stacked copies of it, settled on the GPU for ``--settle`` s), with the tiny preset's
    soft contacts (Y = 120 MPa, Δt ≈ 1e-5 s) and with the paper's (Y = 120 GPa, Δt = 6.3e-7 s):
    GPU particle-steps per second, CPU (all cores) for scale, rebuilds, contacts per particle,
    device memory (the engine's arrays, and the GPU's used memory as the driver reports it).

Beds come from the bench cache (``--cache``, default as ``siloflow bench``); missing ones are
made on the GPU. Sizes, steps and the settling time are options, so the script also runs small
(e.g. under ``NUMBA_ENABLE_CUDASIM=1`` with ``--check-size 300 --sizes 600 --steps 4``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from siloflow import Engine, Material
from siloflow.bench import (BLOCK, BenchProblem, Bed, default_cache, discharging_bed, settle, settled_bed,
                            stacked_blocks, time_steps)
from siloflow.experiments import config_from_dict

PAPER_DT = 6.3e-7
CHECKPOINTS = (1, 10, 100, 1000, 2000)


def materials() -> dict[str, tuple[Material, float]]:
    """Contact law and Δt of each speed case."""
    tiny = config_from_dict({"preset": "tiny"})
    return {"tiny (Y=120 MPa)": (tiny.material.material(), tiny.time_step()),
            "paper (Y=120 GPa)": (Material(), PAPER_DT)}


def engine_for(bed: Bed, device: str, material: Material | None = None, dt: float | None = None) -> Engine:
    problem = BenchProblem.standard()
    return Engine(bed.positions, radii=bed.radii, species_table=problem.species,
                  material=material or problem.material, walls=problem.silo(bed.orifice_open),
                  velocities=bed.velocities, angular_velocities=bed.angular_velocities, dt=dt or problem.dt,
                  skin=problem.skin, device=device, force_dt=True)


def largest_difference(a: Engine, b: Engine) -> dict:
    if not np.array_equal(a.ids, b.ids):
        return {"same_particles": False, "n": [a.n, b.n]}
    return {"same_particles": True, "dx_m": float(np.abs(a.positions - b.positions).max()),
            "dv_m_s": float(np.abs(a.velocities - b.velocities).max())}


def correctness(n: int, steps: int, cache: Path, log) -> dict:
    bed = discharging_bed(n, cache, log=log)
    cpu, gpu = engine_for(bed, "cpu"), engine_for(bed, "gpu")
    perturbed = Bed(np.nextafter(bed.positions, np.inf), bed.radii, bed.orifice_open, bed.velocities,
                    bed.angular_velocities)
    twin = engine_for(perturbed, "cpu")
    trace = []
    done = 0
    for mark in [c for c in CHECKPOINTS if c <= steps] + ([steps] if steps not in CHECKPOINTS else []):
        for engine in (cpu, gpu, twin):
            engine.step(mark - done)
        done = mark
        trace.append({"steps": mark, "cpu_gpu": largest_difference(cpu, gpu),
                      "cpu_cpu_one_ulp": largest_difference(cpu, twin)})
        log(f"correctness after {mark} steps: {trace[-1]}")
    c_cpu, c_gpu = cpu.contacts(), gpu.contacts()
    return {"n": n, "steps": steps, "trace": trace,
            "pairs": [len(c_cpu.pairs), len(c_gpu.pairs)], "walls": [len(c_cpu.wall_pairs), len(c_gpu.wall_pairs)],
            "particles": [cpu.n, gpu.n], "rebuilds": [cpu.rebuilds, gpu.rebuilds],
            "spring_antisymmetry": gpu.backend.spring_copies()[0]}


def dense_bed(n: int, cache: Path, settle_time: float, log) -> Bed:
    """The settled benchmark bed of n particles when cached or small; otherwise copies of the
    20,000-particle one stacked 1.5 r_b apart, settled on the GPU for ``settle_time``."""
    if n <= BLOCK or (cache / "bench" / f"bed-{n}-seed1.npz").exists():
        return settled_bed(n, cache, log=log)  # cached, or made from a lattice on the CPU
    engine = engine_for(stacked_blocks(settled_bed(BLOCK, cache, log=log), n), "gpu")
    settle(engine, settle_time, log=log)
    return Bed(engine.positions, engine.radii)


def device_memory_used() -> int | None:
    """Bytes in use on the GPU as the driver reports them (None in the simulator)."""
    from numba import cuda
    free, total = cuda.current_context().get_memory_info()
    used = total - free
    return int(used) if math.isfinite(used) else None


def speed(sizes, steps: int, cpu_steps: int, cache: Path, settle_time: float, log) -> list[dict]:
    rows = []
    for n in sizes:
        bed = dense_bed(n, cache, settle_time, log)
        for name, (material, dt) in materials().items():
            row = {"n": n, "contacts": name, "dt": dt}
            for device, count in (("gpu", steps), ("cpu", cpu_steps)):
                if count == 0:
                    continue
                engine = engine_for(bed, device, material, dt)
                engine.step(20)  # compilation, the first rebuilds
                psps, wall, rebuilds, _ = time_steps(engine, count, chunk=max(count // 10, 1))
                row[f"{device}_psps"] = psps
                row[f"{device}_wall_s"] = wall
                row[f"{device}_steps"] = count
                if device == "gpu":
                    row.update(rebuilds=rebuilds, contacts_per_particle=2 * len(engine.contacts().pairs) / engine.n,
                               engine_bytes=engine.memory_bytes, device_used_bytes=device_memory_used(),
                               neighbour_slots=engine.capacities["neighbours"])
                del engine
            if "cpu_psps" in row:
                row["speedup"] = row["gpu_psps"] / row["cpu_psps"]
            log(f"speed: {row}")
            rows.append(row)
    return rows


def _mib(value) -> str:
    return "-" if value is None else f"{value / 2**20:.0f}"


def table(check: dict, rows: list[dict]) -> str:
    lines = [f"(a) CPU vs GPU, N = {check['n']:,}, discharging bed, {check['steps']} steps "
             f"(rebuilds cpu/gpu {check['rebuilds'][0]}/{check['rebuilds'][1]})",
             "| steps | max dx CPU-GPU (m) | max dv CPU-GPU (m/s) | max dx CPU-CPU 1 ulp (m) | max dv CPU-CPU 1 ulp (m/s) |",
             "|---|---|---|---|---|"]
    for t in check["trace"]:
        a, b = t["cpu_gpu"], t["cpu_cpu_one_ulp"]
        if a["same_particles"] and b["same_particles"]:
            lines.append(f"| {t['steps']} | {a['dx_m']:.2e} | {a['dv_m_s']:.2e} | {b['dx_m']:.2e} | {b['dv_m_s']:.2e} |")
        else:
            lines.append(f"| {t['steps']} | particles differ: {a.get('n')} | | {b.get('n')} | |")
    lines.append(f"contacts cpu/gpu {check['pairs'][0]}/{check['pairs'][1]}, wall contacts "
                 f"{check['walls'][0]}/{check['walls'][1]}, particles {check['particles'][0]}/{check['particles'][1]}, "
                 f"max |ξ_ij + ξ_ji| on the GPU {check['spring_antisymmetry']:.1e} m")
    lines += ["", "(b) speed", "| N | contacts | Δt (s) | GPU PSPS | CPU PSPS | GPU/CPU | rebuilds | contacts/particle "
              "| engine MiB | device used MiB | slots |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cpu = f"{r['cpu_psps']:.3g}" if "cpu_psps" in r else "-"
        ratio = f"{r['speedup']:.1f}" if "speedup" in r else "-"
        lines.append(f"| {r['n']:,} | {r['contacts']} | {r['dt']:.3g} | {r['gpu_psps']:.3g} | {cpu} | {ratio} | "
                     f"{r['rebuilds']} | {r['contacts_per_particle']:.2f} | {r['engine_bytes'] / 2**20:.0f} | "
                     f"{_mib(r['device_used_bytes'])} | {r['neighbour_slots']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cache", type=Path, default=None, help="bench bed cache (default as siloflow bench)")
    p.add_argument("--check-size", type=int, default=20_000)
    p.add_argument("--check-steps", type=int, default=2000)
    p.add_argument("--sizes", type=lambda s: [int(float(x)) for x in s.split(",")], default=[100_000, 393_216])
    p.add_argument("--steps", type=int, default=2000, help="timed GPU steps per case")
    p.add_argument("--cpu-steps", type=int, default=200, help="timed CPU steps per case (0: none)")
    p.add_argument("--settle", type=float, default=0.08, help="settling of a stacked bed on the GPU (s)")
    p.add_argument("--json", type=Path, help="also write everything here")
    args = p.parse_args(argv)
    from siloflow.engine import resolve_device
    resolve_device("gpu")  # a clear error when there is no GPU
    cache = args.cache or default_cache()

    def log(line):
        print(line, file=sys.stderr, flush=True)

    start = time.perf_counter()
    check = correctness(args.check_size, args.check_steps, cache, log)
    rows = speed(args.sizes, args.steps, args.cpu_steps, cache, args.settle, log)
    print(table(check, rows))
    print(f"(total {time.perf_counter() - start:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps({"correctness": check, "speed": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
