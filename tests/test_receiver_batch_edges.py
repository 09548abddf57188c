"""Edge cases of the batched receive path found by mutation review (see tests/test_receiver_batch.py for the main claim).

Each test feeds the same datagrams through ``feed_batch`` and one by one and
asserts per-node bit-identical updates and identical counters, in a case the
scenario tests reach only by chance: sequence numbers and sample counters
wrapping at 2**16 inside the stream, and a node falling silent past
``resync_after`` and coming back with the next sequence number.
"""

from __future__ import annotations

import numpy as np

from test_receiver_batch import P, PERIOD, SRC, arms_body, assert_equal_runs, node_counts
from wsnmocap.streaming import encode_packet, packets_from_counts


def _items(body, seed: int, seconds: float, seq0: int, counter0: int, pause_after: int | None = None, pause: float = 0.0):
    items = []
    for node_id, c in node_counts(body, seed, seconds).items():
        for k, p in enumerate(packets_from_counts(node_id, c, P, seq0=seq0 + node_id, counter0=counter0 + 7 * node_id)):
            t = 100.0 + (k + 1) * PERIOD + node_id * 0.003
            if pause_after is not None and k >= pause_after:
                t += pause
            items.append((t, encode_packet(p), SRC))
    items.sort(key=lambda x: x[0])
    return items


def test_sequence_and_counter_wraparound_inside_a_batch():
    """seq and counter wrap at 2**16 mid-stream: published seq stays 16-bit, times and indices run on, as one by one."""
    body = arms_body(1)
    items = _items(body, seed=11, seconds=4.0, seq0=65536 - 12, counter0=65536 - 40)
    stats = assert_equal_runs(body, items, sizes=(1, 8, 64))
    assert sum(n["received"] for n in stats["nodes"].values()) > 50
    assert sum(n["restarts"] for n in stats["nodes"].values()) == 0


def test_sequence_numbers_published_by_the_batch_path_are_the_wire_numbers():
    from test_receiver_batch import run

    body = arms_body(1)
    items = _items(body, seed=12, seconds=4.0, seq0=65536 - 12, counter0=65536 - 40)
    _, col, tap = run(body, items, 8)
    lane = [b for b in tap.batches if len(b) > 1]  # the fast lane's batches (per-datagram releases come as batches of one)
    seqs = np.concatenate([b.seq for b in lane])
    assert seqs.min() >= 0 and seqs.max() < 65536
    assert (seqs < 20).any() and (seqs > 65500).any()  # the stream did wrap inside the fast lane
    idx = {u.node_id: np.concatenate([x.sample_index for x in col.segments if x.node_id == u.node_id]) for u in col.segments}
    for node, ix in idx.items():
        assert np.array_equal(np.diff(ix), np.ones(len(ix) - 1, dtype=np.int64)), node  # sample indices do not wrap


def test_a_silence_past_resync_after_goes_through_the_per_datagram_path():
    """Every node pauses longer than resync_after and resumes with the next numbers: a resync, as one by one."""
    body = arms_body(1)
    pause = body.receiver.resync_after + 0.5
    items = _items(body, seed=13, seconds=4.0, seq0=100, counter0=1000, pause_after=12, pause=pause)
    stats = assert_equal_runs(body, items, sizes=(1, 8, 64))
    assert sum(n["resyncs"] for n in stats["nodes"].values()) >= 2


def test_a_failure_releasing_the_fast_rows_loses_only_them(monkeypatch):
    """An internal error in the fast lane's release is counted once; the batch's other datagrams are still processed.

    (It used to drop the whole batch: every other node's datagrams, decode errors and unknown nodes uncounted.)
    """
    from wsnmocap.streaming import Packet, Receiver, VirtualClock
    from wsnmocap.streaming.fast_path import FastLane
    from wsnmocap.streaming.transports import Datagram

    body = arms_body(1)
    items = _items(body, seed=14, seconds=3.0, seq0=5, counter0=50)
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    first, second, third = items[:20], items[20:40], items[40:60]
    clock.advance_to(first[-1][0])
    rx.feed_batch([Datagram(b, t, s) for t, b, s in first])
    before = rx.statistics()

    def broken(self, *args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(FastLane, "release", broken)
    junk = Datagram(b"\x01\x02\x03", second[0][0], SRC)
    stranger = Datagram(encode_packet(Packet(99, 1, P, np.zeros((P, 9), np.int16))), second[0][0], SRC)
    clock.advance_to(second[-1][0])
    rx.feed_batch([junk, stranger] + [Datagram(b, t, s) for t, b, s in second])
    s = rx.statistics()
    assert s["internal_errors"] == before["internal_errors"] + 1
    assert sum(s["decode_errors"].values()) == sum(before["decode_errors"].values()) + 1
    assert s["unknown_nodes"] == {99: 1}
    assert s["datagrams"] == before["datagrams"] + len(second) + 2

    monkeypatch.undo()
    clock.advance_to(third[-1][0])
    assert rx.feed_batch([Datagram(b, t, s) for t, b, s in third]) > 0  # the session goes on


def test_a_counter_jump_with_the_next_sequence_number_is_a_restart_as_one_by_one():
    """A node whose sample counter jumps while its seq goes on (a reboot keeping seq): not a fast row, a restart."""
    body = arms_body(1)
    items = []
    for node_id, c in node_counts(body, 15, 4.0).items():
        for k, p in enumerate(packets_from_counts(node_id, c, P, seq0=300 + node_id, counter0=4000 + node_id)):
            if node_id == 1 and k >= 15:
                p = type(p)(p.node_id, p.seq, (p.counter + 600 * P) % 65536, p.raw)
            items.append((100.0 + (k + 1) * PERIOD + node_id * 0.003, encode_packet(p), SRC))
    items.sort(key=lambda x: x[0])
    stats = assert_equal_runs(body, items, sizes=(1, 8, 64))
    assert stats["nodes"][1]["restarts"] >= 1 and stats["nodes"][2]["restarts"] == 0


def _seq_case():
    from hypothesis import strategies as st

    # the offset of seq from the expected number's low 16 bits: mostly none or one, else anything
    return st.integers(0, 300000), st.integers(-3, 40000), st.one_of(st.integers(-1, 1), st.integers(0, 65535))


def test_take_in_order_takes_exactly_the_number_the_sequencer_unwraps_to_when_it_is_the_next():
    """Around the 16-bit wrap and far from it: ``take_in_order`` takes a packet exactly when ``accept`` would unwrap
    its number to the one expected next (``highest + signed16(seq − highest)``, above ``highest``), with the
    counter that number implies; it returns that number and leaves ``next`` one past it."""
    from hypothesis import given, settings

    import dataclasses

    from hypothesis import strategies as st

    from wsnmocap.streaming import ReceiverSettings
    from wsnmocap.streaming.channel import _NodeChannel, _signed16

    # the default settings, and the longest resync_after (3,600 s: jumps of up to 30,000 packets taken)
    bodies = [arms_body(1), dataclasses.replace(arms_body(1), receiver=ReceiverSettings(resync_after=3600.0, jump_tolerance=None))]

    @settings(max_examples=400, deadline=None)
    @given(*_seq_case(), st.sampled_from(bodies))
    def check(h, d, e, body):
        s = body.receiver
        seq = (h + d + e) % 65536
        ch = _NodeChannel(body.nodes[0], body, lambda *a: None, lambda: 0.0)
        ch.started, ch.highest, ch.next, ch.anchor_u, ch.anchor_counter = True, h, h + d, 0, 0
        u = h + _signed16(seq - h)
        jump = (u - h) * P / body.rate
        arrival = 10.0 + max(jump, 0.0)
        ch.highest_arrival = ch.last_arrival = 10.0
        expect = u if (u == h + d and u > h and jump <= s.resync_after and arrival - 10.0 <= s.resync_after) else None
        got = ch.take_in_order(seq, (P * u) & 0xFFFF, 7, arrival)
        assert got == expect
        assert ch.next == (u + 1 if expect is not None else h + d)

    check()
