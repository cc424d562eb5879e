"""High-accuracy reference: the same model through scipy's solve_ivp.

Used by the tests and the benchmark to check the fast integrator, never by
the pipeline itself.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from pipeline.manoeuvres.base import Manoeuvre
from pipeline.model.systems import GEARBOX, VibrationSystem
from pipeline.solvers.simulator import Simulator

#: Spacing of the input table of the "table" right-hand side, s.
TABLE_STEP_S = 1e-5


def _input_function(simulator: Simulator, manoeuvre: Manoeuvre, inputs: str):
    """u(t): exact (the manoeuvre evaluated at t) or linear interpolation in a 10 µs table.

    The table keeps the baseline's right-hand side as lean as a hand-written
    numpy one would be (its interpolation error is ~1e-5 relative).
    """
    if inputs == "exact":
        return lambda t: simulator.inputs(manoeuvre.flywheel(np.array([t])))[0]
    if inputs != "table":
        raise ValueError(f"inputs must be 'exact' or 'table', got {inputs!r}")
    grid = np.arange(0.0, manoeuvre.duration_s + 2 * TABLE_STEP_S, TABLE_STEP_S)
    table = simulator.inputs(manoeuvre.flywheel(grid))
    inv = 1.0 / TABLE_STEP_S
    last = grid.size - 2

    def at(t):
        k = min(int(t * inv), last)
        a = t * inv - k
        return (1.0 - a) * table[k] + a * table[k + 1]

    return at


def right_hand_side(system: VibrationSystem, simulator: Simulator, manoeuvre: Manoeuvre, inputs: str = "exact"):
    """ż = f(t, z) of the model in plain numpy."""
    n = system.n_dof
    inv_m = 1.0 / system.mass
    G, C, K = system.forcing, system.damping, system.stiffness
    Bnl = system.nonlinear_matrix()
    u_at = _input_function(simulator, manoeuvre, inputs)

    def rhs(t, z):
        x, v = z[:n], z[n:]
        force = G @ u_at(t) - C @ v - K @ x + Bnl @ system.nes_forces(x)
        return np.concatenate([v, inv_m * force])

    return rhs


def reference_gearbox_accel(
    system: VibrationSystem,
    simulator: Simulator,
    manoeuvre: Manoeuvre,
    time_s: np.ndarray,
    method: str = "DOP853",
    rtol: float = 1e-10,
    atol: float | None = None,
    inputs: str = "exact",
) -> np.ndarray:
    """Absolute gearbox-input acceleration θ̈3 at ``time_s`` from solve_ivp.

    Parameters
    ----------
    time_s : ndarray, (T,)
        Output times, s, rising from 0.
    method, rtol, atol
        solve_ivp's method and tolerances (atol default: rtol·1e-3).
    inputs : str
        "exact": the manoeuvre's inputs evaluated at each t; "table": interpolated in a 10 µs table.

    Returns
    -------
    ndarray, (T,)
        θ̈3, rad/s².
    """
    rhs = right_hand_side(system, simulator, manoeuvre, inputs)
    x0, v0 = system.quasi_static(*simulator.initial_loads(manoeuvre))
    z0 = np.concatenate([x0, v0])
    if atol is None:
        atol = rtol * 1e-3
    sol = solve_ivp(rhs, (0.0, float(time_s[-1])), z0, method=method, rtol=rtol, atol=atol, t_eval=time_s)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    n = system.n_dof
    acc = np.array([rhs(t, z)[n + GEARBOX] for t, z in zip(sol.t, sol.y.T)])
    phi_ddot = manoeuvre.flywheel(time_s).mean_accel_rad_s2
    return system.eta1 * acc + phi_ddot
