"""Run configuration: a TOML file (or a preset) validated into typed models (SI units).

Every default is the paper's value; a preset changes a few of them, a file can start
from a preset (``preset = "small"``) and override any key. Bad input raises :class:`ConfigError`
with one line naming the key and the value.
"""

from __future__ import annotations

import copy
import math
import os
import re
import stat
import sys
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, model_validator

from ..engine.state import estimate_bytes
from ..geometry.silo import Silo
from ..physics.parameters import ContactTable, Material
from ..physics.species import PAPER_BIG_RADIUS, STEEL_DENSITY, SpeciesTable

R_B = PAPER_BIG_RADIUS  # r_b = 1/64 m
MAX_STEPS = 1e10  # a protocol that needs more steps than this would not end (the paper's needs 4e7)
GAS_GAP = 0.1  # gas lattice spacing 2 r (1 + GAS_GAP); jitter ±GAS_GAP r per axis keeps spheres apart
MAX_GAS_SOLID_FRACTION = (4.0 / 3.0 * math.pi) / (2.0 * (1.0 + GAS_GAP)) ** 3  # every lattice site filled


class ConfigError(ValueError):
    """A configuration that cannot run; the message is one line naming the key and its value."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class ParticlesConfig(_Section):
    """N particles of r_b in the gas, reduced to a table of species (docs/engine.md, docs/experiment.md)."""
    count: int = Field(393_216, gt=0, description="N")
    big_radius: float = Field(R_B, gt=0, description="r_b (m), the gas radius and the largest species")
    species_count: int = Field(7, ge=1, description="species evenly spaced from r_b to smallest_fraction r_b")
    smallest_fraction: float = Field(9.0 / 16.0, gt=0, le=1)
    radii: list[float] | None = Field(None, min_length=1, description="explicit species radii (m); overrides the three above")
    density: float = Field(STEEL_DENSITY, gt=0, description="ρ_p (kg/m^3)")

    def species_table(self) -> SpeciesTable:
        if self.radii is not None:
            return SpeciesTable(tuple(sorted(self.radii, reverse=True)), self.density)
        return SpeciesTable.paper(self.big_radius, self.species_count, self.smallest_fraction, self.density)


class _MaterialSection(_Section):
    def material(self) -> Material:
        return Material(**self.model_dump())


def _material_section() -> type[_MaterialSection]:
    """The ``[material]`` section, made from :meth:`siloflow.Material.constants`: its keys, types,
    defaults, descriptions and bounds are Material's (the physical limits, ``most``, are Material's
    own check, made when the config builds its contact table)."""
    keys = {}
    for name, (kind, default, constant) in Material.constants().items():
        bounds = {b: getattr(constant, b) for b in ("gt", "ge", "lt", "le") if getattr(constant, b) is not None}
        if constant.choices is not None:
            kind = Literal[constant.choices]
        keys[name] = (kind, Field(default, description=constant.description, **bounds))
    return create_model("MaterialConfig", __base__=_MaterialSection, __module__=__name__,
                        __doc__="Contact-law constants (docs/engine.md); see :class:`siloflow.Material`.", **keys)


MaterialConfig = _material_section()


class SiloConfig(_Section):
    """Cylinder of radius R_c, bottom plate at z = 0 with an orifice of radius R (docs/engine.md), or a
    conical hopper from the cylinder down to the orifice."""
    cylinder_radius: float = Field(64 * R_B, gt=0, description="R_c (m)")
    orifice_radius: float = Field(12 * R_B, gt=0, description="R (m)")
    outlet_depth: float = Field(10 * R_B, gt=0, description="particles leave below z = -outlet_depth (m)")
    height: float | None = Field(None, gt=0, description="cylinder height (m); default unbounded")
    hopper_half_angle: float = Field(0.0, ge=0, lt=90, description="θ (degrees from the vertical) of a conical "
                                                                   "hopper; 0: the flat bottom")

    def silo(self) -> Silo:
        return Silo(cylinder_radius=self.cylinder_radius, orifice_radius=self.orifice_radius,
                    orifice_open=False, outlet_z=-self.outlet_depth, hopper_half_angle=self.hopper_half_angle)


class ProtocolConfig(_Section):
    """The paper's protocol (docs/experiment.md): gas, settle, size reduction, settle, discharge."""
    gas_solid_fraction: float = Field(0.2, gt=0, le=MAX_GAS_SOLID_FRACTION,
                                      description="solid fraction of the initial gas")
    gas_speed: float = Field(0.1, ge=0, description="standard deviation of each initial velocity component (m/s)")
    settle_threshold: float = Field(1e-6, gt=0, description="settled when E_kin < threshold × E_pot")
    settle_max_time: float = Field(10.0, gt=0, description="give up settling after this long (s)")
    settle_criterion: Literal["energy", "packing"] = Field(
        "energy", description="energy: settled when E_kin < settle_threshold × E_pot; packing: also settled "
                              "once h_s and φ_bulk have stopped changing (settle_window) in a bed no longer falling")
    settle_window: float = Field(0.1, gt=0, description="packing: the span over which h_s and φ_bulk must hold (s)")
    settle_height_tolerance: float = Field(0.02 * R_B, gt=0,
                                           description="packing: largest change of h_s over the window (m)")
    settle_fraction_tolerance: float = Field(1e-3, gt=0,
                                             description="packing: largest change of φ_bulk over the window")
    discharge_duration: float = Field(5.0, gt=0, description="simulated discharge time (s)")
    outlet_mode: Literal["remove", "reinsert"] = "remove"
    clog_time: float = Field(5.0, gt=0, description="a discharge with no outflow for this long, in t_d = √(2 r_b/g), "
                                                    "is clogged: it stops and says so")


class NumericsConfig(_Section):
    """Time step (docs/engine.md), neighbour skin, gravity, and the device the engine runs on."""
    dt: float | None = Field(None, gt=0, description="Δt (s); default dt_fraction × t_c")
    dt_fraction: float = Field(1.0 / 50.0, gt=0)
    skin: float | None = Field(None, gt=0, description="Verlet skin (m); default 0.2 r_min")
    gravity: float = Field(10.0, gt=0, description="g (m/s^2) along -z")
    force_dt: bool = Field(False, description="run even when Δt > t_c/5")
    device: Literal["cpu", "gpu", "auto"] = Field(
        "cpu", description="where the engine runs: cpu, gpu (numba-cuda) or auto (the GPU when one is visible)")


class MeasurementsConfig(_Section):
    """Flow measurements (docs/experiment.md)."""
    interval: float = Field(0.01, gt=0, description="one row of flow.csv, the W_f bin (s)")
    surface_window: int = Field(5, ge=2, description="rows in the fit of the free-surface height that gives v_s")
    bulk_slab_offset: float = Field(2 * R_B, ge=0, description="top of the φ_bulk slab below the free surface (m)")
    bulk_slab_thickness: float = Field(6 * R_B, gt=0, description="thickness of the φ_bulk slab (m)")
    steady_blocks: int = Field(5, ge=2, description="blocks for the block-average uncertainties")


class OutputConfig(_Section):
    """What is written and how often (intervals are rounded to whole measurement intervals)."""
    snapshot_interval: float = Field(0.1, ge=0, description="snapshots during the discharge (s); 0: phase ends only")
    checkpoint_interval: float = Field(0.1, gt=0, description="simulated time between checkpoints (s)")
    keep_checkpoints: int = Field(2, ge=1)
    snapshot_contacts: bool = True


class Config(_Section):
    preset: str | None = None
    seed: int = Field(1, ge=0, le=2**63 - 1, description="seed of the run's random numbers (a TOML integer: "
                                                        "64-bit, so that config.toml reads back anywhere)")
    particles: ParticlesConfig = ParticlesConfig()
    material: MaterialConfig = MaterialConfig()
    silo: SiloConfig = SiloConfig()
    protocol: ProtocolConfig = ProtocolConfig()
    numerics: NumericsConfig = NumericsConfig()
    measurements: MeasurementsConfig = MeasurementsConfig()
    output: OutputConfig = OutputConfig()

    @model_validator(mode="after")
    def _consistent(self):
        p, s = self.particles, self.silo
        if p.radii is not None:
            bad = [r for r in p.radii if not (math.isfinite(r) and r > 0)]
            if bad:
                raise ValueError(f"particles.radii contains {bad[0]!r}: radii must be positive (m)")
            if len(set(p.radii)) != len(p.radii):
                raise ValueError(f"particles.radii = {p.radii!r}: radii must be distinct")
            if max(p.radii) > p.big_radius:  # r_b is the largest species: the unit of rb lengths and apertures
                raise ValueError(f"particles.radii = {p.radii!r} holds {max(p.radii)!r} m, larger than "
                                 f"particles.big_radius = {p.big_radius!r} m (r_b, the largest species): "
                                 "set big_radius to the largest radius")
        species = len(p.radii) if p.radii is not None else p.species_count
        _check_memory(p.count, species)
        if p.count < species:  # a species with no particle: its fields and fractions are undefined
            raise ValueError(f"particles.count = {p.count} is fewer than the {species} species: give at least "
                             "one particle per species")
        r_gas = self.gas_radius
        if gas_sites_per_layer(r_gas, s.cylinder_radius) == 0:
            raise ValueError(f"particles of radius {r_gas!r} m do not fit in silo.cylinder_radius = "
                             f"{s.cylinder_radius!r} m")
        if s.orifice_radius >= s.cylinder_radius:
            raise ValueError(f"silo.orifice_radius = {s.orifice_radius!r} m must be smaller than "
                             f"silo.cylinder_radius = {s.cylinder_radius!r} m")
        height = gas_height(p.count, r_gas, s.cylinder_radius, self.protocol.gas_solid_fraction)
        height += s.silo().hopper_height  # the gas starts above the hopper
        if s.height is not None and height > s.height:
            raise ValueError(f"particles.count = {p.count} cannot fit: the gas needs {height:.3g} m, "
                             f"silo.height = {s.height!r} m")
        with np.errstate(all="ignore"):  # an absurd value gives a non-finite t_c, refused just below
            table = ContactTable.build(self.species_table(), self.material.material())
            t_c = table.collision_time()
        if not (math.isfinite(t_c) and t_c > 0):
            raise ValueError(f"the contact time t_c = {t_c!r} s is not a positive number: material.youngs_modulus = "
                             f"{self.material.youngs_modulus!r}, normal_stiffness = {self.material.normal_stiffness!r}, "
                             f"particles.density = {p.density!r} cannot make a contact")
        dt = self.time_step(table)
        steps = (2 * self.protocol.settle_max_time + self.protocol.discharge_duration) / dt
        if steps > MAX_STEPS:
            raise ValueError(f"Δt = {dt:.3g} s (t_c = {t_c:.3g} s) would need {steps:.2g} steps for the protocol, "
                             f"more than {MAX_STEPS:.0e}: particles.radii from {min(self.species_table().radius):.3g} m, "
                             f"material.youngs_modulus = {self.material.youngs_modulus!r}, "
                             f"normal_stiffness = {self.material.normal_stiffness!r}, particles.density = "
                             f"{p.density!r}")
        key = "numerics.dt" if self.numerics.dt is not None else "numerics.dt_fraction"
        value = self.numerics.dt if self.numerics.dt is not None else self.numerics.dt_fraction
        if not self.numerics.force_dt and (problem := table.time_step_problem(dt)):
            raise ValueError(f"{key} = {value!r} gives {problem} (set numerics.force_dt = true to run anyway)")
        if not self.numerics.force_dt and (problem := table.gravity_problem(self.numerics.gravity, dt)):
            raise ValueError(f"numerics.gravity = {self.numerics.gravity!r} m/s^2: {problem} "
                             "(set numerics.force_dt = true to run anyway)")
        rows = {"measurements.interval": self.measurements.interval,
                "protocol.discharge_duration": self.protocol.discharge_duration,
                "protocol.settle_max_time": self.protocol.settle_max_time}
        for name, value in rows.items():
            if value < dt:
                raise ValueError(f"{name} = {value!r} s is shorter than the time step {dt:.3g} s")
        interval = self.measurements.interval
        for name, value in (("protocol.discharge_duration", self.protocol.discharge_duration),
                            ("protocol.settle_max_time", self.protocol.settle_max_time)):
            if interval > value:  # a phase runs in whole measurement rows: it would be stretched
                raise ValueError(f"measurements.interval = {interval!r} s is longer than {name} = {value!r} s")
        window = self.protocol.settle_window
        if self.protocol.settle_criterion == "packing" and not 2 * interval <= window <= self.protocol.settle_max_time:
            raise ValueError(f"protocol.settle_window = {window!r} s must hold two rows of measurements.interval = "
                             f"{interval!r} s and fit in protocol.settle_max_time = "
                             f"{self.protocol.settle_max_time!r} s")
        snapshots = self.output.snapshot_interval
        if 0 < snapshots < interval:  # snapshots are taken at measurement rows
            raise ValueError(f"output.snapshot_interval = {snapshots!r} s is shorter than measurements.interval = "
                             f"{interval!r} s (snapshots are taken at its rows)")
        return self

    # ------------------------------------------------------------- derived values
    @property
    def gas_radius(self) -> float:
        """Radius of every particle in the gas: the largest species."""
        return max(self.species_table().radius)

    def species_table(self) -> SpeciesTable:
        return self.particles.species_table()

    def contact_table(self) -> ContactTable:
        return ContactTable.build(self.species_table(), self.material.material())

    def time_step(self, table: ContactTable | None = None) -> float:
        if self.numerics.dt is not None:
            return float(self.numerics.dt)
        return (table or self.contact_table()).time_step(self.numerics.dt_fraction)

    def steps(self, interval: float) -> int:
        """Whole time steps in ``interval`` (at least one)."""
        return max(1, int(round(interval / self.time_step())))

    def resolved(self) -> dict:
        """Every derived value a reader of the results needs (JSON-ready, SI units)."""
        table = self.contact_table()
        species = self.species_table()
        dt = self.time_step(table)
        return {
            "species": {"radius": list(species.radius), "mass": species.mass.tolist(),
                        "inertia": species.inertia.tolist(), "density": species.density,
                        "median_radius": species.median_radius},
            "contact": {name: getattr(table, name).tolist() for name in
                        ("k_n", "gamma_n", "k_t", "gamma_t", "mu", "wall_k_n", "wall_gamma_n", "wall_k_t",
                         "wall_gamma_t", "wall_mu")},
            "collision_time": table.collision_time(), "dt": dt,
            "steps_per_row": self.steps(self.measurements.interval),
            "gas_radius": self.gas_radius,
            "gas_height": gas_height(self.particles.count, self.gas_radius, self.silo.cylinder_radius,
                                     self.protocol.gas_solid_fraction),
            "t_d": math.sqrt(2 * species.radius[0] / self.numerics.gravity),
            "units": "SI (m, kg, s, N, Pa)",
        }

    def to_toml(self) -> str:
        return tomli_w.dumps(self.model_dump(exclude_none=True))


def physical_memory() -> int:
    """Bytes of memory this process may use: the machine's, or its cgroup's limit if lower."""
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    for limit in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            total = min(total, int(Path(limit).read_text().split()[0]))
        except (OSError, ValueError, IndexError):
            pass
    return total


def _check_memory(count: int, species: int) -> None:
    """Refuse a run whose engine arrays and species tables alone would not fit in memory."""
    need = estimate_bytes(count) + 10 * 8 * species**2  # ten (S, S) float64 contact tables
    have = physical_memory()
    if need > have:
        raise ValueError(f"particles.count = {count} with {species} species needs about {need / 2**30:.3g} GiB, "
                         f"this machine has {have / 2**30:.3g} GiB")


def gas_sites_per_layer(radius: float, cylinder_radius: float) -> int:
    """Lattice sites of the gas in one horizontal layer of the cylinder."""
    return len(gas_layer(radius, cylinder_radius))


def gas_layer(radius: float, cylinder_radius: float):
    """(x, y) of the gas lattice sites in one layer: spacing 2 r (1 + GAS_GAP), kept far enough
    from the wall that the jitter cannot push a sphere into it."""
    spacing = 2 * radius * (1 + GAS_GAP)
    reach = cylinder_radius - radius * (1 + math.sqrt(2) * GAS_GAP)
    if reach < 0:
        return np.zeros((0, 2))
    ticks = np.arange(-math.floor(reach / spacing), math.floor(reach / spacing) + 1) * spacing
    x, y = np.meshgrid(ticks, ticks, indexing="ij")
    inside = np.hypot(x, y) <= reach
    return np.stack([x[inside], y[inside]], axis=1)


def gas_height(count: int, radius: float, cylinder_radius: float, solid_fraction: float) -> float:
    """Top of the gas column (m) for ``count`` spheres at ``solid_fraction`` of the lattice."""
    sites = gas_sites_per_layer(radius, cylinder_radius)
    if sites == 0:
        return math.inf
    fill = solid_fraction / MAX_GAS_SOLID_FRACTION
    layers = math.ceil(count / (fill * sites))
    return radius * (1 + GAS_GAP) + (layers - 1) * 2 * radius * (1 + GAS_GAP) + radius


# ------------------------------------------------------------------ presets (docs/experiment.md)
PRESETS: dict[str, dict] = {
    "tiny": {
        "particles": {"count": 2000},
        "material": {"youngs_modulus": 1.2e8},
        "silo": {"cylinder_radius": 10 * R_B, "orifice_radius": 4.5 * R_B},
        "protocol": {"gas_solid_fraction": 0.38, "discharge_duration": 0.6, "settle_max_time": 3.0},
        "output": {"snapshot_interval": 0.05, "checkpoint_interval": 0.1},
    },
    "small": {
        "particles": {"count": 30_000},
        "material": {"youngs_modulus": 1.2e9},
        "silo": {"cylinder_radius": 20 * R_B, "orifice_radius": 6 * R_B},
        "protocol": {"gas_solid_fraction": 0.3, "discharge_duration": 2.0, "settle_max_time": 4.0},
        "output": {"snapshot_interval": 0.05, "checkpoint_interval": 0.1},
    },
    "paper": {
        "protocol": {"discharge_duration": 5.0},
        "measurements": {"interval": 0.005},
        "output": {"snapshot_interval": 0.05, "checkpoint_interval": 0.05},
    },
}


def merge_config(base: dict, top: dict) -> dict:
    """``base`` with the keys of ``top`` put over it, section by section (nested dicts merged)."""
    out = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_config(out[key], value)
        else:
            out[key] = value
    return out


def with_preset(data: dict, presets: dict[str, dict], source: str, preset: str | None = None,
                default: str | None = None, unknown: str | None = None) -> dict:
    """``data`` over the preset it names (its ``preset`` key), ``preset`` (a --preset, which the
    key must not contradict) or else ``default``, merged by :func:`merge_config`, with ``preset``
    set to the name; ``data`` itself where there is none. A conflict or a name not in ``presets``
    is a :class:`ConfigError` line: ``{source}: preset = ...``, the unknown name introduced by
    ``unknown`` where given."""
    named = data.get("preset")
    if preset is not None and named is not None and named != preset:
        raise ConfigError(f"{source}: preset = {named!r} conflicts with --preset {preset}")
    name = preset or named or default
    if name is None:
        return dict(data)
    if name not in presets:
        raise ConfigError(f"{unknown or f'{source}: preset = '}{name!r} is not one of {', '.join(presets)}")
    return {**merge_config(presets[name], data), "preset": name}


def validation_message(error: ValidationError, source: str) -> str:
    """The first error of a pydantic validation as one line naming the key and its value."""
    e = error.errors()[0]
    msg = e["msg"].removeprefix("Value error, ")
    if not e["loc"]:
        return f"{source}: {msg}"
    key = ".".join(str(x) for x in e["loc"])
    if e["type"] == "extra_forbidden":
        return f"{source}: unknown key {key} (= {e['input']!r})"
    if e["type"] == "missing":
        return f"{source}: {key} is missing"
    return f"{source}: {key} = {e['input']!r}: {msg}"


def config_from_dict(data: dict, source: str = "config", preset: str | None = None) -> Config:
    """Validate ``data`` on top of its preset (``preset`` argument or key)."""
    data = with_preset(data, PRESETS, source, preset)
    try:
        return Config.model_validate(data)
    except ValidationError as error:
        raise ConfigError(validation_message(error, source)) from None


MAX_CONFIG_BYTES = 1 << 20  # a config is a page of keys; more is not one (and /dev/zero never ends)


def read_config_bytes(path: Path, what: str = "config file") -> bytes:
    """The bytes of a TOML file, refused in one line unless it is a regular file of at most
    :data:`MAX_CONFIG_BYTES`: a FIFO or a device would block or never end."""
    try:  # non-blocking, so that opening a FIFO does not wait for a writer
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {str(path)!r} is a directory") from None
    except OSError as error:
        raise ConfigError(f"{what} {str(path)!r}: {error.strerror or error}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        if stat.S_ISDIR(mode):
            raise ConfigError(f"{what} {str(path)!r} is a directory")
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise ConfigError(f"{what} {str(path)!r} is {kind}: give a regular TOML file")
    with os.fdopen(fd, "rb") as f:
        try:
            data = f.read(MAX_CONFIG_BYTES + 1)
        except OSError as error:
            raise ConfigError(f"{what} {str(path)!r}: {error.strerror or error}") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{what} {str(path)!r} is larger than {MAX_CONFIG_BYTES >> 20} MiB: too large to be one")
    return data


def parse_toml(data: bytes, path: Path, what: str = "config file") -> dict:
    """``data`` as TOML, each failure one line naming ``path``."""
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark some editors write is not TOML
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {str(path)!r} is not UTF-8 text (a TOML file is)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error}{_quoted_line(text, str(error))})") from None
    except RecursionError:
        raise ConfigError(f"{path}: its arrays or tables nest too deeply to be a config") from None
    except ValueError as error:  # Python's limit on the digits of an integer (tomllib lets it through)
        if "digits" not in str(error):
            raise ConfigError(f"{path}: not valid TOML ({error})") from None
        raise ConfigError(f"{path}: {_long_integer(text) or 'an integer'} has more digits than Python reads "
                          f"({sys.get_int_max_str_digits()}): no key takes such a number") from None


def _quoted_line(text: str, message: str) -> str:
    """``: `count = 400``` for the line a TOML error names, so that the key is in the message."""
    match = re.search(r"at line (\d+), column", message)
    lines = text.splitlines()
    if not match or not 1 <= int(match.group(1)) <= len(lines):
        return ""
    line = lines[int(match.group(1)) - 1].strip()
    return f": `{line[:80]}`" if line else ""


_DIGITS = re.compile(r"(?<![\w.])[+-]?\d[\d_]{%d,}" % max(sys.get_int_max_str_digits() - 1, 1))


def _long_integer(text: str) -> str | None:
    """``KEY = <N digits>`` for the first integer too long to read, found by reading the file with
    each such number as a string; None where that does not find it."""
    marks: list[str] = []

    def mark(match) -> str:
        marks.append(match.group(0))
        return f'"<long {len(marks) - 1}>"'
    try:
        data = tomllib.loads(_DIGITS.sub(mark, text))
    except ValueError:
        return None

    def find(node, key):
        if isinstance(node, str) and node.startswith("<long "):
            return key, marks[int(node[6:-1])]
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for k, v in items:
            found = find(v, f"{key}.{k}" if key and isinstance(k, str) else f"{key}[{k}]" if key else str(k))
            if found:
                return found
        return None
    found = find(data, "")
    return f"{found[0]} = {found[1][:12]}… ({len(found[1])} digits)" if found else None


def load_config(path: str | Path | None = None, preset: str | None = None) -> Config:
    """A config from a TOML file, a preset, or a file that starts from a preset."""
    if path is None:
        return config_from_dict({}, "config", preset)
    path = Path(path)
    data = parse_toml(read_config_bytes(path), path)
    if not data and preset is None:  # it would run the paper's 393,216 particles without a word
        raise ConfigError(f"{path} sets nothing: name a preset in it (preset = \"tiny\") or give --preset")
    return config_from_dict(data, str(path), preset)


# ------------------------------------------------------------------ comparing configs
# What acts only once the orifice is open: a discharge may branch from a bed settled with other values.
DISCHARGE_KEYS = {"silo": ("orifice_radius",), "protocol": ("discharge_duration", "outlet_mode", "clog_time"),
                  "output": ("snapshot_interval", "keep_checkpoints", "snapshot_contacts"),
                  "measurements": ("surface_window", "bulk_slab_offset", "bulk_slab_thickness", "steady_blocks")}


def comparable(config: Config) -> dict:
    """What a config computes: all of it but the preset's name and the device it runs on."""
    data = config.model_dump(mode="json")
    data.pop("preset")
    data["numerics"].pop("device")
    return data


def before_opening(config: Config) -> dict:
    """The parts of a config that act before the orifice opens (all but ``DISCHARGE_KEYS``)."""
    data = config.model_dump()
    data.pop("preset")
    data["numerics"].pop("device")  # where it runs, not what it computes
    for section, keys in DISCHARGE_KEYS.items():
        for key in keys:
            data[section].pop(key)
    return data


def differences(a: dict, b: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    """(dotted key, a's value, b's value) of every difference between nested dicts."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append((f"{prefix}{key}", x, y))
    return out


def changes_since(recorded: dict, config: Config) -> str | None:
    """How ``config`` differs from ``recorded`` (a :func:`comparable` config kept with a run), as
    "key was → now, ..." (four at most, then how many more); None when it computes the same.
    Keys added to the config since ``recorded`` was written take their defaults."""
    try:
        recorded = comparable(config_from_dict(dict(recorded, preset=None), "the recorded config"))
    except ConfigError:
        pass
    changed = differences(recorded, comparable(config))
    if not changed:
        return None
    keys = ", ".join(f"{key} {was!r} → {now!r}" for key, was, now in changed[:4])
    return keys + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")
