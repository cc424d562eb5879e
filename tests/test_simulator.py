"""The batch simulator (public API only) against independent answers.

- scipy's solve_ivp (DOP853, rtol 1e-10) on the same equations, and the
  integrator's own order of convergence;
- the limit kn → ∞, where the active model must become the locked one;
- the energy balance E(T) − E(0) = input work − dissipation, which the
  integrator does not enforce;
- batch/single equivalence, blow-up handling and the quasi-static start.

Only the public API is used: Simulator.run / inputs, SimulationResult.accel,
ModelResponse.states / ok / reason / stop_time_s, the VibrationSystem fields.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from scipy.integrate import simpson

from pipeline.manoeuvres import EngineOrder
from pipeline.model.nes import NES, Design
from pipeline.model.systems import active_system, locked_system
from pipeline.solvers import Simulator
from pipeline.solvers.reference import reference_gearbox_accel

DT = 1.25e-4
FS = 2000.0
MODELS = ("locked", "active")


def rel_l2(a: np.ndarray, b: np.ndarray) -> float:
    """‖a − b‖ / ‖b‖."""
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def scaled(design: Design, factor: float) -> Design:
    return Design(tuple(NES(n.kn * factor, n.Jn_percent, n.cn) for n in design.nes), f"{design.name}x{factor:g}")


# -- convergence ----------------------------------------------------------------

#: Measured relative L2 errors against solve_ivp (DOP853, rtol 1e-10) at
#: dt = 1.25e-4 on the short run-up: locked 7.4e-9, active 1.3e-7, both at
#: the reference's own accuracy (the simulator's self-convergence puts its
#: error below that).  The bounds leave a factor of ~8-13.
ERROR_BOUND = {"locked": 1e-7, "active": 1e-6}


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_matches_scipy_reference(drivetrain, design, run_up, model):
    build = locked_system if model == "locked" else active_system
    system = build(drivetrain, design)
    sim = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS)
    result = sim.run(design, run_up, models=(model,))
    assert result.responses[model].ok[0]
    ref = reference_gearbox_accel(system, sim, run_up, result.time_s, method="DOP853", rtol=1e-10)
    assert np.all(np.isfinite(ref))
    err = rel_l2(result.accel(model)[0], ref)
    assert err < ERROR_BOUND[model], err
    # The NESs matter in this run, far beyond the integration error.
    if model == "active":
        locked = sim.run(design, run_up, models=("locked",)).accel("locked")[0]
        assert rel_l2(locked, ref) > 1e4 * err


#: Halvings whose finer difference is below this are left out of the order
#: estimate: the start-up and round-off floor of the differences is ~1e-10.
ORDER_FLOOR = 1e-9


@pytest.mark.parametrize("model", MODELS)
def test_self_convergence_order(drivetrain, design, run_up, model):
    """Halving dt divides the error by at least 2^11: the default scheme (12-point predictor,
    13-point corrector) converges at order 12 or more, which a mistake in its weights would break.

    On a 4000 -> 6000 rpm run-up (100-150 Hz firing frequency, where the
    step must resolve the engine order), dt = 1e-3 / 2^k, k = 0..5, the
    differences d_k = ‖a(dt_k) − a(dt_k+1)‖ / ‖a‖ shrink at the scheme's order;
    the order is read at the finest halving still well above the floor.
    Measured: ETDRK4 (first integrator) 3.97; exponential Adams with an order-k
    corrector (k points): k = 8: 7.1, k = 12: 11.0; with the (k+1)-point corrector
    formed from the prediction (the present one): order 8: 8.9, order 12 (the default): 12.0.
    Each run's output is at every step; all are compared on the 1 kHz samples.
    """
    fast = dataclasses.replace(run_up, start_rpm=4000.0, end_rpm=6000.0)
    steps = [1e-3 / 2**k for k in range(6)]
    # Output at every step (the locked model is stepped at the output interval), compared at 1 kHz.
    runs = [Simulator.from_options(drivetrain, dt_s=h, fs_hz=1.0 / h).run(design, fast, models=(model,)) for h in steps]
    assert all(r.responses[model].ok[0] for r in runs)
    a = [r.accel(model)[0][:: 2**k] for k, r in enumerate(runs)]
    scale = np.linalg.norm(a[-1])
    d = np.array([np.linalg.norm(a[k] - a[k + 1]) / scale for k in range(len(a) - 1)])
    assert np.all(np.diff(d) < 0), d
    resolved = [k for k in range(1, d.size) if d[k] >= ORDER_FLOOR]
    assert resolved, d
    k = max(resolved)
    order = np.log2(d[k - 1] / d[k])
    assert order > 11.0, (order, d)


# -- kn → ∞ ----------------------------------------------------------------------


def test_active_converges_to_locked_as_kn_grows(drivetrain, design, run_up):
    """A very stiff cubic NES turns with the clutch: the active model becomes the locked one.

    The NES's relative angle Δ shrinks like kn^(-1/3) (its spring carries its
    inertial load, kn Δ³ ≈ Jn θ̈2).  The stiff NES keeps a lightly damped,
    chaotic high-frequency rattle near Δ = 0 (where the cubic spring is soft), so
    the full-band acceleration difference falls only to ~1.5 % at kn × 1e6,
    while the band of the drivetrain's response to the engine order (< 150 Hz)
    and the gearbox shaft's vibration angle converge fast.  Measured
    (dt = 1.25e-4, kn × 1, 1e2, 1e4, 1e6):
      full band          4.4e-2, 2.8e-2, 1.8e-2, 1.4e-2
      < 150 Hz           4.2e-2, 2.1e-2, 2.1e-3, 8.1e-4
      gearbox angle      2.4e-3, 3.6e-4, 8.1e-5, 1.9e-5
      max |Δ| per ×100 in kn shrinks ×5.1, 5.3, 5.0 (NES1), ×5.4, 5.0, 4.9 (NES2)
    (kn × 1e8 exceeds the explicit treatment's stability at this dt and is
    flagged, and so does kn × 1e6 at the default order 12; the chaotic rattle makes the full-band figures vary by ~10 %
    with dt.)
    """
    factors = (1.0, 1e2, 1e4, 1e6)
    designs = [scaled(design, f) for f in factors]
    # kn × 1e6 (1e12 N·m/rad³) needs the larger stability region of order 8 at this dt.
    result = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS, order=8).run(designs, run_up, keep_states=True)
    active, locked = result.responses["active"], result.responses["locked"]
    assert active.ok.all() and locked.ok.all(), [active.reason(i) for i in range(len(designs))]

    A, L = result.accel("active"), result.accel("locked")
    full = np.array([rel_l2(A[i], L[i]) for i in range(len(designs))])

    freq = np.fft.rfftfreq(A.shape[1], 1.0 / FS)

    def low_pass(x):
        X = np.fft.rfft(x)
        X[freq > 150.0] = 0.0
        return np.fft.irfft(X, x.size)

    band = np.array([rel_l2(low_pass(A[i]), low_pass(L[i])) for i in range(len(designs))])

    # Vibration angle of the gearbox shaft, active vs locked.
    n = active.systems[0].n_dof
    angle = np.array([rel_l2(active.states[i][:, 1], locked.states[i][:, 1]) for i in range(len(designs))])

    assert full[0] > 0.03, "the paper's NESs should visibly change the response"
    assert np.all(np.diff(full) < 0), full
    assert full[-1] < 3e-2 and full[-1] < 0.5 * full[0], full
    assert np.all(np.diff(band) < 0), band
    assert band[-1] < 3e-3 and band[-1] < 0.05 * band[0], band
    assert np.all(angle[1:] < angle[:-1] / 3), angle
    assert angle[-1] < 1e-4, angle

    travel = np.array(
        [np.abs(active.states[i][:, 7:n] - active.states[i][:, [0]]).max(axis=0) for i in range(len(designs))]
    )  # (designs, NESs)
    shrink = travel[:-1] / travel[1:]
    expected = 100.0 ** (1.0 / 3.0)  # 4.64 for kn × 100
    assert np.all((shrink > 0.75 * expected) & (shrink < 1.5 * expected)), shrink


# -- energy balance -------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_energy_balance(drivetrain, design, run_up, model):
    """E(T) − E(0) = ∫ẋᵀG u dt − ∫ẋᵀCẋ dt along the computed trajectory.

    E = ½ẋᵀMẋ + ½xᵀKx + Σ ¼ kn Δ⁴ in vibration coordinates; the input work is
    split into the flywheel coupling (f1 on the clutch), the inertial load of
    the run-up (−M r φ̈) and the road load (τ on the tyres).  Integrated with
    Simpson's rule on every step (fs = 1/dt).  Measured: works (J) flywheel
    5.19, inertial 1.27, road 0.057, dissipated 5.16 (locked); residual
    8e-12 (locked), 2e-12 (active) of the energy throughput Σ|W| (trapezoid
    rule: ~1e-7, the quadrature's own error).
    """
    dt = 6.25e-5
    sim = Simulator.from_options(drivetrain, dt_s=dt, fs_hz=1.0 / dt)
    result = sim.run(design, run_up, models=(model,), keep_states=True)
    response = result.responses[model]
    assert response.ok[0]
    s = response.systems[0]
    n = s.n_dof
    z = response.states[0]
    x, v = z[:, :n], z[:, n:]
    t = result.time_s
    u = sim.inputs(run_up.flywheel(t))  # [f1, φ̈, τ]

    M, K, C = s.mass, s.stiffness, s.damping
    delta = x[:, [0]] - x[:, s.nes_dofs]
    kinetic = 0.5 * np.einsum("ti,i,ti->t", v, M, v)
    potential = 0.5 * np.einsum("ti,ij,tj->t", x, K, x) + 0.25 * np.sum(s.kn * delta**4, axis=1)
    energy = kinetic + potential

    p_flywheel = u[:, 0] * v[:, 0]
    p_inertial = -u[:, 1] * (v @ (M * s.rigid))
    p_road = u[:, 2] * (v[:, 5] + v[:, 6])
    p_dissipated = np.einsum("ti,ij,tj->t", v, C, v)
    assert p_dissipated.min() > -1e-12 * p_dissipated.max()

    w = {
        name: simpson(p, x=t)
        for name, p in (
            ("flywheel", p_flywheel),
            ("inertial", p_inertial),
            ("road", p_road),
            ("dissipated", p_dissipated),
        )
    }
    throughput = sum(abs(val) for val in w.values())
    residual = (energy[-1] - energy[0]) - (w["flywheel"] + w["inertial"] + w["road"] - w["dissipated"])
    # Every term is exercised: none is negligible in this run.
    assert min(abs(val) for val in w.values()) > 2e-3 * throughput, w
    assert abs(residual) < 1e-6 * throughput, (residual, w)

    # The model's own energy helpers agree with the hand computation.
    np.testing.assert_allclose(s.kinetic_energy(v), kinetic, rtol=1e-12)
    np.testing.assert_allclose(s.potential_energy(x), potential, rtol=1e-12)
    np.testing.assert_allclose(s.dissipation_power(v), p_dissipated, rtol=1e-9, atol=1e-12 * p_dissipated.max())


# -- batch, blow-up, quasi-static start --------------------------------------------


def test_batch_equals_single(drivetrain, design, run_up):
    designs = [
        design,
        Design((NES(2e5, 4.0, 0.01), NES(3e6, 7.0, 0.002)), "b"),
        Design((NES(5e3, 2.0, 0.0), NES(1e7, 12.0, 0.05)), "c"),
    ]
    sim = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS)
    batch = sim.run(designs, run_up)
    for i, d in enumerate(designs):
        single = sim.run(d, run_up)
        for model in MODELS:
            a, b = batch.accel(model)[i], single.accel(model)[0]
            assert np.all(np.isfinite(a))
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
    # ... and the designs really differ.
    assert rel_l2(batch.accel("active")[1], batch.accel("active")[0]) > 1e-3


def test_result_does_not_depend_on_group_lane_or_batch(drivetrain, design, run_up):
    """Bitwise: a design alone, in lockstep groups of every width at every lane, on 1 or 2 threads, and as an
    excitation member of an ensemble, gives the same gearbox acceleration."""
    import numba

    b = Design((NES(2e5, 4.0, 0.01), NES(3e6, 7.0, 0.002)), "b")
    c = Design((NES(5e3, 2.0, 0.0), NES(1e7, 12.0, 0.05)), "c")
    sim = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS)
    alone = sim.run(design, run_up)
    batches = [
        [b, design, c],
        [c, b, b, design],
        [b] * 5 + [design] + [c] * 3,
        [c] * 8 + [design],
        [b, c, c, b, design, c, b],
        [b] * 10 + [design] + [c] * 6,
    ]
    # on one thread / two: 9 and 7 in a group of 16 filled with copies / lone; 17 = 16 + 1 on both; 3 and 4 lone
    threads = numba.get_num_threads()
    try:
        for n_threads in sorted({1, threads}):
            numba.set_num_threads(n_threads)
            for batch in batches:
                result = sim.run(batch, run_up)
                for model in MODELS:
                    assert np.array_equal(result.accel(model)[batch.index(design)], alone.accel(model)[0])
    finally:
        numba.set_num_threads(threads)
    scaled_alone = sim.run(design, run_up.scaled(1.15))
    members = sim.run_ensemble([b, design, design, c], run_up, [0.9, 1.15, 1.0, 1.2])
    for model in MODELS:
        assert np.array_equal(members.accel(model)[1], scaled_alone.accel(model)[0])
        assert np.array_equal(members.accel(model)[2], alone.accel(model)[0])
    assert not np.array_equal(members.accel("active")[1], members.accel("active")[2])


def test_shared_locked_model_is_the_direct_run_scaled_and_batch_independent(drivetrain, design, run_up):
    """run_ensemble(share_locked=True): members differing in kn, cn or excitation share one locked system;
    each member's locked response equals its own direct run to rounding (the locked model is linear in the
    oscillation), is bitwise R1 at factor 1, and is bitwise the same whatever else is in the batch."""
    kn_only = Design(tuple(NES(n.kn * 1.3, n.Jn_percent, n.cn * 0.7) for n in design.nes), "kn and cn")
    other = Design((NES(2e5, 4.0, 0.01), NES(3e6, 7.0, 0.002)), "other inertia")
    sim = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS)
    members = [design, kn_only, design, other, kn_only]
    factors = [1.0, 0.8, 1.2, 1.1, 1.0]
    shared = sim.run_ensemble(members, run_up, factors, share_locked=True)
    direct = sim.run_ensemble(members, run_up, factors)
    for i in range(len(members)):
        a, b = shared.accel("locked")[i], direct.accel("locked")[i]
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
        assert np.array_equal(shared.accel("active")[i], direct.accel("active")[i])
    assert np.array_equal(shared.accel("locked")[0], direct.accel("locked")[0])  # f = 1: R1 itself
    assert np.array_equal(shared.accel("locked")[4], shared.accel("locked")[0])  # kn, cn: same system
    assert not np.array_equal(shared.accel("locked")[3], shared.accel("locked")[0])  # Jn: another system
    for i, (d, f) in enumerate(zip(members, factors)):
        alone = sim.run_ensemble([d], run_up, [f], models=("locked",), share_locked=True)
        assert np.array_equal(alone.accel("locked")[0], shared.accel("locked")[i])
    assert shared.responses["locked"].ok.all()


def test_blow_up_is_flagged_without_poisoning_valid_samples(drivetrain, design, run_up):
    absurd = Design((NES(1e14, 0.01, 0.001), NES(1e14, 0.01, 0.001)), "absurd")
    sim = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS)
    result = sim.run([design, absurd], run_up)  # its cost: benchmarks/bench_blow_up.py

    active = result.responses["active"]
    assert active.ok[0] and not active.ok[1]
    reason = active.reason(1)
    stop = float(active.stop_time_s[1])
    match = re.search(r"t = ([0-9.]+) s", reason)
    assert match, reason
    assert float(match.group(1)) == pytest.approx(stop, abs=1e-4)
    assert 0.0 <= stop < 0.5 * run_up.duration_s  # caught early, not at the end of the run

    t = result.time_s
    acc = result.accel("active")[1]
    valid = t < stop - 1e-12  # stop_time_s is the sample where the failure was seen
    assert valid.sum() >= 1
    assert np.all(np.isfinite(acc[valid])), "NaN leaked into samples before the stop"
    assert np.all(np.isnan(acc[~valid])), "samples from the stop on must be NaN"
    # The blown-up design does not disturb its neighbour in the batch, nor the locked model.
    alone = sim.run(design, run_up)
    np.testing.assert_array_equal(result.accel("active")[0], alone.accel("active")[0])
    assert result.responses["locked"].ok.all()
    assert np.all(np.isfinite(result.accel("locked")))


def test_quasi_static_start(drivetrain, design, run_up):
    """Without engine orders the run starts and stays at the quasi-static windup.

    The gearbox input shaft then turns with the flywheel: θ̈3 = φ̈.  The only
    departures are the slow growth of the road load with speed (K⁻¹G ü, ~7e-4
    rad/s²) and the 1-Hz ringing it starts; measured max |θ̈3 − φ̈| = 1.2e-5 φ̈.
    A start from rest (x = 0) would ring the 1-2 Hz modes at ~5 rad/s².
    """
    quiet = dataclasses.replace(run_up, orders=tuple(EngineOrder(o.order, 0.0) for o in run_up.orders))
    sim = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS)
    result = sim.run(design, quiet, keep_states=True)
    phi_ddot = quiet.flywheel(result.time_s).mean_accel_rad_s2
    assert phi_ddot[0] == pytest.approx(1000 * 2 * np.pi / 60)
    for model in MODELS:
        assert result.responses[model].ok[0]
        dev = np.abs(result.accel(model)[0] - phi_ddot)
        assert dev.max() < 5e-5 * phi_ddot.max(), (model, dev.max())

    # The locked windup follows the static solution K x = G u(t) throughout.
    s = result.responses["locked"].systems[0]
    x = result.responses["locked"].states[0][:, : s.n_dof]
    u = sim.inputs(quiet.flywheel(result.time_s))
    x_static = np.linalg.solve(s.stiffness, s.forcing @ u.T).T
    np.testing.assert_allclose(x, x_static, rtol=0, atol=1e-3 * np.abs(x_static).max())
    per_dof = np.abs(x - x_static).max(axis=0) / np.abs(x_static).max(axis=0)
    assert per_dof.max() < 1e-3, per_dof


# -- the corrector's weights ---------------------------------------------------------


def test_corrector_from_prediction_is_exact_for_polynomial_inputs():
    """η' = λη + F(t) over one step, F a polynomial of degree k: the k-point predictor plus γ times the
    new value's surprise (discretise.py) equals the exact step, against scipy.integrate.quad."""
    from scipy.integrate import quad

    from pipeline.solvers.discretise import _adams_tables, _gauss

    order, h = 6, 0.01
    lam = np.array([-300.0, -2.0 + 900.0j, 0.0])
    z = h * lam
    basis, omega, alpha = _adams_tables(order)
    theta, _ = _gauss()
    kernel = np.exp(np.outer(1.0 - theta, z))
    coeffs = np.random.default_rng(1).normal(size=order + 1)  # degree `order` in θ = (t − t_n)/h

    def F(th):
        return np.polyval(coeffs, th)

    history = F(-np.arange(order, dtype=float))  # F_n, F_{n-1}, …
    predicted = h * (basis[order - 1] @ kernel).T @ history
    corrected = predicted + h * (omega[order - 1] @ kernel) * (F(1.0) - alpha[order - 1] @ history)
    for q, zq in enumerate(z):
        re = quad(lambda th: (np.exp((1 - th) * zq) * F(th)).real, 0, 1, epsabs=1e-14, epsrel=1e-13)[0]
        im = quad(lambda th: (np.exp((1 - th) * zq) * F(th)).imag, 0, 1, epsabs=1e-14, epsrel=1e-13)[0]
        exact = h * (re + 1j * im)
        assert abs(corrected[q] - exact) <= 1e-11 * abs(exact), (q, corrected[q], exact)
        assert abs(predicted[q] - exact) > 1e-6 * abs(exact)  # the predictor alone is not exact
    # the extrapolation weights reproduce polynomials of degree < k
    assert np.isclose(alpha[order - 1] @ np.polyval(coeffs[1:], -np.arange(order)), np.polyval(coeffs[1:], 1.0))


@pytest.mark.parametrize("gap", [1e-4, 1e-8, 4e-10, 2e-10, 1e-10, 1e-11, 0.0])
def test_nearly_defective_linear_part_is_refused_by_the_2_norm_condition_number(gap):
    """Two eigenvalues ``gap`` apart with nearly parallel eigenvectors: the modal basis is refused exactly when
    numpy's 2-norm condition number of the eigenvectors exceeds MAX_CONDITION (4e-10 and 2e-10 pass only by
    that number, their 1-norm bound being above it; 1e-10 is just beyond it)."""
    from pipeline.solvers.discretise import MAX_CONDITION, DiscretisationError, _modal_basis

    A = np.diag([-1.0, -1.0 - gap, -5.0])
    A[0, 1] = 1.0
    cond = np.linalg.cond(np.linalg.eig(A)[1])
    if cond > MAX_CONDITION:
        with pytest.raises(DiscretisationError, match="nearly defective"):
            _modal_basis(A)
    else:
        _, reconstruct, project = _modal_basis(A)
        assert np.allclose(project @ reconstruct, np.eye(3))


def test_stiff_nes_at_full_throttle_runs_or_is_flagged(design):
    """The stability figures of docs/model-and-solver.md: on the 3rd-gear full-throttle run-up (first 4 s),
    Table 2's NESs with kn × 1e4 run at the shipped order 12 and 1/6000 s; kn × 1e5 is flagged there (never
    silent NaNs) and runs at order 8 and 1e-4 s."""
    from pipeline.benchmark import THIRD_GEAR, _simulator
    from pipeline.config import load_study

    simulator, spec = _simulator(load_study(THIRD_GEAR))
    manoeuvre = dataclasses.replace(spec.manoeuvre, duration_s=4.0)
    shipped = Simulator(spec.drivetrain, simulator.settings)
    robust = Simulator.from_options(spec.drivetrain, dt_s=1e-4, fs_hz=simulator.fs_hz, order=8)
    x1e4, x1e5 = scaled(design, 1e4), scaled(design, 1e5)
    ok = shipped.run([x1e4], manoeuvre, models=("active",)).responses["active"]
    assert ok.ok[0], ok.reason(0)
    assert np.all(np.isfinite(ok.gearbox_input_accel_rad_s2))
    flagged = shipped.run([x1e5], manoeuvre, models=("active",)).responses["active"]
    assert not flagged.ok[0] and flagged.stop_time_s[0] < manoeuvre.duration_s
    robust_run = robust.run([x1e5], manoeuvre, models=("active",)).responses["active"]
    assert robust_run.ok[0], robust_run.reason(0)


def test_exchanging_the_nes_leaves_the_response_unchanged(drivetrain, design, run_up):
    """Both NESs sit on the clutch disc (Eq. 9-14): the design with its NESs exchanged is the same drivetrain, so
    the gearbox input shaft's acceleration is the same (what lets the surrogate learn from each design twice)."""
    exchanged = Design(tuple(reversed(design.nes)), "exchanged")
    assert exchanged.nes[0] != design.nes[0]
    sim = Simulator.from_options(drivetrain, dt_s=DT, fs_hz=FS)
    first, second = design.nes
    kn_only = Design((NES(second.kn, first.Jn_percent, first.cn), NES(first.kn, second.Jn_percent, second.cn)), "kn")
    ours, theirs, other = (
        sim.run(d, run_up, models=("active",)).accel("active")[0] for d in (design, exchanged, kn_only)
    )
    assert rel_l2(theirs, ours) < 1e-8  # round-off (the sums run in another order), far below the solver's error
    assert rel_l2(other, ours) > 1e-3  # exchanging the stiffnesses alone is another drivetrain


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_group_plan_takes_the_least_estimated_time(threads):
    """Every system in exactly one group, at most one group filled with copies, and no decomposition into groups
    of the lane widths (brute force) with a shorter estimated time on ``threads`` threads."""
    import itertools

    from pipeline.solvers.simulator import GROUP_COST, LANE_WIDTHS, group_plan

    def makespan(widths):  # the widest first, each on the least loaded thread
        loads = [0.0] * threads
        for w in sorted(widths, reverse=True):
            loads[loads.index(min(loads))] += GROUP_COST[w]
        return max(loads)

    for n in range(1, 60):
        plan = group_plan(n, threads)
        widths = [w for w, groups, _ in plan for _ in range(groups)]
        assert sum(count for _, _, count in plan) == n
        assert all((groups - 1) * w < count <= groups * w for w, groups, count in plan)
        assert sum(widths) - n < max(widths)  # at most one group's worth of copies
        best = min(
            makespan(c)
            for k in range(1, n + 1)
            for c in itertools.combinations_with_replacement(LANE_WIDTHS, k)
            if n <= sum(c) < n + max(c)
        )
        assert makespan(widths) == pytest.approx(best), (n, plan)


def test_output_motion_is_the_motion_a_run_is_scored_on(drivetrain, design, run_up):
    """What `check_scoring` builds the scoring operator on, without simulating: a run's own flywheel motion."""
    simulator = Simulator(drivetrain)
    motion = simulator.output_motion(run_up)
    result = simulator.run(design, run_up, models=("locked",))
    for name in dataclasses.fields(motion):
        np.testing.assert_array_equal(getattr(motion, name.name), getattr(result.flywheel, name.name))
