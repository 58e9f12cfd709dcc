"""Export a snapshot to VTU (ParaView) with meshio: spheres as points, contacts as lines."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np

from .durable import durable_file
from .snapshots import Snapshot


def _write(mesh: meshio.Mesh, path) -> None:
    """Write through a temporary file: a full disk or a kill never leaves half a file at ``path``."""
    with durable_file(Path(path)) as tmp:
        mesh.write(str(tmp), file_format="vtu")


def snapshot_to_vtu(snapshot: Snapshot, path: str | Path, contacts_path: str | Path | None = None) -> list[Path]:
    """Write the particles of ``snapshot`` as a point cloud (``vertex`` cells) with the point
    data id, species, radius (use it to scale a sphere glyph), velocity, angular_velocity and
    orientation; with ``contacts_path`` also the particle–particle contacts as lines between
    the two centres with the cell data force (on the first), normal_force magnitude, overlap.
    Returns the files written."""
    n = snapshot.id.shape[0]
    points = np.asarray(snapshot.position, dtype=float)
    point_data = {"id": snapshot.id.astype(np.int64), "species": snapshot.species.astype(np.int32),
                  "radius": snapshot.radius, "velocity": snapshot.velocity,
                  "angular_velocity": snapshot.angular_velocity, "orientation": snapshot.orientation}
    _write(meshio.Mesh(points, [("vertex", np.arange(n, dtype=np.int64)[:, None])], point_data=point_data), path)
    written = [Path(path)]
    if contacts_path is not None:
        if snapshot.contacts is None:
            raise ValueError(f"snapshot {snapshot.index} holds no contacts (output.snapshot_contacts was false)")
        c = snapshot.contacts
        slot = np.full(int(snapshot.id.max()) + 1 if n else 0, -1, np.int64)
        slot[snapshot.id] = np.arange(n)
        lines = slot[c.pair] if len(c.pair) else np.zeros((0, 2), np.int64)
        branch = points[lines[:, 0]] - points[lines[:, 1]] if len(lines) else np.zeros((0, 3))
        unit = branch / np.maximum(np.linalg.norm(branch, axis=1, keepdims=True), 1e-300)
        cell_data = {"force": [c.force], "normal_force": [np.abs(np.sum(c.force * unit, axis=1))],
                     "overlap": [c.overlap]}
        _write(meshio.Mesh(points, [("line", lines)], cell_data=cell_data), contacts_path)
        written.append(Path(contacts_path))
    return written
