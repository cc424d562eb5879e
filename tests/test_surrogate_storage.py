"""Surrogates in the study database are plain data: a bitwise round trip, refused records, no pickle ever loaded."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest
from optimisation_helpers import FakeEvaluator, study_file

from pipeline.optimisation import AEARSurrogate, OptimisationStudy, Reporter
from pipeline.optimisation.stages import STAGES, IterationState
from storage import StudyRepository
from storage.surrogate_format import RefusedSurrogateError

LOG_MASK = [True, False, True]  # kn (log), Jn (linear), cn (log)
FAST_STAGES = """[stages]
hidden_layers = [16]
cv_folds = 2
surrogate_min_r2 = 0.0
max_extensions = 0
"""


def _points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([10 ** rng.uniform(3, 7, n), rng.uniform(0, 5, n), 10 ** rng.uniform(-4, -1, n)])


def _targets(X: np.ndarray) -> np.ndarray:
    """Two analytic AEARs: a peak in log10 kn growing with Jn, and a ridge in log10 cn."""
    return np.column_stack(
        [1000 - 100 * (np.log10(X[:, 0]) - 5) ** 2 + 10 * X[:, 1], 50 * np.sin(np.log10(X[:, 2])) + X[:, 1]]
    )


def _fitted(outputs: str) -> AEARSurrogate:
    X = _points(200, seed=0)
    y = {"one": _targets(X)[:, 0], "two": _targets(X), "column": _targets(X)[:, :1]}[outputs]
    return AEARSurrogate(LOG_MASK, (16, 8), random_state=3).fit(X, y)


@pytest.mark.filterwarnings("ignore:A column-vector y was passed")  # the "column" fit: scikit-learn's own note
@pytest.mark.parametrize("outputs", ["one", "two", "column"])
def test_round_trip_predicts_bitwise_the_same(outputs):
    fitted = _fitted(outputs)
    data = fitted.to_bytes()
    copy = AEARSurrogate.from_bytes(data)
    X = _points(400, seed=1)
    assert isinstance(copy, AEARSurrogate) and copy.get_params() == fitted.get_params()
    assert np.array_equal(copy.predict(X), fitted.predict(X)) and copy.predict(X).shape == fitted.predict(X).shape
    assert copy.to_bytes() == data
    # the record is JSON holding the fitted MLP's own weights, exactly
    record = json.loads(data)
    mlp = fitted.networks_[0].regressor_[-1]
    assert all(np.array_equal(np.array(c), w) for c, w in zip(record["coefs"], mlp.coefs_, strict=True))
    assert np.array_equal(np.array(record["y_scaler"]["scale"]), fitted.networks_[0].transformer_.scale_)


def _edited(edit, committee: bool = False) -> bytes:
    record = json.loads((_committee() if committee else _fitted("one")).to_bytes())
    edit(record)
    return json.dumps(record).encode()


def _committee() -> AEARSurrogate:
    X = _points(120, seed=0)
    return AEARSurrogate(LOG_MASK, (8,), random_state=3, folds=3).fit(X, _targets(X)[:, 0])


def test_committee_round_trip_predicts_bitwise_the_same():
    """A committee is stored as one record of its networks (format version 3), each its own fitted weights."""
    fitted = _committee()
    data = fitted.to_bytes()
    copy = AEARSurrogate.from_bytes(data)
    X = _points(400, seed=1)
    assert copy.get_params() == fitted.get_params() and copy.folds == 3
    assert np.array_equal(copy.predict(X), fitted.predict(X)) and copy.to_bytes() == data
    record = json.loads(data)
    assert record["version"] == 3 and len(record["networks"]) == 3
    for network, stored in zip(fitted.networks_, record["networks"], strict=True):
        mlp = network.regressor_[-1]
        assert all(np.array_equal(np.array(c), w) for c, w in zip(stored["coefs"], mlp.coefs_, strict=True))
    assert [n["random_state"] for n in record["networks"]] == [3, 4, 5]


REFUSED = {
    "garbage": (b"\x00\xffnot a model\n", "not JSON"),
    "empty": (b"", "not JSON"),
    "json list": (b"[1, 2, 3]", "not an object"),
    "other format": (b'{"format": "sklearn-pickle", "version": 1}', "format 'sklearn-pickle'"),
    "missing field": (lambda: _edited(lambda r: r.pop("intercepts")), "fields"),
    "extra field": (lambda: _edited(lambda r: r.update(code="__import__('os')")), "fields"),
    "wrong weight shape": (lambda: _edited(lambda r: r["coefs"][1].pop()), "coefs[1] is not of shape (16, 8)"),
    "string weight": (lambda: _edited(lambda r: r["coefs"][0][0].__setitem__(0, "1.0")), "holds a str"),
    "NaN": (lambda: _edited(lambda r: r["intercepts"][0].__setitem__(0, float("nan"))), "non-finite"),
    "overflow": (
        lambda: _edited(lambda r: r["x_scaler"]["mean"].__setitem__(0, 1e308)).replace(b"1e+308", b"1e999"),
        "non-finite",
    ),
    "zero scale": (lambda: _edited(lambda r: r["x_scaler"]["scale"].__setitem__(0, 0.0)), "scale"),
    "unknown activation": (lambda: _edited(lambda r: r.update(activation="eval")), "activations 'eval'"),
    "mask of another width": (
        lambda: _edited(lambda r: r["log_mask"].append(True)),
        "x_scaler.mean is not of shape (4,)",
    ),
    "old-style pickle": (lambda: pickle.dumps(_fitted("one"), protocol=pickle.HIGHEST_PROTOCOL), "pickle"),
    "not a permutation": (lambda: _edited(lambda r: r.update(permutations=[[0, 0, 2]])), "not an order of the 3"),
    "permutation of strings": (lambda: _edited(lambda r: r.update(permutations=[["2", "1", "0"]])), "must be an int"),
    "version 1 with permutations": (lambda: _edited(lambda r: r.update(version=1)), "fields"),
    "committee without networks": (
        lambda: _edited(lambda r: r.update(networks=[]), committee=True),
        "networks must be a list of 1 to 64",
    ),
    "committee network missing a field": (
        lambda: _edited(lambda r: r["networks"][1].pop("coefs"), committee=True),
        "network 1: fields",
    ),
    "committee networks of other layers": (
        lambda: _edited(lambda r: r["networks"][2].update(hidden_layers=[9]), committee=True),
        "coefs[0] is not of shape (3, 9)",
    ),
    "committee with code": (lambda: _edited(lambda r: r.update(code="x"), committee=True), "fields"),
}


def _two_nes_points(n: int, seed: int) -> np.ndarray:
    """Designs of two NESs: kn1 Jn1 cn1 kn2 Jn2 cn2."""
    return np.column_stack([_points(n, seed), _points(n, seed + 100)])


def test_symmetrised_surrogate_round_trip_and_version_1_records():
    """A surrogate fitted with the NES exchange stores it and predicts bitwise the same after a reload; a
    record of format version 1 (no permutations, written before them) still loads, unsymmetrised."""
    X = _two_nes_points(150, seed=0)
    y = _targets(X[:, :3])[:, 0] + _targets(X[:, 3:])[:, 0]
    fitted = AEARSurrogate(LOG_MASK * 2, (16, 8), random_state=3, permutations=[[3, 4, 5, 0, 1, 2]]).fit(X, y)
    copy = AEARSurrogate.from_bytes(fitted.to_bytes())
    fresh = _two_nes_points(200, seed=7)
    assert copy.get_params() == fitted.get_params() and np.array_equal(copy.predict(fresh), fitted.predict(fresh))
    record = json.loads(fitted.to_bytes())
    assert record["version"] == 2 and record["permutations"] == [[3, 4, 5, 0, 1, 2]]
    old = {k: v for k, v in record.items() if k != "permutations"}
    old["version"] = 1
    unsymmetrised = AEARSurrogate.from_bytes(json.dumps(old).encode())
    assert unsymmetrised.permutations is None and np.array_equal(
        unsymmetrised.predict(fresh), fitted.networks_[0].predict(fresh)
    )  # the network alone, no mean over orders


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_records_not_in_the_plain_form_are_refused_in_one_line(case, monkeypatch):
    data, expected = REFUSED[case]
    data = data() if callable(data) else data

    def no_unpickling(*_args, **_kwargs):
        raise AssertionError("a stored surrogate was unpickled")

    for name in ("loads", "load", "Unpickler"):
        monkeypatch.setattr(pickle, name, no_unpickling)
    with pytest.raises(ValueError) as refused:
        AEARSurrogate.from_bytes(data)
    assert isinstance(refused.value, RefusedSurrogateError)
    message = str(refused.value)
    assert "\n" not in message and message.startswith("stored surrogate refused: ") and expected in message


class _MakesMarker:
    """A pickle that, when loaded, creates the directory ``path`` (a stand-in for arbitrary code)."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return os.mkdir, (self.path,)


def test_planted_pickle_in_a_study_database_is_never_loaded(tmp_path):
    """A resume (the surrogate stage recorded done, its stored model a malicious pickle) refits instead."""
    live = tmp_path / "live_marker"
    pickle.loads(pickle.dumps(_MakesMarker(str(live))))
    assert live.is_dir()  # the payload does run when unpickled
    marker = tmp_path / "marker"
    url = f"sqlite:///{tmp_path}/study.db"
    config = study_file(tmp_path, n_trials=32, batch_size=16, extra=FAST_STAGES)
    OptimisationStudy.launch(config, url).explore(FakeEvaluator())
    repository = StudyRepository(url)
    repository.set_stage("fake_study", "surrogate", "done", {"n_train": 32, "cv_r2": 0.99, "accepted": True}, 0)
    repository.save_surrogate(
        "fake_study", 0, "first_gear_25_throttle", 32, 0.99, 1.0, {}, pickle.dumps(_MakesMarker(str(marker)))
    )
    assert repository.surrogate("fake_study", 0) is None and repository.surrogate("fake_study") is None

    resumed = OptimisationStudy.launch(config, url)
    state = IterationState()
    STAGES["surrogate"]().run(resumed, 0, state, resumed.objective(FakeEvaluator()), Reporter())  # load-or-refit
    model, payload = state.model, repository.stage("fake_study", "surrogate", 0).payload

    assert not marker.exists()
    stored = repository.surrogate("fake_study", 0)
    assert stored is not None and payload["n_train"] == stored.n_train and payload["cv_r2"] == stored.cv_r2
    X = _points(300, seed=2)
    X = np.column_stack([X[:, 0], X[:, 1], X[:, 2], X[:, 0] * 100, X[:, 1], X[:, 2]])  # kn1 Jn1 cn1 kn2 Jn2 cn2
    assert np.array_equal(AEARSurrogate.from_bytes(stored.model).predict(X), model.predict(X))
