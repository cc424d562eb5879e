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
    second = subprocess.run([sys.executable, "-c", SECOND_PROCESS, str(STUDY_TOML)], capture_output=True,
                            text=True, check=True)
    counts = json.loads(second.stdout.splitlines()[-1])
    assert counts["misses"] == 0, second.stderr
    assert counts["hits"] == counts["variants"] == 4  # lanes 1 and 16, locked and active
    assert "compiling" not in second.stderr
