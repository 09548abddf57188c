"""Turning sensors the tests share (one home for each scene): exact truth and gyro, ENU, no noise.

``tilted_rotation``: tests/test_bridge.py, test_mut_bridge_fill.py; ``smooth_turn``: test_window_constants.py,
test_evaluation_gated.py, test_hybrid_window.py.
"""

from __future__ import annotations

import numpy as np

from wsnmocap import quaternion as qt

DT = 0.02  # s, 50 Hz


def tilted_rotation(n: int, dt: float = DT):
    """``(gyr, acc, mag, q)`` of ``n`` samples: rad/s, m/s², µT, Hamilton [w, x, y, z] sensor → earth (ENU)."""
    t = np.arange(n) * dt
    w = np.column_stack([0.6 * np.sin(t), 0.4 * np.cos(0.7 * t), 0.8 * np.sin(0.3 * t)])
    q = [np.array([1.0, 0, 0, 0])]
    for k in range(1, n):
        q.append(qt.normalize(qt.multiply(q[-1], qt.from_rotvec(w[k] * dt))))
    q = np.array(q)
    acc = qt.rotate(qt.conjugate(q), np.tile([0, 0, 9.81], (n, 1)))
    mag = qt.rotate(qt.conjugate(q), np.tile([0, 20.0, -40.0], (n, 1)))
    return w, acc, mag, q


def smooth_turn(n: int, dt: float = DT):
    """``(q, gyr)`` of a smooth 3-D turn whose rotation vector wanders on three sines: truth (N, 4) Hamilton
    [w, x, y, z] sensor → earth, and the exact gyro (N, 3) rad/s that carries each sample to the next.
    """
    t = np.arange(n + 1) * dt
    rv = np.stack([0.8 * np.sin(0.7 * t), 0.5 * np.sin(1.1 * t + 1), 1.2 * np.sin(0.3 * t + 2)], axis=1)
    q = qt.from_rotvec(rv)
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q[:-1]), q[1:])) / dt
    return q[1:], gyr
