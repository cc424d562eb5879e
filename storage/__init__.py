"""Persistence of NES studies: storage URLs, Optuna's RDBStorage, the project's own tables.

- ``resolve_url``, ``parse_url``, ``redact``, ``create_engine``: storage URLs
  (argument > $NES_STORAGE > ``sqlite:///nes-studies.db``).
- ``optuna_storage``: Optuna's RDBStorage with heartbeats and retry of trials
  left RUNNING by dead workers.
- ``StudyRepository``: studies, their config fingerprint, stage progress.
- ``surrogate_format``: the plain-data (JSON) form of stored surrogates; any other record is refused.
- ``Reconnect``, ``fault_text``: database faults under a running study (a lost connection retried with
  backoff, anything else one line).
"""

from storage.faults import Reconnect, fault_text
from storage.optuna_storage import optuna_storage
from storage.repository import ConfigChangedError, StageInfo, StudyInfo, StudyRepository, UnknownStudyError, is_done
from storage.tables import SCHEMA_VERSION
from storage.urls import DEFAULT_URL, ENV_VAR, StorageError, create_engine, parse_url, redact, resolve_url

__all__ = [
    "ConfigChangedError",
    "DEFAULT_URL",
    "ENV_VAR",
    "Reconnect",
    "SCHEMA_VERSION",
    "StageInfo",
    "StorageError",
    "StudyInfo",
    "StudyRepository",
    "UnknownStudyError",
    "create_engine",
    "fault_text",
    "is_done",
    "optuna_storage",
    "parse_url",
    "redact",
    "resolve_url",
]
