"""Modal discretisation of the linear part for the exponential Adams integrator.

The first-order form z = [x, ẋ] of a VibrationSystem reads

    ż = A z + B w(t, z),   w = [u(t), s(x)]

with A the linear mass, damping and stiffness, u the external inputs and s
the cubic NES forces.  A is diagonalised once, A = W Λ W⁻¹, so that each
modal coordinate obeys η̇k = λk ηk + (W⁻¹B w)k: the heavily damped, stiff
700/1100 Hz modes are propagated exactly by e^{hλ} and cost nothing in step
size, and the step only has to resolve the inputs and the NES oscillations.
Of each complex-conjugate pair only one member is kept (z is real), and the
kept modes are ordered complex first, real after (each group in the order
numpy's eig returns them): a real mode's tables are real, so the kernel
steps its real part only.

Over a step the input term is replaced by its Adams interpolation polynomial
through the last k values (predictor); the integral ∫₀¹ e^{(1−θ)hλ} ℓj(θ) dθ
against each Lagrange basis polynomial ℓj gives the weights, computed by
Gauss-Legendre quadrature (exact to rounding for |hλ| of a few units).

The corrector interpolates through the new value and the same k old ones
(k + 1 points, one order more).  The two polynomials differ by
(F_{n+1} − P(t_{n+1})) · ω(θ), ω(θ) = Π_{j<k} (θ + j)/k!, so

    η^C = η^P + γ ⊙ (F_{n+1} − Σj αj F_{n−j}),   γ = h ∫₀¹ e^{(1−θ)hλ} ω(θ) dθ,

with αj = ℓj(1) the extrapolation weights, the same for every mode: the
difference is formed on the few inputs w = [u, s] and mapped to the modes
once, and the corrector needs no second sum over the modal history.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from pipeline.model.systems import CLUTCH, GEARBOX, VibrationSystem

#: NES dampers below this (N·m·s/rad) are raised to it: an undamped NES makes
#: A defective (a Jordan block at λ = 0) and not diagonalisable.
MIN_NES_DAMPING = 1e-9
#: Largest 2-norm condition number of the modal basis W accepted (beyond it A is nearly defective).
MAX_CONDITION = 1e10


class DiscretisationError(ValueError):
    """The linear part of a system cannot be diagonalised accurately."""


@dataclass(frozen=True)
class ModalDiscretisation:
    """Exponential Adams coefficients of one system at step ``dt_s``, order ``order``."""

    propagator: np.ndarray  # (q,) e^{hλ}
    predictor: np.ndarray  # (order, order, q): [k-1, j] weight of F_{n-j} with k points
    corrector: np.ndarray  # (order, q): [k-1] γ, the weight of the new input's surprise with k + 1 points
    extrapolation: np.ndarray  # (order, order): [k-1, j] weight of w_{n-j} in P(t_{n+1}) with k points
    input_modal: np.ndarray  # (q, p) W⁻¹B, rows of the kept modes
    nes_rows: np.ndarray  # (m, q) x_clutch − x_NES = Re(row · η)
    accel_row: np.ndarray  # (q,) ẍ4 = Re(row · η) + accel_input · w
    accel_input: np.ndarray  # (p,)
    reconstruct: np.ndarray  # (2n, q) z = Re(reconstruct · η)
    project: np.ndarray  # (q, 2n) η = project · z
    complex_modes: int  # the first complex_modes modes are complex, the others real (no imaginary parts)


def first_order(system: VibrationSystem) -> tuple[np.ndarray, np.ndarray]:
    """A (2n×2n) and B (2n×(3+m)) of ż = A z + B w."""
    n = system.n_dof
    inv_m = 1.0 / system.mass
    damping = system.damping.copy()
    for j, dof in enumerate(system.nes_dofs):
        floor = MIN_NES_DAMPING - system.cn[j]
        if floor > 0:
            damping[CLUTCH, CLUTCH] += floor
            damping[dof, dof] += floor
            damping[CLUTCH, dof] -= floor
            damping[dof, CLUTCH] -= floor
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -inv_m[:, None] * system.stiffness
    A[n:, n:] = -inv_m[:, None] * damping
    inputs = np.hstack([system.forcing, system.nonlinear_matrix()])
    B = np.zeros((2 * n, inputs.shape[1]))
    B[n:] = inv_m[:, None] * inputs
    return A, B


GAUSS_POINTS = 24


def _read_only(*arrays: np.ndarray):
    for a in arrays:
        a.flags.writeable = False
    return arrays if len(arrays) > 1 else arrays[0]


@cache
def _gauss() -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre points and weights on [0, 1]."""
    x, wg = np.polynomial.legendre.leggauss(GAUSS_POINTS)
    return _read_only(0.5 * (x + 1.0), 0.5 * wg)


@cache
def extrapolation_weights(k: int) -> np.ndarray:
    """αj = ℓj(1) for the Lagrange basis on the nodes 0, −1, …, −(k−1): P(1) = Σj αj F(−j)."""
    nodes = -np.arange(k, dtype=float)
    alpha = np.ones(k)
    for j in range(k):
        for m in range(k):
            if m != j:
                alpha[j] *= (1.0 - nodes[m]) / (nodes[j] - nodes[m])
    return _read_only(alpha)


@cache
def _lagrange_at_gauss(nodes: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Lagrange basis on ``nodes`` at the Gauss-Legendre points of [0, 1], times the weights."""
    theta, wg = _gauss()
    k = len(nodes)
    basis = np.ones((k, theta.size))
    for j in range(k):
        for m in range(k):
            if m != j:
                basis[j] *= (theta - nodes[m]) / (nodes[j] - nodes[m])
    return basis * wg, theta


def _modal_basis(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kept eigenvalues, complex ones first, their right eigenvectors scaled by 1 or 2, and left rows."""
    lam, W = np.linalg.eig(A)
    scale = np.max(np.abs(lam))
    real = np.abs(lam.imag) <= 1e-9 * scale
    keep = real | (lam.imag > 0)
    if 2 * np.count_nonzero(keep & ~real) + np.count_nonzero(real) != lam.size:
        raise DiscretisationError("the linear part has an unpaired complex eigenvalue")
    try:
        Winv = np.linalg.inv(W)
    except np.linalg.LinAlgError:
        Winv = None
    # κ₂(W) ≤ n·κ₁(W): the SVD of the 2-norm condition number only where the 1-norms' bound (twice over, for
    # the rounding of W⁻¹) does not already keep it below MAX_CONDITION
    if Winv is None or not 2 * W.shape[0] * np.linalg.norm(W, 1) * np.linalg.norm(Winv, 1) <= MAX_CONDITION:
        cond = np.linalg.cond(W)
        if Winv is None or not np.isfinite(cond) or cond > MAX_CONDITION:
            raise DiscretisationError(f"the linear part is nearly defective (condition number {cond:.1e})")
    kept = np.concatenate([np.flatnonzero(keep & ~real), np.flatnonzero(real)])
    weight = np.where(real[kept], 1.0, 2.0)
    reconstruct = W[:, kept] * weight
    project = Winv[kept]
    lam = np.where(real[kept], lam[kept].real + 0j, lam[kept])
    return lam, reconstruct, project


@cache
def _adams_tables(order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mode-independent parts of the weights, for 1 … ``order`` predictor points: the predictor's Lagrange
    basis (order, order, Gauss points), the corrector's ω(θ) (order, Gauss points), both times the Gauss
    weights, and the extrapolation weights αj (order, order); rows k − 1, zero beyond k."""
    theta, wg = _gauss()
    predictor = np.zeros((order, order, theta.size))
    corrector = np.zeros((order, theta.size))
    extrapolation = np.zeros((order, order))
    omega = np.ones_like(theta)
    for k in range(1, order + 1):
        predictor[k - 1, :k] = _lagrange_at_gauss(tuple(-float(j) for j in range(k)))[0]
        omega = omega * (theta + k - 1) / k  # Π_{j<k} (θ + j)/k!
        corrector[k - 1] = wg * omega
        extrapolation[k - 1, :k] = extrapolation_weights(k)
    return _read_only(predictor, corrector, extrapolation)


def discretise(system: VibrationSystem, dt_s: float, order: int) -> ModalDiscretisation:
    A, B = first_order(system)
    lam, reconstruct, project = _modal_basis(A)  # no padding: the kernel's vectors run over systems
    z = dt_s * lam
    if np.max(np.abs(z)) > 20.0:
        raise DiscretisationError(f"step {dt_s:g} s is too long for the fastest mode (|hλ| = {np.max(np.abs(z)):.1f})")
    q = lam.size
    predictor_basis, corrector_basis, extrapolation = _adams_tables(order)
    theta, _ = _gauss()
    kernel = np.exp(np.outer(1.0 - theta, z))
    predictor = dt_s * (predictor_basis @ kernel)
    corrector = dt_s * (corrector_basis @ kernel)
    n = system.n_dof
    nes_rows = np.array([reconstruct[CLUTCH] - reconstruct[dof] for dof in system.nes_dofs]).reshape(-1, q)
    return ModalDiscretisation(
        propagator=np.exp(z),
        predictor=predictor,
        corrector=corrector,
        extrapolation=extrapolation,
        input_modal=project @ B,
        nes_rows=nes_rows,
        accel_row=A[n + GEARBOX] @ reconstruct,
        accel_input=B[n + GEARBOX].copy(),
        reconstruct=reconstruct,
        project=project,
        complex_modes=int(np.count_nonzero(lam.imag != 0.0)),
    )
