"""Command line: ``siloflow run | info | config | export-vtu | cg | reproduce | validate | bench``."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import resource  # here, not when memory runs out: loading it then fails too
import sys
import time
import warnings
from dataclasses import dataclass, replace
from decimal import Decimal
from pathlib import Path



def _start_failure(error: BaseException) -> str | None:
    """The one line for a failure to load what the command needs for want of memory (a tight
    ``ulimit -v``: a MemoryError, or a dependency's ImportError such as "failed to map segment
    from shared object"); None for anything else (a missing module, a siloflow bug)."""
    if isinstance(error, ImportError) and (isinstance(error, ModuleNotFoundError) or
                                           (error.name or "").split(".")[0] == "siloflow"):
        return None
    if not isinstance(error, (MemoryError, ImportError, OSError)):
        return None
    limit = resource.getrlimit(resource.RLIMIT_AS)[0]
    if not isinstance(error, MemoryError) and limit == resource.RLIM_INFINITY:
        return None  # no address-space limit: not a matter of memory
    where = f"address space limited to {limit / 2**20:.0f} MiB (ulimit -v); " if limit != resource.RLIM_INFINITY else ""
    cause = " ".join(str(error).split()) or "no details"
    return f"not enough memory to start ({where}{type(error).__name__}: {cause})"


def _importing(error: BaseException) -> bool:
    """Whether ``error`` was raised while a module was being imported (importlib's frames may be
    trimmed from the traceback; a module's body is not)."""
    tb = error.__traceback__
    while tb is not None:
        code = tb.tb_frame.f_code
        if code.co_filename.startswith("<frozen importlib") or code.co_name == "<module>":
            return True
        tb = tb.tb_next
    return False


def _refuse_tight_address_space(command: str, need: int) -> None:
    """Under ``ulimit -v``, refuse before compiling kernels and starting threads when less than
    ``need`` bytes of address space are left: there the failures come from native code (LLVM's
    std::bad_alloc, libgomp's thread creation, a segfault), which no handler can turn into a line."""
    limit = resource.getrlimit(resource.RLIMIT_AS)[0]
    if limit == resource.RLIM_INFINITY:
        return
    try:
        used = int(re.search(r"VmSize:\s+(\d+) kB", Path("/proc/self/status").read_text()).group(1)) * 1024
    except (OSError, AttributeError, ValueError):
        return
    if limit - used < need:
        raise RunError(f"not enough memory for `siloflow {command}`: address space limited to {limit / 2**20:.0f} MiB "
                       f"(ulimit -v), {used / 2**20:.0f} MiB of it taken by loading; it needs about "
                       f"{need / 2**20:.0f} MiB more")


_INTERRUPTED = "interrupted"
try:  # what the commands need; under a tight memory limit, main() says so in one line
    from . import _START_ERROR
    if _START_ERROR is not None:  # the package's own start failed: named here, not as a traceback
        raise _START_ERROR
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from . import DEVICES, __version__, resolve_device, threading_info
    from .experiments import (PRESETS, CheckpointError, ConfigError, RunError, RunFinished, SiloRun, checkpoints,
                              load_config, run_directory_info, thread_shares)
    from .io import RunDirectory, SnapshotSeries, is_liggghts_dump, refuse_unless_regular, snapshot_to_vtu
    from .io.rundir import LOCK, RUN_FILES, os_error_line
    from .io.snapshots import Unreadable
except (MemoryError, ImportError, OSError) as _error:
    _START_FAILURE = _start_failure(_error)
    if _START_FAILURE is None:
        raise
except KeyboardInterrupt:  # Ctrl-C while loading: the same line as at any later moment
    _START_FAILURE = _INTERRUPTED
else:
    _START_FAILURE = None


def _line(v: dict) -> str:
    parts = [f"t = {v['time']:.4f} s", f"{v['psps'] / 1e6:.2f} M particle-steps/s", f"in silo {v['n_in_silo']}"]
    if "W_f" in v:
        parts.append(f"W_f {v['W_f']:.3g} kg/s")
    if "ratio" in v:
        parts.append(f"E_kin/E_pot {v['ratio']:.2e} (→ {v['threshold']:.0e})")
    return " | ".join(parts)


def _fraction(v: dict, start: float) -> float:
    """Progress of a phase: simulated time over the duration, or for settling E_kin/E_pot on a log
    scale from ``start`` down to the threshold."""
    if "duration" in v:
        return min(1.0, v["time"] / v["duration"])
    ratio, threshold = v["ratio"], v["threshold"]
    if not math.isfinite(ratio) or ratio >= start:
        return 0.0
    return min(1.0, math.log(start / ratio) / math.log(start / threshold))


class RichReporter:
    """A progress bar per phase (settling: E_kin/E_pot on a log scale towards the threshold;
    discharge: simulated time) with the speed, particles in the silo and W_f."""

    def __init__(self, console: Console):
        self.progress = Progress(TextColumn("[bold]{task.description:<20}"), BarColumn(), TimeElapsedColumn(),
                                 TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
                                 console=console, transient=False)
        self.tasks: dict[str, int] = {}
        self.starts: dict[str, float] = {}

    def start(self, run):
        self.progress.start()

    def update(self, run, **v):
        phase = v["phase"]
        if phase not in self.tasks:
            self.tasks[phase] = self.progress.add_task(phase, total=1000, info="")
        start = 0.0
        if "ratio" in v and math.isfinite(v["ratio"]):  # progress from the highest ratio so far
            start = self.starts[phase] = max(self.starts.get(phase, 0.0), v["ratio"], 10 * v["threshold"])
        self.progress.update(self.tasks[phase], completed=1000 * _fraction(v, start), info=_line(v))

    def event(self, message):
        self.progress.console.print(message)

    def stop(self):
        self.progress.stop()


class PlainReporter:
    """For logs and pipes: one line per event and a progress line at most every ``every`` s."""

    def __init__(self, stream=sys.stdout, every: float = 10.0):
        self.stream, self.every, self.last = stream, every, -math.inf

    def start(self, run):
        pass

    def update(self, run, **v):
        now = time.monotonic()
        if now - self.last >= self.every:
            self.last = now
            print(f"[{v['phase']}] {_line(v)}", file=self.stream, flush=True)

    def event(self, message):
        print(message, file=self.stream, flush=True)

    def stop(self):
        pass


def _cmd_run(args) -> int:
    console = Console()
    reporter = RichReporter(console) if console.is_terminal and not args.plain else PlainReporter()
    if args.resume is not None:
        directory = args.out if args.resume is True else Path(args.resume)
        if directory is None:
            raise RunError("--resume needs the run directory (--resume DIR or --out DIR --resume)")
        if args.config is not None or args.preset is not None:
            raise RunError("--resume continues a run with its own config.toml; do not pass CONFIG or --preset")
        try:
            run = SiloRun.resume(directory, threads=args.threads, reporter=reporter, device=args.device,
                                 restart=args.restart)
        except RunFinished as finished:
            print(f"siloflow: {finished}")
            return 0
    else:
        if args.restart:
            raise RunError("--restart goes with --resume DIR (a new run starts afresh anyway)")
        if args.out is None:
            raise RunError("--out DIR is required (the run directory)")
        if args.config is None and args.preset is None:
            raise RunError("give a CONFIG file or --preset NAME (one of " + ", ".join(PRESETS) + ")")
        config = load_config(args.config, args.preset)
        _refuse_foreign_files(args.out)
        run = SiloRun.create(config, args.out, force=args.force, threads=args.threads, reporter=reporter,
                             device=args.device)
    summary = run.run()
    print(f"results in {run.directory}: flow.csv, summary.json, snapshots/ "
          f"({summary['steps']} steps, {summary['wall_time']:.1f} s of stepping)")
    return 0


def _refuse_foreign_files(out: Path) -> None:
    """A new run goes into a new or empty directory, or over a run (--force, which leaves the
    run's cg and VTU outputs): never among someone's files, which a failed run's clean-up or a
    later --force would meet."""
    try:
        names = sorted(os.listdir(out))
    except OSError:
        return  # absent, or not a directory: SiloRun.create names it
    if any(name in RUN_FILES for name in names):
        return  # a run: SiloRun.create refuses it without --force
    foreign = [name for name in names if name not in RUN_FILES and name != LOCK and not name.startswith("previous-")
               and not (name.startswith(".") and name.endswith(".tmp"))]
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise RunError(f"--out {out} holds files that are not a run's ({foreign[0]}{more}): a new run goes into a "
                       "new or empty directory, or over a run with --force")


def _refuse_special_files(directory: Path) -> None:
    """Reading a FIFO or a device in a run directory would wait or never end: refuse it by name."""
    import stat

    for folder in (directory, directory / "snapshots", directory / "checkpoints"):
        try:
            names = sorted(os.listdir(folder))
        except OSError:
            continue
        for name in names:
            try:
                mode = os.stat(folder / name).st_mode
            except OSError:
                continue  # a dangling link or a loop: the reader names it
            if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                kind = "a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) \
                    else "not a regular file"
                raise RunError(f"{folder / name} is {kind}, not a file of a run: nothing was read")


def _machine_info(as_json: bool) -> int:
    import numba

    t = threading_info()
    try:
        gpu = f"{resolve_device('gpu')} visible"
    except ValueError as error:
        gpu = str(error).removeprefix("device = 'gpu': ")
    if as_json:
        print(json.dumps({"siloflow": __version__, "numba": numba.__version__, **t, "gpu": gpu}, indent=2))
        return 0
    print(f"siloflow   {__version__} (Numba {numba.__version__})")
    print(f"threading  {t['layer']} layer, wait policy {t['wait_policy']}")
    print(f"CPU        {t['cores']} cores; an engine chooses 1 to {t['cores']} threads by timing its steps "
          "(--threads N fixes it)")
    print(f"GPU        {gpu}")
    return 0


def _thread_line(threads: dict) -> str:
    if threads.get("device") != "cpu":
        return f"on the {threads.get('device')}"
    shares = ", ".join(f"{k}: {share:.0f} %" for k, share in thread_shares(threads["steps_by_threads"]))
    asked = f"{threads['threads_asked']} asked for" if threads["threads_asked"] else "chosen while running"
    return (f"{asked}; steps by thread count {shares or '-'} ({threads['layer']} layer, "
            f"wait policy {threads['wait_policy']})")


def _cmd_info(args) -> int:
    if args.directory is None:
        return _machine_info(args.json)
    _refuse_special_files(args.directory)
    info = run_directory_info(args.directory)
    config = info["config"]
    status = info.get("status", {})
    print(f"run        {info['directory']}")
    hopper = f", hopper {config.silo.hopper_half_angle:g}°" if config.silo.hopper_half_angle else ""
    print(f"config     preset {config.preset or '-'}: N = {config.particles.count}, R_c = "
          f"{config.silo.cylinder_radius:g} m, R = {config.silo.orifice_radius:g} m{hopper}, "
          f"{config.material.contact_model} law, Y = {config.material.youngs_modulus:g} Pa, "
          f"outlet {config.protocol.outlet_mode}")
    if "resolved" in info:
        print(f"time step  {info['resolved']['dt']:.4g} s (t_c = {info['resolved']['collision_time']:.4g} s)")
    if status:
        print(f"phase      {status.get('phase')} at t = {status.get('time', 0):.5g} s, {status.get('particles')} "
              "particles")
    if "threads" in status:
        print(f"threads    {_thread_line(status['threads'])}")
    print(f"flow rows  {info['flow_rows']}")
    print(f"snapshots  {len(info.get('snapshots', []))}")
    print(f"checkpoints {', '.join(info['checkpoints']) or 'none'}")
    summary = info.get("summary")
    if summary:
        try:
            _print_summary(summary)
        except (KeyError, TypeError, IndexError, ValueError) as error:
            info["problems"].append(f"summary.json is incomplete ({type(error).__name__}: {error})")
    if args.json:
        printable = {k: v for k, v in info.items() if k != "config"}
        print(json.dumps(printable, indent=2, default=str))
    errors = [p for p in info["problems"] if not isinstance(p, Unreadable)]
    for problem in info["problems"]:  # what could be read is printed above; a damaged snapshot is left out
        kind = "warning" if isinstance(problem, Unreadable) else "error"
        print(f"siloflow: {kind}: {problem}", file=sys.stderr)
    return 2 if errors else 0


def _print_summary(summary: dict) -> None:
    flow = summary["flow"]
    if flow.get("steady"):
        for key in (k for k in ("W_f", "W_r", "phi_bulk", "v_s") if k in flow):
            print(f"{key:<10} {flow[key]['mean']:.4g} ± {flow[key]['uncertainty']:.2g} {flow[key]['unit']}")
        print(f"window     {flow['window'][0]:.4g} – {flow['window'][1]:.4g} s after the opening "
              f"(stationary: {flow['stationary']})")
    else:
        print("flow       no steady window found")
    clog = summary.get("clogged")
    if clog:
        print(f"clogged    no outflow since t = {clog['last_outflow']:.4g} s (stopped at {clog['detected']:.4g} s)")
    for phase, s in summary["settling"].items():
        print(f"{phase:<10} settled {s['settled']} in {s['duration']:.4g} s (E_kin/E_pot {s['ratio']:.2g})")


def _cmd_config(args) -> int:
    if args.config is None and args.preset is None:
        raise RunError("give a CONFIG file or --preset NAME (one of " + ", ".join(PRESETS) + ")")
    print(load_config(args.config, args.preset).to_toml(), end="")
    return 0


def _cmd_export(args) -> int:
    source = Path(args.source)
    if not source.exists():
        raise RunError(f"{source} does not exist")
    series = SnapshotSeries(source)
    entries = series.list()
    if not entries:
        raise RunError(f"{series.path} holds no snapshot")
    if args.time is not None and args.index is not None:
        raise RunError(f"--time {args.time!r} and --index {args.index}: give one of them")
    if series.damaged:  # they are left out of the choice: say so
        print(f"siloflow: warning: {len(series.damaged)} unreadable snapshot(s) left out, the first: {series.damaged[0]}",
              file=sys.stderr)
    if args.time is None:
        index = -1 if args.index is None else args.index
    else:
        times = [e["time"] for e in entries]
        slack = 0.5 * (max(times) - min(times)) / max(len(times) - 1, 1)
        if not (math.isfinite(args.time) and min(times) - slack <= args.time <= max(times) + slack):
            raise RunError(f"--time {args.time!r}: the snapshots run from t = {min(times):.6g} s to {max(times):.6g} s")
        index = series.nearest(args.time)
    try:
        snapshot = series.read(index)
    except ValueError as error:
        if args.index is None:
            raise
        raise RunError(f"--index {args.index}: {error}") from None
    out = Path(args.out) if args.out else series.path.parent / f"snapshot-{snapshot.index:06d}.vtu"
    if out.exists() and not args.force:
        raise RunError(f"--out {out} exists; pass --force to overwrite it")
    if not out.parent.is_dir():
        raise RunError(f"--out {out}: {out.parent} is not a directory")
    contacts = out.with_name(out.stem + "-contacts.vtu") if args.contacts else None
    for target in (out, contacts) if contacts else (out,):
        refuse_unless_regular(target)
        _refuse_input_file(target, [series.path.parent], ".vtu")
    for written in snapshot_to_vtu(snapshot, out, contacts):
        print(f"wrote {written} (snapshot {snapshot.index} of {len(entries)}, t = {snapshot.time:.6g} s, "
              f"{snapshot.phase})")
    return 0


def _refuse_input_file(out: Path, inputs: list[Path], suffix: str) -> None:
    """An output never replaces what the command reads: the input file itself, or, inside an input
    run directory, any file but one of the command's own kind (``suffix``)."""
    if not out.exists():
        return
    target = out.resolve()
    for source in inputs:
        source = source.resolve()
        if target == source or (source.is_dir() and source in target.parents and target.suffix != suffix):
            raise RunError(f"--out {out} is a file of the input {source}: an output never replaces what it reads")


def _cmd_cg(args) -> int:
    from .cg import coarse_grain_source, make_kernel, open_liggghts, open_run, parse_grid, suggested_spacing, write_fields

    _refuse_tight_address_space("cg", 64 << 20)

    if args.timestep is not None and not (math.isfinite(args.timestep) and args.timestep > 0):
        raise RunError(f"--timestep {args.timestep}: the time step must be a positive number of seconds")
    dump = not Path(args.source).is_dir() and is_liggghts_dump(args.source)
    for option, value in (("--pairs", args.pairs), ("--walls", args.walls), ("--timestep", args.timestep),
                          ("--cylinder-radius", args.cylinder_radius)):
        if value is not None and not dump:  # a run's snapshots hold their contacts, times and silo
            raise RunError(f"{option} {value} goes with a LIGGGHTS particle dump; {args.source} is not one")
    if dump:
        source = open_liggghts(args.source, args.pairs, args.walls, args.timestep, args.t_min, args.t_max)
        if args.cylinder_radius is not None:  # after the dump is read: r_b is its largest radius
            source = replace(source, cylinder_radius=args.cylinder_radius.metres(source.big_radius))
    else:
        source = open_run(args.source, t_min=args.t_min, t_max=args.t_max, phase=args.phase)
    width = args.width.metres(source.big_radius)
    if width > 2 * source.cylinder_radius:
        raise RunError(f"--width {args.width}: w = {width:.4g} m is wider than the silo (R_c = "
                       f"{source.cylinder_radius:.4g} m); a field that smooth is one number")
    kernel = make_kernel(args.kernel, width, args.cutoff)
    if args.spacing and ":" in args.grid:
        raise RunError(f"--spacing {args.spacing}: the grid {args.grid} has its point counts; give one or the other")
    spacing = args.spacing.metres(source.big_radius) if args.spacing else suggested_spacing(kernel, source.big_radius)
    try:
        parse_grid(args.grid, source.cylinder_radius, source.z_range, spacing)
    except ValueError as error:
        origin = f"--spacing {args.spacing}" if args.spacing else f"--width {args.width} (points min(σ, r_b)/2 apart)"
        raise RunError(f"{origin}: {error}") from None
    out = Path(args.out) if args.out else source.path.parent / "fields.nc"
    refuse_unless_regular(out)
    _refuse_input_file(out, [Path(p) for p in (args.source, args.pairs, args.walls) if p], ".nc")
    if out.exists() and not args.force:  # before the work, not after it
        raise RunError(f"{out} exists; pass --force to overwrite it")
    if not out.parent.is_dir():
        raise RunError(f"--out {out}: {out.parent} is not a directory")
    console = Console()
    n = len(source.times)
    if args.blocks is not None and args.blocks > n:  # one block per snapshot at most: more would be fewer
        raise RunError(f"--blocks {args.blocks}: more blocks than the {n} snapshot(s) to coarse-grain (at most "
                       "one block per snapshot)")
    print(f"coarse-graining {n} snapshot(s) of {source.path}: {source.description}; {kernel.describe()}, "
          f"grid {args.grid}" + ("" if ":" in args.grid else f" with spacing {spacing:.4g} m"))
    if console.is_terminal and not args.plain:
        bar = Progress(TextColumn("[bold]coarse-graining"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                       TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console)
        task = bar.add_task("cg", total=n)
        progress = lambda k, total: bar.update(task, completed=k)  # noqa: E731
    else:
        bar = contextlib.nullcontext()
        progress = lambda k, total: print(f"snapshot {k}/{total}", flush=True)  # noqa: E731
    with bar:
        dataset = coarse_grain_source(source, kernel, args.grid, spacing, args.blocks or 5, args.species_resolved,
                                      progress,
                                      kinetic=args.kinetic)
    write_fields(dataset, out, force=args.force)
    print(f"wrote {out} ({dataset.attrs['grid']}, {dataset.attrs['kernel']}, {args.kinetic} kinetic stresses, "
          f"{n} snapshot(s), {dataset.attrs['blocks']} block(s))")
    return 0


# A length at the command line: a number with an optional unit, m, mm or rb (r_b, the largest
# particle radius of the run, dump or plan; r_b is also read); a bare number has its option's unit.
_LENGTH = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z_]*)\s*")
_UNITS = {"m": "m", "mm": "mm", "rb": "rb", "r_b": "rb"}
_UNIT_WORDS = {"m": "metres", "rb": "r_b"}


@dataclass(frozen=True)
class Length:
    """A length as given to ``option``: ``number`` in ``unit`` (m, mm or rb), the text as typed;
    :meth:`metres` and :meth:`radii` resolve it, with r_b where the unit is not the one asked for."""
    option: str
    text: str
    number: float
    unit: str
    item: str | None = None  # the list item, when the option takes a comma list

    def __str__(self) -> str:
        return self.text

    def _head(self) -> str:
        return f"{self.option} {self.text!r}: " + (f"{self.item!r}: " if self.item is not None else "")

    def metres(self, big_radius: float | None) -> float:
        if self.unit == "m":
            return self.number
        if self.unit == "mm":
            return float(Decimal(self._number_text()) / 1000)
        return self.number * self._big(big_radius)

    def radii(self, big_radius: float | None) -> float:
        """In units of r_b (12 significant digits, so that 35mm over r_b = 7.8125 mm is 4.48)."""
        if self.unit == "rb":
            return self.number
        return float(f"{self.metres(big_radius) / self._big(big_radius):.12g}")

    def _number_text(self) -> str:
        return _LENGTH.fullmatch(self.item if self.item is not None else self.text).group(1)

    def _big(self, big_radius: float | None) -> float:
        if big_radius is None or not (math.isfinite(big_radius) and big_radius > 0):
            raise ValueError(f"{self._head()}r_b is not known here: give it in "
                             + ("m or mm" if self.unit == "rb" else "rb"))
        return big_radius


def _read_length(option: str, text: str, bare: str, item: str | None = None) -> Length:
    """``text`` (or the list item ``item`` of it) as a :class:`Length`; a ValueError naming the
    option and the value for anything but a positive, finite number with a known unit."""
    if item == text.strip():  # a list of one: named once
        item = None
    value = text if item is None else item
    head = f"{option} {text!r}: " + (f"{item!r} is " if item is not None else "")
    match = _LENGTH.fullmatch(value)
    if not match:
        raise ValueError(f"{head}not a length in {_UNIT_WORDS[bare]} (a number with an optional unit m, mm or rb: "
                         + ("4.5, 35mm, 4.5rb)" if bare == "rb" else "0.004, 4mm, 0.5rb)"))
    unit = match.group(2) or bare
    if unit not in _UNITS:
        raise ValueError(f"{head}not a length: the unit {unit!r} is not m, mm or rb (a bare number is in "
                         f"{_UNIT_WORDS[bare]})")
    number = float(match.group(1))
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{head}not a positive, finite length")
    return Length(option, text, number, _UNITS[unit], item)


def _length(option: str, bare: str):
    """An argparse type: one :class:`Length`, a bare number in ``bare`` (m or rb)."""
    def parse(value: str) -> Length:
        try:
            return _read_length(option, value, bare)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    return parse


def _lengths(option: str, bare: str):
    """An argparse type: a comma list of :class:`Length` (``4,4.5rb,35mm``), bare numbers in ``bare``."""
    def parse(value: str) -> list[Length]:
        try:
            return [_read_length(option, value, bare, item.strip()) for item in value.split(",")]
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    return parse


def parse_length(text: str, big_radius: float, name: str = "width") -> float:
    """A length in metres from ``0.01``, ``0.01m``, ``10mm``, ``2rb`` or ``0.5rb`` (multiples of r_b)."""
    return _read_length(name, str(text), "m").metres(big_radius)


def _cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    _refuse_unless_folder(args.out, "--out")
    plan = _plan(args)
    if args.report_only:
        from .report import build_report
        path = build_report(args.out)
        print(f"wrote {path}")
        return 0
    print(f"reproduce ({args.plan or plan.preset}): {plan.base_config().particles.count} particles, apertures "
          f"{', '.join(f'{a:g}' for a in plan.apertures)} r_b, widths {', '.join(f'{w:g}' for w in plan.widths)} r_b, "
          f"into {args.out}", flush=True)
    outcome = reproduce(plan, args.out, scheduler=args.scheduler, workers=args.workers,
                        log=lambda line: print(line, flush=True))
    print(f"wrote {outcome.report} and {outcome.directory / 'figures'}/")
    if outcome.failed:
        print(f"siloflow: {len(outcome.failed)} task(s) failed: {', '.join(outcome.failed)}; run the same command "
              "again to retry them", file=sys.stderr)
        return 1
    return 0


def _plan(args):
    """The plan of the preset, the plan file and --apertures and --widths, whose lengths in m or mm
    are turned into r_b of the plan's run (read from the plan with stand-ins for them)."""
    from .reproduce import PlanError, make_plan

    lengths = {"apertures": args.apertures, "widths": args.widths}
    converted = [given for given in lengths.values() if given and any(x.unit != "rb" for x in given)]
    big_radius = None
    if converted:
        big_radius = make_plan(args.preset, args.plan, apertures=[1.0], widths=[1.0], remove_apertures=[1.0]).big_radius
    radii = {key: None if given is None else [x.radii(big_radius) for x in given] for key, given in lengths.items()}
    try:
        return make_plan(args.preset, args.plan, **radii)
    except PlanError as error:  # it names r_b: say which lengths they were
        if not converted:
            raise
        given = "; ".join(f"{v[0].option} {v[0].text!r} is {','.join(f'{r:g}' for r in radii[k])} r_b"
                          for k, v in lengths.items() if v in converted)
        raise PlanError(f"{error} ({given})") from None


def _refuse_unless_folder(path: Path, option: str) -> None:
    if path.exists() and not path.is_dir():
        raise RunError(f"{option} {path} is not a directory (the command writes a folder there)")


def _cmd_validate(args) -> int:
    from .report import rebuild, validate

    if args.rebuild is not None:
        if args.sweeps:
            raise RunError(f"--rebuild {args.rebuild} reads only the folder; do not pass sweep directories "
                           f"({args.sweeps[0]})")
        if args.out is not None:
            raise RunError(f"--rebuild {args.rebuild} writes into that folder; do not pass --out {args.out}")
        out = Path(args.rebuild)
        table = rebuild(out)
    else:
        if not args.sweeps:
            raise RunError("give one or more sweep directories (SWEEP_DIR ...) or --rebuild DIR")
        out = args.out if args.out is not None else Path("docs/validation")
        _refuse_unless_folder(out, "--out")
        command = ["siloflow", "validate", *map(str, args.sweeps), "--out", str(out)] + (["--force"] if args.force
                                                                                         else [])
        table = validate(args.sweeps, out, force=args.force, command=command)
    variants = [s["name"] for check in table.get("stiffness", []) for s in check["sweeps"][1:]]
    print(f"wrote {out / 'convergence.html'}, convergence.json and figures/ ({len(table['sweeps'])} size(s): "
          f"{', '.join(s['name'] for s in table['sweeps'])}"
          + (f"; stiffness check: {', '.join(variants)})" if variants else ")"))
    print(table["summary"])
    return 0


def _sizes(value: str) -> list[int]:
    """``20000,100k,1e5`` → [20000, 100000, 100000]."""
    out = []
    for item in value.split(","):
        text = item.strip().lower()
        scale = 1000 if text.endswith("k") else 1
        try:
            n = float(text.removesuffix("k")) * scale
        except ValueError:
            n = -1
        if n < 1 or n != int(n):
            raise argparse.ArgumentTypeError(f"{item.strip()!r} is not a number of particles (e.g. 20000 or 100k)")
        out.append(int(n))
    return out


# (heading, row key, format, width) of the bench table
BENCH_COLUMNS = (("N", "n", "{:,}", 9), ("phase", "phase", "{}", 12), ("code", "code", "{}", 12),
                 ("threads", "threads", "{}", 14), ("PSPS", "psps", "{:.3g}", 9), ("wall s", "wall_s", "{:.1f}", 7),
                 ("steps", "steps", "{}", 6), ("rebuilds", "rebuilds", "{}", 8), ("left", "left", "{}", 5),
                 ("memory MiB", "memory_mib", "{:.0f}", 10), ("B/particle", "bytes_per_particle", "{:.0f}", 10))


def _bench_threads(row: dict) -> str:
    """The threads a row ran on: a fixed count, or the tuner's steps on each count ("auto 2:97%")."""
    if row["code"] != "siloflow" or row.get("threads") is not None or row.get("device") == "gpu":
        return str(row["workers"])
    steps = sum(row["thread_steps"].values()) or 1
    shares = sorted(row["thread_steps"].items(), key=lambda item: -item[1])
    return "auto " + " ".join(f"{t}:{100 * k / steps:.0f}%" for t, k in shares)


def _bench_line(row: dict) -> str:
    from .bench.timing import variant

    row = dict(row, left=row["n"] - row["particles_end"], bytes_per_particle=row["memory_mib"] * 2**20 / row["n"],
               code=variant(row) + ("-gpu" if row.get("device") == "gpu" else ""), threads=_bench_threads(row))
    return "  ".join(fmt.format(row[key]).rjust(width) for _, key, fmt, width in BENCH_COLUMNS)


def _bench_summary(r: dict) -> str:
    """One size and phase: each variant's median PSPS, its ratio to the peer and to one thread."""
    parts = []
    for name, psps in r["psps"].items():
        extra = [f"{r['ratios'][name]:.2f}× {r['peer']}"] if name in r["ratios"] else []
        if name in r["speedups"] and name != "siloflow 1t":
            extra.append(f"{r['speedups'][name]:.2f}× 1 thread")
        parts.append(f"{name} {psps:.3g}" + (f" ({', '.join(extra)})" if extra else ""))
    return f"N = {r['n']:,} {r['phase']}: " + "; ".join(parts) + " PSPS (medians)"


def _cmd_bench(args) -> int:
    from .bench import check_size, liggghts, ratios, run_bench

    for n in args.sizes:  # before the table's header: a size that cannot fit is one line
        check_size(n)
    for option, folder in (("--cache", args.cache), ("--keep", args.keep)):
        if folder is not None:  # before the beds are settled, not after
            _refuse_unless_folder(folder, option)
    peer = args.peer
    if peer:
        try:
            liggghts.find_liggghts()
        except liggghts.PeerMissing as missing:
            print(f"siloflow: {missing}", file=sys.stderr)
            peer = None
    if not args.json:
        print("  ".join(name.rjust(width) for name, _, _, width in BENCH_COLUMNS))
    try:
        rows = run_bench(args.sizes, args.steps, args.threads, peer, args.repeats, cache=args.cache,
                         workdir=args.keep, ranks=args.ranks, device=args.device,
                         log=lambda line: print(line, file=sys.stderr, flush=True),
                         on_row=lambda row: print(json.dumps(row) if args.json else _bench_line(row), flush=True))
    except liggghts.PeerFailed as failed:
        raise RunError(str(failed)) from None
    for r in ratios(rows):
        print(json.dumps(r) if args.json else _bench_summary(r), flush=True)
    return 0


def _count(option: str):
    """An argparse type: a whole number ≥ 1, refused naming ``option``."""
    def parse(value: str) -> int:
        try:
            n = int(value)
        except ValueError:
            n = 0
        if n < 1:
            raise argparse.ArgumentTypeError(f"{option} {value}: must be a whole number, at least 1")
        return n
    return parse


def _finite(option: str):
    """An argparse type: a finite number, refused naming ``option``."""
    def parse(value: str) -> float:
        try:
            x = float(value)
        except ValueError:
            x = math.nan
        if not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"{option} {value}: must be a finite number")
        return x
    return parse


_threads = _count("--threads")


def _path(option: str, kind=Path):
    """An argparse type: a path that is not empty ('' is the working directory to some calls and
    no file to others: refused, naming ``option``)."""
    def parse(value: str):
        if not value:
            raise argparse.ArgumentTypeError(f"{option} '': an empty path names no file or directory")
        return kind(value)
    return parse


def _thread_counts(value: str) -> list[int]:
    """``1,2`` → [1, 2] (each a whole number ≥ 1)."""
    return [_threads(item.strip()) for item in value.split(",")]
# Options whose value may start with "-" (argparse would take "-1rb" for an option).
_SIGNED = ("--width", "--t-min", "--t-max", "--time", "--index", "--cutoff", "--timestep", "--cylinder-radius",
           "--spacing", "--apertures", "--widths")


def _join_signed(argv: list[str]) -> list[str]:
    """``--width -1rb`` → ``--width=-1rb``, so that a negative value is refused by its own check."""
    out, k = [], 0
    while k < len(argv):
        if argv[k] in _SIGNED and k + 1 < len(argv) and argv[k + 1][:1] == "-" and argv[k + 1][1:2].isdigit():
            out.append(f"{argv[k]}={argv[k + 1]}")
            k += 2
        else:
            out.append(argv[k])
            k += 1
    return out


class UsageError(ValueError):
    """A command line that does not parse (one line, exit 2, like every other refusal)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        head, _, rest = message.partition(": ")  # "argument --width: --width '2pc': ..." names it once
        if head.startswith("argument ") and rest.startswith(head.removeprefix("argument ") + " "):
            message = rest
        raise UsageError(f"{message} (see {self.prog} --help)")


_LENGTHS_HELP = ("A length is a number with an optional unit: m, mm or rb (multiples of r_b), e.g. 0.0078m, 7.8mm, "
                 "0.5rb; a bare number is in the unit its option names.")


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="siloflow", description="DEM of polydisperse granular flow out of a silo.")
    p.add_argument("--version", action="version", version=f"siloflow {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run the protocol: gas, settle, size reduction, settle, discharge")
    run.add_argument("config", nargs="?", type=_path("CONFIG", str), help="TOML file (may start from a preset)")
    run.add_argument("--preset", choices=sorted(PRESETS), help="start from a preset")
    run.add_argument("--out", type=_path("--out"), help="run directory")
    run.add_argument("--resume", nargs="?", const=True, metavar="DIR", type=_path("--resume", str), help="continue the run in DIR (or --out)")
    run.add_argument("--threads", type=_threads,
                     help="CPU threads (default: chosen while running, by timing the steps on 1 to all cores)")
    run.add_argument("--device", choices=DEVICES, help="cpu, gpu or auto (default: numerics.device of the config, "
                                                       "cpu); a run may resume on the other device")
    run.add_argument("--force", action="store_true", help="overwrite an existing run in --out")
    run.add_argument("--restart", action="store_true",
                     help="with --resume: start again when no checkpoint is left (the old files go to previous-*/)")
    run.add_argument("--plain", action="store_true", help="plain log lines instead of a progress bar")
    run.set_defaults(func=_cmd_run)

    info = sub.add_parser("info", help="what a run directory holds: phase, summary, snapshots, threads; "
                                       "without a directory: this machine's threading and devices")
    info.add_argument("directory", type=_path("DIRECTORY"), nargs="?")
    info.add_argument("--json", action="store_true", help="also print everything as JSON")
    info.set_defaults(func=_cmd_info)

    config = sub.add_parser("config", help="print the full configuration of a file or preset as TOML")
    config.add_argument("config", nargs="?", type=_path("CONFIG", str))
    config.add_argument("--preset", choices=sorted(PRESETS))
    config.set_defaults(func=_cmd_config)

    export = sub.add_parser("export-vtu", help="write a snapshot as VTU for ParaView")
    export.add_argument("source", type=_path("SOURCE", str), help="run directory, its snapshots/ or a snapshot .h5 file")
    export.add_argument("--index", type=int, help="snapshot index (default: the last)")
    export.add_argument("--time", type=_finite("--time"), help="the snapshot nearest this time (s)")
    export.add_argument("--out", type=_path("--out", str), help="output .vtu (default: next to the snapshot file)")
    export.add_argument("--contacts", action="store_true", help="also write the contact network (lines)")
    export.add_argument("--force", action="store_true", help="overwrite an existing output file")
    export.set_defaults(func=_cmd_export)

    cg = sub.add_parser("cg", help="coarse-grain snapshots into continuum fields (fields.nc)",
                        epilog=_LENGTHS_HELP + " r_b is the largest particle radius of the run, or of the first "
                                               "frame of a LIGGGHTS dump.")
    cg.add_argument("source", type=_path("SOURCE", str), help="run directory, its snapshots/, a snapshot .h5 file, or a LIGGGHTS particle dump")
    cg.add_argument("--width", required=True, type=_length("--width", "m"),
                    help="kernel width w in the kernel's convention: a length, bare in metres (0.004 = 4mm), or "
                         "0.5rb, 2rb")
    cg.add_argument("--cutoff", type=float, help="Gaussian cutoff in widths (default 4)")
    cg.add_argument("--kernel", choices=["gaussian", "paper-gaussian", "lucy"], default="gaussian",
                    help="gaussian: exp(-R^2/2w^2), w the standard deviation (default); paper-gaussian: the paper's "
                         "exp(-R^2/4w^2) cut at 4w (standard deviation sqrt(2) w); lucy: Lucy's polynomial")
    cg.add_argument("--kinetic", choices=["instantaneous", "mean-field"], default="instantaneous",
                    help="kinetic stresses against each snapshot's own velocity field, then averaged (the paper's, "
                         "default), or against the time-averaged one")
    cg.add_argument("--grid", default="rz", help="rz[:NRxNZ] (default), xz:NXxNZ or xyz:NXxNYxNZ")
    cg.add_argument("--spacing", type=_length("--spacing", "m"),
                    help="grid spacing for a grid given without counts: a length, bare in metres (0.002, 2mm, "
                         "0.25rb; default min(σ, r_b)/2, σ the kernel's standard deviation)")
    cg.add_argument("--t-min", type=_finite("--t-min"), help="first time after the opening (s); default: the steady window")
    cg.add_argument("--t-max", type=_finite("--t-max"), help="last time after the opening (s)")
    cg.add_argument("--phase", default="discharge", help="snapshots of this phase (default discharge)")
    cg.add_argument("--blocks", type=_count("--blocks"), help="blocks for the uncertainties (default 5, at most one "
                                                               "per snapshot)")
    cg.add_argument("--species-resolved", action=argparse.BooleanOptionalAction, default=True,
                    help="per-species fields: partial densities, velocities, kinetic stresses (default on)")
    cg.add_argument("--pairs", type=_path("--pairs", str), help="LIGGGHTS: dump local of compute pair/gran/local")
    cg.add_argument("--walls", type=_path("--walls", str), help="LIGGGHTS: dump local of compute wall/gran/local")
    cg.add_argument("--timestep", type=float, help="LIGGGHTS: the time step (s), so that times are in seconds")
    cg.add_argument("--cylinder-radius", type=_length("--cylinder-radius", "m"),
                    help="LIGGGHTS: the silo radius for the grid, a length, bare in metres (0.1, 100mm, 12rb; "
                         "default: the particles' extent)")
    cg.add_argument("--out", type=_path("--out", str), help="output NetCDF file (default RUN_DIR/fields.nc)")
    cg.add_argument("--force", action="store_true", help="overwrite an existing output file")
    cg.add_argument("--plain", action="store_true", help="plain lines instead of a progress bar")
    cg.set_defaults(func=_cmd_cg)

    rep = sub.add_parser("reproduce", help="the paper's figures: a sweep over orifice radii, coarse-grained, "
                                           "with report.html",
                         epilog=_LENGTHS_HELP + " A list is comma-separated (0.5rb,1rb,7.8mm). r_b is "
                                                "particles.big_radius of the plan's run.")
    from .reproduce import PLANS
    rep.add_argument("--preset", help=f"the scale: {', '.join(PLANS)} (default tiny; docs/reproduce.md)")
    rep.add_argument("--plan", type=_path("--plan", str), help="TOML file of plan keys (may name its preset; see docs/reproduce.md)")
    rep.add_argument("--out", type=_path("--out"), required=True, help="sweep directory (an interrupted sweep continues)")
    rep.add_argument("--apertures", type=_lengths("--apertures", "rb"),
                     help="orifice radii, lengths bare in r_b: 3.5,4,4.5 (or 4rb,70mm,0.07m)")
    rep.add_argument("--widths", type=_lengths("--widths", "rb"),
                     help="coarse-graining widths w, lengths bare in r_b: 0.5,1,2 (or 0.5rb,7.8mm)")
    rep.add_argument("--scheduler", help="address of a running Dask scheduler (default: a LocalCluster)")
    rep.add_argument("--workers", type=_count("--workers"), help="LocalCluster worker processes (default: one per core)")
    rep.add_argument("--report-only", action="store_true", help="only redraw the figures and report.html")
    rep.set_defaults(func=_cmd_reproduce)

    val = sub.add_parser("validate", help="collect finished sweeps into a small results folder and compare "
                                          "their findings against the silo's size R_c/R")
    val.add_argument("sweeps", nargs="*", type=_path("SWEEP_DIR"), metavar="SWEEP_DIR", help="sweep directories of siloflow "
                                                                               "reproduce")
    val.add_argument("--out", type=_path("--out"), help="the results folder (default docs/validation); sweeps collected "
                                              "there before stay and are compared too")
    val.add_argument("--rebuild", metavar="DIR", type=_path("--rebuild", str), help="only rebuild the convergence table, page and figures of "
                                                      "the results folder DIR from what it holds")
    val.add_argument("--force", action="store_true", help="replace a sweep collected before under the same name")
    val.set_defaults(func=_cmd_validate)

    bench = sub.add_parser("bench", help="particle-steps per second on the standard silo benchmark "
                                         "(optionally side by side with LIGGGHTS)")
    bench.add_argument("--sizes", type=_sizes, default=[20_000, 100_000], help="particles, e.g. 20000,100k")
    bench.add_argument("--steps", type=_count("--steps"), default=2000, help="timed steps per phase (default 2000)")
    bench.add_argument("--threads", type=_thread_counts, default=[],
                       help="also time siloflow on these fixed CPU thread counts, e.g. 1,2 (by default only "
                            "the count its tuner chooses while running)")
    bench.add_argument("--device", choices=DEVICES, default="cpu", help="where siloflow runs (default cpu)")
    bench.add_argument("--peer", choices=["liggghts"], help="also run the same problem in this code")
    bench.add_argument("--ranks", type=_count("--ranks"), default=2, help="MPI ranks of the peer (default 2)")
    bench.add_argument("--repeats", type=_count("--repeats"), default=1, help="alternate the codes this many times (median)")
    bench.add_argument("--cache", type=_path("--cache"), help="where settled beds are kept (default ~/.cache/siloflow)")
    bench.add_argument("--keep", type=_path("--keep"), help="write the peer's input, meshes and logs here")
    bench.add_argument("--json", action="store_true", help="JSON lines instead of a table")
    bench.set_defaults(func=_cmd_bench)
    return p


def _warning_line(message, category, filename, lineno, line=None) -> str:
    return f"siloflow: warning: {message}\n"


def main(argv=None) -> int:
    try:
        return _main(argv)
    except (MemoryError, ImportError, OSError) as error:  # loading a dependency (parser() and commands import lazily)
        line = _start_failure(error) if not isinstance(error, MemoryError) or _importing(error) else None
        if line is None:
            raise
        return _out_of_memory(line)
    except KeyboardInterrupt:  # before the command began (its own Ctrl-C is answered in _main)
        print("siloflow: interrupted", file=sys.stderr)
        return 130


def _main(argv) -> int:
    if _START_FAILURE == _INTERRUPTED:
        print("siloflow: interrupted", file=sys.stderr)
        return 130
    if _START_FAILURE is not None:
        return _out_of_memory(_START_FAILURE)
    warnings.formatwarning = _warning_line  # one line, not the source line that raised it
    try:
        args = parser().parse_args(_join_signed(sys.argv[1:] if argv is None else list(argv)))
    except UsageError as error:
        print(f"siloflow: error: {error}", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except (ConfigError, RunError, CheckpointError, ValueError) as error:
        print(f"siloflow: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a disk full, a read-only or missing place: the path and the reason
        if isinstance(error, BrokenPipeError):
            return _quiet_pipe()
        print(f"siloflow: error: {os_error_line(error, error.filename or '')}", file=sys.stderr)
        return 2
    except MemoryError as error:
        if _importing(error):
            raise  # main() names it as a start that failed
        return _out_of_memory(f"out of memory running `siloflow {args.command}`")
    except KeyboardInterrupt:
        print(f"siloflow: interrupted{_continue_advice(args)}", file=sys.stderr)
        return 130


def _out_of_memory(line: str) -> int:
    """The line, exit 2; as the command line, without the interpreter's clean-up, which out of
    memory prints a screen of "Exception ignored" or segfaults (the run's files are undone already)."""
    print(f"siloflow: error: {line}", file=sys.stderr, flush=True)
    from . import _command_line

    if _command_line():
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        os._exit(2)
    return 2


def _continue_advice(args) -> str:
    """How to go on after an interruption, only where that works: a reproduction continues where it
    stopped, a run resumes from a checkpoint (a run stopped before its first has none to resume)."""
    if args.command == "reproduce":
        return "; continue with the same command"
    if args.command != "run":
        return ""
    directory = args.out if args.resume in (None, True) else Path(args.resume)
    if directory is not None and checkpoints(RunDirectory(directory).checkpoints):
        return f"; continue with `siloflow run --resume {directory}`"
    return "; it stopped before its first checkpoint, so start it again"


def _quiet_pipe() -> int:
    """The reader of the output went away (e.g. `| head`): not an error."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so that the exit flush is quiet
    return 0


if __name__ == "__main__":
    sys.exit(main())
