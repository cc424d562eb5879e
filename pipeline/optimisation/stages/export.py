"""The Export stage: the optimum as the paper's Table 2, stored in every format (``results.optimum_table``).

The optimum is the best simulated design by the study's ranking rule (``search.ranking``), or, when the Confirm
stage re-scored the best ones, the best of those on its larger sample; with a robust objective its ensemble
figures and their out-of-sample check (``objective.check``: fresh members, simulated here).  Always rerun: it is
the last stage, and a stored export ends a study's run before any stage.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import Study
from pipeline.objectives import Objective, ScoreAttr
from pipeline.optimisation.names import StageName, TrialAttr
from pipeline.optimisation.results import optimum_table
from pipeline.optimisation.runtime.counts import simulation_cost
from pipeline.optimisation.runtime.verifier import prediction_error
from pipeline.optimisation.search import ranking
from pipeline.optimisation.stages.base import Stage, StudyContext
from storage import StageInfo


class Export(Stage):
    """The optimum as the Table 2, stored in every format (module docstring)."""

    name = StageName.EXPORT

    def finished(self, study: StudyContext, record: StageInfo | None) -> bool:
        return False

    def execute(self, study, iteration, record, state, objective, reporter) -> None:
        study.repository.set_stage(study.name, self.name, "running")
        if objective.name != "nominal":
            reporter.note(
                f"export: checking the optimum out of sample ({study.config.robustness.check_draws} "
                f"fresh members per manoeuvre) ..."
            )
        table = optimum(study, objective, state.confirmed)
        for fmt, render in optimum_table.RENDER.items():
            study.repository.save_export(study.name, fmt, render(table))
        study.repository.set_stage(study.name, self.name, "done", {"trial": table["source"]["trial"]})
        state.table = table


def _pick(study: StudyContext, Y: np.ndarray, complete: list, confirmed: list[dict] | None):
    """The optimum's trial, its value per manoeuvre, its ensemble figures and the number of confirmed designs it
    was chosen among (module docstring)."""
    ok = [c for c in confirmed or [] if c["ok"] and not c.get("raced_out")]
    if ok:
        pick = ok[ranking.best_index(np.array([[c["value"][m] for m in study.manoeuvres] for c in ok]))]
        return next(t for t in complete if t.number == pick["trial"]), pick["value"], pick, len(ok)
    best = ranking.best_index(Y)
    trial = complete[best]
    return trial, dict(zip(study.manoeuvres, map(float, Y[best]))), trial.user_attrs.get(ScoreAttr.ROBUST), 0


def optimum(study: StudyContext, objective: Objective, confirmed: list[dict] | None = None) -> dict:
    """The Table 2 dict (its fields: docs/optimisation.md, "Export format")."""
    _X, Y, complete = study.training_data()
    if not complete:
        raise ValueError(f"study {study.name!r} has no completed trial to export")
    best, value, stats, n_confirmed = _pick(study, Y, complete, confirmed)
    manoeuvres, params = study.manoeuvres, best.params
    n = range(1, study.space.n_nes + 1)
    explored = [k for k, t in enumerate(complete) if t.user_attrs.get(TrialAttr.STAGE) == StageName.EXPLORE]
    trials = study.optuna_study.get_trials(deepcopy=False)
    verify = [t for t in trials if t.user_attrs.get(TrialAttr.STAGE) == StageName.VERIFY]
    raced = sum(1 for c in confirmed or [] if c["ok"] and c.get("raced_out"))
    robust = _robust(study, objective, best, value, stats, n_confirmed, raced)
    r = study.config.robustness
    check = robust["out_of_sample"]["draws"] if robust else None
    return {
        "study": study.name,
        "manoeuvres": list(manoeuvres),
        "nes": [{"kn": params[f"kn{i}"], "Jn_percent": params[f"Jn{i}_percent"], "cn": params[f"cn{i}"]} for i in n],
        "objective": objective.describe(),
        "value": value,
        "aear": {m: best.user_attrs[ScoreAttr.AEAR][m] for m in manoeuvres},
        "aear_units": objective.units,
        "robust": robust,
        "inertia_percent": best.user_attrs.get(ScoreAttr.INERTIA_PERCENT, sum(params[f"Jn{i}_percent"] for i in n)),
        "inertia_limit_percent": study.space.inertia_limit_percent,
        "at_bounds": study.space.edges(params),
        "build": build_section(study.config, study.repository.study(study.name).config_hash),
        "source": {
            "trial": best.number,
            "stage": best.user_attrs.get(TrialAttr.STAGE, StageName.EXPLORE),
            "iteration": best.user_attrs.get(TrialAttr.ITERATION),
        },
        "predicted": best.user_attrs.get(TrialAttr.PREDICTED),
        "best_explored": dict(zip(manoeuvres, map(float, Y[explored].max(axis=0)))) if explored else {},
        "surrogate": _surrogate(study),
        "verify_error": prediction_error(verify, manoeuvres),
        "simulations": simulation_cost(trials, confirmed, r.confirm_draws, check),
        "compromise": ranking.COMPROMISE if len(manoeuvres) > 1 else None,
        "environment": study.environments(),
    }


def _robust(
    study: StudyContext, objective: Objective, best, value: dict, stats, n_confirmed: int, raced: int
) -> dict | None:
    """A robust optimum's ensemble figures and their out-of-sample check (simulated here); None when nominal.
    ``raced``: the Confirm candidates stopped early by racing (not chosen among)."""
    check = objective.check(study.space.design(best.params, name=f"{study.name} optimum"))
    if check is None:
        return None
    described = objective.describe()
    return {
        "statistic": objective.label,
        **{k: stats[k] for k in ("mean", "std", "p10", "positive_share")},
        **{k: v for k, v in described.items() if k in ("quantile", "seed")},
        "draws": study.config.robustness.confirm_draws if n_confirmed else described["draws"],
        "search_draws": described["draws"],
        "search_value": dict(zip(study.manoeuvres, best.values)),
        "confirmed": n_confirmed,
        "confirm_raced_out": raced,
        "value": value,
        "out_of_sample": check,
    }


def build_section(config: Study, config_hash: str) -> dict:
    """What a supplier needs besides the table: J3 per manoeuvre (kg·m², to turn Jn % into kg·m²), the
    tolerances and excitation range the study assumed (null for a nominal study) and the study's fingerprint."""
    r = config.robustness
    return {
        "J3_kg_m2": {spec.manoeuvre.name: spec.drivetrain.J3 for spec in config.manoeuvres},
        "tolerances": {"kn": r.kn_tolerance, "Jn": r.Jn_tolerance, "cn": r.cn_tolerance} if r.enabled else None,
        "excitation_range": list(r.excitation_range) if r.enabled else None,
        "config_hash": config_hash,
    }


def _surrogate(study: StudyContext) -> dict | None:
    """The last stored surrogate's quality against the bar ([stages] surrogate_min_r2)."""
    surrogate = study.repository.surrogate(study.name)
    if surrogate is None:
        return None
    limit = study.stage_settings.surrogate_min_r2
    return {
        "cv_r2": surrogate.cv_r2,
        "cv_rmse": surrogate.cv_rmse,
        "n_train": surrogate.n_train,
        "iteration": surrogate.iteration,
        "min_r2": limit,
        "accepted": bool(surrogate.cv_r2 is not None and surrogate.cv_r2 >= limit),
        "hidden_layers": list(study.stage_settings.hidden_layers),
    }


__all__ = ["Export", "build_section", "optimum"]
