"""The frame every output sends, the sink interface, and a fan-out to several sinks.

:class:`BodyFrame` is what the real-time receiver hands to the outputs: one
time stamp, the orientation of the body segments it has news about, the joint
angles derived from them and which segments are being bridged over a packet
gap. Quaternions are Hamilton, scalar first ``[w, x, y, z]``, and rotate
sensor-frame vectors into the earth frame (ENU): ``v_e = q ⊗ v_s ⊗ q*``.
Angles are radians, times seconds.

A frame may be *partial*: the receiver emits one per received packet, so a
frame names only the segments (and joints) that packet updated. Each sink
states what it does with the segments a frame leaves out.

:class:`Sink` fixes the life cycle every output follows::

    sink.open(segment_names, joint_names)   # layout is fixed until close()
    sink.publish(frame)                     # or publish_many(frames)
    sink.close()

and keeps two counters, ``frames_sent`` and ``errors``. A frame that does not
fit the layout raises :class:`ValueError` before anything is sent; a transport
failure is counted in ``errors`` and re-raised. :class:`FanOut` sends to
several sinks and turns their failures into counts, so one broken output never
stops a session.
"""

from __future__ import annotations

import abc
import logging
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Self

import numpy as np

from ..arrays import check_int

__all__ = ["BodyFrame", "Sink", "FanOut", "SinkListener", "DEFAULT_MAX_ERRORS"]

log = logging.getLogger("wsnmocap.outputs")

#: Consecutive failures after which :class:`FanOut` disables a sink.
DEFAULT_MAX_ERRORS = 3


def _check_name(name: object, what: str) -> str:
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what} must be non-empty strings, got {name!r}")
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise ValueError(f"{what} must not contain control characters, got {name!r}")
    return name


def _check_names(names: Iterable[str], what: str) -> tuple[str, ...]:
    if isinstance(names, str):
        # a bare string would otherwise be taken as a list of one-letter names
        raise ValueError(f"{what} must be a list of names, got the string {names!r}")
    out = tuple(_check_name(n, what) for n in names)
    seen: set[str] = set()
    dup = sorted({n for n in out if n in seen or seen.add(n)})
    if dup:
        raise ValueError(f"{what} must be unique, repeated: {dup}")
    return out


@dataclass(frozen=True, eq=False)
class BodyFrame:
    """One update of the body's state, as sent to every output.

    Parameters
    ----------
    t : float
        Time of the update in seconds on the LSL clock, i.e. the
        ``pylsl.local_clock()`` domain (a monotonic clock counted from an
        arbitrary origin, typically boot). It must be finite and positive:
        LSL reads a time stamp of 0 as "now".
    segments : dict[str, array_like (4,)]
        Orientation of each updated segment: Hamilton, scalar first
        ``[w, x, y, z]``, rotating sensor-frame vectors into the earth frame
        (ENU). Expected to be unit quaternions; NaN components mean "unknown".
    joints : dict[str, float]
        Joint angles in radians; NaN means "unknown".
    in_gap : dict[str, bool], optional
        Per segment name: True while that segment's orientation is being
        bridged over lost packets rather than measured.

    The frame keeps its own copies: dicts are copied, orientations become
    read-only float64 arrays of shape (4,) and angles Python floats.
    """

    t: float
    segments: dict[str, np.ndarray] = field(default_factory=dict)
    joints: dict[str, float] = field(default_factory=dict)
    in_gap: dict[str, bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = self.t
        if isinstance(t, bool) or not isinstance(t, numbers.Real):
            raise ValueError(f"BodyFrame.t must be a real number of seconds, got {t!r}")
        t = float(t)
        if not math.isfinite(t) or t <= 0.0:
            raise ValueError(
                f"BodyFrame.t must be finite and positive (LSL clock seconds), got {t!r}"
            )
        object.__setattr__(self, "t", t)

        if not isinstance(self.segments, Mapping):
            raise ValueError("BodyFrame.segments must be a dict of name -> quaternion")
        segments: dict[str, np.ndarray] = {}
        for name, q in self.segments.items():
            _check_name(name, "BodyFrame.segments names")
            try:
                arr = np.array(q, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(
                    f"BodyFrame.segments[{name!r}] must be 4 numbers [w, x, y, z], got {q!r}"
                ) from None
            if arr.shape != (4,):
                raise ValueError(
                    f"BodyFrame.segments[{name!r}] must have shape (4,) [w, x, y, z], "
                    f"got shape {arr.shape}"
                )
            arr.flags.writeable = False
            segments[name] = arr
        object.__setattr__(self, "segments", segments)

        if not isinstance(self.joints, Mapping):
            raise ValueError("BodyFrame.joints must be a dict of name -> angle (rad)")
        joints: dict[str, float] = {}
        for name, a in self.joints.items():
            _check_name(name, "BodyFrame.joints names")
            if isinstance(a, bool) or not isinstance(a, numbers.Real):
                raise ValueError(
                    f"BodyFrame.joints[{name!r}] must be a real angle in rad, got {a!r}"
                )
            joints[name] = float(a)
        object.__setattr__(self, "joints", joints)

        if not isinstance(self.in_gap, Mapping):
            raise ValueError("BodyFrame.in_gap must be a dict of segment name -> bool")
        in_gap: dict[str, bool] = {}
        for name, g in self.in_gap.items():
            _check_name(name, "BodyFrame.in_gap names")
            if not isinstance(g, (bool, np.bool_)):
                raise ValueError(f"BodyFrame.in_gap[{name!r}] must be a bool, got {g!r}")
            in_gap[name] = bool(g)
        object.__setattr__(self, "in_gap", in_gap)


    @classmethod
    def trusted(cls, t: float, segments: dict, joints: dict, in_gap: dict) -> "BodyFrame":
        """A frame from parts already in the checked form, not checked again (the frame aligner's hot path).

        ``t`` a positive finite float; ``segments`` names → read-only float64
        ``(4,)`` arrays (scalar first, sensor → ENU); ``joints`` names → float
        (rad); ``in_gap`` names → bool; names valid. The caller guarantees it;
        anything else must use the constructor.
        """
        t = float(t)
        if not (math.isfinite(t) and t > 0.0):
            raise ValueError(f"BodyFrame.t must be finite and positive (LSL clock seconds), got {t!r}")
        frame = object.__new__(cls)
        for name, value in (("t", t), ("segments", segments), ("joints", joints), ("in_gap", in_gap)):
            object.__setattr__(frame, name, value)
        return frame


class Sink(abc.ABC):
    """Base class of every output.

    Subclasses implement ``_open_transport``, ``_send`` and
    ``_close_transport`` (and may override ``_send_many`` to batch). The base
    class checks names and frames, keeps the counters and the open/closed
    state. One thread publishes; sinks that serve clients from a thread of
    their own say so.

    Attributes
    ----------
    frames_sent : int
        Frames handed to the transport without error.
    errors : int
        Transport failures (open, send or close) so far.
    last_error : Exception or None
        The most recent of them.
    """

    def __init__(self) -> None:
        self.frames_sent = 0
        self.errors = 0
        self.last_error: Exception | None = None
        self._segment_names: tuple[str, ...] | None = None
        self._joint_names: tuple[str, ...] = ()
        self._segment_set: frozenset[str] = frozenset()
        self._joint_set: frozenset[str] = frozenset()

    # -- description -------------------------------------------------------
    @property
    def label(self) -> str:
        """Short human-readable name used in logs."""
        return type(self).__name__

    def __repr__(self) -> str:
        state = "open" if self.is_open else "closed"
        return f"<{self.label} {state} sent={self.frames_sent} errors={self.errors}>"

    @property
    def is_open(self) -> bool:
        return self._segment_names is not None

    @property
    def segment_names(self) -> tuple[str, ...]:
        """Segment layout given to :meth:`open` (empty while closed)."""
        return self._segment_names or ()

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint layout given to :meth:`open` (empty while closed)."""
        return self._joint_names

    # -- life cycle ----------------------------------------------------------
    def open(self, segment_names: Sequence[str], joint_names: Sequence[str] = ()) -> Self:
        """Fix the layout and start the transport; returns ``self``.

        ``segment_names`` and ``joint_names`` are the names frames may use;
        each list holds unique non-empty strings. Raises :class:`ValueError`
        for bad names, :class:`RuntimeError` if already open, and whatever the
        transport raises (counted in ``errors``) if it cannot start.
        """
        if self.is_open:
            raise RuntimeError(f"{self.label} is already open")
        segs = _check_names(segment_names, "segment_names")
        joints = _check_names(joint_names, "joint_names")
        self._check_layout(segs, joints)
        try:
            self._open_transport(segs, joints)
        except Exception as exc:
            self._record_error(exc)
            raise
        self._segment_names = segs
        self._joint_names = joints
        self._segment_set = frozenset(segs)
        self._joint_set = frozenset(joints)
        return self

    def close(self) -> None:
        """Stop the transport. Safe to call twice; a closed sink may be reopened."""
        if not self.is_open:
            return
        try:
            self._close_transport()
        except Exception as exc:
            self._record_error(exc)
            raise
        finally:
            self._segment_names = None
            self._joint_names = ()
            self._segment_set = frozenset()
            self._joint_set = frozenset()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- publishing ----------------------------------------------------------
    def check_frame(self, frame: BodyFrame) -> None:
        """Raise :class:`ValueError` unless ``frame`` fits the open layout.

        A frame may leave segments and joints out, but may not name any that
        :meth:`open` was not given; ``in_gap`` keys must be segment names.
        """
        if not isinstance(frame, BodyFrame):
            raise ValueError(f"frame must be a BodyFrame, got {type(frame).__name__}")
        unknown = frame.segments.keys() - self._segment_set
        if unknown:
            raise ValueError(
                f"frame.segments names not in the layout given to open(): {sorted(unknown)}"
            )
        unknown = frame.joints.keys() - self._joint_set
        if unknown:
            raise ValueError(
                f"frame.joints names not in the layout given to open(): {sorted(unknown)}"
            )
        unknown = frame.in_gap.keys() - self._segment_set
        if unknown:
            raise ValueError(f"frame.in_gap names are not segments of the layout: {sorted(unknown)}")

    def publish(self, frame: BodyFrame) -> None:
        """Send one frame. Bad frames raise ValueError; transport errors are counted and re-raised."""
        self._require_open()
        self.check_frame(frame)
        try:
            self._send(frame)
        except Exception as exc:
            self._record_error(exc)
            raise
        self.frames_sent += 1

    def publish_many(self, frames: Iterable[BodyFrame]) -> None:
        """Send several frames in order; all are checked before any is sent."""
        self._require_open()
        batch = list(frames)
        for frame in batch:
            self.check_frame(frame)
        if not batch:
            return
        try:
            self._send_many(batch)
        except Exception as exc:
            self._record_error(exc)
            raise
        self.frames_sent += len(batch)

    # -- hooks -----------------------------------------------------------------
    def _check_layout(self, segment_names: tuple[str, ...], joint_names: tuple[str, ...]) -> None:
        """Extra, transport-specific checks of the names (raise ValueError)."""

    @abc.abstractmethod
    def _open_transport(self, segment_names: tuple[str, ...], joint_names: tuple[str, ...]) -> None:
        """Start the transport for this layout."""

    @abc.abstractmethod
    def _send(self, frame: BodyFrame) -> None:
        """Send one checked frame."""

    def _send_many(self, frames: list[BodyFrame]) -> None:
        for frame in frames:
            self._send(frame)

    @abc.abstractmethod
    def _close_transport(self) -> None:
        """Stop the transport and free its resources."""

    # -- helpers -----------------------------------------------------------------
    def _require_open(self) -> None:
        if not self.is_open:
            raise RuntimeError(f"{self.label} is not open: call open(segment_names, joint_names)")

    def _record_error(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = exc


class FanOut(Sink):
    """Publish every frame to several sinks, isolating their failures.

    A sink that fails to open is disabled at once. A sink that raises while
    publishing is counted; after ``max_errors`` consecutive failures (a
    success resets the run) it is closed and disabled for the rest of the
    session. Failures of the children never propagate: only a frame that does
    not fit the layout raises (:class:`ValueError`, before any child sees it).

    ``frames_sent`` counts frames dispatched, ``errors`` the failures caught
    from children; each child keeps its own counters too.

    Parameters
    ----------
    sinks : iterable of Sink
        The outputs, not yet open; :meth:`open` opens them with one layout.
    max_errors : int
        Consecutive publish failures after which a sink is disabled (>= 1).
    """

    def __init__(self, sinks: Iterable[Sink], *, max_errors: int = DEFAULT_MAX_ERRORS) -> None:
        super().__init__()
        self._sinks = tuple(sinks)
        for s in self._sinks:
            if not isinstance(s, Sink):
                raise ValueError(f"sinks must be Sink instances, got {type(s).__name__}")
        if len({id(s) for s in self._sinks}) != len(self._sinks):
            raise ValueError("sinks must not contain the same sink twice")
        self.max_errors = check_int(max_errors, "max_errors", lo=1)
        self._run = [0] * len(self._sinks)
        self._reasons: dict[int, str] = {}

    @property
    def label(self) -> str:
        return "FanOut(" + ", ".join(s.label for s in self._sinks) + ")"

    @property
    def sinks(self) -> tuple[Sink, ...]:
        return self._sinks

    @property
    def active_sinks(self) -> tuple[Sink, ...]:
        """Sinks still receiving frames."""
        return tuple(s for i, s in enumerate(self._sinks) if i not in self._reasons)

    @property
    def disabled_sinks(self) -> tuple[tuple[Sink, str], ...]:
        """``(sink, reason)`` for every disabled sink, in the order given."""
        return tuple((self._sinks[i], self._reasons[i]) for i in sorted(self._reasons))

    def _disable(self, i: int, reason: str) -> None:
        self._reasons[i] = reason
        log.warning("output %s disabled: %s", self._sinks[i].label, reason)
        try:
            self._sinks[i].close()
        except Exception as exc:  # a sink that cannot even close is already out
            log.debug("closing disabled output %s failed: %r", self._sinks[i].label, exc)

    def _open_transport(self, segment_names: tuple[str, ...], joint_names: tuple[str, ...]) -> None:
        self._run = [0] * len(self._sinks)
        self._reasons = {}
        for i, sink in enumerate(self._sinks):
            try:
                sink.open(segment_names, joint_names)
            except Exception as exc:
                self._record_error(exc)
                self._disable(i, f"open failed: {exc!r}")
        if self._sinks and not self.active_sinks:
            log.warning("no output could be opened; frames go nowhere")

    def _dispatch(self, call: str, arg: object) -> None:
        for i, sink in enumerate(self._sinks):
            if i in self._reasons:
                continue
            try:
                getattr(sink, call)(arg)
            except Exception as exc:
                self._record_error(exc)
                self._run[i] += 1
                if self._run[i] >= self.max_errors:
                    self._disable(
                        i, f"{self._run[i]} consecutive publish failures, last: {exc!r}"
                    )
            else:
                self._run[i] = 0

    def _send(self, frame: BodyFrame) -> None:
        self._dispatch("publish", frame)

    def _send_many(self, frames: list[BodyFrame]) -> None:
        self._dispatch("publish_many", frames)

    def _close_transport(self) -> None:
        for i, sink in enumerate(self._sinks):
            if i in self._reasons:
                continue
            try:
                sink.close()
            except Exception as exc:
                self._record_error(exc)
                log.warning("closing output %s failed: %r", sink.label, exc)


class SinkListener:
    """Receiver listener that publishes its segment and joint updates to a sink.

    Duck-typed against the real-time receiver's updates: ``on_segment(u)``
    reads ``u.segment`` (name), ``u.t`` (n,) s, ``u.q`` (n, 4) — Hamilton,
    scalar first, sensor → earth (ENU) — and ``u.in_gap`` (n,) bool;
    ``on_joint(u)`` reads ``u.name``, ``u.t`` and ``u.angle_rad`` (n,). Each
    sample row becomes one :class:`BodyFrame`, and an update's rows go out
    with one :meth:`Sink.publish_many` call.

    ``clock_offset`` (s) is added to the update times to put them on the LSL
    clock. On Linux ``time.monotonic()`` and ``pylsl.local_clock()`` read the
    same clock (CLOCK_MONOTONIC), so the default 0 fits a receiver on
    ``time.monotonic``; elsewhere measure ``pylsl.local_clock() - clock()``
    once at start-up.
    """

    def __init__(self, sink: Sink, *, clock_offset: float = 0.0) -> None:
        if not isinstance(sink, Sink):
            raise ValueError(f"sink must be a Sink, got {type(sink).__name__}")
        offset = float(clock_offset)
        if not math.isfinite(offset):
            raise ValueError(f"clock_offset must be finite seconds, got {clock_offset!r}")
        self.sink = sink
        self.clock_offset = offset

    def on_segment(self, update) -> None:
        name = update.segment
        t = np.asarray(update.t, dtype=np.float64) + self.clock_offset
        q = np.asarray(update.q, dtype=np.float64)
        gap = np.asarray(update.in_gap, dtype=bool)
        if q.shape != (t.shape[0], 4) or gap.shape != t.shape:
            raise ValueError(
                f"segment update for {name!r}: t {t.shape}, q {q.shape} and in_gap "
                f"{gap.shape} do not match"
            )
        self.sink.publish_many(
            BodyFrame(float(t[i]), {name: q[i]}, {}, {name: bool(gap[i])}) for i in range(len(t))
        )

    def on_segment_batch(self, batch) -> None:
        """The frames of every packet of a :class:`~wsnmocap.streaming.updates.SegmentBatch`, in order, in one call."""
        t = np.asarray(batch.t, dtype=np.float64) + self.clock_offset
        q, gap, start = np.asarray(batch.q, dtype=np.float64), np.asarray(batch.in_gap, dtype=bool), batch.start.tolist()
        frames = []
        for i, name in enumerate(batch.segment):
            frames += [BodyFrame(float(t[r]), {name: q[r]}, {}, {name: bool(gap[r])}) for r in range(start[i], start[i + 1])]
        self.sink.publish_many(frames)

    def on_joint(self, update) -> None:
        name = update.name
        t = np.asarray(update.t, dtype=np.float64) + self.clock_offset
        angle = np.asarray(update.angle_rad, dtype=np.float64)
        if angle.shape != t.shape:
            raise ValueError(
                f"joint update for {name!r}: t {t.shape} and angle_rad {angle.shape} do not match"
            )
        self.sink.publish_many(
            BodyFrame(float(t[i]), {}, {name: float(angle[i])}) for i in range(len(t))
        )
