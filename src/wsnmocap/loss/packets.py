"""Packetisation of a sample stream and per-sample views of packet loss.

A node samples at a fixed rate (50 Hz in wsnmocap's reference set-up) and
sends ``P`` consecutive samples per radio packet (default 6). A recording of
``N`` samples is therefore carried by ``ceil(N / P)`` packets with sequence
numbers ``0 .. ceil(N/P) - 1``; packet ``k`` carries samples ``k*P ..
min((k+1)*P, N) - 1`` (the last packet may be short). A lost packet is never
retransmitted, so its samples are simply missing.

All indices and lengths here are in **samples** unless a name says packets;
divide by the sample rate for seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import as_mask, check_int, false_runs

__all__ = [
    "DEFAULT_SAMPLES_PER_PACKET",
    "LossEvent",
    "n_packets",
    "packetize",
    "received_mask",
    "lost_run_lengths",
    "loss_events",
]

#: Samples carried by one radio packet in the reference set-up.
DEFAULT_SAMPLES_PER_PACKET = 6


@dataclass(frozen=True)
class LossEvent:
    """One gap in a sample stream: a maximal run of lost samples.

    Attributes
    ----------
    start : int
        Index of the first lost sample.
    length : int
        Number of consecutive lost samples (>= 1).
    next_received : int or None
        Index of the first received sample after the gap (``start + length``),
        or ``None`` when the gap runs to the end of the recording.
    """

    start: int
    length: int
    next_received: int | None


def n_packets(n_samples: int, samples_per_packet: int = DEFAULT_SAMPLES_PER_PACKET) -> int:
    """Number of packets, ``ceil(n_samples / samples_per_packet)``, carrying ``n_samples``."""
    n = check_int(n_samples, "n_samples", 0)
    p = check_int(samples_per_packet, "samples_per_packet", 1)
    return -(-n // p)


def packetize(n_samples: int, samples_per_packet: int = DEFAULT_SAMPLES_PER_PACKET) -> np.ndarray:
    """Sequence number of the packet carrying each sample: ``(n_samples,)`` int64, ``i // P``."""
    n = check_int(n_samples, "n_samples", 0)
    p = check_int(samples_per_packet, "samples_per_packet", 1)
    return np.arange(n, dtype=np.int64) // p


def received_mask(
    packet_received, n_samples: int, samples_per_packet: int = DEFAULT_SAMPLES_PER_PACKET
) -> np.ndarray:
    """Per-sample received flags ``(n_samples,)`` bool from per-packet flags.

    ``packet_received`` must have exactly ``ceil(n_samples / samples_per_packet)``
    entries (bool or 0/1); a sample is received iff its packet is.
    """
    count = n_packets(n_samples, samples_per_packet)
    flags = as_mask(packet_received, "packet_received")
    if flags.size != count:
        raise ValueError(
            f"packet_received must have ceil(n_samples/samples_per_packet) = {count} entries "
            f"for n_samples={n_samples}, samples_per_packet={samples_per_packet}; got {flags.size}"
        )
    return np.repeat(flags, samples_per_packet)[:n_samples]


def lost_run_lengths(received_mask) -> np.ndarray:
    """λ per sample: how many consecutive samples were lost just before it.

    Returns ``(N,)`` int64. For a received sample ``i``, ``λ[i]`` is the number
    of lost samples between the previous received sample (or the start of the
    recording) and ``i``; it is 0 when sample ``i - 1`` was received. Lost
    samples get 0. A gap at the end of the recording is followed by no
    received sample and so shows in no λ; :func:`loss_events` reports it with
    ``next_received=None``.
    """
    mask = as_mask(received_mask, "received_mask")
    out = np.zeros(mask.size, dtype=np.int64)
    idx = np.flatnonzero(mask)
    if idx.size:
        previous = np.empty_like(idx)
        previous[0] = -1
        previous[1:] = idx[:-1]
        out[idx] = idx - previous - 1
    return out


def loss_events(received_mask) -> list[LossEvent]:
    """Every gap (maximal run of lost samples) in ``received_mask``, in order.

    Works on any 1-D received array; on per-packet flags the indices and
    lengths are in packets instead of samples.
    """
    mask = as_mask(received_mask, "received_mask")
    starts, lengths = false_runs(mask)
    n = mask.size
    return [
        LossEvent(int(s), int(k), int(s + k) if s + k < n else None)
        for s, k in zip(starts, lengths)
    ]
