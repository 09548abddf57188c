"""One-row summaries of estimator runs and their plain-text / rich tables."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Iterable, Sequence

import numpy as np

from .. import quaternion as qt

from .errors import _as_mask, orientation_error, rmse_deg
from .gaps import as_loss_events, event_recovery, gap_mask, post_gap_mask
from .smoothness import _check_dt, jerk_ratio, rms_jerk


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
    q_est, q_ref = _trajectories(q_est, q_ref)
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
        base = _lossless_error(q_lossless, q_est, q_ref)
        _add_recovery(s, event_recovery(err.total, evs, rate, base, window, tolerance_deg, m))
    s.jerk_rms = rms_jerk(q_est, dt, m)
    s.jerk_ratio = jerk_ratio(q_est, q_ref, dt, m)
    return s


def _trajectories(q_est, q_ref) -> tuple[np.ndarray, np.ndarray]:
    """Both as ``(N, 4)`` scalar-first quaternion arrays, or ``ValueError`` naming the bad one."""
    q_est = qt.as_quat_array(q_est, "q_est")
    q_ref = qt.as_quat_array(q_ref, "q_ref")
    for label, arr in (("q_est", q_est), ("q_ref", q_ref)):
        if arr.ndim != 2:
            raise ValueError(f"{label} must be an (N, 4) trajectory, got shape {arr.shape}")
    return q_est, q_ref


def _lossless_error(q_lossless, q_est: np.ndarray, q_ref: np.ndarray):
    """Total error (radians) of the lossless run ``q_lossless`` (scalar-first, sensor to earth), or ``None``."""
    if q_lossless is None:
        return None
    q_ll = qt.as_quat_array(q_lossless, "q_lossless")
    if q_ll.shape != q_est.shape:
        raise ValueError(f"q_lossless must have the shape of q_est {q_est.shape}, got {q_ll.shape}")
    return orientation_error(q_ll, q_ref).total


def _add_recovery(s: RunSummary, rec: list) -> None:
    """Fill ``s``'s event fields from the per-event recoveries ``rec``."""
    times = np.array([r.recovery_time_s for r in rec])
    peaks = np.array([r.peak_error_deg for r in rec])
    areas = np.array([r.excess_area_deg_s for r in rec])
    s.n_unrecovered = int(sum(1 for r in rec if not r.recovered and np.isfinite(r.recovery_time_s)))
    s.mean_recovery_time_s = _nan_reduce(np.mean, times)
    s.peak_error_deg = _nan_reduce(np.max, peaks)
    s.excess_area_deg_s = _nan_reduce(np.sum, areas)
    s.mean_excess_area_deg_s = _nan_reduce(np.mean, areas)


def _nan_reduce(fn, a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(fn(a)) if len(a) else math.nan


#: The short column header of every metric field: one wording for each table
#: that prints a metric (this module's, the evaluation's summaries).
METRIC_HEADERS: dict[str, str] = {
    "total_rmse_deg": "total°",
    "heading_rmse_deg": "head°",
    "inclination_rmse_deg": "incl°",
    "gap_rmse_deg": "gap°",
    "post_gap_rmse_deg": "post°",
    "mean_recovery_time_s": "rec s",
    "n_unrecovered": "unrec",
    "peak_error_deg": "peak°",
    "excess_area_deg_s": "exc°s",
    "jerk_rms": "jerk",
    "jerk_ratio": "jerk×",
    "n_events": "events",
    "lossless_total_rmse_deg": "no-loss°",
    "lossless_post_gap_rmse_deg": "no-loss post°",
    "loss_rate": "loss",
}

_FORMATS = (
    ("total_rmse_deg", ".2f"), ("heading_rmse_deg", ".2f"), ("inclination_rmse_deg", ".2f"),
    ("gap_rmse_deg", ".2f"), ("post_gap_rmse_deg", ".2f"), ("mean_recovery_time_s", ".3f"),
    ("n_unrecovered", "d"), ("peak_error_deg", ".2f"), ("excess_area_deg_s", ".3f"),
    ("jerk_rms", ".3g"), ("jerk_ratio", ".3f"), ("n_events", "d"),
)
# (field, header, format) of format_table's columns.
_COLUMNS: Sequence[tuple[str, str, str]] = (("name", "run", "s"),) + tuple(
    (field, METRIC_HEADERS[field], fmt) for field, fmt in _FORMATS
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
