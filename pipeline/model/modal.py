"""Modal summary of a damped linear system, from its state-space eigenvalues."""

from __future__ import annotations

import numpy as np
from scipy.linalg import eig

from pipeline.model.drivetrain import DOF_NAMES, Modes


def modal_table(inertia: np.ndarray, damping: np.ndarray, stiffness: np.ndarray, dof_names=DOF_NAMES) -> list[dict]:
    """Per mode: undamped natural frequency (Hz), damping ratio and dominant DOFs.

    The damping ratio is read off the eigenvalues λ of the first-order system,
    ζ = −Re λ / |λ|, so it checks Caughey's construction rather than repeating it.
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
        rows.append({"frequency_hz": float(np.abs(lam[i]) / (2 * np.pi)),
                     "damping_ratio": float(-np.real(lam[i]) / np.abs(lam[i])),
                     "dominant_dofs": dominant[i]})
    return rows
