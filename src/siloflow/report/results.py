"""A finished (or partly finished) sweep read back from its directory, and the report's tables.

The sweep's ``sweep.json`` names its apertures, widths and files; everything else comes from the
run directories (``flow.csv``, ``summary.json``, ``resolved.json``) and the fields' NetCDF files.
Missing pieces (a failed run) are left out and listed in ``missing``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from ..io.rundir import RunDirectory
from ..analysis.paper import (axis_profile, beverloo_fit, orifice_profile, profile_residual, sqrt_fit,
                              transition_height)


SURFACE_LAYER = 8.0  # r_b: the layer under the top of the dense bed left out of the axis profiles


@dataclass
class SweepResults:
    """What the figures and tables are made from (SI units; apertures and widths in r_b)."""
    directory: Path
    manifest: dict
    big_radius: float
    species_radius: np.ndarray
    density: float
    gravity: float
    cylinder_radius: float
    t_d: float
    apertures: list[float]
    reference_apertures: list[float]
    widths: list[float]
    flow: dict = field(default_factory=dict)      # (aperture, mode) -> flow.csv columns
    summary: dict = field(default_factory=dict)   # (aperture, mode) -> summary.json
    fields: dict = field(default_factory=dict)    # (aperture, width) -> xr.Dataset
    missing: list[str] = field(default_factory=list)

    @property
    def main_aperture(self) -> float:
        """The aperture standing for the paper's R = 12 r_b (Figs. 3, 6, 9-12)."""
        return self.reference_apertures[0]

    @property
    def fine_width(self) -> float:
        """The smallest width (the paper's r_b/2: Figs. 4-6, 8, 10-12)."""
        return min(self.widths)

    @property
    def coarse_width(self) -> float:
        """The largest width (the paper's 2 r_b: Fig. 3)."""
        return max(self.widths)

    @property
    def particle_width(self) -> float:
        """The width nearest to r_b (the paper's w = r_p of Fig. 7)."""
        return min(self.widths, key=lambda w: abs(w - 1.0))

    def radius(self, aperture: float) -> float:
        return aperture * self.big_radius

    def bulk_top(self, aperture: float) -> float:
        """The top of the region the axis profiles and h_c use (m): ``SURFACE_LAYER`` below the
        highest point of the axis where the solid fraction (finest width) is at least 3/4 of its
        largest value, i.e. below the top of the dense bed (halfway up a bed less than
        2 ``SURFACE_LAYER`` tall). Above it reinserted particles land
        and the surface avalanches into the crater, which raises the kinetic pressure there for
        reasons that have nothing to do with the orifice."""
        ds = self.fields_of(aperture, self.fine_width)
        if ds is None:
            return math.inf
        axis = ds["solid_fraction"].isel(r=0)
        dense = axis["z"].values[axis.values >= 0.75 * float(axis.max())]
        top = float(dense.max())
        return max(top - SURFACE_LAYER * self.big_radius, 0.5 * top)  # half the bed when it is shallow

    def fields_of(self, aperture: float, width: float) -> xr.Dataset | None:
        return self.fields.get((aperture, width))


def load_results(directory: str | Path) -> SweepResults:
    """Read a sweep directory written by :func:`siloflow.reproduce.run_sweep`."""
    directory = Path(directory)
    if not (directory / "sweep.json").exists():
        raise ValueError(f"{directory} holds no sweep (sweep.json is missing): run siloflow reproduce there first")
    manifest = json.loads((directory / "sweep.json").read_text())
    results = SweepResults(directory=directory, manifest=manifest, big_radius=manifest["big_radius"],
                           species_radius=np.asarray(manifest["species_radius"]), density=manifest["density"],
                           gravity=manifest["gravity"], cylinder_radius=manifest["cylinder_radius"],
                           t_d=math.sqrt(2 * manifest["big_radius"] / manifest["gravity"]),
                           apertures=manifest["apertures"], reference_apertures=manifest["reference_apertures"],
                           widths=manifest["widths"])
    for run in manifest["runs"]:
        files = RunDirectory(directory / run["path"])
        key = (run["aperture"], run["mode"])
        summary = files.summary()
        if summary is not None:
            results.summary[key] = summary
            results.flow[key] = files.table("flow.csv")
        else:
            results.missing.append(run["path"])
    for entry in manifest["fields"]:
        path = directory / entry["path"]
        if path.exists():
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                results.fields[(entry["aperture"], entry["width"])] = ds.load()
        else:
            results.missing.append(entry["path"])
    return results


def _value(summary: dict | None, key: str) -> tuple[float, float]:
    flow = (summary or {}).get("flow", {})
    if key not in flow:
        return math.nan, math.nan
    return flow[key]["mean"], flow[key]["uncertainty"]


def orifice_values(results: SweepResults, aperture: float) -> dict:
    """φ_c(0), v_z(0) (downward positive) and the √(1 − (r/R)²) residuals at the orifice, from the
    fine-width fields of the reinsert run."""
    ds = results.fields_of(aperture, results.fine_width)
    if ds is None:
        return {"phi_c": math.nan, "v_c": math.nan, "v_c_uncertainty": math.nan, "velocity_residual": math.nan,
                "solid_fraction_residual": math.nan}
    phi = orifice_profile(ds["solid_fraction"])
    v = -orifice_profile(ds["velocity_z"])
    dv = orifice_profile(ds["velocity_uncertainty"].sel(i="z"))
    R = results.radius(aperture)
    return {"phi_c": float(phi[0]), "v_c": float(v[0]), "v_c_uncertainty": float(dv[0]),
            "velocity_residual": profile_residual(v["r"], v, R)["relative_residual"],
            "solid_fraction_residual": profile_residual(phi["r"], phi, R)["relative_residual"]}


def transition_heights(results: SweepResults) -> dict:
    """h_c (m) of the kinetic pressure on the axis, per (aperture, width), searched from the
    orifice up to :meth:`SweepResults.bulk_top`."""
    out = {}
    for (aperture, width), ds in sorted(results.fields.items()):
        p = axis_profile(ds["kinetic_pressure"])
        out[(aperture, width)] = transition_height(p["z"], p, 0.0, results.bulk_top(aperture))
    return out


def tables(results: SweepResults) -> dict:
    """The report's tables: one row per aperture, the Beverloo and √R fits, h_c per width."""
    rows = []
    for a in results.apertures:
        remove, reinsert = results.summary.get((a, "remove")), results.summary.get((a, "reinsert"))
        row = {"aperture": a, "R": results.radius(a)}
        row["W_f"], row["W_f_uncertainty"] = _value(remove, "W_f")
        row["W_r"], row["W_r_uncertainty"] = _value(remove, "W_r")
        row["phi_bulk"], row["phi_bulk_uncertainty"] = _value(remove, "phi_bulk")
        row["W_f_reinsert"], row["W_f_reinsert_uncertainty"] = _value(reinsert, "W_f")
        row.update(orifice_values(results, a))
        rows.append(row)
    out: dict = {"apertures": rows}
    mean_diameter = 2 * float(np.mean(results.species_radius))
    usable = [r for r in rows if math.isfinite(r["W_f_reinsert"]) and r["W_f_reinsert"] > 0]
    phi_bulk = np.nanmean([r["phi_bulk"] for r in rows]) if rows else math.nan
    if len(usable) >= 2 and math.isfinite(phi_bulk):
        out["beverloo"] = beverloo_fit([2 * r["R"] for r in usable], [r["W_f_reinsert"] for r in usable],
                                       [r["W_f_reinsert_uncertainty"] for r in usable], results.density * phi_bulk,
                                       mean_diameter, results.gravity)
        out["beverloo"]["apertures"] = [r["aperture"] for r in usable]
    velocity = [r for r in rows if math.isfinite(r["v_c"])]
    if len(velocity) >= 2:
        out["sqrt_fit"] = sqrt_fit([r["R"] for r in velocity], [r["v_c"] for r in velocity],
                                   [r["v_c_uncertainty"] for r in velocity], results.gravity)
    out["transition"] = [{"aperture": a, "width": w, "h_c": h, "h_c_over_R": h / results.radius(a)}
                         for (a, w), h in transition_heights(results).items()]
    out["species"] = species_shares(results)
    return out


def species_shares(results: SweepResults) -> list[dict]:
    """Per species, on the axis between the orifice and 2R (reference aperture, finest width):
    the mean partial solid fraction φ_j, partial kinetic pressure p_j and p_j/φ_j, and p_j/φ_j
    relative to that of the largest species (paper Fig. 12: > 1 for the small ones)."""
    a = results.main_aperture
    ds = results.fields_of(a, results.fine_width)
    if ds is None:
        return []
    near = ds.isel(r=0).where((ds["z"] >= 0) & (ds["z"] <= 2 * results.radius(a)), drop=True)
    phi = near["partial_solid_fraction"].mean("z").values
    pressure = near["partial_kinetic_pressure"].mean("z").values
    per_phi = near["partial_kinetic_pressure_per_solid_fraction"].mean("z").values
    return [{"species": j, "radius": float(r), "phi_j": float(phi[j]), "p_j": float(pressure[j]),
             "p_j_over_phi_j": float(per_phi[j]), "relative_to_largest": float(per_phi[j] / per_phi[0])}
            for j, r in enumerate(results.species_radius)]
