"""The exploration's trials by outcome.

Budget accounting, shared by every worker through the storage: a trial
counts when it is COMPLETE or failed by its simulation (user attribute
``failure`` set).  Trials failed because their worker died (heartbeat gone
stale) do not count: a copy with the same parameters is queued and
evaluated by the next worker that asks.  Trials asked beyond the budget by
concurrent workers are pruned before any simulation (user attribute
``note``).  User attributes of every trial: ``worker`` (host:pid),
``environment`` (the hash of its process's environment fingerprint), ``stage``
("explore") and those of ``pipeline.objectives.trial_record``
(``aear``: the nominal AEAR {manoeuvre: rad/s²·Hz}, ``inertia_percent``,
the objective's own, ``failure`` when it failed).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import optuna
from optuna.trial import TrialState

from pipeline.objectives import ScoreAttr
from pipeline.optimisation.names import StageName, TrialAttr


@dataclass
class ExploreCounts:
    """The exploration's trials by outcome (see the module docstring)."""

    complete: int = 0
    failed: int = 0  # simulation failed: counts toward the budget
    running: int = 0
    waiting: int = 0  # queued retries of trials whose worker died
    retried: int = 0  # failed because their worker died (not counted)
    pruned: int = 0  # asked beyond the budget, never simulated

    @property
    def done(self) -> int:
        return self.complete + self.failed


def count_trials(trials: Sequence[optuna.trial.FrozenTrial], stage: str = StageName.EXPLORE) -> ExploreCounts:
    """The trials of ``stage`` (user attribute ``stage``; none: the exploration's) by outcome."""
    counts = ExploreCounts()
    for t in trials:
        if t.user_attrs.get(TrialAttr.STAGE, StageName.EXPLORE) != stage:
            continue
        if t.state == TrialState.COMPLETE:
            counts.complete += 1
        elif t.state == TrialState.FAIL:
            if ScoreAttr.FAILURE in t.user_attrs:
                counts.failed += 1
            else:
                counts.retried += 1
        elif t.state == TrialState.RUNNING:
            counts.running += 1
        elif t.state == TrialState.WAITING:
            counts.waiting += 1
        elif t.state == TrialState.PRUNED:
            counts.pruned += 1
    return counts


__all__ = ["ExploreCounts", "count_trials"]
