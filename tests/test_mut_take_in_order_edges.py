"""``_NodeChannel.take_in_order`` (the batched path's sequencing) at edges its property test does not draw
(session-8 mutation review of channel.py).

It must take a packet exactly when ``accept`` would unwrap its number to the one expected next and release it at
once, and update what ``accept`` updates the way ``accept`` does:

* a packet whose counter is right for the next number but whose 16-bit seq is off by a multiple of 256 is
  another number for ``accept``: not taken (the seq compare is on all 16 bits);
* an arrival time earlier than the channel's last one (a clock step, a datagram stamped late) does not move
  ``last_arrival`` back (``accept`` keeps the maximum: the silence test for ``resync_after`` reads it).
"""

from __future__ import annotations

from test_receiver_batch import P, arms_body

from wsnmocap.streaming.channel import _NodeChannel


def _simple_channel(body, highest, arrival=10.0):
    """A started channel, nothing held, having released everything up to ``highest``: ``next`` is highest + 1."""
    ch = _NodeChannel(body.nodes[0], body, lambda *a: None, lambda: 0.0)
    ch.started, ch.highest, ch.next, ch.anchor_u, ch.anchor_counter = True, highest, highest + 1, 0, 0
    ch.highest_arrival = ch.last_arrival = arrival
    return ch


def test_a_seq_off_by_a_multiple_of_256_is_not_the_next_packet_even_with_its_counter():
    body = arms_body(1)
    for h in (100, 65400, 200000):
        for k in range(1, 256):
            ch = _simple_channel(body, h)
            u = h + 1
            seq = (u + 256 * k) & 0xFFFF
            assert ch.take_in_order(seq, (P * u) & 0xFFFF, 7, 10.0 + P / body.rate) is None, (h, k)
            assert ch.next == u and ch.highest == h
        ch = _simple_channel(body, h)  # and the packet with the right seq is taken
        assert ch.take_in_order((h + 1) & 0xFFFF, (P * (h + 1)) & 0xFFFF, 7, 10.0 + P / body.rate) == h + 1


def test_an_earlier_arrival_does_not_move_last_arrival_back():
    body = arms_body(1)
    ch = _simple_channel(body, 500, arrival=10.0)
    assert ch.take_in_order(501, (P * 501) & 0xFFFF, 7, 9.95) == 501  # 50 ms before the last arrival
    assert ch.last_arrival == 10.0
    assert ch.take_in_order(502, (P * 502) & 0xFFFF, 7, 10.5) == 502
    assert ch.last_arrival == 10.5
