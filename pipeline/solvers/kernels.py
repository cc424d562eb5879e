"""Compiled exponential Adams (PECE) time stepping of a batch of systems (numba).

Per step: predict with the k-point exponential Adams-Bashforth formula,
evaluate the NES forces there, correct with the (k+1)-point exponential
Adams-Moulton formula (from the prediction and the inputs' surprise, see
discretise.py), evaluate again (PECE).  The order grows from 1 to k
over the first steps, which start from the quasi-static windup.

Complex modal quantities are stored as separate real and imaginary arrays
(last axis: modes) so that the loops over modes vectorise.  Three rules keep
the step fast (the README's "Accuracy and speed" has the figures): every loop
over modes is innermost and over contiguous memory; it reads its operands
into locals before it writes (no reloads for possible aliasing); and the
helpers are inlined into the step rather than called.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

OK, NON_FINITE, DIVERGED = 0, 1, 2
FASTMATH = {"reassoc", "contract", "nsz", "arcp"}

#: Rows of the linear history buffer beyond the order: its last rows are
#: moved back to the start once per this many steps, instead of ring-index
#: arithmetic at every step.
HISTORY_ROWS = 1024


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _real_dot(a_re, a_im, b_re, b_im):
    """Re(a · b) over the modes."""
    acc = 0.0
    for i in range(a_re.size):
        acc += a_re[i] * b_re[i] - a_im[i] * b_im[i]
    return acc


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _nes_forces(e_re, e_im, rows_re, rows_im, kn, s):
    """s_j = kn_j · Δ_j³ with Δ_j = x_clutch − x_NES_j; returns max |Δ_j|."""
    worst = 0.0
    for j in range(kn.size):  # _real_dot on rows_*[j] written out: row views would slow the step
        rel = 0.0
        for i in range(e_re.size):
            rel += rows_re[j, i] * e_re[i] - rows_im[j, i] * e_im[i]
        s[j] = kn[j] * rel * rel * rel
        worst = max(worst, abs(rel))
    return worst


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _add_inputs(in_re, in_im, first, values, out_re, out_im):
    """out += W⁻¹B[:, first:first+len(values)] · values (in_*: (p, q))."""
    for k in range(values.size):
        v = values[k]
        for i in range(out_re.size):
            out_re[i] += in_re[first + k, i] * v
            out_im[i] += in_im[first + k, i] * v


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _add_history(w_re, w_im, o, h_re, h_im, first, newest, out_re, out_im):
    """out += Σ_{j=first}^{o} w[o, j] · h[newest − j] (complex, per mode; w at order o + 1)."""
    for j in range(first, o + 1):
        r = newest - j
        for i in range(out_re.size):
            a, b, x, y = w_re[o, j, i], w_im[o, j, i], h_re[r, i], h_im[r, i]
            out_re[i] += a * x - b * y
            out_im[i] += a * y + b * x


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _push_history(in_re, in_im, u_row, s, h_re, h_im, sh, top):
    """Row ``top`` of the history: the modal input F = W⁻¹B [u, s] and the NES forces s."""
    nu = u_row.size
    for i in range(h_re.shape[1]):
        h_re[top, i] = 0.0
        h_im[top, i] = 0.0
    for k in range(nu + s.size):
        v = u_row[k] if k < nu else s[k - nu]
        for i in range(h_re.shape[1]):
            h_re[top, i] += in_re[k, i] * v
            h_im[top, i] += in_im[k, i] * v
    for k in range(s.size):
        sh[k, top] = s[k]


@njit(cache=True, fastmath=FASTMATH)
def _integrate_one(prop_re, prop_im, pred_re, pred_im, gam_re, gam_im, extra, in_re, in_im, rows_re, rows_im, kn,
                   acc_re, acc_im, acc_input, rec_re, rec_im, eta_re0, eta_im0, u, du, decimation, limit,
                   acc_out, states_out, keep_states):
    q = eta_re0.size
    K = pred_re.shape[0]
    n_out = acc_out.size
    nu = u.shape[1]
    m = kn.size
    e_re = eta_re0.copy()
    e_im = eta_im0.copy()
    p_re = np.empty(q)
    p_im = np.empty(q)
    d_re = np.empty(q)
    d_im = np.empty(q)
    surprise = np.empty(nu + m)
    rows = K + HISTORY_ROWS
    h_re = np.zeros((rows, q))  # modal input F: row `top` at step n, row top − j at step n − j
    h_im = np.zeros((rows, q))
    sh = np.zeros((m, rows))  # NES forces s, columns as the rows of h
    s = np.zeros(m)
    s_pred = np.zeros(m)
    top = K - 1
    worst = _nes_forces(e_re, e_im, rows_re, rows_im, kn, s)
    _push_history(in_re, in_im, u[0], s, h_re, h_im, sh, top)
    n_steps = (n_out - 1) * decimation
    next_out = 0
    for n in range(n_steps + 1):
        if n == next_out:
            k_out = n // decimation
            next_out += decimation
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
        o = min(n + 1, K) - 1  # points of the predictor − 1
        for i in range(q):
            p_re[i] = prop_re[i] * e_re[i] - prop_im[i] * e_im[i]
            p_im[i] = prop_re[i] * e_im[i] + prop_im[i] * e_re[i]
        _add_history(pred_re, pred_im, o, h_re, h_im, 0, top, p_re, p_im)
        _nes_forces(p_re, p_im, rows_re, rows_im, kn, s_pred)
        # corrector: η^C = η^P + γ ⊙ W⁻¹B (w_{n+1} − Σj αj w_{n−j}), inputs w = [u, s]; u's part is du[n]
        for k in range(nu):
            surprise[k] = du[n, k]
        for k in range(m):
            v = s_pred[k]
            for j in range(o + 1):
                v -= extra[o, j] * sh[k, top - j]
            surprise[nu + k] = v
        for i in range(q):
            d_re[i] = 0.0
            d_im[i] = 0.0
        _add_inputs(in_re, in_im, 0, surprise, d_re, d_im)
        for i in range(q):
            a, b, x, y = gam_re[o, i], gam_im[o, i], d_re[i], d_im[i]
            e_re[i] = p_re[i] + a * x - b * y
            e_im[i] = p_im[i] + a * y + b * x
        worst = _nes_forces(e_re, e_im, rows_re, rows_im, kn, s)
        if top + 1 == rows:  # keep the newest K − 1 rows, at the start
            h_re[: K - 1] = h_re[top - K + 2: top + 1]
            h_im[: K - 1] = h_im[top - K + 2: top + 1]
            sh[:, : K - 1] = sh[:, top - K + 2: top + 1]
            top = K - 2
        top += 1
        _push_history(in_re, in_im, u[n + 1], s, h_re, h_im, sh, top)
    return OK, n_out


@njit(parallel=True, cache=True)
def integrate_batch(prop_re, prop_im, pred_re, pred_im, gam_re, gam_im, extra, in_re, in_im, rows_re, rows_im, kn,
                    acc_re, acc_im, acc_input, rec_re, rec_im, eta_re0, eta_im0, u, du, decimation, limit,
                    acc_out, states_out, keep_states, status, stop_index):
    """Integrate D systems over the same inputs u (one row per step; du: their surprises, see
    simulator.input_surprise); one design per thread."""
    for d in prange(prop_re.shape[0]):
        st, k = _integrate_one(prop_re[d], prop_im[d], pred_re[d], pred_im[d], gam_re[d], gam_im[d], extra[d],
                               in_re[d], in_im[d], rows_re[d], rows_im[d], kn[d], acc_re[d], acc_im[d],
                               acc_input[d], rec_re[d], rec_im[d], eta_re0[d], eta_im0[d], u, du, decimation, limit,
                               acc_out[d], states_out[d], keep_states)
        status[d] = st
        stop_index[d] = k
