"""Counters of the receiver: per node (:class:`NodeStats`) and global (:class:`ReceiverStats`)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .wire import DECODE_REASONS

__all__ = ["NodeStats", "ReceiverStats", "LatencyTable", "LatencyWindow"]


class LatencyTable:
    """The latency windows of many nodes: row ``i`` holds node ``i``'s most recent ``size`` latencies (s), a float64 ring.

    A deque of Python floats costs ~32 bytes a value; a ring row costs 8. The rows are one
    block, written through when the table is built (``n × size × 8`` bytes: 80 KB a node at the
    default window, what a full window holds anyway), so memory is flat from the start (the soak
    benchmark's RSS goal) and no page of it is first written in the live loop. Left to the
    system to commit as values arrive (an ``np.empty`` block), the rows' first values faulted in
    the block's pages from the live loop, 2 MB at a time (numpy asks for huge pages for big
    blocks): on this project's 2-core VM, where fresh memory comes from the host, ~25 ms each,
    10 per 250-node table, so 2,000 nodes' first packets stalled a serve process ~2 s (session
    8's compiled sequencing: a 454–835 ms p99 on loopback; ``tests/test_seq_table.py`` counts
    the faults).
    The batched path appends a batch's latencies, each to its node's row, in one compiled call
    (:meth:`append_waits`, which computes the waits itself; :meth:`append_rows` for given values).
    """

    def __init__(self, n: int, size: int = 10000):
        self.size = int(size)
        self._a = np.full((int(n), self.size), 0.0)  # np.full writes every page now (see above), np.zeros would not
        self._n = np.zeros(int(n), dtype=np.int64)  # values held per row
        self._i = np.zeros(int(n), dtype=np.int64)  # next slot once the row is full

    def append_rows(self, rows: np.ndarray, values: np.ndarray) -> None:
        """``values[j]`` appended to row ``rows[j]``, in order."""
        _append_rows(self._a, self._n, self._i, np.ascontiguousarray(rows, dtype=np.int64),
                     np.ascontiguousarray(values, dtype=np.float64))

    def append_waits(self, rows: np.ndarray, offset: int, arrival: np.ndarray, published: float) -> None:
        """``published - arrival[j]`` appended to row ``rows[j] - offset``, in order: :meth:`append_rows` of a
        batch's arrival -> published waits without building the row and value arrays (a group's member's share,
        its rows given as the group's channels)."""
        _append_waits(self._a, self._n, self._i, rows, int(offset), arrival, float(published))

    def window(self, row: int) -> "LatencyWindow":
        """Row ``row`` as a :class:`LatencyWindow`."""
        return LatencyWindow(self.size, table=self, row=row)


@njit(cache=True, _nrt=False)
def _put(a, held, nxt, r, v):
    """``v`` into ring row ``r`` (the one home of the ring's rule: fill, then overwrite the oldest)."""
    if held[r] < a.shape[1]:
        a[r, held[r]] = v
        held[r] += 1
    else:
        a[r, nxt[r]] = v
        nxt[r] = (nxt[r] + 1) % a.shape[1]


@njit(cache=True, _nrt=False)
def _append_rows(a, held, nxt, rows, values):
    for j in range(rows.shape[0]):
        _put(a, held, nxt, rows[j], values[j])


@njit(cache=True, _nrt=False)
def _append_waits(a, held, nxt, rows, offset, arrival, published):
    for j in range(rows.shape[0]):
        _put(a, held, nxt, rows[j] - offset, published - arrival[j])  # the one float64 subtraction the per-datagram path makes


class LatencyWindow:
    """The most recent ``size`` latencies (s) of one node: a row of a :class:`LatencyTable` (a table of its own by default).

    ``append``, ``len`` and :meth:`values` (unordered) are all the statistics need.
    """

    def __init__(self, size: int = 10000, *, table: LatencyTable | None = None, row: int = 0):
        self.table = LatencyTable(1, size) if table is None else table
        self.row = int(row)
        self.size = self.table.size

    def append(self, x: float) -> None:
        t, r = self.table, self.row
        n = t._n[r]
        if n < self.size:
            t._a[r, n] = x
            t._n[r] = n + 1
        else:
            i = t._i[r]
            t._a[r, i] = x
            t._i[r] = (i + 1) % self.size

    def __len__(self) -> int:
        return int(self.table._n[self.row])

    def values(self) -> np.ndarray:
        """The values held (a view, in no particular order)."""
        return self.table._a[self.row, : len(self)]


@dataclass
class NodeStats:
    """Counters of one node.

    packets
        Valid packets (CRC passed) carrying this node's id.
    received
        Packets released to the estimator (each sequence number once).
    lost
        Packets declared lost between released packets (the gaps; a node's
        silence before its first or after its last packet is not counted).
    duplicates, late, stale
        Dropped: a sequence number already received with the same bytes; a
        packet arriving after its slot was declared lost; a packet that did
        not fit the stream (it would have meant a restart) and that no
        following packet confirmed.
    reordered
        Released packets that arrived after a higher sequence number.
    restarts, resyncs
        New sessions (see the module docstring).
    wrong_size
        Valid packets whose sample count differs from the body's
        ``samples_per_packet`` (dropped).
    crc_errors, malformed
        Undecodable packets whose node-id byte names this node. That byte is
        not trustworthy; the receiver's global counters are authoritative.
    saturated_samples
        Released samples with a reading at or beyond full scale.
    filter_resets
        Estimator re-initialisations after a non-finite state (should stay 0).
    conflicts
        Datagrams naming this node from a source it is not pinned to, dropped
        before the receiver (:class:`~.pinning.SourcePinning` counts them here).
    burst_lengths
        Histogram: lost-run length in packets → how many runs.
    latencies
        Recent ``published_time − arrival_time`` values, s.

    Invariants: ``packets = received + duplicates + late + stale + pending``
    (``pending`` = held in the jitter buffer) plus ``wrong_size`` counted
    apart, and ``Σ k·burst_lengths[k] = lost``.
    """

    packets: int = 0
    received: int = 0
    lost: int = 0
    duplicates: int = 0
    late: int = 0
    stale: int = 0
    reordered: int = 0
    restarts: int = 0
    resyncs: int = 0
    wrong_size: int = 0
    crc_errors: int = 0
    malformed: int = 0
    saturated_samples: int = 0
    filter_resets: int = 0
    conflicts: int = 0
    burst_lengths: Counter = field(default_factory=Counter)
    latencies: LatencyWindow = field(default_factory=LatencyWindow)

    def latency_percentiles(self, q=(50, 99)) -> tuple[float, ...]:
        """Latency percentiles (s) over the recent window; NaN without data."""
        if not len(self.latencies):
            return tuple(float("nan") for _ in q)
        return tuple(float(v) for v in np.percentile(self.latencies.values(), q))

    def as_dict(self, latency: bool = True) -> dict:
        """Plain counters (JSON-friendly), with latency p50/p99 in seconds unless ``latency`` is False.

        The percentiles sort the node's latency window (up to 10,000 values): for
        hundreds of nodes that is a tenth of a second, which a live loop cannot spend often.
        """
        d = {k: getattr(self, k) for k in ("packets", "received", "lost", "duplicates", "late", "stale", "reordered", "restarts",
                                           "resyncs", "wrong_size", "crc_errors", "malformed", "saturated_samples", "filter_resets",
                                           "conflicts")}
        d["burst_lengths"] = {int(k): int(v) for k, v in sorted(self.burst_lengths.items())}
        if latency:
            d["latency_p50_s"], d["latency_p99_s"] = self.latency_percentiles()
        return d


@dataclass
class ReceiverStats:
    """Global counters of a receiver.

    ``datagrams`` = ``Σ decode_errors`` + ``Σ unknown_nodes`` + ``Σ nodes' (packets + wrong_size)``.
    """

    datagrams: int = 0
    decode_errors: Counter = field(default_factory=lambda: Counter({r: 0 for r in DECODE_REASONS}))
    unknown_nodes: Counter = field(default_factory=Counter)
    segment_updates: int = 0
    joint_updates: int = 0
    listener_errors: int = 0
    internal_errors: int = 0

    def as_dict(self) -> dict:
        return {
            "datagrams": self.datagrams,
            "decode_errors": dict(self.decode_errors),
            "unknown_nodes": {int(k): int(v) for k, v in sorted(self.unknown_nodes.items())},
            "segment_updates": self.segment_updates,
            "joint_updates": self.joint_updates,
            "listener_errors": self.listener_errors,
            "internal_errors": self.internal_errors,
        }
