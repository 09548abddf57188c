"""The recording backwards in time, for the backward passes (:mod:`.smoother`, :mod:`.magnet`)."""

from __future__ import annotations

import numpy as np

__all__ = ["reverse_inputs"]


def reverse_inputs(gyr, acc, mag, dt, usable):
    """The recording backwards in time: sample i of the result is sample N−1−i, with gyro −ω[N−i] and step dt[N−i].

    Returns (gyr, acc, mag, dt, usable) of the reversed recording; usable[i]
    needs both original samples N−1−i and N−i.
    """
    g = np.empty_like(gyr)
    d = np.empty_like(dt)
    g[1:] = -gyr[:0:-1]
    g[0] = -gyr[-1]
    d[1:] = dt[:0:-1]
    d[0] = dt[-1]
    u = usable[::-1].copy()
    u[1:] &= usable[:0:-1]
    return g, acc[::-1].copy(), mag[::-1].copy(), d, u
