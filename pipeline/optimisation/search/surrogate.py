"""The surrogate: an MLP of the study's objective over the design parameters (the paper's neural network).

``AEARSurrogate`` is a plain scikit-learn-style estimator (``fit``/``predict``/
``score``): inputs in the SearchSpace's parameter order, log10 of the
log-scaled ones (kn, cn), Jn linear, then a StandardScaler; the targets (one
column per manoeuvre) standardised too; an ``MLPRegressor`` (L-BFGS, L2 penalty
``L2_PENALTY``, fixed random_state) in between.  Several manoeuvres make one multi-output
network.  ``permutations`` are orders of the inputs under which the objective
is unchanged — the NESs all sit on the clutch disc, so exchanging two NESs'
(kn, Jn, cn) gives the same drivetrain (``SearchSpace.nes_permutations``): the
network is trained on every design in each of these orders as well, and its
prediction is the mean over them, so it is symmetric as the physics is and
learns from each simulated design as from n! of them.  ``folds`` = K makes it
a cross-validation committee: K networks, network k fitted without fold k of a
shuffled K-fold split (random_state + k its own), the prediction their mean;
each design's out-of-fold prediction (``oof_``: from the network that did not
see it) gives the cross-validated R² of the same fit, so the committee costs the
cross-validation's K fits and no refit.  A single network's maximum over the
design space over-states what its designs simulate (it fits the chaotic AEAR's
scatter and extrapolates into unsampled corners); the committee's mean is far
closer (docs/optimisation.md, "The committee").  ``cross_validate`` gives the K-fold out-of-fold R² (averaged over
the outputs) and RMSE (rad/s²·Hz, over all outputs) that the study stores
with the model and checks against [stages] surrogate_min_r2.

Fits and predictions run with BLAS on one thread (``one_blas_thread``).
``to_bytes``/``from_bytes`` store a fitted model as plain data (weights,
biases, scalers: storage/surrogate_format.py), never as a pickle.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.compose import TransformedTargetRegressor
from sklearn.exceptions import ConvergenceWarning
from sklearn.metrics import r2_score
from sklearn.model_selection import KFold
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer, StandardScaler
from sklearn.utils.validation import check_is_fitted
from threadpoolctl import threadpool_limits  # (a dependency of scikit-learn)

from pipeline.optimisation.search.space import SearchSpace
from pipeline.optimisation.settings import StageSettings
from storage import surrogate_format
from storage.surrogate_format import PlainSurrogate, RefusedSurrogateError, Scaler

#: The MLP's L2 penalty on standardised inputs and targets.  With L-BFGS (full-batch, the better solver for a few
#: hundred designs) it keeps the network smooth enough to generalise across the chaotic AEAR landscape (see
#: docs/optimisation.md, "Surrogate", for the cross-validated comparison).
L2_PENALTY = 1.0


def one_blas_thread():
    """A context with BLAS on one thread.  The MLP's and the local models' matrices are small, so a second
    thread gains nothing, and on a shared machine BLAS threads waiting for a busy core slow a fit down many
    times over."""
    return threadpool_limits(limits=1, user_api="blas")


def _log_columns(X, log_mask):
    X = np.array(X, dtype=float, copy=True)
    X[:, log_mask] = np.log10(X[:, log_mask])
    return X


class AEARSurrogate(RegressorMixin, BaseEstimator):
    """MLP regression of the AEAR (one output per manoeuvre) on the NES parameters.

    log_mask: per input column, True where the parameter is searched on a
    log scale (its log10 is the network's input).
    """

    def __init__(
        self,
        log_mask: Sequence[bool] = (),
        hidden_layers: Sequence[int] = (64, 64),
        max_iter: int = 500,
        random_state: int = 0,
        permutations: Sequence[Sequence[int]] | None = None,
        folds: int | None = None,
    ):
        self.log_mask = log_mask
        self.hidden_layers = hidden_layers
        self.max_iter = max_iter
        self.random_state = random_state
        self.permutations = permutations
        self.folds = folds

    def _network(self, random_state=None):
        mask = np.asarray(self.log_mask, dtype=bool)
        inputs = FunctionTransformer(_log_columns, kw_args={"log_mask": mask})
        # scikit-learn divides the penalty by the number of samples: scaled by the copies of each design, it
        # weighs on the network as it does without them
        alpha = L2_PENALTY * (1 + len(self._orders()))
        mlp = MLPRegressor(
            hidden_layer_sizes=tuple(self.hidden_layers),
            solver="lbfgs",
            alpha=alpha,
            max_iter=self.max_iter,
            random_state=self.random_state if random_state is None else random_state,
        )
        return TransformedTargetRegressor(make_pipeline(inputs, StandardScaler(), mlp), transformer=StandardScaler())

    def _orders(self) -> list[list[int]]:
        return [list(order) for order in self.permutations or ()]

    def _splits(self, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """(fitted on, held out) per network: every design for one network; the K-fold split of a committee."""
        if self.folds is None:
            return [(np.arange(n), np.arange(0))]
        if not (isinstance(self.folds, int) and 2 <= self.folds <= n):
            raise ValueError(f"a committee needs 2 to {n} folds (the designs), got {self.folds!r}")
        return list(KFold(self.folds, shuffle=True, random_state=self.random_state).split(np.zeros(n)))

    def fit(self, X, y, progress: Callable[[int, int], None] | None = None, sample_weight=None):
        """Fit the network(s); progress(done, networks) as each one is fitted.  ``sample_weight``: each design's
        weight in the networks' loss (a value over fewer robust members is less sure: ``member_share``)."""
        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float)
        self.n_outputs_ = 1 if y.ndim == 1 else y.shape[1]
        orders = self._orders()
        splits = self._splits(len(X))
        networks = []
        for k, (rows, _held_out) in enumerate(splits):
            Xk = np.concatenate([X[rows], *(X[rows][:, order] for order in orders)])
            yk = np.concatenate([y[rows]] * (1 + len(orders)))
            weights = {}
            if sample_weight is not None:  # each copy of a design weighs as the design
                w = np.asarray(sample_weight, dtype=float)[rows]
                weights = {"mlpregressor__sample_weight": np.concatenate([w] * (1 + len(orders)))}
            network = self._network(None if self.folds is None else self.random_state + k)
            with warnings.catch_warnings(), one_blas_thread():
                warnings.simplefilter("ignore", ConvergenceWarning)
                networks.append(network.fit(Xk, yk.reshape(len(yk), -1) if y.ndim > 1 else yk, **weights))
            if progress:
                progress(k + 1, len(splits))
        self.networks_ = networks
        if self.folds is not None:
            oof = np.empty_like(y)
            for k, (_rows, held_out) in enumerate(splits):
                oof[held_out] = self._predict_with([networks[k]], X[held_out])
            self.oof_ = oof
        return self

    def _predict_with(self, networks, X) -> np.ndarray:
        total = 0.0
        with one_blas_thread():
            for network in networks:
                prediction = np.asarray(network.predict(X), dtype=float)
                for order in self._orders():
                    prediction += np.asarray(network.predict(X[:, order]), dtype=float)
                total = total + prediction / (1 + len(self._orders()))
        prediction = np.asarray(total / len(networks) if len(networks) > 1 else total, dtype=float)
        return prediction.reshape(len(prediction), -1) if self.n_outputs_ > 1 else prediction.reshape(-1)

    def predict(self, X) -> np.ndarray:
        """(n,) for one output, (n, outputs) for several: the mean over the networks (in their order) of each
        one's mean over the input orders."""
        check_is_fitted(self, "networks_")
        return self._predict_with(self.networks_, np.asarray(X, dtype=float))

    def to_bytes(self) -> bytes:
        """The fitted model as plain data (JSON: weights, biases, scalers, settings; one record per network), for
        the study database."""
        check_is_fitted(self, "networks_")
        orders = tuple(tuple(int(i) for i in o) for o in self._orders())
        plains = []
        for network in self.networks_:
            _inputs, x_scaler, mlp = (step for _name, step in network.regressor_.steps)
            random_state = None if mlp.random_state is None else int(mlp.random_state)
            plains.append(
                PlainSurrogate(
                    tuple(bool(b) for b in self.log_mask),
                    tuple(int(h) for h in self.hidden_layers),
                    int(self.max_iter),
                    random_state,
                    int(network._training_dim),
                    mlp.activation,
                    mlp.out_activation_,
                    _scaler_state(x_scaler),
                    _scaler_state(network.transformer_),
                    tuple(mlp.coefs_),
                    tuple(mlp.intercepts_),
                    orders,
                )
            )
        return surrogate_format.encode(plains)

    @staticmethod
    def from_bytes(data: bytes) -> AEARSurrogate:
        """The model ``to_bytes`` wrote, rebuilt (bitwise the same predictions); anything else is refused with
        a one-line RefusedSurrogateError (a ValueError), never unpickled."""
        plains = surrogate_format.decode(data)
        first = plains[0]
        model = AEARSurrogate(
            list(first.log_mask),
            first.hidden_layers,
            first.max_iter,
            0 if first.random_state is None else first.random_state,  # a network stored unseeded
            [list(order) for order in first.permutations] or None,
            folds=len(plains) if len(plains) > 1 else None,
        )
        model.networks_ = [model._rebuild(plain) for plain in plains]
        model.n_outputs_ = len(first.y_scaler.mean)
        return model

    def _rebuild(self, plain: PlainSurrogate) -> TransformedTargetRegressor:
        """One fitted network from its plain record."""
        network = self._network(plain.random_state)
        regressor = clone(network.regressor)
        inputs, x_scaler, mlp = (step for _name, step in regressor.steps)
        n_inputs, n_outputs = len(plain.log_mask), len(plain.y_scaler.mean)
        inputs.fit(np.ones((1, n_inputs)))  # stateless: records the input width only
        _restore_scaler(x_scaler, plain.x_scaler)
        mlp.set_params(activation=plain.activation)
        mlp.coefs_, mlp.intercepts_ = list(plain.coefs), list(plain.intercepts)
        mlp.n_layers_, mlp.n_outputs_, mlp.out_activation_ = len(plain.coefs) + 1, n_outputs, plain.out_activation
        mlp.n_features_in_ = n_inputs
        network.regressor_ = regressor
        network.transformer_ = _restore_scaler(clone(network.transformer), plain.y_scaler)
        network._training_dim = plain.target_ndim  # TransformedTargetRegressor: 1 squeezes a 1-column prediction
        return network


def study_surrogate(space: SearchSpace, settings: StageSettings, exchangeable_nes: bool) -> AEARSurrogate:
    """A study's MLP ([stages] settings), symmetric in the NESs where the objective's score is
    (``exchangeable_nes``: every permutation of the NESs is a copy of each design)."""
    return AEARSurrogate(
        [p.log for p in space.parameters],
        settings.hidden_layers,
        random_state=settings.seed,
        permutations=space.nes_permutations() if exchangeable_nes else None,
        folds=settings.cv_folds if settings.committee else None,
    )


def _scaler_state(scaler: StandardScaler) -> Scaler:
    return Scaler(scaler.mean_, scaler.scale_, scaler.var_)


def _restore_scaler(scaler: StandardScaler, state: Scaler) -> StandardScaler:
    scaler.mean_, scaler.scale_, scaler.var_ = state.mean, state.scale, state.var
    scaler.n_features_in_ = len(state.mean)
    return scaler


@dataclass(frozen=True)
class CrossValidation:
    r2: float  # out-of-fold R², averaged over the outputs
    rmse: float  # out-of-fold RMSE over all outputs (units of y)
    folds: int
    n_train: int
    predicted: np.ndarray | None = field(default=None, repr=False, compare=False)  # the out-of-fold predictions


def cross_validate(
    estimator: AEARSurrogate,
    X,
    y,
    folds: int = 5,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    sample_weight=None,
) -> CrossValidation:
    """K-fold (shuffled, seeded) out-of-fold predictions of clones of ``estimator``: R² and RMSE (weighted by
    ``sample_weight``, as the fits are)."""
    X = np.asarray(X, dtype=float)
    y = np.asarray(y, dtype=float)
    if getattr(estimator, "folds", None) is not None:  # a committee: its own folds, one fit
        return validated(clone(estimator).fit(X, y, progress, sample_weight), y, sample_weight)
    folds = int(min(folds, len(X)))
    if folds < 2:
        raise ValueError(f"cross-validation needs at least 2 training points, got {len(X)}")
    w = None if sample_weight is None else np.asarray(sample_weight, dtype=float)
    predicted = np.empty_like(y)
    for k, (train, test) in enumerate(KFold(folds, shuffle=True, random_state=seed).split(X)):
        fitted = clone(estimator).fit(X[train], y[train], sample_weight=None if w is None else w[train])
        predicted[test] = fitted.predict(X[test])
        if progress:
            progress(k + 1, folds)
    return _scores(y, predicted, folds, w)


def validated(committee: AEARSurrogate, y, sample_weight=None) -> CrossValidation:
    """A fitted committee's cross-validation: the R² and RMSE of its out-of-fold predictions ``oof_`` (weighted
    by ``sample_weight``, as its fit was)."""
    check_is_fitted(committee, "oof_")
    assert committee.folds is not None, "a committee has folds"
    return _scores(np.asarray(y, dtype=float), committee.oof_, committee.folds, sample_weight)


def _scores(y: np.ndarray, predicted: np.ndarray, folds: int, sample_weight=None) -> CrossValidation:
    """R² and RMSE, each design weighted by ``sample_weight`` (none: equally): the weighted R² of a fit to values
    of unequal variance, whose noisier values count less."""
    y2, p2 = y.reshape(len(y), -1), predicted.reshape(len(y), -1)
    r2 = float(r2_score(y2, p2, sample_weight=sample_weight, multioutput="uniform_average"))
    squares = (y2 - p2) ** 2
    mse = np.mean(squares) if sample_weight is None else np.average(np.mean(squares, axis=1), weights=sample_weight)
    rmse = float(np.sqrt(mse))
    return CrossValidation(r2, rmse, folds, len(y), predicted)


__all__ = [
    "AEARSurrogate",
    "CrossValidation",
    "RefusedSurrogateError",
    "cross_validate",
    "one_blas_thread",
    "study_surrogate",
    "validated",
]
