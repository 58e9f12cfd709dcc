"""Snapshots of a run in one HDF5 file (``snapshots.h5``); layout in docs/output.md.

The writer takes plain arrays (it knows nothing of the engine); each snapshot is a group
``/snapshots/NNNNNN`` with the particles and, optionally, every contact. Datasets are chunked and
gzip-compressed and carry their unit in the ``units`` attribute. The file is opened and closed
for each snapshot, so a run killed between two snapshots leaves a complete file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

FORMAT = "siloflow.snapshots"
VERSION = 1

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
    "wall_contacts": "pair = (particle id, wall id: 0 cylinder, 1 bottom plate); force acts on the particle",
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


class SnapshotWriter:
    """Appends snapshots to an HDF5 file, creating it (with ``attributes``) if it does not exist."""

    def __init__(self, path: str | Path, attributes: dict | None = None):
        self.path = Path(path)
        if not self.path.exists():
            with h5py.File(self.path, "w") as f:
                f.attrs["format"] = FORMAT
                f.attrs["version"] = VERSION
                for key, value in (attributes or {}).items():
                    f.attrs[key] = value
                f.create_group("snapshots")
        else:
            check_file(self.path)

    @property
    def count(self) -> int:
        with h5py.File(self.path, "r") as f:
            return len(f["snapshots"])

    def append(self, time: float, step: int, phase: str, particles: dict, contacts: dict | None = None,
               wall_contacts: dict | None = None) -> int:
        """Write one snapshot; ``particles`` maps PARTICLE_FIELDS names to arrays, ``contacts`` and
        ``wall_contacts`` map CONTACT_FIELDS names to arrays. Returns the snapshot's index."""
        with h5py.File(self.path, "a") as f:
            index = len(f["snapshots"])
            g = f["snapshots"].create_group(f"{index:06d}")
            g.attrs["time"] = float(time)
            g.attrs["step"] = int(step)
            g.attrs["phase"] = phase
            for name, (dtype, width, unit) in PARTICLE_FIELDS.items():
                _dataset(g, name, particles[name], dtype, width, unit)
            for group_name, table in (("contacts", contacts), ("wall_contacts", wall_contacts)):
                if table is None:
                    continue
                sub = g.create_group(group_name)
                sub.attrs["description"] = CONTACT_DOC[group_name]
                for name, (dtype, width, unit) in CONTACT_FIELDS.items():
                    _dataset(sub, name, table[name], dtype, width, unit)
        return index

    def keep_first(self, count: int) -> None:
        """Delete every snapshot from index ``count`` on (a resumed run writes them again)."""
        with h5py.File(self.path, "a") as f:
            for name in sorted(f["snapshots"]):
                if int(name) >= count:
                    del f["snapshots"][name]


def check_file(path: str | Path) -> None:
    """Raise ValueError (one line) unless ``path`` is a readable siloflow snapshot file."""
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT or "snapshots" not in f:
                raise ValueError(f"{path}: not a siloflow snapshot file")
    except OSError as error:
        raise ValueError(f"{path}: unreadable HDF5 file ({error})") from None


def list_snapshots(path: str | Path) -> list[dict]:
    """index, time, step, phase and particle count of every snapshot in the file."""
    check_file(path)
    with h5py.File(path, "r") as f:
        return [{"index": int(name), "time": float(g.attrs["time"]), "step": int(g.attrs["step"]),
                 "phase": str(g.attrs["phase"]), "particles": int(g["id"].shape[0])}
                for name, g in sorted(f["snapshots"].items())]


def read_snapshot(path: str | Path, index: int = -1) -> Snapshot:
    """Snapshot number ``index`` (negative counts from the end)."""
    check_file(path)
    with h5py.File(path, "r") as f:
        names = sorted(f["snapshots"])
        if not names:
            raise ValueError(f"{path}: the file holds no snapshot")
        if not -len(names) <= index < len(names):
            raise ValueError(f"snapshot index {index} is out of range: {path} holds {len(names)}")
        g = f["snapshots"][names[index]]
        tables = {}
        for name in ("contacts", "wall_contacts"):
            tables[name] = Contacts(**{k: g[name][k][()] for k in CONTACT_FIELDS}) if name in g else None
        return Snapshot(index=int(names[index]), time=float(g.attrs["time"]), step=int(g.attrs["step"]),
                        phase=str(g.attrs["phase"]), **{k: g[k][()] for k in PARTICLE_FIELDS}, **tables)


def nearest_snapshot(path: str | Path, time: float) -> int:
    """Index of the snapshot closest to ``time`` (s)."""
    entries = list_snapshots(path)
    if not entries:
        raise ValueError(f"{path}: the file holds no snapshot")
    return min(entries, key=lambda e: abs(e["time"] - time))["index"]


__all__ = ["SnapshotWriter", "Snapshot", "Contacts", "read_snapshot", "list_snapshots", "nearest_snapshot",
           "check_file", "PARTICLE_FIELDS", "CONTACT_FIELDS"]
