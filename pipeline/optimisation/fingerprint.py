"""A study's configuration fingerprint: what its stored results depend on."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from pipeline.config import Study


def _canonical(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return {"sha256": hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest(), "shape": value.shape}
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return value


#: [robustness] keys left out of the fingerprint of a study that does not race (racing off, too few members, several
#: manoeuvres), so that such a study has the fingerprint it had before racing existed.
RACING_KEYS = ("racing", "racing_warmup", "racing_p")


def config_fingerprint(study: Study) -> str:
    """SHA-256 of what the study's results depend on, as validated: drivetrains and manoeuvres as resolved
    (the files they name included), [solver], [scoring], [search], [stages], [robustness] (its racing keys only
    where the study races).  Not [study] (name, description, default design) nor [budget], which may change between
    launches (e.g. to extend a study)."""
    robustness = _canonical(study.robustness)
    if not (study.robustness.races and len(study.manoeuvres) == 1):
        robustness = {k: v for k, v in robustness.items() if k not in RACING_KEYS}
    content = {
        "manoeuvres": [
            {"manoeuvre": _canonical(s.manoeuvre), "drivetrain": _canonical(s.drivetrain)} for s in study.manoeuvres
        ],
        "solver": _canonical(study.solver),
        "scoring": _canonical(study.scoring),
        "search": _canonical(study.search),
        "stages": _canonical(study.stages),
        "robustness": robustness,
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


def unraced_fingerprint(study: Study) -> str:
    """The fingerprint of the same study with racing off: that of a study stored before racing existed, which
    goes on unraced (its trials have no member values to race against)."""
    return config_fingerprint(
        dataclasses.replace(study, robustness=dataclasses.replace(study.robustness, racing=False))
    )


def as_stored(study: Study, stored: str) -> Study | None:
    """The configuration a study with fingerprint ``stored`` runs with: ``study`` itself, or with racing off when
    the study was stored without racing (it goes on as it began, never half raced); None when it is another."""
    if config_fingerprint(study) == stored:
        return study
    if unraced_fingerprint(study) == stored:
        return dataclasses.replace(study, robustness=dataclasses.replace(study.robustness, racing=False))
    return None


__all__ = ["RACING_KEYS", "as_stored", "config_fingerprint", "unraced_fingerprint"]
