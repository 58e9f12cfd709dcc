"""Coarse-graining settled beds: siloflow's own (through snapshots.h5) and LIGGGHTS' (its dumps).

A static bed must carry its weight: integrating ∇·σ^c + t = Σ_i F_i φ(r − x_i) over the half-space
above a plane z gives, exactly,

    −∫ σ^c_zz dA = Σ_i F_iz Φ(z − z_i) − Σ_walls f_z Φ(z − c_z),

with Φ(u) the part of the kernel above a plane at height u over its centre, and F_iz = m_i g in a
static bed: the contact stress across the plane holds the weight above it less what the walls
hold by friction (Janssen).
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import tomli_w
import xarray as xr
from conftest import gas_in_cylinder
from scipy.special import erf

import siloflow as sf
from siloflow.cg import CartesianGrid, Gaussian, coarse_grain, frame_from_snapshot, open_liggghts, open_run, parse_grid
from siloflow.cli import main
from siloflow.experiments.silo import snapshot_arrays
from siloflow.io import SnapshotWriter, read_liggghts, read_snapshot

from reference import cg as ref

LIGGGHTS = Path(__file__).parent / "data" / "liggghts"
G = -sf.GRAVITY[2]


def fraction_above(u, kernel):
    """Φ(u) = ∫_{ζ>u} φ dV for the truncated Gaussian: the kernel's marginal along z is
    m(ζ) = 2πA w² (e^(−ζ²/2w²) − e^(−h²/2w²)) for |ζ| < h."""
    w, h, a = kernel.width, kernel.support, kernel.amplitude
    u = np.clip(u, -h, h)
    s = math.sqrt(2) * w
    return 2 * np.pi * a * w**2 * (w * math.sqrt(np.pi / 2) * (erf(h / s) - erf(u / s)) - np.exp(-h**2 / (2 * w**2)) * (h - u))


@pytest.fixture(scope="module")
def siloflow_bed(tmp_path_factory):
    """A bed of 200 paper-species spheres settled by the engine in a closed silo (until the
    contacts carry the weight to 1 %), written to and read back from snapshots.h5 as a run would
    (phases settle_polydisperse, then discharge)."""
    rng = np.random.default_rng(7)
    species = sf.SpeciesTable.paper()
    r_b = species.radius[0]
    cylinder = 6 * r_b
    pos, radii = gas_in_cylinder(200, cylinder, species.radius, rng, spacing_factor=1.05)
    engine = sf.Engine(pos, radii=radii, species_table=species, material=sf.Material(youngs_modulus=1.2e8),
                       walls=sf.Silo(cylinder_radius=cylinder, orifice_radius=2 * r_b))
    engine.run(0.8)
    while engine.time < 2.0:
        engine.run(0.1)
        c = engine.contacts()
        carried = np.zeros(engine.ids.max() + 1)
        np.add.at(carried, c.pairs[:, 0], c.pair_force[:, 2])
        np.add.at(carried, c.pairs[:, 1], -c.pair_force[:, 2])
        np.add.at(carried, c.wall_pairs[:, 0], c.wall_force[:, 2])
        weight = engine.masses * G
        if np.abs(carried[engine.ids] - weight).sum() < 1e-2 * weight.sum():
            break
    directory = tmp_path_factory.mktemp("bed")
    masses = species.mass
    writer = SnapshotWriter(directory / "snapshots", {
        "config": tomli_w.dumps({"silo": {"cylinder_radius": cylinder, "outlet_depth": 4 * r_b}}),
        "resolved": json.dumps({"species": {"radius": list(species.radius), "mass": list(masses)}})})
    particles, tables = snapshot_arrays(engine)
    for k, phase in enumerate(["settle_polydisperse", "discharge", "discharge", "discharge"]):
        writer.append(engine.time + 0.1 * k, engine.steps + k, phase, particles, **tables)
    snapshot = read_snapshot(directory / "snapshots", -1)
    frame = frame_from_snapshot(snapshot, masses, species.radius)
    return directory, frame, cylinder


@pytest.fixture(scope="module")
def liggghts_bed():
    snapshot, mass = read_liggghts(LIGGGHTS / "bed.dump", LIGGGHTS / "pairs.dump", LIGGGHTS / "walls.dump")
    radii = np.array([snapshot.radius[snapshot.species == s].mean() for s in range(snapshot.species.max() + 1)])
    return frame_from_snapshot(snapshot, None, radii, mass=mass), 0.05


@pytest.mark.parametrize("bed", ["siloflow_bed", "liggghts_bed"])
def test_settled_bed_carries_its_weight(request, bed):
    frame, cylinder = request.getfixturevalue(bed)[-2:]
    force = frame.contact_force()
    imbalance = np.abs(force[:, 2] - frame.mass * G).sum() / (frame.mass.sum() * G)
    assert imbalance < 2e-2  # the bed is static: contacts carry each particle's weight
    kernel = Gaussian(0.6 * frame.radius.max(), 5.0)
    h = kernel.support
    top = float(frame.position[:, 2].max())
    planes = np.linspace(0.15 * top, 0.85 * top, 5)
    axis = np.arange(-cylinder - h, cylinder + h, kernel.width / 4)
    grid = CartesianGrid(x=axis, y=axis, z=planes)
    ds = coarse_grain(frame, grid, kernel, species_resolved=False)
    area = (kernel.width / 4) ** 2
    carried = -ds.contact_stress.sel(i="z", j="z").sum(("x", "y")).values * area
    walls = np.array([frame.wall_force[:, 2] @ fraction_above(z - frame.wall_point[:, 2], kernel) for z in planes])
    exact = np.array([force[:, 2] @ fraction_above(z - frame.position[:, 2], kernel) for z in planes]) - walls
    weight = np.array([G * frame.mass @ fraction_above(z - frame.position[:, 2], kernel) for z in planes]) - walls
    # exact identity: the kernel's jump at c = 5 (e^(−12.5)) over a w/4 grid bounds the error by ~1e-5
    np.testing.assert_allclose(carried, exact, rtol=2e-5)
    np.testing.assert_allclose(carried, weight, rtol=imbalance * 3 + 1e-4)
    assert (carried > 0).all() and (carried[:-1] > carried[1:]).all()  # compressive, growing with depth
    assert fraction_above(-h, kernel) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("bed", ["siloflow_bed", "liggghts_bed"])
def test_static_packing_is_compressed(request, bed):
    frame, cylinder = request.getfixturevalue(bed)[-2:]
    top = float(frame.position[:, 2].max())
    grid = parse_grid("rz:12x20", cylinder, (0.0, top), 1.0)
    ds = coarse_grain(frame, grid, Gaussian(0.5 * frame.radius.max()))
    inside = (ds.solid_fraction > 0.3) & (ds.z < 0.8 * top)
    assert int(inside.sum()) > 20
    assert float(ds.contact_pressure.where(inside).min()) > 0
    assert float(ds.kinetic_pressure.where(inside).max()) < 1e-3 * float(ds.contact_pressure.where(inside).mean())


def test_liggghts_reader_gives_the_fields_of_the_dump(liggghts_bed):
    """The fields of the reader's snapshot equal a direct computation from the dump's own columns
    (read here with numpy; column layout from tests/data/liggghts/README.md)."""
    frame, _ = liggghts_bed
    atoms = np.loadtxt(LIGGGHTS / "bed.dump", skiprows=9)
    pairs = np.loadtxt(LIGGGHTS / "pairs.dump", skiprows=9)
    walls = np.loadtxt(LIGGGHTS / "walls.dump", skiprows=9)
    row = {int(i): k for k, i in enumerate(atoms[:, 0])}

    class Direct:  # columns: id type radius mass x y z vx vy vz ...; pos(6) id(3) force(3) ...
        position, velocity, mass, radius = atoms[:, 4:7], atoms[:, 7:10], atoms[:, 3], atoms[:, 2]
        pair_index = np.array([[row[int(a)], row[int(b)]] for a, b in pairs[:, 6:8]])
        pair_force = pairs[:, 9:12]
        wall_index = np.array([row[int(p)] for p in walls[:, 8]])
        wall_force, wall_point = walls[:, 9:12], walls[:, 0:3]

    kernel = Gaussian(0.005)
    grid = CartesianGrid(x=np.linspace(-0.045, 0.045, 7), y=np.array([0.0, 0.012]), z=np.linspace(0.005, 0.07, 6))
    ds = coarse_grain(frame, grid, kernel, species_resolved=False)
    points = np.stack(np.meshgrid(grid.x, grid.y, grid.z, indexing="ij"), -1).reshape(-1, 3)
    expected = ref.fields_at(points, Direct, ref.kernel_function("gaussian", kernel.width, kernel.cutoff),
                             samples=1001, support=kernel.support)  # Simpson: ≲ 3e-7 error across the jump
    for name in ("density", "momentum", "contact_stress", "wall_force_density"):
        got = ds[name].values.reshape(expected[name].shape)
        scale = np.abs(expected[name]).max()
        assert np.abs(got - expected[name]).max() < 1e-6 * scale, name


def test_cg_command_on_a_run_and_on_liggghts_dumps(siloflow_bed, tmp_path, capsys):
    directory, frame, cylinder = siloflow_bed
    source = open_run(directory)
    assert source.times == pytest.approx([0.1, 0.2, 0.3])  # from the opening: the last settled snapshot
    assert main(["cg", str(directory), "--width", "0.5rb", "--grid", "rz:10x16", "--blocks", "3", "--plain"]) == 0
    ds = xr.open_dataset(directory / "fields.nc", engine="h5netcdf")
    r_b = max(frame.species_radius)
    assert ds.attrs["width"] == pytest.approx(0.5 * r_b) and ds.attrs["snapshots"] == 3
    for name in ("density", "solid_fraction", "partial_solid_fraction", "velocity_r", "velocity_z", "contact_pressure",
                 "kinetic_pressure", "partial_kinetic_pressure", "cumulative_kinetic_pressure", "contact_stress",
                 "kinetic_stress", "partial_kinetic_stress", "density_uncertainty"):
        assert name in ds, name
    assert ds.contact_stress.dims == ("r", "z", "i", "j") and ds.partial_solid_fraction.dims == ("species", "r", "z")
    assert ds.density.attrs["units"] == "kg/m^3" and "tension-positive" in ds.attrs["sign_convention"]
    assert float(ds.density_uncertainty.max()) < 1e-12 * float(ds.density.max())  # three identical snapshots
    before = (directory / "fields.nc").read_bytes()
    capsys.readouterr()
    assert main(["cg", str(directory), "--width", "0.5rb", "--plain"]) == 2  # exists: refused, untouched
    assert "--force" in capsys.readouterr().err
    for bad, words in ((["--width=-2rb"], "'-2rb'"), (["--width", "1rb", "--grid", "polar"], "'polar'"),
                       (["--width", "1rb", "--t-min", "5"], "no discharge snapshot"),
                       (["--width", "1rb", "--phase", "gas"], "'gas'"), (["--width", "1rb", "--cutoff", "0.1"], "0.1"),
                       (["--width", "1rb", "--blocks", "0"], "0"), (["--width", "1rb", "--kernel", "lucy", "--cutoff", "3"], "3"),
                       (["--width", "1rb", "--spacing=-1rb"], "--spacing '-1rb'"),
                       (["--width", "1rb", "--grid", "rz:10x16", "--spacing", "1rb"], "one or the other")):
        assert main(["cg", str(directory), *bad, "--out", str(tmp_path / "x.nc")]) == 2, bad
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err
    assert main(["cg", str(directory), "--width", "1rb", "--out", str(tmp_path / "missing" / "x.nc")]) == 2
    assert "missing" in capsys.readouterr().err
    assert (directory / "fields.nc").read_bytes() == before and not (tmp_path / "x.nc").exists()
    out = tmp_path / "liggghts.nc"
    assert main(["cg", str(LIGGGHTS / "bed.dump"), "--pairs", str(LIGGGHTS / "pairs.dump"), "--walls",
                 str(LIGGGHTS / "walls.dump"), "--width", "0.004", "--grid", "xz:12x10", "--out", str(out), "--plain"]) == 0
    lig = xr.open_dataset(out, engine="h5netcdf")
    assert lig.density.dims == ("x", "y", "z") and float(lig.contact_pressure.max()) > 0
    assert open_liggghts(LIGGGHTS / "bed.dump", timestep=1e-5).times == pytest.approx([2.0])
    spaced = tmp_path / "spaced.nc"  # a grid without counts takes its spacing from --spacing
    assert main(["cg", str(directory), "--width", "0.5rb", "--spacing", "2rb", "--out", str(spaced), "--plain"]) == 0
    assert xr.open_dataset(spaced, engine="h5netcdf").sizes["r"] == round(cylinder / (2 * r_b))


def test_the_documented_example_on_a_liggghts_dump(monkeypatch, capsys):
    """The Python example of docs/coarse-graining.md runs as written, from the repository root."""
    root = Path(__file__).parents[1]
    text = (root / "docs" / "coarse-graining.md").read_text()
    example = text.split("## The Python API", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(root)
    namespace = {}
    exec(compile(example, "docs/coarse-graining.md", "exec"), namespace)
    assert 1e3 < float(capsys.readouterr().out) < 1e5  # the bed's largest contact pressure, Pa
    assert namespace["ds"].attrs["blocks"] == 2 and namespace["fields"].frames == 2
