"""Checkpoints: the engine's full state and the run's own state in one verified file.

A checkpoint is an uncompressed ``.npz`` (a zip of ``.npy`` arrays) holding the arrays of an
:class:`~siloflow.engine.EngineState` (contact springs by particle id, so it does not depend on the
neighbour list), a JSON record (engine scalars and the run's record: its
:class:`~siloflow.experiments.state.RunState`, config and tables) and a SHA-256 digest of all of
it. A checkpoint of an older version is read through :func:`migrate`, the one place that knows
the older records. It is written to a temporary name, flushed to disk and renamed, so a crash
leaves either the old file set or the new one; a truncated or altered file fails the zip CRC or
the digest and is refused. The newest ``keep`` checkpoints are kept; a state holding a value
that is not finite is never written.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np

from ..engine import EngineState
from ..io.durable import durable_file
from ..io.rundir import CHECKPOINT_PATTERN as PATTERN

FORMAT = "siloflow.checkpoint"
VERSION = 2  # 2: the run's record is {"state": RunState, "config", "tables"}; 1: one flat dict


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason."""


def _digest(meta: str, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(meta.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_checkpoint(directory: str | Path, state: EngineState, run: dict, keep: int = 2) -> Path:
    """Write ``state`` and the JSON-ready ``run`` record atomically; delete all but the newest
    ``keep`` checkpoints. Returns the new file."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    arrays = {name: np.asarray(getattr(state, name)) for name in EngineState.ARRAYS}
    for name, a in arrays.items():
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise CheckpointError(f"checkpoint at step {state.steps} not written: {name} holds a value that is not "
                                  "finite (the last good checkpoint is kept)")
    engine = {name: getattr(state, name) for name in EngineState.SCALARS}
    meta = json.dumps({"format": FORMAT, "version": VERSION, "engine": engine, "run": run})
    path = directory / f"checkpoint-{state.steps:012d}.npz"
    with durable_file(path) as tmp, open(tmp, "wb") as f:  # a file object: savez would add ".npz" to a name
        np.savez(f, meta=np.array(meta), sha256=np.array(_digest(meta, arrays)), **arrays)
    for old in sorted(directory.glob(PATTERN))[:-keep]:
        old.unlink()
    return path


def read_checkpoint(path: str | Path) -> tuple[EngineState, dict]:
    """The engine state and run record of a checkpoint; CheckpointError if it is damaged."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            contents = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupt ({error})") from None
    missing = [k for k in ("meta", "sha256", *EngineState.ARRAYS) if k not in contents]
    if missing:
        raise CheckpointError(f"checkpoint {path} is incomplete (no {missing[0]})")
    meta = str(contents.pop("meta"))
    digest = str(contents.pop("sha256"))
    if _digest(meta, contents) != digest:
        raise CheckpointError(f"checkpoint {path} is corrupt (its SHA-256 does not match)")
    record = json.loads(meta)
    version = record.get("version")
    if record.get("format") != FORMAT or version not in MIGRATIONS and version != VERSION:
        raise CheckpointError(f"checkpoint {path} is not a version-1 to {VERSION} siloflow checkpoint")
    return EngineState(**contents, **record["engine"]), migrate(record["run"], version)


def _from_version_1(run: dict) -> dict:
    """Version 1 kept the run's state, config and tables in one dict, the flow measurements'
    running values (mass_out, last_outflow, surface) among the state's keys; records older still
    lack some keys (config, tables, thread_steps, last_outflow, packing)."""
    run = dict(run)
    out = {key: run.pop(key) for key in ("config", "tables") if key in run}
    operations = {"flow_rate": {"mass_out": run.pop("mass_out", 0.0), "last_outflow": run.pop("last_outflow", 0.0)},
                  "free_surface": {"surface": run.pop("surface", [])}}
    fields = ("phase", "row", "settle_rows", "flow_rows", "snapshots", "wall_time", "discharge_start_step",
              "reinserted_mass", "reinserted_count", "settling", "clogged", "packing", "thread_steps", "rng")
    out["state"] = {key: run[key] for key in fields if key in run} | {"operations": operations}
    return out


# version → the function that brings its run record to the next version
MIGRATIONS = {1: _from_version_1}


def migrate(run: dict, version: int) -> dict:
    """The run record of a checkpoint of ``version`` as this version writes it."""
    while version != VERSION:
        run, version = MIGRATIONS[version](run), version + 1
    return run


def checkpoints(directory: str | Path) -> list[Path]:
    """Checkpoint files in ``directory``, oldest first."""
    return sorted(Path(directory).glob(PATTERN))


def latest_checkpoint(directory: str | Path) -> tuple[Path, EngineState, dict, list[tuple[Path, str]]]:
    """The newest usable checkpoint in ``directory``, and (file, reason) for each newer one that
    was refused. Nothing is changed here: the caller renames the refused files (:func:`set_aside`)
    once it goes on from the usable one."""
    refused = []
    for path in reversed(checkpoints(directory)):
        try:
            state, run = read_checkpoint(path)
        except CheckpointError as error:
            refused.append((path, str(error)))
            continue
        return path, state, run, refused
    reason = f"; refused: {refused[0][1]}" if refused else ""
    raise CheckpointError(f"no usable checkpoint in {directory}{reason}")


def set_aside(path: Path) -> Path:
    """Rename a refused checkpoint ``*.corrupt`` (kept, never deleted); returns the new name."""
    target = path.with_name(path.name + ".corrupt")
    path.rename(target)
    return target
