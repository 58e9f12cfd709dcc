"""Snapshots of a run: one HDF5 file per snapshot in ``snapshots/`` (layout in docs/experiment.md).

The writer takes plain arrays (it knows nothing of the engine); each snapshot is a group
``/snapshots/NNNNNN`` with the particles and, optionally, every contact, in its own file
``NNNNNN.h5``. Datasets are chunked and gzip-compressed and carry their unit in the ``units``
attribute. Runs written before (all snapshots in one ``snapshots.h5``) read the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from .durable import durable_file, fsync_directory, require_space

FORMAT = "siloflow.snapshots"
VERSION = 2  # 1: every snapshot in one file (still read)

PARTICLE_FIELDS = {  # name: (dtype, width, unit)
    "id": (np.int64, None, ""),
    "species": (np.int32, None, ""),
    "radius": (np.float64, None, "m"),
    "position": (np.float64, 3, "m"),
    "velocity": (np.float64, 3, "m/s"),
    "angular_velocity": (np.float64, 3, "rad/s"),
    "orientation": (np.float64, 4, "1 (unit quaternion, scalar first)"),
}
CONTACT_FIELDS = {
    "pair": (np.int64, 2, ""),
    "force": (np.float64, 3, "N"),
    "point": (np.float64, 3, "m"),
    "overlap": (np.float64, None, "m"),
    "spring": (np.float64, 3, "m"),
}
CONTACT_DOC = {
    "contacts": "particle pairs (id_i < id_j); force acts on i (j feels -force); spring is i's tangential spring",
    "wall_contacts": ("pair = (particle id, wall id: 0 cylinder, 1 bottom plate or lid, 2 cone); force acts on "
                      "the particle"),
}


@dataclass(frozen=True, eq=False)
class Contacts:
    pair: np.ndarray
    force: np.ndarray
    point: np.ndarray
    overlap: np.ndarray
    spring: np.ndarray


@dataclass(frozen=True, eq=False)
class Snapshot:
    """One snapshot (SI units). ``contacts``/``wall_contacts`` are None when not stored."""
    index: int
    time: float
    step: int
    phase: str
    id: np.ndarray
    species: np.ndarray
    radius: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    orientation: np.ndarray
    contacts: Contacts | None
    wall_contacts: Contacts | None


def _dataset(group, name, data, dtype, width, unit):
    data = np.ascontiguousarray(data, dtype=dtype)
    shape = (data.shape[0],) if width is None else (data.shape[0], width)
    if data.shape != shape:
        raise ValueError(f"snapshot field {name}: shape {data.shape} should be {shape}")
    options = dict(chunks=True, compression="gzip", compression_opts=4, shuffle=True) if data.shape[0] else {}
    ds = group.create_dataset(name, data=data, **options)
    ds.attrs["units"] = unit
    return ds


def _write_group(g, time, step, phase, particles, contacts, wall_contacts, attributes):
    g.attrs["time"] = float(time)
    g.attrs["step"] = int(step)
    g.attrs["phase"] = phase
    for key, value in (attributes or {}).items():
        g.attrs[key] = value
    for name, (dtype, width, unit) in PARTICLE_FIELDS.items():
        _dataset(g, name, particles[name], dtype, width, unit)
    for group_name, table in (("contacts", contacts), ("wall_contacts", wall_contacts)):
        if table is None:
            continue
        sub = g.create_group(group_name)
        sub.attrs["description"] = CONTACT_DOC[group_name]
        for name, (dtype, width, unit) in CONTACT_FIELDS.items():
            _dataset(sub, name, table[name], dtype, width, unit)


class SnapshotWriter:
    """Writes a series of snapshots into ``directory``, one HDF5 file per snapshot
    (``NNNNNN.h5``; ``attributes`` go on the root of each file).

    A snapshot is written to a hidden temporary file, fsynced and renamed to its name, so a kill
    at any instant leaves every earlier snapshot intact and never a half-written one in the
    series; no file is ever modified after it is in place.
    """

    def __init__(self, directory: str | Path, attributes: dict | None = None):
        self.directory = Path(directory)
        self.attributes = dict(attributes or {})

    @property
    def count(self) -> int:
        """One more than the highest index in the series (0 when empty)."""
        indices = _indices(self.directory)
        return max(indices) + 1 if indices else 0

    def copy_from(self, series: SnapshotSeries, index: int) -> None:
        """Write snapshot ``index`` of another series into this one, under the same index (with
        this writer's root attributes: the bytes are those of a snapshot written here)."""
        file, name = series.locate(index)
        with h5py.File(file, "r") as f:
            g = f["snapshots"][name]
            attributes = {k: g.attrs[k] for k in g.attrs if k not in ("time", "step", "phase")}
            particles = {k: g[k][()] for k in PARTICLE_FIELDS}
            tables = {t: {k: g[t][k][()] for k in CONTACT_FIELDS} for t in ("contacts", "wall_contacts") if t in g}
            self.append(float(g.attrs["time"]), int(g.attrs["step"]), str(g.attrs["phase"]), particles, **tables,
                        index=index, **attributes)

    def append(self, time: float, step: int, phase: str, particles: dict, contacts: dict | None = None,
               wall_contacts: dict | None = None, index: int | None = None, **attributes) -> int:
        """Write one snapshot; ``particles`` maps PARTICLE_FIELDS names to arrays, ``contacts`` and
        ``wall_contacts`` map CONTACT_FIELDS names to arrays; ``attributes`` (e.g. the time of
        the opening) go on the snapshot. ``index`` defaults to the next one. Returns the index."""
        index = self.count if index is None else int(index)
        self.directory.mkdir(exist_ok=True)
        arrays = [*particles.values(), *(a for t in (contacts, wall_contacts) if t for a in t.values())]
        require_space(self.directory, sum(np.asarray(a).nbytes for a in arrays) + 65536)
        with durable_file(self.directory / f"{index:06d}.h5") as tmp, h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = VERSION
            for key, value in self.attributes.items():
                f.attrs[key] = value
            _write_group(f.create_group("snapshots").create_group(f"{index:06d}"), time, step, phase, particles,
                         contacts, wall_contacts, attributes)
        return index

    def keep_first(self, count: int) -> None:
        """Delete every snapshot from index ``count`` on (a resumed run writes them again), the
        last first, so that the series stays whole at every instant; and stray temporary files."""
        if not self.directory.is_dir():
            return
        for index in sorted((k for k in _indices(self.directory) if k >= count), reverse=True):
            (self.directory / f"{index:06d}.h5").unlink()
        for tmp in self.directory.glob(".*.h5.tmp"):
            tmp.unlink()
        fsync_directory(self.directory)


def _indices(directory: Path) -> list[int]:
    return sorted(int(p.stem) for p in directory.glob("[0-9]*.h5") if p.stem.isdigit())


def check_file(path: str | Path) -> None:
    """Raise ValueError (one line) unless ``path`` is a readable siloflow snapshot file."""
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT or "snapshots" not in f:
                raise ValueError(f"{path}: not a siloflow snapshot file")
            list(f["snapshots"])
    except (OSError, RuntimeError, KeyError) as error:
        raise ValueError(f"{path}: unreadable HDF5 file ({error})") from None


class Unreadable(str):
    """One line naming a file of a series that cannot be read: it is left out and the rest of
    the series reads, so a reader warns of it rather than failing."""


class SnapshotSeries:
    """The snapshots at ``path``: a series directory (one file per snapshot), a run directory
    (its ``snapshots/``, or the ``snapshots.h5`` of runs written before), or one HDF5 file
    holding one or more snapshots. A file that cannot be read is left out and named in
    :attr:`damaged`; the rest of the series still reads."""

    def __init__(self, path: str | Path):
        path = Path(path)
        if path.is_dir() and not _indices(path) and (path / "snapshots").is_dir():
            path = path / "snapshots"
        elif path.is_dir() and not _indices(path) and (path / "snapshots.h5").is_file():
            path = path / "snapshots.h5"
        self.path = path
        self.damaged: list[str] = []

    @property
    def exists(self) -> bool:
        return self.path.exists()

    def _groups(self):
        """(index, file, group name) of every snapshot, by index. In a series directory the file
        name gives them (nothing is opened); a single file is checked and listed."""
        self.damaged = []
        if self.path.is_dir():
            return [(k, self.path / f"{k:06d}.h5", f"{k:06d}") for k in _indices(self.path)]
        check_file(self.path)
        with h5py.File(self.path, "r") as f:
            return sorted((int(name), self.path, name) for name in f["snapshots"])

    def attributes(self) -> dict:
        """The root attributes (config, resolved) of the first readable file."""
        for _, file, _ in self._groups():
            try:
                check_file(file)
            except ValueError as error:
                self.damaged.append(Unreadable(error))
                continue
            with h5py.File(file, "r") as f:
                return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        raise ValueError(f"{self.path}: the series holds no readable snapshot")

    def list(self) -> list[dict]:
        """index, time, step, phase, particle count and (when recorded) the time of the opening
        of the orifice, of every snapshot."""
        entries = []
        groups = self._groups()
        for index, file, name in groups:
            try:
                with h5py.File(file, "r") as f:
                    g = f["snapshots"][name]
                    entry = {"index": index, "time": float(g.attrs["time"]), "step": int(g.attrs["step"]),
                             "phase": str(g.attrs["phase"]), "particles": int(g["id"].shape[0])}
                    if "opening_time" in g.attrs:
                        entry["opening_time"] = float(g.attrs["opening_time"])
            except (OSError, RuntimeError, KeyError, AttributeError, TypeError, ValueError) as error:  # damaged
                problem = f"{file}: snapshot {name} is unreadable ({type(error).__name__}: {error})"
                if not self.path.is_dir():
                    raise ValueError(problem) from None
                self.damaged.append(Unreadable(problem))
                continue
            entries.append(entry)
        return entries

    def locate(self, index: int) -> tuple[Path, str]:
        """(file, group name) of snapshot ``index`` (negative: the position from the end)."""
        groups = self._groups()
        if not groups:
            raise ValueError(f"{self.path}: the series holds no snapshot")
        by_index = {k: (file, name) for k, file, name in groups}
        if index < 0:
            if -index > len(groups):
                raise ValueError(f"snapshot index {index} is out of range: {self.path} holds {len(groups)}")
            index = groups[index][0]
        if index not in by_index:
            raise ValueError(f"snapshot index {index} is not in {self.path} (it holds {_ranges(by_index)})")
        return by_index[index]

    def read(self, index: int = -1) -> Snapshot:
        """Snapshot number ``index`` (negative: the position from the end of the series)."""
        file, name = self.locate(index)
        try:
            with h5py.File(file, "r") as f:
                g = f["snapshots"][name]
                tables = {}
                for table in ("contacts", "wall_contacts"):
                    tables[table] = Contacts(**{k: g[table][k][()] for k in CONTACT_FIELDS}) if table in g else None
                return Snapshot(index=int(name), time=float(g.attrs["time"]), step=int(g.attrs["step"]),
                                phase=str(g.attrs["phase"]), **{k: g[k][()] for k in PARTICLE_FIELDS}, **tables)
        except (OSError, RuntimeError, KeyError, AttributeError, TypeError) as error:
            raise ValueError(f"{file}: snapshot {name} is unreadable ({type(error).__name__}: {error})") from None

    def nearest(self, time: float) -> int:
        """Index of the snapshot closest to ``time`` (s)."""
        entries = self.list()
        if not entries:
            raise ValueError(f"{self.path}: the series holds no snapshot")
        return min(entries, key=lambda e: abs(e["time"] - time))["index"]


def _ranges(indices) -> str:
    k = sorted(indices)
    return f"{len(k)}: {k[0]} to {k[-1]}" if k else "none"


def list_snapshots(path: str | Path) -> list[dict]:
    """index, time, step, phase and particle count of every snapshot at ``path`` (see SnapshotSeries)."""
    return SnapshotSeries(path).list()


def read_snapshot(path: str | Path, index: int = -1) -> Snapshot:
    """Snapshot number ``index`` at ``path`` (negative counts from the end)."""
    return SnapshotSeries(path).read(index)


def nearest_snapshot(path: str | Path, time: float) -> int:
    """Index of the snapshot at ``path`` closest to ``time`` (s)."""
    return SnapshotSeries(path).nearest(time)


__all__ = ["SnapshotWriter", "SnapshotSeries", "Snapshot", "Contacts", "read_snapshot", "list_snapshots",
           "nearest_snapshot",
           "check_file", "Unreadable", "PARTICLE_FIELDS", "CONTACT_FIELDS"]
