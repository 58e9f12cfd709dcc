"""A run directory on disk: the one place that knows its file names, formats and JSON keys.

    config.toml      the full input configuration (every key explicit)
    resolved.json    derived values: species radii, masses, contact tables, Δt, ...
    settling.csv     energies while the bed settles (one row per measurement interval)
    flow.csv         the discharge, one row per measurement interval (docs/experiment.md)
    snapshots/       one HDF5 file per snapshot (siloflow.io.snapshots); old runs: snapshots.h5
    checkpoints/     the newest checkpoints (siloflow.experiments.checkpoint)
    status.json      phase, simulated time and speed, rewritten every row
    summary.json     steady-state flow rates, written at the end
    log.txt          one line per event
    .lock            held (flock) by the one process that writes the run

Every whole-file write goes to a temporary name, is fsynced and renamed over the old file, so a
kill at any instant leaves the old file or the new one. The experiment writes through
:class:`RunDirectory`; ``cg``, ``report``, ``reproduce`` and ``siloflow info`` read through it.
It knows nothing of the engine.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import json
import os
import shutil
import time
import tomllib
from pathlib import Path

import numpy as np

from .durable import fsync_directory, write_atomic
from .snapshots import SnapshotSeries

CONFIG, RESOLVED, STATUS, SUMMARY, LOG = "config.toml", "resolved.json", "status.json", "summary.json", "log.txt"
TABLES = ("settling.csv", "flow.csv")
SNAPSHOTS, LEGACY_SNAPSHOTS, CHECKPOINTS, LOCK = "snapshots", "snapshots.h5", "checkpoints", ".lock"
# What a run writes: ``--force`` replaces these, a restart moves them aside, nothing else is touched.
RUN_FILES = (CONFIG, RESOLVED, *TABLES, SNAPSHOTS, LEGACY_SNAPSHOTS, CHECKPOINTS, STATUS, SUMMARY, LOG)


def read_table(path: str | Path) -> dict[str, np.ndarray]:
    """A CSV file with a header row as {column: array}; numeric columns as float64."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path}: empty file (no header)")
    header, body = rows[0], rows[1:]
    short = next((k for k, r in enumerate(body) if len(r) != len(header)), None)
    if short is not None:
        raise ValueError(f"{path}: row {short + 1} has {len(body[short])} values, the header {len(header)}")
    out = {}
    for k, name in enumerate(header):
        column = [r[k] for r in body]
        try:
            out[name] = np.array(column, dtype=float)
        except ValueError:
            out[name] = np.array(column)
    return out


class RunDirectoryError(ValueError):
    """A run directory that cannot be read or written as asked; one line naming the path."""


def os_error_line(error: OSError, path) -> str:
    """One line for a failed file operation: the path and the reason (disk full, read-only, ...)."""
    reason = error.strerror or str(error)
    if error.errno == errno.ENOSPC and not reason.startswith("no space left"):
        reason = "no space left on the device"
    return f"{path}: {reason}" if path else reason


class RunLock:
    """An advisory lock (``flock``) on a run directory, held while a process writes the run. It
    dies with the process, so a killed run never leaves a stale lock."""

    def __init__(self, directory: Path):
        self.path = directory / LOCK
        self._file = None

    def acquire(self) -> None:
        handle = open(self.path, "a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise RunDirectoryError(f"{self.path.parent} is in use by {holder}; wait for it to end or stop it "
                                    "first") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"siloflow process {os.getpid()} on {os.uname().nodename}\n")
        handle.flush()
        self._file = handle

    def release(self) -> None:
        if self._file is not None:
            self._file.close()  # closing drops the flock
            self._file = None

    @property
    def held(self) -> bool:
        return self._file is not None


class RunDirectory:
    """Typed access to the files of one run (see the module docstring); ``path`` need not exist."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.lock = RunLock(self.path)

    def __repr__(self) -> str:
        return f"RunDirectory({str(self.path)!r})"

    def file(self, name: str) -> Path:
        return self.path / name

    # ------------------------------------------------------------------ what is there
    @property
    def is_run(self) -> bool:
        return (self.path / CONFIG).is_file()

    def present(self) -> list[str]:
        """The run files that exist here, in RUN_FILES order."""
        return [name for name in RUN_FILES if (self.path / name).exists()] if self.path.is_dir() else []

    def require_run(self) -> None:
        if not self.path.is_dir():
            raise RunDirectoryError(f"{self.path} is not a directory")
        if not self.is_run:
            raise RunDirectoryError(f"{self.path}: not a siloflow run directory ({CONFIG} is missing)")

    # ------------------------------------------------------------------ reading
    def config_text(self) -> str:
        path = self.path / CONFIG
        try:
            return path.read_bytes().decode("utf-8")
        except UnicodeDecodeError:
            raise RunDirectoryError(f"{path} is not a UTF-8 text file") from None

    def config_data(self) -> dict:
        """config.toml as a dict (validate it with ``siloflow.experiments.config_from_dict``)."""
        try:
            return tomllib.loads(self.config_text())
        except tomllib.TOMLDecodeError as error:
            raise RunDirectoryError(f"{self.path / CONFIG}: not valid TOML ({error})") from None

    def _json(self, name: str) -> dict | None:
        path = self.path / name
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_bytes().decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise RunDirectoryError(f"{path} is damaged (not JSON: {error})") from None
        if not isinstance(data, dict):
            raise RunDirectoryError(f"{path} is damaged (not a JSON object)")
        return data

    def resolved(self) -> dict | None:
        return self._json(RESOLVED)

    def status(self) -> dict | None:
        return self._json(STATUS)

    def summary(self) -> dict | None:
        return self._json(SUMMARY)

    def table_path(self, name: str) -> Path:
        if name not in TABLES:
            raise ValueError(f"table {name!r} is not one of {', '.join(TABLES)}")
        return self.path / name

    def table_text(self, name: str) -> str | None:
        path = self.table_path(name)
        if not path.exists():
            return None
        try:
            return path.read_bytes().decode("utf-8")
        except UnicodeDecodeError:
            raise RunDirectoryError(f"{path} is damaged (not UTF-8 text)") from None

    def table(self, name: str) -> dict:
        """A table as {column: array} (:func:`read_table`)."""
        path = self.table_path(name)
        if not path.exists():
            raise RunDirectoryError(f"{path} is missing")
        try:
            return read_table(path)
        except (UnicodeDecodeError, ValueError, IndexError) as error:
            raise RunDirectoryError(f"{path} is damaged ({error})") from None

    def table_rows(self, name: str) -> int:
        text = self.table_text(name)
        return 0 if text is None else max(0, len(text.splitlines()) - 1)

    @property
    def snapshots(self) -> SnapshotSeries:
        """The run's snapshot series (``snapshots/``, or ``snapshots.h5`` of runs written before)."""
        legacy = self.path / LEGACY_SNAPSHOTS
        if legacy.exists() and not (self.path / SNAPSHOTS).exists():
            return SnapshotSeries(legacy)
        return SnapshotSeries(self.path / SNAPSHOTS)

    @property
    def checkpoints(self) -> Path:
        return self.path / CHECKPOINTS

    # ------------------------------------------------------------------ writing (hold the lock)
    def make(self) -> bool:
        """Create the directory (and its parents); True when it did not exist before."""
        if self.path.exists():
            if not self.path.is_dir():
                raise RunDirectoryError(f"{self.path} exists and is not a directory")
            return False
        try:
            self.path.mkdir(parents=True)
        except OSError as error:
            raise RunDirectoryError(os_error_line(error, self.path)) from None
        return True

    def write_text(self, name: str, text: str) -> None:
        write_atomic(self.path / name, text.encode())

    def write_json(self, name: str, data: dict) -> None:
        self.write_text(name, json.dumps(data, indent=2) + "\n")

    def append_row(self, name: str, line: str) -> None:
        """Append one line to a table (its authoritative copy is in the checkpoints)."""
        with open(self.table_path(name), "a") as f:
            f.write(line)

    def log(self, message: str) -> None:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        with open(self.path / LOG, "a") as f:
            f.write(f"{stamp} {message}\n")

    def remove_run_files(self) -> None:
        """Delete what a run writes here (``--force``); other files are left alone."""
        for name in self.present():
            path = self.path / name
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        fsync_directory(self.path)

    def move_aside(self) -> Path | None:
        """Move every run file into ``previous-<time>/`` (a restart keeps what was there); returns it."""
        names = self.present()
        if not names:
            return None
        stamp = time.strftime("%Y%m%d-%H%M%S")
        target = self.path / f"previous-{stamp}"
        k = 1
        while target.exists():
            k += 1
            target = self.path / f"previous-{stamp}-{k}"
        target.mkdir()
        for name in names:
            os.replace(self.path / name, target / name)
        fsync_directory(self.path)
        return target


__all__ = ["RunDirectory", "RunDirectoryError", "RunLock", "RUN_FILES", "TABLES", "os_error_line", "read_table"]
