"""The environment fingerprint: what can change a result's last bits between two machines.

``environment_fingerprint()`` returns a flat, JSON-ready dict: the Python and numerical package versions,
the BLAS libraries loaded (numpy's and scipy's, through threadpoolctl: kind, version and the kernel
chosen for the CPU), the CPU model and its vector features relevant to numerics, and the CPU that
numba's LLVM compiles for. ``fingerprint_hash`` is a short, stable hash of it; ``differences`` names the
keys in which two fingerprints differ, e.g. for a one-time warning that results may differ in the last
bits. Thread counts are left out: the pipeline sets them itself.
"""

from __future__ import annotations

import hashlib
import json
import platform
from importlib import metadata
from pathlib import Path

#: Distributions whose versions enter the fingerprint, by their PyPI names.
PACKAGES = ("numpy", "scipy", "numba", "llvmlite", "scikit-learn", "optuna", "sqlalchemy")
#: /proc/cpuinfo flags that change numerical kernels (x86 SIMD widths and FMA; ARM NEON/SVE).
NUMERIC_FLAGS = frozenset(
    {
        "sse2",
        "sse4_1",
        "sse4_2",
        "avx",
        "avx2",
        "fma",
        "f16c",
        "avx512f",
        "avx512dq",
        "avx512cd",
        "avx512bw",
        "avx512vl",
        "avx512ifma",
        "avx512vbmi",
        "avx512_vnni",
        "avx512_bf16",
        "avx512_fp16",
        "asimd",
        "asimddp",
        "asimdhp",
        "sve",
        "sve2",
    }
)
CPUINFO = Path("/proc/cpuinfo")


def _package_version(name: str) -> str | None:
    """The installed version of distribution ``name``, or None if it is not installed."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _blas() -> list[dict]:
    """The distinct BLAS libraries loaded once numpy and scipy.linalg are: internal_api, version, architecture."""
    import numpy  # noqa: F401  (loads numpy's BLAS)
    import scipy.linalg  # noqa: F401  (and scipy's)
    from threadpoolctl import threadpool_info

    found = {
        (info.get("internal_api"), info.get("version"), info.get("architecture"))
        for info in threadpool_info()
        if info.get("user_api") == "blas"
    }
    return [
        {"internal_api": api, "version": version, "architecture": arch}
        for api, version, arch in sorted(found, key=lambda t: tuple(str(x) for x in t))
    ]


def cpu_from_cpuinfo(text: str) -> tuple[str | None, list[str]]:
    """(model name, sorted numeric flags) of the first processor in a /proc/cpuinfo text."""
    model: str | None = None
    flags: set[str] = set()
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key = key.strip().lower()
        if key in ("model name", "cpu model", "hardware") and model is None:
            model = value.strip()
        elif key in ("flags", "features") and not flags:
            flags = set(value.split())
    return model, sorted(flags & NUMERIC_FLAGS)


def _cpu(cpuinfo: Path) -> tuple[str, list[str] | None]:
    """CPU model and numeric flags from ``cpuinfo``; without it, platform's processor name and no flags (None)."""
    try:
        model, flags = cpu_from_cpuinfo(cpuinfo.read_text())
    except OSError:
        return platform.processor() or platform.machine(), None
    return model or platform.processor() or platform.machine(), flags


def _llvm_cpu() -> str | None:
    """The host CPU name numba's LLVM compiles for (None without llvmlite)."""
    try:
        import llvmlite.binding as llvm
    except ImportError:
        return None
    return llvm.get_host_cpu_name()


def environment_fingerprint(cpuinfo: str | Path = CPUINFO) -> dict:
    """Python and package versions, BLAS, CPU model and vector flags, LLVM target CPU: a flat JSON-ready dict."""
    model, flags = _cpu(Path(cpuinfo))
    return {
        "python": platform.python_version(),
        **{name: _package_version(name) for name in PACKAGES},
        "blas": _blas(),
        "machine": platform.machine(),
        "cpu_model": model,
        "cpu_flags": flags,
        "llvm_cpu": _llvm_cpu(),
    }


def fingerprint_hash(env: dict) -> str:
    """The first 16 hex digits of the sha256 of ``env`` as canonical JSON (sorted keys, no spaces)."""
    canonical = json.dumps(env, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(canonical.encode("ascii")).hexdigest()[:16]


def differences(a: dict, b: dict) -> list[str]:
    """The keys, sorted, whose values differ between two fingerprints (a key in one only counts)."""
    missing = object()
    return sorted(k for k in set(a) | set(b) if a.get(k, missing) != b.get(k, missing))
