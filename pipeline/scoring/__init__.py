"""Scoring NES designs: the 1.5 EO order amplitude (Eq. 18), AEAR (Fig. 5), evaluation of designs.

- ``OrderAmplitude`` (``Eq18Welch``, ``OrderTracking``): order amplitude of a
  batch of signals against the order's frequency.
- ``aear``, ``effective_bands``: the area of effective acceleration reduction
  and the bands where the active amplitude is below the locked one by a margin.
- ``Evaluator`` / ``evaluate``: simulate a study's manoeuvres for a batch of
  designs and score them (the optimiser's objective); ``score_simulation``
  scores an existing SimulationResult.

Plots (matplotlib) live in ``pipeline.scoring.plots``, imported on demand.
"""

from pipeline.scoring.aear import aear, band_curves, effective_bands
from pipeline.scoring.evaluate import (
    AEAR_UNITS,
    DesignScore,
    Evaluator,
    ManoeuvreScore,
    amplitude_units,
    check_scoring,
    estimator_for,
    evaluate,
    excitation_factors,
    score_simulation,
)
from pipeline.scoring.order_amplitude import (
    Eq18Welch,
    OrderAmplitude,
    OrderTracking,
    first_passage,
    first_reached,
)
from pipeline.scoring.settings import ScoringSettings

__all__ = [
    "AEAR_UNITS",
    "DesignScore",
    "Eq18Welch",
    "Evaluator",
    "ManoeuvreScore",
    "OrderAmplitude",
    "OrderTracking",
    "ScoringSettings",
    "aear",
    "amplitude_units",
    "band_curves",
    "check_scoring",
    "effective_bands",
    "estimator_for",
    "evaluate",
    "excitation_factors",
    "first_passage",
    "first_reached",
    "score_simulation",
]
