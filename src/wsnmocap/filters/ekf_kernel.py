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

(Joseph form, so P stays symmetric positive definite).

Implementation: the 3×3 algebra is written out on scalars and tuples, with
``S⁻¹`` from its adjugate and determinant, so a step allocates nothing and
numba compiles only scalar code: against the earlier version on numba's
small-matrix ``@`` and ``np.linalg.inv`` (benchmarks/run.py) the first compile
went from ~8.7 s to ~1.3 s and a step from ~6 µs to ~0.2 µs. The results agree
with the matrix form to round-off (tests/test_filters_ekf.py holds the two
together).

Speed (issue 15; the step is one chain of dependent operations, so its latency
is much of its cost): P, S and adj(S) are symmetric, so only their upper halves
are computed (6-tuples; ``A P Aᵀ`` as ``(A P)`` then the upper half of ``· Aᵀ``),
and a P symmetric by construction needs no symmetrising at the end. ``K`` is
``(M adj S)·(1/det S)``, so the division runs alongside the product; the norm of
``q ⊗ [1, δθ/2]`` is ``|q|·|[1, δθ/2]|``, from the inputs; multiply-adds may fuse
(``fastmath={"contract"}``; NaN/inf semantics unchanged). Exact identities: the
quaternions differ from the general 9-tuple form in the last bits (≤ 2e-15 on
tests/test_recovery_reference.py's inputs; BROAD RMSE figures within 2.2e-13 rad).
"""

import numpy as np
from numba import njit

# Multiply-adds may fuse (one rounding instead of two); NaN/inf handling unchanged.
_FAST = {"contract"}


@njit(cache=True, inline="always", fastmath=_FAST)
def _cross(a0, a1, a2, b0, b1, b2):
    """``a × b``: every product with a skew matrix ``[v×]`` below is a set of these."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, inline="always", fastmath=_FAST)
def _sandwich(a, p):
    """``A P Aᵀ`` for a row-major 3×3 9-tuple ``A`` and a symmetric 6-tuple ``P``, as a symmetric 6-tuple."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    p00, p01, p02, p11, p12, p22 = p
    # T = A P (P's lower half read from its upper half).
    t00 = a00 * p00 + a01 * p01 + a02 * p02
    t01 = a00 * p01 + a01 * p11 + a02 * p12
    t02 = a00 * p02 + a01 * p12 + a02 * p22
    t10 = a10 * p00 + a11 * p01 + a12 * p02
    t11 = a10 * p01 + a11 * p11 + a12 * p12
    t12 = a10 * p02 + a11 * p12 + a12 * p22
    t20 = a20 * p00 + a21 * p01 + a22 * p02
    t21 = a20 * p01 + a21 * p11 + a22 * p12
    t22 = a20 * p02 + a21 * p12 + a22 * p22
    # T Aᵀ, upper half only: the product is symmetric.
    return (
        t00 * a00 + t01 * a01 + t02 * a02,
        t00 * a10 + t01 * a11 + t02 * a12,
        t00 * a20 + t01 * a21 + t02 * a22,
        t10 * a10 + t11 * a11 + t12 * a12,
        t10 * a20 + t11 * a21 + t12 * a22,
        t20 * a20 + t21 * a21 + t22 * a22,
    )


@njit(cache=True, inline="always", fastmath=_FAST)
def _rotate_by_error(q, d0, d1, d2):
    """``q ⊗ [1, δθ/2]``, normalised."""
    w, x, y, z = q
    hx, hy, hz = 0.5 * d0, 0.5 * d1, 0.5 * d2
    nw = w - x * hx - y * hy - z * hz
    nx = x + w * hx + y * hz - z * hy
    ny = y + w * hy - x * hz + z * hx
    nz = z + w * hz + x * hy - y * hx
    # |q ⊗ p| = |q|·|p|: the norm comes from the inputs, alongside the product, not after it.
    n = 1.0 / np.sqrt((w * w + x * x + y * y + z * z) * (1.0 + hx * hx + hy * hy + hz * hz))
    return nw * n, nx * n, ny * n, nz * n


@njit(cache=True, inline="always", fastmath=_FAST)
def _gain(p, v0, v1, v2, var):
    """``K = M S⁻¹`` (row-major 9-tuple) for ``H = [v×]`` and ``M = P Hᵀ``, or None when S is singular.

    ``S = H P Hᵀ + r I`` is symmetric, so its upper half and its symmetric adjugate suffice.
    """
    p00, p01, p02, p11, p12, p22 = p
    # M = P Hᵀ: row i of M is v × (row i of P).
    m00, m01, m02 = _cross(v0, v1, v2, p00, p01, p02)
    m10, m11, m12 = _cross(v0, v1, v2, p01, p11, p12)
    m20, m21, m22 = _cross(v0, v1, v2, p02, p12, p22)
    # S = H M + r I: column j of H M is v × (column j of M); upper half.
    s00 = v1 * m20 - v2 * m10 + var
    s01 = v1 * m21 - v2 * m11
    s02 = v1 * m22 - v2 * m12
    s11 = v2 * m01 - v0 * m21 + var
    s12 = v2 * m02 - v0 * m22
    s22 = v0 * m12 - v1 * m02 + var
    c00 = s11 * s22 - s12 * s12
    c01 = s02 * s12 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    c11 = s00 * s22 - s02 * s02
    c12 = s01 * s02 - s00 * s12
    c22 = s00 * s11 - s01 * s01
    # S ⪰ r I, so det(S) ≥ r³ > 0 unless r³ underflows (noise settings below ~1e-100).
    det = s00 * c00 + s01 * c01 + s02 * c02
    if not det > 0.0:
        return None
    # K = (M adj S) / det: the product runs while the division is in flight.
    e = 1.0 / det
    return (
        (m00 * c00 + m01 * c01 + m02 * c02) * e, (m00 * c01 + m01 * c11 + m02 * c12) * e,
        (m00 * c02 + m01 * c12 + m02 * c22) * e,
        (m10 * c00 + m11 * c01 + m12 * c02) * e, (m10 * c01 + m11 * c11 + m12 * c12) * e,
        (m10 * c02 + m11 * c12 + m12 * c22) * e,
        (m20 * c00 + m21 * c01 + m22 * c02) * e, (m20 * c01 + m21 * c11 + m22 * c12) * e,
        (m20 * c02 + m21 * c12 + m22 * c22) * e,
    )


@njit(cache=True, inline="always", fastmath=_FAST)
def _joseph(p, k, v0, v1, v2, var):
    """``(I − K H) P (I − K H)ᵀ + r K Kᵀ`` for ``H = [v×]``, as a symmetric 6-tuple (stays positive definite)."""
    k00, k01, k02, k10, k11, k12, k20, k21, k22 = k
    # A = I − K H: row i of K H is (row i of K) × v.
    h00, h01, h02 = _cross(k00, k01, k02, v0, v1, v2)
    h10, h11, h12 = _cross(k10, k11, k12, v0, v1, v2)
    h20, h21, h22 = _cross(k20, k21, k22, v0, v1, v2)
    apa = _sandwich((1.0 - h00, -h01, -h02, -h10, 1.0 - h11, -h12, -h20, -h21, 1.0 - h22), p)
    return (
        apa[0] + var * (k00 * k00 + k01 * k01 + k02 * k02),
        apa[1] + var * (k00 * k10 + k01 * k11 + k02 * k12),
        apa[2] + var * (k00 * k20 + k01 * k21 + k02 * k22),
        apa[3] + var * (k10 * k10 + k11 * k11 + k12 * k12),
        apa[4] + var * (k10 * k20 + k11 * k21 + k12 * k22),
        apa[5] + var * (k20 * k20 + k21 * k21 + k22 * k22),
    )


@njit(cache=True, inline="always", fastmath=_FAST)
def _vector_update(q, p, m0, m1, m2, v0, v1, v2, var):
    """Kalman update of ``q`` (4-tuple) and ``P`` (symmetric 6-tuple) for the unit measurement ``m`` predicted as ``v``.

    Returns the new ``(q, P)``; both unchanged when S is singular (the noise variance
    underflowed to zero: no information to fuse, and numba would raise on the division).
    """
    k = _gain(p, v0, v1, v2, var)
    if k is None:
        return q, p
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


@njit(cache=True, inline="always", fastmath=_FAST)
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
    fpf = _sandwich(f, p)
    # Capped at π² rad²: beyond that the attitude is unknown anyway, and an
    # unbounded value would make P infinite and then NaN for good.
    qn = min((gyr_noise * dt) ** 2, np.pi * np.pi)
    return q, (fpf[0] + qn, fpf[1], fpf[2], fpf[3] + qn, fpf[4], fpf[5] + qn)


@njit(cache=True, inline="always", fastmath=_FAST)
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


@njit(cache=True, inline="always", fastmath=_FAST)
def _store(state, q, p):
    """q into state[0:4], the symmetric 6-tuple P into state[7:16] (row-major 3×3, both halves)."""
    state[0], state[1], state[2], state[3] = q
    p00, p01, p02, p11, p12, p22 = p
    state[7], state[8], state[9] = p00, p01, p02
    state[10], state[11], state[12] = p01, p11, p12
    state[13], state[14], state[15] = p02, p12, p22


@njit(cache=True, _nrt=False, fastmath=_FAST)
def ekf_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, gyr_noise, acc_noise, mag_noise, use_mag):
    """One EKF step (predict with the gyro, update with acc and mag) on ``state`` in place.

    ``state`` is the filter state vector (:mod:`.layout`): q at 0:4 (Hamilton,
    scalar first, sensor→ENU), P at 7:16 (3×3 row-major, rad², symmetric: its upper half is read). ``gyr_noise``
    in rad/s (per-sample standard deviation of the rate), ``acc_noise`` and
    ``mag_noise`` dimensionless (on the unit vectors). A NaN acc row skips both
    updates, a NaN mag row (or ``use_mag`` false) the magnetometer one. The
    gyro row must be finite and ``dt`` > 0 (callers skip other samples).
    """
    # P is stored symmetric (both halves equal), so its upper half is all of it.
    p = (state[7], state[8], state[9], state[11], state[12], state[15])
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
