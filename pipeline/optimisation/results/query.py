"""The trials of a study as a DataFrame, and a safe filter expression over its columns.

``TrialFilter("aear > 1000 and Jn1_percent < 8")`` parses with Python's
``ast`` and accepts only column names, numbers, strings, True/False/None,
comparisons (== != < <= > >=, chained), ``and``/``or``/``not`` and unary
minus; it is evaluated on the DataFrame, never pasted into SQL or eval().
"""

from __future__ import annotations

import ast
import math
import operator

import numpy as np
import optuna
import pandas as pd

from nes_text import one_line
from pipeline.objectives import ScoreAttr
from pipeline.optimisation.names import TrialAttr, manoeuvre_columns
from pipeline.optimisation.search import ranking

_COMPARE = {
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
}


_MAX_INT = 2**1023  # beyond it an integer cannot be compared with a float column


def _is_number(value) -> bool:
    return isinstance(value, (int, float))


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 30 else f"{text[:12]}...({len(text)} digits)"


class FilterError(ValueError):
    """A --where expression that is not a safe filter over the table's columns."""


def trials_frame(study: optuna.Study, manoeuvres) -> pd.DataFrame:
    """One row per trial: number, state, parameters, the objective's value (per manoeuvre), its ranking
    ``score`` (``search.ranking.scores``: the value; with several manoeuvres the compromise; NaN without
    values), the nominal AEAR (per manoeuvre), constraint, inertia, stage, worker, failure, duration."""
    manoeuvres = list(manoeuvres)
    aear_columns = manoeuvre_columns(manoeuvres, "aear")
    value_columns = manoeuvre_columns(manoeuvres, "value")
    rows = []
    param_names: list[str] = []
    for t in study.get_trials(deepcopy=False):
        for name in t.params:
            if name not in param_names:
                param_names.append(name)
        aear = t.user_attrs.get(ScoreAttr.AEAR) or {}
        constraint = next((v for k, v in t.system_attrs.items() if k.startswith("constraints")), None)
        if isinstance(constraint, (list, tuple)):
            constraint = constraint[0] if constraint else None
        row = {
            "number": t.number,
            "state": t.state.name,
            **t.params,
            **dict(zip(value_columns, t.values if t.values is not None else [math.nan] * len(manoeuvres))),
            **{c: (aear.get(m) if aear.get(m) is not None else math.nan) for c, m in zip(aear_columns, manoeuvres)},
            "inertia_percent": t.user_attrs.get(ScoreAttr.INERTIA_PERCENT, math.nan),
            "constraint": constraint if constraint is not None else math.nan,
            "stage": t.user_attrs.get(TrialAttr.STAGE, ""),
            "worker": t.user_attrs.get(TrialAttr.WORKER, ""),
            "failure": t.user_attrs.get(ScoreAttr.FAILURE, ""),
            "duration_s": t.duration.total_seconds() if t.duration is not None else math.nan,
        }
        rows.append(row)
    columns = [
        "number",
        "state",
        *param_names,
        *value_columns,
        *aear_columns,
        "inertia_percent",
        "constraint",
        "stage",
        "worker",
        "failure",
        "duration_s",
    ]
    frame = pd.DataFrame(rows, columns=columns)
    values = np.array(frame[value_columns], dtype=float)
    values[(frame["state"] != "COMPLETE").to_numpy()] = math.nan
    frame.insert(columns.index(value_columns[-1]) + 1, "score", ranking.scores(values))
    return frame


class TrialFilter:
    """A parsed --where expression; ``mask(frame)`` is the rows it keeps."""

    def __init__(self, expression: str):
        self.expression = expression
        try:
            self.tree = ast.parse(expression.strip(), mode="eval")
        except SyntaxError as exc:
            raise FilterError(f"--where {expression!r}: not an expression ({one_line(exc.msg)})") from None
        except (ValueError, RecursionError, MemoryError) as exc:  # NUL characters; nesting beyond the parser
            raise FilterError(f"--where {expression!r}: not an expression ({one_line(exc)})") from None
        try:
            self._check(self.tree.body)
        except RecursionError:
            raise FilterError(f"--where {expression!r}: nested too deeply") from None

    def _check(self, node) -> None:
        if isinstance(node, ast.BoolOp):
            for value in node.values:
                self._check(value)
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            self._check(node.operand)
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            if isinstance(node.operand, ast.Constant) and not _is_number(node.operand.value):
                raise FilterError(
                    f"--where {self.expression!r}: minus needs a number, got {ast.unparse(node.operand)!r}"
                )
            self._check(node.operand)
        elif isinstance(node, ast.Compare):
            for op in node.ops:
                if type(op) not in _COMPARE:
                    raise FilterError(
                        f"--where {self.expression!r}: operator {type(op).__name__} not allowed "
                        f"(use == != < <= > >=, and, or, not)"
                    )
            for operand in (node.left, *node.comparators):
                self._check(operand)
        elif isinstance(node, ast.Name):
            pass
        elif isinstance(node, ast.Constant) and (node.value is None or isinstance(node.value, (int, float, str))):
            if isinstance(node.value, int) and not isinstance(node.value, bool) and abs(node.value) > _MAX_INT:
                raise FilterError(f"--where {self.expression!r}: number {_short(node.value)} is too large")
        else:
            raise FilterError(
                f"--where {self.expression!r}: {ast.unparse(node)!r} is not allowed "
                f"(only column names, numbers, strings, comparisons, and/or/not)"
            )

    def mask(self, frame: pd.DataFrame) -> pd.Series:
        try:
            value = self._eval(self.tree.body, frame)
        except RecursionError:
            raise FilterError(f"--where {self.expression!r}: nested too deeply") from None
        return self._as_mask(value, frame)

    def _eval(self, node, frame):
        if isinstance(node, ast.BoolOp):
            values = [self._as_mask(self._eval(v, frame), frame) for v in node.values]
            combine = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
            result = values[0]
            for v in values[1:]:
                result = combine(result, v)
            return result
        if isinstance(node, ast.UnaryOp):
            operand = self._eval(node.operand, frame)
            if isinstance(node.op, ast.Not):
                return ~self._as_mask(operand, frame)
            try:
                return -operand
            except TypeError:  # a column of text
                raise FilterError(
                    f"--where {self.expression!r}: minus needs numbers, got {ast.unparse(node.operand)!r}"
                ) from None
        if isinstance(node, ast.Compare):
            left = self._eval(node.left, frame)
            result = None
            for op, comparator in zip(node.ops, node.comparators):
                right = self._eval(comparator, frame)
                try:
                    part = self._as_mask(_COMPARE[type(op)](left, right), frame)
                except TypeError as exc:
                    raise FilterError(f"--where {self.expression!r}: cannot compare: {exc}") from None
                result = part if result is None else result & part
                left = right
            return result
        if isinstance(node, ast.Name):
            if node.id not in frame.columns:
                raise FilterError(
                    f"--where {self.expression!r}: unknown column {node.id!r} (columns: {', '.join(frame.columns)})"
                )
            return frame[node.id]
        return node.value

    @staticmethod
    def _as_mask(value, frame) -> pd.Series:
        """Truth per row; a missing value (NaN, None) is False, whatever the column's dtype."""
        if not isinstance(value, pd.Series):
            return pd.Series(bool(value), index=frame.index)
        known = value.notna()
        mask = pd.Series(False, index=value.index)
        mask[known] = value[known].astype(bool)
        return mask


__all__ = ["FilterError", "TrialFilter", "trials_frame"]
