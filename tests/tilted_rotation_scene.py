"""A node turning about a tilted, slowly wandering axis, with consistent acc/mag (ENU, no noise).

Shared by tests/test_bridge.py and tests/test_mut_bridge_fill.py (one home for the scene).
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
