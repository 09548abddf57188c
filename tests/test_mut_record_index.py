"""Mutation review (session 10) of the recording's waiting index (streaming/record_index.py).

tests/test_record_index.py checks the index against the one-by-one rule with sequence numbers 0-5 only and no
datagram of exactly 4 bytes. Two mutations kept it green:

* the key read without the sequence number's high byte (``buf[head + 2]`` alone): the updates name the full
  16-bit number, so from sequence number 256 on no released packet found its datagram, and the recording would
  have logged none of them;
* the index taking datagrams of more than 4 bytes instead of 4 or more (the rule: a datagram naming a configured
  node, its node id and sequence number in bytes 1-3, waits; a 4-byte one waits too, is shed and counted);
* the byte bound shedding at ``>=`` instead of ``>``: no batch ever summed to the bound exactly;
* packets found both ways (a key with several datagrams) returned as a list even when all carry the body's P
  samples: the test iterated over ``raw`` either way, so the documented (r, P, 9) array was never checked.
"""

from __future__ import annotations

import numpy as np

from wsnmocap.streaming.record_index import ENTRY_OVERHEAD, WaitingDatagrams
from wsnmocap.streaming.wire import Packet, encode_packet

from test_record_index import NODES, P, ReferenceIndex  # tests/test_record_index.py


def _packet(node, seq):
    """The body's v1 packet of ``node`` with sequence number ``seq`` (any of 0-65535), readings from both."""
    raw = (np.arange(P * 9).reshape(P, 9) + (7 * seq) % 3000 + 100 * node).astype(np.int16)
    return encode_packet(Packet(node, seq, (6 * seq) % 65536, raw))


def _add(index, ref, times, blobs):
    index.add(np.array(times, np.float64), np.array([len(b) for b in blobs], np.int32), b"".join(blobs))
    ref.add(times, blobs)


def test_sequence_numbers_across_the_whole_16_bit_range_find_their_datagrams():
    seqs = [0, 255, 256, 257, 511, 4660, 32768, 65534, 65535]
    index, ref = WaitingDatagrams(NODES, P, 30.0, 1 << 20), ReferenceIndex(30.0, 1 << 20)
    blobs = [_packet(1 + i % 3, s) for i, s in enumerate(seqs)]
    times = [0.01 * i for i in range(len(seqs))]
    _add(index, ref, times, blobs)
    # Released in another order than they arrived; seq 256 of node 2 (never sent) finds nothing.
    order = [8, 2, 0, 5, 3, 1, 7, 4, 6]
    node = np.array([1 + i % 3 for i in order] + [2], np.int64)
    seq = np.array([seqs[i] for i in order] + [256], np.int64)
    arrival = np.array([times[i] for i in order] + [times[2]], np.float64)
    got = index.take(node, seq, arrival)
    want = ref.take(node.tolist(), seq.tolist(), arrival.tolist())
    assert got.update.tolist() == [u for u, _, _ in want] == list(range(len(seqs)))
    assert got.counter.tolist() == [c for _, c, _ in want] == [(6 * seqs[i]) % 65536 for i in order]
    for r, (_, _, raw) in zip(got.raw, want):
        np.testing.assert_array_equal(r, raw)
    assert index.held() == len(ref.rows) == 0


def test_a_datagram_of_seq_256_is_not_the_one_of_seq_0():
    # Same node, sequence numbers 0 and 256 (equal low bytes): each release finds its own datagram.
    index = WaitingDatagrams(NODES, P, 30.0, 1 << 20)
    blobs = [_packet(1, 0), _packet(1, 256)]
    index.add(np.array([1.0, 1.0]), np.array([len(b) for b in blobs]), b"".join(blobs))
    got = index.take(np.array([1]), np.array([256]), np.array([1.0]))
    assert got.update.tolist() == [0] and got.counter.tolist() == [(6 * 256) % 65536] and index.held() == 1
    got = index.take(np.array([1]), np.array([0]), np.array([1.0]))
    assert got.update.tolist() == [0] and got.counter.tolist() == [0] and index.held() == 0


def test_a_four_byte_datagram_naming_a_node_waits_and_is_shed_and_counted():
    index, ref = WaitingDatagrams(NODES, P, 1.0, 1 << 20), ReferenceIndex(1.0, 1 << 20)
    blobs = [bytes([1, 2, 9, 0]), bytes([1, 2, 9]), bytes([1, 9, 9, 0])]  # names node 2; too short; unconfigured node
    _add(index, ref, [0.0, 0.0, 0.0], blobs)
    assert index.held() == len(ref.rows) == 1 and index.nbytes == 4 + ENTRY_OVERHEAD
    got = index.take(np.array([2]), np.array([9]), np.array([0.0]))  # named, but no packet: nothing found, it leaves
    assert got.update.size == 0 and ref.take([2], [9], [0.0]) == [] and index.held() == len(ref.rows) == 0
    _add(index, ref, [5.0], [bytes([1, 3, 1, 0])])
    _add(index, ref, [7.0], [_packet(1, 1)])  # 2 s later: the horizon (1 s) sheds the 4-byte one
    index.shed()
    ref.shed()
    assert index.held() == len(ref.rows) == 1 and index.shed_count == ref.shed_count == 1


def test_an_index_holding_exactly_its_byte_bound_keeps_everything():
    """The bound: the oldest go while the index holds MORE than max_bytes (exactly max_bytes stays)."""
    blobs = [_packet(1, 1), _packet(2, 1), _packet(3, 1)]
    charged = sum(len(b) + ENTRY_OVERHEAD for b in blobs)
    for max_bytes, kept in ((charged, 3), (charged - 1, 2), (charged - len(blobs[0]) - ENTRY_OVERHEAD, 2)):
        index = WaitingDatagrams(NODES, P, 30.0, max_bytes)
        index.add(np.array([1.0, 1.1, 1.2]), np.array([len(b) for b in blobs]), b"".join(blobs))
        index.shed()
        assert index.held() == kept and index.shed_count == 3 - kept, max_bytes
        assert index.nbytes <= max_bytes


def test_packets_found_both_ways_come_back_as_one_array_when_all_carry_the_bodys_samples():
    """``Matched.raw`` is (r, P, 9) when every packet found carries P samples, the slow way (a key with two
    datagrams: a corrupt copy, then the packet) included; a list only when the sample counts differ."""
    good, other = _packet(1, 5), _packet(2, 6)
    corrupt = good[:10] + bytes([good[10] ^ 0xFF]) + good[11:]  # same key, bad CRC
    short = encode_packet(Packet(3, 7, 42, np.arange(18).reshape(2, 9).astype(np.int16)))  # 2 samples: decoded alone
    for blobs, want_shapes in (([corrupt, good, other], None), ([corrupt, good, other, short], [(P, 9), (P, 9), (2, 9)])):
        index, ref = WaitingDatagrams(NODES, P, 30.0, 1 << 20), ReferenceIndex(30.0, 1 << 20)
        times = [2.0] * len(blobs)
        _add(index, ref, times, blobs)
        keys = [(1, 5), (2, 6), (3, 7)][: 2 + (len(blobs) == 4)]
        node, seq = (np.array(c, np.int64) for c in zip(*keys))
        got = index.take(node, seq, np.full(len(keys), 2.0))
        want = ref.take(node.tolist(), seq.tolist(), [2.0] * len(keys))
        assert got.update.tolist() == [u for u, _, _ in want] == list(range(len(keys)))
        if want_shapes is None:
            assert isinstance(got.raw, np.ndarray) and got.raw.shape == (2, P, 9) and got.raw.dtype == np.int16
        else:
            assert isinstance(got.raw, list) and [r.shape for r in got.raw] == want_shapes
        for r, (_, _, raw) in zip(got.raw, want):
            np.testing.assert_array_equal(r, raw)
