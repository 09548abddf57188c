"""Feeding a recording to a streaming estimator one packet at a time (one home; the batch = streaming tests share it).

``stream_by_packet``: tests/test_hybrid.py, test_hybrid_window.py (twice), test_evaluation_gated.py.
"""

from __future__ import annotations

import numpy as np

from wsnmocap.hybrid import RecoveryResult


def stream_by_packet(estimator, gyr, acc, mag, packet_ok, samples_per_packet: int, dt: float) -> RecoveryResult:
    """The received packets of ``packet_ok`` pushed in order, each with the samples lost before it; results joined.

    Trailing lost packets never reach the stream, so the result may be shorter than the recording.
    """
    parts, lost = [], 0
    for i, good in enumerate(np.asarray(packet_ok, bool)):
        if not good:
            lost += samples_per_packet
            continue
        sl = slice(i * samples_per_packet, (i + 1) * samples_per_packet)
        parts.append(estimator.push_packet(gyr[sl], acc[sl], mag[sl], dt=dt, lost_before=lost))
        lost = 0
    return RecoveryResult.concatenate(parts)
