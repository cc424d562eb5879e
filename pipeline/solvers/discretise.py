"""Exact discretisation of the linear part for the exponential integrator.

The first-order form z = [x, ẋ] of a VibrationSystem reads
    ż = A z + B w(t, z),  w = [u(t), s(x)]
with A holding the linear mass, damping and stiffness and w the external
inputs u and the cubic NES forces s.  The integrator (ETDRK4, Cox & Matthews
2002) needs e^{hA}, e^{hA/2} and the φ-functions φk(hA)·B; they come from
one matrix exponential of an augmented matrix (Al-Mohy & Higham 2011), so
the heavily damped, stiff 700/1100 Hz modes cost nothing in step size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from pipeline.model.systems import GEARBOX, VibrationSystem


@dataclass(frozen=True)
class Discretisation:
    """ETDRK4 coefficient matrices of one system at step ``dt_s``."""

    E: np.ndarray  # e^{hA}
    Eh: np.ndarray  # e^{hA/2}
    P1h: np.ndarray  # (h/2) φ1(hA/2) B
    Q1: np.ndarray  # h (φ1 − 3φ2 + 4φ3) B
    Q2: np.ndarray  # h (2φ2 − 4φ3) B
    Q3: np.ndarray  # h (4φ3 − φ2) B
    A_acc: np.ndarray  # row of A giving ẍ4 (gearbox output shaft)
    B_acc: np.ndarray  # row of B giving ẍ4


def first_order(system: VibrationSystem) -> tuple[np.ndarray, np.ndarray]:
    """A (2n×2n) and B (2n×(3+m)) of ż = A z + B w."""
    n = system.n_dof
    inv_m = 1.0 / system.mass
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -inv_m[:, None] * system.stiffness
    A[n:, n:] = -inv_m[:, None] * system.damping
    inputs = np.hstack([system.forcing, system.nonlinear_matrix()])
    B = np.zeros((2 * n, inputs.shape[1]))
    B[n:] = inv_m[:, None] * inputs
    return A, B


def phi_functions(L: np.ndarray, B: np.ndarray, order: int = 3) -> list[np.ndarray]:
    """[e^L, φ1(L)B, ..., φ_order(L)B] from one augmented exponential."""
    s, p = B.shape
    size = s + order * p
    M = np.zeros((size, size))
    M[:s, :s] = L
    M[:s, s : s + p] = B
    for k in range(1, order):
        M[s + (k - 1) * p : s + k * p, s + k * p : s + (k + 1) * p] = np.eye(p)
    X = expm(M)
    return [X[:s, :s]] + [X[:s, s + k * p : s + (k + 1) * p] for k in range(order)]


def discretise(system: VibrationSystem, dt_s: float) -> Discretisation:
    A, B = first_order(system)
    h = dt_s
    E, phi1, phi2, phi3 = phi_functions(h * A, B)
    Eh, phi1h = phi_functions(0.5 * h * A, B, order=1)
    n = system.n_dof
    return Discretisation(
        E=E,
        Eh=Eh,
        P1h=0.5 * h * phi1h,
        Q1=h * (phi1 - 3 * phi2 + 4 * phi3),
        Q2=h * (2 * phi2 - 4 * phi3),
        Q3=h * (4 * phi3 - phi2),
        A_acc=A[n + GEARBOX].copy(),
        B_acc=B[n + GEARBOX].copy(),
    )
