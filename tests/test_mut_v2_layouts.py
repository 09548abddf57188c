"""Mutation review (session 7) of the v2 history layouts that alternate by sequence number (session 6: ef76d16,
4e36d2e): node/wire_v2.py, node/history.py, hybrid/bridged.py, streaming/v2_channel.py.

Each test names the mutation that left the suite green. Quaternions Hamilton, scalar first ``[w, x, y, z]``; rad.
"""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap.node import DEFAULT_SPANS
from wsnmocap.node.wire_v2 import node_packets


@pytest.mark.parametrize("k", [4, 6])
def test_node_packets_refuses_a_history_length_its_layouts_do_not_have_naming_the_spans(k):
    """Mutation: node_packets' check of ``k`` against the cycle's layouts dropped (the history encoder then failed
    with a message about increments, not naming the layout)."""
    q = np.tile([1.0, 0.0, 0.0, 0.0], (60, 1))
    with pytest.raises(ValueError, match=f"history spans must be {k} positive integers"):
        node_packets(0, np.zeros((60, 9), np.int16), q, 6, k, spans=DEFAULT_SPANS)
    assert len(node_packets(0, np.zeros((60, 9), np.int16), q, 6, 5, spans=DEFAULT_SPANS)) == 10


def _exact_packets(m=40, seed=2):
    """``m`` received packets of a turning node whose histories (default cycle, each packet its own spans) are exact."""
    from wsnmocap import quaternion as qt
    from wsnmocap.hybrid import NodePackets
    from wsnmocap.node.history import packet_spans

    rng = np.random.default_rng(seed)
    node = qt.from_rotvec(np.cumsum(rng.normal(0.0, 0.3, (m, 3)), axis=0))
    spans = np.array([packet_spans(DEFAULT_SPANS, i) for i in range(m)])
    k = spans.shape[1]
    hist = np.full((m, k, 3), np.nan)
    for i in range(m):
        offs = np.concatenate([[0], np.cumsum(spans[i])])
        for j in range(k):
            if i - 1 - offs[j + 1] >= 0:
                hist[i, j] = qt.as_rotvec(qt.multiply(qt.conjugate(node[i - 1 - offs[j + 1]]), node[i - 1 - offs[j]]))
    return NodePackets(np.ones(m, bool), node, hist, np.full((m, k), 1e-9), spans)


@pytest.mark.parametrize("packet", [20, 21])  # an even (spans 1, 1, 2, 4, 4) and an odd (2, 2, 4, 6, 8) packet
def test_the_history_check_counts_a_contradiction_just_beyond_the_closure_tolerance(packet):
    """check_history counts a first entry whose rotation differs from the received ends' by more than
    closure_tolerance of its step, and not one within it. Mutation: the tolerance doubled (the suite's
    contradictions were 0.4 rad, far beyond either)."""
    from wsnmocap import quaternion as qt
    from wsnmocap.hybrid.bridge import closure_tolerance
    from wsnmocap.hybrid.bridged import BridgeCounts, check_history

    tol = closure_tolerance([1e-9])
    axis = np.array([0.36, 0.48, 0.8])
    for factor, counted in ((1.5, 1), (0.6, 0)):
        pk = _exact_packets()
        h = pk.history[packet, 0]
        pk.history[packet, 0] = qt.as_rotvec(qt.multiply(qt.from_rotvec(h), qt.from_rotvec(factor * tol * axis)))
        c = BridgeCounts()
        check_history(pk, c)
        assert c.history_inconsistent == counted, factor


@pytest.mark.parametrize("post, lost, beyond", [(31, 16, 0), (31, 23, 0), (31, 24, 1), (30, 13, 0), (30, 14, 1)])
def test_a_gap_is_measured_with_the_reach_of_its_first_packets_own_layout(post, lost, beyond):
    """gap_ends reads the first packet after the gap in its own layout: an odd one (spans 2, 2, 4, 6, 8) reaches 22
    packets behind its predecessor, so a burst of 16 after an even packet is within its history, its chain closes on
    the received end 22 back and the lost ends it spans come out exact. Mutation: the offsets (the older ends kept
    and the beyond-history count) taken from the last packet before the gap, whose layout reaches 12."""
    from wsnmocap import quaternion as qt
    from wsnmocap.hybrid.bridged import BridgeCounts, gap_ends

    pk = _exact_packets(m=40)
    node = pk.q_end.copy()
    pre = post - lost - 1
    pk.received[pre + 1:post] = False
    pk.q_end[pre + 1:post] = np.nan
    c = BridgeCounts()
    ends = gap_ends(pk, pre, post, node[post - 1], c, 1)
    assert c.beyond_history == beyond and c.history_inconsistent == 0
    ok = np.all(np.isfinite(ends), axis=1)
    assert np.degrees(qt.angle_between(ends[ok], node[pre:post][ok])).max() < 1e-6
    reach = int(np.sum(pk.packet_spans(post)))
    assert c.history_closed == int(lost <= reach)  # the chain reaches the gap's start or passes it to a received end


def test_each_history_check_counts_when_the_live_checks_run_one_at_a_time():
    """The live bridge queues its history checks and runs them in blocks as long as the longest first span needs
    (statistics() runs the queue). Asked for statistics after every packet, each check is the first of its run:
    the counts must still be the batch driver's. Mutation: the block sized by the shortest first span (an odd
    packet's first block then reached before the array and its check was dropped)."""
    import dataclasses

    from test_v2_live import batch, v2_body

    from wsnmocap.streaming import Receiver, VirtualClock
    from wsnmocap.streaming.emulator import Emulator, load_source
    from wsnmocap.streaming.wire import PacketV2, decode_packet, encode_packet

    body = v2_body("bridge+fill")
    sig = load_source("sim", body, duration=5.0, seed=4)
    plans = []
    for plan in Emulator(body, sig, packet_format="v2", loss="ge:p=0.06,r=0.3", seed=6).plans:
        pks = [decode_packet(b) for b in plan.packets]
        data = [encode_packet(PacketV2(p.node_id, p.seq, p.counter, p.raw, p.q_end, p.history ^ (0b111 << 6)))
                if i % 3 == 1 else b for i, (p, b) in enumerate(zip(pks, plan.packets))]
        plans.append(dataclasses.replace(plan, packets=data))
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    for k in range(max(len(p.packets) for p in plans)):
        t = 100.0 + (k + 1) * body.samples_per_packet / body.rate
        clock.advance_to(t)
        for plan in plans:
            if k < len(plan.packets) and not plan.dropped[k]:
                rx.feed(plan.packets[k], t)
                rx.statistics()
    rx.flush()
    for plan in plans:
        _, counts = batch(body, plan, fill=True)
        assert rx.statistics()["nodes"][plan.node_id]["v2"]["history_inconsistent"] == counts.history_inconsistent > 2


def test_the_fill_reads_every_fill_packets_links_that_reach_back_before_the_gap():
    """Six fill packets after a burst of 16 that ends at an odd packet: the third (odd, reach 22) has an entry from
    the received end 21 before the first packet to a lost end; the last (even) reaches only 12 back. A contradicting
    value there must be seen (that packet is dropped as inconsistent, the others give exact ends). Mutation: the
    least squares' first end taken from the last fill packet's reach (session 5's rule), which cut that link."""
    from wsnmocap import quaternion as qt
    from wsnmocap.hybrid.bridged import BridgeCounts, gap_ends

    post, lost = 31, 16
    pre = post - lost - 1
    for corrupt, counted in ((False, 0), (True, 1)):
        pk = _exact_packets(m=40)
        node = pk.q_end.copy()
        pk.received[pre + 1:post] = False
        pk.q_end[pre + 1:post] = np.nan
        assert pk.packet_spans(post + 2).tolist() == [2, 2, 4, 6, 8]
        if corrupt:  # entry 5 of packet post + 2: from the end of packet post - 21 (received) to post - 13 (lost)
            pk.history[post + 2, 4] = qt.as_rotvec(qt.multiply(qt.from_rotvec(pk.history[post + 2, 4]),
                                                                qt.from_rotvec([0.0, 0.4, 0.0])))
        c = BridgeCounts()
        ends = gap_ends(pk, pre, post, node[post - 1], c, 6)
        assert c.history_inconsistent == counted
        ok = np.all(np.isfinite(ends), axis=1)
        assert ok.sum() > lost // 2  # most ends tied (the exactness below is not vacuous)
        assert np.degrees(qt.angle_between(ends[ok], node[pre:post][ok])).max() < 1e-6
