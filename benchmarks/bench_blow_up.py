"""Cost of a blown-up design in a batch (the figure tests/test_simulator.py used to assert).  Prints it.

    .venv/bin/python benchmarks/bench_blow_up.py [--repeats 3]

On the 1st-gear study's manoeuvre, one core: a batch of the paper's design beside an absurd one
(kn = 1e14, which blows up early) against the paper's design twice.  The blown-up design is stopped
where its failure is seen, so its batch should cost no more than the healthy one (ratio ≤ 1).
"""

import argparse
import json

import numba

from pipeline.benchmark import FIRST_GEAR, PAPER_DESIGN, _best_time, _simulator
from pipeline.config import load_design, load_study
from pipeline.model.nes import NES, Design

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    simulator, spec = _simulator(load_study(FIRST_GEAR))
    design = load_design(PAPER_DESIGN)
    absurd = Design((NES(1e14, 0.01, 0.001), NES(1e14, 0.01, 0.001)), "absurd")
    numba.set_num_threads(1)
    result = simulator.run([design, absurd], spec.manoeuvre, models=("active",))  # compiles, warms up
    active = result.responses["active"]
    healthy_ms = 1e3 * _best_time(
        lambda: simulator.run([design, design], spec.manoeuvre, models=("active",)), args.repeats
    )
    blown_ms = 1e3 * _best_time(
        lambda: simulator.run([design, absurd], spec.manoeuvre, models=("active",)), args.repeats
    )
    print(
        json.dumps(
            {
                "manoeuvre": spec.manoeuvre.name,
                "duration_s": spec.manoeuvre.duration_s,
                "absurd_ok": bool(active.ok[1]),
                "absurd_stop_time_s": float(active.stop_time_s[1]),
                "batch_healthy_ms": healthy_ms,
                "batch_with_blow_up_ms": blown_ms,
                "ratio": blown_ms / healthy_ms,
            },
            indent=2,
        )
    )
