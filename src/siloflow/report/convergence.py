"""The convergence view of a validation study: every finding against the silo's size over sweeps.

Each sweep (a ``siloflow reproduce`` directory, or its collected copy, :mod:`.validation`) gives
``tables.json`` (the findings) and ``sweep.json`` (N, R_c, r_b, the apertures). A finding's
quantity is placed at the size x = R_c/R: per aperture where the row keeps a value and a standard
error for each aperture (1a, 1b, 1c, 2b, 3a, 4a, 6c, 6d), at the aperture its value comes from
where it is the largest of per-aperture values without their own errors (5f, 5g), and at the
reference aperture R_ref (the one standing for the paper's 12 r_b) otherwise (a fit or a spread
across the apertures, or a reading at R_ref).

**The paper's band** [low, high] of each row (:data:`TARGETS`) comes from its criterion in
:mod:`siloflow.analysis.findings`: the paper's value ± the tolerance where the paper gives a value
(φ_bulk = 0.60 ± 0.02; a relative difference 0 ± t; a/g = 1 ± 0.25; n = 3 ± 0.3), the criterion's
bound where the paper gives only a claim (a spread ≤ t, a sign > 0, Beverloo's usual ranges).
The excess of a value v over the band is e(v) = max(low − v, v − high, 0), in the quantity's units.

**The trend rule.** Of a row's points with a value and a standard error, take the one at the
smallest x and the one at the largest x (ties: the smaller σ); with Δ = e(v_large) − e(v_small)
and σ_Δ = √(σ_small² + σ_large²), z = Δ/σ_Δ. The trend is "toward the paper" when z ≤ −2
(:data:`TREND_SIGMA`), "away" when z ≥ 2 and "flat" otherwise; "–" when fewer than two sizes have
a value and a standard error, or the row has no numeric band (6c, 6d: the criterion is that an
h_m exists).

**The extrapolation**, for rows moving toward the paper whose value at the largest x is still
outside the band: the weighted straight line v = α u + β through every point, u = R/R_c = 1/x
(weights 1/σ², :func:`siloflow.analysis.findings.line_fit`, its covariance widened by χ²/dof when
that exceeds 1), meets the band's edge b that the values lie beyond at u* = (b − β)/α; the size
at crossing is x* = 1/u* with σ(x*) = σ(u*)/u*², σ(u*) by first-order propagation of the fit's
covariance. "not extrapolable" when the trend is not toward the paper, fewer than two sizes have
a value and σ, or the line meets the band only at u* ≤ 0 (beyond R_c/R → ∞). A row already inside
its band at the largest x is reported as passing there.
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import rc_context
from matplotlib.figure import Figure

from ..analysis import findings as F
from .html import STYLE, VERDICT_STYLE, _finite, _fmt, _table
from .stiffness import build_stiffness, split_by_stiffness, stiffness_html, stiffness_summary, sweep_material

TREND_SIGMA = 2.0  # |z| of the change of the excess from the smallest to the largest size
TOWARD, AWAY, FLAT, UNDECIDED = "toward the paper", "away", "flat", "–"
NOT_EXTRAPOLABLE, EXTRAPOLATED, PASSES = "not extrapolable", "extrapolated", "passes"
GROUPS = {"1": "flow rate and segregation", "2": "the orifice's scale", "3": "profiles at the orifice, Beverloo",
          "4": "contact pressure", "5": "kinetic pressure and h_c", "6": "the species"}
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


@dataclass(frozen=True)
class Target:
    """The paper's band [low, high] of a row's quantity (±inf for a one-sided bound), its value
    (None where the paper gives only a claim) and what it stands for."""
    low: float
    high: float
    paper: float | None
    text: str

    def excess(self, value: float) -> float:
        """max(low − v, v − high, 0): how far ``value`` lies outside the band (its units)."""
        return max(self.low - value, value - self.high, 0.0)


def _sym(tolerance: float, text: str, centre: float = 0.0) -> Target:
    return Target(centre - tolerance, centre + tolerance, centre, text)


TARGETS: dict[str, Target] = {
    "1a": _sym(F.FLOW_BALANCE_TOLERANCE, f"W_r = W_f within {F.FLOW_BALANCE_TOLERANCE:g}"),
    "1b": _sym(F.PHI_BULK_TOLERANCE, f"the paper's φ_bulk = {F.PHI_BULK_PAPER:g} ± {F.PHI_BULK_TOLERANCE:g}",
               F.PHI_BULK_PAPER),
    "1c": _sym(F.SEGREGATION_TOLERANCE, f"the bed's composition within {F.SEGREGATION_TOLERANCE:g}"),
    "2a": _sym(F.TREND_TOLERANCE, f"no change across R beyond {F.TREND_TOLERANCE:g}"),
    "2b": _sym(F.CLOSURE_TOLERANCE, f"closure within {F.CLOSURE_TOLERANCE:g}"),
    "3a": Target(0.0, F.PROFILE_TOLERANCE, 0.0, f"√(1 − (r/R)²) within {F.PROFILE_TOLERANCE:g}"),
    "3b": Target(0.0, F.COLLAPSE_TOLERANCE, 0.0, f"a collapse within {F.COLLAPSE_TOLERANCE:g}"),
    "3c": Target(0.0, F.COLLAPSE_TOLERANCE, 0.0, f"a collapse within {F.COLLAPSE_TOLERANCE:g}"),
    "3d": Target(*F.ANNULUS_RANGE, None, f"v_z(0) ∼ √R: {F.ANNULUS_RANGE[0]:g} ≤ k ≤ {F.ANNULUS_RANGE[1]:g}"),
    "3e": Target(0.5, 0.7, None, "Beverloo's usual 0.5 ≤ C ≤ 0.7"),
    "3f": Target(0.0, F.quantile(4), 0.0, f"no step the wrong way beyond q σ (q = {F.quantile(4):.3g}, five blocks)"),
    "4a": Target(0.0, F.VANISHING, 0.0, f"p_c(0) ≤ {F.VANISHING:g} max p_c"),
    "4b": _sym(F.PRESSURE_SPREAD_TOLERANCE, f"no change across R beyond {F.PRESSURE_SPREAD_TOLERANCE:g}"),
    "4c": Target(0.0, F.PRESSURE_SPREAD_TOLERANCE, 0.0, f"a collapse within {F.PRESSURE_SPREAD_TOLERANCE:g}"),
    "5a": Target(0.0, F.LOG_COLLAPSE_TOLERANCE, 0.0, f"a collapse within {F.LOG_COLLAPSE_TOLERANCE:g}"),
    "5b": _sym(F.DECAY_TOLERANCE, f"λ ∝ R: no change of λ/R beyond {F.DECAY_TOLERANCE:g}"),
    "5c": _sym(1.0, "h_c ∝ R: |b| ≤ d"),
    "5d": Target(0.0, 2.0, 0.0, "h_c independent of w within 2 r_b"),
    "5e": Target(0.0, 2.0, 0.0, "h_c the same for every species within 2 r_b"),
    "5f": Target(0.0, F.KINETIC_TO_CONTACT, None, f"\"several orders of magnitude\": ≤ {F.KINETIC_TO_CONTACT:g}"),
    "5g": _sym(F.FREE_FALL_TOLERANCE, f"free fall: a/g = 1 ± {F.FREE_FALL_TOLERANCE:g}", 1.0),
    "6a": Target(0.0, math.inf, None, "a positive slope"),
    "6b": Target(-math.inf, 0.0, None, "a negative slope"),
    "6e": _sym(F.H_M_TREND_TOLERANCE, f"no change across R beyond {F.H_M_TREND_TOLERANCE:g}"),
    "6f": _sym(F.CUBE_TOLERANCE, f"φ_j ∝ r_j³: n = 3 ± {F.CUBE_TOLERANCE:g}", 3.0),
}


# ------------------------------------------------------------------ sweeps
def _num(x) -> float:
    """A JSON number (None for NaN) as a float."""
    return math.nan if x is None else float(x)


@dataclass
class SweepTables:
    """What the convergence view reads of one sweep: its name, ``tables.json``, ``sweep.json`` and
    its material (:func:`siloflow.report.stiffness.sweep_material`; None where unknown)."""
    name: str
    directory: Path
    tables: dict
    manifest: dict
    material: dict | None = None

    @property
    def particles(self) -> int:
        return int(self.manifest["particles"])

    @property
    def big_radius(self) -> float:
        return float(self.manifest["big_radius"])

    @property
    def cylinder(self) -> float:
        """R_c/r_b."""
        return float(self.manifest["cylinder_radius"]) / self.big_radius

    @property
    def reference(self) -> float:
        """R_ref/r_b, the aperture standing for the paper's 12 r_b."""
        return float(self.manifest["reference_apertures"][0])

    def size(self, aperture: float) -> float:
        """x = R_c/R of an aperture given in r_b."""
        return self.cylinder / aperture

    def info(self) -> dict:
        return {"name": self.name, "particles": self.particles, "R_c_over_r_b": self.cylinder,
                "reference_aperture": self.reference, "R_c_over_R_reference": self.size(self.reference),
                "apertures": list(self.manifest["apertures"]),
                "R_c_over_R": [self.size(a) for a in self.manifest["apertures"]],
                "youngs_modulus": None if self.material is None else self.material.get("youngs_modulus")}


def load_sweep_tables(directory: str | Path, name: str | None = None) -> SweepTables:
    """A sweep's ``tables.json`` and ``sweep.json`` (a sweep directory or its collected copy)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"{directory} is not a directory")
    data = {}
    for file in ("tables.json", "sweep.json"):
        path = directory / file
        if not path.is_file():
            advice = "run siloflow reproduce there first" if file == "sweep.json" else \
                "run siloflow reproduce (or reproduce --report-only) there first"
            raise ValueError(f"{path} is missing: {advice}")
        try:
            data[file] = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"{path}: not valid JSON ({error})") from None
    tables, manifest = data["tables.json"], data["sweep.json"]
    for key in ("particles", "big_radius", "cylinder_radius", "apertures", "reference_apertures"):
        if key not in manifest:
            raise ValueError(f"{directory / 'sweep.json'} has no {key!r}")
    if not isinstance(tables.get("findings"), list):
        raise ValueError(f"{directory / 'tables.json'} has no findings table")
    return SweepTables(name or directory.resolve().name, directory, tables, manifest,
                       sweep_material(directory, manifest))


def ordered(sweeps: list[SweepTables]) -> list[SweepTables]:
    """Sweeps from the smallest silo to the largest: by R_c/r_b, then N, then name."""
    return sorted(sweeps, key=lambda s: (s.cylinder, s.particles, s.name))


# ------------------------------------------------------------------ points
def _aligned(value_key: str, error_key: str):
    def points(row, sweep):
        values, errors, apertures = row.get(value_key), row.get(error_key), row.get("apertures")
        if not (values and errors and apertures) or not len(values) == len(errors) == len(apertures):
            return None
        return [(a, _num(v), _num(e)) for a, v, e in zip(apertures, values, errors)]
    return points


def _from_apertures(key: str):
    """Per-aperture values from the sweep's own per-aperture table (``tables['apertures']``)."""
    def points(row, sweep):
        wanted = set(row.get("apertures") or [])
        out = [(r["aperture"], _num(r.get(key)), _num(r.get(f"{key}_uncertainty")))
               for r in sweep.tables.get("apertures", []) if r["aperture"] in wanted]
        return out or None
    return points


def _by_aperture(value_key: str, error_key: str, per_radius: bool = False):
    """From ``per_aperture`` {aperture: {...}}; ``per_radius``: the error is of h, the value h/R."""
    def points(row, sweep):
        entries = row.get("per_aperture")
        if not isinstance(entries, dict) or not entries:
            return None
        out = []
        for key, entry in entries.items():
            a = float(key)
            error = _num(entry.get(error_key))
            out.append((a, _num(entry.get(value_key)), error / (a * sweep.big_radius) if per_radius else error))
        return out
    return points


def _worst_species(row, sweep):
    """Row 1c: per aperture, the species of largest |d| (the row keeps species × apertures)."""
    d, s, apertures = row.get("relative_difference"), row.get("relative_uncertainty"), row.get("apertures")
    if not (d and s and apertures) or len(d) != len(s) or len(d) % len(apertures):
        return None
    species = len(d) // len(apertures)
    out = []
    for k, a in enumerate(apertures):
        part = [(_num(v), _num(e)) for v, e in zip(d[k * species:(k + 1) * species], s[k * species:(k + 1) * species])]
        v, e = max(part, key=lambda p: abs(p[0]) if math.isfinite(p[0]) else -1.0)
        out.append((a, v, e))
    return out


def _at_worst(key: str):
    """A row whose value is the largest of per-aperture values without their own σ: the value at
    the aperture it comes from."""
    def points(row, sweep):
        values, apertures = row.get(key), row.get("apertures")
        value = _num(row.get("value"))
        if not (isinstance(values, list) and apertures and len(values) == len(apertures)) or not math.isfinite(value):
            return None
        k = int(np.nanargmin([abs(_num(v) - value) for v in values]))
        return [(apertures[k], value, _num(row.get("uncertainty")))]
    return points


PER_APERTURE = {
    "1a": _aligned("relative_difference", "relative_uncertainty"),
    "1b": _from_apertures("phi_bulk"),
    "1c": _worst_species,
    "2b": _aligned("relative_difference", "relative_uncertainty"),
    "3a": _from_apertures("velocity_residual"),
    "4a": _by_aperture("outlet_ratio", "outlet_ratio_uncertainty"),
    "5f": _at_worst("per_aperture"),
    "5g": _at_worst("a_over_g"),
    "6c": _by_aperture("h_m_over_R", "h_m_uncertainty", per_radius=True),
    "6d": _by_aperture("h_m_over_R", "h_m_uncertainty", per_radius=True),
}


def row_points(row: dict, sweep: SweepTables) -> tuple[list[dict], str]:
    """The points of one findings row of one sweep, each {sweep, aperture, R_c_over_R, value,
    uncertainty}, and where they stand ("per aperture", "at the aperture of the largest value" or
    "at the reference aperture")."""
    number = row["number"]
    found = PER_APERTURE[number](row, sweep) if number in PER_APERTURE else None
    where = ("at the aperture of the largest value" if number in ("5f", "5g") else "per aperture") if found \
        else "at the reference aperture"
    if not found:
        found = [(sweep.reference, _num(row.get("value")), _num(row.get("uncertainty")))]
    points = [{"sweep": sweep.name, "aperture": float(a), "R_c_over_R": sweep.size(float(a)), "value": v,
               "uncertainty": e} for a, v, e in found]
    return points, where


# ------------------------------------------------------------------ the rule
def trend(points: list[dict], target: Target | None) -> dict:
    """The trend of a row over its points (module docstring): ``trend``, ``z``, and the two
    points compared (``smallest``, ``largest``, each with its ``excess``)."""
    if target is None:
        return {"trend": UNDECIDED, "reason": "no numeric band (the criterion is not a bound on the value)"}
    usable = [p for p in points if math.isfinite(p["value"]) and math.isfinite(p["uncertainty"])]
    if len({p["R_c_over_R"] for p in usable}) < 2:
        return {"trend": UNDECIDED, "reason": "fewer than two sizes with a value and its standard error"}
    small = min(usable, key=lambda p: (p["R_c_over_R"], p["uncertainty"]))
    large = min(usable, key=lambda p: (-p["R_c_over_R"], p["uncertainty"]))
    e_small, e_large = target.excess(small["value"]), target.excess(large["value"])
    delta, sigma = e_large - e_small, math.hypot(small["uncertainty"], large["uncertainty"])
    z = delta / sigma if sigma > 0 else 0.0 if delta == 0 else math.copysign(math.inf, delta)
    verdict = TOWARD if z <= -TREND_SIGMA else AWAY if z >= TREND_SIGMA else FLAT
    return {"trend": verdict, "z": z, "smallest": {**small, "excess": e_small},
            "largest": {**large, "excess": e_large}}


def extrapolate(points: list[dict], target: Target | None, decided: dict) -> dict:
    """Where a row moving toward the paper would enter its band (module docstring): ``status``
    ("extrapolated", "passes" or "not extrapolable"), ``R_c_over_R`` and its ``uncertainty``,
    the line's ``slope`` and ``intercept`` in u = R/R_c, the ``edge`` it crosses, or the ``reason``."""
    if decided["trend"] != TOWARD:
        why = decided.get("reason") or f"the trend is {decided['trend']}"
        return {"status": NOT_EXTRAPOLABLE, "reason": why}
    large = decided["largest"]
    if large["excess"] == 0:
        return {"status": PASSES, "R_c_over_R": large["R_c_over_R"],
                "reason": "inside the band at the largest size already"}
    usable = [p for p in points if math.isfinite(p["value"]) and math.isfinite(p["uncertainty"])
              and p["uncertainty"] > 0]
    u = np.array([1 / p["R_c_over_R"] for p in usable])
    if np.unique(u).size < 2:
        return {"status": NOT_EXTRAPOLABLE, "reason": "fewer than two sizes with a positive standard error"}
    slope, intercept, cov, reduced = F.line_fit(u, [p["value"] for p in usable], [p["uncertainty"] for p in usable])
    edge = target.high if large["value"] > target.high else target.low
    if slope == 0:
        return {"status": NOT_EXTRAPOLABLE, "reason": "the fitted line is flat"}
    crossing = (edge - intercept) / slope
    if not crossing > 0:
        return {"status": NOT_EXTRAPOLABLE, "reason": "the fitted line meets the band only beyond R_c/R → ∞",
                "slope": slope, "intercept": intercept, "edge": edge}
    grad = np.array([-(edge - intercept) / slope**2, -1 / slope])
    sigma_u = float(math.sqrt(max(grad @ cov @ grad, 0.0)))
    return {"status": EXTRAPOLATED, "R_c_over_R": 1 / crossing, "uncertainty": sigma_u / crossing**2,
            "slope": slope, "intercept": intercept, "edge": edge, "reduced_chi2": reduced}


# ------------------------------------------------------------------ the table
def build_convergence(sweeps: list[SweepTables]) -> dict:
    """The convergence table of ``sweeps``: the sweeps (smallest silo first), the rule, and one
    entry per findings row with its band, the row's value ± σ and verdict in each sweep, its
    points against R_c/R, the trend and the extrapolation; the stiffness check where some sweeps
    are stiffness variants of others (:mod:`.stiffness`: they are left out of the rows); and the
    summary in words."""
    if not sweeps:
        raise ValueError("no sweep to compare")
    names = [s.name for s in sweeps]
    if len(set(names)) != len(names):
        raise ValueError(f"two sweeps have the same name {next(n for n in names if names.count(n) > 1)!r}")
    sweeps, variants = split_by_stiffness(ordered(sweeps))
    sweeps = ordered(sweeps)
    numbers: list[str] = []
    for s in sweeps:
        numbers += [f["number"] for f in s.tables["findings"] if f["number"] not in numbers]
    rows = []
    for number in numbers:
        target = TARGETS.get(number)
        entry = {"number": number, "target": None if target is None else
                 {"low": target.low, "high": target.high, "paper": target.paper, "text": target.text},
                 "sizes": [], "points": []}
        for s in sweeps:
            row = next((f for f in s.tables["findings"] if f["number"] == number), None)
            if row is None:
                entry["sizes"].append({"sweep": s.name, "verdict": "absent"})
                continue
            entry.setdefault("finding", row["finding"])
            entry.setdefault("quantity", row["quantity"])
            points, where = row_points(row, s)
            entry["where"] = where
            entry["points"] += points
            entry["sizes"].append({"sweep": s.name, "R_c_over_R": s.size(s.reference), "value": _num(row.get("value")),
                                   "uncertainty": _num(row.get("uncertainty")), "verdict": row["verdict"],
                                   **({"reason": row["reason"]} if row.get("reason") else {})})
        entry["trend"] = trend(entry["points"], target)
        entry["extrapolation"] = extrapolate(entry["points"], target, entry["trend"])
        rows.append(entry)
    out = {"sweeps": [s.info() for s in sweeps], "rule": RULE, "rows": rows}
    out["summary"] = summary(out)
    if variants:
        out["stiffness"] = build_stiffness(sweeps, variants, row_points)
        out["summary"] += " " + stiffness_summary(out["stiffness"])
    return out


RULE = (f"x = R_c/R (per aperture, or at the reference aperture); the excess e = max(low − v, v − high, 0) of a "
        f"value over the paper's band; z = (e at the largest x − e at the smallest x)/√(σ² + σ²): toward the paper "
        f"when z ≤ −{TREND_SIGMA:g}, away when z ≥ {TREND_SIGMA:g}, else flat; a row moving toward the paper is "
        f"extrapolated by the weighted line of v against R/R_c to where it meets the band's edge")


def _size_text(sweep: dict) -> str:
    return f"{sweep['name']} (R_c = {sweep['R_c_over_r_b']:g} r_b, N = {sweep['particles']:,})"


def summary(table: dict) -> str:
    """One paragraph, from the table: what holds at the largest sweep (and from which sweep on),
    what does not, what cannot be decided there, and the trends with their extrapolations."""
    sweeps = table["sweeps"]
    largest = sweeps[-1]["name"]
    held, failed, open_ = [], [], []
    for row in table["rows"]:
        verdicts = [s["verdict"] for s in row["sizes"]]
        last = verdicts[-1]
        if last == "absent":  # a row the largest sweep's findings table does not have
            continue
        if last == F.HOLDS:
            k = len(verdicts) - 1
            while k > 0 and verdicts[k - 1] == F.HOLDS:
                k -= 1
            held.append((row["number"], sweeps[k]["name"]))
        elif last == F.FAILS:
            failed.append(row["number"])
        else:
            open_.append(row["number"])
    sizes = [x for s in sweeps for x in s["R_c_over_R"]]
    span = f"R_c/R = {min(sizes):.3g} to {max(sizes):.3g}"
    parts = [f"{len(sweeps)} sweeps, from {_size_text(sweeps[0])} to {_size_text(sweeps[-1])}, {span}."
             if len(sweeps) > 1 else f"One sweep, {_size_text(sweeps[0])}, {span}: the trends below come from its "
                                     "apertures alone, so R_c/R and R/r_b change together."]
    if held:
        since: dict[str, list[str]] = {}
        for number, name in held:
            since.setdefault(name, []).append(number)
        text = "; ".join(f"{', '.join(numbers)} from {name} on" if name != sweeps[0]["name"]
                         else f"{', '.join(numbers)} in every sweep" if len(sweeps) > 1 else ", ".join(numbers)
                         for name, numbers in since.items())
        parts.append(f"Reproduced in the largest sweep ({largest}): {text}.")
    else:
        parts.append(f"No finding holds in the largest sweep ({largest}).")
    parts.append(f"Not reproduced there (does not hold): {', '.join(failed)}." if failed else
                 "No finding is refuted there.")
    if open_:
        parts.append(f"Not measurable at that size: {', '.join(open_)}.")
    by_trend: dict[str, list[str]] = {}
    for row in table["rows"]:
        by_trend.setdefault(row["trend"]["trend"], []).append(row)
    if by_trend.get(TOWARD):
        items = []
        for row in by_trend[TOWARD]:
            x = row["extrapolation"]
            if x["status"] == EXTRAPOLATED:
                items.append(f"{row['number']} (would enter the band at R_c/R ≈ {x['R_c_over_R']:.3g} ± "
                             f"{x['uncertainty']:.2g})")
            elif x["status"] == PASSES:
                items.append(f"{row['number']} (inside it at R_c/R = {x['R_c_over_R']:.3g})")
            else:
                items.append(f"{row['number']} ({x['reason']})")
        parts.append(f"Moving toward the paper's band as R_c/R grows: {', '.join(items)}.")
    if by_trend.get(AWAY):
        parts.append(f"Moving away from it: {', '.join(r['number'] for r in by_trend[AWAY])}.")
    if by_trend.get(FLAT):
        parts.append(f"No significant change (within {TREND_SIGMA:g} σ): "
                     f"{', '.join(r['number'] for r in by_trend[FLAT])}.")
    if by_trend.get(UNDECIDED):
        parts.append(f"No trend can be read (too few sizes with a standard error, or no numeric band): "
                     f"{', '.join(r['number'] for r in by_trend[UNDECIDED])}.")
    return " ".join(parts)


def convergence_json(table: dict) -> str:
    """The table as JSON text (NaN as null), the same bytes for the same sweeps."""
    return json.dumps(_finite(table), indent=2, ensure_ascii=False) + "\n"


# ------------------------------------------------------------------ figures
def _colours(n: int):
    from matplotlib import colormaps
    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.05, 0.85, max(n, 1))]


def draw_row(ax, row: dict, sweeps: list[dict]) -> None:
    """One row's points against R_c/R (one marker and colour per sweep, ± σ) on ``ax``, with the
    paper's band shaded and its value dashed. Each sweep's errorbar is labelled with its name."""
    styles = {s["name"]: (c, MARKERS[k % len(MARKERS)]) for k, (s, c) in enumerate(zip(sweeps, _colours(len(sweeps))))}
    for s in sweeps:
        pts = [p for p in row["points"] if p["sweep"] == s["name"] and math.isfinite(p["value"])]
        if not pts:
            continue
        colour, marker = styles[s["name"]]
        x = [p["R_c_over_R"] for p in pts]
        y = [p["value"] for p in pts]
        err = [p["uncertainty"] if math.isfinite(p["uncertainty"]) else 0.0 for p in pts]
        ax.errorbar(x, y, yerr=err, fmt=marker, color=colour, ms=5, capsize=2, lw=1,
                    label=f"{s['name']}: R_c = {s['R_c_over_r_b']:g} r_b, N = {s['particles']:,}")
    target = row["target"]
    if target is not None:
        low, high = _num(target["low"]), _num(target["high"])
        y0, y1 = ax.get_ylim()
        y0, y1 = min(y0, low if math.isfinite(low) else y0), max(y1, high if math.isfinite(high) else y1)
        span = (y1 - y0) or 1.0
        band_low = low if math.isfinite(low) else y0 - span
        band_high = high if math.isfinite(high) else y1 + span
        ax.axhspan(band_low, band_high, color="tab:green", alpha=0.15, lw=0, label="the paper's band")
        if target["paper"] is not None:
            ax.axhline(target["paper"], color="tab:green", ls="--", lw=1, label="the paper's value")
        ax.set_ylim(y0 - 0.05 * span, y1 + 0.05 * span)
    extrapolation = row["extrapolation"]
    if extrapolation["status"] == EXTRAPOLATED:
        xs = np.linspace(min(p["R_c_over_R"] for p in row["points"]), extrapolation["R_c_over_R"], 50)
        ax.plot(xs, extrapolation["slope"] / xs + extrapolation["intercept"], color="0.4", ls=":", lw=1,
                label="weighted line in R/R_c")
    title = _wrap(f"{row['number']}: {row.get('finding', '')}", 55)
    ax.set_title("\n".join(title[:2]) + (" …" if len(title) > 2 else ""), fontsize=8, loc="left")
    ax.set_xlabel("R_c/R", fontsize=8)
    ax.set_ylabel("\n".join(_wrap(row.get("quantity", ""), 45)[:3]), fontsize=6)
    ax.tick_params(labelsize=7)


def _wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + ([line] if line else [])


def group_figure(table: dict, group: str) -> Figure:
    """The rows of one group (their number's first character) as panels of one figure."""
    rows = [r for r in table["rows"] if r["number"].startswith(group)]
    columns = min(3, max(len(rows), 1))
    lines = math.ceil(len(rows) / columns)
    fig = Figure(figsize=(4.0 * columns, 3.1 * lines + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(lines, columns, squeeze=False).ravel())
    for ax, row in zip(axes, rows):
        draw_row(ax, row, table["sweeps"])
    for ax in axes[len(rows):]:
        ax.set_axis_off()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(4, len(labels)), fontsize=7)
    fig.suptitle(f"Findings {group}: {GROUPS.get(group, '')}, against R_c/R", fontsize=10)
    return fig


def figure_groups(table: dict) -> list[str]:
    return list(dict.fromkeys(r["number"][:1] for r in table["rows"]))


def draw_convergence_figures(table: dict, directory: Path, write=None) -> dict[str, Path]:
    """Every group's figure as ``convergence_<group>.png`` and ``.svg`` under ``directory``;
    ``write(path, bytes)`` writes each file (default: a plain write)."""
    import io

    directory.mkdir(parents=True, exist_ok=True)
    drawn = {}
    for group in figure_groups(table):
        fig = group_figure(table, group)
        for suffix, metadata in (("png", {"Software": None}), ("svg", {"Date": None})):
            buffer = io.BytesIO()
            with rc_context({"svg.hashsalt": "siloflow"}):  # the same ids each time: no diff without a change
                fig.savefig(buffer, format=suffix, dpi=110, metadata=metadata)
            path = directory / f"convergence_{group}.{suffix}"
            (write or (lambda p, b: p.write_bytes(b)))(path, buffer.getvalue())
        drawn[group] = directory / f"convergence_{group}.png"
    return drawn


# ------------------------------------------------------------------ the page
def _band_text(target: dict | None) -> str:
    if target is None:
        return "–"
    low, high = _num(target["low"]), _num(target["high"])
    band = (f"≥ {low:.3g}" if not math.isfinite(high) else f"≤ {high:.3g}" if not math.isfinite(low)
            else f"[{low:.3g}, {high:.3g}]")
    return f"{band}: {html.escape(target['text'])}"


def _trend_text(row: dict) -> str:
    t, x = row["trend"], row["extrapolation"]
    text = html.escape(t["trend"]) + (f" (z = {t['z']:.2g})" if "z" in t and math.isfinite(t["z"]) else "")
    if x["status"] == EXTRAPOLATED:
        extra = f"enters the band at R_c/R ≈ {_fmt(x['R_c_over_R'], x['uncertainty'], 3)}"
    elif x["status"] == PASSES:
        extra = f"inside the band at R_c/R = {x['R_c_over_R']:.3g}"
    else:
        extra = f"not extrapolable: {x['reason']}"
    return text, html.escape(extra)


def convergence_html(table: dict, figures: dict[str, str], links: dict[str, str] | None = None) -> str:
    """The page: the summary paragraph, the table (each sweep's value ± σ and verdict, the trend,
    the extrapolation) and the figures (``figures``: group → relative path of its PNG);
    ``links``: sweep name → relative path of its report."""
    sweeps = table["sweeps"]
    links = links or {}
    head = ["", "finding", "quantity (where)", "the paper's band"]
    for s in sweeps:
        name = html.escape(s["name"])
        name = f"<a href='{html.escape(links[s['name']])}'>{name}</a>" if s["name"] in links else name
        head.append(f"{name}<br>R_c = {s['R_c_over_r_b']:g} r_b, N = {s['particles']:,}<br>"
                    f"R_c/R_ref = {s['R_c_over_R_reference']:.3g}")
    head += ["trend", "extrapolation"]
    body = []
    for row in table["rows"]:
        cells = [f"<a href='#figure-{row['number'][:1]}'>{row['number']}</a>", html.escape(row.get("finding", "")),
                 html.escape(row.get("quantity", "")) + f" <i>({html.escape(row.get('where', ''))})</i>",
                 _band_text(row["target"])]
        for size in row["sizes"]:
            if size["verdict"] == "absent":
                cells.append("–")
                continue
            style = VERDICT_STYLE.get(size["verdict"], "")
            reason = f" title='{html.escape(size['reason'])}'" if size.get("reason") else ""
            cells.append(f"{_fmt(size['value'], size['uncertainty'], 3)}<br><span class='{style}'{reason}>"
                         f"{html.escape(size['verdict'])}</span>")
        cells += list(_trend_text(row))
        body.append(cells)
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>siloflow validation: convergence</title>",
             f"<style>{STYLE} td:nth-child(5), td:nth-child(n+5) {{ text-align: left; }}</style></head><body>",
             "<h1>Convergence of the paper's findings with the silo's size</h1>",
             f"<p>{html.escape(table['summary'])}</p>",
             "<p>Each row's quantity is placed at x = R_c/R, per aperture where the row keeps a value and a "
             "standard error for each, else at the reference aperture (the one standing for the paper's 12 r_b). "
             f"The trend compares the excess over the paper's band at the largest x with that at the smallest, in "
             f"standard errors: {html.escape(table['rule'])}.</p>",
             _table(head, body), stiffness_html(table.get("stiffness", []), _fmt, _table), "<h2>Figures</h2>"]
    for group, path in figures.items():
        parts.append(f"<figure id='figure-{group}'><img alt='findings {group}' src='{html.escape(path)}'>"
                     f"<figcaption>Findings {group} ({html.escape(GROUPS.get(group, ''))}) against R_c/R: one marker "
                     "and colour per sweep (± one standard error), the paper's band shaded, its value dashed, the "
                     "extrapolating line dotted.</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)
