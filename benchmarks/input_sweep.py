"""A sweep of bad-input and fault cases of the ``siloflow`` command line, with counts of outcomes.

    python benchmarks/input_sweep.py              # every case, two at a time
    python benchmarks/input_sweep.py --jobs 1     # one at a time (the signal cases are timed)
    python benchmarks/input_sweep.py --only sig   # only the cases whose name contains "sig"

Each case runs ``python -m siloflow.cli ...`` in a fresh temporary directory with a tiny config
(300 particles, R_c = 7 r_b, R = 3.5 r_b, short phases, ``--threads 1``) and is classified:

- clean: exit != 0 with one ``siloflow: error: ...`` line on stderr naming what the case names,
  and every file there before is unchanged (SHA-256); or exit 0 where success is correct;
- traceback: "Traceback (most recent call last)" on stderr;
- crash: killed by a signal other than the one the case sent;
- data lost: a file that was there before changed or vanished (less those the case may change);
- silent wrong: exit 0 where the case expects a refusal;
- unclear error: a refusal that is not one line or does not name the key, option, path or value;
- wrong refusal: a refusal where the case expects success;
- hang: still running after TIMEOUT s (then killed);
- signal missed: the moment for a case's signal never came (the case tells nothing).

Prints the counts and, for each case that is not clean, the case, the command, the outcome and
the first line of stderr.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from kill_points import CONFIG as KILL_POINTS_CONFIG
from kill_points import R_B

# kill_points' small soft run, with more particles and a wider orifice (merged() copies it)
BASE = {**KILL_POINTS_CONFIG, "particles": {"count": 300},
        "silo": {"cylinder_radius": 7 * R_B, "orifice_radius": 3.5 * R_B}}
# settling that lasts several seconds of wall time, for the signal cases
SLOW = {"particles": {"count": 400}, "protocol": {"settle_threshold": 1e-9, "settle_max_time": 1.5,
                                                   "discharge_duration": 0.3},
        "output": {"checkpoint_interval": 0.05}}
TIMEOUT = 45  # a case still running after this long is a hang
CLI = [sys.executable, "-m", "siloflow.cli"]


def merged(*changes: dict) -> dict:
    out = json.loads(json.dumps(BASE))
    for change in changes:
        for key, value in change.items():
            if isinstance(value, dict) and isinstance(out.get(key), dict):
                out[key].update(value)
            else:
                out[key] = value
    return out


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v) if v == v and v not in (float("inf"), float("-inf")) else {
            "inf": "inf", "-inf": "-inf"}.get(repr(v), "nan")
    return str(v)


def to_toml(config: dict, raw: str = "") -> str:
    """The config as TOML (preset tiny underneath), with ``raw`` TOML text inserted verbatim at the
    top level before the tables (raw assignments of sections go in ``config`` as strings "!raw:...")."""
    lines = ['preset = "tiny"']
    for key, value in config.items():
        if not isinstance(value, dict):
            lines.append(f"{key} = {value[5:] if isinstance(value, str) and value.startswith('!raw:') else toml_value(value)}")
    lines.append(raw)
    for key, value in config.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            for k, v in value.items():
                text = v[5:] if isinstance(v, str) and v.startswith("!raw:") else toml_value(v)
                lines.append(f"{k} = {text}")
    return "\n".join(lines) + "\n"


@dataclass
class Case:
    name: str
    setup: Callable[[Path, Path], list[str]]  # (temporary dir, finished run copy dir) -> argv
    expect: str = "refuse"  # "refuse", "ok" or "either"
    names: str = ""  # what the error line must name (case-insensitive); "" for no check
    needs_run: bool = False  # a copy of the finished run at t / "run"
    may_change: tuple[str, ...] = ()  # paths, relative to t, whose files the case may change
    signal: int | None = None  # signal to send
    when: Callable[[Path, str], bool] | None = None  # when to send it: (t, stdout so far) -> bool
    after: Callable[[Path], list[str]] | None = None  # a second command (e.g. --resume) after the signal
    after_expect: str = "either"
    env: dict = field(default_factory=dict)
    stdin: bytes | None = None


def write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def cfg(*changes: dict, raw: str = "", name: str = "c.toml", extra: list[str] | None = None,
        command: str = "run") -> Callable[[Path, Path], list[str]]:
    """A ``run`` of a config file made from the base and ``changes``."""
    def make(t: Path, r: Path) -> list[str]:
        path = write(t / name, to_toml(merged(*changes), raw))
        if command == "config":
            return ["config", str(path)] + (extra or [])
        return ["run", str(path), "--out", str(t / "out"), "--threads", "1", "--plain"] + (extra or [])
    return make


def raw_cfg(text: str | bytes, name: str = "c.toml", command: str = "run") -> Callable[[Path, Path], list[str]]:
    def make(t: Path, r: Path) -> list[str]:
        path = write(t / name, text)
        if command == "config":
            return ["config", str(path)]
        return ["run", str(path), "--out", str(t / "out"), "--threads", "1", "--plain"]
    return make


def base_file(t: Path) -> Path:
    return write(t / "c.toml", to_toml(merged()))


def argv(*parts: str | Callable[[Path, Path], str]) -> Callable[[Path, Path], list[str]]:
    """argv with "{t}" and "{r}" replaced by the temporary dir and the run copy; ``{c}`` a base config."""
    def make(t: Path, r: Path) -> list[str]:
        out = []
        for p in parts:
            if callable(p):
                out.append(p(t, r))
                continue
            if "{c}" in p:
                p = p.replace("{c}", str(base_file(t)))
            out.append(p.replace("{t}", str(t)).replace("{r}", str(r)))
        return out
    return make


def with_setup(prepare: Callable[[Path, Path], None], make: Callable[[Path, Path], list[str]]):
    def both(t: Path, r: Path) -> list[str]:
        prepare(t, r)
        return make(t, r)
    return both


def phase_is(*phases: str):
    def check(t: Path, out: str) -> bool:
        for status in t.glob("*/status.json"):
            try:
                if json.loads(status.read_text()).get("phase") in phases:
                    return True
            except (OSError, ValueError):
                pass
        return False
    return check


def has_checkpoint(t: Path, out: str) -> bool:
    return any(t.glob("*/checkpoints/*.npz"))


def seconds(s: float):
    start = []

    def check(t: Path, out: str) -> bool:
        if not start:
            start.append(time.monotonic())
        return time.monotonic() - start[0] >= s
    return check


def output_has(text: str):
    return lambda t, out: text in out


def damage(relative: str, data: bytes | None = None, how: str = "write"):
    """Prepare: damage a file of the run copy (write bytes, truncate, remove, make a dir, chmod)."""
    def prepare(t: Path, r: Path) -> None:
        target = r / relative
        if how == "write":
            target.write_bytes(data or b"")
        elif how == "remove":
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink()
        elif how == "truncate":
            raw = target.read_bytes()
            target.write_bytes(raw[: len(raw) // 2])
        elif how == "dir":
            target.unlink()
            target.mkdir()
        elif how == "link-loop":
            target.unlink()
            target.symlink_to(target)
        elif how == "unreadable":
            target.chmod(0)
        elif how == "fifo":
            target.unlink()
            os.mkfifo(target)
    return prepare


def first_snapshot(r: Path) -> str:
    return str(sorted((r / "snapshots").glob("*.h5"))[0])


def cases() -> list[Case]:
    C = []
    add = C.append
    # --- config keys: wrong types, ranges, units -------------------------------------------------
    for section, key, value, names in [
        ("particles", "count", "!raw:\"300\"", "particles.count"),
        ("particles", "count", 300.5, "particles.count"),
        ("particles", "count", -5, "particles.count"),
        ("particles", "count", True, "particles.count"),
        ("particles", "big_radius", "!raw:\"1 cm\"", "particles.big_radius"),
        ("particles", "big_radius", -0.01, "particles.big_radius"),
        ("particles", "species_count", 0, "particles.species_count"),
        ("particles", "smallest_fraction", 1.5, "particles.smallest_fraction"),
        ("particles", "smallest_fraction", 0.0, "particles.smallest_fraction"),
        ("particles", "radii", [], "particles.radii"),
        ("particles", "radii", [0.015625, -0.01], "particles.radii"),
        ("particles", "radii", "!raw:[\"big\", \"small\"]", "particles.radii"),
        ("particles", "density", "!raw:nan", "particles.density"),
        ("particles", "density", "!raw:inf", "particles.density"),
        ("material", "contact_model", "hooke", "material.contact_model"),
        ("material", "contact_model", "Linear", "material.contact_model"),
        ("material", "youngs_modulus", 0.0, "material.youngs_modulus"),
        ("material", "youngs_modulus", "!raw:-inf", "material.youngs_modulus"),
        ("material", "poisson_ratio", 0.5, "material.poisson_ratio"),
        ("material", "restitution", 1.5, "material.restitution"),
        ("material", "restitution", 0.0, "material.restitution"),
        ("material", "friction", -0.1, "material.friction"),
        ("material", "friction", "!raw:nan", "material.friction"),
        ("material", "wall_friction", -1.0, "material.wall_friction"),
        ("material", "impact_velocity", 0.0, "material.impact_velocity"),
        ("material", "tangential_ratio", -0.5, "material.tangential_ratio"),
        ("material", "clamp_normal", "!raw:\"yes\"", "material.clamp_normal"),
        ("material", "clamp_normal", 2, "material.clamp_normal"),
        ("silo", "cylinder_radius", 0.0, "silo.cylinder_radius"),
        ("silo", "orifice_radius", -0.05, "silo.orifice_radius"),
        ("silo", "outlet_depth", "!raw:nan", "silo.outlet_depth"),
        ("silo", "height", 0.0, "silo.height"),
        ("silo", "hopper_half_angle", 90.0, "silo.hopper_half_angle"),
        ("silo", "hopper_half_angle", -10.0, "silo.hopper_half_angle"),
        ("protocol", "gas_solid_fraction", 0.9, "protocol.gas_solid_fraction"),
        ("protocol", "gas_speed", -1.0, "protocol.gas_speed"),
        ("protocol", "settle_threshold", 0.0, "protocol.settle_threshold"),
        ("protocol", "settle_max_time", "!raw:inf", "protocol.settle_max_time"),
        ("protocol", "settle_criterion", "time", "protocol.settle_criterion"),
        ("protocol", "discharge_duration", -0.1, "protocol.discharge_duration"),
        ("protocol", "outlet_mode", "recycle", "protocol.outlet_mode"),
        ("protocol", "clog_time", 0.0, "protocol.clog_time"),
        ("numerics", "dt", -1e-5, "numerics.dt"),
        ("numerics", "dt_fraction", "!raw:nan", "numerics.dt_fraction"),
        ("numerics", "skin", 0.0, "numerics.skin"),
        ("numerics", "gravity", -10.0, "numerics.gravity"),
        ("numerics", "device", "tpu", "numerics.device"),
        ("numerics", "force_dt", "!raw:\"false\"", "numerics.force_dt"),
        ("measurements", "interval", 0.0, "measurements.interval"),
        ("measurements", "surface_window", 1, "measurements.surface_window"),
        ("measurements", "bulk_slab_offset", -0.01, "measurements.bulk_slab_offset"),
        ("measurements", "bulk_slab_thickness", 0.0, "measurements.bulk_slab_thickness"),
        ("measurements", "steady_blocks", 1, "measurements.steady_blocks"),
        ("output", "snapshot_interval", -0.02, "output.snapshot_interval"),
        ("output", "checkpoint_interval", 0.0, "output.checkpoint_interval"),
        ("output", "keep_checkpoints", 0, "output.keep_checkpoints"),
        ("output", "snapshot_contacts", "!raw:1", "output.snapshot_contacts"),
    ]:
        add(Case(f"key {section}.{key} = {str(value).removeprefix('!raw:')}", cfg({section: {key: value}}),
                 names=names))
    add(Case("key seed = -1", cfg({"seed": -1}), names="seed"))
    add(Case("key seed = 2**64", cfg({"seed": 2 ** 64}), names="seed"))
    add(Case("key seed as a table", cfg(raw="[seed]\nx = 1\n"), names="seed"))
    add(Case("unknown key particles.radius", cfg({"particles": {"radius": 0.01}}), names="particles.radius"))
    add(Case("unknown section [walls]", cfg({"walls": {"friction": 0.5}}), names="walls"))
    add(Case("misspelt key silo.orifice_raduis", cfg({"silo": {"orifice_raduis": 0.05}}), names="orifice_raduis"))
    add(Case("unknown preset in file", cfg({"preset": "huge"}), names="huge"))
    add(Case("section given as a value", raw_cfg('preset = "tiny"\nsilo = 3\n'), names="silo"))
    add(Case("key set twice (TOML)", raw_cfg('preset = "tiny"\n[particles]\ncount = 300\ncount = 400\n'),
             names="count"))
    add(Case("table set twice (TOML)", raw_cfg('preset = "tiny"\n[silo]\n[silo]\n'), names="silo"))
    # --- keys that fight each other --------------------------------------------------------------
    add(Case("orifice wider than the cylinder", cfg({"silo": {"orifice_radius": 8 * R_B}}), names="orifice_radius"))
    add(Case("orifice smaller than a particle", cfg({"silo": {"orifice_radius": 0.5 * R_B}}),
             expect="either", names="orifice_radius"))
    add(Case("cylinder narrower than a particle", cfg({"silo": {"cylinder_radius": 0.5 * R_B,
                                                                "orifice_radius": 0.25 * R_B}}),
             names="cylinder_radius"))
    add(Case("silo height too low for the gas", cfg({"silo": {"height": 2 * R_B}}), names="height"))
    add(Case("radii larger than big_radius", cfg({"particles": {"radii": [0.03, 0.02]}}), expect="either",
             names="radii"))
    add(Case("radii and species_count disagree", cfg({"particles": {"radii": [0.015625, 0.01], "species_count": 5}}),
             expect="either", names="species_count"))
    add(Case("fewer particles than species", cfg({"particles": {"count": 3}}), names="particles.count"))
    add(Case("dt given without force_dt, too long", cfg({"numerics": {"dt": 0.01}}), names="numerics.dt"))
    add(Case("checkpoints rarer than the whole run", cfg({"output": {"checkpoint_interval": 100.0}}), expect="ok"))
    add(Case("steady_blocks more than rows", cfg({"measurements": {"steady_blocks": 1000}}), expect="either",
             names="steady_blocks"))
    add(Case("surface_window more than rows", cfg({"measurements": {"surface_window": 1000}}), expect="either",
             names="surface_window"))
    add(Case("packing criterion, window longer than settle_max_time",
             cfg({"protocol": {"settle_criterion": "packing", "settle_window": 10.0}}), expect="either",
             names="settle_window"))
    add(Case("hopper with an orifice of the cylinder's size",
             cfg({"silo": {"hopper_half_angle": 30.0, "orifice_radius": 7 * R_B}}), names="orifice_radius"))
    add(Case("outlet_depth of 1e6 m", cfg({"silo": {"outlet_depth": 1e6}}), expect="either", names="outlet_depth"))
    add(Case("gpu device on a machine without one", cfg({"numerics": {"device": "gpu"}}), names="gpu"))
    # --- odd files -------------------------------------------------------------------------------
    add(Case("config: zero bytes", raw_cfg(b""), names="c.toml"))
    add(Case("config: only a BOM", raw_cfg(b"\xef\xbb\xbf"), names="c.toml"))
    # `config`, not `run`: a run of the tiny preset outlasts TIMEOUT on a busy machine
    add(Case("config: BOM then preset", raw_cfg(b'\xef\xbb\xbfpreset = "tiny"\n', command="config"), expect="ok"))
    add(Case("config: UTF-16", raw_cfg('preset = "tiny"\n'.encode("utf-16")), names="c.toml"))
    add(Case("config: random bytes", raw_cfg(bytes(range(256)) * 4), names="c.toml"))
    add(Case("config: a gzip file", raw_cfg(b"\x1f\x8b\x08\x00" + b"\x00" * 60), names="c.toml"))
    add(Case("config: 10 MB of comments", raw_cfg("#" * 10_000_000 + "\n"), names="c.toml"))
    add(Case("config: a 5000-digit integer", cfg({"particles": {"count": "!raw:" + "9" * 5000}}),
             names="particles.count"))
    add(Case("config: float 1e400", cfg({"material": {"youngs_modulus": "!raw:1e400"}}), names="youngs_modulus"))
    add(Case("config: unicode key", raw_cfg('preset = "tiny"\n[particles]\n"cöunt" = 300\n'), names="cöunt"))
    add(Case("config: unicode file name", cfg(name="配置 ü.toml"), expect="ok"))
    add(Case("config: a symlink to a config", with_setup(lambda t, r: (t / "link.toml").symlink_to(base_file(t)),
                                                         argv("run", "{t}/link.toml", "--out", "{t}/out",
                                                              "--threads", "1")), expect="ok"))
    add(Case("config: a dangling symlink", with_setup(lambda t, r: (t / "gone.toml").symlink_to(t / "nowhere.toml"),
                                                      argv("run", "{t}/gone.toml", "--out", "{t}/out")),
             names="gone.toml"))
    add(Case("config: a symlink loop", with_setup(lambda t, r: (t / "loop.toml").symlink_to(t / "loop.toml"),
                                                  argv("run", "{t}/loop.toml", "--out", "{t}/out")),
             names="loop.toml"))
    add(Case("config: unreadable (mode 000)", with_setup(lambda t, r: base_file(t).chmod(0),
                                                         argv("run", "{t}/c.toml", "--out", "{t}/out")),
             expect="either" if os.geteuid() == 0 else "refuse", names="c.toml"))
    add(Case("config: /dev/zero", argv("config", "/dev/zero"), names="/dev/zero"))
    add(Case("config: /dev/null", argv("config", "/dev/null"), names="/dev/null"))
    add(Case("config: a FIFO", with_setup(lambda t, r: os.mkfifo(t / "fifo.toml"),
                                          argv("config", "{t}/fifo.toml")), names="fifo.toml"))
    add(Case("config: path with a NUL byte", argv("config", "a\x01b.toml"), names=".toml"))
    add(Case("config: a path 5000 characters long", argv("config", "/tmp/" + "x" * 5000 + ".toml"), names="xxxx"))
    add(Case("config: no such file", argv("run", "{t}/missing.toml", "--out", "{t}/out"), names="missing.toml"))
    add(Case("config: `-` (stdin)", argv("config", "-"), expect="either", names="-",
             stdin=b'preset = "tiny"\n'))
    # --- outputs ---------------------------------------------------------------------------------
    add(Case("out: a read-only directory", with_setup(lambda t, r: (t / "ro").mkdir(mode=0o555),
                                                      argv("run", "{c}", "--out", "{t}/ro/run", "--threads", "1")),
             expect="either" if os.geteuid() == 0 else "refuse", names="ro"))
    add(Case("out: an existing empty directory", with_setup(lambda t, r: (t / "empty").mkdir(),
                                                            argv("run", "{c}", "--out", "{t}/empty", "--threads", "1")),
             expect="either", names="empty"))
    add(Case("out: a directory of someone's files", with_setup(
        lambda t, r: write(t / "mine" / "thesis.tex", "precious"),
        argv("run", "{c}", "--out", "{t}/mine", "--threads", "1")), names="mine"))
    add(Case("out: --force over someone's files", with_setup(
        lambda t, r: write(t / "mine" / "thesis.tex", "precious"),
        argv("run", "{c}", "--out", "{t}/mine", "--threads", "1", "--force")), expect="either", names="mine"))
    add(Case("out: an existing finished run, no --force", argv("run", "{c}", "--out", "{r}", "--threads", "1"),
             needs_run=True, names="run"))
    add(Case("out: the config file itself", argv("run", "{c}", "--out", "{t}/c.toml", "--threads", "1"),
             names="c.toml"))
    add(Case("out: --force onto the config file", argv("run", "{c}", "--out", "{t}/c.toml", "--threads", "1",
                                                       "--force"), names="c.toml"))
    add(Case("out: a dangling symlink", with_setup(lambda t, r: (t / "outlink").symlink_to(t / "nowhere"),
                                                   argv("run", "{c}", "--out", "{t}/outlink", "--threads", "1")),
             expect="either", names="outlink"))
    add(Case("out: empty string", argv("run", "{c}", "--out", "", "--threads", "1"), names="out"))
    add(Case("out: . (the cwd, holding the config) --force", argv("run", "{c}", "--out", ".", "--threads", "1",
                                                                 "--force"), expect="either", names="."))
    # --- CLI combinations ------------------------------------------------------------------------
    add(Case("run: config and --preset", argv("run", "{c}", "--preset", "tiny", "--out", "{t}/out", "--threads", "1"),
             expect="ok"))
    add(Case("run: --resume with --force", argv("run", "--resume", "{r}", "--force"), needs_run=True,
             expect="either", names="--force", may_change=("run",)))
    add(Case("run: --resume of a directory that is no run", with_setup(lambda t, r: (t / "norun").mkdir(),
                                                                        argv("run", "--resume", "{t}/norun")),
             names="norun"))
    add(Case("run: --resume of a file", argv("run", "--resume", "{c}"), names="c.toml"))
    add(Case("run: --resume of a finished run", argv("run", "--resume", "{r}", "--threads", "1"), needs_run=True,
             expect="ok"))
    add(Case("run: --threads 0", argv("run", "{c}", "--out", "{t}/out", "--threads", "0"), names="--threads"))
    add(Case("run: --threads -1", argv("run", "{c}", "--out", "{t}/out", "--threads", "-1"), names="--threads"))
    add(Case("run: --threads abc", argv("run", "{c}", "--out", "{t}/out", "--threads", "abc"), names="abc"))
    add(Case("run: --device tpu", argv("run", "{c}", "--out", "{t}/out", "--device", "tpu"), names="tpu"))
    add(Case("run: two CONFIG files", argv("run", "{c}", "{c}", "--out", "{t}/out"), names="{c}"))
    # an unfinished run (no summary.json): a finished one has nothing to resume and reads neither
    unfinished = damage("summary.json", how="remove")
    add(Case("run: --resume with a damaged config.toml", with_setup(
        lambda t, r: [unfinished(t, r), damage("config.toml", b"\xff\xfe[[[")(t, r)], argv("run", "--resume", "{r}")),
             needs_run=True, names="config.toml"))
    add(Case("run: --resume with checkpoints/ removed", with_setup(damage("checkpoints", how="remove"),
                                                                    argv("run", "--resume", "{r}")),
             needs_run=True, expect="either", names="checkpoint", may_change=("run",)))
    add(Case("run: --resume with a truncated checkpoint", with_setup(
        lambda t, r: [unfinished(t, r)] + [p.write_bytes(p.read_bytes()[:100]) for p in (r / "checkpoints").glob("*.npz")],
        argv("run", "--resume", "{r}")), needs_run=True, names="checkpoint"))
    add(Case("run: --resume --restart with a truncated checkpoint", with_setup(
        lambda t, r: [unfinished(t, r)] + [p.write_bytes(p.read_bytes()[:100]) for p in (r / "checkpoints").glob("*.npz")],
        argv("run", "--resume", "{r}", "--restart")), needs_run=True, expect="either", names="checkpoint",
        may_change=("run",)))
    add(Case("run: --resume with config.toml changed to another N",
             with_setup(lambda t, r: (r / "config.toml").write_text(
                 (r / "config.toml").read_text().replace("count = 300", "count = 350")),
                 argv("run", "--resume", "{r}", "--restart")), needs_run=True, expect="either", names="count",
             may_change=("run",)))
    add(Case("info: a file, not a run", argv("info", "{c}"), names="c.toml"))
    add(Case("info: missing directory", argv("info", "{t}/nothing"), names="nothing"))
    add(Case("info: an empty directory", with_setup(lambda t, r: (t / "e").mkdir(), argv("info", "{t}/e")), names="e"))
    add(Case("info: status.json is a directory", with_setup(damage("status.json", how="dir"), argv("info", "{r}")),
             needs_run=True, names="status.json"))
    add(Case("info: config.toml a symlink loop", with_setup(damage("config.toml", how="link-loop"),
                                                            argv("info", "{r}")), needs_run=True, names="config.toml"))
    add(Case("info: summary.json = []", with_setup(damage("summary.json", b"[]"), argv("info", "{r}")),
             needs_run=True, names="summary.json"))
    add(Case("info: summary.json with NaN", with_setup(
        lambda t, r: (r / "summary.json").write_text((r / "summary.json").read_text().replace(
            '"flow"', '"nan_here": NaN, "flow"', 1)), argv("info", "{r}", "--json")), needs_run=True,
        expect="either", names="summary.json"))
    add(Case("info: resolved.json truncated", with_setup(damage("resolved.json", how="truncate"), argv("info", "{r}")),
             needs_run=True, names="resolved.json"))
    add(Case("info: flow.csv a FIFO", with_setup(damage("flow.csv", how="fifo"), argv("info", "{r}")),
             needs_run=True, names="flow.csv"))
    add(Case("export: a snapshot .h5 as source", lambda t, r: ["export-vtu", first_snapshot(r),
                                                               "--out", str(t / "s.vtu")], needs_run=True,
             expect="ok"))
    add(Case("export: --index 99999", argv("export-vtu", "{r}", "--index", "99999", "--out", "{t}/s.vtu"),
             needs_run=True, names="--index"))
    add(Case("export: --index -99999", argv("export-vtu", "{r}", "--index", "-99999", "--out", "{t}/s.vtu"),
             needs_run=True, names="--index"))
    add(Case("export: --out in a missing directory", argv("export-vtu", "{r}", "--out", "{t}/no/where/s.vtu"),
             needs_run=True, names="no/where"))
    add(Case("export: --out onto a snapshot --force", lambda t, r: ["export-vtu", str(r), "--out", first_snapshot(r),
                                                                    "--force"], needs_run=True, names=".h5"))
    add(Case("export: a zero-byte .h5 as source", with_setup(lambda t, r: write(t / "z.h5", b""),
                                                             argv("export-vtu", "{t}/z.h5")), names="z.h5"))
    add(Case("export: a text file as source", argv("export-vtu", "{c}"), names="c.toml"))
    add(Case("export: all snapshots zeroed", with_setup(
        lambda t, r: [p.write_bytes(b"\x00" * 64) for p in (r / "snapshots").glob("*.h5")],
        argv("export-vtu", "{r}", "--out", "{t}/s.vtu")), needs_run=True, names="snapshot"))
    add(Case("cg: --grid nonsense", argv("cg", "{r}", "--width", "1rb", "--grid", "polar:3", "--out", "{t}/f.nc"),
             needs_run=True, names="polar"))
    add(Case("cg: --grid rz:0x0", argv("cg", "{r}", "--width", "1rb", "--grid", "rz:0x0", "--out", "{t}/f.nc"),
             needs_run=True, names="rz:0x0"))
    add(Case("cg: --grid xyz:100000x100000x100000", argv("cg", "{r}", "--width", "1rb", "--grid",
                                                        "xyz:100000x100000x100000", "--out", "{t}/f.nc"),
             needs_run=True, names="xyz"))
    add(Case("cg: --cutoff -1", argv("cg", "{r}", "--width", "1rb", "--cutoff", "-1", "--out", "{t}/f.nc"),
             needs_run=True, names="cutoff"))
    add(Case("cg: --cutoff nan", argv("cg", "{r}", "--width", "1rb", "--cutoff", "nan", "--out", "{t}/f.nc"),
             needs_run=True, names="cutoff"))
    add(Case("cg: --blocks 0", argv("cg", "{r}", "--width", "1rb", "--blocks", "0", "--out", "{t}/f.nc"),
             needs_run=True, names="--blocks"))
    add(Case("cg: --blocks 1000000", argv("cg", "{r}", "--width", "1rb", "--blocks", "1000000", "--out", "{t}/f.nc"),
             needs_run=True, names="blocks"))
    add(Case("cg: --t-min after --t-max", argv("cg", "{r}", "--width", "1rb", "--t-min", "0.08", "--t-max", "0.02",
                                               "--out", "{t}/f.nc"), needs_run=True, names="--t-m"))
    add(Case("cg: --phase nonsense", argv("cg", "{r}", "--width", "1rb", "--phase", "melting", "--out", "{t}/f.nc"),
             needs_run=True, names="melting"))
    add(Case("cg: --width 2 parsecs", argv("cg", "{r}", "--width", "2pc", "--out", "{t}/f.nc"), needs_run=True,
             names="2pc"))
    add(Case("cg: --pairs on our own run", argv("cg", "{r}", "--width", "1rb", "--pairs", "{c}", "--out", "{t}/f.nc"),
             needs_run=True, names="pairs"))
    add(Case("cg: --cylinder-radius -1 on a LIGGGHTS dump", argv(
        "cg", str(Path(__file__).parents[1] / "tests/data/liggghts/bed.dump"), "--width", "0.004",
        "--cylinder-radius", "-1", "--out", "{t}/f.nc"), names="cylinder"))
    add(Case("cg: --out onto config.toml of the run --force", argv("cg", "{r}", "--width", "1rb", "--out",
                                                                    "{r}/config.toml", "--force"),
             needs_run=True, names="config.toml"))
    add(Case("cg: a run with no discharge snapshot", with_setup(
        lambda t, r: [p.unlink() for p in (r / "snapshots").glob("*.h5")],
        argv("cg", "{r}", "--width", "1rb", "--out", "{t}/f.nc")), needs_run=True, names="snapshot"))
    add(Case("validate: --rebuild of a missing folder", argv("validate", "--rebuild", "{t}/nothing"), names="nothing"))
    add(Case("validate: --rebuild of a file", argv("validate", "--rebuild", "{c}"), names="c.toml"))
    add(Case("validate: a run (not a sweep) as sweep", argv("validate", "{r}", "--out", "{t}/val"), needs_run=True,
             names="run"))
    add(Case("validate: --out is a file", argv("validate", "{r}", "--out", "{c}"), needs_run=True, names="c.toml"))
    add(Case("validate: --rebuild of an empty folder", with_setup(lambda t, r: (t / "e").mkdir(),
                                                                  argv("validate", "--rebuild", "{t}/e")),
             names="e"))
    add(Case("bench: --sizes 0", argv("bench", "--sizes", "0"), names="--sizes"))
    add(Case("bench: --sizes abc", argv("bench", "--sizes", "abc"), names="abc"))
    add(Case("bench: --steps 0", argv("bench", "--sizes", "1000", "--steps", "0"), names="--steps"))
    add(Case("bench: --steps -5", argv("bench", "--sizes", "1000", "--steps", "-5"), names="--steps"))
    add(Case("bench: --repeats 0", argv("bench", "--sizes", "1000", "--steps", "10", "--repeats", "0"),
             names="--repeats"))
    add(Case("bench: --threads 0", argv("bench", "--sizes", "1000", "--threads", "0"), names="--threads"))
    add(Case("bench: --cache is a file", argv("bench", "--sizes", "1000", "--steps", "10", "--threads", "1",
                                             "--cache", "{c}"), names="c.toml"))
    # it goes on without the peer, settling a bed for longer than TIMEOUT: stopped once the table starts
    add(Case("bench: --peer liggghts without LIGGGHTS", argv("bench", "--sizes", "1000", "--steps", "10",
                                                              "--threads", "1", "--peer", "liggghts",
                                                              "--cache", "{t}/cache"),
             expect="either", names="liggghts", signal=signal.SIGINT, when=output_has("PSPS")))
    add(Case("reproduce: --apertures abc", argv("reproduce", "--out", "{t}/sw", "--apertures", "abc"), names="abc"))
    add(Case("reproduce: --apertures -1", argv("reproduce", "--out", "{t}/sw", "--apertures", "-1"),
             names="aperture"))
    add(Case("reproduce: --plan is binary", with_setup(lambda t, r: write(t / "p.toml", b"\xff\x00\xfe"),
                                                       argv("reproduce", "--out", "{t}/sw", "--plan", "{t}/p.toml")),
             names="p.toml"))
    add(Case("reproduce: --preset unknown", argv("reproduce", "--out", "{t}/sw", "--preset", "galactic"),
             names="galactic"))
    add(Case("unknown subcommand", argv("simulate"), names="simulate"))
    add(Case("no subcommand", argv(), names=""))
    # --- signals ---------------------------------------------------------------------------------
    slow = cfg(SLOW, name="slow.toml")

    def resume(t: Path) -> list[str]:
        return ["run", "--resume", str(t / "out"), "--threads", "1", "--plain"]

    for sig, label in ((signal.SIGTERM, "SIGTERM"), (signal.SIGINT, "SIGINT"), (signal.SIGHUP, "SIGHUP")):
        add(Case(f"{label} during import", slow, expect="either", signal=sig, when=seconds(0.3),
                 after=resume, may_change=("out",)))
        add(Case(f"{label} during settling, then --resume", slow, expect="either", signal=sig,
                 when=output_has("[settle_monodisperse]"), after=resume, may_change=("out",)))
        add(Case(f"{label} after the first checkpoint, then --resume", slow, expect="either", signal=sig,
                 when=has_checkpoint, after=resume, may_change=("out",)))
    # the discharge's first event line: its progress lines come at most every 10 s, after it ended
    add(Case("SIGINT during discharge, then --resume", slow, expect="either", signal=signal.SIGINT,
             when=output_has("orifice opened"), after=resume, may_change=("out",)))
    add(Case("SIGTERM at the second settling, then --resume", slow, expect="either", signal=signal.SIGTERM,
             when=output_has("size reduction:"), after=resume, may_change=("out",)))
    # a finished run has nothing to resume: without its summary and checkpoints --restart runs it again
    add(Case("SIGTERM during --resume itself", with_setup(
        lambda t, r: [damage("summary.json", how="remove")(t, r), damage("checkpoints", how="remove")(t, r)],
        argv("run", "--resume", "{r}", "--restart", "--threads", "1", "--plain")),
             needs_run=True, expect="either", signal=signal.SIGTERM, when=output_has("granular gas"),
             after=lambda t: ["info", str(t / "run")], may_change=("run",)))
    add(Case("SIGINT during cg", argv("cg", "{r}", "--width", "1rb", "--out", "{t}/f.nc", "--plain"),
             needs_run=True, expect="either", signal=signal.SIGINT, when=output_has("snapshot 1/"),
             after=lambda t: ["cg", str(t / "run"), "--width", "1rb", "--out", str(t / "f.nc"), "--plain"]))
    add(Case("SIGTERM during export-vtu", argv("export-vtu", "{r}", "--out", "{t}/s.vtu", "--contacts"),
             needs_run=True, expect="either", signal=signal.SIGTERM, when=seconds(1.2),
             after=lambda t: ["export-vtu", str(t / "run"), "--out", str(t / "s.vtu"), "--contacts"]))
    return C


def hashes(root: Path) -> dict[str, str]:
    """Every file under ``root`` but a run's lock file (whoever opens the run takes it)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in filenames:
            if name == ".lock":
                continue
            path = Path(dirpath) / name
            rel = str(path.relative_to(root))
            try:
                st = path.lstat()
                if stat.S_ISLNK(st.st_mode):
                    out[rel] = "link:" + os.readlink(path)
                elif stat.S_ISREG(st.st_mode):
                    if st.st_mode & stat.S_IRUSR == 0 and os.geteuid() != 0:
                        out[rel] = f"unreadable:{st.st_size}"
                    else:
                        out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
                else:
                    out[rel] = f"special:{stat.S_IFMT(st.st_mode)}"
            except OSError as error:
                out[rel] = f"error:{error.errno}"
    return out


@dataclass
class Step:
    rc: int
    out: str
    err: str
    timed_out: bool = False
    missed: bool = False  # the moment for the signal never came


def execute(command: list[str], cwd: Path, case: Case, with_signal: bool) -> Step:
    env = {**os.environ, "COLUMNS": "200", **case.env}
    proc = subprocess.Popen(CLI + command, cwd=cwd, stdin=subprocess.PIPE if case.stdin else subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    if not (with_signal and case.signal):
        try:
            out, err = proc.communicate(input=case.stdin, timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            err += b"\n[sweep: timed out]"
            return Step(proc.returncode, out.decode(errors="replace"), err.decode(errors="replace"), timed_out=True)
        return Step(proc.returncode, out.decode(errors="replace"), err.decode(errors="replace"))
    # read stdout in the background while waiting for the moment to send the signal
    chunks: list[bytes] = []
    errs: list[bytes] = []
    import threading

    def pump(stream, into):
        for line in iter(stream.readline, b""):
            into.append(line)
    threads = [threading.Thread(target=pump, args=(proc.stdout, chunks), daemon=True),
               threading.Thread(target=pump, args=(proc.stderr, errs), daemon=True)]
    for th in threads:
        th.start()
    start, sent = time.monotonic(), False
    while proc.poll() is None and time.monotonic() - start < TIMEOUT:
        if case.when(cwd, b"".join(chunks).decode(errors="replace")):
            proc.send_signal(case.signal)
            sent = True
            break
        time.sleep(0.02)
    hung = False
    try:
        proc.wait(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        hung = True
        errs.append(b"\n[sweep: timed out after the signal]")
    for th in threads:
        th.join(timeout=5)
    err = b"".join(errs).decode(errors="replace")
    if not sent:
        err += "\n[sweep: the moment never came; the signal was not sent]"
    return Step(proc.returncode, b"".join(chunks).decode(errors="replace"), err, timed_out=hung, missed=not sent)


def first_line(text: str) -> str:
    for line in text.splitlines():
        if line.strip():
            return line.strip()[:240]
    return ""


def judge(step: Step, expect: str, names: str, sent: int | None) -> str:
    if "Traceback (most recent call last)" in step.err:
        return "traceback"
    if step.timed_out:
        return "hang"
    if step.missed:
        return "signal missed"
    if step.rc < 0 and -step.rc != (sent or 0):
        return "crash"
    if step.rc < 0 or (sent and step.rc in (128 + sent, 130)):
        return "clean"  # the signal it was sent did what it does
    if step.rc == 0:
        return "silent wrong" if expect == "refuse" else "clean"
    if expect == "ok":
        return "wrong refusal"
    lines = [ln for ln in step.err.splitlines() if ln.strip() and not ln.startswith("siloflow: warning:")]
    if sent and lines and lines[-1].startswith("siloflow: interrupted"):
        return "clean"
    if len(lines) != 1 or not lines[0].startswith("siloflow: error: "):
        return "unclear error"
    if names and names.lower() not in lines[0].lower():
        return "unclear error"
    return "clean"


def run_case(case: Case, finished: Path) -> dict:
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="sweep-") as tmp:
        t = Path(tmp)
        r = t / "run"
        if case.needs_run:
            shutil.copytree(finished, r, symlinks=True)
        try:
            command = case.setup(t, r)
        except Exception as error:  # a setup the machine does not allow
            return {"case": case.name, "outcome": "skipped", "command": "", "err": f"setup: {error}",
                    "seconds": 0.0}
        names = case.names.replace("{c}", str(t / "c.toml")).replace("{t}", str(t)).replace("{r}", str(r))
        before = hashes(t)
        step = execute(command, t, case, with_signal=True)
        outcome = judge(step, case.expect, names, case.signal)
        steps = [step]
        if case.after and outcome == "clean":
            second = execute(case.after(t), t, case, with_signal=False)
            steps.append(second)
            outcome = judge(second, case.after_expect, "", None)
            command = command + ["&&"] + case.after(t)
        after = hashes(t)
        allowed = tuple(p.rstrip("/") + "/" for p in case.may_change)
        lost = [k for k, v in before.items() if not k.startswith(allowed) and after.get(k) != v]
        if lost and outcome in ("clean", "silent wrong", "wrong refusal", "unclear error"):
            outcome = "data lost"
        # restore permissions so that the temporary directory can go
        for dirpath, dirnames, filenames in os.walk(t):
            for name in dirnames + filenames:
                with_mode = Path(dirpath) / name
                if not with_mode.is_symlink():
                    try:
                        with_mode.chmod(0o700)
                    except OSError:
                        pass
        t.chmod(0o700)
        shown = " ".join(c if c and " " not in c else repr(c) for c in command).replace(str(t), "$T")
        bad = steps[-1] if outcome != "clean" else steps[0]
        err = first_line(bad.err)
        if outcome == "traceback":  # and what was raised
            err += " ... " + bad.err.strip().splitlines()[-1][:200]
        return {"case": case.name, "outcome": outcome, "command": shown[:300],
                "err": (err or f"(no stderr; exit {bad.rc})").replace(str(t), "$T"),
                "rc": [s.rc for s in steps], "lost": lost[:3], "seconds": time.monotonic() - started}


def safely(case: Case, finished: Path) -> dict:
    try:
        result = run_case(case, finished)
    except Exception as error:  # the sweep's own failure: say so and go on
        result = {"case": case.name, "outcome": "skipped", "command": "", "err": f"sweep: {error!r}", "seconds": 0.0}
    print(f"  {result['outcome']:<14} {case.name}", flush=True)
    return result


def make_finished(root: Path) -> Path:
    config = write(root / "base.toml", to_toml(merged()))
    done = subprocess.run(CLI + ["run", str(config), "--out", str(root / "run"), "--threads", "1", "--plain"],
                          capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        sys.exit(f"the finished run for the cases failed: {done.stderr}")
    return root / "run"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", default="")
    p.add_argument("--json", type=Path, help="also write every case's result here")
    args = p.parse_args()
    # a sweep started in the background (`cmd &`) ignores SIGINT and its cases would inherit that:
    # a handler (unlike SIG_IGN) is reset to the default in the children
    signal.signal(signal.SIGINT, signal.default_int_handler)
    started = time.monotonic()
    chosen = [c for c in cases() if args.only.lower() in c.name.lower()]
    print(f"{len(chosen)} cases", flush=True)
    with tempfile.TemporaryDirectory(prefix="sweep-base-") as base:
        finished = make_finished(Path(base))
        plain = [c for c in chosen if c.signal is None]
        timed = [c for c in chosen if c.signal is not None]
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            results = list(pool.map(lambda c: safely(c, finished), plain))
        results += [safely(c, finished) for c in timed]  # one at a time: their moments are timed
    counts: dict[str, int] = {}
    for res in results:
        counts[res["outcome"]] = counts.get(res["outcome"], 0) + 1
    print(f"\n{'outcome':<16}{'cases':>6}")
    for outcome in ("clean", "traceback", "crash", "data lost", "silent wrong", "unclear error", "wrong refusal",
                    "hang", "signal missed", "skipped"):
        print(f"{outcome:<16}{counts.get(outcome, 0):>6}")
    print(f"{'total':<16}{len(results):>6}")
    print("\nnot clean:")
    for res in results:
        if res["outcome"] != "clean":
            print(f"- [{res['outcome']}] {res['case']}: `siloflow {res['command']}` -> {res['err']}"
                  + (f" (changed: {', '.join(res['lost'])})" if res.get("lost") else ""))
    print(f"\n{len(results)} cases in {time.monotonic() - started:.0f} s")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
