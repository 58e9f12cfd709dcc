"""Reading and writing run outputs (snapshots, VTU) and LIGGGHTS dumps; independent of the engine."""

import gzip
from pathlib import Path

from .liggghts import list_liggghts_frames, read_liggghts
from .snapshots import Snapshot, SnapshotWriter, list_snapshots, nearest_snapshot, read_snapshot
from .vtu import snapshot_to_vtu


def is_liggghts_dump(path) -> bool:
    """True when ``path`` is a file (or .gz) that starts like a LIGGGHTS/LAMMPS text dump."""
    path = Path(path)
    if not path.is_file():
        return False
    with (gzip.open if path.suffix == ".gz" else open)(path, "rb") as f:
        return f.read(14) == b"ITEM: TIMESTEP"


__all__ = ["Snapshot", "SnapshotWriter", "read_snapshot", "list_snapshots", "nearest_snapshot", "snapshot_to_vtu",
           "read_liggghts", "list_liggghts_frames", "is_liggghts_dump"]
