"""Parameter values printed in the paper, named after their source.

Drivetrain inertias and stiffnesses are not in the paper: the representative
reference vehicles are data files in ``study_configs/drivetrains``.
"""

#: Table 1: modal damping ratios ζ1..ζ7 (the natural frequencies they belong
#: to are in PAPER_TABLE1_FREQUENCIES_HZ).
PAPER_TABLE1_DAMPING_RATIOS = (0.0065, 0.0065, 0.055, 0.065, 0.75, 0.65, 0.75)

#: Table 1: approximate natural frequencies, Hz (the table prints the last one
#: as ω8: it is ω7).
PAPER_TABLE1_FREQUENCIES_HZ = (1.0, 2.0, 17.0, 18.0, 60.0, 700.0, 1100.0)

#: Eq. 1-3 constants.  rho, CD, Af and rw are not printed in the paper:
#: typical values for a small front-wheel-drive car.  B is printed "6.2-4".
PAPER_ROAD_LOAD = {
    "rw": 0.30,  # m, laden rolling radius (assumed)
    "rho": 1.2,  # kg/m³ (assumed)
    "CD": 0.32,  # (assumed)
    "Af": 2.2,  # m² (assumed)
    "P": 250e3,  # Pa
    "N": 3374.64,  # N, a quarter of the vehicle's weight
    "alpha": -0.003,
    "beta": 0.97,
    "A": 84e-4,  # m²
    "B": 6.2e-4,  # m·s
    "C": 1.6e-4,  # s²
}

#: Table 2: the paper's optimised pair of NESs (Jn as % of the gearbox input
#: shaft inertia J3).
PAPER_TABLE2_NES = (
    {"kn": 3.9e4, "Jn_percent": 6.0, "cn": 0.001},
    {"kn": 9.5e5, "Jn_percent": 9.0, "cn": 0.001},
)

#: Section 3: the two NESs together may add at most 15 % of J3.
PAPER_INERTIA_LIMIT_PERCENT = 15.0
