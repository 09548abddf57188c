"""One compiled entry point for every filter kind.

``step_any`` lets the loss-recovery layer drive Madgwick, Mahony or the EKF
through one cacheable kernel (numba caches functions that call fixed globals,
not functions passed as arguments). Plain batch runs use :mod:`.batch`.
"""

import numpy as np
from numba import njit

from . import layout
from .ekf_kernel import ekf_update
from .madgwick_kernel import madgwick_update
from .mahony_kernel import mahony_update


@njit(cache=True, _nrt=False, inline="always")
def step_scalars(kind, state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, params):
    """:func:`step_any` on one sample given as nine scalars (gyro rad/s, acc, mag; sensor frame).

    For compiled loops that read rows of ``(N, 3)`` arrays: building a row view per
    sample costs numba's reference counting, measurable at millions of samples per second.
    Inlined into its callers (the recovery loop calls it every received sample): the call's argument copies
    and the loop's register spills around it cost hold 11.6 % (session 12, gspeed's A/B); the filter steps it
    dispatches to stay calls of their own (inlining Madgwick's, possible since its multiply-adds are explicit,
    is measured but not landed: session 14, docs/speed.md).
    """
    use_mag = params[layout.USE_MAG] != 0.0
    if kind == layout.MADGWICK:
        madgwick_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, params[0], use_mag)
    elif kind == layout.MAHONY:
        mahony_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, params[0], params[1], use_mag)
    else:
        ekf_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, params[0], params[1], params[2], use_mag)


@njit(cache=True)
def step_any(kind, state, gyr, acc, mag, dt, params):
    """Advance ``state`` by one sample for filter ``kind`` (see :mod:`layout`).

    ``gyr`` (rad/s), ``acc``, ``mag`` are 3-arrays in the sensor frame; NaN
    acc/mag fall back to the reduced update; the caller skips NaN gyro rows.
    """
    step_scalars(kind, state, gyr[0], gyr[1], gyr[2], acc[0], acc[1], acc[2], mag[0], mag[1], mag[2], dt, params)


@njit(cache=True)
def sample_usable(gyr, dt):
    """A sample can drive a filter when its gyro row is finite and its time step in (0, MAX_DT]."""
    return np.isfinite(gyr[0]) and np.isfinite(gyr[1]) and np.isfinite(gyr[2]) and dt > 0.0 and dt <= layout.MAX_DT
