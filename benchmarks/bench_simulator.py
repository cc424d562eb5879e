"""Simulator speed and accuracy (`nes bench` runs the same).  Prints its figures.

    python benchmarks/bench_simulator.py [--no-reference]

Targets: rel_error ≤ 5e-4 against DOP853 (rtol 1e-10) on the active 8-s
manoeuvre with paper_table2; speedup ≥ 500 against scipy RK45 (rtol 1e-6) on
one core; batch_speedup_2cores ≥ 1.8 for 64 designs; a batch of 64 on the
34-s manoeuvre under 1 GiB.
"""

import json
import sys

from pipeline import benchmark

if __name__ == "__main__":
    figures = benchmark.run(
        reference="--no-reference" not in sys.argv, progress=lambda m: print(m, file=sys.stderr, flush=True)
    )
    print(json.dumps(figures, indent=2))
    targets = {
        "rel_error": ("≤", 5e-4),
        "speedup": ("≥", 500.0),
        "batch_speedup_2cores": ("≥", 1.8),
        "batch64_34s_peak_mib": ("≤", 1024.0),
    }
    for key, (op, bar) in targets.items():
        if key in figures:
            ok = figures[key] <= bar if op == "≤" else figures[key] >= bar
            print(f"{key}: {figures[key]:.4g} (target {op} {bar:g}) {'met' if ok else 'MISSED'}")
