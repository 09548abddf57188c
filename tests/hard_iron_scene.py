"""A sensor turning with a magnet carried on it: the scene the hard-iron tests share (test_hybrid_hard_iron,
test_offline_magnet). Not a test module; quaternions Hamilton, scalar first, sensor→ENU; rad/s, µT, m/s²."""

import numpy as np

from wsnmocap import frames
from wsnmocap import quaternion as qt
from wsnmocap.hybrid import hard_iron as H

DT = 0.02
NORTH = frames.magnetic_reference(np.radians(65.0), magnitude=48.0)
UP = frames.gravity_reference(g=9.81)
B = np.array([-6.0, 2.0, 40.0])  # µT in the sensor frame: a magnet about 1 cm away


def turning(n=1500, speed=3.0):
    """Orientation turning about all three axes (rates up to ~1.5·speed rad/s): truth (n, 4), exact gyro (rad/s),
    the earth field (µT) and gravity (m/s²) in the sensor frame."""
    t = np.arange(n + 1) * DT * speed
    rv = np.stack([0.9 * np.sin(0.6 * t), 0.7 * np.sin(0.9 * t + 1.0), 1.5 * np.sin(0.25 * t + 2.0)], axis=1)
    q = qt.from_rotvec(rv)
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q[:-1]), q[1:])) / DT
    q = q[1:]
    return q, gyr, qt.rotate(qt.conjugate(q), np.tile(NORTH, (n, 1))), qt.rotate(qt.conjugate(q), np.tile(UP, (n, 1)))


def fed(gyr, mag, received, tau=10.0):
    """A fresh causal hard-iron state fed one received sample at a time as the window does (a gap between received
    samples told to it): yields (k, state) after each received sample k; the state is the same array each time."""
    hc = np.zeros(H.I_SIZE)
    gap = False
    for k in range(len(gyr)):
        if not received[k]:
            gap = True
            continue
        if gap:
            H.iron_gap(hc, 0)
            gap = False
        H.iron_add(hc, 0, *gyr[k], *mag[k], DT, tau)
        yield k, hc


def learn(gyr, mag, received, tau=10.0, prior=0.1):
    """The carried field (µT) a fresh causal hard-iron state gives after each received sample (NaN before the
    first)."""
    out = np.full((len(gyr), 3), np.nan)
    for k, hc in fed(gyr, mag, received, tau):
        a = H.iron_normal(hc, 0, prior)
        out[k] = np.linalg.solve([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]], a[6:9])
    return out
