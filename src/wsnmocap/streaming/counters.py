"""Counters of the receiver: per node (:class:`NodeStats`) and global (:class:`ReceiverStats`)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from .wire import DECODE_REASONS

__all__ = ["NodeStats", "ReceiverStats", "LatencyWindow"]


class LatencyWindow:
    """The most recent ``size`` latencies (s), in a float64 ring.

    A deque of Python floats costs ~32 bytes a value and grows for the whole
    window (10,000 packets: 20 minutes at 8.3 packets/s); the ring costs 8
    bytes a value and grows by doubling, so a long session's memory settles
    early (the soak benchmark's RSS goal). ``append``, ``len`` and
    :meth:`values` (unordered) are all the statistics need.
    """

    def __init__(self, size: int = 10000):
        self.size = int(size)
        self._a = np.empty(min(self.size, 64))
        self._n = 0  # values held
        self._i = 0  # next slot once full

    def append(self, x: float) -> None:
        if self._n < self.size:
            if self._n == len(self._a):
                grown = np.empty(min(self.size, 2 * len(self._a)))
                grown[: self._n] = self._a
                self._a = grown
            self._a[self._n] = x
            self._n += 1
        else:
            self._a[self._i] = x
            self._i = (self._i + 1) % self.size

    def __len__(self) -> int:
        return self._n

    def values(self) -> np.ndarray:
        """The values held (a view, in no particular order)."""
        return self._a[: self._n]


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
