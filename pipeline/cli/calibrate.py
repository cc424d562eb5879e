"""``nes calibrate``: fit stiffnesses (and optionally inertias) to target natural frequencies."""


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="fit drivetrain stiffnesses to target natural frequencies")
    p.set_defaults(func=run)


def run(args) -> int:
    raise NotImplementedError("nes calibrate is being written")
