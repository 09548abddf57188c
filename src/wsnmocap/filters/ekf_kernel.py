"""Compiled update of a quaternion extended Kalman filter in the spirit of Sabatini (2006).

Multiplicative (error-state) form: the state is the quaternion q (scalar
first, sensor→ENU) and the covariance P (3×3, rad²) of a small body-frame
rotation error δθ with ``q_true = q ⊗ [1, δθ/2]``. This keeps q unit and P
well conditioned, where Sabatini's additive 4-state form needs a
normalisation pseudo-measurement.

* Prediction: ``q ← q ⊗ exp(ω·dt/2)`` (exact for a constant rate over dt),
  ``P ← F P Fᵀ + (σ_g·dt)² I`` with ``F = R(ω·dt)ᵀ``.
* Accelerometer update: measured unit specific force vs. ``Rᵀ·up``,
  Jacobian ``[h×]``, noise ``σ_a²·I`` (dimensionless, on the unit vector).
* Magnetometer update: measured unit field vs. ``Rᵀ·b`` where ``b`` puts the
  measured field's horizontal part on north (dip from the data), noise ``σ_m²·I``.
  It runs only after an accelerometer update (a row without usable acc is a
  prediction only).
Each vector update, with ``H = [h×]`` for the predicted unit vector ``h`` and
``r`` the measurement noise variance::

    S = H P Hᵀ + r I,   K = P Hᵀ S⁻¹,   δθ = K (meas − h),
    q ← normalise(q ⊗ [1, δθ/2]),   P ← (I − K H) P (I − K H)ᵀ + r K Kᵀ

(Joseph form, so P stays symmetric positive definite); P is symmetrised once
at the end of the step.

Implementation: the 3×3 algebra is written out on scalars and tuples (row-major
9-tuples), with ``S⁻¹`` from its adjugate and determinant, so a step allocates
nothing and numba compiles only scalar code: against the earlier version on
numba's small-matrix ``@`` and ``np.linalg.inv`` (benchmarks/run.py) the first
compile went from ~8.7 s to ~1.3 s and a step from ~6 µs to ~0.2 µs. The
results agree with the matrix form to round-off (tests/test_filters_ekf.py
holds the two together).
"""

import numpy as np
from numba import njit


@njit(cache=True)
def _mul(a, b):
    """``a @ b`` for row-major 3×3 9-tuples."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (
        a00 * b00 + a01 * b10 + a02 * b20,
        a00 * b01 + a01 * b11 + a02 * b21,
        a00 * b02 + a01 * b12 + a02 * b22,
        a10 * b00 + a11 * b10 + a12 * b20,
        a10 * b01 + a11 * b11 + a12 * b21,
        a10 * b02 + a11 * b12 + a12 * b22,
        a20 * b00 + a21 * b10 + a22 * b20,
        a20 * b01 + a21 * b11 + a22 * b21,
        a20 * b02 + a21 * b12 + a22 * b22,
    )


@njit(cache=True)
def _mul_t(a, b):
    """``a @ b.T`` for row-major 3×3 9-tuples."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (
        a00 * b00 + a01 * b01 + a02 * b02,
        a00 * b10 + a01 * b11 + a02 * b12,
        a00 * b20 + a01 * b21 + a02 * b22,
        a10 * b00 + a11 * b01 + a12 * b02,
        a10 * b10 + a11 * b11 + a12 * b12,
        a10 * b20 + a11 * b21 + a12 * b22,
        a20 * b00 + a21 * b01 + a22 * b02,
        a20 * b10 + a21 * b11 + a22 * b12,
        a20 * b20 + a21 * b21 + a22 * b22,
    )


@njit(cache=True)
def _vector_update(q, p, m0, m1, m2, v0, v1, v2, var):
    """Kalman update of ``q`` (4-tuple) and ``P`` (9-tuple) for the unit measurement ``m`` predicted as ``v``.

    Returns the new ``(q, P)``.
    """
    p00, p01, p02, p10, p11, p12, p20, p21, p22 = p
    # M = P Hᵀ with H = [v×]: row i of M is v × (row i of P), no multiplications by H's zeros.
    m00 = v1 * p02 - v2 * p01
    m01 = v2 * p00 - v0 * p02
    m02 = v0 * p01 - v1 * p00
    m10 = v1 * p12 - v2 * p11
    m11 = v2 * p10 - v0 * p12
    m12 = v0 * p11 - v1 * p10
    m20 = v1 * p22 - v2 * p21
    m21 = v2 * p20 - v0 * p22
    m22 = v0 * p21 - v1 * p20
    # S = H M + r I: column j of H M is v × (column j of M).
    s00 = v1 * m20 - v2 * m10 + var
    s01 = v1 * m21 - v2 * m11
    s02 = v1 * m22 - v2 * m12
    s10 = v2 * m00 - v0 * m20
    s11 = v2 * m01 - v0 * m21 + var
    s12 = v2 * m02 - v0 * m22
    s20 = v0 * m10 - v1 * m00
    s21 = v0 * m11 - v1 * m01
    s22 = v0 * m12 - v1 * m02 + var
    # S⁻¹ = adj(S) / det(S), the general (not the symmetric) adjugate, as S
    # carries P's round-off asymmetry between the two updates. S ⪰ r I, so
    # det(S) ≥ r³ > 0 unless r³ underflows (noise settings below ~1e-100).
    c00 = s11 * s22 - s12 * s21
    c01 = s02 * s21 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    c10 = s12 * s20 - s10 * s22
    c11 = s00 * s22 - s02 * s20
    c12 = s02 * s10 - s00 * s12
    c20 = s10 * s21 - s11 * s20
    c21 = s01 * s20 - s00 * s21
    c22 = s00 * s11 - s01 * s10
    det = s00 * c00 + s01 * c10 + s02 * c20
    if not det > 0.0:
        # Degenerate S (noise variance underflowed to zero): no information to fuse;
        # skip rather than divide by zero, which numba would raise.
        return q, p
    inv_det = 1.0 / det
    s_inv = (c00 * inv_det, c01 * inv_det, c02 * inv_det,
             c10 * inv_det, c11 * inv_det, c12 * inv_det,
             c20 * inv_det, c21 * inv_det, c22 * inv_det)
    k = _mul((m00, m01, m02, m10, m11, m12, m20, m21, m22), s_inv)
    k00, k01, k02, k10, k11, k12, k20, k21, k22 = k
    r0, r1, r2 = m0 - v0, m1 - v1, m2 - v2
    d0 = k00 * r0 + k01 * r1 + k02 * r2
    d1 = k10 * r0 + k11 * r1 + k12 * r2
    d2 = k20 * r0 + k21 * r1 + k22 * r2
    # q ← q ⊗ [1, δθ/2], normalised.
    w, x, y, z = q
    hx, hy, hz = 0.5 * d0, 0.5 * d1, 0.5 * d2
    nw = w - x * hx - y * hy - z * hz
    nx = x + w * hx + y * hz - z * hy
    ny = y + w * hy - x * hz + z * hx
    nz = z + w * hz + x * hy - y * hx
    n = 1.0 / np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    # A = I − K H: row i of K H is (row i of K) × v.
    a = (
        1.0 - (k01 * v2 - k02 * v1), -(k02 * v0 - k00 * v2), -(k00 * v1 - k01 * v0),
        -(k11 * v2 - k12 * v1), 1.0 - (k12 * v0 - k10 * v2), -(k10 * v1 - k11 * v0),
        -(k21 * v2 - k22 * v1), -(k22 * v0 - k20 * v2), 1.0 - (k20 * v1 - k21 * v0),
    )
    apa = _mul_t(_mul(a, p), a)
    kk = _mul_t(k, k)
    p_new = (
        apa[0] + var * kk[0], apa[1] + var * kk[1], apa[2] + var * kk[2],
        apa[3] + var * kk[3], apa[4] + var * kk[4], apa[5] + var * kk[5],
        apa[6] + var * kk[6], apa[7] + var * kk[7], apa[8] + var * kk[8],
    )
    return (nw * n, nx * n, ny * n, nz * n), p_new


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


@njit(cache=True)
def ekf_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, gyr_noise, acc_noise, mag_noise, use_mag):
    """One EKF step (predict with the gyro, update with acc and mag) on ``state`` in place.

    ``state`` is the filter state vector (:mod:`.layout`): q at 0:4 (Hamilton,
    scalar first, sensor→ENU), P at 7:16 (3×3 row-major, rad²). ``gyr_noise``
    in rad/s (per-sample standard deviation of the rate), ``acc_noise`` and
    ``mag_noise`` dimensionless (on the unit vectors). A NaN acc row skips both
    updates, a NaN mag row (or ``use_mag`` false) the magnetometer one. The
    gyro row must be finite and ``dt`` > 0 (callers skip other samples).
    """
    p = (state[7], state[8], state[9], state[10], state[11], state[12], state[13], state[14], state[15])
    # Prediction.
    rx, ry, rz = gx * dt, gy * dt, gz * dt
    ang2 = rx * rx + ry * ry + rz * rz
    if ang2 <= 1e300:
        ang = np.sqrt(ang2)
        if ang > 1e-12:
            s = np.sin(0.5 * ang) / ang
            dw, dx, dy, dz = np.cos(0.5 * ang), rx * s, ry * s, rz * s
        else:
            dw, dx, dy, dz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    else:
        dw, dx, dy, dz = _huge_rotation(gx, gy, gz, dt)
    w, x, y, z = state[0], state[1], state[2], state[3]
    q = (
        w * dw - x * dx - y * dy - z * dz,
        w * dx + x * dw + y * dz - z * dy,
        w * dy - x * dz + y * dw + z * dx,
        w * dz + x * dy - y * dx + z * dw,
    )
    # F = R(δ)ᵀ, the error propagates against the body rotation.
    f = (
        1 - 2 * (dy * dy + dz * dz), 2 * (dx * dy + dw * dz), 2 * (dx * dz - dw * dy),
        2 * (dx * dy - dw * dz), 1 - 2 * (dx * dx + dz * dz), 2 * (dy * dz + dw * dx),
        2 * (dx * dz + dw * dy), 2 * (dy * dz - dw * dx), 1 - 2 * (dx * dx + dy * dy),
    )
    fpf = _mul_t(_mul(f, p), f)
    # Capped at π² rad²: beyond that the attitude is unknown anyway, and an
    # unbounded value would make P infinite and then NaN for good.
    qn = min((gyr_noise * dt) ** 2, np.pi * np.pi)
    p = (fpf[0] + qn, fpf[1], fpf[2], fpf[3], fpf[4] + qn, fpf[5], fpf[6], fpf[7], fpf[8] + qn)

    an = np.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0 and np.isfinite(an):
        w, x, y, z = q
        q, p = _vector_update(
            q, p, ax / an, ay / an, az / an,
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
            acc_noise * acc_noise,
        )
        mn = np.sqrt(mx * mx + my * my + mz * mz)
        if use_mag and mn > 0.0 and np.isfinite(mn):
            w, x, y, z = q
            m0, m1, m2 = mx / mn, my / mn, mz / mn
            # Field in the earth frame; its horizontal part defines north.
            hx = (1 - 2 * (y * y + z * z)) * m0 + 2 * (x * y - w * z) * m1 + 2 * (x * z + w * y) * m2
            hy = 2 * (x * y + w * z) * m0 + (1 - 2 * (x * x + z * z)) * m1 + 2 * (y * z - w * x) * m2
            hz = 2 * (x * z - w * y) * m0 + 2 * (y * z + w * x) * m1 + (1 - 2 * (x * x + y * y)) * m2
            by = np.sqrt(hx * hx + hy * hy)
            bz = hz
            q, p = _vector_update(
                q, p, m0, m1, m2,
                2 * (x * y + w * z) * by + 2 * (x * z - w * y) * bz,
                (1 - 2 * (x * x + z * z)) * by + 2 * (y * z + w * x) * bz,
                2 * (y * z - w * x) * by + (1 - 2 * (x * x + y * y)) * bz,
                mag_noise * mag_noise,
            )
    state[0], state[1], state[2], state[3] = q
    # Symmetrise against round-off drift.
    p00, p01, p02, p10, p11, p12, p20, p21, p22 = p
    state[7] = p00
    state[8] = 0.5 * (p01 + p10)
    state[9] = 0.5 * (p02 + p20)
    state[10] = 0.5 * (p10 + p01)
    state[11] = p11
    state[12] = 0.5 * (p12 + p21)
    state[13] = 0.5 * (p20 + p02)
    state[14] = 0.5 * (p21 + p12)
    state[15] = p22
