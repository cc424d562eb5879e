"""Compiled exponential Adams (PECE) time stepping of a batch of systems (numba).

Per step: predict with the order-k exponential Adams-Bashforth formula,
evaluate the NES forces there, correct with the order-k exponential
Adams-Moulton formula, evaluate again (PECE).  The order grows from 1 to k
over the first steps, which start from the quasi-static windup.

Complex modal quantities are stored as separate real and imaginary arrays
(last axis: modes) so that the loops over modes vectorise.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

OK, NON_FINITE, DIVERGED = 0, 1, 2
FASTMATH = {"reassoc", "contract", "nsz", "arcp"}


@njit(cache=True, fastmath=FASTMATH)
def _real_dot(a_re, a_im, b_re, b_im):
    """Re(a · b) over the modes."""
    acc = 0.0
    for i in range(a_re.size):
        acc += a_re[i] * b_re[i] - a_im[i] * b_im[i]
    return acc


@njit(cache=True, fastmath=FASTMATH)
def _nes_forces(e_re, e_im, rows_re, rows_im, kn, s):
    """s_j = kn_j · Δ_j³ with Δ_j = x_clutch − x_NES_j; returns max |Δ_j|."""
    worst = 0.0
    for j in range(kn.size):
        rel = _real_dot(rows_re[j], rows_im[j], e_re, e_im)
        s[j] = kn[j] * rel * rel * rel
        worst = max(worst, abs(rel))
    return worst


@njit(cache=True, fastmath=FASTMATH)
def _modal_input(in_re, in_im, values, first, out_re, out_im, accumulate):
    """out (+)= W⁻¹B[:, first:first+len(values)] · values (in_*: (p, q))."""
    q = out_re.size
    if not accumulate:
        for i in range(q):
            out_re[i] = 0.0
            out_im[i] = 0.0
    for k in range(values.size):
        v = values[k]
        r = in_re[first + k]
        m = in_im[first + k]
        for i in range(q):
            out_re[i] += r[i] * v
            out_im[i] += m[i] * v


@njit(cache=True, fastmath=FASTMATH)
def _weighted_sum(w_re, w_im, h_re, h_im, slots, start, stop, out_re, out_im):
    """out += Σ_{j=start}^{stop-1} w[j] · history[slots[j]] (complex, per mode)."""
    for j in range(start, stop):
        a_re, a_im = w_re[j], w_im[j]
        b_re, b_im = h_re[slots[j]], h_im[slots[j]]
        for i in range(out_re.size):
            out_re[i] += a_re[i] * b_re[i] - a_im[i] * b_im[i]
            out_im[i] += a_re[i] * b_im[i] + a_im[i] * b_re[i]


@njit(cache=True, fastmath={"reassoc", "contract"})
def _integrate_one(prop_re, prop_im, pred_re, pred_im, corr_re, corr_im, in_re, in_im, rows_re, rows_im, kn,
                   acc_re, acc_im, acc_input, rec_re, rec_im, eta_re0, eta_im0, u, decimation, limit,
                   acc_out, states_out, keep_states):
    q = eta_re0.size
    K = pred_re.shape[0]
    n_out = acc_out.size
    nu = u.shape[1]
    m = kn.size
    e_re = eta_re0.copy()
    e_im = eta_im0.copy()
    b_re = np.empty(q)
    b_im = np.empty(q)
    p_re = np.empty(q)
    p_im = np.empty(q)
    fu_re = np.empty(q)
    fu_im = np.empty(q)
    f_re = np.empty(q)
    f_im = np.empty(q)
    h_re = np.zeros((K, q))  # modal input F at steps n, n-1, ... in a ring
    h_im = np.zeros((K, q))
    s = np.zeros(m)
    s_pred = np.zeros(m)
    slot_p = np.zeros(K, dtype=np.int64)
    slot_c = np.zeros(K, dtype=np.int64)
    worst = _nes_forces(e_re, e_im, rows_re, rows_im, kn, s)
    _modal_input(in_re, in_im, u[0], 0, h_re[0], h_im[0], False)
    _modal_input(in_re, in_im, s, nu, h_re[0], h_im[0], True)
    n_steps = (n_out - 1) * decimation
    for n in range(n_steps + 1):
        if n % decimation == 0:
            k_out = n // decimation
            acc = _real_dot(acc_re, acc_im, e_re, e_im)
            for k in range(nu):
                acc += acc_input[k] * u[n, k]
            for j in range(m):
                acc += acc_input[nu + j] * s[j]
            acc_out[k_out] = acc
            if keep_states:
                for r in range(rec_re.shape[0]):
                    states_out[k_out, r] = _real_dot(rec_re[r], rec_im[r], e_re, e_im)
            if not np.isfinite(acc):
                acc_out[k_out:] = np.nan
                return NON_FINITE, k_out
            if worst > limit:
                acc_out[k_out:] = np.nan
                return DIVERGED, k_out
        if n == n_steps:
            break
        order = min(n + 1, K)
        for j in range(order):
            slot_p[j] = (n - j) % K
            slot_c[j] = (n + 1 - j) % K
        for i in range(q):
            b_re[i] = prop_re[i] * e_re[i] - prop_im[i] * e_im[i]
            b_im[i] = prop_re[i] * e_im[i] + prop_im[i] * e_re[i]
            p_re[i] = b_re[i]
            p_im[i] = b_im[i]
        _weighted_sum(pred_re[order - 1], pred_im[order - 1], h_re, h_im, slot_p, 0, order, p_re, p_im)
        _nes_forces(p_re, p_im, rows_re, rows_im, kn, s_pred)
        _modal_input(in_re, in_im, u[n + 1], 0, fu_re, fu_im, False)
        for i in range(q):
            f_re[i] = fu_re[i]
            f_im[i] = fu_im[i]
        _modal_input(in_re, in_im, s_pred, nu, f_re, f_im, True)
        c_re, c_im = corr_re[order - 1], corr_im[order - 1]
        for i in range(q):
            e_re[i] = b_re[i] + c_re[0, i] * f_re[i] - c_im[0, i] * f_im[i]
            e_im[i] = b_im[i] + c_re[0, i] * f_im[i] + c_im[0, i] * f_re[i]
        _weighted_sum(c_re, c_im, h_re, h_im, slot_c, 1, order, e_re, e_im)
        worst = _nes_forces(e_re, e_im, rows_re, rows_im, kn, s)
        slot = (n + 1) % K
        for i in range(q):
            h_re[slot, i] = fu_re[i]
            h_im[slot, i] = fu_im[i]
        _modal_input(in_re, in_im, s, nu, h_re[slot], h_im[slot], True)
    return OK, n_out


@njit(parallel=True, cache=True)
def integrate_batch(prop_re, prop_im, pred_re, pred_im, corr_re, corr_im, in_re, in_im, rows_re, rows_im, kn,
                    acc_re, acc_im, acc_input, rec_re, rec_im, eta_re0, eta_im0, u, decimation, limit,
                    acc_out, states_out, keep_states, status, stop_index):
    """Integrate D systems over the same inputs u (one row per step); one design per thread."""
    for d in prange(prop_re.shape[0]):
        st, k = _integrate_one(prop_re[d], prop_im[d], pred_re[d], pred_im[d], corr_re[d], corr_im[d],
                               in_re[d], in_im[d], rows_re[d], rows_im[d], kn[d], acc_re[d], acc_im[d],
                               acc_input[d], rec_re[d], rec_im[d], eta_re0[d], eta_im0[d], u, decimation, limit,
                               acc_out[d], states_out[d], keep_states)
        status[d] = st
        stop_index[d] = k
