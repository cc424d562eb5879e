"""Compiled ETDRK4 time stepping of a batch of systems (numba)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

OK, NON_FINITE, DIVERGED = 0, 1, 2


@njit(cache=True, fastmath={"reassoc", "contract"})
def _matvec(M, z, out):
    s = z.size
    for i in range(s):
        acc = 0.0
        for j in range(s):
            acc += M[i, j] * z[j]
        out[i] = acc


@njit(cache=True)
def _inputs(z, u_row, kn, nes_dofs, w):
    """w = [u(t), s_n = kn (x_clutch − x_NES)³]; returns max |x_clutch − x_NES|."""
    nu = u_row.size
    for k in range(nu):
        w[k] = u_row[k]
    worst = 0.0
    for j in range(kn.size):
        rel = z[0] - z[nes_dofs[j]]
        w[nu + j] = kn[j] * rel * rel * rel
        if abs(rel) > worst:
            worst = abs(rel)
    return worst


@njit(cache=True, fastmath={"reassoc", "contract"})
def _add_input(out, base, P, w, scale_w2, w2):
    """out = base + P @ (w + scale_w2 * w2)."""
    s, p = P.shape
    for i in range(s):
        acc = base[i]
        for k in range(p):
            acc += P[i, k] * (w[k] + scale_w2 * w2[k])
        out[i] = acc


@njit(cache=True, fastmath={"reassoc", "contract"})
def _integrate_one(E, Eh, P1h, Q1, Q2, Q3, A_acc, B_acc, kn, nes_dofs, u_half, z0,
                   decimation, limit, acc_out, states_out, keep_states):
    s = z0.size
    p = P1h.shape[1]
    n_out = acc_out.size
    z = z0.copy()
    ehz = np.empty(s)
    ez = np.empty(s)
    a = np.empty(s)
    b = np.empty(s)
    c = np.empty(s)
    tmp = np.empty(s)
    wu = np.empty(p)
    wa = np.empty(p)
    wb = np.empty(p)
    wc = np.empty(p)
    zero = np.zeros(p)
    for k in range(n_out):
        step0 = k * decimation
        worst = _inputs(z, u_half[2 * step0], kn, nes_dofs, wu)
        acc = 0.0
        for i in range(s):
            acc += A_acc[i] * z[i]
        for i in range(p):
            acc += B_acc[i] * wu[i]
        acc_out[k] = acc
        if keep_states:
            for i in range(s):
                states_out[k, i] = z[i]
        if not np.isfinite(acc):
            for j in range(k, n_out):
                acc_out[j] = np.nan
            return NON_FINITE, k
        if worst > limit:
            for j in range(k, n_out):
                acc_out[j] = np.nan
            return DIVERGED, k
        if k == n_out - 1:
            break
        for step in range(step0, step0 + decimation):
            if step > step0:
                _inputs(z, u_half[2 * step], kn, nes_dofs, wu)
            _matvec(Eh, z, ehz)
            _matvec(E, z, ez)
            _add_input(a, ehz, P1h, wu, 0.0, zero)
            _inputs(a, u_half[2 * step + 1], kn, nes_dofs, wa)
            _add_input(b, ehz, P1h, wa, 0.0, zero)
            _inputs(b, u_half[2 * step + 1], kn, nes_dofs, wb)
            _matvec(Eh, a, tmp)
            for i in range(p):
                wb[i] = 2.0 * wb[i] - wu[i]
            _add_input(c, tmp, P1h, wb, 0.0, zero)
            for i in range(p):
                wb[i] = 0.5 * (wb[i] + wu[i])  # restore N(b)
            _inputs(c, u_half[2 * step + 2], kn, nes_dofs, wc)
            for i in range(s):
                acc = ez[i]
                for q in range(p):
                    acc += Q1[i, q] * wu[q] + Q2[i, q] * (wa[q] + wb[q]) + Q3[i, q] * wc[q]
                z[i] = acc
    return OK, n_out


@njit(parallel=True, cache=True)
def integrate_batch(E, Eh, P1h, Q1, Q2, Q3, A_acc, B_acc, kn, nes_dofs, u_half, z0,
                    decimation, limit, acc_out, states_out, keep_states, status, stop_index):
    """Integrate D systems over the same inputs; one design per thread."""
    for d in prange(E.shape[0]):
        st, k = _integrate_one(E[d], Eh[d], P1h[d], Q1[d], Q2[d], Q3[d], A_acc[d], B_acc[d],
                               kn[d], nes_dofs, u_half, z0[d], decimation, limit,
                               acc_out[d], states_out[d], keep_states)
        status[d] = st
        stop_index[d] = k
