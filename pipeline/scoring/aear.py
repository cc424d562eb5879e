"""Area of effective acceleration reduction (AEAR, paper Fig. 5) and the bands where the NESs act.

Both take the locked and active order-amplitude curves on one frequency grid
(what an OrderAmplitude estimator returns), restricted to a band (Hz): the
curves' whole range by default, else ``band_hz`` clipped to that range, with
the curves linearly interpolated at the band's ends.
"""

from __future__ import annotations

import numpy as np


def band_curves(frequency_hz, locked, active, band_hz=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Locked and active curves restricted to a band, ends interpolated: the AEAR's domain (Fig. 5).

    Parameters
    ----------
    frequency_hz : array_like, (F,)
        Order frequency of the curves, Hz; must rise strictly (a run-up), F ≥ 2.
    locked, active : array_like, (F,) or (D, F)
        Order amplitudes of the locked and active models for D designs, in
        the estimator's units (rad/s²).
    band_hz : (float, float), optional
        Band (lo, hi), Hz, clipped to the curves' range; None keeps the whole range.

    Returns
    -------
    f : ndarray, (F',)
        The band's ends and the grid points strictly inside it, Hz
        (``frequency_hz`` itself when ``band_hz`` is None).
    locked, active : ndarray, (D, F')
        The curves on ``f``, always 2-D, linearly interpolated at the ends.

    Raises
    ------
    ValueError
        Shapes that disagree, a frequency that does not rise strictly, or a
        band that does not overlap the curves.
    """
    f = np.asarray(frequency_hz, dtype=float)
    locked = np.atleast_2d(np.asarray(locked, dtype=float))
    active = np.atleast_2d(np.asarray(active, dtype=float))
    if f.ndim != 1 or f.size < 2 or locked.shape != active.shape or locked.shape[-1] != f.size:
        raise ValueError(
            f"curves must share one frequency grid of at least 2 points: frequency {f.shape}, "
            f"locked {locked.shape}, active {active.shape}"
        )
    if not np.all(np.diff(f) > 0):
        raise ValueError("the order frequency must rise strictly along the curves (a run-up)")
    if band_hz is None:
        return f, locked, active
    lo, hi = max(float(band_hz[0]), f[0]), min(float(band_hz[1]), f[-1])
    if not lo < hi:
        raise ValueError(f"band_hz {band_hz[0]:g}-{band_hz[1]:g} Hz lies outside the curves' {f[0]:.4g}-{f[-1]:.4g} Hz")
    inner = (f > lo) & (f < hi)
    grid = np.concatenate([[lo], f[inner], [hi]])

    def resample(curves):
        return np.stack([np.interp(grid, f, c) for c in curves])

    return grid, resample(locked), resample(active)


def aear(frequency_hz, locked, active, band_hz=None) -> float | np.ndarray:
    """AEAR = ∫ (A_locked − A_active) df over the band (Fig. 5), trapezoid rule.

    Where the active curve lies above the locked one the area counts negative.

    Parameters
    ----------
    frequency_hz : array_like, (F,)
        Order frequency, Hz, strictly rising.
    locked, active : array_like, (F,) or (D, F)
        Order amplitudes of the locked and active models (rad/s²).
    band_hz : (float, float), optional
        Band of integration (lo, hi), Hz; default the curves' whole range.

    Returns
    -------
    float or ndarray, (D,)
        Area in the amplitude's units times Hz (rad/s²·Hz for order
        amplitudes); a float for 1-D curves.
    """
    f, L, A = band_curves(frequency_hz, locked, active, band_hz)
    area = np.trapezoid(L - A, f, axis=-1)
    return float(area[0]) if np.ndim(locked) == 1 else area


def effective_bands(frequency_hz, locked, active, margin: float = 0.1, band_hz=None) -> list:
    """Frequency bands where the NESs act: A_active < (1 − margin)·A_locked, inside the band.

    Band edges are the crossings of the two sides, interpolated linearly
    between grid points; a band touching the band's end stops there.

    Parameters
    ----------
    frequency_hz : array_like, (F,)
        Order frequency, Hz, strictly rising.
    locked, active : array_like, (F,) or (D, F)
        Order amplitudes of the locked and active models (rad/s²).
    margin : float
        Fraction in [0, 1) by which the active curve must lie below the locked one.
    band_hz : (float, float), optional
        Band (lo, hi), Hz, searched; default the curves' whole range.

    Returns
    -------
    list of (float, float), or list of D such lists
        The bands (lo, hi), Hz, rising: one list for 1-D curves, one list
        per design for 2-D curves.
    """
    if not 0 <= margin < 1:
        raise ValueError(f"margin must lie in [0, 1), got {margin!r}")
    f, L, A = band_curves(frequency_hz, locked, active, band_hz)
    bands = [_positive_runs(f, (1.0 - margin) * loc - act) for loc, act in zip(L, A)]
    return bands[0] if np.ndim(locked) == 1 else bands


def _positive_runs(f: np.ndarray, g: np.ndarray) -> list[tuple[float, float]]:
    """Intervals of f where g > 0 (NaN counts as not), edges at the linear zero crossings."""
    positive = np.nan_to_num(g, nan=-1.0) > 0
    change = np.flatnonzero(positive[1:] != positive[:-1])  # a crossing between change and change + 1
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.clip(g[change] / (g[change] - g[change + 1]), 0.0, 1.0)
    crossing = f[change] + np.nan_to_num(share, nan=0.5) * (f[change + 1] - f[change])
    edges = list(crossing)
    if positive[0]:
        edges.insert(0, f[0])
    if positive[-1]:
        edges.append(f[-1])
    return [(float(lo), float(hi)) for lo, hi in zip(edges[::2], edges[1::2])]
