"""Cost of scoring against simulation (also in `nes bench`).  Prints its figures.

    python benchmarks/bench_scoring.py

On the 8-s, 1st-gear manoeuvre: simulating one design (both models, one core)
against scoring it with each method, and a batch of 64 designs (all cores)
against scoring the batch in one call.  Target: scoring_fraction (the
per-trial cost) ≤ 0.1; scoring_fraction_cold adds the one-off build of the
estimator's map for the manoeuvre.
Timings on a shared machine may be disturbed by other load.
"""

import json
import sys

from pipeline import benchmark

if __name__ == "__main__":
    figures = benchmark.scoring_figures(progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(json.dumps(figures, indent=2))
    for key in ("scoring_fraction", "scoring_fraction_cold"):
        ok = figures[key] <= 0.1
        print(f"{key}: {figures[key]:.4g} (target ≤ 0.1) {'met' if ok else 'MISSED'}")
