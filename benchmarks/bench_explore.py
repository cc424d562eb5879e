"""Throughput of the Explore stage: storage overhead per trial and trials/s end to end, in one run.

    .venv/bin/python benchmarks/bench_explore.py [--fake-trials 1024] [--trials 256] [--no-postgres] [--json]

1. Storage overhead per trial: the exploration with an instant evaluator (every
   millisecond is storage and bookkeeping), batches of 64, on SQLite and on a
   throwaway PostgreSQL database (127.0.0.1:5432, user postgres; dropped
   after), with the batched trial writes (``storage.trial_batches``) and with
   Optuna's per-call path they replace (``Explorer(batched=False)``); then one
   and two worker processes with the instant evaluator on one study (4 ×
   ``--fake-trials`` in all): do two serialise on the database's locks?
2. The evaluator alone (no storage), the ceiling of one worker; then end to end
   on the 1st-gear study (real simulator, 8-s manoeuvre): one worker process
   (numba's threads on every core), two sharing the study (``--trials`` each)
   oversubscribed (each on every core) and with the cores shared out
   (``NUMBA_NUM_THREADS`` = cores / 2 each) on SQLite, and two on PostgreSQL.
   The rate of worker processes is counted trials over the span from the first
   trial's start to the last one's end, read from the storage (as ``nes study
   status`` does): it includes every storage write but not the processes'
   start-up (imports, loading the compiled kernels), given apart.

Heavy part: about (1 + 1 + 2 + 2 + 2) × ``--trials`` simulations; keep it short on a
shared machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.scoring import DesignScore, ManoeuvreScore  # noqa: E402

STUDY = ROOT / "study_configs" / "first_gear_25_throttle.toml"
PG_HOST = "127.0.0.1"


class InstantEvaluator:
    """Scores instantly (an analytic AEAR), so that the exploration's time is its storage cost."""

    def __init__(self, manoeuvre: str):
        self.manoeuvre = manoeuvre
        self.manoeuvre_names = (manoeuvre,)

    def evaluate(self, designs, excitation=1.0):
        return [
            DesignScore(
                d,
                d.inertia_percent,
                15.0,
                [ManoeuvreScore(self.manoeuvre, aear=1000.0 - sum(math.log10(n.kn) ** 2 for n in d.nes))],
            )
            for d in designs
        ]


def study_copy(folder: Path, name: str, n_trials: int) -> Path:
    """The shipped 1st-gear study under another name, file paths made absolute, the given budget."""
    configs = ROOT / "study_configs"
    text = STUDY.read_text()
    text = text.replace('file = "drivetrains/', f'file = "{configs}/drivetrains/')
    text = text.replace('design = "designs/', f'design = "{configs}/designs/')
    text = text.replace('name = "first_gear_25_throttle"\ndescription', f'name = "{name}"\ndescription', 1)
    text = text.replace("n_trials = 2048", f"n_trials = {n_trials}")
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


class PostgresDatabase:
    """A throwaway database on the local server, dropped on exit; None URL when unreachable."""

    def __init__(self):
        self.name, self.url, self.error, self._admin = f"nes_bench_{uuid.uuid4().hex[:8]}", None, "", None

    def __enter__(self):
        try:
            import psycopg2

            self._admin = psycopg2.connect(
                host=PG_HOST, port=5432, user="postgres", dbname="postgres", connect_timeout=3
            )
            self._admin.autocommit = True
            with self._admin.cursor() as cur:
                cur.execute(f'CREATE DATABASE "{self.name}"')
            self.url = f"postgresql+psycopg2://postgres@{PG_HOST}:5432/{self.name}"
        except Exception as exc:  # unreachable server, no rights: the PostgreSQL figures are skipped
            self.error = " ".join(str(exc).split())
        return self

    def __exit__(self, *exc):
        if self._admin is not None:
            if self.url:
                with self._admin.cursor() as cur:
                    cur.execute(f'DROP DATABASE IF EXISTS "{self.name}" WITH (FORCE)')
            self._admin.close()


def storage_overhead(url: str, folder: Path, n: int, batched: bool) -> float:
    """ms per trial of an exploration of n trials with the instant evaluator."""
    from pipeline.objectives import NominalAEAR
    from pipeline.optimisation import Explorer, OptimisationStudy

    name = f"overhead_{'batched' if batched else 'optuna'}_{uuid.uuid4().hex[:6]}"
    study = OptimisationStudy.launch(study_copy(folder, name, n), url)
    explorer = Explorer(
        study.optuna_study,
        study.space,
        study.budget,
        NominalAEAR(InstantEvaluator(study.manoeuvres[0])),
        batched=batched,
    )
    t0 = time.perf_counter()
    result = explorer.run()
    elapsed = time.perf_counter() - t0
    assert result.counts.done == n, result.counts
    return 1e3 * elapsed / n


def evaluator_alone(n: int, batch: int = 64) -> float:
    """Designs/s of the evaluator by itself (the ceiling of one worker): Sobol designs, batches of 64."""
    from pipeline.config import load_study
    from pipeline.optimisation.search.sweep import sweep_params
    from pipeline.scoring import Evaluator

    study = load_study(STUDY)
    space = study.search
    designs = [space.design(p) for p in sweep_params(space, 0, 0, n)]
    evaluator = Evaluator(study)
    evaluator.evaluate(designs[:2])  # load the compiled kernels, build the scoring operator
    t0 = time.perf_counter()
    for i in range(0, n, batch):
        evaluator.evaluate(designs[i : i + batch])
    return n / (time.perf_counter() - t0)


WORKER = """
import json, sys, time
t0 = time.time()
sys.path.insert(0, sys.argv[4])
from pipeline.optimisation import OptimisationStudy
study = OptimisationStudy.launch(sys.argv[1], sys.argv[2])
if sys.argv[3] == "instant":
    from bench_explore import InstantEvaluator
    result = study.explore(InstantEvaluator(study.config.manoeuvres[0].manoeuvre.name))
else:
    result = study.explore()
print(json.dumps({"evaluated": result.evaluated_here, "explore_s": result.elapsed_s, "started": t0,
                  "ended": time.time()}))
"""


def end_to_end(
    url: str, folder: Path, workers: int, trials_each: int, tag: str, threads: int | None = None, instant: bool = False
) -> dict:
    """Trials/s of ``workers`` processes exploring one study of workers × trials_each trials (each process with
    ``threads`` numba threads; default: numba's, all cores); ``instant``: with the instant evaluator."""
    import optuna

    from storage import parse_url

    name = f"e2e_{tag}_{workers}w_{uuid.uuid4().hex[:6]}"
    config = study_copy(folder, name, workers * trials_each)
    t0 = time.time()
    env = {**os.environ, **({"NUMBA_NUM_THREADS": str(threads)} if threads else {})}
    kind = "instant" if instant else "real"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER, str(config), url, kind, str(Path(__file__).parent)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        for _ in range(workers)
    ]
    outputs = [json.loads(p.communicate(timeout=1800)[0].strip().splitlines()[-1]) for p in procs]
    wall = time.time() - t0
    if any(p.returncode for p in procs):
        raise RuntimeError(f"a worker failed ({[p.returncode for p in procs]})")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    trials = optuna.load_study(
        study_name=name, storage=parse_url(url).render_as_string(hide_password=False)
    ).get_trials(deepcopy=False)
    counted = [t for t in trials if t.state.name == "COMPLETE" or "failure" in t.user_attrs]
    span = (max(t.datetime_complete for t in counted) - min(t.datetime_start for t in counted)).total_seconds()
    return {
        "workers": workers,
        "threads_per_worker": threads or os.cpu_count(),
        "trials": len(counted),
        "trials_per_s": len(counted) / span,
        "span_s": span,
        "wall_s": wall,
        "per_worker": [o["evaluated"] for o in outputs],
        "startup_s": max(o["ended"] - o["started"] - o["explore_s"] for o in outputs),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fake-trials", type=int, default=1024, help="trials of the storage-overhead runs")
    parser.add_argument("--trials", type=int, default=256, help="real trials per worker process")
    parser.add_argument("--no-postgres", action="store_true")
    parser.add_argument("--no-end-to-end", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    out: dict = {"cores": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="nes-bench-explore-") as tmp, PostgresDatabase() as pg:
        folder = Path(tmp)
        backends = {"sqlite": f"sqlite:///{folder}/bench.db"}
        if not args.no_postgres:
            if pg.url:
                backends["postgresql"] = pg.url
            else:
                out["postgresql_skipped"] = pg.error
        for backend, url in backends.items():
            for batched in (False, True):
                key = f"storage_ms_per_trial_{backend}_{'batched' if batched else 'optuna_calls'}"
                out[key] = storage_overhead(url, folder, args.fake_trials, batched)
                print(
                    f"storage overhead, {backend}, {'batched writes' if batched else 'Optuna per-call'}: "
                    f"{out[key]:.2f} ms/trial ({1e3 / out[key]:.0f} trials/s with an instant evaluator)",
                    file=sys.stderr,
                )
            out[f"storage_speedup_{backend}"] = (
                out[f"storage_ms_per_trial_{backend}_optuna_calls"] / out[f"storage_ms_per_trial_{backend}_batched"]
            )
            # two processes on the same study: do they serialise on the database's locks?
            # (rates from the trials' timestamps, as below: without the processes' start-up and final read)
            for workers in (1, 2):
                url2 = url if backend == "postgresql" else f"sqlite:///{folder}/instant{workers}.db"
                r = end_to_end(
                    url2, folder, workers, 4 * args.fake_trials // workers, f"instant_{backend}", instant=True
                )
                out[f"instant_{workers}_workers_{backend}_trials_per_s"] = r["trials_per_s"]
                print(
                    f"instant evaluator, {backend}, {workers} worker process(es): {r['trials_per_s']:.0f} "
                    f"trials/s together (split {r['per_worker']})",
                    file=sys.stderr,
                )
        if not args.no_end_to_end:
            out["evaluator_alone_designs_per_s"] = evaluator_alone(args.trials)
            print(
                f"evaluator alone (no storage), one process: {out['evaluator_alone_designs_per_s']:.1f} designs/s",
                file=sys.stderr,
            )
            cores = os.cpu_count() or 1
            one_thread = max(cores // 2, 1)  # two workers sharing the cores
            runs = [("sqlite", 1, None, ""), ("sqlite", 2, None, "_oversubscribed"), ("sqlite", 2, one_thread, "")]
            if "postgresql" in backends:
                runs.append(("postgresql", 2, one_thread, ""))
            for backend, workers, threads, suffix in runs:
                url = backends[backend] if backend == "postgresql" else f"sqlite:///{folder}/e2e_{workers}{suffix}.db"
                r = end_to_end(url, folder, workers, args.trials, backend, threads)
                out[f"end_to_end_{backend}_{workers}_workers{suffix}"] = r
                print(
                    f"end to end, {backend}, {workers} worker{'s' * (workers > 1)} × {r['threads_per_worker']} "
                    f"thread(s): {r['trials_per_s']:.1f} trials/s ({r['trials']} trials in {r['span_s']:.1f} s, "
                    f"split {r['per_worker']}; start-up {r['startup_s']:.1f} s per process not counted)",
                    file=sys.stderr,
                )
            one, two = out["end_to_end_sqlite_1_workers"], out["end_to_end_sqlite_2_workers"]
            out["two_workers_over_one_sqlite"] = two["trials_per_s"] / one["trials_per_s"]
            out["one_worker_over_evaluator_alone"] = one["trials_per_s"] / out["evaluator_alone_designs_per_s"]
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(_table(out))
    return 0


def _table(out: dict) -> str:
    lines = ["| figure | measured |", "| --- | --- |"]
    for backend in ("sqlite", "postgresql"):
        if f"storage_ms_per_trial_{backend}_batched" in out:
            lines.append(
                f"| storage per trial, {backend}: Optuna per-call → batched | "
                f"{out[f'storage_ms_per_trial_{backend}_optuna_calls']:.2f} → "
                f"{out[f'storage_ms_per_trial_{backend}_batched']:.2f} ms "
                f"({out[f'storage_speedup_{backend}']:.0f}×) |"
            )
    for backend in ("sqlite", "postgresql"):
        if f"instant_2_workers_{backend}_trials_per_s" in out:
            lines.append(
                f"| instant evaluator, {backend}: 1 worker → 2 worker processes together | "
                f"{out[f'instant_1_workers_{backend}_trials_per_s']:.0f} → "
                f"{out[f'instant_2_workers_{backend}_trials_per_s']:.0f} trials/s |"
            )
    if "evaluator_alone_designs_per_s" in out:
        lines.append(
            f"| evaluator alone (no storage), one process | {out['evaluator_alone_designs_per_s']:.1f} designs/s |"
        )
    for key, r in out.items():
        if key.startswith("end_to_end_"):
            backend = key.split("_")[3]
            lines.append(
                f"| end to end, {backend}, {r['workers']} worker(s) × {r['threads_per_worker']} thread(s) | "
                f"{r['trials_per_s']:.1f} trials/s |"
            )
    if "one_worker_over_evaluator_alone" in out:
        lines.append(f"| 1 worker end to end / evaluator alone | {out['one_worker_over_evaluator_alone']:.2f} |")
    if "two_workers_over_one_sqlite" in out:
        lines.append(f"| 2 workers / 1 worker, SQLite | {out['two_workers_over_one_sqlite']:.2f}× |")
    if "postgresql_skipped" in out:
        lines.append(f"| PostgreSQL | skipped: {out['postgresql_skipped']} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
