"""Wire format v2: v1's header and CRC around 12-bit acc/mag, the node's orientation and its history.

Byte table (also docs/wire-format.md), little-endian, ``P`` samples (``P = 6``
fills the 116-byte 802.15.4 payload exactly, as v1 does)::

    offset      size   field
    0           1      version            (2)
    1           1      node id            (0..255)
    2           2      sequence number    (uint16, +1 per packet, wraps)
    4           3      sample counter     (uint24, index of the packet's first sample since power-on, wraps)
    7           6·P    gyro               (P × [gx gy gz], int16 counts)
    7+6·P       9·P    acc, mag           (P × [ax ay az mx my mz], 12-bit two's complement, packed
                                           in pairs: 3 bytes = lo8(a), hi4(a) | lo4(b) << 4, hi8(b))
    7+15·P      17     orientation and history, one 136-bit little-endian unsigned integer:
                       bits 0–59    cumulative Q (node orientation at the last sample), 4 × 15 bits Q14:
                                    w (unsigned, w ≥ 0) in bits 0–14, x y z (two's complement) 15–29,
                                    30–44, 45–59
                       bits 60–135  history (76 bits, see wsnmocap.node.history)
    24+15·P     2      CRC-16/CCITT-FALSE (over every byte before it)

Length ``26 + 15·P`` (``1 ≤ P ≤ 6``). The 24-bit counter lets a receiver place
lost samples exactly across any gap shorter than 2**24 samples (93 h at
50 Hz; the receiver unwraps it as v1's, which aliases after 22 min); bytes
it does not need went to the history. Quaternions are Hamilton, scalar
first ``[w, x, y, z]``.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

import numpy as np

from .. import quaternion as qt
from ..arrays import check_int
from .history import HISTORY_BITS, Q14, Q14_MAX, check_spans, encode_history, layout_cycle, q14_to_quat, quat_to_q14

__all__ = [
    "WIRE_V2",
    "V2_HEADER_SIZE",
    "V2_FIXED_SIZE",
    "V2_BYTES_PER_SAMPLE",
    "V2_TAIL_SIZE",
    "COUNTER_V2_MODULUS",
    "QUAT_NORM_TOL",
    "DecodeError",
    "PacketV2",
    "v2_packet_size",
    "encode_v2",
    "decode_v2",
    "pack12",
    "unpack12",
    "pack_tail",
    "unpack_tail",
    "node_packets",
    "history_increments",
]

WIRE_V2 = 2
V2_HEADER_SIZE = 7
#: Cumulative Q (4 × 15 bits) and the history word in one 136-bit field.
_Q_BITS = 15
V2_TAIL_SIZE = (4 * _Q_BITS + HISTORY_BITS) // 8
#: header + orientation and history + CRC.
V2_FIXED_SIZE = V2_HEADER_SIZE + V2_TAIL_SIZE + 2
#: 6 gyro bytes + 9 bytes of packed 12-bit acc/mag.
V2_BYTES_PER_SAMPLE = 15
COUNTER_V2_MODULUS = 1 << 24
_MAX_P = 6
#: |Q| must be within this of 1 (Q14 rounding moves it by < 2.5e-4).
QUAT_NORM_TOL = 2e-3

_HEADER = struct.Struct("<BBHHB")  # version, node, seq, counter low 16 bits, counter high 8 bits
_CRC = struct.Struct("<H")
_Q_MASK = (1 << _Q_BITS) - 1


class DecodeError(ValueError):
    """Bytes that are not a valid packet. ``reason`` is one of ``wsnmocap.streaming.wire.DECODE_REASONS``.

    ``node_hint`` is the node-id byte when the bytes had one; it is *not*
    trustworthy (the bytes failed their checks) and serves only statistics.
    """

    def __init__(self, reason: str, message: str, node_hint: int | None = None):
        super().__init__(message)
        self.reason = reason
        self.node_hint = node_hint


def v2_packet_size(samples_per_packet: int) -> int:
    """Bytes of a v2 packet carrying ``P`` samples: ``26 + 15·P``."""
    p = samples_per_packet
    return V2_FIXED_SIZE + V2_BYTES_PER_SAMPLE * check_int(samples_per_packet, "samples_per_packet", lo=1, hi=_MAX_P)


def _int_field(name: str, v, hi: int) -> int:
    return check_int(v, f"PacketV2.{name}", lo=0, hi=hi)


@dataclass(frozen=True, eq=False)
class PacketV2:
    """One v2 packet.

    node_id, seq : as v1 (uint8, uint16)
    counter : int
        Index of the packet's first sample since the node's power-on, uint24 (mod 2**24).
    raw : (P, 9) int16
        ``[gx gy gz ax ay az mx my mz]`` counts; acc and mag must fit 12 bits
        (−2048..2047).
    q_end : (4,) int16
        The node's cumulative orientation at the packet's last sample, Q14,
        ``[w, x, y, z]``, within 15 bits: ``0 <= w <= 32767`` (unsigned), ``x, y, z`` −16384 … 16383
        (see :mod:`wsnmocap.node.history`).
    history : int
        The 76-bit history word.
    """

    node_id: int
    seq: int
    counter: int
    raw: np.ndarray = field(repr=False)
    q_end: np.ndarray = field(repr=False)
    history: int = 0
    version: int = WIRE_V2

    def __post_init__(self):
        for name, hi in (("node_id", 255), ("seq", 0xFFFF), ("counter", COUNTER_V2_MODULUS - 1),
                         ("history", (1 << HISTORY_BITS) - 1)):
            object.__setattr__(self, name, _int_field(name, getattr(self, name), hi))
        if self.version != WIRE_V2:
            raise ValueError(f"PacketV2.version must be {WIRE_V2}, got {self.version!r}")
        raw = np.asarray(self.raw)
        if raw.ndim != 2 or raw.shape[1] != 9 or not 1 <= raw.shape[0] <= _MAX_P or not np.issubdtype(raw.dtype, np.integer):
            raise ValueError(f"PacketV2.raw must be integers of shape (P, 9), 1 <= P <= {_MAX_P}, got {raw.dtype} {raw.shape}")
        if raw[:, :3].min() < -32768 or raw[:, :3].max() > 32767:
            raise ValueError("PacketV2.raw gyro counts must fit int16")
        if raw[:, 3:].min() < -2048 or raw[:, 3:].max() > 2047:
            raise ValueError("PacketV2.raw acc/mag counts must fit 12 bits (-2048..2047)")
        object.__setattr__(self, "raw", raw.astype(np.int16))
        q = np.asarray(self.q_end)
        if (q.shape != (4,) or not np.issubdtype(q.dtype, np.integer) or not 0 <= q[0] <= _Q_MASK
                or q[1:].min() < -Q14 or q[1:].max() > Q14_MAX):
            raise ValueError(f"PacketV2.q_end must be four 15-bit Q14 integers (w 0..32767, x y z -16384..16383), got {q!r}")
        object.__setattr__(self, "q_end", q.astype(np.int16))

    @property
    def samples_per_packet(self) -> int:
        return int(self.raw.shape[0])

    @property
    def quaternion(self) -> np.ndarray:
        """``q_end`` as float64 ``[w, x, y, z]`` (not renormalised)."""
        return self.q_end.astype(np.float64) / Q14

    def __eq__(self, other) -> bool:
        if not isinstance(other, PacketV2):
            return NotImplemented
        return ((self.node_id, self.seq, self.counter, self.history) == (other.node_id, other.seq, other.counter, other.history)
                and np.array_equal(self.raw, other.raw) and np.array_equal(self.q_end, other.q_end))

    __hash__ = None


def pack12(values) -> bytes:
    """Pairs of 12-bit two's complement integers → 3 bytes each (an even count; see the byte table)."""
    v = np.asarray(values, dtype=np.int64).ravel()
    if v.size % 2:
        raise ValueError("pack12 needs an even number of values")
    u = v & 0xFFF
    a, b = u[0::2], u[1::2]
    out = np.empty((a.size, 3), dtype=np.uint8)
    out[:, 0] = a & 0xFF
    out[:, 1] = (a >> 8) | ((b & 0xF) << 4)
    out[:, 2] = b >> 4
    return out.tobytes()


def unpack12(data: bytes, count: int) -> np.ndarray:
    """``count`` (even) 12-bit two's complement values from ``3·count/2`` bytes, as int16."""
    by = np.frombuffer(data, dtype=np.uint8, count=3 * count // 2).astype(np.int64).reshape(-1, 3)
    a = by[:, 0] | ((by[:, 1] & 0xF) << 8)
    b = (by[:, 1] >> 4) | (by[:, 2] << 4)
    v = np.empty(count, dtype=np.int64)
    v[0::2], v[1::2] = a, b
    return np.where(v >= 2048, v - 4096, v).astype(np.int16)


def encode_v2(packet: PacketV2) -> bytes:
    """Bytes of a v2 packet (``26 + 15·P``), CRC-16/CCITT-FALSE last."""
    if not isinstance(packet, PacketV2):
        raise ValueError(f"encode_v2 needs a PacketV2, got {type(packet).__name__}")
    r = packet.raw
    body = (_HEADER.pack(WIRE_V2, packet.node_id, packet.seq, packet.counter & 0xFFFF, packet.counter >> 16)
            + r[:, :3].astype("<i2").tobytes() + pack12(r[:, 3:]) + pack_tail(packet.q_end, packet.history))
    return body + _CRC.pack(binascii.crc_hqx(body, 0xFFFF))


def pack_tail(q14, history: int) -> bytes:
    """The 17-byte orientation-and-history field: ``Σ (q_i mod 2**15) << 15·i + history << 60``, little-endian."""
    v = sum((int(x) & _Q_MASK) << (_Q_BITS * i) for i, x in enumerate(q14)) | (int(history) << (4 * _Q_BITS))
    return v.to_bytes(V2_TAIL_SIZE, "little")


def unpack_tail(data: bytes) -> tuple[list[int], int]:
    """:func:`pack_tail`'s inverse: the Q14 components (``w`` unsigned, ``x, y, z`` signed 15-bit) and the history word."""
    v = int.from_bytes(data[:V2_TAIL_SIZE], "little")
    q = [(v >> (_Q_BITS * i)) & _Q_MASK for i in range(4)]
    return q[:1] + [x - (1 << _Q_BITS) if x >> (_Q_BITS - 1) else x for x in q[1:]], v >> (4 * _Q_BITS)


def decode_v2(data) -> PacketV2:
    """Parse one v2 packet; :class:`DecodeError` (``short``, ``long``, ``crc``, ``version``, ``length``, ``quaternion``).

    :func:`wsnmocap.streaming.wire.decode_packet` calls it for version-2 bytes
    (after its own size and CRC checks, repeated here so it stands alone).
    """
    try:
        b = bytes(memoryview(data))
    except Exception:
        raise DecodeError("short", f"packet data must be bytes-like, got {type(data).__name__}") from None
    n = len(b)
    hint = b[1] if n >= 2 else None
    if n < V2_FIXED_SIZE + V2_BYTES_PER_SAMPLE:
        raise DecodeError("short", f"v2 packet of {n} bytes is shorter than the minimum {V2_FIXED_SIZE + V2_BYTES_PER_SAMPLE}", hint)
    if n > V2_FIXED_SIZE + V2_BYTES_PER_SAMPLE * _MAX_P:
        raise DecodeError("long", f"v2 packet of {n} bytes is longer than the maximum {V2_FIXED_SIZE + V2_BYTES_PER_SAMPLE * _MAX_P}", hint)
    if binascii.crc_hqx(b[:-2], 0xFFFF) != _CRC.unpack_from(b, n - 2)[0]:
        raise DecodeError("crc", "CRC-16/CCITT-FALSE mismatch", hint)
    if b[0] != WIRE_V2:
        raise DecodeError("version", f"protocol version {b[0]}, decode_v2 reads version {WIRE_V2}", hint)
    p, rem = divmod(n - V2_FIXED_SIZE, V2_BYTES_PER_SAMPLE)
    if rem or not 1 <= p <= _MAX_P:
        raise DecodeError("length", f"v2 packet of {n} bytes is not 26 + 15·P bytes (1 <= P <= {_MAX_P})", b[1])
    _, node_id, seq, c_lo, c_hi = _HEADER.unpack_from(b, 0)
    counter = c_lo | (c_hi << 16)
    gyr = np.frombuffer(b, dtype="<i2", count=3 * p, offset=V2_HEADER_SIZE).reshape(p, 3)
    am = unpack12(b[V2_HEADER_SIZE + 6 * p: V2_HEADER_SIZE + 15 * p], 6 * p).reshape(p, 6)
    q, hist = unpack_tail(b[V2_HEADER_SIZE + 15 * p:])
    norm = float(np.sqrt(sum(float(x) * x for x in q))) / Q14
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise DecodeError("quaternion", f"v2 cumulative orientation has norm {norm:.6f}, not 1 within {QUAT_NORM_TOL}", node_id)
    raw = np.hstack([gyr.astype(np.int16), am])
    return PacketV2(node_id, seq, counter, raw, np.array(q, dtype=np.int16), hist)


def node_packets(node_id: int, counts, q, samples_per_packet: int, k: int, *, spans=None, exp_bits: int = 0,
                 seq0: int = 0, counter0: int = 0, predict: bool | None = None) -> list[PacketV2]:
    """A v2 node's packets: ``counts`` ``(N, 9)`` and its cumulative ``q`` ``(N, 4)`` cut into ``P``-sample packets.

    Each packet carries ``q`` at its last sample (Q14) and a history of ``k``
    entries, entry ``j`` the rotation over the ``spans[j]`` packets before
    entry ``j − 1`` (default: one packet each, i.e. the ``k`` packets before
    this one; a cycle of layouts, :func:`~wsnmocap.node.history.layout_cycle`:
    the packet with sequence number ``seq`` carries layout ``seq mod n``),
    computed from the same Q14 values the packets send, so a
    receiver's chain closes to rounding; ``exp_bits`` per-entry exponent
    bits (:func:`~wsnmocap.node.history.encode_history`). A trailing partial
    packet is dropped. Quaternions scalar first ``[w, x, y, z]``.
    """
    v2_packet_size(samples_per_packet)  # validates P
    p = int(samples_per_packet)
    c = np.asarray(counts)
    qq = np.asarray(q, dtype=np.float64)
    m = c.shape[0] // p
    ends14 = quat_to_q14(qq[p - 1: m * p: p])
    ends = q14_to_quat(ends14)
    cycle = (tuple(check_spans(spans, k)),) if spans is None else layout_cycle(spans)
    if len(cycle[0]) != k:
        raise ValueError(f"history spans must be {k} positive integers (packets per entry), got {spans!r}")
    hist = [history_increments(ends, np.array(sp)) for sp in cycle]
    out = []
    for i in range(m):
        seq = (seq0 + i) % 0x10000
        lay = seq % len(cycle)
        out.append(PacketV2(node_id, seq, (counter0 + i * p) % COUNTER_V2_MODULUS, c[i * p:(i + 1) * p], ends14[i],
                            encode_history(hist[lay][i], k, exp_bits, np.array(cycle[lay]), predict)))
    return out


def history_increments(ends, spans) -> np.ndarray:
    """``(M, K, 3)`` the rotation vectors (rad, NaN before power-on) each of ``M`` packets' history carries.

    ``ends`` ``(M, 4)`` the node's orientation at each packet's end (scalar
    first); entry ``j`` of packet ``i`` is the rotation from the end ``o_{j+1}``
    packets before packet ``i − 1`` to the end ``o_j`` before it
    (``o`` the cumulative ``spans``).
    """
    e = np.asarray(ends, dtype=np.float64)
    sp = np.asarray(spans, dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sp)])  # entry j spans ends i-1-offsets[j+1] .. i-1-offsets[j]
    out = np.full((e.shape[0], sp.size, 3), np.nan)
    for j in range(sp.size):
        i = np.arange(1 + offsets[j + 1], e.shape[0])
        if i.size:
            out[i, j] = qt.as_rotvec(qt.multiply(qt.conjugate(e[i - 1 - offsets[j + 1]]), e[i - 1 - offsets[j]]))
    return out
