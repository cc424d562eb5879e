"""The exploration's trials by outcome.

Budget accounting, shared by every worker through the storage: a trial
counts when it is COMPLETE, raced out (PRUNED with the user attribute
``raced_out``: stopped by the racing rule after some of its members) or
failed by its simulation (user attribute ``failure`` set).  Trials failed because their worker died (heartbeat gone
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

import numpy as np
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
    raced_out: int = 0  # stopped by the racing rule: counts toward the budget

    @property
    def done(self) -> int:
        return self.complete + self.failed + self.raced_out


def is_raced_out(trial: optuna.trial.FrozenTrial) -> bool:
    """The trial was stopped by the racing rule (PRUNED with ``raced_out``; its values are over its members so
    far)."""
    return trial.state == TrialState.PRUNED and ScoreAttr.RACED_OUT in trial.user_attrs


def member_share(trial: optuna.trial.FrozenTrial) -> float:
    """The share of its robust members a trial's value is over: members / draws for a raced-out trial, else 1.
    The variance of a mean over them is about 1 / share times a complete design's: the weight of its value
    in a fit."""
    early = trial.user_attrs.get(ScoreAttr.RACED_OUT) if is_raced_out(trial) else None
    return int(early["members"]) / int(early["draws"]) if early else 1.0


def member_weights(trials: Sequence[optuna.trial.FrozenTrial]) -> np.ndarray:
    """Each trial's ``member_share`` scaled to a mean of 1: the weights of their values in the surrogate's fit
    and cross-validation (the mean keeps the fit's L2 penalty as strong as with equal weights)."""
    share = np.array([member_share(t) for t in trials], dtype=float)
    return share / share.mean() if len(share) else share


def simulated(trial: optuna.trial.FrozenTrial) -> bool:
    """The trial holds a finished simulation (complete, raced out, or failed by its simulation)."""
    return (
        trial.state == TrialState.COMPLETE
        or (trial.state == TrialState.FAIL and ScoreAttr.FAILURE in trial.user_attrs)
        or is_raced_out(trial)
    )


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
            if is_raced_out(t):
                counts.raced_out += 1
            else:
                counts.pruned += 1
    return counts


def simulation_cost(
    trials: Sequence[optuna.trial.FrozenTrial],
    confirmed: Sequence[dict] | None = None,
    confirm_draws: int = 0,
    check_draws: int | None = None,
) -> dict:
    """The design runs a study spent (each run: both models on every manoeuvre) per stage — the trials' recorded
    ``simulations`` (one each for trials recorded without it), the Confirm stage's candidates (``confirmed``: its
    records; without ``simulations``, ``confirm_draws`` + 1 each; the search's members it reused are not
    counted) and the export's out-of-sample check
    (``check_draws`` + 1) — with ``raced_out``, the designs the racing test stopped, ``unraced``, what the same
    designs cost simulated in full (a design stopped early by a failed run too), and ``saved_share``, the share
    of that which racing saved."""
    spent: dict[str, int] = {}
    full = 0
    raced = 0

    def add(stage: str, n: int, early: dict | None = None) -> None:
        """``n`` runs spent; stopped ``early`` after some members, what the rest and the nominal run cost."""
        nonlocal full
        spent[stage] = spent.get(stage, 0) + n
        full += n + int(early["draws"]) - int(early["members"]) + 1 if early else n

    for t in trials:
        if simulated(t):
            n = int(t.user_attrs.get(ScoreAttr.SIMULATIONS, 1))
            early = t.user_attrs.get(ScoreAttr.RACED_OUT)  # also on a design stopped by a failed run
            raced += is_raced_out(t)
            add(t.user_attrs.get(TrialAttr.STAGE, StageName.EXPLORE), n, early)
    for c in confirmed or ():
        n = int(c.get("simulations", confirm_draws + 1))
        early = c.get("raced_out")
        raced += bool(early) and bool(c.get("ok"))
        add(StageName.CONFIRM, n, early)
    if check_draws is not None:
        add("check", check_draws + 1)
    total = sum(spent.values())
    return {
        "total": total,
        "per_stage": spent,
        "raced_out": raced,
        "unraced": full,
        "saved_share": 1.0 - total / full if full else 0.0,
    }


__all__ = [
    "ExploreCounts",
    "count_trials",
    "is_raced_out",
    "member_share",
    "member_weights",
    "simulated",
    "simulation_cost",
]
