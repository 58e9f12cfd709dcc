"""The measurements of the tables (docs/experiment.md, "Measurements"), one class per group of columns.

A new column of flow.csv is one :class:`~siloflow.experiments.operations.Measurement` added to
:func:`measurements`; the driver writes it, the checkpoint keeps its state, the summary takes
what its :meth:`summarize` gives.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis.flow import block_average, fit_slope
from ..analysis.surface import dense_surface, free_surface, ring_edges, slab_solid_fraction
from .operations import Measurement, On

SETTLING = ("settle_monodisperse", "settle_polydisperse")


def surface_layer(config) -> float:
    """The rings' width and the layers' height of :func:`dense_surface` (m): one largest diameter."""
    return 2 * config.gas_radius


def packing(config, pos, radii) -> tuple[float, float, float]:
    """The free surface's mean and highest heights h_s, h_max (m) and the solid fraction φ_bulk
    of a slab under it (docs/experiment.md)."""
    m, layer, radius = config.measurements, surface_layer(config), config.silo.cylinder_radius
    h_s, h_max = free_surface(pos, radii, radius, layer)
    # under the dense surface everywhere: a slab under the mean height would cut the crater
    edges = ring_edges(radius, layer)
    z_high = float(dense_surface(pos, radii, edges, layer).min()) - m.bulk_slab_offset
    z_low = max(0.0, z_high - m.bulk_slab_thickness)
    phi = slab_solid_fraction(pos, radii, radius, z_low, z_high) if z_high > z_low else 0.0
    return h_s, h_max, phi


class Energies(Measurement):
    """E_kin, E_rot, E_pot (J): translational and rotational kinetic energy and Σ m g z; for the
    settling table (``table="settling.csv"``) also ratio = (E_kin + E_rot)/E_pot (∞ for E_pot ≤ 0)."""

    def __init__(self, table: str = "flow.csv"):
        self.table = table
        self.ratio = table == "settling.csv"
        self.trigger = On("measure", phases=SETTLING if self.ratio else ("discharge",))

    def columns(self, run):
        return ("E_kin", "E_rot", "E_pot", "ratio") if self.ratio else ("E_kin", "E_rot", "E_pot")

    def measure(self, run, row):
        energy = run.engine.energy()
        kinetic, rotational, potential = (energy["kinetic_translational"], energy["kinetic_rotational"],
                                          energy["gravitational"])
        out = dict(E_kin=kinetic, E_rot=rotational, E_pot=potential)
        if self.ratio:
            out["ratio"] = (kinetic + rotational) / potential if potential > 0 else math.inf
        return out


class FlowRate(Measurement):
    """The outlet flow. mass_out (kg): removed + put back on top + below z = 0; W_f (kg/s) its
    increase over the row / interval; mass_in_silo (kg) and n_in_silo above z = 0; n_particles all
    particles; no_outflow (s) the time since mass_out last grew."""

    name = "flow_rate"

    def __init__(self):
        self.mass_out, self.last_outflow = 0.0, 0.0

    def columns(self, run):
        return ("W_f", "n_in_silo", "n_particles", "mass_in_silo", "mass_out", "no_outflow")

    def state(self):
        return {"mass_out": self.mass_out, "last_outflow": self.last_outflow}

    def restore(self, data):
        if data:
            self.mass_out, self.last_outflow = data["mass_out"], data["last_outflow"]

    def measure(self, run, row):
        e = run.engine
        masses = e.masses
        above = e.positions[:, 2] >= 0
        mass_in = float(masses[above].sum())
        mass_out = e.removed_mass + run.state.reinserted_mass + float(masses[~above].sum())
        previous, self.mass_out = self.mass_out, mass_out
        if mass_out > previous:
            self.last_outflow = row["t"]
        return dict(W_f=(mass_out - previous) / run.row_time, n_in_silo=int(above.sum()), n_particles=e.n,
                    mass_in_silo=mass_in, mass_out=mass_out, no_outflow=row["t"] - self.last_outflow,
                    last_outflow=self.last_outflow)  # not a column: the clog's record


class FreeSurface(Measurement):
    """h_s, h_max (m) and φ_bulk (:func:`packing`); v_s (m/s) = −(slope of h_s fitted over the
    last ``measurements.surface_window`` rows); W_r = v_s π R_c² ρ_p φ_bulk (kg/s)."""

    name = "free_surface"

    def __init__(self):
        self.surface: list = []

    def columns(self, run):
        return ("W_r", "v_s", "h_s", "h_max", "phi_bulk")

    def state(self):
        return {"surface": self.surface}

    def restore(self, data):
        if data:
            self.surface = data["surface"]

    def measure(self, run, row):
        e, c = run.engine, run.config
        h_s, h_max, phi = packing(c, e.positions, e.radii)
        surface = self.surface = (self.surface + [[row["t"], h_s]])[-c.measurements.surface_window:]
        v_s = -fit_slope(*np.array(surface).T) if len(surface) >= 2 else 0.0
        return dict(W_r=v_s * math.pi * c.silo.cylinder_radius**2 * run.species.density * phi, v_s=v_s, h_s=h_s,
                    h_max=h_max, phi_bulk=phi)


class FlowBySpecies(Measurement):
    """W_f_k (kg/s), the outlet flow of species k (k = 0 … species − 1, the species table's
    order): the increase over the row of the mass of species k that passed the outlet (removed
    or put back on top) or is below z = 0, / interval. Σ_k W_f_k = W_f up to rounding. The
    summary gives each one's block average over the steady window (``flow.W_f_by_species``)."""

    name = "flow_by_species"

    def attach(self, run):
        self.count = run.species.count
        self.passed = np.zeros(self.count)  # mass of each species through the outlet (kg)
        self.previous = np.zeros(self.count)

    def columns(self, run):
        return tuple(f"W_f_{k}" for k in range(run.species.count))

    def state(self):
        return {"passed": self.passed.tolist(), "previous": self.previous.tolist()}

    def restore(self, data):
        if data:
            self.passed, self.previous = np.array(data["passed"]), np.array(data["previous"])

    def outlet(self, run, engine, leaving):
        self.passed += np.bincount(engine.species[leaving], weights=engine.masses[leaving], minlength=self.count)

    def measure(self, run, row):
        e = run.engine
        below = e.positions[:, 2] < 0
        out = self.passed + np.bincount(e.species[below], weights=e.masses[below], minlength=self.count)
        rates, self.previous = (out - self.previous) / run.row_time, out
        return {f"W_f_{k}": float(w) for k, w in enumerate(rates)}

    def summarize(self, run, table, rows):
        if rows is None:
            return {}
        i0, i1 = rows
        blocks = run.config.measurements.steady_blocks
        out = []
        for k, radius in enumerate(run.species.radii):
            mean, err = block_average(table[f"W_f_{k}"][i0:i1], blocks)
            out.append({"species": k, "radius": float(radius), "mean": mean, "uncertainty": err, "unit": "kg/s"})
        return {"W_f_by_species": out}


def measurements() -> list[Measurement]:
    """The measurements of a run, in the order they measure (a measurement may read the values
    of those before it): the settling table's, then flow.csv's."""
    return [Energies("settling.csv"), FlowRate(), FreeSurface(), Energies("flow.csv"), FlowBySpecies()]
