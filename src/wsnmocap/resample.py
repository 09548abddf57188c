"""Resampling of IMU recordings to another rate (e.g. BROAD's 285.714 Hz to a WSN node's 50 Hz).

:func:`resample_trial` works on any trial-like dataclass with the attribute
names of :class:`~wsnmocap.io.BroadTrial` / :class:`~wsnmocap.io.ImuRecording`
and returns the same type. Offline evaluation may look ahead, so the filters
here are non-causal.

Definitions
-----------
New sample times
    ``t_k = t_first + k / rate`` for every integer ``k`` whose gyroscope
    interval ``(t_k - 1/rate, t_k]`` lies inside the recorded span and with
    ``t_k <= t_last``; when downsampling the first new sample is therefore at
    ``t_first + 1/rate``. For a ``BroadTrial`` (whose ``time`` is implied as
    ``arange(N) / rate``) the new trial's ``time`` starts at 0 again, one new
    period earlier than the true sample times; an ``ImuRecording`` carries the
    true times in ``t``.
Gyroscope
    Sample ``i`` of a recording is read as the constant body rate over the
    interval ``(t_{i-1}, t_i]`` (the first sample over one period before
    ``t_0``), which is how the fusion filters integrate it. New sample ``k``
    is the constant body rate that reproduces, over ``(t_k - T, t_k]``
    (``T = 1/rate``), the rotation the original samples integrate to on that
    interval, partial intervals included: ``rotvec(Δq_k) / T``. That is the
    mean rate when the rotation axis is fixed, and exact for any motion (no
    coning error), so integrating the new samples gives the same orientation
    at every new sample time. A NaN gyroscope sample makes every new sample
    whose interval overlaps it NaN.
Accelerometer and magnetometer
    Low-passed with a zero-phase Butterworth filter (order ``order``, applied
    forwards and backwards, so the magnitude response is squared: −6 dB at the
    cutoff) at ``cutoff × rate`` Hz (default 0.4, i.e. 20 Hz for 50 Hz, below
    the new Nyquist frequency), then linearly interpolated at the new times.
    No filter is applied when the cutoff is at or above the old Nyquist
    frequency (upsampling). NaN rows are bridged by linear interpolation for
    the filter and NaN again in any new sample they contribute to.
Ground truth
    ``quat_ref`` (scalar first ``[w, x, y, z]``, sensor to ENU) by SLERP
    between the two neighbouring samples, ``pos`` linearly; a new sample is
    NaN when a neighbour it draws weight from is NaN.
Movement mask
    A new sample counts when every original sample it draws weight from
    counts (both neighbours, or the one it coincides with).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

from . import quaternion as qt
from .arrays import check_int

__all__ = [
    "resample_trial",
    "new_sample_times",
    "resample_gyro",
    "lowpass_interp",
    "slerp_at",
    "DEFAULT_CUTOFF",
    "DEFAULT_ORDER",
]

#: Anti-alias cutoff of accelerometer and magnetometer, as a fraction of the new rate.
DEFAULT_CUTOFF = 0.4
#: Order of the Butterworth anti-alias filter (applied twice: zero phase).
DEFAULT_ORDER = 4


def _check_rate(rate, name: str = "rate") -> float:
    try:
        r = float(rate)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number of Hz, got {rate!r}") from None
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"{name} must be a positive number of Hz, got {rate!r}")
    return r


def _check_times(t) -> np.ndarray:
    t = np.ascontiguousarray(t, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f"t must have shape (N,) with N >= 2, got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t must be finite and strictly increasing")
    return t


def _edges(t: np.ndarray) -> np.ndarray:
    """Interval boundaries: original sample i covers (e[i], e[i+1]]."""
    return np.concatenate([[t[0] - (t[1] - t[0])], t])


def new_sample_times(t, rate: float) -> np.ndarray:
    """New sample times ``t[0] + k / rate`` (s) whose gyro interval lies in the recorded span (see module docs)."""
    t = _check_times(t)
    rate = _check_rate(rate)
    period = 1.0 / rate
    e0 = t[0] - (t[1] - t[0])
    # A relative tolerance keeps exact multiples (e.g. 200 Hz -> 50 Hz) from dropping out by rounding.
    eps = 1e-9
    # Also t_k >= t[0], so that accelerometer and truth can be interpolated (matters when upsampling).
    k_min = max(0, int(np.ceil((e0 - t[0]) * rate + 1.0 - eps)))
    k_max = int(np.floor((t[-1] - t[0]) * rate + eps))
    if k_max < k_min:
        # The grid starts at t[0] and each new sample needs its whole gyro interval recorded, so the first
        # candidate after t[0] is t[0] + period: the samples must span one period from t[0], not from e0.
        raise ValueError(f"the recording's samples span {t[-1] - t[0]:g} s from the first, shorter than one period "
                         f"({period:g} s) at {rate:g} Hz: no new time t[0] + k/rate has its gyro interval inside")
    t_new = t[0] + np.arange(k_min, k_max + 1) * period
    # The tolerance above (and rounding of t[0] + k * period) can put the last time a few ulp past
    # the recording's end; it is that end, and every step after (interpolation, SLERP) needs it inside.
    t_new[-1] = min(t_new[-1], t[-1])
    return t_new


@njit(cache=True)
def _gyro_kernel(edges, gyr, t_new, period, out):
    n = gyr.shape[0]
    for k in range(t_new.shape[0]):
        b = t_new[k]
        a = b - period
        # first original interval ending after a
        i = np.searchsorted(edges, a, side="right") - 1
        if i < 0:
            i = 0
        w, x, y, z = 1.0, 0.0, 0.0, 0.0
        bad = False
        while i < n and edges[i] < b:
            lo = edges[i] if edges[i] > a else a
            hi = edges[i + 1] if edges[i + 1] < b else b
            h = hi - lo
            if h > 0.0:
                gx, gy, gz = gyr[i, 0], gyr[i, 1], gyr[i, 2]
                if not (np.isfinite(gx) and np.isfinite(gy) and np.isfinite(gz)):
                    bad = True
                    break
                rate = np.sqrt(gx * gx + gy * gy + gz * gz)
                half = 0.5 * rate * h
                c = np.cos(half)
                if rate > 1e-12:
                    s = np.sin(half) / rate
                else:
                    s = 0.5 * h
                dw, dx, dy, dz = c, s * gx, s * gy, s * gz
                # body-frame increment: q <- q ⊗ dq
                w, x, y, z = (
                    w * dw - x * dx - y * dy - z * dz,
                    w * dx + x * dw + y * dz - z * dy,
                    w * dy - x * dz + y * dw + z * dx,
                    w * dz + x * dy - y * dx + z * dw,
                )
                nq = np.sqrt(w * w + x * x + y * y + z * z)
                w, x, y, z = w / nq, x / nq, y / nq, z / nq
            i += 1
        if bad:
            out[k, 0] = np.nan
            out[k, 1] = np.nan
            out[k, 2] = np.nan
            continue
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z
        vn = np.sqrt(x * x + y * y + z * z)
        if vn > 1e-12:
            f = 2.0 * np.arctan2(vn, w) / vn
        else:
            f = 2.0 / w
        out[k, 0] = f * x / period
        out[k, 1] = f * y / period
        out[k, 2] = f * z / period


def resample_gyro(t, gyr, t_new, rate: float) -> np.ndarray:
    """Angular rate (rad/s) at ``t_new``: the constant rate reproducing each interval's rotation.

    ``gyr`` ``(N, 3)`` rad/s at times ``t`` (sample ``i`` over ``(t[i-1], t[i]]``);
    new sample ``k`` covers ``(t_new[k] - 1/rate, t_new[k]]``, which must lie
    within the recording. See the module docs.
    """
    t = _check_times(t)
    rate = _check_rate(rate)
    g = np.ascontiguousarray(gyr, dtype=np.float64)
    if g.shape != (len(t), 3):
        raise ValueError(f"gyr must have shape ({len(t)}, 3), got {g.shape}")
    tn = np.ascontiguousarray(t_new, dtype=np.float64)
    e = _edges(t)
    period = 1.0 / rate
    tol = 1e-9 * period
    if tn.ndim != 1 or (len(tn) and (tn[0] - period < e[0] - tol or tn[-1] > t[-1] + tol)):
        raise ValueError("t_new - 1/rate .. t_new must lie within the recording")
    out = np.empty((len(tn), 3))
    _gyro_kernel(e, g, tn, period, out)
    return out


def _neighbours(t: np.ndarray, t_new: np.ndarray):
    """Left neighbour index, fraction mu in [0, 1], and which neighbours carry weight."""
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    mu = np.clip((t_new - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    return i, mu, mu < 1.0, mu > 0.0


def _interp_rows(t, x, t_new) -> np.ndarray:
    i, mu, use0, use1 = _neighbours(t, t_new)
    out = (1.0 - mu)[:, None] * x[i] + mu[:, None] * x[i + 1]
    # Exact at the neighbours, and NaN only where a neighbour with weight is NaN.
    out = np.where((mu == 0.0)[:, None], x[i], out)
    out = np.where((mu == 1.0)[:, None], x[i + 1], out)
    bad = (use0 & ~np.all(np.isfinite(x[i]), axis=1)) | (use1 & ~np.all(np.isfinite(x[i + 1]), axis=1))
    out[bad] = np.nan
    return out


def lowpass_interp(t, x, t_new, fs: float, cutoff_hz: float, order: int = DEFAULT_ORDER) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``x`` ``(N, d)`` (sampled at ``fs`` Hz), then linear interpolation at ``t_new``.

    No filtering when ``cutoff_hz`` is at or above 0.99 × the Nyquist frequency
    ``fs / 2``. NaN rows are bridged for the filter and make every new sample
    they carry weight in NaN.
    """
    from scipy.signal import butter, sosfiltfilt

    t = _check_times(t)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) != len(t):
        raise ValueError(f"x must have shape ({len(t)}, d), got {x.shape}")
    fs = _check_rate(fs, "fs")
    cutoff_hz = _check_rate(cutoff_hz, "cutoff_hz")
    tn = np.asarray(t_new, dtype=np.float64)
    bad = ~np.all(np.isfinite(x), axis=1)
    y = x.copy()
    if cutoff_hz < 0.99 * 0.5 * fs:
        if np.all(bad):
            return np.full((len(tn), x.shape[1]), np.nan)
        if np.any(bad):
            good = ~bad
            for j in range(x.shape[1]):
                y[bad, j] = np.interp(t[bad], t[good], x[good, j])
        sos = butter(int(order), cutoff_hz, btype="low", fs=fs, output="sos")
        pad = min(3 * (2 * len(sos) + 1), len(y) - 1)
        y = sosfiltfilt(sos, y, axis=0, padlen=pad)
        y[bad] = np.nan
    return _interp_rows(t, y, tn)


def slerp_at(t, q, t_new) -> np.ndarray:
    """Quaternions (scalar first ``[w, x, y, z]``) at ``t_new`` by SLERP between neighbouring samples.

    A new sample is NaN when a neighbour carrying weight is NaN (or not a
    rotation); ``t_new`` must lie within ``[t[0], t[-1]]``.
    """
    t = _check_times(t)
    q = qt.normalize(qt.as_quat_array(q, "q"))
    tn = np.asarray(t_new, dtype=np.float64)
    if len(tn) and (tn.min() < t[0] or tn.max() > t[-1]):
        raise ValueError(f"t_new must lie within [{t[0]}, {t[-1]}]")
    i, mu, use0, use1 = _neighbours(t, tn)
    finite = np.all(np.isfinite(q), axis=1)
    bad = (use0 & ~finite[i]) | (use1 & ~finite[i + 1])
    out = np.full((len(tn), 4), np.nan)
    ok = ~bad
    if np.any(ok):
        q0 = np.where(finite[i][:, None], q[i], q[i + 1])[ok]
        q1 = np.where(finite[i + 1][:, None], q[i + 1], q[i])[ok]
        out[ok] = qt.slerp(q0, q1, mu[ok])
    return out


def _mask_at(t, mask, t_new) -> np.ndarray:
    i, mu, use0, use1 = _neighbours(t, t_new)
    return (mask[i] | ~use0) & (mask[i + 1] | ~use1)


def resample_trial(trial, rate: float, *, cutoff: float = DEFAULT_CUTOFF, order: int = DEFAULT_ORDER):
    """The trial resampled to ``rate`` Hz, as a new object of the same dataclass type.

    ``trial`` is a ``BroadTrial``, an ``ImuRecording`` or any dataclass with
    ``gyr``, ``acc``, ``rate`` and times (``t`` or ``time``), and optionally
    ``mag``, ``quat_ref`` (scalar first, sensor to ENU), ``pos``, ``movement``
    (None allowed). ``cutoff`` is the accelerometer/magnetometer anti-alias
    cutoff as a fraction of ``rate`` (in (0, 0.5]); non-integer rate ratios
    are fine. Definitions (intervals, filter, SLERP, NaN and mask rules) are
    in the module docs. Other fields (name, info, groups, path) are kept.
    """
    if not dataclasses.is_dataclass(trial) or isinstance(trial, type):
        raise ValueError(f"trial must be a dataclass instance such as BroadTrial or ImuRecording, got {type(trial).__name__}")
    rate = _check_rate(rate)
    if not (isinstance(cutoff, (int, float)) and 0 < cutoff <= 0.5):
        raise ValueError(f"cutoff must be a fraction of the new rate in (0, 0.5], got {cutoff!r}")
    check_int(order, "order", lo=1, hi=10)
    names = {f.name for f in dataclasses.fields(trial)}
    t = getattr(trial, "t", None) if "t" in names else None
    if t is None:
        t = trial.time
    t = _check_times(t)
    old_rate = _check_rate(trial.rate, "trial.rate")
    n = len(t)
    gyr = np.asarray(trial.gyr, dtype=np.float64)
    if gyr.shape != (n, 3):
        raise ValueError(f"trial.gyr must have shape ({n}, 3), got {gyr.shape}")

    t_new = new_sample_times(t, rate)
    changes = {"rate": rate, "gyr": resample_gyro(t, gyr, t_new, rate)}
    fc = cutoff * rate
    for key in ("acc", "mag"):
        v = getattr(trial, key, None)
        if v is not None:
            changes[key] = lowpass_interp(t, v, t_new, old_rate, fc, order)
    if getattr(trial, "quat_ref", None) is not None:
        changes["quat_ref"] = slerp_at(t, trial.quat_ref, t_new)
    if getattr(trial, "pos", None) is not None:
        changes["pos"] = _interp_rows(t, np.asarray(trial.pos, dtype=np.float64), t_new)
    if getattr(trial, "movement", None) is not None:
        mv = np.asarray(trial.movement, dtype=bool)
        if mv.shape != (n,):
            raise ValueError(f"trial.movement must have shape ({n},), got {mv.shape}")
        changes["movement"] = _mask_at(t, mv, t_new)
    if "t" in names:
        changes["t"] = t_new
    return dataclasses.replace(trial, **{k: v for k, v in changes.items() if k in names})
