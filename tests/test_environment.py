"""pipeline.environment: the fingerprint against independent sources, its hash and differences."""

import ctypes
import hashlib
import json
import os
import platform
import subprocess
import sys

import llvmlite
import llvmlite.binding as llvm
import numba
import numpy
import optuna
import pytest
import scipy
import sklearn
import sqlalchemy
from threadpoolctl import threadpool_info

from pipeline.environment import cpu_from_cpuinfo, differences, environment_fingerprint, fingerprint_hash

CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Example CPU @ 2.00GHz
flags\t\t: fpu sse2 ssse3 fma sse4_1 sse4_2 avx avx2 avx512f bmi2 amx_tile
bogomips\t: 4000.00

processor\t: 1
model name\t: Other CPU
flags\t\t: fpu sse2
"""


@pytest.fixture(scope="module")
def env():
    return environment_fingerprint()


def test_versions_are_the_imported_modules(env):
    """Each version is the imported module's own __version__ (the fingerprint reads the installed metadata)."""
    modules = {
        "numpy": numpy,
        "scipy": scipy,
        "numba": numba,
        "llvmlite": llvmlite,
        "scikit-learn": sklearn,
        "optuna": optuna,
        "sqlalchemy": sqlalchemy,
    }
    assert {name: env[name] for name in modules} == {name: m.__version__ for name, m in modules.items()}
    assert env["python"] == "{}.{}.{}".format(*sys.version_info[:3])


def test_blas_is_numpy_build_blas(env):
    """numpy's BLAS, as its build configuration names it, is among the fingerprint's BLAS libraries."""
    built = numpy.show_config(mode="dicts")["Build Dependencies"]["blas"]
    assert any(b["internal_api"] in built["name"] and b["version"] == built["version"] for b in env["blas"])


def test_openblas_architecture_is_its_corename(env):
    """The kernel named for each loaded OpenBLAS is what the library itself answers (openblas_get_corename)."""
    names = {}
    for info in threadpool_info():
        if info.get("internal_api") != "openblas":
            continue
        lib = ctypes.CDLL(info["filepath"])
        symbol = info["prefix"].removeprefix("lib").rstrip("_")
        for name in (f"{symbol}_get_corename64_", f"{symbol}_get_corename", "openblas_get_corename"):
            if hasattr(lib, name):
                getter = getattr(lib, name)
                getter.restype = ctypes.c_char_p
                names[info["version"]] = getter().decode()
                break
    if not names:
        pytest.skip("no OpenBLAS loaded")
    openblas = {b["version"]: b["architecture"] for b in env["blas"] if b["internal_api"] == "openblas"}
    assert {v: a.lower() for v, a in openblas.items()} == {v: n.lower() for v, n in names.items()}


def test_cpu_flags_agree_with_llvm(env):
    """The x86 vector flags from /proc/cpuinfo agree with what LLVM detects from CPUID (and its CPU name)."""
    assert env["llvm_cpu"] == llvm.get_host_cpu_name()
    if env["machine"] != "x86_64" or env["cpu_flags"] is None:
        pytest.skip("x86_64 with /proc/cpuinfo only")
    detected = llvm.get_host_cpu_features()
    for flag in ("sse4_2", "avx", "avx2", "fma", "avx512f"):
        assert (flag in env["cpu_flags"]) == bool(detected.get(flag.replace("_", "."))), flag


def test_cpuinfo_parsing_and_fallback(tmp_path):
    """The first processor's model and only the numeric flags; without the file, platform's name and None."""
    assert cpu_from_cpuinfo(CPUINFO) == (
        "Example CPU @ 2.00GHz",
        ["avx", "avx2", "avx512f", "fma", "sse2", "sse4_1", "sse4_2"],
    )
    path = tmp_path / "cpuinfo"
    path.write_text(CPUINFO)
    assert environment_fingerprint(path)["cpu_model"] == "Example CPU @ 2.00GHz"
    missing = environment_fingerprint(tmp_path / "absent")
    assert missing["cpu_model"] == (platform.processor() or platform.machine()) and missing["cpu_flags"] is None


def test_hash_is_canonical_json(env):
    """sha256 of the sorted-key JSON, key order irrelevant, any one changed field changes it; JSON round trip."""
    assert json.loads(json.dumps(env)) == env
    expected = hashlib.sha256(json.dumps(env, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    assert fingerprint_hash(env) == expected[:16]
    assert fingerprint_hash(dict(reversed(list(env.items())))) == fingerprint_hash(env)
    hashes = {fingerprint_hash({**env, key: "changed"}) for key in env}
    assert len(hashes) == len(env) and fingerprint_hash(env) not in hashes


@pytest.mark.slow
def test_hash_is_the_same_in_another_process(env):
    """No per-process ordering (sets, hash seeds) enters the fingerprint."""
    code = "from pipeline.environment import *; print(fingerprint_hash(environment_fingerprint()))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONHASHSEED": "123"},
    ).stdout.strip()
    assert out == fingerprint_hash(env)


def test_differences_names_exactly_the_changed_keys(env):
    """Changed, added and removed keys are named, sorted; equal fingerprints have none."""
    assert differences(env, dict(env)) == []
    other = {**env, "numpy": "0.0", "blas": [], "extra": 1}
    del other["cpu_model"]
    assert differences(env, other) == ["blas", "cpu_model", "extra", "numpy"]
    assert differences(other, env) == ["blas", "cpu_model", "extra", "numpy"]
