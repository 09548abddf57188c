"""Several receivers (one per body, i.e. per radio network of up to 256 node ids) fed by one call per wake-up.

A serve process for 2,000 nodes runs eight :class:`~.receiver.Receiver`
objects (the node id is one byte). Fed one by one, a wake-up made eight
calls of about eight datagrams each, and the fixed cost of a call (the
estimator bank's and the joint bank's compiled calls and the NumPy around
them, building the batch objects) was paid eight times. A
:class:`ReceiverGroup` pays it once: its members keep their own channels,
counters, listeners, source pins and per-datagram path, but

* one :class:`~wsnmocap.hybrid.bank.EstimatorBank` holds every member's
  estimators (a member's fast lane reaches its rows through
  :class:`~.fast_path.BankRows`), and
* one :class:`~.joint_batch.JointBank` holds every member's segment tracks and
  joints (a member reaches its part through a :class:`~.joint_batch.JointSlice`),

so :meth:`ReceiverGroup.feed` sequences each member's datagrams as its own
``feed_batch`` does, releases the fast rows of all members with one
estimator call and one joint call, and publishes each member's share to that
member's listeners (a :class:`~.updates.SegmentBatch` and a
:class:`~.joint_batch.JointBatch` naming the member's own segments and
joints). Per node every value and counter is what feeding the member alone
with ``feed_batch`` gives, bit for bit (tests/test_receiver_group.py): the
same kernels on the same rows in the same order per node; members share no
state. A member can still be fed alone (``feed``, ``feed_batch``) at any time.

:func:`consume_group` is the serve loop's receive task for a group: one task
drains every member's :class:`~.transports.DatagramQueue` at each wake-up.
Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .channel import SeqTable
from .fast_path import BankRows, FastLane, take_joined_rows
from .joint_batch import join_banks
from .pinning import SourcePinning
from .receiver import Receiver, BatchColumns
from .transports import DatagramQueue

__all__ = ["ReceiverGroup", "SharedReceiveLoop", "check_members", "consume_group"]

log = logging.getLogger("wsnmocap.streaming.receiver")


def _joined_sequencing(receivers: list[Receiver]):
    """The members' sequencing tables joined (:meth:`~.channel.SeqTable.joined`), or None when their sequencing
    settings differ (each member then sequences its own part: one compiled call takes one set of settings)."""
    if len({(rx.body.receiver.history_packets, rx.body.receiver.resync_after, rx.body.receiver.jump_tolerance)
            for rx in receivers}) != 1:
        return None
    return SeqTable.joined([rx.seq_table for rx in receivers])


def check_members(members: Sequence) -> list[Receiver]:
    """The receivers of ``members`` when they can form a :class:`ReceiverGroup` (``ValueError`` naming the member otherwise)."""
    if not members:
        raise ValueError("members must name at least one receiver")
    receivers = [m.receiver if isinstance(m, SourcePinning) else m for m in members]
    for i, rx in enumerate(receivers):
        if not isinstance(rx, Receiver):
            raise ValueError(f"members[{i}] must be a Receiver or a SourcePinning, got {type(members[i]).__name__}")
    if len({id(rx) for rx in receivers}) != len(receivers):
        raise ValueError("members: the same receiver appears twice")
    first = receivers[0]
    for i, rx in enumerate(receivers):
        b = rx.body
        if rx.clock is not first.clock:
            raise ValueError(f"members[{i}]: every receiver must use the same clock (one publication time per wake-up)")
        if (b.samples_per_packet, b.rate) != (first.body.samples_per_packet, first.body.rate):
            raise ValueError(f"members[{i}]: samples_per_packet and rate must be those of members[0] "
                             f"({first.body.samples_per_packet}, {first.body.rate}), got ({b.samples_per_packet}, {b.rate})")
        if rx.joint_bank.keep != first.joint_bank.keep:
            raise ValueError(f"members[{i}]: banks must keep the same number of rows per track to share one bank, "
                             f"got {sorted({first.joint_bank.keep, rx.joint_bank.keep})}")
    return receivers


class ReceiverGroup:
    """Members (each a :class:`~.receiver.Receiver` or the :class:`~.pinning.SourcePinning` in front of one) fed together.

    The members' receivers must share one clock and have the same samples per
    packet, rate and track length (``ValueError`` otherwise). Building the
    group moves their estimators and tracks into the shared banks (values
    copied, nothing reset); a later group over the same receivers takes them
    over again.
    """

    def __init__(self, members: Sequence[Receiver | SourcePinning]):
        self.members = list(members)
        self.receivers = check_members(self.members)
        first = self.receivers[0]
        self.clock = first.clock
        self._P = first.body.samples_per_packet
        channels, self._offsets = [], []
        for rx in self.receivers:
            self._offsets.append(len(channels))
            channels += rx.channels
        # The joint bank first: it refuses unequal track lengths before any estimator moves.
        self._joints, slices = join_banks([rx.joint_bank for rx in self.receivers])
        self._seq = _joined_sequencing(self.receivers)
        self._lane = FastLane(channels, first.body, seq_table=self._seq)
        for rx, off, part in zip(self.receivers, self._offsets, slices):
            rx.share_banks(BankRows(self._lane.bank, off), part)
        self._slices = slices
        self._members_to = np.arange(len(self.members) + 1)  # member numbers 0 .. len: a batch's groups split by owner
        # The group channel of each (member, node-id byte), -1 for none: one look-up for a joined batch.
        self._chan_of = np.stack([np.where(rx.fast_lane.chan_of_node >= 0, rx.fast_lane.chan_of_node + off, -1)
                                  for rx, off in zip(self.receivers, self._offsets)])

    def feed(self, batches: Sequence[Sequence]) -> int:
        """Feed ``batches[i]`` (member ``i``'s datagrams, :class:`~.transports.Datagram`, maybe none); return the segment updates released.

        Each member gets what its own ``feed_batch`` of ``batches[i]`` gives
        it (pins first when the member is a :class:`~.pinning.SourcePinning`);
        the fast rows of all members are released together, then each
        member's per-datagram rest, member by member.
        """
        if len(batches) != len(self.members):
            raise ValueError(f"batches must have one entry per member ({len(self.members)}), got {len(batches)}")
        before = sum(rx.stats.segment_updates for rx in self.receivers)
        arrived = []
        for i, (member, datagrams) in enumerate(zip(self.members, batches)):
            if not datagrams:
                continue
            run = member.admit(datagrams)[1] if isinstance(member, SourcePinning) else datagrams
            if run:
                arrived.append((i, *self.receivers[i].arrive(run)))
        if not arrived:
            return sum(rx.stats.segment_updates for rx in self.receivers) - before
        # One decode for the whole wake-up (member after member).
        datas = [d for _, ds, _ in arrived for d in ds]
        try:
            columns = BatchColumns.of(datas, self._P)
        except Exception:
            columns = None  # each member decodes its own part (and counts its own failure)
        if self._seq is not None and columns is not None:
            shares, slow, fast = self._take_joined(arrived, datas, columns)
        else:
            shares, slow, fast = self._take_each(arrived, columns)
        if shares:
            self._release(shares, *fast)
        for (i, ds, nows), rest in zip(arrived, slow):
            if rest is not None:
                self.receivers[i].feed_slow(ds, nows, rest)
        return sum(rx.stats.segment_updates for rx in self.receivers) - before

    def _take_joined(self, arrived: list, datas: list, columns) -> tuple:
        """Every member's part sequenced in one compiled call on the joined table: ``(shares, slow, fast rows)``.

        ``shares``: ``(member, fast rows)`` of the members with any, in row order; ``slow[m]``: part
        ``m``'s per-datagram rest (None: the part failed and was dropped).
        """
        try:
            t = take_joined_rows(self._lane, self._chan_of, [i for i, _, _ in arrived], [len(ds) for _, ds, _ in arrived],
                                 datas, [x for _, _, nows in arrived for x in nows], columns)
        except Exception:
            for i, ds, _ in arrived:
                self.receivers[i].take_failed(len(ds))
            return [], [None] * len(arrived), None
        shares = [(i, n) for (i, _, _), n in zip(arrived, t.taken) if n]
        return shares, t.slow, (t.raw, t.chans, t.us, t.arrivals, t.ci, t.u)

    def _take_each(self, arrived: list, columns) -> tuple:
        """:meth:`_take_joined` member by member (the members' sequencing settings differ, or the decode failed)."""
        shares, slow, taken, offset = [], [], [], 0
        for i, datas, nows in arrived:
            t = self.receivers[i].take_batch(datas, nows, columns, offset)
            offset += len(datas)
            slow.append(None if t is None else t.slow)
            if t is not None and t.chans:
                shares.append((i, len(t.chans)))
                taken.append((i, t))
        if not taken:
            return [], slow, None
        off = self._offsets
        raw = taken[0][1].readings[[j for _, t in taken for j in t.rows]]  # every member's rows of the one decode
        return shares, slow, (raw, [off[i] + c for i, t in taken for c in t.chans], [u for _, t in taken for u in t.us],
                              np.concatenate([t.arrivals for _, t in taken]))

    def _release(self, shares: list, raw, chans: list, us: list, arrivals: np.ndarray, ci=None, u=None) -> None:
        """The fast rows of the members in ``shares``: one estimator call, one joint call, then each member's share published.

        ``shares``: ``(member, rows)`` in row order; ``raw``, group channels ``chans``, numbers ``us`` and
        ``arrivals`` of all their rows (``ci``, ``u``: ``chans`` and ``us`` as int64 arrays, when made). Each member's share is stamped (``published_time`` of its segments
        and joints, which its nodes' latency statistics keep) when it is handed to the member's listeners:
        after the estimators, the joints and the listeners of the members before it.
        """
        try:
            ci = np.array(chans, dtype=np.int64) if ci is None else ci
            batch = self._lane.release(raw, chans, us, arrivals, self.clock(), ci, u)
            joints = self._joints.update_rows(ci, batch.session, batch.start, batch.t, batch.q, batch.in_gap, batch.published_time)
            # Groups come ordered by member: member i's are bounds[i]:bounds[i + 1].
            bounds = None if joints is None else np.searchsorted(self._joints.owners[joints.joint], self._members_to).tolist()
        except Exception:
            for i, n in shares:
                self.receivers[i].fast_rows_failed(n)
            return
        k, clock, offsets = 0, self.clock, self._offsets
        for i, n in shares:
            # Stamped now, not at the wake-up's start: a big wake-up's estimator and joint work (and the members
            # before this one) is part of the wait its packets see, so arrival→published must include it.
            when = clock()
            self.receivers[i].publish_released(
                batch.packets(k, k + n, when), None if joints is None else self._slices[i].part(joints, bounds[i], bounds[i + 1], when),
                ci[k:k + n], offsets[i])
            k += n

    def poll(self, now: float | None = None) -> int:
        """Every member's :meth:`~.receiver.Receiver.poll`; the segment updates released.

        Called after every feed: the receivers directly (a :class:`~.pinning.SourcePinning`'s ``poll`` only
        forwards). A receiver holding no packets returns 0 at once (``Receiver.poll``'s early return, the one
        home of that rule).
        """
        return sum([rx.poll(now) for rx in self.receivers])

    def flush(self) -> int:
        """Every member's :meth:`~.receiver.Receiver.flush`; the segment updates released."""
        return sum(m.flush() for m in self.members)


async def _wake_up(queues, ready: asyncio.Event, poll_interval: float) -> bool:
    """Wait until a queue holds datagrams (True) or ``poll_interval`` passed (False)."""
    if any(q.qsize() for q in queues):
        return True
    ready.clear()
    try:
        await asyncio.wait_for(ready.wait(), poll_interval)
    except asyncio.TimeoutError:
        return False
    return True


def _check_poll_interval(poll_interval) -> None:
    if not (isinstance(poll_interval, (int, float)) and poll_interval > 0):
        raise ValueError(f"poll_interval must be a positive number of seconds, got {poll_interval!r}")


async def consume_group(queues: Sequence[DatagramQueue], group: ReceiverGroup, *, poll_interval: float = 0.05,
                        stop: asyncio.Event | None = None) -> None:
    """:func:`~.receiver.consume` for a group: member ``i`` is fed from ``queues[i]``, all members at each wake-up.

    The queues are made to share one wake-up event (:meth:`~.transports.DatagramQueue.share_wake_up`).
    On stop every member is flushed.
    """
    _check_poll_interval(poll_interval)
    if len(queues) != len(group.members):
        raise ValueError(f"queues must have one entry per member ({len(group.members)}), got {len(queues)}")
    ready = asyncio.Event()
    for q in queues:
        q.share_wake_up(ready)
    while stop is None or not stop.is_set():
        if await _wake_up(queues, ready, poll_interval):
            group.feed([q.take_all() for q in queues])
        group.poll()
    group.flush()


class SharedReceiveLoop:
    """One receive task for several :class:`~.session.Session` objects on one event loop (one body each).

    A session given ``receive_loop=`` awaits :meth:`serve` instead of running
    its own :func:`~.receiver.consume`: every session attached is a member of
    one :class:`ReceiverGroup` (rebuilt at the task's first wake-up after
    sessions attached, once for all that attached meanwhile), and one task
    feeds all of them at each wake-up.
    """

    def __init__(self, poll_interval: float = 0.05, feed_interval: float = 0.0):
        """``feed_interval`` (s, >= 0): feeds start at least this far apart (0: at every wake-up).

        A feed has a fixed cost (~0.4 ms for 8 members of 250 nodes, whatever it carries): woken at
        every datagram a busy loop feeds a thousand times a second, most of it that fixed cost. Waiting
        until ``feed_interval`` after the last feed's start makes the feeds fewer and bigger (less CPU
        per packet) at the price of up to that much more wait for a wake-up's first datagram.
        """
        _check_poll_interval(poll_interval)
        if not (isinstance(feed_interval, (int, float)) and 0 <= feed_interval < poll_interval):
            raise ValueError(f"feed_interval must be a number of seconds in [0, poll_interval), got {feed_interval!r}")
        self.poll_interval = float(poll_interval)
        self.feed_interval = float(feed_interval)
        self._members: list[_Member] = []  # attach order; the left ones go at the next rebuild
        self._group: ReceiverGroup | None = None
        self._ready: asyncio.Event | None = None
        self._task: asyncio.Future | None = None

    async def serve(self, queue: DatagramQueue, pins: SourcePinning | Receiver, *, stop: asyncio.Event) -> None:
        """Feed ``pins`` from ``queue`` with the other members until ``stop`` is set; then drain the queue and flush.

        Raises what ended the shared task, if it failed.
        """
        if self._ready is None:
            self._ready = asyncio.Event()
        # A member that cannot join fails its own session only; members that left are not asked.
        check_members([m.pins for m in self._members if m.active] + [pins])
        me = _Member(queue, pins)
        self._members.append(me)
        # Built by the task at its next wake-up: sessions attaching together cost one build of the shared banks
        # (2,000 segments' tracks are ~100 MB), not one per session.
        self._group = None
        queue.share_wake_up(self._ready)
        if self._task is None or self._task.done():
            self._task = asyncio.ensure_future(self._run())
        stopped = asyncio.ensure_future(stop.wait())
        try:
            await asyncio.wait({stopped, self._task}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopped.cancel()
            me.active = False
        if self._task.done() and not self._task.cancelled() and self._task.exception() is not None:
            raise self._task.exception()
        rest = queue.take_all()
        if rest:
            pins.feed_batch(rest)
        pins.flush()

    async def _run(self) -> None:
        loop, last_feed = asyncio.get_running_loop(), -math.inf
        while any(m.active for m in self._members):
            # Only the members still served wake the task: a left member's queue may go on filling (its socket
            # closes later) and would make every wait return at once, the task never yielding the event loop.
            woken = await _wake_up([m.queue for m in self._members if m.active], self._ready, self.poll_interval)
            if woken and (wait := last_feed + self.feed_interval - loop.time()) > 0:
                await asyncio.sleep(wait)  # the readers go on queueing meanwhile; the feed takes it all
            # The members as they are now: a session may have attached during the wait (the group is rebuilt).
            # A rebuild leaves out the members that left, so their estimators and tracks are not copied into the
            # new banks again; until then a left member gets nothing: its session drains its own queue.
            if self._group is None:
                self._members = [m for m in self._members if m.active]
                self._group = ReceiverGroup([m.pins for m in self._members])
            if woken:
                last_feed = loop.time()
                self._group.feed([m.queue.take_all() if m.active else [] for m in self._members])
            self._group.poll()
        # Every member left: the next session to attach starts a new task with a new group of its own.
        self._members, self._group = [], None


@dataclass(eq=False)
class _Member:
    """One session attached to a :class:`SharedReceiveLoop`: its queue, its receiver (or pinning), still served."""
    queue: DatagramQueue
    pins: SourcePinning | Receiver
    active: bool = True
