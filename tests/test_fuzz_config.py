"""Every bad input is a one-line error (Hypothesis): mutated study, drivetrain and design files, ``--where``
expressions and storage URLs.

The shipped files are mutated at any depth (keys deleted, values replaced by wrong types, NaN, infinities,
huge and negative numbers, stray keys and tables), written to a temporary folder with the files they
reference, and loaded: only ConfigError (or another one-line ValueError) may come out, never a TypeError,
KeyError, AttributeError, RecursionError, ...  No simulation is run.
"""

from __future__ import annotations

import ast
import contextlib
import copy
import datetime
import functools
import io
import math
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import pandas as pd
import pytest
from conftest import CONFIGS, STUDY_TOML
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pipeline.cli.main import main
from pipeline.config import load_design, load_study
from pipeline.objectives import make_objective
from pipeline.optimisation.results.query import FilterError, TrialFilter
from pipeline.scoring import Evaluator
from pipeline.validation import ConfigError
from storage.urls import StorageError, parse_url, resolve_url

DRIVETRAINS = sorted((CONFIGS / "drivetrains").glob("*.toml"))
DESIGN_TOML = CONFIGS / "designs" / "paper_table2.toml"
CONFIG_EXAMPLES = 2000
FUZZ = settings(deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
CSV = "time_s,flywheel_speed_rpm\n" + "".join(f"{0.01 * i:g},{1000 + 50 * i}\n" for i in range(40))


def _load(path: Path) -> dict:
    with path.open("rb") as fh:
        return tomllib.load(fh)


ORIGINAL = {
    "study": _load(STUDY_TOML),
    "design": _load(DESIGN_TOML),
    **{f"drivetrains/{p.name}": _load(p) for p in DRIVETRAINS},
}

# -- a TOML writer (inline tables: any nesting, any value) -------------------------------------------------


def toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    escaped = "".join(
        f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else "\\" + c if c in '"\\' else c for c in text
    )
    return f'"{escaped}"'


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, datetime.datetime):
        return value.isoformat()
    if isinstance(value, list):
        return "[" + ", ".join(map(toml_value, value)) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_string(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise AssertionError(f"no TOML for {value!r}")


def toml_text(table: dict) -> str:
    return "".join(f"{toml_string(k)} = {toml_value(v)}\n" for k, v in table.items())


# -- mutations ----------------------------------------------------------------------------------------------

KEY_NAMES = [
    "file",
    "road_load",
    "kind",
    "name",
    "design",
    "orders",
    "nes",
    "drivetrain",
    "search",
    "solver",
    "manoeuvre",
    "study",
    "zeta1",
    "zeta8",
    "kn3",
    "Jn3_percent",
    "cn3",
    "kn0",
    "kn01",
    "Jn1",
    "band_hz",
    "phase_rad",
    "fade_in_s",
    "mean_cutoff_hz",
    "hidden_layers",
    "k8",
    "",
]
PATH_TEXTS = [
    "record.csv",
    "study.toml",
    "reference_fwd_3cyl_1st_gear.toml",
    "reference_fwd_3cyl_3rd_gear.toml",
    "drivetrains/reference_fwd_3cyl_3rd_gear.toml",
    "designs/paper_table2.toml",
    "designs",
    "missing.toml",
    ".",
    "",
    "/dev/null",
    "nul\x00.toml",
    "x" * 300,
    "a/" * 2100,
]
CHOICE_TEXTS = [
    "run_up",
    "measured",
    "eq18_welch",
    "order_tracking",
    "qmc",
    "random",
    "tpe",
    "mean",
    "quantile",
    "cvar",
    "sobol",
]
NUMBERS = [
    0,
    -1,
    1,
    2,
    3,
    17,
    -0.0,
    0.5,
    1e-300,
    5e-324,
    -1e308,
    1e308,
    2**63 - 1,
    -(2**63),
    10**400,
    math.nan,
    math.inf,
    -math.inf,
]
scalars = st.one_of(
    st.sampled_from(NUMBERS),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.sampled_from(PATH_TEXTS + CHOICE_TEXTS + KEY_NAMES),
    st.text(alphabet=st.characters(exclude_categories=("Cs",)), max_size=12),
    st.just(datetime.datetime(1979, 5, 27, 7, 32, tzinfo=datetime.UTC)),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3),
        st.dictionaries(st.sampled_from(KEY_NAMES) | st.text(max_size=5), inner, max_size=3),
    ),
    max_leaves=6,
)
key_names = (
    st.sampled_from(KEY_NAMES) | st.from_regex(r"\A(kn|Jn|cn|zeta|k|J)[0-9]{1,4}(_percent)?\Z") | st.text(max_size=8)
)


def nodes(tree, path=()):
    """Every (path, value) of a parsed TOML document, depth first."""
    yield path, tree
    children = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for key, child in children:
        yield from nodes(child, path + (key,))


def at(tree, path):
    for key in path:
        tree = tree[key]
    return tree


@st.composite
def mutation(draw, tree):
    """``tree`` (a deep copy) with one thing changed at a node anywhere in it."""
    tree = copy.deepcopy(tree)
    path, node = draw(st.sampled_from(list(nodes(tree))))
    kind = draw(st.sampled_from(["delete", "replace", "scale", "stray"]))
    if kind == "stray" and isinstance(node, dict):
        node[draw(key_names)] = draw(values)
    elif kind == "stray" and isinstance(node, list):
        node.insert(draw(st.integers(0, len(node))), draw(values))
    elif not path:  # the document itself: only stray keys
        return tree
    elif kind == "delete":
        parent = at(tree, path[:-1])
        del parent[path[-1]]
    elif kind == "scale" and isinstance(node, (int, float)) and not isinstance(node, bool):
        factor = draw(st.sampled_from([-1, 0, 1e-300, 1e300, 10**30, 0.5, 2, math.nan, math.inf]))
        at(tree, path[:-1])[path[-1]] = node * factor
    else:
        at(tree, path[:-1])[path[-1]] = draw(values)
    return tree


@st.composite
def mutated_files(draw):
    """The study (naming either shipped drivetrain), the drivetrains and the design, with one to three mutations
    in any of them."""
    files = dict(ORIGINAL)
    files["study"] = {
        **files["study"],
        "drivetrain": {"file": f"drivetrains/{draw(st.sampled_from(DRIVETRAINS)).name}"},
    }
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(sorted(files)))
        files[name] = draw(mutation(files[name]))
    return files


_WRITTEN: dict[Path, str] = {}


def write(root: Path, files: dict) -> Path:
    """The files under ``root`` as the shipped layout has them (only those that changed); the study's path."""
    texts = {root / "record.csv": CSV}
    for name, tree in files.items():
        texts[
            root / ("study.toml" if name == "study" else "designs/paper_table2.toml" if name == "design" else name)
        ] = toml_text(tree)
    for target, text in texts.items():
        if _WRITTEN.get(target) != text or not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(text)
            _WRITTEN[target] = text
    return root / "study.toml"


def assert_one_line(exc: BaseException, root: Path | None = None) -> None:
    message = str(exc)
    assert message and "\n" not in message and "\r" not in message, repr(message)
    if root is not None:
        assert str(root) in message, message


def load_everything(study_path: Path):
    """load_study, load_design, the evaluator and the objective; the study or the ConfigError."""
    root = study_path.parent
    try:
        load_design(root / "designs" / "paper_table2.toml")
    except ConfigError as exc:
        assert_one_line(exc, root)
    try:
        study = load_study(study_path)
    except ConfigError as exc:
        assert_one_line(exc, root)
        return exc
    try:
        make_objective(study, Evaluator(study))
    except ValueError as exc:
        assert_one_line(exc)
        return exc
    return study


@pytest.fixture(scope="module")
def root():
    """A folder the mutations are written to, in memory where the machine has /dev/shm (faster)."""
    shm = Path("/dev/shm")
    with tempfile.TemporaryDirectory(prefix="nes-fuzz-", dir=shm if os.access(shm, os.W_OK) else None) as folder:
        yield Path(folder)


@pytest.mark.slow
@settings(FUZZ, max_examples=CONFIG_EXAMPLES)
@given(files=mutated_files())
def test_mutated_configs_fail_in_one_line(root, files):
    """2000 mutated configurations: each loads, or is refused by one ConfigError line naming the file."""
    load_everything(write(root, files))


def test_the_shipped_files_load(root):
    """The unmutated bundle loads and builds its objective (the mutations start from a valid study)."""
    files = {
        **ORIGINAL,
        "study": {**ORIGINAL["study"], "drivetrain": {"file": "drivetrains/reference_fwd_3cyl_1st_gear.toml"}},
    }
    assert load_everything(write(root, files)).name == "first_gear_25_throttle"


def mutate(tree: dict, path: tuple, value=None, delete: bool = False) -> dict:
    """``tree`` (a copy) with the value at ``path`` replaced, or deleted."""
    tree = copy.deepcopy(tree)
    parent = at(tree, path[:-1])
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return tree


STUDY, FIRST = ORIGINAL["study"], "drivetrains/reference_fwd_3cyl_1st_gear.toml"


@pytest.mark.parametrize(
    "name, path, value, message",
    [
        ("study", ("solver", "dt_s"), 10**400, "[solver]: key 'dt_s' must be finite"),
        ("study", ("solver",), {"dt_s": 1e-200, "fs_hz": 1e-200}, "1/(fs_hz·dt_s) must be a whole number"),
        ("study", ("solver", "dt_s"), 1e-200, "1/(fs_hz·dt_s) must be a whole number from 1 to 1,000,000"),
        ("study", ("search", "kn99999999999"), [1.0, 2.0], "[search]: unknown key 'kn99999999999'"),
        ("study", ("search", "kn99999"), [1.0, 2.0], "[search]: missing key 'kn3'"),
        ("study", ("drivetrain", "road_load"), 3, "'road_load' must be a table, got 3"),
        ("study", ("drivetrain", "road_load"), [], "'road_load' must be a table, got []"),
        (FIRST, ("road_load",), "wet", "'road_load' must be a table, got 'wet'"),
        (FIRST, ("file",), "reference_fwd_3cyl_1st_gear.toml", "which is already being read (a cycle)"),
        (FIRST, ("name",), ["a"], "key 'name' must be a string, got ['a']"),
        ("design", ("source",), {"x": 1}, "key 'source' must be a string"),
        ("study", ("drivetrain", "file"), "nul\x00.toml", "not a valid file path"),
        ("study", ("drivetrain", "file"), "x" * 300, "cannot read: File name too long"),
        ("study", ("budget", "seed"), 2**40, "[budget]: key 'seed' must be a whole number >= 0 and <= 2147483647"),
        ("study", ("stages", "hidden_layers"), [10**12], "key 'hidden_layers' must be a list of 1 to 32"),
        ("study", ("stages", "committee"), 1, "[stages]: key 'committee' must be true or false, got 1"),
        ("study", ("robustness", "draws"), 10**30, "key 'draws' must be a whole number >= 0 and <= 2147483647"),
    ],
)
def test_crashes_found_are_one_line_errors(root, name, path, value, message):
    """The inputs the fuzzing found crashing (TypeError, OverflowError, ZeroDivisionError, RecursionError,
    MemoryError, a bare ValueError or OSError), now each a ConfigError naming the file and the key."""
    files = {**ORIGINAL, "study": {**STUDY, "drivetrain": {"file": FIRST}}}
    files[name] = mutate(files[name], path, value)
    with pytest.raises(ConfigError) as caught:
        load_study(write(root, files))
    assert_one_line(caught.value, root)
    assert message in str(caught.value)


# -- measured records (CSV) ------------------------------------------------------------------------------------

csv_cells = st.one_of(
    st.sampled_from(
        [
            "",
            "nan",
            "inf",
            "-1",
            "1e400",
            "0",
            "abc",
            '"',
            '"1,2"',
            "\x00",
            " 5 ",
            "1e-320",
            "time_s",
            "flywheel_speed_rpm",
        ]
    ),
    st.floats().map(repr),
    st.text(max_size=5),
)
csv_headers = st.lists(
    st.sampled_from(
        [
            "time_s",
            "flywheel_speed_rpm",
            "flywheel_speed_rad_s",
            "flywheel_angle_rad",
            "time_s ",
            " time_s",
            "other",
            "",
        ]
    )
    | st.text(max_size=5),
    min_size=1,
    max_size=4,
)


@st.composite
def csv_texts(draw):
    """The test record with its header replaced, lines deleted, duplicated or garbled, cells replaced."""
    lines = CSV.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1)) if lines else 0
        op = draw(st.sampled_from(["header", "cell", "delete", "duplicate", "garble", "truncate"]))
        if op == "header" and lines:
            lines[0] = ",".join(draw(csv_headers))
        elif op == "cell" and lines:
            cells = lines[i].split(",")
            cells[draw(st.integers(0, len(cells) - 1))] = draw(csv_cells)
            lines[i] = ",".join(cells)
        elif op == "delete" and lines:
            del lines[i]
        elif op == "duplicate" and lines:
            lines.insert(i, lines[i])
        elif op == "garble":
            lines.insert(i, draw(st.text(max_size=20)))
        else:
            del lines[draw(st.integers(0, len(lines))) :]
    return "\n".join(lines) + draw(st.sampled_from(["\n", ""]))


@settings(FUZZ, max_examples=300)
@given(csv_texts())
@example("time_s ,time_s,flywheel_speed_rpm\n" + "\n".join(f"{0.01 * i},{0.01 * i},{1000 + 50 * i}" for i in range(40)))
@example(CSV.replace("flywheel_speed_rpm", "flywheel_speed_rpm,flywheel_angle_rad"))
@example("time_s,flywheel_speed_rpm\n" + "\n".join(f"{i},1e308" for i in range(40)))
def test_measured_records_fail_in_one_line(root, text):
    """A measured manoeuvre's CSV mutated: the study loads, or one ConfigError line naming the CSV file."""
    files = {
        **ORIGINAL,
        "study": {
            **STUDY,
            "drivetrain": {"file": FIRST},
            "manoeuvre": [
                {"name": "measured", "kind": "measured", "file": "fuzz.csv", "mean_cutoff_hz": 5.0, "fade_in_s": 0.05}
            ],
        },
    }
    (root / "fuzz.csv").write_text(text, errors="surrogatepass")
    outcome = load_everything(write(root, files))
    if isinstance(outcome, ConfigError):
        assert "fuzz.csv" in str(outcome)


# -- the CLI on a sample of refused configurations ----------------------------------------------------------


@functools.cache
def refused_sample(count: int) -> tuple[dict, ...]:
    """``count`` mutated bundles that load_study refuses (drawn reproducibly)."""
    found: list[dict] = []
    strategy = mutated_files()

    @settings(
        deadline=None, database=None, max_examples=20 * count, derandomize=True, suppress_health_check=list(HealthCheck)
    )
    @given(strategy)
    def collect(files):
        if len(found) >= count:
            return
        with tempfile.TemporaryDirectory(prefix="nes-fuzz-") as folder:
            try:
                load_study(write(Path(folder), files))
            except ConfigError:
                found.append(files)

    collect()
    assert len(found) == count
    return tuple(found)


@pytest.mark.slow
def test_cli_refuses_mutated_configs_in_one_line(tmp_path):
    """``nes modes`` on 20 refused configurations: exit 2, one stderr line, no traceback."""
    for i, files in enumerate(refused_sample(22)[:20]):
        path = write(tmp_path / str(i), files)
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            status = main(["modes", str(path)])
        lines = err.getvalue().splitlines()
        assert status == 2 and len(lines) == 1 and lines[0].startswith("nes modes: error: "), err.getvalue()
        assert "Traceback" not in err.getvalue()


@pytest.mark.slow
def test_nes_script_refuses_mutated_configs_in_one_line(tmp_path):
    """The installed ``nes`` console script, as a real process, on 2 refused configurations."""
    nes = Path(sys.executable).with_name("nes")
    for i, files in enumerate(refused_sample(22)[20:]):
        path = write(tmp_path / str(i), files)
        done = subprocess.run([str(nes), "modes", str(path)], capture_output=True, text=True, timeout=120)
        lines = done.stderr.splitlines()
        assert done.returncode == 2 and len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
        assert str(tmp_path / str(i)) in lines[0]


# -- nes query --where ----------------------------------------------------------------------------------------

FRAME = pd.DataFrame(
    {
        "number": [0, 1, 2],
        "aear": [1.0, math.nan, 3.0],
        "state": ["COMPLETE", "FAIL", "COMPLETE"],
        "kn1": [1e4, 2e5, 3e6],
    }
)
names = st.sampled_from(["number", "aear", "state", "kn1", "missing", "True", "None", "lambda", "__import__"])
constants = st.one_of(
    st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(),
    st.text(max_size=6),
    st.booleans(),
    st.none(),
    st.binary(max_size=3),
    st.complex_numbers(max_magnitude=2),
    st.just(...),
)
comparisons = st.sampled_from(
    [ast.Eq, ast.NotEq, ast.Lt, ast.LtE, ast.Gt, ast.GtE, ast.In, ast.NotIn, ast.Is, ast.IsNot]
)
unary = st.sampled_from([ast.Not, ast.USub, ast.UAdd, ast.Invert])
binary = st.sampled_from([ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.BitAnd, ast.BitOr, ast.MatMult])


def expressions():
    """Random expression trees: mostly the filter's own grammar, some nodes it must refuse."""
    leaves = st.one_of(names.map(lambda n: ast.Name(n, ast.Load())), constants.map(ast.Constant))
    return st.recursive(
        leaves,
        lambda inner: st.one_of(
            st.builds(
                lambda op, vs: ast.BoolOp(op(), vs),
                st.sampled_from([ast.And, ast.Or]),
                st.lists(inner, min_size=2, max_size=3),
            ),
            st.builds(lambda op, v: ast.UnaryOp(op(), v), unary, inner),
            st.builds(
                lambda left, pairs: ast.Compare(left, [op() for op, _ in pairs], [v for _, v in pairs]),
                inner,
                st.lists(st.tuples(comparisons, inner), min_size=1, max_size=3),
            ),
            st.builds(lambda left, op, right: ast.BinOp(left, op(), right), inner, binary, inner),
            st.builds(lambda f, args: ast.Call(f, args, []), inner, st.lists(inner, max_size=2)),
            st.builds(lambda v, a: ast.Attribute(v, a, ast.Load()), inner, st.sampled_from(["real", "__class__"])),
            st.builds(lambda v, i: ast.Subscript(v, i, ast.Load()), inner, inner),
            st.builds(lambda vs: ast.List(vs, ast.Load()), st.lists(inner, max_size=2)),
        ),
        max_leaves=8,
    )


def check_filter(expression: str) -> None:
    try:
        mask = TrialFilter(expression).mask(FRAME)
    except FilterError as exc:
        assert_one_line(exc)
        assert str(exc).startswith("--where ")
    else:
        assert mask.dtype == bool and list(mask.index) == list(FRAME.index)


@settings(FUZZ, max_examples=300)
@given(expressions())
@example(ast.UnaryOp(ast.USub(), ast.Constant("a")))
@example(ast.UnaryOp(ast.USub(), ast.Name("state", ast.Load())))
@example(ast.Compare(ast.Name("aear", ast.Load()), [ast.Gt()], [ast.Constant(10**400)]))
def test_where_trees_fail_in_one_line(tree):
    """Random expression trees, unparsed: a mask of the frame's rows, or one FilterError line."""
    check_filter(ast.unparse(ast.fix_missing_locations(ast.Expression(tree))))


@settings(FUZZ, max_examples=300)
@given(st.text(max_size=40) | st.text(alphabet="aeknr1.0 ()<>=!-'\"andotr\x00", max_size=40))
@example("not " * 3000 + "aear")
@example("(" * 200 + "aear" + ")" * 200)
@example("aear > " + "9" * 5000)
@example("-" * 3000 + "aear > 1")
@example("aear\x00")
def test_where_strings_fail_in_one_line(expression):
    """Random strings: a mask of the frame's rows, or one FilterError line."""
    check_filter(expression)


# -- storage URLs ---------------------------------------------------------------------------------------------

url_parts = st.sampled_from(
    [
        "sqlite://",
        "sqlite:///",
        "sqlite:////",
        "postgresql://",
        "postgresql+psycopg2://",
        "postgresql+foo://",
        "mysql://",
        "sqlite+pysqlite:///",
        "u:p@",
        "h:5432",
        "h:xx",
        "/db",
        "?a=1",
        "%00",
        "%ff",
        "\x00",
        "~",
        "..",
        "/",
        "a" * 300,
        ":",
        "@",
        "#",
        " ",
    ]
)


@settings(FUZZ, max_examples=300)
@given(st.lists(url_parts | st.text(max_size=6), max_size=6).map("".join) | st.text(max_size=30))
@example("sqlite:///\x00x.db")
@example("sqlite:///%00.db")
@example("sqlite:///" + "a" * 5000 + "/x.db")
@example("sqlite:////")
def test_storage_urls_fail_in_one_line(text):
    """Random URLs (no connection is made): parsed, or one StorageError line."""
    url = resolve_url(text)
    assert isinstance(url, str) and url
    try:
        parse_url(url)
    except StorageError as exc:
        assert_one_line(exc)
