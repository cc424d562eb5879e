"""Effective modal damping (paper Eq. 23), normalised by the locked system's modal damping.

Eq. 23 as printed, λ_eff = (d/dt ⟨q̇²⟩) / ⟨q̇²⟩, is negative for a decaying
mode and twice its decay rate: a freely decaying linear mode has
q̇ ∝ e^{−ζωt} cos(ω_d t + ψ), so ⟨q̇²⟩ ∝ e^{−2ζωt} and the printed ratio is
−2ζω.  The paper reads λ_eff/λ_i > 1 as "the mode exports energy" with λ_i the
(positive) modal damping ζ_i ω_i of the locked system, so we use

    λ_eff,i = −(d/dt ⟨q̇_i²⟩) / (2 ⟨q̇_i²⟩)   (1/s),

which gives exactly ζ_i ω_i for a free linear mode, and normalise by
λ_i = ζ_i ω_i.  ⟨q̇²⟩, the envelope of q̇², is a spline through the local maxima
of q̇², as the paper says; we interpolate ln of the maxima (a monotone
piecewise-cubic PCHIP spline, scipy.interpolate), which passes through the
same maxima, is positive by construction, reproduces an exponential decay
exactly and does not overshoot between irregular maxima.  Outside the first
and last maxima the envelope is undefined (NaN).

Under forced excitation the measure also moves with the forcing (the
envelope grows through a resonance and shrinks after it), so only its
average over a window is a statement about energy flow; its time average
over [t0, t1] is −ln(⟨q̇²⟩(t1)/⟨q̇²⟩(t0)) / (2 (t1 − t0)).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.signal import find_peaks


def envelope_log_spline(time_s: np.ndarray, squared: np.ndarray) -> PchipInterpolator | None:
    """Envelope ⟨q̇²⟩ of Eq. 23: a spline of ln⟨s⟩ through ln of the local maxima of s = q̇².

    Parameters
    ----------
    time_s : ndarray, (T,)
        Sample times, s.
    squared : ndarray, (T,)
        s = q̇² ≥ 0, e.g. (rad/s)²·kg·m² for a modal rate.

    Returns
    -------
    PchipInterpolator or None
        ln⟨s⟩ as a function of time (s), NaN outside the first and last
        positive maxima; None with fewer than 2 of them.
    """
    t = np.asarray(time_s, dtype=float)
    s = np.asarray(squared, dtype=float)
    peaks, _ = find_peaks(s)
    peaks = peaks[s[peaks] > 0]
    if peaks.size < 2:
        return None
    return PchipInterpolator(t[peaks], np.log(s[peaks]), extrapolate=False)


def effective_damping(time_s: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
    """Eq. 23 (sign and factor ½ as in the module docstring): λ_eff = −(d/dt⟨q̇²⟩)/(2⟨q̇²⟩).

    Parameters
    ----------
    time_s : ndarray, (T,)
        Sample times, s.
    q_dot : ndarray, (T,) or (T, n)
        Modal velocities, rad/s·√(kg·m²) (the ratio does not depend on their scale).

    Returns
    -------
    ndarray, shape of ``q_dot``
        λ_eff, 1/s; NaN before the first and after the last local maximum of q̇².
    """
    t = np.asarray(time_s, dtype=float)
    qd = np.asarray(q_dot, dtype=float)
    flat = qd.reshape(qd.shape[0], -1)
    out = np.full(flat.shape, np.nan)
    for i in range(flat.shape[1]):
        spline = envelope_log_spline(t, flat[:, i] ** 2)
        if spline is not None:
            out[:, i] = -0.5 * spline.derivative()(t)
    return out.reshape(qd.shape)


def normalized_effective_damping(
    time_s: np.ndarray, q_dot: np.ndarray, zeta: np.ndarray, omega_rad_s: np.ndarray
) -> np.ndarray:
    """λ_eff,i / λ_i (Eq. 23) with λ_i = ζ_i ω_i the locked system's modal damping.

    > 1: the mode loses energy faster than its own damping explains (exports
    energy to other modes or to the NESs); < 1: it imports energy.

    Parameters
    ----------
    time_s : ndarray, (T,)
        Sample times, s.
    q_dot : ndarray, (T, n)
        Modal velocities, rad/s·√(kg·m²).
    zeta : ndarray, (n,)
        Locked modal damping ratios (dimensionless).
    omega_rad_s : ndarray, (n,)
        Locked natural frequencies, rad/s.

    Returns
    -------
    ndarray, (T, n)
        λ_eff,i / λ_i, dimensionless; NaN outside each envelope's span.

    Raises
    ------
    ValueError
        If any ζ_i ω_i ≤ 0.
    """
    lam = np.asarray(zeta, dtype=float) * np.asarray(omega_rad_s, dtype=float)
    if np.any(lam <= 0):
        raise ValueError("normalised effective damping needs positive locked modal damping ζ_i ω_i")
    return effective_damping(time_s, q_dot) / lam


def window_mean(time_s: np.ndarray, values: np.ndarray, window_s: tuple[float, float]) -> np.ndarray:
    """Time average of values over a window (trapezoid rule over the finite samples), ignoring NaN.

    Parameters
    ----------
    time_s : ndarray, (T,)
        Sample times, s.
    values : ndarray, (T, ...)
        Any quantity, e.g. modal energies (T, 7), J.
    window_s : (float, float)
        The window (t0, t1), s; must hold at least 2 samples.

    Returns
    -------
    ndarray, ``values.shape[1:]`` (0-d for 1-D values)
        The mean, in the units of ``values``; NaN where fewer than 2 finite
        samples lie in the window.
    """
    t = np.asarray(time_s, dtype=float)
    inside = (t >= window_s[0]) & (t <= window_s[1])
    v = np.asarray(values, dtype=float)[inside]
    tw = t[inside]
    if tw.size < 2:
        raise ValueError(f"window {window_s[0]:g}-{window_s[1]:g} s holds fewer than 2 samples")
    good = np.isfinite(v)
    out = np.full(v.shape[1:], np.nan)
    for idx in np.ndindex(*v.shape[1:]):
        g = good[(slice(None),) + idx]
        if g.sum() >= 2:
            col = v[(slice(None),) + idx][g]
            out[idx] = np.trapezoid(col, tw[g]) / (tw[g][-1] - tw[g][0])
    return out


__all__ = ["effective_damping", "envelope_log_spline", "normalized_effective_damping", "window_mean"]
