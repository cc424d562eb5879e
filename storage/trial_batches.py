"""A batch of Optuna trials created and finished in ONE transaction each (the Explore stage's storage path).

Optuna's own calls write a trial attribute, parameter or state per
transaction and re-read the trial around most of them: many transactions
and reads per trial of the exploration (docs/benchmarks.md, "Exploration
throughput", measures their cost).  ``TrialBatches`` writes the same rows of
Optuna's schema (so Optuna, its CLI, optuna-dashboard and ``nes query``
read them unchanged) a batch at a time:

- ``create``: under the study's lock, count the trials that hold a slot of
  the budget and create at most the free slots' worth of RUNNING trials,
  numbered as Optuna numbers them, each with its heartbeat, parameters,
  constraint and user attributes — trials are never created beyond the
  budget, so concurrent workers need no pruning;
- ``finish``: values, user attributes and state of a batch of trials
  (trials no longer RUNNING — failed as stale by another worker — are
  left alone and reported);
- ``beat``: the heartbeats of a batch in one statement;
- ``enqueue``: the designs of a later stage (verify, refine) as WAITING trials, in one transaction;
- ``claim``: up to n WAITING trials of the given stages set RUNNING for one worker (heartbeat, ``worker``
  attribute) in one transaction — on PostgreSQL with ``FOR UPDATE SKIP LOCKED``, so concurrent claims
  never take the same trial and do not wait for each other;
- ``take_launch``/``release_launch``: the study's launcher lock (a study system attribute with its
  holder's last beat), so that one process runs the stages and another takes over after the grace;
- ``present``/``absent``: the processes running the study's trials (study system attributes with their
  last beat), so that a claim takes its share of a stage's trials rather than all of a small stage;
- ``prune``: queued trials no longer needed pruned, those still WAITING only (not one claimed meanwhile);
- ``requeue``: a batch failed (not by its simulation) and copied as WAITING trials, as ``fail_stale`` does
  for a dead worker's;
- ``fail_stale``: the trials of dead workers failed and each one's retry
  copy queued (as Optuna's ``RetryHeartbeatStaleTrialCallback`` makes it)
  in ONE transaction.  Optuna fails every stale trial first and queues the
  copies after, so a process killed, or a connection lost, in between
  leaves failed trials without a copy: their designs are given up and the
  study explores others (docs/reproducibility.md).

Every transaction starts with a write on the study's row, which takes the
write lock at once (SQLite: no deferred-transaction upgrade, which WAL
cannot wait for; PostgreSQL: a row lock, as Optuna's trial creation), so
the count and the numbering are consistent among any number of workers.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

from optuna.distributions import BaseDistribution, distribution_to_json, json_to_distribution
from optuna.storages._rdb import models  # Optuna's schema
from optuna.trial import TrialState
from sqlalchemy import URL, Table, and_, delete, exists, func, insert, or_, select, update

_T = models.TrialModel.__table__
_PARAMS = models.TrialParamModel.__table__
_VALUES = models.TrialValueModel.__table__
_USER = models.TrialUserAttributeModel.__table__
_SYSTEM = models.TrialSystemAttributeModel.__table__
_BEATS = models.TrialHeartbeatModel.__table__
_STEPS = models.TrialIntermediateValueModel.__table__
_STUDIES = models.StudyModel.__table__
_STUDY_SYSTEM = models.StudySystemAttributeModel.__table__
LAUNCHER_KEY = "nes:launcher"  # study system attribute: the process running the stages and its last beat
SERVER_KEY = "nes:server:"  # study system attributes nes:server:HOST:PID: a process running trials, its last beat
RETRY_KEY = "failed_trial"  # system attribute of Optuna's RetryFailedTrialCallback copies: the trial they retry
FAILURE_KEY = "failure"  # user attribute of a trial failed by its simulation (a dead worker's has none)
RACED_KEY = "raced_out"  # user attribute of a PRUNED trial stopped by the racing rule (it holds a budget slot)
STAGE_KEY = "stage"  # user attribute: the stage that made the trial (none: the exploration's)
EXPLORE = "explore"


def in_stages(stages: Sequence[str]):
    """SQL condition on the trials table: the trial belongs to one of ``stages`` (user attribute ``stage``;
    a trial without one is the exploration's, as Optuna's own ask path makes it before tagging it)."""
    tagged = exists().where(_USER.c.trial_id == _T.c.trial_id, _USER.c.key == STAGE_KEY)
    member = exists().where(
        _USER.c.trial_id == _T.c.trial_id,
        _USER.c.key == STAGE_KEY,
        _USER.c.value_json.in_([json.dumps(s) for s in stages]),
    )
    return or_(member, ~tagged) if EXPLORE in stages else member


def _has(key: str, value: object):
    """SQL condition: the trial's user attribute ``key`` is ``value`` (None: it has none)."""
    if value is None:
        return ~exists().where(_USER.c.trial_id == _T.c.trial_id, _USER.c.key == key)
    return exists().where(
        _USER.c.trial_id == _T.c.trial_id, _USER.c.key == key, _USER.c.value_json == json.dumps(value)
    )


@dataclass
class NewTrial:
    """What a created trial gets: parameters (external values) with their distributions, attributes."""

    params: Mapping[str, float]
    distributions: Mapping[str, BaseDistribution]
    user_attrs: Mapping[str, object] = field(default_factory=dict)
    system_attrs: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class CreatedTrial:
    trial_id: int
    number: int


@dataclass(frozen=True)
class ClaimedTrial:
    """A WAITING trial taken to run: its parameters (external values) and user attributes."""

    trial_id: int
    number: int
    params: dict
    user_attrs: dict


@dataclass
class Outcome:
    """A finished trial: COMPLETE with values, PRUNED (with the values so far) or FAIL; user attributes and
    intermediate values ({step: value}) set with it."""

    trial_id: int
    state: TrialState
    values: Sequence[float] | None = None
    user_attrs: Mapping[str, object] = field(default_factory=dict)
    intermediate: Mapping[int, float] = field(default_factory=dict)


@dataclass(frozen=True)
class StudyStorage:
    """What the Explore stage uses of an Optuna study's storage, reached through Optuna's private attributes
    here only: the storage (its public API), the study's id, its heartbeat interval and grace period (s; None
    without heartbeats), ``batches`` and the database's ``url`` (None unless relational)."""

    storage: Any  # an Optuna BaseStorage; with heartbeats also a BaseHeartbeat (record_heartbeat)
    study_id: int
    heartbeat_s: float | None
    grace_s: float | None
    batches: TrialBatches | None
    url: URL | None = None


def study_storage(study) -> StudyStorage:
    """The storage of an ``optuna.Study`` (the one place this project reads Optuna's private attributes)."""
    storage = study._storage
    backend = getattr(storage, "_backend", storage)
    heartbeat = storage.get_heartbeat_interval() if hasattr(storage, "get_heartbeat_interval") else None
    grace = (getattr(backend, "grace_period", None) or 2 * heartbeat) if heartbeat else None
    batches = TrialBatches(storage, study._study_id) if hasattr(backend, "engine") else None
    url = backend.engine.url if batches is not None else None
    return StudyStorage(storage, study._study_id, heartbeat, grace, batches, url)


def storage_id(trial) -> int:
    """The storage id of an Optuna trial (``Trial`` or ``FrozenTrial``), which Optuna keeps private."""
    return trial._trial_id


def _set_user_attrs(c, ids: Sequence[int], user_attrs: Mapping[str, object]) -> None:
    """The same user attributes on every trial of ``ids`` (replacing those of the same keys), within ``c``."""
    if user_attrs:
        c.execute(delete(_USER).where(_USER.c.trial_id.in_(list(ids)), _USER.c.key.in_(list(user_attrs))))
        c.execute(
            insert(_USER),
            [{"trial_id": i, "key": k, "value_json": json.dumps(v)} for i in ids for k, v in user_attrs.items()],
        )


def _utc_now() -> datetime:
    return datetime.now(UTC).replace(tzinfo=None)  # Optuna stores naive UTC


def _read_trials(c, ids: list[int]) -> tuple[dict[int, dict[str, object]], dict[int, dict[str, object]]]:
    """The parameters (external values) and user attributes of the trials ``ids``, per trial id."""
    params: dict[int, dict[str, object]] = {i: {} for i in ids}
    attrs: dict[int, dict[str, object]] = {i: {} for i in ids}
    columns = (_PARAMS.c.trial_id, _PARAMS.c.param_name, _PARAMS.c.param_value, _PARAMS.c.distribution_json)
    for trial_id, name, value, distribution in c.execute(select(*columns).where(_PARAMS.c.trial_id.in_(ids))):
        params[trial_id][name] = json_to_distribution(distribution).to_external_repr(value)
    user = select(_USER.c.trial_id, _USER.c.key, _USER.c.value_json).where(_USER.c.trial_id.in_(ids))
    for trial_id, key, value in c.execute(user):
        attrs[trial_id][key] = json.loads(value)
    return params, attrs


def _write_outcomes(c, outcomes: Sequence[Outcome]) -> None:
    """The outcomes' user attributes, values and intermediate values, replacing any stored under the same keys."""
    ids = [o.trial_id for o in outcomes]
    keys = sorted({k for o in outcomes for k in o.user_attrs})
    if keys:
        c.execute(delete(_USER).where(_USER.c.trial_id.in_(ids), _USER.c.key.in_(keys)))
        rows = [
            {"trial_id": o.trial_id, "key": k, "value_json": json.dumps(v)}
            for o in outcomes
            for k, v in o.user_attrs.items()
        ]
        c.execute(insert(_USER), rows)
    values = []
    for o in outcomes:
        for objective, v in enumerate(o.values or ()):
            stored, kind = models.TrialValueModel.value_to_stored_repr(float(v))
            values.append({"trial_id": o.trial_id, "objective": objective, "value": stored, "value_type": kind})
    if values:
        c.execute(delete(_VALUES).where(_VALUES.c.trial_id.in_(ids)))
        c.execute(insert(_VALUES), values)
    steps = []
    for o in outcomes:
        for step, v in o.intermediate.items():
            step_value, step_kind = models.TrialIntermediateValueModel.intermediate_value_to_stored_repr(float(v))
            steps.append(
                {
                    "trial_id": o.trial_id,
                    "step": int(step),
                    "intermediate_value": step_value,
                    "intermediate_value_type": step_kind,
                }
            )
    if steps:
        c.execute(delete(_STEPS).where(_STEPS.c.trial_id.in_(ids)))
        c.execute(insert(_STEPS), steps)


class TrialBatches:
    """Batched writes to the Optuna trials of one study in an RDBStorage (or Optuna's cached wrapper of one)."""

    def __init__(self, storage, study_id: int):
        self.backend = getattr(storage, "_backend", storage)
        self.engine = self.backend.engine
        self.study_id = int(study_id)

    def _lock(self, connection) -> None:
        connection.execute(
            update(_STUDIES).where(_STUDIES.c.study_id == self.study_id).values(study_name=_STUDIES.c.study_name)
        )

    def holding(self, connection) -> int:
        """Trials holding a slot of the exploration's budget: its running, queued, complete, raced out, or failed
        by their simulation (the later stages' trials never count)."""
        failure = exists().where(_USER.c.trial_id == _T.c.trial_id, _USER.c.key == FAILURE_KEY)
        raced = exists().where(_USER.c.trial_id == _T.c.trial_id, _USER.c.key == RACED_KEY)
        return connection.scalar(
            select(func.count())
            .select_from(_T)
            .where(
                _T.c.study_id == self.study_id,
                in_stages((EXPLORE,)),
                or_(
                    _T.c.state.in_([TrialState.RUNNING, TrialState.WAITING, TrialState.COMPLETE]),
                    and_(_T.c.state == TrialState.FAIL, failure),
                    and_(_T.c.state == TrialState.PRUNED, raced),
                ),
            )
        )

    def counts(self, stages: Sequence[str] = (EXPLORE,)) -> tuple[dict[TrialState, int], int, int]:
        """The trials of ``stages`` per state, how many FAIL ones carry a ``failure`` and how many PRUNED ones
        were raced out (one query each)."""
        mine = and_(_T.c.study_id == self.study_id, in_stages(stages))
        with self.engine.connect() as c:
            per_state = {
                TrialState[s] if isinstance(s, str) else s: n
                for s, n in c.execute(select(_T.c.state, func.count()).where(mine).group_by(_T.c.state))
            }
            failure, raced = (
                c.scalar(
                    select(func.count())
                    .select_from(_T)
                    .where(
                        mine, _T.c.state == state, exists().where(_USER.c.trial_id == _T.c.trial_id, _USER.c.key == key)
                    )
                )
                for state, key in ((TrialState.FAIL, FAILURE_KEY), (TrialState.PRUNED, RACED_KEY))
            )
        return per_state, int(failure or 0), int(raced or 0)

    def fail_stale(self, grace_s: float, started_before: datetime) -> list[int]:
        """Fail the RUNNING trials whose heartbeat is more than ``grace_s`` old (by the database's clock, as
        Optuna judges it) or that never beat and started before ``started_before`` (naive UTC; a worker
        killed right after creating them), and queue a WAITING copy of each, all in one transaction;
        returns the ids failed."""
        with self.engine.begin() as c:
            self._lock(c)
            running = c.execute(
                select(_T.c.trial_id, _T.c.number, _T.c.datetime_start)
                .where(_T.c.study_id == self.study_id, _T.c.state == TrialState.RUNNING)
                .with_for_update()
            ).all()
            if not running:
                return []
            now = c.scalar(select(func.now())).replace(tzinfo=None)
            beats = dict(
                c.execute(
                    select(_BEATS.c.trial_id, _BEATS.c.heartbeat).where(
                        _BEATS.c.trial_id.in_([r.trial_id for r in running])
                    )
                ).all()
            )
            stale = [
                r
                for r in running
                if (
                    now - beats[r.trial_id] > timedelta(seconds=grace_s)
                    if beats.get(r.trial_id) is not None
                    else r.datetime_start is not None and r.datetime_start < started_before
                )
            ]
            if not stale:
                return []
            return self._fail_and_copy(c, stale)

    def requeue(self, trial_ids: Sequence[int]) -> list[int]:
        """Fail those of the trials still RUNNING (without a ``failure``: not counted as simulated) and queue a
        WAITING copy of each, in one transaction — a batch whose evaluator raised, for another try; returns
        the ids failed."""
        if not trial_ids:
            return []
        with self.engine.begin() as c:
            self._lock(c)
            running = c.execute(
                select(_T.c.trial_id, _T.c.number)
                .where(_T.c.trial_id.in_(list(trial_ids)), _T.c.state == TrialState.RUNNING)
                .with_for_update()
            ).all()
            return self._fail_and_copy(c, running) if running else []

    def prune(self, trial_ids: Sequence[int], user_attrs: Mapping[str, object]) -> list[int]:
        """Prune those of the trials still WAITING, with ``user_attrs``, in one transaction — queued retries no
        longer needed; one another process claimed meanwhile is left to it; returns the ids pruned."""
        if not trial_ids:
            return []
        with self.engine.begin() as c:
            self._lock(c)
            # the rows locked: on PostgreSQL a claim holding one (FOR UPDATE, not under the study's lock) is
            # waited for, and the row then read again is RUNNING
            ids = list(
                c.scalars(
                    select(_T.c.trial_id)
                    .where(_T.c.trial_id.in_(list(trial_ids)), _T.c.state == TrialState.WAITING)
                    .with_for_update()
                )
            )
            if not ids:
                return []
            c.execute(
                update(_T).where(_T.c.trial_id.in_(ids)).values(state=TrialState.PRUNED, datetime_complete=_utc_now())
            )
            _set_user_attrs(c, ids, user_attrs)
            return ids

    def _fail_and_copy(self, c, rows) -> list[int]:
        ids = [r.trial_id for r in rows]
        c.execute(update(_T).where(_T.c.trial_id.in_(ids)).values(state=TrialState.FAIL, datetime_complete=_utc_now()))
        self._queue_copies(c, rows)
        return ids

    def _queue_copies(self, c, failed) -> None:
        """WAITING copies of the failed trials (rows ``trial_id``, ``number``): their parameters, user and
        system attributes, with ``failed_trial`` (the first trial of the chain) and ``retry_history`` (every
        trial of it) as Optuna's retry callback writes them."""
        ids = [r.trial_id for r in failed]
        # {trial_id: [the row's columns after trial_id]}
        params: dict[int, list[tuple]] = {}
        user: dict[int, list[tuple]] = {}
        system: dict[int, list[tuple]] = {}
        for table, into, columns in (
            (_PARAMS, params, ("param_name", "param_value", "distribution_json")),
            (_USER, user, ("key", "value_json")),
            (_SYSTEM, system, ("key", "value_json")),
        ):
            for row in c.execute(
                select(table.c.trial_id, *(table.c[k] for k in columns)).where(table.c.trial_id.in_(ids))
            ):
                into.setdefault(row[0], []).append(tuple(row[1:]))
        base = c.scalar(select(func.count()).select_from(_T).where(_T.c.study_id == self.study_id))
        c.execute(
            insert(_T),
            [{"study_id": self.study_id, "number": base + k, "state": TrialState.WAITING} for k in range(len(failed))],
        )
        copies = c.scalars(
            select(_T.c.trial_id).where(_T.c.study_id == self.study_id, _T.c.number >= base).order_by(_T.c.number)
        ).all()
        rows: dict[Table, list[dict[str, object]]] = {_PARAMS: [], _USER: [], _SYSTEM: []}
        for original, copy in zip(failed, copies):
            attrs = {k: json.loads(v) for k, v in system.get(original.trial_id, [])}
            attrs = {"failed_trial": original.number, "retry_history": [], **attrs}
            attrs["retry_history"] = [*attrs["retry_history"], original.number]
            rows[_PARAMS] += [
                {"trial_id": copy, "param_name": n, "param_value": v, "distribution_json": d}
                for n, v, d in params.get(original.trial_id, [])
            ]
            rows[_USER] += [{"trial_id": copy, "key": k, "value_json": v} for k, v in user.get(original.trial_id, [])]
            rows[_SYSTEM] += [{"trial_id": copy, "key": k, "value_json": json.dumps(v)} for k, v in attrs.items()]
        for table, values in rows.items():
            if values:
                c.execute(insert(table), values)

    def create(self, make: Callable[[int], NewTrial], n: int, budget: int) -> list[CreatedTrial]:
        """Create up to ``n`` RUNNING trials, no more than the budget's free slots; ``make(index)`` gives each
        trial's NewTrial, ``index`` its place among the study's new designs: its number less the retry
        copies (system attribute ``failed_trial``) numbered before it, so that a design's place does not
        depend on how many workers died before it was asked."""
        with self.engine.begin() as c:
            self._lock(c)
            n = min(n, budget - self.holding(c))
            if n <= 0:
                return []
            copies = c.scalar(
                select(func.count())
                .select_from(_T)
                .where(
                    _T.c.study_id == self.study_id,
                    exists().where(_SYSTEM.c.trial_id == _T.c.trial_id, _SYSTEM.c.key == RETRY_KEY),
                )
            )
            created = self._insert(c, n, TrialState.RUNNING, _utc_now())
            self._write(c, created, [make(t.number - int(copies or 0)) for t in created])
            c.execute(insert(_BEATS), [{"trial_id": t.trial_id} for t in created])  # beat: the database's now
            return created

    def enqueue(self, specs: Sequence[NewTrial], once: Mapping[str, object] | None = None) -> list[CreatedTrial]:
        """The designs ``specs`` as WAITING trials (numbered after the study's last), in one transaction; none
        if a trial of the study has the user attributes ``once`` already (a value None: the attribute
        absent), so that two processes enqueueing one stage's step do it once."""
        if not specs:
            return []
        with self.engine.begin() as c:
            self._lock(c)
            if once is not None and c.scalar(
                select(func.count())
                .select_from(_T)
                .where(_T.c.study_id == self.study_id, *(_has(k, v) for k, v in once.items()))
            ):
                return []
            created = self._insert(c, len(specs), TrialState.WAITING, None)
            self._write(c, created, specs)
            return created

    def _insert(self, c, n: int, state: TrialState, start: datetime | None) -> list[CreatedTrial]:
        """n trial rows numbered as Optuna numbers them (the study's lock is held since the transaction's first
        statement, so the numbers from the count on are this transaction's)."""
        base = c.scalar(select(func.count()).select_from(_T).where(_T.c.study_id == self.study_id))
        c.execute(
            insert(_T),
            [
                {"study_id": self.study_id, "number": base + k, "state": state, "datetime_start": start}
                for k in range(n)
            ],
        )
        return [
            CreatedTrial(int(i), int(number))
            for i, number in c.execute(
                select(_T.c.trial_id, _T.c.number)
                .where(_T.c.study_id == self.study_id, _T.c.number >= base)
                .order_by(_T.c.number)
            )
        ]

    def _write(self, c, created: Sequence[CreatedTrial], specs: Sequence[NewTrial]) -> None:
        """Parameters, user and system attributes of the trials just inserted."""
        params, user, system = [], [], []
        for t, spec in zip(created, specs):
            for name, value in spec.params.items():
                distribution = spec.distributions[name]
                params.append(
                    {
                        "trial_id": t.trial_id,
                        "param_name": name,
                        "param_value": distribution.to_internal_repr(value),
                        "distribution_json": distribution_to_json(distribution),
                    }
                )
            user += [
                {"trial_id": t.trial_id, "key": k, "value_json": json.dumps(v)} for k, v in spec.user_attrs.items()
            ]
            system += [
                {"trial_id": t.trial_id, "key": k, "value_json": json.dumps(v)} for k, v in spec.system_attrs.items()
            ]
        for table, rows in ((_PARAMS, params), (_USER, user), (_SYSTEM, system)):
            if rows:
                c.execute(insert(table), rows)

    def _open(self, c, stages: Sequence[str]) -> int:
        """The trials of ``stages`` waiting or running."""
        states = _T.c.state.in_([TrialState.WAITING, TrialState.RUNNING])
        query = select(func.count()).select_from(_T).where(_T.c.study_id == self.study_id, states, in_stages(stages))
        return int(c.scalar(query) or 0)

    def claim(
        self, n: int, user_attrs: Mapping[str, object], stages: Sequence[str], share: int = 1
    ) -> list[ClaimedTrial]:
        """Take up to ``n`` WAITING trials of ``stages``, lowest numbers first — no more than a ``share``-th of
        the stages' trials waiting or running, so that ``share`` processes split them — RUNNING from now,
        with a heartbeat and ``user_attrs`` (the worker's tags), in one transaction.  A plain read first, so that
        a poll finding none waiting (an idle process's) takes no lock."""
        waiting = and_(_T.c.study_id == self.study_id, _T.c.state == TrialState.WAITING, in_stages(stages))
        with self.engine.connect() as c:
            if c.scalar(select(_T.c.trial_id).where(waiting).limit(1)) is None:
                return []
        with self.engine.begin() as c:
            if self.engine.dialect.name != "postgresql":  # SQLite: the write lock first (see the module)
                self._lock(c)
            if share > 1:
                n = min(n, max(1, -(-self._open(c, stages) // share)))
            query = select(_T.c.trial_id, _T.c.number).where(waiting).order_by(_T.c.number).limit(n)
            if self.engine.dialect.name == "postgresql":  # rows another claim holds are skipped, not waited for
                query = query.with_for_update(skip_locked=True, of=_T)
            rows = c.execute(query).all()
            if not rows:
                return []
            ids = [r.trial_id for r in rows]
            c.execute(
                update(_T).where(_T.c.trial_id.in_(ids)).values(state=TrialState.RUNNING, datetime_start=_utc_now())
            )
            c.execute(delete(_BEATS).where(_BEATS.c.trial_id.in_(ids)))
            c.execute(insert(_BEATS), [{"trial_id": i} for i in ids])
            _set_user_attrs(c, ids, user_attrs)
            params, attrs = _read_trials(c, ids)
            return [ClaimedTrial(int(r.trial_id), int(r.number), params[r.trial_id], attrs[r.trial_id]) for r in rows]

    def finish(self, outcomes: Sequence[Outcome]) -> list[int]:
        """Finish the trials that are still RUNNING (all in one transaction); returns the ids finished."""
        if not outcomes:
            return []
        ids = [o.trial_id for o in outcomes]
        with self.engine.begin() as c:
            self._lock(c)
            # the rows locked: another process's Optuna call failing one as stale (not under the study's
            # lock) waits, so a trial is either finished here or failed and copied there, never both
            running = set(
                c.scalars(
                    select(_T.c.trial_id)
                    .where(_T.c.trial_id.in_(ids), _T.c.state == TrialState.RUNNING)
                    .with_for_update()
                )
            )
            todo = [o for o in outcomes if o.trial_id in running]
            if not todo:
                return []
            done_ids = [o.trial_id for o in todo]
            _write_outcomes(c, todo)
            now = _utc_now()
            for state in {o.state for o in todo}:
                c.execute(
                    update(_T)
                    .where(
                        _T.c.trial_id.in_([o.trial_id for o in todo if o.state == state]),
                        _T.c.state == TrialState.RUNNING,
                    )
                    .values(state=state, datetime_complete=now)
                )
            return done_ids

    def take_launch(
        self, holder: str, grace_s: float, dead: Callable[[str], bool] = lambda holder: False
    ) -> tuple[str, float] | None:
        """Take, or renew, the study's launcher lock for ``holder`` (one transaction under the study's lock):
        it is free, or ``holder``'s, or its holder's beat is more than ``grace_s`` old (the database's clock),
        or ``dead(its holder)``; returns None when taken, else (the holder, the age of its beat in s)."""
        where = and_(_STUDY_SYSTEM.c.study_id == self.study_id, _STUDY_SYSTEM.c.key == LAUNCHER_KEY)
        with self.engine.begin() as c:
            self._lock(c)
            now = c.scalar(select(func.now())).replace(tzinfo=None)
            held = c.scalar(select(_STUDY_SYSTEM.c.value_json).where(where))
            if held is not None:
                other = json.loads(held)
                age = (now - datetime.fromisoformat(other["beat"])).total_seconds()
                if other["holder"] != holder and age <= grace_s and not dead(other["holder"]):
                    return other["holder"], age
                c.execute(delete(_STUDY_SYSTEM).where(where))
            c.execute(
                insert(_STUDY_SYSTEM).values(
                    study_id=self.study_id,
                    key=LAUNCHER_KEY,
                    value_json=json.dumps({"holder": holder, "beat": now.isoformat()}),
                )
            )
            return None

    def present(self, worker: str, window_s: float, dead: Callable[[str], bool] = lambda worker: False) -> int:
        """Record that ``worker`` runs the study's trials now (the database's clock) and forget those silent for
        more than ``window_s`` or ``dead``; returns how many processes run them (this one included)."""
        mine = SERVER_KEY + worker
        with self.engine.begin() as c:
            self._lock(c)
            now = c.scalar(select(func.now())).replace(tzinfo=None)
            rows = c.execute(
                select(_STUDY_SYSTEM.c.key, _STUDY_SYSTEM.c.value_json).where(
                    _STUDY_SYSTEM.c.study_id == self.study_id, _STUDY_SYSTEM.c.key.like(SERVER_KEY + "%")
                )
            ).all()
            gone = [
                k
                for k, v in rows
                if k == mine
                or dead(k[len(SERVER_KEY) :])
                or (now - datetime.fromisoformat(json.loads(v))).total_seconds() > window_s
            ]
            if gone:
                c.execute(
                    delete(_STUDY_SYSTEM).where(
                        _STUDY_SYSTEM.c.study_id == self.study_id, _STUDY_SYSTEM.c.key.in_(gone)
                    )
                )
            c.execute(
                insert(_STUDY_SYSTEM).values(study_id=self.study_id, key=mine, value_json=json.dumps(now.isoformat()))
            )
            return len(rows) - len(gone) + 1

    def absent(self, worker: str) -> None:
        """``worker`` runs no more trials."""
        with self.engine.begin() as c:
            c.execute(
                delete(_STUDY_SYSTEM).where(
                    _STUDY_SYSTEM.c.study_id == self.study_id, _STUDY_SYSTEM.c.key == SERVER_KEY + worker
                )
            )

    def release_launch(self, holder: str) -> None:
        """Free the launcher lock if ``holder`` holds it."""
        where = and_(_STUDY_SYSTEM.c.study_id == self.study_id, _STUDY_SYSTEM.c.key == LAUNCHER_KEY)
        with self.engine.begin() as c:
            self._lock(c)
            held = c.scalar(select(_STUDY_SYSTEM.c.value_json).where(where))
            if held is not None and json.loads(held)["holder"] == holder:
                c.execute(delete(_STUDY_SYSTEM).where(where))

    def beat(self, trial_ids: Sequence[int]) -> None:
        """Record the heartbeat of running trials (their rows exist: ``create`` or Optuna made them)."""
        if trial_ids:
            with self.engine.begin() as c:
                c.execute(
                    update(_BEATS).where(_BEATS.c.trial_id.in_(list(trial_ids))).values(heartbeat=func.now())
                )  # as Optuna: the database's clock


__all__ = [
    "EXPLORE",
    "LAUNCHER_KEY",
    "SERVER_KEY",
    "STAGE_KEY",
    "ClaimedTrial",
    "CreatedTrial",
    "NewTrial",
    "Outcome",
    "StudyStorage",
    "TrialBatches",
    "in_stages",
    "storage_id",
    "study_storage",
]
