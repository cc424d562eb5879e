"""A real study (the simulator, every stage, the robust objective) exports bitwise the same table whatever the
numba cache, the threads, the batch size, SIGKILLs of `nes study launch`, a `nes worker` beside it and the
storage: each variation runs in processes of its own and is compared number by number with one uninterrupted
single-process run (the comparison is printed)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import optuna
import pytest
from optimisation_helpers import CONFIGS, pg_url, wait_for  # noqa: F401  (fixture)
from optuna.trial import TrialState

from pipeline.optimisation.runtime.counts import simulated
from storage import StudyRepository, parse_url

pytestmark = pytest.mark.slow  # subprocesses, servers or whole studies: not in `pytest -m "not slow"`

NES = os.path.join(os.path.dirname(sys.executable), "nes")
NAME = "tiny"

TINY = """[budget]
n_trials = {n_trials}
batch_size = {batch_size}
seed = 0

[stages]
hidden_layers = [16, 16]
cv_folds = 3
surrogate_min_r2 = -10.0
population_size = 12
generations = 5
n_candidates = 3
refine_steps = 2
refine_candidates = 3
trust_neighbours = 16
max_iterations = {max_iterations}

[robustness]
draws = 6
racing_warmup = 8
confirm_candidates = 2
confirm_draws = 8
check_draws = 4
"""


def tiny_study(folder: Path, batch_size: int = 8, n_trials: int = 24, max_iterations: int = 1) -> Path:
    """The shipped 1st-gear study on a 1-s run-up with a small budget, small stages and 6 robust members, raced
    after the first 8 designs (benchmarks/bench_kills.py uses it too)."""
    text = (CONFIGS / "first_gear_25_throttle.toml").read_text().split("[budget]")[0]
    text = (
        text.replace('file = "drivetrains/', f'file = "{CONFIGS}/drivetrains/')
        .replace('design = "designs/', f'design = "{CONFIGS}/designs/')
        .replace("duration_s = 8.0", "duration_s = 1.0")
        .replace("end_rpm = 6000.0", "end_rpm = 1800.0")
        .replace('name = "first_gear_25_throttle"\ndescription', f'name = "{NAME}"\ndescription', 1)
    )
    path = folder / f"tiny_{batch_size}.toml"
    path.write_text(text + TINY.format(batch_size=batch_size, n_trials=n_trials, max_iterations=max_iterations))
    return path


def nes(*args, env=None, **kwargs):
    return subprocess.Popen(
        [NES, *map(str, args)],
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def finish(proc) -> str:
    out, err = proc.communicate(timeout=900)  # a hang guard, not a speed check
    assert proc.returncode == 0, err
    return out


def exported(url: str) -> dict:
    """The stored JSON export without what depends on how the study ran: the source trial's number (a resume
    renumbers retried trials) and the processes that wrote trials."""
    table = json.loads(StudyRepository(url).export(NAME, "json").content)
    table["source"].pop("trial")
    table["environment"].pop("processes")
    return table


def trial_values(url: str) -> dict:
    """Every simulated design that completed or was raced out (its parameters, exact) -> (stage, state, its
    values, its members, its nominal AEAR)."""
    url = parse_url(url).render_as_string(hide_password=False)
    trials = optuna.load_study(study_name=NAME, storage=url).get_trials(deepcopy=False)
    return {
        tuple(sorted(t.params.items())): (
            t.user_attrs["stage"],
            t.state.name,
            tuple(t.values),
            tuple(sorted(t.intermediate_values.items())),
            json.dumps(t.user_attrs["aear"]),
        )
        for t in trials
        if t.state in (TrialState.COMPLETE, TrialState.PRUNED) and t.values is not None
    }


def differences(a, b, path="") -> list[str]:
    """Every number (or other leaf) of two nested tables that differs, bitwise, with its path."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in differences(a.get(k), b.get(k), f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    same = a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
    return [] if same else [f"{path}: {a!r} != {b!r}"]


def leaves(a) -> int:
    if isinstance(a, dict):
        return sum(map(leaves, a.values()))
    if isinstance(a, list):
        return sum(map(leaves, a))
    return 1


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted single-process run: the launcher alone, warm cache, default threads, batch size 8."""
    folder = tmp_path_factory.mktemp("reference")
    url = f"sqlite:///{folder}/reference.db"
    finish(nes("study", "launch", tiny_study(folder), "--storage", url))
    values = trial_values(url)
    assert any(state == "PRUNED" for _stage, state, *_ in values.values()), "no design was raced out"
    return exported(url), values


def check(reference, url: str, variation: str) -> None:
    table, values = reference
    other = exported(url)
    diff = differences(table, other)
    print(
        f"\n{variation}: {len(diff)} of {leaves(table)} exported numbers differ; "
        f"{len(values)} simulated designs, {sum(values.get(k) != v for k, v in trial_values(url).items())} "
        f"with other values"
    )
    assert not diff, "\n".join(diff[:20])
    assert trial_values(url) == values


def test_fresh_cache_one_thread_other_batch_size(reference, tmp_path):
    url = f"sqlite:///{tmp_path}/fresh.db"
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "numba_cache"), "NUMBA_NUM_THREADS": "1"}
    finish(nes("study", "launch", tiny_study(tmp_path, batch_size=5), "--storage", url, env=env))
    assert any((tmp_path / "numba_cache").rglob("*.nbi")), "numba did not compile into the fresh cache"
    check(reference, url, "fresh numba cache, 1 thread, batch size 5")


def test_two_threads_other_batch_size(reference, tmp_path):
    url = f"sqlite:///{tmp_path}/threads.db"
    finish(nes("study", "launch", tiny_study(tmp_path, batch_size=3), "--storage", url, env={"NUMBA_NUM_THREADS": "2"}))
    check(reference, url, "2 threads, batch size 3")


def _counted(url: str) -> int:
    """Trials that count (complete, or failed by their simulation), over every stage."""
    try:
        trials = optuna.load_study(study_name=NAME, storage=url).get_trials(deepcopy=False)
    except KeyError:
        return 0
    return sum(map(simulated, trials))


def test_sigkill_three_times_then_resume(reference, tmp_path):
    """Killed when the first exploration batch, the first verified candidate and the first refined design are
    stored (whichever stage is running then), relaunched after each kill, then run to the end."""
    url = f"sqlite:///{tmp_path}/killed.db"
    config = tiny_study(tmp_path)
    landed = []
    for threshold in (8, 24 + 1, 24 + 3 + 1):
        proc = nes("study", "launch", config, "--storage", url)
        try:
            wait_for(lambda: _counted(url) >= threshold or proc.poll() is not None, 900)
            landed.append(proc.poll() is None)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.communicate()
    print(f"\nkills that landed mid-run: {sum(landed)} of {len(landed)}")
    assert landed[0], "the first kill came after the study had ended"
    finish(nes("study", "launch", config, "--storage", url))
    check(reference, url, f"killed {sum(landed)} times, resumed")


# `nes worker ARGS` whose second exploration batch writes the marker (argv[1]) and holds until the process is killed
HELD_WORKER = """
import sys
import threading
from pathlib import Path
import pipeline.optimisation.runtime.explorer as explorer
from pipeline.cli.main import main
simulate, calls = explorer.simulate, []
def held(*args, **kwargs):
    calls.append(1)
    if len(calls) == 2:
        Path(sys.argv[1]).write_text("held")
        threading.Event().wait()
    return simulate(*args, **kwargs)
explorer.simulate = held
sys.exit(main(sys.argv[2:]))
"""


def test_workers_and_launcher_on_postgresql(reference, tmp_path, pg_url):  # noqa: F811
    """A `nes worker` explores from the start and is killed (SIGKILL) inside its second batch, the first one
    stored; a second
    worker and the launcher then share what is left (the dead worker's trials are retried after the heartbeat
    grace), and the launcher runs the later stages."""
    from pipeline.optimisation import OptimisationStudy

    config = tiny_study(tmp_path)
    OptimisationStudy.launch(config, pg_url)  # the study exists; nothing is explored yet
    url = parse_url(pg_url).render_as_string(hide_password=False)
    script, marker = tmp_path / "held_worker.py", tmp_path / "held"
    script.write_text(HELD_WORKER)
    first = subprocess.Popen(
        [sys.executable, str(script), str(marker), "worker", NAME, "--storage", pg_url],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for(lambda: marker.exists() or first.poll() is not None, 900)
        killed = first.poll() is None
    finally:
        first.send_signal(signal.SIGKILL)
        first.communicate()
    second, launcher = nes("worker", NAME, "--storage", pg_url), nes("study", "launch", config, "--storage", pg_url)
    finish(second), finish(launcher)
    trials = optuna.load_study(study_name=NAME, storage=url).get_trials()
    explored = Counter(
        t.user_attrs["worker"] for t in trials if t.user_attrs.get("stage") == "explore" and simulated(t)
    )
    print(
        f"\nfirst worker killed mid-exploration: {killed}; explore trials by process: {dict(explored)}; "
        f"{sum('failed_trial' in t.system_attrs for t in trials)} trials retried"
    )
    assert killed and len(explored) >= 2  # the first worker alone until it had 8, the others the rest
    check(reference, pg_url, "nes worker killed, a second worker + the launcher, PostgreSQL")
