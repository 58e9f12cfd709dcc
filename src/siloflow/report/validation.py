"""A validation results folder: several sweeps collected small enough to keep, and their convergence.

    DIR/validation.json           the folder's own mark: the sweeps it holds
    DIR/convergence.json          the convergence table (:mod:`.convergence`)
    DIR/convergence.html          the page: summary, table, figures
    DIR/figures/convergence_<g>.png|svg   each group of findings against R_c/R
    DIR/<sweep>/tables.json, report.html, plan.toml, sweep.json   the sweep's report (its figures
                                  are in report.html, not copied again)
    DIR/<sweep>/runs/<run>/summary.json   each discharge's summary
    DIR/<sweep>/profiles/<fields>-axis.csv, -orifice.csv   profiles of the main fields
    DIR/<sweep>/material.json     Young's modulus, contact model, k_n of two big particles, Δt
    DIR/<sweep>/provenance.json   versions, commit, the command lines

No snapshot, checkpoint or field file is copied. The profiles: along the axis r = 0 against z, and
across the orifice z = 0 against r (linear interpolation between grid rows), of the solid
fraction, v_z (m/s), the kinetic and the contact pressure (Pa, positive under compression), each
with its standard error (``<name>_uncertainty`` of the field file; v_z's is the z component of the
velocity's; the orifice's σ interpolated like the values).

Every write goes to a temporary file that is fsynced and renamed; a sweep's folder is assembled
beside its place and renamed into it. The folder refuses to write into a directory it did not
make (no ``validation.json``) unless that is empty, and replaces a collected sweep only with
``force``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..io.durable import fsync_directory, refuse_unless_regular, write_atomic
from .html import package_versions
from .convergence import (build_convergence, convergence_html, convergence_json, draw_convergence_figures,
                          load_sweep_tables, ordered)
from .stiffness import MATERIAL_FILE

MARK = "validation.json"
PROFILE_FIELDS = ("solid_fraction", "velocity_z", "kinetic_pressure", "contact_pressure")
COPIED = ("tables.json", "report.html", "plan.toml", "sweep.json")
VERSIONS = ("siloflow", "numpy", "numba", "scipy", "xarray", "matplotlib")


class ValidationError(ValueError):
    """A validation folder or a sweep that cannot be collected; one line naming the path."""


# ------------------------------------------------------------------ profiles
def _uncertainty(ds, name: str):
    if f"{name}_uncertainty" in ds:
        return ds[f"{name}_uncertainty"]
    if name == "velocity_z" and "velocity_uncertainty" in ds:
        return ds["velocity_uncertainty"].sel(i="z")
    return None


def _csv(columns: dict[str, np.ndarray]) -> bytes:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    for values in zip(*columns.values()):
        writer.writerow(["" if not np.isfinite(v) else f"{v:.7g}" for v in values])
    return out.getvalue().encode()


def profiles(path: str | Path) -> dict[str, bytes]:
    """The axis (r = 0, against z) and orifice (z = 0, against r) profiles of a field file as CSV
    text: {"axis": ..., "orifice": ...}, columns z or r (m), then each field of
    :data:`PROFILE_FIELDS` present and its ``_uncertainty``."""
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        names = [n for n in PROFILE_FIELDS if n in ds]
        if "r" not in ds.dims or "z" not in ds.dims or not names:
            raise ValidationError(f"{path} is not an (r, z) field file with {', '.join(PROFILE_FIELDS)}")
        axis, orifice = {"z": ds["z"].values}, {"r": ds["r"].values}
        on_axis = float(ds["r"][0]) == 0.0
        for name in names:
            for column, field in ((name, ds[name]), (f"{name}_uncertainty", _uncertainty(ds, name))):
                if field is None:
                    continue
                field = field.load()
                axis[column] = field.isel(r=0).values if on_axis else np.full(ds.sizes["z"], np.nan)
                orifice[column] = field.interp(z=0.0).values
    return {"axis": _csv(axis), "orifice": _csv(orifice)}


# ------------------------------------------------------------------ provenance
def _versions() -> dict:
    return {"python": platform.python_version(), **package_versions(VERSIONS)}


def _git_head() -> dict:
    """The commit of the siloflow source this runs from, where that is a git work tree."""
    source = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(source), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10)
        dirty = subprocess.run(["git", "-C", str(source), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None}
    if head.returncode != 0:
        return {"commit": None}
    return {"commit": head.stdout.strip(), "modified_files": dirty.stdout.strip().count("\n") + 1
            if dirty.returncode == 0 and dirty.stdout.strip() else 0}


def provenance(sweep: Path, name: str, command: list[str] | None, field_versions: list[str]) -> dict:
    """What made a collected sweep: the command that re-runs it from its plan (the sweep keeps its
    plan, not its command line), the collecting command, and the versions."""
    manifest = json.loads((sweep / "sweep.json").read_text())
    recorded = manifest.get("commands") or manifest.get("command")
    return {"sweep": name, "source": str(sweep.resolve()),
            "commands": {"reproduce": recorded or f"siloflow reproduce --plan {name}/plan.toml --out {name}",
                         "reproduce_recorded": bool(recorded),
                         "report": f"siloflow reproduce --plan {name}/plan.toml --out {name} --report-only",
                         "collect": " ".join(command) if command else None},
            "collected_with": {**_versions(), "git": _git_head()},
            "fields_made_with": sorted(set(field_versions)),
            "particles": manifest["particles"], "cylinder_radius": manifest["cylinder_radius"],
            "big_radius": manifest["big_radius"], "apertures": manifest["apertures"]}


# ------------------------------------------------------------------ the folder
def _json(data) -> bytes:
    return (json.dumps(data, indent=2, ensure_ascii=False) + "\n").encode()


def _mark(out: Path) -> dict | None:
    try:
        return json.loads((out / MARK).read_text())
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValidationError(f"{out / MARK}: not valid JSON ({error})") from None


def _check_out(out: Path) -> dict:
    """The folder's mark, or a fresh one for an absent or empty directory; refuse anything else."""
    if out.exists() and not out.is_dir():
        raise ValidationError(f"--out {out} exists and is not a directory")
    mark = _mark(out) if out.is_dir() else None
    if mark is None:
        if out.is_dir() and any(out.iterdir()):
            raise ValidationError(f"--out {out} holds files but no {MARK}: not a validation folder; "
                                  "give a new or empty directory")
        return {"sweeps": []}
    if not isinstance(mark.get("sweeps"), list):
        raise ValidationError(f"{out / MARK} names no sweeps")
    return mark


def collect_sweep(sweep: str | Path, out: str | Path, force: bool = False, command: list[str] | None = None,
                  name: str | None = None) -> Path:
    """Copy the small part of the sweep directory ``sweep`` to ``out/<name>`` (its directory's
    name by default): reports, tables, plan, manifest, each run's summary, the profiles of every
    field file and ``provenance.json``. An existing ``out/<name>`` is replaced only with ``force``
    and only if it is a collected sweep (it holds ``provenance.json``)."""
    sweep, out = Path(sweep), Path(out)
    tables = load_sweep_tables(sweep)  # refuses what is not a finished sweep, naming the file
    name = name or tables.name
    if name.startswith(".") or "/" in name or name in ("figures",):
        raise ValidationError(f"{sweep}: {name!r} cannot name a sweep's folder")
    mark = _check_out(out)
    target = _check_target(out, name, force)
    out.mkdir(parents=True, exist_ok=True)
    staging = out / f".{name}.tmp-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)  # our own leftover of this process id
    try:
        _assemble(sweep, staging, name, tables, command)
        fsync_directory(staging)
        if target.exists():
            old = out / f".{name}.old-{os.getpid()}"
            os.replace(target, old)
            os.replace(staging, target)
            fsync_directory(out)
            shutil.rmtree(old)
        else:
            os.replace(staging, target)
            fsync_directory(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    names = sorted(set(mark["sweeps"]) | {name})
    write_atomic(out / MARK, _json({"sweeps": names}))
    return target


def _check_target(out: Path, name: str, force: bool) -> Path:
    """``out/name``, refused when it is there and not a collected sweep, or is one and not ``force``."""
    target = out / name
    if target.exists() or target.is_symlink():
        if target.is_symlink() or not (target / "provenance.json").is_file():
            raise ValidationError(f"--out {target} exists and is not a collected sweep (no provenance.json); "
                                  "it is left alone")
        if not force:
            raise ValidationError(f"--out {target} holds a collected sweep; pass --force to replace it")
    return target


def _put(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, data)


def _assemble(sweep: Path, staging: Path, name: str, tables, command) -> None:
    staging.mkdir(parents=True)
    for file in COPIED:
        if (sweep / file).is_file():
            _put(staging / file, (sweep / file).read_bytes())
    manifest = tables.manifest
    for run in manifest.get("runs", []):
        summary = sweep / run["path"] / "summary.json"
        if summary.is_file():
            _put(staging / run["path"] / "summary.json", summary.read_bytes())
    field_versions = []
    import xarray as xr
    for entry in manifest.get("fields", []):
        path = sweep / entry["path"]
        if not path.is_file():
            continue
        stem = Path(entry["path"]).stem
        for kind, data in profiles(path).items():
            _put(staging / "profiles" / f"{stem}-{kind}.csv", data)
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            field_versions.append(str(ds.attrs.get("siloflow_version", "not recorded")))
    if tables.material is not None:
        _put(staging / MATERIAL_FILE, _json(tables.material))
    _put(staging / "provenance.json", _json(provenance(sweep, name, command, field_versions)))


def collected_sweeps(out: str | Path) -> list:
    """The collected sweeps of a validation folder (as :class:`.convergence.SweepTables`)."""
    out = Path(out)
    if not out.is_dir():
        raise ValidationError(f"{out} is not a directory")
    mark = _mark(out)
    if mark is None:
        raise ValidationError(f"{out} has no {MARK}: not a validation folder (collect sweeps with siloflow validate)")
    if not mark.get("sweeps"):
        raise ValidationError(f"{out / MARK} names no sweeps")
    return ordered([load_sweep_tables(out / name, name) for name in mark["sweeps"]])


def rebuild(out: str | Path) -> dict:
    """Write the convergence table, page and figures of the validation folder ``out`` from the
    sweeps it holds (nothing else is read); returns the table."""
    out = Path(out)
    sweeps = collected_sweeps(out)
    table = build_convergence(sweeps)
    for path in (out / "convergence.json", out / "convergence.html"):
        refuse_unless_regular(path)
    figures = out / "figures"
    if figures.exists() and not figures.is_dir():
        raise ValidationError(f"{figures} exists and is not a directory")

    def write(path: Path, data: bytes) -> None:
        write_atomic(path, data)

    drawn = draw_convergence_figures(table, figures, write)
    write_atomic(out / "convergence.json", convergence_json(table).encode())
    page = convergence_html(table, {g: f"figures/{p.name}" for g, p in drawn.items()},
                            {s.name: f"{s.name}/report.html" for s in sweeps if (s.directory / "report.html").is_file()})
    write_atomic(out / "convergence.html", page.encode())
    return table


def validate(sweeps: list[str | Path], out: str | Path, force: bool = False, command: list[str] | None = None) -> dict:
    """Collect every sweep directory of ``sweeps`` into the validation folder ``out`` and rebuild
    its convergence view over every sweep the folder holds (those collected before included)."""
    if not sweeps:
        raise ValidationError("no sweep directory given")
    tables = [load_sweep_tables(s) for s in sweeps]  # every input checked before anything is written
    names = [t.name for t in tables]
    twice = [n for n in names if names.count(n) > 1]
    if twice:
        raise ValidationError(f"two sweep directories are named {twice[0]!r}; their folders would collide")
    _check_out(Path(out))
    for name in names:
        _check_target(Path(out), name, force)
    for sweep in sweeps:
        collect_sweep(sweep, out, force=force, command=command)
    return rebuild(out)
