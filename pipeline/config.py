"""Study, drivetrain and design files (TOML), validated strictly.

Every problem is raised as a ConfigError whose message is one line naming the
file and the key, so the CLI can print it without a traceback.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from pipeline.manoeuvres.base import Manoeuvre
from pipeline.manoeuvres.measured import MeasuredRecord
from pipeline.manoeuvres.run_up import EngineOrder, RunUp
from pipeline.model.drivetrain import Drivetrain
from pipeline.model.nes import NES, Design
from pipeline.model.road_load import RoadLoad
from pipeline.parameter_sets import PAPER_TABLE1_DAMPING_RATIOS

DRIVETRAIN_REQUIRED = ("J2", "J3", "J4", "J5", "J6", "J7", "J8", "Jl", "Jr",
                       "k1", "k2", "k3", "k4", "k5", "k6", "k7", "eta1", "eta2", "c1")
ZETA_KEYS = tuple(f"zeta{i}" for i in range(1, 8))
METADATA_KEYS = ("name", "source", "description")
ROAD_LOAD_KEYS = tuple(RoadLoad.__dataclass_fields__)


class ConfigError(ValueError):
    """A configuration file cannot be used; the message names file and key."""


@dataclass(frozen=True)
class SolverSettings:
    """[solver]: integration step (s), output rate (Hz), Adams order, NES travel limit (rad)."""

    dt_s: float = 1.0 / 6000.0
    fs_hz: float = 2000.0
    order: int = 12
    nes_travel_limit_rad: float = 3.141592653589793


SCORING_METHODS = ("eq18_welch", "order_tracking")


@dataclass(frozen=True)
class ScoringSettings:
    """[scoring]: how a design is scored (pipeline.scoring; paper Eq. 18, Fig. 5).

    method: "eq18_welch" (the paper's A = sqrt(P·f) from Welch PSDs) or
    "order_tracking" (the true order amplitude, rad/s²); order: the engine
    order scored (1.5 EO for a 3-cylinder 4-stroke); window_s: Eq. 18's
    analysis window along the run-up (s), overlap: fraction by which
    consecutive windows overlap, segment_s: Welch sub-segment within a window
    (s, Hann, 50 % overlap); revolutions: order tracking's Hann window in
    crankshaft revolutions, resolution_hz: its frequency grid (Hz); band_hz:
    (lo, hi) band of AEAR (Hz; default the manoeuvre's whole order-frequency
    range); margin: fractional reduction the active amplitude must reach to
    count as effective; inertia_limit_percent: limit on the total NES inertia
    (% of J3, the paper's 15 %).
    """

    method: str = "eq18_welch"
    order: float = 1.5
    window_s: float = 0.25
    overlap: float = 0.5
    segment_s: float = 0.125
    revolutions: float = 8.0
    resolution_hz: float = 1.0
    band_hz: tuple[float, float] | None = None
    margin: float = 0.1
    inertia_limit_percent: float = 15.0

    def __post_init__(self):
        if self.method not in SCORING_METHODS:
            raise ValueError(f"key 'method' must be one of {', '.join(map(repr, SCORING_METHODS))}, "
                             f"got {self.method!r}")
        for key in ("order", "window_s", "segment_s", "revolutions", "resolution_hz", "inertia_limit_percent"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"key {key!r} must be positive, got {value!r}")
        for key in ("overlap", "margin"):
            value = getattr(self, key)
            if not (math.isfinite(value) and 0 <= value < 1):
                raise ValueError(f"key {key!r} must lie in [0, 1), got {value!r}")
        if self.segment_s > self.window_s:
            raise ValueError(f"key 'segment_s' ({self.segment_s:g} s) must not exceed "
                             f"'window_s' ({self.window_s:g} s)")
        if self.band_hz is not None:
            band = tuple(self.band_hz)
            if not (len(band) == 2 and all(math.isfinite(b) for b in band) and 0 <= band[0] < band[1]):
                raise ValueError(f"key 'band_hz' must be [lo, hi] with 0 <= lo < hi (Hz), got {list(band)!r}")
            object.__setattr__(self, "band_hz", (float(band[0]), float(band[1])))


@dataclass(frozen=True)
class ManoeuvreSpec:
    """A manoeuvre together with the drivetrain (gear) it is driven in."""

    manoeuvre: Manoeuvre
    drivetrain: Drivetrain


@dataclass(frozen=True)
class Study:
    name: str
    path: Path
    drivetrain: Drivetrain
    manoeuvres: tuple[ManoeuvreSpec, ...]
    solver: SolverSettings
    design: Design | None
    raw: dict = field(repr=False)  # the parsed TOML, for the later stages' sections
    scoring: ScoringSettings = ScoringSettings()

    def manoeuvre(self, name: str | None = None) -> ManoeuvreSpec:
        if name is None:
            return self.manoeuvres[0]
        for spec in self.manoeuvres:
            if spec.manoeuvre.name == name:
                return spec
        names = ", ".join(s.manoeuvre.name for s in self.manoeuvres)
        raise ConfigError(f"{self.path}: no manoeuvre named {name!r} (the study has: {names})")


# -- helpers ---------------------------------------------------------------

def read_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def _check_keys(table: dict, allowed, where: str, required=()) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}")
    for key in required:
        if key not in table:
            raise ConfigError(f"{where}: missing key {key!r}")


def _number(table: dict, key: str, where: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: key {key!r} must be a number, got {value!r}")
    return float(value)


def _build(factory: Callable, where: str, **kwargs):
    try:
        return factory(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _resolve(base: Path, name: str, where: str, key: str) -> Path:
    if not isinstance(name, str):
        raise ConfigError(f"{where}: key {key!r} must be a file path, got {name!r}")
    path = Path(name)
    return path if path.is_absolute() else base / path


# -- drivetrain ------------------------------------------------------------

def drivetrain_from_table(table: dict, where: str, base: Path) -> Drivetrain:
    """A drivetrain table: all the paper's symbols, or ``file`` plus overrides."""
    table = dict(table)
    if "file" in table:
        path = _resolve(base, table.pop("file"), where, "file")
        merged = read_toml(path)
        road = {**merged.get("road_load", {}), **table.pop("road_load", {})}
        merged.update(table)
        if road:
            merged["road_load"] = road
        return drivetrain_from_table(merged, f"{where} (file {path})", path.parent)
    allowed = DRIVETRAIN_REQUIRED + ZETA_KEYS + METADATA_KEYS + ("road_load",)
    _check_keys(table, allowed, where, DRIVETRAIN_REQUIRED)
    values = {k: _number(table, k, where) for k in DRIVETRAIN_REQUIRED}
    zeta = tuple(_number(table, k, where) if k in table else PAPER_TABLE1_DAMPING_RATIOS[i]
                 for i, k in enumerate(ZETA_KEYS))
    road_table = table.get("road_load", {})
    if not isinstance(road_table, dict):
        raise ConfigError(f"{where}: 'road_load' must be a table")
    _check_keys(road_table, ROAD_LOAD_KEYS, f"{where} [road_load]")
    road = _build(RoadLoad, f"{where} [road_load]",
                  **{k: _number(road_table, k, f"{where} [road_load]") for k in road_table})
    return _build(Drivetrain, where, zeta=zeta, road_load=road, **values)


def load_drivetrain(path: str | Path) -> Drivetrain:
    path = Path(path)
    return drivetrain_from_table(read_toml(path), str(path), path.parent)


# -- designs ---------------------------------------------------------------

def design_from_table(table: dict, where: str) -> Design:
    _check_keys(table, METADATA_KEYS + ("nes",), where, ("nes",))
    entries = table["nes"]
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{where}: 'nes' must be a non-empty array of [[nes]] tables")
    nes = []
    for i, entry in enumerate(entries, start=1):
        w = f"{where} [[nes]] #{i}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{w}: must be a table")
        _check_keys(entry, ("kn", "Jn_percent", "cn"), w, ("kn", "Jn_percent", "cn"))
        nes.append(_build(NES, w, **{k: _number(entry, k, w) for k in ("kn", "Jn_percent", "cn")}))
    return Design(tuple(nes), str(table.get("name", Path(where).stem)))


def load_design(path: str | Path) -> Design:
    path = Path(path)
    table = read_toml(path)
    table.setdefault("name", path.stem)
    return design_from_table(table, str(path))


# -- manoeuvres ------------------------------------------------------------

RUN_UP_KEYS = ("start_rpm", "end_rpm", "duration_s", "throttle")
MANOEUVRE_KINDS: dict[str, Callable[[dict, str, Path], Manoeuvre]] = {}


def manoeuvre_kind(kind: str):
    """Register a parser for ``[[manoeuvre]]`` tables with ``kind = KIND``."""

    def register(parser):
        MANOEUVRE_KINDS[kind] = parser
        return parser

    return register


@manoeuvre_kind("run_up")
def _run_up(table: dict, where: str, base: Path) -> Manoeuvre:
    _check_keys(table, ("name", "kind", "drivetrain", "fade_in_s", "orders") + RUN_UP_KEYS, where,
                RUN_UP_KEYS + ("orders",))
    orders = table["orders"]
    if not isinstance(orders, list) or not orders:
        raise ConfigError(f"{where}: 'orders' must be a non-empty array of [[manoeuvre.orders]] tables")
    parsed = []
    for i, entry in enumerate(orders, start=1):
        w = f"{where} [[manoeuvre.orders]] #{i}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{w}: must be a table")
        _check_keys(entry, ("order", "accel_rad_s2", "phase_rad"), w, ("order", "accel_rad_s2"))
        parsed.append(_build(EngineOrder, w, **{k: _number(entry, k, w) for k in entry}))
    extra = {"fade_in_s": _number(table, "fade_in_s", where)} if "fade_in_s" in table else {}
    return _build(RunUp, where, name=str(table["name"]), orders=tuple(parsed),
                  **{k: _number(table, k, where) for k in RUN_UP_KEYS}, **extra)


@manoeuvre_kind("measured")
def _measured(table: dict, where: str, base: Path) -> Manoeuvre:
    """A measured flywheel record: ``file`` is a CSV, relative to the study file's folder."""
    _check_keys(table, ("name", "kind", "drivetrain", "file", "mean_cutoff_hz", "fade_in_s"), where, ("file",))
    path = _resolve(base, table["file"], where, "file")
    extra = {k: _number(table, k, where) for k in ("mean_cutoff_hz", "fade_in_s") if k in table}
    return _build(MeasuredRecord.from_csv, where, path=path, name=str(table["name"]), **extra)


def manoeuvre_from_table(table: dict, where: str, base: Path, default_drivetrain: Drivetrain) -> ManoeuvreSpec:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    for key in ("name", "kind"):
        if key not in table:
            raise ConfigError(f"{where}: missing key {key!r}")
    kind = table["kind"]
    if kind not in MANOEUVRE_KINDS:
        raise ConfigError(f"{where}: unknown manoeuvre kind {kind!r} (expected one of {', '.join(MANOEUVRE_KINDS)})")
    manoeuvre = MANOEUVRE_KINDS[kind](table, where, base)
    drivetrain = default_drivetrain
    if "drivetrain" in table:
        sub = table["drivetrain"]
        sub = {"file": sub} if isinstance(sub, str) else sub
        if not isinstance(sub, dict):
            raise ConfigError(f"{where}: 'drivetrain' must be a file path or a table")
        drivetrain = drivetrain_from_table(sub, f"{where} drivetrain", base)
    return ManoeuvreSpec(manoeuvre, drivetrain)


# -- studies ---------------------------------------------------------------

#: Top-level sections a study may hold; later stages register theirs.
STUDY_SECTIONS: set[str] = {"study", "drivetrain", "manoeuvre", "solver", "scoring",
                             "search", "budget", "stages"}  # pipeline.optimisation.settings


def scoring_from_table(table, where: str) -> ScoringSettings:
    """A [scoring] table (every key optional, see ScoringSettings), validated strictly."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    _check_keys(table, tuple(ScoringSettings.__dataclass_fields__), where)
    values = {}
    for key, value in table.items():
        if key == "method":
            if not isinstance(value, str):
                raise ConfigError(f"{where}: key 'method' must be a string, got {value!r}")
            values[key] = value
        elif key == "band_hz":
            if not isinstance(value, list) or len(value) != 2:
                raise ConfigError(f"{where}: key 'band_hz' must be [lo, hi] in Hz, got {value!r}")
            values[key] = tuple(_number({key: v}, key, where) for v in value)
        else:
            values[key] = _number(table, key, where)
    return _build(ScoringSettings, where, **values)


def load_study(path: str | Path) -> Study:
    path = Path(path)
    raw = read_toml(path)
    where = str(path)
    base = path.parent
    _check_keys(raw, STUDY_SECTIONS, where, ("study", "drivetrain", "manoeuvre"))
    head = raw["study"]
    if not isinstance(head, dict):
        raise ConfigError(f"{where}: [study] must be a table")
    _check_keys(head, ("name", "description", "design"), f"{where} [study]", ("name",))
    dt_table = raw["drivetrain"]
    dt_table = {"file": dt_table} if isinstance(dt_table, str) else dt_table
    if not isinstance(dt_table, dict):
        raise ConfigError(f"{where}: 'drivetrain' must be a file path or a table")
    drivetrain = drivetrain_from_table(dt_table, f"{where} [drivetrain]", base)
    tables = raw["manoeuvre"]
    if not isinstance(tables, list) or not tables:
        raise ConfigError(f"{where}: 'manoeuvre' must be a non-empty array of [[manoeuvre]] tables")
    specs = tuple(manoeuvre_from_table(t, f"{where} [[manoeuvre]] #{i}", base, drivetrain)
                  for i, t in enumerate(tables, start=1))
    names = [s.manoeuvre.name for s in specs]
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: manoeuvre names must be unique, got {names}")
    solver_table = raw.get("solver", {})
    _check_keys(solver_table, tuple(SolverSettings.__dataclass_fields__), f"{where} [solver]")
    solver_values = {k: _number(solver_table, k, f"{where} [solver]") for k in solver_table}
    if "order" in solver_values:
        if not float(solver_values["order"]).is_integer():
            raise ConfigError(f"{where} [solver]: key 'order' must be a whole number, got {solver_table['order']!r}")
        solver_values["order"] = int(solver_values["order"])
    solver = SolverSettings(**solver_values)
    design = load_design(_resolve(base, head["design"], f"{where} [study]", "design")) if "design" in head else None
    scoring = scoring_from_table(raw.get("scoring", {}), f"{where} [scoring]")
    return Study(str(head["name"]), path, drivetrain, specs, solver, design, raw, scoring)

