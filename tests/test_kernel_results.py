"""The simulator's outputs are bitwise those of the kernel of commit e7bca75, whatever kernels compile them now.

tests/data/kernel_digests_e7bca75.json holds the SHA-256 of every output row of the runs below, made by that
commit's kernel (one compiled variant per group width and thread count).  A kernel restructured for compile time
or cache reuse must give the same IEEE results: the same operations in the same order.  Regenerate only with a
change of the numerics, by ``python tests/test_kernel_results.py`` (it writes the file and says so).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

from pipeline import benchmark
from pipeline.config import load_design, load_study
from pipeline.objectives.robust import RobustAEAR
from pipeline.solvers import Simulator

pytestmark = pytest.mark.slow  # 17-member ensembles and batches on two studies

STORED = Path(__file__).parent / "data" / "kernel_digests_e7bca75.json"


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def digests() -> dict[str, list[str]]:
    """Each run's output rows (gearbox acceleration per model and design; the states of one run), as digests.

    The shipped 1st- and 3rd-gear studies on 1-s run-ups: Table 2 alone (with its states), Table 2 and its 16
    robust members in one ensemble (on 1 and 2 threads), and 20 random designs in one batch."""
    out: dict[str, list[str]] = {}
    threads = numba.get_num_threads()
    for path in (benchmark.FIRST_GEAR, benchmark.THIRD_GEAR):
        study = load_study(path)
        spec = study.manoeuvre()
        manoeuvre = dataclasses.replace(spec.manoeuvre, duration_s=1.0)
        simulator = Simulator(spec.drivetrain, study.solver)
        design = load_design(benchmark.PAPER_DESIGN)
        tag = path.stem
        alone = simulator.run(design, manoeuvre, keep_states=True)
        for model in ("locked", "active"):
            out[f"{tag}/alone/{model}"] = [_digest(alone.accel(model)[0])]
            out[f"{tag}/alone/{model}/states"] = [_digest(alone.responses[model].states[0])]
        members = [(design, 1.0), *RobustAEAR(None, study.robustness).members(design)]
        for n_threads in (1, 2):
            numba.set_num_threads(min(n_threads, numba.config.NUMBA_NUM_THREADS))
            try:
                ens = simulator.run_ensemble([d for d, _ in members], manoeuvre, [f for _, f in members])
            finally:
                numba.set_num_threads(threads)
            for model in ("locked", "active"):
                out[f"{tag}/ensemble/{n_threads}/{model}"] = [_digest(r) for r in ens.accel(model)]
        batch = simulator.run(benchmark.random_designs(20), manoeuvre)
        for model in ("locked", "active"):
            out[f"{tag}/batch/{model}"] = [_digest(r) for r in batch.accel(model)]
    return out


def test_outputs_are_bitwise_those_of_e7bca75():
    stored = json.loads(STORED.read_text())["digests"]
    now = digests()
    assert set(now) == set(stored)
    differ = [f"{key}[{i}]" for key in stored for i, (a, b) in enumerate(zip(stored[key], now[key])) if a != b]
    assert not differ, f"{len(differ)} output rows differ from e7bca75's: {', '.join(differ[:10])}"


if __name__ == "__main__":
    text = json.dumps({"commit": "e7bca75", "digests": digests()}, indent=1)
    STORED.write_text(text + "\n")
    print(f"wrote {STORED}", file=sys.stderr)
