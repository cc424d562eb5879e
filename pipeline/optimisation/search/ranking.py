"""The study's ranking rule — which design is "best" — used by every stage, ``nes study status``, ``nes query
--top``, the export and the report.

One manoeuvre: the objective's value (the robust statistic, or the AEAR), maximised.  Several: the
compromise, the smallest over manoeuvres of value_m / reference_m, where reference_m is the best
simulated value of manoeuvre m — the design that does best on its worst manoeuvre relative to what
each manoeuvre can reach.  Ties go to the first row (callers order their rows by design, not by how the
study ran).
"""

from __future__ import annotations

import numpy as np

#: The rule in words, as the export states it for a study of several manoeuvres.
COMPROMISE = (
    "several manoeuvres: the exported design maximises min over manoeuvres of AEAR_m / best_m "
    "(best_m the best simulated AEAR of manoeuvre m) among the simulated designs"
)


def compromise(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The scalar a study ranks designs by (module docstring): values (n, M), reference (M,) → (n,)."""
    values = np.asarray(values, dtype=float).reshape(len(values), -1)
    if values.shape[1] == 1:
        return values[:, 0]
    scale = np.where(np.asarray(reference, dtype=float) > 0, reference, 1.0)
    return np.min(values / scale, axis=1)


def scores(values: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Each row's ranking score; NaN for a row without finite values.  reference: the best value per manoeuvre
    of the study (default: the best finite one among these rows) — a subset of a study's trials is ranked
    against the whole study's."""
    values = np.asarray(values, dtype=float).reshape(len(values), -1)
    out = np.full(len(values), np.nan)
    ok = np.all(np.isfinite(values), axis=1)
    if ok.any():
        out[ok] = compromise(values[ok], values[ok].max(axis=0) if reference is None else reference)
    return out


def best_index(values: np.ndarray, reference: np.ndarray | None = None) -> int:
    """The best row by ``scores`` (the first of equals); ValueError when no row has finite values."""
    score = scores(values, reference)
    if not np.isfinite(score).any():
        raise ValueError("no design with finite values to rank")
    return int(np.nanargmax(score))


def order(values: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Row indices best first by ``scores`` (stable: equals keep their order; rows without values last)."""
    score = scores(values, reference)
    return np.argsort(np.where(np.isfinite(score), -score, np.inf), kind="stable")


def non_dominated(values: np.ndarray) -> np.ndarray:
    """Mask of the rows of (n, M) not dominated by any other (all maximised): the Pareto front."""
    values = np.asarray(values, dtype=float)
    keep = np.ones(len(values), dtype=bool)
    for i in range(len(values)):
        if keep[i]:
            dominated = np.all(values[i] >= values, axis=1) & np.any(values[i] > values, axis=1)
            keep &= ~dominated
    return keep


def relative_improvement(before: float, after: float) -> float:
    """(after − before) / |before|; inf from nothing (before 0 or −inf)."""
    return (after - before) / abs(before) if before not in (0.0, -np.inf) else np.inf


__all__ = ["COMPROMISE", "best_index", "compromise", "non_dominated", "order", "relative_improvement", "scores"]
