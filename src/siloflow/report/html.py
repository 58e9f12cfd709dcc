"""``report.html``: one self-contained page (figures embedded as PNG data) with the tables, the
plan, the run configuration and the versions; the figures also go to ``figures/`` as PNG and SVG
and the tables to ``tables.json``."""

from __future__ import annotations

import base64
import html
import json
import math
import os
import platform
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from ..analysis import findings as F
from ..io.durable import write_atomic
from ..io.rundir import RunDirectory
from .figures import CAPTIONS, FIGURES
from .results import SweepResults, load_results, tables

PACKAGES = ("siloflow", "numpy", "numba", "xarray", "h5py", "matplotlib", "dask", "distributed")

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.8em; }
.failed { color: #a00; }
.holds { color: #070; font-weight: bold; } .fails { color: #a00; font-weight: bold; } .unmeasurable { color: #666; }
td:nth-child(2), td:nth-child(3), td:nth-child(4), td:nth-child(6) { text-align: left; }
"""


def _fmt(value, uncertainty=None, digits=4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    text = f"{value:.{digits}g}"
    if uncertainty is not None and isinstance(uncertainty, float) and math.isfinite(uncertainty):
        text += f" ± {uncertainty:.2g}"
    return text


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def package_versions(names) -> dict:
    """The installed version of each named distribution ("not installed" where absent)."""
    out = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def _versions() -> dict:
    return {"python": platform.python_version(), "platform": platform.platform(), "cores": os.cpu_count(),
            **package_versions(PACKAGES)}


def draw_figures(results: SweepResults, directory: Path) -> dict[int, Path | str]:
    """Every figure as PNG and SVG under ``directory``; a figure that cannot be drawn (its runs
    failed) gives the error line instead of a path."""
    directory.mkdir(parents=True, exist_ok=True)
    drawn = {}
    for number, draw in FIGURES.items():
        try:
            fig = draw(results)
        except Exception as error:  # a missing run or field: the report says so, the others are drawn
            drawn[number] = f"{type(error).__name__}: {error}"
            continue
        for suffix in ("png", "svg"):
            fig.savefig(directory / f"figure_{number}.{suffix}", dpi=130)
        drawn[number] = directory / f"figure_{number}.png"
    return drawn


def _aperture_rows(t) -> str:
    header = ["R/r_b", "R (m)", "W_f (kg/s)", "W_r (kg/s)", "φ_bulk", "W_f reinsert (kg/s)", "φ_c (r ≤ R/4)",
              "v_c (m/s)", "rms(−v_z − v_c s)/v_c"]
    rows = [[f"{r['aperture']:g}", f"{r['R']:.4g}", _fmt(r["W_f"], r["W_f_uncertainty"]),
             _fmt(r["W_r"], r["W_r_uncertainty"]), _fmt(r["phi_bulk"], r["phi_bulk_uncertainty"], 3),
             _fmt(r["W_f_reinsert"], r["W_f_reinsert_uncertainty"]), _fmt(r["phi_c"], r["phi_c_uncertainty"], 3),
             _fmt(r["v_c"], r["v_c_uncertainty"], 3), _fmt(r["velocity_residual"], r["velocity_residual_uncertainty"], 2)]
            for r in t["apertures"]]
    return _table(header, rows)


def _fit_rows(t) -> str:
    parts = []
    b = t.get("beverloo")
    if b:
        parts.append(_table(["C", "k", "rms residual / σ", "ρ_b (kg/m³)", "d (m)", "apertures (r_b)"],
                            [[_fmt(b["C"], b["C_uncertainty"], 3), _fmt(b["k"], b["k_uncertainty"], 3),
                              _fmt(b["residual"], None, 2), _fmt(b["bulk_density"]), _fmt(b["particle_diameter"]),
                              ", ".join(f"{a:g}" for a in b["apertures"])]]))
    else:
        parts.append("<p>Beverloo fit: fewer than two apertures with a steady flow rate.</p>")
    s = t.get("sqrt_fit")
    if s:
        parts.append(_table(["a in v_z(0) = a √(gR)", "free exponent n in v_z(0) ∝ Rⁿ", "rms relative residual"],
                            [[_fmt(s["a"], s["a_uncertainty"], 3), _fmt(s["exponent"], None, 3),
                              _fmt(s["relative_residual"], None, 2)]]))
    return "".join(parts)


VERDICT_STYLE = {F.HOLDS: "holds", F.FAILS: "fails", F.UNMEASURABLE: "unmeasurable"}


def _findings_rows(t) -> str:
    rows = []
    for f in t["findings"]:
        verdict = html.escape(f["verdict"]) + (f" ({html.escape(f['reason'])})" if f.get("reason") else "")
        value = _fmt(f["value"], f["uncertainty"], 3)
        if "k" in f:  # Beverloo: C and k side by side
            value += f"; k = {_fmt(f['k'], f['k_uncertainty'], 3)}"
        rows.append([f["number"], html.escape(f["finding"]), html.escape(f["figure"]), html.escape(f["quantity"]), value,
                     html.escape(f["criterion"]), f"<span class='{VERDICT_STYLE[f['verdict']]}'>{verdict}</span>"])
    return _table(["", "finding (paper)", "evidence", "quantity", "value", "criterion", "verdict"], rows)


def _transition_rows(t) -> str:
    rows = [[f"{e['aperture']:g}", f"{e['width']:g}", _fmt(e["h_c"], e["h_c_uncertainty"], 3),
             _fmt(e["h_c_over_R"], e["h_c_over_R_uncertainty"], 3)]
            for e in t["transition"]]
    return _table(["R/r_b", "w/r_b", "h_c (m)", "h_c/R"], rows)


def _species_rows(results, t) -> str:
    rows = [[f"{e['radius'] / results.big_radius:.3f}", _fmt(e["phi_j"], None, 3), _fmt(e["p_j"], None, 3),
             _fmt(e["p_j_over_phi_j"], None, 3), _fmt(e["relative_to_largest"], None, 3)] for e in t["species"]]
    return _table(["r_j/r_b", "φ_j", "p_j (Pa)", "p_j/φ_j (Pa)", "relative to the largest"], rows)


def build_report(directory: str | Path, failed: dict | None = None) -> Path:
    """Draw the figures and write ``tables.json`` and ``report.html`` for the sweep in
    ``directory`` (``failed``: task name → error line, listed at the top)."""
    directory = Path(directory)
    results = load_results(directory)
    t = tables(results)
    (directory / "tables.json").write_text(json.dumps(_finite(t), indent=2) + "\n")
    drawn = draw_figures(results, directory / "figures")
    versions = _versions()
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>siloflow reproduction</title>"
             f"<style>{STYLE}</style></head><body>",
             "<h1>Polydisperse silo flow: reproduction of Rubio-Largo, Maza &amp; Hidalgo (2016)</h1>",
             f"<p>Sweep in <code>{html.escape(str(directory))}</code>, report written "
             f"{time.strftime('%Y-%m-%d %H:%M:%S')}. N = {results.manifest['particles']} particles, "
             f"R_c = {results.cylinder_radius / results.big_radius:g} r_b, r_b = {results.big_radius:g} m, "
             f"t_d = √(2 r_b/g) = {results.t_d:.4g} s; apertures standing for the paper's 12 r_b, 12 r_m, 12 r_s: "
             f"{', '.join(f'{a:g}' for a in results.reference_apertures)} r_b.</p>"]
    problems = dict(failed or {})
    problems.update({name: why for name, why in results.missing.items() if name not in problems})
    if problems:
        items = "".join(f"<li>{html.escape(k)}: {html.escape(v)}</li>" for k, v in problems.items())
        parts.append(f"<div class='failed'><h2>Not available</h2><ul>{items}</ul></div>")
    excluded = "".join(f"<li>R = {e['aperture']:g} r_b: {html.escape(e['reason'])}</li>" for e in t["excluded"])
    parts += ["<h2>The paper's findings</h2>",
              "<p>Each finding of the paper with the figure or passage it rests on, the quantity that tests it, its "
              "value (± its standard error where it has one), the criterion and the verdict. Axis quantities are means "
              "over r ≤ R/4; standard errors come from the fields' block averages (h_c and h_m: a block bootstrap). "
              f"Tests at α = {F.ALPHA:g}: a tolerance holds when every value is inside it at that level, fails when "
              "Holm's correction across the apertures (or species) still finds one outside. The criteria are in "
              "<code>siloflow.analysis.findings</code> and docs/reproduce.md.</p>",
              f"<p>Coarse-graining: {html.escape(t['conventions']['kernel'])}; kinetic stress: "
              f"{html.escape(t['conventions']['kinetic_stress'])}. Widths are given in r_b.</p>", _findings_rows(t),
              f"<p>Left out of every fit and finding:</p><ul>{excluded}</ul>" if excluded else "",
              "<h2>Flow rate and the orifice</h2>",
              "<p>W_f, W_r and φ_bulk: steady window of the remove-mode discharge (block averages); "
              "W_f reinsert: the long reinsert-mode discharge; φ_c (the mean over r ≤ R/4), v_c (the amplitude of "
              "−v_z(r) ≈ v_c s(r), s the √(1 − (r/R)²) profile smoothed by the kernel, fitted for r/R ≤ 0.8) and the "
              f"fit's residual: fields at z = 0 with w = {results.fine_width:g} r_b.</p>", _aperture_rows(t),
              "<h2>Fits</h2><p>Beverloo W = C ρ_b √g (D − k d)^{5/2} on the reinsert-mode W_f (D = 2R, d the mean "
              "diameter, ρ_b = ρ_p φ_bulk), and v_z(0) against √R.</p>", _fit_rows(t),
              "<h2>Transition height</h2><p>h_c: the maximum of the kinetic pressure on the axis (r ≤ R/4) above the "
              "orifice (parabolic refinement between grid rows), up to 8 r_b below the top of the dense bed on the axis; "
              "± the standard deviation of a block bootstrap.</p>",
              _transition_rows(t),
              f"<h2>Species on the axis</h2><p>Means over 0 ≤ z ≤ 2R on the axis (r ≤ R/4), R = {results.main_aperture:g} r_b, "
              f"w = {results.fine_width:g} r_b (Figs. 11, 12).</p>", _species_rows(results, t), "<h2>Figures</h2>"]
    for number, result in drawn.items():
        caption = html.escape(f"Fig. {number}. {CAPTIONS[number]}")
        if isinstance(result, Path):
            data = base64.b64encode(result.read_bytes()).decode()
            parts.append(f"<figure id='figure-{number}'><img alt='Fig. {number}' src='data:image/png;base64,{data}'>"
                         f"<figcaption>{caption}</figcaption></figure>")
        else:
            parts.append(f"<figure id='figure-{number}' class='failed'><p>Fig. {number} could not be drawn: "
                         f"{html.escape(result)}</p></figure>")
    parts += ["<h2>Plan</h2>", f"<pre>{html.escape((directory / 'plan.toml').read_text())}</pre>",
              "<h2>Run configuration (the settled bed)</h2>",
              f"<pre>{html.escape(_bed_config(directory))}</pre>",
              "<h2>Versions</h2>", _table(["", ""], [[html.escape(k), html.escape(str(v))] for k, v in versions.items()]),
              "</body></html>"]
    path = directory / "report.html"
    write_atomic(path, "\n".join(parts).encode())
    return path


def _finite(value):
    """``value`` with NaN and infinities as None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _bed_config(directory: Path) -> str:
    bed = RunDirectory(directory / "runs" / "bed")
    return bed.config_text() if bed.is_run else "(not written)"
