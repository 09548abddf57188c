"""What the receiver publishes: segment and joint updates, and the listener protocol.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, rotating sensor-frame
vectors into ENU. Times are seconds on the receiver's monotonic clock (see
:mod:`wsnmocap.streaming.receiver` for the clock model). Arrays in an update
are owned by it (copies) and must be treated as read-only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["SegmentUpdate", "SegmentBatch", "JointUpdate", "Listener", "UpdateCollector"]


@dataclass(frozen=True, eq=False)
class SegmentUpdate:
    """Orientation of one segment over the samples of one released packet (and the gap before it).

    node_id, segment
        Which node, and the body segment it sits on.
    seq : int
        The packet's 16-bit sequence number.
    session : int
        How many restarts (or resyncs) of this node came before; changes when
        the estimator was re-initialised.
    sample_index : (n,) int64
        Node sample counter of each row, unwrapped (continues past 2**16
        within a session).
    t : (n,) float, s
        Sample times on the receiver clock.
    q : (n, 4) float
        Orientation, scalar first, sensor→ENU (segment→ENU when the body file has a
        [calibration] for the segment); NaN rows before the filter
        could initialise.
    in_gap : (n,) bool
        True for the ``lam`` leading rows standing for lost samples (held or
        predicted output), False for the packet's own samples.
    lam : int
        Samples lost just before the packet's samples (λ = lost packets × P).
    saturated : (n,) bool
        A reading of that sample was at or beyond its nominal full scale.
    arrival_time, published_time : float, s
        When the packet arrived and when this update was published
        (receiver clock); the difference includes the jitter-buffer hold.
    """

    node_id: int
    segment: str
    seq: int
    session: int
    sample_index: np.ndarray
    t: np.ndarray
    q: np.ndarray
    in_gap: np.ndarray
    lam: int
    saturated: np.ndarray
    arrival_time: float
    published_time: float

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True, eq=False)
class SegmentBatch:
    """Many released packets at once (the batched receive path), in column form.

    The rows of ``k`` packets, of any nodes, are concatenated in release order:
    packet ``i`` owns rows ``start[i]:start[i + 1]``. Per packet the values are
    exactly those of the :class:`SegmentUpdate` the per-packet path publishes
    (:meth:`updates` gives those objects), so a listener may take either.

    node_id, seq, session, lam : (k,) int64
        As in :class:`SegmentUpdate`, one entry per packet.
    segment : tuple of str, length k
        The body segment of each packet's node.
    arrival_time : (k,) float, s
        When each packet arrived (receiver clock).
    published_time : float, s
        When the batch was published (receiver clock), the same for every packet.
    start : (k + 1,) int64
        Row offsets; ``start[0] == 0``, ``start[k] == n``.
    sample_index : (n,) int64; t : (n,) float, s; in_gap, saturated : (n,) bool
        As in :class:`SegmentUpdate`, rows of all packets.
    q : (n, 4) float
        Orientation, Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU
        (segment→ENU with a [calibration]); NaN rows before a filter initialised.
    """

    node_id: np.ndarray
    segment: tuple
    seq: np.ndarray
    session: np.ndarray
    lam: np.ndarray
    arrival_time: np.ndarray
    published_time: float
    start: np.ndarray
    sample_index: np.ndarray
    t: np.ndarray
    q: np.ndarray
    in_gap: np.ndarray
    saturated: np.ndarray

    def __len__(self) -> int:
        return int(self.node_id.shape[0])

    def packets(self, a: int, b: int, published_time: float | None = None) -> "SegmentBatch":
        """Packets ``a:b`` as a batch of their own (views into this batch's arrays; row offsets from 0).

        ``published_time`` (s) stamps the part when it is handed to its listeners later than the
        whole was (a group's member after the others' work); None keeps this batch's.
        """
        r0, r1 = int(self.start[a]), int(self.start[b])
        when = self.published_time if published_time is None else float(published_time)
        return _built(SegmentBatch, node_id=self.node_id[a:b], segment=self.segment[a:b], seq=self.seq[a:b], session=self.session[a:b],
                            lam=self.lam[a:b], arrival_time=self.arrival_time[a:b], published_time=when,
                            start=self.start[a:b + 1] - r0, sample_index=self.sample_index[r0:r1], t=self.t[r0:r1],
                            q=self.q[r0:r1], in_gap=self.in_gap[r0:r1], saturated=self.saturated[r0:r1])

    def updates(self) -> list[SegmentUpdate]:
        """The per-packet :class:`SegmentUpdate` objects (views into this batch's arrays), in release order."""
        out = []
        for i in range(len(self)):
            a, b = int(self.start[i]), int(self.start[i + 1])
            out.append(SegmentUpdate(
                node_id=int(self.node_id[i]), segment=self.segment[i], seq=int(self.seq[i]),
                session=int(self.session[i]), sample_index=self.sample_index[a:b], t=self.t[a:b],
                q=self.q[a:b], in_gap=self.in_gap[a:b], lam=int(self.lam[i]),
                saturated=self.saturated[a:b], arrival_time=float(self.arrival_time[i]),
                published_time=self.published_time))
        return out

    @classmethod
    def from_updates(cls, updates) -> "SegmentBatch":
        """One batch holding ``updates`` (a sequence of :class:`SegmentUpdate`) in their order."""
        ups = list(updates)
        sizes = np.array([len(u) for u in ups], dtype=np.int64)
        start = np.zeros(len(ups) + 1, dtype=np.int64)
        np.cumsum(sizes, out=start[1:])

        def rows(name, dtype, trail=()):
            if not ups:
                return np.empty((0, *trail), dtype=dtype)
            return np.concatenate([np.asarray(getattr(u, name), dtype=dtype) for u in ups])

        def column(name, dtype):
            return np.array([getattr(u, name) for u in ups], dtype=dtype)

        return cls(node_id=column("node_id", np.int64), segment=tuple(u.segment for u in ups),
                   seq=column("seq", np.int64), session=column("session", np.int64),
                   lam=column("lam", np.int64), arrival_time=column("arrival_time", float),
                   published_time=max((u.published_time for u in ups), default=0.0), start=start,
                   sample_index=rows("sample_index", np.int64), t=rows("t", float),
                   q=rows("q", float, (4,)), in_gap=rows("in_gap", bool), saturated=rows("saturated", bool))


def _built(cls, **fields):
    """A frozen dataclass ``cls`` of ``fields`` (every field, already checked) without its ``__init__``.

    The group path cuts one batch per member and wake-up: a frozen ``__init__`` sets each of the
    thirteen fields through ``object.__setattr__``, which costs more than the slicing itself. The keyword
    arguments' dict (a new one at every call) becomes the object's ``__dict__``: no copy.
    """
    obj = object.__new__(cls)
    _set_dict(obj, "__dict__", fields)
    return obj


_set_dict = object.__setattr__  # a frozen dataclass refuses its own __setattr__, __dict__ included


@dataclass(frozen=True, eq=False)
class JointUpdate:
    """Angles of one joint at new sample times.

    The joint is evaluated at the child segment's sample times ``t`` once
    both segments have published up to ``t``, with each segment's latest
    orientation at that time (zero-order hold of the parent), so ``t`` only
    increases from one update to the next.

    angle_rad : (n,)
        Angle of the relative orientation ``q_parent⁻¹ ⊗ q_child``
        (:func:`wsnmocap.joints.relative_rotation_angle`), ``[0, π]``.
    pitch_difference_rad : (n,)
        The paper's elbow angle, child pitch − parent pitch
        (:func:`wsnmocap.joints.pitch_difference_angle`).
    in_gap : (n,) bool
        Either segment's orientation there stands for a lost sample.
    isb_angles : tuple of str
        Names of the ISB angles (e.g. ``("flexion", "carrying_angle",
        "pronation")``) when the body file's ``[body_model]`` gives this
        joint a convention (:mod:`wsnmocap.joints.isb`); empty otherwise.
    isb_rad : (n, 3) or None
        Those angles (rad), columns in ``isb_angles`` order, of the
        (calibrated) segment orientations; None without a convention.
    """

    name: str
    parent: str
    child: str
    t: np.ndarray
    angle_rad: np.ndarray
    pitch_difference_rad: np.ndarray
    in_gap: np.ndarray
    published_time: float
    isb_angles: tuple = ()
    isb_rad: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])


@runtime_checkable
class Listener(Protocol):
    """What the receiver calls. Every method is optional: a listener defines those it needs.

    ``on_segment(update)`` per released packet of a node (or, where a listener
    defines ``on_segment_batch(batch)``, one :class:`SegmentBatch` per batch the
    batched receive path releases, instead of its packets' ``on_segment`` calls), ``on_joint(update)``
    when a joint has new samples, ``on_datagram(datagram)`` for every
    datagram fed to the receiver before it is decoded (a recorder's tap; the
    bytes may be corrupt), ``on_correction(correction)`` when ``bridge+fill``
    rebuilt a gap's rows (:class:`~.corrections.CorrectionUpdate`, right after
    the ``on_segment`` of the last packet its fill reads). Calls come from the thread that feeds the
    receiver; a listener that raises is counted and skipped, never stopping
    the session. Listeners must not keep references to mutate the arrays.
    """

    def on_segment(self, update: SegmentUpdate) -> None: ...

    def on_joint(self, update: JointUpdate) -> None: ...


class UpdateCollector:
    """A listener that keeps every update, and joins them into arrays (tests, offline use)."""

    def __init__(self):
        self.segments: list[SegmentUpdate] = []
        self.joints: list[JointUpdate] = []
        self.datagrams: list = []
        self.corrections: list = []

    def on_segment(self, update: SegmentUpdate) -> None:
        self.segments.append(update)

    def on_joint(self, update: JointUpdate) -> None:
        self.joints.append(update)

    def on_datagram(self, datagram) -> None:
        self.datagrams.append(datagram)

    def on_correction(self, correction) -> None:
        self.corrections.append(correction)

    def segment_arrays(self, segment: str) -> dict[str, np.ndarray]:
        """Concatenated ``t``, ``q`` (scalar first, sensor→ENU), ``in_gap``, ``sample_index``, ``session`` of one segment."""
        ups = [u for u in self.segments if u.segment == segment]
        if not ups:
            return {"t": np.empty(0), "q": np.empty((0, 4)), "in_gap": np.empty(0, bool), "sample_index": np.empty(0, np.int64), "session": np.empty(0, np.int64)}
        out = {k: np.concatenate([getattr(u, k) for u in ups]) for k in ("t", "q", "in_gap", "sample_index")}
        out["session"] = np.concatenate([np.full(len(u), u.session) for u in ups])
        return out

    def joint_arrays(self, name: str) -> dict[str, np.ndarray]:
        """Concatenated ``t``, ``angle_rad``, ``pitch_difference_rad``, ``in_gap`` of one joint."""
        ups = [u for u in self.joints if u.name == name]
        keys = ("t", "angle_rad", "pitch_difference_rad", "in_gap")
        if not ups:
            return {k: np.empty(0, bool if k == "in_gap" else float) for k in keys}
        return {k: np.concatenate([getattr(u, k) for u in ups]) for k in keys}
