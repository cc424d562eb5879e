"""Batch simulator of the locked and active NES drivetrains over a manoeuvre."""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass, field

import numba
import numpy as np

from pipeline.manoeuvres.base import FlywheelMotion, Manoeuvre, ScaledExcitation
from pipeline.model.drivetrain import Drivetrain
from pipeline.model.nes import Design
from pipeline.model.systems import VibrationSystem, active_system, locked_system
from pipeline.solvers import kernels
from pipeline.solvers.discretise import DiscretisationError, ModalDiscretisation, discretise, extrapolation_weights
from pipeline.solvers.settings import SolverSettings

MODELS = ("locked", "active")
#: Systems stepped together in one lockstep group (kernels.py): each width is a compiled variant, shared by the
#: models (kernel_shape), so few widths keep a cold start short; a lone system and groups of 16 (the fastest per
#: system) serve every batch.
LANE_WIDTHS = (1, 16)
#: Estimated kernel cost of one group of each width, in lanes of a group of 8 (measured, one core: a lone
#: system costs 1.9 such lanes, a group of 16 11.4: docs/benchmarks.md, lockstep kernel).
GROUP_COST = {1: 1.9, 16: 11.4}
STATUS_TEXT = {kernels.OK: "ok", kernels.NON_FINITE: "non-finite state", kernels.DIVERGED: "NES travel limit exceeded"}
#: One kernel call at a time in a process: its threads already take every core (other threads prepare and score
#: their batches meanwhile).
_KERNEL_LOCK = threading.Lock()
#: A model's inputs at its steps, their surprises (input_surprise), its step (s) and decimation.
StepGrid = tuple[np.ndarray, np.ndarray, float, int]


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
    min(n + 1, order) values (the corrector's input term, see discretise.py), for every step n.

    Parameters
    ----------
    u : ndarray, (N, 3)
        Inputs [f1 (N·m), φ̈ (rad/s²), τ (N·m)] at the N steps.
    order : int
        Points of the extrapolation (the Adams order).

    Returns
    -------
    ndarray, (N − 1, 3)
        du, in the units of ``u``.
    """
    du = u[1:].copy()
    for n in range(min(order - 1, len(du))):  # the first steps, while the order grows
        du[n] -= extrapolation_weights(n + 1) @ u[n::-1]
    alpha = extrapolation_weights(order)
    for j, a in enumerate(alpha):
        du[order - 1 :] -= a * u[order - 1 - j : len(u) - 1 - j]
    return du


class Simulator:
    """Integrates the drivetrain at a fixed step, exactly in its linear modal part.

    The scheme (see discretise.py and kernels.py) is an exponential
    Adams predictor-corrector in the modal coordinates of each model's linear
    part: ``order`` points in the predictor, one more in the corrector, so
    that it converges at order ``order`` + 1 (the measured order is in
    docs/benchmarks.md).  dt_s: integration step of the active model (s); the locked model,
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
        self._inputs_cache: tuple[Manoeuvre, FlywheelMotion, dict[str, StepGrid]] | None = None
        self._inputs_lock = threading.Lock()  # batches may be simulated from several threads (Sweep)

    @classmethod
    def from_options(cls, drivetrain: Drivetrain, **options) -> Simulator:
        """A simulator with some SolverSettings changed from their defaults (dt_s, fs_hz, order, ...)."""
        return cls(drivetrain, SolverSettings(**options))

    def kernel_widths(self, design: Design) -> list[tuple[int, int, int]]:
        """The kernel variants (lanes, complex modes, modes) that batches of designs with ``design``'s number of
        NESs (and its modal structure) can use: one per lane width, serving every model (kernel_shape, made of
        every model's modes whichever a batch simulates, as in _run)."""
        shape = kernel_shape(self._model_discs(design))
        return [(lanes, *shape) for lanes in LANE_WIDTHS]

    def _model_discs(self, design: Design, models=MODELS) -> list[ModalDiscretisation]:
        """The discretisations of ``design``'s models (at their steps): what its batches' kernel shape is made of."""
        locked = locked_system(self.drivetrain, design)
        steps = {
            "locked": (locked, 1.0 / self.fs_hz),
            "active": (active_system(self.drivetrain, design, locked), self.dt_s),
        }
        return _discretise([steps[model][0] for model in models], [steps[model][1] for model in models], self.order)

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

    def _step_inputs(self, manoeuvre: Manoeuvre, n_out: int) -> tuple[FlywheelMotion, dict[str, StepGrid]]:
        """The flywheel motion at the output samples and, per model, the inputs at its steps, their
        surprises (input_surprise) and its step (s); cached per manoeuvre."""
        with self._inputs_lock:
            return self._step_inputs_of(manoeuvre, n_out)

    def _step_inputs_of(self, manoeuvre: Manoeuvre, n_out: int) -> tuple[FlywheelMotion, dict[str, StepGrid]]:
        if self._inputs_cache is not None and self._inputs_cache[0] is manoeuvre:
            return self._inputs_cache[1], self._inputs_cache[2]
        n_steps = (n_out - 1) * self.decimation
        at_steps = manoeuvre.flywheel(np.arange(n_steps + 1) * self.dt_s)
        u = np.ascontiguousarray(self.inputs(at_steps))
        idx = np.arange(n_out) * self.decimation
        flywheel = FlywheelMotion(*(getattr(at_steps, f)[idx] for f in FlywheelMotion.__dataclass_fields__))
        locked = np.ascontiguousarray(u[:: self.decimation])  # linear: stepped exactly at the output interval
        grids: dict[str, StepGrid] = {
            "active": (u, input_surprise(u, self.order), self.dt_s, self.decimation),
            "locked": (locked, input_surprise(locked, self.order), 1.0 / self.fs_hz, 1),
        }
        self._inputs_cache = (manoeuvre, flywheel, grids)
        return flywheel, grids

    def output_motion(self, manoeuvre: Manoeuvre) -> FlywheelMotion:
        """The flywheel motion at the output samples of a run of ``manoeuvre`` (what its result is scored on:
        the same times as ``_step_inputs`` takes them at), without simulating or computing the model's inputs."""
        base, _factor = _excitation(manoeuvre)
        return base.flywheel(np.arange(self._output_samples(base)) * self.decimation * self.dt_s)

    def _output_samples(self, manoeuvre: Manoeuvre) -> int:
        return int(np.floor(manoeuvre.duration_s * self.fs_hz + 1e-9)) + 1

    def run(self, designs, manoeuvre: Manoeuvre, models=MODELS, keep_states: bool = False) -> SimulationResult:
        """Simulate each design (a Design or a list of them) with each model."""
        designs = [designs] if isinstance(designs, Design) else list(designs)
        base, factor = _excitation(manoeuvre)
        return self._run(designs, manoeuvre, base, [factor] * len(designs), models, keep_states)

    def run_ensemble(
        self, designs, manoeuvre: Manoeuvre, excitations, models=MODELS, share_locked: bool = False
    ) -> SimulationResult:
        """Simulate design i under ``manoeuvre`` with its excitation scaled by excitations[i], all in one batch
        (a robust objective's members); design i's response is bitwise that of run(designs[i],
        manoeuvre.scaled(excitations[i])).  The result's manoeuvre and flywheel are the unscaled ones.

        share_locked: the locked model, linear, is simulated once per distinct locked system (members that
        differ only in kn, cn or excitation share it) and scaled: a member at factor f gets R1 + (f − 1)·R_osc
        (R1 at the manoeuvre's own excitation, R_osc the response to the oscillation alone), exactly R1 at
        f = 1, and the same whatever else is in the batch; it equals the direct run to rounding."""
        designs = [designs] if isinstance(designs, Design) else list(designs)
        if len(excitations) != len(designs):
            raise SimulationError(f"{len(excitations)} excitation factors for {len(designs)} designs")
        base, factor = _excitation(manoeuvre)
        return self._run(designs, base, base, [factor * float(f) for f in excitations], models, False, share_locked)

    def _run(self, designs, manoeuvre, base, factors, models, keep_states, share_locked=False) -> SimulationResult:
        """Simulate designs[i] under ``base`` with its oscillation θ1 − φ scaled by factors[i] (u's first
        column, f1, is linear in it); the result reports ``manoeuvre``."""
        if not designs:
            raise SimulationError("no design to simulate")
        flywheel, grids = self._step_inputs(base, self._output_samples(base))
        if manoeuvre is not base:
            f = manoeuvre.factor
            flywheel = dataclasses.replace(
                flywheel,
                oscillation_rad=f * flywheel.oscillation_rad,
                oscillation_rate_rad_s=f * flywheel.oscillation_rate_rad_s,
            )
        u0, du0 = self.initial_loads(base)
        scales = [np.array([f, 1.0, 1.0]) for f in factors]
        loads = [(u0 * sc, du0 * sc) for sc in scales]
        result = SimulationResult(designs, manoeuvre, flywheel)
        for model in models:
            if model not in MODELS:
                raise SimulationError(f"unknown model {model!r}: expected one of {', '.join(MODELS)}")
        locked = [locked_system(self.drivetrain, d) for d in designs]  # reused by the active systems
        runs = {
            model: locked
            if model == "locked"
            else [active_system(self.drivetrain, d, s) for d, s in zip(designs, locked)]
            for model in models
        }
        discs = {model: _discretise(runs[model], [grids[model][2]] * len(designs), self.order) for model in runs}
        others = [model for model in MODELS if model not in runs]
        shape = kernel_shape([d for ds in discs.values() for d in ds] + self._model_discs(designs[0], others))
        for model, systems in runs.items():
            if model == "locked" and share_locked and not keep_states:
                result.responses[model] = self._shared_locked(
                    systems, discs[model], shape, grids[model], factors, u0, du0, flywheel
                )
            else:
                result.responses[model] = self._integrate(
                    systems, discs[model], shape, *grids[model], loads, scales, flywheel, keep_states
                )
        return result

    def _shared_locked(self, systems, discs, shape, grid, factors, u0, du0, flywheel) -> ModelResponse:
        """The locked responses of run_ensemble(share_locked=True): each distinct system at factor 1 and, where
        a member scales it, on the oscillation alone (u = [f1, 0, 0], no φ̈ in θ̈3); R1 + (f − 1)·R_osc."""
        keys = [(s.mass.tobytes(), s.damping.tobytes()) for s in systems]
        owner: dict[tuple, int] = {}  # each distinct system's first member
        for i, k in enumerate(keys):
            owner.setdefault(k, i)
        first = list(owner.values())
        row = {keys[i]: r for r, i in enumerate(first)}
        scaled = [i for i in first if any(k == keys[i] and f != 1.0 for k, f in zip(keys, factors))]
        osc_row = {keys[i]: r for r, i in enumerate(scaled)}

        def runs(indices, scale, fly):
            sc = np.asarray(scale, dtype=float)
            return self._integrate(
                [systems[i] for i in indices],
                [discs[i] for i in indices],
                shape,
                *grid,
                [(u0 * sc, du0 * sc)] * len(indices),
                [sc] * len(indices),
                fly,
                False,
            )

        unit = runs(first, [1.0, 1.0, 1.0], flywheel)
        osc = (
            runs(
                scaled,
                [1.0, 0.0, 0.0],
                dataclasses.replace(flywheel, mean_accel_rad_s2=np.zeros_like(flywheel.mean_accel_rad_s2)),
            )
            if scaled
            else None
        )
        accel, status, stop = [], [], []
        for k, f in zip(keys, factors):
            r = row[k]
            a, st, t = unit.gearbox_input_accel_rad_s2[r], unit.status[r], unit.stop_time_s[r]
            if f != 1.0:
                assert osc is not None  # k's system is in scaled
                o = osc_row[k]
                a = a + (f - 1.0) * osc.gearbox_input_accel_rad_s2[o]
                if st == kernels.OK and osc.status[o] != kernels.OK:
                    st, t = osc.status[o], osc.stop_time_s[o]
            accel.append(a)
            status.append(st)
            stop.append(t)
        return ModelResponse(systems, np.array(accel), np.array(status), np.array(stop))

    def _integrate(
        self, systems, discs, shape, u, du, step_s, decimation, loads, scales, flywheel, keep_states
    ) -> ModelResponse:
        """One model's responses: its systems, their discretisations ``discs`` (at ``step_s``) and the kernel
        shape (complex modes, modes) of the batch (kernel_shape)."""
        if len({s.kn.size for s in systems}) != 1:
            raise SimulationError("all designs of a batch must have the same number of NESs")
        eta0 = [d.project @ np.concatenate(s.quasi_static(*ld)) for s, d, ld in zip(systems, discs, loads)]
        D = len(systems)
        n_out = flywheel.time_s.size
        s2 = 2 * systems[0].n_dof
        acc = np.empty((D, n_out))
        states = np.empty((D, n_out, s2) if keep_states else (D, 1, 1))
        status = np.empty(D, dtype=np.int64)
        stop = np.empty(D, dtype=np.int64)
        start, calls = 0, []
        threads = numba.get_num_threads()
        waiting = kernels.pending()  # compiled in the background: not used until they are cached
        usable = tuple(w for w in LANE_WIDTHS if (w, *shape) not in waiting) or LANE_WIDTHS
        for lanes, groups, count in group_plan(D, threads, usable):
            calls.append(
                self._groups(
                    lanes,
                    shape,
                    groups,
                    range(start, start + count),
                    systems,
                    discs,
                    eta0,
                    u,
                    du,
                    decimation,
                    scales,
                    n_out,
                    s2,
                    keep_states,
                    acc,
                    states,
                    status,
                    stop,
                )
            )
            start += count
        with _KERNEL_LOCK:
            kernels.integrate_batch([(widths, arguments) for widths, arguments, _ in calls], threads)
        for _, _, finish in calls:
            finish()
        gearbox = np.multiply(systems[0].eta1, acc, out=acc)  # θ̈3 = η1·ẍ4 + φ̈ (η1·r4 = 1), in place
        gearbox += flywheel.mean_accel_rad_s2
        stop_time = flywheel.time_s[np.clip(stop, 0, n_out - 1)]  # where the failure was seen
        return ModelResponse(systems, gearbox, status, stop_time, states if keep_states else None)

    def _groups(
        self,
        lanes,
        shape,
        groups,
        members,
        systems,
        discs,
        eta0,
        u,
        du,
        decimation,
        scales,
        n_out,
        s2,
        keep_states,
        acc_all,
        states_all,
        status_all,
        stop_all,
    ):
        """The kernel arguments of the systems ``members`` (a range of indices) in ``groups`` groups of ``lanes``,
        the last group filled with copies of the last system, each system's modes padded to ``shape``
        (pad_modes): (widths, arguments, finish), finish() putting their outputs into the rows ``members`` of the
        *_all arrays once the kernel has run."""
        slot = list(members) + [members[-1]] * (groups * lanes - len(members))
        used = set(slot)

        def grouped(arrays, modal=False):
            """(G, ..., lanes) from one array per system, the lanes innermost; modal: (G, ..., q·lanes)."""
            a = np.stack([arrays[i] for i in slot])
            a = np.moveaxis(a.reshape(groups, lanes, *a.shape[1:]), 1, -1)
            return np.ascontiguousarray(a.reshape(*a.shape[:-2], a.shape[-2] * lanes) if modal else a)

        def split(name, transpose=False):
            tables: dict[int, np.ndarray] = {}  # once per distinct discretisation (systems share them)
            for i in used:
                d = discs[i]
                if id(d) not in tables:
                    tables[id(d)] = pad_modes(getattr(d, name).T if transpose else getattr(d, name), d, shape)
            a = grouped({i: tables[id(discs[i])] for i in used}, modal=True)
            return np.ascontiguousarray(a.real), np.ascontiguousarray(a.imag)

        eta = grouped({i: pad_modes(eta0[i], discs[i], shape) for i in used}, modal=True)
        rows = np.asarray(members)
        n = len(members)
        direct = n == groups * lanes  # no copies: the kernel writes the rows ``members`` in place
        if direct:
            acc = acc_all[members.start : members.stop].reshape(groups, lanes, n_out)
            status = status_all[members.start : members.stop].reshape(groups, lanes)
            stop = stop_all[members.start : members.stop].reshape(groups, lanes)
            states = (
                states_all[members.start : members.stop].reshape(groups, lanes, n_out, s2)
                if keep_states
                else np.empty((groups, lanes, 1, 1))
            )
        else:
            acc = np.empty((groups, lanes, n_out))
            states = np.empty((groups, lanes, n_out, s2) if keep_states else (groups, lanes, 1, 1))
            status = np.empty((groups, lanes), dtype=np.int64)
            stop = np.empty((groups, lanes), dtype=np.int64)
        arguments = (
            *split("propagator"),
            *split("predictor"),
            *split("corrector"),
            discs[0].extrapolation,
            *split("input_modal", transpose=True),
            *split("nes_rows"),
            grouped([s.kn for s in systems], modal=True),
            *split("accel_row"),
            grouped([d.accel_input for d in discs]),
            *split("reconstruct"),
            np.ascontiguousarray(eta.real),
            np.ascontiguousarray(eta.imag),
            u,
            du,
            grouped(scales),
            decimation,
            self.nes_travel_limit_rad,
            acc,
            states,
            keep_states,
            any(discs[i].propagator.size > discs[i].complex_modes for i in used),  # real modes, not only padding
            status,
            stop,
        )

        def finish():
            if direct:
                return
            acc_all[rows] = acc.reshape(-1, n_out)[:n]
            status_all[rows] = status.reshape(-1)[:n]
            stop_all[rows] = stop.reshape(-1)[:n]
            if keep_states:
                states_all[rows] = states.reshape(-1, n_out, s2)[:n]

        return (lanes, *shape), arguments, finish


def _discretise(systems, steps_s, order: int) -> list[ModalDiscretisation]:
    """The discretisation of each system at its step, computed once per distinct linear part."""
    cache: dict[tuple, ModalDiscretisation] = {}
    discs = []
    for s, step_s in zip(systems, steps_s):
        key = (s.kind, s.mass.tobytes(), s.damping.tobytes(), step_s)
        if key not in cache:
            try:
                cache[key] = discretise(s, step_s, order)
            except DiscretisationError as exc:
                raise SimulationError(str(exc)) from None
        discs.append(cache[key])
    return discs


def kernel_shape(discs: list[ModalDiscretisation]) -> tuple[int, int]:
    """(complex modes, modes) of the kernel variant that serves all these discretisations: the most complex modes
    and the most real ones of any.  So the locked and the active model of a design, and designs of different
    modal structures, share one compiled variant per lane width (half the variants to compile); the systems
    with fewer modes are padded (pad_modes)."""
    qc = max(d.complex_modes for d in discs)
    return qc, qc + max(d.propagator.size - d.complex_modes for d in discs)


def pad_modes(a: np.ndarray, disc: ModalDiscretisation, shape: tuple[int, int]) -> np.ndarray:
    """``a`` (..., q), over ``disc``'s modes, on the kernel's ``shape``: zero complex modes after its complex ones,
    zero real modes after its real ones.  A padded mode has a zero propagator, inputs, weights and output rows,
    so it stays exactly zero and adds exact zeros to every sum: the system's result is bitwise unpadded.  A group
    of systems without real modes of their own (the locked model) has the kernel skip the padded real ones."""
    qc, q = shape
    extra_complex, extra_real = qc - disc.complex_modes, q - qc - (a.shape[-1] - disc.complex_modes)
    if not extra_complex and not extra_real:
        return a
    zeros = np.zeros((*a.shape[:-1], extra_complex), dtype=a.dtype)
    tail = np.zeros((*a.shape[:-1], extra_real), dtype=a.dtype)
    return np.concatenate([a[..., : disc.complex_modes], zeros, a[..., disc.complex_modes :], tail], axis=-1)


def _excitation(manoeuvre: Manoeuvre) -> tuple[Manoeuvre, float]:
    """The unscaled manoeuvre and the factor on its excitation (1 for an unscaled one)."""
    if isinstance(manoeuvre, ScaledExcitation):
        return manoeuvre.base, manoeuvre.factor
    return manoeuvre, 1.0


def group_plan(n_systems: int, threads: int, lane_widths: tuple[int, ...] = LANE_WIDTHS) -> list[tuple[int, int, int]]:
    """(lanes, groups, systems) of each width: whole groups of one width, then the remainder in groups of the
    others (or in one group filled with copies of its last system), whichever takes the least estimated time on
    ``threads`` threads, the groups of every width running concurrently, longest first (integrate_batch): 17
    members on one thread: 16 + 1; 136 on two: 8 × 16 + 8 × 1, not 9 × 16.  Each width is a kernel variant
    compiled apart; ``lane_widths`` (ascending, a subset of LANE_WIDTHS): the widths whose kernels may be used."""
    threads = max(threads, 1)
    best: list[tuple[float, tuple[int, ...]]] = [(0.0, ())]  # best[r]: the cheapest widths for r systems
    for r in range(1, min(n_systems, lane_widths[-1]) + 1):
        best.append(min((GROUP_COST[w] + best[max(r - w, 0)][0], (w, *best[max(r - w, 0)][1])) for w in lane_widths))
    candidates = []
    for lanes in lane_widths:
        full, left = divmod(n_systems, lanes)
        for rest in {best[left][1], (lane_widths[0],) * left, (lane_widths[-1],) if left else ()}:
            widths = (lanes,) * full + rest
            candidates.append((_makespan(widths, threads), len(widths), widths))
    _, _, widths = min(candidates)
    plan, left = [], n_systems
    for w in sorted(set(widths), reverse=True):
        groups = widths.count(w)
        plan.append((w, groups, min(groups * w, left)))
        left -= plan[-1][2]
    return plan


def _makespan(widths: tuple[int, ...], threads: int) -> float:
    """The estimated time of groups of these widths on ``threads`` threads, each group on the first free thread,
    the widest first (as integrate_batch runs them)."""
    loads = [0.0] * threads
    for w in sorted(widths, reverse=True):
        loads[loads.index(min(loads))] += GROUP_COST[w]
    return max(loads)
