"""Energy analysis of a design (paper section 4): modal energy redistribution, effective damping, NES dissipation.

- ``analyze(simulator, result, settings)`` -> ``EnergyAnalysis`` (``.summary()`` for summary.json);
  ``write_report(analysis, out_dir)`` writes report.html, the figures and summary.json.
- The pieces take plain arrays: ``modal_coordinates`` / ``physical_coordinates`` (Eq. 20),
  ``modal_energy`` (Eq. 22), ``effective_damping`` / ``normalized_effective_damping`` (Eq. 23),
  ``eq24_percent`` (Eq. 24 as printed) and the cumulative dissipation share.

Both models are analysed in the locked system's mass-normalised modes (Ĵ, K): see ``pipeline.analysis.modal``.
Figures (matplotlib) live in ``pipeline.analysis.report``, imported on demand.
"""

from pipeline.analysis.damping import effective_damping, normalized_effective_damping, window_mean
from pipeline.analysis.dissipation import (
    clutch_input_power,
    cumulative_energy,
    damper_power,
    dissipation_share_percent,
    eq24_percent,
)
from pipeline.analysis.energy import EnergyAnalysis, analyze, order_window
from pipeline.analysis.modal import (
    locked_modes,
    modal_coordinates,
    modal_energy,
    nes_energy,
    physical_coordinates,
    quasi_static_windup,
)

__all__ = [
    "EnergyAnalysis",
    "analyze",
    "clutch_input_power",
    "cumulative_energy",
    "damper_power",
    "dissipation_share_percent",
    "effective_damping",
    "eq24_percent",
    "locked_modes",
    "modal_coordinates",
    "modal_energy",
    "nes_energy",
    "normalized_effective_damping",
    "order_window",
    "physical_coordinates",
    "quasi_static_windup",
    "window_mean",
    "write_report",
]


def write_report(*args, **kwargs):
    """See ``pipeline.analysis.report.write_report`` (matplotlib imported only when called)."""
    from pipeline.analysis.report import write_report as write

    return write(*args, **kwargs)
