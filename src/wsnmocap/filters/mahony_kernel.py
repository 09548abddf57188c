"""Compiled update of Mahony's explicit complementary filter (Mahony, Hamel, Pflimlin 2008).

Correction ``e = â × v̂ + m̂ × ŵ`` (measured × estimated directions in the
sensor frame), proportional gain Kp on e, integral gain Ki building the gyro
bias estimate ``b̂ = -∫ Ki·e dt``. The magnetic reference is the measured field
rotated to the earth frame with its horizontal part put on north, so the
magnetometer acts on heading and the accelerometer on inclination.
"""

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _gravity_error(w, x, y, z, ax, ay, az):
    """â × v̂ for the unit specific force â and v̂ = Rᵀ e_z, the up direction seen from the sensor."""
    vx = 2.0 * (x * z - w * y)
    vy = 2.0 * (y * z + w * x)
    vz = 1.0 - 2.0 * (x * x + y * y)
    return ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx


@njit(cache=True, inline="always")
def _field_error(w, x, y, z, mx, my, mz):
    """m̂ × ŵ for the unit field m̂ and ŵ = Rᵀ b, b the measured field with its horizontal part on north."""
    # h = R m (earth frame), b = [0, √(hx²+hy²), hz] (ENU: north is y).
    hx = (1 - 2 * (y * y + z * z)) * mx + 2 * (x * y - w * z) * my + 2 * (x * z + w * y) * mz
    hy = 2 * (x * y + w * z) * mx + (1 - 2 * (x * x + z * z)) * my + 2 * (y * z - w * x) * mz
    hz = 2 * (x * z - w * y) * mx + 2 * (y * z + w * x) * my + (1 - 2 * (x * x + y * y)) * mz
    by = np.sqrt(hx * hx + hy * hy)
    bz = hz
    wx = 2 * (x * y + w * z) * by + 2 * (x * z - w * y) * bz
    wy = (1 - 2 * (x * x + z * z)) * by + 2 * (y * z + w * x) * bz
    wz = 2 * (y * z - w * x) * by + (1 - 2 * (x * x + y * y)) * bz
    return my * wz - mz * wy, mz * wx - mx * wz, mx * wy - my * wx


@njit(cache=True)
def mahony_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, kp, ki, use_mag):
    """One Mahony step on ``state`` (q = state[0:4] scalar-first sensor→ENU, bias = state[4:7] rad/s)."""
    w = state[0]
    x = state[1]
    y = state[2]
    z = state[3]
    ex = 0.0
    ey = 0.0
    ez = 0.0
    an = np.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0 and np.isfinite(an):
        ex, ey, ez = _gravity_error(w, x, y, z, ax / an, ay / an, az / an)
        mn = np.sqrt(mx * mx + my * my + mz * mz)
        if use_mag and mn > 0.0 and np.isfinite(mn):
            fx, fy, fz = _field_error(w, x, y, z, mx / mn, my / mn, mz / mn)
            ex += fx
            ey += fy
            ez += fz
    bx = state[4]
    by_ = state[5]
    bz_ = state[6]
    if ki > 0.0:
        bx -= ki * ex * dt
        by_ -= ki * ey * dt
        bz_ -= ki * ez * dt
    ox = gx - bx + kp * ex
    oy = gy - by_ + kp * ey
    oz = gz - bz_ + kp * ez
    hdt = 0.5 * dt
    nw = w + hdt * (-x * ox - y * oy - z * oz)
    nx = x + hdt * (w * ox + y * oz - z * oy)
    ny = y + hdt * (w * oy - x * oz + z * ox)
    nz = z + hdt * (w * oz + x * oy - y * ox)
    n2 = nw * nw + nx * nx + ny * ny + nz * nz
    if not (n2 > 0.0 and np.isfinite(n2)):
        # An absurd gyro value overflowed the step: keep the last good state.
        return
    n = 1.0 / np.sqrt(n2)
    state[4] = bx
    state[5] = by_
    state[6] = bz_
    state[0] = nw * n
    state[1] = nx * n
    state[2] = ny * n
    state[3] = nz * n
