"""The batched receive path between polls (session-8 mutation review of Receiver.arrive / feed_slow).

The equivalence tests of the batched path poll after every batch, which hides two duties of ``feed_batch``
itself, asserted here as "``feed_batch`` = ``feed_datagram`` one by one, with no poll at all":

* a node holding a packet (waiting for a lost one) that then goes silent has it released once its reorder
  timeout has passed at a later arrival of any node, even when every datagram of the batch is an in-order
  packet of other nodes (the live loop polls only every ``poll_interval``: 50 ms more latency otherwise);
* a datagram whose arrival time is not finite gets the receiver's clock, as one by one (no NaN latency).
"""

from __future__ import annotations

import numpy as np

from wsnmocap.streaming import Receiver, UpdateCollector, VirtualClock, arm_body, encode_packet, packets_from_counts
from wsnmocap.streaming.transports import Datagram

SRC = "udp:127.0.0.1:40000"


def _packets(body, n):
    P = body.samples_per_packet
    counts = np.tile(np.array([10, -5, 3, 0, 0, 2000, 300, 0, -500], dtype=np.int64), (n * P, 1))
    return {nid: packets_from_counts(nid, counts, P, seq0=100, counter0=0) for nid in (1, 2)}


def _run(body, batches, batched, clock_at):
    clock = VirtualClock()
    col = UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[col])
    for ds in batches:
        clock.advance_to(clock_at(ds))
        if batched:
            rx.feed_batch(ds)
        else:
            for d in ds:
                rx.feed_datagram(d)
    per_node = {}
    for u in col.segments:
        per_node.setdefault(u.node_id, []).append((u.seq, u.lam, u.arrival_time, u.published_time))
    return per_node, rx.statistics()


def test_a_held_packet_of_a_silent_node_is_released_at_other_nodes_arrivals_without_a_poll():
    body = arm_body()
    period = body.samples_per_packet / body.rate
    assert body.receiver.reorder_timeout < 10 * period
    pks = _packets(body, 40)
    start = [Datagram(encode_packet(pks[nid][k]), 100.0 + k * period + 0.001 * nid, SRC) for k in range(3) for nid in (1, 2)]
    # Node 1: packet 3 lost, packet 4 arrives (held, waiting for 3), then node 1 is silent.
    hold = [Datagram(encode_packet(pks[1][4]), 100.0 + 4 * period, SRC)]
    # Node 2 goes on in order, in batches of in-order packets only, well past the reorder timeout.
    rest = [[Datagram(encode_packet(pks[2][k]), 100.0 + k * period + 0.002, SRC) for k in range(j, j + 5)]
            for j in range(3, 38, 5)]
    batches = [start, hold] + rest
    ref, ref_stats = _run(body, batches, False, lambda ds: ds[-1].arrival_time)
    got, stats = _run(body, batches, True, lambda ds: ds[-1].arrival_time)
    assert [u[0] for u in ref[1]][-1] == pks[1][4].seq  # released one by one, without a poll
    assert got == ref
    for s in (stats, ref_stats):
        s.pop("joint_updates")
    assert stats == ref_stats


def test_a_non_finite_arrival_time_gets_the_clock_in_a_batch_as_one_by_one():
    body = arm_body()
    period = body.samples_per_packet / body.rate
    pks = _packets(body, 12)
    batches = []
    for j in range(0, 12, 4):
        ds = [Datagram(encode_packet(pks[nid][k]), 100.0 + k * period + 0.001 * nid, SRC) for k in range(j, j + 4) for nid in (1, 2)]
        ds[3] = Datagram(ds[3].data, float("nan"), SRC)
        ds[5] = Datagram(ds[5].data, float("inf"), SRC)
        batches.append(ds)
    ref, ref_stats = _run(body, batches, False, lambda ds: ds[0].arrival_time + 4 * period)
    got, stats = _run(body, batches, True, lambda ds: ds[0].arrival_time + 4 * period)
    assert all(np.isfinite(u[2]) for v in got.values() for u in v)
    assert got == ref
    for s in (stats, ref_stats):
        s.pop("joint_updates")
    assert stats == ref_stats
