"""Quaternion kernels for compiled loops: one quaternion as four scalars or a 4-array.

The numba (``cache=True``) counterparts of :mod:`wsnmocap.quaternion`'s
vectorised functions, meant to be called from inside other compiled loops
(filters, estimators, the recovery loop). Same convention: Hamilton algebra,
scalar first ``[w, x, y, z]``, ``q`` rotates sensor-frame vectors into the
earth frame. Kernels never raise: callers validate their inputs.
"""

import numpy as np
from numba import njit

# Below this arc Ω (rad) SLERP falls back to normalised lerp, whose error there is
# O(Ω³) ≈ 1e-18, while the sine ratios would divide by a vanishing sin Ω.
SLERP_NLERP_ANGLE = 1e-6

# Below this squared angle (rad²) the series of :func:`cos_sinc_series_s` (to h⁸) are exact to float64's
# rounding: the first terms left out are h¹⁰/10! ≤ 3e-17 (cos) and h¹⁰/11! (sin(h)/h).
SERIES_H2 = 0.01


@njit(cache=True, inline="always")
def cos_sinc_series_s(h2):
    """``(cos h, sin(h)/h)`` from ``h2`` = h² (rad²) by their Taylor series to h⁸, Horner in h².

    For ``h2 < SERIES_H2`` this is libm's cos and sin(h)/h to rounding, with no square root and no
    libm call (the small turns of a filter step and of ``gated``'s corrections); callers use libm beyond.
    """
    c = 1.0 + h2 * (-1.0 / 2 + h2 * (1.0 / 24 + h2 * (-1.0 / 720 + h2 * (1.0 / 40320))))
    s = 1.0 + h2 * (-1.0 / 6 + h2 * (1.0 / 120 + h2 * (-1.0 / 5040 + h2 * (1.0 / 362880))))
    return c, s


# Below this |y| the arcsine series of :func:`arcsin_series_s` (to y¹³) is exact to float64's rounding: the first
# term left out is under 1e-18 of the result at |y| = 1/16.
ARCSIN_SERIES_Y = 0.0625


@njit(cache=True, inline="always")
def arcsin_series_s(y, y2):
    """``arcsin y`` (rad) by its Taylor series to y¹³, Horner in ``y2`` = y² (given: a caller may have the square
    without the root, and the polynomial then need not wait for it). Exact to rounding for |y| <= ARCSIN_SERIES_Y."""
    return y * (1.0 + y2 * (1.0 / 6.0 + y2 * (3.0 / 40.0 + y2 * (5.0 / 112.0 + y2 * (35.0 / 1152.0
                + y2 * (63.0 / 2816.0 + y2 * (231.0 / 13312.0)))))))


@njit(cache=True, inline="always")
def mul_s(pw, px, py, pz, qw, qx, qy, qz):
    """Hamilton product of two scalar-first quaternions given as scalars; returns a 4-tuple."""
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


@njit(cache=True, inline="always")
def from_rotvec_s(rx, ry, rz):
    """Scalar-first quaternion of the rotation vector ``(rx, ry, rz)`` (rad), as a 4-tuple.

    The exact exponential map, with its first-order form below 1e-12 rad where
    sin(θ/2)/θ would divide by a vanishing θ.
    """
    ang = np.sqrt(rx * rx + ry * ry + rz * rz)
    if ang > 1e-12:
        s = np.sin(0.5 * ang) / ang
        return np.cos(0.5 * ang), rx * s, ry * s, rz * s
    return 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz


@njit(cache=True, inline="always")
def normalize_s(w, x, y, z):
    """Unit-normalise a scalar-first quaternion given as scalars; NaNs if its norm is 0."""
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0:
        return np.nan, np.nan, np.nan, np.nan
    inv = 1.0 / n
    return w * inv, x * inv, y * inv, z * inv


# Below this |n² − 1| one Newton step of 1/√n² from 1 is exact to rounding: its error (3/8)(n² − 1)² ≤ 4e-17.
RENORM_EPS = 1e-8


@njit(cache=True, inline="always")
def renormalize_s(w, x, y, z):
    """:func:`normalize_s` of a quaternion that is unit up to rounding (a product of unit quaternions), without
    a square root or a division: the factor ``(3 − n²)/2``, one Newton step of 1/√n² from 1, for
    |n² − 1| < ``RENORM_EPS``; :func:`normalize_s` beyond."""
    n2 = w * w + x * x + y * y + z * z
    if not abs(n2 - 1.0) < RENORM_EPS:
        return normalize_s(w, x, y, z)
    f = 1.5 - 0.5 * n2
    return w * f, x * f, y * f, z * f


@njit(cache=True, inline="always")
def rotate_s(w, x, y, z, vx, vy, vz):
    """Rotate vector ``v`` by the unit scalar-first quaternion ``q``: ``q ⊗ v ⊗ q*``."""
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


@njit(cache=True, inline="always")
def matrix_s(w, x, y, z):
    """The rotation matrix of the unit scalar-first quaternion ``q`` (``v_e = R·v_s``), row-major, as a 9-tuple.

    Where one orientation rotates several vectors, building R once and :func:`matvec_s` each costs fewer
    operations than :func:`rotate_s` each (equal to rounding).
    """
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


@njit(cache=True, inline="always")
def matvec_s(r, vx, vy, vz):
    """``R·v`` for a row-major 9-tuple ``r`` (:func:`matrix_s`), as a 3-tuple."""
    return (r[0] * vx + r[1] * vy + r[2] * vz, r[3] * vx + r[4] * vy + r[5] * vz, r[6] * vx + r[7] * vy + r[8] * vz)


@njit(cache=True)
def slerp_s(q0, q1, mu, out):
    """SLERP of two unit scalar-first 4-arrays into ``out``; ``mu`` must be in [0, 1].

    Same rules as :func:`slerp` (shortest arc, nlerp for nearly equal inputs,
    exact endpoints). The caller validates ``mu``; kernels never raise.
    """
    if mu <= 0.0:
        for k in range(4):
            out[k] = q0[k]
        return
    if mu >= 1.0:
        for k in range(4):
            out[k] = q1[k]
        return
    dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    sign = 1.0
    if dot < 0.0:
        sign = -1.0
    dm = 0.0
    dp = 0.0
    for k in range(4):
        a = q0[k] - sign * q1[k]
        b = q0[k] + sign * q1[k]
        dm += a * a
        dp += b * b
    omega = 2.0 * np.arctan2(np.sqrt(dm), np.sqrt(dp))
    if omega < SLERP_NLERP_ANGLE:
        w0 = 1.0 - mu
        w1 = mu * sign
        n = 0.0
        for k in range(4):
            out[k] = w0 * q0[k] + w1 * q1[k]
            n += out[k] * out[k]
        n = np.sqrt(n)
        for k in range(4):
            out[k] /= n
        return
    so = np.sin(omega)
    w0 = np.sin((1.0 - mu) * omega) / so
    w1 = np.sin(mu * omega) / so * sign
    for k in range(4):
        out[k] = w0 * q0[k] + w1 * q1[k]
