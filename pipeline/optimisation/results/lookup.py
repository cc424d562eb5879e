"""Read-only lookups of stored studies (status, query, export, analysis): their configuration and optimum."""

from __future__ import annotations

import tomllib
from pathlib import Path

import optuna

from pipeline.config import ConfigError, Study, load_study
from pipeline.model.nes import Design
from pipeline.optimisation.fingerprint import as_stored
from pipeline.optimisation.results import optimum_table
from storage import StorageError, StudyRepository, optuna_storage, redact, resolve_url


def study_environments(optuna_study) -> dict:
    """A study's environment — the hash and fingerprint its creator recorded (pipeline.environment) — and the
    hashes of every process's environment that recorded one."""
    attrs = optuna_study.user_attrs
    first = attrs.get("environment")
    return {
        "hash": first,
        "fingerprint": attrs.get(f"environment:{first}"),
        "processes": sorted(k.split(":", 1)[1] for k in attrs if k.startswith("environment:")),
    }


def launch_config(info) -> Study:
    """The configuration a stored study was launched with: its file, where and as it was then."""
    path = Path(info.config_path)
    if not path.is_file():
        raise ConfigError(
            f"study {info.name!r} was launched from {path}, which this machine does not have "
            f"(the same study_configs are needed)"
        )
    config = as_stored(load_study(path), info.config_hash)
    if config is None:
        raise StorageError(
            f"study {info.name!r}: {path} (or a file it names) has changed since the study was "
            f"launched; use the launch's configuration"
        )
    return config


def exported_optimum(name: str, url: str | None = None) -> tuple[Study, Design]:
    """A finished study's launch configuration and its exported optimal design (the Table 2 it printed)."""
    url = resolve_url(url)
    repository = StudyRepository(url)
    info = repository.study(name)
    stored = repository.export(name, "json")
    if stored is None:
        raise StorageError(
            f"study {name!r} in {redact(url)} has no export yet (stage: {info.status}); "
            f"run `nes study launch` to finish its stages"
        )
    table = optimum_table.from_json(stored.content)
    nes = table["nes"]
    design = Design.from_arrays(
        [n["kn"] for n in nes], [n["Jn_percent"] for n in nes], [n["cn"] for n in nes], name=f"{name} optimum"
    )
    return launch_config(info), design


def open_existing(name: str, url: str | None = None):
    """(repository, study info, Optuna study) of a stored study, read-only use (status, query)."""
    url = resolve_url(url)
    repository = StudyRepository(url)
    info = repository.study(name)
    storage = optuna_storage(url)
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        raise StorageError(
            f"study {name!r} has no Optuna study in {redact(url)} (its exploration never started)"
        ) from None
    return repository, info, study


def manoeuvre_names(info) -> list[str]:
    """The manoeuvre names of a stored study, from its stored config text."""
    raw = tomllib.loads(info.config_text)
    return [str(m.get("name")) for m in raw.get("manoeuvre", [])]


__all__ = ["exported_optimum", "launch_config", "manoeuvre_names", "open_existing", "study_environments"]
