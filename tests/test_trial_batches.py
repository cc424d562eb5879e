"""storage.trial_batches: the Explore stage's batched trial writes, read back by Optuna; two SQLite workers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import optuna
import pytest
from optimisation_helpers import params_key, start_held_workers, study_file
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState

from pipeline.config import load_study
from pipeline.optimisation import IndexedSampler, OptimisationStudy
from storage import optuna_storage
from storage.trial_batches import NewTrial, Outcome, TrialBatches

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _study(url, name="s"):
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.create_study(storage=optuna_storage(url), study_name=name, directions=["maximize"])


@pytest.mark.filterwarnings("ignore:Heartbeat")
def test_created_and_finished_trials_read_back_as_optuna_writes_them(tmp_path):
    study = _study(f"sqlite:///{tmp_path}/b.db")
    study.tell(study.ask({"x": FloatDistribution(0.0, 1.0)}), 0.5)  # an Optuna trial first: numbering continues
    batches = TrialBatches(study._storage, study._study_id)
    dist = FloatDistribution(1e-3, 1.0, log=True)
    made = batches.create(lambda n: NewTrial({"x": 0.01 * (n + 1)}, {"x": dist}, {"worker": "w", "stage": "explore"},
                                             {"constraints:inertia": -1.0 * n}), n=5, budget=4)
    assert [t.number for t in made] == [1, 2, 3]  # the budget holds 4 slots, one is taken
    assert batches.create(lambda n: None, n=5, budget=4) == []
    running = study.get_trials(states=(TrialState.RUNNING,))
    assert [t.number for t in running] == [1, 2, 3]
    t = running[0]
    assert t.params == {"x": pytest.approx(0.02)} and t.distributions == {"x": dist}
    assert t.user_attrs == {"worker": "w", "stage": "explore"} and t.system_attrs == {"constraints:inertia": -1.0}
    # another worker fails trial 2 as stale meanwhile: finishing leaves it alone
    study._storage.set_trial_state_values(made[1].trial_id, TrialState.FAIL)
    done = batches.finish([Outcome(made[0].trial_id, TrialState.COMPLETE, [7.5], {"aear": {"m": 7.5}}),
                           Outcome(made[1].trial_id, TrialState.COMPLETE, [9.0], {"aear": {"m": 9.0}}),
                           Outcome(made[2].trial_id, TrialState.FAIL, None, {"failure": "travel limit"})])
    assert done == [made[0].trial_id, made[2].trial_id]
    trials = {t.number: t for t in study.get_trials()}
    assert trials[1].state == TrialState.COMPLETE and trials[1].value == 7.5 and trials[1].datetime_complete
    assert trials[1].user_attrs == {"worker": "w", "stage": "explore", "aear": {"m": 7.5}}
    assert trials[2].state == TrialState.FAIL and "aear" not in trials[2].user_attrs
    assert trials[3].state == TrialState.FAIL and trials[3].user_attrs["failure"] == "travel limit"
    assert study.best_trial.number == 1
    batches.beat([made[0].trial_id])  # heartbeats of finished trials: harmless


def test_batched_trials_get_the_samplers_points(tmp_path):
    """The batched path stores exactly what Optuna's ask/suggest would with the study's sampler."""
    config = study_file(tmp_path, n_trials=24, batch_size=8)
    url = f"sqlite:///{tmp_path}/p.db"
    from optimisation_helpers import FakeEvaluator
    OptimisationStudy.launch(config, url).explore(FakeEvaluator())
    trials = optuna.load_study(study_name="fake_study", storage=url).get_trials()
    space = load_study(config).search
    reference = optuna.create_study(sampler=IndexedSampler(space.names, "qmc", 0), directions=["maximize"])
    for t in sorted(trials, key=lambda t: t.number):
        trial = reference.ask()
        assert params_key(space.suggest(trial)) == params_key(t.params)
        assert trial.distributions == t.distributions
        reference.tell(trial, 0.0)
    assert not [t for t in trials if t.state == TrialState.PRUNED]


def test_two_workers_on_sqlite(tmp_path):
    url = f"sqlite:///{tmp_path}/two.db"
    config = study_file(tmp_path, n_trials=120, batch_size=8)
    log = tmp_path / "evaluated.jsonl"
    procs = start_held_workers(tmp_path, config, url, "shared", log)
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    trials = optuna.load_study(study_name="shared", storage=url).get_trials()
    counted = [t for t in trials if t.state == TrialState.COMPLETE or "failure" in t.user_attrs]
    assert len(counted) == len(trials) == 120  # nothing created beyond the budget, nothing left running
    assert len({t.user_attrs["worker"] for t in counted}) == 2
    assert sorted(t.number for t in trials) == list(range(120))
    evaluated = [tuple(e["design"]) for e in map(json.loads, log.read_text().splitlines())]
    assert len(evaluated) == len(set(evaluated)) == 120


def test_new_sqlite_file_opened_by_many_workers_at_once(tmp_path):
    """Workers started together on a new SQLite file race to create Optuna's tables: none may fail."""
    url = f"sqlite:///{tmp_path}/race.db"
    code = f"from storage import optuna_storage; optuna_storage({url!r})"
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stderr=subprocess.PIPE, text=True)
             for _ in range(4)]
    results = [(p.wait(timeout=60), p.stderr.read()) for p in procs]
    assert all(rc == 0 for rc, _ in results), results
