"""Road loads on the tyres: aerodynamic drag and rolling resistance (Eq. 1-3)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from pipeline.parameter_sets import PAPER_ROAD_LOAD

STANDARD_GRAVITY = 9.80665  # m/s²


@dataclass(frozen=True)
class RoadLoad:
    """Vehicle and tyre constants of Eq. 1-3, SI units (the paper's values by default).

    rw laden rolling radius (m), rho air density (kg/m³), CD drag coefficient,
    Af frontal area (m²), P tyre pressure (Pa), N normal load per wheel (N),
    alpha and beta the pressure and load exponents, A (m²), B (m·s), C (s²)
    the rolling-resistance polynomial.  Eq. 3 prints B = "6.2-4": read 6.2e-4.
    """

    rw: float = PAPER_ROAD_LOAD["rw"]
    rho: float = PAPER_ROAD_LOAD["rho"]
    CD: float = PAPER_ROAD_LOAD["CD"]
    Af: float = PAPER_ROAD_LOAD["Af"]
    P: float = PAPER_ROAD_LOAD["P"]
    N: float = PAPER_ROAD_LOAD["N"]
    alpha: float = PAPER_ROAD_LOAD["alpha"]
    beta: float = PAPER_ROAD_LOAD["beta"]
    A: float = PAPER_ROAD_LOAD["A"]
    B: float = PAPER_ROAD_LOAD["B"]
    C: float = PAPER_ROAD_LOAD["C"]

    def __post_init__(self):
        for name in ("rw", "rho", "Af", "P", "N"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        for name in ("CD", "A", "B", "C"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")

    def drag_force(self, speed_m_s):
        """Aerodynamic drag of Eq. 2: F_D = ½ ρ V² C_D A_f.

        Parameters
        ----------
        speed_m_s : float or array_like
            Vehicle speed V, m/s.

        Returns
        -------
        float or ndarray, shape of ``speed_m_s``
            F_D, N (≥ 0).
        """
        return 0.5 * self.rho * np.square(speed_m_s) * self.CD * self.Af

    def rolling_resistance_torque(self, speed_m_s):
        """Rolling-resistance torque of Eq. 3: T_R = 4 P^α N^β (A + B V + C V²) r_w (all four tyres).

        The empirical law takes the pressure in kPa, as the paper states it
        (P = 250 kPa); the config key P is in Pa and converted here.

        Parameters
        ----------
        speed_m_s : float or array_like
            Vehicle speed V, m/s (its magnitude is used).

        Returns
        -------
        float or ndarray, shape of ``speed_m_s``
            T_R, N·m (≥ 0).
        """
        v = np.abs(speed_m_s)
        return 4.0 * (self.P / 1e3) ** self.alpha * self.N**self.beta * (self.A + self.B * v + self.C * v**2) * self.rw

    def tyre_torque(self, speed_m_s):
        """Road torque of Eq. 1 on each driven tyre, signed against the motion.

        The paper writes τ = ½(F_D r_w + T_R) as a load on the right-hand
        side; here it is the torque the road applies, hence the minus sign.

        Parameters
        ----------
        speed_m_s : float or array_like
            Vehicle speed V, m/s.

        Returns
        -------
        float or ndarray, shape of ``speed_m_s``
            τ, N·m; opposite in sign to V, zero at rest.
        """
        magnitude = 0.5 * (self.drag_force(speed_m_s) * self.rw + self.rolling_resistance_torque(speed_m_s))
        return -np.sign(speed_m_s) * magnitude

    def vehicle_inertia_per_tyre(self) -> float:
        """Half the vehicle's translational inertia reflected onto one driven tyre, kg·m².

        The vehicle mass is taken from the normal load: m = 4 N / g.
        """
        mass = 4.0 * self.N / STANDARD_GRAVITY
        return 0.5 * mass * self.rw**2

    def parameters(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}
