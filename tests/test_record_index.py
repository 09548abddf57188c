"""The recording's waiting index (streaming.record_index) against a plain list of (key, bytes) taken one by one.

The reference is the rule the module states, written the slow way: datagrams naming a configured node wait in
arrival order; an update takes, of the datagrams under its key (node, seq, arrival), the first that decodes as a
packet of that node, and every datagram under the key leaves; the oldest go while the bytes are over the bound or the
front is older than the horizon. Batches mix the body's packets, corrupt copies, packets of another length, short
junk, unconfigured nodes, keys named twice or never, and releases a batch later.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.streaming.record_index import ENTRY_OVERHEAD, WaitingDatagrams
from wsnmocap.streaming.wire import Packet, encode_packet, receiver_view, try_decode_packet

NODES = (1, 2, 3)
P = 6


class ReferenceIndex:
    def __init__(self, horizon, max_bytes):
        self.rows: list[tuple[tuple, bytes]] = []
        self.horizon, self.max_bytes, self.shed_count, self.newest = horizon, max_bytes, 0, -math.inf

    def add(self, times, blobs):
        for t, b in zip(times, blobs):
            if len(b) >= 4 and b[1] in NODES:
                self.rows.append(((b[1], b[2] | b[3] << 8, t), b))
                self.newest = max(self.newest, t)

    def take(self, node, seq, arrival):
        found = []
        for u, key in enumerate(zip(node, seq, arrival)):
            cands = [b for k, b in self.rows if k == key]
            self.rows = [(k, b) for k, b in self.rows if k != key]
            for b in cands:
                p = try_decode_packet(b)
                if not isinstance(p, Exception) and isinstance(receiver_view(p), Packet) and p.node_id == key[0]:
                    found.append((u, p.counter, p.raw))
                    break
        return found

    def shed(self):
        def size():
            return sum(len(b) + ENTRY_OVERHEAD for _, b in self.rows)

        while self.rows and (size() > self.max_bytes or self.rows[0][0][2] < self.newest - self.horizon):
            self.rows.pop(0)
            self.shed_count += 1


def _packet(node, seq, p=P):
    raw = (np.arange(p * 9, dtype=np.int16).reshape(p, 9) + 7 * seq + 100 * node).astype(np.int16)
    return encode_packet(Packet(node, seq, (6 * seq) % 65536, raw))


def _datagram(kind, node, seq):
    good = _packet(node, seq)
    if kind == "good":
        return good
    if kind == "corrupt":  # a flipped reading: same key, bad CRC
        return good[:10] + bytes([good[10] ^ 0xFF]) + good[11:]
    if kind == "short_p":  # a valid packet of 2 samples: decoded one by one
        return _packet(node, seq, 2)
    return bytes([1, node, seq & 0xFF, seq >> 8]) + bytes(5)  # junk naming the node


datagram = st.tuples(st.sampled_from(["good", "good", "good", "corrupt", "short_p", "junk"]),
                     st.sampled_from(NODES + (9,)), st.integers(0, 5), st.sampled_from([0.0, 0.5, 1.0, 2.5]))


@settings(max_examples=150, deadline=None)
@given(batches=st.lists(st.tuples(st.lists(datagram, max_size=12), st.lists(st.integers(0, 40), max_size=10)),
                        min_size=1, max_size=5),
       horizon=st.sampled_from([1.0, 30.0]), max_bytes=st.sampled_from([300, 1 << 20]))
def test_the_index_finds_and_sheds_what_the_one_by_one_rule_does(batches, horizon, max_bytes):
    ours = WaitingDatagrams(NODES, P, horizon, max_bytes)
    ref = ReferenceIndex(horizon, max_bytes)
    seen = []  # keys of every datagram so far: updates name some of them, and some keys nobody sent
    for k, (items, picks) in enumerate(batches):
        times = [10.0 * k + dt for *_, dt in items]
        blobs = [_datagram(kind, node, seq) for kind, node, seq, _ in items]
        seen += [(node, seq, t) for (_, node, seq, _), t in zip(items, times)]
        keys = [seen[i] if i < len(seen) else (1, 40 + i, 0.0) for i in picks]
        node, seq, arrival = (np.array(c, dtype) for c, dtype in zip(zip(*keys), (np.int64, np.int64, np.float64))) \
            if keys else (np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0))
        sizes = np.array([len(b) for b in blobs], np.int32)
        ours.add(np.array(times), sizes, b"".join(blobs))
        ref.add(times, blobs)
        got = ours.take(node, seq, arrival)
        want = ref.take(node.tolist(), seq.tolist(), arrival.tolist())
        ours.shed()
        ref.shed()
        assert got.update.tolist() == [u for u, _, _ in want]
        assert got.counter.tolist() == [c for _, c, _ in want]
        for r, (_, _, raw) in zip(got.raw, want):
            np.testing.assert_array_equal(r, raw)
        assert ours.held() == len(ref.rows) and ours.shed_count == ref.shed_count
        assert ours.nbytes == sum(len(b) + ENTRY_OVERHEAD for _, b in ref.rows)


def test_a_release_a_batch_later_finds_its_datagram_and_the_key_leaves():
    idx = WaitingDatagrams(NODES, P, 30.0, 1 << 20)
    blobs = [_packet(1, 7), _packet(2, 8)]
    idx.add(np.array([5.0, 5.1]), np.array([len(b) for b in blobs]), b"".join(blobs))
    first = idx.take(np.array([2]), np.array([8]), np.array([5.1]))
    assert first.update.tolist() == [0] and first.counter.tolist() == [48] and idx.held() == 1
    later = idx.take(np.array([1, 1]), np.array([7, 7]), np.array([5.0, 5.0]))  # named twice: the first takes it
    assert later.update.tolist() == [0] and idx.held() == 0
    np.testing.assert_array_equal(later.raw[0], try_decode_packet(blobs[0]).raw)


@settings(max_examples=200, deadline=None)
@given(data=st.data(), n_sizes=st.sampled_from([1, 3, 12]))
def test_gathered_rows_are_the_rows_sliced_one_by_one(data, n_sizes):
    # _gather copies rows of one size as rows of a window view (up to 8 sizes), else by an index of every byte:
    # both must give each row's bytes, in row order, whatever the sizes (0 included) and overlaps.
    from wsnmocap.streaming.record_index import _gather

    buf = np.frombuffer(data.draw(st.binary(min_size=40, max_size=200)), np.uint8)
    sizes = data.draw(st.lists(st.integers(0, 30), min_size=n_sizes, max_size=n_sizes, unique=True))
    rows = data.draw(st.lists(st.tuples(st.sampled_from(sizes), st.floats(0, 1)), max_size=30))
    size = np.array([s for s, _ in rows], np.int64)
    start = np.array([int(f * (buf.shape[0] - s)) for s, f in rows], np.int64)
    got = _gather(buf, start, size)
    want = b"".join(buf[a : a + s].tobytes() for a, s in zip(start.tolist(), size.tolist()))
    assert got.dtype == np.uint8 and got.tobytes() == want
