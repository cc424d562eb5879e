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


def config_fingerprint(study: Study) -> str:
    """SHA-256 of what the study's results depend on, as validated: drivetrains and manoeuvres as resolved
    (the files they name included), [solver], [scoring], [search], [stages], [robustness].  Not [study] (name,
    description, default design) nor [budget], which may change between launches (e.g. to extend a study)."""
    content = {
        "manoeuvres": [
            {"manoeuvre": _canonical(s.manoeuvre), "drivetrain": _canonical(s.drivetrain)} for s in study.manoeuvres
        ],
        "solver": _canonical(study.solver),
        "scoring": _canonical(study.scoring),
        "search": _canonical(study.search),
        "stages": _canonical(study.stages),
        "robustness": _canonical(study.robustness),
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


__all__ = ["config_fingerprint"]
