"""`siloflow reproduce` end to end on a reduced plan: a sweep killed and continued, branched
discharges equal to the full protocol, figures that draw the fields, tables and the report."""

import html
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from siloflow.analysis import findings as F
from siloflow.analysis import read_table
from siloflow.analysis.paper import axis_band, kernel_sigma, orifice_profile, sqrt_profile_fit
from siloflow.experiments import RunError, SiloRun
from siloflow.io import read_snapshot
from siloflow.report import FIGURES, load_results, tables
from siloflow.reproduce import PLANS, PlanError, fields_name, make_plan, run_name

R_B = 1 / 64
PLAN = """
preset = "tiny"
reference_aperture = 4.0
apertures = [3.5, 4.0]
remove_apertures = [4.0]
widths = [0.5, 1.0]
remove_duration = 0.25
reinsert_duration = 0.3
snapshot_interval = 0.05

[run]
seed = 5

[run.particles]
count = 300

[run.silo]
cylinder_radius = 0.109375

[run.protocol]
settle_threshold = 1e-4
settle_criterion = "packing"
clog_time = 2.0

[run.material]
youngs_modulus = 1.2e7
"""


def _reproduce(plan_path, out, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "siloflow.cli", "reproduce", "--plan", str(plan_path),
                             "--out", str(out), "--workers", "2"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True, **kwargs)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """The reduced sweep, killed with SIGKILL once its first discharge has finished, then run again."""
    root = tmp_path_factory.mktemp("reproduce")
    plan_path = root / "plan.toml"
    plan_path.write_text(PLAN)
    out = root / "out"
    first = _reproduce(plan_path, out)
    deadline = time.monotonic() + 600
    finished = []
    while not finished and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.5)
        finished = [p.parent for p in (out / "runs").glob("R*/summary.json")]
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    assert finished, "no discharge finished before the first sweep ended:\n" + first.stdout.read()
    before = {p.name: ((p / "summary.json").stat().st_mtime_ns, (p / "log.txt").read_text()) for p in finished}
    second = _reproduce(plan_path, out)
    output, _ = second.communicate(timeout=900)
    assert second.returncode == 0, output
    return {"out": out, "plan": make_plan(path=plan_path), "plan_path": plan_path, "finished_first": before,
            "output": output, "results": load_results(out)}


def test_a_killed_sweep_continues_without_redoing_finished_runs(sweep):
    out = sweep["out"]
    for name, (mtime, log) in sweep["finished_first"].items():
        assert (out / "runs" / name / "summary.json").stat().st_mtime_ns == mtime
        assert (out / "runs" / name / "log.txt").read_text() == log  # not run again
        assert f"{name}: already done" in sweep["output"]
    assert "bed: already done" in sweep["output"]
    plan = sweep["plan"]
    assert plan.discharges() == [(3.5, "reinsert"), (4.0, "reinsert"), (4.0, "remove")]
    assert not (out / "runs" / run_name(3.5, "remove")).exists()
    for a, mode in plan.discharges():
        log = (out / "runs" / run_name(a, mode) / "log.txt").read_text()
        assert log.count("branched from the settled bed") == 1
        assert (out / "runs" / run_name(a, mode) / "summary.json").exists()
    settling = json.loads((out / "runs" / run_name(4.0, "remove") / "summary.json").read_text())["settling"]
    assert [s["settled"] and s["criterion"] in ("packing", "energy") for s in settling.values()] == [True, True]
    for a, w in plan.field_tasks():
        assert (out / "fields" / fields_name(a, w)).exists()
    for number in FIGURES:
        for suffix in ("png", "svg"):
            assert (out / "figures" / f"figure_{number}.{suffix}").stat().st_size > 1000
    assert (out / "report.html").exists()


def test_a_branched_discharge_is_the_full_protocol_with_that_orifice(sweep, tmp_path):
    """One settled bed serves every aperture: its branch repeats, bit for bit, a run that settles
    its own bed with the orifice of the branch."""
    plan = sweep["plan"]
    config = plan.discharge_config(plan.apertures[-1], "remove")
    SiloRun.create(config, tmp_path / "full").run()
    branched = sweep["out"] / "runs" / run_name(plan.apertures[-1], "remove")
    assert (tmp_path / "full" / "flow.csv").read_text() == (branched / "flow.csv").read_text()
    assert (tmp_path / "full" / "settling.csv").read_text() == (branched / "settling.csv").read_text()


def test_a_branch_from_a_bed_of_another_configuration_is_refused(sweep, tmp_path):
    plan = sweep["plan"]
    other = make_plan(path=sweep["plan_path"], run={"particles": {"count": 301}}).discharge_config(4.0, "remove")
    with pytest.raises(RunError, match="particles.count = 300.*301"):
        SiloRun.branch(sweep["out"] / "runs" / "bed", other, tmp_path / "x")
    assert not (tmp_path / "x").exists()
    unsettled = tmp_path / "unsettled"
    SiloRun.create(plan.base_config(), unsettled)
    with pytest.raises(RunError, match="not settled yet|no checkpoint"):
        SiloRun.branch(unsettled, plan.discharge_config(4.0, "remove"), tmp_path / "y")


def test_reinsert_runs_keep_every_particle_and_report_only_w_f(sweep):
    out, plan = sweep["out"], sweep["plan"]
    for a in plan.apertures:
        directory = out / "runs" / run_name(a, "reinsert")
        summary = json.loads((directory / "summary.json").read_text())
        assert summary["particles_left"] == 300 and summary["outlet_mode"] == "reinsert"
        assert "W_r" not in summary["flow"]
        flow = read_table(directory / "flow.csv")
        assert np.all(flow["n_particles"] == 300) and flow["mass_out"][-1] > 0  # particles left and came back
        last = read_snapshot(directory / "snapshots")
        assert np.unique(last.id).size == 300
        assert np.all(np.hypot(last.position[:, 0], last.position[:, 1]) < 7 * R_B)


def _lines(fig, panel=0):
    return {line.get_label(): line for line in fig.axes[panel].get_lines()}


def test_figures_draw_the_fields_they_name(sweep):
    results = sweep["results"]
    fine, main = results.fine_width, results.main_aperture
    d = 2 * R_B
    # Fig. 2: W_f (symbols) and W_r (lines) of flow.csv against t/t_d
    lines = _lines(FIGURES[2](results))
    assert sorted(a for a in results.apertures if (a, "remove") in results.flow) == [4.0]
    for a in [4.0]:
        flow = read_table(sweep["out"] / "runs" / run_name(a, "remove") / "flow.csv")
        line = lines[f"R = {a:g} r_b W_r"]
        np.testing.assert_allclose(line.get_xdata(), flow["t"] / np.sqrt(2 * R_B / 10))
        np.testing.assert_allclose(line.get_ydata(), flow["W_r"])
        symbols = lines[f"R = {a:g} r_b W_f"]  # means over bins of 5 rows (0.05 s)
        n = flow["t"].size // 5
        np.testing.assert_allclose(symbols.get_ydata(), flow["W_f"][: 5 * n].reshape(n, 5).mean(axis=1))
        np.testing.assert_allclose(symbols.get_xdata(), flow["t"][4: 5 * n: 5] / np.sqrt(2 * R_B / 10))
    # Figs. 3, 6: the maps are the fields
    ds = xr.open_dataset(sweep["out"] / "fields" / fields_name(main, results.coarse_width))
    mesh = FIGURES[3](results).axes[0].collections[0]
    top = mesh.get_array().shape[0]
    np.testing.assert_allclose(np.asarray(mesh.get_array()), ds["solid_fraction"].values.T[:top])
    ds_fine = xr.open_dataset(sweep["out"] / "fields" / fields_name(main, fine))
    mesh = FIGURES[6](results).axes[0].collections[0]
    top = mesh.get_array().shape[0]
    np.testing.assert_allclose(np.asarray(mesh.get_array()), ds_fine["contact_pressure"].values.T[:top])
    assert top > 5 and np.nanmax(mesh.get_array()) > 0
    # Fig. 7: one kinetic-pressure map per reference aperture, at the width nearest r_b
    fig7 = FIGURES[7](results)
    for ax, a in zip(fig7.axes, results.reference_apertures):
        mesh = ax.collections[0]
        assert mesh.get_label() == f"kinetic_pressure R = {a:g} r_b"
        ds_a = xr.open_dataset(sweep["out"] / "fields" / fields_name(a, results.particle_width))
        top = mesh.get_array().shape[0]
        np.testing.assert_allclose(np.asarray(mesh.get_array()), ds_a["kinetic_pressure"].values.T[:top])
    # Figs. 4, 5: profiles at z = 0, collapsed by their centre value
    lines4, lines5 = _lines(FIGURES[4](results)), _lines(FIGURES[5](results))
    for a in results.apertures:
        R = a * R_B
        ds_a = xr.open_dataset(sweep["out"] / "fields" / fields_name(a, fine))
        r = ds_a["r"].values
        inside = r <= 1.5 * R
        phi = ds_a["solid_fraction"].interp(z=0.0).values[inside]
        v = -ds_a["velocity_z"].interp(z=0.0).values[inside]
        label = f"R = {a:g} r_b"
        collapsed4 = _lines(FIGURES[4](results), panel=1)[label]
        np.testing.assert_allclose(lines4[label].get_ydata(), phi)
        np.testing.assert_allclose(lines4[label].get_xdata(), r[inside] / d)
        np.testing.assert_allclose(collapsed4.get_ydata(), phi / phi[0])
        np.testing.assert_allclose(collapsed4.get_xdata(), r[inside] / R)
        np.testing.assert_allclose(lines5[label].get_ydata(), v)
    # Fig. 8: kinetic pressure on the axis above the orifice against z/R
    lines8 = _lines(FIGURES[8](results))
    for a in results.apertures:
        ds_a = xr.open_dataset(sweep["out"] / "fields" / fields_name(a, fine))
        z = ds_a["z"].values
        bulk = (z >= 0) & (z <= results.bulk_top(a))  # up to 8 r_b under the top of the dense bed
        assert bulk.sum() >= 5
        p = ds_a["kinetic_pressure"].isel(r=0).values
        np.testing.assert_allclose(lines8[f"R = {a:g} r_b"].get_xdata(), z[bulk] / (a * R_B))
        np.testing.assert_allclose(lines8[f"R = {a:g} r_b"].get_ydata(), p[bulk])
    # Fig. 9: one line per width for the reference aperture
    lines9 = _lines(FIGURES[9](results))
    for w in results.widths:
        ds_w = xr.open_dataset(sweep["out"] / "fields" / fields_name(main, w))
        z = ds_w["z"].values
        bulk = (z >= 0) & (z <= results.bulk_top(main))
        np.testing.assert_allclose(lines9[f"w = {w:g} r_b"].get_ydata(), ds_w["kinetic_pressure"].values[0][bulk])
    # Figs. 10-12: one line per species, on the axis
    z = ds_fine["z"].values
    bulk = (z >= 0) & (z <= results.bulk_top(main))
    for number, name in ((10, "cumulative_kinetic_pressure"), (11, "partial_kinetic_pressure"),
                         (12, "partial_kinetic_pressure_per_solid_fraction")):
        ax = FIGURES[number](results).axes[0]
        drawn = [ln for ln in ax.get_lines()]
        assert len(drawn) == 7
        for j, line in enumerate(drawn):
            np.testing.assert_allclose(line.get_ydata(), ds_fine[name].values[j, 0][bulk])
            np.testing.assert_allclose(line.get_xdata(), z[bulk] / d)
    # the cumulative pressure of all species (r ≥ r_s) is the kinetic pressure
    np.testing.assert_allclose(ds_fine["cumulative_kinetic_pressure"].values[-1], ds_fine["kinetic_pressure"].values,
                               rtol=1e-9, atol=1e-12)


def test_tables_hold_the_summaries_and_the_orifice_values(sweep):
    results, out = sweep["results"], sweep["out"]
    t = json.loads((out / "tables.json").read_text())
    assert t == json.loads(json.dumps(t))  # plain JSON, no NaN
    computed = tables(results)
    for row in computed["apertures"]:
        a = row["aperture"]
        removed = out / "runs" / run_name(a, "remove") / "summary.json"
        remove = json.loads(removed.read_text())["flow"] if removed.exists() else {}
        if not removed.exists():  # W_r and φ_bulk from remove runs only; W_f also from the reinsert run
            assert math.isnan(row["W_r"]) and math.isnan(row["phi_bulk"]) and math.isfinite(row["W_f_reinsert"])
        if remove.get("steady"):
            assert row["W_f"] == remove["W_f"]["mean"] and row["W_r"] == remove["W_r"]["mean"]
        ds = xr.open_dataset(out / "fields" / fields_name(a, results.fine_width))
        R = a * R_B
        v = -orifice_profile(ds["velocity_z"])
        assert row["phi_c"] == pytest.approx(float(axis_band(orifice_profile(ds["solid_fraction"]), R)))
        assert row["v_c"] == pytest.approx(sqrt_profile_fit(v["r"].values, v.values, R, kernel_sigma(ds.attrs))["amplitude"])
        assert 0 < row["phi_c"] < 0.7 and row["v_c"] > 0 and row["v_c_uncertainty"] > 0
    for entry in computed["transition"]:
        ds = xr.open_dataset(out / "fields" / fields_name(entry["aperture"], entry["width"]))
        p = axis_band(ds["kinetic_pressure"], entry["aperture"] * R_B)
        z = p["z"].values
        bulk = (z >= 0) & (z <= results.bulk_top(entry["aperture"]))
        best = z[bulk][np.argmax(p.values[bulk])]
        assert abs(entry["h_c"] - best) <= z[1] - z[0]
        assert entry["h_c_over_R"] == pytest.approx(entry["h_c"] / (entry["aperture"] * R_B))


def _chromium():
    for browser, driver in (("/usr/bin/chromium", "/usr/bin/chromedriver"),):
        if Path(browser).exists() and Path(driver).exists():
            return browser, driver
    return None


def test_the_report_loads_every_figure_in_headless_chromium(sweep, tmp_path):
    found = _chromium()
    if found is None:
        pytest.skip("headless Chromium is not installed (Debian packages chromium and chromium-driver; "
                    ".ci/run installs them where apt-get is available)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e '.[test]')")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = found[0]
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}"):
        options.add_argument(flag)
    # the page is self-contained: a copy without the figures folder beside it must still show them
    page = tmp_path / "report.html"
    shutil.copyfile(sweep["out"] / "report.html", page)
    driver = webdriver.Chrome(service=Service(found[1]), options=options)
    try:
        driver.get(page.as_uri())
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth, i.naturalHeight])")
        text = driver.find_element("tag name", "body").text
    finally:
        driver.quit()
    assert sorted(alt for alt, *_ in images) == sorted(f"Fig. {n}" for n in FIGURES)
    for alt, complete, width, height in images:
        assert complete and width > 300 and height > 200, alt
    assert "Beverloo" in text and "h_c/R" in text and "numba" in text


def test_plans_and_their_errors(tmp_path):
    for name in PLANS:
        plan = make_plan(name)
        assert len(plan.reference_apertures()) == 3 and plan.reference_apertures()[0] == plan.reference_aperture
        assert set(plan.reference_apertures()) <= set(plan.apertures)
        assert all(a < plan.base_config().silo.cylinder_radius / R_B for a in plan.apertures)
    tiny = make_plan("tiny")
    assert tiny.reference_apertures() == [7.0, 5.4688, 3.9375]  # 12 r_b, 12 r_m, 12 r_s scaled by 7/12
    for changes, message in (({"apertures": [4.0, 12.5]}, "aperture 12.5 r_b does not fit"),
                             ({"widths": [-1.0]}, "widths = \\[-1.0\\]"),
                             ({"remove_duration": 0}, "remove_duration = 0"),
                             ({"remove_apertures": [5.0]}, "remove_apertures: 5.0 r_b is not one of the apertures"),
                             ({"run": {"particles": {"count": -3}}}, "particles.count = -3")):
        with pytest.raises(PlanError, match=message) as error:
            make_plan("tiny", **changes)
        assert "\n" not in str(error.value)
    with pytest.raises(PlanError, match="'huge' is not one of"):
        make_plan("huge")
    bad = tmp_path / "bad.toml"
    bad.write_text("reference_aperture = 4\nspeed = 3\n")
    with pytest.raises(PlanError, match="unknown key speed"):
        make_plan("tiny", bad)
    bad.write_text('preset = "small"\n')
    with pytest.raises(PlanError, match="preset = 'small' conflicts with --preset tiny"):
        make_plan("tiny", bad)
    bad.write_text("apertures = [4.0]\n")  # no preset: every key must be given
    with pytest.raises(PlanError, match="reference_aperture is missing"):
        make_plan(path=bad)


def test_a_failed_run_is_reported_and_the_others_go_on(sweep, tmp_path, capsys):
    """Also: the sweep runs on a cluster that is already there (``--scheduler``)."""
    from dask.distributed import LocalCluster

    from siloflow.cli import main

    out = tmp_path / "copy"
    shutil.copytree(sweep["out"], out)
    plan = sweep["plan"]
    broken = out / "runs" / run_name(plan.apertures[0], "reinsert")
    shutil.rmtree(broken)
    broken.mkdir()
    (broken / "config.toml").write_text("preset = \"tiny\"\n")  # someone else's run
    (out / "fields" / fields_name(plan.apertures[0], plan.widths[0])).unlink()
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        status = main(["reproduce", "--plan", str(sweep["plan_path"]), "--out", str(out),
                       "--scheduler", cluster.scheduler_address])
    assert status == 1
    captured = capsys.readouterr()
    assert f"{run_name(plan.apertures[0], 'reinsert')}: FAILED (RunError: " in captured.out
    assert "holds a run of another configuration" in captured.out
    assert f"{run_name(plan.apertures[-1], 'reinsert')}: already done" in captured.out
    assert "task(s) failed" in captured.err and "run the same command again" in captured.err
    assert (broken / "config.toml").read_text() == "preset = \"tiny\"\n"  # left as it was
    page = (out / "report.html").read_text()
    assert "Not available" in page and f"{fields_name(plan.apertures[0], plan.widths[0])}: not run: " in page
    assert page.count("<img ") == len(FIGURES)  # drawn from what is there


def test_cli_refuses_bad_input_and_another_plan_in_the_same_directory(sweep, tmp_path, capsys):
    from siloflow.cli import main

    out = sweep["out"]
    listing = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    plan_text = (out / "plan.toml").read_text()
    assert main(["reproduce", "--preset", "tiny", "--out", str(out)]) == 2
    assert "holds a sweep of another plan" in capsys.readouterr().err
    assert (out / "plan.toml").read_text() == plan_text
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == listing
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--apertures", "4,four"]) == 2
    assert "'four' is not a length in r_b" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "y"), "--apertures", "40"]) == 2
    assert "aperture 40.0 r_b does not fit" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()
    assert main(["reproduce", "--out", str(tmp_path), "--report-only"]) == 2
    assert "holds no sweep (sweep.json is missing)" in capsys.readouterr().err


def test_each_finding_is_computed_from_the_tables_and_fields_it_names(sweep):
    results, out, plan = sweep["results"], sweep["out"], sweep["plan"]
    found = {f["number"]: f for f in json.loads((out / "tables.json").read_text())["findings"]}
    assert set(found) == {"1a", "1b", "1c", "2a", "2b", "3a", "3b", "3c", "3d", "3e", "3f", "4a", "4b", "4c", "5a",
                          "5b", "5c", "5d", "5e", "5f", "5g", "6a", "6b", "6c", "6d", "6e", "6f"}
    for f in found.values():
        assert f["verdict"] in (F.HOLDS, F.FAILS, F.UNMEASURABLE) and f["criterion"] and f["quantity"], f
        assert f["figure"] and (f["verdict"] == F.UNMEASURABLE) == ("reason" in f), f
    fine = results.fine_width
    flows = {a: json.loads((out / "runs" / run_name(a, m) / "summary.json").read_text())["flow"]
             for a, m in plan.discharges() if m == "remove"}
    relative = [f["W_r"]["mean"] / f["W_f"]["mean"] - 1 for f in flows.values()
                if f.get("steady") and f["W_r_stationary"]]
    if relative:
        assert found["1a"]["relative_difference"] == pytest.approx(relative)
        assert abs(found["1a"]["value"]) == pytest.approx(max(abs(x) for x in relative))
        assert found["1b"]["value"] == pytest.approx(np.mean([f["phi_bulk"]["mean"] for f in flows.values()
                                                              if f.get("steady")]))
    scaled, rms = [], []
    for a in plan.apertures:
        ds = xr.open_dataset(out / "fields" / fields_name(a, fine))
        reinsert = json.loads((out / "runs" / run_name(a, "reinsert") / "summary.json").read_text())["flow"]
        R = a * R_B
        v = -orifice_profile(ds["velocity_z"])
        fit = sqrt_profile_fit(v["r"].values, v.values, R, kernel_sigma(ds.attrs), 0.8)
        phi_c = float(axis_band(orifice_profile(ds["solid_fraction"]), R))
        scaled.append(reinsert["W_f"]["mean"] / (results.density * phi_c * fit["amplitude"] * np.pi * R**2))
        rms.append(fit["relative_residual"])
        if a == plan.apertures[0]:
            p = axis_band(ds["contact_pressure"], R)
            near = p.where((p["z"] >= 0) & (p["z"] <= 2 * R), drop=True).values
            assert found["4a"]["per_aperture"][str(a)]["outlet_ratio"] == pytest.approx(near[0] / near.max())
    assert found["2a"]["values"] == pytest.approx(scaled)
    assert found["3a"]["per_aperture"] == pytest.approx(rms)
    assert found["3a"]["value"] == pytest.approx(max(rms))
    h_c = {(e["aperture"], e["width"]): e["h_c"] for e in tables(results)["transition"]}
    assert found["5c"]["h_c_over_R"] == pytest.approx([h_c[(a, fine)] / (a * R_B) for a in plan.apertures])
    spans = [h_c[(results.main_aperture, w)] - h_c[(results.main_aperture, fine)] for w in plan.widths]
    assert found["5d"]["value"] == pytest.approx(max(abs(x) for x in spans) / R_B)
    ds = results.fields_of(results.main_aperture, fine)
    R = results.main_aperture * R_B
    p_j, phi_j = (axis_band(ds[name], R).sel(z=slice(0, 2 * R)).mean("z").values
                  for name in ("partial_kinetic_pressure", "partial_solid_fraction"))
    radius = np.log(results.species_radius)
    assert found["6a"]["value"] == pytest.approx(np.polyfit(radius, np.log(p_j), 1)[0])
    assert found["6b"]["value"] == pytest.approx(np.polyfit(radius, np.log(p_j / phi_j), 1)[0])
    page = (out / "report.html").read_text()
    assert "The paper's findings" in page and all(f">{n}<" in page for n in found)
    assert all(html.escape(text) in page for text in results.conventions().values())


def test_a_clogged_aperture_is_reported_and_left_out_while_the_others_finish(sweep, tmp_path, capsys):
    """A sweep with an orifice smaller than all but the smallest particles: its runs stop as
    clogged after protocol.clog_time without outflow, its fields are not made, the report and
    the tables say why, the fits leave it out; the run still to do finishes."""
    from siloflow.cli import main

    out, plan = tmp_path / "clog", sweep["plan"]
    shutil.copytree(sweep["out"] / "runs", out / "runs", ignore=shutil.ignore_patterns(run_name(4.0, "reinsert")))
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(PLAN.replace("apertures = [3.5, 4.0]", "apertures = [0.6, 3.5, 4.0]")
                         .replace("remove_apertures = [4.0]", "remove_apertures = [0.6, 4.0]"))
    assert main(["reproduce", "--plan", str(plan_path), "--out", str(out), "--workers", "2"]) == 0
    printed = capsys.readouterr().out
    t_d = np.sqrt(2 * R_B / 10.0)
    for mode in ("remove", "reinsert"):
        run = out / "runs" / run_name(0.6, mode)
        summary = json.loads((run / "summary.json").read_text())
        assert summary["clogged"]["clog_time"] == pytest.approx(2.0 * t_d)
        flow = read_table(run / "flow.csv")
        assert flow["no_outflow"][-1] >= 2.0 * t_d and flow["t"][-1] < plan.remove_duration
        assert "clogged: no outflow since" in (run / "log.txt").read_text()
        assert f"{run_name(0.6, mode)}: clogged" in printed
        assert main(["info", str(run)]) == 0 and "clogged    no outflow since t = " in capsys.readouterr().out
    assert f"{fields_name(0.6, plan.widths[0])}: clogged" in printed
    assert not (out / "fields" / fields_name(0.6, plan.widths[0])).exists()
    assert f"{run_name(4.0, 'reinsert')}: done in" in printed and f"{run_name(3.5, 'reinsert')}: already done" in printed
    t = json.loads((out / "tables.json").read_text())
    assert [e["aperture"] for e in t["excluded"]] == [0.6] and t["excluded"][0]["reason"].startswith("clogged")
    assert all(0.6 not in f.get("apertures", []) for f in t["findings"])
    page = (out / "report.html").read_text()
    assert f"{fields_name(0.6, plan.widths[0])}: clogged: no outflow" in page and "Left out of every fit" in page


def test_a_real_sweep_collects_into_a_validation_folder_with_its_convergence_figures(sweep, tmp_path):
    """The micro sweep (its beds settled by the packing criterion) through siloflow validate: every
    findings row placed at R_c/R of its apertures, the figures drawn, the material recorded."""
    from siloflow.cli import main
    from siloflow.report import build_convergence, collected_sweeps, convergence_json

    out = tmp_path / "validation"
    assert main(["validate", str(sweep["out"]), "--out", str(out)]) == 0
    table = json.loads((out / "convergence.json").read_text())
    assert table == json.loads(convergence_json(build_convergence(collected_sweeps(out))))
    (info,) = table["sweeps"]
    assert info["particles"] == 300 and info["youngs_modulus"] == 1.2e7
    assert info["R_c_over_R"] == pytest.approx([7.0 / 3.5, 7.0 / 4.0])
    findings = json.loads((sweep["out"] / "tables.json").read_text())["findings"]
    assert [row["number"] for row in table["rows"]] == [row["number"] for row in findings]
    for row in table["rows"]:
        assert row["points"], row["number"]
        for point in row["points"]:
            assert min(abs(point["R_c_over_R"] - x) for x in (2.0, 1.75)) < 1e-12, (row["number"], point)
    for group in {row["number"][0] for row in findings}:
        assert (out / "figures" / f"convergence_{group}.png").stat().st_size > 1000
    material = json.loads((out / "out" / "material.json").read_text())
    assert material["youngs_modulus"] == 1.2e7 and material["normal_stiffness"] > 0
    summary = json.loads((out / "out" / "runs" / run_name(4.0, "remove") / "summary.json").read_text())
    assert {phase["criterion"] for phase in summary["settling"].values()} <= {"packing", "energy"}
