"""Section 4 of the paper on one simulated design: modal energies, effective damping, NES dissipation.

``analyze(simulator, result, settings)`` takes a run with ``keep_states=True``
(both models) and returns an ``EnergyAnalysis``: per model the modal
coordinates in the locked system's modes (see ``modal``), the modal energies
(Eq. 22) and the normalised effective damping (Eq. 23, see ``damping``), per
NES Eq. 24 and the cumulative dissipation share (see ``dissipation``), all on
the simulator's output samples, and ``summary()`` for summary.json.

The window where the NESs are effective is, by default, the span from the
lowest to the highest edge of the design's effective bands (``nes evaluate``'s
bands: active order amplitude below (1 − margin) × locked) mapped to time
through the scored order's frequency o·φ̇/(2π) along the run-up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.analysis.damping import normalized_effective_damping, window_mean
from pipeline.analysis.dissipation import (
    clutch_input_power,
    cumulative_energy,
    damper_power,
    dissipation_share_percent,
    eq24_percent,
)
from pipeline.analysis.modal import (
    drivetrain_states,
    locked_modes,
    modal_coordinates,
    modal_energy,
    quasi_static_windup,
)
from pipeline.config import ScoringSettings
from pipeline.model.drivetrain import Modes
from pipeline.model.systems import CLUTCH, GEARBOX
from pipeline.scoring import first_passage, first_reached, score_simulation
from pipeline.solvers.simulator import MODELS, SimulationResult, Simulator


@dataclass
class ModelEnergy:
    """One model's modal picture on the output samples; (T, 7) arrays, mode i in column i − 1."""

    model: str
    q: np.ndarray  # modal coordinates, rad·√(kg·m²)
    q_dot: np.ndarray  # their rates, rad/s·√(kg·m²)
    energy_j: np.ndarray  # Eq. 22, J
    normalized_damping: np.ndarray  # λ_eff/λ (Eq. 23), dimensionless, NaN outside the envelope's span
    gearbox_input_speed_rad_s: np.ndarray  # absolute θ̇3 (T,)


@dataclass
class NESDissipation:
    """One NES: Eq. 24, the cumulative share of the entering energy, the NES-clutch relative angle."""

    index: int  # 1-based
    kn: float
    inertia_kg_m2: float
    cn: float
    relative_angle_rad: np.ndarray  # θ_n − θ_2 (T,)
    eq24_percent: np.ndarray  # Eq. 24 as printed, vibration coordinates (T,)
    eq24_absolute_percent: np.ndarray  # Eq. 24 with the absolute clutch speed (T,)
    dissipated_j: np.ndarray  # ∫ c_n Δ̇² dt from the window's start (T,)
    share_percent: np.ndarray  # 100 · dissipated / entering, cumulative from the window's start (T,)


@dataclass
class EnergyAnalysis:
    """Section 4 of the paper on one design and manoeuvre (see ``analyze``).

    Every series is sampled at ``time_s`` (T,), s: ``models`` holds the
    locked and active ModelEnergy, ``nes`` one NESDissipation per NES
    (active model); ``entering_j`` and ``structural_j`` (T,) are cumulative
    energies, J, from the start of ``window_s`` (t0, t1), s, the window where
    the NESs are effective; ``flywheel_mean_speed_rad_s`` φ̇ (T,), rad/s, and
    ``order_frequency_hz`` (T,), Hz, the scored order's frequency.
    """

    study: str
    design: str
    manoeuvre: str
    time_s: np.ndarray
    window_s: tuple[float, float]
    window_source: str
    modes: Modes  # the locked system's modes (Ĵ, K): the basis of both models
    windup_removed: bool
    models: dict[str, ModelEnergy]
    nes: list[NESDissipation]
    entering_j: np.ndarray  # ∫ f1 ẋ_clutch dt from the window's start (T,)
    structural_j: np.ndarray  # ∫ ẋᵀ C_x ẋ dt (drivetrain damping, active model) from the window's start (T,)
    flywheel_mean_speed_rad_s: np.ndarray
    order_frequency_hz: np.ndarray  # the scored order's frequency along the run (T,)
    order: float
    effective_bands_hz: list[tuple[float, float]] = field(default_factory=list)
    engine_orders: tuple[float, ...] = ()

    def _window_index(self) -> np.ndarray:
        return (self.time_s >= self.window_s[0]) & (self.time_s <= self.window_s[1])

    def summary(self) -> dict:
        """summary.json: per mode energy ratio and normalised effective damping, per NES dissipation."""
        t, w = self.time_s, self.window_s
        last = np.flatnonzero(self._window_index())[-1]
        entering = float(self.entering_j[last])
        nes = self._nes_summary()
        return {
            "study": self.study,
            "design": self.design,
            "manoeuvre": self.manoeuvre,
            "window_s": [float(w[0]), float(w[1])],
            "window_source": self.window_source,
            "window_order_frequency_hz": [float(np.interp(x, t, self.order_frequency_hz)) for x in w],
            "effective_bands_hz": [list(b) for b in self.effective_bands_hz],
            "modal_basis": "locked system (J-hat, K), mass-normalised; both models",
            "windup_removed": self.windup_removed,
            "modes": self._modes_summary(),
            "nes": nes,
            "entering_energy_j": entering,
            "structural_dissipation_percent": _number(
                100.0 * float(self.structural_j[last]) / entering if entering > 0 else float("nan")
            ),
            "nes_total_cumulative_dissipation_percent": _number(
                sum(x["dissipated_j"] for x in nes) / entering * 100 if entering > 0 else float("nan")
            ),
        }

    def _modes_summary(self) -> list[dict]:
        """Per locked mode: window means of both models' energies (Eq. 20-21) and effective damping (Eq. 22)."""
        t, w, inside = self.time_s, self.window_s, self._window_index()
        locked, active = self.models["locked"], self.models["active"]
        e_locked, e_active = window_mean(t, locked.energy_j, w), window_mean(t, active.energy_j, w)
        ned_active = window_mean(t, active.normalized_damping, w)
        ned_locked = window_mean(t, locked.normalized_damping, w)
        damping = active.normalized_damping[inside]
        above = np.nanmean(np.where(np.isfinite(damping), damping > 1, np.nan), axis=0)
        modes = []
        for i in range(self.modes.omega.size):
            ned = float(ned_active[i])
            modes.append(
                {
                    "mode": i + 1,
                    "frequency_hz": float(self.modes.frequency_hz[i]),
                    "zeta": float(self.modes.zeta[i]),
                    "modal_damping_1_s": float(self.modes.zeta[i] * self.modes.omega[i]),
                    "energy_locked_j": float(e_locked[i]),
                    "energy_active_j": float(e_active[i]),
                    "energy_ratio": float(e_active[i] / e_locked[i]) if e_locked[i] > 0 else None,
                    "normalized_effective_damping": _number(ned),
                    "normalized_effective_damping_locked": _number(float(ned_locked[i])),
                    "fraction_of_window_above_one": _number(float(above[i])),
                    "energy_flow": None if not np.isfinite(ned) else ("exports" if ned > 1 else "imports"),
                }
            )
        return modes

    def _nes_summary(self) -> list[dict]:
        """Per NES: the peak of Eq. 24 in the window and its time, the energy dissipated (Eq. 23) and its share."""
        t, inside = self.time_s, self._window_index()
        last = np.flatnonzero(inside)[-1]
        nes = []
        for n in self.nes:
            i_max = int(np.nanargmax(np.where(inside, n.eq24_percent, -np.inf)))
            nes.append(
                {
                    "nes": n.index,
                    "kn_n_m_rad3": n.kn,
                    "inertia_kg_m2": n.inertia_kg_m2,
                    "cn_n_m_s_rad": n.cn,
                    "max_dissipation_percent": float(n.eq24_percent[i_max]),
                    "max_dissipation_time_s": float(t[i_max]),
                    "max_dissipation_percent_absolute_speed": float(np.nanmax(n.eq24_absolute_percent[inside])),
                    "dissipated_j": float(n.dissipated_j[last]),
                    "cumulative_dissipation_percent": _number(float(n.share_percent[last])),
                    "max_relative_angle_rad": float(np.max(np.abs(n.relative_angle_rad[inside]))),
                }
            )
        return nes


def _number(x: float):
    return float(x) if np.isfinite(x) else None


def order_window(time_s: np.ndarray, order_frequency_hz: np.ndarray, bands_hz) -> tuple[float, float]:
    """Time window where the NESs act: the effective bands mapped to time through the order frequency.

    Parameters
    ----------
    time_s : ndarray, (T,)
        Sample times, s.
    order_frequency_hz : ndarray, (T,)
        The scored order's frequency at those times, Hz; a band edge is mapped to where it is first reached
        (``first_passage``).
    bands_hz : list of (float, float)
        Effective bands (lo, hi), Hz; at least one.

    Returns
    -------
    (float, float)
        (t0, t1), s: the times of the lowest and the highest band edge.
    """
    if not bands_hz:
        raise ValueError("the design has no effective band on this manoeuvre: pass --window T0,T1")
    lo = min(b[0] for b in bands_hz)
    hi = max(b[1] for b in bands_hz)
    f = np.asarray(order_frequency_hz, dtype=float)
    if first_passage(f).sum() < 2:
        raise ValueError("the order frequency does not rise along the manoeuvre: pass --window T0,T1")
    t0, t1 = first_reached(time_s, f, [lo, hi])  # where the manoeuvre first reaches them, as scoring takes it
    return float(t0), float(t1)


def _window(result: SimulationResult, settings: ScoringSettings, window_s, design_index: int):
    """The averaging window (t0, t1), s, where it comes from, the effective bands (Hz) and the order frequency
    (Hz) on ``result.time_s``: the given window, checked, else the effective bands mapped to time."""
    t = result.time_s
    f_order = result.manoeuvre.order_frequency_hz(t, settings.order)
    if window_s is None:
        bands = score_simulation(result, settings)[design_index].effective_bands_hz
        bands_text = ", ".join(f"{a:.1f}-{b:.1f}" for a, b in bands)
        window_s = order_window(t, f_order, bands)
        source = f"effective bands of order {settings.order:g} ({bands_text} Hz) mapped to time"
        return (float(window_s[0]), float(window_s[1])), source, list(bands), f_order
    if not (t[0] <= window_s[0] < window_s[1] <= t[-1]):
        raise ValueError(f"window {window_s[0]:g},{window_s[1]:g} s must lie inside the run, 0-{t[-1]:g} s, and rise")
    return (float(window_s[0]), float(window_s[1])), "given", [], f_order


def _model_energy(name: str, system, states, modes, windup, windup_rate, t, mean_speed_rad_s) -> ModelEnergy:
    """One model's modal coordinates, energies (Eq. 20-21) and effective damping (Eq. 22) on the locked modes."""
    x, v = drivetrain_states(system, states)
    q = modal_coordinates(x - windup, modes)
    q_dot = modal_coordinates(v - windup_rate, modes)
    return ModelEnergy(
        name,
        q,
        q_dot,
        modal_energy(q, q_dot, modes.omega),
        normalized_effective_damping(t, q_dot, modes.zeta, modes.omega),
        system.eta1 * v[:, GEARBOX] + mean_speed_rad_s,
    )


def _nes_dissipation(drivetrain, locked, system, states, fly, t, t0: float):
    """The energy entering through the clutch and dissipated by the structure (J, from t0), and per NES its
    relative angle, Eq. 24 (both forms) and the dissipated energy and share (Eq. 23)."""
    n = system.n_dof
    x, v = drivetrain_states(system, states)
    clutch = clutch_input_power(
        drivetrain.k1, drivetrain.c1, fly.oscillation_rad, fly.oscillation_rate_rad_s, v[:, CLUTCH]
    )
    entering = cumulative_energy(t, clutch, t0)
    structural = cumulative_energy(t, np.einsum("ti,ij,tj->t", v, locked.damping, v), t0)
    rel = states[:, system.nes_dofs] - states[:, [CLUTCH]]
    rel_rate = states[:, n + system.nes_dofs] - states[:, [n + CLUTCH]]
    spring = fly.oscillation_rad - x[:, CLUTCH]
    eq24 = eq24_percent(system.cn, rel_rate, drivetrain.k1, spring, drivetrain.J2, v[:, CLUTCH])
    eq24_abs = eq24_percent(
        system.cn, rel_rate, drivetrain.k1, spring, drivetrain.J2, v[:, CLUTCH], fly.mean_speed_rad_s
    )
    dissipated = cumulative_energy(t, damper_power(system.cn, rel_rate), t0)
    share = dissipation_share_percent(dissipated, entering)
    nes = [
        NESDissipation(
            j + 1,
            float(system.kn[j]),
            float(system.mass[dof]),
            float(system.cn[j]),
            rel[:, j],
            eq24[:, j],
            eq24_abs[:, j],
            dissipated[:, j],
            share[:, j],
        )
        for j, dof in enumerate(system.nes_dofs)
    ]
    return entering, structural, nes


def analyze(
    simulator: Simulator,
    result: SimulationResult,
    settings: ScoringSettings,
    window_s: tuple[float, float] | None = None,
    remove_windup: bool = True,
    study: str = "",
    design_index: int = 0,
) -> EnergyAnalysis:
    """Section 4 of the paper (Eq. 20-24) for design ``design_index`` (0-based) of a run of ``simulator`` kept
    with ``keep_states=True`` (both models, states (D, T, 2n) on ``result.time_s``), averaged over ``window_s``
    (t0, t1), s (default: the effective bands of ``settings``' order mapped to time, ``order_window``); the
    quasi-static windup subtracted before the modal projection unless ``remove_windup`` is False."""
    for model in MODELS:
        response = result.responses.get(model)
        if response is None or response.states is None:
            raise ValueError(f"the analysis needs both models simulated with keep_states=True (missing {model})")
        if not response.ok[design_index]:
            raise ValueError(f"{model} model: {response.reason(design_index)}")
    t, fly, manoeuvre = result.time_s, result.flywheel, result.manoeuvre
    window_s, source, bands, f_order = _window(result, settings, window_s, design_index)
    u = simulator.inputs(fly)
    systems = {model: result.responses[model].systems[design_index] for model in MODELS}
    states = {}
    for model in MODELS:
        kept = result.responses[model].states
        assert kept is not None  # checked on entry
        states[model] = kept[design_index]
    modes = locked_modes(systems["locked"])
    if remove_windup:
        windup, windup_rate = quasi_static_windup(systems["locked"], u, t)
    else:
        windup = windup_rate = np.zeros((t.size, 7))
    models = {
        model: _model_energy(model, systems[model], states[model], modes, windup, windup_rate, t, fly.mean_speed_rad_s)
        for model in ("locked", "active")
    }
    entering, structural, nes = _nes_dissipation(
        simulator.drivetrain, systems["locked"], systems["active"], states["active"], fly, t, window_s[0]
    )
    orders = tuple(sorted({float(o.order) for o in getattr(manoeuvre, "orders", ())} | {float(settings.order)}))
    return EnergyAnalysis(
        study,
        result.designs[design_index].name,
        manoeuvre.name,
        t,
        window_s,
        source,
        modes,
        remove_windup,
        models,
        nes,
        entering,
        structural,
        fly.mean_speed_rad_s,
        f_order,
        settings.order,
        bands,
        orders,
    )


__all__ = ["EnergyAnalysis", "ModelEnergy", "NESDissipation", "analyze", "order_window"]
