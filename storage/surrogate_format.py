"""The plain-data form of a stored surrogate (the ``nes_surrogate.model`` column): JSON, never code.

A record is one JSON object: a format tag and version, and either (version 2, one
network) the fields below or (version 3, a committee of networks) a list
``networks`` of one object of those fields per network: the estimator's
settings (log mask, hidden layers, max_iter, random_state, the target's
dimension, the input permutations it is symmetrised over), the input and
target scalers' mean, scale and var, and the MLP's activations, weights
(``coefs``) and biases (``intercepts``).  Floats are written as Python's
``repr`` (what ``json`` does), which reads back as the same double, so a
reloaded model predicts bitwise the same.

``decode`` checks every field, type and shape before anything is built.  A
record in any other form (a pickle written by an older nes-pipeline, damaged
bytes, JSON of another shape) is refused with a one-line
``RefusedSurrogateError``; nothing in a record is ever executed.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nes_text import one_line

FORMAT = "nes-aear-surrogate"
VERSION = 3  # a committee's networks
ONE_NETWORK_VERSION = 2  # one network: its fields at the top level
READABLE = (1, 2, 3)  # 1: written before the permutations (none); 2: one network, its fields at the top level
ACTIVATIONS = ("identity", "logistic", "tanh", "relu")  # scikit-learn's MLP activations
_SCALER_KEYS = ("mean", "scale", "var")
_NETWORK_KEYS = (
    "log_mask",
    "hidden_layers",
    "max_iter",
    "random_state",
    "target_ndim",
    "activation",
    "out_activation",
    "x_scaler",
    "y_scaler",
    "coefs",
    "intercepts",
    "permutations",
)
MAX_NETWORKS = 64


class RefusedSurrogateError(ValueError):
    """A stored surrogate record not in the plain-data form: never loaded; a study treats it as absent and refits."""


@dataclass(frozen=True)
class Scaler:
    """A fitted StandardScaler's state (1-D arrays, one entry per column)."""

    mean: np.ndarray
    scale: np.ndarray
    var: np.ndarray


@dataclass(frozen=True)
class PlainSurrogate:
    """What an AEARSurrogate's ``predict`` needs, as numbers and names."""

    log_mask: tuple[bool, ...]
    hidden_layers: tuple[int, ...]
    max_iter: int
    random_state: int | None
    target_ndim: int  # 1: fitted on a vector (one output), 2: on a matrix
    activation: str
    out_activation: str
    x_scaler: Scaler
    y_scaler: Scaler
    coefs: tuple[np.ndarray, ...]  # layer k: (width k, width k+1)
    intercepts: tuple[np.ndarray, ...]
    permutations: tuple[tuple[int, ...], ...] = ()  # input orders that leave the objective unchanged


def encode(networks: Sequence[PlainSurrogate]) -> bytes:
    """The record's bytes (one entry per network), checked as a read checks them (what is written can be read
    back)."""

    def scaler(s: Scaler) -> dict:
        return {k: np.asarray(getattr(s, k), dtype=float).tolist() for k in _SCALER_KEYS}

    def network(plain: PlainSurrogate) -> dict:
        return {
            "log_mask": [bool(b) for b in plain.log_mask],
            "hidden_layers": [int(h) for h in plain.hidden_layers],
            "max_iter": plain.max_iter,
            "random_state": plain.random_state,
            "target_ndim": plain.target_ndim,
            "activation": plain.activation,
            "out_activation": plain.out_activation,
            "x_scaler": scaler(plain.x_scaler),
            "y_scaler": scaler(plain.y_scaler),
            "coefs": [np.asarray(c, dtype=float).tolist() for c in plain.coefs],
            "intercepts": [np.asarray(b, dtype=float).tolist() for b in plain.intercepts],
            "permutations": [[int(i) for i in order] for order in plain.permutations],
        }

    if len(networks) == 1:  # one network: the version-2 form, which every reader since version 2 takes
        document = {"format": FORMAT, "version": ONE_NETWORK_VERSION, **network(networks[0])}
    else:
        document = {"format": FORMAT, "version": VERSION, "networks": [network(p) for p in networks]}
    try:
        data = json.dumps(document, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError) as exc:
        raise RefusedSurrogateError(f"surrogate cannot be stored as plain data: {exc}") from None
    decode(data)
    return data


def _refuse(why: str):
    raise RefusedSurrogateError(f"stored surrogate refused: {why}")


def _no_constant(name: str):
    _refuse(f"non-finite number {name} in the record")


def decode(data: bytes) -> tuple[PlainSurrogate, ...]:
    """The checked networks of a record (one for versions 1 and 2); RefusedSurrogateError (one line) for anything
    not in this form."""
    if isinstance(data, memoryview):
        data = data.tobytes()
    if not isinstance(data, (bytes, bytearray)):
        _refuse(f"a {type(data).__name__}, not bytes")
    if data[:1] == b"\x80":
        _refuse("it is a pickle (written by an older nes-pipeline); pickles are never loaded, the study refits")
    try:
        document = json.loads(bytes(data).decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        _refuse(f"not JSON ({one_line(exc)})")
    if not isinstance(document, dict):
        _refuse(f"a JSON {type(document).__name__}, not an object")
    version = document.get("version")
    if document.get("format") != FORMAT or type(version) is not int or version not in READABLE:
        _refuse(
            f"format {document.get('format')!r} version {version!r}, "
            f"expected {FORMAT!r} version {' or '.join(map(str, READABLE))}"
        )
    if version < 3:
        keys = ("format", "version", *(_NETWORK_KEYS if version == ONE_NETWORK_VERSION else _NETWORK_KEYS[:-1]))
        if set(document) != set(keys):
            _refuse(f"fields {sorted(document)}, expected {sorted(keys)}")
        return (_network(document),)
    if set(document) != {"format", "version", "networks"}:
        _refuse(f"fields {sorted(document)}, expected ['format', 'networks', 'version']")
    networks = document["networks"]
    if not isinstance(networks, list) or not 1 <= len(networks) <= MAX_NETWORKS:
        _refuse(f"networks must be a list of 1 to {MAX_NETWORKS} objects")
    plains = []
    for k, network in enumerate(networks):
        if not isinstance(network, dict) or set(network) != set(_NETWORK_KEYS):
            _refuse(
                f"network {k}: fields {sorted(network) if isinstance(network, dict) else type(network).__name__}"
                f", expected {sorted(_NETWORK_KEYS)}"
            )
        plains.append(_network(network))
    if len({(p.log_mask, p.hidden_layers, p.target_ndim, p.permutations, p.y_scaler.mean.size) for p in plains}) > 1:
        _refuse("networks of different inputs, layers, outputs or permutations")
    return tuple(plains)


def _network(document: dict) -> PlainSurrogate:
    """One network's checked fields."""
    log_mask = tuple(_list(document["log_mask"], "log_mask", bool))
    hidden = tuple(_list(document["hidden_layers"], "hidden_layers", int))
    if not log_mask or any(h < 1 for h in hidden):
        _refuse("empty log_mask or a hidden layer narrower than 1")
    max_iter = _scalar(document["max_iter"], "max_iter", int)
    random_state = None if document["random_state"] is None else _scalar(document["random_state"], "random_state", int)
    target_ndim = _scalar(document["target_ndim"], "target_ndim", int)
    activation, out_activation = document["activation"], document["out_activation"]
    if activation not in ACTIVATIONS or out_activation not in ACTIVATIONS:
        _refuse(f"activations {activation!r}/{out_activation!r}, expected among {ACTIVATIONS}")
    y = document["y_scaler"]
    n_outputs = len(y["mean"]) if isinstance(y, dict) and isinstance(y.get("mean"), list) else 0
    if n_outputs < 1 or target_ndim not in (1, 2) or (target_ndim == 1 and n_outputs != 1):
        _refuse(f"target of dimension {target_ndim} with {n_outputs} output(s)")
    widths = (len(log_mask), *hidden, n_outputs)
    coefs, intercepts = document["coefs"], document["intercepts"]
    if not (
        isinstance(coefs, list) and isinstance(intercepts, list) and len(coefs) == len(intercepts) == len(widths) - 1
    ):
        _refuse(f"coefs and intercepts must be lists of {len(widths) - 1} layers")
    orders = _list(document.get("permutations", []), "permutations", list)
    permutations = tuple(tuple(_list(order, "permutation", int)) for order in orders)
    if any(sorted(order) != list(range(len(log_mask))) for order in permutations):
        _refuse(f"a permutation that is not an order of the {len(log_mask)} inputs")
    return PlainSurrogate(
        log_mask,
        hidden,
        max_iter,
        random_state,
        target_ndim,
        activation,
        out_activation,
        _scaler(document["x_scaler"], widths[0], "x_scaler"),
        _scaler(document["y_scaler"], n_outputs, "y_scaler"),
        tuple(_array(c, (widths[k], widths[k + 1]), f"coefs[{k}]") for k, c in enumerate(coefs)),
        tuple(_array(b, (widths[k + 1],), f"intercepts[{k}]") for k, b in enumerate(intercepts)),
        permutations,
    )


def _scalar(value, name: str, kind: type):
    if type(value) is not kind:  # exact: a bool is not an int here, nor an int a bool
        _refuse(f"{name} must be a{'n' if kind is int else ''} {kind.__name__}, got {type(value).__name__}")
    return value


def _list(value, name: str, kind: type) -> list:
    if not isinstance(value, list):
        _refuse(f"{name} must be a list, got {type(value).__name__}")
    return [_scalar(v, f"{name} entry", kind) for v in value]


def _array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """A float64 array of exactly that shape from nested JSON lists of finite numbers."""

    def check(v, depth: int) -> None:
        if depth == len(shape):
            if type(v) not in (float, int):
                _refuse(f"{name} holds a {type(v).__name__}, not a number")
        elif not isinstance(v, list) or len(v) != shape[depth]:
            _refuse(f"{name} is not of shape {shape}")
        else:
            for item in v:
                check(item, depth + 1)

    check(value, 0)
    array = np.array(value, dtype=np.float64).reshape(shape)
    if not np.all(np.isfinite(array)):
        _refuse(f"{name} holds a non-finite number")
    return array


def _scaler(value, width: int, name: str) -> Scaler:
    if not isinstance(value, dict) or set(value) != set(_SCALER_KEYS):
        _refuse(f"{name} must be an object with fields {list(_SCALER_KEYS)}")
    scaler = Scaler(*(_array(value[k], (width,), f"{name}.{k}") for k in _SCALER_KEYS))
    if np.any(scaler.scale <= 0) or np.any(scaler.var < 0):
        _refuse(f"{name} has a scale that is not positive or a negative variance")
    return scaler


__all__ = ["ACTIVATIONS", "FORMAT", "PlainSurrogate", "RefusedSurrogateError", "Scaler", "VERSION", "decode", "encode"]
