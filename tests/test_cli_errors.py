"""Bad input at the command line: one line naming the value or path, exit 2, nothing created or changed."""

import json
import os
import shutil
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest
from conftest import file_tree

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import kill_points  # noqa: E402

from siloflow.cli import main  # noqa: E402
from siloflow.experiments import SiloRun, config_from_dict  # noqa: E402


LIGGGHTS_BED = Path(__file__).parent / "data" / "liggghts" / "bed.dump"


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    directory = tmp_path_factory.mktemp("cli") / "run"
    SiloRun.create(config_from_dict(kill_points.CONFIG, "small", preset="tiny"), directory, threads=1).run()
    return directory


@contextmanager
def tmpfs(path: Path, options: str):
    """A small file system mounted at ``path`` (root only; the test is skipped elsewhere)."""
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.decode().strip()})")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=True)


def bad_config(text: str):
    """The case's argv maker: ``run`` with a tiny-preset config file ending in ``text``."""
    def make(tmp: Path, run: Path) -> list[str]:
        path = tmp / "bad.toml"
        path.write_text('preset = "tiny"\n' + text)
        return ["run", str(path), "--out", str(tmp / "out")]
    return make


def run_copy(finished: Path, tmp: Path, damage=None) -> str:
    directory = tmp / "copy"
    shutil.copytree(finished, directory)
    if damage:
        damage(directory)
    return str(directory)


def info_without_window(directory: Path):
    summary = json.loads((directory / "summary.json").read_text())
    summary["flow"] = {"steady": True, "W_f": {"mean": 1.0, "uncertainty": 0.1, "unit": "kg/s"}}
    (directory / "summary.json").write_text(json.dumps(summary))


# (id, argv made from the temporary directory t and the finished run r, what the line must name)
CASES = [
    ("out under a file", lambda t, r: (t / "afile").write_text("x") and
     ["run", "--preset", "tiny", "--out", str(t / "afile" / "run")], "afile/run: Not a directory"),
    ("out in /proc", lambda t, r: ["run", "--preset", "tiny", "--out", "/proc/siloflow-run"], "/proc/siloflow-run"),
    ("out in /sys", lambda t, r: ["run", "--preset", "tiny", "--out", "/sys/siloflow/run"], "/sys/siloflow"),
    ("config is a directory", lambda t, r: ["run", str(t), "--out", str(t / "out")], "is a directory"),
    ("binary config", lambda t, r: (t / "bin.toml").write_bytes(b"\x00\xff\xfe\x81 = 1") and
     ["run", str(t / "bin.toml"), "--out", str(t / "out")], "bin.toml' is not UTF-8 text"),
    ("1e9 particles", bad_config("[particles]\ncount = 1000000000\n"),
     "particles.count = 1000000000 with 7 species needs about"),
    ("1e20 particles", bad_config("[particles]\ncount = 100000000000000000000\n"),
     "particles.count = 100000000000000000000"),
    ("100,000 species", bad_config("[particles]\nspecies_count = 100000\n"), "with 100000 species needs about"),
    ("k_n = 1e300", bad_config("[material]\nnormal_stiffness = 1e300\n"), "normal_stiffness = 1e+300"),
    ("density = 1e-300", bad_config("[particles]\ndensity = 1e-300\n"), "particles.density = 1e-300"),
    ("dt = inf", bad_config("[numerics]\ndt = inf\nforce_dt = true\n"), "numerics.dt = inf"),
    ("a radius of 1e-9 m", bad_config("[particles]\ncount = 400\nradii = [0.015625, 1e-9]\n[protocol]\n"
                                      "settle_max_time = 0.3\n"), "steps for the protocol, more than 1e+10: "
     "particles.radii from 1e-09 m"),
    ("empty config", lambda t, r: (t / "empty.toml").write_text("# nothing yet\n") and
     ["run", str(t / "empty.toml"), "--out", str(t / "out")], "empty.toml sets nothing: name a preset"),
    ("deeply nested array", bad_config("seed = " + "[" * 5000 + "]" * 5000 + "\n"), "nest too deeply"),
    ("snapshots finer than rows", bad_config("[measurements]\ninterval = 0.01\n[output]\nsnapshot_interval = 0.005\n"),
     "output.snapshot_interval = 0.005 s is shorter than measurements.interval = 0.01 s"),
    ("rows longer than the discharge", bad_config("[measurements]\ninterval = 10.0\n"),
     "measurements.interval = 10.0 s is longer than protocol.discharge_duration"),
    ("--threads 999", lambda t, r: ["run", "--preset", "tiny", "--out", str(t / "out"), "--threads", "999"],
     "--threads 999"),
    ("--workers 0", lambda t, r: ["reproduce", "--out", str(t / "sweep"), "--workers", "0"], "--workers 0"),
    ("unreachable scheduler", lambda t, r: ["reproduce", "--out", str(t / "sweep"), "--scheduler",
                                            "tcp://127.0.0.1:9"], "--scheduler tcp://127.0.0.1:9"),
    ("info: corrupt status.json", lambda t, r: ["info", run_copy(r, t, lambda d: (d / "status.json").write_bytes(
        b"\x00garbage"))], "status.json is damaged"),
    ("info: binary flow.csv", lambda t, r: ["info", run_copy(r, t, lambda d: (d / "flow.csv").write_bytes(
        b"\xff\xfe\x00\x01"))], "flow.csv is damaged"),
    ("info: summary without window", lambda t, r: ["info", run_copy(r, t, info_without_window)],
     "summary.json is incomplete"),
    ("export --time -100", lambda t, r: ["export-vtu", run_copy(r, t), "--time", "-100"], "--time -100.0"),
    ("export --time 1e9", lambda t, r: ["export-vtu", run_copy(r, t), "--time", "1e9"], "--time 1000000000.0"),
    ("export --time and --index", lambda t, r: ["export-vtu", run_copy(r, t), "--time", "0.0", "--index", "5"],
     "--time 0.0 and --index 5: give one of them"),
    ("export --time nan", lambda t, r: ["export-vtu", run_copy(r, t), "--time", "nan"], "--time nan"),
    ("cg --width 1e6", lambda t, r: ["cg", run_copy(r, t), "--width", "1e6"], "--width 1e6"),
    ("cg --width 1e-300", lambda t, r: ["cg", run_copy(r, t), "--width", "1e-300"],
     "--width 1e-300 (points min(σ, r_b)/2 apart): grid 'rz' with points 5e-301 m apart would have"),
    ("cg --spacing 1e-9", lambda t, r: ["cg", run_copy(r, t), "--width", "1rb", "--spacing", "1e-9"],
     "--spacing 1e-9: grid 'rz'"),
    ("cg --t-min nan", lambda t, r: ["cg", run_copy(r, t), "--width", "1rb", "--t-min", "nan"], "--t-min nan"),
    ("cg --width -1rb", lambda t, r: ["cg", run_copy(r, t), "--width", "-1rb"],
     "--width '-1rb': not a positive, finite length"),
    # one length syntax: a number with an optional unit m, mm or rb
    ("cg --width 2pc", lambda t, r: ["cg", run_copy(r, t), "--width", "2pc"],
     "--width '2pc': not a length: the unit 'pc' is not m, mm or rb (a bare number is in metres)"),
    ("cg --spacing 0mm", lambda t, r: ["cg", run_copy(r, t), "--width", "1rb", "--spacing", "0mm"],
     "--spacing '0mm': not a positive, finite length"),
    ("cg --cylinder-radius 12rb on a run", lambda t, r: ["cg", run_copy(r, t), "--width", "1rb", "--cylinder-radius",
                                                         "12rb"], "--cylinder-radius 12rb goes with a LIGGGHTS"),
    ("reproduce --apertures 4,4.5in", lambda t, r: ["reproduce", "--out", str(t / "sweep"), "--apertures", "4,4.5in"],
     "--apertures '4,4.5in': '4.5in' is not a length: the unit 'in' is not m, mm or rb (a bare number is in r_b)"),
    ("reproduce --widths 0.5,one", lambda t, r: ["reproduce", "--out", str(t / "sweep"), "--widths", "0.5,one"],
     "--widths '0.5,one': 'one' is not a length in r_b"),
    ("reproduce --apertures 1m", lambda t, r: ["reproduce", "--out", str(t / "sweep"), "--apertures", "1m"],
     "aperture 64.0 r_b does not fit in the silo"),
    ("cg --timestep 0", lambda t, r: ["cg", str(LIGGGHTS_BED), "--width", "0.004", "--timestep", "0",
                                      "--out", str(t / "f.nc")], "--timestep 0.0: the time step must be a positive"),
    ("cg --timestep nan", lambda t, r: ["cg", str(LIGGGHTS_BED), "--width", "0.004", "--timestep", "nan",
                                        "--out", str(t / "f.nc")], "--timestep nan"),
    # --force replaces a regular file only
    ("export --force onto /dev/null", lambda t, r: ["export-vtu", run_copy(r, t), "--out", "/dev/null", "--force"],
     "/dev/null is a device"),
    ("export --force onto a FIFO", lambda t, r: os.mkfifo(t / "pipe") or
     ["export-vtu", run_copy(r, t), "--out", str(t / "pipe"), "--force"], "pipe is not a regular file"),
    ("cg --force onto a directory", lambda t, r: (t / "dir").mkdir() or
     ["cg", run_copy(r, t), "--width", "1rb", "--out", str(t / "dir"), "--force"], "dir is a directory"),
    ("export --force onto the run's snapshot", lambda t, r: ["export-vtu", run_copy(r, t), "--out",
                                                            str(t / "copy" / "snapshots" / "000000.h5"), "--force"],
     "an output never replaces what it reads"),
    ("cg --force onto the run's config", lambda t, r: ["cg", run_copy(r, t), "--width", "1rb", "--out",
                                                       str(t / "copy" / "config.toml"), "--force"],
     "an output never replaces what it reads"),
    ("cg --force onto its dump", lambda t, r: shutil.copy(LIGGGHTS_BED, t / "bed.dump") and
     ["cg", str(t / "bed.dump"), "--width", "0.004", "--out", str(t / "bed.dump"), "--force"],
     "an output never replaces what it reads"),
    ("cg --force onto a link", lambda t, r: (t / "target.nc").write_text("x") and (t / "link.nc").symlink_to(
        t / "target.nc") or ["cg", run_copy(r, t), "--width", "1rb", "--out", str(t / "link.nc"), "--force"],
     "link.nc is a symbolic link"),
    # refused, not accepted or waited on
    ("fewer particles than species", bad_config("[particles]\ncount = 3\n"),
     "particles.count = 3 is fewer than the 7 species"),
    ("seed of 2**64", bad_config("seed = 18446744073709551616\n"), "seed = 18446744073709551616"),
    ("radii over big_radius", bad_config("[particles]\nradii = [0.03, 0.02]\n"),
     "particles.radii = [0.03, 0.02] holds 0.03 m, larger than particles.big_radius"),
    ("a 5000-digit count", bad_config("[particles]\ncount = " + "9" * 5000 + "\n"),
     "particles.count = 999999999999… (5000 digits) has more digits than Python reads"),
    ("config /dev/zero", lambda t, r: ["config", "/dev/zero"], "config file '/dev/zero' is a device"),
    ("config a FIFO", lambda t, r: os.mkfifo(t / "fifo.toml") or ["run", str(t / "fifo.toml"), "--out",
                                                                 str(t / "out")], "fifo.toml' is a FIFO"),
    ("--out ''", lambda t, r: ["run", "--preset", "tiny", "--out", ""], "--out '': an empty path"),
    ("out among someone's files", lambda t, r: (t / "mine").mkdir() or (t / "mine" / "thesis.tex").write_text("x")
     and ["run", "--preset", "tiny", "--out", str(t / "mine")], "mine holds files that are not a run's (thesis.tex)"),
    ("--force among someone's files", lambda t, r: (t / "mine").mkdir() or (t / "mine" / "a.txt").write_text("x")
     and ["run", "--preset", "tiny", "--out", str(t / "mine"), "--force"], "holds files that are not a run's"),
    ("info: flow.csv a FIFO", lambda t, r: ["info", run_copy(r, t, lambda d: (d / "flow.csv").unlink() or os.mkfifo(
        d / "flow.csv"))], "flow.csv is a FIFO"),
    ("cg --blocks 1000000", lambda t, r: ["cg", run_copy(r, t), "--width", "1rb", "--blocks", "1000000"],
     "--blocks 1000000: more blocks than the"),
    ("cg --pairs on a run", lambda t, r: (t / "pairs.txt").write_text("x") and
     ["cg", run_copy(r, t), "--width", "1rb", "--pairs", str(t / "pairs.txt")],
     "pairs.txt goes with a LIGGGHTS particle dump"),
    ("cg --cylinder-radius -1", lambda t, r: ["cg", str(LIGGGHTS_BED), "--width", "0.004", "--cylinder-radius", "-1",
                                              "--out", str(t / "f.nc")], "--cylinder-radius '-1': not a positive"),
    ("validate --out a file", lambda t, r: (t / "f.txt").write_text("x") and
     ["validate", run_copy(r, t), "--out", str(t / "f.txt")], "f.txt is not a directory"),
    ("reproduce --out a file", lambda t, r: (t / "f.txt").write_text("x") and
     ["reproduce", "--out", str(t / "f.txt")], "f.txt is not a directory"),
    ("export --index 99999", lambda t, r: ["export-vtu", run_copy(r, t), "--index", "99999"],
     "--index 99999: snapshot index 99999 is not in"),
    ("export --index -99999", lambda t, r: ["export-vtu", run_copy(r, t), "--index", "-99999"],
     "--index -99999: snapshot index -99999 is out of range"),
    ("bench --steps 0", lambda t, r: ["bench", "--sizes", "1000", "--steps", "0"], "--steps 0: must be a whole"),
    ("bench --repeats 0", lambda t, r: ["bench", "--sizes", "1000", "--repeats", "0"], "--repeats 0: must be"),
    ("bench --cache a file", lambda t, r: (t / "f.txt").write_text("x") and
     ["bench", "--sizes", "1000", "--steps", "10", "--cache", str(t / "f.txt")], "--cache"),
]


@pytest.mark.parametrize("make, names", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_one_line_exit_2_nothing_changed(make, names, finished, tmp_path, capsys):
    argv = make(tmp_path, finished)
    before = file_tree(tmp_path), file_tree(finished)
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("siloflow: error: ") and names in err[0], err
    assert (file_tree(tmp_path), file_tree(finished)) == before


def test_read_only_file_system(finished, tmp_path, capsys):
    copy = run_copy(finished, tmp_path)
    with tmpfs(tmp_path / "ro", "size=4m") as ro:
        shutil.copytree(finished, ro / "finished")
        shutil.copytree(finished, ro / "unfinished")
        (ro / "unfinished" / "summary.json").unlink()
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        before = file_tree(ro)
        assert main(["run", "--resume", str(ro / "finished")]) == 0  # it is finished: nothing to write
        assert "nothing to do" in capsys.readouterr().out
        assert main(["run", "--resume", str(ro / "unfinished")]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert "unfinished" in line and "Read-only file system" in line, line
        assert file_tree(ro) == before
    with tmpfs(tmp_path / "ro2", "ro,size=1m") as ro:
        for argv in (["run", "--preset", "tiny", "--out", str(ro / "run")],
                     ["cg", copy, "--width", "1rb", "--out", str(ro / "fields.nc")],
                     ["export-vtu", copy, "--out", str(ro / "last.vtu")]):
            assert main(argv) == 2
            (line,) = capsys.readouterr().err.strip().splitlines()
            assert "Read-only file system" in line and str(ro) in line, line
        assert list(ro.iterdir()) == []


def test_full_disk(finished, tmp_path, capsys):
    """A disk that fills up: a new run leaves nothing behind, cg and export-vtu no partial file."""
    copy = run_copy(finished, tmp_path)
    with tmpfs(tmp_path / "full", "size=16k") as full:
        for argv in (["run", "--preset", "tiny", "--out", str(full / "run"), "--plain"],
                     ["cg", copy, "--width", "1rb", "--out", str(full / "fields.nc"), "--plain"],
                     ["export-vtu", copy, "--out", str(full / "last.vtu")]):
            assert main(argv) == 2
            errors = [line for line in capsys.readouterr().err.strip().splitlines()]
            assert len(errors) == 1 and "no space left on the device" in errors[0], errors
            assert list(full.iterdir()) == [], argv


def test_advice_after_an_interruption_is_only_what_works(finished, tmp_path):
    """Ctrl-C: resume advice for a run with a checkpoint, start-again for one without, the same
    command for a reproduction, nothing for commands that cannot continue."""
    from argparse import Namespace

    from siloflow.cli import _continue_advice

    assert _continue_advice(Namespace(command="run", out=str(finished), resume=None)) == (
        f"; continue with `siloflow run --resume {finished}`")
    assert _continue_advice(Namespace(command="run", out=None, resume=str(finished))).endswith(f"--resume {finished}`")
    assert "start it again" in _continue_advice(Namespace(command="run", out=str(tmp_path / "new"), resume=None))
    assert _continue_advice(Namespace(command="reproduce")) == "; continue with the same command"
    assert _continue_advice(Namespace(command="cg")) == ""


def _garbage_snapshot(directory: Path):
    (directory / "snapshots" / "000001.h5").write_bytes(b"\x00garbage")


def _bad_time_attribute(directory: Path):
    import h5py

    with h5py.File(directory / "snapshots" / "000001.h5", "r+") as f:
        f["snapshots/000001"].attrs["time"] = "abc"


@pytest.mark.parametrize("damage", [_garbage_snapshot, _bad_time_attribute], ids=["garbage", "time 'abc'"])
def test_info_names_an_unreadable_snapshot_and_goes_on(damage, finished, tmp_path, capsys):
    """One damaged snapshot: info warns, naming the file, lists the others and exits 0."""
    copy = Path(run_copy(finished, tmp_path, damage))
    count = len(list((copy / "snapshots").glob("*.h5")))
    before = file_tree(tmp_path)
    capsys.readouterr()
    assert main(["info", str(copy)]) == 0
    out, err = capsys.readouterr()
    (line,) = err.strip().splitlines()
    assert line.startswith("siloflow: warning: ") and "snapshots/000001.h5" in line, line
    assert f"snapshots  {count - 1}" in out
    assert file_tree(tmp_path) == before


SMALL_TOML = """preset = "tiny"
seed = 5
[particles]
count = 120
[material]
youngs_modulus = 1.2e7
[silo]
cylinder_radius = 0.125
orifice_radius = 0.046875
[protocol]
gas_solid_fraction = 0.38
settle_threshold = 1e-3
settle_max_time = 0.3
discharge_duration = 0.1
[numerics]
dt_fraction = 0.05
[measurements]
interval = 0.02
[output]
snapshot_interval = 0.02
checkpoint_interval = 0.1
"""


@pytest.mark.parametrize("after", ["_snapshot", "_checkpoint"], ids=["before a checkpoint", "after a checkpoint"])
def test_a_run_directory_removed_mid_run_is_named(after, tmp_path, capsys, monkeypatch):
    """Someone deletes the run directory while the run writes: the line says so (not that the
    run stopped before its first checkpoint), exit 2, nothing is left behind."""
    original = getattr(SiloRun, after)

    def then_remove(run, *args, **kw):
        result = original(run, *args, **kw)
        shutil.rmtree(run.directory, ignore_errors=True)
        return result

    monkeypatch.setattr(SiloRun, after, then_remove)
    (tmp_path / "small.toml").write_text(SMALL_TOML)
    out = tmp_path / "run"
    before = file_tree(tmp_path)
    capsys.readouterr()
    assert main(["run", str(tmp_path / "small.toml"), "--out", str(out), "--plain", "--threads", "1"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == f"siloflow: error: the run directory {out} was removed while the run wrote to it", line
    assert file_tree(tmp_path) == before


def test_too_little_memory_to_start_is_one_line(tmp_path):
    """Under a tight address-space limit (ulimit -v) the imports fail, the package's own first one
    (Numba) included: one line, exit 2, no traceback, at every limit from loose to tight."""
    import resource

    def limited(mib):
        return lambda: resource.setrlimit(resource.RLIMIT_AS, (mib * 2**20, resource.RLIM_INFINITY))

    command = [sys.executable, "-m", "siloflow.cli", "info", str(tmp_path / "nonexistent")]
    failed = 0
    for mib in range(480, 150, -30):
        done = subprocess.run(command, capture_output=True, text=True, timeout=120, preexec_fn=limited(mib))
        err = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(err) == 1, (mib, done.stderr[-2000:])
        if "nonexistent" not in err[0]:  # not the usual answer: the start failed
            assert err[0].startswith("siloflow: error: not enough memory to start (address space limited to "), err
            failed += 1
    assert failed, "no limit made the start fail"


STOP_AT_NUMBA = """
import sys
sys.argv = ["siloflow", "info", "nonexistent"]  # the command line, as the console script starts it


class Stop:  # the package's first heavy import (Numba) fails
    def find_spec(self, name, path=None, target=None):
        if name == "numba":
            raise {error}


sys.meta_path.insert(0, Stop())
from siloflow.cli import main
sys.exit(main())
"""


@pytest.mark.parametrize("error, code, line", [
    ("KeyboardInterrupt", 130, "siloflow: interrupted"),
    ("MemoryError", 2, "siloflow: error: not enough memory to start (MemoryError: no details)"),
], ids=["Ctrl-C", "out of memory"])
def test_a_start_stopped_inside_the_package_import_is_one_line(error, code, line, tmp_path):
    """Ctrl-C or a MemoryError while ``import siloflow`` loads Numba: the line, not a traceback."""
    done = subprocess.run([sys.executable, "-c", STOP_AT_NUMBA.format(error=error)], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path)
    assert (done.returncode, done.stderr.strip()) == (code, line), done.stderr[-2000:]


def test_coarse_graining_in_too_little_memory_is_one_line(finished, tmp_path):
    """cg under a limit that lets it load but not compile and start its threads (where LLVM and
    libgomp fail in native code): refused in one line before that, exit 2, no file written; a
    limit this machine can work in gives the fields."""
    import resource

    copy = run_copy(finished, tmp_path)
    refused = 0
    for mib in (420, 440, 460):
        fields = Path(copy) / "fields.nc"
        fields.unlink(missing_ok=True)
        done = subprocess.run([sys.executable, "-m", "siloflow.cli", "cg", copy, "--width", "1rb", "--plain"],
                              capture_output=True, text=True, timeout=600, preexec_fn=lambda: resource.setrlimit(
                                  resource.RLIMIT_AS, (mib * 2**20, resource.RLIM_INFINITY)))
        if done.returncode == 0:
            assert fields.is_file()
            continue
        err = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(err) == 1 and "siloflow: error: " in err[0], (mib, done.stderr[-2000:])
        assert "memory" in err[0], err
        assert not fields.exists()
        refused += 1
    if not refused:
        pytest.skip("cg ran in every limit tried here")


@pytest.mark.parametrize("existing", [False, True], ids=["new directory", "existing empty directory"])
def test_out_of_memory_before_the_first_checkpoint_leaves_nothing(existing, tmp_path, capsys, monkeypatch):
    """The engine cannot be allocated: one line, exit 2, and the run's directory (or, in a
    directory that was there before, the files it wrote) removed, as for a full disk."""
    from siloflow.engine.engine import Engine

    def no_memory(self, *args, **kw):
        raise MemoryError

    monkeypatch.setattr(Engine, "__init__", no_memory)
    (tmp_path / "small.toml").write_text(SMALL_TOML)
    out = tmp_path / "run"
    if existing:
        out.mkdir()
    before = file_tree(tmp_path)
    capsys.readouterr()
    assert main(["run", str(tmp_path / "small.toml"), "--out", str(out), "--plain", "--threads", "1"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("siloflow: error: out of memory before the first checkpoint of the run; ") and \
        str(out) in line, line
    assert file_tree(tmp_path) == before
