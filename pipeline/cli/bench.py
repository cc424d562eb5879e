"""``nes bench``: speed and accuracy of the simulator against scipy."""


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark the simulator against scipy solve_ivp")
    p.set_defaults(func=run)


def run(args) -> int:
    raise NotImplementedError("nes bench is being written")
