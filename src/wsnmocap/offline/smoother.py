"""Offline smoothing of a recording with lost samples: two seeded passes, combined, gaps filled.

1. **Forward pass** (:func:`.seeds.seeded_pass`): the fusion filter over
   every run of usable samples, restarted at each run's first sample from
   the gyro-rotated means of the next ``window`` seconds of accelerometer
   and magnetometer samples (TRIAD), combined with the prediction across the
   gap by the gap's length. A causal filter restarts from a prediction alone
   and takes seconds to forget its error; this one starts close to the truth.
2. **Backward pass**: the same on the time-reversed recording (sample order
   reversed, gyro negated and shifted by one sample so each rate still spans
   the interval it was measured over; a reversed sample is usable when both
   original samples it draws on were received).
3. **Combination** at usable samples by confidence: the variance of a pass
   ``t`` s after its restart is modelled as ``1 + ratio·exp(−t / tau)``
   (relative units; the start of the recording counts as a gap end), and the
   output is ``SLERP(q_fwd, q_bwd, v_fwd / (v_fwd + v_bwd))``.
4. **Gap filling**: each gap is filled by :func:`.hermite.hermite_fill`
   between the combined orientations at the samples around it, with the gyro
   rates measured there. A gap at the very start or end holds the nearest
   estimate.

The filter is passed in (any :class:`~wsnmocap.filters.FusionFilter`:
Madgwick, Mahony, EKF, VQF); it is copied, never changed.
Quaternions: Hamilton, scalar first ``[w, x, y, z]``, sensor→earth (the filter's frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import quaternion as qt
from ..arrays import as_bool_mask, as_rows
from ..filters import FusionFilter
from .hermite import hermite_fill
from .seeds import seeded_pass

__all__ = ["OfflineSettings", "OfflineResult", "smooth", "time_since_gap", "reverse_inputs", "fill_gaps"]


@dataclass(frozen=True)
class OfflineSettings:
    """Restart and combination constants of :func:`smooth`.

    window : float, s
        Samples after a gap end whose rotated means seed the restart. Default 5.
    predict_time : float, s
        Gap length at which the window estimate and the prediction across the
        gap weigh the same. Default 0.1.
    tau : float, s
        How fast a pass regains confidence after its restart. Default 1.0.
    ratio : float
        Variance right after a restart relative to the converged one. Default 1.
    """

    window: float = 5.0
    predict_time: float = 0.1
    tau: float = 1.0
    ratio: float = 1.0

    def __post_init__(self):
        for name in ("window", "predict_time", "tau", "ratio"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"offline {name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class OfflineResult:
    """``q`` (N, 4) smoothed orientation; ``forward_weight`` (N,) weight of the forward pass (NaN in gaps);
    ``q_forward``, ``q_backward`` the two passes (in forward time); ``in_gap`` (N,) bool."""

    q: np.ndarray
    forward_weight: np.ndarray
    q_forward: np.ndarray
    q_backward: np.ndarray
    in_gap: np.ndarray


def time_since_gap(usable, dt) -> np.ndarray:
    """Seconds since the first usable sample after the most recent unusable run (start = a gap end); NaN where unusable."""
    n = len(usable)
    out = np.full(n, np.nan)
    t = 0.0
    fresh = True
    for k in range(n):
        if not usable[k]:
            fresh = True
            continue
        t = 0.0 if fresh else t + dt[k]
        fresh = False
        out[k] = t
    return out


def reverse_inputs(gyr, acc, mag, dt, usable):
    """The recording backwards in time: sample i of the result is sample N−1−i, with gyro −ω[N−i] and step dt[N−i].

    Returns (gyr, acc, mag, dt, usable) of the reversed recording; usable[i]
    needs both original samples N−1−i and N−i.
    """
    n = len(gyr)
    g = np.empty_like(gyr)
    d = np.empty_like(dt)
    g[1:] = -gyr[:0:-1]
    g[0] = -gyr[-1]
    d[1:] = dt[:0:-1]
    d[0] = dt[-1]
    u = usable[::-1].copy()
    u[1:] &= usable[:0:-1]
    return g, acc[::-1].copy(), mag[::-1].copy(), d, u


def fill_gaps(q, gyr, dt, usable) -> np.ndarray:
    """``q`` with every unusable run replaced by the Hermite fill between its neighbours (held at the edges)."""
    out = q.copy()
    n = len(q)
    k = 0
    while k < n:
        if usable[k]:
            k += 1
            continue
        s = k
        while k < n and not usable[k]:
            k += 1
        e = k
        if s == 0 and e == n:
            break
        if s == 0:
            out[:e] = q[e]
        elif e == n:
            out[s:] = q[s - 1]
        else:
            span = float(np.sum(dt[s:e + 1]))
            out[s:e] = hermite_fill(q[s - 1], gyr[s - 1] * span, q[e], gyr[e] * span, e - s)
    return out


def smooth(filt, gyr, acc, mag, dt, received=None, settings: OfflineSettings | None = None) -> OfflineResult:
    """Smooth a recording offline; see the module docstring.

    ``filt``: the :class:`~wsnmocap.filters.FusionFilter` both passes run
    (copied, never changed). ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT
    ``(N, 3)``; ``dt`` s, scalar or ``(N,)``; ``received`` ``(N,)`` bool
    (default all). Quaternions scalar-first sensor→``filt.frame``.
    """
    if not isinstance(filt, FusionFilter):
        raise ValueError(f"filt must be a FusionFilter (e.g. make_filter('madgwick')), got {type(filt).__name__}")
    s = settings or OfflineSettings()
    g = as_rows(gyr, "gyr")
    n = len(g)
    a = as_rows(acc, "acc", n=n)
    m = np.full((n, 3), np.nan) if mag is None else as_rows(mag, "mag", n=n)
    d = np.broadcast_to(np.asarray(dt, dtype=np.float64), (n,)).copy()
    rec = np.ones(n, dtype=bool) if received is None else as_bool_mask(received, "received", n)
    usable = rec & np.all(np.isfinite(g), axis=1) & np.isfinite(d) & (d > 0)
    q_f = seeded_pass(filt, g, a, m, d, usable, s.window, s.predict_time)
    gr, ar, mr, dr, ur = reverse_inputs(g, a, m, d, usable)
    q_b = seeded_pass(filt, gr, ar, mr, dr, ur, s.window, s.predict_time)[::-1]
    t_f = time_since_gap(usable, d)
    t_b = time_since_gap(ur, dr)[::-1]
    v_f = 1.0 + s.ratio * np.exp(-t_f / s.tau)
    v_b = 1.0 + s.ratio * np.exp(-t_b / s.tau)
    fin_f = np.isfinite(q_f[:, 0])
    fin_b = np.isfinite(q_b[:, 0])
    w_f = np.where(fin_f & fin_b, v_b / (v_f + v_b), np.where(fin_f, 1.0, 0.0))
    ok = usable & (fin_f | fin_b)
    qf = np.where(fin_f[:, None], q_f, q_b)
    qb = np.where(fin_b[:, None], q_b, q_f)
    q = np.full((n, 4), np.nan)
    q[ok] = qt.slerp(qf[ok], qb[ok], 1.0 - w_f[ok])
    q = fill_gaps(q, g, d, ok)
    return OfflineResult(q, np.where(ok, w_f, np.nan), q_f, q_b, ~ok)
