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
    assert counts["hits"] == counts["variants"] == 4  # lanes 1 and 16, locked and active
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
    assert [w[0] for w in got["waiting"]] == [16, 16], run.stderr  # locked and active, in the background
    assert got["cached"] and got["pending"] == []
    assert got["misses"] == 0 and got["hits"] == 4  # this process compiled nothing itself: it loaded all four
    assert got["first"] == got["second"]  # bitwise, in lone groups and in groups of 16
    assert "in the background" in run.stderr
