"""Modal summary of a damped linear system, from its state-space eigenvalues."""

from __future__ import annotations

import numpy as np
from scipy.linalg import eig

from pipeline.model.drivetrain import DOF_NAMES, Modes


def modal_table(inertia: np.ndarray, damping: np.ndarray, stiffness: np.ndarray, dof_names=DOF_NAMES) -> list[dict]:
    """Per mode: undamped natural frequency, damping ratio and dominant DOFs.

    The damping ratio is read off the eigenvalues λ of the first-order system,
    ζ = −Re λ / |λ|, so it checks Caughey's construction rather than repeating it.

    Parameters
    ----------
    inertia : ndarray, (n, n)
        Inertia matrix, kg·m².
    damping : ndarray, (n, n)
        Damping matrix, N·m·s/rad.
    stiffness : ndarray, (n, n)
        Stiffness matrix, N·m/rad.
    dof_names : sequence of n str
        Names of the DOFs.

    Returns
    -------
    list of n dict
        In ascending |λ|: ``frequency_hz`` |λ|/(2π), Hz; ``damping_ratio``
        (dimensionless); ``dominant_dofs`` the names with the largest share
        of the mode's kinetic energy.
    """
    n = inertia.shape[0]
    inv = np.linalg.inv(inertia)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-inv @ stiffness, -inv @ damping]])
    lam = eig(A, right=False)
    lam = lam[np.imag(lam) > 0] if np.sum(np.imag(lam) > 0) == n else lam[np.argsort(-np.imag(lam))[:n]]
    lam = lam[np.argsort(np.abs(lam))]
    dominant = Modes.of(inertia, stiffness, np.zeros(n)).dominant_dofs(names=dof_names)
    rows = []
    for i in range(n):
        rows.append(
            {
                "frequency_hz": float(np.abs(lam[i]) / (2 * np.pi)),
                "damping_ratio": float(-np.real(lam[i]) / np.abs(lam[i])),
                "dominant_dofs": dominant[i],
            }
        )
    return rows
