"""One node's channel in the receiver: sequencer, estimator, statistics, orientation track.

Jitter buffer
-------------
With window ``W = reorder_packets``, a missing packet is waited for until a
packet more than ``W`` sequence numbers after it has arrived, or until the
earliest-arrived held packet has waited ``reorder_timeout`` s; it is then
declared lost and the held packets are released in order. A packet that
arrives after its slot was declared lost is dropped and counted as ``late``.
A stream in which every packet arrives before any packet more than ``W``
after it is released exactly as if it had arrived in order. A node's first
packets are held the same way, so the session starts at the lowest sequence
number seen within the window.

Restarts
--------
A node's stream starts a new *session* (estimator reset, clock re-anchored,
counted in ``restarts``) when a packet

* repeats a sequence number still remembered with different contents (a
  true duplicate, e.g. a MAC retransmission, is byte-identical);
* lies more than ``history_packets`` behind, or arrives more than
  ``jump_tolerance`` s later than its sequence number allows (a large
  backwards jump);
* jumps forward by more sample time than has elapsed since the previous
  packet plus ``jump_tolerance`` (a running node cannot send faster than it
  samples);
* carries a sample counter that does not advance by P per sequence number
  (nodes whose counter and sequence number start independently).

One packet is no proof (it may be a stray or very late one, or come from a
second node misconfigured with the same id): it is held as a *candidate*
until the next packet of that node either continues the candidate's stream
(restart confirmed; the new session starts with the candidate) or the old
one (the candidate is dropped as ``stale``). A forward jump of more than
``resync_after`` is handled the same way but counted in ``resyncs``, and so
is a node silent for more than ``resync_after`` s, without waiting for a
second packet. Packets of the old session still held are released first.

Clock model
-----------
Sample times are the node's sample counter divided by the rate, anchored on
the receiver's monotonic clock by the first packet of the session to arrive:
its *last* sample is placed at its arrival time (a node sends a packet right
after its last sample). ``t = a₀ + (c − c₀ − (P − 1)) / rate`` for unwrapped
counter ``c``, anchor counter ``c₀`` and anchor arrival ``a₀``. Radio
latency is not removed and clock drift is not corrected (50 ppm is 0.18 s
per hour); both are the same for all samples of a session, and every restart
or resync re-anchors.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from .. import quaternion as qt
from ..hybrid import LossTolerantEstimator
from .body import BodyConfig, NodeConfig
from .counters import LatencyTable, NodeStats
from .joint_batch import JointBank
from .seq_kernel import NO_NUMBER, take_rows
from .updates import SegmentUpdate
from .v2_channel import live_bridge_for, publish_fills
from .wire import Packet

log = logging.getLogger("wsnmocap.streaming.receiver")

_LOST = -1  # history marker of a slot declared lost


def _signed16(d: int) -> int:
    d &= 0xFFFF
    return d - 0x10000 if d >= 0x8000 else d


class SeqTable:
    """The sequencing state of a receiver's channels as arrays, row ``i`` channel ``i`` (configuration order).

    What the batched path's compiled sequencing (:func:`~.seq_kernel.take_rows`) reads and writes, for
    all channels in one call; a channel's sequencing attributes (``next``, ``highest``, ``anchor_u``, ...)
    are its row of these arrays, so the per-packet path works on the same state. ``fast[i]``: channel
    ``i`` is in the simple state (session started, a number expected, nothing held, no candidate
    restart, no lost run open, no v2 bridge), refreshed after each step of the per-packet path.
    The history is a ring of ``history_packets`` slots per channel: slot ``u % history_packets`` holds
    number ``u`` (its CRC, or -1 for a slot declared lost) while ``u`` is among the last
    ``history_packets`` numbers.
    """

    def __init__(self, n: int, history_packets: int):
        self.next_u = np.full(n, NO_NUMBER, dtype=np.int64)
        self.highest, self.anchor_u, self.anchor_counter, self.session = (np.zeros(n, dtype=np.int64) for _ in range(4))
        self.highest_arrival, self.last_arrival, self.anchor_arrival = (np.zeros(n) for _ in range(3))
        self.fast = np.zeros(n, dtype=np.bool_)
        self.hist_key = np.full((n, int(history_packets)), NO_NUMBER, dtype=np.int64)
        # np.full writes every page now: np.zeros would leave them to be committed in the live loop (counters.LatencyTable).
        self.hist_crc = np.full((n, int(history_packets)), 0, dtype=np.int64)
        self.blocked = np.zeros(n, dtype=np.bool_)  # take_rows's scratch

    @classmethod
    def joined(cls, tables: "list[SeqTable]") -> "SeqTable":
        """One table holding the rows of ``tables`` one after the other; each of ``tables`` becomes a view of its rows.

        A :class:`~.receiver_group.ReceiverGroup` sequences all its members' datagrams in one compiled call
        on the joined table, while each member (its channels, its own ``feed_batch``) keeps reading and
        writing its own rows through its table, now views: both see one state. Values are copied, nothing
        reset; a later join over the same tables takes them over again. The tables must keep the same
        number of history slots (``ValueError`` otherwise).
        """
        sizes = sorted({t.hist_key.shape[1] for t in tables})
        if len(sizes) != 1:
            raise ValueError(f"tables must keep the same number of history slots to be joined, got {sizes}")
        # Every attribute __init__ makes is a per-channel array: all of them are joined, none left per member.
        names = list(vars(tables[0]))
        out = cls.__new__(cls)
        for name in names:
            # np.concatenate writes every value (so every page) now, not in the live loop (see counters.LatencyTable).
            setattr(out, name, np.concatenate([getattr(t, name) for t in tables]))
        start = 0
        for t in tables:
            n = t.next_u.shape[0]
            for name in names:
                setattr(t, name, getattr(out, name)[start:start + n])
            start += n
        return out

    def take(self, chan, is_row, seq, counter, crc, arrival, P: int, rate: float, settings) -> np.ndarray:
        """:func:`~.seq_kernel.take_rows` on these arrays with a receiver's ``settings``: each datagram's number, or NO_NUMBER."""
        out = np.empty(len(chan), dtype=np.int64)
        tol = settings.jump_tolerance
        take_rows(chan, is_row, seq, counter, crc, arrival, self.fast, self.next_u, self.highest, self.highest_arrival,
                  self.last_arrival, self.anchor_u, self.anchor_counter, self.hist_key, self.hist_crc, int(P), float(rate),
                  float(settings.resync_after), np.inf if tol is None else float(tol), self.blocked, out)
        return out


def _row_field(name: str, kind):
    """A channel attribute stored in its row of the :class:`SeqTable` array ``name`` (read as a Python ``kind``)."""

    def get(self):
        return getattr(self.seq_table, name).item(self.row)

    def put(self, value):
        getattr(self.seq_table, name)[self.row] = value

    return property(get, put, doc=f"This channel's {name} ({kind.__name__}), row of :class:`SeqTable`.")


class _NodeChannel:
    """Sequencer, estimator and statistics of one node.

    Its sequencing state is row ``index`` of the receiver's :class:`SeqTable` ``seq_table``, its latency
    window that row of the receiver's :class:`~.counters.LatencyTable` (tables of its own when none are given).
    """

    highest = _row_field("highest", int)
    highest_arrival = _row_field("highest_arrival", float)
    last_arrival = _row_field("last_arrival", float)
    anchor_u = _row_field("anchor_u", int)
    anchor_counter = _row_field("anchor_counter", int)
    anchor_arrival = _row_field("anchor_arrival", float)
    session = _row_field("session", int)

    def __init__(self, cfg: NodeConfig, body: BodyConfig, publish: Callable[["_NodeChannel", SegmentUpdate], None], clock,
                 *, holding: set | None = None, index: int = 0, publish_correction: Callable | None = None,
                 seq_table: SeqTable | None = None, latency_table: LatencyTable | None = None):
        # The receiver's set of channels holding packets (so it visits only those); this channel's key in it.
        self._holding = set() if holding is None else holding
        self.index = index
        self.seq_table = SeqTable(1, body.receiver.history_packets) if seq_table is None else seq_table
        self.row = 0 if seq_table is None else index
        self.cfg = cfg
        self.node_id = cfg.node_id
        self.segment = cfg.segment
        self.P = body.samples_per_packet
        self.rate = body.rate
        self.dt = 1.0 / body.rate
        self.s = body.receiver
        self._history_size = self.s.history_packets
        self.estimator: LossTolerantEstimator = cfg.estimator.build()
        # bridge / bridge+fill (wire v2): the node's own orientation carries gaps across (v2_channel).
        self.v2 = live_bridge_for(cfg.estimator.strategy, self.P, self.dt)
        self._publish_correction = publish_correction
        # A body file's [calibration] turns the node's sensor orientation into its segment's: q ⊗ m⁻¹.
        cal = body.biomechanics.calibration if body.biomechanics is not None else None
        self.mounting_inverse = qt.conjugate(cal.mounting(self.segment)) if cal and self.segment in cal.segments else None
        latencies = LatencyTable(1, self.s.latency_window) if latency_table is None else latency_table
        self.stats = NodeStats(latencies=latencies.window(self.row))
        self.session = 0
        # The segment's orientation track (the receiver swaps in its JointBank's, shared with the joints).
        self.track = JointBank([self.segment], (), int(np.ceil(self.s.track_seconds * self.rate)) + self.P).track(0)
        self._publish = publish
        self._clock = clock
        self._new_session()

    def _new_session(self) -> None:
        self.started = False
        self.highest = 0
        self.highest_arrival = 0.0
        self.next = None
        self.anchor_u = 0
        self.anchor_counter = 0
        self.anchor_arrival = 0.0
        self.last_arrival = 0.0
        self.pending_lost = 0
        self.buffer: dict[int, tuple[Packet, float, int]] = {}
        self.waiting_since: float | None = None  # see drain
        self.seq_table.hist_key[self.row] = NO_NUMBER  # the history forgotten
        # A packet that says the node restarted, waiting for a second one to agree.
        self.candidate: tuple[Packet, float, int, str] | None = None
        self._refresh()

    @property
    def next(self) -> int | None:
        """The sequence number expected next (unwrapped), None before the session's first release."""
        u = self.seq_table.next_u.item(self.row)
        return None if u == NO_NUMBER else u

    @next.setter
    def next(self, u: int | None) -> None:
        self.seq_table.next_u[self.row] = NO_NUMBER if u is None else u

    def _refresh(self) -> None:
        """The table's ``fast`` flag from the state the per-packet path leaves (see :class:`SeqTable`)."""
        self.seq_table.fast[self.row] = (self.started and not self.buffer and self.candidate is None and not self.pending_lost
                                         and self.v2 is None and self.seq_table.next_u.item(self.row) != NO_NUMBER)

    def _history(self, u: int) -> int | None:
        """The CRC remembered for number ``u`` (``_LOST`` for a slot declared lost), or None."""
        slot = u % self._history_size
        return self.seq_table.hist_crc.item(self.row, slot) if self.seq_table.hist_key.item(self.row, slot) == u else None

    def _set_history(self, a: int, b: int, crc: int) -> None:
        """Numbers ``a .. b - 1`` (at most ``history_packets`` of them) remembered with ``crc``."""
        u = np.arange(a, b, dtype=np.int64)
        self.seq_table.hist_key[self.row, u % self._history_size] = u
        self.seq_table.hist_crc[self.row, u % self._history_size] = crc

    def _start(self, packet: Packet, arrival: float) -> None:
        self.started = True
        u = packet.seq
        self.highest = u
        self.highest_arrival = arrival
        self.anchor_u = u
        self.anchor_counter = packet.counter
        self.anchor_arrival = arrival
        self.last_arrival = arrival

    def _restart(self, kind: str) -> None:
        # Whatever the old session still holds is released before the estimator forgets it.
        self.drain(0.0, force=True)
        if kind == "resync":
            self.stats.resyncs += 1
        else:
            self.stats.restarts += 1
        self.estimator.reset()
        if self.v2 is not None:
            publish_fills(self, self.v2.finish())  # the old session's waiting fills, before it is forgotten
            self.v2.reset()
        self.session += 1
        self.track.clear()
        self._new_session()

    @property
    def pending(self) -> int:
        """Packets held: in the jitter buffer, or as an unconfirmed restart."""
        return len(self.buffer) + (self.candidate is not None)

    # -- sequencing ----------------------------------------------------------------------

    def _late_by(self, u: int, arrival: float) -> float:
        """How much later than its neighbour ``highest`` allows packet ``u`` arrives, s."""
        return arrival - (self.highest_arrival - (self.highest - u) * self.P / self.rate)

    def _classify(self, packet: Packet, crc: int, arrival: float, u: int) -> str:
        s = self.s
        if packet.counter != (self.anchor_counter + self.P * (u - self.anchor_u)) & 0xFFFF:
            return "restart"
        held = self.buffer.get(u)
        if held is not None:
            return "duplicate" if held[2] == crc else "restart"
        if u > self.highest:
            jump = (u - self.highest) * self.P / self.rate
            if jump > s.resync_after:
                return "resync"
            if s.jump_tolerance is not None and jump > (arrival - self.highest_arrival) + s.jump_tolerance:
                return "restart"
            return "new"
        if self.next is not None and u < self.next:
            h = self._history(u)
            if h is not None and h != _LOST:
                return "duplicate" if h == crc else "restart"
            if h is None and u < self.next - s.history_packets:
                return "restart"
            if s.jump_tolerance is not None and self._late_by(u, arrival) > s.jump_tolerance:
                return "restart"
            return "late"
        if s.jump_tolerance is not None and self._late_by(u, arrival) > s.jump_tolerance:
            return "restart"
        return "new"

    def accept(self, packet: Packet, crc: int, arrival: float) -> None:
        """Take one valid packet of this node; releases what the jitter buffer lets go."""
        self.waiting_since = None
        try:
            self._accept(packet, crc, arrival)
        finally:
            self._refresh()

    def _accept(self, packet: Packet, crc: int, arrival: float) -> None:
        st = self.stats
        if packet.samples_per_packet != self.P:
            st.wrong_size += 1
            return
        st.packets += 1
        if self.started and arrival - self.last_arrival > self.s.resync_after:
            self._drop_candidate()
            self._restart("resync")
        self.last_arrival = max(self.last_arrival, arrival)
        if not self.started:
            self._start(packet, arrival)
            self._hold(packet.seq, packet, arrival, crc)
            return
        u = self.highest + _signed16(packet.seq - self.highest)
        verdict = self._classify(packet, crc, arrival, u)
        if verdict == "duplicate":
            st.duplicates += 1
            return
        if verdict == "late":
            st.late += 1
            return
        if verdict in ("restart", "resync"):
            cand = self.candidate
            if cand is not None and cand[2] == crc:
                st.duplicates += 1
                return
            if cand is None or not self._confirms(cand, packet, arrival):
                # One packet is no proof: hold it until the next one agrees with it.
                self._drop_candidate()
                self.candidate = (packet, arrival, crc, verdict)
                return
            self.candidate = None
            self._restart(cand[3])
            self._start(cand[0], cand[1])
            self._hold(cand[0].seq, cand[0], cand[1], cand[2], drain=False)
            u = self.highest + _signed16(packet.seq - self.highest)
        elif self.candidate is not None and verdict == "new":
            # The old stream goes on: the candidate was a stray packet.
            self._drop_candidate()
        self._hold(u, packet, arrival, crc)

    def _hold(self, u: int, packet: Packet, arrival: float, crc: int, drain: bool = True) -> None:
        self.last_arrival = max(self.last_arrival, arrival)
        if u < self.highest:
            self.stats.reordered += 1
        elif u > self.highest:
            self.highest = u
            self.highest_arrival = arrival
        self.buffer[u] = (packet, arrival, crc)
        self._holding.add(self.index)
        if drain:
            self.drain(arrival)

    def _confirms(self, cand, packet: Packet, arrival: float) -> bool:
        """Does ``packet`` continue the stream that candidate ``cand`` started?"""
        c = cand[0]
        d = _signed16(packet.seq - c.seq)
        if d == 0 or abs(d) > self.s.reorder_packets + 1:
            return False
        if packet.counter != (c.counter + self.P * d) & 0xFFFF:
            return False
        tol = self.s.jump_tolerance
        return tol is None or d * self.P / self.rate <= (arrival - cand[1]) + tol

    def _drop_candidate(self) -> None:
        if self.candidate is not None:
            self.stats.stale += 1
            self.candidate = None

    def _timed_out(self, now: float) -> bool:
        tmo = self.s.reorder_timeout
        return tmo is not None and now - min(item[1] for item in self.buffer.values()) >= tmo

    def drain(self, now: float, force: bool = False) -> None:
        """Release held packets whose turn has come (all of them with ``force``).

        When it leaves packets held that only a timeout can release (nothing else changes them until
        the next :meth:`accept`, drain or :meth:`flush`), ``waiting_since`` is the oldest one's arrival;
        else None. A drain at ``now`` with ``now - waiting_since < reorder_timeout`` then releases
        nothing (the same test as the timeout's), so a receiver's timeout check skips the channel.
        """
        self.waiting_since = None
        try:
            changed = self._drain(now, force)
        except BaseException:
            self._refresh()
            raise
        # A drain that released nothing left a non-empty buffer as it was, and so the fast flag (False).
        if changed or not self.buffer:
            self._refresh()

    def _drain(self, now: float, force: bool) -> bool:
        """:meth:`drain`'s work; whether it released or declared lost anything."""
        changed = False
        w = self.s.reorder_packets
        buf = self.buffer
        # next and highest read from the table's rows directly: a receiver's timeout check drains every holding
        # channel at every datagram, so at a session's start (all channels hold) this runs ~10^5 times a second.
        next_u, highest, r = self.seq_table.next_u, self.seq_table.highest, self.row
        while buf:
            u = next_u.item(r)
            if u == NO_NUMBER:
                m = min(buf)
                if force or highest.item(r) - m >= w or self._timed_out(now):
                    next_u[r] = u = m
                    changed = True
                else:
                    self.waiting_since = min(item[1] for item in buf.values())
                    return changed
            item = buf.pop(u, None)
            if item is not None:
                self._release(u, *item)
            elif force or self._timed_out(now):
                self._declare_lost(u, min(buf))
            elif highest.item(r) - u > w:
                # Only the slots more than the window behind the newest packet are given up.
                self._declare_lost(u, min(min(buf), highest.item(r) - w))
            else:
                self.waiting_since = min(item[1] for item in buf.values())
                return changed
            changed = True
        return True

    def flush(self) -> None:
        """Release everything held, declaring the missing packets lost; drop an unconfirmed restart."""
        self.drain(0.0, force=True)
        self._drop_candidate()
        self._refresh()
        if self.v2 is not None:
            publish_fills(self, self.v2.finish())  # bridge+fill: the fills still waiting for packets

    def _declare_lost(self, u: int, m: int) -> None:
        k = m - u
        self._set_history(max(u, m - self.s.history_packets), m, _LOST)
        self.stats.lost += k
        self.pending_lost += k
        self.next = m

    def take_in_order(self, seq: int, counter: int, crc: int, arrival: float) -> int | None:
        """The batched path's sequencing of a valid v1 packet with ``P`` samples: its unwrapped number, or None.

        A number when this channel is in the simple state (session started,
        nothing held, no candidate restart, no v2 bridge, not silent past
        ``resync_after``) and the packet is the next expected one, with the
        right counter and no implausible jump: then :meth:`accept` would
        release it at once, and the sequencing state and counters are updated
        exactly as :meth:`accept` and :meth:`_release` update them (the
        caller does the rest of the release). None otherwise, with nothing
        changed: the packet must go through :meth:`accept`. One datagram of
        :func:`~.seq_kernel.take_rows` (the batched path takes a wake-up's datagrams in one call).
        """
        self._refresh()
        one = np.array([self.row], dtype=np.int64)
        u = self.seq_table.take(one, np.ones(1, dtype=np.bool_), np.array([seq], dtype=np.int64),
                                np.array([counter], dtype=np.int64), np.array([crc], dtype=np.int64),
                                np.array([arrival], dtype=np.float64), self.P, self.rate, self.s).item(0)
        if u == NO_NUMBER:
            return None
        self.stats.packets += 1
        self.stats.received += 1
        return u

    def _remember(self, u: int, crc: int) -> None:
        """Packet ``u`` (CRC ``crc``) released: the next one expected is ``u + 1``; the history keeps its CRC."""
        self.next = u + 1
        slot = u % self._history_size
        self.seq_table.hist_key[self.row, slot] = u
        self.seq_table.hist_crc[self.row, slot] = crc

    # -- estimation ----------------------------------------------------------------------

    def _finish_fills_after_failure(self) -> list:
        """The waiting fills, completed with the packets they have, before a failed estimator forgets them."""
        try:
            return self.v2.finish()
        except Exception:
            log.exception("node %d: waiting bridge+fill corrections lost with the failed estimator", self.node_id)
            return []

    def _release(self, u: int, packet: Packet, arrival: float, crc: int) -> None:
        st = self.stats
        st.received += 1
        self._remember(u, crc)
        if self.pending_lost:
            # A run may have been given up in several steps; it ends here.
            st.burst_lengths[self.pending_lost] += 1
        lam = self.pending_lost * self.P
        self.pending_lost = 0
        P = self.P
        sensors = self.cfg.sensors
        gyr, acc, mag, sat = sensors.to_si_saturated(packet.raw)
        n_sat = int(np.count_nonzero(sat))
        if lam:
            sat = np.concatenate((np.zeros(lam, dtype=bool), sat))
        st.saturated_samples += n_sat
        est = self.estimator
        fills = ()
        try:
            if self.v2 is None:
                res = est.push_packet(gyr, acc, mag, dt=self.dt, lost_before=lam)
            else:
                res, fills = self.v2.push(est, u, packet, gyr, acc, mag, lam)
            q, in_gap = res.q, res.in_gap
        except Exception:
            log.exception("estimator of node %d failed; re-initialising it", self.node_id)
            q, in_gap = np.full((lam + P, 4), np.nan), np.zeros(lam + P, dtype=bool)
            in_gap[:lam] = True
            est.reset()
            if self.v2 is not None:
                fills = self._finish_fills_after_failure()
                self.v2.reset()
            st.filter_resets += 1
        if self.mounting_inverse is not None:
            q = qt.multiply(q, self.mounting_inverse)
        f = est.filter
        if f.initialized and not np.all(np.isfinite(f.q)):
            # Finite counts cannot do this with the shipped filters; never let it persist.
            est.reset()
            st.filter_resets += 1
        c0 = self.anchor_counter + (u - self.anchor_u) * P
        idx = np.arange(c0 - lam, c0 + P, dtype=np.int64)
        t = self.anchor_arrival + (idx - (self.anchor_counter + P - 1)) / self.rate
        now = self._clock()
        update = SegmentUpdate(
            node_id=self.node_id, segment=self.segment, seq=packet.seq, session=self.session,
            sample_index=idx, t=t, q=q, in_gap=in_gap, lam=lam, saturated=sat,
            arrival_time=arrival, published_time=now,
        )
        st.latencies.append(now - arrival)
        self.track.append(t, q, in_gap)
        self._publish(self, update)
        publish_fills(self, fills)
