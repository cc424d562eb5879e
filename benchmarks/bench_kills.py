"""SIGKILL the real `nes study launch` at random moments, relaunch each time, and compare with an uninterrupted run.

    .venv/bin/python benchmarks/bench_kills.py [--kills 20] [--seed 0] [--n-trials 192] [--keep DIR]

The study is tests/test_reproducible.py's tiny real study (1-s run-up, 6 robust members raced after its first 8
designs, every stage) with a larger budget (``--n-trials``, 192 by default, 3 iterations), so that the kills land in
every stage.  Each launch is killed a delay drawn uniformly from [0, 0.4] s (seeded) after it first records a
simulated design or a stage's progress (so every launch makes progress: a relaunch first waits out the heartbeat
grace of the trials the kill left running), until ``--kills`` kills have landed or the study ends; then it runs to
the end.
After each kill it checks that every trial recorded before it is still there (nothing lost) and that no
design was recorded twice (nothing simulated twice), and at the end that the export equals the uninterrupted
run's, number by number.
"""

from __future__ import annotations

import argparse
import contextlib
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_reproducible import NAME, NES, differences, exported, leaves, tiny_study  # noqa: E402


def recorded(url: str) -> list[tuple]:
    """The designs recorded as simulated (complete, or failed by their simulation), with their stage."""
    import optuna

    from pipeline.optimisation.runtime.counts import simulated

    try:
        trials = optuna.load_study(study_name=NAME, storage=url).get_trials(deepcopy=False)
    except KeyError:
        return []
    return [(t.user_attrs.get("stage"), tuple(sorted(t.params.items()))) for t in trials if simulated(t)]


def stages_of(url: str) -> list:
    """The stages' recorded progress (a stage that records no design still records its state)."""
    from storage import StudyRepository

    try:
        return [(s.stage, s.iteration, s.state) for s in StudyRepository(url).stages(NAME)]
    except Exception:
        return []


def stage_of(url: str) -> str:
    """The stage last recorded running ("-" if none)."""
    running = [stage for stage, _iteration, state in stages_of(url) if state == "running"]
    return running[-1] if running else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-trials", type=int, default=192, help="the exploration's budget (more: more kills land)")
    parser.add_argument(
        "--keep", metavar="DIR", help="work in DIR and keep the study files (default: a temporary folder)"
    )
    args = parser.parse_args()
    rng = random.Random(args.seed)
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    with contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory() as folder:
        config = tiny_study(Path(folder), n_trials=args.n_trials, max_iterations=3)
        reference_url, url = f"sqlite:///{folder}/reference.db", f"sqlite:///{folder}/killed.db"
        t0 = time.perf_counter()
        subprocess.run(
            [NES, "study", "launch", str(config), "--storage", reference_url], check=True, capture_output=True
        )
        print(f"uninterrupted run: {time.perf_counter() - t0:.1f} s, {len(recorded(reference_url))} simulated designs")
        landed, launches, lost, twice = [], 0, 0, 0
        while len(landed) < args.kills:
            before = recorded(url)
            proc = subprocess.Popen(
                [NES, "study", "launch", str(config), "--storage", url],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            launches += 1
            stages_before = stages_of(url)
            while proc.poll() is None and len(recorded(url)) == len(before) and stages_of(url) == stages_before:
                time.sleep(0.05)
            delay = rng.uniform(0.0, 0.4)
            try:
                proc.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                stage = stage_of(url)
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                landed.append(stage)
            else:
                print(f"launch {launches} finished the study before its kill")
                break
            after = recorded(url)
            lost += len(set(before) - set(after))
            twice += len(after) - len(set(after))
            print(
                f"kill {len(landed):2d}, {delay:4.2f} s after its first progress, in stage {stage:<9} "
                f"{len(after):4d} designs recorded; lost so far {lost}, recorded twice {twice}",
                flush=True,
            )
        subprocess.run([NES, "study", "launch", str(config), "--storage", url], check=True, capture_output=True)
        final = recorded(url)
        twice += len(final) - len(set(final))
        diff = differences(exported(reference_url), exported(url))
        print(
            f"\n{len(landed)} kills landed in {launches} launches; stages hit: "
            + ", ".join(f"{s} {landed.count(s)}" for s in sorted(set(landed)))
        )
        print(
            f"nothing lost: {lost == 0} ({lost}); nothing simulated twice: {twice == 0} ({twice}); "
            f"export: {len(diff)} of {leaves(exported(reference_url))} values differ from the uninterrupted run"
        )
        for line in diff[:20]:
            print("  " + line)


if __name__ == "__main__":
    main()
