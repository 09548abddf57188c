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


@njit(cache=True, inline="always")
def _transpose(b):
    """``b.T`` for a row-major 3×3 9-tuple."""
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (b00, b10, b20, b01, b11, b21, b02, b12, b22)


@njit(cache=True)
def _mul_t(a, b):
    """``a @ b.T`` for row-major 3×3 9-tuples (the same products and sums as :func:`_mul`)."""
    return _mul(a, _transpose(b))


@njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    """``a × b``: every product with a skew matrix ``[v×]`` below is a set of these."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, inline="always")
def _gain_terms(p, v0, v1, v2, var):
    """``M = P Hᵀ`` and ``S = H P Hᵀ + r I`` for ``H = [v×]``, both as row-major 9-tuples."""
    p00, p01, p02, p10, p11, p12, p20, p21, p22 = p
    # M = P Hᵀ: row i of M is v × (row i of P), no multiplications by H's zeros.
    m00, m01, m02 = _cross(v0, v1, v2, p00, p01, p02)
    m10, m11, m12 = _cross(v0, v1, v2, p10, p11, p12)
    m20, m21, m22 = _cross(v0, v1, v2, p20, p21, p22)
    # S = H M + r I: column j of H M is v × (column j of M).
    s00, s10, s20 = _cross(v0, v1, v2, m00, m10, m20)
    s01, s11, s21 = _cross(v0, v1, v2, m01, m11, m21)
    s02, s12, s22 = _cross(v0, v1, v2, m02, m12, m22)
    return ((m00, m01, m02, m10, m11, m12, m20, m21, m22),
            (s00 + var, s01, s02, s10, s11 + var, s12, s20, s21, s22 + var))


@njit(cache=True, inline="always")
def _adjugate(s):
    """``(adj(S), det(S))`` of a row-major 3×3 9-tuple (the general, not the symmetric, adjugate).

    Column j of adj(S) is the cross product of the two rows of S other than j.
    """
    s00, s01, s02, s10, s11, s12, s20, s21, s22 = s
    c00, c10, c20 = _cross(s10, s11, s12, s20, s21, s22)
    c01, c11, c21 = _cross(s20, s21, s22, s00, s01, s02)
    c02, c12, c22 = _cross(s00, s01, s02, s10, s11, s12)
    det = s00 * c00 + s01 * c10 + s02 * c20
    return (c00, c01, c02, c10, c11, c12, c20, c21, c22), det


@njit(cache=True, inline="always")
def _rotate_by_error(q, d0, d1, d2):
    """``q ⊗ [1, δθ/2]``, normalised."""
    w, x, y, z = q
    hx, hy, hz = 0.5 * d0, 0.5 * d1, 0.5 * d2
    nw = w - x * hx - y * hy - z * hz
    nx = x + w * hx + y * hz - z * hy
    ny = y + w * hy - x * hz + z * hx
    nz = z + w * hz + x * hy - y * hx
    n = 1.0 / np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return nw * n, nx * n, ny * n, nz * n


@njit(cache=True, inline="always")
def _joseph(p, k, v0, v1, v2, var):
    """``(I − K H) P (I − K H)ᵀ + r K Kᵀ`` for ``H = [v×]`` (stays symmetric positive definite)."""
    k00, k01, k02, k10, k11, k12, k20, k21, k22 = k
    # A = I − K H: row i of K H is (row i of K) × v.
    h00, h01, h02 = _cross(k00, k01, k02, v0, v1, v2)
    h10, h11, h12 = _cross(k10, k11, k12, v0, v1, v2)
    h20, h21, h22 = _cross(k20, k21, k22, v0, v1, v2)
    a = (1.0 - h00, -h01, -h02, -h10, 1.0 - h11, -h12, -h20, -h21, 1.0 - h22)
    apa = _mul_t(_mul(a, p), a)
    kk = _mul_t(k, k)
    return (
        apa[0] + var * kk[0], apa[1] + var * kk[1], apa[2] + var * kk[2],
        apa[3] + var * kk[3], apa[4] + var * kk[4], apa[5] + var * kk[5],
        apa[6] + var * kk[6], apa[7] + var * kk[7], apa[8] + var * kk[8],
    )


@njit(cache=True, inline="always")
def _vector_update(q, p, m0, m1, m2, v0, v1, v2, var):
    """Kalman update of ``q`` (4-tuple) and ``P`` (9-tuple) for the unit measurement ``m`` predicted as ``v``.

    Returns the new ``(q, P)``.
    """
    m, s = _gain_terms(p, v0, v1, v2, var)
    # S⁻¹ = adj(S) / det(S), the general adjugate, as S carries P's round-off
    # asymmetry between the two updates. S ⪰ r I, so det(S) ≥ r³ > 0 unless r³
    # underflows (noise settings below ~1e-100).
    c, det = _adjugate(s)
    if not det > 0.0:
        # Degenerate S (noise variance underflowed to zero): no information to fuse;
        # skip rather than divide by zero, which numba would raise.
        return q, p
    inv_det = 1.0 / det
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = c
    s_inv = (c00 * inv_det, c01 * inv_det, c02 * inv_det,
             c10 * inv_det, c11 * inv_det, c12 * inv_det,
             c20 * inv_det, c21 * inv_det, c22 * inv_det)
    k = _mul(m, s_inv)
    k00, k01, k02, k10, k11, k12, k20, k21, k22 = k
    r0, r1, r2 = m0 - v0, m1 - v1, m2 - v2
    d0 = k00 * r0 + k01 * r1 + k02 * r2
    d1 = k10 * r0 + k11 * r1 + k12 * r2
    d2 = k20 * r0 + k21 * r1 + k22 * r2
    return _rotate_by_error(q, d0, d1, d2), _joseph(p, k, v0, v1, v2, var)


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


@njit(cache=True, inline="always")
def _predict(state, p, gx, gy, gz, dt, gyr_noise):
    """``(q ⊗ exp(ω·dt/2), F P Fᵀ + (σ_g·dt)² I)`` from the state's q and ``p``, with ``F = R(ω·dt)ᵀ``."""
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
    return q, (fpf[0] + qn, fpf[1], fpf[2], fpf[3], fpf[4] + qn, fpf[5], fpf[6], fpf[7], fpf[8] + qn)


@njit(cache=True, inline="always")
def _field_direction(q, m0, m1, m2):
    """``Rᵀ b``: the unit field ``m`` predicted from ``q``, ``b`` its earth-frame value with the horizontal part on north."""
    w, x, y, z = q
    hx = (1 - 2 * (y * y + z * z)) * m0 + 2 * (x * y - w * z) * m1 + 2 * (x * z + w * y) * m2
    hy = 2 * (x * y + w * z) * m0 + (1 - 2 * (x * x + z * z)) * m1 + 2 * (y * z - w * x) * m2
    hz = 2 * (x * z - w * y) * m0 + 2 * (y * z + w * x) * m1 + (1 - 2 * (x * x + y * y)) * m2
    by = np.sqrt(hx * hx + hy * hy)
    bz = hz
    return (2 * (x * y + w * z) * by + 2 * (x * z - w * y) * bz,
            (1 - 2 * (x * x + z * z)) * by + 2 * (y * z + w * x) * bz,
            2 * (y * z - w * x) * by + (1 - 2 * (x * x + y * y)) * bz)


@njit(cache=True, inline="always")
def _store(state, q, p):
    """q into state[0:4], P symmetrised (against round-off drift) into state[7:16]."""
    state[0], state[1], state[2], state[3] = q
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
    q, p = _predict(state, p, gx, gy, gz, dt, gyr_noise)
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
            m0, m1, m2 = mx / mn, my / mn, mz / mn
            v0, v1, v2 = _field_direction(q, m0, m1, m2)
            q, p = _vector_update(q, p, m0, m1, m2, v0, v1, v2, mag_noise * mag_noise)
    _store(state, q, p)
