"""Error and time of the simulator per step and order (docs/benchmarks.md, "Simulator: accuracy and speed").

    python benchmarks/bench_orders.py

The active 8-s manoeuvre with paper_table2, relative L2 error of the gearbox-input acceleration against
scipy DOP853 at rtol 1e-10 (computed once, about a minute), and the best of 5 runs on one core.
"""

import numba
import numpy as np

from pipeline.benchmark import FIRST_GEAR, PAPER_DESIGN, _best_time, _simulator
from pipeline.config import load_design, load_study
from pipeline.model.systems import active_system
from pipeline.solvers import Simulator
from pipeline.solvers.reference import reference_gearbox_accel

CASES = [(6000, k) for k in (8, 9, 10, 11, 12)] + [(4000, 12), (4000, 14)]  # (steps per second, order)

if __name__ == "__main__":
    numba.set_num_threads(1)
    simulator, spec = _simulator(load_study(FIRST_GEAR))
    design, manoeuvre = load_design(PAPER_DESIGN), spec.manoeuvre
    time_s = simulator.run(design, manoeuvre, models=("active",)).time_s
    dop = reference_gearbox_accel(
        active_system(spec.drivetrain, design), simulator, manoeuvre, time_s, method="DOP853", rtol=1e-10
    )
    print("steps/s  order  rel_error  ms")
    for rate, order in CASES:
        sim = Simulator.from_options(spec.drivetrain, dt_s=1.0 / rate, fs_hz=simulator.fs_hz, order=order)
        accel = sim.run(design, manoeuvre, models=("active",)).accel("active")[0]
        ms = 1e3 * _best_time(lambda: sim.run(design, manoeuvre, models=("active",)), 5)  # noqa: B023 (timed at once)
        print(f"{rate:7d}  {order:5d}  {np.linalg.norm(accel - dop) / np.linalg.norm(dop):9.2e}  {ms:.1f}")
