"""The benchmark of :mod:`siloflow.bench.problem` built and run in LIGGGHTS (3.8, ``mpirun``).

The same particles (each phase's bed, positions and velocities, read with ``read_data``), species
masses, contact law and Δt, the same skin, the same walls and outlet:

* ``pair_style gran model hooke/stiffness tangential history absolute_damping on``: per pair of
  atom types k_n, k_t, γ_n, γ_t (kg/s) and μ from siloflow's :class:`ContactTable`; the walls are
  atom type S + 1 and their entries are siloflow's wall law;
* the cylinder is a primitive wall (``zcylinder``); the closed plate a primitive ``zplane``, the
  plate with the orifice an STL mesh (a square with a hole of ``ORIFICE_SEGMENTS`` edges whose
  vertices lie on the rim) — LIGGGHTS' primitives have no holes, and a mesh costs it more;
* the box ends at siloflow's outlet height, so a particle that leaves is lost there
  (``thermo_modify lost ignore``); ``neigh_modify delay 0`` (LIGGGHTS warns against any delay with
  granular pair styles), ``processors * * 1`` (a split of the tall box in z leaves one rank idle).

Both codes start each phase without contact history (a bed stores none). Not carried over: the
orientations (LIGGGHTS does not integrate the orientation of spheres).
LIGGGHTS' loop time ("Loop time of T on P procs for S steps with N atoms") is the wall time.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from .problem import Bed, BenchProblem, hopper_bed, hopper_problem

ORIFICE_SEGMENTS = 96
EXECUTABLES = ("liggghts", "lmp_auto", "lmp_serial")


class PeerMissing(RuntimeError):
    """LIGGGHTS or mpirun is not installed."""


class PeerFailed(RuntimeError):
    """LIGGGHTS ran but failed, or its log holds no timed run (one line)."""


def find_liggghts() -> tuple[str, str]:
    """Paths of the LIGGGHTS executable and mpirun; PeerMissing (one line) when either is absent."""
    exe = next((shutil.which(name) for name in EXECUTABLES if shutil.which(name)), None)
    mpirun = shutil.which("mpirun")
    if exe is None or mpirun is None:
        missing = "LIGGGHTS (liggghts)" if exe is None else "mpirun"
        raise PeerMissing(f"{missing} is not installed (Debian/Ubuntu: apt-get install liggghts); "
                          "skipping the LIGGGHTS side")
    return exe, mpirun


def _facet(a, b, c) -> str:
    """One facet of the plane z = 0, its vertices ordered counter-clockwise (normal +z)."""
    if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) < 0:
        b, c = c, b
    v = lambda p: " ".join(f"{x:.9g}" for x in p)  # noqa: E731
    return f"facet normal 0 0 1\nouter loop\nvertex {v(a)}\nvertex {v(b)}\nvertex {v(c)}\nendloop\nendfacet\n"


def plate_stl(half_side: float, orifice_radius: float, segments: int = ORIFICE_SEGMENTS) -> str:
    """ASCII STL of the plate z = 0 (normal +z): a square of half side ``half_side`` with a hole of
    radius ``orifice_radius`` (a regular polygon of ``segments`` edges, vertices on the circle)."""
    def ray(t, reach):  # the point at angle t: on the circle of radius reach, or on the square
        c, s = math.cos(t), math.sin(t)
        scale = reach if reach else half_side / max(abs(c), abs(s))
        return (scale * c, scale * s, 0.0)

    corners = [(x * half_side, y * half_side, 0.0) for x, y in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    out = ["solid plate\n"]
    for k in range(segments):
        t0, t1 = 2 * math.pi * k / segments, 2 * math.pi * (k + 1) / segments
        inner0, inner1 = ray(t0, orifice_radius), ray(t1, orifice_radius)
        outer0, outer1 = ray(t0, 0.0), ray(t1, 0.0)
        out.append(_facet(inner0, outer0, outer1))
        out.append(_facet(inner0, outer1, inner1))
        for corner in corners:  # a corner between two rays: fill the triangle to it
            angle = math.atan2(corner[1], corner[0]) % (2 * math.pi)
            if t0 + 1e-9 < angle < t1 - 1e-9:  # not when a ray ends in the corner
                out.append(_facet(outer0, corner, outer1))
    out.append("endsolid plate\n")
    return "".join(out)


def write_data(path: Path, bed: Bed, problem: BenchProblem, z_top: float) -> None:
    """A LIGGGHTS data file of the bed: Atoms (atom_style granular: id type diameter density x y z;
    atom type k + 1 is siloflow's species k) and, when the bed moves, Velocities (id v ω)."""
    species = problem.species
    types = species.index_of(bed.radii) + 1
    half = problem.walls.cylinder_radius + 2 * problem.big_radius
    lines = [f"siloflow bench bed, {bed.n} particles\n", f"{bed.n} atoms", f"{species.count + 1} atom types",
             f"{-half:.9g} {half:.9g} xlo xhi", f"{-half:.9g} {half:.9g} ylo yhi",
             f"{problem.outlet_z:.9g} {z_top:.9g} zlo zhi", "", "Atoms", ""]
    density = species.density
    for k, (t, r, p) in enumerate(zip(types, bed.radii, bed.positions)):
        lines.append(f"{k + 1} {t} {2 * r:.17g} {density:.9g} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g}")
    if bed.velocities is not None:
        omega = bed.angular_velocities if bed.angular_velocities is not None else np.zeros_like(bed.velocities)
        lines += ["", "Velocities", ""]
        for k, (v, w) in enumerate(zip(bed.velocities, omega)):
            lines.append(f"{k + 1} " + " ".join(f"{x:.17g}" for x in (*v, *w)))
    path.write_text("\n".join(lines) + "\n")


def _matrix(name: str, values: np.ndarray) -> str:
    """fix property/global NAME peratomtypepair T v11 v12 … (row by row)."""
    t = values.shape[0]
    body = " ".join(f"{v:.12g}" for v in values.ravel())
    return f"fix {name} all property/global {name} peratomtypepair {t} {body}"


def law_matrices(problem: BenchProblem) -> dict[str, np.ndarray]:
    """(S+1)×(S+1) tables of kn, kt, gamman_abs, gammat_abs (kg/s), coefficientFriction: particle pairs from the
    pair law, (species, wall type) from siloflow's plate law (the cylinder's is the same), and
    the unused wall–wall entry a copy of the first species' wall entry."""
    table = problem.table
    s = problem.species.count
    out = {}
    pairs = {"kn": (table.k_n, table.wall_k_n), "kt": (table.k_t, table.wall_k_t),
             "gamman_abs": (table.gamma_n, table.wall_gamma_n), "gammat_abs": (table.gamma_t, table.wall_gamma_t),
             "coefficientFriction": (table.mu, table.wall_mu)}
    for name, (pair, wall) in pairs.items():
        if not np.allclose(wall[0], wall[1]):
            raise ValueError(f"bench: the {name} of the cylinder and the plate differ; LIGGGHTS has one wall type")
        m = np.empty((s + 1, s + 1))
        m[:s, :s] = pair
        m[:s, s] = m[s, :s] = wall[1]
        m[s, s] = wall[1][0]
        out[name] = m
    return out


def input_script(problem: BenchProblem, steps: int, phase: str, orifice_open: bool, n_types: int) -> str:
    """The LIGGGHTS input of one phase: read the bed, set up (10 steps), time ``steps`` steps."""
    model = "model hooke/stiffness tangential history"
    damping = "absolute_damping on"  # γ in kg/s, not per unit mass; model keywords come last
    wall_type = n_types
    if orifice_open:
        plate = [f"fix plate_mesh all mesh/surface file plate_open.stl type {wall_type}",
                 f"fix plate all wall/gran {model} mesh n_meshes 1 meshes plate_mesh {damping}"]
    else:
        plate = [f"fix plate all wall/gran {model} primitive type {wall_type} zplane 0.0 {damping}"]
    lines = [
        f"# siloflow bench, phase {phase!r}: the same problem as siloflow's, for LIGGGHTS 3.8",
        "units si", "atom_style granular", "atom_modify map array", "boundary f f f", "newton off",
        "communicate single vel yes", "processors * * 1",
        "read_data bed.data",
        f"neighbor {problem.skin:.9g} bin", "neigh_modify delay 0",
        *(_matrix(name, m) for name, m in law_matrices(problem).items()),
        f"pair_style gran {model} {damping}", "pair_coeff * *",
        f"timestep {problem.dt:.9g}",
        "fix gravity all gravity 10.0 vector 0.0 0.0 -1.0",
        f"fix cylinder all wall/gran {model} primitive type {wall_type} zcylinder "
        f"{problem.walls.cylinder_radius:.12g} 0.0 0.0 {damping}",
        *plate,
        "fix integrate all nve/sphere",
        "compute rke all erotate/sphere",
        "thermo_style custom step atoms ke c_rke", f"thermo {max(steps // 10, 1)}",
        "thermo_modify lost ignore norm no",
        "run 10",
        f"print 'siloflow-phase {phase}'", f"run {steps}",
    ]
    return "\n".join(lines) + "\n"


_LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
_BUILDS = re.compile(r"Neighbor list builds = (\d+)")
_MEMORY = re.compile(r"Memory usage per processor = ([0-9.eE+-]+) Mbytes")
_THERMO = re.compile(r"^\s*(\d+)\s+(\d+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s*$")  # step atoms ke rke


def parse_log(text: str, n_start: int) -> list[dict]:
    """One row per run marked by a ``siloflow-phase`` print: PSPS from LIGGGHTS' loop time, the
    particles counted as the mean of the run's first and last atom count, the neighbour builds,
    LIGGGHTS' memory estimate (per rank × ranks) and the kinetic energy (translational + rotational)
    at the end of the run."""
    rows = []
    atoms = n_start
    phase = None
    memory = math.nan
    kinetic = math.nan
    pending = None
    for line in text.splitlines():
        if line.startswith("siloflow-phase"):
            phase = line.removeprefix("siloflow-phase").strip()
        elif (m := _MEMORY.match(line)) is not None:
            memory = float(m.group(1))
        elif (m := _THERMO.match(line)) is not None:
            kinetic = float(m.group(3)) + float(m.group(4))
        elif (m := _LOOP.match(line)) is not None:
            wall, procs, steps, end = float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))
            if phase is not None:
                particles = (atoms + end) / 2
                pending = dict(code="liggghts", phase=phase, psps=particles * steps / wall, wall_s=wall, steps=steps,
                               rebuilds=-1, particles=particles, particles_end=end, workers=procs,
                               memory_mib=memory * procs, kinetic_energy=kinetic)
                rows.append(pending)
                phase = None
            atoms = end
        elif (m := _BUILDS.match(line)) is not None and pending is not None:
            pending["rebuilds"] = int(m.group(1))
            pending = None
    return rows


def _mpirun(folder: Path, name: str, ranks: int, timeout: float | None = None) -> str:
    """Run ``mpirun -np ranks liggghts -in in.NAME -log log.NAME`` in ``folder``; returns the log's
    text, or raises PeerFailed with LIGGGHTS's ERROR line."""
    exe, mpirun = find_liggghts()
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMP_NUM_THREADS="1")
    # The screen output goes to a file: LIGGGHTS 3.8 under mpirun crashes with "-screen none".
    cmd = [mpirun, "-np", str(ranks), exe, "-in", f"in.{name}", "-log", f"log.{name}"]
    with open(folder / "screen.txt", "w") as screen:
        result = subprocess.run(cmd, cwd=folder, env=env, stdout=screen, stderr=subprocess.STDOUT, text=True,
                                timeout=timeout)
    log = folder / f"log.{name}"
    text = log.read_text() if log.exists() else ""
    if result.returncode != 0 or "ERROR" in text:
        screen_text = (folder / "screen.txt").read_text(errors="replace")
        error = next((line for line in (text + screen_text).splitlines() if "ERROR" in line),
                     f"exit status {result.returncode}")
        raise PeerFailed(f"LIGGGHTS failed in {folder}: {error.strip()}")
    return text


def run_liggghts(beds: dict[str, Bed], steps: int, directory: Path, ranks: int = 2,
                 timeout: float | None = None) -> list[dict]:
    """For each phase, write the problem into ``directory``/PHASE (bed.data, in.bench, the plate
    mesh), run ``mpirun -np ranks liggghts -in in.bench`` there and return its row."""
    problem = BenchProblem.standard()
    half = problem.walls.cylinder_radius + problem.big_radius
    rows = []
    for phase, bed in beds.items():
        folder = directory / phase.replace(" ", "-")
        folder.mkdir(parents=True, exist_ok=True)
        z_top = float(bed.positions[:, 2].max()) + 20 * problem.big_radius
        write_data(folder / "bed.data", bed, problem, z_top)
        if bed.orifice_open:
            (folder / "plate_open.stl").write_text(plate_stl(half, problem.walls.orifice_radius))
        (folder / "in.bench").write_text(input_script(problem, steps, phase, bed.orifice_open,
                                                      problem.species.count + 1))
        measured = parse_log(_mpirun(folder, "bench", ranks, timeout), bed.n)
        if len(measured) != 1:
            raise PeerFailed(f"LIGGGHTS log {folder / 'log.bench'}: no timed run of phase {phase!r} found")
        rows.append(dict(measured[0], n=bed.n))
    return rows


# ---------------------------------------------------------------------------- a hopper with Hertz–Mindlin
def _triangle(a, b, c, towards) -> str:
    """One STL facet, its vertices ordered so that its normal points to the side of ``towards``."""
    a, b, c = (np.asarray(p, dtype=float) for p in (a, b, c))
    normal = np.cross(b - a, c - a)
    if normal @ (np.asarray(towards, dtype=float) - a) < 0:
        b, c, normal = c, b, -normal
    normal = normal / np.linalg.norm(normal)
    v = lambda p: " ".join(f"{x:.12g}" for x in p)  # noqa: E731
    return f"facet normal {v(normal)}\nouter loop\nvertex {v(a)}\nvertex {v(b)}\nvertex {v(c)}\nendloop\nendfacet\n"


def hopper_stl(silo, top: float, segments: int = 360) -> str:
    """ASCII STL of a hopper silo's wall, normals inward: the cone from the orifice rim (R, z = 0)
    to the cylinder (R_c, z = H) and the cylinder from H up to ``top``, each a ring of
    ``segments`` quadrilaterals (vertices on the circles; the polygon's flat sides lie inside
    the circle by at most R (1 − cos(π/segments)))."""
    rings = [(silo.orifice_radius, 0.0), (silo.cylinder_radius, silo.hopper_height), (silo.cylinder_radius, top)]
    out = ["solid hopper\n"]
    for (r0, z0), (r1, z1) in zip(rings, rings[1:]):
        for k in range(segments):
            t0, t1 = 2 * math.pi * k / segments, 2 * math.pi * (k + 1) / segments
            p = [(r * math.cos(t), r * math.sin(t), z) for r, z in ((r0, z0), (r1, z1)) for t in (t0, t1)]
            axis = (0.0, 0.0, 0.5 * (z0 + z1))
            out.append(_triangle(p[0], p[1], p[3], axis))
            out.append(_triangle(p[0], p[3], p[2], axis))
    out.append("endsolid hopper\n")
    return "".join(out)


def hertz_input_script(material, dt: float, skin: float, steps: int, n_types: int) -> str:
    """A LIGGGHTS input: ``pair_style gran model hertz tangential history`` from the material
    (Y, ν per atom type; e, μ per pair; the walls, type ``n_types``, of the same material, with
    ``material.wall_friction``), the hopper as the mesh ``hopper.stl``, ``steps`` steps, then the
    ids and velocities of the particles still in the box written to ``final.dump``."""
    wall_mu = material.friction if material.wall_friction is None else material.wall_friction
    mu = np.full((n_types, n_types), material.friction)
    mu[-1, :] = mu[:, -1] = wall_mu
    per_type = lambda value: " ".join([f"{value:.12g}"] * n_types)  # noqa: E731
    model = "model hertz tangential history"
    lines = [
        "# siloflow's Hertz–Mindlin hopper, for LIGGGHTS 3.8",
        "units si", "atom_style granular", "atom_modify map array", "boundary f f f", "newton off",
        "communicate single vel yes", "processors * * 1",
        "read_data bed.data",
        f"neighbor {skin:.9g} bin", "neigh_modify delay 0",
        f"fix m1 all property/global youngsModulus peratomtype {per_type(material.youngs_modulus)}",
        f"fix m2 all property/global poissonsRatio peratomtype {per_type(material.poisson_ratio)}",
        f"fix m3 all property/global coefficientRestitution peratomtypepair {n_types} "
        + " ".join([f"{material.restitution:.12g}"] * n_types**2),
        _matrix("coefficientFriction", mu),
        f"pair_style gran {model}", "pair_coeff * *",
        f"timestep {dt:.9g}",
        "fix gravity all gravity 10.0 vector 0.0 0.0 -1.0",
        f"fix hopper_mesh all mesh/surface file hopper.stl type {n_types} curvature_tolerant yes",
        f"fix walls all wall/gran {model} mesh n_meshes 1 meshes hopper_mesh",
        "fix integrate all nve/sphere",
        "compute rke all erotate/sphere",
        "thermo_style custom step atoms ke c_rke", f"thermo {max(steps // 10, 1)}",
        "thermo_modify lost ignore norm no",
        "print 'siloflow-phase hopper'", f"run {steps}",
        "write_dump all custom final.dump id x y z vx vy vz",
    ]
    return "\n".join(lines) + "\n"


def _hopper_liggghts(problem: BenchProblem, bed: Bed, steps: int, folder: Path, ranks: int) -> dict:
    """LIGGGHTS's side of :func:`compare_hopper`, run in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    top = float(bed.positions[:, 2].max()) + 20 * problem.big_radius
    write_data(folder / "bed.data", bed, problem, top)
    (folder / "hopper.stl").write_text(hopper_stl(problem.walls, top))
    (folder / "in.hopper").write_text(hertz_input_script(problem.material, problem.dt, problem.skin, steps,
                                                         problem.species.count + 1))
    row = parse_log(_mpirun(folder, "hopper", ranks), bed.n)[0]
    dump = (folder / "final.dump").read_text().splitlines()
    start = next(k for k, line in enumerate(dump) if line.startswith("ITEM: ATOMS")) + 1
    atoms = np.array([[float(x) for x in line.split()] for line in dump[start:]]).reshape(-1, 7)
    present = set((atoms[:, 0].astype(int) - 1).tolist())
    below = set((atoms[atoms[:, 3] < problem.outlet_z, 0].astype(int) - 1).tolist())
    return dict(kinetic=row["kinetic_energy"], left=sorted((set(range(bed.n)) - present) | below), psps=row["psps"])


def compare_hopper(n: int, steps: int, directory: Path, cache: Path | None = None, ranks: int = 2,
                   log=None) -> dict:
    """Hertz–Mindlin in the hopper (:func:`siloflow.bench.problem.hopper_problem`): ``steps``
    steps from the same discharging bed (:func:`~siloflow.bench.problem.hopper_bed`, no contact
    history) in siloflow (its analytic cone) and in LIGGGHTS (``model hertz tangential history``,
    the cone and cylinder one STL mesh, in ``directory``). Returns both kinetic energies
    (translational + rotational, J) and the ids that left (siloflow: below the outlet; LIGGGHTS:
    lost from the box, or in it below the outlet)."""
    find_liggghts()  # before minutes of siloflow
    problem = hopper_problem()
    bed = hopper_bed(n, cache, log=log)
    engine = problem.engine(bed)
    left = []

    def leave(engine, ids):
        left.extend(ids.tolist())
        engine.remove(ids)

    engine.step(steps, on_outlet=leave)
    energy = engine.energy()
    theirs = _hopper_liggghts(problem, bed, steps, Path(directory), ranks)
    return dict(n=bed.n, steps=steps, kinetic_siloflow=energy["kinetic_translational"] + energy["kinetic_rotational"],
                kinetic_liggghts=theirs["kinetic"], left_siloflow=sorted(left), left_liggghts=theirs["left"])
