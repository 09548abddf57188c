"""Compiled update of a quaternion extended Kalman filter in the spirit of Sabatini (2006).

Multiplicative (error-state) form: the state is the quaternion q (scalar
first, sensor→ENU) and the covariance P (3×3, rad²) of a small rotation error
δθ expressed in the earth frame (ENU), ``q_true = [1, δθ/2] ⊗ q``. This keeps q
unit and P well conditioned, where Sabatini's additive 4-state form needs a
normalisation pseudo-measurement. In the earth frame the error does not turn
with the body, so the prediction needs no Jacobian, the gravity Jacobian is a
constant and the magnetometer can correct the heading alone.

* Prediction: ``q ← q ⊗ exp(ω·dt/2)`` (exact for a constant rate over dt),
  ``P ← P + (σ_g·dt)² I`` (``F = I``: isotropic gyro noise is the same in every frame).
* Accelerometer update (tilt): ``z = (R·a)_xy`` for the measured unit specific force
  ``a``, predicted 0 (gravity is ``up``), ``H = [[0, −1, 0], [1, 0, 0]]``, noise
  ``σ_a²·I₂`` (dimensionless, on the unit vector). The vertical component carries
  no first-order information (its row of ``[up×]`` is zero), so this 2-D update
  is the body-frame form's 3-D vector update in earth coordinates, in fewer operations.
* Magnetometer update (heading only, as VQF and Fusion do: a disturbed field
  cannot tilt the estimate): ``z = atan2(e_x, e_y)`` (rad), the heading of the
  horizontal part of the measured unit field ``e = R·m`` (R after the
  accelerometer's correction), predicted 0 (north), ``H = [0, 0, 1]`` (the earth
  vertical), noise ``σ_m² / (e_x² + e_y²)`` rad² (σ_m on the unit field direction,
  seen through its horizontal part: a steep field gives a poor heading). It runs
  only after an accelerometer update (a row without usable acc is a prediction only).

Each update with measurement ``z``, Jacobian ``H`` and noise ``R_n``::

    S = H P Hᵀ + R_n,   K = P Hᵀ S⁻¹,   δθ = K z,
    P ← (I − K H) P (I − K H)ᵀ + K R_n Kᵀ

and ``q ← normalise([1, δθ_mag/2] ⊗ [1, δθ_acc/2] ⊗ q)``: the two corrections
are composed first, then applied once (the same rotation as one after the other).
(Joseph form, so P stays symmetric positive definite; it is computed on its upper
half, 6-tuples, so it is symmetric by construction.)

Implementation: scalar code on tuples (a step allocates nothing; numba compiles
only scalars). Speed (issue 15: the step is a chain of dependent operations, so
its latency is much of its cost): ``exp`` of a small rotation is its Taylor
series to the rounding of float64 (no sqrt, sin, cos); the accelerometer's
correction is applied to ``e`` instead of recomputing R; the norm of the
corrected q comes from its factors, alongside the product; multiply-adds may
fuse (``fastmath={"contract"}``; NaN/inf semantics unchanged).
tests/test_filters_ekf.py holds the kernel against a plain numpy matrix form.
"""

import numpy as np
from numba import njit

from ..quaternion.kernels import SERIES_H2, cos_sinc_series_s

# Multiply-adds may fuse (one rounding instead of two); NaN/inf handling unchanged.
_FAST = {"contract"}


@njit(cache=True)
def _huge_rotation(gx, gy, gz, dt):
    """Half-angle quaternion of a rotation by ``ω·dt`` whose squared angle would overflow.

    Only a corrupt sample gets here (> 1e150 rad in one step); the point is a
    finite unit result, not a meaningful one.
    """
    big = max(abs(gx), abs(gy), abs(gz))
    ux, uy, uz = gx / big, gy / big, gz / big
    un = np.sqrt(ux * ux + uy * uy + uz * uz)
    half = 0.5 * dt * big * un
    if not np.isfinite(half):
        half = 0.0
    s = np.sin(half) / un
    return np.cos(half), ux * s, uy * s, uz * s


@njit(cache=True, inline="always", fastmath=_FAST)
def _rotation_step(gx, gy, gz, dt):
    """``exp(ω·dt/2)``: the unit quaternion of a rotation by the vector ``ω·dt``."""
    hx, hy, hz = 0.5 * gx * dt, 0.5 * gy * dt, 0.5 * gz * dt
    h2 = hx * hx + hy * hy + hz * hz
    if h2 < SERIES_H2:
        c, s = cos_sinc_series_s(h2)  # exact to rounding here
        return c, hx * s, hy * s, hz * s
    if h2 <= 1e300:
        h = np.sqrt(h2)
        s = np.sin(h) / h
        return np.cos(h), hx * s, hy * s, hz * s
    return _huge_rotation(gx, gy, gz, dt)


@njit(cache=True, inline="always", fastmath=_FAST)
def _tilt_update(p, z0, z1, var):
    """Accelerometer update: ``(δθ, P)`` for ``z = (R a)_xy``, ``H = [[0, −1, 0], [1, 0, 0]]``, noise ``var·I₂``.

    ``δθ`` is zero and P unchanged when S is singular (the variance underflowed and
    P is zero in the horizontal: nothing to fuse, and numba would raise on the division).
    """
    p00, p01, p02, p11, p12, p22 = p
    # M = P Hᵀ: its columns are −P[:, 1] and P[:, 0].
    # S = H P Hᵀ + r I = [[p11 + r, −p01], [−p01, p00 + r]].
    s00 = p11 + var
    s11 = p00 + var
    det = s00 * s11 - p01 * p01
    if not det > 0.0:
        return (0.0, 0.0, 0.0), p
    e = 1.0 / det
    # K = M S⁻¹, S⁻¹ = [[s11, p01], [p01, s00]] / det; row i of M is (−p_i1, p_i0).
    k00, k01 = (p00 * p01 - p01 * s11) * e, (p00 * s00 - p01 * p01) * e
    k10, k11 = (p01 * p01 - p11 * s11) * e, (p01 * s00 - p11 * p01) * e
    k20, k21 = (p02 * p01 - p12 * s11) * e, (p02 * s00 - p12 * p01) * e
    d = (k00 * z0 + k01 * z1, k10 * z0 + k11 * z1, k20 * z0 + k21 * z1)
    # Joseph form A P Aᵀ + r K Kᵀ, A = I − K H = [[1 − k01, k00, 0], [−k11, 1 + k10, 0], [−k21, k20, 1]]
    # (P − K Mᵀ is cheaper but can lose definiteness to rounding).
    a00, a01, a10, a11, a20, a21 = 1.0 - k01, k00, -k11, 1.0 + k10, -k21, k20
    t00, t01, t02 = a00 * p00 + a01 * p01, a00 * p01 + a01 * p11, a00 * p02 + a01 * p12
    t10, t11, t12 = a10 * p00 + a11 * p01, a10 * p01 + a11 * p11, a10 * p02 + a11 * p12
    t20, t21, t22 = a20 * p00 + a21 * p01 + p02, a20 * p01 + a21 * p11 + p12, a20 * p02 + a21 * p12 + p22
    return d, (
        t00 * a00 + t01 * a01 + var * (k00 * k00 + k01 * k01),
        t00 * a10 + t01 * a11 + var * (k00 * k10 + k01 * k11),
        t00 * a20 + t01 * a21 + t02 + var * (k00 * k20 + k01 * k21),
        t10 * a10 + t11 * a11 + var * (k10 * k10 + k11 * k11),
        t10 * a20 + t11 * a21 + t12 + var * (k10 * k20 + k11 * k21),
        t20 * a20 + t21 * a21 + t22 + var * (k20 * k20 + k21 * k21),
    )


@njit(cache=True, inline="always", fastmath=_FAST)
def _heading_update(p, psi, eh2, var):
    """Magnetometer update: ``(δθ, P)`` for the heading ``psi`` (rad), ``H = [0, 0, 1]``, noise ``var / eh2`` rad².

    ``eh2`` is the squared horizontal part of the unit field. ``δθ`` is zero and P
    unchanged when there is nothing to fuse (no horizontal field, or P zero about
    the vertical with a variance that underflowed).
    """
    p00, p01, p02, p11, p12, p22 = p
    # K = P[:, 2] / (p22 + var/eh2) = P[:, 2]·g with g = eh2 / (p22·eh2 + var).
    den = p22 * eh2 + var
    if not (eh2 > 0.0 and den > 0.0):
        return (0.0, 0.0, 0.0), p
    e = 1.0 / den
    g = eh2 * e
    k0, k1, k2 = g * p02, g * p12, g * p22
    # Joseph form (I − K Hᵀ) P (I − K Hᵀ)ᵀ + r K Kᵀ, r K Kᵀ = (var·eh2/den²)·P[:, 2] P[:, 2]ᵀ.
    rg = var * eh2 * e * e
    return (k0 * psi, k1 * psi, k2 * psi), (
        p00 - 2.0 * k0 * p02 + k0 * k0 * p22 + rg * p02 * p02,
        p01 - k0 * p12 - k1 * p02 + k0 * k1 * p22 + rg * p02 * p12,
        p02 - k0 * p22 - k2 * p02 + k0 * k2 * p22 + rg * p02 * p22,
        p11 - 2.0 * k1 * p12 + k1 * k1 * p22 + rg * p12 * p12,
        p12 - k1 * p22 - k2 * p12 + k1 * k2 * p22 + rg * p12 * p22,
        p22 - 2.0 * k2 * p22 + k2 * k2 * p22 + rg * p22 * p22,
    )


@njit(cache=True, inline="always", fastmath=_FAST)
def _corrected_heading(e0, e1, e2, v0, v1, v2):
    """Heading ``atan2(e'_x, e'_y)`` and ``|e'_xy|²`` of the unit vector ``e`` turned by the unit quaternion ``[1, v]/|[1, v]|``.

    ``(1 − |v|²) e + 2 (v·e) v + 2 v × e`` is ``e'·|[1, v]|²``: the angle needs no
    normalisation, the squared horizontal norm divides by ``|[1, v]|⁴``.
    """
    vv = v0 * v0 + v1 * v1 + v2 * v2
    ve2 = 2.0 * (v0 * e0 + v1 * e1 + v2 * e2)
    a = 1.0 - vv
    f0 = a * e0 + ve2 * v0 + 2.0 * (v1 * e2 - v2 * e1)
    f1 = a * e1 + ve2 * v1 + 2.0 * (v2 * e0 - v0 * e2)
    n2 = 1.0 + vv
    return np.arctan2(f0, f1), (f0 * f0 + f1 * f1) / (n2 * n2)


@njit(cache=True, inline="always", fastmath=_FAST)
def _store(state, q, p):
    """q into state[0:4], the symmetric 6-tuple P into state[7:16] (row-major 3×3, both halves)."""
    state[0], state[1], state[2], state[3] = q
    p00, p01, p02, p11, p12, p22 = p
    state[7], state[8], state[9] = p00, p01, p02
    state[10], state[11], state[12] = p01, p11, p12
    state[13], state[14], state[15] = p02, p12, p22


@njit(cache=True, inline="always", fastmath=_FAST)
def _correct(q, a0, a1, a2, b0, b1, b2):
    """``normalise([1, b/2] ⊗ [1, a/2] ⊗ q)``: the tilt correction ``a`` then the heading correction ``b`` (rad, earth frame)."""
    ha0, ha1, ha2 = 0.5 * a0, 0.5 * a1, 0.5 * a2
    hb0, hb1, hb2 = 0.5 * b0, 0.5 * b1, 0.5 * b2
    # c = [1, hb] ⊗ [1, ha]; |c|² = (1 + |ha|²)(1 + |hb|²).
    cw = 1.0 - (hb0 * ha0 + hb1 * ha1 + hb2 * ha2)
    cx = ha0 + hb0 + hb1 * ha2 - hb2 * ha1
    cy = ha1 + hb1 + hb2 * ha0 - hb0 * ha2
    cz = ha2 + hb2 + hb0 * ha1 - hb1 * ha0
    w, x, y, z = q
    # |c ⊗ q| = |c|·|q|: the norm comes from the factors, alongside the product, not after it.
    n = 1.0 / np.sqrt((w * w + x * x + y * y + z * z)
                      * ((1.0 + ha0 * ha0 + ha1 * ha1 + ha2 * ha2) * (1.0 + hb0 * hb0 + hb1 * hb1 + hb2 * hb2)))
    return ((cw * w - cx * x - cy * y - cz * z) * n, (cw * x + cx * w + cy * z - cz * y) * n,
            (cw * y - cx * z + cy * w + cz * x) * n, (cw * z + cx * y - cy * x + cz * w) * n)


@njit(cache=True, _nrt=False, fastmath=_FAST)
def ekf_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, gyr_noise, acc_noise, mag_noise, use_mag):
    """One EKF step (predict with the gyro, tilt update with acc, heading update with mag) on ``state`` in place.

    ``state`` is the filter state vector (:mod:`.layout`): q at 0:4 (Hamilton,
    scalar first, sensor→ENU), P at 7:16 (3×3 row-major, rad², earth-frame
    error, symmetric: its upper half is read). ``gyr_noise`` in rad/s
    (per-sample standard deviation of the rate), ``acc_noise`` and ``mag_noise``
    dimensionless (on the unit vectors). A NaN acc row skips both updates, a NaN
    mag row (or ``use_mag`` false) the magnetometer one. The gyro row must be
    finite and ``dt`` > 0 (callers skip other samples).
    """
    dw, dx, dy, dz = _rotation_step(gx, gy, gz, dt)
    w, x, y, z = state[0], state[1], state[2], state[3]
    q = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
         w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)
    # Capped at π² rad²: beyond that the attitude is unknown anyway, and an
    # unbounded value would make P infinite and then NaN for good.
    qn = min((gyr_noise * dt) ** 2, np.pi * np.pi)
    p = (state[7] + qn, state[8], state[9], state[11] + qn, state[12], state[15] + qn)
    an = np.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0 and np.isfinite(an):
        w, x, y, z = q
        # Rows 0 and 1 of R(q): the earth x, y of a body vector.
        r00, r01, r02 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)
        r10, r11, r12 = 2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)
        ia = 1.0 / an
        ux, uy, uz = ax * ia, ay * ia, az * ia
        da, p = _tilt_update(p, r00 * ux + r01 * uy + r02 * uz, r10 * ux + r11 * uy + r12 * uz, acc_noise * acc_noise)
        db = (0.0, 0.0, 0.0)
        mn = np.sqrt(mx * mx + my * my + mz * mz)
        if use_mag and mn > 0.0 and np.isfinite(mn):
            im = 1.0 / mn
            m0, m1, m2 = mx * im, my * im, mz * im
            r20, r21, r22 = 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)
            psi, eh2 = _corrected_heading(r00 * m0 + r01 * m1 + r02 * m2, r10 * m0 + r11 * m1 + r12 * m2,
                                          r20 * m0 + r21 * m1 + r22 * m2, 0.5 * da[0], 0.5 * da[1], 0.5 * da[2])
            db, p = _heading_update(p, psi, eh2, mag_noise * mag_noise)
        q = _correct(q, da[0], da[1], da[2], db[0], db[1], db[2])
    _store(state, q, p)
