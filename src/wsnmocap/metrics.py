"""Orientation-error metrics, gap-aware recovery metrics and smoothness.

Conventions
-----------
* Quaternions are Hamilton, scalar first ``[w, x, y, z]``, and rotate
  sensor-frame vectors into the earth frame (ENU): ``v_e = q ⊗ v_s ⊗ q*``.
* Per-sample error arrays are **radians**. Scalar summaries whose name ends in
  ``_deg`` are degrees, ``_s`` seconds, ``_deg_s`` degree·seconds. :func:`rmse`
  keeps the unit of its input; :func:`rmse_deg` takes radians, returns degrees.
* NaN marks "unknown" (e.g. the optical ground truth lost the body): NaN rows
  in either input give NaN errors, and every reduction skips NaN samples.

Error definitions (those of the BROAD benchmark)
------------------------------------------------
``q_e = q_est ⊗ q_ref⁻¹`` is the error rotation expressed in the earth frame.

* total error ``2·acos(|w_e|)``, computed as ``2·atan2(|(x_e, y_e, z_e)|, |w_e|)``;
* heading error ``2·atan(|z_e / w_e|)``, computed as ``2·atan2(|z_e|, |w_e|)``;
* inclination error ``2·acos(sqrt(w_e² + z_e²))``, computed as
  ``2·atan2(sqrt(x_e² + y_e²), sqrt(w_e² + z_e²))``.

The atan2 forms are exact for unit quaternions and keep full precision for
small errors, where ``acos`` near 1 loses half the digits. Writing ``q_e`` as
a rotation about the vertical by ``h`` followed (on the right) by a rotation
about a horizontal axis by ``i`` gives ``cos(total/2) = cos(h/2)·cos(i/2)``,
hence ``max(h, i) <= total <= h + i``. Heading is undefined where
``w_e = z_e = 0`` (inclination error π, upside down); there it is whatever
the rounding of ``atan2(|z_e|, |w_e|)`` gives, still in ``[0, π]``.

Loss events
-----------
A loss event is anything with integer attributes ``start`` (first lost sample),
``length`` (λ, samples) and ``end`` (first received sample after the gap; also
read from ``next_received``; ``None`` means ``start + length``), or a tuple
``(start, length, end)`` / ``(start, length)`` (then ``end = start + length``).
:class:`LossEvent` is a minimal such type. Samples ``start <= k < end`` are
inside the gap. The post-gap window of an event starts at ``end`` and
lasts ``window`` seconds, cut short at the next event's ``start`` and at the end
of the recording, so that error from a following gap is never charged to the
previous one.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Iterable, NamedTuple, Sequence

import numpy as np

from .arrays import as_bool_mask

from . import quaternion as qt

__all__ = [
    "OrientationError",
    "orientation_error",
    "rmse",
    "rmse_deg",
    "to_deg",
    "LossEvent",
    "as_loss_events",
    "loss_events_from_mask",
    "gap_mask",
    "post_gap_mask",
    "gap_rmse",
    "post_gap_rmse",
    "EventRecovery",
    "event_recovery",
    "angular_velocity",
    "angular_jerk",
    "rms_jerk",
    "jerk_ratio",
    "RunSummary",
    "summarize",
    "summaries_table",
    "summaries_to_rich_table",
]


# --------------------------------------------------------------------------- errors
class OrientationError(NamedTuple):
    """Per-sample orientation errors, each ``(N,)`` (or scalar for single quaternions).

    ``total``, ``heading`` and ``inclination`` are radians in ``[0, π]``; NaN
    where either input row was NaN (or zero).
    """

    total: np.ndarray
    heading: np.ndarray
    inclination: np.ndarray

    def deg(self) -> "OrientationError":
        """The same errors in degrees."""
        return OrientationError(*(np.degrees(a) for a in self))


def orientation_error(q_est, q_ref) -> OrientationError:
    """Total, heading and inclination error of ``q_est`` against ``q_ref`` (radians).

    Both are scalar-first Hamilton quaternions rotating sensor into earth (ENU)
    frame, ``(N, 4)`` or ``(4,)`` (a single row broadcasts against ``N``
    rows). They are normalised first; the error rotation is
    ``q_e = q_est ⊗ q_ref⁻¹`` in the earth frame, and the three errors follow
    the BROAD definitions (see the module docstring). The errors are symmetric
    in ``q_est``/``q_ref``, unchanged by a common sensor-frame rotation
    (``q ⊗ b``) and, for ``total`` only, by a common earth-frame rotation
    (``a ⊗ q``); heading and inclination are unchanged only by earth-frame
    rotations about the vertical.
    """
    q_est = qt.as_quat_array(q_est, "q_est")
    q_ref = qt.as_quat_array(q_ref, "q_ref")
    if q_est.ndim == 2 and q_ref.ndim == 2 and len(q_est) != len(q_ref):
        raise ValueError(
            f"q_est and q_ref must have the same number of rows, got {len(q_est)} and {len(q_ref)}"
        )
    e = qt.multiply(qt.normalize(q_est), qt.conjugate(qt.normalize(q_ref)))
    w = np.abs(e[..., 0])
    x, y, z = e[..., 1], e[..., 2], e[..., 3]
    total = 2.0 * np.arctan2(np.sqrt(x * x + y * y + z * z), w)
    heading = 2.0 * np.arctan2(np.abs(z), w)
    inclination = 2.0 * np.arctan2(np.sqrt(x * x + y * y), np.sqrt(w * w + z * z))
    return OrientationError(total, heading, inclination)


def to_deg(x):
    """Radians to degrees (``numpy.degrees``; NaN stays NaN)."""
    return np.degrees(x)


def _as_mask(mask, n: int, name: str = "mask") -> np.ndarray:
    if mask is None:
        return np.ones(n, dtype=bool)
    return as_bool_mask(mask, name, n)


def _as_err(err, name: str = "err") -> np.ndarray:
    e = np.asarray(err, dtype=np.float64)
    if e.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array (N,), got shape {e.shape}")
    return e


def rmse(err, mask=None) -> float:
    """Root mean square of ``err`` over ``mask`` (``(N,)`` bool), NaN samples skipped.

    Same unit as ``err`` (radians for the arrays of :func:`orientation_error`).
    Returns NaN when no finite sample is selected.
    """
    e = _as_err(err)
    m = _as_mask(mask, len(e)) & np.isfinite(e)
    if not np.any(m):
        return math.nan
    sel = e[m]
    return float(np.sqrt(np.mean(sel * sel)))


def rmse_deg(err_rad, mask=None) -> float:
    """:func:`rmse` of a radian error array, returned in degrees."""
    return math.degrees(rmse(err_rad, mask))


# --------------------------------------------------------------------------- loss events
@dataclass(frozen=True)
class LossEvent:
    """One gap: ``start`` first lost sample, ``length`` λ (samples), ``end`` first received sample after it."""

    start: int
    length: int
    end: int


def as_loss_events(events) -> list[LossEvent]:
    """Normalise ``events`` to a sorted list of :class:`LossEvent`.

    Accepts objects with ``.start``, ``.length`` and ``.end`` (or
    ``.next_received``, as :class:`wsnmocap.loss.LossEvent` names it), and
    tuples ``(start, length[, end])``. An ``end`` of ``None`` (gap running to
    the end of the recording) becomes ``start + length``. ``None`` gives an
    empty list. Raises ``ValueError`` naming ``events`` for
    negative or inconsistent entries (``end < start``).
    """
    if events is None:
        return []
    out = []
    for k, ev in enumerate(events):
        has_end = hasattr(ev, "end") or hasattr(ev, "next_received")
        if hasattr(ev, "start") and hasattr(ev, "length") and has_end:
            s, n = ev.start, ev.length
            e = ev.end if hasattr(ev, "end") else ev.next_received
        else:
            try:
                tup = tuple(ev)
            except TypeError:
                raise ValueError(
                    f"events[{k}] must have .start/.length/.end or be a (start, length[, end]) tuple, "
                    f"got {ev!r}"
                ) from None
            if len(tup) == 2:
                s, n = tup
                e = s + n
            elif len(tup) == 3:
                s, n, e = tup
            else:
                raise ValueError(
                    f"events[{k}] tuple must be (start, length) or (start, length, end), got {ev!r}"
                )
        if e is None:
            # The gap runs to the end of the recording: no received sample follows it.
            try:
                e = s + n
            except TypeError:
                raise ValueError(f"events[{k}] start/length must be integers, got {ev!r}") from None
        try:
            s, n, e = int(s), int(n), int(e)
        except (TypeError, ValueError):
            raise ValueError(f"events[{k}] start/length/end must be integers, got {ev!r}") from None
        if s < 0 or n < 0 or e < s:
            raise ValueError(f"events[{k}] needs start >= 0, length >= 0 and end >= start, got {ev!r}")
        out.append(LossEvent(s, n, e))
    out.sort(key=lambda ev: (ev.start, ev.end))
    return out


def loss_events_from_mask(lost) -> list[LossEvent]:
    """Loss events from a per-sample ``lost`` mask ``(N,)``: one event per run of ``True``.

    A run that reaches the end of the recording has ``end = N`` (no sample after it).
    """
    if np.ndim(lost) != 1:
        raise ValueError(f"lost must be a 1-D mask, got shape {np.shape(lost)}")
    m = _as_mask(lost, len(lost), "lost")
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return [LossEvent(int(s), int(e - s), int(e)) for s, e in zip(starts, ends)]


def gap_mask(events, n: int) -> np.ndarray:
    """``(n,)`` bool mask of the samples inside gaps (``start <= k < end`` of any event)."""
    m = np.zeros(n, dtype=bool)
    for ev in as_loss_events(events):
        m[min(ev.start, n) : min(ev.end, n)] = True
    return m


def _window_samples(window: float, rate: float) -> int:
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive sampling rate in Hz, got {rate}")
    if not (np.isfinite(window) and window > 0):
        raise ValueError(f"window must be a positive duration in s, got {window}")
    return max(1, int(round(window * rate)))


def _event_windows(events: list[LossEvent], n: int, w: int) -> list[tuple[int, int]]:
    """Post-gap sample ranges ``[a, b)``: from ``end``, ``w`` samples, cut at the next start and ``n``."""
    out = []
    for k, ev in enumerate(events):
        b = min(ev.end + w, n)
        if k + 1 < len(events):
            b = min(b, max(events[k + 1].start, ev.end))
        out.append((min(ev.end, n), b))
    return out


def post_gap_mask(events, n: int, rate: float, window: float = 2.0) -> np.ndarray:
    """``(n,)`` bool mask of post-gap samples: ``window`` s (``rate`` Hz) from each gap's end.

    Windows are cut at the next event's start; in-gap samples are never included.
    """
    evs = as_loss_events(events)
    m = np.zeros(n, dtype=bool)
    for a, b in _event_windows(evs, n, _window_samples(window, rate)):
        m[a:b] = True
    return m & ~gap_mask(evs, n)


def gap_rmse(err, in_gap, mask=None) -> float:
    """RMSE of ``err`` over samples inside loss gaps (``in_gap``, ``(N,)`` bool) and ``mask``.

    Same unit as ``err``; NaN samples skipped; NaN when nothing is selected.
    """
    e = _as_err(err)
    return rmse(e, _as_mask(in_gap, len(e), "in_gap") & _as_mask(mask, len(e)))


def post_gap_rmse(err, events, rate: float, window: float = 2.0, mask=None) -> float:
    """RMSE of ``err`` over the post-gap windows (see :func:`post_gap_mask`) and ``mask``.

    ``rate`` in Hz, ``window`` in s; same unit as ``err``; NaN when nothing is selected.
    """
    e = _as_err(err)
    return rmse(e, post_gap_mask(events, len(e), rate, window) & _as_mask(mask, len(e)))


# --------------------------------------------------------------------------- recovery
@dataclass(frozen=True)
class EventRecovery:
    """Recovery of one loss event, measured over its post-gap window.

    ``peak_error_deg`` the largest error in the window; ``peak_excess_deg`` the
    largest ``err - err_lossless``; ``recovery_time_s`` the time from the gap's
    end until the error stays within the tolerance of the lossless run's error
    for the rest of the window (the window length when it never does, with
    ``recovered`` False); ``excess_area_deg_s`` the integral of
    ``max(err - err_lossless, 0)``; ``window_s`` the window actually used.
    NaN fields when the window holds no finite sample.
    """

    start: int
    length: int
    end: int
    peak_error_deg: float
    peak_excess_deg: float
    recovery_time_s: float
    recovered: bool
    excess_area_deg_s: float
    window_s: float


def event_recovery(
    err,
    events,
    rate: float,
    err_lossless=None,
    window: float = 2.0,
    tolerance_deg: float = 2.0,
    mask=None,
) -> list[EventRecovery]:
    """Per-event peak error, recovery time and excess-error area.

    Parameters
    ----------
    err
        ``(N,)`` error (radians) of the lossy run against ground truth,
        typically ``orientation_error(...).total``.
    events
        Loss events (see module docstring).
    rate
        Sampling rate, Hz.
    err_lossless
        ``(N,)`` error (radians) of the same estimator run without loss, or a
        scalar baseline; ``None`` compares against zero error.
    window, tolerance_deg
        Post-gap window (s) and the tolerance (degrees) on
        ``|err - err_lossless|`` that counts as recovered.
    mask
        ``(N,)`` bool; samples outside it count as unknown, like NaN.

    Recovery at sample ``k`` of the window means every finite sample from
    ``k`` on satisfies the tolerance; the time is ``(k - end) / rate`` (0 when
    the first sample already does). It needs at least one finite sample after
    the last violation, else the event is not recovered and the time is the
    window length. The area uses the rectangle rule, each finite sample
    standing for ``1 / rate`` s.
    """
    e = _as_err(err)
    n = len(e)
    if err_lossless is None:
        base = np.zeros(n)
    else:
        base = np.asarray(err_lossless, dtype=np.float64)
        if base.ndim == 0:
            base = np.full(n, float(base))
        elif base.shape != (n,):
            raise ValueError(f"err_lossless must be a scalar or have shape ({n},), got {base.shape}")
    if not (np.isfinite(tolerance_deg) and tolerance_deg >= 0):
        raise ValueError(f"tolerance_deg must be a non-negative number, got {tolerance_deg}")
    m = _as_mask(mask, n)
    evs = as_loss_events(events)
    w = _window_samples(window, rate)
    err_deg = np.where(m, np.degrees(e), np.nan)
    diff_deg = err_deg - np.degrees(base)
    out = []
    for ev, (a, b) in zip(evs, _event_windows(evs, n, w)):
        seg_err = err_deg[a:b]
        seg_diff = diff_deg[a:b]
        finite = np.isfinite(seg_diff)
        window_s = (b - a) / rate
        if not np.any(finite):
            nan = math.nan
            out.append(EventRecovery(ev.start, ev.length, ev.end, nan, nan, nan, False, nan, window_s))
            continue
        violating = finite & (np.abs(seg_diff) > tolerance_deg)
        if not np.any(violating):
            k, recovered = 0, True
        else:
            last = int(np.flatnonzero(violating)[-1])
            recovered = bool(np.any(finite[last + 1 :]))
            k = last + 1 if recovered else b - a
        out.append(
            EventRecovery(
                start=ev.start,
                length=ev.length,
                end=ev.end,
                peak_error_deg=float(np.nanmax(seg_err)) if np.any(np.isfinite(seg_err)) else math.nan,
                peak_excess_deg=float(np.max(seg_diff[finite])),
                recovery_time_s=k / rate,
                recovered=recovered,
                excess_area_deg_s=float(np.sum(np.maximum(seg_diff[finite], 0.0)) / rate),
                window_s=window_s,
            )
        )
    return out


# --------------------------------------------------------------------------- smoothness
def _check_dt(dt) -> float:
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive sample period in s, got {dt}")
    return dt


def angular_velocity(q, dt: float) -> np.ndarray:
    """Body-frame angular velocity ``(N-1, 3)`` (rad/s) between consecutive orientations.

    ``ω_k = rotvec(q_k⁻¹ ⊗ q_{k+1}) / dt`` for scalar-first sensor-to-earth
    quaternions ``q`` ``(N, 4)``: the rate a gyroscope on the body would
    report, held constant over ``[t_k, t_{k+1}]`` (the shortest arc is taken,
    so ``±q`` flips do not matter). NaN where either neighbour is NaN.
    """
    q = qt.as_quat_array(q, "q")
    if q.ndim != 2:
        raise ValueError(f"q must have shape (N, 4), got {q.shape}")
    dt = _check_dt(dt)
    q = qt.normalize(q)
    d = qt.multiply(qt.conjugate(q[:-1]), q[1:])
    return qt.as_rotvec(d) / dt


def angular_jerk(q, dt: float) -> np.ndarray:
    """Body-frame angular jerk ``(N-3, 3)`` (rad/s³): second difference of :func:`angular_velocity` / dt².

    Row ``j`` is ``(ω_{j+2} - 2ω_{j+1} + ω_j) / dt²`` and depends on
    ``q_j … q_{j+3}``; it is NaN when any of those is NaN.
    """
    w = angular_velocity(q, dt)
    if len(w) < 3:
        return np.empty((0, 3))
    return (w[2:] - 2.0 * w[1:-1] + w[:-2]) / (dt * dt)


def _jerk_norm_and_mask(q, dt, mask) -> tuple[np.ndarray, np.ndarray]:
    q = qt.as_quat_array(q, "q")
    if q.ndim != 2:
        raise ValueError(f"q must have shape (N, 4), got {q.shape}")
    n = len(q)
    m = _as_mask(mask, n)
    jn = np.linalg.norm(angular_jerk(q, dt), axis=1)
    if n < 4:
        return jn, np.zeros(0, dtype=bool)
    # A jerk row uses four quaternions; it counts only if all four are selected.
    use = m[:-3] & m[1:-2] & m[2:-1] & m[3:]
    return jn, use


def rms_jerk(q, dt: float, mask=None) -> float:
    """RMS norm of the body-frame angular jerk (rad/s³) of orientations ``q`` ``(N, 4)``.

    Quaternions scalar first, sensor to earth; ``dt`` sample period (s);
    ``mask`` ``(N,)`` bool selects samples (a jerk value needs all four of its
    quaternions selected). Jerk values touching NaN rows are skipped; NaN when
    none is left. Finite differences amplify noise by ``~1/dt³``, so compare
    values only between trajectories at the same rate.
    """
    jn, use = _jerk_norm_and_mask(q, dt, mask)
    return rmse(jn, use) if len(jn) else math.nan


def jerk_ratio(q, q_ref, dt: float, mask=None) -> float:
    """RMS angular jerk of ``q`` divided by that of ``q_ref`` over the samples where both are finite.

    Both ``(N, 4)`` scalar-first sensor-to-earth quaternions at period ``dt``
    (s). Above 1 means ``q`` is rougher than the reference; NaN when no common
    finite jerk sample exists or the reference jerk is zero.
    """
    jn, use = _jerk_norm_and_mask(q, dt, mask)
    jr, use_r = _jerk_norm_and_mask(q_ref, dt, mask)
    if jn.shape != jr.shape:
        raise ValueError(
            f"q and q_ref must have the same number of rows, got {len(jn) + 3} and {len(jr) + 3}"
        )
    both = use & use_r & np.isfinite(jn) & np.isfinite(jr)
    if len(jn) == 0 or not np.any(both):
        return math.nan
    num = rmse(jn, both)
    den = rmse(jr, both)
    return num / den if den > 0 else math.nan


# --------------------------------------------------------------------------- summary
@dataclass
class RunSummary:
    """Scalar summary of one estimator run (degrees, seconds; jerk rad/s³).

    RMSEs are over the ``mask`` samples. ``gap_rmse_deg``/``post_gap_rmse_deg``
    use the total error; event fields are NaN (and ``n_unrecovered`` 0) when
    there are no events. ``mean_recovery_time_s`` averages over events with a
    defined recovery time (unrecovered ones count with their window length);
    ``peak_error_deg`` is the largest post-gap peak over events;
    ``excess_area_deg_s`` sums the events' excess areas and
    ``mean_excess_area_deg_s`` averages them.
    """

    name: str
    total_rmse_deg: float
    heading_rmse_deg: float
    inclination_rmse_deg: float
    gap_rmse_deg: float = math.nan
    post_gap_rmse_deg: float = math.nan
    mean_recovery_time_s: float = math.nan
    n_unrecovered: int = 0
    peak_error_deg: float = math.nan
    excess_area_deg_s: float = math.nan
    mean_excess_area_deg_s: float = math.nan
    jerk_rms: float = math.nan
    jerk_ratio: float = math.nan
    n_events: int = 0

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (floats may be NaN)."""
        return asdict(self)

    def to_json(self, **kwargs) -> str:
        """Strict JSON text; non-finite floats become ``null`` (read back as NaN by :meth:`from_json`)."""
        d = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in self.to_dict().items()
        }
        return json.dumps(d, allow_nan=False, **kwargs)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RunSummary":
        """Inverse of :meth:`to_dict`; ``None`` floats become NaN, unknown keys raise ``ValueError``."""
        names = {f.name: f for f in fields(cls)}
        unknown = set(d) - set(names)
        if unknown:
            raise ValueError(f"unknown RunSummary fields: {sorted(unknown)}")
        kw = {}
        for k, v in d.items():
            typ = names[k].type
            if typ == "float":
                kw[k] = math.nan if v is None else float(v)
            elif typ == "int":
                kw[k] = int(v)
            else:
                kw[k] = v
        return cls(**kw)

    @classmethod
    def from_json(cls, text: str) -> "RunSummary":
        """Inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))


def summarize(
    name: str,
    q_est,
    q_ref,
    dt: float,
    events=None,
    in_gap=None,
    q_lossless=None,
    mask=None,
    window: float = 2.0,
    tolerance_deg: float = 2.0,
) -> RunSummary:
    """Build a :class:`RunSummary` for estimate ``q_est`` against ground truth ``q_ref``.

    ``q_est``, ``q_ref`` (and ``q_lossless``, the same estimator run without
    loss) are ``(N, 4)`` scalar-first sensor-to-earth quaternions at period
    ``dt`` s. ``events`` are loss events; ``in_gap`` ``(N,)`` bool defaults to
    the samples inside them. ``mask`` ``(N,)`` bool (e.g. BROAD ``movement``)
    restricts every metric. Recovery is judged against ``q_lossless``'s error
    when given, else against zero error; ``window`` (s) and ``tolerance_deg``
    as in :func:`event_recovery`. Jerk is that of ``q_est``, its ratio is
    against ``q_ref``.
    """
    dt = _check_dt(dt)
    rate = 1.0 / dt
    q_est = qt.as_quat_array(q_est, "q_est")
    q_ref = qt.as_quat_array(q_ref, "q_ref")
    for label, arr in (("q_est", q_est), ("q_ref", q_ref)):
        if arr.ndim != 2:
            raise ValueError(f"{label} must be an (N, 4) trajectory, got shape {arr.shape}")
    err = orientation_error(q_est, q_ref)
    n = len(err.total)
    m = _as_mask(mask, n)
    evs = as_loss_events(events)
    gap = gap_mask(evs, n) if in_gap is None else _as_mask(in_gap, n, "in_gap")
    s = RunSummary(
        name=str(name),
        total_rmse_deg=rmse_deg(err.total, m),
        heading_rmse_deg=rmse_deg(err.heading, m),
        inclination_rmse_deg=rmse_deg(err.inclination, m),
        n_events=len(evs),
    )
    if np.any(gap):
        s.gap_rmse_deg = rmse_deg(err.total, gap & m)
    if evs:
        s.post_gap_rmse_deg = rmse_deg(err.total, post_gap_mask(evs, n, rate, window) & m)
        base = None
        if q_lossless is not None:
            q_ll = qt.as_quat_array(q_lossless, "q_lossless")
            if q_ll.shape != q_est.shape:
                raise ValueError(f"q_lossless must have the shape of q_est {q_est.shape}, got {q_ll.shape}")
            base = orientation_error(q_ll, q_ref).total
        rec = event_recovery(err.total, evs, rate, base, window, tolerance_deg, m)
        times = np.array([r.recovery_time_s for r in rec])
        peaks = np.array([r.peak_error_deg for r in rec])
        areas = np.array([r.excess_area_deg_s for r in rec])
        s.n_unrecovered = int(sum(1 for r in rec if not r.recovered and np.isfinite(r.recovery_time_s)))
        s.mean_recovery_time_s = _nan_reduce(np.mean, times)
        s.peak_error_deg = _nan_reduce(np.max, peaks)
        s.excess_area_deg_s = _nan_reduce(np.sum, areas)
        s.mean_excess_area_deg_s = _nan_reduce(np.mean, areas)
    s.jerk_rms = rms_jerk(q_est, dt, m)
    s.jerk_ratio = jerk_ratio(q_est, q_ref, dt, m)
    return s


def _nan_reduce(fn, a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(fn(a)) if len(a) else math.nan


_COLUMNS: Sequence[tuple[str, str, str]] = (
    # (field, header, format)
    ("name", "run", "s"),
    ("total_rmse_deg", "total°", ".2f"),
    ("heading_rmse_deg", "head°", ".2f"),
    ("inclination_rmse_deg", "incl°", ".2f"),
    ("gap_rmse_deg", "gap°", ".2f"),
    ("post_gap_rmse_deg", "post°", ".2f"),
    ("mean_recovery_time_s", "rec s", ".3f"),
    ("n_unrecovered", "unrec", "d"),
    ("peak_error_deg", "peak°", ".2f"),
    ("excess_area_deg_s", "exc°s", ".3f"),
    ("jerk_rms", "jerk", ".3g"),
    ("jerk_ratio", "jerk×", ".3f"),
    ("n_events", "events", "d"),
)


def _cells(s: RunSummary) -> list[str]:
    out = []
    for field, _, fmt in _COLUMNS:
        v = getattr(s, field)
        if isinstance(v, float) and math.isnan(v):
            out.append("-")
        else:
            out.append(format(v, fmt))
    return out


def summaries_table(summaries: Iterable[RunSummary]) -> str:
    """Plain-text table of summaries, one row each, columns aligned (NaN shown as ``-``)."""
    rows = [[h for _, h, _ in _COLUMNS]] + [_cells(s) for s in summaries]
    widths = [max(len(r[c]) for r in rows) for c in range(len(_COLUMNS))]
    lines = []
    for i, r in enumerate(rows):
        # Name left-aligned, numbers right-aligned so decimal points line up.
        cells = [r[0].ljust(widths[0])] + [r[c].rjust(widths[c]) for c in range(1, len(r))]
        lines.append("  ".join(cells).rstrip())
        if i == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def summaries_to_rich_table(summaries: Iterable[RunSummary], title: str | None = None):
    """The same table as a ``rich.table.Table`` (rich imported on demand)."""
    from rich.table import Table

    table = Table(title=title)
    for i, (_, header, _) in enumerate(_COLUMNS):
        table.add_column(header, justify="left" if i == 0 else "right")
    for s in summaries:
        table.add_row(*_cells(s))
    return table
