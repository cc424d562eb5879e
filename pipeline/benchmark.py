"""Speed and accuracy of the simulator against scipy (``nes bench``, benchmarks/).

Every figure is measured in the same run as its baseline, so ratios are
comparable across machines: the fast integrator against scipy's solve_ivp
RK45 (rtol 1e-6) on a numpy right-hand side of the same model, its error
against DOP853 at rtol 1e-10, and a batch of designs on one core against two.
"""

from __future__ import annotations

import dataclasses
import time
import tracemalloc
from pathlib import Path

import numba
import numpy as np

from pipeline.config import load_design, load_study
from pipeline.model.nes import Design
from pipeline.model.systems import active_system
from pipeline.solvers import Simulator
from pipeline.solvers.reference import reference_gearbox_accel

# the reference studies: pipeline/study_configs links to the repository's study_configs/ and is package
# data of an installed wheel (pyproject.toml), so the same paths hold in a checkout and an installation
CONFIGS = Path(__file__).resolve().parent / "study_configs"
FIRST_GEAR = CONFIGS / "first_gear_25_throttle.toml"
THIRD_GEAR = CONFIGS / "third_gear_full_throttle.toml"
PAPER_DESIGN = CONFIGS / "designs" / "paper_table2.toml"


def _best_time(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def random_designs(n: int, seed: int = 0) -> list[Design]:
    """n two-NES designs spread over a typical search space (Jn1 + Jn2 ≤ 15 %)."""
    rng = np.random.default_rng(seed)
    kn = 10 ** rng.uniform(3.5, 6.5, size=(n, 2))
    share = rng.uniform(0.1, 0.9, size=n)
    total = rng.uniform(2.0, 15.0, size=n)
    jn = np.column_stack([share * total, (1 - share) * total])
    cn = 10 ** rng.uniform(-4, -1, size=(n, 2))
    return [Design.from_arrays(kn[i], jn[i], cn[i], f"random{i}") for i in range(n)]


def _simulator(study):
    spec = study.manoeuvre()
    return Simulator(spec.drivetrain, study.solver), spec


def run(repeats: int = 5, reference: bool = True, batch: int = 64, progress=print) -> dict:
    """Measure; returns the figures (times in ms)."""
    study = load_study(FIRST_GEAR)
    design = load_design(PAPER_DESIGN)
    simulator, spec = _simulator(study)
    manoeuvre = spec.manoeuvre
    threads = numba.get_num_threads()
    out: dict = {
        "manoeuvre": manoeuvre.name,
        "duration_s": manoeuvre.duration_s,
        "dt_s": simulator.dt_s,
        "order": simulator.order,
        "fs_hz": simulator.fs_hz,
        "threads_available": threads,
    }
    numba.set_num_threads(1)
    try:
        out.update(_single_design(simulator, spec, design, repeats, reference, progress))
        out.update(ensemble_figures(simulator, study, design, manoeuvre, repeats, progress))
        designs = random_designs(batch)
        progress(f"batch of {batch} designs on 1 and {threads} threads ...")
        simulator.run(designs[:2], manoeuvre, models=("active",))
        one = _best_time(lambda: simulator.run(designs, manoeuvre, models=("active",)), 2)
    finally:
        numba.set_num_threads(threads)
    two = _best_time(lambda: simulator.run(designs, manoeuvre, models=("active",)), 2)
    out["batch_designs"] = batch
    out["batch_1core_ms"] = 1e3 * one
    out[f"batch_{threads}cores_ms"] = 1e3 * two
    out["batch_speedup_2cores"] = one / two
    out["batch_ms_per_design"] = 1e3 * two / batch
    progress(f"memory of a batch of {batch} on the 34-s manoeuvre ...")
    sim3, spec3 = _simulator(load_study(THIRD_GEAR))
    tracemalloc.start()
    sim3.run(designs, spec3.manoeuvre)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    out["batch64_34s_peak_mib"] = peak / 2**20
    out.update(scoring_figures(repeats, batch, progress, simulator, spec, design, designs))
    return out


def _single_design(simulator: Simulator, spec, design, repeats: int, reference: bool, progress) -> dict:
    """One design on one thread: warm and cold simulator, both models, against scipy's RK45 (time, error) and,
    with ``reference``, the DOP853 reference (relative errors)."""
    manoeuvre, out = spec.manoeuvre, {}
    progress("compiling and warming up ...")
    result = simulator.run(design, manoeuvre, models=("active",))
    accel = result.accel("active")[0]
    out["simulate_ms"] = 1e3 * _best_time(lambda: simulator.run(design, manoeuvre, models=("active",)), repeats)

    def cold():
        return Simulator(spec.drivetrain, simulator.settings).run(design, manoeuvre, models=("active",))

    out["simulate_cold_ms"] = 1e3 * _best_time(cold, repeats)
    out["simulate_both_models_ms"] = 1e3 * _best_time(lambda: simulator.run(design, manoeuvre), repeats)
    system = active_system(spec.drivetrain, design)
    progress("scipy RK45 (rtol 1e-6) on the numpy right-hand side ...")
    t0 = time.perf_counter()
    rk45 = reference_gearbox_accel(
        system, simulator, manoeuvre, result.time_s, method="RK45", rtol=1e-6, atol=1e-9, inputs="table"
    )
    out["scipy_rk45_ms"] = 1e3 * (time.perf_counter() - t0)
    out["speedup"] = out["scipy_rk45_ms"] / out["simulate_ms"]
    if reference:
        progress("scipy DOP853 (rtol 1e-10) reference, about a minute ...")
        dop = reference_gearbox_accel(system, simulator, manoeuvre, result.time_s, method="DOP853", rtol=1e-10)
        out["rel_error"] = float(np.linalg.norm(accel - dop) / np.linalg.norm(dop))
        out["scipy_rk45_rel_error"] = float(np.linalg.norm(rk45 - dop) / np.linalg.norm(dop))
    return out


def ensemble_figures(simulator, study, design, manoeuvre, repeats: int = 5, progress=print) -> dict:
    """A robust evaluation's simulations on the current thread count (one core in run()): the design and its
    [robustness] members (draws 16 if the study has none), each with its own excitation factor, in one
    lockstep batch (Simulator.run_ensemble), against the design alone; both models.  Times in ms; the
    ratio is the per-member cost over the lone design's (target ≤ 0.5)."""
    from pipeline.objectives.robust import RobustAEAR

    settings = study.robustness if study.robustness.draws >= 2 else dataclasses.replace(study.robustness, draws=16)
    members = [(design, 1.0), *RobustAEAR(None, settings).members(design)]
    designs, factors = [d for d, _ in members], [f for _, f in members]
    progress(f"a robust evaluation: {len(members)} members in lockstep against the design alone ...")
    simulator.run_ensemble(designs, manoeuvre, factors)
    lone = ensemble = np.inf
    for _ in range(repeats):  # alternated, so that both see the same load
        lone = min(lone, _best_time(lambda: simulator.run(design, manoeuvre), 1))
        ensemble = min(ensemble, _best_time(lambda: simulator.run_ensemble(designs, manoeuvre, factors), 1))
    per_member = ensemble / len(members)
    return {
        "ensemble_members": len(members),
        "ensemble_lone_ms": 1e3 * lone,
        "ensemble_ms": 1e3 * ensemble,
        "ensemble_ms_per_member": 1e3 * per_member,
        "ensemble_member_ratio": per_member / lone,
    }


def scoring_figures(
    repeats: int = 5, batch: int = 64, progress=print, simulator=None, spec=None, design=None, designs=None
) -> dict:
    """Cost of scoring (pipeline.scoring) against the simulation it scores, on the 8-s manoeuvre; times in ms.

    One design: simulating both models on one core against scoring them (both methods; "cold" builds the
    estimator's per-manoeuvre operator first, "warm" reuses it as an Evaluator does between trials).  A batch:
    ``batch`` designs on all cores against scoring them in one call.  scoring_fraction: the worst ratio of
    scoring to simulation time in a trial (warm, one design or a batch; target ≤ 0.1); scoring_fraction_cold the
    same for one design with the one-off build of the operator, paid once per manoeuvre.
    """
    from pipeline.scoring import ScoringSettings, estimator_for, score_simulation

    if simulator is None:
        study = load_study(FIRST_GEAR)
        simulator, spec = _simulator(study)
    design = design or load_design(PAPER_DESIGN)
    designs = designs or random_designs(batch)
    manoeuvre = spec.manoeuvre
    threads = numba.get_num_threads()
    progress(f"scoring against simulation, one design and a batch of {len(designs)} ...")
    numba.set_num_threads(1)
    try:
        one = simulator.run(design, manoeuvre)
        sim_one = _best_time(lambda: simulator.run(design, manoeuvre), repeats)
    finally:
        numba.set_num_threads(threads)
    t0 = time.perf_counter()
    many = simulator.run(designs, manoeuvre)
    sim_batch = time.perf_counter() - t0
    out: dict = {"scoring_simulate_one_ms": 1e3 * sim_one, f"scoring_simulate_batch_{threads}cores_ms": 1e3 * sim_batch}
    worst = cold_worst = 0.0
    for method in ("eq18_welch", "order_tracking"):  # B023: _best_time calls each lambda at once, in the iteration
        settings = ScoringSettings(method=method)
        cold = _best_time(lambda: score_simulation(one, settings, estimator_for(settings)), repeats)  # noqa: B023
        estimator = estimator_for(settings)
        score_simulation(one, settings, estimator)
        warm = _best_time(lambda: score_simulation(one, settings, estimator), repeats)  # noqa: B023
        in_batch = _best_time(lambda: score_simulation(many, settings, estimator), repeats)  # noqa: B023
        out[f"scoring_{method}_one_cold_ms"] = 1e3 * cold
        out[f"scoring_{method}_one_warm_ms"] = 1e3 * warm
        out[f"scoring_{method}_batch_ms"] = 1e3 * in_batch
        worst = max(worst, warm / sim_one, in_batch / sim_batch)
        cold_worst = max(cold_worst, cold / sim_one)
    out["scoring_fraction"] = worst
    out["scoring_fraction_cold"] = cold_worst
    return out
