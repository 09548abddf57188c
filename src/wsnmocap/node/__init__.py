"""The node side of wire format v2: fixed-point gyro integration and the orientation history.

A reference for firmware authors; the emulator and ``wsnmocap eval
--packet-format v2`` run it. Quaternions are Hamilton, scalar first
``[w, x, y, z]``, body-frame increments.
"""

from .history import (
    DEFAULT_EXP_BITS,
    DEFAULT_SPANS,
    HISTORY_BITS,
    Q14,
    decode_history,
    encode_history,
    format_layout,
    history_entries,
    layout_cycle,
    packet_spans,
    history_step,
    mantissa_bits,
    q14_to_quat,
    quat_to_q14,
)
from .integrator import Q30, half_angle_constants, integrate_counts, q30_to_float
from .stream import NodeStream, node_stream
from .roundtrip import DecodedStream, decode_stream

__all__ = [
    "DEFAULT_EXP_BITS", "DEFAULT_SPANS", "HISTORY_BITS", "Q14", "Q30", "decode_history", "encode_history", "format_layout", "history_entries", "layout_cycle", "packet_spans", "history_step", "mantissa_bits",
    "q14_to_quat", "quat_to_q14", "half_angle_constants", "integrate_counts", "q30_to_float",
    "NodeStream", "node_stream", "DecodedStream", "decode_stream",
]
