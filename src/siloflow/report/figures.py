"""The paper's Figs. 2-12 (docs/reproduce.md) drawn from a sweep's results with matplotlib.

Each ``figure_N(results)`` returns a :class:`matplotlib.figure.Figure` (no pyplot, no global
state) whose lines and images carry the plotted arrays: a line's label names its aperture,
width or species, so that tests can compare what is drawn with the fields it was drawn from.
Velocities are shown downward positive (−v_z), pressures positive under compression.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from ..analysis.paper import axis_profile, orifice_profile, sqrt_fit
from .results import SweepResults, orifice_values, transition_heights

CMAP = "viridis"


def _label(a: float) -> str:
    return f"R = {a:g} r_b"


def _width_label(w: float) -> str:
    return f"w = {w:g} r_b"


def _conventions(fig, results: SweepResults, kinetic: bool = False) -> None:
    """Say under the figure what its widths mean and, for kinetic stresses, against which mean
    velocity the fluctuations are taken (from the field files' attributes)."""
    conventions = results.conventions()
    note = f"w: {conventions['kernel']}" + (f"; kinetic stress: {conventions['kinetic_stress']}" if kinetic else "")
    fig.supxlabel(note, fontsize=7)


def _species_labels(results: SweepResults) -> list[str]:
    return [f"r = {r / results.big_radius:.3f} r_b" for r in results.species_radius]


def _colours(n: int, name: str = "viridis"):
    from matplotlib import colormaps
    cmap = colormaps[name]
    return [cmap(x) for x in np.linspace(0.05, 0.85, max(n, 1))]


def _inset(ax, bounds=(0.55, 0.5, 0.42, 0.45)):
    inset = ax.inset_axes(bounds)
    inset.set_yscale("log")
    inset.tick_params(labelsize=7)
    return inset


def _bulk(results, aperture, profile):
    """An axis profile from the orifice up to the top of the bulk (:meth:`SweepResults.bulk_top`)."""
    z = profile["z"]
    return profile.where((z >= 0) & (z <= results.bulk_top(aperture)), drop=True)


def binned_flow(flow: dict, bin_time: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """W_f averaged over bins of whole rows about ``bin_time`` long (the mass through the outlet
    in the bin over its duration); the bin's time is its end."""
    t, w = flow["t"], flow["W_f"]
    rows = max(1, int(round(bin_time / (t[1] - t[0])))) if t.size > 1 else 1
    n = t.size // rows
    return t[rows - 1: n * rows: rows], w[: n * rows].reshape(n, rows).mean(axis=1)


def figure_2(results: SweepResults) -> Figure:
    """(a) W_f(t) (symbols, in bins of 0.05 s) and W_r(t) (lines) against t/t_d for every aperture
    (remove mode); (b) both divided by ρ_p φ_c(R) v_c(R) π R²."""
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax_a, ax_b = fig.subplots(1, 2)
    apertures = [a for a in results.apertures if (a, "remove") in results.flow]
    for colour, a in zip(_colours(len(apertures)), apertures):
        flow = results.flow[(a, "remove")]
        t = flow["t"] / results.t_d
        values = orifice_values(results, a)
        scale = results.density * values["phi_c"] * values["v_c"] * math.pi * results.radius(a) ** 2
        t_bin, w_bin = binned_flow(flow)
        for ax, s in ((ax_a, 1.0), (ax_b, scale)):
            if not (math.isfinite(s) and s > 0):
                continue
            ax.plot(t_bin / results.t_d, w_bin / s, "o", ms=4, mfc="none", color=colour, label=f"{_label(a)} W_f")
            ax.plot(t, flow["W_r"] / s, "-", color=colour, label=f"{_label(a)} W_r")
    ax_a.set(xlabel=r"$t/t_d$", ylabel=r"$W$ (kg/s)", title="(a) flow rate: $W_f$ (symbols), $W_r$ (lines)")
    ax_b.set(xlabel=r"$t/t_d$", ylabel=r"$W / (\rho_p \phi_c v_c \pi R^2)$", title="(b) rescaled")
    for ax in (ax_a, ax_b):
        ax.set_ylim(bottom=0)
        handles = [h for h in ax.get_lines() if h.get_label().endswith("W_f")]
        ax.legend(handles, [h.get_label()[:-4] for h in handles], fontsize=7)
    return fig


def _map(fig, ax, results, ds, field, aperture, label, colour_label, bulk_scale=False):
    """A colour map of ``field`` over r/R, z/R up to a little above the bed; with ``bulk_scale``
    the colour scale ends at the largest value below :meth:`SweepResults.bulk_top` (dashed)."""
    R = results.radius(aperture)
    filled = (ds["solid_fraction"] > 0.05).any("r")
    top = float(ds["z"][filled].max()) + 2 * results.big_radius if bool(filled.any()) else float(ds["z"].max())
    data = field.where(field["z"] <= top, drop=True)
    vmax, extend = None, "neither"
    if bulk_scale and math.isfinite(results.bulk_top(aperture)):
        vmax, extend = float(data.where(data["z"] <= results.bulk_top(aperture)).max()), "max"
        ax.axhline(results.bulk_top(aperture) / R, color="w", ls="--", lw=0.8)
    mesh = ax.pcolormesh(data["r"] / R, data["z"] / R, data.values.T, shading="nearest", cmap=CMAP, vmax=vmax)
    mesh.set_label(label)
    ax.plot([1, float(data["r"][-1]) / R], [0, 0], color="k", lw=3)  # the plate outside the orifice
    ax.set(xlabel=r"$r/R$", ylabel=r"$z/R$", aspect="equal")
    fig.colorbar(mesh, ax=ax, label=colour_label, shrink=0.9, extend=extend)
    return mesh


def figure_3(results: SweepResults) -> Figure:
    """Maps of the solid fraction (a) and of −v_z (b), w = the coarsest width, R = the reference aperture."""
    a, w = results.main_aperture, results.coarse_width
    ds = results.fields_of(a, w)
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax_a, ax_b = fig.subplots(1, 2)
    _map(fig, ax_a, results, ds, ds["solid_fraction"], a, "solid_fraction", r"$\phi$")
    _map(fig, ax_b, results, ds, -ds["velocity_z"], a, "velocity_z", r"$-v_z$ (m/s)")
    ax_a.set_title(f"(a) solid fraction, {_label(a)}, {_width_label(w)}")
    ax_b.set_title(f"(b) vertical velocity, {_label(a)}, {_width_label(w)}")
    _conventions(fig, results)
    return fig


def figure_4(results: SweepResults) -> Figure:
    """φ(r) at the orifice for each aperture (a) and φ(r)/φ(0) against r/R (b)."""
    return _orifice_figure(results, "solid_fraction", r"$\phi(r)$", sign=1.0, shape=False)


def figure_5(results: SweepResults) -> Figure:
    """−v_z(r) at the orifice (a), collapsed with √(1 − (r/R)²) (b), and v_z(0) against √R (c)."""
    return _orifice_figure(results, "velocity_z", r"$-v_z(r)$ (m/s)", sign=-1.0, shape=True)


def _orifice_figure(results, name, ylabel, sign, shape) -> Figure:
    w = results.fine_width
    apertures = [a for a in results.apertures if results.fields_of(a, w) is not None]
    fig = Figure(figsize=(14 if shape else 10, 4.2), layout="constrained")
    axes = fig.subplots(1, 3 if shape else 2)
    centre = []
    for colour, a in zip(_colours(len(apertures)), apertures):
        R = results.radius(a)
        profile = sign * orifice_profile(results.fields_of(a, w)[name])
        profile = profile.where(profile["r"] <= 1.5 * R, drop=True)
        r = profile["r"].values
        axes[0].plot(r / (2 * results.big_radius), profile.values, "o-", ms=3, color=colour, label=_label(a))
        axes[1].plot(r / R, profile.values / float(profile[0]), "o", ms=3, color=colour, label=_label(a))
        values = orifice_values(results, a)
        centre.append((R, values["v_c"], values["v_c_uncertainty"]))
    axes[0].set(xlabel=r"$r/2r_b$", ylabel=ylabel, title=f"(a) at the orifice (z = 0), {_width_label(w)}")
    axes[1].set(xlabel=r"$r/R$", ylabel=r"$v_z(r)/v_z(0)$" if shape else r"$\phi(r)/\phi(0)$",
                title="(b) collapsed")
    if shape:
        x = np.linspace(0, 1, 101)
        axes[1].plot(x, np.sqrt(1 - x**2), "k-", label=r"$\sqrt{1-(r/R)^2}$")
        R, v0, dv0 = np.array(centre).T
        axes[2].errorbar(np.sqrt(R), v0, dv0, fmt="ko", label=r"$v_c$: amplitude of the smoothed $\sqrt{1-(r/R)^2}$")
        if R.size >= 2:
            fit = sqrt_fit(R, v0, dv0, results.gravity)
            line = np.linspace(0, np.sqrt(R.max()) * 1.05, 50)
            axes[2].plot(line, fit["a"] * np.sqrt(results.gravity) * line, "k--",
                         label=rf"$v_z(0) = {fit['a']:.3f}\sqrt{{gR}}$")
        axes[2].set(xlabel=r"$\sqrt{R}$ (m$^{1/2}$)", ylabel=r"$-v_z(0)$ (m/s)", title=r"(c) $v_z(0) \propto \sqrt{R}$",
                    xlim=(0, None), ylim=(0, None))
        axes[2].legend(fontsize=8)
    for ax in axes[:2]:
        ax.legend(fontsize=7)
        ax.set_ylim(bottom=0)
    _conventions(fig, results)
    return fig


def figure_6(results: SweepResults) -> Figure:
    """Map of the contact pressure, w = the finest width, R = the reference aperture."""
    a, w = results.main_aperture, results.fine_width
    fig = Figure(figsize=(5.5, 6), layout="constrained")
    ax = fig.subplots()
    ds = results.fields_of(a, w)
    _map(fig, ax, results, ds, ds["contact_pressure"], a, "contact_pressure",
         r"contact pressure $p^c$ (Pa)")
    ax.set_title(f"contact pressure, {_label(a)}, {_width_label(w)}")
    _conventions(fig, results)
    return fig


def figure_7(results: SweepResults) -> Figure:
    """Maps of the kinetic pressure for the apertures standing for 12 r_b, 12 r_m, 12 r_s (w ≈ r_b)."""
    w = results.particle_width
    apertures = [a for a in results.reference_apertures if results.fields_of(a, w) is not None]
    fig = Figure(figsize=(5 * max(1, len(apertures)), 6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(1, len(apertures))))
    names = ("12 r_b", "12 r_m", "12 r_s")
    for k, (ax, a) in enumerate(zip(axes, apertures)):
        ds = results.fields_of(a, w)
        _map(fig, ax, results, ds, ds["kinetic_pressure"], a, f"kinetic_pressure {_label(a)}",
             r"kinetic pressure $p^k$ (Pa)", bulk_scale=True)
        ax.set_title(f"({'abc'[k]}) {_label(a)} (for the paper's {names[k]}), {_width_label(w)}", fontsize=9)
    _conventions(fig, results, kinetic=True)
    return fig


def _axis_plot(ax, inset, x, y, colour, label, style="-"):
    ax.plot(x, y, style, color=colour, label=label)
    positive = y > 0
    inset.plot(x[positive], y[positive], style, color=colour, label=label)


def _kinetic_axis_figure(results, curves, xlabel, title, cmap) -> Figure:
    """Kinetic pressure on the axis for ``curves`` = [(aperture, width, label, length)] against
    z/length, a semi-log inset, h_c dotted."""
    heights = transition_heights(results)
    fig = Figure(figsize=(7, 5), layout="constrained")
    ax = fig.subplots()
    inset = _inset(ax)
    for colour, (a, w, label, length) in zip(_colours(len(curves), cmap), curves):
        p = _bulk(results, a, axis_profile(results.fields_of(a, w)["kinetic_pressure"]))
        _axis_plot(ax, inset, p["z"].values / length, p.values, colour, label)
        h = heights.get((a, w), (math.nan, math.nan))[0]
        if math.isfinite(h):
            ax.axvline(h / length, color=colour, ls=":", lw=1)
    ax.set(xlabel=xlabel, ylabel=r"kinetic pressure $p^k(r=0)$ (Pa)", title=title)
    ax.legend(fontsize=8, loc="center right")
    inset.set_xlabel(xlabel, fontsize=7)
    _conventions(fig, results, kinetic=True)
    return fig


def figure_8(results: SweepResults) -> Figure:
    """Kinetic pressure on the axis against z/R for every aperture (semi-log inset); h_c marked."""
    w = results.fine_width
    curves = [(a, w, _label(a), results.radius(a)) for a in results.apertures if results.fields_of(a, w) is not None]
    return _kinetic_axis_figure(results, curves, r"$z/R$",
                                f"kinetic pressure on the axis, {_width_label(w)} (dotted: $h_c/R$)", "viridis")


def figure_9(results: SweepResults) -> Figure:
    """Kinetic pressure on the axis against z/2r_b for every width (reference aperture), semi-log inset."""
    a = results.main_aperture
    curves = [(a, w, _width_label(w), 2 * results.big_radius) for w in results.widths
              if results.fields_of(a, w) is not None]
    return _kinetic_axis_figure(results, curves, r"$z/2r_b$",
                                f"kinetic pressure on the axis, {_label(a)}, several w (dotted: $h_c$)", "plasma")


def _species_figure(results, name, ylabel, title, labels, log_panel) -> Figure:
    a, w = results.main_aperture, results.fine_width
    ds = results.fields_of(a, w)
    d = 2 * results.big_radius
    fig = Figure(figsize=(12 if log_panel else 7, 5), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, 2 if log_panel else 1))
    inset = None if log_panel else _inset(axes[0])
    colours = _colours(len(labels), "turbo")
    for j, label in enumerate(labels):
        p = _bulk(results, a, axis_profile(ds[name].isel(species=j)))
        x, y = p["z"].values / d, p.values
        axes[0].plot(x, y, "-", color=colours[j], label=label)
        target = axes[1] if log_panel else inset
        positive = y > 0
        target.plot(x[positive], y[positive], "-", color=colours[j], label=label)
    if log_panel:
        axes[1].set_yscale("log")
        axes[1].set(xlabel=r"$z/2r_b$", ylabel=ylabel, title="(b) semi-log")
        axes[0].set_title(f"(a) {title}, {_label(a)}, {_width_label(w)}")
    else:
        axes[0].set_title(f"{title}, {_label(a)}, {_width_label(w)}")
        inset.set_xlabel(r"$z/2r_b$", fontsize=7)
    axes[0].set(xlabel=r"$z/2r_b$", ylabel=ylabel)
    axes[0].legend(fontsize=7, loc="upper left")
    _conventions(fig, results, kinetic=True)
    return fig


def figure_10(results: SweepResults) -> Figure:
    """Cumulative kinetic pressure on the axis (particles with r ≥ r'), semi-log inset."""
    labels = [f"r ≥ {r / results.big_radius:.3f} r_b" for r in results.species_radius]
    return _species_figure(results, "cumulative_kinetic_pressure", r"cumulative $p^k(r=0)$ (Pa)",
                           "cumulative kinetic pressure on the axis", labels, log_panel=False)


def figure_11(results: SweepResults) -> Figure:
    """Partial kinetic pressure of each species on the axis, linear (a) and semi-log (b)."""
    return _species_figure(results, "partial_kinetic_pressure", r"partial $p^k_j(r=0)$ (Pa)",
                           "partial kinetic pressure on the axis", _species_labels(results), log_panel=True)


def figure_12(results: SweepResults) -> Figure:
    """Partial kinetic pressure of each species over its solid fraction φ_j, on the axis."""
    return _species_figure(results, "partial_kinetic_pressure_per_solid_fraction", r"$p^k_j/\phi_j$ (Pa)",
                           "partial kinetic pressure per solid fraction on the axis", _species_labels(results),
                           log_panel=True)


FIGURES = {2: figure_2, 3: figure_3, 4: figure_4, 5: figure_5, 6: figure_6, 7: figure_7, 8: figure_8,
           9: figure_9, 10: figure_10, 11: figure_11, 12: figure_12}

CAPTIONS = {
    2: "Flow rate through the orifice W_f (symbols) and from the descent of the free surface W_r (lines) "
       "against t/t_d, remove mode (a); divided by ρ_p φ_c v_c π R² with φ_c, v_c at the centre of the orifice (b).",
    3: "Solid fraction (a) and downward velocity −v_z (b), azimuthally and time averaged in (r, z), reinsert mode.",
    4: "Solid fraction across the orifice (z = 0) for each aperture (a), and divided by its centre value against r/R (b).",
    5: "Downward velocity across the orifice (a), collapsed against r/R with √(1 − (r/R)²) (b), and its centre value v_c "
       "(the amplitude of √(1 − (r/R)²) smoothed by the kernel, fitted for r/R ≤ 0.8, ± its standard error) against √R "
       "with the fit v_c = a √(gR) (c).",
    6: "Contact pressure p^c = −tr σ^c/3.",
    7: "Kinetic pressure p^k = −tr σ^k/3 for the apertures standing for the paper's R = 12 r_b, 12 r_m and 12 r_s; "
       "the colour scale ends at the largest value below the dashed line, 8 r_b under the top of the dense bed "
       "on the axis, where reinserted particles land and the surface avalanches into the crater.",
    8: "Kinetic pressure on the axis against z/R for each aperture; the inset is semi-log; dotted lines mark h_c/R "
       "(read off the mean over r ≤ R/4). Axis profiles (Figs. 8-12) stop 8 r_b under the top of the dense bed on the axis.",
    9: "Kinetic pressure on the axis for several kernel widths w; dotted lines mark h_c (read off the mean over r ≤ R/4).",
    10: "Cumulative kinetic pressure on the axis: the partial kinetic pressures of all species with r ≥ r'.",
    11: "Partial kinetic pressure of each species on the axis, linear (a) and semi-log (b).",
    12: "Partial kinetic pressure of each species divided by its solid fraction φ_j, on the axis.",
}
