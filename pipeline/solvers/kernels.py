"""Compiled exponential Adams (PECE) time stepping of a batch of systems in lockstep (numba).

Per step: predict with the k-point exponential Adams-Bashforth formula,
evaluate the NES forces there, correct with the (k+1)-point exponential
Adams-Moulton formula (from the prediction and the inputs' surprise, see
discretise.py), evaluate again (PECE).  The order grows from 1 to k
over the first steps, which start from the quasi-static windup.

One step of one system is a chain (modal state → NES angle → cubic force →
corrector) too short to fill the vector units, so a group of ``lanes``
systems is stepped together: every modal array holds the group's systems
innermost, index [mode · lanes + lane] on its last axis, and every loop runs
over that axis or over the lanes, so that each vector instruction advances
several independent systems.  The widths (lanes, complex entries, modes)
are compile-time constants, so that every loop has a known length.

Complex quantities are separate real and imaginary arrays.  The modes are
complex first, real after (discretise.py); the first ``qc`` entries of the
last axis are stepped as complex numbers, the rest as real ones.  A real
mode's tables have no imaginary part, so its imaginary part never reaches
its real part, and either way of stepping it gives the same real part (a real
mode in a complex entry only adds products with an exact zero).  Each sum runs
over the complex entries first and the real ones after, in a pass of its own,
so that a group whose real entries are all padding (a model with fewer modes
than the variant's, simulator.pad_modes) skips them with one branch per sum;
an entry's sum is the same sequence of operations either way.

No fast-math: the multiply-adds are explicit fused operations (``fma``, IEEE's
a·b + c rounded once) and nothing is reassociated or contracted by the
compiler, so a lane's arithmetic is the same sequence of IEEE operations in a
vector or a scalar loop, and a system's result does not depend on its group,
lane or batch.

Each width triple is a compiled *variant* of one function, `_integrate_group`:
numba compiles it for the widths as literal types (``variant``), stores it in
its cache (``NUMBA_CACHE_DIR``, else beside this file or in the user's cache),
and every later process loads it from there.  A batch's groups run on Python
threads (``integrate_batch``): the kernel releases the GIL, so no parallel
(parfor) compilation is needed, and a variant costs one serial compile.  It
works on arrays without owners (``_borrow``: their views are not reference
counted) that it may assume distinct (LLVM's noalias), its scratch arrays
among its arguments (``scratch``): a lone system's step is a chain of short
loops, in which the two took 40 % of the time.  ``compile_variants``
compiles the missing variants of a study in parallel processes, each into
the shared cache.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from functools import cache
from multiprocessing import get_context

import llvmlite.ir
import numpy as np
from numba import literally, njit, types
from numba.core import cgutils
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.extending import intrinsic

log = logging.getLogger(__name__)

OK, NON_FINITE, DIVERGED = 0, 1, 2

#: Rows of the linear history buffer beyond the order: its last rows are
#: moved back to the start once per this many steps, instead of ring-index
#: arithmetic at every step.
HISTORY_ROWS = 256


@intrinsic
def fma(typingctx, a, b, c):
    """a·b + c rounded once (IEEE fused multiply-add, llvm.fma; one instruction on CPUs with FMA, a correctly
    rounded library call on others): the same result in a scalar or a vector loop."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        f64 = llvmlite.ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [f64], llvmlite.ir.FunctionType(f64, [f64, f64, f64]))
        return builder.call(fn, args)

    return sig, codegen


@intrinsic
def _borrow(typingctx, a):
    """The array ``a`` without its owner (numba's meminfo): its views are not reference counted (an atomic
    increment and decrement each, which cost a lone system's step a third of its time).  Only for an array that
    outlives every use of the result."""

    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, value=args[0])
        array.meminfo = cgutils.get_null_value(array.meminfo.type)
        array.parent = cgutils.get_null_value(array.parent.type)
        return array._getvalue()

    return a(a), codegen


class _NoAliasCompiler(CompilerBase):
    """numba's nopython pipeline with its ``noalias`` flag: the function's array arguments are marked as not
    aliasing one another (LLVM's noalias), so that loads need not be repeated after each store.  Only for a
    function whose arrays are distinct buffers."""

    def define_pipelines(self):
        self.state.flags.noalias = True
        return [DefaultPassBuilder.define_nopython_pipeline(self.state)]


@njit(cache=True, inline="always")
def _lane_dot(a_re, a_im, b_re, b_im, qc, n, real, lanes, t, out, first):
    """out[first + l] = Re(a · b) over the modes, for each lane l (a_*, b_*: (n,) = (q·lanes,); entries from qc
    on real, left out unless ``real``).

    The products go to the scratch t (q·lanes + lanes,) first, then the running sums t[x + lanes] += t[x]:
    a recurrence of distance ``lanes`` within one array, which vectorises over the lanes."""
    for x in range(lanes):
        t[x] = 0.0
    for x in range(qc):
        t[x + lanes] = fma(-a_im[x], b_im[x], a_re[x] * b_re[x])
    for x in range(qc):
        t[x + lanes] += t[x]
    if not real:
        for x in range(lanes):
            out[first + x] = t[qc + x]
        return
    for x in range(qc, n):
        t[x + lanes] = a_re[x] * b_re[x]
    for x in range(qc, n):
        t[x + lanes] += t[x]
    for x in range(lanes):
        out[first + x] = t[n + x]


@njit(cache=True, inline="always")
def _tile(values, first, lanes, n, out):
    """out[i·lanes + l] = values[first + l] for every mode i: each lane's value spread over its modes."""
    for x in range(lanes):
        out[x] = values[first + x]
    for x in range(lanes, n):
        out[x] = out[x - lanes]


@njit(cache=True, inline="always")
def _nes_forces(e_re, e_im, rows_re, rows_im, kn, qc, n, real, lanes, t, rel, s):
    """Eq. 9-14's cubic forces s_j = kn_j · Δ_j³ with Δ_j = x_clutch − x_NES_j = Re(row_j · η), per lane
    (rel, s, kn: (m·lanes,), NES-major)."""
    for j in range(rows_re.shape[0]):
        _lane_dot(rows_re[j], rows_im[j], e_re, e_im, qc, n, real, lanes, t, rel, j * lanes)
    for x in range(s.size):
        r = rel[x]
        s[x] = kn[x] * r * r * r


@njit(cache=True, inline="always")
def _add_inputs(in_re, in_im, u_row, scale_t, s, qc, n, real, lanes, spread, out_re, out_im):
    """out += W⁻¹B [u · scale, s]: the inputs u shared by the group (scaled per lane, scale_t tiled over the
    modes) and each lane's NES forces s (m·lanes,; spread (m, q·lanes) their tiles), in this order; the real
    entries after the complex ones (each entry's sum in the same order), and only if ``real``."""
    nu = u_row.size
    m = s.size // lanes
    for k in range(nu):
        v = u_row[k]
        for x in range(qc):
            w = v * scale_t[k, x]
            out_re[x] = fma(in_re[k, x], w, out_re[x])
            out_im[x] = fma(in_im[k, x], w, out_im[x])
    for j in range(m):
        _tile(s, j * lanes, lanes, n, spread[j])
        for x in range(qc):
            w = spread[j, x]
            out_re[x] = fma(in_re[nu + j, x], w, out_re[x])
            out_im[x] = fma(in_im[nu + j, x], w, out_im[x])
    if not real:
        return
    for k in range(nu):
        v = u_row[k]
        for x in range(qc, n):
            out_re[x] = fma(in_re[k, x], v * scale_t[k, x], out_re[x])
    for j in range(m):
        for x in range(qc, n):
            out_re[x] = fma(in_re[nu + j, x], spread[j, x], out_re[x])


@njit(cache=True, inline="always")
def _add_history(w_re, w_im, o, h_re, h_im, newest, qc, n, real, out_re, out_im):
    """Exponential Adams-Bashforth sum: out += Σ_{j=0}^{o} w[o, j] · h[newest − j] (complex, elementwise; the
    real entries from qc on after the complex ones, and only if ``real``).

    Two terms per pass over out, added in the order of j as one at a time would: half the loads and stores of
    out, the same rounding."""
    j = 0
    while j < o:
        r = newest - j
        for x in range(qc):
            a, b, c, d = w_re[o, j, x], w_im[o, j, x], h_re[r, x], h_im[r, x]
            e, f, g, k = w_re[o, j + 1, x], w_im[o, j + 1, x], h_re[r - 1, x], h_im[r - 1, x]
            out_re[x] = fma(-f, k, fma(e, g, fma(-b, d, fma(a, c, out_re[x]))))
            out_im[x] = fma(f, g, fma(e, k, fma(b, c, fma(a, d, out_im[x]))))
        j += 2
    if j == o:
        r = newest - j
        for x in range(qc):
            a, b, c, d = w_re[o, j, x], w_im[o, j, x], h_re[r, x], h_im[r, x]
            out_re[x] = fma(-b, d, fma(a, c, out_re[x]))
            out_im[x] = fma(b, c, fma(a, d, out_im[x]))
    if not real:
        return
    j = 0
    while j < o:
        r = newest - j
        for x in range(qc, n):
            out_re[x] = fma(w_re[o, j + 1, x], h_re[r - 1, x], fma(w_re[o, j, x], h_re[r, x], out_re[x]))
        j += 2
    if j == o:
        r = newest - j
        for x in range(qc, n):
            out_re[x] = fma(w_re[o, j, x], h_re[r, x], out_re[x])


# fmt: off
@njit(cache=True, nogil=True, pipeline_class=_NoAliasCompiler)
def _integrate_group(
    lanes, qc_modes, q, prop_re, prop_im, pred_re, pred_im, gam_re, gam_im, extra, in_re, in_im, rows_re,
    rows_im, kn, acc_re, acc_im, acc_input, rec_re, rec_im, eta_re0, eta_im0, u, du, scale, decimation, limit,
    acc_out, states_out, keep_states, real, status, stop_index, e_re, e_im, p_re, p_im, d_re, d_im, t, spread,
    scale_t, h_re, h_im, sh, s, s_pred, rel, rel_pred, surprise, acc, state, alive,
):
    # fmt: on
    """Integrate one group of ``lanes`` systems of ``q`` modes, the first ``qc_modes`` complex, over the inputs u
    (scaled per lane by ``scale``) in lockstep; the three widths are literal (compile-time) constants.

    Arguments: the group's modal tables with the lanes innermost (see the module's docstring), the shared
    Adams extrapolation weights ``extra`` (K, K) and inputs u (steps, nu) with their surprises du
    (simulator.input_surprise), ``scale`` (nu, lanes) the factor on each lane's inputs, kn (m·lanes,), the
    outputs acc_out (lanes, T), states_out (lanes, T, 2n), status and stop_index (lanes,), then the scratch
    arrays (``scratch``).  ``real`` False: every real entry is padding (simulator.pad_modes: exact zeros, which
    stay zero), and is not stepped.  A lane that fails is flagged in status and stop_index, its remaining output
    set to NaN; its arithmetic goes on (the others do not read it) until every lane has failed.

    Every array is ``_borrow``ed (none is reference counted) and assumed distinct from the others (LLVM's
    noalias, ``_NoAliasCompiler``): the scratch arrays are arguments, not allocated here, for the compiler to
    know that of them too."""
    literally(lanes)
    literally(qc_modes)
    literally(q)
    b = _borrow  # every array outlives the call
    (
        prop_re, prop_im, pred_re, pred_im, gam_re, gam_im, extra, in_re, in_im, rows_re, rows_im, kn, acc_re,
        acc_im, acc_input, rec_re, rec_im, eta_re0, eta_im0, u, du, scale, acc_out, states_out, status, stop_index,
        e_re, e_im, p_re, p_im, d_re, d_im, t, spread, scale_t, h_re, h_im, sh, s, s_pred, rel, rel_pred,
        surprise, acc, state, alive,
    ) = (
        b(prop_re), b(prop_im), b(pred_re), b(pred_im), b(gam_re), b(gam_im), b(extra), b(in_re), b(in_im),
        b(rows_re), b(rows_im), b(kn), b(acc_re), b(acc_im), b(acc_input), b(rec_re), b(rec_im), b(eta_re0),
        b(eta_im0), b(u), b(du), b(scale), b(acc_out), b(states_out), b(status), b(stop_index), b(e_re), b(e_im),
        b(p_re), b(p_im), b(d_re), b(d_im), b(t), b(spread), b(scale_t), b(h_re), b(h_im), b(sh), b(s),
        b(s_pred), b(rel), b(rel_pred), b(surprise), b(acc), b(state), b(alive),
    )
    QL = q * lanes
    QC = qc_modes * lanes  # complex entries, the others real
    K = pred_re.shape[0]
    n_out = acc_out.shape[1]
    nu = u.shape[1]
    ml = kn.size  # NES · lanes
    rows = h_re.shape[0]
    for x in range(QL):
        e_re[x] = eta_re0[x]
        e_im[x] = eta_im0[x]
    for k in range(nu):
        _tile(scale[k], 0, lanes, QL, scale_t[k])
    n_alive = lanes
    for x in range(lanes):
        status[x] = OK
        stop_index[x] = n_out
    top = K - 2  # the newest row of the history but for the first step's, which the loop's first pass adds
    n_steps = (n_out - 1) * decimation
    next_out = 0
    for n in range(n_steps + 1):
        # the NES forces at η_n and the modal inputs F_n of step n (u[n], s), as the history's newest row
        _nes_forces(e_re, e_im, rows_re, rows_im, kn, QC, QL, real, lanes, t, rel, s)
        if top + 1 == rows:  # keep the newest K − 1 rows, at the start
            for r in range(K - 1):
                for x in range(QL):
                    h_re[r, x] = h_re[top - K + 2 + r, x]
                    h_im[r, x] = h_im[top - K + 2 + r, x]
                for x in range(ml):
                    sh[r, x] = sh[top - K + 2 + r, x]
            top = K - 2
        top += 1
        for x in range(QC):
            h_re[top, x] = 0.0
            h_im[top, x] = 0.0
        if real:
            for x in range(QC, QL):
                h_re[top, x] = 0.0
        _add_inputs(in_re, in_im, u[n], scale_t, s, QC, QL, real, lanes, spread, h_re[top], h_im[top])
        for x in range(ml):
            sh[top, x] = s[x]
        if n == next_out:  # output: ẍ4 = Re(row · η) + accel_input · [u, s]; failures
            k_out = n // decimation
            next_out += decimation
            _lane_dot(acc_re, acc_im, e_re, e_im, QC, QL, real, lanes, t, acc, 0)
            if keep_states:
                for r in range(rec_re.shape[0]):
                    _lane_dot(rec_re[r], rec_im[r], e_re, e_im, QC, QL, real, lanes, t, state, 0)
                    for lane in range(lanes):
                        if alive[lane]:
                            states_out[lane, k_out, r] = state[lane]
            for lane in range(lanes):
                if not alive[lane]:
                    continue
                a = acc[lane]
                for k in range(nu):
                    a += acc_input[k, lane] * (u[n, k] * scale[k, lane])
                worst = 0.0
                for j in range(ml // lanes):
                    a += acc_input[nu + j, lane] * s[j * lanes + lane]
                    worst = max(worst, abs(rel[j * lanes + lane]))
                acc_out[lane, k_out] = a
                failed = NON_FINITE if not np.isfinite(a) else DIVERGED if worst > limit else OK
                if failed != OK:
                    for k in range(k_out, n_out):
                        acc_out[lane, k] = np.nan
                    status[lane] = failed
                    stop_index[lane] = k_out
                    alive[lane] = False
                    n_alive -= 1
            if n_alive == 0:
                return
        if n == n_steps:
            break
        o = min(n + 1, K) - 1  # points of the predictor − 1
        for x in range(QC):  # predictor: η^P = e^{hλ} η + Σj w_j F_{n−j}
            p_re[x] = fma(-prop_im[x], e_im[x], prop_re[x] * e_re[x])
            p_im[x] = fma(prop_im[x], e_re[x], prop_re[x] * e_im[x])
        if real:
            for x in range(QC, QL):
                p_re[x] = prop_re[x] * e_re[x]
        _add_history(pred_re, pred_im, o, h_re, h_im, top, QC, QL, real, p_re, p_im)
        _nes_forces(p_re, p_im, rows_re, rows_im, kn, QC, QL, real, lanes, t, rel_pred, s_pred)
        # corrector: η^C = η^P + γ ⊙ W⁻¹B (w_{n+1} − Σj αj w_{n−j}), inputs w = [u, s]; u's part is du[n]
        for x in range(ml):
            surprise[x] = s_pred[x]
        for j in range(o + 1):
            a = extra[o, j]
            for x in range(ml):
                surprise[x] = fma(-a, sh[top - j, x], surprise[x])
        for x in range(QC):
            d_re[x] = 0.0
            d_im[x] = 0.0
        if real:
            for x in range(QC, QL):
                d_re[x] = 0.0
        _add_inputs(in_re, in_im, du[n], scale_t, surprise, QC, QL, real, lanes, spread, d_re, d_im)
        for x in range(QC):
            a, b, c, d = gam_re[o, x], gam_im[o, x], d_re[x], d_im[x]
            e_re[x] = fma(-b, d, fma(a, c, p_re[x]))
            e_im[x] = fma(b, c, fma(a, d, p_im[x]))
        if real:
            for x in range(QC, QL):
                e_re[x] = fma(gam_re[o, x], d_re[x], p_re[x])




#: The kernel's arguments after the widths: ndim of each array (float64, C order) or a scalar type.
_ARGUMENTS = (
    1,
    1,
    3,
    3,
    2,
    2,
    2,
    2,
    2,
    2,
    2,
    1,
    1,
    1,
    2,
    2,
    2,
    1,
    1,
    2,
    2,
    2,
    types.int64,
    types.float64,
    2,
    3,
    types.boolean,
    types.boolean,
    "status",
    "status",
)
#: The scratch arrays after them (``scratch``): ndim of each (float64, C order), or the lanes' alive flags.
_SCRATCH = (1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 1, "alive")
#: Arguments of a batch that every group shares (the others have the groups on their leading axis).
SHARED = frozenset({6, 19, 20, 22, 23, 26, 27})


def signature(lanes: int, qc: int, q: int) -> tuple:
    """The argument types of the variant for these widths (literal widths, then the arrays and scalars)."""

    def one(a):
        if a == "alive":
            return types.Array(types.boolean, 1, "C")
        if a == "status":
            return types.Array(types.int64, 1, "C")
        return types.Array(types.float64, a, "C") if isinstance(a, int) else a

    literals = (types.IntegerLiteral(lanes), types.IntegerLiteral(qc), types.IntegerLiteral(q))
    return (*literals, *map(one, _ARGUMENTS), *map(one, _SCRATCH))


def scratch(widths: tuple[int, int, int], arguments: tuple) -> tuple:
    """The scratch arrays of one group's call (``arguments``: its arguments after the widths): the modal state
    η, its prediction and correction (QL = q·lanes each), the sums' scratch, the NES forces' tiles, the inputs'
    scale tiled over the modes, the history of the modal inputs and NES forces (K + HISTORY_ROWS rows), the
    NES forces and relative angles (corrected and predicted), the forces' surprise, one output per lane, and
    the lanes' alive flags."""
    lanes, _, q = widths
    QL = q * lanes
    rows = arguments[2].shape[0] + HISTORY_ROWS  # pred_re: (K, K, QL)
    ml, nu = arguments[11].size, arguments[19].shape[1]  # kn, u
    return (
        *(np.zeros(QL) for _ in range(6)),
        np.empty(QL + lanes),
        np.empty((ml // lanes, QL)),
        np.empty((nu, QL)),
        np.zeros((rows, QL)),
        np.zeros((rows, QL)),
        np.zeros((rows, ml)),
        *(np.zeros(ml) for _ in range(4)),
        np.empty(ml),
        np.empty(lanes),
        np.empty(lanes),
        np.ones(lanes, dtype=np.bool_),
    )


@cache
def variant(lanes: int, qc: int, q: int):
    """The compiled kernel for groups of ``lanes`` systems of ``q`` modes, the first ``qc`` complex: loaded from
    numba's cache, else compiled (and cached) in this process."""
    sig = signature(lanes, qc, q)
    if not is_cached(lanes, qc, q):
        log.info(
            "compiling the simulation kernel for %s (once per machine; cached in %s) ...",
            describe((lanes, qc, q)),
            cache_dir(),
        )
    return _integrate_group.compile(sig)


def describe(widths: tuple[int, int, int]) -> str:
    lanes, qc, q = widths
    return f"{lanes} lane{'s' * (lanes > 1)} × {q} modes ({qc} complex)"


def cache_dir() -> str:
    """Where numba keeps the compiled kernels (NUMBA_CACHE_DIR, else beside this file or the user's cache)."""
    return _integrate_group._cache.cache_path  # type: ignore[attr-defined]  # numba private, not annotated


def is_cached(lanes: int, qc: int, q: int) -> bool:
    """Whether numba's cache holds the variant for this CPU target and this kernels.py (its index, read without
    loading or compiling anything; numba's own key, so exactly when compile() would load it)."""
    cache = _integrate_group._cache  # type: ignore[attr-defined]  # numba private, not annotated
    key = cache._index_key(signature(lanes, qc, q), _integrate_group.targetctx.codegen())  # type: ignore[attr-defined]
    return key in cache._cache_file._load_index()


def _compile_in_child(widths: tuple[int, int, int]) -> None:
    """Compile one variant into the cache (in a process of compile_variants's pool, or in this one)."""
    _integrate_group.compile(signature(*widths))


PR_SET_PDEATHSIG = 1  # prctl(2): the signal a process gets when its parent ends

#: Niceness of the background compiling processes: they yield the cores to the simulation, whose first scores
#: are what a joining worker waits for (it simulates in lone groups meanwhile).
BACKGROUND_NICE = 10


def _end_with_parent(parent: int) -> None:
    """Have the kernel end this process when its parent ends, however it ends (SIGKILL too: Linux's
    PR_SET_PDEATHSIG, sent when the parent's thread that started it ends: compiles are started from the thread
    that waits for them, or from the main thread); elsewhere a daemon process ends with a parent that exits
    normally only."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent ended before the call
        os._exit(1)


def _compile_all(widths: list[tuple[int, int, int]], parent: int) -> None:
    """Compile these variants into the cache, one after the other (a background process of compile_variants,
    ``parent``'s pid: it ends with it)."""
    os.nice(BACKGROUND_NICE)
    _end_with_parent(parent)
    for w in widths:
        _compile_in_child(w)


_pending: set[tuple[int, int, int]] = set()  # variants being compiled by background processes of this one
_pending_lock = threading.Lock()


def pending() -> frozenset[tuple[int, int, int]]:
    """The variants that background processes are compiling (compile_variants's ``defer``): a batch should not
    use them yet, or it would compile them again in this process."""
    with _pending_lock:
        return frozenset(_pending)


def compile_variants(
    widths: list[tuple[int, int, int]], processes: int | None = None, defer=()
) -> list[tuple[int, int, int]]:
    """Load every variant of ``widths``; compile the missing ones first, each once, in up to ``processes``
    parallel processes (default: the CPU's cores) that write numba's cache.  Missing variants in ``defer`` are
    compiled by background processes instead, while this one goes on; they are ``pending()`` until cached.
    Returns the variants compiled (or being compiled)."""
    missing = [w for w in dict.fromkeys(widths) if not is_cached(*w)]
    deferred, waiting = set(defer), pending()
    later = [w for w in missing if w in deferred and w not in waiting]
    now = [w for w in missing if w not in deferred]
    processes = max(1, processes or os.cpu_count() or 1)
    if now:
        t0 = time.perf_counter()
        n = min(processes, len(now))
        log.info(
            "compiling %d simulation kernel%s on %d process%s (once per machine; cached in %s) ...",
            len(now),
            "s" * (len(now) > 1),
            n,
            "es" * (n > 1),
            cache_dir(),
        )
        if n == 1:
            for w in now:
                _compile_in_child(w)
                log.info("compiled %s", describe(w))
        else:
            with ProcessPoolExecutor(
                n, mp_context=get_context("spawn"), initializer=_end_with_parent, initargs=(os.getpid(),)
            ) as pool:
                for w, _ in zip(now, pool.map(_compile_in_child, now)):
                    log.info("compiled %s", describe(w))
        log.info("compiled %d kernel%s in %.0f s", len(now), "s" * (len(now) > 1), time.perf_counter() - t0)
    if later:
        _compile_in_background(later, min(processes, len(later)))
    for w in widths:
        if w not in pending():
            variant(*w)
    return now + later


def _compile_in_background(widths: list[tuple[int, int, int]], processes: int) -> None:
    """Compile ``widths`` in ``processes`` daemon processes (ended with this one: what they cached stays) and
    clear them from pending() when each process is done, whether it compiled or failed."""
    with _pending_lock:
        _pending.update(widths)
    log.info(
        "compiling %d more simulation kernel%s in the background (%s); simulating meanwhile",
        len(widths),
        "s" * (len(widths) > 1),
        ", ".join(describe(w) for w in widths),
    )
    t0 = time.perf_counter()
    context = get_context("spawn")
    for share in (widths[i::processes] for i in range(processes)):
        child = context.Process(target=_compile_all, args=(share, os.getpid()), daemon=True, name="nes-compile")
        child.start()

        def watch(child=child, share=share):
            child.join()
            with _pending_lock:
                _pending.difference_update(share)
            if child.exitcode == 0:
                log.info(
                    "compiled %s in the background in %.0f s",
                    ", ".join(describe(w) for w in share),
                    time.perf_counter() - t0,
                )
            else:
                log.warning(
                    "compiling %s in the background failed (exit code %s); compiling on first use",
                    ", ".join(describe(w) for w in share),
                    child.exitcode,
                )

        threading.Thread(target=watch, daemon=True, name="nes-compile-watch").start()


def _check(arguments: tuple) -> None:
    """Each array argument of the type the compiled signature reads (a compiled entry point does not check)."""
    for i, (a, kind) in enumerate(zip(arguments, _ARGUMENTS, strict=True)):
        if isinstance(kind, int) or kind == "status":
            dtype = np.int64 if kind == "status" else np.float64
            ndim = (1 if isinstance(kind, str) else kind) + (i not in SHARED)
            if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.ndim == ndim and a.flags.c_contiguous):
                raise TypeError(
                    f"kernel argument {i}: expected a C-contiguous {np.dtype(dtype)} array of {ndim} dimensions"
                )


def integrate_batch(calls: list[tuple[tuple[int, int, int], tuple]], threads: int) -> None:
    """Integrate every group of ``calls``, each (widths, arguments): the arguments of _integrate_group after its
    widths, with a leading group axis but for the shared ones (extra, u, du, decimation, limit, keep_states).
    The groups run on up to ``threads`` threads, each group on one, the widest groups first; a group's result does
    not depend on its thread or order.  The outputs (acc_out, states_out, status, stop_index) must share no memory
    with another argument: the kernel assumes none does (``_integrate_group``)."""
    for _, arguments in calls:
        _check(arguments)
    tasks = [
        (widths, arguments, g)
        for widths, arguments in sorted(calls, key=lambda c: -c[0][0])
        for g in range(arguments[0].shape[0])
    ]
    kernels = {widths: variant(*widths) for widths, _ in calls}

    def run(task):
        widths, arguments, g = task
        group = tuple(a if i in SHARED else a[g] for i, a in enumerate(arguments))
        kernels[widths](*widths, *group, *scratch(widths, group))

    if threads <= 1 or len(tasks) == 1:
        for task in tasks:
            run(task)
        return
    pool = ThreadPoolExecutor(min(threads, len(tasks)))
    interrupted = False
    try:
        for _ in pool.map(run, tasks):  # re-raises a group's exception
            pass
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the caller gives the batch back without waiting for it
        interrupted = True
        raise
    finally:
        pool.shutdown(wait=not interrupted, cancel_futures=interrupted)
