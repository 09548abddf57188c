"""The radio packet: header, raw int16 readings, CRC-16/CCITT-FALSE (byte table: docs/wire-format.md).

One packet carries ``P`` consecutive 9-axis samples of one node (``P = 6`` in
the reference set-up) and fits an IEEE 802.15.4 MAC payload (≤ 116 bytes with
short addresses and PAN-ID compression). All fields are little-endian::

    offset  size  field
    0       1     version            (1)
    1       1     node id            (0..255)
    2       2     sequence number    (uint16, +1 per packet, wraps 65535 -> 0)
    4       2     sample counter     (uint16, index of the packet's first sample, mod 2**16)
    6       18·P  readings           (P samples × [gx gy gz ax ay az mx my mz], int16)
    6+18·P  2     CRC-16/CCITT-FALSE (over bytes 0 .. 5+18·P)

``P`` is not stored: it follows from the length (``8 + 18·P``, ``1 ≤ P ≤ 6``).
Version 2 (:mod:`wsnmocap.node.wire_v2`: 12-bit acc/mag, 32-bit counter, the
node's own integrated orientation and its history) shares the first byte's
meaning and the trailing CRC; :func:`decode_packet` reads both.
Readings are the sensors' output counts, right-justified (a 12-bit
accelerometer reading of 1 g at 1 mg/LSB is 1000); :class:`SensorConfig`
turns counts into SI values (``value = count · lsb``).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

import numpy as np

from ..node.wire_v2 import WIRE_V2, DecodeError, PacketV2, decode_v2, encode_v2
from ..arrays import check_int, check_real
from ..simulation.sensors import PAPER_PLATFORM, SensorSet, SensorSpec

__all__ = [
    "WIRE_VERSION",
    "WIRE_V2",
    "WIRE_VERSIONS",
    "PacketV2",
    "HEADER_SIZE",
    "CRC_SIZE",
    "BYTES_PER_SAMPLE",
    "MAX_SAMPLES_PER_PACKET",
    "MAX_PACKET_SIZE",
    "MAX_802154_PAYLOAD",
    "SEQ_MODULUS",
    "COUNTER_MODULUS",
    "DECODE_REASONS",
    "Packet",
    "DecodeError",
    "SensorConfig",
    "crc16_ccitt_false",
    "packet_size",
    "encode_packet",
    "decode_packet",
    "try_decode_packet",
    "receiver_view",
    "packets_from_counts",
    "counts_to_si_rows",
]

#: Protocol version written in byte 0.
WIRE_VERSION = 1
#: Versions :func:`decode_packet` reads.
WIRE_VERSIONS = (WIRE_VERSION, WIRE_V2)
#: version, node id, sequence number, sample counter.
HEADER_SIZE = 6
CRC_SIZE = 2
#: 9 int16 readings per sample.
BYTES_PER_SAMPLE = 18
#: Largest P whose packet fits an 802.15.4 frame.
MAX_SAMPLES_PER_PACKET = 6
#: IEEE 802.15.4 (2006) aMaxPHYPacketSize 127 − MAC header (2 FCF + 1 DSN + 2 PAN + 2 dst + 2 src) − 2 FCS.
MAX_802154_PAYLOAD = 116
MAX_PACKET_SIZE = HEADER_SIZE + BYTES_PER_SAMPLE * MAX_SAMPLES_PER_PACKET + CRC_SIZE
MIN_PACKET_SIZE = HEADER_SIZE + BYTES_PER_SAMPLE + CRC_SIZE
SEQ_MODULUS = 1 << 16
COUNTER_MODULUS = 1 << 16

#: Why :func:`decode_packet` may reject bytes.
DECODE_REASONS = ("short", "long", "crc", "version", "length", "quaternion")

_HEADER = struct.Struct("<BBHH")
_CRC = struct.Struct("<H")

assert MAX_PACKET_SIZE <= MAX_802154_PAYLOAD


def crc16_ccitt_false(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data``: poly 0x1021, init 0xFFFF, no reflection, xorout 0.

    Check value: ``crc16_ccitt_false(b"123456789") == 0x29B1`` (KERMIT, the
    reflected variant, would give 0x2189). ``binascii.crc_hqx`` is this CRC
    with a caller-chosen initial value, computed in C.
    """
    return binascii.crc_hqx(data, init)


def packet_size(samples_per_packet: int = MAX_SAMPLES_PER_PACKET) -> int:
    """Bytes of a packet carrying ``samples_per_packet`` samples: ``8 + 18·P``."""
    p = _check_p(samples_per_packet)
    return HEADER_SIZE + BYTES_PER_SAMPLE * p + CRC_SIZE


def _check_p(p) -> int:
    return check_int(p, "samples_per_packet", lo=1, hi=MAX_SAMPLES_PER_PACKET)


@dataclass(frozen=True, eq=False)
class Packet:
    """One decoded (or to-be-encoded) packet.

    node_id : int, 0..255
    seq : int, 0..65535 (wraps)
    counter : int, 0..65535
        Node sample counter of the packet's first sample, modulo 2**16; it
        advances by ``P`` per packet.
    raw : (P, 9) int16
        Per sample ``[gx, gy, gz, ax, ay, az, mx, my, mz]`` output counts,
        sensor frame.
    version : int
        Protocol version (1).
    v2 : PacketV2 or None
        For a v2 packet seen through :func:`receiver_view`: the packet itself
        (the node's orientation and history, for ``bridge`` / ``bridge+fill``).
    """

    node_id: int
    seq: int
    counter: int
    raw: np.ndarray = field(repr=False)
    version: int = WIRE_VERSION
    v2: PacketV2 | None = field(default=None, repr=False)

    def __post_init__(self):
        for name, hi in (("node_id", 255), ("seq", SEQ_MODULUS - 1), ("counter", COUNTER_MODULUS - 1), ("version", 255)):
            object.__setattr__(self, name, check_int(getattr(self, name), f"Packet.{name}", lo=0, hi=hi))
        raw = np.asarray(self.raw)
        if raw.ndim != 2 or raw.shape[1] != 9 or not 1 <= raw.shape[0] <= MAX_SAMPLES_PER_PACKET:
            raise ValueError(f"Packet.raw must have shape (P, 9) with 1 <= P <= {MAX_SAMPLES_PER_PACKET}, got {raw.shape}")
        if raw.dtype != np.int16:
            if not np.issubdtype(raw.dtype, np.integer):
                raise ValueError(f"Packet.raw must hold integers (int16 counts), got dtype {raw.dtype}")
            if raw.size and (raw.min() < -32768 or raw.max() > 32767):
                raise ValueError("Packet.raw values must fit int16 (-32768..32767)")
            raw = raw.astype(np.int16)
        object.__setattr__(self, "raw", raw)

    @property
    def samples_per_packet(self) -> int:
        return int(self.raw.shape[0])

    def __eq__(self, other) -> bool:
        if not isinstance(other, Packet):
            return NotImplemented
        return (self.node_id, self.seq, self.counter, self.version) == (other.node_id, other.seq, other.counter, other.version) and np.array_equal(self.raw, other.raw)

    __hash__ = None


def encode_packet(packet: Packet | PacketV2) -> bytes:
    """Bytes of ``packet`` (v1: ``8 + 18·P``; a :class:`PacketV2`: ``26 + 15·P``), little-endian, CRC last."""
    if isinstance(packet, PacketV2):
        return encode_v2(packet)
    if not isinstance(packet, Packet):
        raise ValueError(f"encode_packet needs a Packet, got {type(packet).__name__}")
    body = _HEADER.pack(packet.version, packet.node_id, packet.seq, packet.counter) + packet.raw.astype("<i2", copy=False).tobytes()
    return body + _CRC.pack(crc16_ccitt_false(body))


def decode_packet(data) -> Packet | PacketV2:
    """Parse one packet (v1 or v2); raise :class:`DecodeError` for anything that is not a valid one.

    Checks, in this order: length at least ``8 + 18`` (``short``) and at most
    116 (``long``); CRC over everything but the last two bytes (``crc``);
    version byte (``version``); length of the form ``8 + 18·P`` (v1) or
    ``26 + 15·P`` (v2) (``length``); for v2 a cumulative orientation of unit
    norm (``quaternion``). Every version keeps the CRC in the last two bytes,
    so corruption is reported as ``crc`` whatever byte it hit.
    """
    try:
        b = bytes(memoryview(data))
    except Exception:
        raise DecodeError("short", f"packet data must be bytes-like, got {type(data).__name__}") from None
    n = len(b)
    hint = b[1] if n >= 2 else None
    if n < MIN_PACKET_SIZE:
        raise DecodeError("short", f"packet of {n} bytes is shorter than the minimum {MIN_PACKET_SIZE}", hint)
    if n > MAX_PACKET_SIZE:
        raise DecodeError("long", f"packet of {n} bytes is longer than the maximum {MAX_PACKET_SIZE}", hint)
    (crc,) = _CRC.unpack_from(b, n - CRC_SIZE)
    if crc16_ccitt_false(b[: n - CRC_SIZE]) != crc:
        raise DecodeError("crc", "CRC-16/CCITT-FALSE mismatch", hint)
    version, node_id, seq, counter = _HEADER.unpack_from(b, 0)
    if version == WIRE_V2:
        return decode_v2(b)
    if version != WIRE_VERSION:
        raise DecodeError("version", f"protocol version {version}, this receiver reads versions {WIRE_VERSIONS}", hint)
    p, rem = divmod(n - HEADER_SIZE - CRC_SIZE, BYTES_PER_SAMPLE)
    if rem:
        raise DecodeError("length", f"packet of {n} bytes is not 8 + 18·P bytes", hint)
    raw = np.frombuffer(b, dtype="<i2", count=9 * p, offset=HEADER_SIZE).reshape(p, 9).astype(np.int16)
    return Packet(node_id, seq, counter, raw, version)


def receiver_view(packet: Packet | PacketV2) -> Packet:
    """What the live receiver consumes: a v1 packet as it is, a v2 packet as its samples.

    The v2 sample counter is reduced modulo 2**16 (the receiver unwraps it
    with the sequence number, as for v1) and ``version`` stays 2. The packet
    itself rides along in ``v2``: a node whose strategy is ``bridge`` or
    ``bridge+fill`` uses its orientation and history
    (:mod:`wsnmocap.streaming.v2_channel`).
    """
    if isinstance(packet, PacketV2):
        return Packet(packet.node_id, packet.seq, packet.counter % COUNTER_MODULUS, packet.raw, WIRE_V2, packet)
    return packet


def try_decode_packet(data) -> Packet | PacketV2 | DecodeError:
    """:func:`decode_packet` that returns the :class:`DecodeError` instead of raising it."""
    try:
        return decode_packet(data)
    except DecodeError as exc:
        # Without its traceback: that holds this frame, whose local ``exc`` holds the error, a cycle only the
        # garbage collector frees. One per corrupt datagram filled gen 2 on a lossy radio: full collections in the loop.
        return exc.with_traceback(None)


def packets_from_counts(node_id: int, counts, samples_per_packet: int = MAX_SAMPLES_PER_PACKET, *, seq0: int = 0, counter0: int = 0) -> list[Packet]:
    """Cut a node's ``(N, 9)`` int16 counts (gyro, acc, mag) into consecutive packets.

    Packet ``k`` has ``seq = (seq0 + k) mod 2**16`` and ``counter = (counter0
    + k·P) mod 2**16``; a trailing partial packet is dropped (a node sends
    only full packets). This is what a node's firmware does, and what an
    emulator sends.
    """
    p = _check_p(samples_per_packet)
    c = np.asarray(counts)
    if c.ndim != 2 or c.shape[1] != 9:
        raise ValueError(f"counts must have shape (N, 9) (gyro, acc, mag counts), got {c.shape}")
    if not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"counts must be integers, got dtype {c.dtype}")
    n = c.shape[0] // p
    return [
        Packet(node_id, (seq0 + k) % SEQ_MODULUS, (counter0 + k * p) % COUNTER_MODULUS, c[k * p : (k + 1) * p])
        for k in range(n)
    ]


def counts_to_si_rows(raw: np.ndarray, scale: np.ndarray, limit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Many packets' counts at once: ``raw (k, P, 9)`` int16 with per-packet ``scale`` and ``limit`` ``(k, 9)``.

    Returns ``values (k, P, 9)`` float64 (gyro rad/s, acc m/s², mag µT in
    columns 0:3, 3:6, 6:9) and ``saturated (k, P)``; row ``r`` is bit for bit
    :meth:`SensorConfig.to_si_saturated` of ``raw[r]`` for the node whose
    :attr:`~SensorConfig.scale` and :attr:`~SensorConfig.limit` are
    ``scale[r]``, ``limit[r]`` (the same one multiplication per value).
    """
    v = raw.astype(np.float64) * scale[:, None, :]
    return v, (np.abs(v) >= limit[:, None, :]).any(axis=2)


def _lsb3(name: str, v) -> tuple[float, float, float]:
    arr = np.broadcast_to(np.asarray(v, dtype=np.float64), (3,)) if np.ndim(v) == 0 else np.asarray(v, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be a positive finite number or three of them (x, y, z), got {v!r}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class SensorConfig:
    """Raw-count scaling of one node's three sensors, SI units.

    ``*_lsb`` is the value of one count per axis (gyro rad/s, acc m/s², mag
    µT); ``*_full_scale`` the nominal range (same units), used to flag
    saturated samples. Defaults are the paper's platform
    (:data:`wsnmocap.simulation.PAPER_PLATFORM`): L3GD20 at ±250 dps, 8.75
    mdps/LSB; LSM303DLHC accelerometer ±2 g, 1 mg/LSB; magnetometer ±1.3
    gauss, 1100 (x, y) / 980 (z) LSB/gauss.
    """

    gyr_lsb: tuple[float, float, float] = PAPER_PLATFORM.gyr.lsb
    acc_lsb: tuple[float, float, float] = PAPER_PLATFORM.acc.lsb
    mag_lsb: tuple[float, float, float] = PAPER_PLATFORM.mag.lsb
    gyr_full_scale: float = PAPER_PLATFORM.gyr.full_scale
    acc_full_scale: float = PAPER_PLATFORM.acc.full_scale
    mag_full_scale: float = PAPER_PLATFORM.mag.full_scale

    def __post_init__(self):
        for s in ("gyr", "acc", "mag"):
            object.__setattr__(self, f"{s}_lsb", _lsb3(f"{s}_lsb", getattr(self, f"{s}_lsb")))
            fs = check_real(getattr(self, f"{s}_full_scale"), f"{s}_full_scale", lo=0, lo_open=True)
            object.__setattr__(self, f"{s}_full_scale", fs)
        object.__setattr__(self, "_scale", np.array(self.gyr_lsb + self.acc_lsb + self.mag_lsb))
        object.__setattr__(self, "_limit", np.repeat([self.gyr_full_scale, self.acc_full_scale, self.mag_full_scale], 3))

    @classmethod
    def from_sensor_set(cls, sensors: SensorSet) -> "SensorConfig":
        """The scaling of a simulator :class:`~wsnmocap.simulation.SensorSet`."""
        if not isinstance(sensors, SensorSet):
            raise ValueError(f"sensors must be a SensorSet, got {type(sensors).__name__}")
        g, a, m = (getattr(sensors, s) for s in ("gyr", "acc", "mag"))
        assert all(isinstance(x, SensorSpec) for x in (g, a, m))
        return cls(g.lsb, a.lsb, m.lsb, g.full_scale, a.full_scale, m.full_scale)

    @property
    def scale(self) -> np.ndarray:
        """``(9,)`` SI value of one count for ``[gx gy gz ax ay az mx my mz]``."""
        return self._scale.copy()

    @property
    def limit(self) -> np.ndarray:
        """``(9,)`` full scale per axis (gyro rad/s ×3, acc m/s² ×3, mag µT ×3): a value at or beyond it is saturated."""
        return self._limit.copy()

    def to_si(self, raw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Counts ``(N, 9)`` → ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT, each ``(N, 3)`` float64.

        ``value = count · lsb`` exactly as the simulator computes it, so
        round trips through the wire are bit-identical.
        """
        r = np.asarray(raw)
        if r.ndim != 2 or r.shape[1] != 9:
            raise ValueError(f"raw must have shape (N, 9), got {r.shape}")
        v = r.astype(np.float64) * self._scale
        return v[:, 0:3], v[:, 3:6], v[:, 6:9]

    def saturated(self, raw) -> np.ndarray:
        """``(N,)`` bool: some axis of the sample is at or beyond its nominal full scale."""
        return self.to_si_saturated(raw)[3]

    def to_si_saturated(self, raw) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`to_si` and :meth:`saturated` of the same counts from one conversion (the receiver's per-packet step)."""
        r = np.asarray(raw)
        if r.ndim != 2 or r.shape[1] != 9:
            raise ValueError(f"raw must have shape (N, 9), got {r.shape}")
        v = r.astype(np.float64) * self._scale
        return v[:, 0:3], v[:, 3:6], v[:, 6:9], (np.abs(v) >= self._limit).any(axis=1)

    def to_counts(self, gyr, acc, mag) -> np.ndarray:
        """SI samples (each ``(N, 3)``) → ``(N, 9)`` int16 counts, rounded and clipped to int16.

        NaN values become 0 (a node cannot send NaN).
        """
        parts = []
        for name, x in (("gyr", gyr), ("acc", acc), ("mag", mag)):
            a = np.asarray(x, dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
            parts.append(a)
        if not parts[0].shape == parts[1].shape == parts[2].shape:
            raise ValueError("gyr, acc and mag must have the same number of rows")
        v = np.hstack(parts) / self._scale
        v = np.where(np.isfinite(v), v, 0.0)
        return np.clip(np.rint(v), -32768, 32767).astype(np.int16)
