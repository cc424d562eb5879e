"""Modal coordinates and modal energies of the drivetrain (paper Eq. 20-22).

**Which modes.**  Both models, locked and active, are expressed in the same
basis: the mass-normalised modes Φ of the *locked* system (Ĵ, K) (Eq. 16-17),
Φᵀ Ĵ Φ = I, Φᵀ K Φ = diag(ω²), with the locked modal damping Φᵀ C_x Φ =
diag(2 ζ ω).  The paper prints Eq. 19a-20 with the drivetrain's J (no NES
inertia) and claims Ĉ diagonal; that claim holds only in the (Ĵ, K) basis,
because the active model's drivetrain damping is C_x, the Caughey matrix of
(Ĵ, K) (Eq. 12, 17).  In this basis

- the locked model is exactly decoupled: without the NES there is no
  exchange of energy between modes, and λ_i = ζ_i ω_i is exactly the damping
  of coordinate q_i (the normalisation of Eq. 23);
- the active model's drivetrain equations are the locked modal equations
  plus one force on the clutch, Σ Jn (ẍ_clutch − ẍ_n), which vanishes when
  the NESs ride locked on the clutch: any difference between the two models'
  modal energies is caused by the NESs' relative motion.

The price: the modal energies of the active model count the NES inertia as if
it moved with the clutch, Σ E_i = ½ ẋᵀ Ĵ ẋ + ½ xᵀ K x, so the active system's
mechanical energy is Σ E_i + E_NES − ½ (Σ Jn) ẋ_clutch² (see ``nes_energy``).
The NES inertia is 2.6 % of the clutch's for the paper's design, so the
modes of (J, K) and (Ĵ, K) differ by < 0.2 % in frequency.

**Rigid-body rotation.**  The simulator's states are already about the rigid
rotation r·φ with the mean flywheel rotation (vibration coordinates), which is
how the paper suppresses the rigid-body mode ("subtracting the rotation due
to the corresponding mean velocity").  What remains includes the
quasi-static windup of the shafts under the slowly varying loads (the run-up's
inertial load and the road torque), which would dominate the energies of the
1-2 Hz modes as static potential energy ½ ω² q².  ``quasi_static_windup``
gives it, and the analysis subtracts it by default, so that E_i is the energy
of the vibration about the windup.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.drivetrain import Modes
from pipeline.model.systems import VibrationSystem


def modal_coordinates(x: np.ndarray, modes: Modes) -> np.ndarray:
    """Eq. 20 inverted: modal coordinates q = Φᵀ J x of drivetrain angles x (or q̇ of rates ẋ).

    Φ = J^{-1/2} V (the paper's Eq. 20 with V orthonormal) is ``modes.shapes``,
    mass-normalised against ``modes.inertia`` (Φᵀ J Φ = I), so Φᵀ J inverts
    x = Φ q exactly.

    Parameters
    ----------
    x : ndarray, (..., 7)
        Drivetrain angles, rad (or rates, rad/s), e.g. (T, 7).
    modes : Modes
        The basis: ``shapes`` (7, 7), ``inertia`` (7, 7), kg·m².

    Returns
    -------
    ndarray, (..., 7)
        q, rad·√(kg·m²) (rad/s·√(kg·m²) for rates); mode i in column i − 1.
    """
    x = np.asarray(x, dtype=float)
    return x @ (modes.inertia @ modes.shapes)


def physical_coordinates(q: np.ndarray, modes: Modes) -> np.ndarray:
    """Eq. 20: drivetrain angles x = Φ q from modal coordinates.

    Parameters
    ----------
    q : ndarray, (..., 7)
        Modal coordinates, rad·√(kg·m²).
    modes : Modes
        The basis: ``shapes`` Φ (7, 7).

    Returns
    -------
    ndarray, (..., 7)
        Drivetrain angles, rad.
    """
    return np.asarray(q, dtype=float) @ modes.shapes.T


def modal_energy(q: np.ndarray, q_dot: np.ndarray, omega_rad_s: np.ndarray) -> np.ndarray:
    """Eq. 22: instantaneous mechanical energy of each mode, E_i = ½ q̇_i² + ½ ω_i² q_i².

    Parameters
    ----------
    q : ndarray, (..., n)
        Mass-normalised modal coordinates, rad·√(kg·m²).
    q_dot : ndarray, (..., n)
        Their rates, rad/s·√(kg·m²).
    omega_rad_s : ndarray, (n,)
        Natural frequencies ω_i, rad/s.

    Returns
    -------
    ndarray, (..., n)
        E_i, J.
    """
    q, q_dot = np.asarray(q, dtype=float), np.asarray(q_dot, dtype=float)
    return 0.5 * q_dot**2 + 0.5 * (np.asarray(omega_rad_s, dtype=float) * q) ** 2


def quasi_static_windup(locked: VibrationSystem, u: np.ndarray, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quasi-static windup x_qs(t) = K⁻¹ Ĝ [0, φ̈, τ] of the drivetrain and its rate.

    The drivetrain's static deflection under the slowly varying loads — the
    run-up's inertial load −Ĵ r φ̈ (NES inertia on the clutch, as it is carried
    quasi-statically) and the road torque τ — without the flywheel torque's
    oscillation f1 (zero mean).

    Parameters
    ----------
    locked : VibrationSystem
        The locked system: ``stiffness`` K (7, 7), N·m/rad, ``forcing`` Ĝ (7, 3).
    u : ndarray, (T, 3)
        The simulator's inputs [f1 (N·m), φ̈ (rad/s²), τ (N·m)]; f1 is ignored.
    time_s : ndarray, (T,)
        Sample times, s.

    Returns
    -------
    x : ndarray, (T, 7)
        Windup, rad.
    rate : ndarray, (T, 7)
        Its time derivative (``np.gradient``), rad/s.
    """
    u = np.array(u, dtype=float, copy=True)
    u[:, 0] = 0.0
    x = np.linalg.solve(locked.stiffness, (locked.forcing @ u.T)).T
    rate = np.gradient(x, np.asarray(time_s, dtype=float), axis=0)
    return x, rate


def nes_energy(nes_inertia_kg_m2, kn, clutch_angle, clutch_rate, nes_angle, nes_rate) -> np.ndarray:
    """Mechanical energy of each NES body, ½ Jn ẋn² + ¼ kn (x_clutch − x_n)⁴.

    The NES's own energy (Eq. 19b: a separate body on a cubic spring).  With
    the modal energies in the locked basis the active system's mechanical
    energy (vibration coordinates) is

        E = Σ_i E_i + Σ_n E_NES,n − ½ (Σ_n Jn) ẋ_clutch²,

    the last term the NES inertia that Σ E_i counts as riding on the clutch.

    Parameters
    ----------
    nes_inertia_kg_m2 : array_like, (m,)
        NES inertias Jn, kg·m².
    kn : array_like, (m,)
        Cubic stiffnesses, N·m/rad³.
    clutch_angle : ndarray, (T,)
        x_clutch, rad.
    clutch_rate : ndarray, (T,)
        ẋ_clutch, rad/s (not used by the NES's own energy).
    nes_angle : ndarray, (T, m)
        x_n, rad.
    nes_rate : ndarray, (T, m)
        ẋ_n, rad/s.

    Returns
    -------
    ndarray, (T, m)
        E_NES,n, J.
    """
    jn, kn = np.asarray(nes_inertia_kg_m2, dtype=float), np.asarray(kn, dtype=float)
    rel = np.asarray(clutch_angle, dtype=float)[:, None] - np.asarray(nes_angle, dtype=float)
    return 0.5 * jn * np.asarray(nes_rate, dtype=float) ** 2 + 0.25 * kn * rel**4


def drivetrain_states(system: VibrationSystem, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drivetrain angles and rates of one model's states, NES DOFs dropped.

    Parameters
    ----------
    system : VibrationSystem
        The model (n DOFs: 7 drivetrain, then the NESs).
    states : ndarray, (T, 2n)
        [x, ẋ] about the rigid rotation, rad and rad/s.

    Returns
    -------
    x : ndarray, (T, 7)
        Drivetrain angles, rad.
    v : ndarray, (T, 7)
        Their rates, rad/s.
    """
    n = system.n_dof
    return states[:, :7], states[:, n : n + 7]


def locked_modes(locked: VibrationSystem) -> Modes:
    """The analysis basis of both models: the locked system's modes (Ĵ, K) with its modal damping.

    Parameters
    ----------
    locked : VibrationSystem
        The locked system (7 DOFs): ``mass`` Ĵ (7,), kg·m², ``stiffness``
        (7, 7), N·m/rad, ``damping`` C_x (7, 7), N·m·s/rad.

    Returns
    -------
    Modes
        ``omega`` (7,), rad/s, ascending; ``shapes`` Φ (7, 7) with Φᵀ Ĵ Φ = I;
        ``zeta`` (7,) from Φᵀ C_x Φ = diag(2 ζ ω); ``inertia`` diag(Ĵ) (7, 7), kg·m².
    """
    modes = Modes.of(np.diag(locked.mass), locked.stiffness, np.zeros(locked.n_dof))
    # ζ of the locked Caughey matrix: Φᵀ C_x Φ = diag(2 ζ ω)
    zeta = np.diag(modes.shapes.T @ locked.damping @ modes.shapes) / (2.0 * modes.omega)
    return Modes(modes.omega, modes.shapes, zeta, modes.inertia)


__all__ = [
    "drivetrain_states",
    "locked_modes",
    "modal_coordinates",
    "modal_energy",
    "nes_energy",
    "physical_coordinates",
    "quasi_static_windup",
]
