"""Campbell diagram of the drivetrain: natural frequencies against engine speed, with the engine-order lines.

The models are linear (locked, Eq. 15-17) or linearised (active, Eq. 9-14), so their natural frequencies do
not depend on engine speed: horizontal lines.  An engine order o excites f = o·n/60 (n in rpm), a line
through the origin; it crosses a mode of frequency f at n = 60·f/o, a resonance met during a run-up whose
speed range holds that n.

Linearising the active model about rest: a cubic NES spring kn·Δ³ has zero linear stiffness, so each NES
body is free (a 0 Hz mode, ``nes_modes_hz``) and the drivetrain modes are those of (J, K), without the NES
inertia.  The NES has no frequency of its own (its instantaneous frequency grows with its amplitude): the
diagram does not draw its 0 Hz modes and says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy.linalg import eigh

from pipeline.manoeuvres.base import Manoeuvre
from pipeline.manoeuvres.run_up import RPM
from pipeline.model.drivetrain import Drivetrain
from pipeline.model.nes import Design
from pipeline.model.systems import active_system, locked_system

SPEED_SAMPLES = 1001  # points the engine speed of a manoeuvre is sampled at to find its range
MODELS = ("locked", "active")


@dataclass(frozen=True)
class Crossing:
    """An engine order meeting a natural frequency: at ``speed_rpm`` = 60·frequency_hz/order."""

    model: str  # "locked" or "active"
    mode: int  # 1-based, ascending frequency
    frequency_hz: float
    order: float
    speed_rpm: float
    in_run_up: bool  # inside some manoeuvre's engine-speed range


@dataclass(frozen=True)
class Campbell:
    """What the diagram draws: each model's natural frequencies (Hz), the orders, the manoeuvres' speed
    ranges (rpm) and every crossing below ``max_speed_rpm``."""

    title: str
    frequencies_hz: dict[str, np.ndarray]  # model -> (7,), ascending
    nes_modes_hz: np.ndarray  # (m,) the active model's linearised NES modes (0 Hz)
    orders: tuple[float, ...]
    scored_order: float
    speed_ranges_rpm: dict[str, tuple[float, float]]  # manoeuvre -> (low, high)
    max_speed_rpm: float
    crossings: tuple[Crossing, ...]

    def summary(self) -> dict:
        """JSON-ready: frequencies, orders, ranges and crossings."""
        return {
            "frequencies_hz": {k: v.tolist() for k, v in self.frequencies_hz.items()},
            "nes_modes_hz": self.nes_modes_hz.tolist(),
            "orders": list(self.orders),
            "scored_order": self.scored_order,
            "speed_ranges_rpm": {k: list(v) for k, v in self.speed_ranges_rpm.items()},
            "crossings": [c.__dict__ for c in self.crossings],
        }


def crossing_speed_rpm(frequency_hz, order: float) -> np.ndarray:
    """Engine speed n = 60·f/o (rpm) at which order o excites the frequency f (Hz)."""
    return 60.0 * np.asarray(frequency_hz, dtype=float) / order


def linearised_frequencies_hz(drivetrain: Drivetrain, design: Design) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Natural frequencies (Hz) of the locked system (Ĵ, K) and of the active system linearised about rest,
    and the active system's NES modes (its m lowest: 0 Hz, the NES springs having no linear stiffness)."""
    out = {}
    for model, build in zip(MODELS, (locked_system, active_system)):
        system = build(drivetrain, design)
        w2 = eigh(system.stiffness, np.diag(system.mass), eigvals_only=True)
        out[model] = np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)
    m = len(design.nes)
    nes = out["active"][:m]
    out["active"] = out["active"][m:]
    return out, nes


def speed_range_rpm(manoeuvre: Manoeuvre) -> tuple[float, float]:
    """Lowest and highest mean engine speed of a manoeuvre, rpm."""
    rpm = manoeuvre.engine_speed_rad_s(np.linspace(0.0, manoeuvre.duration_s, SPEED_SAMPLES)) / RPM
    return float(rpm.min()), float(rpm.max())


def campbell(
    drivetrain: Drivetrain,
    design: Design,
    manoeuvres,
    scored_order: float,
    title: str = "",
    max_speed_rpm: float | None = None,
) -> Campbell:
    """The Campbell data of a drivetrain with a design, for the manoeuvres driven in it.

    The orders are every manoeuvre's engine orders (a run-up's ``orders``) and ``scored_order``; the speed
    axis runs to ``max_speed_rpm`` (default 1.1 × the highest manoeuvre speed).
    """
    manoeuvres = list(manoeuvres)
    orders = {float(scored_order)}
    for m in manoeuvres:
        orders.update(float(eo.order) for eo in getattr(m, "orders", ()))
    ranges = {m.name: speed_range_rpm(m) for m in manoeuvres}
    top = max_speed_rpm or 1.1 * max(hi for _, hi in ranges.values())
    frequencies, nes = linearised_frequencies_hz(drivetrain, design)
    crossings = []
    for model, f in frequencies.items():
        for order in sorted(orders):
            for mode, (fi, n) in enumerate(zip(f, crossing_speed_rpm(f, order)), start=1):
                if n <= top:
                    inside = any(lo <= n <= hi for lo, hi in ranges.values())
                    crossings.append(Crossing(model, mode, float(fi), order, float(n), inside))
    return Campbell(
        title, frequencies, nes, tuple(sorted(orders)), float(scored_order), ranges, float(top), tuple(crossings)
    )


def _draw_modes(ax, data: Campbell, top_hz: float) -> list[float]:
    """The locked (solid) and active-linearised (dashed) modes below ``top_hz``; returns the locked ones above."""
    styles: dict[str, dict[str, Any]] = {
        "locked": dict(color="black", ls="-", lw=1.1),
        "active": dict(color="#2171b5", ls="--", lw=1.1),
    }
    above = []
    for model, f in data.frequencies_hz.items():
        label: str | None = (
            "locked modes (NES inertia on the clutch)" if model == "locked" else "active modes, linearised"
        )
        for fi in f:
            if fi <= top_hz:
                ax.axhline(fi, label=label, **styles[model])
                label = None
            elif model == "locked":
                above.append(fi)
    return above


def _draw_orders(ax, data: Campbell) -> None:
    """The engine-order lines, the scored one in red, each labelled at its end."""
    n = np.array([0.0, data.max_speed_rpm])
    for order in data.orders:
        scored = order == data.scored_order
        colour, width = ("#cb181d", 1.8) if scored else ("0.45", 1.0)
        ax.plot(n, order * n / 60.0, color=colour, lw=width, label=f"{order:g} EO{' (scored)' if scored else ''}")
        ax.annotate(
            f"{order:g}",
            (n[1], order * n[1] / 60.0),
            xytext=(3, 0),
            textcoords="offset points",
            fontsize=8,
            va="center",
            annotation_clip=False,
        )


def _draw_crossings(ax, data: Campbell, top_hz: float) -> None:
    """The locked modes' crossings (filled inside a run-up's range, annotated) and the active ones' (crosses)."""
    for inside in (True, False):
        pts = [c for c in data.crossings if c.in_run_up == inside and c.model == "locked" and c.frequency_hz <= top_hz]
        ax.scatter(
            [c.speed_rpm for c in pts],
            [c.frequency_hz for c in pts],
            s=42,
            zorder=3,
            facecolors="#cb181d" if inside else "none",
            edgecolors="#cb181d",
            label="crossing in a run-up" if inside else "crossing outside",
        )
        for c in pts if inside else ():
            ax.annotate(
                f"mode {c.mode}: {c.speed_rpm:.0f} rpm",
                (c.speed_rpm, c.frequency_hz),
                xytext=(5, 5),
                textcoords="offset points",
                fontsize=8,
            )
    active = [c for c in data.crossings if c.model == "active" and c.frequency_hz <= top_hz]
    ax.scatter(
        [c.speed_rpm for c in active],
        [c.frequency_hz for c in active],
        s=18,
        marker="x",
        zorder=3,
        color="#2171b5",
        lw=0.9,
        label="crossing, active modes",
    )


def plot_campbell(data: Campbell, path: str | Path, dpi: int = 100) -> Path:
    """Draw the diagram: locked (solid) and active-linearised (dashed) modes, the order lines, each
    manoeuvre's speed range shaded, crossings marked (filled inside a run-up's range); PNG at ``path``."""
    top_hz = 1.25 * max(data.orders) * data.max_speed_rpm / 60.0
    fig = Figure(figsize=(9.0, 5.5), layout="constrained")
    ax = fig.subplots()
    for i, (name, (lo, hi)) in enumerate(data.speed_ranges_rpm.items()):
        ax.axvspan(lo, hi, color=f"C{i % 10}", alpha=0.12, label=f"{name}: {lo:.0f}–{hi:.0f} rpm")
    above = _draw_modes(ax, data, top_hz)
    _draw_orders(ax, data)
    _draw_crossings(ax, data, top_hz)
    notes = ["NES: cubic springs, no linear stiffness → free (0 Hz) when linearised; not drawn"]
    if above:
        notes.append("locked modes above the axis: " + ", ".join(f"{f:.0f} Hz" for f in above))
    ax.text(0.01, 0.99, "\n".join(notes), transform=ax.transAxes, fontsize=7.5, va="top", color="0.3")
    ax.set_xlim(0, data.max_speed_rpm)
    ax.set_ylim(0, top_hz)
    ax.set_xlabel("engine speed (rpm)")
    ax.set_ylabel("frequency (Hz)")
    ax.set_title(data.title or "Campbell diagram", fontsize=10)
    ax.legend(fontsize=7.5, loc="center left", bbox_to_anchor=(1.01, 0.5))
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


__all__ = [
    "Campbell",
    "Crossing",
    "campbell",
    "crossing_speed_rpm",
    "linearised_frequencies_hz",
    "plot_campbell",
    "speed_range_rpm",
]
