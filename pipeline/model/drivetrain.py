"""The paper's 7-DOF front-wheel-drive drivetrain (Eq. 4-8).

Degrees of freedom, in this order (the paper's): θ2 clutch disc, θ4 gearbox
output shaft (the input shaft θ3 = η1·θ4 is reflected onto it), θ6
differential output (θ5 = η2·θ6 reflected), θ7 and θ8 the half-shafts, θl and
θr the tyres.  The flywheel rotation θ1(t) is prescribed and drives the clutch
disc through the clutch damper k1, c1.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from scipy.linalg import eigh

from pipeline.model.road_load import RoadLoad
from pipeline.parameter_sets import PAPER_TABLE1_DAMPING_RATIOS

DOF_NAMES = ("theta2", "theta4", "theta6", "theta7", "theta8", "thetal", "thetar")
N_DOF = len(DOF_NAMES)


@dataclass(frozen=True)
class Drivetrain:
    """Drivetrain parameters under the paper's symbols, SI units.

    Inertias J* in kg·m², stiffnesses k* in N·m/rad, c1 in N·m·s/rad, the gear
    ratios eta1 (gearbox, θ3/θ4) and eta2 (final drive, θ5/θ6) dimensionless,
    zeta1..zeta7 the modal damping ratios of Eq. 8 (Table 1 by default).
    """

    J2: float
    J3: float
    J4: float
    J5: float
    J6: float
    J7: float
    J8: float
    Jl: float
    Jr: float
    k1: float
    k2: float
    k3: float
    k4: float
    k5: float
    k6: float
    k7: float
    eta1: float
    eta2: float
    c1: float
    zeta: tuple[float, ...] = PAPER_TABLE1_DAMPING_RATIOS
    road_load: RoadLoad = field(default_factory=RoadLoad)

    def __post_init__(self):
        for f in fields(self):
            if f.name in ("zeta", "road_load"):
                continue
            value = getattr(self, f.name)
            allowed = value >= 0 if f.name == "c1" else value > 0
            if not (np.isfinite(value) and allowed):
                kind = "non-negative" if f.name == "c1" else "positive"
                raise ValueError(f"{f.name} must be a {kind} finite number, got {value!r}")
        if len(self.zeta) != N_DOF:
            raise ValueError(f"zeta needs {N_DOF} modal damping ratios, got {len(self.zeta)}")
        for i, z in enumerate(self.zeta, start=1):
            if not np.isfinite(z) or not 0.0 <= z < 1.0:
                raise ValueError(f"zeta{i} must lie in [0, 1) (underdamped modes), got {z!r}")

    # -- Eq. 5 -------------------------------------------------------------
    def inertia_matrix(self, extra_clutch_inertia: float = 0.0) -> np.ndarray:
        """Inertia matrix J of Eq. 5 (Ĵ of Eq. 16 with the NES inertias as ``extra_clutch_inertia``).

        Parameters
        ----------
        extra_clutch_inertia : float
            Inertia added to the clutch disc J2, kg·m².

        Returns
        -------
        ndarray, (7, 7)
            Diagonal, kg·m², DOFs in ``DOF_NAMES`` order.
        """
        return np.diag(
            [
                self.J2 + extra_clutch_inertia,
                self.J3 * self.eta1**2 + self.J4,
                self.J5 * self.eta2**2 + self.J6,
                self.J7,
                self.J8,
                self.Jl,
                self.Jr,
            ]
        )

    # -- Eq. 6 -------------------------------------------------------------
    def stiffness_matrix(self) -> np.ndarray:
        """Stiffness matrix K of Eq. 6; k1 grounds the clutch on the prescribed flywheel.

        Returns
        -------
        ndarray, (7, 7)
            Symmetric, positive definite, N·m/rad, DOFs in ``DOF_NAMES`` order.
        """
        k1, k2, k3, k4, k5, k6, k7 = (self.k1, self.k2, self.k3, self.k4, self.k5, self.k6, self.k7)
        e1, e2 = self.eta1, self.eta2
        return np.array(
            [
                [k1 + k2, -k2 * e1, 0, 0, 0, 0, 0],
                [-k2 * e1, k2 * e1**2 + k3, -k3 * e2, 0, 0, 0, 0],
                [0, -k3 * e2, k3 * e2**2 + k4 + k5, -k4, -k5, 0, 0],
                [0, 0, -k4, k4 + k6, 0, -k6, 0],
                [0, 0, -k5, 0, k5 + k7, 0, -k7],
                [0, 0, 0, -k6, 0, k6, 0],
                [0, 0, 0, 0, -k7, 0, k7],
            ],
            dtype=float,
        )

    def rigid_body_vector(self) -> np.ndarray:
        """Kinematic ratios r: θ = r·φ is a rigid rotation with the flywheel's φ.

        K·r = k1·e_clutch, so the rigid rotation strains only the clutch damper
        against the flywheel, which turns with it.

        Returns
        -------
        ndarray, (7,)
            r, rad per rad of flywheel rotation (dimensionless).
        """
        g = 1.0 / self.eta1
        w = g / self.eta2
        return np.array([1.0, g, w, w, w, w, w])

    def gearbox_input_ratio(self) -> float:
        """θ3 = η1·θ4: the gearbox input shaft is read off the θ4 coordinate."""
        return self.eta1

    def modes(self, extra_clutch_inertia: float = 0.0) -> Modes:
        """Mass-normalised undamped modes of (J, K) (Ĵ with ``extra_clutch_inertia``), Vᵀ J V = I.

        Parameters
        ----------
        extra_clutch_inertia : float
            Inertia added to the clutch disc, kg·m².

        Returns
        -------
        Modes
            ``omega`` (7,), rad/s, ascending; ``shapes`` V (7, 7); ``zeta``
            (7,) the Eq. 8 ratios; ``inertia`` J (7, 7), kg·m².
        """
        return Modes.of(self.inertia_matrix(extra_clutch_inertia), self.stiffness_matrix(), self.zeta)

    def caughey_damping(self, extra_clutch_inertia: float = 0.0) -> np.ndarray:
        """Caughey damping matrix of Eq. 7-8 (Eq. 17 for the locked system): C = J V Z Vᵀ J.

        Parameters
        ----------
        extra_clutch_inertia : float
            Inertia added to the clutch disc, kg·m².

        Returns
        -------
        ndarray, (7, 7)
            Symmetric, N·m·s/rad.
        """
        return self.modes(extra_clutch_inertia).caughey_damping()

    def parameters(self) -> dict[str, float]:
        """Every parameter under the paper's symbols (road-load constants included)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("zeta", "road_load")}
        out.update({f"zeta{i}": z for i, z in enumerate(self.zeta, start=1)})
        out.update(self.road_load.parameters())
        return out


@dataclass(frozen=True)
class Modes:
    """Undamped modes of a classically (Caughey) damped system."""

    omega: np.ndarray  # rad/s, ascending
    shapes: np.ndarray  # columns: mass-normalised mode shapes, Vᵀ J V = I
    zeta: np.ndarray
    inertia: np.ndarray

    @classmethod
    def of(cls, inertia: np.ndarray, stiffness: np.ndarray, zeta) -> Modes:
        """Undamped modes from the generalised eigenproblem K v = ω² J v.

        Parameters
        ----------
        inertia : ndarray, (n, n)
            Inertia matrix J, kg·m².
        stiffness : ndarray, (n, n)
            Stiffness matrix K, N·m/rad; must be positive definite.
        zeta : array_like, (n,)
            Modal damping ratios (dimensionless), kept as given.

        Returns
        -------
        Modes
            ``omega`` (n,), rad/s, ascending; ``shapes`` (n, n), columns with Vᵀ J V = I.
        """
        w2, V = eigh(stiffness, inertia)
        if np.any(w2 <= 0):
            raise ValueError("the stiffness matrix is not positive definite: the drivetrain has a free rigid-body mode")
        return cls(np.sqrt(w2), V, np.asarray(zeta, dtype=float), inertia)

    @property
    def frequency_hz(self) -> np.ndarray:
        """Undamped natural frequencies ω/(2π), (n,), Hz."""
        return self.omega / (2 * np.pi)

    def caughey_damping(self) -> np.ndarray:
        """Caughey damping of Eq. 7 with Eq. 8's Z = diag(2 ζi ωi): gives Vᵀ C V = Z exactly.

        Returns
        -------
        ndarray, (n, n)
            C, N·m·s/rad.
        """
        J, V = self.inertia, self.shapes
        Z = np.diag(2.0 * self.zeta * self.omega)
        return J @ V @ Z @ V.T @ J

    def dominant_dofs(self, count: int = 2, names=DOF_NAMES) -> list[list[str]]:
        """Per mode, the DOFs with the largest share of the mode's kinetic energy."""
        share = np.diag(self.inertia)[:, None] * self.shapes**2
        return [[names[j] for j in np.argsort(-share[:, i])[:count]] for i in range(share.shape[1])]
