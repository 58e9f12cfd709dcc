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
from ..analysis.paper import (axis_band, beverloo_fit, block_estimate, bootstrap_estimate, kernel_convention,
                              kernel_sigma, near_axis, orifice_profile, peak, sqrt_fit, sqrt_profile_fit,
                              transition_height)
from ..io.rundir import RunDirectory

SURFACE_LAYER = 8.0  # r_b: the layer under the top of the dense bed left out of the axis profiles
BULK_HEIGHT = 3.0    # R: the bulk of the bed begins this high above the orifice (rows 1c, 4b)
CURVE_POINTS = 17    # samples of the common abscissa on which profiles of several apertures are compared
CONVENTIONS = {"paper": "the paper's w: φ ∝ exp(−|R|²/4w²), cut at 4w",
               "standard-deviation": "w the kernel's standard deviation"}
KINETIC_STRESSES = {"instantaneous": "v′ against the instantaneous mean field V(r, t) (eq. 7)",
                    "mean-field": "v′ against the time-averaged field V(r)"}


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
    cache: dict = field(default_factory=dict, repr=False)  # estimates that take a bootstrap, once each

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

    def conventions(self) -> dict[str, str]:
        """How the fields were made, from their attributes: ``kernel`` (what w means) and
        ``kinetic_stress`` (against which mean velocity the fluctuations are taken), in words."""
        attrs = next(iter(self.fields.values())).attrs if self.fields else {}
        kinetic = attrs.get("kinetic_stress")
        return {"kernel": CONVENTIONS.get(kernel_convention(attrs), kernel_convention(attrs)),
                "kinetic_stress": KINETIC_STRESSES.get(kinetic, kinetic or "not recorded in the field files")}

    def radius(self, aperture: float) -> float:
        return aperture * self.big_radius

    def bulk_top(self, aperture: float) -> float:
        """The top of the region the axis profiles and h_c use (m): ``SURFACE_LAYER`` below the
        highest point of the axis (:func:`axis_band`) where the solid fraction (finest width) is at least 3/4 of its
        largest value, i.e. below the top of the dense bed (halfway up a bed less than
        2 ``SURFACE_LAYER`` tall). Above it reinserted particles land
        and the surface avalanches into the crater, which raises the kinetic pressure there for
        reasons that have nothing to do with the orifice."""
        ds = self.fields_of(aperture, self.fine_width)
        if ds is None:
            return math.inf
        if ("bulk_top", aperture) not in self.cache:
            axis = axis_band(ds["solid_fraction"], self.radius(aperture))
            top = float(axis["z"].values[axis.values >= 0.75 * float(axis.max())].max())
            self.cache[("bulk_top", aperture)] = max(top - SURFACE_LAYER * self.big_radius, 0.5 * top)  # half a shallow bed
        return self.cache[("bulk_top", aperture)]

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


def _dof(blocks: int) -> int | None:
    """Degrees of freedom of a standard error from ``blocks`` blocks (None: none to speak of)."""
    return blocks - 1 if blocks >= 2 else None


def _rows(profile, z_low: float, z_high: float) -> tuple[np.ndarray, np.ndarray]:
    """(z, values) of an axis profile (…, z) for z_low ≤ z ≤ z_high."""
    z = profile["z"].values
    keep = (z >= z_low) & (z <= z_high)
    return z[keep], profile.values[..., keep]


def orifice_values(results: SweepResults, aperture: float) -> dict:
    """At the orifice (z = 0, finest width, reinsert run), each with its standard error from the
    blocks: ``phi_c``, the solid fraction over the disc r ≤ R/4 (:func:`axis_band`); ``v_c``, the
    amplitude A of −v_z(r) ≈ A s(r), s the √(1 − (r/R)²) profile smoothed by the kernel, fitted
    for r/R ≤ 0.8 (:func:`sqrt_profile_fit`); ``velocity_residual``, the fit's rms over A. Files
    without blocks give the σ of the field's column on the axis instead. ``phi_c_v_c``, their
    product, has its own σ from the blocks (φ_c and v_c come from the same snapshots)."""
    names = ("phi_c", "v_c", "velocity_residual", "phi_c_v_c")
    ds = results.fields_of(aperture, results.fine_width)
    if ds is None:
        return {**{k: math.nan for k in names}, **{f"{k}_uncertainty": math.nan for k in names}, "blocks": 0}
    if ("orifice", aperture) in results.cache:
        return results.cache[("orifice", aperture)]
    R, sigma = results.radius(aperture), kernel_sigma(ds.attrs)

    def centre(get):
        v = -orifice_profile(get("velocity_z"))
        fit = sqrt_profile_fit(v["r"].values, v.values, R, sigma, F.PROFILE_EDGE)
        phi = float(axis_band(orifice_profile(get("solid_fraction")), R))
        return [phi, fit["amplitude"], fit["relative_residual"], phi * fit["amplitude"]]

    value, error, blocks = block_estimate(centre, ds)
    if blocks < 2:
        error[0] = float(orifice_profile(ds["solid_fraction_uncertainty"])[0])
        speed = ds["velocity_z_uncertainty"] if "velocity_z_uncertainty" in ds else ds["velocity_uncertainty"].sel(i="z")
        error[1] = float(orifice_profile(speed)[0])
        error[3] = value[3] * math.hypot(error[0] / value[0], error[1] / value[1])
    out = {**dict(zip(names, value.tolist())), **{f"{k}_uncertainty": float(e) for k, e in zip(names, error)},
           "blocks": blocks}
    results.cache[("orifice", aperture)] = out
    return out


def transition_heights(results: SweepResults) -> dict:
    """(h_c, σ) (m) of the kinetic pressure on the axis (r ≤ R/4), per (aperture, width), searched
    from the orifice up to :meth:`SweepResults.bulk_top`; σ from a block bootstrap."""
    if "transition" not in results.cache:
        out = {}
        for (aperture, width), ds in sorted(results.fields.items()):
            R, top = results.radius(aperture), results.bulk_top(aperture)
            h, sigma, _ = bootstrap_estimate(
                lambda get: transition_height(ds["z"].values, axis_band(get("kinetic_pressure"), R).values, 0.0, top),
                near_axis(ds, R))
            out[(aperture, width)] = (float(h), float(sigma))
        results.cache["transition"] = out
    return results.cache["transition"]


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
        row["flow_blocks"] = int((remove or {}).get("flow", {}).get("blocks", 0))
        row["W_f_reinsert"], row["W_f_reinsert_uncertainty"] = _value(reinsert, "W_f")
        row.update(orifice_values(results, a))
        rows.append(row)
    out: dict = {"apertures": rows, "conventions": results.conventions()}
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
    out["transition"] = [{"aperture": a, "width": w, "h_c": h, "h_c_uncertainty": dh, "h_c_over_R": h / results.radius(a),
                          "h_c_over_R_uncertainty": dh / results.radius(a)}
                         for (a, w), (h, dh) in transition_heights(results).items()]
    out["species"] = species_shares(results)
    out["findings"] = findings(results, out)
    return out


def species_shares(results: SweepResults) -> list[dict]:
    """Per species, on the axis (r ≤ R/4) between the orifice and 2R (reference aperture, finest
    width): the mean partial solid fraction φ_j, partial kinetic pressure p_j, their ratio p_j/φ_j,
    and that relative to the largest species' (paper Fig. 12: > 1 for the small ones)."""
    a = results.main_aperture
    ds = results.fields_of(a, results.fine_width)
    if ds is None:
        return []
    R = results.radius(a)
    phi = _rows(axis_band(ds["partial_solid_fraction"], R), 0, 2 * R)[1].mean(axis=-1)
    pressure = _rows(axis_band(ds["partial_kinetic_pressure"], R), 0, 2 * R)[1].mean(axis=-1)
    per_phi = pressure / phi
    return [{"species": j, "radius": float(r), "phi_j": float(phi[j]), "p_j": float(pressure[j]),
             "p_j_over_phi_j": float(per_phi[j]), "relative_to_largest": float(per_phi[j] / per_phi[0])}
            for j, r in enumerate(results.species_radius)]


def _row(number: str, finding: str, figure: str, quantity: str, result: dict, apertures=None) -> dict:
    return {"number": number, "finding": finding, "figure": figure, "quantity": quantity, **result,
            **({"apertures": apertures} if apertures is not None else {})}


def findings(results: SweepResults, t: dict) -> list[dict]:
    """One row per finding of the paper (see :mod:`siloflow.analysis.findings` for the tests and
    docs/reproduce.md for the paper's sentence each tests), each with ``number``, ``finding``,
    ``figure``, ``quantity``, ``value``, ``uncertainty``, ``criterion``, ``verdict`` and the
    per-aperture numbers it comes from. Clogged apertures are left out."""
    rows = [r for r in t["apertures"] if not r["clogged"]]
    fielded = [r for r in rows if results.fields_of(r["aperture"], results.fine_width) is not None]
    return (_flow_findings(results, rows, fielded) + _orifice_findings(results, t, fielded)
            + _contact_findings(results, fielded) + _kinetic_findings(results, fielded)
            + _species_findings(results, fielded))


def _fine(results: SweepResults, rows: list[dict]) -> list:
    return [results.fields_of(r["aperture"], results.fine_width) for r in rows]


def _segregation(results: SweepResults, aperture: float) -> tuple | None:
    """Each species' share of the mass flux through the orifice, 2π ∫ P_jz(r, 0) r dr over its sum,
    over its share of the mass of the bulk (3R ≤ z ≤ the bulk top, the whole cross-section):
    (that ratio, its standard error, the outflow's shares, the bulk's). The error comes from the
    blocks; files without per-block species momenta give the outflow's from the columns' σ summed
    in r (a sum, not a quadrature: neighbouring columns share particles), an upper bound. None
    without species momenta or without a bulk under the surface layer."""
    ds = results.fields_of(aperture, results.fine_width)
    R, top = results.radius(aperture), results.bulk_top(aperture)
    z = ds["z"].values
    if "partial_momentum" not in ds or not np.any((z >= BULK_HEIGHT * R) & (z <= top)):
        return None  # no grid row between 3R and the bulk's top
    r = ds["r"].values

    def outflow(get):
        flux = np.trapezoid(-orifice_profile(get("partial_momentum").sel(i="z")).values * r, r, axis=-1)
        return flux / flux.sum()

    def bulk(get):
        rho = get("partial_density").transpose("species", "r", "z").sel(z=slice(BULK_HEIGHT * R, top)).values
        mass = np.trapezoid(rho * r[:, None], r, axis=1).sum(axis=-1)
        return mass / mass.sum()

    out, bed = outflow(lambda name: ds[name]), bulk(lambda name: ds[name])
    if "partial_momentum_block" in ds:
        ratio, error, _ = block_estimate(lambda get: outflow(get) / bulk(get), ds)
        return ratio, error, out, bed
    flux = np.trapezoid(-orifice_profile(ds["partial_momentum"].sel(i="z")).values * r, r, axis=-1)
    out_err = np.trapezoid(orifice_profile(ds["partial_momentum_uncertainty"].sel(i="z")).values * r, r, axis=-1) \
        / abs(flux.sum()) if "partial_momentum_uncertainty" in ds else np.full(out.shape, np.nan)
    _, bed_err, _ = block_estimate(bulk, ds)
    return out / bed, out / bed * np.hypot(out_err / out, bed_err / bed), out, bed


def _flow_findings(results: SweepResults, rows: list[dict], fielded: list[dict]) -> list[dict]:
    """Row 1: W_f = W_r, φ_bulk, and the species' shares of the outflow against the bed."""
    steady = [r for r in rows if math.isfinite(r["W_r"]) and r["W_r_stationary"]]
    criterion = (f"|W_r − W_f|/W_f ≤ {F.FLOW_BALANCE_TOLERANCE:g} for every aperture whose W_r is stationary "
                 f"(remove runs; tests at α = {F.ALPHA:g}, Holm across the apertures)")
    blocks = min((r["flow_blocks"] for r in steady), default=0)
    balance = F.relative_agreement([r["W_r"] for r in steady], [r["W_r_uncertainty"] for r in steady],
                                   [r["W_f"] for r in steady], [r["W_f_uncertainty"] for r in steady],
                                   F.FLOW_BALANCE_TOLERANCE, criterion, _dof(blocks))
    balance["W_r_not_stationary"] = [r["aperture"] for r in rows if math.isfinite(r["W_r"]) and not r["W_r_stationary"]]
    out = [_row("1a", "W_f = W_r in the steady discharge (weak segregation)", "Fig. 2a",
                "(W_r − W_f)/W_f of largest size over the apertures", balance, [r["aperture"] for r in steady])]
    measured = [r for r in rows if math.isfinite(r["phi_bulk"])]
    out.append(_row("1b", "φ_bulk = 0.60 ± 0.02", "§3 (text)", "mean φ_bulk of the remove runs",
                    F.bulk_fraction([r["phi_bulk"] for r in measured], [r["phi_bulk_uncertainty"] for r in measured]),
                    [r["aperture"] for r in measured]))
    shares = {r["aperture"]: _segregation(results, r["aperture"]) for r in fielded}
    shares = {a: s for a, s in shares.items() if s is not None}
    criterion = (f"each species' share of the outflow through the orifice within {F.SEGREGATION_TOLERANCE:g} "
                 f"(relative) of its share of the bulk (z ≥ {BULK_HEIGHT:g} R), every aperture (Holm across all)")
    if shares:
        ratio, error = (np.concatenate([s[k] for s in shares.values()]) for k in range(2))
        result = F.relative_agreement(ratio, error, np.ones_like(ratio), np.zeros_like(ratio),
                                      F.SEGREGATION_TOLERANCE, criterion)
        result["per_aperture"] = {str(a): {"outflow": s[2].tolist(), "bulk": s[3].tolist()} for a, s in shares.items()}
    else:
        result = F.unmeasurable(criterion, "no fields with species momenta and a bulk under the surface layer")
    out.append(_row("1c", "segregation is very weak: the outflow has the bed's composition", "§3 (Fig. 2a's reading)",
                    "share of the outflow over share of the bulk − 1, species and aperture of largest size",
                    result, list(shares)))
    return out


def _orifice_findings(results: SweepResults, t: dict, rows: list[dict]) -> list[dict]:
    """Rows 2 and 3: the flow rate against the orifice's fields, the orifice profiles, v_z(0)(R),
    Beverloo, and φ and v_z along the axis."""
    names = [r["aperture"] for r in rows]
    datasets = _fine(results, rows)
    blocks = min((r["blocks"] for r in rows), default=0)
    scaled, scaled_err = [], []
    for r in rows:
        value = r["W_f_reinsert"] / (results.density * r["phi_c_v_c"] * math.pi * r["R"] ** 2)
        scaled.append(value)
        scaled_err.append(abs(value) * math.hypot(r["W_f_reinsert_uncertainty"] / r["W_f_reinsert"],
                                                  r["phi_c_v_c_uncertainty"] / r["phi_c_v_c"]))
    criterion = f"change of W/(ρ_p φ_c v_c π R²) over the apertures, from its weighted line in 1/R, ≤ {F.TREND_TOLERANCE:g} of its mean"
    out = [_row("2a", "W / (ρ_p φ_c v_c π R²) is the same for every aperture (R is the only length scale)", "Fig. 2b",
                "relative change across R of W_f/(ρ_p φ_c v_c π R²) (reinsert runs; φ_c over r ≤ R/4, v_c the "
                "fitted amplitude)", F.no_trend([1 / r["R"] for r in rows], scaled, scaled_err, F.TREND_TOLERANCE,
                                                criterion, "1/R"), names)]

    def flux(get):  # 2π ∫ ρ V_z r dr = 2π ∫ P_z r dr through z = 0, downward positive
        at = orifice_profile(get("density") * get("velocity_z"))
        return -2 * math.pi * np.trapezoid(at.values * at["r"].values, at["r"].values)

    closure = [block_estimate(flux, ds)[:2] for ds in datasets]
    criterion = (f"|2π ∫ ρ V_z r dr (z = 0) / W_f − 1| ≤ {F.CLOSURE_TOLERANCE:g} for every aperture "
                 f"(reinsert runs; Holm across the apertures)")
    result = F.relative_agreement([c[0] for c in closure], [c[1] for c in closure], [r["W_f_reinsert"] for r in rows],
                                  [r["W_f_reinsert_uncertainty"] for r in rows], F.CLOSURE_TOLERANCE, criterion,
                                  _dof(blocks))
    out.append(_row("2b", "the fields carry the flow rate (closure; the paper's φ_c v_c π R² presumes it)", "Fig. 2b",
                    "2π ρ_p ∫ φ V_z r dr at the orifice over W_f − 1, aperture of largest size", result, names))

    residual = [r["velocity_residual"] for r in rows]
    residual_err = [r["velocity_residual_uncertainty"] for r in rows]
    worst = int(np.nanargmax(residual)) if rows else 0
    criterion = (f"rms of −v_z(r) about A s(r) (s: √(1 − (r/R)²) smoothed by the kernel) for r/R ≤ {F.PROFILE_EDGE:g}, "
                 f"over A, ≤ {F.PROFILE_TOLERANCE:g} for every aperture")
    result = F.tolerance_row(residual[worst], residual_err[worst], residual, residual_err, F.PROFILE_TOLERANCE,
                             criterion, _dof(blocks), per_aperture=residual, amplitude=[r["v_c"] for r in rows]) \
        if rows else F.unmeasurable(criterion, "no velocity profile at the orifice")
    out.append(_row("3a", "v_z(r)/v_z(0) follows √(1 − (r/R)²)", "Fig. 5b", "largest relative rms residual", result,
                    names))
    out += [_row(number, finding, figure, quantity, _collapse(results, rows, datasets, name), names)
            for number, finding, figure, quantity, name in (
                ("3b", "v_z(r)/v_z(0) against r/R collapses", "Fig. 5b", "rms over r/R ≤ 0.8 of the spread across R of "
                 "−v_z(r)/v_c", "velocity_z"),
                ("3c", "φ(r)/φ(0) against r/R collapses", "Fig. 4b", "rms over r/R ≤ 0.8 of the spread across R of "
                 "φ(r)/φ_c", "solid_fraction"))]
    mean_diameter = 2 * float(np.mean(results.species_radius))
    out.append(_row("3d", "v_z(0) ∝ √R (up to Beverloo's empty annulus)", "Fig. 5 (text)",
                    "k in v_z(0) = a √(g (R − k d/2)), d the mean diameter (free exponent n beside it)",
                    F.empty_annulus([r["R"] for r in rows], [r["v_c"] for r in rows],
                                    [r["v_c_uncertainty"] for r in rows], mean_diameter, results.gravity), names))
    bev = t.get("beverloo")
    result = F.beverloo_ranges(bev["C"], bev["C_uncertainty"], bev["k"], bev["k_uncertainty"]) if bev else \
        F.beverloo_ranges(math.nan, math.nan, math.nan, math.nan)
    out.append(_row("3e", "W = C ρ_b √g (D − k d)^{5/2} (Beverloo)", "§1 (the correlation the paper explains)",
                    "C (k beside it)", result, bev["apertures"] if bev else []))
    out.append(_axis_monotonic(results))
    return out


def _collapse(results: SweepResults, rows: list[dict], datasets: list, name: str) -> dict:
    """Orifice profiles over their centre value (v_c: the fitted amplitude; φ_c: over r ≤ R/4)
    against r/R ≤ 0.8 collapse: :func:`F.spread_across`, σ from the blocks."""
    criterion = f"rms over r/R ≤ {F.PROFILE_EDGE:g} of the spread across R ≤ {F.COLLAPSE_TOLERANCE:g}"
    if len(rows) < 2:
        return F.unmeasurable(criterion, f"{len(rows)} aperture(s), 2 needed")
    x = np.linspace(0, F.PROFILE_EDGE, CURVE_POINTS)
    radii = [r["R"] for r in rows]
    sigmas = [kernel_sigma(ds.attrs) for ds in datasets]

    def spread(*gets):
        curves = []
        for get, R, sigma in zip(gets, radii, sigmas):
            f = orifice_profile(get(name))
            r = f["r"].values
            centre = sqrt_profile_fit(r, f.values, R, sigma, F.PROFILE_EDGE)["amplitude"] if name == "velocity_z" \
                else float(axis_band(f, R))
            curves.append(np.interp(x, r / R, f.values / centre))
        return F.spread_across(curves)

    value, sigma, blocks = block_estimate(spread, *datasets)
    return F.smallness(float(value), float(sigma), F.COLLAPSE_TOLERANCE, criterion, _dof(blocks))


def _axis_monotonic(results: SweepResults) -> dict:
    """Row 3f (Fig. 3): φ rises and −v_z falls with the height on the axis (r ≤ R/4), from the
    orifice to the bulk top, reference aperture, coarsest width (the paper's 2 r_b)."""
    a, w = results.main_aperture, results.coarse_width
    ds = results.fields_of(a, w)
    criterion = (f"no step between grid rows the wrong way (Holm over the steps, α = {F.ALPHA:g}), and the change "
                 f"from the orifice to the bulk top shown the right way, for φ and for v_z")
    finding, quantity = "φ and v_z change monotonically with the height (φ rises, −v_z falls)", \
        f"largest step the wrong way, in σ, R = {a:g} r_b, w = {w:g} r_b"
    if ds is None:
        return _row("3f", finding, "Fig. 3", quantity, F.unmeasurable(criterion, "no fields"))
    R, top = results.radius(a), results.bulk_top(a)

    def steps(get):
        parts = []
        for name in ("solid_fraction", "velocity_z"):  # both rise with z (v_z < 0 goes to 0)
            _, y = _rows(axis_band(get(name), R), 0.0, top)
            parts += [np.diff(y), [y[-1] - y[0]]]
        return np.concatenate(parts)

    value, sigma, blocks = block_estimate(steps, ds)
    n = (value.size - 2) // 2
    tests = [F.monotonic(value[k:k + n], sigma[k:k + n], value[k + n], sigma[k + n], _dof(blocks))
             for k in (0, n + 1)]
    verdict = F.combine(*(test["verdict"] for test in tests))
    result = F.outcome(max(test["largest_wrong_step_sigma"] for test in tests), math.nan, criterion, verdict,
                       f"{F.NO_UNCERTAINTY}, or the change over the axis is not resolved",
                       solid_fraction=tests[0], velocity_z=tests[1])
    return _row("3f", finding, "Fig. 3", quantity, result, [a])


def _contact_findings(results: SweepResults, rows: list[dict]) -> list[dict]:
    """Row 4: the contact pressure on the axis (r ≤ R/4): monotonic and vanishing over
    0 ≤ z ≤ 2R, the same in the bulk for every R, collapsed against z/R near the outlet."""
    names = [r["aperture"] for r in rows]
    datasets = _fine(results, rows)
    criterion = (f"no rise of p_c toward the outlet between grid rows (Holm over the steps, α = {F.ALPHA:g}), "
                 f"p_c(2R) > p_c(0) shown, and p_c(0) ≤ {F.VANISHING:g} max p_c, for every aperture")
    per_aperture, verdicts = {}, []
    for r, ds in zip(rows, datasets):
        R = r["R"]

        def profile(get):
            _, p = _rows(axis_band(get("contact_pressure"), R), 0.0, 2 * R)
            return np.r_[np.diff(p), p[-1] - p[0], p[0] / p.max()]

        value, sigma, blocks = block_estimate(profile, ds)
        steps = F.monotonic(value[:-2], sigma[:-2], value[-2], sigma[-2], _dof(blocks))
        vanish = F.within(value[-1], sigma[-1], F.VANISHING, _dof(blocks))
        verdicts += [steps["verdict"], vanish["verdict"]]
        per_aperture[str(r["aperture"])] = {**steps, "outlet_ratio": float(value[-1]),
                                            "outlet_ratio_uncertainty": float(sigma[-1])}
    if rows:
        worst = max(per_aperture.values(), key=lambda v: v["outlet_ratio"])
        first = F.outcome(worst["outlet_ratio"], worst["outlet_ratio_uncertainty"], criterion, F.combine(*verdicts),
                          f"{F.NO_UNCERTAINTY}, or the profile is not resolved", per_aperture=per_aperture,
                          region="0 ≤ z ≤ 2R on the axis, where the flow converges onto the orifice")
    else:
        first = F.unmeasurable(criterion, "no fields")
    out = [_row("4a", "the contact pressure decreases monotonically toward the outlet and vanishes there", "Fig. 6",
                "largest p_c(0)/max p_c over 0 ≤ z ≤ 2R (steps the wrong way beside it)", first, names)]
    z_low = BULK_HEIGHT * max((r["R"] for r in rows), default=math.nan)
    z_high = min((results.bulk_top(a) for a in names), default=math.nan)
    criterion = (f"change of the mean p_c over {BULK_HEIGHT:g} R_max ≤ z ≤ the lowest bulk top, from its weighted line "
                 f"in R, ≤ {F.PRESSURE_SPREAD_TOLERANCE:g} of its mean")
    if z_high > z_low:
        bulk = [block_estimate(lambda get: float(_rows(axis_band(get("contact_pressure"), r["R"]), z_low, z_high)[1]
                                                 .mean()), ds)[:2] for r, ds in zip(rows, datasets)]
        result = F.no_trend([r["R"] for r in rows], [b[0] for b in bulk], [b[1] for b in bulk],
                            F.PRESSURE_SPREAD_TOLERANCE, criterion, "R")
        result["window"] = [z_low, z_high]
    else:
        result = F.unmeasurable(criterion, f"no bed between {BULK_HEIGHT:g} R_max and the bulk top")
    out.append(_row("4b", "the contact pressure is nearly independent of R (in the bulk)", "Fig. 6 (text)",
                    "relative change across R of the bulk p_c on the axis", result, names))
    out.append(_row("4c", "near the outlet the contact pressure scales with R", "Fig. 6 (R the only length scale)",
                    "rms over z/R ≤ 2 of the spread across R of p_c(z)/p_c(2R)",
                    _axis_collapse(rows, datasets, "contact_pressure", 2.0, F.PRESSURE_SPREAD_TOLERANCE,
                                   lambda z, p, R: float(np.interp(2 * R, z, p)), log=False), names))
    return out


def _axis_collapse(rows, datasets, name: str, upto: float, tolerance: float, reference, log: bool,
                   tops=None) -> dict:
    """Axis profiles (r ≤ R/4) over ``reference``(z, p, R) against z/R ≤ ``upto`` collapse: the rms
    of their spread across R (of the logarithms with ``log``), σ from the blocks."""
    variable = "ln " if log else ""
    criterion = f"rms over 0 ≤ z/R ≤ {upto:.3g} of the spread across R of {variable}the normalised profile ≤ {tolerance:g}"
    if len(rows) < 2:
        return F.unmeasurable(criterion, f"{len(rows)} aperture(s), 2 needed")
    x = np.linspace(0, upto, CURVE_POINTS)
    radii = [r["R"] for r in rows]
    tops = tops or [math.inf] * len(rows)

    def spread(*gets):
        curves = []
        for get, R, top in zip(gets, radii, tops):
            z, p = _rows(axis_band(get(name), R), 0.0, top)
            curves.append(np.interp(x, z / R, p / reference(z, p, R)))
        return F.spread_across(curves, log=log)

    value, sigma, blocks = block_estimate(spread, *datasets)
    return F.smallness(float(value), float(sigma), tolerance, criterion, _dof(blocks))


def _kinetic_findings(results: SweepResults, rows: list[dict]) -> list[dict]:
    """Row 5: the kinetic pressure on the axis (r ≤ R/4, finest width unless said): collapse
    against z/R, exponential growth above h_c, h_c ∝ R, h_c under w and per species, p_k ≪ p_c,
    and the free fall below h_c."""
    names = [r["aperture"] for r in rows]
    datasets = _fine(results, rows)
    fine = results.fine_width
    heights = transition_heights(results)
    h_c = [heights[(a, fine)][0] for a in names]
    h_c_err = [heights[(a, fine)][1] for a in names]
    tops = [results.bulk_top(a) for a in names]
    upto = min([2.0] + [top / r["R"] for top, r in zip(tops, rows)])
    collapse = _axis_collapse(rows, datasets, "kinetic_pressure", upto, F.LOG_COLLAPSE_TOLERANCE,
                              lambda z, p, R: peak(z, p)[1], log=True, tops=tops)
    out = [_row("5a", "the kinetic pressure on the axis against z/R collapses", "Fig. 8",
                f"rms over z/R ≤ {upto:.3g} of the spread across R of ln(p_k/p_k(h_c)), p_k(h_c) the fitted peak",
                collapse, names)]

    growth, growth_err, r2 = [], [], []
    for r, ds, h, top in zip(rows, datasets, h_c, tops):
        low, high = h + 0.25 * r["R"], min(h + 3 * r["R"], top)

        def fit(get, R=r["R"], low=low, high=high):
            z, p = _rows(axis_band(get("kinetic_pressure"), R), low, high)
            g = F.exponential_growth(z, p, low, high)
            return [g["decay_length"] / R, g["r2"]]

        value, sigma, _ = block_estimate(fit, ds)
        growth.append(float(value[0]))
        growth_err.append(float(sigma[0]))
        r2.append(float(value[1]))
    criterion = (f"ln p_k linear from h_c + R/4 to h_c + 3R (or the bulk top): r² ≥ {F.LINEAR_R2:g} for every R, and "
                 f"the change of λ/R across R, from its weighted line in R, ≤ {F.DECAY_TOLERANCE:g} of its mean")
    result = F.no_trend([r["R"] for r in rows], growth, growth_err, F.DECAY_TOLERANCE, criterion, "R")
    linear = all(np.isfinite(r2)) and min(r2, default=0.0) >= F.LINEAR_R2
    result["verdict"] = F.combine(result["verdict"], F.HOLDS if linear else F.FAILS)
    if result["verdict"] != F.UNMEASURABLE:
        result.pop("reason", None)
    result.update(r2=r2, decay_length_over_R=growth)
    out.append(_row("5b", "the kinetic pressure grows exponentially toward the outlet, over a length ∝ R",
                    "Fig. 8 (inset)", "relative change across R of λ/R (p_k ∝ e^(−z/λ) above h_c; r² beside it)",
                    result, names))
    mean_diameter = 2 * float(np.mean(results.species_radius))
    criterion = ("intercept b of the weighted line h_c = a R + b within one mean diameter (|b| ≤ d) and slope a > 0 "
                 f"(α = {F.ALPHA:g}); σ(h_c) from a block bootstrap")
    result = F.proportional([r["R"] for r in rows], h_c, h_c_err, mean_diameter, criterion)
    result["h_c_over_R"] = [h / r["R"] for h, r in zip(h_c, rows)]
    out.append(_row("5c", "the kinetic pressure peaks at h_c(R), h_c ∝ R", "Fig. 8",
                    "b/d in h_c = a R + b (a beside it)", result, names))
    out += [_width_invariance(results, heights), _species_transition(results)]
    ratios = [block_estimate(lambda get, top=top: _kinetic_over_contact(get, top), ds)
              for ds, top in zip(datasets, tops)]
    criterion = f"max p_k / max p_c over 0 ≤ z ≤ the bulk top ≤ {F.KINETIC_TO_CONTACT:g} for every aperture"
    worst = int(np.argmax([v for v, _, _ in ratios])) if ratios else 0
    result = F.tolerance_row(ratios[worst][0], ratios[worst][1], [v for v, _, _ in ratios],
                             [s for _, s, _ in ratios], F.KINETIC_TO_CONTACT, criterion,
                             _dof(min(b for _, _, b in ratios)), per_aperture=[float(v) for v, _, _ in ratios]) \
        if ratios else F.unmeasurable(criterion, "no fields")
    out.append(_row("5f", "the kinetic pressure is orders of magnitude below the contact pressure", "Fig. 7 (text)",
                    "largest max p_k / max p_c", result, names))
    out.append(_free_fall(results, rows, datasets, h_c))
    return out


def _kinetic_over_contact(get, top: float) -> float:
    """max p_k / max p_c over the field for 0 ≤ z ≤ ``top``."""
    below = {name: get(name).sel(z=slice(0.0, top)) for name in ("kinetic_pressure", "contact_pressure")}
    return float(below["kinetic_pressure"].max() / below["contact_pressure"].max())


def _width_invariance(results: SweepResults, heights: dict) -> dict:
    """Row 5d (Fig. 9): h_c of every width against that of the finest, reference aperture."""
    a, fine, r_b = results.main_aperture, results.fine_width, results.big_radius
    by_width = {w: heights[(a, w)] for w in results.widths if (a, w) in heights and math.isfinite(heights[(a, w)][0])}
    criterion = "|h_c(w) − h_c(finest w)| ≤ 2 r_b (one largest diameter) for every width; σ from block bootstraps"
    quantity = f"largest |h_c(w) − h_c(w_min)| in r_b, R = {a:g} r_b"
    if len(by_width) < 2 or fine not in by_width:
        return _row("5d", "h_c does not depend on the coarse-graining width w", "Fig. 9", quantity,
                    F.unmeasurable(criterion, "fewer than two widths"))
    h0, dh0 = by_width[fine]
    d = np.array([h - h0 for w, (h, _) in by_width.items() if w != fine])
    sigma = np.array([math.hypot(dh, dh0) for w, (_, dh) in by_width.items() if w != fine])
    worst = int(np.argmax(np.abs(d)))
    result = F.tolerance_row(abs(d[worst]) / r_b, sigma[worst] / r_b, d, sigma, 2 * r_b, criterion,
                             h_c_over_R={str(w): h / results.radius(a) for w, (h, _) in by_width.items()})
    return _row("5d", "h_c does not depend on the coarse-graining width w", "Fig. 9", quantity, result, [a])


def _species_transition(results: SweepResults) -> dict:
    """Row 5e (Fig. 10, abstract): h_c of every species' partial and cumulative kinetic pressure
    against that of the total, reference aperture, finest width; σ of the differences from one
    block bootstrap (they share the snapshots)."""
    a = results.main_aperture
    ds = results.fields_of(a, results.fine_width)
    criterion = ("|h_c(p_j) − h_c(p_k)| and |h_c(cumulative_j) − h_c(p_k)| ≤ 2 r_b for every species "
                 f"(Holm across them, α = {F.ALPHA:g}); σ from a block bootstrap")
    finding = "the transition height h_c is the same for every species' partial and cumulative kinetic pressure"
    quantity = f"largest difference of h_c from the total's, in r_b, R = {a:g} r_b"
    if ds is None or "partial_kinetic_pressure" not in ds:
        return _row("5e", finding, "Fig. 10", quantity, F.unmeasurable(criterion, "no per-species fields"))
    R, top, z = results.radius(a), results.bulk_top(a), ds["z"].values
    smallest = int(np.argmin(results.species_radius))  # its cumulative pressure is the total

    def differences(get):
        total = transition_height(z, axis_band(get("kinetic_pressure"), R).values, 0.0, top)
        heights = [transition_height(z, p, 0.0, top) for name in ("partial_kinetic_pressure",
                                                                  "cumulative_kinetic_pressure")
                   for j, p in enumerate(axis_band(get(name), R).values)
                   if not (name.startswith("cumulative") and j == smallest)]
        return np.array(heights) - total

    d, sigma, _ = bootstrap_estimate(differences, near_axis(ds, R))
    if not np.isfinite(d).any():
        return _row("5e", finding, "Fig. 10", quantity, F.unmeasurable(criterion, "no maximum on the axis"))
    worst = int(np.nanargmax(np.abs(d)))
    result = F.tolerance_row(abs(d[worst]) / results.big_radius, sigma[worst] / results.big_radius, d, sigma,
                             2 * results.big_radius, criterion, differences_over_r_b=(d / results.big_radius).tolist())
    return _row("5e", finding, "Fig. 10", quantity, result, [a])


def _free_fall(results: SweepResults, rows: list[dict], datasets: list, h_c: list[float]) -> dict:
    """Row 5g: below h_c the grains fall freely: on the axis (r ≤ R/4) the mean-field acceleration
    a = −d(V_z²/2)/dz (V_z dV_z/dz, V_r = 0 on the axis) from a line through V_z²/2 over
    0 ≤ z ≤ h_c, against g."""
    criterion = f"|a/g − 1| ≤ {F.FREE_FALL_TOLERANCE:g} for every aperture, a = −d(V_z²/2)/dz over 0 ≤ z ≤ h_c"
    deviation, sigma, blocks = [], [], 0
    for r, ds, h in zip(rows, datasets, h_c):
        def acceleration(get, R=r["R"], h=h):
            z, v = _rows(axis_band(get("velocity_z"), R), 0.0, h)
            return -np.polyfit(z, v**2 / 2, 1)[0] / results.gravity - 1 if z.size >= 3 else math.nan

        value, error, blocks = block_estimate(acceleration, ds)
        deviation.append(float(value))
        sigma.append(float(error))
    names = [r["aperture"] for r in rows]
    finding = "below h_c the grains fall freely (V_z dV_z/dz ≈ g on the axis)"
    if not rows:
        return _row("5g", finding, "§3 (text)", "", F.unmeasurable(criterion, "no fields"))
    worst = int(np.nanargmax(np.abs(deviation))) if np.isfinite(deviation).any() else 0
    result = F.tolerance_row(deviation[worst] + 1, sigma[worst], deviation, sigma, F.FREE_FALL_TOLERANCE, criterion,
                             _dof(blocks), a_over_g=[d + 1 for d in deviation])
    return _row("5g", finding, "§3 (text)", "a/g of largest |a/g − 1| over the apertures", result, names)


def _species_findings(results: SweepResults, rows: list[dict]) -> list[dict]:
    """Row 6, on the axis (r ≤ R/4): the partial kinetic pressure against the species' radius
    (means over 0 ≤ z ≤ 2R, reference aperture), h_m in both readings for every aperture, h_m
    against R, and φ_j ∝ r_j³."""
    a = results.main_aperture
    ds = results.fields_of(a, results.fine_width)
    numbers = ("6a", "6b", "6c", "6d", "6e", "6f")
    if ds is None or "partial_kinetic_pressure" not in ds:
        return [_row(n, "the species' partial kinetic pressures and solid fractions", "Figs. 10-12", "",
                     F.unmeasurable("needs the per-species fields", "no per-species fields")) for n in numbers]
    R, radius = results.radius(a), results.species_radius

    def slopes(get):
        p = _rows(axis_band(get("partial_kinetic_pressure"), R), 0.0, 2 * R)[1].mean(axis=-1)
        phi = _rows(axis_band(get("partial_solid_fraction"), R), 0.0, 2 * R)[1].mean(axis=-1)
        return [F.log_slope(radius, p), F.log_slope(radius, p / phi)]

    value, sigma, blocks = block_estimate(slopes, ds)
    out = []
    for number, finding, figure, k, sign, name in (
            ("6a", "the partial kinetic pressure is larger for bigger particles", "Fig. 11", 0, 1, "p_j"),
            ("6b", "the partial kinetic pressure per solid fraction is larger for smaller particles", "Fig. 12", 1, -1,
             "p_j/φ_j")):
        criterion = f"slope of ln {name} against ln r_j {'>' if sign > 0 else '<'} 0 at α = {F.ALPHA:g} (one-sided)"
        verdict = F.signed(sign * value[k], sigma[k], _dof(blocks))
        out.append(_row(number, finding, figure, f"slope of ln {name} against ln r_j, means over 0 ≤ z ≤ 2R on the "
                        f"axis, R = {a:g} r_b", F.outcome(value[k], sigma[k], criterion, verdict), [a]))
    out += _equal_species(results, rows)

    def cube(get):
        phi = _rows(axis_band(get("partial_solid_fraction"), R), 0.0, results.bulk_top(a))[1].mean(axis=-1)
        return F.log_slope(radius, phi) - 3

    d, error, blocks = block_estimate(cube, ds)
    criterion = f"|n − 3| ≤ {F.CUBE_TOLERANCE:g} in φ_j ∝ r_jⁿ (means over the axis from the orifice to the bulk top)"
    out.append(_row("6f", "φ_j ∝ r_j³ (no segregation)", "Fig. 12 (text)", f"n in φ_j ∝ r_jⁿ, R = {a:g} r_b",
                    F.tolerance_row(float(d) + 3, float(error), d, error, F.CUBE_TOLERANCE, criterion, _dof(blocks)),
                    [a]))
    return out


def _equal_species(results: SweepResults, rows: list[dict]) -> list[dict]:
    """Rows 6c-6e (Fig. 11b, Fig. 12): h_m, the lowest height above which every species' value is
    within 25 % of their mean up to the bulk top, of p_j (Fig. 11b's reading) and of p_j/φ_j, for
    every aperture, with σ from a block bootstrap; and h_m against R. Not measurable at an
    aperture where the values' median relative uncertainty over the upper half of the axis
    exceeds the tolerance (there, equal within 25 % cannot be told from noise)."""
    readings = {"p_j": lambda get, R: axis_band(get("partial_kinetic_pressure"), R),
                "p_j/φ_j": lambda get, R: axis_band(get("partial_kinetic_pressure"), R)
                / axis_band(get("partial_solid_fraction"), R)}
    per_reading = {name: {} for name in readings}
    for r in rows:
        ds = results.fields_of(r["aperture"], results.fine_width)
        if "partial_kinetic_pressure" not in ds:
            continue
        R, top = r["R"], results.bulk_top(r["aperture"])

        def heights(get, R=R, top=top):
            return [F.equal_above(*_rows(reading(get, R), 0.0, top)) for reading in readings.values()]

        h, sigma, _ = bootstrap_estimate(heights, near_axis(ds, R))
        sigma = np.maximum(sigma, float(ds["z"][1] - ds["z"][0]) / math.sqrt(12))  # h_m is a grid row: its rounding
        z, p = _rows(axis_band(ds["partial_kinetic_pressure"], R), top / 2, top)
        with np.errstate(invalid="ignore", divide="ignore"):  # 0/0 where a species is absent: left out as NaN
            noise = float(np.nanmedian(_rows(axis_band(ds["partial_kinetic_pressure_uncertainty"], R), top / 2, top)[1]
                                       / np.abs(p))) if "partial_kinetic_pressure_uncertainty" in ds else math.nan
        for name, hm, dhm in zip(readings, h, sigma):
            verdict = F.UNMEASURABLE if not noise <= F.EQUAL_ACROSS_TYPES else F.HOLDS if math.isfinite(hm) else F.FAILS
            per_reading[name][r["aperture"]] = {"h_m": float(hm), "h_m_uncertainty": float(dhm), "h_m_over_R": hm / R,
                                                "relative_noise": noise, "verdict": verdict}
    out = []
    for number, name, figure in (("6c", "p_j", "Fig. 11b"), ("6d", "p_j/φ_j", "Fig. 12")):
        entries = per_reading[name]
        criterion = (f"an h_m below the bulk top above which every species' {name} is within {F.EQUAL_ACROSS_TYPES:g} of "
                     f"their mean, for every aperture")
        if entries:
            shown = results.main_aperture if results.main_aperture in entries else next(iter(entries))
            result = F.outcome(entries[shown]["h_m_over_R"], entries[shown]["h_m_uncertainty"] / results.radius(shown),
                               criterion, F.combine(*(e["verdict"] for e in entries.values())),
                               "the values' own uncertainty near the top exceeds the tolerance",
                               per_aperture={str(a): e for a, e in entries.items()})
        else:
            result = F.unmeasurable(criterion, "no per-species fields")
        out.append(_row(number, f"above a height h_m all species' {name} are equal", figure,
                        "h_m/R at the reference aperture (every aperture beside it)", result, list(entries)))
    entries = per_reading["p_j"]
    criterion = (f"change of h_m (p_j) over the apertures, from its weighted line in R, ≤ {F.H_M_TREND_TOLERANCE:g} "
                 f"of its mean; σ(h_m) from a block bootstrap")
    result = F.no_trend([results.radius(a) for a in entries], [e["h_m"] for e in entries.values()],
                        [e["h_m_uncertainty"] for e in entries.values()], F.H_M_TREND_TOLERANCE, criterion, "R")
    out.append(_row("6e", "h_m does not depend on the aperture R", "Fig. 11b (text)",
                    "relative change across R of h_m (p_j reading)", result, list(entries)))
    return out
