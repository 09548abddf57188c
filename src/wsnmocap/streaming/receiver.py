"""The receiver: packets in, per-segment orientations and joint angles out.

For each configured node the receiver keeps

* a **sequencer**: sequence numbers unwrapped past 65535 → 0, duplicates and
  late packets dropped, a jitter buffer putting packets that arrive out of
  order back in order, lost packets declared, restarts detected;
* the node's :class:`~wsnmocap.hybrid.LossTolerantEstimator`, fed each
  released packet with ``lost_before = λ`` (lost packets × P samples);
* statistics (:class:`NodeStats`).

Released packets become :class:`~.updates.SegmentUpdate` objects, and joints
between configured segments :class:`~.updates.JointUpdate` objects, handed to
every registered listener (``on_segment``, ``on_joint``).

Sequencing (jitter buffer, restarts, clock model) lives in :mod:`.channel`;
statistics in :mod:`.counters`. :meth:`Receiver.feed_batch` takes many
datagrams per call (a transport's drained batch) and releases the common case
(in-order v1 packets of nodes in the simple state) a batch at a time
(:mod:`.fast_path`), per node with the same values and counters as feeding
the datagrams one by one.

The receiver is not thread-safe: feed it from one thread (or one event loop).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from .. import joints as jt
from ..calibration.bodyfile import live_convention_of
from ..hybrid import LossTolerantEstimator
from .batch_decode import decode_one
from .body import BodyConfig
from .channel import SeqTable, _NodeChannel
from .counters import LatencyTable, NodeStats, ReceiverStats
from .fast_path import BatchColumns, FastLane, TakenBatch, take_fast_rows
from .joint_batch import JointBank
from .transports import Datagram, DatagramQueue
from .updates import SegmentBatch, SegmentUpdate
from .wire import CRC_SIZE, DecodeError, receiver_view

__all__ = ["NodeStats", "ReceiverStats", "Receiver", "consume"]

log = logging.getLogger(__name__)


class _JointState:
    def __init__(self, joint: jt.Joint, body: BodyConfig):
        self.joint = joint
        # ISB angles when the body file's [body_model] names this joint's kind (knee, elbow, ...).
        self.isb = live_convention_of(body.biomechanics, joint)
        self.last_t = -np.inf


class Receiver:
    """Turns packets from the nodes of ``body`` into segment and joint updates.

    Parameters
    ----------
    body : BodyConfig
        Nodes, segments, joints, rate, samples per packet, estimators and
        :class:`~.body.ReceiverSettings`.
    clock : callable
        Monotonic clock (s) for publication times and for datagrams fed
        without an arrival time; must be the transports' clock
        (``time.monotonic`` by default, a :class:`~.transports.VirtualClock`
        for replays).
    listeners : iterable
        Objects with any of ``on_segment``, ``on_joint``, ``on_datagram``.

    Feed datagrams with :meth:`feed` / :meth:`feed_datagram` (the receiver is
    itself a datagram callback), call :meth:`poll` now and then so held
    packets time out while a node is silent, and :meth:`flush` at the end.
    Quaternions in the updates are scalar first, sensor→ENU.
    """

    def __init__(self, body: BodyConfig, *, clock: Callable[[], float] = time.monotonic, listeners: Iterable = ()):
        if not isinstance(body, BodyConfig):
            raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
        self.body = body
        self.clock = clock
        self.stats = ReceiverStats()
        self._listeners: list = []
        self._on_segment: list = []
        self._on_segment_batch: list = []  # listeners taking a SegmentBatch
        self._on_segment_each: list = []  # on_segment of the listeners without on_segment_batch
        self._on_segment_wrapped: list = []  # on_segment_batch of the listeners without on_segment
        self._on_joint_batch: list = []  # listeners taking a JointBatch, and on_joint of the others
        self._on_joint_each: list = []
        self._on_datagram_batch: list = []  # the same three for datagrams
        self._on_datagram_each: list = []
        self._on_datagram_wrapped: list = []
        self._on_joint: list = []
        self._on_datagram: list = []
        # Indices (configuration order) of the channels whose jitter buffer holds packets.
        self._holding: set[int] = set()
        self._on_correction: list = []
        # Every channel's sequencing state as rows of arrays: the batched path sequences a wake-up in one compiled call.
        self._seq_table = SeqTable(len(body.nodes), body.receiver.history_packets)
        self._latencies = LatencyTable(len(body.nodes), body.receiver.latency_window)
        self._ordered = [_NodeChannel(n, body, self._publish_segment, clock, holding=self._holding, index=i,
                                      publish_correction=self._publish_correction, seq_table=self._seq_table,
                                      latency_table=self._latencies)
                         for i, n in enumerate(body.nodes)]
        self._channels = {ch.node_id: ch for ch in self._ordered}
        self._by_segment = {ch.segment: ch for ch in self._channels.values()}
        self._lane = FastLane(self._ordered, body)
        self._joints = [_JointState(j, body) for j in body.joints]
        # Every segment's track and the joints between them: one compiled call per batch (and per packet on the per-datagram path).
        keep = self._ordered[0].track.keep
        self._joint_bank = JointBank([ch.segment for ch in self._ordered], body.joints, keep,
                                     conventions={js.joint.name: js.isb for js in self._joints if js.isb is not None})
        in_joint = {s for j in body.joints for s in (j.parent, j.child)}
        self._in_joint = [ch.segment in in_joint for ch in self._ordered]
        for ch in self._ordered:
            ch.track = self._joint_bank.track(ch.index)
        for lis in listeners:
            self.add_listener(lis)
        if in_joint:
            # Compile (or load from numba's cache) the joint kernels now, not on the first packet.
            none = np.zeros(0, dtype=np.int64)
            self._joint_bank.update(none, none, np.zeros(1, dtype=np.int64), np.empty(0), np.empty((0, 4)), np.empty(0, bool), 0.0)
            self._joint_bank.evaluate(0, 0.0)

    # -- listeners -------------------------------------------------------------------------

    _LISTENER_METHODS = ("on_segment", "on_segment_batch", "on_joint", "on_joint_batch", "on_datagram", "on_datagram_batch",
                         "on_correction")

    def add_listener(self, listener) -> None:
        """Register an object with any of ``on_segment``, ``on_segment_batch``, ``on_joint``, ``on_datagram``, ``on_correction``.

        ``on_correction`` (:class:`~.corrections.CorrectionUpdate`) comes right
        after the ``on_segment`` of the last packet a ``bridge+fill`` gap's fill reads.
        A listener with ``on_segment_batch`` gets each :class:`~.updates.SegmentBatch`
        of :meth:`feed_batch`'s fast path whole (and, without ``on_segment``,
        every packet released one at a time as a batch of one). One with
        ``on_datagram_batch`` gets the datagrams of each :meth:`feed_batch` as
        one list (in feed order, before any is decoded) instead of ``on_datagram``
        calls (and a list of one per :meth:`feed`, without ``on_datagram``), and
        one with ``on_joint_batch`` each :class:`~.joint_batch.JointBatch`
        instead of its ``on_joint`` updates.
        """
        methods = {name: getattr(listener, name, None) for name in self._LISTENER_METHODS}
        if not any(callable(m) for m in methods.values()):
            raise ValueError(f"listener {listener!r} has none of {', '.join(self._LISTENER_METHODS)}")
        self._listeners.append(listener)
        self._rebuild()

    def remove_listener(self, listener) -> None:
        self._listeners = [x for x in self._listeners if x is not listener]
        self._rebuild()

    def _rebuild(self) -> None:
        def bound(name):
            return [getattr(x, name) for x in self._listeners if callable(getattr(x, name, None))]

        self._on_segment, self._on_joint, self._on_datagram = bound("on_segment"), bound("on_joint"), bound("on_datagram")
        self._on_correction = bound("on_correction")
        self._on_segment_batch = bound("on_segment_batch")
        self._on_joint_batch = bound("on_joint_batch")
        self._on_joint_each = [x.on_joint for x in self._listeners
                               if callable(getattr(x, "on_joint", None)) and not callable(getattr(x, "on_joint_batch", None))]
        self._on_datagram_batch = bound("on_datagram_batch")
        self._on_datagram_each = [x.on_datagram for x in self._listeners
                                  if callable(getattr(x, "on_datagram", None)) and not callable(getattr(x, "on_datagram_batch", None))]
        self._on_datagram_wrapped = [x.on_datagram_batch for x in self._listeners
                                     if callable(getattr(x, "on_datagram_batch", None)) and not callable(getattr(x, "on_datagram", None))]
        self._on_segment_each = [x.on_segment for x in self._listeners
                                 if callable(getattr(x, "on_segment", None)) and not callable(getattr(x, "on_segment_batch", None))]
        self._on_segment_wrapped = [x.on_segment_batch for x in self._listeners
                                    if callable(getattr(x, "on_segment_batch", None)) and not callable(getattr(x, "on_segment", None))]

    def _call(self, methods: list, arg) -> None:
        for m in methods:
            try:
                m(arg)
            except Exception:
                self.stats.listener_errors += 1
                log.exception("listener %r failed", m)

    # -- input -----------------------------------------------------------------------------

    def feed(self, data, arrival_time: float | None = None, source: str = "") -> int:
        """Process one datagram's bytes; return how many segment updates it released.

        Nothing in ``data`` can raise here: bad bytes are counted and dropped.
        ``arrival_time`` (s, receiver clock) defaults to ``clock()``, as does a
        non-finite one.
        """
        now = self._time(arrival_time)
        before = self.stats.segment_updates
        self.stats.datagrams += 1
        if self._on_datagram or self._on_datagram_wrapped:
            d = self._datagram(data, now, source)
            self._call(self._on_datagram, d)
            if self._on_datagram_wrapped:
                self._call(self._on_datagram_wrapped, [d])
        try:
            self._feed(data, now)
            self._expire(now)
        except Exception:
            self.stats.internal_errors += 1
            log.exception("receiver failed on a datagram; it was dropped")
        return self.stats.segment_updates - before

    @staticmethod
    def _datagram(data, now: float, source: str) -> Datagram:
        try:
            return Datagram(bytes(data), now, source)
        except Exception:
            return Datagram(b"", now, source)

    def _time(self, t) -> float:
        # A missing or unusable arrival time falls back to the receiver's clock.
        try:
            t = float(t)
        except (TypeError, ValueError):
            return float(self.clock())
        return t if math.isfinite(t) else float(self.clock())

    def feed_datagram(self, datagram: Datagram) -> int:
        """:meth:`feed` for a transport's :class:`~.transports.Datagram`."""
        return self.feed(datagram.data, datagram.arrival_time, datagram.source)

    __call__ = feed_datagram

    def feed_batch(self, datagrams: Sequence[Datagram]) -> int:
        """Process many datagrams (a transport's drained batch); return the segment updates released.

        Per node the same as :meth:`feed_datagram` on each in turn: the same
        updates (values bit for bit), counters, corrections, joint values and
        ``on_datagram`` calls. The common case (valid v1 packets that their
        node releases at once) is released together and published as one
        :class:`~.updates.SegmentBatch` (:mod:`.fast_path`); the rest goes
        through the per-datagram path after it, each node's packets in arrival
        order. What differs: the order of updates *between* nodes, the
        publication times (one per batch), and how a joint's rows are cut
        into updates (one per joint per batch for the fast rows).
        """
        before = self.stats.segment_updates
        arrived = self.arrive(datagrams)
        taken = self.take_batch(*arrived, None, 0)
        if taken is not None:
            if taken.chans:
                try:
                    batch = self._lane.release(taken.raw, taken.chans, taken.us, taken.arrivals, self.clock())
                    # Stamped again when handed to the listeners: arrival -> published includes the estimators' work.
                    self._publish_batch(batch.packets(0, len(batch), self.clock()))
                except Exception:
                    self.fast_rows_failed(len(taken.chans))
            self.feed_slow(taken.datas, taken.nows, taken.slow)
        return self.stats.segment_updates - before

    # The steps of feed_batch, public for a ReceiverGroup (which runs them for many receivers, the decode and
    # the release once for all): arrive, take_batch, release (the lane's), publish_released, feed_slow.

    def arrive(self, datagrams: Sequence[Datagram]) -> tuple[list, list[float]]:
        """A batch's first step: counted and tapped; its datagrams' bytes and arrival times."""
        # t - t == 0 exactly for a finite float: the common case without _time's call.
        nows = [t if type(t := d.arrival_time) is float and t - t == 0.0 else self._time(t) for d in datagrams]
        self.stats.datagrams += len(nows)
        if self._on_datagram or self._on_datagram_batch:
            self._tap(datagrams, nows)
        return [d.data for d in datagrams], nows

    def take_batch(self, datas: list, nows: list[float], columns: "BatchColumns | None", offset: int) -> "TakenBatch | None":
        """The batch sequenced: its fast rows taken and the rest, or None when it failed (dropped).

        ``columns`` are those of a joined batch in which this one starts at datagram ``offset``
        (None: decoded here).
        """
        try:
            if columns is None:
                columns, offset = BatchColumns.of(datas, self.body.samples_per_packet), 0
            return self._take_fast(datas, nows, columns, offset)
        except Exception:
            self.take_failed(len(datas))
            return None

    def take_failed(self, n: int) -> None:
        # A batch of n datagrams whose sequencing failed: dropped, as feed_datagram drops one that fails.
        self.stats.internal_errors += 1
        log.exception("receiver failed on a batch of %d datagrams; they were dropped", n)

    def fast_rows_failed(self, n: int) -> None:
        # As feed_datagram loses one datagram: the fast rows are lost, the rest of the batch still goes on.
        self.stats.internal_errors += 1
        log.exception("receiver failed releasing %d in-order packets of a batch; they were dropped", n)

    def _tap(self, datagrams, nows: list[float]) -> None:
        """The batch's datagrams (with the arrival times used) to ``on_datagram_batch`` once, to ``on_datagram`` one by one."""
        taps = [d if type(d.data) is bytes and d.arrival_time == now else self._datagram(d.data, now, d.source)
                for d, now in zip(datagrams, nows)]
        if self._on_datagram_batch:
            self._call(self._on_datagram_batch, taps)
        if self._on_datagram_each:
            for d in taps:
                self._call(self._on_datagram_each, d)

    def _take_fast(self, datas: list, nows: list[float], columns: BatchColumns, offset: int) -> TakenBatch:
        """Sequence the batch's fast rows (not released yet); ``slow`` lists ``(position, packet or DecodeError)`` of the rest.

        The batch is datagrams ``offset ..`` of the joined batch ``columns`` were decoded from.
        """
        return take_fast_rows(self._lane, datas, nows, columns, offset)

    def feed_slow(self, datas: list, nows: list[float], slow: list) -> None:
        """The per-datagram path for ``slow``, with the timeouts checked at every datagram's arrival, in order.

        A timeout check at a time no later than one already made, with nothing
        fed since, releases nothing (timeouts only grow with time), so it is skipped.
        """
        holding = self._holding
        if not slow and not holding:
            return
        k, last = 0, -math.inf
        for i, now in enumerate(nows):
            try:
                if k < len(slow) and slow[k][0] == i:
                    self._dispatch(slow[k][1], datas[i], now)
                    k += 1
                    last = -math.inf
                if holding and now > last:
                    self._expire(now)
                    last = now
            except Exception:
                self.stats.internal_errors += 1
                log.exception("receiver failed on a datagram; it was dropped")

    def _feed(self, data, now: float) -> None:
        self._dispatch(decode_one(data), data, now)

    def _dispatch(self, packet, data, now: float) -> None:
        """Count a decode error, or hand the packet to its node's channel."""
        if isinstance(packet, DecodeError):
            exc = packet
            self.stats.decode_errors[exc.reason] += 1
            ch = self._channels.get(exc.node_hint) if exc.node_hint is not None else None
            if ch is not None:
                if exc.reason == "crc":
                    ch.stats.crc_errors += 1
                else:
                    ch.stats.malformed += 1
            return
        packet = receiver_view(packet)  # the version hook: a v2 packet arrives as its samples
        ch = self._channels.get(packet.node_id)
        if ch is None:
            self.stats.unknown_nodes[packet.node_id] += 1
            return
        crc = int.from_bytes(bytes(data)[-CRC_SIZE:], "little")
        ch.accept(packet, crc, now)

    def _expire(self, now: float) -> None:
        # Only channels that hold packets can release any: visited in configuration order, as all were before. A
        # channel waiting for a timeout that has not come is skipped (_NodeChannel.drain): at a session's start every
        # node holds its first packet for the timeout, and this runs at every datagram.
        holding = self._holding
        if not holding:
            return
        tmo = self.body.receiver.reorder_timeout
        for i in sorted(holding):
            ch = self._ordered[i]
            since = ch.waiting_since
            if since is not None and (tmo is None or now - since < tmo):
                continue
            if ch.buffer:
                ch.drain(now)
            if not ch.buffer:
                holding.discard(i)

    def poll(self, now: float | None = None) -> int:
        """Release packets whose reorder timeout has passed; return the segment updates released."""
        if not self._holding:
            return 0  # nothing held, nothing to time out (a group polls every member after every feed)
        before = self.stats.segment_updates
        try:
            self._expire(self._time(now))
        except Exception:
            self.stats.internal_errors += 1
            log.exception("receiver poll failed")
        return self.stats.segment_updates - before

    def flush(self) -> int:
        """Release every held packet (end of a session or recording); return the updates released."""
        before = self.stats.segment_updates
        for ch in self._channels.values():
            try:
                ch.flush()
            except Exception:
                self.stats.internal_errors += 1
                log.exception("receiver flush failed")
        return self.stats.segment_updates - before

    # -- output ----------------------------------------------------------------------------

    def _publish_segment(self, ch: _NodeChannel, update: SegmentUpdate) -> None:
        self.stats.segment_updates += 1
        self._call(self._on_segment, update)
        if self._on_segment_wrapped:
            self._call(self._on_segment_wrapped, SegmentBatch.from_updates([update]))
        if self._in_joint[ch.index]:
            self._publish_joints(self._joint_bank.evaluate(ch.index, self.clock()))

    def _publish_batch(self, batch: SegmentBatch) -> None:
        """Publish the fast path's released packets: the batch to those taking it, its updates to the others; then the joints."""
        self._publish_segments(batch)
        # The tracks take the rows and every joint is evaluated after each packet, in release order, in one call.
        self._publish_joints(self._joint_bank.update_batch(batch))

    def _publish_segments(self, batch: SegmentBatch, rows: np.ndarray | None = None, offset: int = 0) -> None:
        """``batch`` to the segment listeners, each packet's published - arrival time first in its node's latency
        window (the one float64 subtraction _release makes). ``rows - offset``: the packets' channels, when known."""
        self._latencies.append_waits(self._lane.chan_of_node[batch.node_id] if rows is None else rows, offset,
                                     batch.arrival_time, batch.published_time)
        self.stats.segment_updates += len(batch)
        self._deliver(batch, self._on_segment_batch, self._on_segment_each)

    def _publish_joints(self, joints) -> None:
        """A :class:`~.joint_batch.JointBatch` (or None: no new rows) to the joint listeners."""
        if joints is None:
            return
        self.stats.joint_updates += len(joints)
        self._deliver(joints, self._on_joint_batch, self._on_joint_each)

    def _deliver(self, batch, on_batch, on_each) -> None:
        """``batch`` whole to the listeners that take batches, one update at a time to the others."""
        if on_batch:
            self._call(on_batch, batch)
        if on_each:
            for update in batch.updates():
                self._call(on_each, update)

    def share_banks(self, bank_rows, joint_slice) -> None:
        """Take the estimator rows and joint tracks a :class:`~.receiver_group.ReceiverGroup` holds for this receiver."""
        self._lane.bank = bank_rows
        self._joint_bank = joint_slice
        for ch in self._ordered:
            ch.track = joint_slice.track(ch.index)

    def publish_released(self, segments: SegmentBatch, joints, rows: np.ndarray | None = None, offset: int = 0) -> None:
        """Publish packets released outside :meth:`feed_batch` (a group's share): ``segments``, then ``joints`` (or None).

        ``rows - offset`` (int64, optional): the packets' channels (a group's channels and this member's first).
        """
        self._publish_segments(segments, rows, offset)
        self._publish_joints(joints)

    @property
    def channels(self) -> tuple:
        """The nodes' channels in configuration order (a :class:`~.receiver_group.ReceiverGroup` builds its lane on them)."""
        return tuple(self._ordered)

    @property
    def seq_table(self) -> SeqTable:
        """The channels' sequencing state (a :class:`~.receiver_group.ReceiverGroup` joins its members')."""
        return self._seq_table

    @property
    def fast_lane(self) -> FastLane:
        """The batched path's :class:`~.fast_path.FastLane` over this receiver's channels."""
        return self._lane

    @property
    def joint_bank(self):
        """The :class:`~.joint_batch.JointBank` (or a group's :class:`~.joint_batch.JointSlice`) holding the tracks and joints."""
        return self._joint_bank

    def _publish_correction(self, ch: _NodeChannel, correction) -> None:
        if self._on_correction:
            self._call(self._on_correction, correction)

    # -- inspection ------------------------------------------------------------------------

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(self._channels)

    def node_stats(self, node_id: int) -> NodeStats:
        """Live counters of node ``node_id`` (``KeyError`` for an unconfigured id)."""
        return self._channels[node_id].stats

    def pending(self, node_id: int) -> int:
        """Packets of ``node_id`` held in its jitter buffer."""
        return self._channels[node_id].pending

    def session(self, node_id: int) -> int:
        """How many restarts/resyncs node ``node_id`` has had."""
        return self._channels[node_id].session

    def v2_counts(self, node_id: int) -> dict | None:
        """Node ``node_id``'s wire-v2 bridge counters (``statistics()["nodes"][id]["v2"]``), None for a v1 strategy."""
        bridge = self._channels[node_id].v2
        return None if bridge is None else bridge.as_dict()

    def estimator(self, node_id: int) -> LossTolerantEstimator:
        """The live estimator of node ``node_id`` (read it; do not drive it)."""
        return self._channels[node_id].estimator

    def statistics(self, latency: bool = True) -> dict:
        """A JSON-friendly snapshot: global counters and ``nodes`` → per-node counters (plus ``segment``, ``pending``).

        ``latency=False`` leaves out the per-node latency percentiles (cheap enough for a live loop).
        """
        out = self.stats.as_dict()
        out["nodes"] = {
            nid: {"segment": ch.segment, "pending": ch.pending, "session": ch.session, **ch.stats.as_dict(latency),
                  **({"v2": self.v2_counts(nid)} if ch.v2 is not None else {})}
            for nid, ch in self._channels.items()
        }
        return out


async def consume(queue: DatagramQueue, receiver: Receiver, *, poll_interval: float = 0.05, stop: asyncio.Event | None = None) -> None:
    """Feed ``receiver`` from ``queue`` until ``stop`` is set, polling at least every ``poll_interval`` s.

    The serve loop: transports put datagrams in the queue, this task owns the
    receiver and feeds it everything queued at each wake-up in one
    :meth:`Receiver.feed_batch`. On stop the receiver is flushed.
    """
    if not (isinstance(poll_interval, (int, float)) and poll_interval > 0):
        raise ValueError(f"poll_interval must be a positive number of seconds, got {poll_interval!r}")
    while stop is None or not stop.is_set():
        try:
            batch = await asyncio.wait_for(queue.get_batch(), poll_interval)
        except asyncio.TimeoutError:
            receiver.poll()
            continue
        receiver.feed_batch(batch)
        receiver.poll()
    receiver.flush()
