"""Optuna's RDBStorage for a storage URL, with heartbeats so killed workers' trials are retried.

A trial left RUNNING by a process that died (SIGKILL included) stops
beating; after ``grace_period_s`` it is failed and a copy with the same
parameters is queued (``RetryHeartbeatStaleTrialCallback``, without a limit),
so the design is evaluated by the next worker that asks.
"""

from __future__ import annotations

import time
import warnings

import optuna
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from sqlalchemy.exc import SQLAlchemyError

from nes_text import one_line
from storage.urls import (
    StorageError,
    add_sqlite_pragmas,
    create_engine,
    describe,
    engine_kwargs,
    parse_url,
    redact,
    schema_lock,
)

HEARTBEAT_INTERVAL_S = 5
GRACE_PERIOD_S = 20
CREATE_ATTEMPTS = 5  # opening a new SQLite file concurrently (see optuna_storage)
#: Retries of a trial whose process died: none is refused, since giving a design up (and so exploring another)
#: would make the export depend on how often the study was killed (docs/reproducibility.md).
MAX_RETRY = None


def optuna_storage(
    url: str,
    heartbeat_interval_s: int = HEARTBEAT_INTERVAL_S,
    grace_period_s: int = GRACE_PERIOD_S,
    max_retry: int | None = MAX_RETRY,
) -> RDBStorage:
    """RDBStorage for ``url`` (validated and reachable, else StorageError), heartbeats enabled."""
    parsed = parse_url(url)
    engine = create_engine(parsed)  # reachability, and SQLite's WAL journal mode (persistent) set before Optuna
    kwargs = engine_kwargs(parsed)
    try:
        for attempt in range(CREATE_ATTEMPTS):
            try:
                with warnings.catch_warnings(), schema_lock(engine):  # Optuna creates its tables: one at a time
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    storage = RDBStorage(
                        parsed.render_as_string(hide_password=False),
                        engine_kwargs=kwargs,
                        heartbeat_interval=int(heartbeat_interval_s),
                        grace_period=int(grace_period_s),
                        heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry),
                    )
                break
            except (SQLAlchemyError, optuna.exceptions.StorageInternalError):
                # SQLite has no advisory lock: workers opening a new file at once race to create the
                # tables and record the schema version ("table ... already exists", "UNIQUE constraint
                # failed: alembic_version"); the loser retries and opens what the winner made
                if engine.dialect.name != "sqlite" or attempt == CREATE_ATTEMPTS - 1:
                    raise
                time.sleep(0.2 * (attempt + 1))
    except (SQLAlchemyError, optuna.exceptions.StorageInternalError) as exc:
        raise StorageError(f"cannot open Optuna storage at {redact(parsed)}: {describe(exc, parsed)}") from None
    except RuntimeError as exc:  # Optuna's schema-version check
        raise StorageError(f"Optuna storage at {redact(parsed)}: {one_line(exc)}") from None
    finally:
        engine.dispose()
    add_sqlite_pragmas(storage.engine)
    storage.engine.dispose()  # connections made from now on get the pragmas
    return storage


__all__ = ["GRACE_PERIOD_S", "HEARTBEAT_INTERVAL_S", "MAX_RETRY", "optuna_storage"]
