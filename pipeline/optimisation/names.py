"""The optimisation's vocabulary, defined once: stage names and the trial attributes its stages write.

A stage's name is what the project's ``stages`` table, the trials' ``stage``
attribute, ``nes study status`` and the report show.  The trial attributes
written by the objectives themselves (``aear``, ``inertia_percent``,
``robust``, ``failure``) are the objectives' own (``pipeline.objectives``).
"""

from __future__ import annotations

import re
from enum import StrEnum


class StageName(StrEnum):
    """The study's stages, in the order a study runs them (``explore``, then the loop, then the final ones)."""

    EXPLORE = "explore"
    SURROGATE = "surrogate"
    GENETIC = "genetic"
    VERIFY = "verify"
    REFINE = "refine"
    CONFIRM = "confirm"
    EXPORT = "export"


#: The stages of one iteration of the loop, in order; then the stages after the loop.
ITERATION = (StageName.SURROGATE, StageName.GENETIC, StageName.VERIFY, StageName.REFINE)
FINAL = (StageName.CONFIRM, StageName.EXPORT)
#: The stages whose designs are simulated as trials (the report's order).
SIMULATING = (StageName.EXPLORE, StageName.VERIFY, StageName.REFINE, StageName.CONFIRM)
#: The stages whose trials are enqueued as WAITING and served by any process (the exploration asks its own).
SERVED = (StageName.VERIFY, StageName.REFINE)


class TrialAttr(StrEnum):
    """User attributes the optimisation writes on its trials."""

    STAGE = "stage"  # the StageName that made the trial
    ITERATION = "iteration"  # the loop's iteration (verify, refine)
    STEP = "step"  # the trust-region step (refine)
    INDEX = "index"  # the design's place among its stage's designs (explore, verify, refine)
    RACED_AGAINST = "raced_against"  # the trial numbers whose member-wise median a raced design is tested against
    PREDICTED = "predicted"  # the surrogate's prediction per manoeuvre (verify, refine)
    WORKER = "worker"  # host:pid of the process that simulated it
    ENVIRONMENT = "environment"  # that process's environment fingerprint hash


def column_name(text: str) -> str:
    """A manoeuvre name as part of a column name (an identifier)."""
    return re.sub(r"\W", "_", text)


def manoeuvre_columns(manoeuvres, prefix: str) -> list[str]:
    """Column names of a per-manoeuvre quantity (``value``, ``aear``): ``prefix`` alone for one manoeuvre,
    ``prefix_<name>`` each for several — the names of ``nes query``'s and ``nes sweep``'s columns."""
    manoeuvres = list(manoeuvres)
    return [prefix] if len(manoeuvres) == 1 else [f"{prefix}_{column_name(m)}" for m in manoeuvres]


__all__ = ["FINAL", "ITERATION", "SERVED", "SIMULATING", "StageName", "TrialAttr", "column_name", "manoeuvre_columns"]
