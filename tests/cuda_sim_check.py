"""Run under NUMBA_ENABLE_CUDASIM=1: the physics functions as CUDA device functions in a kernel,
compared with the same functions compiled for the CPU. Prints the largest relative difference."""

import numba
import numpy as np
from numba import cuda

from siloflow.geometry import silo
from siloflow.physics import contact, rotation

kinematics_gpu = cuda.jit(device=True)(contact.contact_kinematics)
force_gpu = cuda.jit(device=True)(contact.contact_force)
plate_gpu = cuda.jit(device=True)(silo.plate_contact)
cylinder_gpu = cuda.jit(device=True)(silo.cylinder_contact)
quaternion_gpu = cuda.jit(device=True)(rotation.advance_quaternion)


@cuda.jit
def evaluate(inputs, out):
    i = cuda.grid(1)
    if i >= inputs.shape[0]:
        return
    a = inputs[i]
    overlap, nx, ny, nz = plate_gpu(a[0], a[1], a[2], a[3], a[4])
    c_overlap, cx, cy, cz = cylinder_gpu(a[0], a[1], a[2], a[3], a[5])
    if overlap <= 0.0:
        overlap, nx, ny, nz = c_overlap, cx, cy, cz
    if overlap <= 0.0:
        overlap, nx, ny, nz = 1e-4, 0.0, 0.6, 0.8
    k = kinematics_gpu(nx, ny, nz, overlap, a[3], a[6], a[7], a[8], a[9], a[10], a[11], a[12],
                       a[13], a[14], a[15], a[16], a[17], a[18])
    f = force_gpu(nx, ny, nz, overlap, k[3], k[4], k[5], a[19], a[20], a[21], a[22], a[23], a[24], a[25],
                  a[26], 1e-5, False)
    q = quaternion_gpu(1.0, 0.0, 0.0, 0.0, a[11], a[12], a[13], 1e-3)
    for d in range(9):
        out[i, d] = f[d]
    for d in range(6):
        out[i, 9 + d] = k[d]
    for d in range(4):
        out[i, 15 + d] = q[d]


def evaluate_cpu(inputs):
    jit = numba.njit
    plate, cylinder = jit(silo.plate_contact), jit(silo.cylinder_contact)
    kin, force, quat = jit(contact.contact_kinematics), jit(contact.contact_force), jit(rotation.advance_quaternion)
    out = np.zeros((len(inputs), 19))
    for i, a in enumerate(inputs):
        overlap, nx, ny, nz = plate(a[0], a[1], a[2], a[3], a[4])
        c = cylinder(a[0], a[1], a[2], a[3], a[5])
        if overlap <= 0.0:
            overlap, nx, ny, nz = c
        if overlap <= 0.0:
            overlap, nx, ny, nz = 1e-4, 0.0, 0.6, 0.8
        k = kin(nx, ny, nz, overlap, *a[[3, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18]])
        f = force(nx, ny, nz, overlap, k[3], k[4], k[5], *a[19:27], 1e-5, False)
        out[i] = [*f, *k, *quat(1.0, 0.0, 0.0, 0.0, a[11], a[12], a[13], 1e-3)]
    return out


def random_inputs(rng, n):
    a = np.zeros((n, 27))
    a[:, 0:2] = rng.uniform(-0.05, 0.05, (n, 2))   # x, y
    a[:, 2] = rng.uniform(-0.012, 0.012, n)          # z near the plate
    a[:, 3] = rng.uniform(0.005, 0.015, n)           # r_i
    a[:, 4] = rng.uniform(0.0, 0.04, n)              # orifice radius
    a[:, 5] = rng.uniform(0.05, 0.07, n)             # cylinder radius
    a[:, 6] = rng.uniform(0.005, 0.015, n)           # r_j
    a[:, 7:19] = rng.normal(0, 1, (n, 12)) * np.repeat([1.0, 50.0, 1.0, 50.0], 3)
    a[:, 19:22] = rng.normal(0, 1e-5, (n, 3))        # spring
    a[:, 22] = rng.uniform(1e4, 1e6, n)              # k_n
    a[:, 23] = rng.uniform(0, 50, n)                 # gamma_n
    a[:, 24] = a[:, 22] * 2 / 7
    a[:, 25] = 0.1 * a[:, 23]
    a[:, 26] = rng.uniform(0, 1, n)                  # mu
    return a


if __name__ == "__main__":
    inputs = random_inputs(np.random.default_rng(5), 256)
    out = np.zeros((len(inputs), 19))
    evaluate[4, 64](inputs, out)
    want = evaluate_cpu(inputs)
    scale = np.maximum(np.abs(want).max(axis=0), 1e-300)
    print(f"max_relative_difference {np.max(np.abs(out - want) / scale):.3e}")
