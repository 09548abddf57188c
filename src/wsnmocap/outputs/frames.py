"""Time-aligned body frames: one frame per sample instant, every segment in it, each with a gap flag.

The receiver publishes each node's samples when that node's packet is
released, so nodes arrive at different moments and at their own sample
phases. Consumers of a body (LabRecorder, XDF tools, avatar engines) expect
whole frames at the body's rate. :class:`FrameAligner` turns the segment rows
into such frames:

* frame ``k`` is at ``t_k = t_anchor + k / rate`` (receiver clock), the anchor
  being the first sample time seen from any node;
* each segment contributes its latest row with ``t <= t_k + dt/2`` (its sample
  of that instant, nodes' phases being within half a sample of the grid), NaN
  before its first estimate;
* ``in_gap[segment]`` is True when that row stands for lost samples (held or
  predicted), when the segment has not reached ``t_k - dt/2`` (its newest data
  is older than this instant: it is silent), or when it has no estimate yet;
* joints are the relative rotation angle of the frame's own segments
  (:func:`wsnmocap.joints.relative_rotation_angle`), NaN if either is unknown.

Frame ``k`` goes out once every segment has reached it, or once a segment is
``max_wait`` seconds (sample time) behind the most advanced one: a silent node
(or one not heard from yet) delays frames by ``max_wait`` once, then stops
holding them. A frame never
changes after it went out: rows arriving for instants already sent (the gap
rows of a node after its gap) update the segment's history only. After a
silence of every node longer than ``max_fill`` seconds the grid skips ahead
instead of emitting frames for the whole silence.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor → earth (ENU).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .. import joints as jt
from .base import BodyFrame, Sink

__all__ = ["FrameAligner", "AlignedFrameListener"]

# Frames between two trims of the segments' rows.
_TRIM_FRAMES = 10


class _Rows:
    """Recent rows of one segment, times ascending."""

    def __init__(self) -> None:
        self.t = np.empty(0)
        self.q = np.empty((0, 4))
        self.gap = np.empty(0, bool)

    @property
    def latest(self) -> float:
        return float(self.t[-1]) if self.t.size else -math.inf

    def add(self, t: np.ndarray, q: np.ndarray, gap: np.ndarray) -> None:
        if self.t.size and t[0] < self.t[-1]:
            # the node's clock was re-anchored (restart): its old rows no longer compare with the new ones
            self.t, self.q, self.gap = self.t[:0], self.q[:0], self.gap[:0]
        self.t = np.concatenate([self.t, t])
        self.q = np.concatenate([self.q, q])
        self.gap = np.concatenate([self.gap, gap])

    def trim(self, before: float) -> None:
        i = max(0, int(np.searchsorted(self.t, before, side="left")) - 1)
        if i:
            self.t, self.q, self.gap = self.t[i:], self.q[i:], self.gap[i:]


class FrameAligner:
    """Whole body frames at ``rate`` from per-segment rows (see the module docstring).

    Parameters
    ----------
    segments : sequence of str
        Every segment of the body (each frame names all of them).
    joints : sequence of (name, parent, child)
        Joints evaluated on each frame.
    rate : float
        The nodes' sample rate, Hz: the frames' rate.
    max_wait : float
        Seconds of sample time a frame waits for a lagging segment.
    max_fill : float
        Longest silence (s) bridged by frames; longer ones skip the grid ahead.
    """

    def __init__(self, segments: Sequence[str], joints: Sequence[tuple[str, str, str]] = (), *, rate: float,
                 max_wait: float = 0.25, max_fill: float = 2.0) -> None:
        rate = float(rate)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
        for name, v in (("max_wait", max_wait), ("max_fill", max_fill)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
        self.segments = tuple(segments)
        if not self.segments:
            raise ValueError("segments must name at least one segment")
        self.joints = tuple((str(n), str(p), str(c)) for n, p, c in joints)
        for n, p, c in self.joints:
            if p not in self.segments or c not in self.segments:
                raise ValueError(f"joint {n!r}: parent {p!r} and child {c!r} must be segments")
        self.rate, self.dt = rate, 1.0 / rate
        self.max_wait, self.max_fill = float(max_wait), float(max_fill)
        self._rows = {s: _Rows() for s in self.segments}
        self._index = {s: i for i, s in enumerate(self.segments)}
        self._joint_names = [n for n, _, _ in self.joints]
        self._joint_parent = np.array([self._index[p] for _, p, _ in self.joints], np.intp)
        self._joint_child = np.array([self._index[c] for _, _, c in self.joints], np.intp)
        # Each segment's newest sample time (a segment not heard from yet: just behind the anchor), kept as
        # rows arrive, so deciding whether a frame is due costs a few array operations, not a pass over the body.
        self._latest = np.empty(len(self.segments))
        self._anchor: float | None = None
        self._k = 0  # next frame to emit
        self._next_trim = 0

    def add(self, segment: str, t, q, in_gap) -> list[BodyFrame]:
        """Add rows of ``segment`` (``t`` (n,) s, ``q`` (n, 4), ``in_gap`` (n,)); return the frames now complete."""
        if segment not in self._rows:
            raise ValueError(f"segment {segment!r} is not one of {self.segments}")
        t = np.asarray(t, np.float64).reshape(-1)
        q = np.asarray(q, np.float64).reshape(-1, 4)
        gap = np.asarray(in_gap, bool).reshape(-1)
        if not (len(t) == len(q) == len(gap)):
            raise ValueError(f"segment {segment!r}: t, q and in_gap must have one row each, got {len(t)}, {len(q)}, {len(gap)}")
        if not len(t):
            return []
        if self._anchor is None:
            self._anchor = float(t[0])
            self._latest[:] = self._anchor - self.dt
        rows = self._rows[segment]
        rows.add(t, q, gap)
        self._latest[self._index[segment]] = rows.latest
        return self._ready(final=False)

    def flush(self) -> list[BodyFrame]:
        """Every frame up to the most advanced segment's newest sample (end of the session)."""
        return self._ready(final=True)

    def _time(self, k: int) -> float:
        return self._anchor + k * self.dt

    def _ready(self, final: bool) -> list[BodyFrame]:
        if self._anchor is None:
            return []
        # a segment not heard from yet counts as just behind the first sample: it holds frames for max_wait once
        latest = self._latest
        lead = float(latest.max())
        if self._time(self._k) < lead - self.max_fill:  # everything was silent: skip ahead
            self._k = math.ceil((lead - self.max_fill - self._anchor) / self.dt - 1e-9)
        half = self.dt / 2
        out = []
        while self._time(self._k) <= lead + half:
            tk = self._time(self._k)
            if not final and np.any((latest < tk - half) & (latest >= lead - self.max_wait)):
                break  # a segment that is not silent has not reached this instant yet
            out.append(self._frame(tk))
            self._k += 1
        if out and self._k >= self._next_trim:
            # Not after every frame: each trim visits every segment, and a few frames' rows more cost nothing.
            self._next_trim = self._k + _TRIM_FRAMES
            for r in self._rows.values():
                r.trim(self._time(self._k) - self.dt)
        return out

    def _frame(self, tk: float) -> BodyFrame:
        half = self.dt / 2
        q = np.full((len(self.segments), 4), np.nan)
        gap = np.ones(len(self.segments), bool)  # no estimate yet: in gap
        for k, r in enumerate(self._rows.values()):
            i = int(r.t.searchsorted(tk + half, side="right")) - 1
            if i >= 0:
                q[k] = r.q[i]
                gap[k] = r.gap[i]
        # Silent (its newest sample older than this instant) or not finite: in gap too.
        gap |= (self._latest < tk - half) | ~np.isfinite(q).all(axis=1)
        gaps = dict(zip(self.segments, gap.tolist()))
        joints = {}
        if self.joints:
            # Every joint of the frame in one call (a body of 125 arms: one call, not 125).
            angles = jt.relative_rotation_angle(q[self._joint_parent], q[self._joint_child])
            joints = dict(zip(self._joint_names, angles.tolist()))
        q.flags.writeable = False
        return BodyFrame.trusted(tk, dict(zip(self.segments, q)), joints, gaps)


class AlignedFrameListener:
    """Receiver listener that publishes time-aligned frames (:class:`FrameAligner`) to a sink.

    Reads ``on_segment(u)``'s ``u.segment``, ``u.t`` (n,) s, ``u.q`` (n, 4)
    — Hamilton, scalar first, sensor → ENU — and ``u.in_gap``; joint updates
    are not needed (joints are computed on each frame). ``clock_offset`` (s)
    is added to the frame times to put them on the LSL clock (0 on Linux,
    where ``time.monotonic`` and ``pylsl.local_clock`` are one clock). Call
    :meth:`flush` at the end of the session for the last frames.
    """

    def __init__(self, sink: Sink, segments, joints=(), *, rate: float, max_wait: float = 0.25,
                 clock_offset: float = 0.0) -> None:
        if not isinstance(sink, Sink):
            raise ValueError(f"sink must be a Sink, got {type(sink).__name__}")
        offset = float(clock_offset)
        if not math.isfinite(offset):
            raise ValueError(f"clock_offset must be finite seconds, got {clock_offset!r}")
        self.sink, self.clock_offset = sink, offset
        self.aligner = FrameAligner(segments, joints, rate=rate, max_wait=max_wait)

    def _publish(self, frames: list[BodyFrame]) -> None:
        if not frames:
            return
        if self.clock_offset:
            frames = [BodyFrame(f.t + self.clock_offset, f.segments, f.joints, f.in_gap) for f in frames]
        self.sink.publish_many(frames)

    def on_segment(self, update) -> None:
        self._publish(self.aligner.add(update.segment, update.t, update.q, update.in_gap))

    def on_segment_batch(self, batch) -> None:
        """The packets of a :class:`~wsnmocap.streaming.updates.SegmentBatch` in order, as :meth:`on_segment` each.

        The frames are those of the per-packet calls (each packet's rows go in
        before the next one's, so a frame never sees rows of a later packet),
        handed to the sink with one :meth:`~.base.Sink.publish_many`.
        """
        frames, add, start = [], self.aligner.add, batch.start.tolist()
        for i, segment in enumerate(batch.segment):
            a, b = start[i], start[i + 1]
            frames += add(segment, batch.t[a:b], batch.q[a:b], batch.in_gap[a:b])
        self._publish(frames)

    def flush(self) -> None:
        self._publish(self.aligner.flush())
