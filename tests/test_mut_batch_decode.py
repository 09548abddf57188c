"""batch_decode.v1_columns: a version-1 packet of another size is never a fast row (mutation review).

Mutation: the length test ``len(d) == 8 + 18·P`` became ``>=``, so where the body has fewer samples per
packet than the wire allows, a node sending more (counted ``wrong_size`` one by one) would have had its
bytes cut into the batch's packet records.
"""

from __future__ import annotations

import numpy as np

from wsnmocap.streaming import Packet, decode_packet, encode_packet
from wsnmocap.streaming.batch_decode import v1_columns


def _packet(node, seq, p):
    return encode_packet(Packet(node, seq, 3 * seq, np.arange(p * 9, dtype=np.int16).reshape(p, 9) * (seq + 1)))


def test_only_packets_of_the_bodys_size_are_columns():
    datas = [_packet(1, 5, 3), _packet(1, 6, 6), _packet(2, 7, 3), _packet(2, 8, 4), _packet(3, 9, 3)]
    cols = v1_columns(datas, 3)
    assert cols.rows.tolist() == [0, 2, 4]
    assert cols.seq.tolist() == [5, 7, 9] and cols.node_id.tolist() == [1, 2, 3]
    for j, i in enumerate(cols.rows.tolist()):
        assert np.array_equal(cols.raw[j], decode_packet(datas[i]).raw)


def test_a_datagram_of_another_version_with_a_good_crc_is_not_a_column():
    """The version byte is checked on its own, not only through the CRC (which covers it). Mutation: the compiled
    pass without its version test (a version-2 datagram of the v1 length with its CRC recomputed became a row)."""
    from wsnmocap.streaming.wire import crc16_ccitt_false

    datas = [_packet(n, 10 + n, 3) for n in range(6)]
    body = b"\x02" + datas[2][1:-2]
    datas[2] = body + crc16_ccitt_false(body).to_bytes(2, "little")
    # The common case's test, and the other (a bytearray is not bytes: left out too, as v1_columns says).
    for batch, rows in ((datas, [0, 1, 3, 4, 5]), (datas[:3] + [bytearray(datas[3])] + datas[4:], [0, 1, 4, 5])):
        cols = v1_columns(batch, 3)
        assert cols.rows.tolist() == rows and cols.seq.tolist() == [10 + r for r in rows]


def test_the_common_case_and_the_mixed_batch_give_the_same_columns():
    """All datagrams bytes of the length (the two C-level tests) and the same batch with one that is not (the
    per-datagram test): the same rows, fields and readings. Mutation: the common case's rows taken as 0..k-1 of
    the good ones only (a bad CRC shifted every later row)."""
    datas = [_packet(n, 20 + n, 3) for n in range(8)]
    datas[3] = datas[3][:-1] + bytes([datas[3][-1] ^ 0xFF])  # bad CRC
    whole, mixed = v1_columns(datas, 3), v1_columns(datas + [bytearray(datas[0])], 3)
    assert whole.rows.tolist() == mixed.rows.tolist() == [0, 1, 2, 4, 5, 6, 7]
    for name in ("node_id", "seq", "counter", "crc", "raw"):
        assert np.array_equal(getattr(whole, name), getattr(mixed, name)), name
    assert whole.raw.dtype == np.int16 and whole.node_id.dtype == np.int64
