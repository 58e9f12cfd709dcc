"""Coarse-graining (docs/coarse-graining.md): kernels, exact identities, brute-force references, settled beds, CLI."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import ive

from siloflow.cg import (AxisymmetricGrid, CartesianGrid, Fields, Frame, Gaussian, Lucy, PaperGaussian, coarse_grain,
                         derive, make_kernel, parse_grid)
from siloflow.cli import parse_length
from siloflow.cg.accumulate import N_CHANNELS, N_PARTIAL_CHANNELS
from siloflow.cg.fields import accumulate_frame
from siloflow.cg.kernels import (SERIES_CELLS, SERIES_TERMS, _g_values, quadrature_table, ring_moments, scaled_bessel_i012,
                                 segment_integral, series_table)

from reference import cg as ref

R_B = 0.006
RADII = np.linspace(R_B, 9 / 16 * R_B, 7)
CYLINDER = 0.045


def random_frame(rng, n=90, height=0.05, velocity_scale=0.3):
    """Random polydisperse spheres in a cylinder; every overlapping pair is a contact with a random
    force, and spheres near the cylinder or the bottom plate (z = 0) touch it at the wall point."""
    species = rng.integers(0, RADII.size, n)
    radius = RADII[species]
    rho = np.sqrt(rng.uniform(0, 1, n)) * (CYLINDER - radius)
    angle = rng.uniform(0, 2 * np.pi, n)
    position = np.c_[rho * np.cos(angle), rho * np.sin(angle), rng.uniform(radius, height)]
    d = np.linalg.norm(position[:, None] - position[None], axis=-1)
    i, j = np.nonzero(np.triu(d < radius[:, None] + radius[None, :], 1))
    walls = np.nonzero(rho > CYLINDER - 1.5 * radius)[0]
    plate = np.nonzero(position[:, 2] < 1.5 * radius)[0]
    cylinder_point = np.c_[CYLINDER * np.cos(angle[walls]), CYLINDER * np.sin(angle[walls]), position[walls, 2]]
    plate_point = np.c_[position[plate, :2], np.zeros(plate.size)]
    return Frame(time=0.0, position=position, velocity=rng.normal(0, velocity_scale, (n, 3)),
                 mass=7520 * 4 / 3 * np.pi * radius**3, radius=radius, species=species, species_radius=RADII,
                 pair_index=np.c_[i, j], pair_force=rng.normal(0, 1.0, (i.size, 3)),
                 wall_index=np.r_[walls, plate], wall_force=rng.normal(0, 1.0, (walls.size + plate.size, 3)),
                 wall_point=np.r_[cylinder_point, plate_point])


def covering_grid(kernel, spacing, height=0.05):
    """A Cartesian grid covering every support of a random_frame (cell centres)."""
    reach = CYLINDER + kernel.support + 0.5 * spacing
    axis = np.arange(-reach, reach + 1e-12, spacing)
    return CartesianGrid(x=axis, y=axis, z=np.arange(-kernel.support - spacing, height + kernel.support + spacing, spacing))


def _relative(a, b):
    scale = max(np.abs(b).max(), 1e-300)
    return np.abs(np.asarray(a) - np.asarray(b)).max() / scale


# --- kernels ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,cutoff", [("gaussian", 3.0), ("gaussian", 4.0), ("gaussian", 6.0), ("lucy", None)])
def test_kernel_normalised_over_its_truncated_support(name, cutoff):
    kernel = make_kernel(name, 0.004, cutoff)
    phi = ref.kernel_function(name, kernel.width, kernel.cutoff)
    assert kernel.amplitude == pytest.approx(float(phi(np.array(0.0))), rel=1e-12)
    d = np.linspace(0, 1.2 * kernel.support, 57)
    np.testing.assert_allclose(kernel(d), phi(d), rtol=1e-12, atol=0)
    if name == "lucy":  # the same per-axis standard deviation w as the Gaussian
        variance = quad(lambda r: 4 * np.pi * r**4 * float(phi(np.array(r))), 0, kernel.support)[0] / 3
        assert math.sqrt(variance) == pytest.approx(kernel.width, rel=1e-10)


def test_paper_kernel_is_a_gaussian_of_sigma_sqrt2_w_cut_at_4w():
    """The paper's φ(R) = A exp(−(R/2w)²) for R < 4w, normalised by a radial quadrature of that very
    expression, is the Gaussian of standard deviation √2 w cut at 2√2 of them."""
    w = 0.003
    kernel = PaperGaussian(w)
    assert kernel.sigma == pytest.approx(math.sqrt(2) * w, rel=1e-15) and kernel.support == pytest.approx(4 * w)
    assert kernel.convention == "paper" and Gaussian(w).convention == Lucy(w).convention == "standard-deviation"
    norm = quad(lambda r: 4 * np.pi * r * r * math.exp(-(r / (2 * w)) ** 2), 0, 4 * w, epsabs=0, epsrel=1e-13)[0]
    d = np.linspace(0, 1.1 * kernel.support, 44)
    np.testing.assert_allclose(kernel(d), np.where(d < 4 * w, np.exp(-(d / (2 * w)) ** 2) / norm, 0.0), rtol=1e-12)
    np.testing.assert_allclose(kernel(d), Gaussian(math.sqrt(2) * w, 2 * math.sqrt(2))(d), rtol=1e-12)
    assert make_kernel("paper-gaussian", w) == kernel != Gaussian(w)
    with pytest.raises(ValueError, match="cutoff 3.*paper-gaussian"):
        make_kernel("paper-gaussian", w, 3.0)


def test_bad_kernels_are_refused():
    with pytest.raises(ValueError, match="'cosine'"):
        make_kernel("cosine", 1.0)
    with pytest.raises(ValueError, match="-1"):
        Gaussian(-1.0)
    with pytest.raises(ValueError, match="0.5"):
        Gaussian(1.0, 0.5)
    with pytest.raises(ValueError, match="cutoff 3"):
        make_kernel("lucy", 1.0, 3.0)
    assert make_kernel("lucy", 1.0) == Lucy(1.0) and make_kernel("gaussian", 1.0, 5) == Gaussian(1.0, 5.0) != Lucy(1.0)


@pytest.mark.parametrize("name", ["gaussian", "lucy"])
def test_line_integral_against_a_fine_trapezoid(rng, name):
    """ψ along random branches (pair- and wall-sized) at random points near them. The reference's
    trapezoid (4001 samples) errs by ≲ (jump at the cutoff) × Δs ≈ 1e-8 of the peak."""
    kernel = make_kernel(name, 0.003)
    phi = ref.kernel_function(name, kernel.width, kernel.cutoff)
    nodes, weights = quadrature_table()
    for _ in range(20):
        start = rng.normal(0, 0.002, 3)
        vector = rng.normal(0, 1, 3) * rng.uniform(0.3, 2.0) * R_B / math.sqrt(3)
        points = start - rng.uniform(-0.3, 1.3) * vector + rng.normal(0, kernel.support / 2, (25, 3))
        expected = ref.line_integral(phi, points, start, vector)
        got = [segment_integral(*kernel.params(), *(p - start), *vector, nodes, weights) for p in points]
        assert np.abs(np.array(got) - expected).max() < (1e-7 if name == "gaussian" else 1e-6) * kernel.amplitude


def test_series_table_gives_the_ring_integrals_g_m():
    """g_m(F) = e^F ∫₀¹ u^(2m) e^(−Fu²) du from the tabulated Taylor polynomials, across every cell."""
    table = series_table(4.0)
    f = np.linspace(0.0, 8.0, 97)
    cell = np.minimum((f * SERIES_CELLS).astype(int), table.shape[0] - 1)
    delta = f - (cell + 0.5) / SERIES_CELLS
    got = np.einsum("fmk,fk->fm", table[cell], delta[:, None] ** np.arange(table.shape[2]))
    for m in (0, 1, 5, SERIES_TERMS - 1):
        expected = [math.exp(x) * quad(lambda u: u ** (2 * m) * math.exp(-x * u * u), 0, 1, epsabs=0, epsrel=1e-13)[0]
                    for x in f]
        np.testing.assert_allclose(got[:, m], expected, rtol=1e-13)
    np.testing.assert_allclose(_g_values(f, 3)[:, 0], got[:, 0], rtol=1e-13)


def test_scaled_bessel_series_matches_scipy():
    for k in [0.0, 1e-8, 0.3, 1.0, 4.0, 9.0, 25.0]:
        np.testing.assert_allclose(scaled_bessel_i012(k), [ive(0, k), ive(1, k), ive(2, k)], rtol=1e-13, atol=1e-300)


@pytest.mark.parametrize("name,cutoff", [("gaussian", 4.0), ("gaussian", 6.0), ("lucy", None)])
def test_ring_moments_against_adaptive_quadrature(rng, name, cutoff):
    """Cut rings (the series away from the axis, Gauss–Legendre near it) and whole rings (Bessel
    closed form) against scipy's quad."""
    kernel = make_kernel(name, 0.004, cutoff)
    kind, w, h, amplitude = kernel.params()
    phi = ref.kernel_function(name, w, kernel.cutoff)
    cases = [(0.0, 0.01, 0.003), (0.002, 0.001, 0.004), (0.02, 0.021, 0.001), (0.05, 0.05, 0.0)]
    cases += [tuple(x) for x in rng.uniform([0, 0, -h], [3 * h, 3 * h, h], (12, 3))]
    far = rng.uniform(2 * h, 40 * h, 12)  # cut rings away from the axis: the series
    cases += [(r, r + d, dz) for r, d, dz in zip(far, rng.uniform(-h, h, 12), rng.uniform(-h, h, 12))]
    for r, rho, dz in cases:
        got = ring_moments(kind, w, h, amplitude, r, rho, dz, *kernel.tables())
        for n in range(3):
            f = lambda t: float(phi(np.array(math.sqrt(max(r * r + rho * rho - 2 * r * rho * math.cos(t) + dz * dz, 0)))))
            edge = math.acos(np.clip((r * r + rho * rho + dz * dz - h * h) / (2 * r * rho), -1, 1)) if r * rho else math.pi
            expected = quad(lambda t: f(t) * math.cos(n * t), 0, edge, epsabs=1e-13 * amplitude, epsrel=1e-11,
                            limit=200)[0] / math.pi
            assert abs(got[n] - expected) < 1e-9 * amplitude, (r, rho, dz, n)


# --- exact identities on a 3-D grid -------------------------------------------------------------------

def test_integrals_give_mass_momentum_and_virial(rng):
    """∫ρ dV = Σm, ∫φ_s dV = ΣV, ∫P dV = Σ m v, ∫σ^c dV = −Σ f ⊗ branch. With c = 6 the kernel
    jumps by e^(−18) at its edge and the midpoint sum over a grid of spacing w/2 is exact to ~1e-8
    for a smooth Gaussian, so 1e-7 relative is a tight bound."""
    frame = random_frame(rng)
    kernel = Gaussian(0.004, 6.0)
    grid = covering_grid(kernel, 0.5 * kernel.width)
    ds = coarse_grain(frame, grid, kernel)
    dV = 0.5**3 * kernel.width**3
    assert float(ds.density.sum()) * dV == pytest.approx(frame.mass.sum(), rel=1e-7)
    assert float(ds.solid_fraction.sum()) * dV == pytest.approx(frame.volume.sum(), rel=1e-7)
    np.testing.assert_allclose(ds.momentum.sum(("x", "y", "z")) * dV, frame.mass @ frame.velocity,
                               rtol=0, atol=1e-7 * np.abs(frame.mass[:, None] * frame.velocity).sum())
    start, vector, force = frame.branches()
    virial = -np.einsum("ca,cb->ab", force, vector)
    got = ds.contact_stress.sum(("x", "y", "z")).values * dV
    assert _relative(got, virial) < 1e-7


def test_divergence_of_contact_stress_balances_contact_forces(rng):
    """∇·σ^c + t = Σ_i F_i φ(r − x_i) pointwise (Goldhirsch). Central differences of 4th order,
    step δ = w/40, c = 5: truncation error ~ (δ/w)⁴ ≈ 4e-7 of the scale. The kernel jumps by
    e^(−12.5) at its edge; points whose stencil crosses an edge are not used."""
    frame = random_frame(rng, n=60)
    kernel = Gaussian(0.004, 5.0)
    h, delta = kernel.support, kernel.width / 40
    start, vector, _ = frame.branches()
    force = frame.contact_force()
    candidates = rng.uniform([-CYLINDER, -CYLINDER, 0.0], [CYLINDER, CYLINDER, 0.05], (400, 3))

    def clear(p):
        d = np.linalg.norm(frame.position - p, axis=1)
        dw = np.linalg.norm(frame.wall_point - p, axis=1)
        s = np.clip(np.einsum("ca,ca->c", p - start, -vector) / np.einsum("ca,ca->c", vector, vector), 0, 1)
        dc = np.linalg.norm(p - (start - s[:, None] * vector), axis=1)
        return min(np.abs(np.r_[d, dw, dc] - h).min(), 1.0) > 3 * delta and (d < h).any()

    points = [p for p in candidates if clear(p)][:25]
    assert len(points) >= 15
    offsets = np.array([-2, -1, 1, 2]) * delta
    stencil = np.array([1, -8, 8, -1]) / (12 * delta)
    phi = ref.kernel_function("gaussian", kernel.width, kernel.cutoff)
    scale = np.abs(force).max() * kernel.amplitude
    for p in points:
        grid = CartesianGrid(x=p[0] + np.r_[offsets[:2], 0, offsets[2:]], y=p[1] + np.r_[offsets[:2], 0, offsets[2:]],
                             z=p[2] + np.r_[offsets[:2], 0, offsets[2:]])
        channels, _ = accumulate_frame(frame, grid, kernel, species_resolved=False)
        sigma = channels[..., 14:23].reshape(5, 5, 5, 3, 3)
        divergence = (stencil @ sigma[[0, 1, 3, 4], 2, 2, :, 0] + stencil @ sigma[2, [0, 1, 3, 4], 2, :, 1]
                      + stencil @ sigma[2, 2, [0, 1, 3, 4], :, 2])
        wall = channels[2, 2, 2, 23:26]
        expected = phi(np.linalg.norm(frame.position - p, axis=1)) @ force
        assert np.abs(divergence + wall - expected).max() < 2e-6 * scale


def test_species_fields_sum_to_the_totals(rng):
    frame = random_frame(rng)
    kernel = Gaussian(0.005)
    for grid in (AxisymmetricGrid(r=np.linspace(0, CYLINDER, 12), z=np.linspace(0, 0.05, 9)),
                 CartesianGrid(x=np.linspace(-0.04, 0.04, 7), y=np.linspace(-0.04, 0.04, 6), z=np.linspace(0, 0.05, 5))):
        ds = coarse_grain(frame, grid, kernel)
        tol = 1e-12
        assert _relative(ds.partial_density.sum("species"), ds.density) < tol
        assert _relative(ds.partial_solid_fraction.sum("species"), ds.solid_fraction) < tol
        assert _relative(ds.partial_kinetic_stress.sum("species"), ds.kinetic_stress) < tol
        smallest = int(np.argmin(RADII))
        assert _relative(ds.cumulative_kinetic_stress.isel(species=smallest), ds.kinetic_stress) < tol
        largest = int(np.argmax(RADII))
        assert _relative(ds.cumulative_kinetic_stress.isel(species=largest),
                         ds.partial_kinetic_stress.isel(species=largest)) < tol
        assert _relative(ds.kinetic_pressure, -np.trace(ds.kinetic_stress.values, axis1=-2, axis2=-1) / 3) < tol


@pytest.mark.parametrize("kinetic", ["instantaneous", "mean-field"])
def test_rigid_translation_has_no_kinetic_stress(rng, kinetic):
    """σ^k ≡ 0 when every particle moves with the same velocity: any on a Cartesian grid. On an
    (r, z) grid also any for the instantaneous stresses, formed at points around each ring; only
    along the axis for the mean-field ones (their ring average of a sideways translation is a
    velocity fluctuation about the ring's V = 0)."""
    frame = random_frame(rng)
    n = len(frame.mass)
    along = [0.3, -0.2, -1.1] if kinetic == "instantaneous" else [0, 0, -1.1]
    for grid, velocity in ((CartesianGrid(x=np.linspace(-0.04, 0.04, 9), y=np.linspace(-0.04, 0.04, 8),
                                          z=np.linspace(0, 0.05, 7)), [0.3, -0.2, -1.1]),
                           (AxisymmetricGrid(r=np.linspace(0, CYLINDER, 10), z=np.linspace(0, 0.05, 8)), along)):
        moving = Frame(**{**frame.__dict__, "velocity": np.tile(velocity, (n, 1))})
        ds = coarse_grain(moving, grid, Gaussian(0.005), kinetic=kinetic)
        scale = float(ds.momentum_flux.max())
        assert float(np.abs(ds.kinetic_stress).max()) < 1e-12 * scale
        assert float(np.abs(ds.partial_kinetic_stress).max()) < 1e-12 * scale
        filled = (ds.solid_fraction > 0.01).values
        axial = slice(None) if isinstance(grid, CartesianGrid) else 2  # rings average the sideways parts
        assert np.abs(ds.velocity.values[filled][..., axial] - np.array(velocity)[axial]).max() < 1e-12


@pytest.mark.parametrize("grid", [AxisymmetricGrid(r=np.linspace(0, CYLINDER, 7), z=np.linspace(0, 0.05, 6)),
                                  CartesianGrid(x=np.linspace(-0.04, 0.04, 7), y=np.linspace(-0.04, 0.04, 6),
                                                z=np.linspace(0, 0.05, 5))], ids=["rz", "xyz"])
def test_a_velocity_uniform_in_space_but_not_in_time(rng, grid):
    """Every particle of a frame moves alike, and the common velocity changes from frame to frame:
    the paper's kinetic stress (against each frame's own field) vanishes; the mean-field one (against
    the mean field) is the velocity's variance, −ρ (⟨v v⟩ − ⟨v⟩⟨v⟩) (its z-z part on an (r, z) grid,
    where the ring average mixes the horizontal parts)."""
    frame = random_frame(rng)
    n = len(frame.mass)
    velocities = np.array([[0.2, -0.1, -1.0], [-0.3, 0.25, -0.4], [0.1, 0.3, -1.6], [0.0, -0.2, -0.7]])
    paper, mean = Fields(grid, Gaussian(0.005)), Fields(grid, Gaussian(0.005), kinetic="mean-field")
    for k, v in enumerate(velocities):
        moving = Frame(**{**frame.__dict__, "time": float(k), "velocity": np.tile(v, (n, 1))})
        paper.compute(moving, reset=False)
        mean.compute(moving, reset=False)
    scale = float(np.abs(paper.momentum_flux).max())
    assert np.abs(paper.kinetic_stress).max() < 1e-12 * scale
    assert np.abs(paper.partial_kinetic_stress).max() < 1e-12 * scale
    covariance = np.cov(velocities.T, ddof=0)
    expected = -paper.density[..., None, None] * covariance
    parts = (slice(None), slice(None)) if isinstance(grid, CartesianGrid) else (2, 2)
    got = mean.kinetic_stress[(...,) + parts]
    assert np.abs(got - expected[(...,) + parts]).max() < 1e-10 * np.abs(expected).max()
    assert np.abs(expected).max() > 0.01 * scale


def test_instantaneous_kinetic_stress_on_rings_against_a_brute_force_average(rng):
    """The (r, z) grid's instantaneous σ^k and s^j against a brute-force 3-D evaluation at 32,768
    azimuths of each ring (v' against the velocity field at each 3-D point), the paper's kernel:
    within 3e-3 of the largest component at the ring (the error of the ring's quadrature), exact on
    the axis; Σ_j s^j = σ^k to rounding."""
    frame = random_frame(rng, n=120)
    kernel = PaperGaussian(0.003)
    grid = AxisymmetricGrid(r=np.array([0.0, 0.0025, 0.009, 0.02, 0.035]), z=np.array([0.012, 0.03]))
    channels, species = accumulate_frame(frame, grid, kernel)
    phi = ref.kernel_function("gaussian", kernel.sigma, kernel.kappa)
    for ir, r in enumerate(grid.r):
        for iz, z in enumerate(grid.z):
            expected = ref.ring_average_kinetic(r, z, frame, phi, n_theta=32768)
            total = channels[ir, iz, 26:35].reshape(3, 3)
            partial = species[ir, iz, :, 14:23].reshape(-1, 3, 3)
            scale = np.abs(expected["kinetic_stress"]).max()
            tolerance = 1e-12 if r == 0 else 3e-3
            assert np.abs(total - expected["kinetic_stress"]).max() < tolerance * scale, (r, z)
            assert np.abs(partial - expected["partial_kinetic_stress"]).max() < tolerance * scale, (r, z)
            assert np.abs(partial.sum(0) - total).max() < 1e-13 * scale


# --- against brute force -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["gaussian", "lucy"])
def test_cartesian_fields_equal_brute_force(rng, name):
    frame = random_frame(rng, n=50)
    kernel = make_kernel(name, 0.004)
    grid = CartesianGrid(x=np.linspace(-0.04, 0.04, 5), y=np.linspace(-0.03, 0.035, 4), z=np.linspace(0.0, 0.05, 6))
    channels, _ = accumulate_frame(frame, grid, kernel, species_resolved=False)
    points = np.stack(np.meshgrid(grid.x, grid.y, grid.z, indexing="ij"), -1).reshape(-1, 3)
    # Simpson's rule errs by ≲ (the Gaussian's jump at its cutoff, 3e-4 A) × Δs across the jump
    expected = ref.fields_at(points, frame, ref.kernel_function(name, kernel.width, kernel.cutoff), samples=20001,
                             support=kernel.support)
    got = channels.reshape(-1, N_CHANNELS)
    tol = 1e-7 if name == "gaussian" else 2e-6  # the reference's quadrature; Lucy's Gauss–Legendre
    assert _relative(got[:, 0], expected["density"]) < 1e-12
    assert _relative(got[:, 2:5], expected["momentum"]) < 1e-12
    assert _relative(got[:, 5:14], expected["momentum_flux"].reshape(-1, 9)) < 1e-12
    assert _relative(got[:, 14:23], expected["contact_stress"].reshape(-1, 9)) < tol
    assert _relative(got[:, 23:26], expected["wall_force_density"]) < 1e-12


@pytest.mark.parametrize("name,cutoff", [("gaussian", 6.0), ("lucy", None)])
def test_axisymmetric_fields_equal_ring_averages(rng, name, cutoff):
    """On the axis, in the bulk and next to the cylinder wall the (r, z) fields equal the 3-D
    fields averaged over 1024 azimuths, components in the local cylindrical basis. The trapezoid
    in θ is spectrally accurate for a smooth periodic integrand but only first order across the
    Gaussian's jump at its cutoff (measured: 3e-6 of the field at c = 4 with 2048 azimuths, 1e-7
    with 32768), so the reference uses c = 6 (jump e^(−18)) and Lucy's kernel (no jump); the
    moments of cut rings at c = 4 are checked against adaptive quadrature above."""
    frame = random_frame(rng, n=70)
    kernel = make_kernel(name, 0.005, cutoff)
    grid = AxisymmetricGrid(r=np.array([0.0, 0.02, CYLINDER - 0.002]), z=np.array([0.012, 0.03]))
    channels, _ = accumulate_frame(frame, grid, kernel, species_resolved=False)
    phi = ref.kernel_function(name, kernel.width, kernel.cutoff)
    names = {"density": slice(0, 1), "momentum": slice(2, 5), "momentum_flux": slice(5, 14),
             "contact_stress": slice(14, 23), "wall_force_density": slice(23, 26)}
    expected = {(ir, iz): ref.ring_average(r, z, frame, phi, kernel.support, n_theta=1024)
                for ir, r in enumerate(grid.r) for iz, z in enumerate(grid.z)}
    for field, channel in names.items():
        scale = max(np.abs(e[field]).max() for e in expected.values())  # the field's size over these points
        for (ir, iz), e in expected.items():
            got = channels[ir, iz, channel]
            assert np.abs(got - np.ravel(e[field])).max() < 2e-6 * scale, (field, grid.r[ir], grid.z[iz])


# --- averaging ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("kinetic", ["instantaneous", "mean-field"])
def test_time_average_of_the_fields(kinetic):
    """Linear fields: the mean of the frames' own. Kinetic stresses: the mean of each frame's own
    (instantaneous), or formed from the averaged ρ, P, K (mean-field). Block values and standard
    errors from consecutive blocks."""
    frames = [random_frame(np.random.default_rng(seed)) for seed in (1, 2, 3, 4)]
    grid = AxisymmetricGrid(r=np.linspace(0, CYLINDER, 8), z=np.linspace(0, 0.05, 7))
    kernel = Gaussian(0.006)
    fields = Fields(grid, kernel, kinetic=kinetic)
    for f in frames:
        assert fields.compute(f, reset=False) is fields
    ds = fields.dataset(blocks=2)
    single = [coarse_grain(f, grid, kernel, kinetic=kinetic) for f in frames]
    np.testing.assert_allclose(ds.density.values, np.mean([x.density.values for x in single], 0), rtol=1e-12)
    own = np.mean([x.kinetic_stress.values for x in single], 0)
    primaries = [accumulate_frame(f, grid, kernel, kinetic=kinetic) for f in frames]
    mean = derive(sum(p[0] for p in primaries) / 4, sum(p[1] for p in primaries) / 4, RADII, kinetic)
    np.testing.assert_allclose(ds.kinetic_stress.values, mean["kinetic_stress"], rtol=1e-12, atol=1e-12)
    scale = np.abs(own).max()
    if kinetic == "instantaneous":
        assert np.abs(ds.kinetic_stress.values - own).max() < 1e-12 * scale
    else:  # it also holds the frames' velocity differences: not the mean of their own
        assert np.abs(ds.kinetic_stress.values - own).max() > 1e-3 * scale
    blocks = [derive((primaries[0][0] + primaries[1][0]) / 2, (primaries[0][1] + primaries[1][1]) / 2, RADII, kinetic),
              derive((primaries[2][0] + primaries[3][0]) / 2, (primaries[2][1] + primaries[3][1]) / 2, RADII, kinetic)]
    spread = np.abs(blocks[0]["density"] - blocks[1]["density"]) / 2  # std (ddof 1) of two / √2
    np.testing.assert_allclose(ds.density_uncertainty.values, spread, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ds.kinetic_pressure_block.values, [b["kinetic_pressure"] for b in blocks], rtol=1e-12,
                               atol=1e-12 * np.abs(blocks[0]["kinetic_pressure"]).max())
    np.testing.assert_allclose(ds.velocity_z_block.values, [b["velocity"][..., 2] for b in blocks], rtol=1e-12, atol=1e-14)
    assert ds.kinetic_pressure_block.dims == ("block", "r", "z") and ds.partial_kinetic_pressure_block.dims[:2] == (
        "block", "species")
    assert ds.partial_momentum_block.dims == ("block", "species", "r", "z", "i") and "kinetic_stress_block" not in ds
    np.testing.assert_allclose(ds.partial_momentum_block.mean("block"), ds.partial_momentum, rtol=1e-12,
                               atol=1e-12 * float(np.abs(ds.partial_momentum).max()))
    assert ds.attrs["snapshots"] == 4 and ds.attrs["blocks"] == 2 and ds.attrs["kinetic_stress"] == kinetic
    huge = CartesianGrid(x=np.arange(400.0), y=np.arange(400.0), z=np.arange(400.0))
    with pytest.raises(ValueError, match="xyz:400x400x400 .* GiB"):
        Fields(huge, kernel)


def test_fields_accumulate_reset_and_refuse_to_be_read_before_a_compute(rng):
    """compute() returns the object; reset=False adds frames, reset=True starts again; the results
    are read-only and refused before any compute; the block count is chosen when they are read."""
    frames = [random_frame(np.random.default_rng(seed)) for seed in (5, 6, 7, 8, 9, 10)]
    grid = AxisymmetricGrid(r=np.linspace(0, CYLINDER, 6), z=np.linspace(0, 0.05, 5))
    fields = Fields(grid, Gaussian(0.006))
    for name in ("density", "kinetic_pressure", "partial_kinetic_stress", "species_radius"):
        with pytest.raises(RuntimeError, match=f"{name} cannot be read before compute"):
            getattr(fields, name)
    with pytest.raises(RuntimeError, match="before compute"):
        fields.dataset()
    single = [accumulate_frame(f, grid, fields.kernel) for f in frames]
    fields.compute(frames[0])
    np.testing.assert_allclose(fields.density, single[0][0][..., 0], rtol=1e-13)
    for f in frames[1:]:
        fields.compute(f, reset=False)
    assert fields.frames == 6 and fields.times == tuple(f.time for f in frames)
    np.testing.assert_allclose(fields.density, sum(c[..., 0] for c, _ in single) / 6, rtol=1e-13)
    with pytest.raises(ValueError, match="read-only"):
        fields.density[0, 0] = 1.0
    np.testing.assert_allclose(fields.species_mass, frames[0].species_mass, rtol=1e-12)
    # the block count is chosen here, not when the object was made: 2 blocks of 3, then 3 of 2
    for blocks in (2, 3):
        ds = fields.dataset(blocks=blocks)
        size = 6 // blocks
        means = [sum(single[k][0][..., 0] for k in range(b * size, (b + 1) * size)) / size for b in range(blocks)]
        expected = np.std(means, axis=0, ddof=1) / math.sqrt(blocks)
        np.testing.assert_allclose(ds.density_uncertainty.values, expected, rtol=1e-9, atol=1e-12)
        assert ds.attrs["blocks"] == blocks and ds.attrs["block_frames"] == [size] * blocks
    assert fields.dataset(blocks=50).attrs["blocks"] == 6  # at most one block per frame
    fields.compute(frames[3])  # reset=True: only this frame
    assert fields.frames == 1
    np.testing.assert_allclose(fields.density, single[3][0][..., 0], rtol=1e-13)
    assert "density_uncertainty" not in fields.dataset()
    other = Frame(**{**frames[0].__dict__, "species_radius": RADII[::-1].copy()})
    with pytest.raises(ValueError, match="species radii"):
        fields.compute(other, reset=False)
    with pytest.raises(ValueError, match="blocks"):
        fields.dataset(blocks=0)


def test_fields_sum_neighbouring_frames_past_the_memory_limit(rng):
    """Past ``memory_limit`` the frames held are summed in pairs: the mean is unchanged and the
    blocks are made of the pairs."""
    frames = [random_frame(np.random.default_rng(seed)) for seed in range(11, 16)]
    grid = AxisymmetricGrid(r=np.linspace(0, CYLINDER, 5), z=np.linspace(0, 0.05, 4))
    kernel = Gaussian(0.006)
    unlimited, limited = Fields(grid, kernel), Fields(grid, kernel, memory_limit=3 * 8 * 20 * (N_CHANNELS + 7 * N_PARTIAL_CHANNELS))
    for f in frames:
        unlimited.compute(f, reset=False)
        limited.compute(f, reset=False)
    np.testing.assert_allclose(limited.kinetic_stress, unlimited.kinetic_stress, rtol=1e-12, atol=1e-12)
    assert limited.dataset(blocks=5).attrs["block_frames"] == [2, 2, 1]  # merged when a fourth frame came
    assert unlimited.dataset(blocks=5).attrs["block_frames"] == [1] * 5


def test_frames_carry_their_species_masses(rng):
    frame = random_frame(rng)
    masses = 7520 * 4 / 3 * np.pi * RADII**3
    np.testing.assert_allclose(frame.species_mass[np.unique(frame.species)], masses[np.unique(frame.species)], rtol=1e-12)
    by_species = Frame(**{**frame.__dict__, "mass": None, "species_mass": masses})
    np.testing.assert_allclose(by_species.mass, frame.mass, rtol=1e-12)
    with pytest.raises(ValueError, match="species_mass"):
        Frame(**{**frame.__dict__, "mass": None, "species_mass": None})
    with pytest.raises(ValueError, match="7 species"):
        Frame(**{**frame.__dict__, "species": frame.species + 7})


def test_length_and_grid_parsing():
    assert parse_length("0.5rb", 0.01) == pytest.approx(0.005)
    assert parse_length("2rb", 0.01) == pytest.approx(0.02)
    assert parse_length("0.004", 0.01) == 0.004
    assert parse_length("4e-3m", 0.01) == 0.004
    for bad in ("-1rb", "0", "wide", "2 parsecs"):
        with pytest.raises(ValueError, match="width"):
            parse_length(bad, 0.01)
    grid = parse_grid("rz:16x40", 0.1, (0.0, 0.4), 0.01)
    assert grid.shape == (16, 40) and grid.r[0] == 0 and grid.r[-1] == pytest.approx(0.1)
    assert parse_grid("xz:10x20", 0.1, (0.0, 0.4), 0.01).shape == (10, 1, 20)
    assert parse_grid("rz", 0.1, (0.0, 0.4), 0.01).shape == (10, 40)
    for bad in ("polar", "rz:16", "xyz:1x2"):
        with pytest.raises(ValueError, match="grid"):
            parse_grid(bad, 0.1, (0.0, 0.4), 0.01)
