"""The compiled recovery loop: one filter, one strategy, any number of samples.

Everything the loop must remember between calls (last received sample, the
open gap, the gain boost) lives in a ``carry`` vector, so running a recording
in one call or packet by packet in many calls gives identical results.
"""

import numpy as np
from numba import njit

from ..filters import layout
from ..filters.dispatch import sample_usable, step_any
from ..quaternion import slerp_s
from .strategy import ADAPTIVE_GAIN, COV_INFLATE, DT_STRETCH, INTERP, SLERP_OUTPUT, SLERP_STATE

# Layout of the carry vector.
CARRY_SIZE = 20
C_GYR = 0  # 0:3 last received gyro, rad/s
C_ACC = 3  # 3:6 last received acc
C_MAG = 6  # 6:9 last received mag
C_HAVE = 9  # 1.0 once a sample was received
C_BOOST = 10  # current extra gain factor (adaptive-gain)
C_GAPQ = 11  # 11:15 output orientation during an open gap
C_LAM = 15  # samples lost so far in the open gap
C_GAPT = 16  # time lost so far in the open gap, s


@njit(cache=True, inline="always")
def _lerp3(a, b, f, out):
    for c in range(3):
        out[c] = (1.0 - f) * a[c] + f * b[c]


@njit(cache=True)
def run_recovery(
    kind, state, params, gyr, acc, mag, dt, received, q_single, flags, rho, tau,
    predict, interp_accmag, gain_boost, gain_decay, gap_rate, carry, out_q, out_in_gap, out_lam, out_mu,
):
    """Run filter ``kind`` with recovery ``flags`` over the samples; see :mod:`.strategy`.

    A sample counts as lost when ``received`` is False or its gyro row / dt is
    unusable. ``q_single`` holds the single-frame estimates (NaN rows where
    invalid); the blend is skipped where it is NaN.
    """
    n = gyr.shape[0]
    p = params.copy()
    tmp = np.empty(4)
    qd = np.empty(4)
    g_i = np.empty(3)
    a_i = np.empty(3)
    m_i = np.empty(3)
    nan3 = np.full(3, np.nan)
    for k in range(n):
        if not (received[k] and sample_usable(gyr[k], dt[k])):
            if carry[C_LAM] == 0.0:
                for c in range(4):
                    carry[C_GAPQ + c] = state[c]
            carry[C_LAM] += 1.0
            h = dt[k] if (np.isfinite(dt[k]) and dt[k] > 0.0) else 0.0
            carry[C_GAPT] += h
            if predict and carry[C_HAVE] != 0.0 and h > 0.0:
                # Propagate the held output with the last angular rate (exact exponential map).
                rx = carry[C_GYR] * h
                ry = carry[C_GYR + 1] * h
                rz = carry[C_GYR + 2] * h
                ang = np.sqrt(rx * rx + ry * ry + rz * rz)
                if ang > 1e-12:
                    s = np.sin(0.5 * ang) / ang
                    dw, dx, dy, dz = np.cos(0.5 * ang), rx * s, ry * s, rz * s
                else:
                    dw, dx, dy, dz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
                w, x, y, z = carry[C_GAPQ], carry[C_GAPQ + 1], carry[C_GAPQ + 2], carry[C_GAPQ + 3]
                carry[C_GAPQ] = w * dw - x * dx - y * dy - z * dz
                carry[C_GAPQ + 1] = w * dx + x * dw + y * dz - z * dy
                carry[C_GAPQ + 2] = w * dy - x * dz + y * dw + z * dx
                carry[C_GAPQ + 3] = w * dz + x * dy - y * dx + z * dw
            for c in range(4):
                out_q[k, c] = carry[C_GAPQ + c]
            out_in_gap[k] = True
            out_lam[k] = 0
            out_mu[k] = np.nan
            continue

        lam = carry[C_LAM]
        gap_t = carry[C_GAPT]
        step_dt = dt[k]
        mu = 1.0
        if lam > 0.0:
            mu = rho / (lam / tau + rho)
            if flags & INTERP and carry[C_HAVE] != 0.0:
                h = gap_t / lam
                nl = int(lam)
                for i in range(1, nl + 1):
                    f = i / (nl + 1.0)
                    _lerp3(carry[C_GYR:C_GYR + 3], gyr[k], f, g_i)
                    if interp_accmag:
                        _lerp3(carry[C_ACC:C_ACC + 3], acc[k], f, a_i)
                        _lerp3(carry[C_MAG:C_MAG + 3], mag[k], f, m_i)
                        step_any(kind, state, g_i, a_i, m_i, h, params)
                    else:
                        step_any(kind, state, g_i, nan3, nan3, h, params)
            elif flags & DT_STRETCH:
                step_dt = dt[k] + gap_t
            if flags & COV_INFLATE and kind == layout.EKF:
                v = (gap_rate * gap_t) ** 2
                state[7] += v
                state[11] += v
                state[15] += v
            if flags & ADAPTIVE_GAIN:
                carry[C_BOOST] = max(carry[C_BOOST], gain_boost * (1.0 - mu))
        if flags & ADAPTIVE_GAIN and carry[C_BOOST] > 0.0:
            p[layout.GAIN] = params[layout.GAIN] * (1.0 + carry[C_BOOST])
            step_any(kind, state, gyr[k], acc[k], mag[k], step_dt, p)
            carry[C_BOOST] *= np.exp(-dt[k] / gain_decay)
        else:
            step_any(kind, state, gyr[k], acc[k], mag[k], step_dt, params)
        for c in range(4):
            out_q[k, c] = state[c]
        if lam > 0.0 and np.isfinite(q_single[k, 0]) and flags & (SLERP_STATE | SLERP_OUTPUT):
            for c in range(4):
                qd[c] = state[c]
            # q_f = SLERP(q_s, q_d, μ): μ = 1 keeps the filter's estimate.
            slerp_s(q_single[k], qd, mu, tmp)
            for c in range(4):
                out_q[k, c] = tmp[c]
            if flags & SLERP_STATE:
                for c in range(4):
                    state[c] = tmp[c]
        for c in range(3):
            carry[C_GYR + c] = gyr[k, c]
            carry[C_ACC + c] = acc[k, c]
            carry[C_MAG + c] = mag[k, c]
        carry[C_HAVE] = 1.0
        carry[C_LAM] = 0.0
        carry[C_GAPT] = 0.0
        out_in_gap[k] = False
        out_lam[k] = int(lam)
        out_mu[k] = mu
