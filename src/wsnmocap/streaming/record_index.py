"""Which datagram each released packet came from, found for a whole batch at once (the recording's writer side).

The receiver publishes a released packet as (node, sequence number, arrival
time); the writer logs that packet's own readings, so it keeps the datagrams
naming a configured node waiting (:class:`WaitingDatagrams`) until an update
names them. Datagrams and updates are matched as columns, not one Python
object per datagram (at 2,000 nodes the per-datagram dictionary and decode
were about half of the recording processes' CPU):

* keys are compared exactly (node, sequence number and the arrival time's
  bits) by one sort of the waiting datagrams and the updates together;
* an update whose key has one datagram waiting, of the body's version-1
  packet length, is decoded from the joined bytes (its CRC checked in one
  compiled call, :func:`~.batch_decode.crc_matches`); anything else (several
  datagrams under one key, a corrupt copy, another length or version) is
  decoded one datagram at a time, exactly as before: the first of them, in
  arrival order, that decodes as a packet of that node (a v2 packet as its
  samples, :func:`~.wire.receiver_view`);
* the datagrams of a key an update named leave the index, matched or not;
  only the first update naming a key can take its datagram;
* the index is bounded twice (:meth:`WaitingDatagrams.shed`): datagrams older
  than ``horizon`` s of arrival before the newest added go, then the oldest
  while the index holds more than ``max_bytes``; both count in ``shed_count``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .batch_decode import crc_matches, v1_dtype
from .wire import WIRE_VERSION, Packet, packet_size, receiver_view, try_decode_packet

__all__ = ["WaitingDatagrams", "Matched", "ENTRY_OVERHEAD"]

#: Bytes one waiting datagram is charged beyond its own (its key and offsets), for the byte bound.
ENTRY_OVERHEAD = 48


@dataclass(eq=False)
class Matched:
    """Released packets found, in update order.

    ``update`` (r,) positions of the updates that found their datagram;
    ``counter`` (r,) the packets' sample counters (mod 2¹⁶, receiver view);
    ``raw`` their int16 readings: (r, P, 9) when every one carries ``P``
    samples, else a list of (P_i, 9) arrays.
    """

    update: np.ndarray
    counter: np.ndarray
    raw: np.ndarray | list


#: Above this many different datagram sizes in one gather, the rows are copied by one index per byte instead.
_MAX_SIZE_GROUPS = 8


def _gather(buf: np.ndarray, start: np.ndarray, size: np.ndarray) -> np.ndarray:
    """The bytes of rows (``start``, ``size``) of ``buf``, joined, in row order.

    Rows of one size are copied as rows of a strided window view, a few memory copies; an index of every byte
    (8 bytes of index per byte of data: ~8 MB per 4 s of a 250-node session) made the recording process page in
    and fill fresh memory at each write, about a third of its CPU on loopback.
    """
    total = int(size.sum())
    if not total:
        return np.empty(0, np.uint8)
    sizes = np.unique(size)
    dest = np.cumsum(size) - size
    if sizes.shape[0] > _MAX_SIZE_GROUPS:
        return buf[np.repeat(start - dest, size) + np.arange(total)]
    out = np.empty(total, np.uint8)
    for s in sizes.tolist():
        if s:
            rows = size == s
            window = np.lib.stride_tricks.sliding_window_view
            window(out, s, writeable=True)[dest[rows]] = window(buf, s)[start[rows]]
    return out


class WaitingDatagrams:
    """Datagrams naming a configured node, as columns, until an update names them (see the module docstring)."""

    def __init__(self, node_ids, samples_per_packet: int, horizon: float, max_bytes: int):
        self.node_ids = np.array(sorted(node_ids), np.int64)
        self.samples_per_packet = int(samples_per_packet)
        self.horizon = float(horizon)
        self.max_bytes = int(max_bytes)
        self.shed_count = 0
        self._newest = -math.inf
        self._key = np.empty(0, np.int64)  # node << 16 | seq
        self._arrival = np.empty(0, np.float64)
        self._start = np.empty(0, np.int64)
        self._size = np.empty(0, np.int64)
        self._buf = np.empty(0, np.uint8)

    def __len__(self) -> int:
        return int(self._key.shape[0])

    def warm_up(self) -> None:
        """Load the compiled CRC check now (numba's cache, or a compile), not at the first write of live traffic."""
        crc_matches(np.zeros((1, packet_size(self.samples_per_packet)), np.uint8))

    def held(self) -> int:
        """Datagrams waiting."""
        return len(self)

    @property
    def nbytes(self) -> int:
        """What the waiting datagrams are charged: their bytes and ``ENTRY_OVERHEAD`` each."""
        return int(self._size.sum()) + ENTRY_OVERHEAD * len(self)

    def add(self, times: np.ndarray, sizes: np.ndarray, data: bytes) -> None:
        """Add the datagrams (arrival ``times``, ``sizes``, bytes joined in ``data``) that name a configured node."""
        sizes = np.asarray(sizes, np.int64)
        start = np.cumsum(sizes) - sizes
        buf = np.frombuffer(data, np.uint8)
        long = np.flatnonzero(sizes >= 4)
        head = start[long]
        node = buf[head + 1].astype(np.int64)
        sel = long[np.isin(node, self.node_ids)]
        if not sel.size:
            return
        head = start[sel]
        key = buf[head + 1].astype(np.int64) << 16 | buf[head + 2].astype(np.int64) | buf[head + 3].astype(np.int64) << 8
        size = sizes[sel]
        joined = _gather(buf, head, size)
        self._start = np.concatenate([self._start, self._buf.shape[0] + np.cumsum(size) - size])
        self._buf = np.concatenate([self._buf, joined])
        self._key = np.concatenate([self._key, key])
        self._size = np.concatenate([self._size, size])
        arrival = np.asarray(times, np.float64)[sel]
        self._arrival = np.concatenate([self._arrival, arrival])
        self._newest = max(self._newest, float(arrival.max()))

    def _keep(self, keep: np.ndarray) -> None:
        """Keep the rows ``keep`` (bool), their bytes moved together."""
        size = self._size[keep]
        self._buf = _gather(self._buf, self._start[keep], size)
        self._start = np.cumsum(size) - size
        self._size, self._key, self._arrival = size, self._key[keep], self._arrival[keep]

    def datagram(self, row: int) -> bytes:
        a = int(self._start[row])
        return self._buf[a : a + int(self._size[row])].tobytes()

    def take(self, node: np.ndarray, seq: np.ndarray, arrival: np.ndarray) -> Matched:
        """The datagrams the updates (``node``, ``seq``, ``arrival``, each (U,)) name, decoded; those keys leave."""
        node = np.asarray(node, np.int64)
        n_wait, n = len(self), len(self) + int(node.shape[0])
        key = np.concatenate([self._key, node << 16 | np.asarray(seq, np.int64)])
        bits = np.concatenate([self._arrival, np.asarray(arrival, np.float64)]).view(np.int64)
        is_upd = np.arange(n) >= n_wait
        # Sorted by key, then the waiting datagrams before the updates, each in its own order.
        order = np.lexsort((np.arange(n), is_upd, bits, key))
        sk, sb, su = key[order], bits[order], is_upd[order]
        new = np.ones(n, bool)
        new[1:] = (sk[1:] != sk[:-1]) | (sb[1:] != sb[:-1])
        group = np.cumsum(new) - 1
        first = np.flatnonzero(new)  # where each key's rows start
        waiting = np.bincount(group[~su], minlength=first.shape[0])
        # The first update of a key comes right after the key's waiting datagrams; a later one finds nothing.
        pos = np.flatnonzero(su & (np.arange(n) == first[group] + waiting[group]))
        upd, g = order[pos] - n_wait, group[pos]
        count = waiting[g]
        named = np.zeros(first.shape[0], bool)
        named[g] = True
        gone = np.zeros(n_wait, bool)
        gone[order[~su & named[group]]] = True
        single = np.flatnonzero(count == 1)
        decided, valid, counter, raw = self._decode_single(order[first[g[single]]])
        slow = np.flatnonzero(count > 1)
        slow = np.sort(np.concatenate([slow, single[~decided]]))
        found = [(int(upd[j]), self._first_packet(order[first[g[j]] : first[g[j]] + count[j]], int(node[upd[j]])))
                 for j in slow.tolist()]
        self._keep(~gone)
        return _combine(upd[single[valid]], counter, raw, [(u, pk) for u, pk in found if pk is not None])

    def _decode_single(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(decided, valid, counter, raw)`` of the waiting ``rows``, each alone under its key.

        ``decided``: the row is a v1 datagram of the body's packet length, so its CRC alone says whether it is a
        packet (``valid``; a v1 datagram of that length whose CRC fails is none, as
        :func:`~.wire.decode_packet` says). ``counter`` (v,) and ``raw`` (v, P, 9) int16 of the valid rows.
        Other rows are left to :meth:`_first_packet`.
        """
        p = self.samples_per_packet
        length = packet_size(p)
        size, start = self._size[rows], self._start[rows]
        shaped = np.flatnonzero(size == length)
        shaped = shaped[self._buf[start[shaped]] == WIRE_VERSION]
        decided = np.zeros(rows.shape[0], bool)
        decided[shaped] = True
        valid = np.zeros(rows.shape[0], bool)
        joined = _gather(self._buf, start[shaped], size[shaped]).reshape(-1, length)
        ok = crc_matches(joined) if shaped.size else np.zeros(0, bool)
        valid[shaped[ok]] = True
        rec = np.ascontiguousarray(joined[ok]).reshape(-1).view(v1_dtype(p))
        return decided, valid, rec["counter"].astype(np.int64), rec["raw"].astype(np.int16)

    def _first_packet(self, rows: np.ndarray, nid: int) -> Packet | None:
        """The first of the waiting ``rows`` that decodes as a packet of node ``nid`` (its receiver view)."""
        for r in rows.tolist():
            p = try_decode_packet(self.datagram(r))
            if not isinstance(p, Exception):
                p = receiver_view(p)
                if isinstance(p, Packet) and p.node_id == nid:
                    return p
        return None

    def shed(self) -> None:
        """Let the oldest datagrams go until both bounds hold (see the module docstring)."""
        n = len(self)
        if not n:
            return
        # The first row from which the rest fit in max_bytes; then on while the front is too old.
        after = np.cumsum((self._size + ENTRY_OVERHEAD)[::-1])[::-1]  # bytes from each row to the end
        over = np.flatnonzero(after > self.max_bytes)
        drop = int(over[-1]) + 1 if over.size else 0
        recent = np.flatnonzero(self._arrival[drop:] >= self._newest - self.horizon)
        drop += int(recent[0]) if recent.size else n - drop
        if drop:
            self.shed_count += drop
            keep = np.zeros(n, bool)
            keep[drop:] = True
            self._keep(keep)


def _combine(update: np.ndarray, counter: np.ndarray, raw: np.ndarray, slow: list) -> Matched:
    """The packets found by both ways as one :class:`Matched`, in update order."""
    if slow:
        update = np.concatenate([update, np.array([u for u, _ in slow], np.int64)])
        counter = np.concatenate([counter, np.array([pk.counter for _, pk in slow], np.int64)])
        raws = list(raw) + [pk.raw for _, pk in slow]
        order = np.argsort(update, kind="stable")
        if all(r.shape == raws[0].shape for r in raws):
            return Matched(update[order], counter[order], np.stack(raws)[order])
        return Matched(update[order], counter[order], [raws[i] for i in order.tolist()])
    order = np.argsort(update, kind="stable")
    return Matched(update[order], counter[order], raw[order])
