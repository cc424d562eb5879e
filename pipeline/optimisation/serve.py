"""Serving a study's waiting trials: claim a batch, simulate it, record it — in any process.

The Verify and Refine stages hand their designs to the storage as WAITING
trials (``TrialBatches.enqueue``, user attributes ``stage``, ``iteration``,
``step``, ``predicted``, ``index``); any process serving the study — the
launcher waiting for its stage, or ``nes worker`` — claims up to a batch of
them (``TrialBatches.claim``: one transaction, ``FOR UPDATE SKIP LOCKED`` on
PostgreSQL, so a trial is taken by one process only), scores it with ONE
``objective.evaluate`` call while beating the trials' heartbeat, and
finishes it in one transaction (``pipeline.objectives.trial_record``, as the
exploration).  A dead server's trials are failed after the heartbeat grace
and copied as WAITING trials (``TrialBatches.fail_stale``), which the next
claim takes.  An evaluator that raises gives its batch back the same way
(failed, copied) and ends the serving process with a ``VerifyError``.

``serve_study`` is what ``nes worker`` runs: explore while the exploration's
budget is not met, then the later stages' waiting trials, polling (every
``POLL_S``) while the launcher fits and searches, until the study's export
is done (or ``max_idle_s`` without work).
"""

from __future__ import annotations

import os
import socket
import threading
from contextlib import nullcontext
import time
import warnings
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Callable, Sequence

import numpy as np
import optuna
from optuna.trial import TrialState

from nes_text import one_line
from pipeline.objectives import Objective, trial_record
from pipeline.optimisation.space import SearchSpace
from storage import is_done
from storage.faults import RECONNECT_S, Reconnect
from storage.trial_batches import Outcome, study_storage

#: the stages whose trials are enqueued and served (the exploration creates its own, see explore.py)
SERVED = ("verify", "refine")
POLL_S = 0.1  # s between looks at the storage while other processes hold the work
PRESENCE_S = 1.0  # s between a process's beats among the study's servers
#: Designs of a worker's first exploration batch: its first trials are recorded within seconds of its start (16
#: designs and their robust members fill the lockstep groups of 16 as a full batch does), later batches full.
FIRST_BATCH = 16


def dead_here(worker: str) -> bool:
    """The process ``worker`` (host:pid) ran on this host and is gone (a zombie still counts as alive)."""
    host, _, pid = worker.rpartition(":")
    if host != socket.gethostname() or not pid.isdigit() or int(pid) == os.getpid():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


class Paced:
    """Whether ``interval_s`` s of ``clock`` have passed since the last ``mark()``: the polled steps that take the
    study's lock run at most that often, however often a loop asks."""

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic):
        self.interval_s, self.clock, self._at = float(interval_s), clock, -np.inf

    def due(self) -> bool:
        return self.clock() - self._at >= self.interval_s

    def mark(self) -> None:
        self._at = self.clock()


class Presence:
    """This process among those running the study's trials (``TrialBatches.present``): its beat, at most every
    ``PRESENCE_S``, and how many there are (silent for more than three heartbeat graces: gone)."""

    def __init__(self, handle, worker: str, clock: Callable[[], float] = time.monotonic):
        self.batches, self.worker = handle.batches, worker
        self.window_s = 3 * float(handle.grace_s or 20.0)
        self.pace, self._n = Paced(PRESENCE_S, clock), 1

    def share(self) -> int:
        if self.batches is None:
            return 1
        if self.pace.due():
            self._n = self.batches.present(self.worker, self.window_s, dead_here)
            self.pace.mark()
        return self._n

    def leave(self) -> None:
        if self.batches is not None:
            self.batches.absent(self.worker)


class VerifyError(RuntimeError):
    """The evaluator raised on a batch of enqueued designs (given back for another try; a relaunch resumes)."""


@dataclass
class Pending:
    """A trial being evaluated: its storage id, number, parameters and design name."""

    trial_id: int
    number: int
    params: dict
    name: str = ""


class Heartbeat:
    """Records the heartbeat of a batch's trials every interval while it is evaluated."""

    def __init__(self, beat: Callable[[list[int]], None], trial_ids: list[int], interval_s: float):
        self.beat, self.trial_ids, self.interval_s = beat, trial_ids, interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True)

    def _beat(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.beat(self.trial_ids)
            except Exception:  # a missed beat is harmless; the next one retries
                pass

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def simulate(objective: Objective, space: SearchSpace, trials: Sequence[Pending],
             beat: Callable[[list[int]], None], heartbeat_s: float | None) -> list:
    """The scores of a batch (ONE ``objective.evaluate`` call), its trials' heartbeat recorded meanwhile;
    raises what the evaluator raises, or RuntimeError on a wrong number of scores."""
    designs = [space.design(t.params, name=t.name or f"trial {t.number}") for t in trials]
    with Heartbeat(beat, [t.trial_id for t in trials], heartbeat_s) if heartbeat_s else nullcontext():
        scores = list(objective.evaluate(designs))
    if len(scores) != len(designs):
        raise RuntimeError(f"the objective returned {len(scores)} scores for {len(designs)} designs")
    return scores


def outcome(trial_id: int, score, manoeuvres: Sequence[str]) -> Outcome:
    """A simulated trial's outcome: COMPLETE with its values, or FAIL with ``failure`` (``trial_record``)."""
    record = trial_record(score, manoeuvres)
    return Outcome(trial_id, TrialState.COMPLETE if record.ok else TrialState.FAIL, record.values, record.user_attrs)


def fail_dead_workers(study: optuna.Study, handle) -> None:
    """Fail trials whose worker stopped beating, or died before its first beat, and queue their copies."""
    if not handle.heartbeat_s:
        return
    if handle.batches is not None:  # failed and copied in one transaction (storage.trial_batches)
        cutoff_utc = datetime.now(timezone.utc).replace(tzinfo=None) - timedelta(seconds=handle.grace_s)
        handle.batches.fail_stale(handle.grace_s, cutoff_utc)
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


class DeadWorkers:
    """``fail_dead_workers`` at most once a heartbeat interval, as it takes the study's lock: one per process,
    shared by its Server and every Explorer it makes (``nes worker`` makes an Explorer at each look)."""

    def __init__(self, study: optuna.Study, clock: Callable[[], float] = time.monotonic):
        self.study, self.handle = study, study_storage(study)
        self.pace = Paced(float(self.handle.heartbeat_s or 0.0), clock)

    def fail(self) -> None:
        if self.pace.due():
            fail_dead_workers(self.study, self.handle)
            self.pace.mark()


class Server:
    """Claims, simulates and records the WAITING trials of the served stages (one process; ``presence`` and
    ``dead_workers``: the process's, when it has them already)."""

    def __init__(self, study: optuna.Study, space: SearchSpace, objective: Objective, worker: str,
                 environment: str | None = None, reconnect_s: float = RECONNECT_S,
                 presence: Presence | None = None, dead_workers: DeadWorkers | None = None):
        self.study, self.space, self.objective = study, space, objective
        self.handle = study_storage(study)
        if self.handle.batches is None:
            raise ValueError("enqueued trials need a relational storage (SQLite or PostgreSQL)")
        self.batches = self.handle.batches
        self.tags = {"worker": worker, **({"environment": environment} if environment else {})}
        self._call = Reconnect(self.handle.url, f"worker {worker}", reconnect_s)
        self.presence = presence or Presence(self.handle, worker)
        self.dead_workers = dead_workers or DeadWorkers(study)
        self.served: dict[str, int] = {}

    def enqueue(self, specs, once) -> None:
        """``TrialBatches.enqueue``, a lost connection ridden out as every other storage step."""
        self._call(self.batches.enqueue, specs, once)

    def fail_dead_workers(self) -> None:
        """``DeadWorkers.fail``, a lost connection ridden out as every other storage step."""
        self._call(self.dead_workers.fail)

    def in_flight(self, stages: Sequence[str]) -> int:
        """The trials of ``stages`` waiting or running."""
        per_state, _failure = self._call(self.batches.counts, stages)
        return per_state.get(TrialState.WAITING, 0) + per_state.get(TrialState.RUNNING, 0)

    def serve_batch(self, n: int, stages: Sequence[str] = SERVED) -> int:
        """Claim up to ``n`` waiting trials of ``stages`` (a fair share of them among the processes running the
        study's trials), simulate and record them; returns how many (0: none waited)."""
        share = self._call(self.presence.share)
        claimed = self._call(self.batches.claim, n, self.tags, stages, share)
        if not claimed:
            return 0
        trials = [Pending(t.trial_id, t.number, t.params, f"{t.user_attrs.get('stage', 'explore')} trial {t.number}")
                  for t in claimed]
        try:
            scores = simulate(self.objective, self.space, trials, self.batches.beat, self.handle.heartbeat_s)
        except Exception as exc:
            self._call(self.batches.requeue, [t.trial_id for t in trials])
            raise VerifyError(f"evaluator raised {type(exc).__name__}: {one_line(exc)} (its designs are queued "
                              f"again)") from exc
        manoeuvres = self.objective.manoeuvres
        self._call(self.batches.finish, [outcome(t.trial_id, s, manoeuvres) for t, s in zip(trials, scores)])
        for t in claimed:
            stage = t.user_attrs.get("stage", "explore")
            self.served[stage] = self.served.get(stage, 0) + 1
        return len(claimed)

    def serve_until_done(self, stages: Sequence[str], batch_size: int, progress: Callable[[int], None] | None = None,
                         poll_s: float = POLL_S) -> None:
        """Serve the waiting trials of ``stages`` until none is waiting or running (other processes' included:
        polled every ``poll_s``, dead ones' trials failed and copied after the grace); ``progress(n)`` gets
        the number in flight."""
        while True:
            self.fail_dead_workers()
            if self.serve_batch(batch_size, stages):
                continue
            left = self.in_flight(stages)
            if progress:
                progress(left)
            if not left:
                return
            time.sleep(poll_s)


def serve_study(study, objective: Objective, say: Callable[[str], None], max_idle_s: float | None = None,
                poll_s: float = POLL_S, take_over: Callable[[], bool] | None = None) -> tuple[str, Server]:
    """``nes worker``: explore while the exploration's budget is not met, then run the later stages' waiting
    trials; between them poll, saying (``say``) where the study stands whenever that changes.  Returns
    ("done", ...) once the export is done, ("idle", ...) after ``max_idle_s`` s without work, ("launch", ...)
    when ``take_over()`` (asked while nothing waits) took the launcher's lock."""
    from pipeline.optimisation.export import STAGE as EXPORT
    from pipeline.optimisation.explore import STAGE as EXPLORE

    server = Server(study.optuna_study, study.space, objective, study.worker, study.environment_hash,
                    presence=study.presence, dead_workers=study.dead_workers)
    repository, last, idle_since = study.repository, None, time.monotonic()
    while True:
        if server.serve_batch(study.budget.batch_size):  # the later stages' trials first: the launcher waits
            idle_since = time.monotonic()
            continue
        if is_done(repository.stage(study.name, EXPORT)):
            return "done", server
        explore = repository.stage(study.name, EXPLORE)
        target = study.explore_target()
        if not is_done(explore) or explore.payload.get("n_trials") != target:
            first = None if server.served.get(EXPLORE) else FIRST_BATCH
            result = study.explore(objective, wait_for_others=False, n_trials=target, first_batch=first)
            if result.evaluated_here:
                server.served[EXPLORE] = server.served.get(EXPLORE, 0) + result.evaluated_here
                idle_since = time.monotonic()
                continue
        server.fail_dead_workers()
        current = repository.stage(study.name)
        where = ("not started" if current is None else f"{current.stage} {current.state}"
                 + ("" if current.iteration is None else f" (iteration {current.iteration})"))
        if where != last:
            say(f"worker {server.tags['worker']}: nothing waiting; study {study.name} at {where}")
            last = where
        if max_idle_s is not None and time.monotonic() - idle_since >= max_idle_s:
            return "idle", server
        if take_over is not None and take_over():
            return "launch", server
        time.sleep(poll_s)


__all__ = ["DeadWorkers", "Heartbeat", "POLL_S", "Paced", "Pending", "Presence", "SERVED", "Server", "VerifyError", "dead_here",
           "fail_dead_workers", "outcome", "serve_study", "simulate"]
