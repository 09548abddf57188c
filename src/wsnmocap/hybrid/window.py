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
from ..quaternion.kernels import SERIES_H2, cos_sinc_series_s, matrix_s, matvec_s, renormalize_s
from .hard_iron import I_SIZE, solve_symmetric3
from .window_terms import _dip_deviation, _dip_series, _over, _sample_terms, _triad_prior_bound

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
def _add_terms(wc, a_ok, ex, ey, ez, an2, dev_a, m_ok, ux, uy, uz, dev_m):
    """Add one sample's :func:`_sample_terms` to the sums (nothing without acc, no mag terms without mag).

    ``dev_a`` is 0 without g_ref: adding it leaves ``W_DEVA`` (a sum of non-negative terms from +0) as it is.
    """
    if not a_ok:
        return
    wc[W_SA] += ex
    wc[W_SA + 1] += ey
    wc[W_SA + 2] += ez
    wc[W_SAA] += an2
    wc[W_N] += 1.0
    wc[W_DEVA] += dev_a
    if not m_ok:
        return
    wc[W_SM] += ux
    wc[W_SM + 1] += uy
    wc[W_SM + 2] += uz
    wc[W_NM] += 1.0
    # The dip is judged on the means (in _solve): a single sample's acc is not gravity.
    wc[W_DEV] += dev_m


@njit(cache=True, _nrt=False, inline="always")
def _add_sample(wc, g, ax, ay, az, em, mx, my, mz, m_ref, g_ref):
    """Add acc and mag (sensor frame) to the sums; ``g`` the rotation matrix of q_base (:func:`matrix_s`) and
    ``em`` = g·mag (the magnet's tracker rotates mag by the same matrix)."""
    a_ok, ex, ey, ez, an2, dev_a, m_ok, ux, uy, uz, dev_m = _sample_terms(
        g, ax, ay, az, em, mx, my, mz, wc[W_B], wc[W_B + 1], wc[W_B + 2], g_ref, m_ref)
    _add_terms(wc, a_ok, ex, ey, ez, an2, dev_a, m_ok, ux, uy, uz, dev_m)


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
        _next_solve(wc, wc[W_T], wp, dt)
    q = _apply(wc, wp, dt)
    if wc[W_T] >= wp[WP_TMAX]:
        window_stop(wc)
    return q


@njit(cache=True, _nrt=False, inline="always")
def _next_solve(wc, t, wp, dt):
    """After a solve at window time ``t`` (s): the time from which the next sample solves again (``window_every``)."""
    # Half a step early, so rounding in the sum of the steps cannot push a solve one sample late.
    wc[W_TSOLVE] = t + wp[WP_EVERY] - (0.5 * dt if np.isfinite(dt) and dt > 0.0 else 0.0)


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


@njit(cache=True, _nrt=False, inline="always")
def _north(wc, dip_ref):
    """cos and sin of ``dip_ref`` (rad), kept in ``wc`` and computed again only when it changed (bit for bit)."""
    if wc[W_NOK] == 0.0 or dip_ref != wc[W_NDIP]:
        wc[W_NOK], wc[W_NDIP], wc[W_NCOS], wc[W_NSIN] = 1.0, dip_ref, np.cos(dip_ref), np.sin(dip_ref)
    return wc[W_NCOS], wc[W_NSIN]


@njit(cache=True, inline="always")
def _noise_params(wp):
    """The window parameters the noise terms read, as scalars: (noise, spread, tau, acc, mag) (read once before a
    block's loop, where a read of ``wp`` inside it would have to be checked against the block's writes)."""
    return wp[WP_NOISE], wp[WP_SPREAD], wp[WP_TAU], wp[WP_ACC], wp[WP_MAG]


@njit(cache=True, inline="always")
def _acc_noise(wq, saa, dev_a, n, inv_n, inv_s2):
    """``R_a``'s numerator (rad², before the evidence time): noise, the acc vectors' relative spread and the mean
    ``| |acc|/g_ref − 1 |``, from the sums ``saa`` = Σ|acc|² and ``dev_a`` (``W_SAA``, ``W_DEVA``) of ``n`` samples;
    ``wq`` :func:`_noise_params`, ``inv_n`` = 1/n, ``inv_s2`` = 1/|Σacc|² (0 when Σacc = 0)."""
    # Variance of the n vectors about their mean over the mean's square norm: Σ|a|²·n/|Σa|² − 1.
    rel = max(0.0, saa * n * inv_s2 - 1.0)
    da = wq[3] * dev_a * inv_n
    return wq[0] * wq[0] + wq[1] * wq[1] * rel + da * da


@njit(cache=True, _nrt=False, inline="always")
def _noises(wc, wp, dip_ref):
    """Weights 1/R (rad⁻²) of the mean up and north directions, whether each can be used, and the two mean unit
    directions (q_base's frame; (0, 0, 0) where unusable), from the window's sums (:func:`_noise_terms`)."""
    wa, wm, use_a, use_m, ua, um, _ = _noise_terms(
        _noise_params(wp), dip_ref, wc[W_NCOS], wc[W_NSIN], wc[W_N], wc[W_NM], wc[W_T], wc[W_PT] + wc[W_PH],
        (wc[W_SA], wc[W_SA + 1], wc[W_SA + 2]), (wc[W_SM], wc[W_SM + 1], wc[W_SM + 2]), wc[W_SAA], wc[W_DEVA],
        wc[W_DEV], True)
    return wa, wm, use_a, use_m, ua, um


@njit(cache=True, inline="always")
def _noise_terms(wq, dip_ref, cos_ref, sin_ref, n, nm, t, p_sum, sa, sm, saa, dev_a, dev_m, exact):
    """:func:`_noises` from the values it reads (``W_N``, ``W_NM``, ``W_T``, ``W_PT + W_PH``, the sums ``W_SA``,
    ``W_SM``, ``W_SAA``, ``W_DEVA``, ``W_DEV``; cos and sin of ``dip_ref``), plus True where the dip needs libm's
    arcsine (:func:`_dip_deviation`), which only an ``exact`` call computes: the others take the series there;
    ``wq`` :func:`_noise_params`.

    Each norm and reciprocal is computed once and shared (the mean directions, the spread terms, the dip,
    1/n for both sums when every sample had a usable mag): the divider is what a solve waits for. No branch but
    ``exact``'s: selects between values computed either way, so a block of samples computes this in a loop LLVM
    vectorises (:func:`.window_recovery.window_noises_block`); the values are the branches' where used, bit for bit.
    """
    # Body acceleration integrates to a bounded change of velocity, so its mean falls as 1/T: R/(1 + T/tau)².
    tau = wq[2]
    inv_e = tau / (tau + t)
    inv_ev = inv_e * inv_e
    use_a = (n > 0.0) & (p_sum > 0.0)
    use_m = (nm > 0.0) & use_a
    sx, sy, sz = sa
    mx, my, mz = sm
    na = np.sqrt(sx * sx + sy * sy + sz * sz)
    inv_na = _over(1.0, na, na > 0.0) if na > 0.0 else 0.0
    inv_n = _over(1.0, n, n > 0.0) if n > 0.0 else 0.0
    num_a = _acc_noise(wq, saa, dev_a, n, inv_n, inv_na * inv_na) if use_a else 0.0
    wa = _over(1.0, num_a * inv_ev, use_a)
    nmm = np.sqrt(mx * mx + my * my + mz * mz)
    inv_nmm = _over(1.0, nmm, nmm > 0.0) if nmm > 0.0 else 0.0
    inv_nm = inv_n if nm == n else _over(1.0, nm, use_m)
    # The dip's sine and cosine from the dot and cross products of the sums (no √(1 − sin²) after the sine).
    inv_am = inv_na * inv_nmm
    cx, cy, cz = sy * mz - sz * my, sz * mx - sx * mz, sx * my - sy * mx
    sd = -(sx * mx + sy * my + sz * mz) * inv_am
    cd = np.sqrt(cx * cx + cy * cy + cz * cz) * inv_am
    _, dip_dev, series = _dip_series(sd, cd, cos_ref, sin_ref)
    fin = np.isfinite(dip_ref)
    libm = use_m & fin & (not series)
    if exact and libm:
        dip_dev = _dip_deviation(sd, cd, dip_ref, cos_ref, sin_ref)
    dip_dev = dip_dev if fin else 0.0
    # A dip off by no more than the mean up direction's own uncertainty (√R_a) says nothing about the field.
    dip_dev = max(0.0, dip_dev - 2.0 * np.sqrt(num_a) * inv_e)
    dm = wq[4] * (dev_m * inv_nm + dip_dev)
    # The unit mag directions' mean squared angle about their mean (small-angle): 2(1 − |Σu|/n).
    spread2 = max(0.0, 2.0 * (1.0 - min(nmm * inv_nm, 1.0)))
    wm = _over(1.0, (wq[0] * wq[0] + wq[1] * wq[1] * spread2 + dm * dm) * inv_ev, use_m)
    ua = (sx * inv_na if use_a else 0.0, sy * inv_na if use_a else 0.0, sz * inv_na if use_a else 0.0)
    um = (mx * inv_nmm if use_m else 0.0, my * inv_nmm if use_m else 0.0, mz * inv_nmm if use_m else 0.0)
    return wa, wm, use_a & (na > 0.0), use_m & (nmm > 0.0) & fin, ua, um, libm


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
    return _restart_bounded(wc, i_t, i_h, ua, wa, use_m, um, north, wm, _triad_prior_bound(ua, i_t, i_h))


@njit(cache=True, _nrt=False, inline="always")
def _restart_bounded(wc, i_t, i_h, ua, wa, use_m, um, north, wm, bound):
    """:func:`_restart_from_triad` given ``bound`` = :func:`_triad_prior_bound` of ``ua`` (it does not depend on δ:
    a block of rows computes it before the δ recursion, :func:`.window_recovery.window_noises_block`)."""
    d0, d1, d2 = wc[W_D], wc[W_D + 1], wc[W_D + 2]
    da, dm = _rotated(d0, d1, d2, ua, use_m, um)
    j_d = _cost(d0, d1, d2, i_t, i_h, da, wa, use_m, dm, north, wm)
    if j_d < bound:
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
        i_t, i_h = _precisions(wc)
        _solve_delta(wc, i_t, i_h, wa, wm, use_m, ua, um, (0.0, cos_ref, -sin_ref), _triad_prior_bound(ua, i_t, i_h))


@njit(cache=True, _nrt=False, inline="always")
def _precisions(wc):
    """The prior's precisions P⁻¹ (rad⁻²), tilt and heading (the cost, the bound and each step multiply by them):
    fixed while a window is open."""
    return 1.0 / max(wc[W_PT], 1e-12), 1.0 / max(wc[W_PH], 1e-12)


@njit(cache=True, _nrt=False, inline="always")
def _solve_delta(wc, i_t, i_h, wa, wm, use_m, ua, um, north, bound):
    """What of :func:`_solve` depends on δ (:func:`_noises` and the TRIAD bound ``bound`` do not): the restart from
    TRIAD and the Gauss–Newton steps from the previous δ; ``north`` = (0, cos δ_ref, −sin δ_ref)."""
    ra, rm = _restart_bounded(wc, i_t, i_h, ua, wa, use_m, um, north, wm, bound)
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
    return _apply_step(wc, _smooth_step(wc, wp, dt), wc[W_QB], wc[W_QB + 1], wc[W_QB + 2], wc[W_QB + 3])


@njit(cache=True, _nrt=False, inline="always")
def _smooth_step(wc, wp, dt):
    """The low-pass step of :func:`_apply` at this sample: ``W_FSMOOTH`` (:func:`window_fades`) after the first, else 1."""
    a = 1.0
    if wc[W_T] > 0.0 and wp[WP_SMOOTH] > 0.0 and np.isfinite(dt) and dt > 0.0:
        a = wc[W_FSMOOTH]  # 1 - exp(-2 dt/smooth), window_fades
    return a


@njit(cache=True, _nrt=False, inline="always")
def _apply_step(wc, a, bw, bx, by, bz):
    """:func:`_apply` given its low-pass step ``a`` and the sample's q_base ``b`` (a block keeps each sample's)."""
    for c in range(3):
        if a >= 1.0:
            wc[W_DS1 + c] = wc[W_D + c]
            wc[W_DS + c] = wc[W_D + c]
        else:
            wc[W_DS1 + c] += a * (wc[W_D + c] - wc[W_DS1 + c])
            wc[W_DS + c] += a * (wc[W_DS1 + c] - wc[W_DS + c])
    dw, dx, dy, dz = exp_s(wc[W_DS], wc[W_DS + 1], wc[W_DS + 2])
    ow, ox, oy, oz = mul_s(dw, dx, dy, dz, bw, bx, by, bz)
    return renormalize_s(ow, ox, oy, oz)

