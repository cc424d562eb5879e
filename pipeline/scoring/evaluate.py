"""Evaluate NES designs for a study: simulate every manoeuvre, locked and active, and score them.

This is the objective of every optimiser trial.  ``Evaluator(study)`` keeps a
simulator per manoeuvre and the estimator (and so its per-manoeuvre operator)
between calls; ``Evaluator.evaluate(designs)`` simulates a whole batch at once
(designs grouped by their number of NESs, which a simulator batch must
share) and scores each manoeuvre's batch in one call.  A design whose
simulation fails (NES travel limit, non-finite state) gets a flagged score
with the reason, never an exception.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from pipeline.model.nes import Design
from pipeline.scoring.aear import aear, band_curves, effective_bands
from pipeline.scoring.order_amplitude import Eq18Welch, OrderAmplitude, OrderTracking, first_passage
from pipeline.scoring.settings import ScoringSettings
from pipeline.solvers import kernels
from pipeline.solvers.simulator import LANE_WIDTHS, MODELS, SimulationError, SimulationResult, Simulator
from pipeline.validation import ConfigError

if TYPE_CHECKING:
    from pipeline.config import Study

AEAR_UNITS = "rad/s²·Hz"


def estimator_for(settings: ScoringSettings) -> OrderAmplitude:
    """The order-amplitude estimator a [scoring] table asks for."""
    if settings.method == Eq18Welch.method:
        return Eq18Welch(settings.order, settings.window_s, settings.overlap, settings.segment_s)
    return OrderTracking(settings.order, settings.revolutions, settings.resolution_hz)


def amplitude_units(settings: ScoringSettings) -> str:
    """Units of the order amplitude the settings' method returns."""
    return Eq18Welch.units if settings.method == Eq18Welch.method else OrderTracking.units


@dataclass
class ManoeuvreScore:
    """One design on one manoeuvre: AEAR (Fig. 5), effective bands, peaks, and the curves.

    A failed simulation has ok False, the reason, NaN figures and no curves.

    Attributes
    ----------
    manoeuvre : str
        The manoeuvre's name.
    ok : bool
        Both models simulated without failure; ``reason`` says why not.
    aear : float
        AEAR over ``band_hz``, rad/s²·Hz.
    band_hz : (float, float) or None
        The band scored, Hz.
    effective_bands_hz : list of (float, float)
        Bands (Hz) where the active amplitude is below (1 − margin) of the locked one.
    peak_locked, peak_active : float
        The curves' maxima inside the band, rad/s².
    peak_locked_hz, peak_active_hz : float
        Where those maxima occur, Hz.
    frequency_hz : ndarray, (F,), or None
        The band's order-frequency grid, Hz.
    locked, active : ndarray, (F,), or None
        Order amplitudes on that grid, rad/s².
    """

    manoeuvre: str
    ok: bool = True
    reason: str = ""
    aear: float = math.nan
    band_hz: tuple[float, float] | None = None
    effective_bands_hz: list[tuple[float, float]] = field(default_factory=list)
    peak_locked: float = math.nan
    peak_locked_hz: float = math.nan
    peak_active: float = math.nan
    peak_active_hz: float = math.nan
    frequency_hz: np.ndarray | None = field(default=None, repr=False)
    locked: np.ndarray | None = field(default=None, repr=False)
    active: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready (NaN as None), without the curves."""

        def number(x):
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "name": self.manoeuvre,
            "ok": self.ok,
            "reason": self.reason or None,
            "aear": number(self.aear),
            "band_hz": list(self.band_hz) if self.band_hz else None,
            "effective_bands_hz": [list(b) for b in self.effective_bands_hz],
            "peak_locked": number(self.peak_locked),
            "peak_locked_hz": number(self.peak_locked_hz),
            "peak_active": number(self.peak_active),
            "peak_active_hz": number(self.peak_active_hz),
        }


@dataclass
class DesignScore:
    """A design's scores on the study's manoeuvres and its inertia against the study's limit.

    Attributes
    ----------
    design : Design
        The NES design scored.
    inertia_percent : float
        Total NES inertia, % of the gearbox input shaft inertia J3.
    inertia_limit_percent : float
        The study's limit on it, %.
    manoeuvres : list of ManoeuvreScore
        One per manoeuvre, in the study's order.
    """

    design: Design
    inertia_percent: float  # total NES inertia, % of J3
    inertia_limit_percent: float
    manoeuvres: list[ManoeuvreScore]

    @property
    def inertia_ok(self) -> bool:
        return self.inertia_percent <= self.inertia_limit_percent

    @property
    def ok(self) -> bool:
        """Every manoeuvre simulated without failure."""
        return all(m.ok for m in self.manoeuvres)

    @property
    def aear(self) -> dict[str, float]:
        return {m.manoeuvre: m.aear for m in self.manoeuvres}

    def to_dict(self) -> dict:
        return {
            "design": self.design.name,
            "inertia_percent": self.inertia_percent,
            "inertia_limit_percent": self.inertia_limit_percent,
            "inertia_ok": self.inertia_ok,
            "manoeuvres": [m.to_dict() for m in self.manoeuvres],
        }


def score_simulation(
    result: SimulationResult, settings: ScoringSettings, estimator: OrderAmplitude | None = None
) -> list[ManoeuvreScore]:
    """Score every design of a simulated batch (both models: ``result.accel(model)`` is the gearbox input
    acceleration θ̈3, (D, T), rad/s², on ``result.time_s``, s) in one call with the [scoring] ``settings``: AEAR
    (Fig. 5), bands, peaks, one ManoeuvreScore per design in order, curves on the band's grid (F,), Hz; a design
    that failed in either model gets ok False and the reason.  ``estimator``: reused to keep its cached operator
    (default built from ``settings``)."""
    estimator = estimator or estimator_for(settings)
    missing = [m for m in MODELS if m not in result.responses]
    if missing:
        raise ValueError(f"scoring needs both models simulated, missing {', '.join(missing)}")
    failed = [
        "; ".join(f"{m} model: {result.responses[m].reason(d)}" for m in MODELS if not result.responses[m].ok[d])
        for d in range(len(result.designs))
    ]
    good = np.array([not reason for reason in failed])
    curves = {}
    for model in MODELS:
        accel = result.accel(model)
        if not good.all():
            accel = np.where(good[:, None], accel, 0.0)  # failed rows: no NaN into the batch
        frequency, curves[model] = estimator.curves(accel, result.flywheel)
    f, locked, active = _band(frequency, curves["locked"], curves["active"], settings, estimator)
    areas = np.asarray(aear(f, locked, active))  # (D,): the curves are 2-D
    bands = effective_bands(f, locked, active, settings.margin)
    name = result.manoeuvre.name
    return [
        ManoeuvreScore(name, ok=False, reason=reason)
        if reason
        else _score(name, float(areas[d]), bands[d], f, locked[d], active[d])
        for d, reason in enumerate(failed)
    ]


def _band(frequency, locked, active, settings: ScoringSettings, estimator: OrderAmplitude):
    """The curves (D, F) where the record first reaches each order frequency (a run-up: all of them), on the
    [scoring] band (``band_curves``); ValueError where nothing is left to score."""
    if frequency.size < 2:
        raise ValueError(
            f"the record is too short to score: its order curve has {frequency.size} point(s) (a longer record, "
            "or a shorter [scoring] window)"
        )
    new = first_passage(frequency)
    if new.sum() < 2:
        raise ValueError(
            f"the record's speed does not rise: order {estimator.order:g} reaches a new frequency at {new.sum()} "
            f"of its {frequency.size} points (scoring needs a run-up: a stretch of rising speed)"
        )
    if not new.all():
        frequency, locked, active = frequency[new], locked[:, new], active[:, new]
    return band_curves(frequency, locked, active, settings.band_hz)


def check_scoring(study: Study, settings: ScoringSettings | None = None) -> None:
    """Whether every manoeuvre of ``study`` can be scored with its [scoring] settings (order frequency range,
    band, record length), without simulating: ConfigError naming the manoeuvre and why, before any trial runs."""
    settings = settings or study.scoring
    estimator = estimator_for(settings)
    for spec in study.manoeuvres:
        motion = Simulator(spec.drivetrain, study.solver).output_motion(spec.manoeuvre)
        try:
            spec.manoeuvre.check_order(settings.order)
            frequency, curve = estimator.curves(np.zeros(motion.time_s.size), motion)
            _band(frequency, curve[None], curve[None], settings, estimator)
        except ValueError as exc:
            raise ConfigError(f"{study.path} [scoring], manoeuvre {spec.manoeuvre.name!r}: {exc}") from None


def _score(name: str, area: float, bands, f: np.ndarray, locked: np.ndarray, active: np.ndarray) -> ManoeuvreScore:
    """One design's score from its band curves (F,): its AEAR, effective bands and the peaks of both models."""
    il, ia = int(np.argmax(locked)), int(np.argmax(active))
    return ManoeuvreScore(
        name,
        aear=area,
        band_hz=(float(f[0]), float(f[-1])),
        effective_bands_hz=bands,
        peak_locked=float(locked[il]),
        peak_locked_hz=float(f[il]),
        peak_active=float(active[ia]),
        peak_active_hz=float(f[ia]),
        frequency_hz=f,
        locked=locked,
        active=active,
    )


class Evaluator:
    """Scores designs on a study's manoeuvres (all, or those named) with its [scoring] settings.

    share_locked (default: the study's robust members keep Jn, [robustness] Jn_tolerance = 0): simulate the
    locked model once per distinct locked system and scale it (Simulator.run_ensemble).  quick_start: compile
    the wider kernel variants in the background (``compile``)."""

    #: Every NES sits on the clutch disc (Eq. 9-14): a design with two NESs exchanged is the same drivetrain and
    #: scores the same (the surrogate uses it, ``SearchSpace.nes_permutations``).
    exchangeable_nes = True

    def __init__(
        self,
        study: Study,
        settings: ScoringSettings | None = None,
        manoeuvres: Sequence[str] | None = None,
        share_locked: bool | None = None,
        quick_start: bool = False,
    ):
        self.study = study
        self.quick_start = quick_start
        robust = study.robustness
        self.share_locked = robust.enabled and robust.Jn_tolerance == 0 if share_locked is None else share_locked
        self.settings = settings or study.scoring
        self.estimator = estimator_for(self.settings)
        self.specs = [study.manoeuvre(n) for n in manoeuvres] if manoeuvres else list(study.manoeuvres)
        self.simulators = [Simulator(spec.drivetrain, study.solver) for spec in self.specs]
        self._compiled: set[int] = set()  # the numbers of NESs whose kernels are loaded
        self._compile_lock = threading.Lock()  # batches may be evaluated from several threads (Sweep)

    def kernel_widths(self, designs: Sequence[Design]) -> list[tuple[int, int, int]]:
        """The kernel variants that batches of these designs can use on the study's manoeuvres
        (Simulator.kernel_widths); a design whose model cannot be discretised is left to its simulation, which
        says why."""
        widths = []
        for design in designs:
            for simulator in self.simulators:
                try:
                    widths += simulator.kernel_widths(design)
                except SimulationError:
                    pass
        return widths

    def compile(self, designs: Sequence[Design]) -> None:
        """Load every kernel variant that batches of these designs can use, once per number of NESs, compiling
        the missing ones at once in parallel processes (kernels.compile_variants) rather than one by one when
        first met.  With ``quick_start`` only the lone-system variants are compiled first; the wider ones compile
        in background processes while batches simulate in lone groups (a score does not depend on the groups):
        the first scores come sooner (a worker joining a running study), a long run takes about as long."""
        with self._compile_lock:
            first = {len(d.nes): d for d in designs if len(d.nes) not in self._compiled}
            if first:
                widths = self.kernel_widths(list(first.values()))
                defer = [w for w in widths if w[0] != LANE_WIDTHS[0]] if self.quick_start else []
                kernels.compile_variants(widths, defer=defer)
                self._compiled.update(first)

    @property
    def manoeuvre_names(self) -> tuple[str, ...]:
        return tuple(spec.manoeuvre.name for spec in self.specs)

    def evaluate(
        self,
        designs: Design | Sequence[Design],
        progress: Callable[[str], None] | None = None,
        excitation: float | Sequence[float] = 1.0,
    ) -> list[DesignScore]:
        """One DesignScore per design, in order; manoeuvres in the study's order.  ``excitation``: a factor
        on every manoeuvre's oscillation θ1 − φ (1: as configured), one for all designs or one per design.
        Every batch runs in lockstep (Simulator.run_ensemble): a design's score is bitwise the same in any
        batch and with any factors beside its own."""
        designs = [designs] if isinstance(designs, Design) else list(designs)
        factors = excitation_factors(excitation, len(designs))
        self.compile(designs)
        groups: dict[int, list[int]] = {}
        for i, design in enumerate(designs):
            groups.setdefault(len(design.nes), []).append(i)
        per_design: list[list[ManoeuvreScore]] = [[] for _ in designs]
        for spec, simulator in zip(self.specs, self.simulators):
            for indices in groups.values():
                batch = [designs[i] for i in indices]
                if progress:
                    progress(
                        f"simulating {spec.manoeuvre.name} ({spec.manoeuvre.duration_s:g} s) for "
                        f"{len(batch)} design{'s' * (len(batch) > 1)}, locked and active ..."
                    )
                result = simulator.run_ensemble(
                    batch, spec.manoeuvre, [factors[i] for i in indices], share_locked=self.share_locked
                )
                try:
                    scores = score_simulation(result, self.settings, self.estimator)
                except ValueError as exc:  # the [scoring] settings do not fit this manoeuvre
                    raise ConfigError(
                        f"{self.study.path} [scoring], manoeuvre {spec.manoeuvre.name!r}: {exc}"
                    ) from None
                for i, score in zip(indices, scores):
                    per_design[i].append(score)
        limit = self.settings.inertia_limit_percent
        return [DesignScore(d, d.inertia_percent, limit, scores) for d, scores in zip(designs, per_design)]


def excitation_factors(excitation: float | Sequence[float], n_designs: int) -> list[float]:
    """The excitation factor of each of ``n_designs`` designs from one factor for all or one per design (the
    evaluator protocol's ``excitation`` argument)."""
    if np.ndim(excitation) == 0:  # a number (a numpy scalar or 0-d array too)
        return [float(cast(float, excitation))] * n_designs
    factors = [float(f) for f in cast(Sequence[float], excitation)]
    if len(factors) != n_designs:
        raise ValueError(f"{len(factors)} excitation factors for {n_designs} designs")
    return factors


def evaluate(
    study: Study,
    designs: Design | Sequence[Design],
    settings: ScoringSettings | None = None,
    manoeuvres: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[DesignScore]:
    """Evaluate designs on a study in one call (see Evaluator)."""
    return Evaluator(study, settings, manoeuvres).evaluate(designs, progress)
