"""A synthetic crank-encoder record of a run-up: what a test bench would log, made from an engine model that is not
the simulator's run-up, so that the measured-record path (``kind = "measured"``) can be tried and tested end to end.

The record is SYNTHETIC and says so in its first line.  The model (SI units):

- **speed**: a trace through knots (s, rpm), blended between them by a smoothstep, e.g. an idle start, a run-up,
  a steady stretch, a dip and a second run-up (``SpeedTrace``);
- **gas torque** of a three-cylinder four-stroke: harmonics at 1.5, 3 and 4.5 engine orders (one firing every
  240° of crank), each of amplitude T_h = J_e·(a_h + b_h·throttle) (N·m; a_h at a closed throttle: compression and
  friction), with cycle-to-cycle variation: one factor 1 + cov·ε (ε standard normal) per combustion cycle (720° of
  crank), interpolated smoothly along the crank angle;
- **flywheel**: a rigid inertia J_e driven by that torque, so harmonic h oscillates by −(T_h/J_e)/(h·ω)²·cos(h·φ + ψ_h)
  (quasi-steady: ω changes little over a period; a flywheel acceleration amplitude of T_h/J_e);
- **encoder**: ``teeth`` teeth per revolution; the record is the time at which each tooth passes (its angle exactly
  k·2π/teeth: the angle quantisation of an encoder), with Gaussian timing jitter ``jitter_s``.

It is written as a CSV of ``time_s, flywheel_angle_rad``, which ``MeasuredRecord.from_csv`` reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from pipeline.manoeuvres.run_up import RPM

#: Orders of a three-cylinder four-stroke's gas torque and their flywheel acceleration amplitudes, rad/s²:
#: (order, closed throttle a_h, per unit throttle b_h, phase ψ_h rad).
THREE_CYLINDER_ORDERS = ((1.5, 600.0, 5400.0, 0.0), (3.0, 150.0, 1900.0, 0.7), (4.5, 60.0, 800.0, 1.9))
CYCLE_RAD = 4.0 * np.pi  # a four-stroke combustion cycle: two revolutions
OVERSAMPLE = 40  # model samples per tooth, for inverting the angle to tooth times


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class SpeedTrace:
    """Engine speed and throttle through knots: (time s, speed rpm, throttle 0..1), smoothstep-blended."""

    knots: tuple[tuple[float, float, float], ...]

    def __post_init__(self):
        t = np.array([k[0] for k in self.knots])
        if len(self.knots) < 2 or t[0] != 0.0 or not np.all(np.diff(t) > 0):
            raise ValueError("speed knots need at least 2 times, the first 0 s, strictly increasing")
        if any(k[1] <= 0 or not 0.0 <= k[2] <= 1.0 for k in self.knots):
            raise ValueError("speed knots need a positive speed and a throttle in [0, 1]")

    @property
    def duration_s(self) -> float:
        return float(self.knots[-1][0])

    def _blend(self, time_s: np.ndarray, column: int) -> np.ndarray:
        t = np.array([k[0] for k in self.knots])
        v = np.array([k[column] for k in self.knots])
        i = np.clip(np.searchsorted(t, time_s, side="right") - 1, 0, len(t) - 2)
        return v[i] + (v[i + 1] - v[i]) * _smoothstep((time_s - t[i]) / (t[i + 1] - t[i]))

    def speed_rad_s(self, time_s: np.ndarray) -> np.ndarray:
        return self._blend(np.asarray(time_s, dtype=float), 1) * RPM

    def throttle(self, time_s: np.ndarray) -> np.ndarray:
        return self._blend(np.asarray(time_s, dtype=float), 2)


#: An idle start, a run-up, a steady stretch, a dip and a second run-up, 25 % throttle while accelerating.
EXAMPLE_TRACE = SpeedTrace(
    (
        (0.0, 1000.0, 0.05),
        (0.5, 1000.0, 0.05),
        (3.5, 3000.0, 0.25),
        (4.3, 3000.0, 0.15),
        (4.6, 2800.0, 0.05),
        (5.0, 2900.0, 0.25),
        (8.5, 5500.0, 0.25),
    )
)


@dataclass(frozen=True)
class EncoderRecord:
    """The engine model and encoder of the module docstring; ``make`` draws one record."""

    trace: SpeedTrace = EXAMPLE_TRACE
    orders: tuple[tuple[float, float, float, float], ...] = THREE_CYLINDER_ORDERS
    cycle_cov: float = 0.05  # cycle-to-cycle coefficient of variation of the gas torque
    teeth: int = 60
    jitter_s: float = 0.5e-6
    seed: int = 0

    def __post_init__(self):
        if self.teeth < 4 or self.jitter_s < 0 or self.cycle_cov < 0:
            raise ValueError("an encoder needs at least 4 teeth, jitter_s >= 0 and cycle_cov >= 0")

    def model(self, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean angle φ, flywheel angle θ1), rad, at ``time_s`` (a fine, rising grid from 0)."""
        t = np.asarray(time_s, dtype=float)
        speed = self.trace.speed_rad_s(t)
        phi = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
        rng = np.random.default_rng(self.seed)
        cycles = np.arange(int(phi[-1] // CYCLE_RAD) + 3) * CYCLE_RAD
        variation = CubicSpline(cycles, 1.0 + self.cycle_cov * rng.standard_normal(cycles.size))(phi)
        throttle = self.trace.throttle(t)
        theta = phi.copy()
        for order, closed, per_throttle, phase in self.orders:
            accel = (closed + per_throttle * throttle) * variation  # flywheel acceleration amplitude, rad/s²
            theta -= accel / (order * speed) ** 2 * np.cos(order * phi + phase)
        return phi, theta

    def make(self) -> tuple[np.ndarray, np.ndarray]:
        """(tooth passage times s, tooth angles rad): the first tooth at 0 s and 0 rad."""
        revolutions = self.trace.duration_s * self.trace.speed_rad_s(np.array([self.trace.duration_s]))[0]
        n = int(np.ceil(revolutions / (2 * np.pi) * self.teeth * OVERSAMPLE)) + 1
        t = np.linspace(0.0, self.trace.duration_s, n)
        _phi, theta = self.model(t)
        if not np.all(np.diff(theta) > 0):
            raise ValueError("the flywheel turns backwards: lower the oscillation or raise the speed")
        step = 2.0 * np.pi / self.teeth
        angle = np.arange(int(theta[-1] // step) + 1) * step
        times = np.interp(angle, theta, t)
        times += np.random.default_rng(self.seed + 1).normal(0.0, self.jitter_s, times.size)
        times[0] = 0.0
        if not np.all(np.diff(times) > 0):
            raise ValueError("the jitter reorders teeth: lower jitter_s")
        return times, angle

    def write(self, path: str | Path) -> Path:
        """The record as a CSV (``time_s, flywheel_angle_rad``), labelled synthetic in its first line."""
        times, angle = self.make()
        path = Path(path)
        with path.open("w", encoding="utf-8") as out:
            out.write(f"# SYNTHETIC crank-encoder record (pipeline.manoeuvres.synthetic), not a measurement: {self}\n")
            out.write("time_s,flywheel_angle_rad\n")
            np.savetxt(out, np.column_stack([times, angle]), fmt=["%.9f", "%.6f"], delimiter=",")
        return path


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline.manoeuvres.synthetic OUT.csv``: write the example record (or another draw)."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m pipeline.manoeuvres.synthetic", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("out", metavar="OUT.csv")
    parser.add_argument("--teeth", type=int, default=EncoderRecord.teeth, help="encoder teeth per revolution")
    parser.add_argument("--jitter-s", type=float, default=EncoderRecord.jitter_s, help="timing jitter, s (std)")
    parser.add_argument("--cycle-cov", type=float, default=EncoderRecord.cycle_cov, help="cycle-to-cycle variation")
    parser.add_argument("--seed", type=int, default=EncoderRecord.seed)
    args = parser.parse_args(argv)
    record = EncoderRecord(cycle_cov=args.cycle_cov, teeth=args.teeth, jitter_s=args.jitter_s, seed=args.seed)
    times, _angle = record.make()
    record.write(args.out)
    print(f"wrote {args.out}: {times.size} tooth passages over {times[-1]:.3g} s (SYNTHETIC)")
    return 0


__all__ = ["EXAMPLE_TRACE", "THREE_CYLINDER_ORDERS", "EncoderRecord", "SpeedTrace", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
