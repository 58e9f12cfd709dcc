"""Reading and writing run outputs (snapshots, VTU) and LIGGGHTS dumps; independent of the engine."""

from .durable import refuse_unless_regular
from .liggghts import is_liggghts_dump, list_liggghts_frames, read_liggghts
from .rundir import RunDirectory, RunDirectoryError
from .snapshots import Snapshot, SnapshotSeries, SnapshotWriter, list_snapshots, nearest_snapshot, read_snapshot
from .vtu import snapshot_to_vtu

__all__ = ["RunDirectory", "RunDirectoryError", "Snapshot", "SnapshotSeries", "SnapshotWriter", "read_snapshot",
           "list_snapshots", "nearest_snapshot", "snapshot_to_vtu",
           "read_liggghts", "list_liggghts_frames", "is_liggghts_dump", "refuse_unless_regular"]
