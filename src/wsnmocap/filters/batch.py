"""Compiled batch loops, one per filter, each running its own kernel directly (Madgwick's step inlined).

A single loop through ``dispatch.step_any`` would work for all filters, but it
passes row slices and branches on the kind every sample (measured 14.1 ms per
100k Madgwick samples against 9.1 ms here, bit-identical output) and compiling
it pulls in all three kernels, the EKF's linear algebra included, on any first
run. The loss-recovery loop still uses ``step_any``, where it needs the generality.
"""

import numpy as np
from numba import njit

from .ekf_kernel import ekf_update
from .layout import MAX_DT
from .madgwick_kernel import acc_mag_terms, madgwick_terms_row
from .mahony_kernel import mahony_update


@njit(cache=True, _nrt=False)
def row_usable(gyr, dt, use, k):
    """Row ``k`` can drive a filter: ``use[k]``, a finite gyro row and a time step in (0, MAX_DT] (as ``dispatch.sample_usable``)."""
    return use[k] and np.isfinite(gyr[k, 0]) and np.isfinite(gyr[k, 1]) and np.isfinite(gyr[k, 2]) and dt[k] > 0.0 and dt[k] <= MAX_DT


# Rows per block of run_madgwick: its state-independent terms for a block fit in L1 (4 x 256 float64 and 256 bools).
_BLOCK = 256


@njit(cache=True, _nrt=False, error_model="numpy")
def _madgwick_terms(acc, mag, use_mag, k0, k1, terms, mag_ok):
    """:func:`acc_mag_terms` of rows ``k0:k1`` into ``terms[0:4, 0:k1-k0]`` and ``mag_ok``; a loop without the state, so LLVM vectorises it."""
    for j in range(k1 - k0):
        k = k0 + j
        terms[0, j], terms[1, j], terms[2, j], terms[3, j], mag_ok[j] = acc_mag_terms(
            acc[k, 0], acc[k, 1], acc[k, 2], mag[k, 0], mag[k, 1], mag[k, 2], use_mag)


@njit(cache=True)
def run_madgwick(state, gyr, acc, mag, dt, use, params, out_q, updated):
    """Madgwick over N samples; skipped samples (``use`` false, NaN gyro, dt outside (0, MAX_DT]) hold the state.

    The step is inlined and the quaternion kept in registers (no call, no state array per sample); its
    terms that do not depend on the state (norms, square roots, divisions of acc and mag) are computed
    beforehand for blocks of rows. The step's multiply-adds are explicit (``madgwick_kernel.fma``), so it
    gives :func:`madgwick_update`'s bits.
    """
    beta = params[0]
    use_mag = params[7] != 0.0
    terms = np.empty((4, _BLOCK))
    mag_ok = np.empty(_BLOCK, dtype=np.bool_)
    w0, w1, w2, w3 = state[0], state[1], state[2], state[3]
    n = gyr.shape[0]
    for k0 in range(0, n, _BLOCK):
        k1 = min(k0 + _BLOCK, n)
        _madgwick_terms(acc, mag, use_mag, k0, k1, terms, mag_ok)
        for k in range(k0, k1):
            if row_usable(gyr, dt, use, k):
                j = k - k0
                w0, w1, w2, w3 = madgwick_terms_row(gyr, acc, dt, k, terms[0, j], terms[1, j], terms[2, j], terms[3, j],
                                                    mag_ok[j], beta, w0, w1, w2, w3)
                updated[k] = True
            out_q[k, 0] = w0
            out_q[k, 1] = w1
            out_q[k, 2] = w2
            out_q[k, 3] = w3
    state[0] = w0
    state[1] = w1
    state[2] = w2
    state[3] = w3


@njit(cache=True)
def run_mahony(state, gyr, acc, mag, dt, use, params, out_q, updated):
    """Mahony over N samples; skipped samples hold the state."""
    kp = params[0]
    ki = params[1]
    use_mag = params[7] != 0.0
    for k in range(gyr.shape[0]):
        if row_usable(gyr, dt, use, k):
            mahony_update(state, gyr[k, 0], gyr[k, 1], gyr[k, 2], acc[k, 0], acc[k, 1], acc[k, 2],
                          mag[k, 0], mag[k, 1], mag[k, 2], dt[k], kp, ki, use_mag)
            updated[k] = True
        for c in range(4):
            out_q[k, c] = state[c]


@njit(cache=True, _nrt=False)
def run_ekf(state, gyr, acc, mag, dt, use, params, out_q, updated):
    """EKF over N samples; skipped samples hold the state (no prediction either)."""
    use_mag = params[7] != 0.0
    for k in range(gyr.shape[0]):
        if row_usable(gyr, dt, use, k):
            ekf_update(state, gyr[k, 0], gyr[k, 1], gyr[k, 2], acc[k, 0], acc[k, 1], acc[k, 2],
                       mag[k, 0], mag[k, 1], mag[k, 2], dt[k], params[0], params[1], params[2], use_mag)
            updated[k] = True
        for c in range(4):
            out_q[k, c] = state[c]
