"""Brute-force coarse-graining in float64 NumPy, written for clarity, not speed.

Independent of siloflow.cg: the kernels' normalisation comes from a radial quadrature, line
integrals from a fine trapezoid along each branch, ring averages from many azimuths.
"""

import numpy as np
from scipy.integrate import quad


def kernel_function(name, width, cutoff):
    """φ(distance) normalised numerically over its support."""
    h = cutoff * width
    if name == "gaussian":
        shape = lambda d: np.where(d < h, np.exp(-0.5 * (d / width) ** 2), 0.0)
    else:
        shape = lambda d: np.where(d < h, (1 + 3 * d / h) * (1 - np.minimum(d / h, 1.0)) ** 3, 0.0)
    norm = quad(lambda d: 4 * np.pi * d * d * float(shape(np.array(d))), 0, h, epsabs=0, epsrel=1e-13)[0]
    return lambda d: shape(d) / norm


def line_integral(phi, points, start, vector, samples=4001):
    """ψ(points) = ∫₀¹ φ(|points − (start − s·vector)|) ds by Simpson's rule (odd ``samples``)."""
    s = np.linspace(0.0, 1.0, samples)
    weights = np.ones(samples)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    weights /= 3.0 * (samples - 1)
    along = start[None, :] - s[:, None] * vector[None, :]  # (S, 3)
    d = np.linalg.norm(points[:, None, :] - along[None, :, :], axis=-1)
    return phi(d) @ weights


def fields_at(points, frame, phi, samples=4001, support=np.inf):
    """Primary fields at the given points (P, 3) in the Cartesian basis; branches farther than
    ``support`` from every point are skipped (they add nothing)."""
    points = np.asarray(points, float)
    out = {"density": np.zeros(len(points)), "solid_fraction": np.zeros(len(points)),
           "momentum": np.zeros((len(points), 3)), "momentum_flux": np.zeros((len(points), 3, 3)),
           "contact_stress": np.zeros((len(points), 3, 3)), "wall_force_density": np.zeros((len(points), 3))}
    volume = 4 / 3 * np.pi * frame.radius**3
    for i in range(len(frame.mass)):
        w = phi(np.linalg.norm(points - frame.position[i], axis=1))
        v = frame.velocity[i]
        out["density"] += frame.mass[i] * w
        out["solid_fraction"] += volume[i] * w
        out["momentum"] += frame.mass[i] * w[:, None] * v
        out["momentum_flux"] += frame.mass[i] * w[:, None, None] * np.outer(v, v)
    branches = [(frame.position[i], frame.position[i] - frame.position[j], f)
                for (i, j), f in zip(frame.pair_index, frame.pair_force)]
    branches += [(frame.position[i], frame.position[i] - c, f)
                 for i, f, c in zip(frame.wall_index, frame.wall_force, frame.wall_point)]
    for start, vector, force in branches:
        if np.linalg.norm(points - start, axis=1).min() > support + np.linalg.norm(vector):
            continue
        psi = line_integral(phi, points, start, vector, samples)
        out["contact_stress"] -= psi[:, None, None] * np.outer(force, vector)
    for f, c in zip(frame.wall_force, frame.wall_point):
        out["wall_force_density"] += phi(np.linalg.norm(points - c, axis=1))[:, None] * f
    return out


def ring_average(r, z, frame, phi, support, n_theta=2048, samples=801):
    """Azimuthal average at (r, z) of the 3-D fields, vectors and tensors in (e_r, e_θ, e_z)."""
    theta = 2 * np.pi * np.arange(n_theta) / n_theta
    points = np.c_[r * np.cos(theta), r * np.sin(theta), np.full(n_theta, z)]
    values = fields_at(points, frame, phi, samples, support)
    basis = np.zeros((n_theta, 3, 3))  # rows: e_r, e_θ, e_z in Cartesian components
    basis[:, 0, :2] = np.c_[np.cos(theta), np.sin(theta)]
    basis[:, 1, :2] = np.c_[-np.sin(theta), np.cos(theta)]
    basis[:, 2, 2] = 1
    out = {}
    for name, v in values.items():
        if v.ndim == 1:
            out[name] = v.mean()
        elif v.ndim == 2:
            out[name] = np.einsum("tab,tb->ta", basis, v).mean(0)
        else:
            out[name] = np.einsum("tac,tcd,tbd->tab", basis, v, basis).mean(0)
    return out


def ring_average_kinetic(r, z, frame, phi, n_theta=2048, empty=1e-6, chunk=1024):
    """Azimuthal average at (r, z) of the snapshot's own kinetic stress σ^k = −Σ m v'⊗v' φ and of
    each species' s^j, with v' = v − V(x) against the velocity V = P/ρ at each 3-D point x of the
    ring (0 where the solid fraction is below ``empty``), in (e_r, e_θ, e_z): the mean over
    ``n_theta`` equally spaced points."""
    volume = 4 / 3 * np.pi * frame.radius**3
    n_species = len(frame.species_radius)
    total, partial = np.zeros((3, 3)), np.zeros((n_species, 3, 3))
    for first in range(0, n_theta, chunk):
        theta = 2 * np.pi * np.arange(first, min(first + chunk, n_theta)) / n_theta
        points = np.c_[r * np.cos(theta), r * np.sin(theta), np.full(theta.size, z)]
        weight = np.stack([phi(np.linalg.norm(points - x, axis=1)) for x in frame.position])  # (N, T)
        rho = frame.mass @ weight
        momentum = np.einsum("n,nt,na->ta", frame.mass, weight, frame.velocity)
        filled = volume @ weight > empty
        velocity = np.where(filled[:, None], momentum / np.where(filled, rho, 1.0)[:, None], 0.0)
        basis = np.zeros((theta.size, 3, 3))  # rows: e_r, e_θ, e_z in Cartesian components
        basis[:, 0, :2] = np.c_[np.cos(theta), np.sin(theta)]
        basis[:, 1, :2] = np.c_[-np.sin(theta), np.cos(theta)]
        basis[:, 2, 2] = 1
        fluctuation = np.einsum("tab,ntb->nta", basis, frame.velocity[:, None, :] - velocity[None])  # (N, T, 3)
        per_particle = -(frame.mass[:, None] * weight)[..., None, None] * (
            fluctuation[..., :, None] * fluctuation[..., None, :])  # (N, T, 3, 3)
        for j in range(n_species):
            partial[j] += per_particle[frame.species == j].sum((0, 1))
        total += per_particle.sum((0, 1))
    return {"kinetic_stress": total / n_theta, "partial_kinetic_stress": partial / n_theta}
