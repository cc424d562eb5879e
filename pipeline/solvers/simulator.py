"""Batch simulator of the locked and active NES drivetrains over a manoeuvre."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.manoeuvres.base import FlywheelMotion, Manoeuvre
from pipeline.model.drivetrain import Drivetrain
from pipeline.model.nes import Design
from pipeline.model.systems import VibrationSystem, active_system, locked_system
from pipeline.solvers import kernels
from pipeline.solvers.discretise import DiscretisationError, ModalDiscretisation, discretise, extrapolation_weights
from pipeline.solvers.settings import SolverSettings

MODELS = ("locked", "active")
INPUT_CACHE_SIZE = 64  # manoeuvres whose step inputs a simulator keeps (a robust study's excitation members)
STATUS_TEXT = {kernels.OK: "ok", kernels.NON_FINITE: "non-finite state", kernels.DIVERGED: "NES travel limit exceeded"}


class SimulationError(RuntimeError):
    """A simulation could not be carried out as asked."""


@dataclass
class ModelResponse:
    """Response of one model (locked or active) for a batch of D designs."""

    systems: list[VibrationSystem]
    gearbox_input_accel_rad_s2: np.ndarray  # (D, T): absolute θ̈3
    status: np.ndarray  # (D,) kernels status codes
    stop_time_s: np.ndarray  # (D,) time of the sample where a failed run was stopped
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


def input_surprise(u: np.ndarray, order: int) -> np.ndarray:
    """du[n] = u[n+1] − Σj αj u[n−j]: each new input less its extrapolation from the last
    min(n + 1, order) values (the corrector's input term, see discretise.py), for every step n."""
    du = u[1:].copy()
    for n in range(min(order - 1, len(du))):  # the first steps, while the order grows
        du[n] -= extrapolation_weights(n + 1) @ u[n::-1]
    alpha = extrapolation_weights(order)
    for j, a in enumerate(alpha):
        du[order - 1:] -= a * u[order - 1 - j: len(u) - 1 - j]
    return du


class Simulator:
    """Integrates the drivetrain at a fixed step, exactly in its linear modal part.

    The scheme (see discretise.py and kernels.py) is an exponential
    Adams predictor-corrector in the modal coordinates of each model's linear
    part: ``order`` points in the predictor, one more in the corrector, so
    that it converges at order ``order`` + 1 (12.0 measured for the default
    12).  dt_s: integration step of the active model (s); the locked model,
    linear, is stepped at the output interval 1/fs_hz, which must be a whole
    multiple of dt_s; nes_travel_limit_rad: a design whose NES-clutch
    relative angle exceeds it is stopped and flagged as diverged.
    """

    def __init__(self, drivetrain: Drivetrain, settings: SolverSettings | None = None):
        settings = settings or SolverSettings()
        self.settings = settings
        self.drivetrain = drivetrain
        self.order = settings.order
        self.dt_s = settings.dt_s
        self.decimation = settings.decimation
        self.fs_hz = settings.fs_hz
        self.nes_travel_limit_rad = settings.nes_travel_limit_rad
        self._inputs_cache: dict[int, tuple[Manoeuvre, FlywheelMotion, dict]] = {}

    @classmethod
    def from_options(cls, drivetrain: Drivetrain, **options) -> "Simulator":
        """A simulator with some SolverSettings changed from their defaults (dt_s, fs_hz, order, ...)."""
        return cls(drivetrain, SolverSettings(**options))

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

    def _step_inputs(self, manoeuvre: Manoeuvre, n_out: int) -> tuple[FlywheelMotion, dict]:
        """The flywheel motion at the output samples and, per model, the inputs at its steps, their
        surprises (input_surprise) and its step (s); cached per manoeuvre."""
        cached = self._inputs_cache.get(id(manoeuvre))
        if cached is not None and cached[0] is manoeuvre:
            return cached[1], cached[2]
        n_steps = (n_out - 1) * self.decimation
        at_steps = manoeuvre.flywheel(np.arange(n_steps + 1) * self.dt_s)
        u = np.ascontiguousarray(self.inputs(at_steps))
        idx = np.arange(n_out) * self.decimation
        flywheel = FlywheelMotion(*(getattr(at_steps, f)[idx] for f in FlywheelMotion.__dataclass_fields__))
        locked = np.ascontiguousarray(u[:: self.decimation])  # linear: stepped exactly at the output interval
        grids = {"active": (u, input_surprise(u, self.order), self.dt_s, self.decimation),
                 "locked": (locked, input_surprise(locked, self.order), 1.0 / self.fs_hz, 1)}
        if len(self._inputs_cache) >= INPUT_CACHE_SIZE:
            self._inputs_cache.pop(next(iter(self._inputs_cache)))
        self._inputs_cache[id(manoeuvre)] = (manoeuvre, flywheel, grids)
        return flywheel, grids

    def run(self, designs, manoeuvre: Manoeuvre, models=MODELS, keep_states: bool = False) -> SimulationResult:
        """Simulate each design (a Design or a list of them) with each model."""
        designs = [designs] if isinstance(designs, Design) else list(designs)
        if not designs:
            raise SimulationError("no design to simulate")
        n_out = int(np.floor(manoeuvre.duration_s * self.fs_hz + 1e-9)) + 1
        flywheel, grids = self._step_inputs(manoeuvre, n_out)
        loads0 = self.initial_loads(manoeuvre)
        result = SimulationResult(designs, manoeuvre, flywheel)
        for model in models:
            if model not in MODELS:
                raise SimulationError(f"unknown model {model!r}: expected one of {', '.join(MODELS)}")
            build = locked_system if model == "locked" else active_system
            systems = [build(self.drivetrain, d) for d in designs]
            result.responses[model] = self._integrate(systems, *grids[model], loads0, flywheel, keep_states)
        return result

    def _integrate(self, systems, u, du, step_s, decimation, loads0, flywheel, keep_states) -> ModelResponse:
        n_nes = {s.kn.size for s in systems}
        if len(n_nes) != 1:
            raise SimulationError("all designs of a batch must have the same number of NESs")
        cache: dict[tuple, ModalDiscretisation] = {}
        discs = []
        for s in systems:
            key = (s.kind, s.mass.tobytes(), s.damping.tobytes())
            if key not in cache:
                try:
                    cache[key] = discretise(s, step_s, self.order)
                except DiscretisationError as exc:
                    raise SimulationError(str(exc)) from None
            discs.append(cache[key])
        if len({d.propagator.size for d in discs}) != 1:
            raise SimulationError("the designs of a batch have different modal structures; simulate them apart")
        def stacked(name, transpose=False):
            arrays = [getattr(d, name).T if transpose else getattr(d, name) for d in discs]
            return np.ascontiguousarray(np.stack(arrays))

        def split(name, transpose=False):
            a = stacked(name, transpose)
            return np.ascontiguousarray(a.real), np.ascontiguousarray(a.imag)

        D = len(systems)
        eta0 = np.stack([d.project @ np.concatenate(s.quasi_static(*loads0)) for s, d in zip(systems, discs)])
        kn = np.ascontiguousarray(np.stack([s.kn for s in systems]))
        n_out = flywheel.time_s.size
        s2 = 2 * systems[0].n_dof
        acc = np.empty((D, n_out))
        states = np.empty((D, n_out, s2) if keep_states else (D, 1, 1))
        status = np.empty(D, dtype=np.int64)
        stop = np.empty(D, dtype=np.int64)
        kernels.integrate_batch(*split("propagator"), *split("predictor"), *split("corrector"),
                                stacked("extrapolation"),
                                *split("input_modal", transpose=True), *split("nes_rows"), kn,
                                *split("accel_row"), stacked("accel_input"), *split("reconstruct"),
                                np.ascontiguousarray(eta0.real), np.ascontiguousarray(eta0.imag), u, du,
                                decimation, self.nes_travel_limit_rad, acc, states, keep_states, status, stop)
        eta1 = systems[0].eta1
        gearbox = eta1 * acc + flywheel.mean_accel_rad_s2  # θ̈3 = η1·ẍ4 + φ̈ (η1·r4 = 1)
        stop_time = flywheel.time_s[np.clip(stop, 0, n_out - 1)]  # where the failure was seen
        return ModelResponse(systems, gearbox, status, stop_time, states if keep_states else None)
