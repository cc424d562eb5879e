"""Compile once, reuse everywhere: once any process has compiled a study's kernel variants into numba's cache,
another process finds every variant it needs there and compiles nothing (counted by numba's dispatcher, not
timed)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import STUDY_TOML
from optimisation_helpers import FakeEvaluator, study_file, wait_for

from pipeline.optimisation import OptimisationStudy
from pipeline.solvers import kernels

pytestmark = pytest.mark.slow  # subprocesses of `nes`

NES = os.path.join(os.path.dirname(sys.executable), "nes")

# A robust evaluation (the design and its 16 members: groups of 16 and a lone system) and a lone simulation of
# the study's design, both models; prints numba's cache hits and misses of the kernel.
SECOND_PROCESS = """
import json, sys
from pipeline.config import load_study
from pipeline.objectives import make_objective
from pipeline.solvers import kernels
study = load_study(sys.argv[1])
make_objective(study).evaluate([study.design])
stats = kernels._integrate_group.stats
print(json.dumps({"hits": sum(stats.cache_hits.values()), "misses": sum(stats.cache_misses.values()),
                  "variants": len(kernels._integrate_group.overloads)}))
"""


def test_a_second_process_compiles_nothing():
    first = subprocess.run([NES, "compile", str(STUDY_TOML)], capture_output=True, text=True, check=True)
    assert "kernel variants ready" in first.stdout
    second = subprocess.run(
        [sys.executable, "-c", SECOND_PROCESS, str(STUDY_TOML)], capture_output=True, text=True, check=True
    )
    counts = json.loads(second.stdout.splitlines()[-1])
    assert counts["misses"] == 0, second.stderr
    assert counts["hits"] == counts["variants"] == 2  # lanes 1 and 16, each serving the locked and active models
    assert "compiling" not in second.stderr


# The same robust evaluation from an empty cache with quick_start (as `nes worker` does): the lone-system
# variants compile first, the groups of 16 in background processes while the evaluation simulates in lone
# groups; it waits for them, then evaluates again (now in groups of 16 and one).  Prints what was pending, the member
# AEARs of both, and numba's counts.
COLD_PROCESS = """
import json, logging, multiprocessing, sys
logging.basicConfig(level=logging.INFO)
from pipeline.config import load_study
from pipeline.objectives import make_objective
from pipeline.scoring import Evaluator
from pipeline.solvers import kernels
study = load_study(sys.argv[1])
objective = make_objective(study, Evaluator(study, quick_start=True))
first = objective.evaluate([study.design])[0]
waiting = sorted(kernels.pending())
for child in multiprocessing.active_children():
    child.join()
cached = all(kernels.is_cached(*w) for w in waiting)
second = objective.evaluate([study.design])[0]
stats = kernels._integrate_group.stats
print(json.dumps({"waiting": waiting, "cached": cached, "pending": sorted(kernels.pending()),
                  "first": {k: v.tolist() for k, v in first.members.items()},
                  "second": {k: v.tolist() for k, v in second.members.items()},
                  "misses": sum(stats.cache_misses.values()), "hits": sum(stats.cache_hits.values())}))
"""


def test_a_quick_start_scores_in_lone_groups_while_the_wide_kernels_compile(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    run = subprocess.run(
        [sys.executable, "-c", COLD_PROCESS, str(STUDY_TOML)], capture_output=True, text=True, check=True, env=env
    )
    got = json.loads(run.stdout.splitlines()[-1])
    assert [w[0] for w in got["waiting"]] == [16], run.stderr  # in the background
    assert got["cached"] and got["pending"] == []
    # it compiled the lone variant itself (one variant: no pool) and loaded the background's groups of 16
    assert got["misses"] == 1 and got["hits"] == 1
    assert got["first"] == got["second"]  # bitwise, in lone groups and in groups of 16
    assert "in the background" in run.stderr


# Starts the background compile of a variant from an empty cache, prints its processes' pids, then idles until
# it is killed.
BACKGROUND = """
import json, multiprocessing, threading
from pipeline.solvers import kernels
kernels.compile_variants([(16, 7, 11)], defer=[(16, 7, 11)])
print(json.dumps([p.pid for p in multiprocessing.active_children() if p.name == "nes-compile"]), flush=True)
threading.Event().wait()
"""


def _cached(env: dict, *widths: tuple[int, int, int]) -> list[bool]:
    """Whether the cache of ``env`` holds each variant, asked in a fresh process."""
    code = "import json; from pipeline.solvers import kernels; "
    code += f"print(json.dumps([kernels.is_cached(*w) for w in {widths!r}]))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(run.stdout)


def _nice(pid: int) -> int | None:
    try:
        return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[16])  # field 19: nice
    except FileNotFoundError:
        return None


def _gone(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie has ended
    except FileNotFoundError:
        return True


def test_background_compiles_yield_the_cores_and_end_with_their_process_even_killed(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    proc = subprocess.Popen([sys.executable, "-c", BACKGROUND], stdout=subprocess.PIPE, text=True, env=env)
    try:
        children = json.loads(proc.stdout.readline())
        assert len(children) == 1
        assert wait_for(lambda: _nice(children[0]) == kernels.BACKGROUND_NICE, 60), _nice(children[0])
        assert not _gone(children[0])  # still compiling: a compile takes seconds
    finally:
        proc.kill()
        proc.wait()
    assert wait_for(lambda: all(map(_gone, children)), 60)  # a hang guard: SIGKILL reaches them at once
    assert _cached(env, (16, 7, 11)) == [False]  # ended mid-compile (left alone, it would have finished it)


def test_a_worker_compiles_while_nothing_waits(tmp_path):
    """A fresh `nes worker` on a study with nothing to run (exploration done, surrogate not fitted) compiles its
    lone-system kernels before its first look, so that its first trials find them loaded."""
    url = f"sqlite:///{tmp_path}/idle.db"
    study = OptimisationStudy.launch(study_file(tmp_path, n_trials=8, batch_size=8), url)
    study.explore(FakeEvaluator())
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    run = subprocess.run(
        [NES, "worker", "fake_study", "--storage", url, "--max-idle-s", "0"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    assert run.stderr.index("compiling 1 simulation kernel ") < run.stderr.index("nothing waiting"), run.stderr
    assert _cached(env, (1, 7, 11)) == [True]  # the lone variant, serving the locked and active models
    assert "trials run here: none" in run.stdout
