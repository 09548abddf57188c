"""Decoding a batch of datagrams at once: NumPy structured views over the concatenated bytes.

:func:`decode_many` gives, for each datagram, exactly what
:func:`~.wire.decode_packet` gives (a packet, or the :class:`~.wire.DecodeError`
it would raise), in the same order. Datagrams of one version and length are
decoded together: their bytes are joined once and read through a structured
dtype (header fields, ``(P, 9)`` int16 readings, CRC), and only the CRC
(``binascii.crc_hqx``, in C) is computed per datagram (:func:`v1_columns`, the
receive path's, checks versions, CRCs and header fields in one compiled pass, ``_v1_rows``). Anything else (another
length, a failed CRC, a version without a batch decoder) goes through
``decode_packet`` one by one, so error reasons and counts do not change.

:func:`v1_columns` is the batched receive path's form: the valid version-1
datagrams of one length as columns (node id, sequence number, counter, the
``(k, P, 9)`` readings, CRC) and no packet objects, the rest left to the
per-datagram path.

The step is pluggable by version byte: :data:`BATCH_DECODERS` maps a version
to a function ``(joined bytes, count, length) -> list of packets`` (or None
when the length is not one of that version's), used for datagrams of that
version; a version without an entry is decoded one datagram at a time.
"""

from __future__ import annotations

import binascii
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from .updates import _built
from .wire import BYTES_PER_SAMPLE, packet_size, CRC_SIZE, HEADER_SIZE, MAX_PACKET_SIZE, MIN_PACKET_SIZE, WIRE_VERSION, DecodeError, Packet, try_decode_packet

__all__ = ["BATCH_DECODERS", "V1Columns", "crc_matches", "decode_many", "decode_one", "packet_of_columns", "v1_columns", "v1_dtype"]

# Below this many datagrams of one kind the joined view costs more than it saves.
_MIN_GROUP = 4


@functools.lru_cache(maxsize=None)
def v1_dtype(p: int) -> np.dtype:
    """Structured dtype of a version-1 packet carrying ``p`` samples (little-endian, no padding)."""
    return np.dtype([("version", "u1"), ("node_id", "u1"), ("seq", "<u2"), ("counter", "<u2"),
                     ("raw", "<i2", (p, 9)), ("crc", "<u2")])


def _packet(node_id: int, seq: int, counter: int, raw: np.ndarray, version: int) -> Packet:
    # Every field comes from a checked packet of a valid layout: Packet's own checks would only repeat them.
    p = object.__new__(Packet)
    p.__dict__.update(node_id=node_id, seq=seq, counter=counter, raw=raw, version=version)
    return p


def _decode_v1(joined: bytes, count: int, length: int) -> list[Packet] | None:
    p, rem = divmod(length - HEADER_SIZE - CRC_SIZE, BYTES_PER_SAMPLE)
    if rem or not MIN_PACKET_SIZE <= length <= MAX_PACKET_SIZE:
        return None
    rec = np.frombuffer(joined, dtype=v1_dtype(p), count=count)
    # One int16 copy for the whole group (decode_packet copies per packet); each packet gets its own rows.
    raw = rec["raw"].astype(np.int16)
    nodes, seqs, counters = rec["node_id"].tolist(), rec["seq"].tolist(), rec["counter"].tolist()
    return [_packet(nodes[i], seqs[i], counters[i], raw[i], WIRE_VERSION) for i in range(count)]


#: version byte -> batch decoder of datagrams of that version and one length.
BATCH_DECODERS: dict[int, Callable[[bytes, int, int], list | None]] = {WIRE_VERSION: _decode_v1}


def decode_one(data) -> Packet | DecodeError:
    """:func:`~.wire.decode_packet` of ``data``, or the :class:`~.wire.DecodeError` it raises (as a value, freed by refcount: :func:`~.wire.try_decode_packet`)."""
    return try_decode_packet(data)


def _crc_ok(b: bytes) -> bool:
    return binascii.crc_hqx(memoryview(b)[:-CRC_SIZE], 0xFFFF) == int.from_bytes(b[-CRC_SIZE:], "little")


def decode_many(datas: Sequence[bytes]) -> list:
    """Decode each of ``datas``: a list of packets and :class:`~.wire.DecodeError` objects, one per datagram.

    Equal, datagram by datagram, to ``decode_packet`` (packets with the same
    fields and readings; errors with the same ``reason`` and ``node_hint``).
    """
    out: list = [None] * len(datas)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, d in enumerate(datas):
        if type(d) is bytes and len(d) >= MIN_PACKET_SIZE and d[0] in BATCH_DECODERS and _crc_ok(d):
            groups.setdefault((d[0], len(d)), []).append(i)
        else:
            out[i] = decode_one(d)
    for (version, length), idx in groups.items():
        packets = BATCH_DECODERS[version](b"".join([datas[i] for i in idx]), len(idx), length) if len(idx) >= _MIN_GROUP else None
        if packets is None:
            for i in idx:
                out[i] = decode_one(datas[i])
        else:
            for i, pk in zip(idx, packets):
                out[i] = pk
    return out


def _crc_table() -> np.ndarray:
    """The byte table of CRC-16/CCITT-FALSE (poly 0x1021, MSB first): :func:`~.wire.crc16_ccitt_false`'s CRC."""
    table = np.empty(256, np.int64)
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else c << 1
        table[b] = c & 0xFFFF
    return table


_CRC_TABLE = _crc_table()


@njit(cache=True)
def _crc_rows(buf, table):
    k, n = buf.shape
    out = np.empty(k, np.bool_)
    for r in range(k):
        crc = 0xFFFF
        for i in range(n - CRC_SIZE):
            crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ buf[r, i]) & 0xFF]
        out[r] = crc == (np.int64(buf[r, n - 2]) | (np.int64(buf[r, n - 1]) << 8))
    return out


def crc_matches(buf: np.ndarray) -> np.ndarray:
    """``(k,)`` bool: whether row ``r`` of ``buf`` (``(k, n)`` uint8, one datagram a row) ends in the little-endian
    CRC-16/CCITT-FALSE of its other bytes (what :func:`~.wire.decode_packet` checks)."""
    if buf.ndim != 2 or buf.dtype != np.uint8 or buf.shape[1] < CRC_SIZE:
        raise ValueError(f"buf must be (k, n >= {CRC_SIZE}) uint8, got {buf.shape} {buf.dtype}")
    return _crc_rows(buf, _CRC_TABLE)


@dataclass(frozen=True, eq=False)
class V1Columns:
    """The valid version-1 datagrams of one length in a batch, as columns (row ``r`` is datagram ``rows[r]``).

    rows : (k,) int64
        Positions of these datagrams in the batch, ascending.
    node_id, seq, counter, crc : (k,) int64
        Header fields and the trailing CRC (each row's CRC has been checked).
    raw : (k, P, 9) int16
        The readings, as :func:`~.wire.decode_packet` gives them per packet.
    """

    rows: np.ndarray
    node_id: np.ndarray
    seq: np.ndarray
    counter: np.ndarray
    crc: np.ndarray
    raw: np.ndarray

    def __len__(self) -> int:
        return int(self.rows.shape[0])


def v1_columns(datas: Sequence, samples_per_packet: int) -> V1Columns:
    """The datagrams of ``datas`` that :func:`~.wire.decode_packet` reads as version-1 packets of ``samples_per_packet`` samples.

    A datagram qualifies when it is ``bytes`` of length ``8 + 18·P`` with
    version byte 1 and a matching CRC: exactly the datagrams ``decode_packet``
    turns into a v1 :class:`~.wire.Packet` with ``P`` samples. Every other
    datagram (other length or version, bad CRC, not ``bytes``) is left out, for
    the per-datagram path to decode and count.
    """
    length = packet_size(samples_per_packet)
    # The common case (every datagram bytes of the length) tested by two C-level passes, no Python per datagram.
    if datas and set(map(type, datas)) == _BYTES and set(map(len, datas)) == {length}:
        candidates = None
        joined = b"".join(datas)
    else:
        candidates = [i for i, d in enumerate(datas) if type(d) is bytes and len(d) == length]
        joined = b"".join([datas[i] for i in candidates])
    buf = np.frombuffer(joined, np.uint8).reshape(-1, length)
    k = buf.shape[0]
    header, at = np.empty((4, k), np.int64), np.empty(k, np.int64)
    raw = np.empty((k, samples_per_packet, 9), np.int16)
    # Version byte, CRC, header fields and readings of every candidate in one compiled pass (good rows first).
    m = _v1_rows(buf, _CRC_TABLE, WIRE_VERSION, header, raw, at)
    rows = at[:m] if candidates is None else np.array(candidates, dtype=np.int64)[at[:m]]
    return _built(V1Columns, rows=rows, node_id=header[0, :m], seq=header[1, :m], counter=header[2, :m], crc=header[3, :m],
                  raw=raw if m == k else raw[:m])


_BYTES = {bytes}


@njit(cache=True, _nrt=False)
def _v1_rows(buf, table, version, header, raw, at):
    """The rows of ``buf`` ``(k, n)`` uint8 (one datagram a row, ``n = 8 + 18·P``) with ``version`` and a good CRC,
    compacted: row ``j`` of ``header`` (node id, seq, counter, CRC), ``raw (k, P, 9)`` int16 and ``at`` (the
    row of ``buf``) for the ``j``-th good one; returns how many. The CRC is :func:`_crc_rows`' loop; the fields
    are the little-endian reads of :func:`v1_dtype`."""
    k, n = buf.shape
    p = raw.shape[1]
    m = 0
    for r in range(k):
        if buf[r, 0] != version:
            continue
        crc = 0xFFFF
        for i in range(n - CRC_SIZE):
            crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ buf[r, i]) & 0xFF]
        got = np.int64(buf[r, n - 2]) | (np.int64(buf[r, n - 1]) << 8)
        if crc != got:
            continue
        header[0, m] = buf[r, 1]
        header[1, m] = np.int64(buf[r, 2]) | (np.int64(buf[r, 3]) << 8)
        header[2, m] = np.int64(buf[r, 4]) | (np.int64(buf[r, 5]) << 8)
        header[3, m] = got
        for i in range(p):
            for c in range(9):
                b = HEADER_SIZE + 2 * (9 * i + c)
                v = np.int64(buf[r, b]) | (np.int64(buf[r, b + 1]) << 8)
                raw[m, i, c] = np.int16(v - 65536 if v >= 32768 else v)
        at[m] = r
        m += 1
    return m


def packet_of_columns(cols: V1Columns, j: int) -> Packet:
    """Row ``j`` of ``cols`` as the :class:`~.wire.Packet` :func:`~.wire.decode_packet` gives for that datagram."""
    return _packet(int(cols.node_id[j]), int(cols.seq[j]), int(cols.counter[j]), cols.raw[j].copy(), WIRE_VERSION)
