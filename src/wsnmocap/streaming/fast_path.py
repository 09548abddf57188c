"""The batched receive path's common case, a batch at a time: in-order v1 packets of nodes in the simple state.

:meth:`~.receiver.Receiver.feed_batch` splits a batch in two. The **fast
rows** are the valid version-1 packets (:func:`~.batch_decode.v1_columns`)
that their node's channel would release at once and alone
(:meth:`~.channel._NodeChannel.take_in_order`: session started, nothing held,
no candidate restart, the next expected sequence number, no v2 bridge). Every
other datagram, and every later datagram of a node once one of its datagrams
was not a fast row, goes through the per-datagram path (``_dispatch``,
``ch.accept``), so each node's packets are still sequenced in arrival order.

The fast rows are released together (:class:`FastLane`): raw counts → SI
and saturation for all rows (:func:`_si_rows`: :func:`~.wire.counts_to_si_rows`'s arithmetic, compiled
with the gyr/acc/mag split; tests/test_fast_path_kernels.py holds the two together bit for bit), the
estimators (:class:`~wsnmocap.hybrid.bank.EstimatorBank` over the nodes
whose estimator it can run, ``push_packet`` for the others), the mounting
inverse, sample indices and times, latency; one
:class:`~.updates.SegmentBatch` is published (the receiver's
:class:`~.joint_batch.JointBank` then appends its rows to the tracks and
evaluates the joints, in one call). Per node, every value
(quaternions, gap flags, λ, sample indices, times, saturation) and every
counter is what the per-datagram path gives, bit for bit
(tests/test_receiver_batch.py). A node with several fast rows in one batch
has them estimated in *rounds* (round ``r`` = each node's ``r``-th row), so
each estimator sees its packets in order and its state is checked between
them as after every packet. Quaternions are Hamilton, scalar first
``[w, x, y, z]``, sensor→ENU (segment→ENU with a ``[calibration]``).
"""

from __future__ import annotations

import bisect
import logging
from typing import NamedTuple

import numpy as np
from numba import njit

from .. import quaternion as qt
from ..filters import layout
from ..hybrid.bank import EstimatorBank, NotBankableError
from .batch_decode import decode_one, packet_of_columns, v1_columns
from .seq_kernel import NO_NUMBER
from .updates import SegmentBatch, _built
from .wire import DecodeError

__all__ = ["BankRows", "BatchColumns", "FastLane", "JoinedTake", "TakenBatch", "make_bank", "take_fast_rows", "take_joined_rows"]

log = logging.getLogger("wsnmocap.streaming.receiver")


class TakenBatch(NamedTuple):
    """A batch after sequencing: its datagrams' bytes and arrival times, the per-datagram rest, and the fast rows.

    The fast rows' readings are ``readings[rows]`` (``rows``: rows of the columns the batch was
    sequenced from), ``chans`` their channel indices, ``us`` unwrapped sequence numbers and
    ``arrivals`` (float64 array), in batch order: with ``raw`` what :meth:`.fast_path.FastLane.release` takes.
    """

    datas: list
    nows: list
    slow: list
    readings: np.ndarray
    rows: list
    chans: list
    us: list
    arrivals: np.ndarray

    @property
    def raw(self) -> np.ndarray:
        """``(k, P, 9)`` int16 readings of the fast rows."""
        return self.readings[self.rows]


class BatchColumns(NamedTuple):
    """:func:`~.batch_decode.v1_columns` of a wake-up's datagrams, with their positions as a list (for the batch cuts).

    Row ``j`` is datagram ``rows[j]`` of the joined batch; a :class:`~.receiver_group.ReceiverGroup`
    decodes all members' datagrams at once, member after member.
    """

    cols: object
    rows: list

    @classmethod
    def of(cls, datas: list, samples_per_packet: int) -> "BatchColumns":
        c = v1_columns(datas, samples_per_packet)
        return cls(c, c.rows.tolist())


class _Taken(NamedTuple):
    """:func:`_take_rows`'s answer: the fast rows (column rows ``j``, channels, numbers, arrival times as a float64
    array), per datagram whether it was taken, and the rest (``slow``: ``(position, packet or DecodeError)``, in batch
    order); ``ci`` and ``u`` are ``chans`` and ``us`` as int64 arrays (the release takes them so, without converting
    the lists back)."""

    j: np.ndarray
    chans: list
    us: list
    arrivals: np.ndarray
    took: np.ndarray
    slow: list
    ci: np.ndarray
    u: np.ndarray


def _take_rows(lane: "FastLane", datas: list, nows: list[float], columns: BatchColumns, offset: int, chan_of) -> _Taken:
    """Sequence a batch's fast rows in one compiled call (:func:`~.seq_kernel.take_rows`, on ``lane.seq_table``).

    The batch is datagrams ``offset ..`` of the joined batch ``columns`` were decoded from.
    ``chan_of(positions, node_ids)`` is the sequencing row (channel) of the datagrams at ``positions``
    of the batch (None: all of them, in order) naming ``node_ids`` (arrays; or one position and one id),
    -1 for none. A datagram is a fast row when its channel would release it at once and alone; once one
    of a channel's datagrams is not, the channel's later ones follow it on the per-datagram path
    (``slow``), so each node's packets keep their arrival order. The one home of take -> fast/rest for
    a receiver's batch (:func:`take_fast_rows`) and a group's joined batch (:func:`take_joined_rows`).
    """
    cols, rows, n = columns.cols, columns.rows, len(nows)
    j0 = bisect.bisect_left(rows, offset) if offset else 0
    j1 = bisect.bisect_left(rows, offset + n, j0)
    if j1 - j0 == n:  # the common case: every datagram of the batch is a valid v1 row, rows j0 .. j1
        j, is_row, packets = np.arange(j0, j1, dtype=np.int64), None, None
        chan, seq, counter, crc = chan_of(None, cols.node_id[j0:j1]), cols.seq[j0:j1], cols.counter[j0:j1], cols.crc[j0:j1]
    else:
        j, is_row, chan, seq, counter, crc, packets = _mixed_batch(datas, cols, rows, offset, j0, j1, chan_of)
    # The arrival times as one array: the sequencing reads it, the release's batch keeps it (or the fast rows' of it).
    arrival = np.array(nows, dtype=np.float64)
    u = lane.seq_table.take(chan, np.ones(n, dtype=np.bool_) if is_row is None else is_row, seq, counter, crc,
                            arrival, lane.P, lane.rate, lane.settings)
    took = u != NO_NUMBER
    # count_nonzero, not all(): a C loop, where the reduction machinery costs µs on a batch this small.
    if np.count_nonzero(took) == n:  # the common case again: every datagram taken, in order (no selection to make)
        taken = _Taken(j, chan.tolist(), u.tolist(), arrival, took, [], chan, u)
    else:
        fast = np.flatnonzero(took)
        slow = [(i, packets[i] if is_row is not None and not is_row[i] else packet_of_columns(cols, int(j[i])))
                for i in np.flatnonzero(~took).tolist()]
        ci, uf = chan[fast], u[fast]
        taken = _Taken(j[fast], ci.tolist(), uf.tolist(), arrival[fast], took, slow, ci, uf)
    lane.count_taken(taken.chans)
    return taken


def take_fast_rows(lane: "FastLane", datas: list, nows: list[float], columns: BatchColumns, offset: int) -> TakenBatch:
    """Sequence a receiver's batch's fast rows on ``lane``'s channels (not released yet); the rest as ``slow``.

    The batch is datagrams ``offset ..`` of the joined batch ``columns`` were decoded from
    (:func:`_take_rows`, a node's channel by its id byte).
    """
    chan_of_node = lane.chan_of_node
    t = _take_rows(lane, datas, nows, columns, offset, lambda at, node_ids: chan_of_node[node_ids])
    return TakenBatch(datas, nows, t.slow, columns.cols.raw, t.j.tolist(), t.chans, t.us, t.arrivals)


def _mixed_batch(datas, cols, rows: list, offset: int, j0: int, j1: int, chan_of) -> tuple:
    """:func:`_take_rows`'s inputs when some datagrams are not rows ``j0:j1`` of the columns (decoded here, one by one).

    ``(j, is_row, chan, seq, counter, crc, packets)``, one entry per datagram: its column row (0 if none),
    whether it is one, its channel (``chan_of``; -1 for a DecodeError), header fields (0 for the others),
    and ``packets``: datagram position → packet or DecodeError of the decoded ones.
    """
    k = len(datas)
    j = np.zeros(k, dtype=np.int64)
    is_row = np.zeros(k, dtype=np.bool_)
    at = np.array(rows[j0:j1], dtype=np.int64) - offset
    j[at], is_row[at] = np.arange(j0, j1, dtype=np.int64), True
    chan, seq, counter, crc = (np.zeros(k, dtype=np.int64) for _ in range(4))
    chan[:] = -1
    if j1 > j0:
        chan[at], seq[at], counter[at], crc[at] = chan_of(at, cols.node_id[j0:j1]), cols.seq[j0:j1], cols.counter[j0:j1], cols.crc[j0:j1]
    packets = {}
    for i in np.flatnonzero(~is_row).tolist():
        packet = packets[i] = decode_one(datas[i])
        if not isinstance(packet, DecodeError):
            chan[i] = chan_of(i, packet.node_id)
    return j, is_row, chan, seq, counter, crc, packets


class JoinedTake(NamedTuple):
    """A group's joined batch after one sequencing call (:func:`take_joined_rows`).

    ``taken[m]``: how many of part ``m``'s datagrams are fast rows; ``slow[m]``: part ``m``'s
    ``(position in the part, packet or DecodeError)`` for the per-datagram path. The fast rows of
    all parts, part after part: ``raw (k, P, 9)``, group channels ``chans``, numbers ``us``, ``arrivals`` (float64
    array); ``ci``, ``u``: ``chans`` and ``us`` as int64 arrays.
    """

    taken: list
    slow: list
    raw: np.ndarray
    chans: list
    us: list
    arrivals: np.ndarray
    ci: np.ndarray
    u: np.ndarray


def take_joined_rows(lane: "FastLane", chan_of: np.ndarray, parts: list, sizes: list, datas: list, nows: list,
                     columns: BatchColumns) -> JoinedTake:
    """:func:`take_fast_rows` of a group's joined batch, every member's part sequenced in one compiled call.

    Part ``m`` (member ``parts[m]``) is the next ``sizes[m]`` datagrams of ``datas``; ``chan_of[member, node
    id]`` is the group channel (row of ``lane.seq_table``, the members' tables joined) or -1. Channels of
    different members are different rows, so each member's datagrams are sequenced as its own batch would be.
    """
    member_at = np.repeat(np.array(parts, dtype=np.int64), sizes)
    t = _take_rows(lane, datas, nows, columns, 0,
                   lambda at, node_ids: chan_of[member_at if at is None else member_at[at], node_ids])
    slow: list = [[] for _ in parts]
    if len(t.chans) == len(nows):  # the common case: every datagram taken, so each part's count is its size
        return JoinedTake(list(sizes), slow, _rows_of(columns.cols.raw, t.j), t.chans, t.us, t.arrivals, t.ci, t.u)
    ends = np.cumsum(sizes)
    taken = np.diff(np.concatenate([[0], np.cumsum(t.took)[ends - 1]])).tolist()
    if t.slow:
        starts = [0, *ends.tolist()]
        for i, packet in t.slow:
            m = bisect.bisect_right(starts, i) - 1
            slow[m].append((i - starts[m], packet))
    return JoinedTake(taken, slow, _rows_of(columns.cols.raw, t.j), t.chans, t.us, t.arrivals, t.ci, t.u)


def _rows_of(readings: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``readings[j]`` for taken column rows ``j`` (distinct, ascending): all of them, in order, is ``readings`` itself (no copy)."""
    return readings if len(j) == readings.shape[0] else readings[j]


def make_bank(estimators):
    """The compiled :class:`~wsnmocap.hybrid.bank.EstimatorBank` of ``estimators``."""
    return EstimatorBank(estimators)


class BankRows:
    """Rows ``offset ..`` of a shared :class:`~wsnmocap.hybrid.bank.EstimatorBank`, as a lane's own bank.

    A :class:`~.receiver_group.ReceiverGroup` holds its members' estimators in one bank; each
    member's lane reaches its channel ``c`` as the bank's row ``offset + c``.
    """

    def __init__(self, bank: EstimatorBank, offset: int):
        self.bank, self.offset = bank, int(offset)

    def bankable(self, c: int) -> bool:
        return self.bank.bankable(self.offset + c)

    def bankable_rows(self, rows) -> np.ndarray:
        return self.bank.bankable_rows(np.asarray(rows, dtype=np.int64) + self.offset)

    def push_packets(self, rows, *args, **kwargs):
        return self.bank.push_packets(np.asarray(rows, dtype=np.int64) + self.offset, *args, **kwargs)

    def push_packets_into(self, rows, *args):
        return self.bank.push_packets_into(np.asarray(rows, dtype=np.int64) + self.offset, *args)


def _rounds(channels: list[int]) -> list[list[int]]:
    """Row positions grouped so that no channel appears twice in a group, each channel's rows in order."""
    seen: dict[int, int] = {}
    out: list[list[int]] = []
    for r, c in enumerate(channels):
        n = seen.get(c, 0)
        seen[c] = n + 1
        if n == len(out):
            out.append([])
        out[n].append(r)
    return out


class FastLane:
    """Releases a batch's fast rows of the channels ``ordered`` (a receiver's, configuration order)."""

    def __init__(self, ordered, body, seq_table=None):
        """``seq_table``: the channels' sequencing state as one table, row ``c`` channel ``c`` (a group's members'
        tables joined, :meth:`~.channel.SeqTable.joined`); by default the channels' own tables."""
        self.channels = list(ordered)
        self.P = body.samples_per_packet
        self.rate = body.rate
        self.settings = body.receiver
        # The channel of each node-id byte (-1: not configured), and the channels' sequencing state (a receiver's lane
        # has one table; a group's lane spans its members' and only releases).
        self.chan_of_node = np.full(256, -1, dtype=np.int64)
        for ch in self.channels:
            if 0 <= ch.node_id < 256:
                self.chan_of_node[ch.node_id] = ch.index
        self.seq_table = seq_table if seq_table is not None else self.channels[0].seq_table if self.channels else None
        self._stats = [ch.stats for ch in self.channels]
        self._node_ids = np.array([ch.node_id for ch in self.channels], dtype=np.int64)
        self._segments = [ch.segment for ch in self.channels]
        self.scale = np.array([ch.cfg.sensors.scale for ch in self.channels]).reshape(-1, 9)
        self.limit = np.array([ch.cfg.sensors.limit for ch in self.channels]).reshape(-1, 9)
        self._dt = np.array([ch.dt for ch in self.channels], dtype=np.float64)
        self.bank = make_bank([ch.estimator for ch in self.channels])
        # A channel's mounting is fixed when it is built: looked up once, not per row.
        self._any_mounted = any(ch.mounting_inverse is not None for ch in self.channels)
        self._state_runs = [(seq_table, len(self.channels))] if seq_table is not None else _table_runs(self.channels)

    def count_taken(self, chans: list[int]) -> None:
        """The counters :meth:`~.channel._NodeChannel.accept` and ``_release`` move for packets the sequencing took."""
        stats = self._stats
        for c in chans:
            st = stats[c]
            st.packets += 1
            st.received += 1

    # -- release ------------------------------------------------------------------------------

    def release(self, raw: np.ndarray, chans: list[int], us: list[int], arrivals, now: float,
                ci: np.ndarray | None = None, u: np.ndarray | None = None) -> SegmentBatch:
        """Release fast rows: ``raw (k, P, 9)`` of channels ``chans`` (``ci``: as int64, if made), numbers ``us``
        (``u``: as int64, if made), arrival times (a list, or a float64 array the batch may keep as it is: the take's,
        made for it); published at ``now``."""
        ci = np.array(chans, dtype=np.int64) if ci is None else ci
        k, P = len(chans), self.P
        # counts_to_si_rows's arithmetic (the same one multiplication per value, the same saturation test) in one
        # compiled pass that also splits the columns into the contiguous gyr / acc / mag the estimators take.
        gyr, acc, mag = np.empty((k, P, 3)), np.empty((k, P, 3)), np.empty((k, P, 3))
        sat, n_sat = np.empty((k, P), dtype=np.bool_), np.empty(k, dtype=np.int64)
        raw = raw if raw.flags.c_contiguous else np.ascontiguousarray(raw)
        saturated = _si_rows(raw, ci, self.scale, self.limit, gyr, acc, mag, sat, n_sat)
        q, in_gap = self._estimate(chans, ci, gyr, acc, mag)
        if self._any_mounted:
            self._mount(q, chans)
        u = np.array(us, dtype=np.int64) if u is None else u
        idx, t, session = self._times(ci, u)
        if saturated:
            for r in np.flatnonzero(n_sat).tolist():
                self._stats[chans[r]].saturated_samples += int(n_sat[r])
        # The take's float64 array is the batch's own (made for it), so it is not copied again; a list is converted.
        arrival = np.asarray(arrivals, dtype=np.float64)
        segments = self._segments
        # Built without the frozen dataclass's __init__ (every field is made here, of the right kind): see _built.
        return _built(SegmentBatch,
            node_id=self._node_ids[ci], segment=tuple(map(segments.__getitem__, chans)),
            seq=u & 0xFFFF, session=session,
            lam=np.zeros(k, dtype=np.int64), arrival_time=arrival, published_time=now,
            start=np.arange(0, (k + 1) * P, P, dtype=np.int64), sample_index=idx.reshape(-1), t=t.reshape(-1), q=q.reshape(k * P, 4),
            in_gap=in_gap.reshape(-1), saturated=sat.reshape(-1))

    def _estimate(self, chans: list[int], ci: np.ndarray, gyr, acc, mag) -> tuple[np.ndarray, np.ndarray]:
        """``(q (k, P, 4), in_gap (k, P))``: each row's packet pushed to its node's estimator, rows of a node in order."""
        k, P = len(chans), self.P
        q = np.empty((k, P, 4))
        gap = np.empty((k, P), dtype=bool)
        for rows in _rounds(chans) if len(set(chans)) < k else [None]:
            # One round of every row (the common case): ci itself, not a copy picked by a list of every position.
            ok = self.bank.bankable_rows(ci if rows is None else ci[rows])
            rows = range(k) if rows is None else rows
            banked = rows if np.count_nonzero(ok) == len(rows) else [r for r, fine in zip(rows, ok.tolist()) if fine]
            if banked and not self._push_banked(banked, chans, ci, gyr, acc, mag, q, gap):
                banked = []  # refused, nothing ran: the whole round takes the per-packet path
            if len(banked) < len(rows):
                for r in sorted(set(rows) - set(banked)):
                    self._push_one(r, chans[r], gyr, acc, mag, q, gap)
                    self._check_state(self.channels[chans[r]])
        return q, gap

    def _push_banked(self, banked, chans, ci, gyr, acc, mag, q, gap) -> bool:
        """Rows ``banked`` through the bank; False when it refused them before anything ran (a row's filter was
        assigned, from another thread, since ``bankable_rows`` answered), so the caller pushes them one by one."""
        n, P = len(banked), self.P
        # Every row at once (the common case: one round, all banked): the lane's own contiguous arrays, not copies
        # picked row by row (the bank takes them as they are).
        whole = n == len(chans)
        R = slice(None) if whole else np.array(banked, dtype=np.int64)
        dt = self._dt[ci[R]]
        try:
            if whole:  # the bank writes the orientations and gap flags into the lane's arrays (no result copies)
                res = self.bank.push_packets_into(ci, gyr, acc, mag, dt, q.reshape(n * P, 4), gap.reshape(n * P))
            else:
                res = self.bank.push_packets(ci[R], gyr[R], acc[R], mag[R], np.zeros(n, dtype=np.int64), dt, reset_non_finite=True)
                q[R] = res.q.reshape(n, P, 4)
                gap[R] = res.in_gap.reshape(n, P)
            if np.count_nonzero(res.needs_reset):  # the bank reset them, as the receiver does after every packet
                for r in np.flatnonzero(res.needs_reset).tolist():
                    self.channels[chans[banked[r]]].stats.filter_resets += 1
        except NotBankableError as e:
            log.debug("estimator bank refused row %d (%s); %d packets take the per-packet path", e.row, e, n)
            return False
        except Exception:
            log.exception("estimator bank failed on %d packets; re-initialising their estimators", n)
            for r in banked:
                self._failed(r, chans[r], q, gap)
        return True

    def _push_one(self, r: int, c: int, gyr, acc, mag, q, gap) -> None:
        ch = self.channels[c]
        try:
            res = ch.estimator.push_packet(gyr[r], acc[r], mag[r], dt=ch.dt, lost_before=0)
            q[r] = res.q
            gap[r] = res.in_gap
        except Exception:
            log.exception("estimator of node %d failed; re-initialising it", ch.node_id)
            self._failed(r, c, q, gap)

    def _failed(self, r: int, c: int, q, gap) -> None:
        # What _release does when push_packet raises (no lost samples before a fast row).
        ch = self.channels[c]
        q[r] = np.nan
        gap[r] = False
        ch.estimator.reset()
        ch.stats.filter_resets += 1

    @staticmethod
    def _check_state(ch) -> None:
        f = ch.estimator.filter
        if f.initialized and not np.isfinite(f._state[layout.Q]).all():
            # As after every packet on the per-datagram path: a non-finite state never persists.
            ch.estimator.reset()
            ch.stats.filter_resets += 1

    def _mount(self, q: np.ndarray, chans: list[int]) -> None:
        """``q ⊗ m⁻¹`` in place for the rows of nodes with a mounting (segment calibration)."""
        rows = [r for r, c in enumerate(chans) if self.channels[c].mounting_inverse is not None]
        if rows:
            m = np.repeat(np.array([self.channels[chans[r]].mounting_inverse for r in rows]), self.P, axis=0)
            q[rows] = qt.multiply(q[rows].reshape(-1, 4), m).reshape(len(rows), self.P, 4)

    def _state(self, name: str, ci: np.ndarray) -> np.ndarray:
        """The sequencing state ``name`` (a :class:`~.channel.SeqTable` array) of channels ``ci``."""
        runs = self._state_runs
        if len(runs) == 1:
            return getattr(runs[0][0], name)[ci]
        return np.concatenate([getattr(t, name)[:n] for t, n in runs])[ci]

    def _times(self, ci: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample indices ``(k, P)`` int64, times ``(k, P)`` s and sessions ``(k,)`` of rows of channels ``ci`` (numbers
        ``u``, int64), as ``_release`` (λ = 0)."""
        P, runs = self.P, self._state_runs
        if len(runs) == 1:  # one table (a receiver's, or a group's joined): one compiled pass over its rows
            tab, k = runs[0][0], ci.shape[0]
            idx, t, session = np.empty((k, P), dtype=np.int64), np.empty((k, P)), np.empty(k, dtype=np.int64)
            _times_rows(ci, u, tab.anchor_counter, tab.anchor_arrival, tab.anchor_u, tab.session, P, float(self.rate),
                        idx, t, session)
            return idx, t, session
        counter, a0 = self._state("anchor_counter", ci), self._state("anchor_arrival", ci)
        c0 = counter + (u - self._state("anchor_u", ci)) * P
        idx = c0[:, None] + np.arange(P, dtype=np.int64)
        return idx, a0[:, None] + (idx - (counter + (P - 1))[:, None]) / self.rate, self._state("session", ci)


@njit(cache=True, _nrt=False)
def _si_rows(raw, ci, scale, limit, gyr, acc, mag, sat, n_sat):
    """:func:`~.wire.counts_to_si_rows` of ``raw (k, P, 9)`` int16 with channel ``ci[r]``'s ``scale`` / ``limit`` rows,
    written into ``gyr``, ``acc``, ``mag`` (k, P, 3), ``sat`` (k, P) and ``n_sat`` (k,) (saturated samples per row).

    The same operations: each count converted to float64 and multiplied once by its scale; a sample is
    saturated when any of its nine values has ``|v| >= limit``. Returns whether any sample is.
    """
    anyone = False
    for r in range(raw.shape[0]):
        c = ci[r]
        count = 0
        for i in range(raw.shape[1]):
            hit = False
            for j in range(9):
                v = np.float64(raw[r, i, j]) * scale[c, j]
                if j < 3:
                    gyr[r, i, j] = v
                elif j < 6:
                    acc[r, i, j - 3] = v
                else:
                    mag[r, i, j - 6] = v
                if abs(v) >= limit[c, j]:
                    hit = True
            sat[r, i] = hit
            if hit:
                count += 1
        n_sat[r] = count
        if count:
            anyone = True
    return anyone


@njit(cache=True, _nrt=False)
def _times_rows(ci, u, anchor_counter, anchor_arrival, anchor_u, session, P, rate, idx, t, sess):
    """:meth:`FastLane._times` on one table's rows: ``_release``'s sample indices and times (λ = 0), the same
    integer arithmetic and the same float64 division and addition per sample."""
    for r in range(ci.shape[0]):
        c = ci[r]
        counter = anchor_counter[c]
        c0 = counter + (u[r] - anchor_u[c]) * P
        last = counter + (P - 1)
        a0 = anchor_arrival[c]
        for i in range(P):
            x = c0 + i
            idx[r, i] = x
            t[r, i] = a0 + np.float64(x - last) / rate
        sess[r] = session[c]


def _table_runs(channels) -> list:
    """``[(table, n), ...]``: channels ``0 ..`` are rows ``0 .. n - 1`` of the first table, then of the next, ...

    (a receiver's channels, or a group's: its members' one after the other); ValueError otherwise.
    """
    runs: list = []
    for c, ch in enumerate(channels):
        if runs and runs[-1][0] is ch.seq_table and ch.row == runs[-1][1]:
            runs[-1][1] += 1
        elif ch.row == 0 and all(t is not ch.seq_table for t, _ in runs):
            runs.append([ch.seq_table, 1])
        else:
            raise ValueError(f"channel {c} (node {ch.node_id}) is row {ch.row} of its sequencing table: a lane's channels "
                             "must be whole receivers' channels, in order")
    return [tuple(r) for r in runs]
