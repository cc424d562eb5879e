"""Order-amplitude spectra in the style of the paper's Fig. 5-7 and 9 (matplotlib).

Locked solid black, active dashed grey, the AEAR shaded where the active
amplitude lies below the locked one (and, lighter and hatched, where it lies
above, which AEAR counts negative); the effective bands are marked under
the curves.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from pipeline.scoring.evaluate import AEAR_UNITS, ManoeuvreScore

PANEL_SIZE_IN = (4.6, 3.1)
AEAR_COLOUR, ABOVE_COLOUR, ABOVE_EDGE = "#9ecae1", "#fdd0c2", "#ef3b2c"
ACTIVE_COLOUR, BAND_COLOUR = "0.45", "#08519c"


def plot_scores(
    panels: Sequence[Sequence[tuple[str, ManoeuvreScore]]],
    path: str | Path,
    amplitude_label: str,
    frequency_label: str = "order frequency (Hz)",
    title: str | None = None,
    dpi: int = 100,
) -> Path:
    """Write a grid of spectra, panels[row][col] = (panel title, score), to ``path``; returns it.

    The y axis is scaled to the upper 3/4 of the band, where the NESs act:
    the steep low-frequency end of the curves runs off the top.
    """
    rows, cols = len(panels), max(len(r) for r in panels)
    fig = Figure(figsize=(PANEL_SIZE_IN[0] * cols, PANEL_SIZE_IN[1] * rows + 0.35), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for r, row in enumerate(panels):
        for c in range(cols):
            ax = axes[r][c]
            if c >= len(row):
                ax.set_axis_off()
                continue
            name, score = row[c]
            _panel(ax, name, score, amplitude_label if c == 0 else None, frequency_label)
    handles = [
        Patch(color=AEAR_COLOUR, label="AEAR: active below locked"),
        Patch(facecolor=ABOVE_COLOUR, edgecolor=ABOVE_EDGE, hatch="///", label="active above locked"),
        Line2D([], [], color="black", lw=1.2, label="locked"),
        Line2D([], [], color=ACTIVE_COLOUR, ls="--", lw=1.2, label="active"),
        Line2D([], [], color=BAND_COLOUR, lw=3, label="effective bands"),
    ]
    fig.legend(
        handles=handles, loc="outside lower center", ncol=len(handles) if cols > 1 else 3, fontsize=7, frameon=False
    )
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


def _panel(ax, name: str, score: ManoeuvreScore, ylabel: str | None, xlabel: str) -> None:
    ax.set_title(name if not score.ok else f"{name}\nAEAR = {score.aear:.4g} {AEAR_UNITS}", fontsize=9)
    ax.set_xlabel(xlabel, fontsize=8)
    if ylabel:
        ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    if not score.ok:
        ax.text(
            0.5,
            0.5,
            f"simulation failed:\n{score.reason}",
            ha="center",
            va="center",
            fontsize=8,
            transform=ax.transAxes,
            wrap=True,
        )
        return
    f, locked, active = score.frequency_hz, score.locked, score.active
    assert f is not None and locked is not None and active is not None  # an ok score has its curves
    below = active < locked
    ax.fill_between(f, active, locked, where=below, interpolate=True, color=AEAR_COLOUR, lw=0)
    ax.fill_between(
        f,
        active,
        locked,
        where=~below,
        interpolate=True,
        facecolor=ABOVE_COLOUR,
        hatch="///",
        edgecolor=ABOVE_EDGE,
        lw=0,
    )
    ax.plot(f, locked, "-", color="black", lw=1.2)
    ax.plot(f, active, "--", color=ACTIVE_COLOUR, lw=1.2)
    view = f >= f[0] + 0.25 * (f[-1] - f[0])
    top = 1.15 * float(np.nanmax(np.concatenate([locked[view], active[view]])))
    ax.set_xlim(f[0], f[-1])
    ax.set_ylim(0, top)
    for lo, hi in score.effective_bands_hz:
        ax.plot([lo, hi], [0.02 * top] * 2, color=BAND_COLOUR, lw=3, solid_capstyle="butt")
    ax.grid(True, lw=0.3, alpha=0.6)
