"""Make the version-1 checkpoints of tests/test_checkpoint_migration.py with siloflow at commit
e33d8ef (the last one whose checkpoints are version 1):

    git worktree add /tmp/old e33d8ef
    PYTHONPATH=/tmp/old/src:/tmp/old/benchmarks python tests/data/checkpoint_v1/make.py tests/data/checkpoint_v1

It runs benchmarks/kill_points.py's small run to its end keeping every checkpoint, and a branch
of its settled bed with a smaller orifice; it keeps a few checkpoints of each (settling, the
opening, the discharge) and the digests of what the uninterrupted runs wrote.
"""

import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

R_B = 1 / 64
OUTPUT = {"checkpoint_interval": 0.04, "keep_checkpoints": 100, "snapshot_contacts": False}
BRANCH = {"silo": {"orifice_radius": 2.5 * R_B}}


def digests(directory: Path, first_snapshot: int = 0) -> dict:
    """SHA-256 of the tables, the summary (less wall_time and the machine's threading) and each
    snapshot from index ``first_snapshot`` on."""
    out = {name: hashlib.sha256((directory / name).read_bytes()).hexdigest() for name in ("settling.csv", "flow.csv")}
    summary = json.loads((directory / "summary.json").read_text())
    summary.pop("wall_time")
    threads = summary.pop("threads")  # the layer and the cores are the machine's
    summary["steps_by_threads"] = threads.get("steps_by_threads")
    out["summary.json"] = hashlib.sha256(json.dumps(summary, sort_keys=True).encode()).hexdigest()
    for path in sorted((directory / "snapshots").glob("*.h5")):
        if int(path.stem) >= first_snapshot:
            out[f"snapshots/{path.name}"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def keep(run: Path, target: Path, pick) -> list[str]:
    from siloflow.experiments import read_checkpoint

    """Copy config.toml and the checkpoints that ``pick(record)`` chooses; their names."""
    target.mkdir(parents=True)
    shutil.copy(run / "config.toml", target / "config.toml")
    kept = []
    for path in sorted((run / "checkpoints").glob("checkpoint-*.npz")):
        _, record = read_checkpoint(path)
        if pick(record):
            shutil.copy(path, target / path.name)
            kept.append(path.name)
    return kept


def main(out: Path) -> None:
    import kill_points

    from siloflow.experiments import SiloRun, config_from_dict

    data = json.loads(json.dumps(kill_points.CONFIG))  # the small run, with every checkpoint kept
    data["output"].update(OUTPUT)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        config = config_from_dict(data, "v1", preset="tiny")
        SiloRun.create(config, tmp / "bed", threads=1).run(until="discharge")
        shutil.copytree(tmp / "bed", tmp / "run")
        SiloRun.resume(tmp / "run", threads=1).run()
        branch = json.loads(json.dumps(data))
        for section, values in BRANCH.items():
            branch[section].update(values)
        SiloRun.branch(tmp / "bed", config_from_dict(branch, "v1-branch", preset="tiny"), tmp / "branch",
                       threads=1).run()
        seen: set = set()

        def first_of_each(record):  # the first checkpoint inside each phase, and the opening
            key = (record["phase"], record["row"] == 0)
            if key in seen or record["phase"] == "done" or (record["phase"].startswith("settle") and record["row"] == 0):
                return False
            seen.add(key)
            return True

        cases = {"run": keep(tmp / "run", out / "run", first_of_each)}
        seen.clear()
        cases["branch"] = keep(tmp / "branch", out / "branch", lambda r: r["phase"] == "discharge" and r["row"] > 0
                               and not seen and not seen.add(1))
        expected = {name: digests(tmp / name) for name in ("run", "branch")}
        from siloflow.experiments import read_checkpoint
        counts = {}
        for name, kept in cases.items():
            for checkpoint in kept:
                counts[f"{name}/{checkpoint}"] = read_checkpoint(out / name / checkpoint)[1]["snapshots"]
        (out / "expected.json").write_text(json.dumps({"cases": cases, "snapshots_at": counts,
                                                       "digests": expected}, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
