"""The racing rule: whether a design, scored so far on some of its robust members, can still beat a reference.

The members of two designs are paired samples (common random numbers: member k of every design has the same
tolerances and excitation), so a paired test says early that a design is worse than the reference.  The test is
Optuna's ``WilcoxonPruner`` (one-sided Wilcoxon signed-rank test on the paired differences, and its safety: never
stop a design whose mean so far is at least the reference's), applied to a reference fixed by the caller instead
of the study's live best trial — so that the decision depends only on what was fixed before the design's batch,
never on the order in which parallel workers finish.  Members are keyed by their index in the common-random-number
sequence; only the indices both hold are compared, the safety rule included (Optuna's compares the design's mean so
far with the best trial's mean over all its steps: unpaired when the reference holds more members).
"""

from __future__ import annotations

import datetime
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import optuna
from optuna.pruners import WilcoxonPruner
from optuna.study import StudyDirection
from optuna.trial import FrozenTrial, TrialState

#: The shipped p-value threshold: a design is stopped once the test is this sure that it is worse.
P_THRESHOLD = 0.1


@dataclass(frozen=True)
class _FixedReference:
    """What ``WilcoxonPruner.prune`` reads of a study: its direction and its best trial — here a fixed one."""

    best_trial: FrozenTrial
    direction: StudyDirection = StudyDirection.MAXIMIZE


def _as_trial(members: Mapping[int, float], number: int) -> FrozenTrial:
    """Member values as the intermediate values (step = member index) of a finished stand-in trial."""
    now = datetime.datetime.now()
    return FrozenTrial(
        number=number,
        state=TrialState.COMPLETE,
        value=float(sum(members.values()) / max(len(members), 1)),
        datetime_start=now,
        datetime_complete=now,
        params={},
        distributions={},
        user_attrs={},
        system_attrs={},
        intermediate_values={int(k): float(v) for k, v in members.items()},
        trial_id=number,
    )


def raced_out(
    members: Mapping[int, float],
    reference: Mapping[int, float],
    p_threshold: float = P_THRESHOLD,
    min_members: int = 2,
) -> bool:
    """Whether a design with member values ``members`` (AEAR per member index, to be maximised) is worse than
    the ``reference`` design with the confidence ``p_threshold`` asks, on at least ``min_members`` paired
    members; False whenever a value is not finite (such a design is left to finish)."""
    paired = {k: reference[k] for k in members if k in reference}
    values = [*members.values(), *paired.values()]
    if not paired or not all(math.isfinite(v) for v in values):
        return False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        pruner = WilcoxonPruner(p_threshold=p_threshold, n_startup_steps=min_members)
        # the pruner reads only a study's direction and best trial: a fixed reference stands in for the study
        return pruner.prune(_FixedReference(_as_trial(paired, -1)), _as_trial(members, 0))  # type: ignore[arg-type]


__all__ = ["P_THRESHOLD", "raced_out"]
