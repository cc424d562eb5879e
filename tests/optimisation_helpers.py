"""Helpers of the optimisation tests: a study file with a small budget, an analytic fake evaluator, PostgreSQL."""

from __future__ import annotations

import json
import math
import os
import threading
import time
import uuid
from pathlib import Path

from pipeline.scoring import DesignScore, ManoeuvreScore, excitation_factors

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIGS = REPO_ROOT / "study_configs"
PG_ADMIN_URL = "postgresql://postgres@127.0.0.1:5432/postgres"


def study_file(
    folder: Path,
    n_trials: int = 48,
    batch_size: int = 8,
    sampler: str = "qmc",
    extra: str = "",
    name: str = "fake_study",
) -> Path:
    """The shipped 1st-gear study with absolute file paths and the given [budget]."""
    text = (CONFIGS / "first_gear_25_throttle.toml").read_text()
    text = text.replace('file = "drivetrains/', f'file = "{CONFIGS}/drivetrains/')
    text = text.replace('design = "designs/', f'design = "{CONFIGS}/designs/')
    text = text.replace('name = "first_gear_25_throttle"\ndescription', f'name = "{name}"\ndescription', 1)
    head, _, _ = text.partition("[budget]")
    text = (
        head
        + (f'[budget]\nn_trials = {n_trials}\nbatch_size = {batch_size}\nsampler = "{sampler}"\nseed = 0\n')
        + extra
    )
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


class FakeEvaluator:
    """Analytic AEAR (peak at kn1 = 1e4, kn2 = 1e6, larger Jn better); cn1 < 3e-4 "fails its simulation".

    sleep_s per batch paces it (two workers interleave); ``hold_at`` = N makes batch N write ``marker`` and
    block until the process is killed (or, with ``release``, until that file exists), so a test acts on it
    mid-batch without guessing a time; ``hold_names``: the first batch whose first design's name starts with
    one of them ("trial" explored, "verify", "refine") holds so, once per name, with "{name}" in ``marker``
    and ``release`` replaced by it; log (a file) gets one JSON line per evaluated design, written when
    evaluate() returns.
    """

    def __init__(
        self,
        manoeuvre: str = "first_gear_25_throttle",
        sleep_s: float = 0.0,
        log: str | None = None,
        raise_on_batch: int | None = None,
        hold_at: int | None = None,
        marker: str | None = None,
        release: str | None = None,
        hold_names: tuple = (),
    ):
        self.manoeuvre, self.sleep_s, self.log, self.raise_on_batch = manoeuvre, sleep_s, log, raise_on_batch
        self.hold_at, self.marker, self.release = hold_at, marker, release
        self.hold_names = list(hold_names)
        self.batches = 0

    @property
    def manoeuvre_names(self) -> tuple[str, ...]:
        return (self.manoeuvre,)

    def evaluate(self, designs, excitation=1.0):
        """The analytic AEAR times the design's ``excitation`` factor (one for all or one per design, as the
        robust objective asks)."""
        self.batches += 1
        if self.raise_on_batch == self.batches:
            raise RuntimeError("synthetic evaluator crash")
        if self.hold_at == self.batches:
            hold(self.marker, self.release)
        name = next((n for n in self.hold_names if designs and designs[0].name.startswith(n)), None)
        if name is not None:
            self.hold_names.remove(name)
            hold(self.marker.replace("{name}", name), self.release and self.release.replace("{name}", name))
        if self.sleep_s:
            time.sleep(self.sleep_s)
        scores = []
        for d, factor in zip(designs, excitation_factors(excitation, len(designs))):
            kn1, kn2 = d.nes[0].kn, d.nes[1].kn
            if d.nes[0].cn < 3e-4:
                m = ManoeuvreScore(self.manoeuvre, ok=False, reason="active model: NES travel limit at 1.2 s")
            else:
                m = ManoeuvreScore(self.manoeuvre, aear=fake_aear(kn1, kn2, d.inertia_percent) * factor)
            scores.append(DesignScore(d, d.inertia_percent, 15.0, [m]))
        if self.log:
            with open(self.log, "a") as fh:
                for d in designs:
                    fh.write(json.dumps({"pid": os.getpid(), "design": design_key(d)}) + "\n")
        return scores


def fake_aear(kn1: float, kn2: float, inertia_percent: float) -> float:
    """FakeEvaluator's analytic AEAR (rad/s²·Hz) at excitation 1."""
    return 1000.0 - 100 * (math.log10(kn1) - 4) ** 2 - 100 * (math.log10(kn2) - 6) ** 2 + 10 * inertia_percent


def expected_aear(params: dict) -> float:
    """The AEAR FakeEvaluator gives a trial, recomputed from its stored parameters (the known answer)."""
    return fake_aear(params["kn1"], params["kn2"], params["Jn1_percent"] + params["Jn2_percent"])


def hold(marker: str, release: str | None = None) -> None:
    """Write ``marker`` (the test's signal that this process is inside the step) and block until killed, or
    until the file ``release`` exists."""
    Path(marker).write_text(str(os.getpid()))
    if release is None:
        threading.Event().wait()
    while not Path(release).exists():
        time.sleep(0.02)


def stored_trials(url: str, name: str) -> list:
    """The study's trials, read back through Optuna itself."""
    import optuna

    from storage import parse_url  # a plain postgresql:// URL names psycopg (3) explicitly

    url = parse_url(url).render_as_string(hide_password=False)
    return optuna.load_study(study_name=name, storage=url).get_trials(deepcopy=False)


def check_explored(trials, n_trials: int) -> list:
    """Exactly n_trials counted, nothing left running, no design twice, constraint respected; the counted."""
    from optuna.trial import TrialState

    counted = [
        t
        for t in trials
        if t.state == TrialState.COMPLETE or (t.state == TrialState.FAIL and "failure" in t.user_attrs)
    ]
    assert len(counted) == n_trials
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    keys = [tuple(params_key(t.params)) for t in counted]
    assert len(set(keys)) == len(keys), "a design was evaluated twice"
    for t in counted:
        assert t.params["Jn1_percent"] + t.params["Jn2_percent"] <= 15.0 + 1e-9
        assert t.system_attrs["constraints:inertia"] == pytest.approx(
            t.params["Jn1_percent"] + t.params["Jn2_percent"] - 15.0
        )
        assert t.user_attrs["stage"] == "explore" and ":" in t.user_attrs["worker"]
    return counted


def design_key(design) -> list:
    return [round(v, 9) for n in design.nes for v in (n.kn, n.Jn_percent, n.cn)]


def params_key(params: dict) -> list:
    return [round(params[k], 9) for k in ("kn1", "Jn1_percent", "cn1", "kn2", "Jn2_percent", "cn2")]


# A worker process: launch (or join) the study and explore with the fake evaluator.
WORKER_SCRIPT = """
import os
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from optimisation_helpers import FakeEvaluator, wait_for
from pipeline.optimisation import OptimisationStudy
study = OptimisationStudy.launch({config!r}, {url!r}, name={name!r}, heartbeat_interval_s={heartbeat[0]!r},
                                 grace_period_s={heartbeat[1]!r})
start = {start!r}
if start is not None:  # ready: START.PID; then wait for the test's START
    Path(start + "." + str(os.getpid())).touch()
    assert wait_for(Path(start).exists, 120)
fake = FakeEvaluator(sleep_s={sleep_s!r}, log={log!r}, hold_at={hold_at!r}, marker={marker!r}, release={release!r})
study.explore(None if {real!r} else fake)
"""


def worker_script(
    config, url, name, sleep_s, log, hold_at=None, marker=None, release=None, start=None, real=False, heartbeat=(1, 2)
) -> str:
    """A worker's script; with ``hold_at`` its batch of that number writes ``marker`` and blocks (see FakeEvaluator);
    with ``start``, it opens the study, then waits for that file before exploring; ``real``: the study's own
    objective and simulator instead of the fake evaluator; ``heartbeat``: (interval, grace period) in s."""
    return WORKER_SCRIPT.format(
        tests=str(Path(__file__).parent),
        config=str(config),
        url=url,
        name=name,
        sleep_s=sleep_s,
        log=str(log),
        hold_at=hold_at,
        marker=_text(marker),
        release=_text(release),
        start=_text(start),
        real=real,
        heartbeat=heartbeat,
    )


def start_held_workers(folder: Path, config, url, name, log, n: int = 2) -> list:
    """Start ``n`` fake-evaluator workers on one study, each holding its first batch until all are inside one
    (a barrier, so every worker takes part whatever the load); returns their processes."""
    import subprocess
    import sys

    go, procs = folder / "go", []
    for k in range(n):
        script = folder / f"worker{k}.py"
        script.write_text(worker_script(config, url, name, 0.0, log, hold_at=1, marker=folder / f"in{k}", release=go))
        procs.append(subprocess.Popen([sys.executable, str(script)], cwd=REPO_ROOT))
    try:
        assert wait_for(lambda: all((folder / f"in{k}").exists() for k in range(n)), 120), "a worker never started"
    finally:
        go.touch()
    return procs


def _text(path) -> str | None:
    return None if path is None else str(path)


# The `nes` command with the fake evaluator and a 1-s heartbeat (2-s grace), so that a fault test runs the CLI's
# own error handling in seconds.
CLI_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from optimisation_helpers import FakeEvaluator
import pipeline.optimisation.study as service
from pipeline.cli.main import main
from storage import optuna_storage
fake = FakeEvaluator(sleep_s={sleep_s!r}, log={log!r}, hold_at={hold_at!r}, marker={marker!r}, release={release!r},
                     hold_names={hold_names!r})
make_objective = service.make_objective
service.make_objective = lambda config, evaluator=None, **options: make_objective(config, evaluator or fake, **options)
service.optuna_storage = lambda url, *_: optuna_storage(url, heartbeat_interval_s=1, grace_period_s=2)
sys.exit(main(sys.argv[1:]))
"""


def cli_script(sleep_s, log, hold_at=None, marker=None, release=None, hold_names=()) -> str:
    """A script that runs ``nes ARGS...`` on the fake evaluator (``hold_at``, ``marker``, ``release``,
    ``hold_names``: see FakeEvaluator)."""
    return CLI_SCRIPT.format(
        tests=str(Path(__file__).parent),
        sleep_s=sleep_s,
        log=str(log),
        hold_at=hold_at,
        marker=_text(marker),
        release=_text(release),
        hold_names=tuple(hold_names),
    )


def pg_database():
    """Create a throwaway PostgreSQL database; returns (url, drop) or raises the connection error."""
    import psycopg2

    name = f"nes_test_{uuid.uuid4().hex[:10]}"
    admin = psycopg2.connect(host="127.0.0.1", port=5432, user="postgres", dbname="postgres", connect_timeout=3)
    admin.autocommit = True
    with admin.cursor() as cur:
        cur.execute(f'CREATE DATABASE "{name}"')

    def drop():
        with admin.cursor() as cur:
            cur.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.close()

    return f"postgresql://postgres@127.0.0.1:5432/{name}", drop


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def pg_url():
    """A throwaway database on the local PostgreSQL (dropped after the session).

    Unreachable server: skipped locally, a failure when CI=true.
    """
    try:
        url, drop = pg_database()
    except Exception as exc:  # psycopg2.OperationalError and friends
        message = f"PostgreSQL on 127.0.0.1:5432 unreachable: {' '.join(str(exc).split())}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    yield url
    drop()


def wait_for(predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it holds (True) or ``timeout_s`` passes (False)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return False
