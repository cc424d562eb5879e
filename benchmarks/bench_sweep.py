"""The paper's DoE campaign size (section 3: 140,000 designs) through ``nes sweep``, measured and extrapolated.

    .venv/bin/python benchmarks/bench_sweep.py [--n 1024] [--batch-size 64] [--json] [--study FILE] [--nes EXE]

Times ``nes sweep`` of N designs of the 1st-gear study (the 8-s manoeuvre,
locked and active, scored) in a subprocess, as a user runs it, and
extrapolates linearly to 140,000 designs: a sweep costs the same per batch
from the first batch to the last (rows are appended; nothing grows).  The
rate is the sweep's own (designs evaluated / evaluation time, start-up
excluded); the wall time with start-up (imports, loading the compiled
kernels) is given apart.  The steady rate excludes the first batch's one-time
costs too (numba loading the cached kernel, the first discretisation tables):
a second sweep of one batch is timed, and the steady rate is (N − one batch) /
(the difference of the two evaluation times); the campaign's extrapolation from
it is the one batch's time plus the rest at the steady rate.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "study_configs" / "first_gear_25_throttle.toml"
PAPER_DOE = 140_000


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1024, help="designs to time (default 1024)")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--study", default=str(STUDY), help="study file (e.g. one whose [robustness] draws = 0)")
    parser.add_argument(
        "--nes",
        default=os.path.join(os.path.dirname(sys.executable), "nes"),
        help="the nes to time (another revision's, for a baseline in the same run)",
    )
    args = parser.parse_args(argv)
    nes = args.nes
    sweeps = [_sweep(nes, args.study, n, args.batch_size) for n in (args.n, min(args.batch_size, args.n))]
    if sweeps[0] is None or sweeps[1] is None:
        return 1
    (evaluated, elapsed, wall, rows), (first, first_s, _wall, _rows) = sweeps
    rate = evaluated / elapsed
    steady = (evaluated - first) / (elapsed - first_s) if evaluated > first and elapsed > first_s else float("nan")
    campaign_s = first_s + (PAPER_DOE - first) / steady
    result = {
        "n": args.n,
        "rows": len(rows),
        "failed": sum(r["ok"] != "true" for r in rows),
        "batch_size": args.batch_size,
        "cores": os.cpu_count(),
        "evaluation_s": elapsed,
        "wall_s": wall,
        "startup_s": wall - elapsed,
        "designs_per_s": rate,
        "ms_per_design": 1e3 / rate,
        "first_batch_s": first_s,
        "steady_designs_per_s": steady,
        "paper_doe_designs": PAPER_DOE,
        "paper_doe_extrapolated_h": PAPER_DOE / rate / 3600,
        "paper_doe_steady_min": campaign_s / 60,
    }
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(
            f"nes sweep, 1st gear (8-s manoeuvre), {args.n} designs in batches of {args.batch_size} on "
            f"{result['cores']} cores: {elapsed:.1f} s ({rate:.1f} designs/s, {1e3 / rate:.1f} ms per design; "
            f"{result['failed']} failed); wall {wall:.1f} s with {wall - elapsed:.1f} s start-up"
        )
        print(
            f"paper's DoE, {PAPER_DOE} designs: {PAPER_DOE / rate / 3600:.2f} h extrapolated "
            f"({PAPER_DOE / rate / 60:.1f} min); steady rate {steady:.1f} designs/s (first batch {first_s:.2f} s): "
            f"{campaign_s / 60:.1f} min"
        )
    return 0


def _sweep(nes: str, study: str, n: int, batch_size: int):
    """`nes sweep` of n designs as a user runs it: (designs evaluated, evaluation s, wall s, rows); None if it
    failed (the reason printed)."""
    with tempfile.TemporaryDirectory(prefix="nes-bench-sweep-") as tmp:
        out = Path(tmp) / "sweep.csv"
        t0 = time.perf_counter()
        proc = subprocess.run(
            [nes, "sweep", study, "--n", str(n), "--out", str(out), "--batch-size", str(batch_size)],
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
        if proc.returncode:
            print(f"bench_sweep: nes sweep failed: {proc.stderr.strip()}", file=sys.stderr)
            return None
        with open(out, newline="") as fh:
            rows = list(csv.DictReader(fh))
    match = re.search(r"(\d+) evaluated in ([\d.]+) s", proc.stdout)
    return int(match[1]), float(match[2]), wall, rows


if __name__ == "__main__":
    sys.exit(main())
