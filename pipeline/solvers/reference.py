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


def right_hand_side(system: VibrationSystem, simulator: Simulator, manoeuvre: Manoeuvre):
    """ż = f(t, z) in plain numpy, with the inputs evaluated exactly at t."""
    n = system.n_dof
    inv_m = 1.0 / system.mass
    G, C, K = system.forcing, system.damping, system.stiffness
    Bnl = system.nonlinear_matrix()

    def rhs(t, z):
        x, v = z[:n], z[n:]
        u = simulator.inputs(manoeuvre.flywheel(np.array([t])))[0]
        force = G @ u - C @ v - K @ x + Bnl @ system.nes_forces(x)
        return np.concatenate([v, inv_m * force])

    return rhs


def reference_gearbox_accel(system: VibrationSystem, simulator: Simulator, manoeuvre: Manoeuvre,
                            time_s: np.ndarray, method: str = "DOP853", rtol: float = 1e-10,
                            atol: float | None = None) -> np.ndarray:
    """Absolute gearbox-input acceleration θ̈3 at ``time_s`` from solve_ivp."""
    rhs = right_hand_side(system, simulator, manoeuvre)
    x0, v0 = system.quasi_static(*simulator.initial_loads(manoeuvre))
    z0 = np.concatenate([x0, v0])
    if atol is None:
        atol = rtol * 1e-3
    sol = solve_ivp(rhs, (0.0, float(time_s[-1])), z0, method=method, rtol=rtol, atol=atol,
                    t_eval=time_s)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    n = system.n_dof
    acc = np.array([rhs(t, z)[n + GEARBOX] for t, z in zip(sol.t, sol.y.T)])
    phi_ddot = manoeuvre.flywheel(time_s).mean_accel_rad_s2
    return system.eta1 * acc + phi_ddot
