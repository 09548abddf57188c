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
