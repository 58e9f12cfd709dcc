import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import siloflow as sf

# Where the `device` fixture's "gpu" cases run: in this process when it has a GPU (real, or numba's
# CUDA simulator switched on before numba.cuda was imported), else each in a child pytest under
# the simulator, so that this process keeps the real numba.cuda for the tests that need it.
GPU_HERE = os.environ.get("NUMBA_ENABLE_CUDASIM") == "1" or Path("/dev/nvidiactl").exists()


@pytest.fixture(params=["cpu", "gpu"])
def device(request):
    """The backend a test runs on: "cpu", and "gpu" (hardware, or numba's CUDA simulator: keep
    those cases small)."""
    return request.param


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """A "gpu" case of the `device` fixture where this process has no GPU: run that one test in
    a child pytest under the CUDA simulator, and pass or fail with it."""
    callspec = getattr(pyfuncitem, "callspec", None)
    if GPU_HERE or callspec is None or callspec.params.get("device") != "gpu":
        return None
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "ignore",
                             pyfuncitem.nodeid], cwd=pyfuncitem.config.rootpath, env=env, capture_output=True,
                            text=True, timeout=900)
    if result.returncode != 0:
        pytest.fail(f"in the CUDA simulator:\n{result.stdout[-4000:]}{result.stderr[-2000:]}", pytrace=False)
    return True


def dense_random_packing(n, box, radii_table, rng, fraction=0.75):
    """Random polydisperse spheres in a box, pushed together so many overlap (for oracle tests).

    Centres on a jittered cubic lattice whose spacing is ``fraction`` of the largest diameter.
    """
    spacing = fraction * 2 * max(radii_table)
    side = int(np.ceil(n ** (1 / 3)))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    pos = box + spacing * (grid + rng.uniform(-0.15, 0.15, grid.shape))
    radii = rng.choice(np.asarray(radii_table), n)
    return pos, radii


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def paper_species():
    return sf.SpeciesTable.paper()


def gas_in_cylinder(n, cylinder_radius, radii_table, rng, spacing_factor=1.3, z0=None):
    """Non-overlapping spheres on a jittered lattice inside a cylinder, above z = z0."""
    r_max = max(radii_table)
    spacing = spacing_factor * 2 * r_max
    jitter = 0.5 * (spacing - 2 * r_max)
    ticks = np.arange(-cylinder_radius + r_max + jitter, cylinder_radius - r_max - jitter + 1e-12, spacing)
    xy = np.array([(x, y) for x in ticks for y in ticks if np.hypot(x, y) < cylinder_radius - r_max - jitter])
    layers = int(np.ceil(n / len(xy)))
    z0 = r_max + jitter if z0 is None else z0
    grid = np.array([(x, y, z0 + k * spacing) for k in range(layers) for x, y in xy])[:n]
    pos = grid + rng.uniform(-jitter, jitter, grid.shape) * 0.999
    return pos, rng.choice(np.asarray(radii_table), n)


def file_tree(root: Path) -> dict:
    """Every path under ``root`` (but a run's lock file) with the SHA-256 of each file's bytes: two
    trees are equal when nothing was created, changed or removed."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(root.rglob("*")) if p.name != ".lock"}
