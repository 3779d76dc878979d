"""quadlink.base.metrics.compute_metrics compiled, for flights that keep no log (the sweep's
batches): the same numbers to the last bit, from a compact per-tick record.

numpy sums a float array pairwise (blocks of 8 partial sums up to 128 values, halves above),
and a sum of three per row left to right; `pairwise_sum` repeats that tree, so the compiled
means and totals round exactly as compute_metrics' do (tests/test_sweep_batch.py compares
every field of batched rows with rows of flights flown alone, through numpy).

Compact record (`clog`, one row per control tick): time, tracking error |p - p_ref|, the three
body moments, thrust, saturated (0/1).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from controllers import jit

jit.install()  # before this module's functions are decorated (controllers/jit.py says why)

C_T, C_ERR, C_M, C_THR, C_SAT = 0, 1, 2, 5, 6
N_CLOG = 7
# metrics out: as quadlink.sweep.storage.METRIC_COLUMNS (NaN where compute_metrics says None)
(Q_STEADY_RMS, Q_STEADY_MAX, Q_RMS, Q_DIVERGED, Q_SAT, Q_CHATTER, Q_EFFORT, Q_THRUST,
 Q_FLOWN) = range(9)
N_Q = 9
DIVERGED_ERROR_M = 5.0  # quadlink.base.metrics.DIVERGED_ERROR_M (test pinned)


@njit(cache=True)
def _block_sum(a, lo, n):
    """numpy's pairwise_sum of a[lo:lo + n] for n <= 128 (its leaves)."""
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    m = n - (n % 8)
    while i < m:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(a, lo, n):
    """numpy's sum of a[lo:lo + n] (its pairwise_sum, as add.reduce runs it on a contiguous
    float64 array): above 128 values, the sum of two halves split at a multiple of 8. Written
    with an explicit stack: numba's cache does not load a recursive function safely (a
    process that loaded it crashed)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    # frames: start, length, stage (0 new, 1 left half done, 2 both done), left half's sum
    f_lo = np.zeros(64, dtype=np.int64)
    f_n = np.zeros(64, dtype=np.int64)
    f_stage = np.zeros(64, dtype=np.int64)
    f_left = np.zeros(64)
    f_right = np.zeros(64)
    sp = 0
    f_lo[0], f_n[0], f_stage[0] = lo, n, 0
    result = 0.0
    while sp >= 0:
        m = f_n[sp]
        if m <= 128 or f_stage[sp] == 2:
            v = _block_sum(a, f_lo[sp], m) if m <= 128 else f_left[sp] + f_right[sp]
            sp -= 1
            if sp < 0:
                result = v
            elif f_stage[sp] == 1:
                f_left[sp] = v
            else:
                f_right[sp] = v
            continue
        m2 = m // 2
        m2 -= m2 % 8
        if f_stage[sp] == 0:  # the left half next
            f_stage[sp] = 1
            child_lo, child_n = f_lo[sp], m2
        else:  # the right half next; its sum makes this frame complete
            f_stage[sp] = 2
            child_lo, child_n = f_lo[sp] + m2, m - m2
        sp += 1
        f_lo[sp], f_n[sp], f_stage[sp] = child_lo, child_n, 0
    return result


@njit(cache=True)
def _rms_of_column(clog, col, lo, n, tmp):
    for i in range(n):
        v = clog[lo + i, col]
        tmp[i] = v * v
    return math.sqrt(pairwise_sum(tmp, 0, n) / n)


@njit(cache=True)
def _max_of_column(clog, col, lo, n):
    """np.max: NaN if any value is NaN."""
    m = clog[lo, col]
    for i in range(lo + 1, lo + n):
        v = clog[i, col]
        if v != v or m != m:
            m = math.nan
        elif v > m:
            m = v
    return m


@njit(cache=True)
def flight_metrics(clog, n, steady_from_s, dt_ctrl, crashed, tmp, q):
    """compute_metrics (and the flight's share of saturated ticks and its flown time) over the
    first n rows of clog into q[0:N_Q]; tmp is scratch of at least 3 n."""
    nan = math.nan
    for i in range(N_Q):
        q[i] = nan
    finite = True
    for i in range(n):
        for c in (C_ERR, C_M, C_M + 1, C_M + 2):
            if not math.isfinite(clog[i, c]):
                finite = False
    if n > 0:
        q[Q_RMS] = _rms_of_column(clog, C_ERR, 0, n, tmp)
        for i in range(n):
            tmp[i] = clog[i, C_SAT]
        q[Q_SAT] = pairwise_sum(tmp, 0, n) / n
        q[Q_FLOWN] = clog[n - 1, C_T] + dt_ctrl
    else:
        q[Q_FLOWN] = 0.0
    i0 = n  # the steady window is a suffix: the ticks' times only grow
    for i in range(n):
        if clog[i, C_T] >= steady_from_s:
            i0 = i
            break
    nw = n - i0
    steady = nw >= 2
    if steady:
        span = clog[n - 1, C_T] - clog[i0, C_T]
        q[Q_STEADY_RMS] = _rms_of_column(clog, C_ERR, i0, nw, tmp)
        q[Q_STEADY_MAX] = _max_of_column(clog, C_ERR, i0, nw)
        k = 0
        for i in range(i0 + 1, n):
            for c in range(3):
                tmp[k] = abs(clog[i, C_M + c] - clog[i - 1, C_M + c])
                k += 1
        tv = pairwise_sum(tmp, 0, k)
        if span > 0:
            q[Q_CHATTER] = tv / span
        for i in range(nw):
            r = i0 + i
            mx, my, mz = clog[r, C_M], clog[r, C_M + 1], clog[r, C_M + 2]
            tmp[i] = mx * mx + my * my + mz * mz
        q[Q_EFFORT] = math.sqrt(pairwise_sum(tmp, 0, nw) / nw)
        q[Q_THRUST] = _rms_of_column(clog, C_THR, i0, nw, tmp)
    max_e = _max_of_column(clog, C_ERR, 0, n) if n > 0 else 0.0
    q[Q_DIVERGED] = 1.0 if (crashed or not finite or max_e > DIVERGED_ERROR_M or not steady) else 0.0
