"""Locked (Eq. 15-17) and active (Eq. 9-14) NES systems in vibration coordinates.

The equations are written for x = θ − r·φ(t), the motion about the kinematic
rigid-body rotation r·φ with the mean flywheel rotation φ (r from the gear
ratios).  Caughey's C then acts on the vibration only: applied to absolute
speeds, C·r·φ̇ would be a spurious drag of kN·m.  With K·r = k1·e_clutch the
equations become

    M ẍ + C ẋ + K x + Σn s_n(x) b_n = G · [f1(t), φ̈(t), τ(t)]

with f1 = k1·(θ1 − φ) + c1·(θ̇1 − φ̇) the oscillating flywheel torque through
the clutch damper, −M·r·φ̈ the inertial load of the run-up and τ the road
torque on each tyre (Eq. 1-3).

Departures from the printed equations:
- Eq. 9 prints an 11-row right-hand side with τl, τr in rows 7-8; they act on
  the tyre rows 6-7 as in Eq. 4.
- Eq. 12 omits cn on the clutch diagonal; the NES damper acts on the relative
  velocity of NES and clutch, so +cn sits on both diagonals (the matrix is then
  symmetric and dissipative).
- Eq. 15 prints c1·θ1 for c1·θ̇1.
- Eq. 4/9 put c1·θ̇1 on the right-hand side while C (Caughey) already holds
  the drivetrain's damping; we keep that split and apply c1 to the flywheel's
  oscillation θ̇1 − φ̇ only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.drivetrain import DOF_NAMES, Drivetrain
from pipeline.model.nes import Design

#: Inputs u(t) of G: flywheel coupling torque f1 (N·m), mean flywheel
#: acceleration φ̈ (rad/s²), road torque on each tyre τ (N·m).
INPUT_NAMES = ("flywheel_torque", "flywheel_mean_accel", "tyre_torque")
TYRE_DOFS = (5, 6)
CLUTCH = 0
GEARBOX = 1  # θ4 row; θ3 = η1·θ4


@dataclass(frozen=True)
class VibrationSystem:
    """Matrices of one model (locked or active) in vibration coordinates, SI units."""

    kind: str  # "locked" or "active"
    dof_names: tuple[str, ...]
    mass: np.ndarray  # (n,) diagonal inertia, kg·m²
    damping: np.ndarray  # (n, n) N·m·s/rad
    stiffness: np.ndarray  # (n, n) N·m/rad
    rigid: np.ndarray  # (n,) rigid-body ratios r
    forcing: np.ndarray  # (n, 3) G
    kn: np.ndarray  # (m,) cubic NES stiffnesses, N·m/rad³
    nes_dofs: np.ndarray  # (m,) DOF index of each NES
    cn: np.ndarray  # (m,) NES dampers, N·m·s/rad
    eta1: float
    _static_stiffness: np.ndarray  # drivetrain K for the quasi-static start
    _static_forcing: np.ndarray  # drivetrain G with the NES inertia on the clutch

    @property
    def n_dof(self) -> int:
        return self.mass.size

    def nonlinear_matrix(self) -> np.ndarray:
        """Matrix B placing the NES spring forces: column b_n = −e_clutch + e_NES.

        Returns
        -------
        ndarray, (n, m)
            Entries −1, 0, 1 (dimensionless); the force term is B·s, s from ``nes_forces``.
        """
        b = np.zeros((self.n_dof, self.kn.size))
        for j, dof in enumerate(self.nes_dofs):
            b[CLUTCH, j] = -1.0
            b[dof, j] = 1.0
        return b

    def nes_forces(self, x: np.ndarray) -> np.ndarray:
        """Cubic NES spring forces s_n = kn (x_clutch − x_NES)³.

        Parameters
        ----------
        x : ndarray, (..., n)
            Angles about the rigid rotation, rad.

        Returns
        -------
        ndarray, (..., m)
            s_n, N·m.
        """
        rel = x[..., CLUTCH, None] - x[..., self.nes_dofs]
        return self.kn * rel**3

    def quasi_static(self, u: np.ndarray, du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Windup x0 and its rate v0 under the loads u(0), u̇(0), ignoring vibration.

        Each NES sits at the offset where its cubic spring carries its own
        inertial load: kn·(x_NES − x_clutch)³ = −Jn·φ̈.

        Parameters
        ----------
        u : ndarray, (3,)
            Inputs [f1 (N·m), φ̈ (rad/s²), τ (N·m)] at the start.
        du : ndarray, (3,)
            Their time derivatives (N·m/s, rad/s³, N·m/s).

        Returns
        -------
        x0 : ndarray, (n,)
            Angles, rad.
        v0 : ndarray, (n,)
            Rates, rad/s.
        """
        nd = self._static_stiffness.shape[0]
        x0 = np.zeros(self.n_dof)
        v0 = np.zeros(self.n_dof)
        x0[:nd] = np.linalg.solve(self._static_stiffness, self._static_forcing @ u)
        v0[:nd] = np.linalg.solve(self._static_stiffness, self._static_forcing @ du)
        for j, dof in enumerate(self.nes_dofs):
            x0[dof] = x0[CLUTCH] + np.cbrt(-self.mass[dof] * u[1] / self.kn[j])
            v0[dof] = v0[CLUTCH]
        return x0, v0

    def potential_energy(self, x: np.ndarray) -> np.ndarray:
        """Potential energy ½ xᵀKx + Σ ¼ kn Δ⁴ (Δ the NES-clutch relative angle).

        Parameters
        ----------
        x : ndarray, (..., n)
            Angles about the rigid rotation, rad.

        Returns
        -------
        ndarray, (...)
            Energy, J.
        """
        linear = 0.5 * np.einsum("...i,ij,...j->...", x, self.stiffness, x)
        rel = x[..., CLUTCH, None] - x[..., self.nes_dofs]
        return linear + 0.25 * np.sum(self.kn * rel**4, axis=-1)

    def kinetic_energy(self, v: np.ndarray) -> np.ndarray:
        """Kinetic energy ½ Σ M_i v_i² about the rigid rotation.

        Parameters
        ----------
        v : ndarray, (..., n)
            Rates about the rigid rotation, rad/s.

        Returns
        -------
        ndarray, (...)
            Energy, J.
        """
        return 0.5 * np.sum(self.mass * v**2, axis=-1)

    def dissipation_power(self, v: np.ndarray) -> np.ndarray:
        """Power dissipated vᵀ C v: structural plus NES damping.

        Parameters
        ----------
        v : ndarray, (..., n)
            Rates about the rigid rotation, rad/s.

        Returns
        -------
        ndarray, (...)
            Power, W.
        """
        return np.einsum("...i,ij,...j->...", v, self.damping, v)


def _forcing_matrix(mass: np.ndarray, rigid: np.ndarray) -> np.ndarray:
    G = np.zeros((mass.size, 3))
    G[CLUTCH, 0] = 1.0
    G[:, 1] = -mass * rigid
    G[TYRE_DOFS, 2] = 1.0
    return G


def locked_system(drivetrain: Drivetrain, design: Design) -> VibrationSystem:
    """The locked system of Eq. 15-17: the NES inertias added to the clutch, Caughey damping C_x.

    Parameters
    ----------
    drivetrain : Drivetrain
        The drivetrain's parameters.
    design : Design
        The NESs whose inertia rides on the clutch.

    Returns
    -------
    VibrationSystem
        n = 7: ``mass`` Ĵ (7,), kg·m²; ``damping`` C_x (7, 7), N·m·s/rad;
        ``stiffness`` K (7, 7), N·m/rad; ``forcing`` Ĝ (7, 3); no NES (m = 0).
    """
    J3 = drivetrain.J3
    Jhat = np.diag(drivetrain.inertia_matrix(design.total_inertia(J3)))
    K = drivetrain.stiffness_matrix()
    r = drivetrain.rigid_body_vector()
    G = _forcing_matrix(Jhat, r)
    empty = np.zeros(0)
    return VibrationSystem(
        "locked",
        DOF_NAMES,
        Jhat,
        drivetrain.caughey_damping(design.total_inertia(J3)),
        K,
        r,
        G,
        empty,
        np.zeros(0, dtype=np.int64),
        empty,
        drivetrain.eta1,
        K,
        G,
    )


def active_system(drivetrain: Drivetrain, design: Design, locked: VibrationSystem | None = None) -> VibrationSystem:
    """The active system of Eq. 9-14 for the m NESs of ``design``: NESs as extra DOFs on the clutch, drivetrain
    damping C_x (Eq. 12); ``locked``, the design's locked system if already built, lends its drivetrain part.

    n = 7 + m: ``mass`` (n,), kg·m²; ``damping`` (n, n) with the NES dampers cn, N·m·s/rad; ``stiffness`` (n, n),
    N·m/rad (the NES rows zero: their cubic springs act through ``nes_forces``); ``forcing`` (n, 3); ``kn``,
    ``cn``, ``nes_dofs`` (m,).
    """
    locked = locked if locked is not None else locked_system(drivetrain, design)
    m = len(design.nes)
    n = locked.n_dof + m
    J3 = drivetrain.J3
    Jn = np.array([s.inertia(J3) for s in design.nes])
    cn = np.array([s.cn for s in design.nes])
    mass = np.concatenate([np.diag(drivetrain.inertia_matrix()), Jn])
    C = np.zeros((n, n))
    C[:7, :7] = locked.damping
    nes_dofs = np.arange(7, n)
    for j, dof in enumerate(nes_dofs):
        C[CLUTCH, CLUTCH] += cn[j]
        C[CLUTCH, dof] = C[dof, CLUTCH] = -cn[j]
        C[dof, dof] = cn[j]
    K = np.zeros((n, n))
    K[:7, :7] = locked.stiffness
    r = np.concatenate([locked.rigid, np.ones(m)])
    names = DOF_NAMES + tuple(f"thetan{j + 1}" for j in range(m))
    return VibrationSystem(
        "active",
        names,
        mass,
        C,
        K,
        r,
        _forcing_matrix(mass, r),
        np.array([s.kn for s in design.nes]),
        nes_dofs,
        cn,
        drivetrain.eta1,
        locked.stiffness,
        locked.forcing,
    )
