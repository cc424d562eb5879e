"""Figures, report.html and summary.json of an energy analysis (paper Fig. 8, 10-18, Fig. 2 style).

Plot style of ``pipeline.scoring.plots``: locked solid black, active dashed
grey; the window where the NESs are effective shaded.  Drawn on
matplotlib Figure objects, no pyplot: importing this module selects no backend.
report.html is self-contained: every figure is embedded as a base64 PNG.
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy.signal import spectrogram

from pipeline.analysis.energy import EnergyAnalysis
from pipeline.html_report import figure, head, table

LOCKED: dict[str, Any] = dict(ls="-", color="black", lw=0.8, label="locked")
ACTIVE: dict[str, Any] = dict(ls="--", color="0.5", lw=0.8, label="active")
WINDOW_COLOUR = "#deebf7"

FIGURES = {
    "gearbox_input_speed.png": "Gearbox input shaft speed, with zooms (Fig. 8, 10)",
    "modal_energy_low.png": "Modal energies E_1-E_4 (Eq. 22; Fig. 11, 14)",
    "modal_energy_high.png": "Modal energies E_5-E_7 (Eq. 22; Fig. 12, 15)",
    "effective_damping.png": "Normalised effective damping λ_eff/λ (Eq. 23; Fig. 13, 16)",
    "nes_dissipation.png": "NES dissipation (Eq. 24 and cumulative share) and NES-clutch relative angle (Fig. 17, 18)",
    "time_frequency.png": "Spectrogram of the gearbox input speed with the engine orders (Fig. 2 style)",
}


def default_zoom_times(analysis: EnergyAnalysis, count: int = 3) -> list[float]:
    """``count`` instants spread inside the effective window (s)."""
    t0, t1 = analysis.window_s
    return list(t0 + (t1 - t0) * (np.arange(count) + 0.5) / count)


def _shade(ax, analysis: EnergyAnalysis, label: bool = False) -> None:
    ax.axvspan(*analysis.window_s, color=WINDOW_COLOUR, lw=0, zorder=0, label="NESs effective" if label else None)


def _finish(fig, path: Path, dpi: int) -> Path:
    fig.savefig(path, dpi=dpi)
    return path


def plot_gearbox_speed(analysis: EnergyAnalysis, path: Path, zoom_s: Sequence[float], dpi: int = 100) -> Path:
    """Fig. 8/10: absolute gearbox input speed θ̇3 over the run, and zooms of a few order periods."""
    t = analysis.time_s
    zooms = list(zoom_s)
    fig = Figure(figsize=(10, 6.2), layout="constrained")
    grid = fig.add_gridspec(2, max(len(zooms), 1))
    ax = fig.add_subplot(grid[0, :])
    _shade(ax, analysis, label=True)
    ax.plot(t, analysis.models["locked"].gearbox_input_speed_rad_s, **LOCKED)
    ax.plot(t, analysis.models["active"].gearbox_input_speed_rad_s, **ACTIVE)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("gearbox input speed θ̇3 (rad/s)")
    ax.set_title(f"{analysis.manoeuvre}: gearbox input shaft speed, design {analysis.design}", fontsize=10)
    ax.set_xlim(t[0], t[-1])
    for tz in zooms:
        ax.axvline(tz, color="#08519c", lw=0.6, ls=":")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, lw=0.3, alpha=0.6)
    for k, tz in enumerate(zooms):
        f = float(np.interp(tz, t, analysis.order_frequency_hz))
        half = 3.0 / max(f, 1e-3)  # six periods of the scored order
        sel = (t >= tz - half) & (t <= tz + half)
        axz = fig.add_subplot(grid[1, k])
        axz.plot(t[sel], analysis.models["locked"].gearbox_input_speed_rad_s[sel], **LOCKED)
        axz.plot(t[sel], analysis.models["active"].gearbox_input_speed_rad_s[sel], **ACTIVE)
        axz.set_title(f"around {tz:.2f} s (order {analysis.order:g} at {f:.0f} Hz)", fontsize=8)
        axz.set_xlabel("time (s)", fontsize=8)
        if k == 0:
            axz.set_ylabel("θ̇3 (rad/s)", fontsize=8)
        axz.tick_params(labelsize=7)
        axz.grid(True, lw=0.3, alpha=0.6)
    return _finish(fig, path, dpi)


BLOCKS = 1500


def _block_max(t: np.ndarray, values: np.ndarray, blocks: int = BLOCKS) -> tuple[np.ndarray, np.ndarray]:
    """Maximum of values over ``blocks`` consecutive blocks (a readable upper envelope), at the blocks' centres."""
    size = max(1, t.size // blocks)
    n = (t.size // size) * size
    return t[:n].reshape(-1, size).mean(axis=1), values[:n].reshape(-1, size).max(axis=1)


def _moving_mean(t: np.ndarray, values: np.ndarray, span_s: float) -> np.ndarray:
    """Centred moving average over span_s (s), NaN where the span holds a NaN."""
    size = max(1, int(round(span_s / (t[1] - t[0]))))
    kernel = np.ones(size) / size
    return np.convolve(values, kernel, mode="same")


def plot_modal_energy(analysis: EnergyAnalysis, modes: Sequence[int], path: Path, dpi: int = 100) -> Path:
    """Fig. 11/12, 14/15: E_i(t) of the given modes (1-based), locked and active, log scale."""
    t = analysis.time_s
    fig = Figure(figsize=(9, 1.9 * len(modes) + 0.6), layout="constrained")
    axes = fig.subplots(len(modes), 1, sharex=True, squeeze=False)
    for ax, mode in zip(axes[:, 0], modes):
        i = mode - 1
        _shade(ax, analysis, label=mode == modes[0])
        tb, locked = _block_max(t, analysis.models["locked"].energy_j[:, i])
        _, active = _block_max(t, analysis.models["active"].energy_j[:, i])
        ax.plot(tb, locked, **LOCKED)
        ax.plot(tb, active, **ACTIVE)
        ax.set_yscale("log")
        floor = max(np.percentile(np.concatenate([locked, active]), 5), 1e-30)
        ax.set_ylim(bottom=floor)
        ax.set_ylabel(f"E{mode} (J)", fontsize=8)
        ax.set_title(f"mode {mode}, {analysis.modes.frequency_hz[i]:.1f} Hz", fontsize=8, loc="left")
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.6)
    axes[0, 0].legend(fontsize=7, loc="lower right", ncol=3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 0].set_xlim(t[0], t[-1])
    block_ms = 1e3 * (t[-1] - t[0]) / BLOCKS
    fig.suptitle(
        f"{analysis.manoeuvre}: modal energies (Eq. 22, locked-system modes"
        f"{', windup removed' if analysis.windup_removed else ''}; maximum over {block_ms:.2g}-ms blocks)",
        fontsize=10,
    )
    return _finish(fig, path, dpi)


SMOOTH_S = 0.25
DAMPING_YLIM = (-2.0, 4.0)


def plot_effective_damping(analysis: EnergyAnalysis, path: Path, dpi: int = 100) -> Path:
    """Fig. 13/16: λ_eff,i/λ_i (Eq. 23) for the seven modes, with the level 1 and the window means."""
    t = analysis.time_s
    n = analysis.modes.omega.size
    summary = {m["mode"]: m for m in analysis.summary()["modes"]}
    fig = Figure(figsize=(9, 1.45 * n + 0.6), layout="constrained")
    axes = fig.subplots(n, 1, sharex=True)
    for i, ax in enumerate(axes):
        _shade(ax, analysis, label=i == 0)
        locked = analysis.models["locked"].normalized_damping[:, i]
        active = analysis.models["active"].normalized_damping[:, i]
        ax.plot(t, locked, color="black", lw=0.3, alpha=0.35)
        ax.plot(t, active, color="0.55", lw=0.3, alpha=0.35)
        ax.plot(t, _moving_mean(t, locked, SMOOTH_S), **{**LOCKED, "lw": 1.1})
        ax.plot(t, _moving_mean(t, active, SMOOTH_S), **{**ACTIVE, "lw": 1.1})
        ax.axhline(1.0, color="#cb181d", lw=0.8, label="λ_eff/λ = 1")
        mean = summary[i + 1]["normalized_effective_damping"]
        if mean is not None:
            ax.hlines(mean, *analysis.window_s, color="#08519c", lw=1.8, label="active, window mean")
        ax.set_ylim(*DAMPING_YLIM)
        ax.set_ylabel(f"mode {i + 1}", fontsize=8)
        ax.set_title(f"{analysis.modes.frequency_hz[i]:.1f} Hz", fontsize=7, loc="right", pad=1)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.6)
    axes[0].legend(fontsize=6.5, loc="upper right", ncol=5)
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(t[0], t[-1])
    fig.suptitle(
        f"{analysis.manoeuvre}: normalised effective damping λ_eff,i/λ_i (Eq. 23); thin: instantaneous, "
        f"thick: {SMOOTH_S:g}-s moving mean; y clipped to {DAMPING_YLIM[0]:g}…{DAMPING_YLIM[1]:g}",
        fontsize=9,
    )
    return _finish(fig, path, dpi)


def plot_nes_dissipation(analysis: EnergyAnalysis, path: Path, dpi: int = 100) -> Path:
    """Fig. 17/18: per NES, (a) Eq. 24 and the cumulative share, (b) the NES-clutch relative angle."""
    t = analysis.time_s
    m = len(analysis.nes)
    fig = Figure(figsize=(11, 2.8 * m + 0.5), layout="constrained")
    axes = fig.subplots(m, 2, squeeze=False)
    for row, nes in zip(axes, analysis.nes):
        ax, axr = row
        _shade(ax, analysis, label=True)
        ax.plot(t, nes.eq24_percent, color="black", lw=0.5, label="Eq. 24 as printed (1/s)")
        ax.set_ylabel(f"NES{nes.index}: Eq. 24 (%)", fontsize=8)
        inside = (t >= analysis.window_s[0]) & (t <= analysis.window_s[1]) & np.isfinite(nes.eq24_percent)
        if inside.any():  # Eq. 24's denominator passes near zero: scale to the window's values
            ax.set_ylim(0, 1.15 * float(np.max(nes.eq24_percent[inside])))
        ax.set_xlabel("time (s)", fontsize=8)
        ax.set_title(
            f"(a) NES{nes.index}: dissipation, kn = {nes.kn:.3g} N·m/rad³, cn = {nes.cn:.3g} N·m·s/rad", fontsize=8
        )
        twin = ax.twinx()
        twin.plot(t, nes.share_percent, color="#08519c", lw=1.4, label="cumulative share of entering energy")
        twin.set_ylabel("cumulative share (%)", fontsize=8, color="#08519c")
        t0, t1 = analysis.window_s
        settled = nes.share_percent[(t >= t0 + 0.2 * (t1 - t0)) & np.isfinite(nes.share_percent)]
        twin.set_ylim(0, 1.1 * max(100.0, float(np.max(settled)) if settled.size else 100.0))
        twin.tick_params(labelsize=7, colors="#08519c")
        lines = ax.get_legend_handles_labels()
        lines2 = twin.get_legend_handles_labels()
        ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=6.5, loc="upper left")
        ax.tick_params(labelsize=7)
        ax.set_xlim(t[0], t[-1])
        ax.grid(True, lw=0.3, alpha=0.6)
        _shade(axr, analysis)
        axr.plot(t, nes.relative_angle_rad, color="black", lw=0.4)
        axr.set_title(f"(b) NES{nes.index}: relative angle to the clutch θn − θ2", fontsize=8)
        axr.set_ylabel("θn − θ2 (rad)", fontsize=8)
        axr.set_xlabel("time (s)", fontsize=8)
        axr.tick_params(labelsize=7)
        axr.set_xlim(t[0], t[-1])
        axr.grid(True, lw=0.3, alpha=0.6)
    fig.suptitle(f"{analysis.manoeuvre}: NES dissipation (active model)", fontsize=10)
    return _finish(fig, path, dpi)


def plot_time_frequency(
    analysis: EnergyAnalysis, path: Path, dpi: int = 100, max_hz: float | None = None, segment_s: float = 0.25
) -> Path:
    """Fig. 2 style: spectrogram (dB) of the gearbox input speed's vibration, θ̇3 − φ̇, with the engine orders."""
    t = analysis.time_s
    fs = 1.0 / (t[1] - t[0])
    top = max_hz or min(0.5 * fs, 4.0 * float(np.max(analysis.order_frequency_hz)))
    fig = Figure(figsize=(11, 4), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    nper = max(16, int(round(segment_s * fs)))
    spectra = {}
    for model in ("locked", "active"):
        signal = analysis.models[model].gearbox_input_speed_rad_s - analysis.flywheel_mean_speed_rad_s
        f, tt, s = spectrogram(
            signal - np.mean(signal), fs=fs, nperseg=nper, noverlap=nper * 3 // 4, scaling="spectrum", mode="magnitude"
        )
        spectra[model] = (f, tt + t[0], 20 * np.log10(np.maximum(s, 1e-12)))
    vmax = max(np.max(v[2][v[0] <= top]) for v in spectra.values())
    mesh = None
    for ax, model in zip(axes, ("locked", "active")):
        f, tt, db = spectra[model]
        keep = f <= top
        mesh = ax.pcolormesh(tt, f[keep], db[keep], shading="auto", cmap="magma", vmin=vmax - 80, vmax=vmax)
        omega = analysis.flywheel_mean_speed_rad_s
        for o in _overlay_orders(analysis, top):
            fo = o * omega / (2 * np.pi)
            ax.plot(t, fo, color="white", lw=0.8, ls="-" if o in analysis.engine_orders else ":")
            j = int(np.searchsorted(fo, 0.92 * top)) if fo[-1] > 0.92 * top else fo.size - 1
            ax.text(
                t[min(j, t.size - 1)],
                min(fo[min(j, t.size - 1)], 0.95 * top),
                f" {o:g} EO",
                color="white",
                fontsize=7,
                va="bottom",
                ha="right",
            )
        ax.set_ylim(0, top)
        ax.set_xlabel("time (s)")
        ax.set_title(f"{model}: gearbox input speed θ̇3 − φ̇", fontsize=9)
    axes[0].set_ylabel("frequency (Hz)")
    assert mesh is not None  # two panels drawn
    fig.colorbar(mesh, ax=axes, label="amplitude (dB re 1 rad/s)")
    fig.suptitle(
        f"{analysis.manoeuvre}: spectrogram ({segment_s:g}-s Hann segments); engine orders overlaid", fontsize=10
    )
    return _finish(fig, path, dpi)


def _overlay_orders(analysis: EnergyAnalysis, top_hz: float) -> list[float]:
    """The manoeuvre's orders and the harmonics of the scored order that fall below top_hz."""
    peak = float(np.max(analysis.flywheel_mean_speed_rad_s)) / (2 * np.pi)
    orders = set(analysis.engine_orders)
    k = 2
    while k * analysis.order * peak * 0.3 < top_hz and k <= 3:
        orders.add(k * analysis.order)
        k += 1
    return sorted(orders)


_MODE_COLUMNS = [
    ("mode", "mode", "d"),
    ("frequency_hz", "f (Hz)", ".1f"),
    ("zeta", "ζ", ".4g"),
    ("energy_locked_j", "mean E locked (J)", ".3g"),
    ("energy_active_j", "mean E active (J)", ".3g"),
    ("energy_ratio", "E active / locked", ".3f"),
    ("normalized_effective_damping", "λ_eff/λ active", ".3g"),
    ("normalized_effective_damping_locked", "λ_eff/λ locked", ".3g"),
    ("energy_flow", "active mode", ""),
]
_NES_COLUMNS = [
    ("nes", "NES", "d"),
    ("max_dissipation_percent", "max Eq. 24 (%)", ".3g"),
    ("max_dissipation_time_s", "at (s)", ".3f"),
    ("max_dissipation_percent_absolute_speed", "max Eq. 24, absolute θ̇2 (%)", ".3g"),
    ("dissipated_j", "dissipated (J)", ".3g"),
    ("cumulative_dissipation_percent", "cumulative share (%)", ".3g"),
    ("max_relative_angle_rad", "max |θn − θ2| (rad)", ".3g"),
]


def write_html(analysis: EnergyAnalysis, summary: dict, figures: dict[str, Path], path: Path) -> Path:
    """report.html: the summary tables and every figure embedded as a base64 PNG."""
    w = summary["window_s"]
    parts = [
        head(f"Energy analysis: {analysis.manoeuvre}"),
        f"<h1>Energy analysis — {html.escape(analysis.study)}, {html.escape(analysis.manoeuvre)}, design "
        f"{html.escape(analysis.design)}</h1>",
        f"<p>Window where the NESs are effective: <b>{w[0]:.3f}–{w[1]:.3f} s</b> "
        f"(order {analysis.order:g} at {summary['window_order_frequency_hz'][0]:.1f}–"
        f"{summary['window_order_frequency_hz'][1]:.1f} Hz; {html.escape(summary['window_source'])}). "
        "Both models in the locked system's mass-normalised modes (Ĵ, K); motion about the rigid rotation"
        f"{' and the quasi-static windup' if analysis.windup_removed else ''}. "
        "Window means over that window.</p>",
        "<h2>Modes: energy (Eq. 22) and normalised effective damping (Eq. 23)</h2>",
        table(summary["modes"], _MODE_COLUMNS),
        "<p>λ_eff = −(d/dt⟨q̇²⟩)/(2⟨q̇²⟩) (the printed Eq. 23 without the minus sign and the ½ gives −2ζω for a "
        "free decay), λ = ζω of the locked system: &gt; 1 the mode exports energy, &lt; 1 it imports it.</p>",
        "<h2>NES dissipation (Eq. 24)</h2>",
        table(summary["nes"], _NES_COLUMNS),
        f"<p>Energy entering the vibration through k1 and c1 over the window, ∫ f1·ẋ2 dt = "
        f"{summary['entering_energy_j']:.4g} J; dissipated by the drivetrain's structural damping "
        f"{_pct(summary['structural_dissipation_percent'])}, by the NES dampers together "
        f"{_pct(summary['nes_total_cumulative_dissipation_percent'])}. Eq. 24 as printed divides a power (W) "
        "by twice an energy (J): its value has units 1/s and is shown as printed (vibration coordinates); the "
        "cumulative share is the consistent measure.</p>",
    ]
    parts += [figure(figures[name], name, caption) for name, caption in FIGURES.items() if name in figures]
    parts.append("</body></html>")
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


def _pct(x) -> str:
    return "–" if x is None else f"{x:.3g} %"


def write_report(
    analysis: EnergyAnalysis, out_dir: str | Path, zoom_s: Sequence[float] | None = None, dpi: int = 100
) -> dict[str, Path]:
    """Write the figures, summary.json and report.html into out_dir (created if missing); returns the paths."""
    out = Path(out_dir)
    out.mkdir(exist_ok=True)
    zoom = list(zoom_s) if zoom_s else default_zoom_times(analysis)
    figures = {
        "gearbox_input_speed.png": plot_gearbox_speed(analysis, out / "gearbox_input_speed.png", zoom, dpi),
        "modal_energy_low.png": plot_modal_energy(analysis, [1, 2, 3, 4], out / "modal_energy_low.png", dpi),
        "modal_energy_high.png": plot_modal_energy(analysis, [5, 6, 7], out / "modal_energy_high.png", dpi),
        "effective_damping.png": plot_effective_damping(analysis, out / "effective_damping.png", dpi),
        "nes_dissipation.png": plot_nes_dissipation(analysis, out / "nes_dissipation.png", dpi),
        "time_frequency.png": plot_time_frequency(analysis, out / "time_frequency.png", dpi),
    }
    summary = analysis.summary()
    (out / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    paths = dict(figures)
    paths["summary.json"] = out / "summary.json"
    paths["report.html"] = write_html(analysis, summary, figures, out / "report.html")
    return paths


__all__ = [
    "FIGURES",
    "default_zoom_times",
    "plot_effective_damping",
    "plot_gearbox_speed",
    "plot_modal_energy",
    "plot_nes_dissipation",
    "plot_time_frequency",
    "write_html",
    "write_report",
]
