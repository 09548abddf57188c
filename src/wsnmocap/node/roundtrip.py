"""A node's output stream through the wire: v2 packets → bytes → what a receiver decodes.

The one path both ``wsnmocap eval --packet-format v2`` and the demo's v2 rows
take (every packet received; the caller drops the lost ones). Quaternions are
Hamilton, scalar first ``[w, x, y, z]``, sensor → the node's power-on frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .history import decode_history, history_entries, layout_cycle, packet_spans
from .stream import NodeStream
from .wire_v2 import decode_v2, encode_v2, node_packets

__all__ = ["DecodedStream", "decode_stream"]


@dataclass(frozen=True, eq=False)
class DecodedStream:
    """What the receiver decodes from ``M`` v2 packets of ``P`` samples.

    samples : (M·P, 9) float64
        gyr rad/s | acc m/s² | mag µT, sensor frame (counts × the node's LSBs).
    q_end : (M, 4) float64
        The node's orientation at each packet's last sample (Q14 on the wire).
    history, step : (M, K, 3), (M, K) float64
        The decoded history increments (rad; NaN where unknown) and their quantisation steps (rad).
    spans : (M, K) int64
        The packet spans of each packet's history entries (its layout, by sequence number).
    n_bytes : int
        Bytes sent.
    """

    samples: np.ndarray
    q_end: np.ndarray
    history: np.ndarray
    step: np.ndarray
    n_bytes: int
    spans: np.ndarray


def decode_stream(ns: NodeStream, samples_per_packet: int, spans, exp_bits: int) -> DecodedStream:
    """Encode ``ns`` as v2 packets of ``samples_per_packet`` samples with the history layout ``spans``/``exp_bits``, and decode them.

    ``spans``: one layout or a cycle of layouts by sequence number (:func:`~wsnmocap.node.history.layout_cycle`).
    """
    cycle = layout_cycle(spans)
    k = history_entries(cycle)
    data = [encode_v2(pk) for pk in node_packets(0, ns.counts, ns.q, int(samples_per_packet), k, spans=cycle,
                                                 exp_bits=exp_bits)]
    decoded = [decode_v2(b) for b in data]
    fs = ns.full_scale
    samples = np.vstack([d.raw for d in decoded]).astype(np.float64) * np.array(fs.gyr_lsb + fs.acc_lsb + fs.mag_lsb)
    hist = np.empty((len(decoded), k, 3))
    step = np.empty((len(decoded), k))
    sp = np.array([packet_spans(cycle, d.seq) for d in decoded], dtype=np.int64).reshape(-1, k)
    for i, d in enumerate(decoded):
        hist[i], _, step[i] = decode_history(d.history, k, exp_bits, sp[i])
    q_end = np.array([d.quaternion for d in decoded])
    return DecodedStream(samples, q_end, hist, step, int(sum(len(b) for b in data)), sp)
