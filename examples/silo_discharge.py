"""A small polydisperse silo on the engine API: fill, settle, open the orifice, discharge.

    python examples/silo_discharge.py [--n 2000] [--duration 0.5]

About a minute on 2 cores (the first run also compiles the kernels, ~1 min, cached after).
The paper's full protocol (granular gas, settling criterion, size reduction) is the
experiment layer's job; this script only shows the engine.
"""

import argparse
import time

import numpy as np

import siloflow as sf


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=2000, help="number of particles")
    parser.add_argument("--duration", type=float, default=0.5, help="discharge time, s")
    args = parser.parse_args()

    species = sf.SpeciesTable.paper()            # 7 radii from r_b = 1/64 m to 9/16 r_b
    r_b = species.radius[0]
    material = sf.Material(youngs_modulus=120e6)  # soft contacts: Δt ≈ 1e-5 s
    silo = sf.Silo(cylinder_radius=10 * r_b, orifice_radius=3 * r_b)

    # particles on a loose lattice inside the cylinder, random species
    rng = np.random.default_rng(1)
    spacing = 2.2 * r_b
    ticks = np.arange(-9 * r_b, 9 * r_b + 1e-9, spacing)
    layer = np.array([(x, y) for x in ticks for y in ticks if np.hypot(x, y) < 8.9 * r_b])
    z = r_b * 1.1 + spacing * np.arange(int(np.ceil(args.n / len(layer))))
    positions = np.concatenate([np.c_[layer, np.full(len(layer), zk)] for zk in z])[: args.n]
    radii = rng.choice(species.radii, args.n)

    engine = sf.Engine(positions, radii=radii, species_table=species, material=material, walls=silo)
    print(f"N = {engine.n}, dt = {engine.dt:.3g} s, k_n(r_b, r_b) = {engine.table.k_n[0, 0]:.3g} N/m")

    start = time.perf_counter()
    while engine.time < 1.5:
        engine.run(0.05)
        e = engine.energy()
        ratio = (e["kinetic_translational"] + e["kinetic_rotational"]) / e["gravitational"]
        print(f"settling  t = {engine.time:5.2f} s  E_kin/E_pot = {ratio:.1e}")
        if ratio < 1e-4:
            break

    engine.open_orifice()
    t_open, mass = engine.time, engine.masses.sum()
    while engine.time < t_open + args.duration:
        engine.run(0.05)
        print(f"discharge t = {engine.time:5.2f} s  in silo {engine.n:5d}  "
              f"mass out {engine.removed_mass:.3f} kg")
    wall = time.perf_counter() - start
    print(f"{engine.removed_mass:.2f} kg of {mass:.2f} kg left in {args.duration} s (the first particles "
          f"need ~0.17 s to fall to the outlet); {engine.steps} steps in {wall:.0f} s")


if __name__ == "__main__":
    main()
