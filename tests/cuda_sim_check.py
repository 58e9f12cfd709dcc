"""Run under NUMBA_ENABLE_CUDASIM=1: the physics and wall functions, compiled as CUDA device
functions by the same helpers the backends use, in a kernel, compared with the same functions
compiled for the CPU. Prints the largest relative difference."""

import numba
import numpy as np
from numba import cuda

import siloflow as sf
from siloflow.geometry.silo import N_WALLS, compile_walls
from siloflow.physics import contact, rotation

WIDTH = 38


def build(jit):
    pair, wall = contact.compile_contact(jit)
    geometry = compile_walls(jit)
    quaternion = jit(rotation.advance_quaternion)

    def evaluate_one(a, walls, law, model, out):
        """Every wall's overlap for one sphere, the contact with the first wall touched, a pair
        contact and a quaternion step; written to ``out``."""
        x, y, z, r = a[0], a[1], a[2], a[3]
        touched = -1
        overlap, nx, ny, nz = 1e-4, 0.0, 0.6, 0.8
        for w in range(N_WALLS):
            g = geometry(w, x, y, z, r, walls)
            out[w] = g[0]
            if g[0] > 0.0 and touched < 0:
                touched = w
                overlap, nx, ny, nz = g[0], g[1], g[2], g[3]
        out[3] = touched
        out[4], out[5], out[6], out[7] = overlap, nx, ny, nz
        ax, ay, az, f = wall(model, law, overlap, nx, ny, nz, r, a[7], a[8], a[9], a[10], a[11], a[12],
                             a[19], a[20], a[21], 1e-5, False)
        for d in range(9):
            out[8 + d] = f[d]
        # a pair at distance r_i + r_j − 1e-4 along (0.6, 0, 0.8)
        d = a[3] + a[6] - 1e-4
        p0, p1, p2, p3, p4, p5, p6, pf = pair(model, law, 0.6 * d, 0.0, 0.8 * d, d * d, a[3], a[6], a[7], a[8],
                                              a[9], a[10], a[11], a[12], a[13], a[14], a[15], a[16], a[17], a[18],
                                              a[19], a[20], a[21], 1e-5, True)
        out[17], out[18], out[19], out[20], out[21], out[22], out[23] = p0, p1, p2, p3, p4, p5, p6
        out[24] = ax + ay + az
        for k in range(9):
            out[25 + k] = pf[k]
        q = quaternion(1.0, 0.0, 0.0, 0.0, a[11], a[12], a[13], 1e-3)
        for k in range(4):
            out[34 + k] = q[k]

    return jit(evaluate_one)


evaluate_gpu = build(cuda.jit(device=True))
evaluate_cpu_one = build(numba.njit)


@cuda.jit
def evaluate(inputs, walls, laws, models, out):
    i = cuda.grid(1)
    if i < inputs.shape[0]:
        evaluate_gpu(inputs[i], walls[i % walls.shape[0]], laws[i % 2], models[i % 2], out[i])


@numba.njit
def evaluate_cpu(inputs, walls, laws, models, out):
    for i in range(inputs.shape[0]):
        evaluate_cpu_one(inputs[i], walls[i % walls.shape[0]], laws[i % 2], models[i % 2], out[i])


def wall_vectors(r):
    """Flat and hopper silos, orifice open and closed."""
    return np.stack([sf.Silo(cylinder_radius=5 * r, orifice_radius=2 * r, orifice_open=o,
                             hopper_half_angle=angle).parameters() for angle in (0.0, 30.0) for o in (True, False)])


def random_inputs(rng, n, r):
    a = np.zeros((n, 22))
    a[:, 0:2] = rng.uniform(-5 * r, 5 * r, (n, 2))  # x, y
    a[:, 2] = rng.uniform(-r, 8 * r, n)              # z: near the plate and along the cone
    a[:, 3] = rng.uniform(0.5 * r, 1.5 * r, n)       # r_i
    a[:, 6] = rng.uniform(0.5 * r, 1.5 * r, n)       # r_j
    a[:, 7:19] = rng.normal(0, 1, (n, 12)) * np.repeat([1.0, 50.0, 1.0, 50.0], 3)
    a[:, 19:22] = rng.normal(0, 1e-5, (n, 3))       # spring
    return a


if __name__ == "__main__":
    r = 0.01
    inputs = random_inputs(np.random.default_rng(5), 512, r)
    walls = wall_vectors(r)
    species = sf.SpeciesTable((r,))
    laws = np.stack([sf.ContactTable.build(species, sf.Material(contact_model=m)).wall_law[0, 0]
                     for m in ("linear", "hertz_mindlin")])
    models = np.array([sf.Material(contact_model=m).model for m in ("linear", "hertz_mindlin")], np.int64)
    out = np.zeros((len(inputs), WIDTH))
    evaluate[8, 64](inputs, walls, laws, models, out)
    want = np.zeros_like(out)
    evaluate_cpu(inputs, walls, laws, models, want)
    touched = want[:, 3]
    assert all((touched == w).any() for w in range(N_WALLS)), "every wall must be touched by some input"
    scale = np.maximum(np.abs(want).max(axis=0), 1e-300)
    print(f"max_relative_difference {np.max(np.abs(out - want) / scale):.3e}")
