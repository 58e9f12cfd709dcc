"""What a reproduction of the paper runs: the silo, the orifice radii, durations and kernel widths.

A plan is data (a preset, optionally changed by a TOML file or command-line options) validated
into :class:`Plan`. Lengths of the sweep are in units of r_b, the largest particle radius.

The paper's apertures R = 12 r_b, 12 r_m and 12 r_s (Fig. 7) in a silo of R_c = 64 r_b do not fit
the small silos a CPU can run: scaled by R_c they would clog (the flow stops for D ≲ 5 d). A plan
therefore names a ``reference_aperture`` that stands for the paper's 12 r_b; the other two follow
as reference × r_m/r_b and reference × r_s/r_b, and the sweep holds all three.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import tomli_w

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..experiments import Config, ConfigError, config_from_dict, merge_config
from ..experiments.config import parse_toml, read_config_bytes, validation_message, with_preset


class PlanError(ValueError):
    """A plan that cannot run; the message is one line naming the key and the value."""


class Plan(BaseModel):
    """A sweep over orifice radii from one settled bed (lengths in r_b, times in s)."""
    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: str | None = None
    run_preset: str = Field("tiny", description="the run preset the silo starts from")
    run: dict = Field(default_factory=dict, description="run config keys over run_preset (as in a run's TOML)")
    reference_aperture: float = Field(gt=0, description="R standing for the paper's 12 r_b (r_b)")
    apertures: list[float] = Field(min_length=1, description="orifice radii of the sweep (r_b)")
    remove_apertures: list[float] | None = Field(
        None, min_length=1, description="the apertures that also get a remove-mode discharge (r_b; default all): "
                                        "W_r, φ_bulk and Fig. 2 come from them, W_f from the reinsert runs")
    widths: list[float] = Field([0.5, 1.0, 2.0], min_length=1,
                                description="coarse-graining widths w (r_b), in the kernel's convention")
    kernel: Literal["paper-gaussian", "gaussian"] = Field(
        "paper-gaussian", description="paper-gaussian: the paper's exp(-R²/4w²) cut at 4w; gaussian: σ = w, cut at 4σ")
    kinetic: Literal["instantaneous", "mean-field"] = Field(
        "instantaneous", description="kinetic stresses against each snapshot's velocity field (the paper's eq. 7) "
                                     "or against the time-averaged one")
    remove_duration: float = Field(gt=0, description="discharge in remove mode, for W_f(t) and W_r(t) (s)")
    reinsert_duration: float = Field(gt=0, description="discharge in reinsert mode, for the fields (s)")
    snapshot_interval: float = Field(gt=0, description="snapshots of the reinsert discharge (s)")
    grid: str = Field("rz", description="coarse-graining grid (see siloflow cg --grid)")
    blocks: int = Field(5, ge=2, description="blocks of the time averages' uncertainties")

    @field_validator("apertures", "widths", "remove_apertures")
    @classmethod
    def _positive(cls, values):
        if values is None:
            return None
        bad = [v for v in values if not v > 0]
        if bad:
            raise ValueError(f"{bad[0]!r} is not a positive length (in r_b)")
        return sorted(set(values))

    @model_validator(mode="after")
    def _fits(self):
        config = self.base_config()
        cylinder = config.silo.cylinder_radius / config.particles.big_radius
        too_big = [a for a in self.apertures if a >= cylinder]
        if too_big:
            raise ValueError(f"aperture {too_big[0]!r} r_b does not fit in the silo (R_c = {cylinder:g} r_b)")
        stray = [a for a in self.remove_apertures or [] if a not in self.apertures]
        if stray:
            raise ValueError(f"remove_apertures: {stray[0]!r} r_b is not one of the apertures {self.apertures} "
                             "(set remove_apertures in a plan file beside them)")
        return self

    # ------------------------------------------------------------------ derived
    def base_config(self) -> Config:
        """The run config every run of the sweep starts from (the bed's)."""
        return config_from_dict(self.run, "plan.run", self.run_preset)

    @property
    def big_radius(self) -> float:
        return self.base_config().particles.big_radius

    def reference_apertures(self) -> list[float]:
        """The apertures of the sweep nearest to the paper's 12 r_b, 12 r_m, 12 r_s (scaled), in r_b."""
        radius = self.base_config().species_table().radius
        wanted = [self.reference_aperture * r / radius[0] for r in (radius[0], sorted(radius)[len(radius) // 2],
                                                                    radius[-1])]
        nearest = [min(self.apertures, key=lambda a: abs(a - w)) for w in wanted]
        return list(dict.fromkeys(nearest))

    def discharges(self) -> list[tuple[float, str]]:
        """(aperture, outlet mode) of every discharge: reinsert for every aperture, remove for
        ``remove_apertures``."""
        removed = self.apertures if self.remove_apertures is None else self.remove_apertures
        return [(a, mode) for a in self.apertures for mode in ("reinsert", "remove") if mode == "reinsert" or a in removed]

    def field_tasks(self) -> list[tuple[float, float]]:
        """(aperture, width) of every coarse-graining: the finest width for every aperture (Figs.
        2b, 4, 5, 8), the width nearest r_b for the three reference apertures (Fig. 7) and every
        width for the one standing for 12 r_b (Figs. 3, 6, 9-12)."""
        reference = self.reference_apertures()
        particle = min(self.widths, key=lambda w: abs(w - 1.0))
        tasks = [(a, self.widths[0]) for a in self.apertures]
        tasks += [(a, particle) for a in reference]
        tasks += [(reference[0], w) for w in self.widths]
        return sorted(set(tasks))

    def discharge_config(self, aperture: float, mode: str) -> Config:
        """The run config of one discharge: the bed's with this orifice radius and outlet mode."""
        base = self.base_config()
        data = base.model_dump(exclude_none=True)
        data["silo"]["orifice_radius"] = aperture * base.particles.big_radius
        data["protocol"]["outlet_mode"] = mode
        data["protocol"]["discharge_duration"] = self.remove_duration if mode == "remove" else self.reinsert_duration
        data["output"]["snapshot_interval"] = self.snapshot_interval if mode == "reinsert" else 0.0
        data["output"]["snapshot_contacts"] = mode == "reinsert"
        return config_from_dict(data, "plan")

    def to_toml(self) -> str:
        return tomli_w.dumps(self.model_dump(exclude_none=True))


def _label(value: float) -> str:
    return f"{value:.4g}".replace(".", "p")


def run_name(aperture: float, mode: str) -> str:
    """Directory name of one discharge run, e.g. ``R4p5rb-reinsert``."""
    return f"R{_label(aperture)}rb-{mode}"


def fields_name(aperture: float, width: float) -> str:
    """File name of the fields of one run and width, e.g. ``R4p5rb-w0p5rb.nc``."""
    return f"R{_label(aperture)}rb-w{_label(width)}rb.nc"


# ------------------------------------------------------------------ presets
R_M_OVER_R_B = 25 / 32  # r_m / r_b of the paper's species table (the middle of 7 from 1 to 9/16)
R_S_OVER_R_B = 9 / 16


def _triplet(reference: float) -> list[float]:
    return [round(reference * f, 4) for f in (1.0, R_M_OVER_R_B, R_S_OVER_R_B)]


def _wide(count: int, cylinder: float) -> dict:
    """medium's bed and triplet in a silo of ``cylinder`` r_b, one remove run at the reference."""
    return {"run_preset": "tiny", "run": {"particles": {"count": count}, "silo": {"cylinder_radius": cylinder / 64}},
            "reference_aperture": 8.0, "apertures": _triplet(8.0), "remove_apertures": [8.0],
            "widths": [0.5, 1.0, 2.0], "remove_duration": 1.2, "reinsert_duration": 1.2, "snapshot_interval": 0.025}


PLANS: dict[str, dict] = {
    # 3,000 particles in R_c = 12 r_b (the run preset tiny with a wider silo); 12 r_x scaled by
    # 7/12, so that the smallest aperture, 7 × 9/16 = 3.94 r_b, still flows (3.4 r_b clogs);
    # about 8 minutes on 2 cores. Too small for the paper's findings to show (see medium).
    "tiny": {
        "run_preset": "tiny",
        "run": {"particles": {"count": 3000}, "silo": {"cylinder_radius": 12 / 64}},
        "reference_aperture": 7.0, "apertures": sorted(_triplet(7.0) + [4.5, 6.25]),
        "widths": [0.5, 1.0, 2.0],
        "remove_duration": 0.6, "reinsert_duration": 1.2, "snapshot_interval": 0.04,
    },
    # 12,000 particles in R_c = 16 r_b: the silo is at least 4 R wide for every aperture
    # (R ≤ 8 r_b), the bed about 3 R_c tall; 12 r_x scaled by 2/3 (8, 6.25, 4.5 r_b) and three
    # more apertures from 4 r_b; the soft particles of the run preset tiny (Y = 120 MPa). The
    # remove runs last 1.2 s: the surface of this bed accelerates for about 0.5 s after the
    # opening. About 100 minutes on 2 cores by its task times (docs/reproduce.md).
    "medium": {
        "run_preset": "tiny",
        "run": {"particles": {"count": 12_000}, "silo": {"cylinder_radius": 16 / 64}},
        "reference_aperture": 8.0, "apertures": sorted(set(_triplet(8.0) + [4.0, 5.5, 7.0])),
        "widths": [0.5, 1.0, 2.0],
        "remove_duration": 1.2, "reinsert_duration": 1.2, "snapshot_interval": 0.025,
    },
    # medium's bed and apertures in wider silos, for the findings against R_c/R: R_c = 24 r_b
    # (24,000 particles) and 32 r_b (42,000), beds about 50 r_b tall (medium's is 56 r_b). The
    # apertures are medium's triplet standing for 12 r_b, 12 r_m, 12 r_s; in these silos R_c/R is
    # 3-5.3 and 4-7.1 (the paper's 5.3-9.5). One remove run, at the reference aperture, gives W_r
    # and φ_bulk; W_f comes from every reinsert run.
    "rc24": _wide(24_000, 24),
    "rc32": _wide(42_000, 32),
    # 30,000 particles in R_c = 20 r_b; 12 r_x scaled by 3/4; hours on a CPU.
    "small": {
        "run_preset": "small",
        "reference_aperture": 9.0, "apertures": sorted(_triplet(9.0) + [6.0, 8.0]),
        "widths": [0.5, 1.0, 2.0],
        "remove_duration": 1.5, "reinsert_duration": 3.0, "snapshot_interval": 0.02,
    },
    # the paper's silo: 393,216 particles, R_c = 64 r_b, Y = 120 GPa (a GPU, or days on a CPU).
    "paper": {
        "run_preset": "paper",
        "reference_aperture": 12.0, "apertures": sorted(_triplet(12.0) + [8.0, 10.0, 14.0]),
        "widths": [0.5, 1.0, 2.0, 3.0],
        "remove_duration": 5.0, "reinsert_duration": 5.0, "snapshot_interval": 0.02,
    },
}


def make_plan(preset: str | None = None, path: str | Path | None = None, **changes) -> Plan:
    """A plan from a preset, a TOML file (which may name its preset) and keyword changes
    (``apertures``, ``widths``, ...; None values are ignored), in that order."""
    data: dict = {}
    source = "plan"
    if path is not None:
        source = str(path)
        try:  # a regular file of at most a MiB, read as the config is (a FIFO or /dev/zero is refused)
            data = parse_toml(read_config_bytes(Path(path), "plan file"), Path(path), "plan file")
        except ConfigError as error:
            raise PlanError(str(error).replace("to be a config", "to be a plan")) from None
    try:
        data = with_preset(data, PLANS, source, preset, default="tiny" if path is None else None, unknown="--preset ")
    except ConfigError as error:
        raise PlanError(str(error)) from None
    data = merge_config(data, {k: v for k, v in changes.items() if v is not None})
    try:
        return Plan.model_validate(data)
    except ValidationError as error:
        message = validation_message(error, source)
        if message.endswith("is missing"):
            message += f" (or name a preset: {', '.join(PLANS)})"
        raise PlanError(message) from None
    except ConfigError as error:
        raise PlanError(str(error)) from None
