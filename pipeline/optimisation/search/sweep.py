"""A space-filling sweep of a study's [search] space, straight to CSV (``nes sweep``): the paper's DoE.

Row i is point i of the scrambled Sobol sequence of ``IndexedSampler`` (seed
[budget] seed unless given), mapped onto the space by ``SearchSpace.suggest`` — so it
is exactly the exploration's i-th new design, and the total-inertia
limit holds by construction.  Designs go through the study's objective
(``pipeline.objectives``) a batch at a time, two batches in flight (IN_FLIGHT: one prepares or scores in Python
while the other's kernel runs); each batch's rows are appended, in order, and flushed to disk as soon as it is
done, so an interrupted sweep keeps every finished row, and
``resume=True`` continues the file after checking that its rows are the
sweep's own (same columns, indices 0..k-1, parameters equal to the points).

Columns: ``index``, the parameters (kn1, Jn1_percent, cn1, ...: N·m/rad³,
% of J3, N·m·s/rad), ``inertia_percent``, ``aear`` (the nominal AEAR,
rad/s²·Hz; one ``aear_<manoeuvre>`` column each when there are several),
with a robust objective ``value`` (its statistic, ``value_<manoeuvre>``
likewise), ``ok``, ``reason``.  The best row is the best by the objective.
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numba

from pipeline.objectives import Objective
from pipeline.optimisation.names import manoeuvre_columns
from pipeline.optimisation.search.samplers import IndexedSampler, point_trial
from pipeline.optimisation.search.space import SearchSpace

#: Batches evaluated at once, each in a thread of its own: the kernel, run one call at a time with every core
#: (Simulator), releases the GIL, so the other batch's systems, discretisation and scoring run meanwhile
#: (docs/benchmarks.md, "Sweeps").  A design's result does not depend on its batch.
IN_FLIGHT = 2


class SweepError(ValueError):
    """The output file cannot be written or continued (one line)."""


def sweep_columns(space: SearchSpace, manoeuvres: Sequence[str], robust: bool = False) -> list[str]:
    values = manoeuvre_columns(manoeuvres, "value") if robust else []
    return ["index", *space.names, "inertia_percent", *manoeuvre_columns(manoeuvres, "aear"), *values, "ok", "reason"]


def sweep_params(space: SearchSpace, seed: int, start: int, stop: int) -> list[dict[str, float]]:
    """The parameters of sweep rows start..stop-1 (= the exploration's new designs of those places, qmc sampler)."""
    sampler = IndexedSampler(space.names, "qmc", seed)
    return [space.suggest(point_trial(sampler, i)) for i in range(start, stop)]


def _number(text: str) -> float:
    return float(text) if text else math.nan


def _cell(value: float) -> str:
    return repr(float(value)) if math.isfinite(value) else ""


@dataclass
class SweepResult:
    path: Path
    n: int  # rows in the file
    evaluated_here: int  # rows this run added
    elapsed_s: float
    failed: int  # rows with ok False (whole file)
    best: dict | None = None  # the best ok row (first objective column), as written
    columns: list[str] = field(default_factory=list)

    @property
    def rate(self) -> float:
        return self.evaluated_here / self.elapsed_s if self.elapsed_s > 0 else math.nan


class _Tally:
    """The failed rows and the best one by the objective's column, as the rows come."""

    def __init__(self, column: str):
        self.column, self.failed = column, 0
        self.best: dict | None = None

    def note(self, row: dict) -> None:
        if row["ok"] != "true":
            self.failed += 1
        elif self.best is None or _number(row[self.column]) > _number(self.best[self.column]):
            self.best = row


class Sweep:
    """N designs of a study's space through its objective, appended to a CSV a batch at a time."""

    def __init__(self, space: SearchSpace, objective: Objective, seed: int = 0, batch_size: int = 64):
        if batch_size < 1:
            raise SweepError(f"batch size must be positive, got {batch_size}")
        self.space, self.objective, self.manoeuvres = space, objective, objective.manoeuvres
        self.seed, self.batch_size = int(seed), int(batch_size)
        robust = objective.name != "nominal"
        self.columns = sweep_columns(space, self.manoeuvres, robust)
        self._aear = manoeuvre_columns(self.manoeuvres, "aear")
        self._values = manoeuvre_columns(self.manoeuvres, "value") if robust else []
        self.objective_column = (self._values or self._aear)[0]

    # -- the file ----------------------------------------------------------

    def _existing(self, path: Path) -> list[dict] | None:
        """The rows of a file to continue, checked to be this sweep's (None: empty, no header yet); a torn
        last line is cut off."""
        whole = path.read_bytes()
        data = whole[: whole.rfind(b"\n") + 1]  # without a row torn by a kill while it was written
        if data:
            rows = self._check(path, data)
        elif ",".join(self.columns).startswith(whole.decode("utf-8", "replace")):
            rows = None  # empty, or a header torn by a kill
        else:
            raise SweepError(f"{path} is not a sweep's CSV (no header line): give another --out")
        if len(data) < len(whole):  # checked to be this sweep's (or empty): drop the torn row
            with open(path, "r+b") as fh:
                fh.truncate(len(data))
        return rows

    def _check(self, path: Path, data: bytes) -> list[dict]:
        reader = csv.DictReader(data.decode("utf-8").splitlines())
        if reader.fieldnames != self.columns:
            raise SweepError(
                f"{path}: its columns ({', '.join(reader.fieldnames or [])}) are not this sweep's "
                f"({', '.join(self.columns)}): give another --out"
            )
        rows = list(reader)
        expected = sweep_params(self.space, self.seed, 0, len(rows))
        for i, (row, params) in enumerate(zip(rows, expected)):
            if row["index"] != str(i) or any(
                not math.isclose(_number(row[k]), v, rel_tol=1e-12) for k, v in params.items()
            ):
                raise SweepError(
                    f"{path}: row {i + 1} is not design {i} of this study's sweep with seed "
                    f"{self.seed} (another study, seed or edited file): give another --out"
                )
        return rows

    def _rows(self, start: int, params: list[dict], scores) -> list[dict]:
        rows = []
        for i, (p, score) in enumerate(zip(params, scores), start):
            aear = [float(score.aear.get(m, math.nan)) for m in self.manoeuvres]
            values = [float(score.values.get(m, math.nan)) for m in self.manoeuvres]
            reason = score.reason if not score.ok else ("" if all(map(math.isfinite, values)) else "non-finite value")
            rows.append(
                {
                    "index": str(i),
                    **{k: _cell(v) for k, v in p.items()},
                    "inertia_percent": _cell(score.inertia_percent),
                    **{c: _cell(a) for c, a in zip(self._aear, aear)},
                    **{c: _cell(v) for c, v in zip(self._values, values)},
                    "ok": "false" if reason else "true",
                    "reason": " ".join(reason.split()),
                }
            )
        return rows

    # -- the run -----------------------------------------------------------

    def run(self, n: int, out, resume: bool = False, progress: Callable[[int, int], None] | None = None) -> SweepResult:
        """Evaluate designs until ``out`` holds rows 0..n-1; progress(done, n) after every batch."""
        if n < 1:
            raise SweepError(f"--n must be a positive whole number, got {n}")
        path = Path(out)
        if not path.resolve().parent.is_dir():
            raise SweepError(f"--out {out}: folder {path.resolve().parent} does not exist")
        existing: list[dict] | None = None
        if path.exists():
            if not resume:
                raise SweepError(f"{path} exists: pass --resume to continue it, or give another --out")
            existing = self._existing(path)
        start = time.monotonic()
        tally = _Tally(self.objective_column)
        for row in existing or []:
            tally.note(row)
        done = len(existing or [])
        if progress:
            progress(min(done, n), n)
        written = self._append(path, existing is not None, done, n, tally, progress)
        return SweepResult(
            path, done + written, written, time.monotonic() - start, tally.failed, tally.best, self.columns
        )

    def _append(self, path: Path, header: bool, done: int, n: int, tally: _Tally, progress) -> int:
        """Rows ``done``..n-1 evaluated (``IN_FLIGHT`` batches at once) and appended to ``path`` in order, each
        batch flushed to disk; returns how many."""
        first = done
        threads = numba.get_num_threads()  # numba's thread count is per thread: the workers get the caller's
        with (
            open(path, "a", newline="", encoding="utf-8") as fh,
            ThreadPoolExecutor(IN_FLIGHT, initializer=numba.set_num_threads, initargs=(threads,)) as pool,
        ):
            writer = csv.DictWriter(fh, self.columns, lineterminator="\n")
            if not header:
                writer.writeheader()
            flight: deque = deque()  # (params, designs, future) of the batches submitted, in order
            submitted = done
            while done < n:
                while len(flight) < IN_FLIGHT and submitted < n:
                    stop = min(submitted + self.batch_size, n)
                    params = sweep_params(self.space, self.seed, submitted, stop)
                    designs = [self.space.design(p, name=f"sweep {i}") for i, p in enumerate(params, submitted)]
                    flight.append((params, designs, pool.submit(self.objective.evaluate, designs)))
                    submitted = stop
                params, designs, future = flight.popleft()
                scores = list(future.result())
                if len(scores) != len(designs):
                    raise SweepError(f"the objective returned {len(scores)} scores for {len(designs)} designs")
                rows = self._rows(done, params, scores)
                writer.writerows(rows)
                fh.flush()
                os.fsync(fh.fileno())
                for row in rows:
                    tally.note(row)
                done += len(designs)
                if progress:
                    progress(done, n)
        return done - first


__all__ = ["Sweep", "SweepError", "SweepResult", "sweep_columns", "sweep_params"]
