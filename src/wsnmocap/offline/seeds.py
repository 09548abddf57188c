"""Seeded passes: one fusion filter re-started at every gap end from an estimate that uses the samples after it.

A causal filter that comes out of a gap starts from a prediction and needs
seconds to forget its error (Madgwick's correction is rate-limited by β).
Offline the samples *after* the gap end are known too, so the restart can
use them:

* :func:`window_seed`: the orientation at a run's first sample from the
  means of the accelerometer and magnetometer samples of the next ``window``
  seconds, each rotated into the first sample's frame with the gyro (body
  acceleration integrates to a bounded change of velocity, so its share of
  the mean falls as 1/T), then TRIAD on the two means;
* :func:`seeded_pass`: the filter run over each run of usable samples from a
  seed that is the window estimate combined with the prediction across the
  gap (the previous run's last orientation turned by the mean of the rates
  at both ends). The prediction's error grows with the gap's span T and with
  how much the rate changed across it (``|Δω|``, plus ``rate_floor`` for the
  motion the end rates do not show); the window estimate's falls with its
  length L (body acceleration averages out as 1/L). The window's share is
  ``x / (x + balance²)`` with ``x = (T·(rate_floor + |Δω|)·L)²``, so after a
  short, steady gap a run of one packet keeps the prediction, a long run
  takes its own estimate.

Quaternions: Hamilton, scalar first ``[w, x, y, z]``, sensor→earth (the
filter's frame).
"""

from __future__ import annotations

import copy

import numpy as np
from numba import njit

from .. import quaternion as qt
from ..estimators import triad
from ..quaternion.kernels import from_rotvec_s, mul_s, normalize_s, rotate_s

__all__ = ["usable_runs", "window_seed", "seeded_pass"]


def usable_runs(usable) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the half-open index ranges of consecutive True values of ``usable``."""
    u = np.concatenate(([False], np.asarray(usable, dtype=bool), [False]))
    edges = np.flatnonzero(u[1:] != u[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2])]


@njit(cache=True)
def _rotated_means(gyr, acc, mag, dt):
    """Means of acc and mag rotated into the frame of sample 0 (gyr[k] spans k−1 → k), over rows with both finite."""
    w, x, y, z = 1.0, 0.0, 0.0, 0.0
    sa = np.zeros(3)
    sm = np.zeros(3)
    cnt = 0
    for k in range(gyr.shape[0]):
        if k > 0:
            bw, bx, by, bz = from_rotvec_s(gyr[k, 0] * dt[k], gyr[k, 1] * dt[k], gyr[k, 2] * dt[k])
            w, x, y, z = mul_s(w, x, y, z, bw, bx, by, bz)
            w, x, y, z = normalize_s(w, x, y, z)
        if not (np.all(np.isfinite(acc[k])) and np.all(np.isfinite(mag[k]))):
            continue
        ax, ay, az = rotate_s(w, x, y, z, acc[k, 0], acc[k, 1], acc[k, 2])
        mx, my, mz = rotate_s(w, x, y, z, mag[k, 0], mag[k, 1], mag[k, 2])
        sa[0] += ax
        sa[1] += ay
        sa[2] += az
        sm[0] += mx
        sm[1] += my
        sm[2] += mz
        cnt += 1
    return sa / max(cnt, 1), sm / max(cnt, 1), cnt


def window_seed(gyr, acc, mag, dt, frame: str = "ENU") -> np.ndarray:
    """Orientation (4,) at sample 0 of a gapless stretch from its gyro-rotated acc/mag means; NaN if unknown.

    ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT ``(n, 3)``, ``dt`` ``(n,)`` s
    (``gyr[k]`` spans sample k−1 → k). Scalar-first sensor→``frame``.
    """
    va, vm, cnt = _rotated_means(np.ascontiguousarray(gyr, dtype=np.float64), np.ascontiguousarray(acc, dtype=np.float64),
                                 np.ascontiguousarray(mag, dtype=np.float64), np.ascontiguousarray(dt, dtype=np.float64))
    if cnt == 0:
        return np.full(4, np.nan)
    return triad(va, vm, frame=frame)


def _predicted(q_prev, w_prev, w_next, span: float) -> np.ndarray:
    """The orientation ``span`` s after ``q_prev``, turning at the mean of the two end rates (rad/s, body)."""
    w = 0.5 * (np.where(np.isfinite(w_prev), w_prev, 0.0) + np.where(np.isfinite(w_next), w_next, 0.0))
    return qt.normalize(qt.multiply(q_prev, qt.from_rotvec(w * span)))


def _seed(q_window, q_pred, span: float, length: float, rate_change: float, balance: float, rate_floor: float):
    """Window estimate (over ``length`` s) and prediction (across ``span`` s, the rate changing by ``rate_change``
    rad/s) combined; either may be NaN, then the other."""
    if not np.all(np.isfinite(q_pred)):
        return q_window
    if not np.all(np.isfinite(q_window)):
        return q_pred
    x = (span * (rate_floor + rate_change) * length) ** 2
    share = x / (x + balance**2)
    return qt.slerp(qt.canonical(q_pred), qt.canonical(q_window), share)


def seeded_pass(filt, gyr, acc, mag, dt, usable, window: float, balance: float, rate_floor: float) -> np.ndarray:
    """One fusion filter over every run of usable samples, restarted at each run's first sample; (N, 4), NaN elsewhere.

    ``filt``: a :class:`~wsnmocap.filters.FusionFilter`, copied (never
    changed). Up to ``window`` s of samples feed :func:`window_seed`;
    ``balance`` (rad·s) and ``rate_floor`` (rad/s) weigh it against the
    prediction across the gap (module docstring). A filter without magnetometer
    gets no window estimate: the prediction restarts it (the first run
    initialises it as the filter does). Scalar-first sensor→``filt.frame``.
    """
    f = copy.deepcopy(filt)
    f.reset()
    n = len(gyr)
    out = np.full((n, 4), np.nan)
    prev = -1
    for s, e in usable_runs(usable):
        q_w = np.full(4, np.nan)
        hi = s + 1 + int(np.searchsorted(np.cumsum(dt[s + 1:e]), window, side="right"))
        if f.use_mag:
            q_w = window_seed(gyr[s:hi], acc[s:hi], mag[s:hi], dt[s:hi], f.frame)
        if prev >= 0 and np.all(np.isfinite(out[prev])):
            span = float(np.sum(dt[prev + 1:s + 1]))
            q_p = _predicted(out[prev], gyr[prev], gyr[s], span)
            change = float(np.linalg.norm(np.nan_to_num(gyr[s] - gyr[prev])))
            q0 = _seed(q_w, q_p, span, float(np.sum(dt[s:hi])), change, balance, rate_floor)
        else:
            q0 = q_w
        if np.all(np.isfinite(q0)):
            f.q = q0
            out[s] = f.q
            start = s + 1
        else:
            start = s  # nothing to seed from: the filter initialises itself (or stays NaN)
        if e > start:
            out[start:e] = f.run(gyr[start:e], acc[start:e], mag[start:e], dt=dt[start:e]).q
        prev = e - 1
    return out
