"""The convergence view of several sweeps and the validation folder (siloflow validate).

The sweeps here are built from tables.json-like data (and one small field file each): nothing is
simulated."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from siloflow.analysis import findings as F
from siloflow.cli import main
from siloflow.report import build_convergence, collected_sweeps, convergence_json, load_sweep_tables
from siloflow.report.convergence import (AWAY, EXTRAPOLATED, FLAT, NOT_EXTRAPOLABLE, PASSES, TOWARD, UNDECIDED,
                                         Target, extrapolate, group_figure, trend)

REPO = Path(__file__).resolve().parents[1]
R_B = 0.015625


# ------------------------------------------------------------------ the rule on constructed data
def _points(xs, values, sigmas):
    return [{"sweep": "s", "aperture": 1.0, "R_c_over_R": x, "value": v, "uncertainty": s}
            for x, v, s in zip(xs, values, sigmas)]


BAND = Target(-0.05, 0.05, 0.0, "0 ± 0.05")


@pytest.mark.parametrize("values, sigmas, expected", [
    ((0.35, 0.25, 0.15), (0.02, 0.02, 0.02), TOWARD),       # excess 0.30 → 0.10: z = −7
    ((0.10, 0.20, 0.30), (0.02, 0.02, 0.02), AWAY),          # excess 0.05 → 0.25: z = +7
    ((0.20, 0.30, 0.19), (0.05, 0.05, 0.05), FLAT),          # only the ends count: z = −0.14
    ((-0.40, -0.20, -0.08), (0.05, 0.05, 0.05), TOWARD),     # from below the band
    ((0.01, 0.02, 0.0), (0.01, 0.01, 0.01), FLAT),           # inside at both ends
    ((0.35, 0.25, 0.25), (0.02, 0.02, 0.05), FLAT),          # z = −0.1/√(0.02² + 0.05²) = −1.86: not significant
])
def test_the_trend_compares_the_excess_at_the_largest_size_with_the_smallest(values, sigmas, expected):
    points = _points((2.0, 3.0, 4.0), values, sigmas)
    result = trend(points, BAND)
    e = [BAND.excess(v) for v in values]
    z = (e[-1] - e[0]) / math.hypot(sigmas[0], sigmas[-1])
    assert result["z"] == pytest.approx(z)
    assert result["trend"] == expected
    assert result["smallest"]["R_c_over_R"] == 2.0 and result["largest"]["R_c_over_R"] == 4.0


def test_the_trend_needs_two_sizes_with_an_error_and_a_numeric_band():
    assert trend(_points((2.0, 2.0), (0.3, 0.1), (0.01, 0.01)), BAND)["trend"] == UNDECIDED
    assert trend(_points((2.0, 3.0), (0.3, 0.1), (0.01, math.nan)), BAND)["trend"] == UNDECIDED
    assert trend(_points((2.0, 3.0), (0.3, 0.1), (0.01, 0.01)), None)["trend"] == UNDECIDED
    one_sided = Target(0.0, math.inf, None, "> 0")
    assert trend(_points((2.0, 3.0), (-0.5, -0.1), (0.05, 0.05)), one_sided)["trend"] == TOWARD


def test_the_extrapolation_finds_where_a_known_line_meets_the_band():
    alpha, beta = 1.0, -0.1  # v = α R/R_c + β: enters 0 ± 0.05 at R/R_c = 0.15, R_c/R = 6.67
    xs = np.array([2.0, 2.5, 3.0, 4.0, 5.0])
    points = _points(xs, alpha / xs + beta, np.full(xs.size, 0.01))
    decided = trend(points, BAND)
    assert decided["trend"] == TOWARD
    result = extrapolate(points, BAND, decided)
    assert result["status"] == EXTRAPOLATED
    assert result["R_c_over_R"] == pytest.approx(1 / 0.15)
    assert result["slope"] == pytest.approx(alpha) and result["intercept"] == pytest.approx(beta)
    # σ(x*) by first order from the weighted fit's covariance
    u = 1 / xs
    (_, _), cov = np.polyfit(u, alpha * u + beta, 1, w=np.full(xs.size, 100.0), cov="unscaled")
    grad = np.array([-(0.05 - beta) / alpha**2, -1 / alpha])
    assert result["uncertainty"] == pytest.approx(math.sqrt(grad @ cov @ grad) / 0.15**2, rel=1e-6)
    # a line that levels off above the band never meets it
    never = _points(xs, alpha / xs + 0.1, np.full(xs.size, 0.01))
    assert extrapolate(never, BAND, trend(never, BAND))["status"] == NOT_EXTRAPOLABLE
    # flat and away: not extrapolable; inside the band at the largest size: passes there
    flat = _points(xs, np.full(xs.size, 0.3), np.full(xs.size, 0.01))
    assert extrapolate(flat, BAND, trend(flat, BAND)) == {"status": NOT_EXTRAPOLABLE, "reason": "the trend is flat"}
    inside = _points(xs, 0.5 / xs - 0.1, np.full(xs.size, 0.01))
    assert extrapolate(inside, BAND, trend(inside, BAND))["status"] == PASSES


# ------------------------------------------------------------------ fake sweeps
def _row(number, value, uncertainty, verdict, apertures, **detail):
    return {"number": number, "finding": f"finding {number}", "figure": "Fig. 0", "quantity": f"quantity {number}",
            "value": value, "uncertainty": uncertainty, "criterion": "a criterion", "verdict": verdict,
            **({"reason": "too noisy"} if verdict == F.UNMEASURABLE else {}), **detail, "apertures": apertures}


def _fields(path: Path, cylinder: float, scale: float) -> xr.Dataset:
    r = np.linspace(0.0, cylinder, 6)
    z = np.linspace(-0.03, 0.12, 9)
    rr, zz = np.meshgrid(r, z, indexing="ij")
    data = {"solid_fraction": 0.6 - 0.2 * np.exp(-zz / 0.05) * scale, "velocity_z": -(1 + rr) * scale,
            "kinetic_pressure": 10 * np.exp(-zz / 0.05), "contact_pressure": 100 * zz + 50}
    variables = {name: (("r", "z"), value) for name, value in data.items()}
    variables.update({f"{name}_uncertainty": (("r", "z"), 0.01 * np.abs(value) + 1e-3) for name, value in data.items()
                      if name != "velocity_z"})
    variables["velocity_uncertainty"] = (("r", "z", "i"), np.stack([np.full(rr.shape, 0.01 * k) for k in (1, 2, 3)],
                                                                   axis=-1))
    ds = xr.Dataset(variables, coords={"r": r, "z": z, "i": ["r", "theta", "z"]}, attrs={"siloflow_version": "0.1.0"})
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path, engine="h5netcdf")
    return ds


def make_sweep(root: Path, name: str, cylinder: float, particles: int, apertures: list[float], rows: list[dict],
               youngs_modulus: float | None = None):
    """A sweep directory as siloflow reproduce leaves it, minus the snapshots and most fields (its
    runs' config and resolved contact table only with ``youngs_modulus``: k_n = Y × 1e-3 m)."""
    d = root / name
    (d / "figures").mkdir(parents=True)
    manifest = {"apertures": apertures, "reference_apertures": [max(apertures)], "widths": [0.5],
                "big_radius": R_B, "cylinder_radius": cylinder * R_B, "particles": particles,
                "runs": [{"aperture": a, "mode": m, "path": f"runs/R{a:g}rb-{m}"} for a in apertures
                         for m in ("remove", "reinsert")],
                "fields": [{"aperture": a, "width": 0.5, "path": f"fields/R{a:g}rb-w0p5rb.nc"} for a in apertures]}
    (d / "sweep.json").write_text(json.dumps(manifest))
    (d / "plan.toml").write_text(f'preset = "tiny"\napertures = {apertures}\n')
    (d / "report.html").write_text("<html>report</html>")
    (d / "figures" / "figure_2.png").write_bytes(b"\x89PNG fake")
    (d / "figures" / "figure_2.svg").write_text("<svg/>")
    table = [{"aperture": a, "R": a * R_B, "clogged": "", "phi_bulk": 0.57 + 0.002 * cylinder,
              "phi_bulk_uncertainty": 0.002, "velocity_residual": 0.02, "velocity_residual_uncertainty": 0.005}
             for a in apertures]
    (d / "tables.json").write_text(json.dumps({"apertures": table, "findings": rows}))
    for a in apertures:
        for m in ("remove", "reinsert"):
            run = d / f"runs/R{a:g}rb-{m}"
            (run / "snapshots").mkdir(parents=True)
            (run / "summary.json").write_text(json.dumps({"flow": {}, "outlet_mode": m}))
            (run / "snapshots" / "big.h5").write_bytes(b"0" * 1000)
            if youngs_modulus is not None:
                (run / "config.toml").write_text(f"[material]\nyoungs_modulus = {youngs_modulus!r}\n")
                (run / "resolved.json").write_text(json.dumps({"contact": {"k_n": [[youngs_modulus * 1e-3]]},
                                                               "dt": 1e-6}))
        _fields(d / f"fields/R{a:g}rb-w0p5rb.nc", cylinder * R_B, a)
    return d


@pytest.fixture
def two_sweeps(tmp_path):
    """A small silo (R_c = 12 r_b) and a large one (24 r_b); row 3b moves toward its band, 4c away,
    1a is per aperture, 5g sits at its worst aperture, 6c has no numeric band, 9z is unknown."""
    small_a, large_a = [4.0, 6.0], [4.0, 8.0]
    small = [_row("1a", -0.2, 0.05, F.UNMEASURABLE, small_a, relative_difference=[-0.2, -0.1],
                  relative_uncertainty=[0.05, 0.04]),
             _row("1b", 0.594, 0.001, F.HOLDS, small_a),
             _row("3b", 0.2, 0.02, F.FAILS, [6.0]),
             _row("4c", 0.21, 0.02, F.UNMEASURABLE, [6.0]),
             _row("5g", 0.6, 0.05, F.FAILS, small_a, a_over_g=[0.6, 0.8]),
             _row("6c", 2.0, None, F.HOLDS, small_a, per_aperture={"4.0": {"h_m_over_R": 2.0, "h_m_uncertainty": 0.01},
                                                                   "6.0": {"h_m_over_R": None, "h_m_uncertainty": None}}),
             _row("9z", 1.0, 0.1, F.HOLDS, [6.0])]
    large = [_row("1a", -0.02, 0.01, F.HOLDS, large_a, relative_difference=[-0.03, -0.02],
                  relative_uncertainty=[0.01, 0.01]),
             _row("1b", 0.618, 0.001, F.HOLDS, large_a),
             _row("3b", 0.08, 0.01, F.FAILS, [8.0]),
             _row("4c", 0.6, 0.05, F.FAILS, [8.0]),
             _row("5g", 0.9, 0.02, F.HOLDS, large_a, a_over_g=[0.95, 0.9]),
             _row("6c", 1.5, 0.1, F.HOLDS, large_a, per_aperture={"4.0": {"h_m_over_R": 1.5, "h_m_uncertainty": 0.01},
                                                                  "8.0": {"h_m_over_R": 1.4, "h_m_uncertainty": 0.02}}),
             _row("9z", 1.2, 0.1, F.HOLDS, [8.0])]
    return (make_sweep(tmp_path / "sweeps", "big", 24.0, 24_000, large_a, large),
            make_sweep(tmp_path / "sweeps", "small", 12.0, 3_000, small_a, small))


def _rows(table):
    return {r["number"]: r for r in table["rows"]}


def test_the_convergence_table_places_each_row_at_its_sizes(two_sweeps):
    big, small = two_sweeps
    table = build_convergence([load_sweep_tables(big), load_sweep_tables(small)])
    assert [s["name"] for s in table["sweeps"]] == ["small", "big"]  # smallest silo first
    rows = _rows(table)
    # 1a per aperture: R_c/R of every aperture of both sweeps, with the row's own σ
    assert [(p["R_c_over_R"], p["value"], p["uncertainty"]) for p in rows["1a"]["points"]] == \
        [(3.0, -0.2, 0.05), (2.0, -0.1, 0.04), (6.0, -0.03, 0.01), (3.0, -0.02, 0.01)]
    assert rows["1a"]["where"] == "per aperture"
    # 1b from the per-aperture table; 3b at the reference aperture (the largest here)
    assert [p["value"] for p in rows["1b"]["points"]] == pytest.approx([0.594] * 2 + [0.618] * 2)
    assert [p["R_c_over_R"] for p in rows["3b"]["points"]] == [2.0, 3.0]
    # 5g at the aperture of its worst value; 6c: h_m's σ over R
    assert [p["aperture"] for p in rows["5g"]["points"]] == [4.0, 8.0]
    assert rows["6c"]["points"][-1]["uncertainty"] == pytest.approx(0.02 / (8.0 * R_B))
    assert [s["verdict"] for s in rows["3b"]["sizes"]] == [F.FAILS, F.FAILS]
    # the trends: 3b from excess 0.15 ± 0.02 to 0.03 ± 0.01; 4c from 0.01 to 0.4; 1a with smallest x
    # (−0.1 ± 0.04, excess 0.05) against largest (−0.03 ± 0.01, inside)
    assert rows["3b"]["trend"]["trend"] == TOWARD
    assert rows["3b"]["trend"]["z"] == pytest.approx(-0.12 / math.hypot(0.02, 0.01))
    assert rows["4c"]["trend"]["trend"] == AWAY
    assert rows["1a"]["trend"]["trend"] == FLAT
    assert rows["1b"]["trend"]["trend"] == FLAT  # 0.594 and 0.618: inside 0.60 ± 0.02 at both ends
    assert rows["6c"]["trend"]["trend"] == UNDECIDED and rows["9z"]["trend"]["trend"] == UNDECIDED
    # 3b's line through (R/R_c, v) = (1/2, 0.2) and (1/3, 0.08), slope 0.72, meets 0.05 at R/R_c = 0.21/0.72
    x = rows["3b"]["extrapolation"]
    assert x["status"] == EXTRAPOLATED and x["R_c_over_R"] == pytest.approx(0.72 / 0.21)
    assert rows["4c"]["extrapolation"]["status"] == NOT_EXTRAPOLABLE
    assert "3b" in table["summary"] and "from big on" in table["summary"]


def test_the_figures_draw_every_point_with_its_error_and_the_band(two_sweeps):
    table = build_convergence([load_sweep_tables(d) for d in two_sweeps])
    fig = group_figure(table, "3")
    ax = fig.axes[0]
    drawn = {c.get_label(): c for c in ax.containers}
    assert len(drawn) == 2
    small = next(c for label, c in drawn.items() if label.startswith("small"))
    assert list(small.lines[0].get_xdata()) == [2.0] and list(small.lines[0].get_ydata()) == [0.2]
    segment = small.lines[2][0].get_segments()[0]
    assert segment[0][1] == pytest.approx(0.18) and segment[1][1] == pytest.approx(0.22)
    band = [p for p in ax.patches if p.get_label() == "the paper's band"]
    assert band and band[0].get_y() == pytest.approx(0.0) and band[0].get_height() == pytest.approx(0.05)


def test_a_stiffer_copy_of_a_silo_is_a_stiffness_check_not_a_size(two_sweeps, tmp_path, capsys):
    """Two soft sweeps of two sizes and a stiff copy of the small one: the convergence rows hold the
    soft ones; the stiffness check compares the small silo at both moduli, with κ = k_n/(p d)."""
    root = tmp_path / "moduli"
    apertures = [4.0, 6.0]

    def rows(value_3b, sigma_3b, phi):
        return [_row("3b", value_3b, sigma_3b, F.FAILS, [6.0]), _row("1b", phi, 0.001, F.HOLDS, apertures)]

    soft = make_sweep(root, "soft", 12.0, 3_000, apertures, rows(0.2, 0.02, 0.594), youngs_modulus=1.2e8)
    stiff = make_sweep(root, "stiff", 12.0, 3_000, [6.0], rows(0.1, 0.02, 0.594), youngs_modulus=1.2e9)
    wide = make_sweep(root, "wide", 24.0, 24_000, apertures, rows(0.1, 0.01, 0.6), youngs_modulus=1.2e8)
    table = build_convergence([load_sweep_tables(d) for d in (stiff, wide, soft)])
    assert [s["name"] for s in table["sweeps"]] == ["soft", "wide"]
    assert {p["sweep"] for r in table["rows"] for p in r["points"]} == {"soft", "wide"}
    (check,) = table["stiffness"]
    assert [s["name"] for s in check["sweeps"]] == ["soft", "stiff"] and check["apertures"] == [6.0]
    # the fake fields' contact pressure is 100 z + 50 Pa: 50 Pa on the orifice plane
    for s, modulus in zip(check["sweeps"], (1.2e8, 1.2e9)):
        assert s["youngs_modulus"] == modulus and s["pressure"] == pytest.approx(50.0)
        assert s["kappa"] == pytest.approx(modulus * 1e-3 / (50.0 * 2 * R_B))
    by_number = {r["number"]: r for r in check["rows"]}
    soft_3b, stiff_3b = by_number["3b"]["values"]
    assert (soft_3b["value"], stiff_3b["value"]) == (0.2, 0.1)
    assert stiff_3b["z"] == pytest.approx(-0.1 / math.hypot(0.02, 0.02)) and stiff_3b["changed"]
    assert not by_number["1b"]["values"][1]["changed"]  # the same φ_bulk at both moduli
    assert "changed by ≥ 2 σ: 3b" in table["summary"] and "unchanged within 2 σ: 1b" in table["summary"]
    # collected: the material travels with the sweep, and the rebuild gives the same table
    out = tmp_path / "validation"
    code, _, err = _run(capsys, "validate", soft, stiff, wide, "--out", out)
    assert code == 0, err
    assert json.loads((out / "stiff" / "material.json").read_text())["normal_stiffness"] == pytest.approx(1.2e6)
    assert json.loads(convergence_json(build_convergence(collected_sweeps(out)))) == \
        json.loads((out / "convergence.json").read_text())
    assert "Stiffness check" in (out / "convergence.html").read_text()
    # without a base sweep of its silo, a sweep at another modulus is a size of its own
    alone = build_convergence([load_sweep_tables(d) for d in (stiff, wide)])
    assert [s["name"] for s in alone["sweeps"]] == ["stiff", "wide"] and "stiffness" not in alone


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_validate_collects_the_sweeps_and_a_rebuild_gives_the_same_table(two_sweeps, tmp_path, capsys):
    big, small = two_sweeps
    out = tmp_path / "validation"
    code, printed, err = _run(capsys, "validate", big, small, "--out", out)
    assert code == 0, err
    assert "3b" in printed
    for name, sweep in (("big", big), ("small", small)):
        folder = out / name
        assert not (out / name / "figures").exists()  # report.html holds them
        for file in ("tables.json", "report.html", "plan.toml", "sweep.json"):
            assert (folder / file).read_bytes() == (sweep / file).read_bytes(), file
        assert sorted(p.relative_to(folder).as_posix() for p in folder.glob("runs/*/summary.json")) == \
            sorted(p.relative_to(sweep).as_posix() for p in sweep.glob("runs/*/summary.json"))
        assert not list(folder.rglob("*.nc")) and not list(folder.rglob("*.h5"))
        provenance = json.loads((folder / "provenance.json").read_text())
        assert provenance["commands"]["reproduce"] == f"siloflow reproduce --plan {name}/plan.toml --out {name}"
        assert provenance["commands"]["collect"].startswith("siloflow validate ")
        assert {"python", "siloflow", "numpy", "numba", "git"} <= set(provenance["collected_with"])
        # the profiles are the field file's r = 0 column and its z = 0 row, with their errors
        with xr.open_dataset(sweep / "fields/R4rb-w0p5rb.nc", engine="h5netcdf") as ds:
            axis = np.genfromtxt(folder / "profiles/R4rb-w0p5rb-axis.csv", delimiter=",", names=True)
            assert np.allclose(axis["z"], ds["z"].values, rtol=1e-6)
            assert np.allclose(axis["solid_fraction"], ds["solid_fraction"].isel(r=0).values, rtol=1e-6)
            assert np.allclose(axis["velocity_z_uncertainty"], ds["velocity_uncertainty"].sel(i="z").isel(r=0), rtol=1e-6)
            orifice = np.genfromtxt(folder / "profiles/R4rb-w0p5rb-orifice.csv", delimiter=",", names=True)
            assert np.allclose(orifice["contact_pressure"], ds["contact_pressure"].interp(z=0.0).values, rtol=1e-6)
    assert json.loads((out / "validation.json").read_text()) == {"sweeps": ["big", "small"]}
    for group in ("1", "3", "4", "5", "6", "9"):
        for suffix in ("png", "svg"):
            path = out / "figures" / f"convergence_{group}.{suffix}"
            assert path.stat().st_size > 1000, path
    page = (out / "convergence.html").read_text()
    assert "figures/convergence_3.png" in page and "big/report.html" in page
    committed = (out / "convergence.json").read_bytes()
    assert json.loads(committed)["summary"] in page.replace("&#x27;", "'")
    code, _, err = _run(capsys, "validate", "--rebuild", out)
    assert code == 0, err
    assert (out / "convergence.json").read_bytes() == committed
    # and the rebuild reads the collected tables: a change there changes the table
    tables = json.loads((out / "small" / "tables.json").read_text())
    tables["findings"][2]["value"] = 0.3
    (out / "small" / "tables.json").write_text(json.dumps(tables))
    assert _run(capsys, "validate", "--rebuild", out)[0] == 0
    assert (out / "convergence.json").read_bytes() != committed


def test_validate_refuses_bad_input_and_leaves_what_is_not_its_own(two_sweeps, tmp_path, capsys):
    big, small = two_sweeps
    out = tmp_path / "validation"
    code, _, err = _run(capsys, "validate", tmp_path / "nowhere", "--out", out)
    assert code == 2 and "nowhere is not a directory" in err and err.count("\n") == 1 and not out.exists()
    (tmp_path / "empty").mkdir()
    code, _, err = _run(capsys, "validate", tmp_path / "empty", "--out", out)
    assert code == 2 and "empty/tables.json is missing" in err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    code, _, err = _run(capsys, "validate", big, "--out", foreign)
    assert code == 2 and f"--out {foreign} holds files but no validation.json" in err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    (tmp_path / "file").write_text("x")
    code, _, err = _run(capsys, "validate", big, "--out", tmp_path / "file")
    assert code == 2 and "is not a directory" in err and (tmp_path / "file").read_text() == "x"
    assert _run(capsys, "validate", big, "--out", out)[0] == 0
    summary = out / "big" / "runs" / "R4rb-remove" / "summary.json"
    summary.write_text("{}")
    code, _, err = _run(capsys, "validate", big, "--out", out)
    assert code == 2 and f"--out {out / 'big'} holds a collected sweep; pass --force" in err
    assert summary.read_text() == "{}"
    assert _run(capsys, "validate", big, small, "--out", out, "--force")[0] == 0
    assert summary.read_bytes() == (big / "runs/R4rb-remove/summary.json").read_bytes()
    assert json.loads((out / "validation.json").read_text()) == {"sweeps": ["big", "small"]}
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    other = tmp_path / "other"
    (other / "big").mkdir(parents=True)
    (other / "validation.json").write_text('{"sweeps": []}')
    (other / "big" / "mine.txt").write_text("mine")
    code, _, err = _run(capsys, "validate", big, "--out", other, "--force")
    assert code == 2 and f"--out {other / 'big'} exists and is not a collected sweep" in err
    assert sorted(p.name for p in (other / "big").iterdir()) == ["mine.txt"]
    code, _, err = _run(capsys, "validate", "--rebuild", foreign)
    assert code == 2 and "has no validation.json" in err
    code, _, err = _run(capsys, "validate", big, "--rebuild", out)
    assert code == 2 and "--rebuild" in err
    code, _, err = _run(capsys, "validate")
    assert code == 2 and "SWEEP_DIR" in err
    (out / "convergence.json").unlink()
    (out / "convergence.json").mkdir()
    code, _, err = _run(capsys, "validate", "--rebuild", out)
    assert code == 2 and "convergence.json is a directory" in err


def test_the_committed_validation_folder_rebuilds_to_its_committed_table():
    folder = REPO / "docs" / "validation"
    committed = folder / "convergence.json"
    if not committed.is_file():
        pytest.skip("no docs/validation/convergence.json in this checkout")
    rebuilt = json.loads(convergence_json(build_convergence(collected_sweeps(folder))))
    _same(rebuilt, json.loads(committed.read_text()), "convergence.json")


def _same(a, b, where: str) -> None:
    """Value for value: numbers to 1e-9 relative (a fit's last digits may differ between BLAS
    builds), everything else exactly."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and sorted(a) == sorted(b), where
        for key in b:
            _same(a[key], b[key], f"{where}.{key}")
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{k}]")
    elif isinstance(b, float) and not isinstance(b, bool):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-300), where
    else:
        assert a == b, where
