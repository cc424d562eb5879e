"""A robust design's ensemble drawn: the spread of its spectra and the histogram of its members' AEAR.

Figures through ``matplotlib.figure.Figure`` (no pyplot, no backend chosen).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pipeline.objectives.base import ObjectiveScore
from pipeline.scoring.evaluate import AEAR_UNITS


def plot_ensemble(
    score: ObjectiveScore, path: str | Path, label: str, amplitude_label: str, title: str | None = None, dpi: int = 100
) -> Path:
    """Per manoeuvre (a row): the locked spectrum of the nominal design against the median and P10-P90 band of
    the members' active spectra; and the histogram of the members' AEAR with the nominal AEAR and the
    statistic (``label``) marked.  Needs ``score.member_scores`` (an objective built with keep_members)."""
    members = [m for m in (score.member_scores or [])[1:]]
    if not members:
        raise ValueError("no member scores to draw: evaluate with keep_members=True")
    assert score.nominal is not None and score.members is not None  # a robust objective's score has both
    names = list(score.values)
    fig = Figure(figsize=(10.0, 3.3 * len(names) + 0.4), constrained_layout=True)
    axes = fig.subplots(len(names), 2, squeeze=False)
    for row, name in enumerate(names):
        spectra, hist = axes[row]
        nominal = next(m for m in score.nominal.manoeuvres if m.manoeuvre == name)
        curves = [next(m for m in member.manoeuvres if m.manoeuvre == name) for member in members]
        if nominal.ok and all(c.ok for c in curves):
            f = nominal.frequency_hz
            active = np.array([c.active for c in curves])
            p10, p50, p90 = np.percentile(active, [10, 50, 90], axis=0)
            spectra.fill_between(f, p10, p90, color="#9ecae1", label="active, members P10-P90")
            spectra.plot(f, p50, color="#08519c", lw=1.2, label="active, members' median")
            spectra.plot(f, nominal.active, color="0.45", lw=0.9, ls="--", label="active, nominal design")
            spectra.plot(f, nominal.locked, color="black", lw=1.2, label="locked (nominal)")
            top = np.percentile(np.concatenate([nominal.locked, p90]), 99.5)
            spectra.set_ylim(0, 1.1 * top)
            spectra.legend(fontsize=7, loc="upper right")
        spectra.set_title(f"{name}: spectra of {len(members)} members", fontsize=9)
        spectra.set_xlabel("order frequency (Hz)")
        spectra.set_ylabel(amplitude_label)
        values = score.members[name]
        hist.hist(values[np.isfinite(values)], bins=max(8, len(values) // 4), color="#6baed6", edgecolor="white")
        hist.axvline(score.aear[name], color="black", ls="--", lw=1.2, label=f"nominal {score.aear[name]:.4g}")
        hist.axvline(score.values[name], color="#cb181d", lw=1.5, label=f"{label} {score.values[name]:.4g}")
        hist.set_xlabel(f"member AEAR ({AEAR_UNITS})")
        hist.set_ylabel("members")
        hist.set_title(f"{name}: AEAR of the members", fontsize=9)
        hist.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


__all__ = ["plot_ensemble"]
