"""The window's formulas on scalars that read no carry (:mod:`.window`): what one sample adds to its sums, the
dip's deviation from its reference, the bound of TRIAD's prior term.

Written without branches where a block of samples computes them in a vectorised loop
(:func:`.window_recovery._window_block`): selects between values computed either way, each the same operations
on the same values as a branch would compute where it is used, so the row-by-row step (:func:`.window.window_step`)
and the block share them, bit for bit. A division whose value a branch would not use divides by 1 instead
(:func:`_over`), so neither error model raises or checks there. Angles rad, fields µT, acc m/s².
"""

import numpy as np
from numba import njit

from ..quaternion.kernels import ARCSIN_SERIES_Y, arcsin_series_s, matvec_s


@njit(cache=True, inline="always")
def _over(x, y, ok):
    """``x / y`` where ``ok`` (else ``x / 1``): a division that cannot divide by zero where its value is not used,
    so branches become selects between values computed either way (bit for bit where ``ok``)."""
    return x / (y if ok else 1.0)


@njit(cache=True, inline="always")
def _sample_terms(g, ax, ay, az, em, mx, my, mz, bx, by, bz, g_ref, m_ref):
    """What one sample adds to the window's sums, from the sample alone: (acc usable, g·acc (3), |acc|²,
    ``| |acc|/g_ref − 1 |`` (0 without g_ref), mag usable too, its unit direction g·mag/|mag| (3),
    ``| |mag|/m_ref − 1 |`` (0 without m_ref)); ``g`` the rotation matrix of q_base (:func:`matrix_s`), ``em`` =
    g·mag, ``b`` the carried magnet's field (µT, sensor frame), taken off where that brings |mag| nearer m_ref
    (a magnet taken off since it was learned, or none at all, leaves the sample as it is; rotated,
    g·(m − b) = g·m − g·b).

    No branches: selects between values computed either way (the same operations on the same values where they
    are used), so a block of rows computes them in a loop LLVM vectorises
    (:func:`.window_recovery.window_rows_block`)."""
    an = np.sqrt(ax * ax + ay * ay + az * az)
    a_ok = np.isfinite(an) & (an > 0.0)
    # The vectors, not their directions: body acceleration integrates to a bounded change of velocity only
    # in the mean of the vectors (normalising first weighs the samples by 1/|acc| and biases the mean).
    ex, ey, ez = matvec_s(g, ax, ay, az)
    g_ok = (g_ref > 0.0) & np.isfinite(g_ref)
    dev_a = abs(_over(an, g_ref, g_ok) - 1.0) if g_ok else 0.0
    mn = np.sqrt(mx * mx + my * my + mz * mz)
    m_ok = a_ok & np.isfinite(mn) & (mn > 0.0)
    cx, cy, cz = mx - bx, my - by, mz - bz
    cn = np.sqrt(cx * cx + cy * cy + cz * cz)
    ref_ok = (m_ref > 0.0) & np.isfinite(m_ref)
    take = ref_ok & (cn > 0.0) & (abs(cn - m_ref) < abs(mn - m_ref))
    rx, ry, rz = matvec_s(g, bx, by, bz)
    e0 = em[0] - rx if take else em[0]
    e1 = em[1] - ry if take else em[1]
    e2 = em[2] - rz if take else em[2]
    mn = cn if take else mn
    inv = _over(1.0, mn, m_ok)
    dev_m = abs(_over(mn, m_ref, ref_ok) - 1.0) if ref_ok else 0.0
    return a_ok, ex, ey, ez, an * an, dev_a, m_ok, e0 * inv, e1 * inv, e2 * inv, dev_m


@njit(cache=True, inline="always")
def _dip_series(sd, cd, cos_ref, sin_ref):
    """:func:`_dip_deviation`'s series form: (sd clipped to [-1, 1], the series' value, True where it holds)."""
    c = min(1.0, max(-1.0, sd))
    cc = min(1.0, cd)
    y = abs(c * cos_ref - cc * sin_ref)
    return c, arcsin_series_s(y, y * y), (y <= ARCSIN_SERIES_Y) & (cc * cos_ref + c * sin_ref > 0.0)


@njit(cache=True, inline="always")
def _dip_deviation(sd, cd, dip_ref, cos_ref, sin_ref):
    """``|asin(sd) − dip_ref|`` (rad): ``sd`` and ``cd`` the sine and cosine (≥ 0) of the means' dip, given cos and
    sin of ``dip_ref``.

    Near the reference (the usual case) without libm's arcsin: the difference's sine
    ``sd·cos_ref − cd·sin_ref`` and :func:`~wsnmocap.quaternion.kernels.arcsin_series_s` (exact to rounding up to
    ``ARCSIN_SERIES_Y``); a difference with a negative cosine or a larger sine takes arcsin.
    """
    c, dd, series = _dip_series(sd, cd, cos_ref, sin_ref)
    return dd if series else abs(np.arcsin(c) - dip_ref)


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
    # Selects, not branches (window_noises_block computes this in a vectorised loop).
    tight = (s2 > 1e-16) & (ua[2] > -0.5)
    bound = _over((1.0 - 1e-5) * 2.0 * s2 * i_t, 1.0 + ua[2], tight) if tight else 0.5 * s2 * min(i_t, i_h)
    return bound if s2 > 1e-20 else 0.0
