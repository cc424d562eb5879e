"""The Explore stage: Optuna trials over the design space, scored a batch at a time.

``Explorer(optuna_study, space, budget, evaluator).run()`` asks a batch of
trials, builds their designs, scores them with ONE ``evaluator.evaluate``
call (``pipeline.scoring.Evaluator`` or anything with that interface) and
tells each trial its AEAR per manoeuvre (maximised; several manoeuvres make
a multi-objective study).  It stops when the budget is met.

Budget accounting, shared by every worker through the storage: a trial
counts when it is COMPLETE or failed by its simulation (user attribute
``failure`` set).  Trials failed because their worker died (heartbeat gone
stale) do not count: a copy with the same parameters is queued and
evaluated by the next worker that asks.  Trials asked beyond the budget by
concurrent workers are pruned before any simulation (user attribute
``note``).  User attributes of every trial: ``worker`` (host:pid),
``stage`` ("explore"), ``aear`` ({manoeuvre: rad/s²·Hz}),
``inertia_percent``, and ``failure`` (reason) when it failed.
"""

from __future__ import annotations

import math
from contextlib import nullcontext
import os
import socket
import threading
import time
import warnings
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Callable, Sequence

import optuna
from optuna.trial import TrialState

from pipeline.optimisation.settings import Budget, SearchSpace
from pipeline.optimisation.space import CONSTRAINT_KEY, DesignSpace

STAGE = "explore"
MAX_CONSECUTIVE_ERRORS = 3  # evaluator exceptions in a row before the worker gives up


class ExploreError(RuntimeError):
    """The exploration cannot go on (the evaluator keeps raising)."""


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


@dataclass
class ExploreCounts:
    """The exploration's trials by outcome (see the module docstring)."""

    complete: int = 0
    failed: int = 0      # simulation failed: counts toward the budget
    running: int = 0
    waiting: int = 0     # queued retries of trials whose worker died
    retried: int = 0     # failed because their worker died (not counted)
    pruned: int = 0      # asked beyond the budget, never simulated

    @property
    def done(self) -> int:
        return self.complete + self.failed


def count_trials(trials: Sequence[optuna.trial.FrozenTrial]) -> ExploreCounts:
    counts = ExploreCounts()
    for t in trials:
        if t.state == TrialState.COMPLETE:
            counts.complete += 1
        elif t.state == TrialState.FAIL:
            if "failure" in t.user_attrs:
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


@dataclass
class ExploreResult:
    counts: ExploreCounts
    evaluated_here: int = 0
    elapsed_s: float = 0.0
    best: list[optuna.trial.FrozenTrial] = field(default_factory=list)


class _Heartbeat:
    """Records the heartbeat of a batch's trials every interval while it is evaluated."""

    def __init__(self, storage, trial_ids: list[int], interval_s: float):
        self.storage, self.trial_ids, self.interval_s = storage, trial_ids, interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True)

    def _beat(self) -> None:
        while not self._stop.wait(self.interval_s):
            for trial_id in self.trial_ids:
                try:
                    self.storage.record_heartbeat(trial_id)
                except Exception:  # a missed beat is harmless; the next one retries
                    pass

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


class Explorer:
    """Runs the Explore stage of one study on one worker (any number may share the study)."""

    def __init__(self, study: optuna.Study, space: SearchSpace, budget: Budget, evaluator,
                 manoeuvres: Sequence[str], worker: str | None = None):
        self.study = study
        self.design_space = DesignSpace(space)
        self.budget = budget
        self.evaluator = evaluator
        self.manoeuvres = tuple(manoeuvres)
        self.worker = worker or worker_id()
        self._storage = study._storage
        self._heartbeat_s = self._storage.get_heartbeat_interval() if hasattr(self._storage,
                                                                              "get_heartbeat_interval") else None

    # -- bookkeeping -------------------------------------------------------

    def trials(self) -> list[optuna.trial.FrozenTrial]:
        return self.study.get_trials(deepcopy=False)

    def counts(self) -> ExploreCounts:
        return count_trials(self.trials())

    def fail_dead_workers(self) -> None:
        """Fail trials whose worker stopped beating (they are queued again by the retry callback)."""
        if not self._heartbeat_s:
            return
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(self.study)
        self._fail_orphans()

    def _fail_orphans(self) -> None:
        """RUNNING trials that never got a heartbeat (worker killed right after asking)."""
        storage = getattr(self._storage, "_backend", self._storage)
        if not hasattr(storage, "engine"):
            return
        from optuna.storages._rdb import models  # Optuna's schema: heartbeats are not in FrozenTrial
        from sqlalchemy import select

        grace = storage.grace_period or 2 * storage.heartbeat_interval
        cutoff = datetime.now() - timedelta(seconds=grace)
        with storage.engine.connect() as connection:
            beating = set(connection.scalars(select(models.TrialHeartbeatModel.trial_id)))
        callback = storage.get_heartbeat_stale_trial_callback()
        for t in self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            if t._trial_id in beating or t.datetime_start is None or t.datetime_start > cutoff:
                continue
            try:
                if self._storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL):
                    if callback is not None:
                        callback(self.study, self._storage.get_trial(t._trial_id))
            except optuna.exceptions.UpdateFinishedTrialError:
                pass

    # -- the loop ----------------------------------------------------------

    def run(self, progress: Callable[[ExploreCounts], None] | None = None, wait_for_others: bool = True,
            poll_s: float | None = None) -> ExploreResult:
        """Evaluate batches until the budget is met; returns the counts and the best trials.

        wait_for_others: when every remaining slot is held by another
        worker's running trial, wait (their trials finish, or come back as
        retries if the worker died) instead of returning.
        """
        start = time.monotonic()
        evaluated = 0
        errors = 0
        poll_s = poll_s if poll_s is not None else float(self._heartbeat_s or 1.0)
        while True:
            self.fail_dead_workers()
            counts = self.counts()
            if progress:
                progress(counts)
            if counts.done >= self.budget.n_trials:
                break
            slots = self.budget.n_trials - counts.done - counts.running
            if slots <= 0:
                if not wait_for_others:
                    break
                time.sleep(poll_s)
                continue
            trials = self._ask(min(self.budget.batch_size, slots), queued=counts.waiting > 0)
            if not trials:
                continue
            try:
                self._evaluate(trials)
                errors = 0
            except ExploreError:
                errors += 1
                if errors >= MAX_CONSECUTIVE_ERRORS:
                    raise
            evaluated += len(trials)
        best = self.study.best_trials if counts.complete else []
        return ExploreResult(counts, evaluated, time.monotonic() - start, best)

    def _new_trial(self, queued: bool) -> optuna.trial.Trial:
        """study.ask(), which first pops queued retries; without any, a new trial directly (ask() would
        query the queue for every trial, the main storage cost of a batch)."""
        if queued:
            with warnings.catch_warnings():  # "heartbeat is supposed to be used with Study.optimize"
                warnings.simplefilter("ignore", UserWarning)
                return self.study.ask()
        trial_id = self._storage.create_new_trial(self.study._study_id)
        return optuna.Trial(self.study, trial_id)

    def _ask(self, n: int, queued: bool = False) -> list[optuna.trial.Trial]:
        asked = []
        for _ in range(n):
            trial = self._new_trial(queued)
            if self._heartbeat_s:
                self._storage.record_heartbeat(trial._trial_id)
            asked.append(trial)
        keep = self._within_budget(asked)
        for trial in asked:
            if trial not in keep:
                trial.set_user_attr("note", f"asked beyond the budget of {self.budget.n_trials} by a "
                                            f"concurrent worker; not simulated")
                self.study.tell(trial, state=TrialState.PRUNED)
        for trial in keep:
            trial.set_user_attr("worker", self.worker)
            trial.set_user_attr("stage", STAGE)
        return keep

    def _within_budget(self, asked: list[optuna.trial.Trial]) -> list[optuna.trial.Trial]:
        """The asked trials that hold one of the budget's slots (retries first, then by number)."""
        mine = {t.number for t in asked}
        live = [t for t in self.trials()
                if t.state in (TrialState.RUNNING, TrialState.WAITING, TrialState.COMPLETE)
                or (t.state == TrialState.FAIL and "failure" in t.user_attrs)]
        live.sort(key=lambda t: ("failed_trial" not in t.system_attrs, t.number))
        holding = {t.number for t in live[:self.budget.n_trials]}
        return [t for t in asked if t.number in holding]

    def _evaluate(self, trials: list[optuna.trial.Trial]) -> None:
        params = [self.design_space.suggest(t) for t in trials]
        designs = [self.design_space.design(p, name=f"trial {t.number}") for p, t in zip(params, trials)]
        with warnings.catch_warnings():  # a retried trial has its constraint already (Optuna warns)
            warnings.simplefilter("ignore")
            for trial, p in zip(trials, params):
                trial.set_constraint(CONSTRAINT_KEY, self.design_space.constraint(p))
        try:
            beat = (_Heartbeat(self._storage, [t._trial_id for t in trials], self._heartbeat_s)
                    if self._heartbeat_s else nullcontext())
            with beat:
                scores = list(self.evaluator.evaluate(designs))
            if len(scores) != len(designs):
                raise RuntimeError(f"the evaluator returned {len(scores)} scores for {len(designs)} designs")
        except Exception as exc:  # the evaluator blew up: fail the batch with the reason, carry on
            reason = f"evaluator raised {type(exc).__name__}: {' '.join(str(exc).split())}"
            for trial in trials:
                self._fail(trial, reason)
            raise ExploreError(reason) from exc
        for trial, score in zip(trials, scores):
            self._tell(trial, score)

    def _tell(self, trial: optuna.trial.Trial, score) -> None:
        trial.set_user_attr("inertia_percent", float(score.inertia_percent))
        aear = {name: float(score.aear.get(name, math.nan)) for name in self.manoeuvres}
        trial.set_user_attr("aear", {k: (v if math.isfinite(v) else None) for k, v in aear.items()})
        if not score.ok:
            reasons = "; ".join(f"{m.manoeuvre}: {m.reason}" for m in score.manoeuvres if not m.ok)
            self._fail(trial, reasons or "simulation failed")
            return
        values = [aear[name] for name in self.manoeuvres]
        if not all(math.isfinite(v) for v in values):
            self._fail(trial, f"non-finite AEAR {aear}")
            return
        self.study.tell(trial, values if len(values) > 1 else values[0])

    def _fail(self, trial: optuna.trial.Trial, reason: str) -> None:
        trial.set_user_attr("failure", reason)
        self.study.tell(trial, state=TrialState.FAIL)


__all__ = ["ExploreCounts", "ExploreError", "ExploreResult", "Explorer", "STAGE", "count_trials", "worker_id"]
