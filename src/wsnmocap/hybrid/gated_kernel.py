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
direction is not tracked; sin/cos of the turns and the innovations' atan2 use Taylor forms (libm's values to
one unit in the last place; the sin/cos series is the EKF step's, :func:`~wsnmocap.quaternion.kernels.cos_sinc_series_s`).
Session 8 (the same formulas, outputs at round-off: docs/evaluation.md): both innovations are measured on the
state as it came, the field's turned by the tilt turn (Rodrigues on three numbers instead of a rotation by the
tilted state), and the two turns are composed and applied in one product with one normalisation; the hand-over
test and the field's horizontal-norm test compare squares (no square root); while the heading waits for the
tilt (:func:`_tilt_share`) none of its innovation is computed, nor the tilt's before its spread is trusted (bit for bit).
Session 9 (the same formulas, outputs at round-off; docs/evaluation.md "Session 9"): the path from one sample's
state to the next is shorter and calls no libm in the usual case: the tilt angle by the arcsine series of |v × z|
(:func:`_tilt_angle`: no division, started from the square before its root), the dip's offset from its reference by
the arcsine series of the difference's sine (:func:`_dip_offset`: no arcsin), the reference's sine, cosine and |tan|
carried through its small steps (:func:`_move_dip_reference`: no tan), the turns' normalisation without square root
near 1 (:func:`_apply_turns`). tests/test_gated_cheaper_steps.py checks each against the exact form.
:func:`learn` keeps the run's gyro sum in three slots and only the samples its windows start at in the ring (1 in
LEARN_STRIDE; 9 rows instead of 50), bit for bit the same.
Session 12 (bit for bit the same): :func:`gated_update` and :func:`learn` are inlined into the recovery loop
(``inline="always"``). The loop has been compiled without reference counting since session 11, so inlining adds none
there; the calls cost their argument copies (three arrays of seven words each and ten scalars for the one, an array
and five scalars for the other, every received sample) and the spills of every vector register the loop keeps around
them: gated ~11 % faster in one process (docs/speed.md, "Session 12 — gspeed"). Called from Python (the tests) they
compile on their own as before.
Quaternions: scalar first, sensor→ENU; angles rad, variances rad².
"""

import numpy as np
from numba import njit

from ..quaternion.kernels import ARCSIN_SERIES_Y, SERIES_H2, arcsin_series_s, cos_sinc_series_s, rotate_s
from ..filters import layout
from .carry import (
    C_ABAR, C_ACNT, C_AVAR, C_DCOS, C_DREF, C_DSIN, C_DTURNS, C_GREF, C_GSUM, C_HEAD, C_MREF, C_PH, C_PT, C_REFOK, C_RINGS,
    C_RUN, C_TREF, C_VN,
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


# |n² − 1| below which a product of unit quaternions is normalised by 1 − (n² − 1)/2 (see _apply_turns).
_UNIT_NORM2 = 1e-8

# The dip reference's sine and cosine are carried through this many of its small steps, then computed afresh
# (rounding of the carried pair grows like the square root of the steps: ~1e-15 at 64).
_DIP_TURNS_EXACT = 64.0

# Below this ratio |y|/x the innovations' atan2(y, x) comes from its Taylor polynomial (see _angle).
_ATAN_SERIES_RATIO = 0.0625


@njit(cache=True, inline="always")
def _sin_cos(x):
    """(sin x, cos x); the Taylor series of :func:`~wsnmocap.quaternion.kernels.cos_sinc_series_s` (libm's values
    to rounding) for x² < SERIES_H2, libm beyond."""
    x2 = x * x
    if not x2 < SERIES_H2:
        return np.sin(x), np.cos(x)
    c, sinc = cos_sinc_series_s(x2)
    return x * sinc, c


@njit(cache=True, inline="always")
def _angle(y, x):
    """atan2(y, x) (rad); for |y| <= x·_ATAN_SERIES_RATIO its Taylor polynomial in t = y/x (to t^13: the first term
    left out, t^15/15, is under 1e-18 of the result at t = 1/16, far below one unit in the last place), libm beyond."""
    if not (x > 0.0 and abs(y) <= _ATAN_SERIES_RATIO * x):
        return np.arctan2(y, x)
    t = y / x
    t2 = t * t
    p = 1.0 / 13.0
    p = 1.0 / 11.0 - t2 * p
    p = 1.0 / 9.0 - t2 * p
    p = 1.0 / 7.0 - t2 * p
    p = 1.0 / 5.0 - t2 * p
    p = 1.0 / 3.0 - t2 * p
    return t * (1.0 - t2 * p)


@njit(cache=True, _nrt=False, inline="always")
def _turn_up_mean(carry, ux, uy, st, ct, sh, ch):
    """Turn the running mean up direction ``carry[C_ABAR:+3]`` as the state: by the tilt turn about the
    horizontal unit axis u (half angle's sin, cos ``st``, ``ct``), then the heading turn about z (``sh``, ``ch``)."""
    s2 = 2.0 * st * ct  # sin of the full tilt angle
    c1 = 2.0 * st * st  # 1 - its cos
    v = C_ABAR
    a0, a1, a2 = carry[v], carry[v + 1], carry[v + 2]
    d = ux * a0 + uy * a1
    b0 = a0 * (1.0 - c1) + uy * a2 * s2 + ux * d * c1
    b1 = a1 * (1.0 - c1) - ux * a2 * s2 + uy * d * c1
    carry[v + 2] = a2 * (1.0 - c1) + (ux * a1 - uy * a0) * s2
    s2 = 2.0 * sh * ch
    c = 1.0 - 2.0 * sh * sh
    carry[v], carry[v + 1] = b0 * c - b1 * s2, b1 * c + b0 * s2


@njit(cache=True, inline="always")
def _turn_field(e0, e1, e2, ux, uy, st, ct):
    """Horizontal part of the earth-frame vector e after the tilt turn about the horizontal unit axis u
    (half angle's sin, cos ``st``, ``ct``; Rodrigues)."""
    s2 = 2.0 * st * ct
    c1 = 2.0 * st * st
    d = (ux * e0 + uy * e1) * c1
    return e0 * (1.0 - c1) + uy * e2 * s2 + ux * d, e1 * (1.0 - c1) - ux * e2 * s2 + uy * d


@njit(cache=True, _nrt=False, inline="always")
def _apply_turns(state, carry, ux, uy, st, ct, heading):
    """``q ← exp(heading·z) ⊗ exp(tilt·u) ⊗ q`` (earth-frame turns; u the horizontal unit axis, ``st``, ``ct`` the sin
    and cos of tilt/2, ``heading`` rad), normalised once, and the same turns of the running mean up direction.
    The two half-angle quaternions are composed first (the same rotation as one after the other); the norm
    comes from the factors', alongside the product. Unit factors give n² = 1 + e with |e| of a few units in the
    last place: then 1/√n² = 1 − e/2 to rounding (the next term, 3e²/8, is under 1e-16·|e|), without the square
    root and division that otherwise sit between this sample's turn and the next sample's step."""
    sh, ch = _sin_cos(0.5 * heading)
    pw, px, py, pz = ch * ct, st * (ch * ux - sh * uy), st * (ch * uy + sh * ux), sh * ct
    w, x, y, z = state[0], state[1], state[2], state[3]
    n2 = (w * w + x * x + y * y + z * z) * ((st * st + ct * ct) * (sh * sh + ch * ch))
    nw = pw * w - px * x - py * y - pz * z
    nx = pw * x + px * w + py * z - pz * y
    ny = pw * y - px * z + py * w + pz * x
    nz = pw * z + px * y - py * x + pz * w
    e = n2 - 1.0
    inv = 1.0 - 0.5 * e if abs(e) < _UNIT_NORM2 else 1.0 / np.sqrt(n2)
    state[0], state[1], state[2], state[3] = nw * inv, nx * inv, ny * inv, nz * inv
    _turn_up_mean(carry, ux, uy, st, ct, sh, ch)


@njit(cache=True, inline="always")
def _dip_sin_cos(ax, ay, az, an, mx, my, mz, mn):
    """Sine and cosine of the dip angle (positive when the field points below the horizon) from acc (up) and mag."""
    c = (ax * mx + ay * my + az * mz) / (an * mn)
    c = min(1.0, max(-1.0, -c))
    return c, np.sqrt(max(0.0, 1.0 - c * c))


@njit(cache=True, _nrt=False, inline="always")
def _reference_sin_cos(carry):
    """sin and cos of the dip reference ``carry[C_DREF]``, kept beside it (both 0 in a carry that has none yet:
    then computed here)."""
    sr, cr = carry[C_DSIN], carry[C_DCOS]
    if sr == 0.0 and cr == 0.0:
        sr, cr = np.sin(carry[C_DREF]), np.cos(carry[C_DREF])
        carry[C_DSIN], carry[C_DCOS], carry[C_DTURNS] = sr, cr, 0.0
    return sr, cr


@njit(cache=True, _nrt=False, inline="always")
def _dip_terms(carry, ax, ay, az, an, mx, my, mz, mn, ref):
    """The dip's sine and cosine (:func:`_dip_sin_cos`) and, with the references set (``ref``), its offset from
    the reference (:func:`_dip_offset`; NaN without)."""
    sd, cd = _dip_sin_cos(ax, ay, az, an, mx, my, mz, mn)
    return sd, cd, _dip_offset(carry, sd, cd) if ref else np.nan


@njit(cache=True, _nrt=False, inline="always")
def _dip_offset(carry, sd, cd):
    """dip − δ_ref (rad) from the dip's sine ``sd`` and cosine ``cd`` (>= 0): near the reference (the usual case)
    without libm's arcsin, by the arcsine series of the difference's sine ``sd·cos δ_ref − cd·sin δ_ref``; a
    difference with a negative cosine or a sine over ARCSIN_SERIES_Y takes arcsin."""
    sr, cr = _reference_sin_cos(carry)
    y = sd * cr - cd * sr
    if cd * cr + sd * sr > 0.0 and abs(y) <= ARCSIN_SERIES_Y:
        return arcsin_series_s(y, y * y)
    return np.arcsin(sd) - carry[C_DREF]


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


@njit(cache=True, inline="always")
def _tilt_angle(sn, sn2, c):
    """The angle (rad) between the unit vector v and z, from ``sn`` = |v × z| (``sn2`` its square) and ``c`` = v_z:
    within ARCSIN_SERIES_Y of z by the arcsine series of ``sn``, which needs no division and starts from ``sn2``
    before its square root is taken (the usual case: this is on the path from one sample's state to the next);
    atan2 beyond. |v| = 1 to rounding, so the two agree to rounding."""
    if c > 0.0 and sn2 <= ARCSIN_SERIES_Y * ARCSIN_SERIES_Y:
        return arcsin_series_s(sn, sn2)
    return _angle(sn, c)


@njit(cache=True, _nrt=False, inline="always")
def _tilt_turn(carry, v0, v1, v2, dev, spread, wn, s):
    """The turn of the measured up ``v`` toward the earth's up by the Kalman weight of P_t (P_t updated):
    (angle rad, horizontal unit axis x, y, True when it turns).

    ``dev`` = | |acc|/g_ref − 1 |, ``spread`` of v and ``wn`` = |ω| raise the noise.
    """
    noise = s[S_GATE_NOISE]
    sig2 = s[S_GATE_SIGMA] * s[S_GATE_SIGMA]
    # Body acceleration tilts the measured "up": it shows in |acc| - g, in the spread, and grows
    # with the rotation rate.
    sd = noise + s[S_GATE_ACC] * dev + s[S_GATE_DISP] * spread + (s[S_GATE_GYR] * wn if np.isfinite(wn) else 0.0)
    if not np.isfinite(sd) or (carry[C_ACNT] < _MIN_SPREAD_SAMPLES and s[S_GATE_DISP] > 0.0):
        return 0.0, 0.0, 0.0, False  # weight 0 (the spread is not trusted yet): no turn, P_t kept
    r_t = sd * sd
    # Axis v × z takes the measured up direction onto the earth's up.
    ax, ay = v1, -v0
    sn2 = ax * ax + ay * ay
    sn = np.sqrt(sn2)
    theta = _tilt_angle(sn, sn2, v2)
    p = carry[C_PT]
    w = p / (p + r_t)
    if w > 0.0 and not (sig2 > 0.0 and theta * theta > sig2 * (p + r_t)):
        carry[C_PT] = (1.0 - w) * p
        if sn > 1e-12:
            inv = 1.0 / sn
            return w * theta, ax * inv, ay * inv, True
    return 0.0, 0.0, 0.0, False


@njit(cache=True, inline="always")
def _tilt_share(carry, tan_d, acc_ok, noise):
    """The tilt's share of the heading noise (rad²): a tilt error ε turns the field's horizontal projection by
    about ε·tan(dip), the same error from sample to sample, so while it exceeds P_h the heading waits for the tilt.
    ``tan_d`` = |tan δ_ref| (capped; 0 without references); without acc at least the floor noise."""
    return tan_d * tan_d * (carry[C_PT] if acc_ok else max(carry[C_PT], noise * noise))


@njit(cache=True, _nrt=False, inline="always")
def _heading_turn(carry, e0, e1, mn, dev, tilt_h, s):
    """The turn of the horizontal field ``(e0, e1)`` (earth frame, after the tilt turn) toward north by the Kalman
    weight of P_h (P_h updated): (angle rad about the earth's z, True when it turns).

    ``mn`` = |mag|, ``dev`` = | |mag|/m_ref − 1 | (+ the dip's deviation), ``tilt_h`` the tilt's share of the
    heading noise (:func:`_tilt_share`).
    """
    sig2 = s[S_GATE_SIGMA] * s[S_GATE_SIGMA]
    sd = s[S_GATE_NOISE] + s[S_GATE_MAG] * dev
    r_h = sd * sd + tilt_h
    # |e_xy| > 1e-9·|m|, squared.
    if e0 * e0 + e1 * e1 > 1e-18 * (mn * mn):
        psi = _angle(e0, e1)
        p = carry[C_PH]
        w = p / (p + r_h)
        if not (sig2 > 0.0 and psi * psi > sig2 * (p + r_h)):
            carry[C_PH] = (1.0 - w) * p
            return w * psi, True
    return 0.0, False


@njit(cache=True, _nrt=False, inline="always")
def _set_dip_reference(carry, dip, sr, cr, turns):
    """``carry[C_DREF] = dip`` (rad) with its sine ``sr`` and cosine ``cr`` and the capped |tan| beside it (one
    division, no libm); ``turns``: how many increments the sine and cosine were carried through since computed."""
    carry[C_DREF], carry[C_DSIN], carry[C_DCOS], carry[C_DTURNS] = dip, sr, cr, turns
    carry[C_TREF] = 5.0 if abs(sr) >= 5.0 * abs(cr) else abs(sr / cr)


@njit(cache=True, _nrt=False, inline="always")
def _move_dip_reference(carry, delta):
    """δ_ref += ``delta`` (rad), its sine and cosine turned by the same angle (the series for the small turns
    every reference step makes), computed afresh every _DIP_TURNS_EXACT-th step so rounding does not pile up."""
    dip = carry[C_DREF] + delta
    turns = carry[C_DTURNS] + 1.0
    d2 = delta * delta
    if turns < _DIP_TURNS_EXACT and d2 < SERIES_H2:
        sr, cr = _reference_sin_cos(carry)
        c, sinc = cos_sinc_series_s(d2)
        sn = delta * sinc
        _set_dip_reference(carry, dip, sr * c + cr * sn, cr * c - sr * sn, turns)
    else:
        _set_dip_reference(carry, dip, np.sin(dip), np.cos(dip), 0.0)


@njit(cache=True, _nrt=False, inline="always")
def _follow_references(carry, an, mn, sd, cd, offset, ref, dt, s):
    """Running references of |acc|, |mag| and the dip (rad), from samples that agree with them (so transients do not drag them).

    Called every LEARN_STRIDE-th sample with ``dt`` the time since the last call; ``sd``, ``cd`` the sample's dip's
    sine and cosine, ``offset`` its difference from the reference (:func:`_dip_offset`; with the references set).
    """
    if not ref:
        carry[C_GREF] = an
        carry[C_MREF] = mn
        _set_dip_reference(carry, np.arcsin(sd), sd, cd, 0.0)
        carry[C_REFOK] = 1.0
        return
    alpha = min(1.0, dt / s[S_GATE_REF_TAU]) if np.isfinite(dt) and dt > 0.0 else 0.0
    if abs(an / carry[C_GREF] - 1.0) < 0.1:
        carry[C_GREF] += alpha * (an - carry[C_GREF])
        if abs(mn / carry[C_MREF] - 1.0) < 0.1:
            carry[C_MREF] += alpha * (mn - carry[C_MREF])
            _move_dip_reference(carry, alpha * offset)


@njit(cache=True, inline="always")
def _filter_takes_over(p, angle, frac, n2):
    """True when the filter's own correction per step beats ``gated``'s best one on an error of sd √p rad.

    ``gated``'s best step (the floor noise ``n2`` rad², nothing disturbed) removes the fraction
    ``p / (p + n2)`` of the error; the filter's removes ``angle / √p`` (Madgwick: a fixed turn of 2β·Δt rad)
    or ``frac`` (Mahony: Kp·Δt). From then on the filter closes the rest faster on its own. The first test is
    ``p·√p <= angle·(p + n2)`` squared (both sides are >= 0), so no square root is taken.
    """
    lim = angle * (p + n2)
    return p * p * p <= lim * lim or p <= frac * (p + n2)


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


@njit(cache=True, _nrt=False, inline="always")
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
    tilt, ux, uy, tilted = 0.0, 0.0, 0.0, False
    # Without P_t the up direction's spread is not needed: it restarts at the next gap (C_ACNT = 0).
    if acc_ok and carry[C_PT] > 0.0:
        v0, v1, v2, spread = _track_up(state, carry, ax, ay, az, an, dt, s)
        dev = abs(an / carry[C_GREF] - 1.0) if ref else 0.0
        tilt, ux, uy, tilted = _tilt_turn(carry, v0, v1, v2, dev, spread, np.sqrt(gx * gx + gy * gy + gz * gz), s)
    st, ct = _sin_cos(0.5 * tilt) if tilted else (0.0, 1.0)
    # While the heading waits for the tilt (4 in 5 of its samples on make bench's sequence), nothing of it is
    # computed: the test comes first.
    tilt_h = 0.0
    heading = mag_ok and carry[C_PH] > 0.0
    if heading:
        tilt_h = _tilt_share(carry, carry[C_TREF] if ref else 0.0, acc_ok, s[S_GATE_NOISE])
        heading = tilt_h <= carry[C_PH]
    # The heading's disturbance test and the references both want the dip's offset from its reference: computed
    # once, only when one of them runs.
    sd, cd, offset = (_dip_terms(carry, ax, ay, az, an, mx, my, mz, mn, ref) if acc_ok and mag_ok and (tick or heading)
                      else (np.nan, np.nan, np.nan))
    psi, headed = 0.0, False
    if heading:
        # Measured on the state as it came (no turn is applied yet), then turned by the tilt turn: what rotating
        # the field by the tilted state would give.
        e0, e1, e2 = rotate_s(state[0], state[1], state[2], state[3], mx, my, mz)
        if tilted:
            e0, e1 = _turn_field(e0, e1, e2, ux, uy, st, ct)
        dev = 0.0
        if ref:
            dev = abs(mn / carry[C_MREF] - 1.0)
            if acc_ok:
                dev += abs(offset)
        psi, headed = _heading_turn(carry, e0, e1, mn, dev, tilt_h, s)
    if tilted or headed:
        _apply_turns(state, carry, ux, uy, st, ct, psi)
    n2 = s[S_GATE_NOISE] * s[S_GATE_NOISE]
    p = carry[C_PT]
    if p > 0.0 and (p < _P_END or _filter_takes_over(p, own[0] * dt, own[1] * dt, n2)):
        carry[C_PT] = 0.0
    p = carry[C_PH]
    if p > 0.0 and (p < _P_END or _filter_takes_over(p, own[2] * dt, own[3] * dt, n2)):
        carry[C_PH] = 0.0
    if acc_ok and mag_ok and tick:
        _follow_references(carry, an, mn, sd, cd, offset, ref, LEARN_STRIDE * dt, s)
    return tilted or headed


@njit(cache=True, _nrt=False, inline="always")
def learn(carry, gx, gy, gz, dt, tau):
    """Add a received gyro sample ``g`` (rad/s, step ``dt`` s) to the run's gyro sum (and every LEARN_STRIDE-th
    one to the ring) and update the virtual-gap statistics.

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
    run = carry[C_RUN]
    if run > 0.0:
        s0, s1, s2 = carry[C_GSUM], carry[C_GSUM + 1], carry[C_GSUM + 2]
    else:
        s0, s1, s2 = 0.0, 0.0, 0.0
    t0, t1, t2 = s0 + gx * dt, s1 + gy * dt, s2 + gz * dt
    carry[C_GSUM], carry[C_GSUM + 1], carry[C_GSUM + 2] = t0, t1, t2
    run = run + 1.0
    carry[C_RUN] = run
    phase = (int(run) - 1) % LEARN_STRIDE
    head = int(carry[C_HEAD])
    if phase == 0:
        # The 1st, 7th, ... sample of the run starts the windows the learning below reads: kept. The ring index
        # wraps by a compare, not ``%`` (whose sign fix-up numba emits on every use).
        head = head + 1 if head + 1 < RING else 0
        base = C_RINGS + 6 * head
        carry[base], carry[base + 1], carry[base + 2] = gx, gy, gz
        carry[base + 3], carry[base + 4], carry[base + 5] = t0, t1, t2
        carry[C_HEAD] = head
    # Every LEARN_STRIDE-th sample, in the phase where each window length is first measured as soon as it fits
    # (the sample after a kept one, so a window of L samples starts at the kept sample L/LEARN_STRIDE rows back).
    if phase != 1:
        return
    beta = min(1.0, LEARN_STRIDE * dt / tau)
    for j in range(N_VG):
        lv = VGAPS[j]
        if run < lv + 2.0:
            break  # VGAPS ascend: no longer window fits either
        ia = head - int(lv) // LEARN_STRIDE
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
