"""Offline smoothing of a recording with lost samples: two seeded passes, combined, gaps filled.

0. **A magnet carried with the sensor** (:mod:`.magnet`) is learned from gyro
   and mag before and after each sample and taken off the magnetometer
   samples where that brings ``|mag|`` nearer the earth's field.
1. **Forward pass** (:func:`.seeds.seeded_pass`): the fusion filter over
   every run of usable samples, restarted at each run's first sample from
   the gyro-rotated means of the next ``window`` seconds of accelerometer
   and magnetometer samples (TRIAD), combined with the prediction across the
   gap by the gap's span, the rate change across it and the window's
   length. A causal filter restarts from a prediction alone and takes
   seconds to forget its error; this one starts close to the truth.
2. **Backward pass**: the same on the time-reversed recording (sample order
   reversed, gyro negated and shifted by one sample so each rate still spans
   the interval it was measured over; a reversed sample is usable when both
   original samples it draws on were received).
3. **Combination** at usable samples: the geodesic midpoint of the two
   passes (one pass alone where the other has no estimate). Both restart
   from estimates of the same quality, so weighting them by the time since
   each restart (variance ``1 + r·exp(−t / τ)``) moved the BROAD total by
   under 0.1° for r in 0.01-3 and τ in 0.3-3 s (benchmarks/offline_cv.py);
   it was removed.
4. **Gap filling**: each gap is filled by :func:`.hermite.hermite_fill`
   between the combined orientations at the samples around it, with the gyro
   rates measured there. A gap at the very start or end holds the nearest
   estimate.

The filter is passed in (any :class:`~wsnmocap.filters.FusionFilter`:
Madgwick, Mahony, EKF, VQF); it is copied, never changed.
Quaternions: Hamilton, scalar first ``[w, x, y, z]``, sensor→earth (the filter's frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import quaternion as qt
from ..arrays import as_bool_mask, as_rows, check_real
from ..filters import FusionFilter
from .hermite import hermite_fill
from .magnet import without_carried_magnet
from .reverse import reverse_inputs
from .seeds import seeded_pass

__all__ = ["OfflineSettings", "OfflineResult", "smooth", "reverse_inputs", "fill_gaps"]


@dataclass(frozen=True)
class OfflineSettings:
    """Restart constants of :func:`smooth` (chosen by leave-one-BROAD-group-out CV, benchmarks/offline_cv.py).

    window : float, s
        Samples after a gap end whose rotated means seed the restart. Default 5.
    balance : float, rad·s
        Weight of the window estimate against the prediction across the gap:
        they weigh the same when span × (rate_floor + |Δω|) × window length
        equals it (:mod:`.seeds`). Default 0.9.
    rate_floor : float, rad/s
        The rate change assumed in a gap whose end rates agree. Default 1.
    iron_tau : float, s
        Memory of the carried magnet's field (:mod:`.magnet`); the causal
        ``window_iron_tau``, not tuned here. Default 5.
    iron_prior : float, s
        Weight of "no magnet" in that estimate, in seconds of turning
        evidence. Default 0.03 (the causal ``window_iron_prior`` is 0.1: offline
        both sides of a sample teach it, so less pull toward 0 pays).
    """

    window: float = 5.0
    balance: float = 0.9
    rate_floor: float = 1.0
    iron_tau: float = 5.0
    iron_prior: float = 0.03

    def __post_init__(self):
        for name in ("window", "balance", "rate_floor", "iron_tau", "iron_prior"):
            check_real(getattr(self, name), f"offline {name}", lo=0, lo_open=True)


@dataclass(frozen=True)
class OfflineResult:
    """``q`` (N, 4) smoothed orientation; ``forward_weight`` (N,) weight of the forward pass (0.5 where both passes
    have an estimate, 1 or 0 where one has; NaN in gaps);
    ``q_forward``, ``q_backward`` the two passes (in forward time); ``in_gap`` (N,) bool;
    ``magnet_removed`` (N,) bool: the samples whose mag the passes took without the carried magnet's field."""

    q: np.ndarray
    forward_weight: np.ndarray
    q_forward: np.ndarray
    q_backward: np.ndarray
    in_gap: np.ndarray
    magnet_removed: np.ndarray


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
    m, removed = without_carried_magnet(g, m, d, usable, s.iron_tau, s.iron_prior)
    q_f = seeded_pass(filt, g, a, m, d, usable, s.window, s.balance, s.rate_floor)
    gr, ar, mr, dr, ur = reverse_inputs(g, a, m, d, usable)
    q_b = seeded_pass(filt, gr, ar, mr, dr, ur, s.window, s.balance, s.rate_floor)[::-1]
    fin_f = np.isfinite(q_f[:, 0])
    fin_b = np.isfinite(q_b[:, 0])
    w_f = np.where(fin_f & fin_b, 0.5, np.where(fin_f, 1.0, 0.0))
    ok = usable & (fin_f | fin_b)
    qf = np.where(fin_f[:, None], q_f, q_b)
    qb = np.where(fin_b[:, None], q_b, q_f)
    q = np.full((n, 4), np.nan)
    q[ok] = qt.slerp(qf[ok], qb[ok], 1.0 - w_f[ok])
    q = fill_gaps(q, g, d, ok)
    return OfflineResult(q, np.where(ok, w_f, np.nan), q_f, q_b, ~ok, removed)
