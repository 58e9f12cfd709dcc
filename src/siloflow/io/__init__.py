"""Reading and writing run outputs (snapshots, VTU); independent of the engine."""

from .snapshots import Snapshot, SnapshotWriter, list_snapshots, nearest_snapshot, read_snapshot
from .vtu import snapshot_to_vtu

__all__ = ["Snapshot", "SnapshotWriter", "read_snapshot", "list_snapshots", "nearest_snapshot", "snapshot_to_vtu"]
