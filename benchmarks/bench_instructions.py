"""Instructions per step of the lockstep kernel (callgrind), alone and per member of the 16 robust members.

    python benchmarks/bench_instructions.py [--short 3000] [--long 48000]

Captures the kernel's arguments for the 1st-gear active model (8-s manoeuvre): paper_table2 alone, and the
shipped study's 16 robust members (in the groups Simulator.run_ensemble forms on one thread: one of 16).
Each is run in a fresh process under ``valgrind --tool=callgrind`` for ``--short`` and for ``--long``
steps; the difference of the two totals over the difference of the steps removes the start-up.  numba
compiles for NUMBA_CPU_NAME=haswell (AVX2, the CPU valgrind presents) into a cache that is filled outside
valgrind first, so nothing compiles under it.
Results in docs/benchmarks.md (lockstep kernel).
"""

from __future__ import annotations

import argparse
import inspect
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile

ENV = {"NUMBA_CPU_NAME": "haswell", "NUMBA_CPU_FEATURES": "", "NUMBA_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}


def capture(path: str) -> None:
    """Pickle {lanes: kernel arguments} of the lone design (1 lane) and the 16 members (their group width)."""
    import numba

    from pipeline import benchmark
    from pipeline.config import load_design, load_study
    from pipeline.objectives.robust import RobustAEAR
    from pipeline.solvers import kernels

    numba.set_num_threads(1)
    study = load_study(benchmark.FIRST_GEAR)
    design = load_design(benchmark.PAPER_DESIGN)
    simulator, spec = benchmark._simulator(study)
    members = RobustAEAR(None, study.robustness).members(design)[:16]
    got = {}
    integrate = kernels.integrate_batch
    names = list(inspect.signature(kernels._integrate_group.py_func).parameters)[3:]  # after the widths

    def recording(calls, threads):
        for widths, args in calls:
            got.setdefault(widths[0], (widths, names, args))

    kernels.integrate_batch = recording
    try:
        simulator.run(design, spec.manoeuvre, models=("active",))
        simulator.run_ensemble([d for d, _ in members], spec.manoeuvre, [f for _, f in members], models=("active",))
    finally:
        kernels.integrate_batch = integrate
    with open(path, "wb") as fh:
        pickle.dump(got, fh)


def child(path: str, lanes: int, steps: int) -> None:
    """Run the captured kernel of ``lanes`` for ``steps`` steps."""
    import numpy as np

    from pipeline.solvers import kernels

    with open(path, "rb") as fh:
        key, names, args = pickle.load(fh)[lanes]
    a = dict(zip(names, args))
    a["u"] = np.ascontiguousarray(a["u"][: steps + 1])
    a["du"] = np.ascontiguousarray(a["du"][:steps])
    a["acc_out"] = np.empty(a["acc_out"].shape[:2] + (steps // a["decimation"] + 1,))
    kernels.integrate_batch([(key, tuple(a.values()))], 1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", type=int, default=3000, help="steps of the short run (a multiple of 3)")
    parser.add_argument("--long", type=int, default=48000, help="steps of the long run (≤ 48000)")
    parser.add_argument("--child", nargs=3, metavar=("PICKLE", "LANES", "STEPS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child[0], int(args.child[1]), int(args.child[2]))
        return 0
    if not shutil.which("valgrind"):
        print("bench_instructions: valgrind not found (apt-get install valgrind)", file=sys.stderr)
        return 2
    if not 0 < args.short < args.long <= 48000:
        print("bench_instructions: need 0 < --short < --long ≤ 48000", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="nes-bench-instr-") as tmp:
        path = os.path.join(tmp, "kernel_args.pkl")
        capture(path)
        env = {**os.environ, **ENV, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba")}

        def run(lanes, steps, valgrind):
            cmd = [sys.executable, __file__, "--child", path, str(lanes), str(steps)]
            if valgrind:
                cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/callgrind.out"] + cmd
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            return int(re.search(r"Collected : (\d+)", proc.stderr)[1]) if valgrind else None

        with open(path, "rb") as fh:
            widths = sorted(pickle.load(fh))
        for lanes, members in ((1, 1), (widths[-1], 16)):
            run(lanes, 30, False)  # compile into the cache outside valgrind
            per_step = (run(lanes, args.long, True) - run(lanes, args.short, True)) / (args.long - args.short)
            print(
                f"{members} member{'s' * (members > 1)} ({lanes} lane{'s' * (lanes > 1)}): "
                f"{per_step:.0f} instructions per step, {per_step / members:.0f} per step and member",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
