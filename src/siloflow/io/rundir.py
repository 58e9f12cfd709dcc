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
It also holds a run's lifecycle on disk: making and locking the directory, undoing a failed
start, and the repairs of a resume (tables made the checkpoint's, snapshots after it removed).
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
from .snapshots import SnapshotSeries, SnapshotWriter

CONFIG, RESOLVED, STATUS, SUMMARY, LOG = "config.toml", "resolved.json", "status.json", "summary.json", "log.txt"
TABLES = ("settling.csv", "flow.csv")
SNAPSHOTS, LEGACY_SNAPSHOTS, CHECKPOINTS, LOCK = "snapshots", "snapshots.h5", "checkpoints", ".lock"
CHECKPOINT_PATTERN = "checkpoint-*.npz"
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

    def checkpoint_files(self) -> list[Path]:
        """The checkpoint files, oldest first."""
        return sorted((self.path / CHECKPOINTS).glob(CHECKPOINT_PATTERN))

    def info(self) -> dict:
        """What the directory holds, for ``siloflow info``: ``config`` (config.toml as a dict),
        ``status``, ``summary``, ``resolved`` (where present), ``snapshots`` (their list),
        ``checkpoints`` (names), ``flow_rows``; a damaged file is named under ``problems``
        instead of failing the whole. RunDirectoryError when it is not a run."""
        self.require_run()
        info: dict = {"directory": str(self.path), "config": self.config_data(), "problems": []}
        for name, read in (("status", self.status), ("summary", self.summary), ("resolved", self.resolved)):
            try:
                value = read()
            except RunDirectoryError as error:
                info["problems"].append(str(error))
                continue
            if value is not None:
                info[name] = value
        series = self.snapshots
        if series.exists:
            try:
                info["snapshots"] = series.list()
            except ValueError as error:
                info["problems"].append(str(error))
            info["problems"] += series.damaged
        info["checkpoints"] = [p.name for p in self.checkpoint_files()]
        try:
            info["flow_rows"] = self.table_rows("flow.csv")
        except RunDirectoryError as error:
            info["problems"].append(str(error))
            info["flow_rows"] = 0
        return info

    # ------------------------------------------------------------------ lifecycle
    def existing(self) -> list[str]:
        """The run files here (:meth:`present`); RunDirectoryError when the path is not a directory."""
        if self.path.exists() and not self.path.is_dir():
            raise RunDirectoryError(f"{self.path} exists and is not a directory")
        return self.present()

    def acquire(self) -> None:
        """Take the lock; RunDirectoryError (one line) when another process holds it or it cannot be made."""
        try:
            self.lock.acquire()
        except OSError as error:
            raise RunDirectoryError(os_error_line(error, self.path)) from None

    def create(self) -> bool:
        """Make the directory if need be and lock it; True when it was made here (so that a failed
        start can remove it). A directory made here is removed again when the lock is refused."""
        made = self.make()
        try:
            self.acquire()
        except BaseException:  # someone else's run: leave every file of it alone
            if made:
                shutil.rmtree(self.path, ignore_errors=True)
            raise
        return made

    def undo(self, made: bool) -> None:
        """After a failed start: remove the directory if it was made for the run, else what the
        run wrote; the lock is given up."""
        self.lock.release()
        try:
            if made:
                shutil.rmtree(self.path)
            else:
                self.remove_run_files()
                (self.path / LOCK).unlink(missing_ok=True)
        except OSError:
            pass

    # ------------------------------------------------------------------ repairs of a resume (hold the lock)
    def tables_cut_to(self, rows: dict[str, int]) -> dict[str, str]:
        """Each table's text up to ``rows[name]`` rows (for a checkpoint that recorded only its row
        counts); RunDirectoryError when a file has fewer."""
        tables = {}
        for name, count in rows.items():
            lines = (self.table_text(name) or "").splitlines(keepends=True)
            if len(lines) < count + 1:
                raise RunDirectoryError(f"{name} has {max(0, len(lines) - 1)} row(s), the checkpoint needs {count}: "
                                        "it was cut or deleted (this checkpoint predates the tables' copy in "
                                        "checkpoints)")
            tables[name] = "".join(lines[: count + 1])
        return tables

    def restore_tables(self, tables: dict[str, str]) -> list[str]:
        """Make each table on disk the text in ``tables`` (the checkpoint's): rows after it cut, a
        file cut short or missing restored, one that disagrees kept as ``*.replaced-<time>``;
        lines saying what was done."""
        lines = []
        for name, text in tables.items():
            on_disk = self.table_text(name)
            if on_disk == text:
                continue
            if on_disk is not None and on_disk.startswith(text):
                extra = on_disk.count("\n") - text.count("\n")
                lines.append(f"{name}: {extra} row(s) after the checkpoint cut")
            elif on_disk is None or text.startswith(on_disk):
                lines.append(f"{name}: {'missing' if on_disk is None else 'cut short'}; restored from the checkpoint")
            else:
                kept = self.path / f"{name}.replaced-{time.strftime('%Y%m%d-%H%M%S')}"
                (self.path / name).rename(kept)
                lines.append(f"{name} disagreed with the checkpoint: kept as {kept.name}, restored from the "
                             "checkpoint")
            self.write_text(name, text)
        return lines

    def trim_snapshots(self, writer: SnapshotWriter, count: int) -> str:
        """Make the run's snapshot series its first ``count`` (a run written before keeps its
        ``snapshots.h5`` untouched; the ones the run keeps are copied out); a line saying so."""
        series = SnapshotSeries(self.path)
        if not (series.path.is_dir() or not series.exists):
            return copy_snapshots(writer, series, count)
        writer.keep_first(count)
        have = [e["index"] for e in series.list()] if series.exists else []
        missing = sorted(set(range(count)) - set(have))
        return f"snapshots: {count} kept" + (f"; missing: {missing}" if missing else "")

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


def copy_snapshots(writer: SnapshotWriter, series: SnapshotSeries, count: int) -> str:
    """Make ``writer``'s series the first ``count`` snapshots of another ``series`` (a bed's, or a
    ``snapshots.h5``); a line saying what was copied."""
    writer.keep_first(0)
    if not series.exists:
        return f"snapshots: none to copy from {series.path}"
    try:
        for snapshot in series.list():
            if snapshot["index"] < count:
                writer.copy_from(series, snapshot["index"])
    except ValueError as error:
        return f"snapshots: {error}; later snapshots are written from index {count} on"
    return f"snapshots: {count} copied from {series.path}" + (f" ({'; '.join(series.damaged)})"
                                                               if series.damaged else "")


__all__ = ["RunDirectory", "RunDirectoryError", "RunLock", "RUN_FILES", "TABLES", "CHECKPOINT_PATTERN",
           "copy_snapshots", "os_error_line", "read_table"]
