"""What ``nes report`` shows of a stored study, read once: trials, stages, surrogate check, importances, export.

``read_report(name, url)`` returns a ``StudyReport``; ``summary()`` is its summary.json.  The figures and
report.html are in ``pipeline.optimisation.report_figures`` (matplotlib imported there only).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import optuna
import pandas as pd
from optuna.trial import TrialState
from sklearn.metrics import r2_score

from nes_text import one_line
from pipeline.optimisation.names import SIMULATING, StageName, TrialAttr
from pipeline.optimisation.results import optimum_table
from pipeline.optimisation.results.lookup import manoeuvre_names, open_existing, study_environments
from pipeline.optimisation.results.query import trials_frame
from pipeline.optimisation.search.space import parameter_name
from storage import redact, resolve_url

IMPORTANCE_SEED = 0


@dataclass
class StudyReport:
    """A stored study as the report reads it; ``frame`` has one row per trial (``query.trials_frame``, its
    ``score`` the study's ranking rule) plus ``predicted`` and ``start``/``complete`` times."""

    name: str
    storage: str  # redacted URL
    manoeuvres: list[str]
    frame: pd.DataFrame
    export: dict | None
    config_path: str
    config_text: str
    config_hash: str
    status: str
    environments: dict
    confirmed: list[dict] = field(default_factory=list)
    importances: dict = field(default_factory=dict)  # manoeuvre -> {param: importance}
    importance_note: str = ""
    pareto: list[int] = field(default_factory=list)  # trial numbers on the Pareto front (several manoeuvres)

    @property
    def complete(self) -> pd.DataFrame:
        return self.frame[self.frame["state"] == "COMPLETE"]

    def value_columns(self) -> list[str]:
        return [c for c in self.frame.columns if c == "value" or c.startswith("value_")]

    def best(self, stage: str | None = None) -> dict | None:
        """The best completed trial by ``score`` (of one stage, else of all; the first of equals): number and
        score."""
        done = self.complete if stage is None else self.complete[self.complete["stage"] == stage]
        if done.empty:
            return None
        row = done.loc[done["score"].idxmax()]
        return {"trial": int(row["number"]), "score": float(row["score"])}

    def surrogate_check(self) -> dict:
        """Predicted against simulated on the verified candidates (user attribute ``predicted``): n, R², bias
        (mean predicted − simulated), RMSE, pooled over the manoeuvres."""
        rows = self.complete[(self.complete["stage"] == StageName.VERIFY) & self.complete["predicted"].notna()]
        if rows.empty:
            return {"n": 0, "r2": None, "bias": None, "rmse": None}
        pred = np.array([[p[m] for m in self.manoeuvres] for p in rows["predicted"]], dtype=float).ravel()
        sim = rows[self.value_columns()].to_numpy(dtype=float).ravel()
        err = pred - sim
        return {
            "n": len(rows),
            "r2": float(r2_score(sim, pred)) if len(sim) > 1 else None,
            "bias": float(err.mean()),
            "rmse": float(np.sqrt(np.mean(err**2))),
        }

    def stage_counts(self) -> dict[str, dict[str, int]]:
        """Trials per stage and state (confirm: the re-scored candidates)."""
        out = {
            stage: {state: int(n) for state, n in group["state"].value_counts().items()}
            for stage, group in self.frame.groupby("stage")
        }
        if self.confirmed:
            out["confirm"] = {"RESCORED": len(self.confirmed)}
        return dict(sorted(out.items(), key=lambda kv: _stage_rank(kv[0])))

    def timings(self) -> dict:
        """Per stage: first start, last completion, wall span and summed trial durations (s); and the whole study."""

        def span(rows):
            start, end = rows["start"].dropna(), rows["complete"].dropna()
            if start.empty or end.empty:
                return {
                    "trials": len(rows),
                    "first_start": None,
                    "last_complete": None,
                    "wall_s": None,
                    "trial_s": None,
                }
            return {
                "trials": len(rows),
                "first_start": start.min().isoformat(),
                "last_complete": end.max().isoformat(),
                "wall_s": (end.max() - start.min()).total_seconds(),
                "trial_s": float(np.nansum(rows["duration_s"].to_numpy(dtype=float))),
            }

        stages = {stage: span(rows) for stage, rows in self.frame.groupby("stage")}
        return {"study": span(self.frame), "stages": dict(sorted(stages.items(), key=lambda kv: _stage_rank(kv[0])))}

    def summary(self) -> dict:
        """summary.json: the numbers the report shows."""
        best = self.best()
        return {
            "study": self.name,
            "storage": self.storage,
            "status": self.status,
            "manoeuvres": self.manoeuvres,
            "trials": len(self.frame),
            "stage_counts": self.stage_counts(),
            "best": best,
            "best_explore": self.best(StageName.EXPLORE),
            "surrogate_check": self.surrogate_check(),
            "importances": self.importances,
            "importance_note": self.importance_note or None,
            "pareto_trials": self.pareto,
            "export": self.export,
            "confirmed": self.confirmed,
            "config": {"path": self.config_path, "hash": self.config_hash},
            "environment": self.environments,
            "timings": self.timings(),
        }


def simulate_export(study, export: dict):
    """The exported design of ``study`` (an attached OptimisationStudy) simulated again under its objective,
    every member's curves kept: for a robust export, on the Confirm stage's members (its draws and seed), so
    the statistic is the exported one, bitwise.  Returns (ObjectiveScore, Objective)."""
    from pipeline.model.nes import Design
    from pipeline.objectives import make_objective
    from pipeline.objectives.robust import RobustAEAR

    objective = make_objective(study.config, keep_members=True)
    robust = export.get("robust")
    if robust:
        assert isinstance(objective, RobustAEAR)
        objective = objective.with_draws(int(robust["draws"]), int(robust["seed"]))
    nes = export["nes"]
    design = Design.from_arrays(
        [n["kn"] for n in nes], [n["Jn_percent"] for n in nes], [n["cn"] for n in nes], "exported optimum"
    )
    return objective.evaluate([design])[0], objective


#: One-at-a-time changes of the slices through the optimum: a factor on kn and cn, points of % of J3 on Jn.
SLICE_CHANGES = {
    "kn": (("÷3", 1 / 3), ("×3", 3.0)),
    "cn": (("÷3", 1 / 3), ("×3", 3.0)),
    "Jn": (("−2", -2.0), ("+2", 2.0)),
}


def slices(study, export: dict, evaluator=None) -> list[dict]:
    """The study's objective on its own members (the search's draws) at the exported design and at each
    one-at-a-time change of one parameter (``SLICE_CHANGES``), beyond the [search] bounds and the inertia limit
    too (marked): how steep the optimum is, and whether widening the space could pay — "what if the supplier
    misses".  One ``evaluate`` call; per change {parameter, change, params, value, relative, inertia_percent,
    beyond_bounds, over_limit, ok}, the optimum first (change "optimum").  ``evaluator``: as
    ``OptimisationStudy.objective``."""
    space = study.space
    centre = {
        parameter_name(symbol, i): n[key]
        for i, n in enumerate(export["nes"], start=1)
        for symbol, key in (("kn", "kn"), ("Jn", "Jn_percent"), ("cn", "cn"))
    }
    changed = [("optimum", "optimum", dict(centre))]
    for name in space.names:
        for label, amount in SLICE_CHANGES[name[:2]]:
            value = centre[name] + amount if name.startswith("Jn") else centre[name] * amount
            if value > 0:
                changed.append((name, label, {**centre, name: value}))
    objective = study.objective(evaluator)
    scores = objective.evaluate([space.design(p, name=f"{n} {c}") for n, c, p in changed])
    base = scores[0].values
    out = []
    for (name, label, params), score in zip(changed, scores):
        inside = all(space.parameter(k).low <= v <= space.parameter(k).high for k, v in params.items())
        out.append(
            {
                "parameter": name,
                "change": label,
                "params": params,
                "value": score.values if score.ok else {m: None for m in study.manoeuvres},
                "relative": {
                    m: (score.values[m] / base[m] - 1.0 if score.ok and base[m] else None) for m in study.manoeuvres
                },
                "inertia_percent": space.constraint(params) + space.inertia_limit_percent,
                "beyond_bounds": not inside,
                "over_limit": space.constraint(params) > 0,
                "ok": score.ok,
            }
        )
    return out


def cross_validated(study) -> tuple[np.ndarray, np.ndarray, float]:
    """The surrogate of ``study`` (an attached OptimisationStudy) cross-validated again ([stages] cv_folds,
    seed) on every simulated design now stored: (simulated (n, manoeuvres), out-of-fold predicted (n,
    manoeuvres), R²).  The estimator is the study's last stored surrogate's (settings, symmetry), unfitted."""
    from sklearn.base import clone

    from pipeline.optimisation.search.surrogate import AEARSurrogate, cross_validate, study_surrogate

    stored = study.repository.surrogate(study.name)
    settings = study.stage_settings
    estimator = (
        clone(AEARSurrogate.from_bytes(stored.model))
        if stored is not None
        else study_surrogate(study.space, settings, study.objective().exchangeable_nes)
    )
    X, Y, trials = study.training_data(raced=True)
    y = Y[:, 0] if Y.shape[1] == 1 else Y
    cv = cross_validate(estimator, X, y, settings.cv_folds, settings.seed, sample_weight=study.member_weights(trials))
    return Y, np.asarray(cv.predicted, dtype=float).reshape(Y.shape), cv.r2


def _stage_rank(stage: str) -> int:
    return SIMULATING.index(stage) if stage in SIMULATING else len(SIMULATING)


def read_report(name: str, url: str | None = None) -> StudyReport:
    """A stored study's report data (UnknownStudyError / StorageError: one line)."""
    url = resolve_url(url)
    repository, info, study = open_existing(name, url)
    manoeuvres = manoeuvre_names(info) or [f"objective{i}" for i in range(len(study.directions))]
    trials = study.get_trials(deepcopy=False)
    frame = trials_frame(study, manoeuvres)
    by_number = {t.number: t for t in trials}
    frame["predicted"] = [by_number[n].user_attrs.get(TrialAttr.PREDICTED) for n in frame["number"]]
    frame["start"] = pd.to_datetime([by_number[n].datetime_start for n in frame["number"]])
    frame["complete"] = pd.to_datetime([by_number[n].datetime_complete for n in frame["number"]])
    stored = repository.export(name, "json")
    confirm = repository.stage(name, StageName.CONFIRM)
    report = StudyReport(
        name,
        redact(url),
        manoeuvres,
        frame,
        optimum_table.from_json(stored.content) if stored is not None else None,
        info.config_path,
        info.config_text,
        info.config_hash,
        info.status,
        study_environments(study),
        confirmed=list(confirm.payload.get("candidates", [])) if confirm is not None else [],
    )
    report.importances, report.importance_note = importances(study, manoeuvres)
    if len(study.directions) > 1:
        report.pareto = sorted(t.number for t in study.best_trials)
    return report


def _value(trial: optuna.trial.FrozenTrial, index: int) -> float:
    return trial.values[index] if trial.values else math.nan


def importances(study: optuna.Study, manoeuvres: list[str]) -> tuple[dict, str]:
    """fANOVA parameter importances per manoeuvre (Optuna's evaluator, seeded), or a note why there are none."""
    complete = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    if len(complete) < 2:
        return {}, f"parameter importances need completed trials ({len(complete)} so far)"
    out = {}
    try:
        for i, m in enumerate(manoeuvres):
            evaluator = optuna.importance.FanovaImportanceEvaluator(seed=IMPORTANCE_SEED)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                found = optuna.importance.get_param_importances(
                    study, evaluator=evaluator, target=partial(_value, index=i)
                )
            out[m] = {k: float(v) for k, v in found.items()}
    except Exception as exc:  # fANOVA refuses studies it cannot fit (one distinct value, changed spaces, ...)
        return {}, f"parameter importances not available: {type(exc).__name__}: {one_line(exc)}"
    ranked = {p for imp in out.values() for p in imp}
    left = [p for p in dict.fromkeys(k for t in complete for k in t.params) if p not in ranked]
    note = (
        f"not ranked: {', '.join(left)} (its range differs between trials — the last NES's inertia is "
        f"capped by the inertia limit — and Optuna's importance evaluators take only fixed ranges)"
        if left
        else ""
    )
    return out, note


__all__ = ["StudyReport", "importances", "read_report"]
