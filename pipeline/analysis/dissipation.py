"""Energy dissipated by the NES dampers (paper Eq. 24) and a consistent cumulative measure.

**Eq. 24 as printed** divides the instantaneous power of the NES damper,
c_n (θ̇_n − θ̇_2)² (W), by k1 (θ1 − θ2)² + J2 θ̇2², which is twice an energy
(J) — twice the clutch damper's spring energy plus twice the clutch disc's
kinetic energy.  The ratio has units 1/s and its value depends on how fast
the NES works, not on how much of the energy it takes.  ``eq24_percent``
implements it as printed (with θ̇_ni for the printed θ̇_n1 in the numerator
of NES i) in vibration coordinates — θ1 − θ2 = (θ1 − φ) − x_clutch and
θ̇2 → ẋ_clutch, the rigid rotation removed as in the rest of section 4;
``eq24_percent(..., mean_speed_rad_s=φ̇)`` gives the variant with the
absolute clutch speed θ̇2 = ẋ_clutch + φ̇, whose J2 θ̇2² is the clutch's
rotational energy (kJ) and makes the ratio tiny.

**The consistent measure**: the energy dissipated by each NES damper,
∫ c_n Δ̇_n² dt, over the energy entering the drivetrain through the clutch
damper (k1, c1), ∫ f1 ẋ_clutch dt, both cumulative from the start of the
window, in %.  The clutch damper's torque on the disc is
T1 = k1 (θ1 − θ2) + c1 (θ̇1 − φ̇) = f1 − k1 x_clutch with f1 = k1 (θ1 − φ) +
c1 (θ̇1 − φ̇) the flywheel's oscillation acting through k1 and c1 (c1 acts on
the flywheel's oscillation only, as in the model).  The part −k1 x_clutch is
the drivetrain's own spring (its energy ½ k1 x_clutch² is stored in ½ xᵀKx,
and its work is an exact differential), so the energy that enters the
vibration is the work of f1 on the disc's speed about the rigid rotation,
∫ f1 ẋ_clutch dt — the same term as in the energy balance of the model,
dE/dt = ẋᵀ G u − ẋᵀ C ẋ.  (The mean driving power T1·φ̇ turns the vehicle and
is not vibration energy; ∫ T1 ẋ_clutch dt would add the windup's exchange
with the inertial and road loads, which is not vibration energy either.)
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid


def damper_power(cn: np.ndarray, relative_rate_rad_s: np.ndarray) -> np.ndarray:
    """Power dissipated by each NES damper, c_n Δ̇_n² (the numerator of Eq. 24).

    Parameters
    ----------
    cn : ndarray, (m,)
        NES damping coefficients, N·m·s/rad.
    relative_rate_rad_s : ndarray, (T, m)
        Δ̇_n = ẋ_n − ẋ_clutch, rad/s.

    Returns
    -------
    ndarray, (T, m)
        Power, W.
    """
    return np.asarray(cn, dtype=float) * np.asarray(relative_rate_rad_s, dtype=float) ** 2


def eq24_percent(
    cn, relative_rate_rad_s, k1: float, spring_angle_rad, J2: float, clutch_rate_rad_s, mean_speed_rad_s=None
) -> np.ndarray:
    """Eq. 24 as printed: 100 c_n (θ̇_n − θ̇_2)² / (k1 (θ1 − θ2)² + J2 θ̇2²), per NES.

    Parameters
    ----------
    cn : ndarray, (m,)
        NES damping coefficients, N·m·s/rad.
    relative_rate_rad_s : ndarray, (T, m)
        θ̇_n − θ̇_2, rad/s.
    k1 : float
        Clutch damper stiffness, N·m/rad.
    spring_angle_rad : ndarray, (T,)
        θ1 − θ2, the clutch damper's deflection, rad.
    J2 : float
        Clutch disc inertia without the NESs (as printed), kg·m².
    clutch_rate_rad_s : ndarray, (T,)
        ẋ_clutch, the disc's speed about the rigid rotation, rad/s.
    mean_speed_rad_s : ndarray, (T,), optional
        φ̇, rad/s: if given, the denominator uses the absolute θ̇2 = ẋ_clutch + φ̇.

    Returns
    -------
    ndarray, (T, m)
        "%" as printed, though a power (W) over twice an energy (J): units
        1/s.  inf or NaN where the denominator vanishes.
    """
    speed = np.asarray(clutch_rate_rad_s, dtype=float)
    if mean_speed_rad_s is not None:
        speed = speed + np.asarray(mean_speed_rad_s, dtype=float)
    denominator = k1 * np.asarray(spring_angle_rad, dtype=float) ** 2 + J2 * speed**2
    with np.errstate(divide="ignore", invalid="ignore"):
        return 100.0 * damper_power(cn, relative_rate_rad_s) / denominator[:, None]


def clutch_input_power(
    k1: float, c1: float, flywheel_oscillation_rad, flywheel_oscillation_rate_rad_s, clutch_rate_rad_s
) -> np.ndarray:
    """Power entering the drivetrain's vibration through the clutch damper, f1·ẋ_clutch.

    f1 = k1 (θ1 − φ) + c1 (θ̇1 − φ̇) (N·m) is the flywheel's oscillation
    acting through k1 and c1.

    Parameters
    ----------
    k1 : float
        Clutch damper stiffness, N·m/rad.
    c1 : float
        Clutch damper damping, N·m·s/rad.
    flywheel_oscillation_rad : ndarray, (T,)
        θ1 − φ, rad.
    flywheel_oscillation_rate_rad_s : ndarray, (T,)
        θ̇1 − φ̇, rad/s.
    clutch_rate_rad_s : ndarray, (T,)
        ẋ_clutch, the clutch disc's speed about the rigid rotation, rad/s.

    Returns
    -------
    ndarray, (T,)
        Power, W.
    """
    torque = k1 * np.asarray(flywheel_oscillation_rad, dtype=float) + c1 * np.asarray(
        flywheel_oscillation_rate_rad_s, dtype=float
    )
    return torque * np.asarray(clutch_rate_rad_s, dtype=float)


def cumulative_energy(time_s: np.ndarray, power_w: np.ndarray, start_s: float | None = None) -> np.ndarray:
    """Cumulative energy ∫ power dt (trapezoid rule) from the first sample at or after start_s.

    Parameters
    ----------
    time_s : ndarray, (T,)
        Sample times, s.
    power_w : ndarray, (T,) or (T, m)
        Power, W.
    start_s : float, optional
        Start of the integral, s; default the first sample.

    Returns
    -------
    ndarray, shape of ``power_w``
        Energy, J; zero before the start.
    """
    t = np.asarray(time_s, dtype=float)
    total = cumulative_trapezoid(np.asarray(power_w, dtype=float), t, axis=0, initial=0.0)
    if start_s is None:
        return total
    i0 = min(int(np.searchsorted(t, start_s)), t.size - 1)
    total = total - total[i0]
    total[:i0] = 0.0
    return total


def dissipation_share_percent(dissipated_j: np.ndarray, entering_j: np.ndarray) -> np.ndarray:
    """Cumulative dissipation share, 100 · dissipated / entering (the consistent counterpart of Eq. 24).

    Parameters
    ----------
    dissipated_j : ndarray, (T,) or (T, m)
        Cumulative energy dissipated (per NES), J.
    entering_j : ndarray, (T,)
        Cumulative energy entering through the clutch damper, J.

    Returns
    -------
    ndarray, shape of ``dissipated_j``
        Share, %; NaN where nothing has entered yet (entering ≤ 0).
    """
    entering = np.asarray(entering_j, dtype=float)
    dissipated = np.asarray(dissipated_j, dtype=float)
    if dissipated.ndim > entering.ndim:
        entering = entering[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(entering > 0, 100.0 * dissipated / entering, np.nan)


__all__ = ["clutch_input_power", "cumulative_energy", "damper_power", "dissipation_share_percent", "eq24_percent"]
