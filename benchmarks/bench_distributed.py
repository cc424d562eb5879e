"""Distribution overhead of a whole study, and the storage throughput of enqueued trials.

    .venv/bin/python benchmarks/bench_distributed.py [--n-trials 256] [--batch-size 8] [--candidates 8]
        [--duration-s 4] [--trials 2000] [--skip-real]

1. The tiny real study of tests/test_reproducible.py (6 robust members raced after its first 8 designs, every stage)
   with a larger budget, ``--candidates`` verify candidates and designs per refine step (2 steps) and a
   ``--duration-s`` run-up (its own 24 trials on a 1-s run-up take 5 s, mostly the start of a process: 4 s for `nes
   studies` on this machine, twice that for two processes starting at once on a loaded one) on the local PostgreSQL:
   the launcher alone with NUMBA_NUM_THREADS=2, then the launcher + one `nes worker` with one thread each,
   started together (each claim takes its share of a stage's trials).  Prints both wall times (from the
   processes' start to the last exit), their ratio (target: ≤ 1.15), the trials each process
   ran per stage and whether the exports are equal.
2. ``--trials`` verify trials enqueued in one transaction, then claimed, simulated with an instant
   evaluator (the tests' analytic FakeEvaluator) and finished by one server in batches of 64, on SQLite
   and on PostgreSQL: trials/s of the whole path (target ≥ 1000).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from optimisation_helpers import FakeEvaluator, pg_database, study_file  # noqa: E402
from test_reproducible import NAME, NES, differences, exported, leaves, tiny_study  # noqa: E402


def real(folder: Path, n_trials: int, batch_size: int, candidates: int, duration_s: float) -> None:
    import optuna

    from pipeline.optimisation import OptimisationStudy
    from pipeline.optimisation.runtime.counts import simulated
    from storage import parse_url

    config = tiny_study(folder, batch_size=batch_size, n_trials=n_trials)
    config.write_text(
        config.read_text()
        .replace("n_candidates = 3", f"n_candidates = {candidates}")
        .replace("refine_candidates = 3", f"refine_candidates = {candidates}")
        .replace("duration_s = 1.0", f"duration_s = {duration_s}")
    )
    runs, drops = {}, []
    try:
        for label, processes, threads in (
            ("launcher alone, 2 threads", ("launch",), "2"),
            ("launcher + 1 worker, 1 thread each", ("launch", "worker"), "1"),
        ):
            url, drop = pg_database()
            drops.append(drop)
            OptimisationStudy.launch(config, url)  # recorded first, so the worker can join at once
            env = {**os.environ, "NUMBA_NUM_THREADS": threads}
            start = time.perf_counter()
            procs = [
                subprocess.Popen(
                    [NES, "study", "launch", str(config), "--storage", url]
                    if p == "launch"
                    else [NES, "worker", NAME, "--storage", url],
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                )
                for p in processes
            ]
            for p in procs:
                _out, err = p.communicate()
                assert p.returncode == 0, err
            wall = time.perf_counter() - start
            trials = optuna.load_study(
                study_name=NAME, storage=parse_url(url).render_as_string(hide_password=False)
            ).get_trials(deepcopy=False)
            ran = {
                stage: dict(
                    Counter(
                        t.user_attrs["worker"].split(":")[1]
                        for t in trials
                        if simulated(t) and t.user_attrs["stage"] == stage
                    )
                )
                for stage in ("explore", "verify", "refine")
            }
            runs[label] = (wall, exported(url))
            print(f"{label}: {wall:.1f} s; trials per stage and process (pid: trials): {ran}")
    finally:
        for drop in drops:
            drop()
    (alone, table), (shared, other) = runs.values()
    diff = differences(table, other)
    print(
        f"wall-time ratio (launcher + worker, 1 thread each) / (launcher alone, 2 threads): {shared / alone:.3f} "
        f"(target <= 1.15); exports: {len(diff)} of {leaves(table)} numbers differ"
    )


def throughput(folder: Path, n: int) -> None:
    import numpy as np

    from pipeline.objectives.nominal import NominalAEAR
    from pipeline.optimisation import OptimisationStudy
    from pipeline.optimisation.runtime.server import Server
    from pipeline.optimisation.search.space import StandInTrial
    from storage.trial_batches import NewTrial

    config = study_file(folder, n_trials=8, batch_size=64, name="throughput")
    url, drop = pg_database()
    try:
        for storage in (f"sqlite:///{folder}/throughput.db", url):
            study = OptimisationStudy.launch(config, storage)
            space = study.space
            server = Server(study.optuna_study, space, NominalAEAR(FakeEvaluator()), "bench:0")
            specs = []
            for k, x in enumerate(space.from_unit(np.random.default_rng(0).random((n, len(space.names))))):
                params = {name: float(v) for name, v in zip(space.names, x)}
                params["Jn1_percent"], params["Jn2_percent"] = 3.0, 3.0  # inside the inertia limit
                fixed = StandInTrial.fixed(params)
                space.suggest(fixed)
                specs.append(
                    NewTrial(fixed.params, fixed.distributions, {"stage": "verify", "iteration": 0, "index": k})
                )
            start = time.perf_counter()
            server.batches.enqueue(specs)
            enqueued = time.perf_counter() - start
            while server.serve_batch(64, ("verify",)):
                pass
            total = time.perf_counter() - start
            print(
                f"{study.url.split(':')[0]}: {n} enqueued trials in {total:.2f} s ({n / total:.0f} trials/s; "
                f"the enqueue alone {enqueued:.2f} s), {server.served.get('verify', 0)} served"
            )
    finally:
        drop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-trials", type=int, default=256)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--candidates", type=int, default=8)
    parser.add_argument("--duration-s", type=float, default=4.0)
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--skip-real", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        throughput(Path(tmp), args.trials)
        if not args.skip_real:
            real(Path(tmp), args.n_trials, args.batch_size, args.candidates, args.duration_s)


if __name__ == "__main__":
    main()
