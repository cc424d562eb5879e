"""The kernel's outputs are bitwise those of the kernel of commit e7bca75, on inputs stored with them.

tests/data/kernel_e7bca75.npz holds the kernel's inputs for the runs below (captured from the Simulator: the
modal tables, the inputs and their surprises of each group) and the SHA-256 of every output e7bca75's kernel made
from them.  The inputs are stored, not rebuilt, because numpy's and scipy's vector paths (sin, exp, the
discretisation's linear algebra) differ in the last bit between CPUs; the kernel's own arithmetic is IEEE with
explicit fused multiply-adds, the same on every x86-64 CPU.  A kernel restructured for compile time or cache
reuse must give the same results: the same operations in the same order.  Regenerate only with a change of the
numerics, by ``python tests/test_kernel_results.py`` in a git checkout (it compiles e7bca75's kernel from git
history, writes the file and says so).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib.util
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numba
import numpy as np
import pytest

from pipeline.solvers import kernels

pytestmark = pytest.mark.slow  # compiles e7bca75's lane widths of both models when the cache is cold

STORED = Path(__file__).parent / "data" / "kernel_e7bca75.npz"
COMMIT = "e7bca75"
OUTPUTS = (24, 25, 28, 29)  # acc_out, states_out, status, stop_index in the kernel's arguments after the widths
REAL = 27  # the kernel's flag "real modes stepped", which e7bca75's kernel did not have (it stepped them all)
STORED_OUTPUTS = tuple(j - (j > REAL) for j in OUTPUTS)  # the outputs among e7bca75's arguments


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def load() -> list[tuple[str, tuple[int, int, int], tuple, list[str]]]:
    """(name, widths, arguments with fresh outputs, e7bca75's output digests) of every stored call."""
    with np.load(STORED) as data:
        index = json.loads(str(data["index"]))
        calls = []
        for call in index:
            arguments = []
            for j, kind in enumerate(call["arguments"]):
                if isinstance(kind, dict):  # an array, stored once however many calls share it
                    a = data[kind["array"]]
                    arguments.append(np.zeros_like(a) if j in STORED_OUTPUTS else a)
                else:
                    arguments.append(kind)
            widths = tuple(call["widths"])
            arguments.insert(REAL, widths[2] > widths[1])
            calls.append((call["name"], widths, tuple(arguments), call["digests"]))
    return calls


@pytest.mark.parametrize("threads", [1, 2])
def test_outputs_are_bitwise_those_of_e7bca75(threads):
    differ = []
    for name, widths, arguments, stored in load():
        kernels.integrate_batch([(widths, arguments)], threads)
        now = [_digest(arguments[j]) for j in OUTPUTS]
        differ += [f"{name}[{j}]" for j, a, b in zip(OUTPUTS, stored, now) if a != b]
    assert not differ, f"{len(differ)} outputs differ from {COMMIT}'s: {', '.join(differ[:10])}"


#: The kernel's arguments (after the widths) whose last axis runs over the modes and lanes, [mode · lanes + lane].
MODAL = (0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 12, 13, 15, 16, 17, 18)


def _padded(arguments: tuple, lanes: int, q: int, real: int) -> tuple:
    """The arguments of a call with ``real`` zero real modes after its ``q`` modes, as the Simulator pads a
    model to the kernel shape it shares with another (simulator.pad_modes)."""

    def pad(a):
        a = a.reshape(*a.shape[:-1], q, lanes)
        a = np.concatenate([a, np.zeros((*a.shape[:-2], real, lanes))], axis=-2)
        return np.ascontiguousarray(a.reshape(*a.shape[:-2], (q + real) * lanes))

    return tuple(pad(a) if j in MODAL else a for j, a in enumerate(arguments))


@pytest.mark.parametrize("stepped", [False, True])
def test_a_model_padded_with_real_modes_gives_the_outputs_of_e7bca75_unpadded(stepped):
    """The locked model (7 complex modes) run in the active model's variant (7 complex, 4 real): e7bca75's
    outputs bitwise, so that one compiled variant per lane width serves both models; whether the padded real
    modes are skipped (as the Simulator asks when a group has no real modes of its own) or stepped."""
    differ, calls = [], 0
    for name, (lanes, qc, q), arguments, stored in load():
        if q != qc:
            continue
        arguments = _padded(arguments, lanes, q, 4)
        arguments = (*arguments[:REAL], stepped, *arguments[REAL + 1 :])
        kernels.integrate_batch([((lanes, qc, q + 4), arguments)], 1)
        now = [_digest(arguments[j]) for j in OUTPUTS]
        differ += [f"{name}[{j}]" for j, a, b in zip(OUTPUTS, stored, now) if a != b]
        calls += 1
    assert calls >= 6  # the locked runs of both studies: alone, ensemble and batch
    assert not differ, f"{len(differ)} padded outputs differ from {COMMIT}'s: {', '.join(differ[:10])}"


def capture() -> list[tuple[str, tuple[int, int, int], tuple]]:
    """The kernel calls of the shipped 1st- and 3rd-gear studies on 1-s run-ups, on one thread: Table 2 alone
    (with its states), Table 2 and its 16 robust members in one ensemble, and 20 random designs in one batch."""
    from pipeline import benchmark
    from pipeline.config import load_design, load_study
    from pipeline.objectives.robust import RobustAEAR
    from pipeline.solvers import Simulator

    got: list = []
    real = kernels.integrate_batch

    def recording(calls, threads):
        for widths, arguments in calls:
            got.append((name, widths, copy.deepcopy(arguments)))
        real(calls, threads)

    numba.set_num_threads(1)
    kernels.integrate_batch = recording
    try:
        for path in (benchmark.FIRST_GEAR, benchmark.THIRD_GEAR):
            study = load_study(path)
            spec = study.manoeuvre()
            manoeuvre = dataclasses.replace(spec.manoeuvre, duration_s=1.0)
            simulator = Simulator(spec.drivetrain, study.solver)
            design = load_design(benchmark.PAPER_DESIGN)
            name = f"{path.stem}/alone"
            simulator.run(design, manoeuvre, keep_states=True)
            members = [(design, 1.0), *RobustAEAR(None, study.robustness).members(design)]
            name = f"{path.stem}/ensemble"
            simulator.run_ensemble([d for d, _ in members], manoeuvre, [f for _, f in members])
            name = f"{path.stem}/batch"
            simulator.run(benchmark.random_designs(20), manoeuvre)
    finally:
        kernels.integrate_batch = real
    return [(f"{n}/{i}", w, a) for i, (n, w, a) in enumerate(got)]


def _old_kernels(folder: str):
    """e7bca75's pipeline/solvers/kernels.py from git history, as a module."""
    path = Path(folder) / "kernels_e7bca75.py"
    path.write_bytes(
        subprocess.run(
            ["git", "show", f"{COMMIT}:pipeline/solvers/kernels.py"],
            check=True,
            capture_output=True,
            cwd=Path(__file__).parent,
        ).stdout
    )
    spec = importlib.util.spec_from_file_location("kernels_e7bca75", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write() -> None:
    with tempfile.TemporaryDirectory() as folder:
        old = _old_kernels(folder)
        arrays, index = {}, []
        for name, widths, arguments in capture():
            for j in OUTPUTS:
                arguments[j][...] = 0  # a state the kernel does not write stays zero
            arguments = (*arguments[:REAL], *arguments[REAL + 1 :])  # e7bca75's arguments
            inputs = copy.deepcopy(arguments)
            old.batch_kernel(*widths)(*arguments)
            kinds = []
            for j, a in enumerate(inputs):
                if isinstance(a, np.ndarray):
                    a = a if j not in STORED_OUTPUTS else np.zeros(a.shape, a.dtype)
                    key = _digest(a)[:16] + "".join(f"_{n}" for n in a.shape) + a.dtype.str
                    arrays[key] = a
                    kinds.append({"array": key})
                else:
                    kinds.append(a.item() if isinstance(a, np.generic) else a)
            index.append(
                {
                    "name": name,
                    "widths": list(widths),
                    "arguments": kinds,
                    "digests": [_digest(arguments[j]) for j in STORED_OUTPUTS],
                }
            )
    np.savez_compressed(STORED, index=json.dumps(index), **arrays)
    print(f"wrote {STORED} ({len(index)} kernel calls)", file=sys.stderr)


if __name__ == "__main__":
    write()
