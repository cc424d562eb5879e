"""storage.trial_batches: the Explore stage's batched trial writes, read back by Optuna; two SQLite workers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from datetime import datetime

import optuna
import pytest
from optimisation_helpers import params_key, pg_url, start_held_workers, study_file  # noqa: F401
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial
from sqlalchemy import update

from pipeline.config import load_study
from pipeline.optimisation import IndexedSampler, OptimisationStudy
from storage import optuna_storage
from storage.trial_batches import _BEATS, NewTrial, Outcome, TrialBatches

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
    made = batches.create(
        lambda n: NewTrial(
            {"x": 0.01 * (n + 1)}, {"x": dist}, {"worker": "w", "stage": "explore"}, {"constraints:inertia": -1.0 * n}
        ),
        n=5,
        budget=4,
    )
    assert [t.number for t in made] == [1, 2, 3]  # the budget holds 4 slots, one is taken
    assert batches.create(lambda n: None, n=5, budget=4) == []
    running = study.get_trials(states=(TrialState.RUNNING,))
    assert [t.number for t in running] == [1, 2, 3]
    t = running[0]
    assert t.params == {"x": pytest.approx(0.02)} and t.distributions == {"x": dist}
    assert t.user_attrs == {"worker": "w", "stage": "explore"} and t.system_attrs == {"constraints:inertia": -1.0}
    # another worker fails trial 2 as stale meanwhile: finishing leaves it alone
    study._storage.set_trial_state_values(made[1].trial_id, TrialState.FAIL)
    done = batches.finish(
        [
            Outcome(made[0].trial_id, TrialState.COMPLETE, [7.5], {"aear": {"m": 7.5}}),
            Outcome(made[1].trial_id, TrialState.COMPLETE, [9.0], {"aear": {"m": 9.0}}),
            Outcome(made[2].trial_id, TrialState.FAIL, None, {"failure": "travel limit"}),
        ]
    )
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_new_sqlite_file_opened_by_many_workers_at_once(tmp_path):
    """Workers started together on a new SQLite file race to create Optuna's tables: none may fail."""
    url = f"sqlite:///{tmp_path}/race.db"
    code = f"from storage import optuna_storage; optuna_storage({url!r})"
    procs = [
        subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stderr=subprocess.PIPE, text=True) for _ in range(4)
    ]
    results = [(p.wait(timeout=60), p.stderr.read()) for p in procs]
    assert all(rc == 0 for rc, _ in results), results


LONG_AGO = datetime(2000, 1, 1)
DIST = {"x": FloatDistribution(1e-3, 1.0, log=True)}


def _running(study, n: int) -> list:
    """n RUNNING trials whose worker died long ago (heartbeats of 2000-01-01): two asked by Optuna, one
    a retry copy already (of trial 0, popped from the queue), the rest created in a batch."""
    storage = study._storage
    study.enqueue_trial({"x": 0.3})
    first = study.ask(DIST)
    first.set_user_attr("worker", "dead:1")
    storage.set_trial_system_attr(first._trial_id, "constraints:inertia", [-2.0])
    study.add_trial(
        create_trial(
            state=TrialState.WAITING,
            params=first.params,
            distributions=DIST,
            user_attrs={"worker": "dead:1"},
            system_attrs={"failed_trial": 0, "retry_history": [0]},
        )
    )
    popped = study.ask()
    ids = [first._trial_id, popped._trial_id]
    batches = TrialBatches(storage, study._study_id)
    ids += [
        t.trial_id
        for t in batches.create(
            lambda k: NewTrial({"x": 0.01 * (k + 1)}, DIST, {"worker": "dead:2"}, {"constraints:inertia": [-1.0]}),
            n - 2,
            100,
        )
    ]
    for trial_id in ids[:2]:
        storage.record_heartbeat(trial_id)
    with batches.engine.begin() as c:
        c.execute(update(_BEATS).where(_BEATS.c.trial_id.in_(ids)).values(heartbeat=LONG_AGO))
    return ids


def _shape(study) -> list:
    return [(t.number, t.state, t.params, t.user_attrs, t.system_attrs) for t in study.get_trials()]


@pytest.mark.filterwarnings("ignore:Heartbeat", "ignore::optuna.exceptions.ExperimentalWarning")
def test_stale_trials_failed_and_copied_as_optunas_retry_callback_does(tmp_path):
    """fail_stale gives the failed trials and the queued copies that Optuna's fail_stale_trials with
    RetryHeartbeatStaleTrialCallback gives (the independent answer), and fails a trial that never beat."""
    url = f"sqlite:///{tmp_path}/stale.db"
    ours, optunas = _study(url, "ours"), _study(url, "optunas")
    ids = _running(ours, 5)
    _running(optunas, 5)
    optuna.storages.fail_stale_trials(optunas)
    batches = TrialBatches(ours._storage, ours._study_id)
    assert batches.fail_stale(20.0, LONG_AGO) == ids
    assert _shape(ours) == _shape(optunas)
    copies = ours.get_trials(states=(TrialState.WAITING,))
    assert [c.system_attrs["retry_history"] for c in copies] == [[0], [0, 1], [2], [3], [4]]
    assert batches.fail_stale(20.0, LONG_AGO) == []  # nothing is copied twice
    orphan = batches.create(lambda k: NewTrial({"x": 0.5}, DIST), 1, 100)[0]
    with batches.engine.begin() as c:  # a worker killed between creating its batch and the first beat
        c.execute(_BEATS.delete().where(_BEATS.c.trial_id == orphan.trial_id))
    assert batches.fail_stale(20.0, datetime(2999, 1, 1)) == [orphan.trial_id]
    assert ours.get_trials()[-1].system_attrs == {"failed_trial": orphan.number, "retry_history": [orphan.number]}


@pytest.mark.filterwarnings("ignore:Heartbeat")
def test_failing_and_copying_is_one_transaction(tmp_path, monkeypatch):
    """Interrupted after the copies were written (a kill, a lost connection), nothing of it is kept: the
    trials are still RUNNING, and the next call fails and copies each once."""
    study = _study(f"sqlite:///{tmp_path}/atomic.db")
    ids = _running(study, 4)
    batches = TrialBatches(study._storage, study._study_id)
    queue = TrialBatches._queue_copies

    def interrupted(self, c, failed):
        queue(self, c, failed)
        raise ConnectionError("server closed the connection unexpectedly")

    monkeypatch.setattr(TrialBatches, "_queue_copies", interrupted)
    with pytest.raises(ConnectionError):
        batches.fail_stale(20.0, LONG_AGO)
    assert [t.state for t in study.get_trials()] == [TrialState.RUNNING] * 4
    monkeypatch.setattr(TrialBatches, "_queue_copies", queue)
    assert batches.fail_stale(20.0, LONG_AGO) == ids
    assert [t.system_attrs["failed_trial"] for t in study.get_trials(states=(TrialState.WAITING,))] == [0, 0, 2, 3]


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Heartbeat", "ignore::optuna.exceptions.ExperimentalWarning")
def test_a_worker_finishing_while_another_fails_its_trials_as_stale(pg_url):  # noqa: F811
    """PostgreSQL, the race a restart provokes (both come back at once, the worker's heartbeats stale): the
    worker records its batch while two others fail its trials as stale, through this module and through
    Optuna's own call.  Each trial ends either recorded by its worker (no copy) or failed and copied once
    (no result of its worker kept), never both: a design counted twice otherwise."""
    study = _study(pg_url, "race")
    batches = TrialBatches(study._storage, study._study_id)
    outcomes = []
    for _round in range(12):
        made = batches.create(lambda k: NewTrial({"x": 0.001 + 1e-3 * k}, DIST), 8, 10_000)
        with batches.engine.begin() as c:
            c.execute(
                update(_BEATS).where(_BEATS.c.trial_id.in_([t.trial_id for t in made])).values(heartbeat=LONG_AGO)
            )
        start = threading.Barrier(3)
        calls = [
            lambda: batches.finish(
                [Outcome(t.trial_id, TrialState.FAIL, None, {"failure": "travel limit"}) for t in made]
            ),
            lambda: batches.fail_stale(2.0, LONG_AGO),
            lambda: optuna.storages.fail_stale_trials(study),
        ]
        threads = [threading.Thread(target=lambda call=call: (start.wait(), call())) for call in calls]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        outcomes.append(made)
    trials = {t.number: t for t in study.get_trials()}
    copied = {t.system_attrs["failed_trial"] for t in trials.values() if "failed_trial" in t.system_attrs}
    recorded = {n for n, t in trials.items() if "failure" in t.user_attrs and "failed_trial" not in t.system_attrs}
    originals = {t.number for made in outcomes for t in made}
    waiting = {t.system_attrs["failed_trial"] for t in trials.values() if t.state == TrialState.WAITING}
    print(
        f"\n12 rounds of 8 trials: {len(recorded)} recorded by their worker, {len(copied)} failed as stale and copied"
    )
    assert recorded.isdisjoint(copied) and recorded | copied == originals
    assert waiting == copied and len(waiting) == len(copied)


@pytest.mark.filterwarnings("ignore:Heartbeat")
def test_enqueued_trials_claimed_in_order_and_outside_the_explorations_budget(tmp_path):
    study = _study(f"sqlite:///{tmp_path}/q.db")
    batches = TrialBatches(study._storage, study._study_id)
    dist = {"x": FloatDistribution(1e-3, 1.0, log=True)}
    queued = batches.enqueue(
        [
            NewTrial({"x": 0.1 * (k + 1)}, dist, {"stage": "verify", "index": k}, {"constraints:inertia": -1.0 * k})
            for k in range(3)
        ]
    )
    assert [t.number for t in queued] == [0, 1, 2]
    again = [NewTrial({"x": 0.5}, dist, {"stage": "verify"})]
    assert batches.enqueue(again, once={"stage": "verify", "step": None}) == []  # this step is enqueued already
    assert batches.enqueue(again, once={"stage": "verify", "step": 0}) != []  # another step
    study._storage.set_trial_state_values(study.get_trials()[3]._trial_id, TrialState.FAIL)  # out of the way
    waiting = study.get_trials(states=(TrialState.WAITING,))
    assert [t.params for t in waiting] == [{"x": 0.1 * (k + 1)} for k in range(3)] and waiting[2].constraints == {
        "inertia": -2.0
    }
    made = batches.create(lambda n: NewTrial({"x": 0.5}, dist, {"stage": "explore"}), n=5, budget=2)
    assert [t.number for t in made] == [4, 5]  # the verify trials hold no slot of the exploration's budget
    claimed = batches.claim(2, {"worker": "w"}, ("verify", "refine"))
    assert [(t.number, t.params, t.user_attrs) for t in claimed] == [
        (k, {"x": 0.1 * (k + 1)}, {"stage": "verify", "index": k, "worker": "w"}) for k in range(2)
    ]
    assert batches.claim(5, {"worker": "w"}, ("explore",)) == []  # no explore trial waits
    trials = study.get_trials()
    assert [t.state for t in trials[:3]] == [TrialState.RUNNING, TrialState.RUNNING, TrialState.WAITING]
    assert trials[0].datetime_start is not None and trials[0].user_attrs["worker"] == "w"
    # the evaluator raised on trial 0: failed (not by its simulation) and copied, the copy claimed after trial 2
    assert batches.requeue([claimed[0].trial_id]) == [claimed[0].trial_id]
    assert [t.number for t in batches.claim(5, {"worker": "v"}, ("verify",))] == [2, 6]
    copy = study.get_trials()[6]
    assert copy.params == {"x": 0.1} and copy.system_attrs["failed_trial"] == 0 and copy.user_attrs["worker"] == "v"
    assert study.get_trials()[0].state == TrialState.FAIL and "failure" not in study.get_trials()[0].user_attrs


def test_the_explorations_pruning_leaves_later_stages_waiting(tmp_path):
    from optimisation_helpers import FakeEvaluator

    study = OptimisationStudy.launch(study_file(tmp_path, n_trials=8, batch_size=8), f"sqlite:///{tmp_path}/p.db")
    study.explore(FakeEvaluator())
    batches = TrialBatches(study.optuna_study._storage, study.optuna_study._study_id)
    dist = {"kn1": FloatDistribution(1.0, 1e6, log=True)}
    batches.enqueue(
        [NewTrial({"kn1": 10.0}, dist, {"stage": "explore"}), NewTrial({"kn1": 20.0}, dist, {"stage": "verify"})]
    )
    result = study.explore(FakeEvaluator())  # the budget is met: the exploration's retry left waiting is pruned
    assert result.evaluated_here == 0
    states = {t.user_attrs["stage"]: t.state for t in study.optuna_study.get_trials()[8:]}
    assert states == {"explore": TrialState.PRUNED, "verify": TrialState.WAITING}


def test_processes_present_and_claims_take_their_share(tmp_path):
    study = _study(f"sqlite:///{tmp_path}/share.db")
    batches = TrialBatches(study._storage, study._study_id)
    assert [batches.present(w, 60.0) for w in ("a:1", "b:2", "a:1")] == [1, 2, 2]
    assert batches.present("a:1", 60.0, dead=lambda w: w == "b:2") == 1  # b's process is gone: forgotten
    batches.present("b:2", 60.0)
    assert batches.present("a:1", -1.0) == 1  # b silent for longer than the window
    batches.absent("a:1")
    assert batches.present("c:3", 60.0) == 1
    dist = {"x": FloatDistribution(0.0, 1.0)}
    batches.enqueue([NewTrial({"x": k / 8}, dist, {"stage": "refine"}) for k in range(8)])
    # two processes share the stage's 8 trials: 4 each, though either may take 64 at once
    assert [len(batches.claim(64, {"worker": w}, ("refine",), share=2)) for w in ("a", "b", "a")] == [4, 4, 0]


@pytest.fixture(params=["sqlite", "postgresql"])
def any_url(request, tmp_path):
    """A SQLite file, and the throwaway PostgreSQL database (see pg_url)."""
    return f"sqlite:///{tmp_path}/any.db" if request.param == "sqlite" else request.getfixturevalue("pg_url")


def test_pruning_queued_retries_leaves_one_claimed_meanwhile_to_its_worker(any_url, tmp_path, monkeypatch):
    """Once the budget is met the exploration prunes its retries still queued: one another worker claimed
    between the listing and the pruning stays RUNNING and is recorded by that worker; the other is pruned."""
    from optimisation_helpers import FakeEvaluator

    study = OptimisationStudy.launch(study_file(tmp_path, n_trials=8, batch_size=8, name="prune"), any_url)
    study.explore(FakeEvaluator())
    optuna_study = study.optuna_study
    batches = TrialBatches(optuna_study._storage, optuna_study._study_id)
    dist = {"kn1": FloatDistribution(1.0, 1e6, log=True)}
    queued = batches.enqueue([NewTrial({"kn1": 10.0 * (k + 1)}, dist, {"stage": "explore"}) for k in range(2)])
    listing, claimed = optuna_study.get_trials, []

    def listed_then_claimed(*args, **kwargs):
        trials = listing(*args, **kwargs)
        if kwargs.get("states") == (TrialState.WAITING,) and not claimed:
            claimed.extend(batches.claim(1, {"worker": "other:2"}, ("explore",)))
        return trials

    monkeypatch.setattr(optuna_study, "get_trials", listed_then_claimed)
    assert study.explore(FakeEvaluator()).evaluated_here == 0
    monkeypatch.undo()
    assert [t.number for t in claimed] == [queued[0].number]
    assert optuna_study.get_trials()[queued[0].number].state == TrialState.RUNNING  # left to its worker
    done = batches.finish([Outcome(claimed[0].trial_id, TrialState.COMPLETE, [1.5], {"aear": {"m": 1.5}})])
    assert done == [claimed[0].trial_id]
    trials = {t.number: t for t in optuna_study.get_trials()}
    ran, pruned = trials[queued[0].number], trials[queued[1].number]
    assert ran.state == TrialState.COMPLETE and ran.value == 1.5
    assert ran.user_attrs == {"stage": "explore", "worker": "other:2", "aear": {"m": 1.5}}  # no note
    assert pruned.state == TrialState.PRUNED and pruned.datetime_complete is not None
    assert pruned.user_attrs == {
        "stage": "explore",
        "note": "retry queued after the budget of 8 was met; not simulated",
    }
