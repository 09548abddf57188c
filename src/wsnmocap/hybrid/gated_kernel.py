"""``gated``'s compiled steps: the gap uncertainty it learns and the corrections it makes; see :mod:`.strategy`.

Called by the recovery loop (:mod:`.kernel`) on row ``k`` of its sample
arrays, so no row views are built per sample. Steps that take arrays are
compiled without numba's reference counting (``_nrt=False``; why in
:mod:`.kernel`), steps on scalars are inlined (``inline="always"``). The steps
of :func:`gated_update` are inlined into it too: it is compiled ``_nrt=False``,
so inlining adds no reference counting there, and the calls it saves cost 8–10 %
of the ``gated`` row (``benchmarks/pipeline_ab.py``; outputs bit for bit the same).
Everything remembered lives in the ``carry`` vector (:mod:`.carry`).
:func:`learn` reads its ring without ``%`` (a compare wraps the index) and stops at the first
virtual gap that does not fit (bit for bit the same).
Quaternions: scalar first, sensor→ENU; angles rad, variances rad².
"""

import numpy as np
from numba import njit

from ..quaternion.kernels import rotate_s
from .carry import (
    C_ABAR, C_ACNT, C_AVAR, C_DREF, C_GREF, C_HEAD, C_MREF, C_PH, C_PT, C_REFOK, C_RINGS, C_RUN, C_VN,
    C_VUU, C_VUY, C_VYY, N_VG, RING, VGAPS,
)
from .strategy import (
    DT_STRETCH, INTERP, S_GATE_ACC, S_GATE_DISP, S_GATE_GYR, S_GATE_MAG, S_GATE_NOISE, S_GATE_REF_TAU, S_GATE_SIGMA,
    S_GATE_WINDOW,
)

# Samples after a gap before the spread of the measured up direction is trusted.
_MIN_SPREAD_SAMPLES = 3
# A P (rad²) below this is set to 0: the correction ends, the strategy is the plain filter again and skips the
# correction's cost. A fixed cut, not a tuned constant: from (1e-4 rad)² to (0.05 rad)² it moved interp+gated's
# BROAD post-gap RMSE by under 0.15° (issue 12; it was the setting gate_min).
_P_END = 1e-4


@njit(cache=True, _nrt=False, inline="always")
def _premultiply(q, ang, ax, ay, az):
    """``q[0:4] ← exp(ang·a) ⊗ q[0:4]`` (earth-frame rotation by ``ang`` rad about unit axis a), normalised."""
    h = 0.5 * ang
    c = np.cos(h)
    sn = np.sin(h)
    pw, px, py, pz = c, sn * ax, sn * ay, sn * az
    w, x, y, z = q[0], q[1], q[2], q[3]
    nw = pw * w - px * x - py * y - pz * z
    nx = pw * x + px * w + py * z - pz * y
    ny = pw * y - px * z + py * w + pz * x
    nz = pw * z + px * y - py * x + pz * w
    nn = np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    q[0], q[1], q[2], q[3] = nw / nn, nx / nn, ny / nn, nz / nn


@njit(cache=True, _nrt=False, inline="always")
def _rotate_abar(carry, ang, ax, ay, az):
    """Rotate the running mean up direction ``carry[C_ABAR:+3]`` by ``ang`` rad about the unit axis a (Rodrigues)."""
    v = C_ABAR
    c = np.cos(ang)
    sn = np.sin(ang)
    d = ax * carry[v] + ay * carry[v + 1] + az * carry[v + 2]
    cx = ay * carry[v + 2] - az * carry[v + 1]
    cy = az * carry[v] - ax * carry[v + 2]
    cz = ax * carry[v + 1] - ay * carry[v]
    v0 = carry[v] * c + cx * sn + ax * d * (1.0 - c)
    v1 = carry[v + 1] * c + cy * sn + ay * d * (1.0 - c)
    v2 = carry[v + 2] * c + cz * sn + az * d * (1.0 - c)
    carry[v], carry[v + 1], carry[v + 2] = v0, v1, v2


@njit(cache=True, inline="always")
def _dip(ax, ay, az, an, mx, my, mz, mn):
    """Dip angle (rad, positive when the field points below the horizon) from acc (up) and mag."""
    c = (ax * mx + ay * my + az * mz) / (an * mn)
    c = min(1.0, max(-1.0, -c))
    return np.arcsin(c)


@njit(cache=True, _nrt=False, inline="always")
def _track_up(state, carry, ax, ay, az, an, dt, s):
    """Measured up direction ``v = R(q)·acc/|acc|`` in the earth frame and the running spread (rad) of it.

    Gravity stays put in the earth frame, body acceleration does not: the spread of the
    measured up direction over the last samples shows how much of acc is not gravity.
    """
    v0, v1, v2 = rotate_s(state[0], state[1], state[2], state[3], ax / an, ay / an, az / an)
    cnt = carry[C_ACNT] + 1.0
    carry[C_ACNT] = cnt
    beta = max(1.0 / cnt, min(1.0, dt / s[S_GATE_WINDOW])) if np.isfinite(dt) and dt > 0.0 else 1.0 / cnt
    d2 = 0.0
    dc = v0 - carry[C_ABAR]
    carry[C_ABAR] += beta * dc
    d2 += dc * dc
    dc = v1 - carry[C_ABAR + 1]
    carry[C_ABAR + 1] += beta * dc
    d2 += dc * dc
    dc = v2 - carry[C_ABAR + 2]
    carry[C_ABAR + 2] += beta * dc
    d2 += dc * dc
    carry[C_AVAR] = (1.0 - beta) * (carry[C_AVAR] + beta * d2)
    return v0, v1, v2, np.sqrt(max(carry[C_AVAR], 0.0))


@njit(cache=True, _nrt=False, inline="always")
def _correct_tilt(state, carry, v0, v1, v2, dev, spread, wn, s):
    """Turn the measured up ``v`` toward the earth's up by the Kalman weight of P_t; True when ``state`` moved.

    ``dev`` = | |acc|/g_ref − 1 |, ``spread`` of v and ``wn`` = |ω| raise the noise.
    """
    noise = s[S_GATE_NOISE]
    sig2 = s[S_GATE_SIGMA] * s[S_GATE_SIGMA]
    # Body acceleration tilts the measured "up": it shows in |acc| - g, in the spread, and grows
    # with the rotation rate.
    sd = noise + s[S_GATE_ACC] * dev + s[S_GATE_DISP] * spread + (s[S_GATE_GYR] * wn if np.isfinite(wn) else 0.0)
    if carry[C_ACNT] < _MIN_SPREAD_SAMPLES and s[S_GATE_DISP] > 0.0:
        sd = np.inf
    r_t = sd * sd if np.isfinite(sd) else noise * noise
    # Axis v × z takes the measured up direction onto the earth's up.
    ax, ay = v1, -v0
    sn = np.sqrt(ax * ax + ay * ay)
    theta = np.arctan2(sn, v2)
    p = carry[C_PT]
    w = p / (p + r_t) if np.isfinite(sd) else 0.0
    changed = False
    if w > 0.0 and not (sig2 > 0.0 and theta * theta > sig2 * (p + r_t)):
        if sn > 1e-12:
            _premultiply(state, w * theta, ax / sn, ay / sn, 0.0)
            _rotate_abar(carry, w * theta, ax / sn, ay / sn, 0.0)
            changed = True
        carry[C_PT] = (1.0 - w) * p
    return changed


@njit(cache=True, _nrt=False, inline="always")
def _correct_heading(state, carry, mx, my, mz, mn, dev, tan_d, acc_ok, s):
    """Turn the horizontal field toward north by the Kalman weight of P_h; True when ``state`` moved.

    ``dev`` = | |mag|/m_ref − 1 | (+ the dip's deviation), ``tan_d`` = |tan δ_ref| (capped).
    """
    noise = s[S_GATE_NOISE]
    sig2 = s[S_GATE_SIGMA] * s[S_GATE_SIGMA]
    sd = noise + s[S_GATE_MAG] * dev
    # A tilt error ε turns the field's horizontal projection by about ε·tan(dip); that error is
    # the same from sample to sample, so while it exceeds the heading uncertainty, wait for the tilt.
    tilt_h = tan_d * tan_d * (carry[C_PT] if acc_ok else max(carry[C_PT], noise * noise))
    r_h = sd * sd + tilt_h
    e0, e1, _ = rotate_s(state[0], state[1], state[2], state[3], mx, my, mz)
    hn = np.sqrt(e0 * e0 + e1 * e1)
    changed = False
    if hn > 1e-9 * mn and tilt_h <= carry[C_PH]:
        psi = np.arctan2(e0, e1)
        p = carry[C_PH]
        w = p / (p + r_h)
        if not (sig2 > 0.0 and psi * psi > sig2 * (p + r_h)):
            _premultiply(state, w * psi, 0.0, 0.0, 1.0)
            _rotate_abar(carry, w * psi, 0.0, 0.0, 1.0)
            changed = True
            carry[C_PH] = (1.0 - w) * p
    return changed


@njit(cache=True, _nrt=False, inline="always")
def _follow_references(carry, an, mn, dip, ref, dt, s):
    """Running references of |acc|, |mag| and the dip (rad), from samples that agree with them (so transients do not drag them)."""
    if not ref:
        carry[C_GREF] = an
        carry[C_MREF] = mn
        carry[C_DREF] = dip
        carry[C_REFOK] = 1.0
        return
    alpha = min(1.0, dt / s[S_GATE_REF_TAU]) if np.isfinite(dt) and dt > 0.0 else 0.0
    if abs(an / carry[C_GREF] - 1.0) < 0.1:
        carry[C_GREF] += alpha * (an - carry[C_GREF])
        if abs(mn / carry[C_MREF] - 1.0) < 0.1:
            carry[C_MREF] += alpha * (mn - carry[C_MREF])
            carry[C_DREF] += alpha * (dip - carry[C_DREF])


@njit(cache=True, _nrt=False)
def gated_update(state, carry, gyr, acc, mag, k, dt, s):
    """Correct inclination (acc) and heading (mag) of row ``k`` by the gap uncertainty left in ``carry``.

    Returns True when ``state``'s orientation changed. Rows with NaN or zero
    acc/mag skip their part; nothing here can raise.
    """
    ax, ay, az = acc[k, 0], acc[k, 1], acc[k, 2]
    mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
    an = np.sqrt(ax * ax + ay * ay + az * az)
    mn = np.sqrt(mx * mx + my * my + mz * mz)
    acc_ok = np.isfinite(ax) and np.isfinite(ay) and np.isfinite(az) and an > 0.0
    mag_ok = np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz) and mn > 0.0
    ref = carry[C_REFOK] != 0.0
    # The heading's disturbance test and the references both want the dip: one arcsin per sample.
    dip = _dip(ax, ay, az, an, mx, my, mz, mn) if acc_ok and mag_ok else np.nan
    changed = False
    if acc_ok:
        v0, v1, v2, spread = _track_up(state, carry, ax, ay, az, an, dt, s)
        if carry[C_PT] > 0.0:
            gx, gy, gz = gyr[k, 0], gyr[k, 1], gyr[k, 2]
            dev = abs(an / carry[C_GREF] - 1.0) if ref else 0.0
            changed = _correct_tilt(state, carry, v0, v1, v2, dev, spread, np.sqrt(gx * gx + gy * gy + gz * gz), s)
    if mag_ok and carry[C_PH] > 0.0:
        dev = 0.0
        tan_d = 0.0
        if ref:
            dev = abs(mn / carry[C_MREF] - 1.0)
            if acc_ok:
                dev += abs(dip - carry[C_DREF])
            tan_d = min(5.0, abs(np.tan(carry[C_DREF])))
        changed |= _correct_heading(state, carry, mx, my, mz, mn, dev, tan_d, acc_ok, s)
    if carry[C_PT] < _P_END:
        carry[C_PT] = 0.0
    if carry[C_PH] < _P_END:
        carry[C_PH] = 0.0
    if acc_ok and mag_ok:
        _follow_references(carry, an, mn, dip, ref, dt, s)
    return changed


@njit(cache=True, _nrt=False)
def learn(carry, gx, gy, gz, dt, tau):
    """Add a received gyro sample ``g`` (rad/s, step ``dt`` s) to the ring and update the virtual-gap statistics.

    For each length L of :data:`VGAPS` whose window lies in the current run of
    received samples, the window's last sample plays the first one after a
    gap of L samples: ``y`` is the rotation the gyro integrates over the L
    samples before it, ``u`` what linear interpolation between the window's
    end rates would integrate there (rotation vectors, small-angle sums).
    Running means (time constant ``tau``) of ``|u|²``, ``u·y``, ``|y|²`` give
    the best shrink factor of the interpolation and its residual error.
    """
    if not (np.isfinite(dt) and dt > 0.0):
        return
    head = int(carry[C_HEAD])
    run = carry[C_RUN]
    prev = C_RINGS + 6 * head
    # The ring index wraps by a compare, not ``%`` (whose sign fix-up numba emits on every use).
    head = head + 1 if head + 1 < RING else 0
    base = C_RINGS + 6 * head
    if run > 0.0:
        s0, s1, s2 = carry[prev + 3], carry[prev + 4], carry[prev + 5]
    else:
        s0, s1, s2 = 0.0, 0.0, 0.0
    carry[base], carry[base + 1], carry[base + 2] = gx, gy, gz
    t0, t1, t2 = s0 + gx * dt, s1 + gy * dt, s2 + gz * dt
    carry[base + 3], carry[base + 4], carry[base + 5] = t0, t1, t2
    carry[C_HEAD] = head
    run = min(run + 1.0, RING + 1.0)
    carry[C_RUN] = run
    beta = min(1.0, dt / tau)
    for j in range(N_VG):
        lv = VGAPS[j]
        if run < lv + 2.0:
            break  # VGAPS ascend: no longer window fits either
        ia = head - int(lv) - 1
        ia = C_RINGS + 6 * (ia + RING if ia < 0 else ia)
        y0 = t0 - carry[ia + 3] - gx * dt
        y1 = t1 - carry[ia + 4] - gy * dt
        y2 = t2 - carry[ia + 5] - gz * dt
        u0 = 0.5 * lv * (carry[ia] + gx) * dt
        u1 = 0.5 * lv * (carry[ia + 1] + gy) * dt
        u2 = 0.5 * lv * (carry[ia + 2] + gz) * dt
        uu = u0 * u0 + u1 * u1 + u2 * u2
        uy = u0 * y0 + u1 * y1 + u2 * y2
        yy = y0 * y0 + y1 * y1 + y2 * y2
        carry[C_VN + j] += beta * (1.0 - carry[C_VN + j])
        carry[C_VUU + j] += beta * (uu - carry[C_VUU + j])
        carry[C_VUY + j] += beta * (uy - carry[C_VUY + j])
        carry[C_VYY + j] += beta * (yy - carry[C_VYY + j])


@njit(cache=True)
def _learn(carry, g, dt, tau):
    """:func:`learn` on a gyro 3-array."""
    learn(carry, g[0], g[1], g[2], dt, tau)


@njit(cache=True, _nrt=False)
def _vg_stats(carry, j, use_interp):
    """Shrink factor in [0, 1] (0 without interpolation) and residual standard deviation (rad) for VGAPS[j]."""
    uu = carry[C_VUU + j]
    uy = carry[C_VUY + j]
    yy = carry[C_VYY + j]
    a = 0.0
    if use_interp and uu > 0.0:
        a = min(1.0, max(0.0, uy / uu))
    v = (yy - 2.0 * a * uy + a * a * uu) / carry[C_VN + j]
    return a, np.sqrt(max(v, 0.0))


@njit(cache=True, _nrt=False)
def _gap_prediction(carry, lam, use_interp):
    """(shrink factor, residual sd in rad) learned for a gap of ``lam`` samples; sd < 0 when nothing was learned yet."""
    lo = -1
    hi = -1
    for j in range(N_VG):
        if carry[C_VN + j] > 1e-3:
            if VGAPS[j] <= lam:
                lo = j
            elif hi < 0:
                hi = j
    if lo < 0 and hi < 0:
        return 1.0, -1.0
    if lo >= 0 and hi >= 0:
        a0, s0 = _vg_stats(carry, lo, use_interp)
        a1, s1 = _vg_stats(carry, hi, use_interp)
        f = (lam - VGAPS[lo]) / (VGAPS[hi] - VGAPS[lo])
        return (1.0 - f) * a0 + f * a1, (1.0 - f) * s0 + f * s1
    j = lo if lo >= 0 else hi
    a, sd = _vg_stats(carry, j, use_interp)
    # Beyond the learned lengths the error grows about in proportion to the gap.
    return a, sd * lam / VGAPS[j]


@njit(cache=True, inline="always")
def gap_variance(flags, bx, by, bz, have, gx, gy, gz, gap_t, learned_sd, gate_rate):
    """The uncertainty (rad²) a gap of ``gap_t`` s leaves, a base rate plus what the rates around it say was missed.

    ``b`` is the last gyro row (rad/s) before the gap (``have``: there was one), ``g`` the first after it.
    """
    if learned_sd >= 0.0:
        base_sd = gate_rate * gap_t
        return learned_sd * learned_sd + base_sd * base_sd
    if flags & (INTERP | DT_STRETCH):
        dw = np.sqrt((gx - bx) ** 2 + (gy - by) ** 2 + (gz - bz) ** 2)
        miss = 0.5 * dw * gap_t
    else:
        wb = np.sqrt(bx ** 2 + by ** 2 + bz ** 2)
        wa = np.sqrt(gx ** 2 + gy ** 2 + gz ** 2)
        miss = 0.5 * (wb + wa) * gap_t
    if not np.isfinite(miss) or not have:
        miss = 0.0
    return (gate_rate * gap_t + miss) ** 2
