"""What a study optimises: the objective seam (``Objective``, its registry) and the shipped objectives.

- ``NominalAEAR``: the paper's AEAR of one simulation of the design.
- ``RobustAEAR``: a statistic of the AEAR over common-random-number members
  drawn from [robustness]'s tolerances and excitation range.
- ``make_objective(study, evaluator=None)``: the study's objective;
  ``trial_record``: a score as a trial's state, values and attributes; ``metric_names``: the values' names.
"""

from pipeline.objectives.base import (
    OBJECTIVES,
    Objective,
    ObjectiveScore,
    Reference,
    ScoreAttr,
    TrialRecord,
    failure_reason,
    make_objective,
    metric_names,
    objective_name,
    register,
    trial_record,
)
from pipeline.objectives.nominal import NominalAEAR
from pipeline.objectives.robust import RobustAEAR, standard_error, statistic
from pipeline.objectives.settings import Robustness

__all__ = [
    "NominalAEAR",
    "OBJECTIVES",
    "Objective",
    "ObjectiveScore",
    "Reference",
    "Robustness",
    "RobustAEAR",
    "ScoreAttr",
    "TrialRecord",
    "failure_reason",
    "make_objective",
    "metric_names",
    "objective_name",
    "register",
    "standard_error",
    "statistic",
    "trial_record",
]
