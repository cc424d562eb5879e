"""What every manoeuvre provides: the flywheel motion θ1(t) = φ(t) + oscillation."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FlywheelMotion:
    """Flywheel rotation split into mean rotation φ and oscillation θ1 − φ, SI units.

    Every field is an ndarray of shape (T,) at the sample times ``time_s`` (s).
    """

    time_s: np.ndarray
    mean_angle_rad: np.ndarray  # φ
    mean_speed_rad_s: np.ndarray  # φ̇
    mean_accel_rad_s2: np.ndarray  # φ̈
    oscillation_rad: np.ndarray  # θ1 − φ
    oscillation_rate_rad_s: np.ndarray  # θ̇1 − φ̇


class Manoeuvre(ABC):
    """A vehicle manoeuvre: how the flywheel turns (the PyBaMM 'experiment')."""

    name: str
    duration_s: float

    @abstractmethod
    def flywheel(self, time_s: np.ndarray) -> FlywheelMotion:
        """The flywheel motion θ1(t) = φ(t) + oscillation at the given times.

        Parameters
        ----------
        time_s : ndarray, (T,)
            Sample times, s, with 0 ≤ t ≤ duration_s.

        Returns
        -------
        FlywheelMotion
            φ (rad), φ̇ (rad/s), φ̈ (rad/s²), θ1 − φ (rad) and θ̇1 − φ̇ (rad/s), each (T,).
        """

    def scaled(self, factor: float) -> Manoeuvre:
        """This manoeuvre with its excitation (the oscillation θ1 − φ) times ``factor``; itself for 1."""
        return self if factor == 1.0 else ScaledExcitation(self, factor)

    def check_order(self, order: float) -> None:
        """Whether engine order ``order`` can be scored along this manoeuvre (ValueError saying why not): a
        run-up always can; a measured record must resolve it."""
        return None

    def engine_speed_rad_s(self, time_s: np.ndarray) -> np.ndarray:
        """Mean engine (flywheel) speed φ̇.

        Parameters
        ----------
        time_s : array_like, (T,)
            Sample times, s.

        Returns
        -------
        ndarray, (T,)
            φ̇, rad/s.
        """
        return self.flywheel(np.asarray(time_s, dtype=float)).mean_speed_rad_s

    def order_frequency_hz(self, time_s: np.ndarray, order: float) -> np.ndarray:
        """Frequency o·φ̇/(2π) of engine order ``order`` (multiples of crankshaft speed).

        Parameters
        ----------
        time_s : array_like, (T,)
            Sample times, s.
        order : float
            Engine order o.

        Returns
        -------
        ndarray, (T,)
            Order frequency, Hz.
        """
        return order * self.engine_speed_rad_s(time_s) / (2.0 * np.pi)


class ScaledExcitation(Manoeuvre):
    """A manoeuvre with its excitation scaled: the oscillation θ1 − φ (every engine order's amplitude, or a
    measured record's oscillation) times ``factor``, the mean rotation φ unchanged.  The robust objective's
    excitation members (load and unit-to-unit variation of the engine)."""

    def __init__(self, base: Manoeuvre, factor: float):
        if not factor > 0:
            raise ValueError(f"excitation factor must be positive, got {factor!r}")
        self.base, self.factor = base, float(factor)
        self.name, self.duration_s = base.name, base.duration_s

    def flywheel(self, time_s: np.ndarray) -> FlywheelMotion:
        """The base manoeuvre's motion with θ1 − φ and θ̇1 − φ̇ times ``factor``.

        Parameters
        ----------
        time_s : ndarray, (T,)
            Sample times, s.

        Returns
        -------
        FlywheelMotion
            Each field (T,), SI units.
        """
        m = self.base.flywheel(time_s)
        return FlywheelMotion(
            m.time_s,
            m.mean_angle_rad,
            m.mean_speed_rad_s,
            m.mean_accel_rad_s2,
            self.factor * m.oscillation_rad,
            self.factor * m.oscillation_rate_rad_s,
        )

    def scaled(self, factor: float) -> Manoeuvre:
        return self.base.scaled(self.factor * factor)


def fade_in(time_s: np.ndarray, fade_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Smooth (C∞) ramp from 0 to 1 over ``fade_s`` and its time derivative.

    The oscillation is faded in so that the start does not ring the lightly
    damped 1-2 Hz modes for the rest of the run-up; the ramp is infinitely
    smooth so that it costs the integrator no order of accuracy.

    Parameters
    ----------
    time_s : array_like, (T,)
        Sample times, s.
    fade_s : float
        Length of the ramp, s; ≤ 0 gives no fade (ramp 1).

    Returns
    -------
    w : ndarray, (T,)
        The ramp, dimensionless, in [0, 1].
    dw : ndarray, (T,)
        Its time derivative, 1/s.
    """
    t = np.asarray(time_s, dtype=float)
    if fade_s <= 0:
        return np.ones_like(t), np.zeros_like(t)
    s = np.clip(t / fade_s, 0.0, 1.0)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        g0 = np.where(s > 0, np.exp(-1.0 / s), 0.0)
        g1 = np.where(s < 1, np.exp(-1.0 / (1.0 - s)), 0.0)
        dg0 = np.where(s > 0, g0 / s**2, 0.0)
        dg1 = np.where(s < 1, g1 / (1.0 - s) ** 2, 0.0)
    total = g0 + g1
    w = g0 / total
    dw = (dg0 * g1 + g0 * dg1) / total**2 / fade_s
    return w, dw
