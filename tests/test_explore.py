"""The Explore stage: constraint, no duplicates, worker attribution, failures, kill-and-resume, two workers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import optuna
import pytest
from optimisation_helpers import (  # noqa: F401
    FakeEvaluator,
    check_explored,
    expected_aear,
    params_key,
    pg_url,
    start_held_workers,
    stored_trials,
    study_file,
    wait_for,
    worker_script,
)
from optuna.trial import TrialState

from pipeline.cli.main import main
from pipeline.config import ConfigError, load_study
from pipeline.optimisation import IndexedSampler, OptimisationStudy
from pipeline.optimisation.results.query import FilterError, TrialFilter, trials_frame
from storage import ConfigChangedError

pytestmark = pytest.mark.slow  # subprocesses, servers or whole studies: not in `pytest -m "not slow"`

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_search_and_budget_sections(tmp_path):
    study = load_study(study_file(tmp_path, n_trials=100, batch_size=10, sampler="random"))
    space = study.search
    assert space.names == ("kn1", "Jn1_percent", "cn1", "kn2", "Jn2_percent", "cn2")
    assert space.parameter("kn1").log and not space.parameter("Jn1_percent").log
    assert space.inertia_limit_percent == 15.0
    budget = study.budget.with_trials(7)
    assert (budget.n_trials, budget.batch_size, budget.sampler) == (7, 10, "random")
    shipped = load_study(f"{REPO}/study_configs/first_gear_25_throttle.toml")
    assert shipped.budget.n_trials >= 64 and shipped.search.n_nes == 2
    for bad, words in (("kn3 = [1.0, 2.0]\n", "missing key 'Jn3_percent'"), ("foo = 1\n", "unknown key 'foo'")):
        path = study_file(tmp_path, name="bad")
        path.write_text(path.read_text().replace("[budget]", bad + "[budget]", 1))
        with pytest.raises(ConfigError, match=words):
            load_study(path)
    path = study_file(tmp_path, name="bad", extra="")
    text = (
        path.read_text()
        .replace("Jn1_percent = [0.5, 14.5]", "Jn1_percent = [9.0, 14.5]")
        .replace("Jn2_percent = [0.5, 14.5]", "Jn2_percent = [7.0, 14.5]")
    )
    path.write_text(text)
    with pytest.raises(ConfigError, match="sum to 16 %.*inertia limit"):
        load_study(path)
    path.write_text(text.replace("[9.0, 14.5]", "[1.0e3]"))
    with pytest.raises(ConfigError, match=r"\[search\]: key 'Jn1_percent' must be \[lo, hi\]"):
        load_study(path)
    path.write_text(study_file(tmp_path, name="bad", sampler="grid").read_text())
    with pytest.raises(ConfigError, match="key 'sampler' must be one of"):
        load_study(path)


def test_indexed_sampler_points_are_shared_and_distinct():
    names = ("a", "b", "c")
    s1, s2 = IndexedSampler(names, "qmc", 3), IndexedSampler(names, "qmc", 3)
    points = [tuple(s1.point(n)) for n in range(600)]  # across Sobol blocks
    assert len(set(points)) == 600
    assert all(tuple(s2.point(n)) == points[n] for n in (0, 255, 256, 599))  # every worker: same point n
    r = IndexedSampler(names, "random", 3)
    assert tuple(r.point(5)) == tuple(IndexedSampler(names, "random", 3).point(5)) != tuple(r.point(6))


def test_explore_records_everything(tmp_path):
    url = f"sqlite:///{tmp_path}/e.db"
    config = study_file(tmp_path, n_trials=40, batch_size=8)
    study = OptimisationStudy.launch(config, url, heartbeat_interval_s=1, grace_period_s=2)
    fake = FakeEvaluator()
    result = study.explore(fake)
    assert fake.batches == 5 and result.counts.done == 40 and result.evaluated_here == 40
    trials = check_explored(stored_trials(url, "fake_study"), 40)
    failed = [t for t in trials if t.state == TrialState.FAIL]
    assert failed and all(t.params["cn1"] < 3e-4 for t in failed)
    assert all("NES travel limit" in t.user_attrs["failure"] for t in failed)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert all(t.value == pytest.approx(expected_aear(t.params), rel=1e-12) for t in complete)
    assert result.best[0].value == max(t.value for t in complete)
    assert study.repository.stage("fake_study", "explore").state == "done"
    # launched again: the budget is met, nothing is evaluated
    again = OptimisationStudy.launch(config, url).explore(FakeEvaluator())
    assert again.evaluated_here == 0
    # a larger --n-trials extends the same study
    more = OptimisationStudy.launch(config, url, n_trials=48).explore(FakeEvaluator())
    assert more.evaluated_here == 8
    check_explored(stored_trials(url, "fake_study"), 48)
    # the trials as a table, filtered safely
    frame = trials_frame(study.optuna_study, ["first_gear_25_throttle"])
    assert len(frame) == 48 and {"kn1", "aear", "constraint", "stage", "worker"} <= set(frame.columns)
    kept = frame[TrialFilter("state == 'COMPLETE' and (Jn1_percent < 5 or aear > 900)").mask(frame)]
    assert len(kept) and all((kept.Jn1_percent < 5) | (kept.aear > 900)) and set(kept.state) == {"COMPLETE"}
    for evil in (
        "__import__('os').system('true')",
        "aear.__class__",
        "[x for x in aear]",
        "aear in aear",
        "nosuch > 1",
        "aear >",
    ):
        with pytest.raises(FilterError):
            TrialFilter(evil).mask(frame)


def test_a_first_batch_smaller_then_full_batches(tmp_path):
    """A worker's first batch (first_batch: its first trials recorded sooner), then the budget's batch size;
    every trial explored once."""
    url = f"sqlite:///{tmp_path}/f.db"
    study = OptimisationStudy.launch(study_file(tmp_path, n_trials=27, batch_size=8), url)
    sizes = []

    class Counting(FakeEvaluator):
        def evaluate(self, designs, excitation=1.0):
            sizes.append(len(designs))
            return super().evaluate(designs, excitation)

    result = study.explore(Counting(), first_batch=3)
    assert sizes == [3, 8, 8, 8] and result.evaluated_here == 27
    check_explored(stored_trials(url, "fake_study"), 27)


def test_evaluator_crash_fails_the_batch_with_reason(tmp_path):
    url = f"sqlite:///{tmp_path}/c.db"
    study = OptimisationStudy.launch(study_file(tmp_path, n_trials=16, batch_size=8), url)
    study.explore(FakeEvaluator(raise_on_batch=1))
    trials = stored_trials(url, "fake_study")
    crashed = [t for t in trials if "synthetic evaluator crash" in t.user_attrs.get("failure", "")]
    assert len(crashed) == 8 and all(t.state == TrialState.FAIL for t in crashed)
    check_explored(trials, 16)


def test_changed_config_is_refused(tmp_path, capsys):
    url = f"sqlite:///{tmp_path}/x.db"
    config = study_file(tmp_path)
    OptimisationStudy.launch(config, url)
    config.write_text(config.read_text().replace("kn1 = [1.0e3, 1.0e7]", "kn1 = [1.0e3, 1.0e6]"))
    with pytest.raises(ConfigChangedError):
        OptimisationStudy.launch(config, url)
    assert main(["study", "launch", str(config), "--storage", url]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "different configuration" in err[0] and "--name" in err[0]
    # a changed [budget] is not a changed configuration
    config.write_text(
        config.read_text()
        .replace("kn1 = [1.0e3, 1.0e6]", "kn1 = [1.0e3, 1.0e7]")
        .replace("batch_size = 8", "batch_size = 4")
    )
    OptimisationStudy.launch(config, url)


def test_kill_and_resume(tmp_path):
    url = f"sqlite:///{tmp_path}/k.db"
    config = study_file(tmp_path, n_trials=64, batch_size=8)
    log, marker = tmp_path / "evaluated.jsonl", tmp_path / "in_batch_3"
    held, script = tmp_path / "held.py", tmp_path / "worker.py"
    held.write_text(worker_script(config, url, "fake_study", 0.0, log, hold_at=3, marker=marker))
    script.write_text(worker_script(config, url, "fake_study", 0.0, log))
    proc = subprocess.Popen([sys.executable, str(held)], cwd=REPO)
    try:
        assert wait_for(marker.exists, 120), "the worker never reached its third batch"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = stored_trials(url, "fake_study")
    assert any(t.state == TrialState.RUNNING for t in before), "kill did not land mid-batch"
    done_before = {tuple(params_key(t.params)) for t in before if t.state == TrialState.COMPLETE}
    first_pid = {json.loads(line)["pid"] for line in log.read_text().splitlines()}
    subprocess.run([sys.executable, str(script)], cwd=REPO, check=True, timeout=60)
    trials = stored_trials(url, "fake_study")
    check_explored(trials, 64)
    evaluated_again = [
        tuple(e["design"]) for e in map(json.loads, log.read_text().splitlines()) if e["pid"] not in first_pid
    ]
    assert not done_before & set(evaluated_again), "a completed design was simulated again"
    retried = [t for t in trials if "failed_trial" in t.system_attrs]
    assert retried and all(t.state != TrialState.RUNNING for t in trials)
    lost = [t for t in trials if t.state == TrialState.FAIL and "failure" not in t.user_attrs]
    assert len(lost) == len(retried)  # every trial of the killed batch came back with its parameters
    by_number = {t.number: t for t in trials}
    assert all(
        params_key(by_number[t.system_attrs["failed_trial"]].params) == params_key(t.params)
        for t in retried
        if by_number[t.system_attrs["failed_trial"]].params
    )


def test_same_batch_killed_again_and_again(tmp_path):
    """SIGKILLed three times while evaluating the same (retried) batch: its designs are retried every time, never
    given up and replaced by others, so the explored designs are those of an uninterrupted run."""
    url = f"sqlite:///{tmp_path}/again.db"
    config = study_file(tmp_path, n_trials=16, batch_size=8)  # batch 2 held: no free slot but its retries
    log = tmp_path / "evaluated.jsonl"
    for kill in range(3):
        marker = tmp_path / f"held_{kill}"
        script = tmp_path / f"held_{kill}.py"
        script.write_text(
            worker_script(config, url, "fake_study", 0.0, log, hold_at=2 if kill == 0 else 1, marker=marker)
        )
        proc = subprocess.Popen([sys.executable, str(script)], cwd=REPO)
        try:
            assert wait_for(marker.exists, 120), f"launch {kill} never reached the batch"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
    script = tmp_path / "worker.py"
    script.write_text(worker_script(config, url, "fake_study", 0.0, log))
    subprocess.run([sys.executable, str(script)], cwd=REPO, check=True, timeout=120)
    trials = stored_trials(url, "fake_study")
    explored = sorted(tuple(params_key(t.params)) for t in check_explored(trials, 16))
    assert max(sum(1 for u in trials if params_key(u.params) == params_key(t.params)) for t in trials) == 4  # 3 copies
    reference = OptimisationStudy.launch(
        study_file(tmp_path, n_trials=16, batch_size=8, name="reference"), f"sqlite:///{tmp_path}/reference.db"
    )
    reference.explore(FakeEvaluator())
    assert explored == sorted(
        tuple(params_key(t.params)) for t in stored_trials(f"sqlite:///{tmp_path}/reference.db", "reference")
    )


def test_two_workers_on_postgresql(tmp_path, pg_url):  # noqa: F811
    config = study_file(tmp_path, n_trials=96, batch_size=8)
    log = tmp_path / "evaluated.jsonl"
    procs = start_held_workers(tmp_path, config, pg_url, "shared", log)
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    trials = stored_trials(pg_url, "shared")
    counted = check_explored(trials, 96)
    assert len({t.user_attrs["worker"] for t in counted}) == 2  # both workers took part
    evaluated = [tuple(e["design"]) for e in map(json.loads, log.read_text().splitlines())]
    assert len(evaluated) == len(set(evaluated)) == 96  # none simulated twice, none lost


def test_design_space_never_breaks_the_limit():
    study = load_study(f"{REPO}/study_configs/first_gear_25_throttle.toml")
    space = study.search
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    s = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1), directions=["maximize"])
    for _ in range(300):
        trial = s.ask()
        params = space.suggest(trial)
        assert space.constraint(params) <= 1e-12
        design = space.design(params)
        assert design.inertia_percent == pytest.approx(params["Jn1_percent"] + params["Jn2_percent"])
        s.tell(trial, 0.0)


def test_launch_real_study_end_to_end(tmp_path):
    """`nes study launch` on the shipped (robust) 1st-gear study, real simulator, 32 trials of 17 runs each;
    Optuna's CLI sees it."""
    url = f"sqlite:///{tmp_path}/real.db"
    nes = os.path.join(os.path.dirname(sys.executable), "nes")
    proc = subprocess.run(
        [
            nes,
            "study",
            "launch",
            f"{REPO}/study_configs/first_gear_25_throttle.toml",
            "--storage",
            url,
            "--n-trials",
            "32",
            "--explore-only",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )  # a hang guard, not a speed check
    assert proc.returncode == 0, proc.stderr
    assert "explore done: 32/32 trials" in proc.stdout
    trials = stored_trials(url, "first_gear_25_throttle")
    complete = check_explored(trials, 32)
    assert sum(t.state == TrialState.COMPLETE for t in complete) > 16
    assert all("robust" in t.user_attrs and t.user_attrs["aear"] for t in complete if t.state == TrialState.COMPLETE)
    optuna_cli = os.path.join(os.path.dirname(sys.executable), "optuna")
    listed = subprocess.run(
        [optuna_cli, "studies", "--storage", url, "-f", "json"], capture_output=True, text=True, timeout=60
    )
    assert listed.returncode == 0, listed.stderr
    assert [s["name"] for s in json.loads(listed.stdout)] == ["first_gear_25_throttle"]
    status = subprocess.run(
        [nes, "study", "status", "first_gear_25_throttle", "--storage", url], capture_output=True, text=True, timeout=60
    )
    assert (
        status.returncode == 0 and "32/32 done" in status.stdout and "best verified design: none yet" in status.stdout
    )
    query = subprocess.run(
        [
            nes,
            "query",
            "first_gear_25_throttle",
            "--storage",
            url,
            "--top",
            "3",
            "--format",
            "csv",
            "--where",
            "state == 'COMPLETE'",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert query.returncode == 0, query.stderr
    lines = query.stdout.strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("number,state,kn1,Jn1_percent,cn1,kn2")


def test_tpe_study_is_reproducible_in_one_process(tmp_path):
    """TPE's proposal for trial n is a function of the seed, n and the stored trials: two uninterrupted runs of a
    seeded TPE study, in two processes, propose the same designs, bitwise; another seed proposes others."""

    def proposals(name, seed, in_process=True):
        config = study_file(tmp_path, n_trials=40, batch_size=8, sampler="tpe", name=name)
        config.write_text(config.read_text().replace("seed = 0", f"seed = {seed}"))
        url = f"sqlite:///{tmp_path}/{name}.db"
        if in_process:
            OptimisationStudy.launch(config, url).explore(FakeEvaluator())
        else:
            script = tmp_path / f"{name}.py"
            script.write_text(worker_script(config, url, name, 0.0, tmp_path / f"{name}.jsonl"))
            subprocess.run([sys.executable, str(script)], cwd=REPO, check=True, timeout=120)
        return [tuple(sorted(t.params.items())) for t in sorted(stored_trials(url, name), key=lambda t: t.number)]

    first, again, other = proposals("a", 0), proposals("b", 0, in_process=False), proposals("c", 1)
    assert len(first) == 40 and len(set(first)) == 40
    assert first == again
    assert not set(first) & set(other)
