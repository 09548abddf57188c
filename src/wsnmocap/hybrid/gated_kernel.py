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

Speed (issue 15, session 7; these change the outputs, re-validated on BROAD: docs/evaluation.md,
"gated at filter speed"): the statistics and the references move every ``LEARN_STRIDE``-th
received sample; a correction ends once the filter's own is faster (:func:`own_correction`), which
at 10 % loss ends most of them within a few samples instead of never; the loop calls
:func:`gated_update` only when it has something to do (:func:`gated_due`); without P_t the up
direction is not tracked; sin/cos of the turns and the innovations' atan2 use Taylor forms below
:data:`_SMALL_HALF_ANGLE` (libm's values to one unit in the last place).
Quaternions: scalar first, sensor→ENU; angles rad, variances rad².
"""

import numpy as np
from numba import njit

from ..quaternion.kernels import rotate_s
from ..filters import layout
from .carry import (
    C_ABAR, C_ACNT, C_AVAR, C_DREF, C_GREF, C_HEAD, C_MREF, C_PH, C_PT, C_REFOK, C_RINGS, C_RUN, C_TREF, C_VN,
    C_VUU, C_VUY, C_VYY, LEARN_STRIDE, N_VG, RING, VGAPS,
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


# Below this half angle (rad) sin and cos come from their Taylor polynomials: the first term left out is under
# x^11/11! ≈ 2e-20·x relative, far below one unit in the last place, so the turn is libm's to round-off.
_SMALL_HALF_ANGLE = 0.0625


@njit(cache=True, inline="always")
def _sin_cos(x):
    """(sin x, cos x); Taylor polynomials (to x^9, x^10) for |x| <= _SMALL_HALF_ANGLE, libm beyond."""
    if abs(x) > _SMALL_HALF_ANGLE:
        return np.sin(x), np.cos(x)
    x2 = x * x
    sn = x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0))))
    c = 1.0 - x2 / 2.0 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0 * (1.0 - x2 / 56.0 * (1.0 - x2 / 90.0))))
    return sn, c


@njit(cache=True, inline="always")
def _angle(y, x):
    """atan2(y, x) (rad); for |y| <= x·_SMALL_HALF_ANGLE its Taylor polynomial in t = y/x (to t^17: the first term
    left out is under t^19/19, far below one unit in the last place), libm beyond."""
    if not (x > 0.0 and abs(y) <= _SMALL_HALF_ANGLE * x):
        return np.arctan2(y, x)
    t = y / x
    t2 = t * t
    p = 1.0 / 17.0
    p = 1.0 / 15.0 - t2 * p
    p = 1.0 / 13.0 - t2 * p
    p = 1.0 / 11.0 - t2 * p
    p = 1.0 / 9.0 - t2 * p
    p = 1.0 / 7.0 - t2 * p
    p = 1.0 / 5.0 - t2 * p
    p = 1.0 / 3.0 - t2 * p
    return t * (1.0 - t2 * p)


@njit(cache=True, _nrt=False, inline="always")
def _turn(state, carry, ang, ax, ay, az):
    """Earth-frame turn by ``ang`` rad about the unit axis a: ``q ← exp(ang·a) ⊗ q`` (normalised) and the same turn
    of the running mean up direction ``carry[C_ABAR:+3]`` (Rodrigues, with the full angle's sin and cos from the half's)."""
    sn, c = _sin_cos(0.5 * ang)
    pw, px, py, pz = c, sn * ax, sn * ay, sn * az
    w, x, y, z = state[0], state[1], state[2], state[3]
    nw = pw * w - px * x - py * y - pz * z
    nx = pw * x + px * w + py * z - pz * y
    ny = pw * y - px * z + py * w + pz * x
    nz = pw * z + px * y - py * x + pz * w
    inv = 1.0 / np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    state[0], state[1], state[2], state[3] = nw * inv, nx * inv, ny * inv, nz * inv
    s2 = 2.0 * sn * c  # sin(ang)
    c1 = 2.0 * sn * sn  # 1 - cos(ang)
    v = C_ABAR
    d = ax * carry[v] + ay * carry[v + 1] + az * carry[v + 2]
    cx = ay * carry[v + 2] - az * carry[v + 1]
    cy = az * carry[v] - ax * carry[v + 2]
    cz = ax * carry[v + 1] - ay * carry[v]
    v0 = carry[v] * (1.0 - c1) + cx * s2 + ax * d * c1
    v1 = carry[v + 1] * (1.0 - c1) + cy * s2 + ay * d * c1
    v2 = carry[v + 2] * (1.0 - c1) + cz * s2 + az * d * c1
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
    inv = 1.0 / an
    v0, v1, v2 = rotate_s(state[0], state[1], state[2], state[3], ax * inv, ay * inv, az * inv)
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
    theta = _angle(sn, v2)
    p = carry[C_PT]
    w = p / (p + r_t) if np.isfinite(sd) else 0.0
    changed = False
    if w > 0.0 and not (sig2 > 0.0 and theta * theta > sig2 * (p + r_t)):
        if sn > 1e-12:
            inv = 1.0 / sn
            _turn(state, carry, w * theta, ax * inv, ay * inv, 0.0)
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
        psi = _angle(e0, e1)
        p = carry[C_PH]
        w = p / (p + r_h)
        if not (sig2 > 0.0 and psi * psi > sig2 * (p + r_h)):
            _turn(state, carry, w * psi, 0.0, 0.0, 1.0)
            changed = True
            carry[C_PH] = (1.0 - w) * p
    return changed


@njit(cache=True, _nrt=False, inline="always")
def _set_dip_reference(carry, dip):
    """``carry[C_DREF] = dip`` (rad) and its capped |tan| beside it, so no sample computes the tangent."""
    carry[C_DREF] = dip
    carry[C_TREF] = min(5.0, abs(np.tan(dip)))


@njit(cache=True, _nrt=False, inline="always")
def _follow_references(carry, an, mn, dip, ref, dt, s):
    """Running references of |acc|, |mag| and the dip (rad), from samples that agree with them (so transients do not drag them).

    Called every LEARN_STRIDE-th sample with ``dt`` the time since the last call.
    """
    if not ref:
        carry[C_GREF] = an
        carry[C_MREF] = mn
        _set_dip_reference(carry, dip)
        carry[C_REFOK] = 1.0
        return
    alpha = min(1.0, dt / s[S_GATE_REF_TAU]) if np.isfinite(dt) and dt > 0.0 else 0.0
    if abs(an / carry[C_GREF] - 1.0) < 0.1:
        carry[C_GREF] += alpha * (an - carry[C_GREF])
        if abs(mn / carry[C_MREF] - 1.0) < 0.1:
            carry[C_MREF] += alpha * (mn - carry[C_MREF])
            _set_dip_reference(carry, carry[C_DREF] + alpha * (dip - carry[C_DREF]))


@njit(cache=True, inline="always")
def _filter_takes_over(p, angle, frac, n2):
    """True when the filter's own correction per step beats ``gated``'s best one on an error of sd √p rad.

    ``gated``'s best step (the floor noise ``n2`` rad², nothing disturbed) removes the fraction
    ``p / (p + n2)`` of the error; the filter's removes ``angle / √p`` (Madgwick: a fixed turn of 2β·Δt rad)
    or ``frac`` (Mahony: Kp·Δt). From then on the filter closes the rest faster on its own.
    """
    return p * np.sqrt(p) <= angle * (p + n2) or p <= frac * (p + n2)


@njit(cache=True)
def own_correction(kind, params, window):
    """Rates of the filter's own tilt and heading correction, per second: what ``gated`` ends against.

    Madgwick's normalised gradient step turns the state by 2β rad/s, Mahony's proportional one removes the
    fraction Kp per second of the error; heading only with the magnetometer in use. The EKF (its own gain is
    not one number) and ``window`` (which takes ``gated``'s P at the gap as its prior) get zeros: only the
    fixed cut. Returns (turn tilt, fraction tilt, turn heading, fraction heading).
    """
    if window:
        return 0.0, 0.0, 0.0, 0.0
    mag = params[layout.USE_MAG] != 0.0
    if kind == layout.MADGWICK:
        a = 2.0 * params[layout.GAIN]
        return a, 0.0, a if mag else 0.0, 0.0
    if kind == layout.MAHONY:
        f = params[layout.GAIN]
        return 0.0, f, 0.0, f if mag else 0.0
    return 0.0, 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def gated_due(pt, ph, run, refok):
    """False when :func:`gated_update` would do nothing (no uncertainty left, no reference update due).

    Takes the carry's ``C_PT``, ``C_PH``, ``C_RUN`` and ``C_REFOK``: the loop asks before the call, which
    passes six arrays.
    """
    return pt > 0.0 or ph > 0.0 or refok == 0.0 or int(run) % LEARN_STRIDE == 0


@njit(cache=True, _nrt=False)
def gated_update(state, carry, s, gx, gy, gz, ax, ay, az, mx, my, mz, dt, own):
    """Correct inclination (acc ``a``) and heading (mag ``m``) of one sample by the gap uncertainty left in ``carry``.

    Scalars, not rows of the sample arrays: each array a call passes costs (the loop calls this at most
    received samples while a correction is open). ``g`` the sample's gyro (rad/s), ``dt`` its step (s).

    ``own`` is :func:`own_correction` of the filter (rates, times ``dt`` here). Returns True when ``state``'s orientation
    changed. Rows with NaN or zero acc/mag skip their part; nothing here can raise.
    """
    an = np.sqrt(ax * ax + ay * ay + az * az)
    mn = np.sqrt(mx * mx + my * my + mz * mz)
    acc_ok = np.isfinite(ax) and np.isfinite(ay) and np.isfinite(az) and an > 0.0
    mag_ok = np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz) and mn > 0.0
    ref = carry[C_REFOK] != 0.0
    # The references move every LEARN_STRIDE-th sample of a run (the first after a gap included).
    tick = int(carry[C_RUN]) % LEARN_STRIDE == 0 or not ref
    heading = mag_ok and carry[C_PH] > 0.0
    # The heading's disturbance test and the references both want the dip: one arcsin, only when one of them runs.
    dip = _dip(ax, ay, az, an, mx, my, mz, mn) if acc_ok and mag_ok and (tick or (heading and ref)) else np.nan
    changed = False
    # Without P_t the up direction's spread is not needed: it restarts at the next gap (C_ACNT = 0).
    if acc_ok and carry[C_PT] > 0.0:
        v0, v1, v2, spread = _track_up(state, carry, ax, ay, az, an, dt, s)
        dev = abs(an / carry[C_GREF] - 1.0) if ref else 0.0
        changed = _correct_tilt(state, carry, v0, v1, v2, dev, spread, np.sqrt(gx * gx + gy * gy + gz * gz), s)
    if heading:
        dev = 0.0
        tan_d = 0.0
        if ref:
            dev = abs(mn / carry[C_MREF] - 1.0)
            if acc_ok:
                dev += abs(dip - carry[C_DREF])
            tan_d = carry[C_TREF]
        changed |= _correct_heading(state, carry, mx, my, mz, mn, dev, tan_d, acc_ok, s)
    n2 = s[S_GATE_NOISE] * s[S_GATE_NOISE]
    p = carry[C_PT]
    if p > 0.0 and (p < _P_END or _filter_takes_over(p, own[0] * dt, own[1] * dt, n2)):
        carry[C_PT] = 0.0
    p = carry[C_PH]
    if p > 0.0 and (p < _P_END or _filter_takes_over(p, own[2] * dt, own[3] * dt, n2)):
        carry[C_PH] = 0.0
    if acc_ok and mag_ok and tick:
        _follow_references(carry, an, mn, dip, ref, LEARN_STRIDE * dt, s)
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
    run = run + 1.0
    carry[C_RUN] = run
    # Every LEARN_STRIDE-th sample, in the phase where each window length is first measured as soon as it fits.
    if (int(run) - 2) % LEARN_STRIDE != 0:
        return
    beta = min(1.0, LEARN_STRIDE * dt / tau)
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
