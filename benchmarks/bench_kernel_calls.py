"""This checkout's kernel against e7bca75's, per call, on the stored e7bca75 kernel inputs, in one process.

    .venv/bin/python benchmarks/bench_kernel_calls.py [--pairs 15] [--json]

The 20 calls of tests/data/kernel_e7bca75.npz (the 1st- and 3rd-gear studies on 1-s run-ups: a lone design,
a 17-member ensemble, a 20-design batch; lone and 16-lane groups), each made as the Simulator makes it now
(the locked model padded into the active model's variant, its padded real modes skipped) and as e7bca75's
kernel made it, alternated ``--pairs`` times on one thread (NUMBA_NUM_THREADS=1).  Prints, per model and
group width, the median of the ratios this / e7bca75 with their 10th and 90th percentiles; the outputs of
both are compared bitwise too (tests/test_kernel_results.py asserts it).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import test_kernel_results as stored  # noqa: E402  (the stored calls and e7bca75's kernel from git)

from pipeline.solvers import kernels  # noqa: E402


def calls() -> list[tuple[str, tuple[int, int, int], tuple, tuple[int, int, int], tuple]]:
    """(label, widths now, arguments now, e7bca75's widths, e7bca75's arguments) of each stored call."""
    out = []
    for _name, (lanes, qc, q), arguments, _ in stored.load():
        old = tuple(a for j, a in enumerate(arguments) if j != stored.REAL)
        model = "active" if q > qc else "locked"
        now, widths = arguments, (lanes, qc, q)
        if model == "locked":  # as simulator.pad_modes: the active model's 4 real modes, skipped
            now = stored._padded(arguments, lanes, q, 4)
            now = (*now[: stored.REAL], False, *now[stored.REAL + 1 :])
            widths = (lanes, qc, q + 4)
        out.append((f"{model} {lanes:>2} lane{'s' * (lanes > 1)}", widths, now, (lanes, qc, q), old))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=15)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    numba.set_num_threads(1)
    with tempfile.TemporaryDirectory() as folder:
        old = stored._old_kernels(folder)
        ratios: dict[str, list[float]] = {}
        differ = []
        for label, widths, now, old_widths, before in calls():
            now, before = copy.deepcopy(now), copy.deepcopy(before)
            e7 = old.batch_kernel(*old_widths)
            kernels.integrate_batch([(widths, now)], 1)
            e7(*before)
            if not np.array_equal(now[24], before[24], equal_nan=True):
                differ.append(label)
            for _ in range(args.pairs):
                t0 = time.perf_counter()
                kernels.integrate_batch([(widths, now)], 1)
                t1 = time.perf_counter()
                e7(*before)
                t2 = time.perf_counter()
                ratios.setdefault(label, []).append((t1 - t0) / (t2 - t1))
    figures = {
        label: dict(zip(("p10", "median", "p90"), np.round(np.percentile(r, [10, 50, 90]), 3).tolist()))
        for label, r in sorted(ratios.items())
    }
    if args.json:
        print(json.dumps({"pairs": args.pairs, "this_over_e7bca75": figures, "outputs_differ": differ}))
        return 0
    print(f"per call, this kernel / e7bca75's ({args.pairs} alternations per call, one thread)")
    for label, f in figures.items():
        print(f"  {label}: median {f['median']:.3f} (p10 {f['p10']:.3f}, p90 {f['p90']:.3f})")
    print("accelerations bitwise e7bca75's" if not differ else f"accelerations differ: {', '.join(differ)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
