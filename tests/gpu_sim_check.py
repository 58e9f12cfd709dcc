"""Run under NUMBA_ENABLE_CUDASIM=1: the GPU backend against the CPU backend on tiny systems.

Each scenario starts a CPU and a GPU engine from the same input, steps both and records the
largest differences; every kernel launch's argument types are recorded too, so that the tests can
compile each kernel for a real GPU. Writes one JSON object to the path given as argument.
"""

import json
import sys

import numpy as np

from siloflow import Material, SpeciesTable
from siloflow.engine import Engine, gpu
from siloflow.geometry.silo import Silo

TABLE = SpeciesTable((0.010, 0.008, 0.006))
MATERIAL = Material(normal_stiffness=2e3)
LAUNCHES: dict[str, set] = {}
results: dict = {}


def _describe(value):
    if hasattr(value, "dtype") and hasattr(value, "ndim"):
        return ("array", str(value.dtype), int(value.ndim))
    return (type(value).__name__,)


class _Recorder:
    """Stands in for a kernel in the gpu module: notes each launch's argument types."""

    def __init__(self, name, kernel):
        self.name, self.kernel = name, kernel

    def __getitem__(self, config):
        launch = self.kernel[config]

        def call(*args):
            LAUNCHES.setdefault(self.name, set()).add(tuple(_describe(a) for a in args))
            return launch(*args)
        return call


for _name, _kernel in list(vars(gpu).items()):
    if getattr(_kernel, "_device", None) is False:  # kernels, not device functions
        setattr(gpu, _name, _Recorder(_name, _kernel))


def column(n, rng, top=0.011, spacing=0.0185, jitter=1e-3):
    """n centres on a loose column of layers of six inside a silo of radius 0.04 m."""
    layer = [(x, y) for x in (-0.015, 0.0, 0.015) for y in (-0.012, 0.012)]
    points = [(x, y, top + spacing * (k // 6)) for k in range(n) for x, y in [layer[k % 6]]]
    return np.array(points) + rng.normal(0, jitter, (n, 3))


def engines(n=40, seed=3, walls=Silo(cylinder_radius=0.04, orifice_radius=0.018), **kw):
    rng = np.random.default_rng(seed)
    args = dict(species=rng.integers(0, TABLE.count, n), species_table=TABLE, material=MATERIAL, walls=walls,
                velocities=rng.normal(0, 0.3, (n, 3)), angular_velocities=rng.normal(0, 5.0, (n, 3)), skin=0.002,
                health_checks=False)  # dense columns with deep overlaps: the kernels, not the physics
    args.update(kw)
    positions = args.pop("positions", None)
    positions = column(n, rng) if positions is None else positions
    return Engine(positions, **args), Engine(positions, device="gpu", **args)


def differences(a: Engine, b: Engine) -> dict:
    """Largest differences of the particle state, relative to the largest value of each quantity."""
    out = {"same_ids": bool(np.array_equal(a.ids, b.ids))}
    if not out["same_ids"]:
        return out
    for name in ("positions", "velocities", "angular_velocities", "orientations", "forces", "torques"):
        x, y = getattr(a, name), getattr(b, name)
        out[name] = float(np.abs(x - y).max() / max(np.abs(x).max(), 1e-300))
    return out


def contact_sets(a: Engine, b: Engine) -> dict:
    ca, cb = a.contacts(), b.contacts()
    same = np.array_equal(ca.pairs, cb.pairs) and np.array_equal(ca.wall_pairs, cb.wall_pairs)
    out = {"same_contacts": bool(same), "pairs": int(len(ca.pairs)), "walls": int(len(ca.wall_pairs))}
    if same and len(ca.pairs):
        out["pair_force"] = float(np.abs(ca.pair_force - cb.pair_force).max() / np.abs(ca.pair_force).max())
        out["pair_spring"] = float(np.abs(ca.pair_spring - cb.pair_spring).max()
                                   / max(np.abs(ca.pair_spring).max(), 1e-300))
    return out


def antisymmetry(engine: Engine) -> float:
    """Largest |ξ_ij + ξ_ji| over the GPU's two copies of each spring, relative to the largest |ξ|."""
    worst, largest = engine.backend.spring_copies()
    return worst / max(largest, 1e-300)


# 1. step by step in a closed silo, then with the orifice open
cpu, dev = engines()
trace = []
for chunk in (1, 1, 1, 20, 40):
    cpu.step(chunk)
    dev.step(chunk)
    trace.append(differences(cpu, dev) | {"steps": cpu.steps, "rebuilds": [cpu.rebuilds, dev.rebuilds]})
results["steps"] = trace
results["contacts"] = contact_sets(cpu, dev)
results["energy"] = [cpu.energy(), dev.energy()]
results["antisymmetry"] = antisymmetry(dev)
results["engine"] = {"device": dev.device, "memory_bytes": dev.memory_bytes, "capacities": dev.capacities,
                     "n": dev.n}

# 2. a checkpoint of each device continues on the other, and on its own device exactly
for name, source in (("gpu", dev), ("cpu", cpu)):
    state = source.state()
    kw = dict(species_table=TABLE, material=MATERIAL, walls=source.walls, skin=source.skin, health_checks=False)
    on_cpu = Engine.from_state(state, **kw)
    on_gpu = Engine.from_state(state, device="gpu", **kw)
    restored = {"cpu": on_cpu, "gpu": on_gpu}
    for engine in (source, on_cpu, on_gpu):
        engine.step(10)
    results[f"resume_{name}"] = {
        "same_device_identical": bool(all(np.array_equal(getattr(source, x), getattr(restored[name], x))
                                          for x in ("positions", "velocities", "angular_velocities", "forces"))),
        "other_device": differences(source, restored["cpu" if name == "gpu" else "gpu"]),
        "devices": [on_cpu.device, on_gpu.device],
    }

# 3. a gas that contracts: rows that fitted at the start overflow inside a step; the GPU grows them
rng = np.random.default_rng(5)
gas = np.array([[x, y, z] for x in (-0.026, 0.0, 0.026) for y in (-0.026, 0.0, 0.026) for z in (0.03, 0.06, 0.09)])
gas += rng.normal(0, 1e-3, gas.shape)
inward = -80.0 * (gas - gas.mean(axis=0))
cpu, dev = engines(n=len(gas), seed=5, positions=gas, velocities=inward, neighbour_capacity=1)
start = dev.capacities["neighbours"]
cpu.step(60)
dev.step(60)
results["overflow"] = differences(cpu, dev) | {"capacity": [start, dev.capacities["neighbours"]]}

# 4. particles leave through the orifice: removed (the default) or reinserted at the top
rng = np.random.default_rng(7)
falling = column(24, rng, top=0.0, spacing=0.02, jitter=2e-4) * np.array([0.4, 0.4, 1.0])
open_walls = Silo(cylinder_radius=0.04, orifice_radius=0.025, orifice_open=True, outlet_z=-0.012)
down = np.tile([0.0, 0.0, -8.0], (24, 1))
cpu, dev = engines(n=24, walls=open_walls, positions=falling, velocities=down, seed=7)
events = []
for engine in (cpu, dev):
    log = []
    for _ in range(2):
        engine.step(15)
        log.append([engine.steps, engine.n, engine.removed_count, engine.removed_mass])
    events.append(log)
results["remove"] = differences(cpu, dev) | {"events": events}


def reinsert(engine, ids):
    top = engine.positions[:, 2].max() + 0.03
    k = np.arange(len(ids))
    engine.relocate(ids, np.stack([0.012 * np.cos(k), 0.012 * np.sin(k), top + 0.021 * k], axis=1))


cpu, dev = engines(n=24, walls=open_walls, positions=falling, velocities=down, seed=7)
for engine in (cpu, dev):
    engine.step(30, on_outlet=reinsert)
results["reinsert"] = differences(cpu, dev) | {"n": [cpu.n, dev.n],
                                                "top": [float(cpu.positions[:, 2].max()),
                                                        float(dev.positions[:, 2].max())]}

# 5. a size change keeps the contacts where the particles still touch
cpu, dev = engines(seed=9)
for engine in (cpu, dev):
    engine.step(10)
    engine.set_species(engine.ids[::2], np.full(len(engine.ids[::2]), 2, np.int64))
    engine.step(10)
results["species"] = differences(cpu, dev) | contact_sets(cpu, dev)

results["launches"] = {name: sorted(signatures) for name, signatures in LAUNCHES.items()}
with open(sys.argv[1], "w") as out:
    json.dump(results, out, indent=1)
