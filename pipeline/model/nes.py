"""Cubic nonlinear energy sinks and NES designs (Eq. 9-14)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NES:
    """One cubic NES attached to the clutch disc.

    kn: cubic stiffness, N·m/rad³; Jn_percent: inertia as % of the gearbox
    input shaft inertia J3 (as Table 2 gives it); cn: linear damper on the
    NES-clutch relative velocity, N·m·s/rad.
    """

    kn: float
    Jn_percent: float
    cn: float

    def __post_init__(self):
        for name, positive in (("kn", True), ("Jn_percent", True), ("cn", False)):
            value = getattr(self, name)
            ok = np.isfinite(value) and (value > 0 if positive else value >= 0)
            if not ok:
                kind = "positive" if positive else "non-negative"
                raise ValueError(f"NES {name} must be a {kind} finite number, got {value!r}")

    def inertia(self, J3: float) -> float:
        """Jn in kg·m² for a gearbox input shaft of inertia J3 (kg·m²)."""
        return self.Jn_percent / 100.0 * J3


@dataclass(frozen=True)
class Design:
    """A set of NESs in parallel to the clutch (the paper uses two)."""

    nes: tuple[NES, ...]
    name: str = "design"

    def __post_init__(self):
        object.__setattr__(self, "nes", tuple(self.nes))

    @classmethod
    def from_arrays(cls, kn, Jn_percent, cn, name: str = "design") -> Design:
        """A design of m NESs from per-NES arrays.

        Parameters
        ----------
        kn : array_like, (m,)
            Cubic stiffnesses, N·m/rad³.
        Jn_percent : array_like, (m,)
            Inertias, % of J3.
        cn : array_like, (m,)
            Dampers, N·m·s/rad.
        name : str
            The design's name.

        Returns
        -------
        Design
        """
        return cls(tuple(NES(float(k), float(j), float(c)) for k, j, c in zip(kn, Jn_percent, cn)), name)

    @property
    def inertia_percent(self) -> float:
        """Total NES inertia as % of J3 (the paper's constraint: ≤ 15 %)."""
        return float(sum(n.Jn_percent for n in self.nes))

    def total_inertia(self, J3: float) -> float:
        return sum(n.inertia(J3) for n in self.nes)

    def only(self, index: int) -> Design:
        """This design with only its NES number ``index`` (0-based), as in Fig. 6."""
        return Design((self.nes[index],), f"{self.name}[NES{index + 1}]")
