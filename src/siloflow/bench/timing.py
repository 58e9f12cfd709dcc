"""Timing siloflow (and LIGGGHTS, :mod:`siloflow.bench.liggghts`) on the benchmark's beds:
``siloflow bench``. PSPS = particle-steps per second = Σ particles × steps / wall seconds of
stepping, compilation and set-up excluded.
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from ..engine import Engine, resolve_device
from . import liggghts
from .problem import PHASES, SIZES, Bed, BenchProblem, benchmark_beds, check_size


def _kinetic(engine: Engine) -> float:
    e = engine.energy()
    return e["kinetic_translational"] + e["kinetic_rotational"]


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_steps(engine: Engine, steps: int, chunk: int) -> tuple[float, float, int, int]:
    """Run ``steps`` steps in calls of ``chunk``; returns (PSPS, wall s, rebuilds, particles at the end).
    Particle-steps count each call's particles as the mean of its start and end."""
    rebuilds = engine.rebuilds
    particle_steps = 0.0
    start = time.perf_counter()
    for _ in range(max(steps // chunk, 1)):
        n = engine.n
        engine.step(chunk)
        particle_steps += chunk * (n + engine.n) / 2
    wall = time.perf_counter() - start
    return particle_steps / wall, wall, engine.rebuilds - rebuilds, engine.n


def run_siloflow(beds: dict[str, Bed], steps: int, threads: int | None = None, device: str = "cpu") -> list[dict]:
    """Time ``steps`` steps from each phase's bed; one result row per phase (see :func:`run_bench`).
    ``threads``: a fixed count, or None for the engine's tuner; the row's ``threads`` says which,
    ``workers`` the count the engine ran on last and ``thread_steps`` the steps on each count."""
    problem = BenchProblem.standard()
    rows = []
    for phase, bed in beds.items():
        engine = problem.engine(bed, threads, device=device)
        engine.step(10)  # compilation (from the on-disk cache after the first run) and the first rebuild
        n0 = engine.n
        contacts = 2 * len(engine.contacts().pairs) / n0
        before = dict(engine.thread_steps)
        psps, wall, rebuilds, n_end = time_steps(engine, steps, chunk=max(steps // 10, 1))
        timed = {t: k - before.get(t, 0) for t, k in engine.thread_steps.items() if k > before.get(t, 0)}
        rows.append(dict(code="siloflow", device=engine.device, phase=phase, n=bed.n, psps=psps, wall_s=wall,
                         steps=steps, rebuilds=rebuilds, particles=(n0 + n_end) / 2, particles_end=n_end,
                         threads=threads, workers=engine.threads_used, thread_steps=timed,
                         contacts_per_particle=contacts,
                         kinetic_energy=_kinetic(engine), memory_mib=engine.memory_bytes / 2**20,
                         peak_rss_mib=_peak_rss_mib()))
    return rows


def run_bench(sizes=SIZES, steps: int = 2000, threads=(), peer: str | None = None,
              repeats: int = 1, phases=PHASES, cache: Path | None = None, workdir: Path | None = None,
              ranks: int = 2, log=None, on_row=None, device: str = "cpu", tuned: bool = True) -> list[dict]:
    """Time siloflow (and the peer) on each size: per repeat, siloflow's phases with the thread
    count its tuner chooses (unless not ``tuned``) and with each fixed count of ``threads``, then
    the peer's from the same beds, so that all of them alternate. Returns every row (also passed
    to ``on_row`` as it is measured); :func:`ratios` sums them up.

    ``peer``: None or "liggghts" (:func:`siloflow.bench.liggghts.run_liggghts`, run in
    ``workdir``/liggghts-N with ``mpirun -np ranks``). Raises PeerMissing before any timing when
    the peer is not installed. ``device``: where siloflow runs (and settles the beds it makes).
    """
    for name, value in (("steps", steps), ("repeats", repeats)):
        if int(value) != value or value < 1:
            raise ValueError(f"bench: {name} = {value!r} must be a positive integer")
    bad = [p for p in phases if p not in PHASES]
    if bad:
        raise ValueError(f"bench: phase {bad[0]!r} is not one of {', '.join(PHASES)}")
    variants = ([None] if tuned else []) + [int(t) for t in threads]
    if not variants:
        raise ValueError("bench: nothing to time (no fixed thread count and not tuned)")
    if peer not in (None, "liggghts"):
        raise ValueError(f"bench: peer {peer!r} is not known (liggghts)")
    for n in sizes:  # before any bed is made: a size that cannot fit would only exhaust the memory
        check_size(n)
    device = resolve_device(device)
    if peer:
        liggghts.find_liggghts()
    rows = []
    with tempfile.TemporaryDirectory(prefix="siloflow-bench-") as scratch:
        base = Path(workdir) if workdir is not None else Path(scratch)
        for n in sizes:
            beds = benchmark_beds(n, phases, cache, log=log, device=device)
            for repeat in range(repeats):
                measured = [row for count in variants for row in run_siloflow(beds, steps, count, device)]
                if peer:
                    measured += liggghts.run_liggghts(beds, steps, base / f"liggghts-{n}", ranks)
                for row in measured:
                    row.update(size=n, repeat=repeat)
                    rows.append(row)
                    if on_row:
                        on_row(row)
    return rows


def variant(row: dict) -> str:
    """What a row timed: "siloflow" (its tuner's thread count), "siloflow 2t" (two fixed threads),
    or the peer's name."""
    if row["code"] != "siloflow" or row.get("threads") is None:
        return row["code"]
    return f"siloflow {row['threads']}t"


def ratios(rows: list[dict]) -> list[dict]:
    """Per size (the N asked for; a discharge bed holds a few particles less) and phase: the
    median PSPS of each variant (:func:`variant`) over the repeats, and the ratio of each
    siloflow variant to the peer's (``ratios``) and to siloflow on one fixed thread
    (``speedups``), where those were timed (nothing where nothing is compared). The ratios are of medians: with the codes
    alternating, a drift of the host's speed hits all of them alike."""
    out = []
    for n in sorted({r["size"] for r in rows}):
        for phase in PHASES:
            sel = [r for r in rows if r["size"] == n and r["phase"] == phase]
            if not sel:
                continue
            median = {name: float(np.median([r["psps"] for r in sel if variant(r) == name]))
                      for name in sorted({variant(r) for r in sel})}
            ours = [name for name in median if name.startswith("siloflow")]
            peers = [name for name in median if not name.startswith("siloflow")]
            one = median.get("siloflow 1t")
            if not (peers or (one and len(ours) > 1)):
                continue
            out.append(dict(kind="ratio", n=n, phase=phase, psps=median, peer=peers[0] if peers else None,
                            ratios={name: median[name] / median[peers[0]] for name in ours} if peers else {},
                            speedups={name: median[name] / one for name in ours} if one else {}))
    return out
