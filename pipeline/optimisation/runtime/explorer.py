"""The Explore stage: Optuna trials over the design space, scored a batch at a time.

``Explorer(optuna_study, space, budget, objective).run()`` asks a batch of
trials, builds their designs, scores them with ONE ``objective.evaluate``
call (a ``pipeline.objectives.Objective``) and tells each trial the
objective's value per manoeuvre (maximised; several manoeuvres make a
multi-objective study).  It stops when the budget is met.

Budget accounting: ``runtime.counts``.  Storage cost: with the indexed samplers ("qmc", "random") and an RDBStorage,
a batch's trials are created (parameters, constraint, heartbeat, ``worker``,
``stage``; never beyond the budget) in one transaction and finished in
another (``storage.trial_batches``); retries of dead workers' trials are
claimed in one transaction; TPE goes through Optuna's ask/suggest, and is
finished in bulk as well.  Only the exploration's trials count here: the
verify and refine trials (server.py) neither hold a slot of the budget nor are
pruned.

Faults: a lost database connection (PostgreSQL restarted) is ridden out —
each storage step is retried with backoff (``storage.faults.Reconnect``, a
status line on stderr) and a batch evaluated meanwhile is still recorded,
unless its trials were retried elsewhere in between — and any other
database error ends the run with one ``StorageError`` line.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import optuna
from optuna.trial import TrialState

from nes_text import one_line
from pipeline.objectives import Objective, ScoreAttr
from pipeline.optimisation.names import StageName, TrialAttr
from pipeline.optimisation.runtime.counts import ExploreCounts, count_trials, is_raced_out
from pipeline.optimisation.runtime.liveness import POLL_S, DeadWorkers, Presence
from pipeline.optimisation.runtime.references import (
    BEST_REFERENCES,
    ReferenceMembers,
    best_references,
    trial_numbers,
    warmup_done,
)
from pipeline.optimisation.runtime.server import Pending, outcome, simulate
from pipeline.optimisation.search.samplers import IndexedSampler, point_trial
from pipeline.optimisation.search.space import CONSTRAINT_KEY, SearchSpace
from pipeline.optimisation.settings import Budget
from storage.faults import RECONNECT_S, Reconnect
from storage.trial_batches import NewTrial, Outcome, storage_id, study_storage

STAGE = StageName.EXPLORE
MAX_CONSECUTIVE_ERRORS = 3  # evaluator exceptions in a row before the worker gives up


class ExploreError(RuntimeError):
    """The exploration cannot go on (the evaluator keeps raising)."""


#: Designs per batch during the racing warm-up: the first racing reference waits for all of the warm-up, so
#: that a worker joining the study meanwhile finds a share of it to simulate rather than waiting idle.
WARMUP_BATCH = 16


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


@dataclass
class ExploreResult:
    counts: ExploreCounts
    evaluated_here: int = 0
    elapsed_s: float = 0.0
    best: list[optuna.trial.FrozenTrial] = field(default_factory=list)


class Explorer:
    """Runs the Explore stage of one study on one worker (any number may share the study)."""

    def __init__(
        self,
        study: optuna.Study,
        space: SearchSpace,
        budget: Budget,
        objective: Objective,
        worker: str | None = None,
        batched: bool = True,
        environment: str | None = None,
        reconnect_s: float = RECONNECT_S,
        presence: Presence | None = None,
        dead_workers: DeadWorkers | None = None,
        first_batch: int | None = None,
        racing_warmup: int = 0,
    ):
        """batched=False: Optuna's per-call path for every trial (the baseline of benchmarks/bench_explore.py);
        environment: the hash of this process's environment fingerprint, recorded on its trials;
        reconnect_s: how long a lost database connection is retried before giving up;
        presence, dead_workers: the process's (serve.py), so that its Explorers beat and fail stale trials
        at most as often as one;
        first_batch: at most this many trials in the first batch (a worker joining a study: its first trials
        recorded sooner), then the budget's batch size;
        racing_warmup: with a racing objective, the designs simulated in full before racing starts
        (``runtime.references``; racing needs the batched path of an indexed sampler)."""
        self.study = study
        self.space = space
        self.budget = budget
        self.objective = objective
        self.manoeuvres = objective.manoeuvres
        self.worker = worker or worker_id()
        self.tags: dict[str, object] = {
            TrialAttr.WORKER: self.worker,
            TrialAttr.STAGE: STAGE,
            **({TrialAttr.ENVIRONMENT: environment} if environment else {}),
        }
        self._handle = study_storage(study)
        self._storage, self._heartbeat_s = self._handle.storage, self._handle.heartbeat_s
        self._batches = self._handle.batches if batched else None
        self._storage_call = Reconnect(self._handle.url, f"worker {self.worker}", reconnect_s)
        sampler = study.sampler
        self._indexed = sampler if isinstance(sampler, IndexedSampler) else None
        self._presence = (
            presence
            if batched and presence is not None
            else Presence(self._handle if batched else dataclasses.replace(self._handle, batches=None), self.worker)
        )
        self._dead_workers = dead_workers or DeadWorkers(study)
        self._share = 1
        self._first_batch = first_batch
        raced = objective.races and self._batches is not None and self._indexed is not None
        self._warmup = min(racing_warmup, budget.n_trials) if raced else 0
        self._members = ReferenceMembers(study)

    # -- bookkeeping -------------------------------------------------------

    def trials(self) -> list[optuna.trial.FrozenTrial]:
        return self.study.get_trials(deepcopy=False)

    def counts(self) -> ExploreCounts:
        if self._batches is None:
            return count_trials(self.trials())
        per_state, failure, raced = self._batches.counts((STAGE,))  # aggregate queries instead of the trials
        fail = per_state.get(TrialState.FAIL, 0)
        return ExploreCounts(
            complete=per_state.get(TrialState.COMPLETE, 0),
            failed=failure,
            running=per_state.get(TrialState.RUNNING, 0),
            waiting=per_state.get(TrialState.WAITING, 0),
            retried=fail - failure,
            pruned=per_state.get(TrialState.PRUNED, 0) - raced,
            raced_out=raced,
        )

    # -- the loop ----------------------------------------------------------

    def run(
        self,
        progress: Callable[[ExploreCounts], None] | None = None,
        wait_for_others: bool = True,
        poll_s: float | None = None,
    ) -> ExploreResult:
        """Evaluate batches until the budget is met; returns the counts and the best trials.

        wait_for_others: when every remaining slot is held by another
        worker's running trial, wait (their trials finish, or come back as
        retries if the worker died) instead of returning.
        """
        start = time.monotonic()
        evaluated = 0
        errors = 0
        poll_s = poll_s if poll_s is not None else POLL_S
        while True:
            counts = self._storage_call(self._poll)
            if progress:
                progress(counts)
            if counts.done >= self.budget.n_trials:
                if counts.waiting:
                    self._storage_call(self._prune_queued)
                break
            limit = self._limit(counts)
            slots = limit - counts.done - counts.running
            if slots <= 0:
                if not wait_for_others:
                    break
                time.sleep(poll_s)
                continue
            fair = -(-(limit - counts.done) // self._share)  # this process's share of what is left (of the warm-up)
            size = min(self.budget.batch_size, self._first_batch or self.budget.batch_size)
            if counts.done < self._warmup:
                size = min(size, WARMUP_BATCH)
            trials = self._storage_call(self._take, min(size, slots, fair), counts.waiting, limit)
            if not trials:
                continue
            self._first_batch = None
            try:
                self._evaluate(trials)
                errors = 0
            except ExploreError:
                errors += 1
                if errors >= MAX_CONSECUTIVE_ERRORS:
                    raise
            evaluated += len(trials)
        best = self._storage_call(self._best) if counts.complete else []
        return ExploreResult(counts, evaluated, time.monotonic() - start, best)

    def _limit(self, counts: ExploreCounts) -> int:
        """The trials that may hold a slot now: the budget, or the warm-up's designs until they are all done
        (then the reference of the later ones is fixed: ``runtime.references``)."""
        if not self._warmup or TrialAttr.RACED_AGAINST in self.tags:
            return self.budget.n_trials
        if counts.done < self._warmup:
            return self._warmup
        reference = self._storage_call(self._fix_reference)
        if reference is not None:
            self.tags[TrialAttr.RACED_AGAINST] = reference
        else:
            self._warmup = 0  # its best design has no member values (stored before racing): no racing
        return self.budget.n_trials

    def _fix_reference(self) -> list[int] | None:
        return best_references(warmup_done(self.trials(), self._warmup), self.space, BEST_REFERENCES)

    def _poll(self) -> ExploreCounts:
        self._dead_workers.fail()
        self._share = self._presence.share()
        return self.counts()

    def _prune_queued(self) -> None:
        """Retries still queued once the budget is met — queued after a concurrent worker had filled the slot
        their stale trial freed — are pruned, so that nothing is left waiting (with a relational storage, one
        another worker claimed meanwhile is left to it)."""
        queued = [
            storage_id(t)
            for t in self.study.get_trials(deepcopy=False, states=(TrialState.WAITING,))
            if t.user_attrs.get(TrialAttr.STAGE, STAGE) == STAGE
        ]  # not a later stage's design waiting to be run
        note = {"note": f"retry queued after the budget of {self.budget.n_trials} was met; not simulated"}
        if self._handle.batches is not None:
            self._handle.batches.prune(queued, note)
            return
        for trial_id in queued:
            try:
                self._storage.set_trial_user_attr(trial_id, "note", note["note"])
                self._storage.set_trial_state_values(trial_id, TrialState.PRUNED)
            except optuna.exceptions.UpdateFinishedTrialError:  # taken and finished by another worker meanwhile
                pass

    def _take(self, n: int, waiting: int, limit: int) -> list[Pending]:
        """The next batch: the exploration's queued retries (claimed in one transaction), else new designs in
        one transaction, else (TPE, or no relational storage) through Optuna's ask.  Retried after a lost
        connection, a take that had created trials leaves them RUNNING without a worker: their heartbeat goes
        stale and they are retried like a dead worker's.  ``limit``: the slots that may be held (``_limit``)."""
        if self._batches is not None and waiting:
            tags = {k: v for k, v in self.tags.items() if k != TrialAttr.RACED_AGAINST}  # a retry keeps its own
            return [
                Pending(
                    t.trial_id, t.number, t.params, reference=trial_numbers(t.user_attrs.get(TrialAttr.RACED_AGAINST))
                )
                for t in self._batches.claim(min(n, waiting), tags, (STAGE,))
            ]
        if self._batches is not None and self._indexed is not None:
            return self._create(n, limit)  # never beyond the limit
        asked = self._ask(n, queued=waiting > 0)
        return self._suggest(asked) if asked else []

    def _best(self) -> list[optuna.trial.FrozenTrial]:
        """The best trials (the Pareto front with several manoeuvres), best first, without deep copies."""
        if len(self.study.directions) > 1:
            return self.study.best_trials
        complete = self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        return sorted(complete, key=lambda t: float(t.values[0]), reverse=True)[:1]

    def _new_trial(self, queued: bool) -> optuna.trial.Trial:
        """study.ask(), which first pops queued retries; without any, a new trial directly (ask() would
        query the queue for every trial, the main storage cost of a batch)."""
        if queued:
            with warnings.catch_warnings():  # "heartbeat is supposed to be used with Study.optimize"
                warnings.simplefilter("ignore", UserWarning)
                return self.study.ask()
        trial_id = self._storage.create_new_trial(self._handle.study_id)
        return optuna.Trial(self.study, trial_id)

    def _ask(self, n: int, queued: bool = False) -> list[optuna.trial.Trial]:
        asked = []
        for _ in range(n):
            trial = self._new_trial(queued)
            if self._heartbeat_s:
                self._storage.record_heartbeat(storage_id(trial))
            asked.append(trial)
        keep = self._within_budget(asked)
        for trial in asked:
            if trial not in keep:
                trial.set_user_attr(
                    "note", f"asked beyond the budget of {self.budget.n_trials} by a concurrent worker; not simulated"
                )
                self.study.tell(trial, state=TrialState.PRUNED)
        for trial in keep:
            for key, value in self.tags.items():
                trial.set_user_attr(key, value)
        return keep

    def _create(self, n: int, limit: int) -> list[Pending]:
        """A batch of new trials in one transaction, no more than ``limit`` holding a slot: parameters (point n
        of the indexed sampler, through SearchSpace: what trial.suggest would give), constraint, worker, stage,
        index, the reference of a raced design, heartbeat."""
        specs: dict[int, dict] = {}

        indexed, batches = self._indexed, self._batches
        assert indexed is not None and batches is not None, "the batched path: an indexed sampler, an RDB storage"

        def make(index: int) -> NewTrial:
            point = point_trial(indexed, index)
            params = self.space.suggest(point)
            specs[index] = params
            return NewTrial(
                params,
                point.distributions,
                {**self.tags, TrialAttr.INDEX: index},
                {f"constraints:{CONSTRAINT_KEY}": self.space.constraint(params)},
            )

        created = batches.create(make, n, limit)
        reference = trial_numbers(self.tags.get(TrialAttr.RACED_AGAINST))
        return [
            Pending(t.trial_id, t.number, params, reference=reference) for t, params in zip(created, specs.values())
        ]

    def _suggest(self, trials: list[optuna.trial.Trial]) -> list[Pending]:
        """Optuna's path (TPE, queued retries): suggest on each trial, record its constraint."""
        pending = []
        for trial in trials:
            params = self.space.suggest(trial)
            with warnings.catch_warnings():  # a retried trial has its constraint already (Optuna warns)
                warnings.simplefilter("ignore")
                trial.set_constraint(CONSTRAINT_KEY, self.space.constraint(params))
            pending.append(Pending(storage_id(trial), trial.number, params))
        return pending

    def _reference_members(self, numbers: list[int] | None):
        return self._storage_call(self._members, numbers)

    def _beat(self, trial_ids: list[int]) -> None:
        if self._batches is not None:
            self._batches.beat(trial_ids)
        else:
            for trial_id in trial_ids:
                self._storage.record_heartbeat(trial_id)

    def _within_budget(self, asked: list[optuna.trial.Trial]) -> list[optuna.trial.Trial]:
        """The asked trials that hold one of the budget's slots (retries first, then by number)."""
        live = [
            t
            for t in self.trials()
            if t.user_attrs.get(TrialAttr.STAGE, STAGE) == STAGE
            and (
                t.state in (TrialState.RUNNING, TrialState.WAITING, TrialState.COMPLETE)
                or (t.state == TrialState.FAIL and ScoreAttr.FAILURE in t.user_attrs)
                or is_raced_out(t)
            )
        ]
        live.sort(key=lambda t: ("failed_trial" not in t.system_attrs, t.number))
        holding = {t.number for t in live[: self.budget.n_trials]}
        return [t for t in asked if t.number in holding]

    def _evaluate(self, trials: list[Pending]) -> None:
        try:
            scores = simulate(
                self.objective, self.space, trials, self._beat, self._heartbeat_s, self._reference_members
            )
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the batch given back (failed, copies queued) at once
            if self._handle.batches is not None:
                self._storage_call(self._handle.batches.requeue, [t.trial_id for t in trials])
            raise
        except Exception as exc:  # the evaluator blew up: fail the batch with the reason, carry on
            reason = f"evaluator raised {type(exc).__name__}: {one_line(exc)}"
            self._finish([Outcome(t.trial_id, TrialState.FAIL, None, {ScoreAttr.FAILURE: reason}) for t in trials])
            raise ExploreError(reason) from exc
        self._finish([outcome(t.trial_id, score, self.manoeuvres) for t, score in zip(trials, scores)])

    def _finish(self, outcomes: list[Outcome]) -> None:
        """Values, attributes and states of the batch: one transaction, or Optuna's calls without one."""
        self._storage_call(self._finish_now, outcomes)

    def _finish_now(self, outcomes: list[Outcome]) -> None:
        if self._batches is not None:
            self._batches.finish(outcomes)  # trials failed meanwhile as stale are left to their retry
            return
        for o in outcomes:
            try:
                for key, value in o.user_attrs.items():
                    self._storage.set_trial_user_attr(o.trial_id, key, value)
                for step, value in o.intermediate.items():
                    self._storage.set_trial_intermediate_value(o.trial_id, step, value)
                self._storage.set_trial_state_values(o.trial_id, o.state, o.values)
            except optuna.exceptions.UpdateFinishedTrialError:
                pass


__all__ = ["ExploreError", "ExploreResult", "Explorer", "worker_id"]
