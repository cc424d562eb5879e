"""The reference a raced design must beat, fixed before the design's batch is created.

Whether racing stops a design must depend only on what was fixed when its batch started, never on the order in
which parallel workers finish (the export is bitwise the same with any number of workers, threads or kills).
So a raced trial names its reference in its user attribute ``raced_against`` (a list of trial numbers) when it
is created, and whoever simulates it reads those trials' member values (their intermediate values); the
reference's member k is the median of theirs (one trial: its own):

- the exploration's first ``[robustness] racing_warmup`` designs (user attribute ``index`` below it) are
  simulated in full, and no later design is created before all of them are done; the reference of every later
  explored design is the member-wise median of the best ``BEST_REFERENCES`` (3) of them: a reference
  that one chaotic member of one design (a run far below its others) does not pull down — with the best
  design alone, one such member kept most poor designs from being stopped after 4 members.  (The median is
  not bounded by the second best: where the three designs' low members fall on different members it can
  lie above each of them.)
- a verify or refine step's designs race against the member-wise median of the best ``BEST_REFERENCES`` (3)
  designs simulated before the step (the trials of earlier stages and steps: all done when the step is
  enqueued, whatever a relaunch finds of the step itself): the best design's mean is the highest of many noisy
  means, and raced against it alone, candidates as good as it were stopped often enough to stall the refinement.

The best is the study's ranking rule over completed trials in the order of their parameters (``training_data``);
a best design without member values (a study stored before racing) leaves its racers unraced.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import optuna
from optuna.trial import TrialState

from pipeline.optimisation.names import StageName, TrialAttr
from pipeline.optimisation.search import ranking
from pipeline.optimisation.search.space import SearchSpace
from storage.trial_batches import study_storage

#: How many of the best designs make a raced design's reference (their member-wise median): the warm-up's for
#: an explored design, those simulated before the step for a verify or refine step's.
BEST_REFERENCES = 3


def best_references(trials: Iterable[optuna.trial.FrozenTrial], space: SearchSpace, k: int = 1) -> list[int] | None:
    """The numbers of the ``k`` best completed trials among ``trials`` (fewer if fewer completed; ties: the
    first in parameter order), best first, if they all have member values; None otherwise."""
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
    finite = [t for t, keep in zip(complete, ok) if keep]
    best = [finite[i] for i in ranking.order(Y[ok])[:k]]
    return [t.number for t in best] if all(t.intermediate_values for t in best) else None


def trial_numbers(raced_against: object) -> list[int] | None:
    """A trial's ``raced_against`` as a list of trial numbers (a single number: a raced study stored before
    references of several trials)."""
    if raced_against is None:
        return None
    if isinstance(raced_against, int):
        return [raced_against]
    assert isinstance(raced_against, (list, tuple)), raced_against
    return [int(n) for n in raced_against]


def warmup_done(trials: Iterable[optuna.trial.FrozenTrial], warmup: int) -> list[optuna.trial.FrozenTrial]:
    """The exploration's warm-up trials (``index`` below ``warmup``) that are done."""
    return [
        t
        for t in trials
        if t.user_attrs.get(TrialAttr.STAGE, StageName.EXPLORE) == StageName.EXPLORE
        and t.user_attrs.get(TrialAttr.INDEX, warmup) < warmup
        and t.state in (TrialState.COMPLETE, TrialState.FAIL, TrialState.PRUNED)
    ]


def member_median(members: Sequence[Mapping[int, float]]) -> dict[int, float]:
    """The member-wise median of several designs' member values, on the members they all hold (one design: its
    own values, exactly)."""
    common = sorted(set.intersection(*(set(m) for m in members))) if members else []
    return {k: float(np.median([m[k] for m in members])) for k in common}


class ReferenceMembers:
    """The reference of a raced trial from the trial numbers it names (``member_median`` of their member values),
    each trial's values read from the study's storage once per process (a reference trial is finished: its values
    never change)."""

    def __init__(self, study: optuna.Study):
        self._handle = study_storage(study)
        self._members: dict[int, Mapping[int, float] | None] = {}

    def __call__(self, numbers: Sequence[int] | None) -> Mapping[int, float] | None:
        if numbers is None:
            return None
        members = [self._of(n) for n in numbers]
        if not members or any(m is None for m in members):
            return None
        return member_median([m for m in members if m is not None]) or None

    def _of(self, number: int) -> Mapping[int, float] | None:
        if number not in self._members:
            storage = self._handle.storage
            trial_id = storage.get_trial_id_from_study_id_trial_number(self._handle.study_id, int(number))
            values = storage.get_trial(trial_id).intermediate_values
            self._members[number] = {int(k): float(v) for k, v in values.items()} or None
        return self._members[number]


__all__ = [
    "BEST_REFERENCES",
    "ReferenceMembers",
    "best_references",
    "member_median",
    "trial_numbers",
    "warmup_done",
]
