"""The reference a raced design must beat, fixed before the design's batch is created.

Whether racing stops a design must depend only on what was fixed when its batch started, never on the order in
which parallel workers finish (the export is bitwise the same with any number of workers, threads or kills).
So a raced trial names its reference in its user attribute ``raced_against`` (a trial number) when it is
created, and whoever simulates it reads that trial's member values (its intermediate values):

- the exploration's first ``[robustness] racing_warmup`` designs (user attribute ``index`` below it) are
  simulated in full, and no later design is created before all of them are done; the reference of every later
  explored design is the best of them;
- a verify or refine step's designs race against the best design simulated before the step (the trials of
  earlier stages and steps: all done when the step is enqueued, whatever a relaunch finds of the step itself).

The best is the study's ranking rule over completed trials in the order of their parameters (``training_data``);
a best design without member values (a study stored before racing) leaves its racers unraced.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import optuna
from optuna.trial import TrialState

from pipeline.optimisation.names import StageName, TrialAttr
from pipeline.optimisation.search import ranking
from pipeline.optimisation.search.space import SearchSpace
from storage.trial_batches import study_storage


def best_reference(trials: Iterable[optuna.trial.FrozenTrial], space: SearchSpace) -> int | None:
    """The number of the best completed trial among ``trials`` (ties: the first in parameter order), if it has
    member values; None otherwise."""
    complete = sorted(
        (t for t in trials if t.state == TrialState.COMPLETE and t.values is not None),
        key=lambda t: space.key(t.params),
    )
    if not complete:
        return None
    Y = np.array([t.values for t in complete], dtype=float).reshape(len(complete), -1)
    ok = np.all(np.isfinite(Y), axis=1)
    if not ok.any():
        return None
    best = [t for t, k in zip(complete, ok) if k][ranking.best_index(Y[ok])]
    return best.number if best.intermediate_values else None


def warmup_done(trials: Iterable[optuna.trial.FrozenTrial], warmup: int) -> list[optuna.trial.FrozenTrial]:
    """The exploration's warm-up trials (``index`` below ``warmup``) that are done."""
    return [
        t
        for t in trials
        if t.user_attrs.get(TrialAttr.STAGE, StageName.EXPLORE) == StageName.EXPLORE
        and t.user_attrs.get(TrialAttr.INDEX, warmup) < warmup
        and t.state in (TrialState.COMPLETE, TrialState.FAIL, TrialState.PRUNED)
    ]


class ReferenceMembers:
    """The member values of reference trials, by trial number, read from the study's storage once per process
    (a reference is a finished trial: its values never change)."""

    def __init__(self, study: optuna.Study):
        self._handle = study_storage(study)
        self._members: dict[int, Mapping[int, float] | None] = {}

    def __call__(self, number: int | None) -> Mapping[int, float] | None:
        if number is None:
            return None
        if number not in self._members:
            storage = self._handle.storage
            trial_id = storage.get_trial_id_from_study_id_trial_number(self._handle.study_id, int(number))
            values = storage.get_trial(trial_id).intermediate_values
            self._members[number] = {int(k): float(v) for k, v in values.items()} or None
        return self._members[number]


__all__ = ["ReferenceMembers", "best_reference", "warmup_done"]
