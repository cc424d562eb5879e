"""The stages after exploration: surrogate, genetic search, verify, refine, export, the loop, kill-and-resume,
the CLI."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
from optimisation_helpers import FakeEvaluator, design_key, expected_aear, params_key, study_file, wait_for
from optuna.trial import TrialState
from sklearn.metrics import r2_score
from sklearn.model_selection import KFold

from pipeline.cli.main import main
from pipeline.config import ConfigError, load_study
from pipeline.objectives import NominalAEAR
from pipeline.optimisation import (
    AEARSurrogate,
    GeneticSearch,
    OptimisationStudy,
    Reporter,
    StageSettings,
    config_fingerprint,
    cross_validate,
)
from pipeline.optimisation.results.optimum_table import from_csv, from_json, to_csv, to_json, to_markdown
from pipeline.optimisation.runtime.verifier import Verifier
from pipeline.optimisation.search.genetic import Candidate
from pipeline.optimisation.search.ranking import non_dominated
from pipeline.optimisation.search.surrogate import validated
from pipeline.optimisation.search.trust_region import SEPARATION, TrustRegion
from storage import StudyRepository

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANOEUVRE = "first_gear_25_throttle"
FAST_STAGES = """[stages]
hidden_layers = [32, 32]
cv_folds = 3
surrogate_min_r2 = 0.5
extra_exploration_trials = 32
max_extensions = 1
population_size = 16
generations = 10
n_candidates = 4
refine_steps = 2
refine_candidates = 4
trust_neighbours = 32
max_iterations = 2
min_improvement = 0.0
"""


def _space(tmp_path):
    return load_study(study_file(tmp_path)).search


def _random_points(space, n, seed=0):
    rng = np.random.default_rng(seed)
    columns = []
    for p in space.parameters:
        u = rng.random(n)
        columns.append(
            10 ** (np.log10(p.low) + u * np.log10(p.high / p.low)) if p.log else p.low + u * (p.high - p.low)
        )
    X = np.column_stack(columns)
    jn = [space.names.index("Jn1_percent"), space.names.index("Jn2_percent")]
    keep = X[:, jn].sum(axis=1) <= space.inertia_limit_percent
    return X[keep]


def _analytic(space, peaks=(4.0, 6.0)):
    """The fake evaluator's AEAR (peak at log10 kn1, kn2 = peaks, growing with the total inertia), cn1 too."""
    names = space.names

    def f(X):
        p = {n: X[:, i] for i, n in enumerate(names)}
        return (
            1000
            - 100 * (np.log10(p["kn1"]) - peaks[0]) ** 2
            - 100 * (np.log10(p["kn2"]) - peaks[1]) ** 2
            + 10 * (p["Jn1_percent"] + p["Jn2_percent"])
            - 20 * (np.log10(p["cn1"]) + 1) ** 2
        )

    return f


def test_stages_section(tmp_path):
    study = load_study(study_file(tmp_path, extra=FAST_STAGES))
    stages = study.stages
    assert stages.hidden_layers == (32, 32) and stages.population_size == 16 and stages.min_improvement == 0.0
    assert load_study(study_file(tmp_path, name="plain")).stages == StageSettings()
    shipped = load_study(f"{REPO}/study_configs/first_gear_25_throttle.toml").stages
    assert shipped.surrogate_min_r2 == 0.8 and shipped.max_iterations >= 1 and shipped.refine_steps >= 1
    assert load_study(study_file(tmp_path, name="off", extra="[stages]\nrefine_steps = 0\n")).stages.refine_steps == 0
    for bad, words in (
        ("[stages]\nfoo = 1\n", "unknown key 'foo'"),
        ("[stages]\nhidden_layers = [64, 0]\n", "'hidden_layers' must be"),
        ("[stages]\npopulation_size = 2.5\n", "'population_size' must be a whole number"),
        ("[stages]\nsurrogate_min_r2 = 1.5\n", "'surrogate_min_r2' must be in"),
        ("[stages]\nrefine_steps = -1\n", "'refine_steps' must be a whole number >= 0"),
        ("[stages]\ntrust_radius = 0\n", r"'trust_radius' must be in \(0, 1\]"),
        ("[stages]\ntrust_radius = 0.05\ntrust_min_radius = 0.1\n", "must not exceed trust_radius"),
    ):
        with pytest.raises(ConfigError, match=words):
            load_study(study_file(tmp_path, name="bad", extra=bad))
    # [stages] is part of the fingerprint, like [search]
    other = load_study(study_file(tmp_path, name="other", extra=FAST_STAGES.replace("cv_folds = 3", "cv_folds = 4")))
    assert config_fingerprint(other) != config_fingerprint(study)


@pytest.mark.slow
def test_surrogate_quality_smooth_and_noise(tmp_path):
    space = _space(tmp_path)
    X = _random_points(space, 500)
    f = _analytic(space)
    model = AEARSurrogate([p.log for p in space.parameters], (32, 32))
    smooth = cross_validate(model, X, f(X), folds=3)
    assert smooth.r2 > 0.95 and smooth.n_train == len(X)
    noise = cross_validate(model, X, np.random.default_rng(1).normal(size=len(X)), folds=3)
    assert noise.r2 < 0.2  # the quality bar catches a surrogate that learnt nothing
    fitted = AEARSurrogate([p.log for p in space.parameters], (32, 32)).fit(X, f(X))
    assert fitted.score(X, f(X)) > 0.95
    copy = AEARSurrogate.from_bytes(fitted.to_bytes())
    assert np.array_equal(copy.predict(X[:10]), fitted.predict(X[:10]))
    two = AEARSurrogate([p.log for p in space.parameters], (32, 32)).fit(X, np.column_stack([f(X), -f(X)]))
    assert two.predict(X[:5]).shape == (5, 2)


@pytest.mark.slow
def test_genetic_finds_the_constrained_optimum(tmp_path):
    space = _space(tmp_path)
    f = _analytic(space)
    settings = StageSettings(population_size=48, generations=40, n_candidates=8)
    result = GeneticSearch(space, lambda X: f(X)[:, None], 1, settings).run(seed=3)
    assert result.n_feasible < result.n_evaluated  # infeasible children were proposed, and discarded
    assert len(result.candidates) == 8
    for c in result.candidates:  # every candidate is feasible
        assert c.params["Jn1_percent"] + c.params["Jn2_percent"] <= 15.0
    best = result.candidates[0].params
    # the optimum: kn1 = 1e4, kn2 = 1e6, cn1 = 0.1, on the boundary Jn1 + Jn2 = 15 (objective 1150)
    assert abs(np.log10(best["kn1"]) - 4) < 0.15 and abs(np.log10(best["kn2"]) - 6) < 0.15
    assert abs(np.log10(best["cn1"]) + 1) < 0.3
    assert best["Jn1_percent"] + best["Jn2_percent"] > 14.7
    assert result.candidates[0].predicted[0] > 1145
    keys = [tuple(c.params.values()) for c in result.candidates]
    assert len(set(keys)) == len(keys)
    # excluded (already simulated) points are never candidates again
    again = GeneticSearch(space, lambda X: f(X)[:, None], 1, settings).run(seed=3, exclude=keys)
    assert not set(keys) & {tuple(c.params.values()) for c in again.candidates}
    # two conflicting objectives: a Pareto front, candidates feasible and mutually non-dominated
    g = _analytic(space, peaks=(5.0, 6.0))
    multi = GeneticSearch(
        space,
        lambda X: np.column_stack([f(X), g(X)]),
        2,
        StageSettings(population_size=32, generations=15, n_candidates=6),
    ).run(seed=1)
    assert multi.front_size > 1
    values = np.array([c.predicted for c in multi.candidates])
    assert non_dominated(values).all()
    assert all(c.params["Jn1_percent"] + c.params["Jn2_percent"] <= 15.0 for c in multi.candidates)


class _CountingEvaluator(FakeEvaluator):
    def __init__(self):
        super().__init__()
        self.designs = []

    def evaluate(self, designs, excitation=1.0):
        self.designs += [tuple(design_key(d)) for d in designs]
        return super().evaluate(designs, excitation)


def test_verify_never_resimulates(tmp_path):
    url = f"sqlite:///{tmp_path}/v.db"
    study = OptimisationStudy.launch(study_file(tmp_path, n_trials=16, batch_size=8), url)
    study.explore(FakeEvaluator())
    explored = [t for t in study.optuna_study.get_trials() if t.state == TrialState.COMPLETE]
    new = dict(explored[0].params, kn1=explored[0].params["kn1"] * 1.5)
    candidates = [
        Candidate(dict(explored[0].params), [1.0], 1.0),
        Candidate(new, [1234.5], 1.0),
        Candidate(dict(new), [1234.5], 1.0),
    ]
    fake = _CountingEvaluator()
    verifier = Verifier(study.optuna_study, study.space, NominalAEAR(fake), "me")
    result = verifier.run(candidates, iteration=0)
    assert result.evaluated_here == 1 and result.skipped == 2 and len(fake.designs) == 1
    again = verifier.run(candidates, iteration=0)
    assert again.evaluated_here == 0 and len(fake.designs) == 1
    (trial,) = again.trials
    assert trial.user_attrs["stage"] == "verify" and trial.user_attrs["predicted"] == {MANOEUVRE: 1234.5}
    assert trial.value == pytest.approx(expected_aear(trial.params), rel=1e-12)
    assert trial.system_attrs["constraints:inertia"] == pytest.approx(new["Jn1_percent"] + new["Jn2_percent"] - 15)
    assert params_key(trial.params) == params_key(new)


def _unit_distance(design_space, A, B) -> np.ndarray:
    """Max-norm distances (len(A), len(B)) in the normalised space."""
    ua, ub = design_space.to_unit(A), design_space.to_unit(B)
    return np.max(np.abs(ua[:, None, :] - ub[None, :, :]), axis=2)


def test_trust_region_proposals(tmp_path):
    """A step's designs: inside the region around the centre and inside the bounds (on a bound when the
    optimum is beyond it), feasible, apart from each other and from every simulated design, ranked by the
    local model's upper bound (above its prediction); the same seed gives the same designs."""
    space = _space(tmp_path)
    design_space = space
    f = _analytic(space, peaks=(4.0, 7.5))  # kn2's optimum lies beyond its 1e7 bound
    X = _random_points(space, 300)
    best = X[np.argmax(f(X))].copy()
    best[space.names.index("kn2")] = 10**6.8  # the best simulated design, 0.2 decades below the bound
    X = np.vstack([X, best])
    Y = f(X)[:, None]
    centre = int(np.argmax(Y[:, 0]))
    assert centre == len(X) - 1
    region = TrustRegion(space, StageSettings(refine_candidates=12, trust_neighbours=64))
    radius = 0.1  # 0.4 decades of kn: the region reaches beyond kn2's bound and is clipped to it
    candidates = region.propose(X, Y, centre, radius, X, Y.max(axis=0), seed=(0, 0, 0))
    assert len(candidates) == 12
    P = np.array([[c.params[n] for n in space.names] for c in candidates])
    U = design_space.to_unit(P)
    assert np.all(np.abs(U - design_space.to_unit(X[centre : centre + 1])) <= radius + 1e-9)
    assert np.all(P >= [p.low for p in space.parameters]) and np.all(P <= [p.high for p in space.parameters])
    assert design_space.feasible(P).all()
    apart = _unit_distance(design_space, P, P) + np.eye(len(P))
    assert apart.min() >= SEPARATION * radius and _unit_distance(design_space, P, X).min() >= SEPARATION * radius
    scores = [c.score for c in candidates]
    assert scores == sorted(scores, reverse=True)
    error = np.array([c.predicted[0] for c in candidates]) - f(P)  # the local model against the analytic answer
    assert np.abs(error).max() < 0.002 * (Y.max() - Y.min())
    assert any(c.params["kn2"] == space.parameter("kn2").high for c in candidates)
    again = region.propose(X, Y, centre, radius, X, Y.max(axis=0), seed=(0, 0, 0))
    assert [c.params for c in again] == [c.params for c in candidates]
    other = region.propose(X, Y, centre, radius, X, Y.max(axis=0), seed=(0, 0, 1))
    assert [c.params for c in other] != [c.params for c in candidates]


REFINE_STUDY = """[stages]
hidden_layers = [32, 32]
cv_folds = 3
surrogate_min_r2 = 0.5
max_extensions = 0
population_size = 16
generations = 10
max_iterations = 2
min_improvement = 0.0
"""


@pytest.mark.slow
def test_refine_converges_beyond_the_genetic_search(tmp_path):
    """With as many simulations (96 explored + 56), GA + trust region ends within 0.2 of the fake evaluator's
    known optimum (1150: kn1 = 1e4, kn2 = 1e6, Jn1 + Jn2 = 15 %) and ten times closer than the GA alone; every
    design is feasible, inside the bounds and simulated once; the same config and seed give the same designs."""
    url = f"sqlite:///{tmp_path}/c.db"
    ga = study_file(
        tmp_path, n_trials=96, batch_size=32, name="ga", extra=REFINE_STUDY + "n_candidates = 28\nrefine_steps = 0\n"
    )
    tr = study_file(
        tmp_path,
        n_trials=96,
        batch_size=32,
        name="tr",
        extra=REFINE_STUDY + "n_candidates = 4\nrefine_steps = 6\nrefine_candidates = 4\n",
    )
    runs = {}
    for name, config in (("ga", ga), ("tr", tr), ("tr_again", tr)):
        study = OptimisationStudy.launch(config, url, name=name)
        fake = _CountingEvaluator()
        runs[name] = (study.run(fake), study.optuna_study.get_trials(), fake.designs)
    gap = {name: 1150.0 - table["aear"][MANOEUVRE] for name, (table, _t, _d) in runs.items()}
    assert len(runs["ga"][2]) == len(runs["tr"][2]) == 96 + 2 * 28
    assert 0 <= gap["tr"] < 0.2 and gap["tr"] < gap["ga"] / 10
    assert runs["tr"][0]["source"]["stage"] == "refine"
    space = _space(tmp_path)
    for _table, trials, designs in runs.values():
        assert len(designs) == len(set(designs))
        X = np.array([[t.params[n] for n in space.names] for t in trials])
        assert space.feasible(X).all()
        assert np.all(X >= [p.low for p in space.parameters]) and np.all(X <= [p.high for p in space.parameters])
    refined = [t for t in runs["tr"][1] if t.user_attrs.get("stage") == "refine"]
    assert len(refined) == 2 * 6 * 4 and {t.user_attrs["step"] for t in refined} == set(range(6))
    assert [t.params for t in refined] == [
        t.params for t in runs["tr_again"][1] if t.user_attrs.get("stage") == "refine"
    ]
    repo = StudyRepository(url)
    assert repo.stage("ga", "refine", 0) is None and repo.stage("ga", "verify", 1).payload["stop"]
    steps = repo.stage("tr", "refine", 0).payload["steps"]
    assert steps[0]["radius"] == 0.1 and all(s["done"] for s in steps)
    for a, b in zip(steps, steps[1:]):  # kept after an improvement, halved otherwise, reset once below 0.01
        expected = a["radius"] if a["improved"] else a["radius"] / 2
        assert b["radius"] == (expected if expected >= 0.01 else 0.1)


@pytest.mark.slow
def test_full_launch_export_and_round_trips(tmp_path, capsys):
    url = f"sqlite:///{tmp_path}/f.db"
    config = study_file(tmp_path, n_trials=96, batch_size=32, extra=FAST_STAGES)
    study = OptimisationStudy.launch(config, url)
    fake = _CountingEvaluator()
    table = study.run(fake)
    repo = StudyRepository(url)
    recorded = {(s.stage, s.iteration): s.state for s in repo.stages("fake_study")}
    assert recorded[("explore", 0)] == recorded[("export", 0)] == "done"
    assert all(recorded[(stage, 0)] == "done" for stage in ("surrogate", "genetic", "verify", "refine"))
    trials = study.optuna_study.get_trials()
    simulated = [
        tuple(params_key(t.params)) for t in trials if t.state == TrialState.COMPLETE or "failure" in t.user_attrs
    ]
    assert len(simulated) == len(set(simulated)) == len(fake.designs) == len(set(fake.designs))
    verified = [t for t in trials if t.user_attrs.get("stage") == "verify"]
    assert verified and all("predicted" in t.user_attrs for t in verified)
    # the answer is the best simulated design, feasible
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert table["aear"][MANOEUVRE] == max(t.value for t in complete)
    assert table["inertia_percent"] <= 15.0 and len(table["nes"]) == 2
    source = study.optuna_study.trials[table["source"]["trial"]]  # the exported design is that stored trial's
    assert [(n["kn"], n["Jn_percent"], n["cn"]) for n in table["nes"]] == [
        (source.params[f"kn{i}"], source.params[f"Jn{i}_percent"], source.params[f"cn{i}"]) for i in (1, 2)
    ]
    assert table["aear"][MANOEUVRE] == source.value and table["source"]["stage"] == source.user_attrs["stage"]
    surrogate = repo.surrogate("fake_study")
    assert table["surrogate"]["cv_r2"] == surrogate.cv_r2 and surrogate.n_train >= 64
    # round trips: JSON exactly, CSV the table's numbers exactly, Markdown shows them
    stored = {fmt: repo.export("fake_study", fmt).content for fmt in ("md", "csv", "json")}
    assert from_json(stored["json"]) == table == from_json(to_json(table))
    back = from_csv(stored["csv"])
    assert back["nes"] == table["nes"] and back["aear"] == table["aear"]
    assert back["inertia_percent"] == table["inertia_percent"] and back["source"]["trial"] == table["source"]["trial"]
    assert from_csv(to_csv(table))["nes"] == table["nes"]
    md = stored["md"]
    assert "| NES | kn (N·m/rad³) | Jn (% of J3) | cn (N·m·s/rad) |" in md
    rows = [line.split("|")[1:-1] for line in md.splitlines() if re.match(r"\| [12] \|", line)]
    shown = [[float(v) for v in row[1:]] for row in rows]  # the Markdown's numbers against the stored trial's
    for i, row in zip((1, 2), shown):
        assert row == pytest.approx(
            [source.params[f"kn{i}"], source.params[f"Jn{i}_percent"], source.params[f"cn{i}"]], rel=1e-3
        )
    for fmt in ("md", "csv", "json"):
        out = tmp_path / f"t.{fmt}"
        assert main(["export", "fake_study", "--storage", url, "--format", fmt, "--out", str(out)]) == 0
        assert out.read_text() == stored[fmt]
    capsys.readouterr()
    assert main(["study", "status", "fake_study", "--storage", url]) == 0
    status = capsys.readouterr().out
    assert "stage: export done" in status and "best verified AEAR: trial" in status and "R²" in status
    # launched again: nothing simulated, the same table
    again = OptimisationStudy.launch(config, url)
    fake2 = _CountingEvaluator()
    assert again.run(fake2) == table and not fake2.designs


@pytest.mark.slow
def test_surrogate_below_the_bar_extends_exploration(tmp_path):
    url = f"sqlite:///{tmp_path}/b.db"
    config = study_file(
        tmp_path,
        n_trials=48,
        batch_size=16,
        extra=FAST_STAGES.replace("surrogate_min_r2 = 0.5", "surrogate_min_r2 = 0.9999").replace(
            "max_iterations = 2", "max_iterations = 1"
        ),
    )
    study = OptimisationStudy.launch(config, url)
    notes = []

    class Collect(Reporter):
        def note(self, text):
            notes.append(text)

    table = study.run(FakeEvaluator(), Collect())
    explored = [t for t in study.optuna_study.get_trials() if t.user_attrs.get("stage") == "explore"]
    assert len(explored) == 48 + 32  # one extension of extra_exploration_trials
    assert any("below 0.9999: exploring 32 more" in n for n in notes)
    assert any("still below" in n for n in notes)
    assert table["surrogate"]["accepted"] is False and "BELOW the quality bar" in to_markdown(table)


def add_second_manoeuvre(config) -> None:
    """The study file with a copy of its manoeuvre named "second" (for ``_TwoManoeuvres``)."""
    text = config.read_text()
    block = text[text.index("[[manoeuvre]]") : text.index("[solver]")]
    config.write_text(
        text.replace("[solver]", block.replace(f'name = "{MANOEUVRE}"', 'name = "second"', 1) + "[solver]", 1)
    )


class _TwoManoeuvres:
    """Two manoeuvres whose AEARs peak at different kn1 (1e4 and 1e5): a Pareto front between them."""

    manoeuvre_names = (MANOEUVRE, "second")

    def evaluate(self, designs, excitation=1.0):
        from pipeline.scoring import DesignScore, ManoeuvreScore

        scores = []
        for d in designs:
            kn1, kn2 = np.log10(d.nes[0].kn), np.log10(d.nes[1].kn)
            common = 1000 - 100 * (kn2 - 6) ** 2 + 10 * d.inertia_percent
            scores.append(
                DesignScore(
                    d,
                    d.inertia_percent,
                    15.0,
                    [
                        ManoeuvreScore(MANOEUVRE, aear=common - 100 * (kn1 - 4) ** 2),
                        ManoeuvreScore("second", aear=common - 100 * (kn1 - 5) ** 2),
                    ],
                )
            )
        return scores


@pytest.mark.slow
def test_two_manoeuvres_pareto_and_compromise(tmp_path):
    config = study_file(tmp_path, n_trials=128, batch_size=64, extra=FAST_STAGES, name="multi")
    add_second_manoeuvre(config)
    study = OptimisationStudy.launch(config, f"sqlite:///{tmp_path}/m.db")
    table = study.run(_TwoManoeuvres())
    assert len(study.optuna_study.directions) == 2 and table["manoeuvres"] == [MANOEUVRE, "second"]
    complete = [t for t in study.optuna_study.get_trials() if t.state == TrialState.COMPLETE]
    aear = np.array([t.values for t in complete])
    chosen = next(t for t in complete if t.number == table["source"]["trial"])
    assert table["compromise"] and not any(np.all(v >= chosen.values) and np.any(v > chosen.values) for v in aear)
    # the manoeuvres differ only in their kn1 optimum (1e4, 1e5): the balanced design sits halfway, in log
    print(f"compromise: log10 kn1 = {np.log10(table['nes'][0]['kn']):.3f}")
    assert abs(np.log10(table["nes"][0]["kn"]) - 4.5) < 0.15
    assert from_csv(to_csv(table))["aear"] == table["aear"]


STAGE_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from optimisation_helpers import FakeEvaluator, hold
from pipeline.optimisation import OptimisationStudy
from pipeline.optimisation.runtime import verifier
from pipeline.optimisation.search import genetic, surrogate
marker = {marker!r}
if {stage!r} == "surrogate":
    def held_fit(self, X, y, progress=None, sample_weight=None):
        hold(marker)
    surrogate.AEARSurrogate.fit = held_fit
elif {stage!r} == "genetic":
    init = genetic.GeneticSearch.__init__
    def held_init(self, space, predict, *a, **k):
        def held_predict(X):
            hold(marker)
        init(self, space, held_predict, *a, **k)
    genetic.GeneticSearch.__init__ = held_init
study = OptimisationStudy.launch({config!r}, {url!r}, heartbeat_interval_s=1, grace_period_s=2)
study.run(FakeEvaluator(log={log!r}, hold_at=2 if {stage!r} == "explore" else None, marker=marker,
                        hold_names=({stage!r},) if {stage!r} in ("verify", "refine") else ()))
"""


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["explore", "surrogate", "genetic", "verify", "refine"])
def test_sigkill_mid_stage_and_resume(tmp_path, stage):
    url = f"sqlite:///{tmp_path}/k.db"
    config = study_file(tmp_path, n_trials=96, batch_size=32, extra=FAST_STAGES)
    log = tmp_path / "evaluated.jsonl"

    marker = tmp_path / "inside"

    def script(held):
        path = tmp_path / f"run_{held}.py"
        path.write_text(
            STAGE_SCRIPT.format(
                tests=str(Path(__file__).parent),
                stage=held,
                config=str(config),
                url=url,
                log=str(log),
                marker=str(marker),
            )
        )
        return path

    proc = subprocess.Popen([sys.executable, str(script(stage))], cwd=REPO)
    try:
        assert wait_for(marker.exists, 120), f"the {stage} stage was never reached"
        assert proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    repo = StudyRepository(url)
    assert repo.stage("fake_study", stage, 0).state == "running"  # killed mid-stage
    assert repo.export("fake_study", "json") is None

    def recorded():
        trials = optuna.load_study(study_name="fake_study", storage=url).get_trials()
        return trials, [
            tuple(params_key(t.params)) for t in trials if t.state == TrialState.COMPLETE or "failure" in t.user_attrs
        ]

    _trials, done_before = recorded()
    first = len(log.read_text().splitlines()) if log.exists() else 0
    if stage in ("verify", "refine"):  # killed mid-batch: its designs enqueued and claimed, none simulated
        verified = [t for t in _trials if t.user_attrs.get("stage") == stage]
        assert verified and all(t.state == TrialState.RUNNING for t in verified)
    subprocess.run([sys.executable, str(script("none"))], cwd=REPO, check=True, timeout=60)
    again = [tuple(json.loads(line)["design"]) for line in log.read_text().splitlines()[first:]]
    assert again and not set(done_before) & set(again)  # no recorded simulation repeated; verification done
    assert repo.stage("fake_study", "export", 0).state == "done"
    trials, simulated = recorded()
    assert len(simulated) == len(set(simulated)) == len(done_before) + len(again)
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    assert (
        sum(
            t.user_attrs.get("stage") == "explore" and (t.state == TrialState.COMPLETE or "failure" in t.user_attrs)
            for t in trials
        )
        == 96
    )
    # the export is what an uninterrupted run exports (the trial numbers aside: retries renumber them)
    reference = OptimisationStudy.launch(config, f"sqlite:///{tmp_path}/reference.db").run(FakeEvaluator())
    resumed = from_json(repo.export("fake_study", "json").content)
    for table in (reference, resumed):
        table["source"].pop("trial")
    assert resumed == reference
    if stage == "refine":  # the killed step went on with the designs it had recorded, not new ones
        step = repo.stage("fake_study", "refine", 0).payload["steps"][0]
        simulated_step = [
            params_key(t.params)
            for t in trials
            if t.user_attrs.get("stage") == "refine"
            and t.user_attrs.get("iteration") == 0
            and t.user_attrs.get("step") == 0
            and (t.state == TrialState.COMPLETE or "failure" in t.user_attrs)
        ]
        assert sorted(simulated_step) == sorted(params_key(c["params"]) for c in step["candidates"])


def test_unknown_study_is_one_line(tmp_path, capsys):
    url = f"sqlite:///{tmp_path}/u.db"
    OptimisationStudy.launch(study_file(tmp_path), url)
    for argv in (
        ["export", "nosuch", "--storage", url],
        ["study", "status", "nosuch", "--storage", url],
        ["export", "fake_study", "--storage", url, "--format", "json"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0]
        assert ("no study named 'nosuch'" in err[0]) or ("has no export yet" in err[0])


def _symmetric(space):
    """An objective of two interchangeable NESs: a peak per NES in log10 kn (at 4.5) and cn, plus a coupling that
    rewards unequal stiffnesses — unchanged when the two NESs are exchanged."""
    i = {n: space.names.index(n) for n in space.names}

    def h(X, k):
        return (
            -100 * (np.log10(X[:, i[f"kn{k}"]]) - 4.5) ** 2
            + 10 * X[:, i[f"Jn{k}_percent"]]
            - 20 * (np.log10(X[:, i[f"cn{k}"]]) + 2) ** 2
        )

    return lambda X: 1000 + h(X, 1) + h(X, 2) + 15 * (np.log10(X[:, i["kn1"]]) - np.log10(X[:, i["kn2"]])) ** 2


def test_surrogate_learns_the_nes_exchange(tmp_path):
    """Trained on each design with its NESs exchanged as well (SearchSpace.nes_permutations), the MLP predicts
    an objective that is symmetric in the NESs better from the same designs than without, and symmetrically."""
    space = _space(tmp_path)
    [order] = space.nes_permutations()
    assert [space.names[k] for k in order] == ["kn2", "Jn2_percent", "cn2", "kn1", "Jn1_percent", "cn1"]
    f = _symmetric(space)
    X, fresh = _random_points(space, 120, seed=4), _random_points(space, 2000, seed=5)
    assert np.allclose(f(fresh[:, order]), f(fresh))  # the test objective is symmetric
    log = [p.log for p in space.parameters]
    plain = AEARSurrogate(log, (32, 32)).fit(X, f(X))
    symmetric = AEARSurrogate(log, (32, 32), permutations=[order]).fit(X, f(X))
    error = {
        name: float(np.sqrt(np.mean((model.predict(fresh) - f(fresh)) ** 2)))
        for name, model in (("plain", plain), ("symmetric", symmetric))
    }
    print(f"\nRMSE on 2000 fresh designs, 120 trained: {error}")
    assert error["symmetric"] < 0.9 * error["plain"]
    assert np.allclose(symmetric.predict(fresh[:, order]), symmetric.predict(fresh), rtol=0, atol=1e-9)


@pytest.mark.slow
def test_committee_is_its_cross_validation(tmp_path):
    """A committee (folds = K) is the K networks of a shuffled K-fold split, network k fitted without fold k
    (random_state + k); its out-of-fold predictions are those networks' on their held-out folds, and it
    predicts their mean: rebuilt here from single networks fitted on the same folds."""
    space = _space(tmp_path)
    X = _random_points(space, 150, seed=2)
    y = _analytic(space)(X)
    log = [p.log for p in space.parameters]
    committee = AEARSurrogate(log, (16,), random_state=7, folds=3).fit(X, y)
    splits = list(KFold(3, shuffle=True, random_state=7).split(X))
    singles = [
        AEARSurrogate(log, (16,), random_state=7 + k).fit(X[train], y[train]) for k, (train, _test) in enumerate(splits)
    ]
    oof = np.empty_like(y)
    for single, (_train, test) in zip(singles, splits):
        oof[test] = single.predict(X[test])
    assert np.array_equal(committee.oof_, oof)
    fresh = _random_points(space, 300, seed=3)
    assert np.allclose(
        committee.predict(fresh), np.mean([m.predict(fresh) for m in singles], axis=0), rtol=1e-12, atol=0
    )
    cv = validated(committee, y)
    assert cv.folds == 3 and cv.n_train == len(X) and cv.r2 == pytest.approx(r2_score(y, oof), rel=1e-12)
    assert cross_validate(committee, X, y).r2 == cv.r2  # a committee cross-validates on its own folds
    copy = AEARSurrogate.from_bytes(committee.to_bytes())
    assert copy.get_params() == committee.get_params() and np.array_equal(copy.predict(fresh), committee.predict(fresh))
