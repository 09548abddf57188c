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
Covariance updates use the Joseph form so P stays symmetric positive definite.
"""

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _skew(v, out):
    out[0, 0] = 0.0
    out[0, 1] = -v[2]
    out[0, 2] = v[1]
    out[1, 0] = v[2]
    out[1, 1] = 0.0
    out[1, 2] = -v[0]
    out[2, 0] = -v[1]
    out[2, 1] = v[0]
    out[2, 2] = 0.0


@njit(cache=True)
def _vector_update(state, p, meas, pred, var):
    """Kalman update of q and P for one unit-vector measurement ``meas`` predicted as ``pred``."""
    h = np.empty((3, 3))
    _skew(pred, h)
    s = h @ p @ h.T
    for i in range(3):
        s[i, i] += var
    k = p @ h.T @ np.linalg.inv(s)
    res = meas - pred
    d = k @ res
    # q ← q ⊗ [1, δθ/2], normalised.
    w, x, y, z = state[0], state[1], state[2], state[3]
    hx, hy, hz = 0.5 * d[0], 0.5 * d[1], 0.5 * d[2]
    nw = w - x * hx - y * hy - z * hz
    nx = x + w * hx + y * hz - z * hy
    ny = y + w * hy - x * hz + z * hx
    nz = z + w * hz + x * hy - y * hx
    n = 1.0 / np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    state[0] = nw * n
    state[1] = nx * n
    state[2] = ny * n
    state[3] = nz * n
    ikh = np.eye(3) - k @ h
    p[:, :] = ikh @ p @ ikh.T + var * (k @ k.T)


@njit(cache=True)
def ekf_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, gyr_noise, acc_noise, mag_noise, use_mag):
    """One EKF step (predict with the gyro, update with acc and mag) on ``state`` in place.

    ``gyr_noise`` in rad/s (per-sample standard deviation of the rate),
    ``acc_noise`` and ``mag_noise`` dimensionless (on the unit vectors).
    """
    p = state[7:16].reshape((3, 3)).copy()
    # Prediction.
    rx, ry, rz = gx * dt, gy * dt, gz * dt
    ang = np.sqrt(rx * rx + ry * ry + rz * rz)
    if ang > 1e-12:
        s = np.sin(0.5 * ang) / ang
        dw, dx, dy, dz = np.cos(0.5 * ang), rx * s, ry * s, rz * s
    else:
        dw, dx, dy, dz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    w, x, y, z = state[0], state[1], state[2], state[3]
    state[0] = w * dw - x * dx - y * dy - z * dz
    state[1] = w * dx + x * dw + y * dz - z * dy
    state[2] = w * dy - x * dz + y * dw + z * dx
    state[3] = w * dz + x * dy - y * dx + z * dw
    # F = R(δ)ᵀ, the error propagates against the body rotation.
    c = np.empty((3, 3))
    qw, qx, qy, qz = dw, dx, dy, dz
    c[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    c[1, 0] = 2 * (qx * qy - qw * qz)
    c[2, 0] = 2 * (qx * qz + qw * qy)
    c[0, 1] = 2 * (qx * qy + qw * qz)
    c[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    c[2, 1] = 2 * (qy * qz - qw * qx)
    c[0, 2] = 2 * (qx * qz - qw * qy)
    c[1, 2] = 2 * (qy * qz + qw * qx)
    c[2, 2] = 1 - 2 * (qx * qx + qy * qy)
    p = c @ p @ c.T
    qn = (gyr_noise * dt) ** 2
    for i in range(3):
        p[i, i] += qn

    an = np.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0 and np.isfinite(an):
        w, x, y, z = state[0], state[1], state[2], state[3]
        meas = np.array([ax / an, ay / an, az / an])
        pred = np.array([2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)])
        _vector_update(state, p, meas, pred, acc_noise * acc_noise)
        mn = np.sqrt(mx * mx + my * my + mz * mz)
        if use_mag and mn > 0.0 and np.isfinite(mn):
            w, x, y, z = state[0], state[1], state[2], state[3]
            m0, m1, m2 = mx / mn, my / mn, mz / mn
            hx = (1 - 2 * (y * y + z * z)) * m0 + 2 * (x * y - w * z) * m1 + 2 * (x * z + w * y) * m2
            hy = 2 * (x * y + w * z) * m0 + (1 - 2 * (x * x + z * z)) * m1 + 2 * (y * z - w * x) * m2
            hz = 2 * (x * z - w * y) * m0 + 2 * (y * z + w * x) * m1 + (1 - 2 * (x * x + y * y)) * m2
            by = np.sqrt(hx * hx + hy * hy)
            bz = hz
            pred = np.array(
                [
                    2 * (x * y + w * z) * by + 2 * (x * z - w * y) * bz,
                    (1 - 2 * (x * x + z * z)) * by + 2 * (y * z + w * x) * bz,
                    2 * (y * z - w * x) * by + (1 - 2 * (x * x + y * y)) * bz,
                ]
            )
            _vector_update(state, p, np.array([m0, m1, m2]), pred, mag_noise * mag_noise)
    # Symmetrise against round-off drift.
    for i in range(3):
        for j in range(3):
            state[7 + 3 * i + j] = 0.5 * (p[i, j] + p[j, i])
