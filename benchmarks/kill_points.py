"""Kill a small run at its file-writing system calls, resume it, and compare with an uninterrupted run.

    python benchmarks/kill_points.py                 # every write point of the small run
    python benchmarks/kill_points.py --sample 40     # 40 points, spread over the kinds of write
    python benchmarks/kill_points.py --twice 10      # also kill the resume itself, then resume again

strace (``-e inject=SYSCALL:signal=KILL:when=N``) delivers SIGKILL to the run as it enters its N-th
call of SYSCALL: no clean-up runs, exactly like a kill or a power cut at that instant (data the
kernel had accepted survives a kill, not a power cut; fsync is one of the points). The points are
the calls of the main thread, which does all the writing, that touch the run directory: the
snapshots, checkpoints, tables, status, summary and log. After each kill the run is resumed
(``restart=True``, as when it died before its first checkpoint) and its tables, summary (less
wall_time) and every snapshot file must be byte-identical to the uninterrupted run's.

Prints how many points it tried and how many resumed identically, and the ones that did not.
The test suite runs a sample (tests/test_crash_safety.py).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

SYSCALLS = ("write", "pwrite64", "rename", "unlink", "fsync", "fdatasync", "ftruncate", "mkdir")
R_B = 1 / 64
# Small and soft, with a long time step and short settling phases, so that a run under strace
# takes seconds: 120 particles, 10 checkpoints, 7 snapshots, about 800 write points.
CONFIG = {
    "seed": 5,
    "particles": {"count": 120},
    "material": {"youngs_modulus": 1.2e7},
    "silo": {"cylinder_radius": 8 * R_B, "orifice_radius": 3 * R_B},
    "protocol": {"gas_solid_fraction": 0.38, "settle_threshold": 1e-3, "settle_max_time": 0.3,
                 "discharge_duration": 0.1},
    "numerics": {"dt_fraction": 0.05},
    "measurements": {"interval": 0.02},
    "output": {"snapshot_interval": 0.02, "checkpoint_interval": 0.1},
}
DRIVER = """
import json, os, sys
from siloflow.experiments import SiloRun, RunFinished, config_from_dict
directory, mode = sys.argv[1], sys.argv[2]
if mode == "create" or not os.path.exists(os.path.join(directory, "config.toml")):  # killed before it was written
    SiloRun.create(config_from_dict(json.loads(sys.argv[3]), "kill-points", preset="tiny"), directory, threads=1).run()
else:
    try:
        SiloRun.resume(directory, threads=1, restart=True).run()
    except RunFinished:
        pass
"""
_CALL = re.compile(r"^(\d+)\s+(\w+)\((.*)$")  # with -f strace starts each line with the thread's id


def run_driver(directory: Path, mode: str, inject: tuple[str, int] | None = None, trace: Path | None = None,
               timeout: float = 600) -> int:
    """Run the small run (``mode`` "create" or "resume") in ``directory``, under strace when a
    trace or a kill point is asked for; returns the exit status (-9 or 137: killed)."""
    # sys.executable as started, not resolved: a venv's python links to the base interpreter
    command = [sys.executable, "-c", DRIVER, str(directory), mode, json.dumps(CONFIG)]
    if inject or trace:
        # -f: every thread (strace 6.1 does not deliver injected signals with --seccomp-bpf)
        prefix = ["strace", "-qq", "-f", "-e", "trace=" + ",".join(SYSCALLS)]
        if trace:
            prefix += ["-y", "-o", str(trace)]
        else:
            prefix += ["-o", os.devnull]
        if inject:
            prefix += ["-e", f"inject={inject[0]}:signal=KILL:when={inject[1]}"]
        command = prefix + command
    done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=timeout)
    if done.returncode not in (0, -9, 137):
        raise RuntimeError(f"{mode} in {directory} failed: {done.stderr.strip().splitlines()[-1:]}")
    return done.returncode


def write_points(trace: Path, directory: Path) -> list[tuple[str, int, str]]:
    """(syscall, its ordinal among that thread's calls of that syscall, file kind) of every traced
    call that touches ``directory`` (strace counts ``when=`` per thread; one thread writes)."""
    counts: dict[tuple[str, str], int] = {}
    points = []
    for line in trace.read_text().splitlines():
        match = _CALL.match(line)
        if not match or match.group(2) not in SYSCALLS:
            continue
        thread, name, rest = match.groups()
        counts[thread, name] = counts.get((thread, name), 0) + 1
        if str(directory) in rest:
            points.append((name, counts[thread, name], _kind(rest, directory)))
    return points


def _kind(arguments: str, directory: Path) -> str:
    path = arguments.split(str(directory), 1)[1]
    for kind in ("snapshots", "checkpoints", "flow.csv", "settling.csv", "status.json", "summary.json", "log.txt",
                 "config.toml", "resolved.json", ".lock"):
        if kind in path.split(">")[0].split('"')[0]:
            return kind
    return "directory"


def outputs(directory: Path) -> dict[str, bytes]:
    """What must match the uninterrupted run: the tables, the summary less wall_time, each snapshot."""
    out = {name: (directory / name).read_bytes() for name in ("settling.csv", "flow.csv")}
    summary = json.loads((directory / "summary.json").read_text())
    summary.pop("wall_time")
    out["summary.json"] = json.dumps(summary, sort_keys=True).encode()
    for path in sorted((directory / "snapshots").glob("*.h5")):
        out[f"snapshots/{path.name}"] = path.read_bytes()
    return out


def reference(workdir: Path) -> tuple[dict[str, bytes], list[tuple[str, int, str]]]:
    """An uninterrupted run under strace (after one that fills Numba's cache): its outputs and
    its write points."""
    run_driver(workdir / "warm-up", "create")
    directory = workdir / "reference"
    status = run_driver(directory, "create", trace=workdir / "trace.txt")
    if status != 0:
        raise RuntimeError(f"the reference run failed (exit status {status})")
    return outputs(directory), write_points(workdir / "trace.txt", directory)


def killed_and_resumed(workdir: Path, name: str, points: list[tuple[str, int]]) -> tuple[bool, str]:
    """Kill the run at ``points[0]``, each later resume at the next point, resume to the end;
    (whether every kill landed, the directory)."""
    directory = workdir / name
    landed = True
    for k, (syscall, ordinal) in enumerate(points):
        status = run_driver(directory, "create" if k == 0 else "resume", inject=(syscall, ordinal))
        landed &= status in (-9, 137)
    run_driver(directory, "resume")
    return landed, str(directory)


def sample(points, count: int, seed: int = 0) -> list:
    """``count`` points spread over the (syscall, file kind) groups, at random within each."""
    rng = random.Random(seed)
    groups: dict[tuple[str, str], list] = {}
    for point in points:
        groups.setdefault((point[0], point[2]), []).append(point)
    chosen, keys = [], sorted(groups)
    while len(chosen) < min(count, len(points)):
        for key in keys:
            if groups[key] and len(chosen) < count:
                chosen.append(groups[key].pop(rng.randrange(len(groups[key]))))
    return chosen


def sweep(workdir: Path, count: int | None, twice: int = 0, workers: int = 1, log=print, skip: int = 0) -> dict:
    """Kill at ``count`` sampled points (all when None) and in ``twice`` more runs kill the resume
    too, ``workers`` trials at a time, leaving out the first ``skip`` (of a sweep cut short);
    returns {"tried", "identical", "failures", "missed" (kills that did not land: the run ended
    first)}. A trial that fails to run (a resume that errs, a timeout) counts as a failure."""
    expected, points = reference(workdir)
    chosen = points if count is None else sample(points, count)
    log(f"{len(points)} write points in the reference run; trying {len(chosen)}"
        + (f" (+{twice} with a second kill in the resume)" if twice else ""))
    plans = [[(p[0], p[1])] for p in chosen]
    rng = random.Random(1)
    plans += [[(a[0], a[1]), (b[0], b[1])] for a, b in (rng.sample(points, 2) for _ in range(twice))]

    plans = plans[skip:]

    def trial(k):
        name = f"kill-{skip + k:04d}"
        try:
            landed, directory = killed_and_resumed(workdir, name, plans[k])
            got = outputs(Path(directory))
        except (RuntimeError, OSError, subprocess.TimeoutExpired, ValueError) as error:
            return {"kills": plans[k], "differ": [f"({type(error).__name__}: {str(error)[:200]})"], "landed": True}
        shutil.rmtree(directory)
        differ = sorted(key for key in expected.keys() | got.keys() if expected.get(key) != got.get(key))
        return {"kills": plans[k], "differ": differ, "landed": landed}

    failures, missed = [], 0
    with ThreadPoolExecutor(workers) as pool:
        for k, result in enumerate(pool.map(trial, range(len(plans)))):
            missed += not result["landed"]
            if result["differ"]:
                failures.append(result)
                log(f"  kill-{skip + k:04d} {result['kills']}: DIFFERS in {', '.join(result['differ'][:5])}")
            if (k + 1) % 50 == 0:
                log(f"  {k + 1} of {len(plans)} tried, {len(failures)} differ")
    return {"tried": len(plans), "identical": len(plans) - len(failures), "failures": failures, "missed": missed}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sample", type=int, help="try this many points (default: every one)")
    parser.add_argument("--twice", type=int, default=0, help="also this many runs killed again during the resume")
    parser.add_argument("--workers", type=int, default=1, help="trials at a time (default 1)")
    parser.add_argument("--skip", type=int, default=0, help="leave out the first SKIP trials (continue a sweep)")
    parser.add_argument("--keep", type=Path, help="work here and keep it (default: a temporary directory)")
    args = parser.parse_args()
    if shutil.which("strace") is None:
        print("strace is not installed (apt install strace)", file=sys.stderr)
        return 2
    workdir = args.keep or Path(tempfile.mkdtemp(prefix="siloflow-kill-"))
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        result = sweep(workdir, args.sample, args.twice, args.workers, skip=args.skip)
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)
    print(f"tried {result['tried']} kill points: {result['identical']} resumed byte-identical, "
          f"{len(result['failures'])} did not ({result['missed']} kill(s) did not land)")
    return 0 if not result["failures"] else 1


if __name__ == "__main__":
    sys.exit(main())
