"""Order-amplitude spectra in the style of the paper's Fig. 5-7 and 9 (matplotlib, Agg backend).

Locked solid black, active dashed grey, the AEAR shaded where the active
amplitude lies below the locked one (and, lighter and hatched, where it lies
above, which AEAR counts negative); the effective bands are marked under
the curves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402

from pipeline.scoring.evaluate import AEAR_UNITS, ManoeuvreScore  # noqa: E402

PANEL_SIZE_IN = (4.6, 3.1)


def plot_scores(panels: Sequence[Sequence[tuple[str, ManoeuvreScore]]], path: str | Path,
                amplitude_label: str, frequency_label: str = "order frequency (Hz)", title: str | None = None,
                dpi: int = 100) -> Path:
    """Write a grid of spectra, panels[row][col] = (panel title, score), to ``path``; returns it.

    The y axis is scaled to the upper 3/4 of the band, where the NESs act:
    the steep low-frequency end of the curves runs off the top.
    """
    rows, cols = len(panels), max(len(r) for r in panels)
    fig, axes = plt.subplots(rows, cols, figsize=(PANEL_SIZE_IN[0] * cols, PANEL_SIZE_IN[1] * rows),
                             squeeze=False, constrained_layout=True)
    for r, row in enumerate(panels):
        for c in range(cols):
            ax = axes[r][c]
            if c >= len(row):
                ax.set_axis_off()
                continue
            name, score = row[c]
            _panel(ax, name, score, amplitude_label if c == 0 else None, frequency_label)
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _panel(ax, name: str, score: ManoeuvreScore, ylabel: str | None, xlabel: str) -> None:
    ax.set_title(name, fontsize=9)
    ax.set_xlabel(xlabel, fontsize=8)
    if ylabel:
        ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    if not score.ok:
        ax.text(0.5, 0.5, f"simulation failed:\n{score.reason}", ha="center", va="center", fontsize=8,
                transform=ax.transAxes, wrap=True)
        return
    f, locked, active = score.frequency_hz, score.locked, score.active
    below = active < locked
    ax.fill_between(f, active, locked, where=below, interpolate=True, color="#9ecae1", alpha=0.8, lw=0,
                    label=f"AEAR = {score.aear:.4g} {AEAR_UNITS}")
    ax.fill_between(f, active, locked, where=~below, interpolate=True, facecolor="#fcbba1", alpha=0.6,
                    hatch="///", edgecolor="#ef3b2c", lw=0, label="active above locked")
    ax.plot(f, locked, "-", color="black", lw=1.2, label="locked")
    ax.plot(f, active, "--", color="0.45", lw=1.2, label="active")
    view = f >= f[0] + 0.25 * (f[-1] - f[0])
    top = 1.15 * float(np.nanmax(np.concatenate([locked[view], active[view]])))
    ax.set_xlim(f[0], f[-1])
    ax.set_ylim(0, top)
    for lo, hi in score.effective_bands_hz:
        ax.plot([lo, hi], [0.02 * top] * 2, color="#08519c", lw=3, solid_capstyle="butt")
    ax.plot([], [], color="#08519c", lw=3, label="effective bands")
    ax.grid(True, lw=0.3, alpha=0.6)
    ax.legend(fontsize=6.5, loc="best", framealpha=0.85)
