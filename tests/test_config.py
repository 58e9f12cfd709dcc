"""Configuration: presets, overrides, and one clear line for each kind of bad input."""

import dataclasses
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from siloflow.experiments import PRESETS, ConfigError, config_from_dict, load_config
from siloflow.experiments.config import R_B, MaterialConfig, with_preset
from siloflow.physics.parameters import Material
from siloflow.reproduce.plan import PLANS, PlanError, make_plan


@pytest.mark.parametrize("name, dt", [("tiny", 1.0e-5), ("small", 4.0e-6), ("paper", 6.3e-7)])
def test_presets_give_the_spec_time_steps(name, dt):
    config = load_config(preset=name)
    assert config.preset == name
    assert config.time_step() == pytest.approx(dt, rel=0.02)
    resolved = config.resolved()
    assert len(resolved["species"]["radius"]) == 7 and resolved["species"]["radius"][0] == R_B
    assert resolved["contact"]["k_n"][0][0] > 0


def test_paper_preset_is_the_paper():
    c = load_config(preset="paper")
    assert c.particles.count == 393_216 and c.silo.cylinder_radius == 64 * R_B
    assert c.material.youngs_modulus == 120e9 and c.material.restitution == 0.88 and c.material.friction == 0.5
    assert c.protocol.settle_threshold == 1e-6 and c.protocol.outlet_mode == "remove"
    assert c.species_table().radius[-1] == pytest.approx(9 / 16 * R_B)


@pytest.mark.parametrize("mark", [b"", b"\xef\xbb\xbf"], ids=["plain", "byte-order mark"])
def test_a_file_starts_from_a_preset_and_overrides_keys(tmp_path, mark):
    path = tmp_path / "run.toml"
    path.write_bytes(mark + b'preset = "small"\nseed = 7\n[particles]\ncount = 1234\n[silo]\norifice_radius = 0.08\n')
    c = load_config(path)
    assert (c.particles.count, c.seed, c.silo.orifice_radius) == (1234, 7, 0.08)
    assert c.material.youngs_modulus == PRESETS["small"]["material"]["youngs_modulus"]
    assert load_config(path).to_toml() == c.to_toml()
    again = tmp_path / "again.toml"
    again.write_text(c.to_toml())
    assert load_config(again) == c


def test_configs_and_plans_take_their_presets_by_one_rule(tmp_path):
    data = with_preset({"material": {"friction": 0.3}}, PRESETS, "s", "small")
    assert data["preset"] == "small" and data["material"] == {"youngs_modulus": 1.2e9, "friction": 0.3}
    assert data["particles"] == PRESETS["small"]["particles"]
    assert with_preset({"seed": 3}, PRESETS, "s") == {"seed": 3}
    assert with_preset({}, PLANS, "plan", default="tiny")["run"] == PLANS["tiny"]["run"]
    with pytest.raises(ConfigError, match="^s: preset = 'tiny' conflicts with --preset small$"):
        with_preset({"preset": "tiny"}, PRESETS, "s", "small")
    with pytest.raises(ConfigError, match="^--preset 'huge' is not one of tiny, medium"):
        with_preset({}, PLANS, "plan", "huge", unknown="--preset ")
    plan = make_plan("tiny", run={"particles": {"count": 2500}})
    assert plan.run == {"particles": {"count": 2500}, "silo": PLANS["tiny"]["run"]["silo"]}
    bad = tmp_path / "plan.toml"
    bad.write_text('preset = "tiny"\nrun = 3\n')  # a table's key given a number: one line, not a crash
    with pytest.raises(PlanError, match="run = 3: Input should be a valid dictionary"):
        make_plan(path=bad)


def test_the_material_section_is_made_from_material():
    """Material declares each constant's default and bounds once; the config's [material] keys
    are made from them, and both refuse a value past a bound naming the key."""
    assert list(MaterialConfig.model_fields) == [f.name for f in dataclasses.fields(Material)]
    assert MaterialConfig().material() == Material()
    for name, (_, default, constant) in Material.constants().items():
        assert MaterialConfig.model_fields[name].default == default
        assert MaterialConfig.model_fields[name].description == constant.description
        outside = [float(constant.gt)] if constant.gt is not None else []
        outside += [math.nextafter(constant.ge, -math.inf)] if constant.ge is not None else []
        outside += [float(constant.lt)] if constant.lt is not None else []
        outside += [math.nextafter(constant.le, math.inf)] if constant.le is not None else []
        outside += [10 * constant.most] if constant.most is not None else []
        outside += ["elastic"] if constant.choices is not None else []
        for value in outside:
            with pytest.raises(ValueError, match=f"^material: {name} = {re.escape(repr(value))} "):
                Material(**{name: value})
            with pytest.raises(ConfigError, match=f"^m.toml: material[.:] ?{name} = {re.escape(repr(value))}"):
                config_from_dict({"material": {name: value}}, "m.toml", preset="tiny")


def test_explicit_radii_table(tmp_path):
    c = config_from_dict({"particles": {"radii": [0.005, 0.01]}}, preset="tiny")
    assert c.species_table().radius == (0.01, 0.005) and c.gas_radius == 0.01


BAD = [
    ({"particles": {"cont": 3}}, "unknown key particles.cont"),
    ({"colour": "red"}, "unknown key colour"),
    ({"particles": {"count": "3000"}}, "particles.count = '3000'"),
    ({"particles": {"count": 2.5}}, "particles.count = 2.5"),
    ({"material": {"clamp_normal": "yes"}}, "material.clamp_normal = 'yes'"),
    ({"particles": {"count": 0}}, "particles.count = 0"),
    ({"particles": {"big_radius": -0.01}}, "particles.big_radius = -0.01"),
    ({"particles": {"density": 0.0}}, "particles.density = 0.0"),
    ({"material": {"youngs_modulus": -1.0}}, "material.youngs_modulus = -1.0"),
    ({"material": {"restitution": 1.5}}, "material.restitution = 1.5"),
    ({"material": {"friction": -0.1}}, "material.friction = -0.1"),
    ({"silo": {"orifice_radius": 0.2}}, "silo.orifice_radius = 0.2 m must be smaller than silo.cylinder_radius"),
    ({"silo": {"cylinder_radius": 0.01}}, "do not fit in silo.cylinder_radius = 0.01"),
    ({"particles": {"radii": [0.2, 0.1], "big_radius": 0.2}}, "do not fit in silo.cylinder_radius"),
    ({"particles": {"radii": [0.01, 0.01]}}, "particles.radii = [0.01, 0.01]: radii must be distinct"),
    ({"silo": {"height": 0.5}}, "particles.count = 2000 cannot fit"),
    ({"numerics": {"dt": 1e-3}}, "numerics.dt = 0.001 gives"),
    ({"numerics": {"dt_fraction": 0.5}}, "numerics.dt_fraction = 0.5 gives"),
    ({"protocol": {"outlet_mode": "recycle"}}, "protocol.outlet_mode = 'recycle'"),
    ({"protocol": {"gas_solid_fraction": 0.6}}, "protocol.gas_solid_fraction = 0.6"),
    ({"measurements": {"interval": 1e-7}}, "measurements.interval = 1e-07 s is shorter than the time step"),
    ({"preset": "huge"}, "preset = 'huge' conflicts"),
    ({"particles": {"count": 3}}, "particles.count = 3 is fewer than the 7 species"),
    ({"particles": {"count": 1, "radii": [0.01, 0.005]}}, "particles.count = 1 is fewer than the 2 species"),
    ({"seed": 2**64}, "seed = 18446744073709551616"),
    ({"particles": {"radii": [0.03, 0.02]}}, "particles.radii = [0.03, 0.02] holds 0.03 m, larger than "
                                              "particles.big_radius = 0.015625 m"),
]


@pytest.mark.parametrize("data, message", BAD, ids=[m for _, m in BAD])
def test_bad_input_is_refused_in_one_line_naming_the_key(data, message):
    with pytest.raises(ConfigError) as error:
        config_from_dict(data, "run.toml", preset="tiny")
    text = str(error.value)
    assert "\n" not in text and text.startswith("run.toml: ")
    assert message in text


def test_unknown_preset_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="preset = 'huge' is not one of tiny, small, paper"):
        config_from_dict({"preset": "huge"})
    broken = tmp_path / "broken.toml"
    broken.write_text("[particles\ncount = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")


def test_cli_bad_config_leaves_existing_output_alone(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "flow.csv").write_text("precious\n")
    bad = tmp_path / "bad.toml"
    bad.write_text('preset = "tiny"\n[silo]\norifice_radius = 1.0\n')
    for argv, message in ((["run", str(bad), "--out", str(out), "--force"], "silo.orifice_radius = 1.0"),
                          (["run", "--preset", "tiny", "--out", str(out)], "already holds a run (flow.csv)")):
        result = subprocess.run([sys.executable, "-m", "siloflow.cli", *argv], capture_output=True, text=True)
        assert result.returncode == 2
        assert result.stderr.count("\n") == 1 and message in result.stderr
        assert (out / "flow.csv").read_text() == "precious\n"
        assert sorted(p.name for p in out.iterdir()) == ["flow.csv"]


def _fifo(path):
    os.mkfifo(path)
    return path


def _written(data: bytes):
    def make(path):
        path.write_bytes(data)
        return path
    return make


# (id, the config path made from a free path in a temporary directory, what the line must name)
BAD_FILES = [
    ("/dev/zero", lambda path: Path("/dev/zero"), "config file '/dev/zero' is a device"),
    ("/dev/null", lambda path: Path("/dev/null"), "config file '/dev/null' is a device"),
    ("a FIFO", _fifo, "c.toml' is a FIFO"),
    ("a directory", lambda path: path.mkdir() or path, "c.toml' is a directory"),
    ("over a MiB", _written(b"#" * (2 << 20) + b"\n"), "c.toml' is larger than 1 MiB"),
    ("a 5000-digit count", _written(b'preset = "tiny"\n[particles]\ncount = ' + b"9" * 5000 + b"\n"),
     "c.toml: particles.count = 999999999999… (5000 digits) has more digits than Python reads"),
    ("a key set twice", _written(b'preset = "tiny"\n[particles]\ncount = 300\ncount = 400\n'),
     "c.toml: not valid TOML (Cannot overwrite a value (at line 4, column 12): `count = 400`)"),
    ("a 5000-digit seed in an array", _written(b"seed = [" + b"1" * 5000 + b"]\n"),
     "c.toml: seed[0] = 111111111111… (5000 digits)"),
]


@pytest.mark.parametrize("make, message", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_a_config_that_is_no_regular_small_file_is_refused_without_reading_it(make, message, tmp_path):
    """A FIFO or a device would block or never end: refused by its kind, at once, in one line."""
    path = make(tmp_path / "c.toml")
    with pytest.raises(ConfigError) as error:
        load_config(path)
    assert "\n" not in str(error.value) and message in str(error.value)


def test_a_plan_file_is_read_as_a_config_is(tmp_path):
    from siloflow.reproduce import PlanError, make_plan

    with pytest.raises(PlanError, match="plan file '.*p.toml' is a FIFO"):
        make_plan(path=_fifo(tmp_path / "p.toml"))
    with pytest.raises(PlanError, match="plan file '/dev/zero' is a device"):
        make_plan(path="/dev/zero")
