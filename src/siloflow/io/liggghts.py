"""Read LIGGGHTS text dumps (particles, pair contacts, wall contacts) into a siloflow Snapshot.

Checked against LIGGGHTS-PUBLIC 3.8.0 (Debian package ``liggghts``); the files in
tests/data/liggghts/ were made with it. numpy only: nothing here imports the engine.

The three files
---------------
Every file is a LAMMPS/LIGGGHTS text dump (``.gz`` is read too), one or more frames, each::

    ITEM: TIMESTEP                      step
    ITEM: NUMBER OF ATOMS | ENTRIES     row count (may be 0)
    ITEM: BOX BOUNDS ff ff ff           three lines lo hi (pp marks a periodic direction)
    ITEM: ATOMS <names> | ENTRIES <names>
    <row count lines>

(an ``ITEM: TIME`` or ``ITEM: UNITS`` section is accepted too). Columns are found by the names
of the last ITEM line, so their order does not matter.

* particles: ``dump custom`` with ``id``, ``x y z`` (or ``xu yu zu``, or scaled ``xs ys zs``),
  ``radius`` (or ``diameter``) and ``mass``, all required; optional ``type``, ``vx vy vz``
  and ``omegax omegay omegaz`` (zeros when absent). Orientation is always [1, 0, 0, 0].
* pairs: ``dump local`` of ``compute ID all pair/gran/local <keywords>`` with columns
  ``c_ID[k]``; walls: the same of ``compute ID all wall/gran/local <keywords>`` (LIGGGHTS
  writes wall contacts only for mesh walls, ``fix wall/gran ... mesh``; primitive walls give
  none). The names say nothing of what column k holds: that follows from the compute's
  keywords, always laid out in LIGGGHTS' fixed order (the order they are given in does not
  matter): pos 6, vel 6, id 3, force 3, force_normal 3, force_tangential 3, torque 3,
  torque_normal 3, torque_tangential 3, history h (``history_width``, 3 for
  ``tangential history``), contactArea 1, delta 1, contactPoint 3, ms_id 2, heatFlux 1 (LIGGGHTS
  writes the heat flux into the last column). Pass the keywords (``pair_keywords="pos id force
  delta contactPoint"``); left out, the reader tries every keyword set with as many columns as
  the file, drops those that contradict the particle file (ids are particle ids, pos equals the
  particle positions, delta equals r_i + r_j - |x_i - x_j|, force_normal lies along the centre
  line, ...) and keeps the one whose columns such checks confirm the most; it raises a
  ValueError when that leaves a tie on a column it uses. ``id`` and ``force`` are required.

  For a pair, pos = x_1, x_2; id = id_1, id_2, periodic flag; force = the force on atom 1
  (exerted by atom 2); contactPoint = (r_2 x_1 + r_1 x_2) / (r_1 + r_2) for spheres; delta =
  r_1 + r_2 - |x_1 - x_2|. For a wall contact, pos = contact point on the wall, x_particle;
  id = mesh id (the mesh's place in the ``meshes`` list of fix wall/gran, from 0), triangle id,
  particle id; force = the force on the particle; delta = r - |x - contact point|
  (LIGGGHTS 3.8 leaves the contactPoint columns of walls at 0: the contact point is in pos).
  The sign convention was measured on the settled bed of tests/data/liggghts (README there).

Conventions of the Snapshot returned (those of siloflow's own snapshots)
--------------------------------------------------------------------------
Particles in ascending id order. ``contacts.pair`` rows (id_i, id_j) with id_i < id_j (a row is
swapped, and its force negated, where LIGGGHTS wrote id_1 > id_2), sorted; ``force`` acts on
id_i. ``point``: the dumped contactPoint, or else the siloflow rule for spheres, the point on
the line x_i → x_j at distance r_i − overlap/2 from x_i (note LIGGGHTS' own point,
radius-weighted, differs from it by (r_i − r_j)·overlap/(2(r_i + r_j)) along the line).
``overlap``: delta, or r_i + r_j − |x_i − x_j|. Periodic directions (``pp`` in BOX BOUNDS of an
orthogonal box) use the nearest image. ``spring`` is all zeros (LIGGGHTS' history is not
converted). ``wall_contacts.pair`` rows (particle id, wall id = LIGGGHTS mesh id; the fixture
lists its meshes as cylinder, bottom so that 0 = cylinder, 1 = bottom plate as in siloflow),
sorted by particle id then wall id (a particle touching two triangles of one mesh has two rows);
``force`` acts on the particle; ``point`` on the wall surface: the first three pos columns, or
else the centre moved against the unit normal n (n = direction of force_normal, or, without it,
of the force itself, an approximation off by up to the friction angle) by r − delta (by r when
delta is absent); ``overlap``: delta, or r − |x − point| when the point is dumped, else NaN.
"""

from __future__ import annotations

import gzip
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .snapshots import Contacts, Snapshot

# LIGGGHTS-PUBLIC 3.8 compute pair/gran/local and wall/gran/local: keyword → width, in output order
KEYWORD_ORDER = ("pos", "vel", "id", "force", "force_normal", "force_tangential", "torque", "torque_normal",
                 "torque_tangential", "history", "contactArea", "delta", "contactPoint", "ms_id", "heatFlux")
_WIDTH = {"pos": 6, "vel": 6, "id": 3, "force": 3, "force_normal": 3, "force_tangential": 3, "torque": 3,
          "torque_normal": 3, "torque_tangential": 3, "contactArea": 1, "delta": 1, "contactPoint": 3,
          "ms_id": 2, "heatFlux": 1}
_LOCAL_COLUMN = re.compile(r"^([cf])_(.+)\[(\d+)\]$")


@dataclass(frozen=True)
class _Frame:
    index: int
    step: int
    count: int
    columns: tuple[str, ...]
    box: np.ndarray | None          # (3, 2) lo, hi of an orthogonal box
    periodic: tuple[bool, bool, bool]
    time: float | None
    start: int                      # byte offsets of the rows in the (decompressed) file
    end: int


def _open(path: Path):
    return gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")


def _scan(path: str | Path) -> list[_Frame]:
    """Every frame of a dump file (headers only; the rows are skipped)."""
    path = Path(path)
    frames: list[_Frame] = []
    try:
        f = _open(path)
    except OSError as error:
        raise ValueError(f"{path}: cannot open ({error.strerror or error})") from None
    with f:
        lineno = 0

        def value(what):
            nonlocal lineno
            line = f.readline()
            lineno += 1
            try:
                return line.split()[0].decode()
            except IndexError:
                raise ValueError(f"{path}: line {lineno}: missing the value of ITEM: {what}") from None

        step = count = time = None
        box, periodic = None, (False, False, False)
        while True:
            line = f.readline()
            if not line:
                break
            lineno += 1
            text = line.strip()
            if not text:
                continue
            if not text.startswith(b"ITEM:"):
                found = text[:40].decode(errors="replace")
                raise ValueError(f"{path}: line {lineno}: expected an 'ITEM:' line, found {found!r}")
            item = text[5:].decode(errors="replace").strip()
            try:
                if item == "TIMESTEP":
                    step = int(value(item))
                elif item == "TIME":
                    time = float(value(item))
                elif item == "UNITS":
                    value(item)
                elif item.startswith("NUMBER OF"):
                    count = int(value(item))
                elif item.startswith("BOX BOUNDS"):
                    flags = item.split()[2:]
                    rows = []
                    for _ in range(3):
                        rows.append([float(v) for v in f.readline().split()])
                        lineno += 1
                    triclinic = any(flag in ("xy", "xz", "yz") for flag in flags)
                    bounds = [flag for flag in flags if flag not in ("xy", "xz", "yz")]
                    box = None if triclinic else np.array([r[:2] for r in rows], dtype=float)
                    periodic = tuple(len(bounds) == 3 and bounds[d] == "pp" for d in range(3))
                elif item.startswith("ATOMS") or item.startswith("ENTRIES"):
                    if step is None or count is None:
                        raise ValueError(f"{path}: line {lineno}: ITEM: {item.split()[0]} before ITEM: TIMESTEP "
                                         "and ITEM: NUMBER OF ...")
                    start = f.tell()
                    for _ in range(count):
                        if not f.readline():
                            raise ValueError(f"{path}: frame {len(frames)} (step {step}) ends after fewer than "
                                             f"{count} rows")
                    lineno += count
                    frames.append(_Frame(len(frames), step, count, tuple(item.split()[1:]), box, periodic, time,
                                         start, f.tell()))
                    step = count = time = None
                else:
                    raise ValueError(f"{path}: line {lineno}: unknown section 'ITEM: {item}'")
            except (TypeError, IndexError) as error:
                raise ValueError(f"{path}: line {lineno}: unreadable ITEM: {item} ({error})") from None
            except ValueError as error:
                if str(error).startswith(str(path)):
                    raise
                raise ValueError(f"{path}: line {lineno}: unreadable ITEM: {item} ({error})") from None
    return frames


def _pick(path, frames: list[_Frame], frame: int) -> _Frame:
    if not frames:
        raise ValueError(f"{path}: no frame in the file")
    if not -len(frames) <= frame < len(frames):
        raise ValueError(f"{path}: frame {frame} is out of range: the file holds {len(frames)}")
    return frames[frame]


def _rows(path, fr: _Frame) -> np.ndarray:
    """The rows of one frame, (count, columns) floats."""
    width = len(fr.columns)
    if fr.count == 0:
        return np.zeros((0, width))
    with _open(Path(path)) as f:
        f.seek(fr.start)
        text = f.read(fr.end - fr.start).decode(errors="replace").splitlines()
    try:
        data = np.loadtxt(text, ndmin=2, dtype=float)
    except ValueError as error:
        raise ValueError(f"{path}: frame {fr.index} (step {fr.step}): non-numeric rows ({error})") from None
    if data.shape != (fr.count, width):
        raise ValueError(f"{path}: frame {fr.index} (step {fr.step}): rows of {data.shape[1]} values, "
                         f"the header names {width} columns")
    return data


def is_liggghts_dump(path: str | Path) -> bool:
    """True when ``path`` is a file (or .gz) that starts like a LIGGGHTS/LAMMPS text dump."""
    path = Path(path)
    if not path.is_file():
        return False
    with _open(path) as f:
        return f.read(14) == b"ITEM: TIMESTEP"


def list_liggghts_frames(path: str | Path) -> list[tuple[int, int, int]]:
    """(frame index, step, row count) of every frame of a LIGGGHTS dump file (atoms for a
    ``dump custom``, entries for a ``dump local``); a step that appears twice is refused (it
    would be averaged as two snapshots)."""
    frames = [(fr.index, fr.step, fr.count) for fr in _scan(path)]
    steps = [step for _, step, _ in frames]
    if len(set(steps)) < len(steps):
        twice = next(step for step in steps if steps.count(step) > 1)
        raise ValueError(f"{path}: step {twice} appears in two frames")
    return frames


def read_dump_frame(path: str | Path, frame: int = -1) -> tuple[int, dict[str, np.ndarray]]:
    """(step, {column name: float array}) of frame number ``frame`` (negative counts from the
    end) of any LIGGGHTS/LAMMPS text dump, for the columns the reader does not use."""
    fr = _pick(path, _scan(path), frame)
    data = _rows(path, fr)
    return fr.step, {name: data[:, k] for k, name in enumerate(fr.columns)}


# ----------------------------------------------------------------------------------------------
# particles


def _particles(path, fr: _Frame, data: np.ndarray, species_rule: str):
    col = {name: k for k, name in enumerate(fr.columns)}

    def need(*names):
        for name in names:
            if name not in col:
                raise ValueError(f"{path}: frame {fr.index} (step {fr.step}) has no column '{name}' "
                                 f"(columns: {' '.join(fr.columns)})")
        return data[:, [col[n] for n in names]]

    ids_f = need("id")[:, 0]
    if not np.isfinite(ids_f).all():
        raise ValueError(f"{path}: frame {fr.index} (step {fr.step}): a particle id is "
                         f"{float(ids_f[~np.isfinite(ids_f)][0])!r}")
    ids = np.rint(ids_f).astype(np.int64)
    if np.any(np.abs(ids_f - ids) > 1e-6):
        raise ValueError(f"{path}: frame {fr.index}: non-integer particle ids")
    if all(n in col for n in ("x", "y", "z")):
        position = need("x", "y", "z")
    elif all(n in col for n in ("xu", "yu", "zu")):
        position = need("xu", "yu", "zu")
    elif all(n in col for n in ("xs", "ys", "zs")):
        if fr.box is None:
            raise ValueError(f"{path}: frame {fr.index}: scaled positions xs ys zs need an orthogonal box")
        position = fr.box[:, 0] + need("xs", "ys", "zs") * (fr.box[:, 1] - fr.box[:, 0])
    else:
        need("x", "y", "z")
    radius = need("radius")[:, 0] if "radius" in col or "diameter" not in col else 0.5 * need("diameter")[:, 0]
    mass = need("mass")[:, 0]
    n = ids.size
    velocity = _vector(path, fr, col, need, ("vx", "vy", "vz"))
    omega = _vector(path, fr, col, need, ("omegax", "omegay", "omegaz"))
    for name, values in (("position", position), ("radius", radius), ("mass", mass), ("velocity", velocity),
                         ("angular velocity", omega)):
        bad = ~np.isfinite(values) if values.ndim == 1 else ~np.isfinite(values).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{path}: frame {fr.index} (step {fr.step}): particle id {ids[k]} has the {name} "
                             f"{values[k].tolist()!r}, not a finite number")
    for name, values in (("radius", radius), ("mass", mass)):
        if (values <= 0).any():
            k = int(np.flatnonzero(values <= 0)[0])
            raise ValueError(f"{path}: frame {fr.index} (step {fr.step}): particle id {ids[k]} has the {name} "
                             f"{float(values[k])!r}; it must be positive")
    types = np.rint(need("type")[:, 0]).astype(np.int64) if "type" in col else None
    if species_rule not in ("auto", "type", "radius"):
        raise ValueError(f"species must be 'auto', 'type' or 'radius', not {species_rule!r}")
    if species_rule == "type" and types is None:
        need("type")
    several = types is not None and np.unique(types).size > 1
    if types is not None and (species_rule == "type" or (species_rule == "auto" and several)):
        species = (types - 1).astype(np.int32)
    else:
        species = np.searchsorted(np.unique(radius), radius).astype(np.int32)

    order = np.argsort(ids, kind="stable")
    if n and np.any(np.diff(ids[order]) == 0):
        dup = ids[order][np.flatnonzero(np.diff(ids[order]) == 0)[0]]
        raise ValueError(f"{path}: frame {fr.index}: particle id {dup} appears twice")
    return dict(id=ids[order], species=species[order], radius=radius[order], position=position[order],
                velocity=velocity[order], angular_velocity=omega[order]), mass[order]


def _vector(path, fr: _Frame, col: dict, need, names: tuple[str, str, str]) -> np.ndarray:
    """The three columns ``names`` (a velocity), zeros when the dump has none of them; a dump with
    some but not all is refused (a missing component must not read as zero)."""
    present = [c for c in names if c in col]
    if not present:
        return np.zeros((fr.count, 3))
    if len(present) < 3:
        missing = [c for c in names if c not in col]
        raise ValueError(f"{path}: frame {fr.index} (step {fr.step}) has the column(s) {' '.join(present)} but not "
                         f"{' '.join(missing)}")
    return need(*names)


# ----------------------------------------------------------------------------------------------
# contacts: column layout


def _keywords(keywords) -> tuple[str, ...]:
    words = keywords.split() if isinstance(keywords, str) else list(keywords)
    for w in words:
        if w not in KEYWORD_ORDER:
            raise ValueError(f"unknown compute pair/gran/local keyword {w!r} (known: {' '.join(KEYWORD_ORDER)})")
    return tuple(w for w in KEYWORD_ORDER if w in words)


def _layout(words: tuple[str, ...], history_width: int) -> dict[str, tuple[int, int]]:
    """keyword → (first column, width), columns counted from 0."""
    out, k = {}, 0
    for w in words:
        width = history_width if w == "history" else _WIDTH[w]
        out[w] = (k, width)
        k += width
    return out


def _size(words, history_width) -> int:
    return sum(history_width if w == "history" else _WIDTH[w] for w in words)


def _local_columns(path, fr: _Frame, data: np.ndarray) -> tuple[str, dict[int, np.ndarray]]:
    """(c_ID, {k - 1: column}) of the one compute whose columns c_ID[k] the frame holds."""
    found: dict[str, dict[int, int]] = {}
    for j, name in enumerate(fr.columns):
        m = _LOCAL_COLUMN.match(name)
        if m:
            found.setdefault(f"{m.group(1)}_{m.group(2)}", {})[int(m.group(3)) - 1] = j
    if len(found) != 1:
        what = "no column c_ID[k]" if not found else f"columns of several computes ({', '.join(sorted(found))})"
        raise ValueError(f"{path}: frame {fr.index} (step {fr.step}) has {what}; the reader takes the columns "
                         "of one compute pair/gran/local or wall/gran/local")
    (name, cols), = found.items()
    return name, {k: data[:, j] for k, j in cols.items()}


class _Geometry:
    """Particle data looked up by id, for the checks and the derived contact quantities."""

    def __init__(self, particles, box, periodic):
        self.ids = particles["id"]
        self.x = particles["position"]
        self.v = particles["velocity"]
        self.r = particles["radius"]
        self.box = box
        self.periodic = np.array(periodic, bool) if box is not None else np.zeros(3, bool)

    def rows(self, ids_f):
        """Rows of the particles with ids ``ids_f`` (floats), or None if one is not an id here."""
        ids = np.rint(ids_f).astype(np.int64)
        if np.any(np.abs(ids_f - ids) > 1e-6) or self.ids.size == 0:
            return None
        rows = np.searchsorted(self.ids, ids)
        rows = np.minimum(rows, self.ids.size - 1)
        return rows if np.all(self.ids[rows] == ids) else None

    def branch(self, i, j):
        """x_j − x_i, nearest image in periodic directions."""
        d = self.x[j] - self.x[i]
        if self.periodic.any():
            length = self.box[:, 1] - self.box[:, 0]
            d[:, self.periodic] -= length[self.periodic] * np.rint(d[:, self.periodic] / length[self.periodic])
        return d


def _unit(v):
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(norm > 0, norm, 1.0)


def _close(a, b, scale, rel=2e-5):
    """a ≈ b within what 6-significant-digit dump values allow (``scale``: the size of the numbers)."""
    return bool(np.all(np.abs(a - b) <= rel * scale + 1e-12))


def _fits(words, layout, cols, geo: _Geometry, wall: bool) -> int:
    """-1 if the columns, read with this layout, disagree with the particle data, else the number
    of columns that a check against the particle data confirmed (being finite is no check)."""
    def get(w):
        start, width = layout[w]
        if not all(start + c in cols for c in range(width)):
            return None
        return np.stack([cols[start + c] for c in range(width)], axis=1)

    def integral(v):
        return bool(np.all(np.abs(v - np.rint(v)) <= 1e-6))

    ids = [cols.get(layout["id"][0] + c) for c in range(3)]
    if get("force") is None:
        return -1
    if wall:
        if ids[0] is None or ids[2] is None:
            return -1
        mesh = np.stack([v for v in ids[:2] if v is not None], axis=1)
        if not integral(mesh) or np.any(mesh < -1e-6):
            return -1
        k = geo.rows(ids[2])
        if k is None:
            return -1
    else:
        if ids[0] is None or ids[1] is None:
            return -1
        i, j = geo.rows(ids[0]), geo.rows(ids[1])
        if i is None or j is None or np.any(i == j):
            return -1
        if ids[2] is not None and not np.all(np.isin(ids[2], (0.0, 1.0))):   # the periodic flag
            return -1
    values = {w: get(w) for w in words if w != "id"}
    values = {w: v for w, v in values.items() if v is not None}
    if not all(np.all(np.isfinite(v)) for v in values.values()):
        return -1
    if "ms_id" in values and not integral(values["ms_id"]):
        return -1
    checked = {"id"}
    if "vel" in values and np.any(geo.v != 0):
        vel = values["vel"]
        rows = (None, k) if wall else (i, j)
        for half, row in enumerate(rows):
            if row is None:
                continue
            v = geo.v[row]
            if not _close(vel[:, 3 * half:3 * half + 3], v, np.abs(v).max(axis=1, keepdims=True) + 1e-9, 1e-4):
                return -1
        checked.add("vel")

    def direction(normal):
        for w, parallel in (("force_normal", True), ("force_tangential", False)):
            if w not in values:
                continue
            v = values[w]
            size = np.linalg.norm(v, axis=1)
            off = np.linalg.norm(np.cross(v, normal), axis=1) if parallel else np.abs(np.sum(v * normal, axis=1))
            if np.any(off > 1e-3 * size + 1e-12):
                return False
            checked.add(w)
        return True

    if wall:
        x, r = geo.x[k], geo.r[k]
        scale = np.abs(x).max(axis=1) + r
        if "pos" in values:
            pos = values["pos"]
            if not _close(pos[:, 3:], x, scale[:, None]):
                return -1
            point = pos[:, :3]
            gap = np.linalg.norm(x - point, axis=1)
            if np.any(gap > r * (1 + 1e-4) + 1e-12):
                return -1
            checked.add("pos")
            if "delta" in values:
                if not _close(values["delta"][:, 0], r - gap, scale):
                    return -1
                checked.add("delta")
            if not direction(_unit(x - point)):
                return -1
            if "contactArea" in values:
                expect = np.pi * (r**2 - gap**2)
                if not _close(values["contactArea"][:, 0], expect, 2 * np.pi * r * scale, 4e-5):
                    return -1
                checked.add("contactArea")
        elif "delta" in values:
            delta = values["delta"][:, 0]
            if np.any(delta < -1e-4 * r) or np.any(delta > r):
                return -1
    else:
        d_vec = geo.branch(i, j)
        d = np.linalg.norm(d_vec, axis=1)
        ri, rj = geo.r[i], geo.r[j]
        scale = np.abs(geo.x[i]).max(axis=1) + np.abs(geo.x[j]).max(axis=1) + ri + rj
        if "pos" in values:
            pos = values["pos"]
            if not (_close(pos[:, :3], geo.x[i], scale[:, None]) and
                    _close(pos[:, 3:], geo.x[j], scale[:, None])):
                return -1
            checked.add("pos")
        if "delta" in values:
            if not _close(values["delta"][:, 0], ri + rj - d, scale):
                return -1
            checked.add("delta")
        normal = _unit(d_vec)
        if not direction(normal):
            return -1
        if "contactArea" in values:
            lens = (d - ri - rj) * (d + ri - rj) * (d - ri + rj) * (d + ri + rj)
            expect = -np.pi / 4 * lens / np.maximum(d, 1e-300) ** 2
            if not _close(values["contactArea"][:, 0], expect, np.pi * (ri + rj) * scale, 4e-5):
                return -1
            checked.add("contactArea")
        if "contactPoint" in values:
            cp = values["contactPoint"] - geo.x[i]
            t = np.sum(cp * normal, axis=1)
            off = np.linalg.norm(cp - t[:, None] * normal, axis=1)
            slack = 2e-5 * scale + np.abs(ri + rj - d)
            if np.any(t < -slack) or np.any(t > d + slack) or np.any(off > slack):
                return -1
            checked.add("contactPoint")
    return sum(layout[w][1] for w in checked)


def _resolve_layout(path, fr, cols, keywords, history_width, geo, wall):
    """The layout of the compute's columns: from ``keywords`` or inferred (see the module doc)."""
    kind = "wall/gran/local" if wall else "pair/gran/local"
    arg = "wall_keywords" if wall else "pair_keywords"
    if keywords is not None:
        words = _keywords(keywords)
        layout = _layout(words, history_width)
        size = _size(words, history_width)
        if max(cols) >= size:
            raise ValueError(f"{path}: column {max(cols) + 1} of compute {kind} is beyond the {size} columns of "
                             f"the keywords {' '.join(words)}")
        for w in ("id", "force"):
            if w not in layout:
                raise ValueError(f"{arg} must include '{w}'")
        return words, layout
    if not cols or fr.count == 0:
        return None, None
    total = max(cols) + 1
    optional = [w for w in KEYWORD_ORDER if w not in ("id", "force")]
    used = ("id", "force", "delta", "contactPoint") if not wall else ("id", "force", "pos", "delta", "force_normal")
    fits: dict[tuple, tuple] = {}
    for n in range(len(optional) + 1):
        for extra in itertools.combinations(optional, n):
            words = tuple(w for w in KEYWORD_ORDER if w in extra or w in ("id", "force"))
            if _size(words, history_width) != total:
                continue
            layout = _layout(words, history_width)
            score = _fits(words, layout, cols, geo, wall)
            if score < 0:
                continue
            sig = tuple(layout.get(w) if w in layout and all(layout[w][0] + c in cols for c in range(layout[w][1]))
                        else None for w in used)
            if sig not in fits or score > fits[sig][0]:
                fits[sig] = (score, words, layout)
    if not fits:
        raise ValueError(f"{path}: frame {fr.index}: no keyword set of compute {kind} with {total} columns fits "
                         f"the particle data; pass {arg}= (the compute's keywords)")
    best = max(score for score, _, _ in fits.values())
    top = [(words, layout) for score, words, layout in fits.values() if score == best]
    if len(top) == 1:
        return top[0]
    sets = "; ".join(" ".join(words) for words, _ in top[:3])
    raise ValueError(f"{path}: frame {fr.index}: the {total} columns of compute {kind} fit several keyword sets "
                     f"({sets}); pass {arg}=")


def _contacts(path, frames, step, keywords, history_width, geo: _Geometry, wall: bool) -> Contacts:
    matches = [fr for fr in frames if fr.step == step]
    if not matches:
        raise ValueError(f"{path}: no frame at step {step} (the particle frame's)")
    fr = matches[-1]
    data = _rows(path, fr)
    name, cols = _local_columns(path, fr, data)
    _, layout = _resolve_layout(path, fr, cols, keywords, history_width, geo, wall)
    m = fr.count
    if m == 0:
        z = np.zeros((0, 3))
        return Contacts(pair=np.zeros((0, 2), np.int64), force=z, point=z.copy(), overlap=np.zeros(0),
                        spring=z.copy())

    def get(w):
        if w not in layout:
            return None
        start, width = layout[w]
        missing = [f"{name}[{start + c + 1}]" for c in range(width) if start + c not in cols]
        if missing:
            raise ValueError(f"{path}: frame {fr.index} (step {fr.step}) has no column '{missing[0]}' ({w})")
        return np.stack([cols[start + c] for c in range(width)], axis=1)

    def column(w, c):
        start = layout[w][0] + c
        if start not in cols:
            raise ValueError(f"{path}: frame {fr.index} (step {fr.step}) has no column '{name}[{start + 1}]' ({w})")
        return cols[start]

    force = get("force")
    delta = get("delta")[:, 0] if "delta" in layout else None
    if wall:
        k = geo.rows(column("id", 2))
        if k is None:
            raise ValueError(f"{path}: frame {fr.index}: a wall contact names a particle id that is not in the "
                             "particle file")
        x, r = geo.x[k], geo.r[k]
        if "pos" in layout:
            point = get("pos")[:, :3]
            overlap = delta if delta is not None else r - np.linalg.norm(x - point, axis=1)
        else:
            fn = get("force_normal") if "force_normal" in layout else force
            depth = r - delta if delta is not None else r
            point = x - depth[:, None] * _unit(fn)
            overlap = delta if delta is not None else np.full(m, np.nan)
        pair = np.stack([geo.ids[k], np.rint(column("id", 0)).astype(np.int64)], axis=1)
        return _sorted(pair, force, point, overlap)

    i, j = geo.rows(column("id", 0)), geo.rows(column("id", 1))
    if i is None or j is None:
        raise ValueError(f"{path}: frame {fr.index}: a contact names a particle id that is not in the "
                         "particle file")
    swap = geo.ids[i] > geo.ids[j]
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    force = np.where(swap[:, None], -force, force)
    d_vec = geo.branch(i, j)
    d = np.linalg.norm(d_vec, axis=1)
    overlap = delta if delta is not None else geo.r[i] + geo.r[j] - d
    if "contactPoint" in layout:
        point = get("contactPoint")
    else:
        point = geo.x[i] + (geo.r[i] - 0.5 * overlap)[:, None] * _unit(d_vec)
    return _sorted(np.stack([geo.ids[i], geo.ids[j]], axis=1), force, point, overlap)


def _sorted(pair, force, point, overlap) -> Contacts:
    """Contacts in siloflow's order: by first id, then second."""
    order = np.lexsort((pair[:, 1], pair[:, 0]))
    return Contacts(pair=np.ascontiguousarray(pair[order]), force=np.ascontiguousarray(force[order]),
                    point=np.ascontiguousarray(point[order]), overlap=np.ascontiguousarray(overlap[order]),
                    spring=np.zeros((len(order), 3)))


# ----------------------------------------------------------------------------------------------


def read_liggghts(particles_path: str | Path, pairs_path: str | Path | None = None,
                  walls_path: str | Path | None = None, frame: int = -1, *, timestep: float | None = None,
                  pair_keywords=None, wall_keywords=None, history_width: int = 3,
                  species: str = "auto") -> tuple[Snapshot, np.ndarray]:
    """Frame ``frame`` (negative counts from the end) of a LIGGGHTS particle dump, with the pair
    and wall contacts of the same step from ``pairs_path``/``walls_path``, as
    ``(snapshot, mass)``: a :class:`siloflow.io.snapshots.Snapshot` (formats and conventions in
    the module doc) and the (N,) masses (kg, column ``mass``) in the order of ``snapshot.id``.

    ``snapshot.index`` is the frame's index in the particle file, ``step`` its step, ``time``
    ``step * timestep`` when ``timestep`` (s) is given, else the dump's ``ITEM: TIME`` if it has
    one, else the step itself (a dump does not record the time step), ``phase`` "liggghts".
    ``contacts``/``wall_contacts`` are None without their file.

    ``species``: "type" gives LIGGGHTS type − 1; "radius" the index of the particle's radius in
    the sorted distinct radii; "auto" (default) the type when the frame has a ``type`` column with
    more than one value, else the radius index.

    ``pair_keywords``/``wall_keywords``: the keywords of the compute pair/gran/local and
    wall/gran/local (a string "pos id force ..." or a list); None infers them;
    ``history_width``: the number of history values (3 for ``tangential history``).

    Raises ValueError (one line naming the file) on a missing column (id, x y z, radius, mass),
    a missing frame or an unreadable file.
    """
    if timestep is not None and not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"the time step must be a positive number of seconds, got {timestep!r}")
    frames = _scan(particles_path)
    fr = _pick(particles_path, frames, frame)
    particles, mass = _particles(particles_path, fr, _rows(particles_path, fr), species)
    n = particles["id"].size
    geo = _Geometry(particles, fr.box, fr.periodic)
    contacts = wall_contacts = None
    if pairs_path is not None:
        contacts = _contacts(pairs_path, _scan(pairs_path), fr.step, pair_keywords, history_width, geo, wall=False)
    if walls_path is not None:
        wall_contacts = _contacts(walls_path, _scan(walls_path), fr.step, wall_keywords, history_width, geo, wall=True)
    if timestep is not None:
        time = fr.step * float(timestep)
    elif fr.time is not None:
        time = fr.time
    else:
        time = float(fr.step)
    orientation = np.zeros((n, 4))
    orientation[:, 0] = 1.0
    snapshot = Snapshot(index=fr.index, time=time, step=fr.step, phase="liggghts", orientation=orientation,
                        contacts=contacts, wall_contacts=wall_contacts, **particles)
    return snapshot, mass


__all__ = ["read_liggghts", "list_liggghts_frames", "is_liggghts_dump", "read_dump_frame", "KEYWORD_ORDER"]
