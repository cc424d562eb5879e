"""Batch simulator of the locked and active NES drivetrains over a manoeuvre."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.manoeuvres.base import FlywheelMotion, Manoeuvre
from pipeline.model.drivetrain import Drivetrain
from pipeline.model.nes import Design
from pipeline.model.systems import GEARBOX, VibrationSystem, active_system, locked_system
from pipeline.solvers import kernels
from pipeline.solvers.discretise import discretise

MODELS = ("locked", "active")
STATUS_TEXT = {kernels.OK: "ok", kernels.NON_FINITE: "non-finite state", kernels.DIVERGED: "NES travel limit exceeded"}


class SimulationError(RuntimeError):
    """A simulation could not be carried out as asked."""


@dataclass
class ModelResponse:
    """Response of one model (locked or active) for a batch of D designs."""

    systems: list[VibrationSystem]
    gearbox_input_accel_rad_s2: np.ndarray  # (D, T): absolute θ̈3
    status: np.ndarray  # (D,) kernels status codes
    stop_time_s: np.ndarray  # (D,) time of the last valid sample
    states: np.ndarray | None = None  # (D, T, 2n): [x, ẋ] about the rigid rotation

    @property
    def ok(self) -> np.ndarray:
        return self.status == kernels.OK

    def reason(self, d: int) -> str:
        text = STATUS_TEXT[int(self.status[d])]
        return text if self.ok[d] else f"{text} at t = {self.stop_time_s[d]:.4f} s"


@dataclass
class SimulationResult:
    """Output samples of a batch run (time base shared by all designs)."""

    designs: list[Design]
    manoeuvre: Manoeuvre
    flywheel: FlywheelMotion
    responses: dict[str, ModelResponse] = field(default_factory=dict)

    @property
    def time_s(self) -> np.ndarray:
        return self.flywheel.time_s

    @property
    def fs_hz(self) -> float:
        return 1.0 / (self.time_s[1] - self.time_s[0])

    def accel(self, model: str) -> np.ndarray:
        return self.responses[model].gearbox_input_accel_rad_s2


class Simulator:
    """Integrates the drivetrain with ETDRK4 at a fixed step, exact in its linear part.

    dt_s: integration step (s); fs_hz: output sampling rate (Hz), a whole
    fraction of 1/dt_s; nes_travel_limit_rad: a design whose NES-clutch
    relative angle exceeds it is stopped and flagged as diverged.
    """

    def __init__(self, drivetrain: Drivetrain, dt_s: float = 2.5e-4, fs_hz: float = 2000.0,
                 nes_travel_limit_rad: float = np.pi):
        if not (dt_s > 0 and fs_hz > 0):
            raise ValueError("dt_s and fs_hz must be positive")
        decimation = 1.0 / (fs_hz * dt_s)
        if abs(decimation - round(decimation)) > 1e-9 or round(decimation) < 1:
            raise ValueError(f"1/(fs_hz·dt_s) must be a whole number ≥ 1, got {decimation:g}")
        if not nes_travel_limit_rad > 0:
            raise ValueError("nes_travel_limit_rad must be positive")
        self.drivetrain = drivetrain
        self.dt_s = float(dt_s)
        self.decimation = int(round(decimation))
        self.fs_hz = float(fs_hz)
        self.nes_travel_limit_rad = float(nes_travel_limit_rad)

    def inputs(self, flywheel: FlywheelMotion) -> np.ndarray:
        """u(t) = [f1, φ̈, τ] of the model at the flywheel's sample times."""
        dt = self.drivetrain
        f1 = dt.k1 * flywheel.oscillation_rad + dt.c1 * flywheel.oscillation_rate_rad_s
        speed = flywheel.mean_speed_rad_s * dt.rigid_body_vector()[-1] * dt.road_load.rw
        tau = dt.road_load.tyre_torque(speed)
        return np.column_stack([f1, flywheel.mean_accel_rad_s2, tau])

    def initial_loads(self, manoeuvre: Manoeuvre) -> tuple[np.ndarray, np.ndarray]:
        """u(0) and u̇(0) for the quasi-static start (u̇ by a 1 µs forward difference)."""
        eps = 1e-6
        u = self.inputs(manoeuvre.flywheel(np.array([0.0, eps])))
        return u[0], (u[1] - u[0]) / eps

    def run(self, designs, manoeuvre: Manoeuvre, models=MODELS, keep_states: bool = False) -> SimulationResult:
        """Simulate each design (a Design or a list of them) with each model."""
        designs = [designs] if isinstance(designs, Design) else list(designs)
        if not designs:
            raise SimulationError("no design to simulate")
        n_out = int(np.floor(manoeuvre.duration_s * self.fs_hz + 1e-9)) + 1
        n_steps = (n_out - 1) * self.decimation
        t_half = np.arange(2 * n_steps + 1) * (0.5 * self.dt_s)
        flywheel_half = manoeuvre.flywheel(t_half)
        u_half = np.ascontiguousarray(self.inputs(flywheel_half))
        idx = np.arange(n_out) * 2 * self.decimation
        flywheel = FlywheelMotion(*(getattr(flywheel_half, f)[idx] for f in FlywheelMotion.__dataclass_fields__))
        loads0 = self.initial_loads(manoeuvre)
        result = SimulationResult(designs, manoeuvre, flywheel)
        for model in models:
            if model not in MODELS:
                raise SimulationError(f"unknown model {model!r}: expected one of {', '.join(MODELS)}")
            build = locked_system if model == "locked" else active_system
            systems = [build(self.drivetrain, d) for d in designs]
            result.responses[model] = self._integrate(systems, u_half, loads0, flywheel, keep_states)
        return result

    def _integrate(self, systems, u_half, loads0, flywheel, keep_states) -> ModelResponse:
        n_nes = {s.kn.size for s in systems}
        if len(n_nes) != 1:
            raise SimulationError("all designs of a batch must have the same number of NESs")
        cache: dict[tuple, object] = {}
        discs = []
        for s in systems:
            key = (s.kind, s.mass.tobytes(), s.damping.tobytes())
            if key not in cache:
                cache[key] = discretise(s, self.dt_s)
            discs.append(cache[key])
        stack = {name: np.ascontiguousarray(np.stack([getattr(d, name) for d in discs]))
                 for name in ("E", "Eh", "P1h", "Q1", "Q2", "Q3", "A_acc", "B_acc")}
        D, s2 = len(systems), stack["E"].shape[1]
        z0 = np.empty((D, s2))
        for i, s in enumerate(systems):
            x0, v0 = s.quasi_static(*loads0)
            z0[i] = np.concatenate([x0, v0])
        kn = np.ascontiguousarray(np.stack([s.kn for s in systems]))
        nes_dofs = systems[0].nes_dofs.astype(np.int64)
        n_out = flywheel.time_s.size
        acc = np.empty((D, n_out))
        states = np.empty((D, n_out, s2) if keep_states else (D, 1, 1))
        status = np.empty(D, dtype=np.int64)
        stop = np.empty(D, dtype=np.int64)
        kernels.integrate_batch(stack["E"], stack["Eh"], stack["P1h"], stack["Q1"], stack["Q2"], stack["Q3"],
                                stack["A_acc"], stack["B_acc"], kn, nes_dofs, u_half, z0, self.decimation,
                                self.nes_travel_limit_rad, acc, states, keep_states, status, stop)
        eta1 = systems[0].eta1
        gearbox = eta1 * acc + flywheel.mean_accel_rad_s2  # θ̈3 = η1·ẍ4 + φ̈ (η1·r4 = 1)
        stop_time = flywheel.time_s[np.clip(stop - 1, 0, n_out - 1)]
        return ModelResponse(systems, gearbox, status, stop_time, states if keep_states else None)
