"""The surrogate's weights: a raced-out design's value, a mean over fewer robust members, counts as much as it is
sure — in the fit and in its cross-validated R²."""

from __future__ import annotations

import numpy as np
import optuna
import pytest
from sklearn.metrics import r2_score

from pipeline.objectives import ScoreAttr
from pipeline.optimisation.runtime.counts import member_share, member_weights
from pipeline.optimisation.search.surrogate import AEARSurrogate, cross_validate


def _trial(state: optuna.trial.TrialState, raced: dict | None = None) -> optuna.trial.FrozenTrial:
    return optuna.trial.create_trial(
        state=state,
        value=1.0 if state == optuna.trial.TrialState.COMPLETE else None,
        user_attrs={ScoreAttr.RACED_OUT: raced} if raced else {},
    )


def test_a_raced_out_trial_weighs_its_share_of_the_members_and_the_weights_average_one():
    raced = _trial(optuna.trial.TrialState.PRUNED, {"members": 4, "draws": 16})
    halfway = _trial(optuna.trial.TrialState.PRUNED, {"members": 8, "draws": 16})
    complete = _trial(optuna.trial.TrialState.COMPLETE)
    # a PRUNED trial without raced_out (asked beyond the budget) is not a raced design
    assert [member_share(t) for t in (raced, halfway, complete)] == [0.25, 0.5, 1.0]
    assert member_share(_trial(optuna.trial.TrialState.PRUNED)) == 1.0
    np.testing.assert_allclose(member_weights([raced, halfway, complete]), np.array([0.25, 0.5, 1.0]) / (1.75 / 3))


def test_weighted_cross_validation_scores_are_those_of_each_design_repeated_by_its_weight():
    """Integer weights: the R² and RMSE of the data with each design repeated that many times (sklearn's R² and
    the RMSE by its definition on the repeated data)."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (40, 2))
    y = X[:, 0] - 2 * X[:, 1] + 0.3 * rng.standard_normal(40)
    w = rng.integers(1, 4, 40).astype(float)
    cv = cross_validate(AEARSurrogate((False, False), hidden_layers=(8,), folds=4), X, y, sample_weight=w)
    repeated = np.repeat(np.arange(40), w.astype(int))
    residual = y[repeated] - cv.predicted[repeated]
    assert cv.r2 == pytest.approx(r2_score(y[repeated], cv.predicted[repeated]), rel=1e-12)
    assert cv.rmse == pytest.approx(np.sqrt(np.mean(residual**2)), rel=1e-12)


def test_a_weighted_fit_follows_the_surer_values():
    """Half the designs scored on all their members (noise σ), half on a sixteenth of them (noise 4σ, the standard
    deviation of a mean over a sixteenth): weighted by their shares, the fit is closer to the truth than with
    equal weights, on each of three draws of the data."""
    ratios = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        X = rng.uniform(-1, 1, (240, 2))
        share = np.where(np.arange(240) % 2 == 0, 1.0, 1 / 16)
        y = np.sin(2 * X[:, 0]) + X[:, 1] ** 2 + rng.standard_normal(240) * 0.25 / np.sqrt(share)
        grid = rng.uniform(-1, 1, (400, 2))
        exact = np.sin(2 * grid[:, 0]) + grid[:, 1] ** 2

        def error(weights):
            model = AEARSurrogate((False, False), hidden_layers=(16,), max_iter=400).fit(X, y, sample_weight=weights)
            return np.sqrt(np.mean((model.predict(grid) - exact) ** 2))

        ratios.append(error(share / share.mean()) / error(None))
    assert max(ratios) < 0.9, ratios
