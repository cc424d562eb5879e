"""The default 1st-gear study end to end, against a brute-force sweep and plain TPE, with their targets.

    .venv/bin/python benchmarks/bench_study.py [--sweep-n 20000] [--json]

1. `nes study launch` of study_configs/first_gear_25_throttle.toml on a fresh SQLite file: wall time from
   launch to the exported table (target ≤ 5 min on this 2-core machine) and the optimum's AEAR.
2. `nes sweep` of --sweep-n designs of the same space with another Sobol seed (an independent yardstick):
   the best AEAR found by brute force; target: the study's optimum within 2 % of it.
3. Plain Optuna TPE straight on the simulator (the explore stage with `sampler = "tpe"`, constant liar,
   batches of 64) with as many simulations as the study used: its best AEAR.
All three run as a user runs them (subprocesses of `nes`), one after the other, in one run.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "study_configs" / "first_gear_25_throttle.toml"
NAME = "first_gear_25_throttle"


def nes(*args: str) -> tuple[str, float]:
    """Run `nes ARGS`, return its stdout and wall time; stop the benchmark on failure."""
    exe = os.path.join(os.path.dirname(sys.executable), "nes")
    t0 = time.perf_counter()
    proc = subprocess.run([exe, *args], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"nes {' '.join(args)} failed: {proc.stderr.strip()}")
    return proc.stdout, wall


def simulations(name: str, url: str) -> tuple[int, float]:
    """Trials that were simulated (complete, or failed with a reason) and the best AEAR among them."""
    out, _ = nes("query", name, "--storage", url, "--format", "json")
    rows = json.loads(out)
    rows = rows["trials"] if isinstance(rows, dict) else rows
    done = [r for r in rows if r.get("state") == "COMPLETE" or r.get("failure")]
    best = max(
        (r["aear"] for r in rows if r.get("state") == "COMPLETE" and r.get("aear") is not None), default=math.nan
    )
    return len(done), float(best)


def tpe_config(folder: Path) -> Path:
    """The study with `sampler = "tpe"` and absolute paths, in a temporary folder."""
    text = STUDY.read_text()
    text = re.sub(r'(file|design) = "(drivetrains|designs)/', lambda m: f'{m[1]} = "{STUDY.parent}/{m[2]}/', text)
    text = re.sub(r'^sampler = "\w+"', 'sampler = "tpe"', text, flags=re.M)
    path = folder / "tpe.toml"
    path.write_text(text)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweep-n", type=int, default=20000, help="designs of the brute-force sweep (default 20000)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="nes-bench-study-") as tmp:
        tmp = Path(tmp)
        url = f"sqlite:///{tmp / 'studies.db'}"
        print("launching the study ...", file=sys.stderr, flush=True)
        _, launch_s = nes("study", "launch", str(STUDY), "--storage", url)
        table = json.loads(nes("export", NAME, "--storage", url, "--format", "json")[0])
        optimum = float(table["aear"][NAME])
        n_sims, best_explored = simulations(NAME, url)
        print(f"sweeping {args.sweep_n} designs ...", file=sys.stderr, flush=True)
        sweep_csv = tmp / "sweep.csv"
        _, sweep_s = nes("sweep", str(STUDY), "--n", str(args.sweep_n), "--seed", "1", "--out", str(sweep_csv))
        with sweep_csv.open() as fh:
            sweep_best = max(float(r["aear"]) for r in csv.DictReader(fh) if r["ok"] == "true" and r["aear"])
        print(f"plain TPE with {n_sims} simulations ...", file=sys.stderr, flush=True)
        _, tpe_s = nes(
            "study",
            "launch",
            str(tpe_config(tmp)),
            "--storage",
            url,
            "--name",
            "tpe",
            "--n-trials",
            str(n_sims),
            "--explore-only",
        )
        _, tpe_best = simulations("tpe", url)
    figures = {
        "launch_to_table_s": launch_s,
        "launch_target_s": 300.0,
        "optimum_aear": optimum,
        "optimum_source": table.get("source"),
        "simulations": n_sims,
        "sweep_designs": args.sweep_n,
        "sweep_s": sweep_s,
        "sweep_best_aear": sweep_best,
        "optimum_vs_sweep": optimum / sweep_best,
        "optimum_vs_sweep_target": 0.98,
        "tpe_simulations": n_sims,
        "tpe_s": tpe_s,
        "tpe_best_aear": tpe_best,
        "optimum_vs_tpe": optimum / tpe_best,
        "surrogate_cv_r2": (table.get("surrogate") or {}).get("cv_r2"),
    }
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for key, value in figures.items():
            print(f"{key:<24} {value:.4g}" if isinstance(value, float) else f"{key:<24} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
