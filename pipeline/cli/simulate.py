"""``nes simulate``: time series of the locked and active models for one design."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.cli.common import add_study_argument, check_output_folder, load_study, simulator_for, study_design
from pipeline.solvers import SimulationError


def register(sub) -> None:
    p = sub.add_parser("simulate", help="simulate one design, locked and active, to a CSV time series")
    add_study_argument(p)
    p.add_argument("--design", metavar="DESIGN.toml", help="NES design (default: the study's)")
    p.add_argument("--manoeuvre", metavar="NAME", help="manoeuvre of the study (default: the first)")
    p.add_argument("--fs", type=float, metavar="HZ", help="output sampling rate, Hz (default: the study's)")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="where to write the time series")
    p.set_defaults(func=run)


def time_series(result, design_index: int = 0) -> pd.DataFrame:
    """The columns of ``nes simulate``, SI units, absolute gearbox-input motion."""
    fly = result.flywheel
    cols = {
        "time_s": fly.time_s,
        "flywheel_mean_speed_rad_s": fly.mean_speed_rad_s,
        "flywheel_oscillation_rad": fly.oscillation_rad,
    }
    for model, response in result.responses.items():
        cols[f"gearbox_input_accel_{model}_rad_s2"] = response.gearbox_input_accel_rad_s2[design_index]
        if response.states is not None:
            system = response.systems[design_index]
            n = system.n_dof
            states = response.states[design_index]
            cols[f"gearbox_input_speed_{model}_rad_s"] = system.eta1 * states[:, n + 1] + fly.mean_speed_rad_s
            for j, dof in enumerate(system.nes_dofs, start=1):
                cols[f"nes{j}_relative_angle_rad"] = states[:, dof] - states[:, 0]
    return pd.DataFrame(cols)


def run(args) -> int:
    check_output_folder("--out", args.out)
    study = load_study(args.study)
    spec = study.manoeuvre(args.manoeuvre)
    design = study_design(study, args.design)
    simulator = simulator_for(study, spec.drivetrain, args.fs)
    result = simulator.run(design, spec.manoeuvre, keep_states=True)
    for model, response in result.responses.items():
        if not response.ok[0]:
            raise SimulationError(f"{model} model of design {design.name!r}: {response.reason(0)}")
    frame = time_series(result)
    frame.to_csv(args.out, index=False, float_format="%.9g")
    peak = {m: float(np.max(np.abs(result.accel(m)[0]))) for m in result.responses}
    print(
        f"wrote {args.out}: {len(frame)} samples at {simulator.fs_hz:g} Hz over {spec.manoeuvre.duration_s:g} s "
        f"({spec.manoeuvre.name}, design {design.name}); peak gearbox-input acceleration "
        + ", ".join(f"{m} {v:.1f} rad/s²" for m, v in peak.items())
    )
    return 0
