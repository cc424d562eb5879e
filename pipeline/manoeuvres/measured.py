"""Measured record: the flywheel rotation θ1(t) of a test drive, read from a CSV file.

The paper drives the model with the measured flywheel motion; its sensors
sampled the flywheel speed at a variable rate, so the record may be sampled
non-uniformly.  The record is split into a mean rotation φ (what a low-pass
filter at ``mean_cutoff_hz`` keeps: engine speed, its slow changes) and the
oscillation θ1 − φ (the engine orders), as the model's inputs require.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from scipy.interpolate import BSpline, make_interp_spline
from scipy.signal import butter, sosfiltfilt

from nes_text import one_line
from pipeline.manoeuvres.base import FlywheelMotion, Manoeuvre, fade_in
from pipeline.manoeuvres.run_up import RPM

#: Columns a record may give the flywheel motion in, and their factor to SI (rad/s or rad).
FLYWHEEL_COLUMNS = {"flywheel_speed_rad_s": 1.0, "flywheel_speed_rpm": RPM, "flywheel_angle_rad": 1.0}
MIN_SAMPLES = 8  # a quintic interpolating spline needs 6; a record needs a few more to be one
MAX_GRID = 5_000_000  # samples of the uniform grid the mean is filtered on (a few arrays of 40 MB)
MIN_GRID = 64  # fewest points of the uniform grid φ is filtered on
SPLINE_DEGREE = 5  # interpolants of θ1 and φ: smooth enough that the 4th-order integrator keeps its order
FILTER_ORDER = 4  # Butterworth order of the mean filter (run forwards and backwards: 8th-order roll-off)
DETREND_DEGREE = 3  # of the polynomial fit taken out of θ1 before filtering
EDGE_DEGREE = 3  # of the local fit of the mean at each record end
EDGE_WINDOW_PERIODS = 1.5  # span of that fit, in periods of the cutoff frequency
PAD_PERIODS = 3.0  # length of the continuation past each end, likewise
TIME_TOLERANCE_S = 1e-6  # how far outside [0, duration_s] the record may still be evaluated
ENGINE_RPM = (200.0, 25000.0)  # a record whose peak mean speed lies outside is in other units than it says
BACKWARDS_SHARE = 0.05  # a mean speed below −5 % of the peak: turning backwards (a stop's ringing is less)
MIN_SAMPLES_PER_PERIOD = 4  # of the scored order, at every step of the record (the spline must resolve it)
#: Unit slips that move the engine orders up by a factor (they appear at order × factor of the speed read).
UNIT_SLIPS = (
    (2 * np.pi, "an angle in revolutions given as flywheel_angle_rad, or a speed in rev/s as flywheel_speed_rad_s"),
    (60 / (2 * np.pi), "a speed in rad/s given as flywheel_speed_rpm"),
)
SLIP_WINDOW = 0.03  # relative half-width around an order where its line is looked for
SLIP_RATIO = 10.0  # a slip: the order × factor line this many times stronger than the order's own


@dataclass(frozen=True, eq=False)
class MeasuredRecord(Manoeuvre):
    """Flywheel rotation θ1 (rad) sampled at the times ``time_s`` (s), possibly non-uniformly.

    The times are shifted so that the record starts at 0; ``duration_s`` is
    the span of the record.  How the record is split (done once, cached):

    1. θ1 is interpolated over the raw samples by a quintic spline, which gives
       θ1 and θ̇1 at any time.
    2. The spline is resampled on a uniform grid (at the median sample
       spacing) and a cubic polynomial fit taken out.  The rest is continued
       past each end by a curvature-corrected odd reflection about a zero of
       the oscillation near that end (see ``_reflection``), low-passed with
       a zero-phase Butterworth filter (``sosfiltfilt``) at
       ``mean_cutoff_hz``, and the polynomial put back: φ on the grid.  The
       filter's own padding, an odd reflection about the end sample, would
       add the oscillation's end value as an offset and so put an error of
       the oscillation's size into φ near the ends; this continuation costs
       a small fraction of that.
    3. φ is interpolated over the grid by a quintic spline, which gives φ, φ̇
       and φ̈ at any time; the oscillation is θ1 − φ and its rate θ̇1 − φ̇.
    4. The oscillation is faded in over ``fade_in_s`` (as in RunUp) so that a
       measured start does not ring the lightly damped 1-2 Hz modes.

    The cutoff must lie well above the mean's own content (the 1-2 Hz
    shuffle of the speed) and well below the lowest engine order: orders
    near or below it (e.g. half orders at idle) end up partly in φ.  Within
    about a cutoff period of the record's ends φ is less accurate than in
    the middle.
    """

    name: str
    time_s: np.ndarray = field(repr=False)
    angle_rad: np.ndarray = field(repr=False)
    mean_cutoff_hz: float = 5.0
    fade_in_s: float = 0.2
    duration_s: float = field(init=False)
    if TYPE_CHECKING:  # the splines, set by __post_init__: attributes, not fields (the study's fingerprint lists those)
        _angle: BSpline = field(init=False)
        _speed: BSpline = field(init=False)
        _mean: BSpline = field(init=False)

    def __post_init__(self):
        t = np.array(self.time_s, dtype=float)
        theta = np.array(self.angle_rad, dtype=float)
        if t.ndim != 1 or theta.shape != t.shape:
            raise ValueError(
                f"record time_s and angle_rad must be 1-D arrays of one length, got shapes {t.shape} and {theta.shape}"
            )
        if t.size < MIN_SAMPLES:
            raise ValueError(f"record needs at least {MIN_SAMPLES} samples, got {t.size}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(theta))):
            raise ValueError("record time_s and angle_rad must be finite")
        t = t - t[0]  # before the check: a huge first time can make the shifted steps round to zero
        if not np.all(np.diff(t) > 0):
            raise ValueError(
                "record time_s must be strictly increasing (its steps, measured from its first time, "
                "must not round to zero)"
            )
        for a in (t, theta):
            a.flags.writeable = False
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "angle_rad", theta)
        object.__setattr__(self, "duration_s", float(t[-1]))
        median_step = float(np.median(np.diff(t)))
        if self.duration_s / median_step > MAX_GRID:
            raise ValueError(
                f"record sampling: its median step {median_step:g} s over its {self.duration_s:g} s "
                f"would need {self.duration_s / median_step:.3g} samples on a uniform grid (at most "
                f"{MAX_GRID:g}); resample the record or cut its gaps"
            )
        nyquist_hz = 0.5 / median_step
        if not (np.isfinite(self.mean_cutoff_hz) and 0 < self.mean_cutoff_hz < nyquist_hz):
            raise ValueError(
                f"record mean_cutoff_hz must lie in (0, {nyquist_hz:g}) Hz "
                f"(half the median sampling rate), got {self.mean_cutoff_hz!r}"
            )
        if not (np.isfinite(self.fade_in_s) and 0 <= self.fade_in_s < self.duration_s):
            raise ValueError(
                f"record fade_in_s must lie in [0, duration_s = {self.duration_s:g}), got {self.fade_in_s!r}"
            )
        angle = make_interp_spline(t, theta, k=SPLINE_DEGREE)
        object.__setattr__(self, "_angle", angle)
        object.__setattr__(self, "_speed", angle.derivative())
        object.__setattr__(self, "_mean", self._mean_spline(angle))
        self._check_speed()

    def _check_speed(self) -> None:
        """A peak engine speed outside ENGINE_RPM: a unit the column's name does not say (rad/s given as rpm,
        degrees or revolutions given as rad, ...), refused in one line."""
        grid = np.linspace(0.0, self.duration_s, MIN_GRID * 16)
        rpm = self._mean(grid, 1) / RPM
        peak = float(np.max(np.abs(rpm)))
        lo, hi = ENGINE_RPM
        if not lo <= peak <= hi:
            hint = (
                "a speed in rpm given as rad/s, or an angle in degrees"
                if peak > hi
                else "a speed in rad/s given as rpm, or an angle in revolutions"
            )
            raise ValueError(
                f"record {self.name!r}: its mean engine speed peaks at {peak:.4g} rpm, outside the "
                f"{lo:g}-{hi:g} rpm of an engine: check the column's unit ({hint}?)"
            )
        if np.min(rpm) < -BACKWARDS_SHARE * peak:
            at = float(grid[np.argmin(rpm)])
            raise ValueError(
                f"record {self.name!r}: the engine turns backwards (mean speed {np.min(rpm):.4g} rpm at {at:.3g} s)"
            )

    def _revolutions(self) -> float:
        """Crankshaft revolutions of the mean rotation φ over the record."""
        return (float(self._mean(self.duration_s)) - float(self._mean(0.0))) / (2 * np.pi)

    def order_level(self, orders: Sequence[float], share: float = SLIP_WINDOW) -> np.ndarray:
        """The record's strongest oscillation amplitude (rad) within ``share`` of each engine order (multiple of
        the mean speed): the spectrum of θ1 − φ over the mean crank angle (Hann window), which turns every
        engine order into a line whatever the speed does."""
        revolutions = max(self._revolutions(), 1.0)
        per_rev = int(2 ** np.ceil(np.log2(max(64.0, 4.0 * max(orders) * (1 + share)))))  # samples per rev
        t = np.linspace(0.0, self.duration_s, max(MIN_GRID, int(2 * revolutions * per_rev)))
        phi = self._mean(t)
        angle = phi[0] + np.arange(int(revolutions * per_rev)) * (2 * np.pi / per_rev)
        osc = np.interp(angle, phi, self._angle(t) - phi)
        spectrum = np.abs(np.fft.rfft((osc - osc.mean()) * np.hanning(angle.size)))
        found = np.fft.rfftfreq(angle.size, 1.0 / per_rev)  # cycles per revolution: engine orders
        return np.array([spectrum[np.abs(found / o - 1.0) <= share].max(initial=0.0) for o in orders])

    def check_order(self, order: float) -> None:
        """The record must sample engine order ``order`` at least MIN_SAMPLES_PER_PERIOD times per period at
        every step (a coarse record, or a gap in it, is refused in one line naming where), and must not hold
        the order's content at ``order`` times a unit factor instead (``UNIT_SLIPS``: the column is in other
        units than its name says)."""
        t = self.time_s
        step = np.diff(t)
        frequency = order * np.abs(self._mean(0.5 * (t[1:] + t[:-1]), 1)) / (2.0 * np.pi)
        samples = 1.0 / (frequency * step)
        worst = int(np.argmin(samples))
        if samples[worst] < MIN_SAMPLES_PER_PERIOD:
            raise ValueError(
                f"record {self.name!r}: a step of {step[worst]:.3g} s at {t[worst]:.4g} s holds "
                f"{samples[worst]:.2g} samples per period of order {order:g} ({frequency[worst]:.4g} Hz), "
                f"fewer than {MIN_SAMPLES_PER_PERIOD}: a gap, or a record too coarse for the order scored"
            )
        if self._revolutions() * SLIP_WINDOW * order < 2:  # too short to tell the order's line from its neighbours
            return
        level = self.order_level([order, *(order * factor for factor, _hint in UNIT_SLIPS)])
        for (factor, hint), slipped in zip(UNIT_SLIPS, level[1:]):
            if slipped > SLIP_RATIO * level[0]:
                raise ValueError(
                    f"record {self.name!r}: order {order:g} is {slipped / max(level[0], 1e-300):.3g} times weaker "
                    f"than order {order * factor:.4g} ({order:g} × {factor:.4g}): {hint}?"
                )

    def _mean_spline(self, angle: BSpline) -> BSpline:
        """Interpolating spline of the mean rotation φ (steps 2-3 of the class docstring)."""
        n = max(MIN_GRID, int(np.ceil(self.duration_s / float(np.median(np.diff(self.time_s))))) + 1)
        grid = np.linspace(0.0, self.duration_s, n)
        h = grid[1]
        trend = np.polynomial.Polynomial.fit(grid, angle(grid), DETREND_DEGREE)

        def rest(t):
            return angle(t) - trend(t)

        pad = min(n - 1, int(np.ceil(PAD_PERIODS / (self.mean_cutoff_hz * h))))
        window = min(n // 2, max(2 * EDGE_DEGREE, int(np.ceil(EDGE_WINDOW_PERIODS / (self.mean_cutoff_hz * h)))))
        start, start_curvature = _reflection(grid[:window], rest(grid[:window]))
        end, end_curvature = _reflection(grid[::-1][:window], rest(grid[::-1][:window]))
        times = np.concatenate([-h * np.arange(pad, 0, -1), grid, grid[-1] + h * np.arange(1, pad + 1)])
        values = rest(times)
        for centre, curvature, beyond in ((start, start_curvature, times < start), (end, end_curvature, times > end)):
            mirrored = np.clip(2.0 * centre - times[beyond], 0.0, self.duration_s)
            values[beyond] = 2.0 * rest(centre) - rest(mirrored) + curvature * (times[beyond] - centre) ** 2
        sos = butter(FILTER_ORDER, self.mean_cutoff_hz, fs=1.0 / h, output="sos")
        mean = sosfiltfilt(sos, values, padtype=None)[pad : pad + n]
        return make_interp_spline(grid, trend(grid) + mean, k=SPLINE_DEGREE)

    def flywheel(self, time_s: np.ndarray) -> FlywheelMotion:
        """The record's flywheel motion, split into φ and the faded-in oscillation (class docstring).

        Parameters
        ----------
        time_s : array_like, (T,)
            Sample times, s, inside [0, duration_s] (to within 1e-6 s); any spacing.

        Returns
        -------
        FlywheelMotion
            φ (rad), φ̇ (rad/s), φ̈ (rad/s²), θ1 − φ (rad) and θ̇1 − φ̇ (rad/s), each (T,).

        Raises
        ------
        ValueError
            If a time lies outside the record.
        """
        t = np.asarray(time_s, dtype=float)
        if t.size and (t.min() < -TIME_TOLERANCE_S or t.max() > self.duration_s + TIME_TOLERANCE_S):
            raise ValueError(
                f"record {self.name!r} spans [0, {self.duration_s:g}] s, asked for [{t.min():g}, {t.max():g}] s"
            )
        phi = self._mean(t)
        phi_dot = self._mean(t, 1)
        phi_ddot = self._mean(t, 2)
        osc = self._angle(t) - phi
        osc_dot = self._speed(t) - phi_dot
        ramp, ramp_dot = fade_in(t, self.fade_in_s)
        return FlywheelMotion(t, phi, phi_dot, phi_ddot, ramp * osc, ramp_dot * osc + ramp * osc_dot)

    @classmethod
    def from_csv(
        cls,
        path: str | Path,
        name: str | None = None,
        mean_cutoff_hz: float = 5.0,
        fade_in_s: float = 0.2,
        time_column: str = "time_s",
    ) -> MeasuredRecord:
        """Read a record: ``time_column`` (s) and one of FLYWHEEL_COLUMNS.

        A speed (rad/s or rpm) is integrated to the angle exactly through its
        quintic interpolating spline over the (non-uniform) sample times,
        which is more accurate than the trapezoid rule at the engine-order
        frequencies.  Other columns are ignored, and so are blank lines and lines starting with ``#`` before the
        column names (a header saying what the record is).  Every problem is a
        one-line ValueError naming the file and the column.
        """
        path = Path(path)
        frame = _read_csv(path)
        column = _flywheel_column(frame, path, time_column)
        t, values = (_column(frame, c, path) for c in (time_column, column))
        if t.size < MIN_SAMPLES:
            raise ValueError(f"{path}: column {time_column!r} has {t.size} samples, need at least {MIN_SAMPLES}")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise ValueError(
                f"{path}: column {time_column!r} is not strictly increasing at line "
                f"{bad[0] + 1 + frame.attrs['first_line']} ({t[bad[0]]:.10g} then {t[bad[0] + 1]:.10g})"
            )
        values = values * FLYWHEEL_COLUMNS[column]
        try:
            if column == "flywheel_angle_rad":
                angle = values
            else:  # scipy refuses some absurd time bases (a singular collocation matrix): named with the file
                speed = make_interp_spline(t, values, k=SPLINE_DEGREE)
                with np.errstate(over="ignore", invalid="ignore"):  # a non-finite angle is refused below
                    angle = speed.antiderivative()(t)
            return cls(name if name is not None else path.stem, t, angle, mean_cutoff_hz, fade_in_s)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None


def _read_csv(path: Path) -> pd.DataFrame:
    """The CSV file, its column names stripped; every problem a one-line ValueError naming the file."""
    try:
        with path.open("rb") as raw:  # lines above the column names: "#" comments (a BOM first) or blank
            header = sum(
                1
                for _ in itertools.takewhile(lambda line: line.lstrip(b"\xef\xbb\xbf").strip()[:1] in (b"#", b""), raw)
            )
        frame = pd.read_csv(path, skipinitialspace=True, skiprows=header)
    except FileNotFoundError:
        raise ValueError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, expected a CSV file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: malformed CSV: {one_line(exc)}") from None
    except OSError as exc:  # permission, a name too long, ...
        raise ValueError(f"{path}: cannot read: {exc.strerror or one_line(exc)}") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    frame.attrs["first_line"] = header + 2  # the file's line of the first row (after the header lines and names)
    return frame


def _flywheel_column(frame: pd.DataFrame, path: Path, time_column: str) -> str:
    """The record's one flywheel column (FLYWHEEL_COLUMNS), the time column checked present, none twice."""
    found = ", ".join(frame.columns) or "none"
    twice = [c for c in (time_column, *FLYWHEEL_COLUMNS) if list(frame.columns).count(c) > 1]
    if twice:
        raise ValueError(f"{path}: column {twice[0]!r} is given more than once (found: {found})")
    if time_column not in frame.columns:
        raise ValueError(f"{path}: missing column {time_column!r} (found: {found})")
    given = [c for c in FLYWHEEL_COLUMNS if c in frame.columns]
    if len(given) != 1:
        problem = "no flywheel column" if not given else f"ambiguous flywheel columns {given}"
        raise ValueError(f"{path}: {problem}: give exactly one of {', '.join(FLYWHEEL_COLUMNS)} (found: {found})")
    return given[0]


def _column(frame: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    """A column as finite floats, or a ValueError naming the first bad line (header = line 1)."""
    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raw = frame[column].iloc[bad[0]]
        shown = repr(raw) if isinstance(raw, str) else f"{float(raw):g}"
        raise ValueError(
            f"{path}: column {column!r} has a non-finite or non-numeric value {shown} at line "
            f"{bad[0] + frame.attrs['first_line']}"
        )
    return values


def _reflection(time_s: np.ndarray, rest: np.ndarray) -> tuple[float, float]:
    """Near a record end: the time t* to reflect the record about, and the curvature there.

    ``time_s`` run inwards from the end; ``rest`` is r = θ1 − trend there.
    Past t*, r is continued by 2·r(t*) − r(2t* − t) + q̈(t*)·(t − t*)², q
    the slow part of r: this keeps q's value, slope, curvature and third
    derivative, and, t* being a zero of the oscillation r − q, continues the
    oscillation without an offset or a kink.  q is a cubic least-squares fit
    over the window with weights sin⁴ vanishing smoothly at both window ends,
    so that the oscillation leaks almost nothing into it.  t* falls back to
    the end itself if the oscillation has no zero in the window's first half.
    """
    s = time_s - time_s[0]
    root_weight = np.sin(np.pi * np.arange(s.size) / s.size) ** 2
    mean = np.polynomial.Polynomial(np.polynomial.polynomial.polyfit(s, rest, EDGE_DEGREE, w=root_weight))
    osc = (rest - mean(s))[: s.size // 2]
    with np.errstate(over="ignore"):  # a record of absurd values overflows here and is refused afterwards
        crossing = np.flatnonzero(osc[:-1] * osc[1:] <= 0)
    i = crossing[0] if crossing.size else 0
    share = osc[i] / (osc[i] - osc[i + 1]) if crossing.size and osc[i] != osc[i + 1] else 0.0
    centre = s[i] + share * (s[i + 1] - s[i])
    return float(time_s[0] + centre), float(mean.deriv(2)(centre))
