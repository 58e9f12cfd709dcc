"""The stiffness check: one silo and aperture at several Young's moduli.

The particles of a run at the paper's Y = 120 GPa are too stiff to simulate for long on a CPU, so
the sizes of a validation study run softer; which findings depend on that is shown by the same
silo at several moduli. Two collected sweeps are **stiffness variants** of each other when they
have the same silo (N, R_c, r_b) and different Young's moduli. The convergence view compares
sizes at one stiffness, the folder's most common modulus (the softest where two are as common):
its sweeps are the *base*; each other sweep is compared here with the base sweep of its silo, at
the apertures both ran.

**The stiffness number** κ = k_n/(p d): k_n (N/m) the normal spring constant of two big particles
(the linear model's k_n of the run's resolved contact table), d = 2 r_b, and p (Pa) the largest
time-averaged contact pressure on the plane of the orifice, z = 0 (its profile across the orifice
and the floor, at the reference aperture and the widest kernel collected). κ is the inverse of
the typical overlap per diameter, δ/d ~ 1/κ: the paper's particles are about a thousand times
stiffer than the soft runs at the same pressure.

**A change with stiffness**, per row: z = (v − v_base)/√(σ² + σ_base²) between a variant's value
and the base's at the same aperture; |z| ≥ :data:`CHANGE_SIGMA` counts as a dependence on the
stiffness.
"""

from __future__ import annotations

import csv
import html
import json
import math
import tomllib
from collections import Counter
from pathlib import Path

CHANGE_SIGMA = 2.0
MATERIAL_FILE = "material.json"


def _json_file(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def sweep_material(directory: str | Path, manifest: dict) -> dict | None:
    """The material of a sweep: its collected ``material.json``, or else read from its first run
    that has a ``config.toml`` and ``resolved.json``: {youngs_modulus (Pa), contact_model,
    normal_stiffness (N/m, two big particles), time_step (s)}. None when neither is there."""
    directory = Path(directory)
    collected = _json_file(directory / MATERIAL_FILE)
    if isinstance(collected, dict) and "youngs_modulus" in collected:
        return collected
    for run in manifest.get("runs", []):
        run_dir = directory / run["path"]
        resolved = _json_file(run_dir / "resolved.json")
        try:
            config = tomllib.loads((run_dir / "config.toml").read_text())
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
            continue
        material = config.get("material", {})
        if not isinstance(resolved, dict) or "youngs_modulus" not in material:
            continue
        k_n = (resolved.get("contact") or {}).get("k_n")
        return {"youngs_modulus": float(material["youngs_modulus"]),
                "contact_model": material.get("contact_model", "linear"),
                "normal_stiffness": float(k_n[0][0]) if k_n else None,
                "time_step": resolved.get("dt")}
    return None


def _modulus(sweep) -> float | None:
    return None if sweep.material is None else sweep.material.get("youngs_modulus")


def _silo(sweep) -> tuple:
    return sweep.particles, round(sweep.cylinder, 6), sweep.big_radius


def split_by_stiffness(sweeps: list) -> tuple[list, list]:
    """(base, variants): the sweeps at the folder's most common Young's modulus (the softest of
    the most common; sweeps whose modulus is unknown count as base) and the others that have a
    base sweep of the same silo. A sweep at another modulus with no base sweep of its silo stays
    in the base: it is a size of its own."""
    counts = Counter(y for y in map(_modulus, sweeps) if y is not None)
    if len(counts) < 2:
        return list(sweeps), []
    most = max(counts.values())
    base_modulus = min(y for y, c in counts.items() if c == most)
    base = [s for s in sweeps if _modulus(s) in (None, base_modulus)]
    silos = {_silo(s) for s in base}
    variants = [s for s in sweeps if s not in base and _silo(s) in silos]
    base += [s for s in sweeps if s not in base and s not in variants]
    return base, variants


def _orifice_contact_pressure(sweep, entry: dict) -> list[float]:
    """The contact pressure across the plane z = 0 of one field file: from its collected profile,
    or else from the field file itself (a sweep directory); [] when neither is readable."""
    profile = sweep.directory / "profiles" / f"{Path(entry['path']).stem}-orifice.csv"
    try:
        with profile.open(newline="") as file:
            return [float(row["contact_pressure"]) for row in csv.DictReader(file) if row.get("contact_pressure")]
    except (OSError, KeyError, ValueError):
        pass
    import xarray as xr

    try:
        with xr.open_dataset(sweep.directory / entry["path"], engine="h5netcdf") as ds:
            return [float(v) for v in ds["contact_pressure"].interp(z=0.0).values]
    except (OSError, KeyError, ValueError):
        return []


def _largest_contact_pressure(sweep) -> float | None:
    """p of κ: the largest contact pressure on the orifice plane at the reference aperture, with
    the widest kernel there (None where no such field was made)."""
    entries = [f for f in sweep.manifest.get("fields", []) if float(f["aperture"]) == sweep.reference]
    for entry in sorted(entries, key=lambda f: -float(f["width"])):
        values = [v for v in _orifice_contact_pressure(sweep, entry) if math.isfinite(v)]
        if values:
            return max(values)
    return None


def stiffness_number(sweep) -> dict:
    """{youngs_modulus, normal_stiffness, pressure, kappa} of a sweep (None where unknown)."""
    material = sweep.material or {}
    k_n, p = material.get("normal_stiffness"), _largest_contact_pressure(sweep)
    kappa = k_n / (p * 2 * sweep.big_radius) if k_n and p and p > 0 else None
    return {"youngs_modulus": material.get("youngs_modulus"), "normal_stiffness": k_n, "pressure": p, "kappa": kappa}


def _point_at(points: list[dict], aperture: float) -> dict | None:
    return next((p for p in points if p["aperture"] == aperture), None)


def build_stiffness(base: list, variants: list, points_of) -> list[dict]:
    """One entry per silo that has variants: its sweeps (base first, then by modulus) with κ, the
    apertures every one of them ran, and per findings row and aperture each sweep's value ± σ
    and verdict, with z against the base and whether it changed (module docstring).
    ``points_of(row, sweep)`` → (points, where): a row's values per aperture
    (:func:`siloflow.report.convergence.row_points`)."""
    out = []
    for reference in base:
        group = [s for s in variants if _silo(s) == _silo(reference)]
        if not group:
            continue
        group = [reference] + sorted(group, key=lambda s: (_modulus(s) or 0.0, s.name))
        apertures = sorted(set.intersection(*(set(map(float, s.manifest["apertures"])) for s in group)))
        numbers = list(dict.fromkeys(f["number"] for s in group for f in s.tables["findings"]))
        rows = []
        for number in numbers:
            found = {s.name: next((f for f in s.tables["findings"] if f["number"] == number), None) for s in group}
            first = next(f for f in found.values() if f is not None)
            for aperture in apertures:
                values = []
                for s in group:
                    row = found[s.name]
                    point = None if row is None else _point_at(points_of(row, s)[0], aperture)
                    values.append({"sweep": s.name, "value": math.nan if point is None else point["value"],
                                   "uncertainty": math.nan if point is None else point["uncertainty"],
                                   "verdict": "absent" if row is None else row["verdict"]})
                if all(not math.isfinite(v["value"]) for v in values):
                    continue
                base_value = values[0]
                for v in values[1:]:
                    sigma = math.hypot(v["uncertainty"], base_value["uncertainty"])
                    delta = v["value"] - base_value["value"]
                    v["z"] = delta / sigma if sigma > 0 else math.nan
                    v["changed"] = bool(math.isfinite(v["z"]) and abs(v["z"]) >= CHANGE_SIGMA)
                rows.append({"number": number, "finding": first["finding"], "quantity": first["quantity"],
                             "aperture": aperture, "values": values})
        out.append({"silo": {"particles": reference.particles, "R_c_over_r_b": reference.cylinder},
                    "apertures": apertures,
                    "sweeps": [{"name": s.name, **stiffness_number(s)} for s in group], "rows": rows})
    return out


def stiffness_summary(checks: list[dict]) -> str:
    """One sentence per silo: which rows changed with the stiffness and which did not."""
    parts = []
    for check in checks:
        moduli = ", ".join(_modulus_text(s["youngs_modulus"]) for s in check["sweeps"])
        changed = sorted({r["number"] for r in check["rows"] if any(v.get("changed") for v in r["values"][1:])})
        compared = sorted({r["number"] for r in check["rows"]
                           if any(math.isfinite(v.get("z", math.nan)) for v in r["values"][1:])})
        same = [n for n in compared if n not in changed]
        parts.append(f"Stiffness check (R_c = {check['silo']['R_c_over_r_b']:g} r_b, Y = {moduli}): "
                     + (f"changed by ≥ {CHANGE_SIGMA:g} σ: {', '.join(changed)}; " if changed else
                        "no row changed by 2 σ or more; ")
                     + (f"unchanged within {CHANGE_SIGMA:g} σ: {', '.join(same)}." if same else
                        "no other row could be compared."))
    return " ".join(parts)


def _modulus_text(y) -> str:
    if y is None:
        return "?"
    return f"{y / 1e9:g} GPa" if y >= 1e9 else f"{y / 1e6:g} MPa"


def _value_text(v: dict, fmt) -> str:
    text = fmt(v["value"], v["uncertainty"], 3)
    if "z" in v and math.isfinite(v["z"]):
        text += f"<br>z = {v['z']:.2g}" + (" <b>changed</b>" if v["changed"] else "")
    return text


def stiffness_html(checks: list[dict], fmt, table) -> str:
    """The stiffness section of the convergence page (``fmt``, ``table``: the report's value
    formatter and table builder)."""
    if not checks:
        return ""
    parts = ["<h2 id='stiffness'>Stiffness check</h2>",
             f"<p>The same silo and aperture at several Young's moduli. κ = k_n/(p d) with k_n the normal "
             f"spring constant of two big particles, p the largest contact pressure on the orifice plane and "
             f"d = 2 r_b. z: the change from the base sweep in standard errors; |z| ≥ {CHANGE_SIGMA:g} is marked "
             "changed.</p>"]
    for check in checks:
        head = ["", "finding", "quantity", "R/r_b"]
        for s in check["sweeps"]:
            kappa = "–" if s["kappa"] is None else f"{s['kappa']:.3g}"
            head.append(f"{html.escape(s['name'])}<br>Y = {_modulus_text(s['youngs_modulus'])}<br>κ = {kappa}")
        body = [[r["number"], html.escape(r["finding"]), html.escape(r["quantity"]), f"{r['aperture']:g}"]
                + [_value_text(v, fmt) for v in r["values"]] for r in check["rows"]]
        parts += [f"<h3>R_c = {check['silo']['R_c_over_r_b']:g} r_b, N = {check['silo']['particles']:,}</h3>",
                  table(head, body)]
    return "\n".join(parts)
