"""The kernels compiled for a portable CPU target (the image's x86-64-v3) against this machine's own, in one run.

    .venv/bin/python benchmarks/bench_cpu_target.py [--pairs 2] [--target x86-64-v3] [--json]

Each side runs `nes bench --no-reference --json` in a process of its own with its own fresh NUMBA_CACHE_DIR
(the first run of each side compiles; it is not timed): native (numba's default, the host CPU's name and
features) and NUMBA_CPU_NAME=TARGET with NUMBA_CPU_FEATURES empty (what the Docker image sets), alternated for
``--pairs`` pairs.  Prints, per pair, the portable/native ratio of a lone simulation, a 17-member robust
evaluation and a 64-design batch on two cores, then the median and range.  Last, tests/test_kernel_results.py
under the portable target: the outputs must be bitwise those of the native kernels.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NES = os.path.join(os.path.dirname(sys.executable), "nes")
FIGURES = ("simulate_ms", "ensemble_ms", "batch_2cores_ms")


def bench(env: dict) -> dict:
    out = subprocess.run(
        [NES, "bench", "--no-reference", "--json", "--repeats", "5"],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return json.loads(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=2)
    parser.add_argument("--target", default="x86-64-v3", help="NUMBA_CPU_NAME of the portable side")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    ratios: dict[str, list[float]] = {f: [] for f in FIGURES}
    with tempfile.TemporaryDirectory(prefix="nes-bench-cpu-") as tmp:
        native = {"NUMBA_CACHE_DIR": os.path.join(tmp, "native")}
        portable = {
            "NUMBA_CACHE_DIR": os.path.join(tmp, "portable"),
            "NUMBA_CPU_NAME": args.target,
            "NUMBA_CPU_FEATURES": "",
        }
        bench(native), bench(portable)  # compile each side's kernels
        for pair in range(args.pairs):
            if pair % 2 == 0:
                a = bench(native)
                b = bench(portable)
            else:  # the other order, so that both see the same load
                b = bench(portable)
                a = bench(native)
            for f in FIGURES:
                ratios[f].append(b[f] / a[f])
            print(
                f"pair {pair + 1}: "
                + ", ".join(f"{f} native {a[f]:.1f} / {args.target} {b[f]:.1f} = {b[f] / a[f]:.3f}" for f in FIGURES),
                flush=True,
            )
        for f in FIGURES:
            print(
                f"{f} {args.target}/native: median {statistics.median(ratios[f]):.3f}, range "
                f"{min(ratios[f]):.3f}–{max(ratios[f]):.3f}"
            )
        check = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", str(ROOT / "tests" / "test_kernel_results.py")],
            env={**os.environ, **portable},
            capture_output=True,
            text=True,
        )
        bitwise = check.returncode == 0
        print(
            f"outputs under {args.target}: "
            f"{'bitwise those of e7bca75 (tests/test_kernel_results.py)' if bitwise else 'DIFFER'}"
        )
    if args.json:
        print(json.dumps({"ratios": ratios, "bitwise": bitwise}, indent=2))
    return 0 if bitwise else 1


if __name__ == "__main__":
    sys.exit(main())
