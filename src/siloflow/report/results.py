"""A finished (or partly finished) sweep read back from its directory, and the report's tables.

The sweep's ``sweep.json`` names its apertures, widths and files; everything else comes from the
run directories (``flow.csv``, ``summary.json``, ``resolved.json``) and the fields' NetCDF files.
Missing pieces (a failed run, the fields of a clogged one) are left out and listed in ``missing``
with the reason.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from ..analysis import findings as F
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
    missing: dict = field(default_factory=dict)   # path -> why it is not there ("missing", "clogged: ...")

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
            results.missing[run["path"]] = "missing"
    for entry in manifest["fields"]:
        path = directory / entry["path"]
        if path.exists():
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                results.fields[(entry["aperture"], entry["width"])] = ds.load()
        else:
            results.missing[entry["path"]] = clogged(results.summary.get((entry["aperture"], "reinsert"))) or "missing"
    return results


def clogged(summary: dict | None) -> str:
    """Why a run is left out of the fits ("" if it is not): a clogged orifice."""
    clog = (summary or {}).get("clogged")
    if not clog:
        return ""
    return (f"clogged: no outflow from t = {clog['last_outflow']:.3g} s on ({summary['outlet_mode']} run, "
            f"detected at {clog['detected']:.3g} s)")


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
        row = {"aperture": a, "R": results.radius(a), "clogged": clogged(remove) or clogged(reinsert)}
        row["W_f"], row["W_f_uncertainty"] = _value(remove, "W_f")
        row["W_r"], row["W_r_uncertainty"] = _value(remove, "W_r")
        row["phi_bulk"], row["phi_bulk_uncertainty"] = _value(remove, "phi_bulk")
        row["W_r_stationary"] = bool((remove or {}).get("flow", {}).get("W_r_stationary", True))
        row["W_f_reinsert"], row["W_f_reinsert_uncertainty"] = _value(reinsert, "W_f")
        row.update(orifice_values(results, a))
        rows.append(row)
    out: dict = {"apertures": rows}
    mean_diameter = 2 * float(np.mean(results.species_radius))
    flowing = [r for r in rows if not r["clogged"]]
    out["excluded"] = [{"aperture": r["aperture"], "reason": r["clogged"]} for r in rows if r["clogged"]]
    usable = [r for r in flowing if math.isfinite(r["W_f_reinsert"]) and r["W_f_reinsert"] > 0]
    phi_bulk = np.nanmean([r["phi_bulk"] for r in flowing]) if any(math.isfinite(r["phi_bulk"]) for r in flowing) \
        else math.nan
    if len(usable) >= 2 and math.isfinite(phi_bulk):
        out["beverloo"] = beverloo_fit([2 * r["R"] for r in usable], [r["W_f_reinsert"] for r in usable],
                                       [r["W_f_reinsert_uncertainty"] for r in usable], results.density * phi_bulk,
                                       mean_diameter, results.gravity)
        out["beverloo"]["apertures"] = [r["aperture"] for r in usable]
    velocity = [r for r in flowing if math.isfinite(r["v_c"])]
    if len(velocity) >= 2:
        out["sqrt_fit"] = sqrt_fit([r["R"] for r in velocity], [r["v_c"] for r in velocity],
                                   [r["v_c_uncertainty"] for r in velocity], results.gravity)
    out["transition"] = [{"aperture": a, "width": w, "h_c": h, "h_c_over_R": h / results.radius(a)}
                         for (a, w), h in transition_heights(results).items()]
    out["species"] = species_shares(results)
    out["findings"] = findings(results, out)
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


def _axis_near(ds, name: str, z_max: float):
    """``name`` and its uncertainty on the axis for 0 ≤ z ≤ z_max."""
    p = axis_profile(ds[name])
    dp = axis_profile(ds[f"{name}_uncertainty"])
    keep = ((p["z"] >= 0) & (p["z"] <= z_max)).values
    return p["z"].values[keep], p.values[..., keep], dp.values[..., keep]


def _orifice_ratio(ds, name: str, radius: float, sign: float = 1.0):
    """(r/R, f(r)/f(0)) of an orifice profile for r ≤ R."""
    f = sign * orifice_profile(ds[name])
    keep = f["r"].values <= radius
    return f["r"].values[keep] / radius, f.values[keep] / float(f.values[0])


def findings(results: SweepResults, t: dict) -> list[dict]:
    """One row per finding of the paper (see :mod:`siloflow.analysis.findings` for the criteria),
    each with ``number``, ``finding``, ``quantity``, ``value``, ``uncertainty``, ``criterion``,
    ``verdict`` and the per-aperture numbers it comes from. Clogged apertures are left out."""
    rows = [r for r in t["apertures"] if not r["clogged"]]
    fine = results.fine_width
    fielded = [r for r in rows if results.fields_of(r["aperture"], fine) is not None]
    out = []

    def add(number, finding, quantity, result, apertures=None):
        out.append({"number": number, "finding": finding, "quantity": quantity, **result,
                    **({"apertures": apertures} if apertures is not None else {})})

    steady = [r for r in rows if math.isfinite(r["W_r"]) and r["W_r_stationary"]]
    balance = F.flow_balance(*([r[k] for r in steady] for k in ("W_f", "W_f_uncertainty", "W_r", "W_r_uncertainty")))
    balance["W_r_not_stationary"] = [r["aperture"] for r in rows if math.isfinite(r["W_r"]) and not r["W_r_stationary"]]
    add("1a", "W_f = W_r in the steady discharge (weak segregation)", "largest |W_f − W_r|/σ over the apertures "
        "whose W_r is stationary", balance, [r["aperture"] for r in steady])
    measured = [r for r in rows if math.isfinite(r["phi_bulk"])]
    add("1b", "φ_bulk = 0.60 ± 0.02", "mean φ_bulk of the remove runs",
        F.bulk_fraction([r["phi_bulk"] for r in measured], [r["phi_bulk_uncertainty"] for r in measured]),
        [r["aperture"] for r in measured])

    scaled, scaled_err = [], []
    for r in fielded:
        scale = results.density * r["phi_c"] * r["v_c"] * math.pi * r["R"] ** 2
        scaled.append(r["W_f_reinsert"] / scale)
        scaled_err.append(abs(scaled[-1]) * math.hypot(r["W_f_reinsert_uncertainty"] / r["W_f_reinsert"],
                                                       r["v_c_uncertainty"] / r["v_c"]))
    add("2", "W / (ρ_p φ_c(0) v_z(0) π R²) is the same for every aperture (R is the only length scale)",
        "relative spread of W_f / (ρ_p φ_c(0) v_z(0) π R²) (reinsert runs)",
        F.same_for_all(scaled, scaled_err, "W/(ρ_p φ_c v_c π R²)"), [r["aperture"] for r in fielded])

    velocity = [_orifice_ratio(results.fields_of(r["aperture"], fine), "velocity_z", r["R"], -1.0) for r in fielded]
    density = [_orifice_ratio(results.fields_of(r["aperture"], fine), "solid_fraction", r["R"]) for r in fielded]
    names = [r["aperture"] for r in fielded]
    add("3a", "v_z(r)/v_z(0) follows √(1 − (r/R)²)", "largest rms of v_z(r)/v_z(0) − √(1 − (r/R)²), r/R ≤ 0.9",
        F.follows_sqrt_profile(velocity), names)
    add("3b", "v_z(r)/v_z(0) against r/R collapses", "rms spread across R of v_z(r)/v_z(0)",
        F.collapse(velocity, "v_z(r)/v_z(0)"), names)
    add("3c", "φ(r)/φ(0) against r/R collapses", "rms spread across R of φ(r)/φ(0)",
        F.collapse(density, "φ(r)/φ(0)"), names)
    R = [r["R"] for r in fielded]
    v, dv = [r["v_c"] for r in fielded], [r["v_c_uncertainty"] for r in fielded]
    add("3d", "v_z(0) ∝ √R", "n in v_z(0) ∝ Rⁿ", F.power_law(R, v, dv), names)
    mean_diameter = 2 * float(np.mean(results.species_radius))
    add("3e", "v_z(0) with Beverloo's empty annulus", "k in v_z(0) = a √(g (R − k d/2)), d the mean diameter",
        F.empty_annulus(R, v, dv, mean_diameter, results.gravity), names)
    bev = t.get("beverloo")
    result = F.beverloo_ranges(bev["C"], bev["C_uncertainty"], bev["k"], bev["k_uncertainty"]) if bev else \
        F.beverloo_ranges(math.nan, math.nan, math.nan, math.nan)
    add("3f", "W = C ρ_b √g (D − k d)^{5/2} (Beverloo)", "C (k beside it)", result,
        bev["apertures"] if bev else [])

    out += _contact_findings(results, fielded)
    out += _kinetic_findings(results, t, fielded)
    out += _species_findings(results)
    return out


def _contact_findings(results: SweepResults, rows: list[dict]) -> list[dict]:
    """Finding 4: the contact pressure on the axis over 0 ≤ z ≤ 2R."""
    why = ("judged over 0 ≤ z ≤ 2R on the axis, where the flow converges onto the orifice; above it the "
           "pressure follows the silo's own profile (it falls toward the free surface over R_c), which is "
           "not the orifice's doing")
    profiles = {}
    for r in rows:
        z, p, dp = _axis_near(results.fields_of(r["aperture"], results.fine_width), "contact_pressure", 2 * r["R"])
        profiles[r["aperture"]] = (z, p, dp, F.contact_pressure_profile(z, p, dp, r["R"]))
    names = list(profiles)
    criterion = f"no rise of p_c between grid rows toward the outlet above 2σ, and p_c(0) ≤ {F.VANISHING:g} max p_c"
    if not profiles:
        first = F.unmeasurable(criterion, "no fields")
    else:
        worst = max(v[3]["drops_sigma"] for v in profiles.values())
        ratio = max(v[3]["outlet_ratio"] for v in profiles.values())
        ok = all(v[3]["monotonic"] and v[3]["vanishes"] for v in profiles.values())
        first = {"value": worst, "uncertainty": math.nan, "criterion": criterion, "verdict": F.HOLDS if ok else F.FAILS,
                 "outlet_ratio": ratio, "region": why,
                 "per_aperture": {str(a): v[3] for a, v in profiles.items()}}
    out = [{"number": "4a", "finding": "the contact pressure decreases monotonically toward the outlet and vanishes "
            "there", "quantity": "largest fall of p_c(z) going up the axis, in σ (and p_c(0)/max p_c)", **first,
            "apertures": names}]
    criterion = f"rms spread across R of p_c(z) on the axis, over the mean, ≤ {F.PRESSURE_SPREAD_TOLERANCE:g}"
    if len(profiles) >= 2:
        z_top = 2 * min(r["R"] for r in rows)
        curves = np.array([np.interp(np.linspace(0, z_top, 17), v[0], v[1]) for v in profiles.values()])
        spread = float(np.sqrt(np.mean(np.std(curves, axis=0, ddof=1) ** 2)) / np.mean(curves))
        second = {"value": spread, "uncertainty": math.nan, "criterion": criterion + " (0 ≤ z ≤ 2 R_min)",
                  "verdict": F.HOLDS if spread <= F.PRESSURE_SPREAD_TOLERANCE else F.FAILS}
    else:
        second = F.unmeasurable(criterion, "fewer than two apertures")
    out.append({"number": "4b", "finding": "the contact pressure is nearly independent of R",
                "quantity": "relative spread of p_c(z) on the axis across R", **second, "apertures": names})
    return out


def _kinetic_findings(results: SweepResults, t: dict, rows: list[dict]) -> list[dict]:
    """Finding 5: the kinetic pressure on the axis against z/R: collapse, exponential growth
    toward the outlet above h_c, the maximum at h_c(R), h_c invariant under w."""
    fine = results.fine_width
    heights = {(e["aperture"], e["width"]): e["h_c"] for e in t["transition"]}
    curves, growth = [], {}
    for r in rows:
        a = r["aperture"]
        z, p, _ = _axis_near(results.fields_of(a, fine), "kinetic_pressure", results.bulk_top(a))
        h_c = heights.get((a, fine), math.nan)
        k = np.argmin(np.abs(z - h_c)) if math.isfinite(h_c) else 0
        curves.append((z / r["R"], p / p[k] if p[k] > 0 else p * math.nan))
        growth[a] = F.exponential_growth(z, p, h_c, results.bulk_top(a))
    names = [r["aperture"] for r in rows]
    out = []
    collapse = F.collapse(curves, "p_k(z)/p_k(h_c)", upto=2.0, variable="z/R")
    out.append({"number": "5a", "finding": "the kinetic pressure on the axis against z/R collapses",
                "quantity": "rms spread across R of p_k/p_k(h_c) for z/R ≤ 2", **collapse, "apertures": names})
    r2 = [g["r2"] for g in growth.values() if math.isfinite(g["r2"])]
    criterion = "ln p_k(z) linear above h_c (up to the bed's surface layer): r² ≥ 0.9 for every R"
    if r2:
        result = {"value": min(r2), "uncertainty": math.nan, "criterion": criterion,
                  "verdict": F.HOLDS if min(r2) >= 0.9 else F.FAILS,
                  "decay_length_over_R": {str(a): g["decay_length"] / results.radius(a) for a, g in growth.items()}}
    else:
        result = F.unmeasurable(criterion, "fewer than four grid rows between h_c and the surface layer")
    out.append({"number": "5b", "finding": "the kinetic pressure grows exponentially toward the outlet",
                "quantity": "smallest r² of the fit of ln p_k(z) above h_c", **result, "apertures": names})
    ratios = [heights.get((r["aperture"], fine), math.nan) / r["R"] for r in rows]
    result = F.same_for_all(ratios, [math.nan] * len(ratios), "h_c/R")
    out.append({"number": "5c", "finding": "the kinetic pressure peaks at h_c(R), h_c ∝ R", "quantity":
                "relative spread of h_c/R over the apertures", **result, "h_c_over_R": ratios, "apertures": names})
    a = results.main_aperture
    by_width = {w: h for (ap, w), h in heights.items() if ap == a and math.isfinite(h)}
    criterion = "max − min of h_c over the widths ≤ 2 r_b (one largest diameter)"
    if len(by_width) >= 2:
        span = max(by_width.values()) - min(by_width.values())
        result = {"value": span / results.big_radius, "uncertainty": math.nan, "criterion": criterion,
                  "verdict": F.HOLDS if span <= 2 * results.big_radius else F.FAILS,
                  "h_c_over_R": {str(w): h / results.radius(a) for w, h in by_width.items()}}
    else:
        result = F.unmeasurable(criterion, "fewer than two widths")
    out.append({"number": "5d", "finding": "h_c does not depend on the coarse-graining width w",
                "quantity": f"span of h_c over w (in r_b), R = {a:g} r_b", **result})
    return out


def _species_findings(results: SweepResults) -> list[dict]:
    """Finding 6, on the axis for the reference aperture (finest width): the partial kinetic
    pressure larger for bigger particles, per solid fraction larger for smaller ones (both as
    means over 0 ≤ z ≤ 2R), all species' p_j/φ_j equal above h_m."""
    a = results.main_aperture
    ds = results.fields_of(a, results.fine_width)
    if ds is None:
        return [{"number": n, "finding": f, "quantity": q, **F.unmeasurable("", "no fields")} for n, f, q in (
            ("6a", "partial kinetic pressure larger for bigger particles", ""),
            ("6b", "p_j/φ_j larger for smaller particles", ""), ("6c", "all species equal above h_m", ""))]
    R = results.radius(a)
    z, p, dp = _axis_near(ds, "partial_kinetic_pressure", 2 * R)
    _, q, dq = _axis_near(ds, "partial_kinetic_pressure_per_solid_fraction", 2 * R)
    n = max(z.size, 1)
    means = [(np.nanmean(x, axis=-1), np.sqrt(np.nansum(dx**2, axis=-1)) / n) for x, dx in ((p, dp), (q, dq))]
    out = []
    for number, finding, (values, errors), increasing in (
            ("6a", "the partial kinetic pressure is larger for bigger particles", means[0], False),
            ("6b", "the partial kinetic pressure per solid fraction is larger for smaller particles", means[1], True)):
        order = F.ordered(values, errors, increasing)
        out.append({"number": number, "finding": finding, "quantity": "significant (2σ) steps the wrong way between "
                    f"neighbouring species, means over 0 ≤ z ≤ 2R on the axis, R = {a:g} r_b",
                    "value": float(order["inversions"]), "uncertainty": math.nan,
                    "criterion": "none (ordered by size within 2σ)", "verdict": F.HOLDS if order["ordered"] else F.FAILS,
                    "per_species": values.tolist(), "per_species_uncertainty": errors.tolist()})
    zz, qq, _ = _axis_near(ds, "partial_kinetic_pressure_per_solid_fraction", results.bulk_top(a))
    h_m = F.equal_above(zz, qq)
    criterion = f"every species' p_j/φ_j within {F.EQUAL_SPECIES:g} of their mean above h_m, h_m below the surface layer"
    out.append({"number": "6c", "finding": "above a height h_m all species' partial kinetic pressures are equal",
                "quantity": "h_m/R (p_j/φ_j within 25 % of their mean above it)", "value": h_m / R,
                "uncertainty": math.nan, "criterion": criterion,
                "verdict": F.HOLDS if math.isfinite(h_m) else F.FAILS})
    return out
