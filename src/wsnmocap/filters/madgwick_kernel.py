"""Compiled update of Madgwick's gradient-descent filter (MARG and IMU).

Equations are those of the paper (Madgwick, Harrison, Vaidyanathan 2011,
eqs. 25-34 of the 2010 report), not of the widely copied C code: the C code's
``_2bx = sqrt(hx*hx + hy*hy)`` is bx, not 2·bx, so its magnetic reference is
half the size the paper prescribes. Here ``bx = sqrt(hx² + hy²)``, ``bz = hz``.

The paper's earth frame has x towards magnetic north and z up (NWU). The
filter's public state is ENU; the gradient step is computed on the NWU form
``q_nwu = r ⊗ q`` and rotated back (``r`` is a constant 90° turn about z),
which is exactly equivalent because the objective is frame-equivariant.
"""

import numpy as np
from numba import njit

from ..quaternion import mul_s

# r = frames.frame_rotation("ENU", "NWU") = -90° about z: x_nwu = y_enu, y_nwu = -x_enu.
_RW = np.sqrt(0.5)
_RZ = -np.sqrt(0.5)


@njit(cache=True)
def madgwick_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, beta, use_mag):
    """One Madgwick step on ``state[0:4]`` (scalar-first sensor→ENU quaternion), in place.

    gyro in rad/s (sensor frame), acc and mag in any unit (normalised here),
    ``dt`` in s, ``beta`` in rad/s. An accelerometer row of zero norm or NaN
    gives a gyro-only step; a magnetometer row of zero norm or NaN (or
    ``use_mag`` false) gives the IMU update.
    """
    w0 = state[0]
    w1 = state[1]
    w2 = state[2]
    w3 = state[3]
    # Rate of change from the gyroscope: q̇ = ½ q ⊗ [0, ω].
    qd0 = 0.5 * (-w1 * gx - w2 * gy - w3 * gz)
    qd1 = 0.5 * (w0 * gx + w2 * gz - w3 * gy)
    qd2 = 0.5 * (w0 * gy - w1 * gz + w3 * gx)
    qd3 = 0.5 * (w0 * gz + w1 * gy - w2 * gx)

    an = np.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0 and np.isfinite(an):
        ax /= an
        ay /= an
        az /= an
        # NWU form of the state: q1..q4 in the paper's notation.
        q1, q2, q3, q4 = mul_s(_RW, 0.0, 0.0, _RZ, w0, w1, w2, w3)
        # Gravity objective f_g and J_gᵀ f_g (paper eqs. 25-26).
        f1 = 2.0 * (q2 * q4 - q1 * q3) - ax
        f2 = 2.0 * (q1 * q2 + q3 * q4) - ay
        f3 = 2.0 * (0.5 - q2 * q2 - q3 * q3) - az
        s1 = -2.0 * q3 * f1 + 2.0 * q2 * f2
        s2 = 2.0 * q4 * f1 + 2.0 * q1 * f2 - 4.0 * q2 * f3
        s3 = -2.0 * q1 * f1 + 2.0 * q4 * f2 - 4.0 * q3 * f3
        s4 = 2.0 * q2 * f1 + 2.0 * q3 * f2
        mn = np.sqrt(mx * mx + my * my + mz * mz)
        if use_mag and mn > 0.0 and np.isfinite(mn):
            mx /= mn
            my /= mn
            mz /= mn
            # Earth-frame field h = q ⊗ m ⊗ q* (NWU); reference b = [√(hx²+hy²), 0, hz].
            tx = 2.0 * (q3 * mz - q4 * my)
            ty = 2.0 * (q4 * mx - q2 * mz)
            tz = 2.0 * (q2 * my - q3 * mx)
            hx = mx + q1 * tx + (q3 * tz - q4 * ty)
            hy = my + q1 * ty + (q4 * tx - q2 * tz)
            hz = mz + q1 * tz + (q2 * ty - q3 * tx)
            bx = np.sqrt(hx * hx + hy * hy)
            bz = hz
            # Magnetic objective f_b and J_bᵀ f_b (paper eqs. 29-30).
            e1 = 2.0 * bx * (0.5 - q3 * q3 - q4 * q4) + 2.0 * bz * (q2 * q4 - q1 * q3) - mx
            e2 = 2.0 * bx * (q2 * q3 - q1 * q4) + 2.0 * bz * (q1 * q2 + q3 * q4) - my
            e3 = 2.0 * bx * (q1 * q3 + q2 * q4) + 2.0 * bz * (0.5 - q2 * q2 - q3 * q3) - mz
            s1 += -2.0 * bz * q3 * e1 + (-2.0 * bx * q4 + 2.0 * bz * q2) * e2 + 2.0 * bx * q3 * e3
            s2 += 2.0 * bz * q4 * e1 + (2.0 * bx * q3 + 2.0 * bz * q1) * e2 + (2.0 * bx * q4 - 4.0 * bz * q2) * e3
            s3 += (-4.0 * bx * q3 - 2.0 * bz * q1) * e1 + (2.0 * bx * q2 + 2.0 * bz * q4) * e2 + (2.0 * bx * q1 - 4.0 * bz * q3) * e3
            s4 += (-4.0 * bx * q4 + 2.0 * bz * q2) * e1 + (-2.0 * bx * q1 + 2.0 * bz * q3) * e2 + 2.0 * bx * q2 * e3
        sn = np.sqrt(s1 * s1 + s2 * s2 + s3 * s3 + s4 * s4)
        if sn > 0.0:
            s1 /= sn
            s2 /= sn
            s3 /= sn
            s4 /= sn
            # Back to the ENU form: r* ⊗ ∇f.
            e0, ex, ey, ez = mul_s(_RW, 0.0, 0.0, -_RZ, s1, s2, s3, s4)
            qd0 -= beta * e0
            qd1 -= beta * ex
            qd2 -= beta * ey
            qd3 -= beta * ez
    w0 += qd0 * dt
    w1 += qd1 * dt
    w2 += qd2 * dt
    w3 += qd3 * dt
    n2 = w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3
    if not (n2 > 0.0 and np.isfinite(n2)):
        # An absurd gyro value overflowed the step: keep the last good state.
        return
    n = 1.0 / np.sqrt(n2)
    state[0] = w0 * n
    state[1] = w1 * n
    state[2] = w2 * n
    state[3] = w3 * n
