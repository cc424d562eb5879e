"""Amplitude of one engine order along a run-up, against the order's frequency (paper Eq. 18).

Two estimators share one seam, ``OrderAmplitude.curves(accel, motion)``:
``accel`` is a (D, T) batch of signals (D designs, T uniform samples), e.g.
the gearbox-input acceleration θ̈3 of a SimulationResult, and ``motion`` the
FlywheelMotion of the run (time_s, mean angle φ, mean speed φ̇, mean
acceleration φ̈) that gives the order's phase o·φ(t) and frequency
f(t) = o·φ̇(t)/(2π) — exact for a synthetic run-up, the low-passed flywheel
speed for a measured one.  They return ``(frequency_hz (F,), amplitude (D, F))``
on a grid of order frequency shared by every signal of the manoeuvre, so
that locked and active curves can be subtracted directly (AEAR, Fig. 5).

- ``Eq18Welch``: the paper's measure, A_i = sqrt(P_i · f_i) (Eq. 18), P_i the
  Welch PSD (``scipy.signal.welch``: Hann sub-segments, 50 % overlap,
  constant detrend, one-sided density) of a short window of the run-up,
  evaluated at the window's order frequency f_i.
- ``OrderTracking``: the true order amplitude (rad/s² for an acceleration),
  by a phase-locked DFT along the order's phase o·φ(t).

Both are linear maps from the signal to complex coefficients, built once per
manoeuvre as a sparse matrix (cached) and applied to a whole batch in one
sparse product, so scoring costs a small fraction of the simulation.

A measured record's engine speed seldom rises strictly (an idle start, a steady stretch, a dip, a gear
shift).  Scoring takes each order frequency where the record first reaches it (``first_passage``: the grid points,
or for tracking the samples, where the order frequency exceeds all its earlier values), so the curves' grid rises
strictly and a frequency is never scored twice: stretches at steady or falling speed, and the climb back to a speed
already reached, are not scored.  On a run-up (the paper's manoeuvres) every point is a first passage.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sparse
from scipy.signal import get_window

from pipeline.manoeuvres.base import FlywheelMotion

MIN_SEGMENT_SAMPLES = 8  # fewest samples of a Welch sub-segment or a tracking window
CACHE_SIZE = 4  # operators kept per estimator (one per manoeuvre's motion)


def first_passage(order_frequency_hz: np.ndarray) -> np.ndarray:
    """Mask of the samples where the order frequency (T,), Hz, exceeds every earlier sample's: where the record
    first reaches each frequency it rises through (all True for a strictly rising one)."""
    f = np.asarray(order_frequency_hz, dtype=float)
    earlier = np.maximum.accumulate(np.concatenate([[-np.inf], f[:-1]]))
    return f > earlier


def first_reached(time_s: np.ndarray, order_frequency_hz: np.ndarray, frequency_hz) -> np.ndarray:
    """The time (s) at which the order frequency (T,) first reaches each of ``frequency_hz`` (within the range
    it rises through): linear between samples, on the climb back past an earlier high where there is one
    (``np.interp`` along the record where it rises strictly)."""
    t, f = np.asarray(time_s, dtype=float), np.asarray(order_frequency_hz, dtype=float)
    new = np.flatnonzero(first_passage(f))
    after_gap = new[1:][np.diff(new) > 1]  # a new high after a stretch below the last one
    if not after_gap.size:
        return np.interp(frequency_hz, f[new], t[new])
    high = np.maximum.accumulate(f)[after_gap - 1]  # the high to climb back past, crossed in (j - 1, j)
    share = (high - f[after_gap - 1]) / (f[after_gap] - f[after_gap - 1])
    crossing = t[after_gap - 1] + share * (t[after_gap] - t[after_gap - 1])
    # the high itself stays where it was first reached: its crossing on the climb back just above it
    x, y = np.r_[f[new], np.nextafter(high, np.inf)], np.r_[t[new], crossing]
    order = np.argsort(x, kind="stable")
    return np.interp(frequency_hz, x[order], y[order])


def stretches(time_s: np.ndarray, mask: np.ndarray) -> str:
    """The stretches of ``time_s`` where ``mask`` holds, as "0–1.2 s, 3.4–8 s" (at most 3 named)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    spans = [f"{time_s[a]:.3g}–{time_s[b - 1]:.3g} s" for a, b in zip(edges[::2], edges[1::2])]
    return ", ".join(spans[:3]) + (f" and {len(spans) - 3} more" if len(spans) > 3 else "") if spans else "none"


@dataclass(frozen=True)
class _Operator:
    """A linear map a (T,) -> coefficients (F, K): rows of ``matrix`` minus ``offset``."""

    frequency_hz: np.ndarray  # (F,) order frequency of each grid point
    matrix: sparse.csr_matrix  # (F·K, T) complex
    offset: np.ndarray | None  # (F·K,) complex, subtracted from matrix @ a
    per_point: int  # K coefficients per grid point
    scale: float = 1.0  # estimator-specific constant (Welch: the PSD's density scaling)
    #: ``matrix``'s real parts over its imaginary parts, (2·F·K, T) real: the signals are real, so the complex
    #: product's terms with their zero imaginary part are left out (the sums are the same but for the sign of a
    #: zero, which no amplitude keeps)
    parts: sparse.csr_matrix = field(init=False, repr=False)

    def __post_init__(self):
        m = self.matrix
        parts = sparse.csr_matrix(
            (
                np.concatenate([m.data.real, m.data.imag]),
                np.concatenate([m.indices] * 2),
                np.concatenate([m.indptr[:-1], m.indptr + m.indptr[-1]]),
            ),
            shape=(2 * m.shape[0], m.shape[1]),
        )
        object.__setattr__(self, "parts", parts)

    def apply(self, accel: np.ndarray) -> np.ndarray:
        """The K coefficients of each grid point, less ``offset``.

        Parameters
        ----------
        accel : ndarray, (D, T)
            Signals on the operator's time grid, rad/s² for an acceleration.

        Returns
        -------
        ndarray, complex, (D, F, K)
            In the units of ``accel``.
        """
        rows = self.matrix.shape[0]
        both = self.parts @ np.ascontiguousarray(accel.T)  # (2·F·K, D): real parts, then imaginary parts
        coeffs = np.empty((rows, accel.shape[0]), dtype=complex)
        coeffs.real, coeffs.imag = both[:rows], both[rows:]
        coeffs = coeffs.T  # (D, F·K)
        if self.offset is not None:
            coeffs -= self.offset
        return coeffs.reshape(accel.shape[0], self.frequency_hz.size, self.per_point)


class OrderAmplitude(ABC):
    """Amplitude of engine order ``order`` against its frequency, for a batch of signals."""

    #: the [scoring] method name, and the units of the amplitude it returns
    method: str
    units: str

    def __init__(self, order: float = 1.5):
        if not (np.isfinite(order) and order > 0):
            raise ValueError(f"engine order must be positive, got {order!r}")
        self.order = float(order)
        self._cache: OrderedDict[int, tuple[FlywheelMotion, _Operator]] = OrderedDict()
        self._lock = threading.Lock()  # batches may be scored from several threads (Sweep)

    def curves(self, accel, motion: FlywheelMotion) -> tuple[np.ndarray, np.ndarray]:
        """Amplitude of the engine order against its frequency for a batch of signals (Eq. 18 or tracking).

        Parameters
        ----------
        accel : array_like, (D, T) or (T,)
            Signals sampled uniformly at ``motion.time_s``, e.g. the gearbox
            input acceleration θ̈3, rad/s².
        motion : FlywheelMotion
            The run's flywheel motion (T samples): the order's phase o·φ and
            frequency o·φ̇/(2π).

        Returns
        -------
        frequency_hz : ndarray, (F,)
            Order frequency of each grid point, Hz, shared by every signal
            of the manoeuvre.
        amplitude : ndarray, (D, F) or (F,)
            In ``units`` (rad/s² for an acceleration); 1-D for a 1-D
            ``accel``.  Rows that are not finite give NaN.
        """
        a = np.asarray(accel, dtype=float)
        single = a.ndim == 1
        a = np.atleast_2d(a)
        if a.ndim != 2 or a.shape[1] != motion.time_s.size:
            raise ValueError(
                f"signals must be (designs, {motion.time_s.size}) samples like the motion's "
                f"time_s, got shape {np.shape(accel)}"
            )
        op = self._operator(motion)
        amplitude = self._amplitude(op, op.apply(a))
        return op.frequency_hz.copy(), amplitude[0] if single else amplitude

    def _operator(self, motion: FlywheelMotion) -> _Operator:
        with self._lock:
            return self._cached_operator(motion)

    def _cached_operator(self, motion: FlywheelMotion) -> _Operator:
        key = id(motion)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is motion:
            self._cache.move_to_end(key)
            return hit[1]
        op = self._build(motion, _uniform_rate(motion.time_s))
        self._cache[key] = (motion, op)
        while len(self._cache) > CACHE_SIZE:
            self._cache.popitem(last=False)
        return op

    def order_frequency_hz(self, motion: FlywheelMotion) -> np.ndarray:
        """Order frequency f(t) = o·φ̇(t)/(2π) at the motion's samples.

        Parameters
        ----------
        motion : FlywheelMotion
            Its ``mean_speed_rad_s`` φ̇, (T,), rad/s.

        Returns
        -------
        ndarray, (T,)
            Order frequency, Hz.
        """
        return self.order * motion.mean_speed_rad_s / (2.0 * np.pi)

    @abstractmethod
    def _build(self, motion: FlywheelMotion, fs_hz: float) -> _Operator:
        """The linear map of this estimator for the motion, sampled at fs_hz."""

    @abstractmethod
    def _amplitude(self, op: _Operator, coeffs: np.ndarray) -> np.ndarray:
        """(D, F) amplitude from the (D, F, K) coefficients of ``op``."""


class Eq18Welch(OrderAmplitude):
    """The paper's Eq. 18: A_i = sqrt(P_i · f_i) from Welch PSDs of short windows of the run-up.

    Windows of ``window_s`` seconds step along the run-up by
    ``window_s·(1 − overlap)``; window i is centred at t_i, where the order
    frequency is f_i = o·φ̇(t_i)/(2π).  P_i is the Welch PSD of that window
    (what ``scipy.signal.welch(x, fs, window="hann", nperseg=S)`` gives, S
    the samples of ``segment_s``: Hann sub-segments overlapping by S//2, each
    detrended by its mean, |DFT|² averaged, one-sided density scaling
    2/(fs·Σw²)) evaluated at exactly f_i — the DFT is taken at f_i rather
    than read off the nearest bin, as Matlab's ``pwelch(x, w, nov, f, fs)``
    does for a vector of frequencies f.  Frequencies ≥ the Nyquist frequency
    are refused.

    What it measures: for a tone of amplitude a near f_i (a slow sweep),
    P_i = a²/(2·ENBW) with the window's equivalent noise bandwidth
    ENBW = fs·Σw²/(Σw)² (= 1.5/segment_s for Hann), so

        A_i = a·sqrt(f_i/(2·ENBW)) = a·sqrt(f_i·segment_s/3)   (Hann),

    proportional to the true amplitude a but scaled by a factor that grows
    with frequency and with the sub-segment length (2.04 at 100 Hz for
    segment_s = 0.125 s).  It has units rad/s² only because P (rad²/s⁴/Hz) is
    multiplied by f (Hz), not because it is the amplitude.  Welch averages
    power over the sub-segments, so A² follows the mean square of the
    amplitude over the window.  ``true_amplitude_factor`` gives the factor.
    """

    method = "eq18_welch"
    units = "rad/s² (Eq. 18: sqrt(P·f))"

    def __init__(self, order: float = 1.5, window_s: float = 0.25, overlap: float = 0.5, segment_s: float = 0.125):
        super().__init__(order)
        if not (np.isfinite(window_s) and window_s > 0 and np.isfinite(segment_s) and 0 < segment_s <= window_s):
            raise ValueError(f"need 0 < segment_s <= window_s, got segment_s = {segment_s!r}, window_s = {window_s!r}")
        if not 0 <= overlap < 1:
            raise ValueError(f"overlap must lie in [0, 1), got {overlap!r}")
        self.window_s, self.overlap, self.segment_s = float(window_s), float(overlap), float(segment_s)

    def samples(self, fs_hz: float) -> tuple[int, int, int]:
        """(window, window step, sub-segment) lengths in samples at fs_hz."""
        window = int(round(self.window_s * fs_hz))
        segment = int(round(self.segment_s * fs_hz))
        if segment < MIN_SEGMENT_SAMPLES:
            raise ValueError(
                f"segment_s = {self.segment_s:g} s is {segment} samples at {fs_hz:g} Hz; "
                f"need at least {MIN_SEGMENT_SAMPLES}"
            )
        return window, max(1, int(round(window * (1.0 - self.overlap)))), segment

    def hann(self, fs_hz: float) -> np.ndarray:
        """The Welch sub-segment window of Eq. 18, as scipy.signal.welch builds it (periodic Hann).

        Parameters
        ----------
        fs_hz : float
            Sampling rate, Hz.

        Returns
        -------
        ndarray, (S,), float
            Window weights (dimensionless), S = round(segment_s·fs_hz) samples.
        """
        return get_window("hann", self.samples(fs_hz)[2])

    def true_amplitude_factor(self, frequency_hz, fs_hz: float) -> np.ndarray:
        """A/a = sqrt(f/(2·ENBW)): Eq. 18's value for a tone of unit amplitude at f.

        Parameters
        ----------
        frequency_hz : array_like, any shape
            Tone frequency f, Hz.
        fs_hz : float
            Sampling rate, Hz.

        Returns
        -------
        ndarray, shape of ``frequency_hz``
            Ratio of Eq. 18's A to the true amplitude a (dimensionless).
        """
        w = self.hann(fs_hz)
        enbw_hz = fs_hz * np.sum(w**2) / np.sum(w) ** 2
        return np.sqrt(np.asarray(frequency_hz, dtype=float) / (2.0 * enbw_hz))

    def _build(self, motion: FlywheelMotion, fs_hz: float) -> _Operator:
        t = motion.time_s
        window, step, segment = self.samples(fs_hz)
        if window > t.size:
            raise ValueError(f"window_s = {self.window_s:g} s is longer than the {t[-1] - t[0]:g}-s record")
        noverlap = segment // 2
        sub_step = segment - noverlap
        per_window = (window - noverlap) // sub_step  # sub-segments per window, as welch counts them
        starts = np.arange(0, t.size - window + 1, step)
        centre_s = t[0] + (starts + (window - 1) / 2.0) / fs_hz
        freq = self.order * np.interp(centre_s, t, motion.mean_speed_rad_s) / (2.0 * np.pi)
        if not (np.all(freq > 0) and np.all(freq < fs_hz / 2)):
            raise ValueError(
                f"order {self.order:g} spans {freq.min():g}..{freq.max():g} Hz: "
                f"it must lie in (0, {fs_hz / 2:g}) Hz (the Nyquist frequency)"
            )
        w = self.hann(fs_hz)
        n = np.arange(segment)
        kernel = w * np.exp(-2j * np.pi * freq[:, None] * n / fs_hz)  # (W, S)
        kernel -= kernel.mean(axis=1, keepdims=True)  # the constant detrend, folded in
        begin = (starts[:, None] + sub_step * np.arange(per_window)).ravel()  # (W·K,)
        cols = (begin[:, None] + n).ravel()
        data = np.repeat(kernel, per_window, axis=0).ravel()
        indptr = np.arange(begin.size + 1) * segment  # each row: S consecutive samples
        matrix = sparse.csr_matrix((data, cols, indptr), shape=(begin.size, t.size))
        return _Operator(freq, matrix, None, per_window, scale=2.0 / (fs_hz * np.sum(w**2)))

    def psd(self, accel, motion: FlywheelMotion) -> tuple[np.ndarray, np.ndarray]:
        """P_i of Eq. 18: the Welch PSD of each window of the run-up at its order frequency f_i.

        Parameters
        ----------
        accel : array_like, (D, T) or (T,)
            Signals sampled uniformly at ``motion.time_s``, rad/s².
        motion : FlywheelMotion
            The run's flywheel motion (T samples).

        Returns
        -------
        f_i : ndarray, (F,)
            Order frequency at each window's centre, Hz.
        P_i : ndarray, (D, F)
            One-sided PSD, (rad/s²)²/Hz for an acceleration; always 2-D.
        """
        a = np.atleast_2d(np.asarray(accel, dtype=float))
        op = self._operator(motion)
        return op.frequency_hz.copy(), self._power(op, op.apply(a))

    @staticmethod
    def _power(op: _Operator, coeffs: np.ndarray) -> np.ndarray:
        return op.scale * np.mean(np.abs(coeffs) ** 2, axis=-1)  # Welch: mean |DFT|², density scaling

    def _amplitude(self, op: _Operator, coeffs: np.ndarray) -> np.ndarray:
        return np.sqrt(self._power(op, coeffs) * op.frequency_hz)  # Eq. 18: A_i = sqrt(P_i · f_i)


class OrderTracking(OrderAmplitude):
    """True amplitude of order o: a phase-locked DFT along the order's phase o·φ(t).

    At grid frequency f_g (every ``resolution_hz``, where the order passes
    f_g at t_g), the vibration part v = a − φ̈ (the mean acceleration φ̈ is
    removed) is demodulated and averaged over a Hann window in crank angle
    spanning ``revolutions`` revolutions centred at φ(t_g):

        c_g = Σ_k w_k·v_k·exp(−i·o·φ_k) / Σ_k w_k,  w_k = cos²(π(φ_k − φ(t_g))/Θ)·φ̇_k,

    Θ = 2π·revolutions, and amplitude = 2|c_g|.  The weight φ̇_k makes the sum
    an integral over crank angle, in which an order m is the harmonic
    exp(i(m − o)φ): a Hann window of Θ kills it exactly when
    (m − o)·revolutions is a whole number ≥ 2 (in magnitude) and leaves
    sidelobes below 3 % elsewhere.  With the default 8 revolutions every other
    half order (m − o a multiple of 0.5), the image at −o (2·o apart) and any
    slow content are rejected; a constant-amplitude chirp a·cos(o·φ + ψ) is
    returned as a to within the sampling error (~1e-6).  Grid points whose
    window would leave the record are dropped, which trims the band by half
    a window at each end.  A grid frequency is tracked where the record first
    reaches it (``first_passage``).
    """

    method = "order_tracking"
    units = "rad/s²"

    def __init__(self, order: float = 1.5, revolutions: float = 8.0, resolution_hz: float = 1.0):
        super().__init__(order)
        if not (np.isfinite(revolutions) and revolutions > 0 and np.isfinite(resolution_hz) and resolution_hz > 0):
            raise ValueError(f"revolutions and resolution_hz must be positive, got {revolutions!r}, {resolution_hz!r}")
        self.revolutions, self.resolution_hz = float(revolutions), float(resolution_hz)

    def _build(self, motion: FlywheelMotion, fs_hz: float) -> _Operator:
        t, phi, speed = motion.time_s, motion.mean_angle_rad, motion.mean_speed_rad_s
        f = self.order_frequency_hz(motion)
        if f.max() >= fs_hz / 2:
            raise ValueError(
                f"order {self.order:g} reaches {f.max():g} Hz, beyond the Nyquist frequency {fs_hz / 2:g} Hz"
            )
        half = np.pi * self.revolutions
        inside = (phi - phi[0] >= half) & (phi[-1] - phi >= half)
        if not inside.any():
            raise ValueError(
                f"the record turns through {(phi[-1] - phi[0]) / (2 * np.pi):.3g} revolutions, "
                f"fewer than the {self.revolutions:g} of the tracking window"
            )
        scored = first_passage(f) & inside
        if scored.sum() < 2:
            raise ValueError(
                f"the record's speed does not rise where the {self.revolutions:g}-revolution tracking window fits "
                f"({stretches(t, inside)}): order {self.order:g} is tracked along a run-up, where it first "
                "reaches each frequency"
            )
        lo_hz, hi_hz = f[scored][0], f[scored][-1]
        res = self.resolution_hz
        grid = np.arange(np.ceil(lo_hz / res), np.floor(hi_hz / res) + 1) * res
        if grid.size == 0:
            grid = np.array([0.5 * (lo_hz + hi_hz)])
        centre = np.interp(first_reached(t, f, grid), t, phi)
        first = np.searchsorted(phi, centre - half, side="right")
        stop = np.searchsorted(phi, centre + half, side="left")
        counts = stop - first
        if counts.min() < MIN_SEGMENT_SAMPLES:
            raise ValueError(
                f"a tracking window of {self.revolutions:g} revolutions holds only {counts.min()} "
                f"samples at {fs_hz:g} Hz; need at least {MIN_SEGMENT_SAMPLES}"
            )
        indptr = np.concatenate([[0], np.cumsum(counts)])
        rows = np.repeat(np.arange(grid.size), counts)
        cols = np.arange(indptr[-1]) - indptr[rows] + first[rows]
        weight = np.cos(np.pi * (phi[cols] - centre[rows]) / (2.0 * half)) ** 2 * speed[cols]
        weight /= np.add.reduceat(weight, indptr[:-1])[rows]
        data = weight * np.exp(-1j * self.order * phi)[cols]  # one exponential per sample
        matrix = sparse.csr_matrix((data, cols, indptr), shape=(grid.size, t.size))
        return _Operator(grid, matrix, matrix @ motion.mean_accel_rad_s2, 1)

    def _amplitude(self, op: _Operator, coeffs: np.ndarray) -> np.ndarray:
        return 2.0 * np.abs(coeffs[..., 0])


def _uniform_rate(time_s: np.ndarray) -> float:
    """fs_hz of a uniformly sampled time base; anything else is refused."""
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("scoring needs a time base of at least 2 samples")
    dt = np.diff(t)
    if not (dt[0] > 0 and np.ptp(dt) <= 1e-6 * dt[0]):
        raise ValueError("scoring needs uniformly sampled signals")
    return 1.0 / float(np.mean(dt))
