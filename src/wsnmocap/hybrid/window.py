"""``window``: re-estimate the orientation after a gap from every sample since it, trusted by evidence.

A gap leaves an orientation error E that the gyro cannot see: it integrates
the rotation since the gap exactly (up to its drift), so the orientation
``q_base`` propagated from the prediction at the gap's end carries the same
constant error E at every later sample. Rotated into the earth frame with
``q_base``, every accelerometer *vector* since the gap is ``E⁻¹·g·up`` plus
body acceleration, and every magnetometer direction ``E⁻¹·north`` plus
disturbance. Body acceleration integrates to a change of velocity, which
stays bounded, so the mean of the rotated acc vectors (not of their unit
directions: normalising first weighs each sample by 1/|acc| and keeps a
bias that does not average away) is gravity up to ``Δv/T``. The two mean
directions and the prior P (the uncertainty the gap left, learned by
``gated``'s virtual gaps: small when little can have happened) give the MAP
correction δ = argmin ``|δ|²_P⁻¹ + |exp(δ)·u_a − up|²/R_a +
|exp(δ)·u_m − north|²/R_m`` (Gauss–Newton, started from the better of the
previous δ and TRIAD of the means, so a weak prior after a large turn cannot
leave it in a wrong basin), with

* ``R_a = (noise² + (spread·s_a)² + (acc·d_a)²) / (1 + T/tau)²``, ``s_a²`` the
  variance of the rotated acc vectors over their mean's square norm and
  ``d_a`` the mean ``| |acc|/g_ref − 1 |``;
* ``R_m = (noise² + (spread·s_m)² + (mag·d_m)²) / (1 + T/tau)²``, ``s_m`` the
  angular spread of the mag directions and ``d_m`` the mean deviation of
  ``|mag|`` and of the means' dip from their running references.

A magnet carried with the sensor adds a constant field ``b`` to the
magnetometer; :mod:`.hard_iron` learns it from gyro and mag while samples
arrive, and a window takes each mag sample without it when that brings
``|mag|`` nearer the earth's field.

The correction is re-computed from the same sums at every sample (not
applied incrementally, which would count the same evidence again and
again; ``window_every`` > 0 re-computes it only that often and holds it in
between, a speed/accuracy trade-off measured in docs/evaluation.md) and applied through a low-pass (``smooth``) after the first sample
(where the output jumps from the held orientation anyway): two first-order
stages of ``smooth``/2 each, so the applied correction's rate changes
smoothly too (one stage of ``smooth`` has the same delay but turns its
rate at once when the estimate moves, which is what the jerk sees). After ``tmax``
seconds, or at the next gap, the filter continues alone from the window's
last estimate (no jump) and the window's remaining uncertainty is carried
into the next gap's prior.

Everything here is a function of (orientation, samples since the gap) and
knows nothing about the filter: :func:`window_start` at the first sample
after a gap, :func:`window_update` at every received sample while
:func:`window_active`, and :func:`window_stop` when a gap interrupts it.
Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

import numpy as np
from numba import njit

from ..quaternion import from_rotvec_s, mul_s, rotate_s
from ..quaternion.kernels import (ARCSIN_SERIES_Y, SERIES_H2, arcsin_series_s, cos_sinc_series_s, matrix_s, matvec_s,
                                  renormalize_s)
from .hard_iron import I_SIZE, solve_symmetric3

# Layout of the window carry vector.
W_ON = 0  # 1.0 while a window is open
W_T = 1  # time since the gap's end, s
W_N = 2  # samples in the sums
W_QB = 3  # 3:7 gyro-only orientation propagated from the prediction at the gap's end
W_SA = 7  # 7:10 sum of acc vectors (m/s², not unit directions) in q_base's earth frame
W_SM = 10  # 10:13 sum of unit mag directions in q_base's earth frame
W_DEV = 13  # sum of the per-sample |mag| + dip deviations
W_NM = 14  # samples in the mag sums
W_PT = 15  # tilt uncertainty the gap left, rad²
W_PH = 16  # heading uncertainty the gap left, rad²
W_RES_T = 17  # tilt uncertainty left when the last window closed, rad²
W_RES_H = 18  # heading uncertainty left when the last window closed, rad²
W_POST_T = 19  # current posterior tilt uncertainty, rad²
W_POST_H = 20  # current posterior heading uncertainty, rad²
W_D = 21  # 21:24 the current correction δ (earth-frame rotation vector, rad)
W_DEVA = 24  # sum of the per-sample | |acc|/g_ref - 1 |
W_DS = 25  # 25:28 the correction applied: δ low-passed with time constant window_smooth
W_SAA = 28  # sum of |acc|², (m/s²)²
W_B = 29  # 29:32 the carried magnet's field subtracted from mag in this window (µT, sensor frame; :mod:`.hard_iron`)
W_DS1 = 32  # 32:35 the first stage of the two-stage low-pass that gives W_DS
# The per-sample fades exp(-dt/iron_tau) and exp(-2 dt/smooth) of the last (dt, iron_tau, smooth), kept
# because dt is constant within a recording: recomputed only when one of the three changes (bit for bit).
W_FDT = 35  # dt (s) the fades below are for (0: none yet)
W_FTAU = 36  # iron_tau (s) they are for
W_FSM = 37  # smooth (s) they are for
W_FIRON = 38  # exp(-dt/iron_tau)
W_FSMOOTH = 39  # 1 - exp(-2 dt/smooth) (the low-pass step), 1.0 when smooth <= 0
W_TSOLVE = 40  # W_T (s) from which the next sample solves for δ again (window_every)
# cos and sin of the last dip reference (computed again only when it changes: gated moves it every 6th sample).
W_NOK = 41  # 1.0 once W_NDIP holds a reference
W_NDIP = 42  # the dip reference (rad) W_NCOS and W_NSIN are for
W_NCOS = 43  # cos(dip reference)
W_NSIN = 44  # sin(dip reference)
W_IRON = 45  # 45:45 + I_SIZE: what :mod:`.hard_iron` learns, across windows and gaps
W_SIZE = W_IRON + I_SIZE

# Order of the window parameters (RecoverySettings.window_params()).
WP_NOISE, WP_SPREAD, WP_TAU, WP_MAG, WP_TMAX, WP_ACC, WP_SMOOTH, WP_IRON_TAU, WP_IRON_PRIOR, WP_EVERY = range(10)
WP_SIZE = 10


@njit(cache=True, _nrt=False)
def window_active(wc):
    """True while a window is open."""
    return wc[W_ON] != 0.0


@njit(cache=True, _nrt=False)
def window_start(wc, q, p_tilt, p_head):
    """Open a window at the first sample after a gap: ``q`` the prediction there, P (rad²) the gap's uncertainty.

    The uncertainty left by the previous window is added to P.
    """
    for c in range(4):
        wc[W_QB + c] = q[c]
    for c in range(6):
        wc[W_SA + c] = 0.0
    wc[W_SAA] = 0.0
    for c in range(3):
        wc[W_D + c] = 0.0
        wc[W_DS + c] = 0.0
        wc[W_DS1 + c] = 0.0
        wc[W_B + c] = 0.0
    wc[W_T] = 0.0
    wc[W_TSOLVE] = 0.0
    wc[W_N] = 0.0
    wc[W_NM] = 0.0
    wc[W_DEV] = 0.0
    wc[W_DEVA] = 0.0
    wc[W_PT] = max(p_tilt, 0.0) + wc[W_RES_T]
    wc[W_PH] = max(p_head, 0.0) + wc[W_RES_H]
    wc[W_POST_T] = wc[W_PT]
    wc[W_POST_H] = wc[W_PH]
    wc[W_ON] = 1.0


@njit(cache=True, _nrt=False)
def window_set_offset(wc, bx, by, bz):
    """The carried magnet's field (µT, sensor frame) this window subtracts from mag where that helps."""
    wc[W_B], wc[W_B + 1], wc[W_B + 2] = bx, by, bz


@njit(cache=True, _nrt=False)
def window_stop(wc):
    """Close the window (a new gap or the end of its time): its posterior uncertainty becomes the next prior's floor."""
    if wc[W_ON] != 0.0:
        wc[W_RES_T] = wc[W_POST_T]
        wc[W_RES_H] = wc[W_POST_H]
    wc[W_ON] = 0.0


@njit(cache=True, _nrt=False, inline="always")
def _add_sample(wc, g, ax, ay, az, em, mx, my, mz, m_ref, g_ref):
    """Add acc and mag (sensor frame) to the sums; ``g`` the rotation matrix of q_base (:func:`matrix_s`) and
    ``em`` = g·mag (the magnet's tracker rotates mag by the same matrix)."""
    an = np.sqrt(ax * ax + ay * ay + az * az)
    if not (np.isfinite(an) and an > 0.0):
        return
    # The vectors, not their directions: body acceleration integrates to a bounded change of velocity only
    # in the mean of the vectors (normalising first weighs the samples by 1/|acc| and biases the mean).
    ex, ey, ez = matvec_s(g, ax, ay, az)
    wc[W_SA] += ex
    wc[W_SA + 1] += ey
    wc[W_SA + 2] += ez
    wc[W_SAA] += an * an
    wc[W_N] += 1.0
    if g_ref > 0.0 and np.isfinite(g_ref):
        wc[W_DEVA] += abs(an / g_ref - 1.0)
    mn = np.sqrt(mx * mx + my * my + mz * mz)
    if not (np.isfinite(mn) and mn > 0.0):
        return
    # Without the carried magnet's field when that brings |mag| nearer the earth's (a magnet taken off
    # since it was learned, or none at all, leaves the sample as it is); rotated, g·(m − b) = g·m − g·b.
    ex, ey, ez = em
    bx, by, bz = wc[W_B], wc[W_B + 1], wc[W_B + 2]
    cx, cy, cz = mx - bx, my - by, mz - bz
    cn = np.sqrt(cx * cx + cy * cy + cz * cz)
    if m_ref > 0.0 and np.isfinite(m_ref) and cn > 0.0 and abs(cn - m_ref) < abs(mn - m_ref):
        rx, ry, rz = matvec_s(g, bx, by, bz)
        ex, ey, ez, mn = ex - rx, ey - ry, ez - rz, cn
    inv = 1.0 / mn
    wc[W_SM] += ex * inv
    wc[W_SM + 1] += ey * inv
    wc[W_SM + 2] += ez * inv
    wc[W_NM] += 1.0
    # The dip is judged on the means (in _solve): a single sample's acc is not gravity.
    dev = abs(mn / m_ref - 1.0) if m_ref > 0.0 and np.isfinite(m_ref) else 0.0
    wc[W_DEV] += dev


@njit(cache=True, _nrt=False, inline="always")
def window_fades(wc, dt, wp):
    """Keep exp(-dt/iron_tau) and the low-pass step 1 - exp(-2 dt/smooth) of this ``dt`` (s) in ``wc``.

    Recomputed only when dt or the two constants changed since the last call; the values are
    bit for bit those computed afresh.
    """
    tau = wp[WP_IRON_TAU]
    smooth = wp[WP_SMOOTH]
    if dt != wc[W_FDT] or tau != wc[W_FTAU] or smooth != wc[W_FSM]:
        wc[W_FDT], wc[W_FTAU], wc[W_FSM] = dt, tau, smooth
        wc[W_FIRON] = np.exp(-dt / tau)
        wc[W_FSMOOTH] = 1.0 - np.exp(-2.0 * dt / smooth) if smooth > 0.0 else 1.0


@njit(cache=True, _nrt=False)
def window_update_s(wc, gx, gy, gz, ax, ay, az, mx, my, mz, dt, wp, g_ref, m_ref, dip_ref, first):
    """:func:`window_update` on a sample given as nine scalars; returns the window's orientation as a 4-tuple."""
    if np.isfinite(dt) and dt > 0.0:
        window_fades(wc, dt, wp)
        if not first:
            dw, dx, dy, dz = exp_s(gx * dt, gy * dt, gz * dt)
            window_advance_base(wc, dw, dx, dy, dz)
            wc[W_T] += dt
    g = window_base_matrix(wc)
    return window_step(wc, g, ax, ay, az, matvec_s(g, mx, my, mz), mx, my, mz, dt, wp, g_ref, m_ref, dip_ref)


@njit(cache=True, _nrt=False, inline="always")
def window_advance_base(wc, dw, dx, dy, dz):
    """q_base ← q_base ⊗ d, d = exp(gyro·dt) the gyro's step (renormalised to unit)."""
    nw, nx, ny, nz = mul_s(wc[W_QB], wc[W_QB + 1], wc[W_QB + 2], wc[W_QB + 3], dw, dx, dy, dz)
    wc[W_QB], wc[W_QB + 1], wc[W_QB + 2], wc[W_QB + 3] = renormalize_s(nw, nx, ny, nz)


@njit(cache=True, _nrt=False, inline="always")
def window_base_matrix(wc):
    """The rotation matrix of q_base (row-major 9-tuple, :func:`~wsnmocap.quaternion.kernels.matrix_s`)."""
    return matrix_s(wc[W_QB], wc[W_QB + 1], wc[W_QB + 2], wc[W_QB + 3])


@njit(cache=True, _nrt=False, inline="always")
def window_step(wc, g, ax, ay, az, em, mx, my, mz, dt, wp, g_ref, m_ref, dip_ref):
    """:func:`window_update_s` after q_base was advanced to this sample (and ``W_T`` by its ``dt``; neither at the
    window's first sample) and :func:`window_fades` of this ``dt``: ``g`` is q_base's rotation matrix
    (:func:`window_base_matrix`), ``em`` = g·mag (the loop rotates mag once for :mod:`.hard_iron` too)."""
    _add_sample(wc, g, ax, ay, az, em, mx, my, mz, m_ref, g_ref)
    if wc[W_T] >= wc[W_TSOLVE]:
        _solve(wc, wp, dip_ref)
        # Half a step early, so rounding in the sum of the steps cannot push a solve one sample late.
        wc[W_TSOLVE] = wc[W_T] + wp[WP_EVERY] - (0.5 * dt if np.isfinite(dt) and dt > 0.0 else 0.0)
    q = _apply(wc, wp, dt)
    if wc[W_T] >= wp[WP_TMAX]:
        window_stop(wc)
    return q


@njit(cache=True)
def window_update(wc, g, a, m, dt, wp, g_ref, m_ref, dip_ref, first, out):
    """Add a received sample (sensor-frame gyro rad/s, acc, mag; step dt s) and write the window's orientation to ``out``.

    ``first`` is True at the sample that opened the window (q_base is already
    that sample's prediction; its gyro was applied by the filter). The window
    closes itself after ``tmax`` s (``out`` still holds its last estimate).
    """
    out[0], out[1], out[2], out[3] = window_update_s(wc, g[0], g[1], g[2], a[0], a[1], a[2], m[0], m[1], m[2], dt, wp,
                                                     g_ref, m_ref, dip_ref, first)


@njit(cache=True, inline="always")
def _direction_terms(u0, u1, u2, t0, t1, t2, wgt):
    """One direction measurement (unit u should become unit t, weight 1/R) in the normal equations.

    Returns its part of b (3) and of the symmetric A: the diagonal (3), then A01, A02, A12.
    """
    return (wgt * (u1 * t2 - u2 * t1), wgt * (u2 * t0 - u0 * t2), wgt * (u0 * t1 - u1 * t0),
            wgt * (1.0 - u0 * u0), wgt * (1.0 - u1 * u1), wgt * (1.0 - u2 * u2),
            wgt * (0.0 - u0 * u1), wgt * (0.0 - u0 * u2), wgt * (0.0 - u1 * u2))


@njit(cache=True, inline="always")
def _dip_deviation(sd, cd, dip_ref, cos_ref, sin_ref):
    """``|asin(sd) − dip_ref|`` (rad): ``sd`` and ``cd`` the sine and cosine (≥ 0) of the means' dip, given cos and
    sin of ``dip_ref``.

    Near the reference (the usual case) without libm's arcsin: the difference's sine
    ``sd·cos_ref − cd·sin_ref`` and :func:`~wsnmocap.quaternion.kernels.arcsin_series_s` (exact to rounding up to
    ``ARCSIN_SERIES_Y``); a difference with a negative cosine or a larger sine takes arcsin.
    """
    c = min(1.0, max(-1.0, sd))
    cc = min(1.0, cd)
    y = abs(c * cos_ref - cc * sin_ref)
    if not (y <= ARCSIN_SERIES_Y and cc * cos_ref + c * sin_ref > 0.0):
        return abs(np.arcsin(c) - dip_ref)
    return arcsin_series_s(y, y * y)


@njit(cache=True, _nrt=False, inline="always")
def _north(wc, dip_ref):
    """cos and sin of ``dip_ref`` (rad), kept in ``wc`` and computed again only when it changed (bit for bit)."""
    if wc[W_NOK] == 0.0 or dip_ref != wc[W_NDIP]:
        wc[W_NOK], wc[W_NDIP], wc[W_NCOS], wc[W_NSIN] = 1.0, dip_ref, np.cos(dip_ref), np.sin(dip_ref)
    return wc[W_NCOS], wc[W_NSIN]


@njit(cache=True, inline="always")
def _acc_noise(wc, wp, n, inv_n, inv_s2):
    """``R_a``'s numerator (rad², before the evidence time): noise, the acc vectors' relative spread and the mean
    ``| |acc|/g_ref − 1 |``; ``inv_n`` = 1/n, ``inv_s2`` = 1/|Σacc|² (0 when Σacc = 0)."""
    # Variance of the n vectors about their mean over the mean's square norm: Σ|a|²·n/|Σa|² − 1.
    rel = max(0.0, wc[W_SAA] * n * inv_s2 - 1.0)
    da = wp[WP_ACC] * wc[W_DEVA] * inv_n
    return wp[WP_NOISE] * wp[WP_NOISE] + wp[WP_SPREAD] * wp[WP_SPREAD] * rel + da * da


@njit(cache=True, _nrt=False, inline="always")
def _noises(wc, wp, dip_ref):
    """Weights 1/R (rad⁻²) of the mean up and north directions, whether each can be used, and the two mean unit
    directions (q_base's frame; (0, 0, 0) where unusable), from the window's sums.

    Each norm and reciprocal is computed once and shared (the mean directions, the spread terms, the dip,
    1/n for both sums when every sample had a usable mag): the divider is what a solve waits for.
    """
    n = wc[W_N]
    nm = wc[W_NM]
    # Body acceleration integrates to a bounded change of velocity, so its mean falls as 1/T: R/(1 + T/tau)².
    tau = wp[WP_TAU]
    inv_e = tau / (tau + wc[W_T])
    inv_ev = inv_e * inv_e
    use_a = n > 0.0 and wc[W_PT] + wc[W_PH] > 0.0
    use_m = nm > 0.0 and use_a
    wa = wm = 1.0
    ua = um = (0.0, 0.0, 0.0)
    sx, sy, sz = wc[W_SA], wc[W_SA + 1], wc[W_SA + 2]
    s2 = sx * sx + sy * sy + sz * sz
    na = np.sqrt(s2)
    inv_na = 1.0 / na if na > 0.0 else 0.0
    num_a = 0.0
    inv_n = 1.0 / n if n > 0.0 else 0.0
    if use_a:
        num_a = _acc_noise(wc, wp, n, inv_n, inv_na * inv_na)
        wa = 1.0 / (num_a * inv_ev)
        ua = (sx * inv_na, sy * inv_na, sz * inv_na)
        use_a = na > 0.0
    if use_m:
        mx, my, mz = wc[W_SM], wc[W_SM + 1], wc[W_SM + 2]
        nmm = np.sqrt(mx * mx + my * my + mz * mz)
        inv_nmm = 1.0 / nmm if nmm > 0.0 else 0.0
        inv_nm = inv_n if nm == n else 1.0 / nm
        # The dip's sine and cosine from the dot and cross products of the sums (no √(1 − sin²) after the sine).
        inv_am = inv_na * inv_nmm
        cx, cy, cz = sy * mz - sz * my, sz * mx - sx * mz, sx * my - sy * mx
        sd = -(sx * mx + sy * my + sz * mz) * inv_am
        cd = np.sqrt(cx * cx + cy * cy + cz * cz) * inv_am
        dip_dev = _dip_deviation(sd, cd, dip_ref, wc[W_NCOS], wc[W_NSIN]) if np.isfinite(dip_ref) else 0.0
        # A dip off by no more than the mean up direction's own uncertainty (√R_a) says nothing about the field.
        dip_dev = max(0.0, dip_dev - 2.0 * np.sqrt(num_a) * inv_e)
        dm = wp[WP_MAG] * (wc[W_DEV] * inv_nm + dip_dev)
        # The unit mag directions' mean squared angle about their mean (small-angle): 2(1 − |Σu|/n).
        spread2 = max(0.0, 2.0 * (1.0 - min(nmm * inv_nm, 1.0)))
        wm = 1.0 / ((wp[WP_NOISE] * wp[WP_NOISE] + wp[WP_SPREAD] * wp[WP_SPREAD] * spread2 + dm * dm) * inv_ev)
        um = (mx * inv_nmm, my * inv_nmm, mz * inv_nmm)
        use_m = nmm > 0.0 and np.isfinite(dip_ref)
    return wa, wm, use_a, use_m, ua, um


@njit(cache=True, inline="always")
def exp_s(rx, ry, rz):
    """Scalar-first quaternion of the rotation vector ``(rx, ry, rz)`` (rad), as a 4-tuple: :func:`from_rotvec_s`
    without its square root, sine and cosine for turns under 0.2 rad (the window's steps and corrections).

    cos(θ/2) and sin(θ/2)/(θ/2) by :func:`cos_sinc_series_s` in (θ/2)², exact to rounding below
    ``SERIES_H2``: the square root and libm's sin and cos were most of a Gauss–Newton step's dependent chain.
    """
    h2 = 0.25 * (rx * rx + ry * ry + rz * rz)
    if not h2 < SERIES_H2:
        return from_rotvec_s(rx, ry, rz)
    c, s = cos_sinc_series_s(h2)
    s *= 0.5
    return c, rx * s, ry * s, rz * s


@njit(cache=True, inline="always")
def _rotated(d0, d1, d2, ua, use_m, um):
    """The mean directions ``ua`` and (if ``use_m``) ``um`` rotated by exp(δ), as two 3-tuples."""
    dw, dx, dy, dz = exp_s(d0, d1, d2)
    ra = rotate_s(dw, dx, dy, dz, ua[0], ua[1], ua[2])
    rm = rotate_s(dw, dx, dy, dz, um[0], um[1], um[2]) if use_m else (0.0, 0.0, 0.0)
    return ra, rm


@njit(cache=True, _nrt=False, inline="always")
def _gauss_newton(wc, i_t, i_h, ra, wa, use_m, rm, north, wm):
    """One Gauss–Newton step of δ (``wc[W_D:+3]``, rad) and the posterior variances it leaves (rad²).

    ``ra``, ``rm``: the mean unit up and north directions (q_base frame) rotated by the current exp(δ)
    (:func:`_rotated`), with weights ``wa`` = 1/R_a, ``wm`` = 1/R_m; ``north`` the reference
    (0, cos δ_ref, −sin δ_ref); the prior's precisions P⁻¹ (rad⁻²): tilt ``i_t``, heading ``i_h``.
    """
    d0, d1, d2 = wc[W_D], wc[W_D + 1], wc[W_D + 2]
    # Normal equations: the prior P⁻¹ (tilt on x and y, heading on z), then each direction.
    a00, a11, a22 = i_t, i_t, i_h
    a01 = a02 = a12 = 0.0
    b0, b1, b2 = -d0 * i_t, -d1 * i_t, -d2 * i_h
    u0, u1, u2 = ra
    e = _direction_terms(u0, u1, u2, 0.0, 0.0, 1.0, wa)  # toward up
    b0, b1, b2, a00, a11, a22 = b0 + e[0], b1 + e[1], b2 + e[2], a00 + e[3], a11 + e[4], a22 + e[5]
    a01, a02, a12 = a01 + e[6], a02 + e[7], a12 + e[8]
    if use_m:
        u0, u1, u2 = rm
        e = _direction_terms(u0, u1, u2, north[0], north[1], north[2], wm)  # toward north
        b0, b1, b2, a00, a11, a22 = b0 + e[0], b1 + e[1], b2 + e[2], a00 + e[3], a11 + e[4], a22 + e[5]
        a01, a02, a12 = a01 + e[6], a02 + e[7], a12 + e[8]
    s0, s1, s2, v0, v1, v2 = solve_symmetric3(a00, a01, a02, a11, a12, a22, b0, b1, b2)
    wc[W_D] = d0 + s0
    wc[W_D + 1] = d1 + s1
    wc[W_D + 2] = d2 + s2
    wc[W_POST_T] = 0.5 * (v0 + v1)
    wc[W_POST_H] = v2
    return s0 * s0 + s1 * s1 + s2 * s2


@njit(cache=True, inline="always")
def _log_s(w, x, y, z):
    """Rotation vector (rad) of a unit quaternion, the shorter way round."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    sn = np.sqrt(x * x + y * y + z * z)
    if sn < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    f = 2.0 * np.arctan2(sn, w) / sn
    return f * x, f * y, f * z


@njit(cache=True, inline="always")
def _triad_s(ua, use_m, um):
    """The rotation taking unit ``ua`` onto up (shortest arc) and then, if ``use_m``, the horizontal part of unit ``um``
    onto north (a turn about up): TRIAD with the accelerometer primary, ENU, as a 4-tuple."""
    c = ua[2]
    if c > -0.999999:
        tw, tx, ty, tz = 1.0 + c, ua[1], -ua[0], 0.0
    else:
        tw, tx, ty, tz = 0.0, 1.0, 0.0, 0.0  # upside down: a half turn about east
    inv = 1.0 / np.sqrt(tw * tw + tx * tx + ty * ty + tz * tz)
    tw, tx, ty, tz = tw * inv, tx * inv, ty * inv, tz * inv
    if not use_m:
        return tw, tx, ty, tz
    lx, ly, _ = rotate_s(tw, tx, ty, tz, um[0], um[1], um[2])
    # The turn by h = atan2(lx, ly) about up takes the horizontal field to north (+y). Its half angle without
    # atan2, cos and sin: (cos h/2, sin h/2) is (r + ly, lx) normalised (r = |(lx, ly)|), or, beyond a quarter
    # turn where that cancels, (lx, r − ly) normalised (the same turn times the sign of sin h/2: the same rotation).
    r2 = lx * lx + ly * ly
    if not r2 > 0.0:
        return tw, tx, ty, tz  # a vertical field says nothing about heading (atan2(0, 0) = 0)
    r = np.sqrt(r2)
    if ly >= 0.0:
        hc, hs = r + ly, lx
    else:
        hc, hs = lx, r - ly
    inv = 1.0 / np.sqrt(hc * hc + hs * hs)
    return mul_s(hc * inv, 0.0, 0.0, hs * inv, tw, tx, ty, tz)


@njit(cache=True, inline="always")
def _triad_prior_bound(ua, i_t, i_h):
    """A lower bound (with room for rounding) of TRIAD's prior term ``(t_x² + t_y²)·i_t + t_z²·i_h``, t = log of
    :func:`_triad_s` (rad), ``i_t``, ``i_h`` the prior's precisions 1/p_t, 1/p_h (rad⁻²); 0 when ``ua`` (unit) is
    within 1e-10 rad of up.

    A turn by |t| about the unit axis n moves a unit vector v by the angle φ with sin(φ/2) = sin(|t|/2)·|n × v|.
    TRIAD moves ua onto up (φ = α, the angle between them) and |n × ua| = |n × up| = |t_xy|/|t|, so
    |t_xy| = 2 sin(α/2)·(|t|/2)/sin(|t|/2) >= 2 sin(α/2): the prior term is at least
    4 sin²(α/2)/p_t = 2(1 − cos α)/p_t = 2|ua_xy|²/((1 + ua_z)·p_t). Rounding moves TRIAD's rotation by
    ~1e-15 rad, a relative 1e-7 of |t_xy| at α > 1e-8 rad; 1e-5 is left. Beyond 120° (1 + ua_z near 0) and
    below 1e-8 rad the looser α >= sin α bound |ua_xy|²/max(P) is used, halved.
    """
    s2 = ua[0] * ua[0] + ua[1] * ua[1]
    if not s2 > 1e-20:
        return 0.0
    if s2 > 1e-16 and ua[2] > -0.5:
        return (1.0 - 1e-5) * 2.0 * s2 * i_t / (1.0 + ua[2])
    return 0.5 * s2 * min(i_t, i_h)


@njit(cache=True, inline="always")
def _cost(d0, d1, d2, i_t, i_h, ra, wa, use_m, rm, north, wm):
    """The MAP cost of δ (see :func:`_solve`), ``ra``, ``rm`` the mean directions rotated by exp(δ), ``i_t``, ``i_h``
    the prior's precisions (rad⁻²)."""
    j = (d0 * d0 + d1 * d1) * i_t + d2 * d2 * i_h
    u0, u1, u2 = ra
    j += wa * (u0 * u0 + u1 * u1 + (u2 - 1.0) ** 2)
    if use_m:
        u0, u1, u2 = rm
        j += wm * ((u0 - north[0]) ** 2 + (u1 - north[1]) ** 2 + (u2 - north[2]) ** 2)
    return j


@njit(cache=True, _nrt=False, inline="always")
def _restart_from_triad(wc, i_t, i_h, ua, wa, use_m, um, north, wm):
    """Move δ to the TRIAD solution of the two means when that costs less than the current δ.

    Gauss–Newton from the previous sample's δ cannot leave a wrong basin of the cost: after a gap that
    turned the sensor far (a weak prior) it can settle upside down. TRIAD is the cost's minimum without the
    prior, so starting from the better of the two finds the global one. Returns the mean directions
    rotated by the chosen exp(δ), which the first Gauss–Newton step starts from.
    """
    d0, d1, d2 = wc[W_D], wc[W_D + 1], wc[W_D + 2]
    da, dm = _rotated(d0, d1, d2, ua, use_m, um)
    j_d = _cost(d0, d1, d2, i_t, i_h, da, wa, use_m, dm, north, wm)
    if j_d < _triad_prior_bound(ua, i_t, i_h):
        return da, dm
    tw, tx, ty, tz = _triad_s(ua, use_m, um)
    # TRIAD's rotation vector is v·2·atan2(|v|, |w|)/|v|, v its quaternion's vector part, and an angle is no
    # less than its sine: its prior term is at least four times v's (1e-10 left for rounding). When δ costs
    # no more than that, TRIAD cannot win (below), and its logarithm is not needed.
    if not 4.0 * (1.0 - 1e-10) * ((tx * tx + ty * ty) * i_t + tz * tz * i_h) < j_d:
        return da, dm
    t0, t1, t2 = _log_s(tw, tx, ty, tz)
    # TRIAD's cost is its prior term (computed as here) plus non-negative data terms, and a rounded sum
    # never falls below a term it adds a non-negative one to: when δ costs no more than that prior term,
    # TRIAD cannot win, and rotating by it is not needed (the same choice, bit for bit).
    if not ((t0 * t0 + t1 * t1) * i_t + t2 * t2 * i_h < j_d):
        return da, dm
    ta, tm = _rotated(t0, t1, t2, ua, use_m, um)
    if _cost(t0, t1, t2, i_t, i_h, ta, wa, use_m, tm, north, wm) < j_d:
        wc[W_D], wc[W_D + 1], wc[W_D + 2] = t0, t1, t2
        return ta, tm
    return da, dm


# rad²: after a first step under 1e-3 rad the second is skipped; the next sample's step takes up what is left
# (Gauss–Newton here contracts by ~0.2 a step: under 3e-4 rad). 1e-4 rad until session 10: BROAD post-gap the same
# to 1e-5° in every trial, one step always +0.035° (docs/evaluation.md, "Session 10").
_GN_CONVERGED2 = 1e-6


@njit(cache=True, _nrt=False, inline="always")
def _solve(wc, wp, dip_ref):
    """δ (``wc[W_D:+3]``), the MAP correction from the prior P and the two mean directions, and its posterior.

    Gauss–Newton on ``|δ|²_P⁻¹ + |exp(δ)·u_a − up|²/R_a + |exp(δ)·u_m − north|²/R_m``
    (``north`` = (0, cos δ_ref, −sin δ_ref)), warm-started from the previous solution's δ.
    """
    cos_ref, sin_ref = _north(wc, dip_ref)
    wa, wm, use_a, use_m, ua, um = _noises(wc, wp, dip_ref)
    if use_a:
        # The prior's precisions, once per solve (the cost, the bound and each step multiply by them).
        i_t = 1.0 / max(wc[W_PT], 1e-12)
        i_h = 1.0 / max(wc[W_PH], 1e-12)
        north = (0.0, cos_ref, -sin_ref)
        ra, rm = _restart_from_triad(wc, i_t, i_h, ua, wa, use_m, um, north, wm)
        if _gauss_newton(wc, i_t, i_h, ra, wa, use_m, rm, north, wm) > _GN_CONVERGED2:
            ra, rm = _rotated(wc[W_D], wc[W_D + 1], wc[W_D + 2], ua, use_m, um)
            _gauss_newton(wc, i_t, i_h, ra, wa, use_m, rm, north, wm)


@njit(cache=True, _nrt=False, inline="always")
def _apply(wc, wp, dt):
    """``exp(δ_s) ⊗ q_base`` as a 4-tuple, δ_s the low-passed δ (:func:`_solve`)."""
    # The estimate's trust jumps when a tap or a magnet changes R; applying δ through a low-pass keeps the
    # output (and the filter re-seeded with it) smooth. Two first-order stages of smooth/2: the same delay as one
    # of smooth, but the applied rate does not jump (BROAD worst-trial hand-over jerk 2.37x -> 1.40x lossless). Not at the gap's first sample: the output
    # jumps there from the held orientation anyway, and a correction spread over the next samples would
    # leave most of the first 0.2 s uncorrected for no smoothness gained.
    a = 1.0
    if wc[W_T] > 0.0 and wp[WP_SMOOTH] > 0.0 and np.isfinite(dt) and dt > 0.0:
        a = wc[W_FSMOOTH]  # 1 - exp(-2 dt/smooth), window_fades
    for c in range(3):
        if a >= 1.0:
            wc[W_DS1 + c] = wc[W_D + c]
            wc[W_DS + c] = wc[W_D + c]
        else:
            wc[W_DS1 + c] += a * (wc[W_D + c] - wc[W_DS1 + c])
            wc[W_DS + c] += a * (wc[W_DS1 + c] - wc[W_DS + c])
    dw, dx, dy, dz = exp_s(wc[W_DS], wc[W_DS + 1], wc[W_DS + 2])
    ow, ox, oy, oz = mul_s(dw, dx, dy, dz, wc[W_QB], wc[W_QB + 1], wc[W_QB + 2], wc[W_QB + 3])
    return renormalize_s(ow, ox, oy, oz)
