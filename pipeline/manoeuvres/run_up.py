"""Synthetic engine run-up: a speed ramp with engine-order oscillations."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.manoeuvres.base import FlywheelMotion, Manoeuvre, fade_in

RPM = 2.0 * np.pi / 60.0


@dataclass(frozen=True)
class EngineOrder:
    """An engine order and its flywheel acceleration amplitude at full throttle.

    order: multiple of the crankshaft speed (1.5 is a 3-cylinder 4-stroke's
    firing order); accel_rad_s2: amplitude of the flywheel's angular
    acceleration at that order with the throttle fully open.
    """

    order: float
    accel_rad_s2: float
    phase_rad: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.order) and self.order > 0):
            raise ValueError(f"engine order must be positive, got {self.order!r}")
        if not (np.isfinite(self.accel_rad_s2) and self.accel_rad_s2 >= 0):
            raise ValueError(f"order accel_rad_s2 must be non-negative, got {self.accel_rad_s2!r}")


@dataclass(frozen=True)
class RunUp(Manoeuvre):
    """Linear engine-speed ramp from ``start_rpm`` to ``end_rpm`` in ``duration_s``.

    The flywheel oscillates at each engine order o with angle amplitude
    throttle·a_o/(o·φ̇)², i.e. a flywheel acceleration amplitude throttle·a_o
    (combustion torque roughly independent of speed, proportional to load).
    The oscillation fades in over ``fade_in_s``.
    """

    name: str
    start_rpm: float
    end_rpm: float
    duration_s: float
    throttle: float
    orders: tuple[EngineOrder, ...]
    fade_in_s: float = 0.2

    def __post_init__(self):
        object.__setattr__(self, "orders", tuple(self.orders))
        for key in ("start_rpm", "end_rpm", "duration_s"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"manoeuvre {key} must be positive, got {value!r}")
        if not 0.0 <= self.throttle <= 1.0:
            raise ValueError(f"manoeuvre throttle must lie in [0, 1], got {self.throttle!r}")
        if self.fade_in_s < 0 or self.fade_in_s >= self.duration_s:
            raise ValueError(f"manoeuvre fade_in_s must lie in [0, duration_s), got {self.fade_in_s!r}")

    @property
    def accel_rad_s2(self) -> float:
        return (self.end_rpm - self.start_rpm) * RPM / self.duration_s

    def flywheel(self, time_s: np.ndarray) -> FlywheelMotion:
        """The run-up's flywheel motion: φ = ω0 t + ½ a t² plus the faded-in engine orders.

        Parameters
        ----------
        time_s : array_like, (T,)
            Sample times, s.

        Returns
        -------
        FlywheelMotion
            φ (rad), φ̇ (rad/s), φ̈ = a (rad/s², constant), θ1 − φ =
            Σ_o ramp·throttle·a_o/(o φ̇)²·sin(o φ + ψ_o) (rad) and its rate
            (rad/s), each (T,).
        """
        t = np.asarray(time_s, dtype=float)
        w0, a = self.start_rpm * RPM, self.accel_rad_s2
        phi = w0 * t + 0.5 * a * t**2
        phi_dot = w0 + a * t
        phi_ddot = np.full_like(t, a)
        ramp, ramp_dot = fade_in(t, self.fade_in_s)
        osc = np.zeros_like(t)
        osc_dot = np.zeros_like(t)
        for eo in self.orders:
            amp = self.throttle * eo.accel_rad_s2 / (eo.order * phi_dot) ** 2
            amp_dot = -2.0 * amp * phi_ddot / phi_dot
            psi = eo.order * phi + eo.phase_rad
            s, c = np.sin(psi), np.cos(psi)
            osc += ramp * amp * s
            osc_dot += (ramp_dot * amp + ramp * amp_dot) * s + ramp * amp * eo.order * phi_dot * c
        return FlywheelMotion(t, phi, phi_dot, phi_ddot, osc, osc_dot)
