"""When a node's packet may skip the jitter buffer (``_NodeChannel.take_in_order``): cases no other test reaches.

Mutation testing removed each condition of ``take_in_order`` in turn; these are the ones whose removal
left every test green although the per-datagram path then differs. As in tests/test_receiver_batch.py,
the same datagrams go through ``feed_batch`` and one by one and must give the same updates and counters.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from test_receiver_batch import PERIOD, SRC, arms_body, assert_equal_runs, stream
from wsnmocap.streaming import Packet, ReceiverSettings, arm_body, decode_packet, encode_packet
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.session import with_strategy


def test_a_stray_packet_waiting_as_a_restart_candidate_is_dropped_by_the_next_in_order_packet():
    """A second sender with node 1's id (its own seq and counter) sends now and then. Each stray packet is held
    as a restart candidate; the next packet of the real stream drops it (``stale``), so two strays in a row
    of the stranger's stream never confirm a restart. Mutation: an in-order packet took the fast lane while a
    candidate waited (the candidate stayed, and the stranger's next packet confirmed a restart)."""
    body = arms_body(1)
    items = stream(body, seed=31, seconds=4.0)
    rng = np.random.default_rng(31)
    raw = rng.integers(-500, 500, size=(6, 9)).astype(np.int16)
    for i, k in enumerate((10, 11, 20, 21)):
        t = 100.0 + (k + 1) * PERIOD + 0.001
        items.append((t, encode_packet(Packet(1, 40000 + i, (9000 + 6 * i) % 65536, raw)), SRC))
    items.sort(key=lambda x: x[0])
    stats = assert_equal_runs(body, items, sizes=(1, 2, 5))
    node = stats["nodes"][1]
    assert node["stale"] == 4 and node["restarts"] == 0 and node["resyncs"] == 0


def test_packets_faster_than_the_sample_rate_go_through_the_restart_logic_with_no_jump_tolerance():
    """``jump_tolerance = 0``: a packet arriving sooner after the previous one than its samples take is a
    restart candidate (a running node cannot send faster than it samples). Bunched arrivals trigger it.
    Mutations: the fast lane's jump check kept only ``resync_after`` (the candidate logic was skipped);
    ``take_in_order`` did not update ``highest_arrival``, which that check measures from."""
    body = arms_body(1, receiver=ReceiverSettings(jump_tolerance=0.0))
    items = stream(body, seed=32, seconds=4.0)
    # Every 9th period both nodes' packets arrive 0.1 periods after the previous ones (a burst).
    items = [(t - 0.9 * PERIOD if int(round((t - 100.0) / PERIOD)) % 9 == 0 else t, b, s) for t, b, s in items]
    items.sort(key=lambda x: x[0])
    stats = assert_equal_runs(body, items, sizes=(1, 4, 16))
    nodes = stats["nodes"].values()
    assert sum(n["stale"] + n["restarts"] for n in nodes) > 0


def test_v1_packets_of_a_bridge_fill_node_go_through_its_bridge_as_one_by_one():
    """A v2 (bridge+fill) node that sends some version-1 packets: the channel's bridge takes them (it completes
    the waiting fills and forgets the gap), which the fast lane cannot do. Mutation: ``take_in_order``
    ignored the v2 bridge (such v1 packets went straight to ``push_packet``)."""
    body = with_strategy(dataclasses.replace(arm_body(receiver=ReceiverSettings(jump_tolerance=None)), wire_format="v2"),
                         "bridge+fill")
    emu = Emulator(body, load_source("sim", body, duration=6.0, seed=4), packet_format="v2", loss="ge:p=0.06,r=0.3", seed=6)
    items = []
    for plan in emu.plans:
        for k, data in enumerate(plan.packets):
            if plan.dropped[k]:
                continue
            if k % 5 == 2:
                p = decode_packet(data)
                data = encode_packet(Packet(p.node_id, p.seq, p.counter, p.raw))  # the same samples as version 1
            items.append((100.0 + (k + 1) * PERIOD + 0.003 * plan.node_id, data, SRC))
    items.sort(key=lambda x: x[0])
    stats = assert_equal_runs(body, items, sizes=(1, 16, 300))
    assert sum(n["lost"] for n in stats["nodes"].values()) > 0


def test_a_stream_longer_than_resync_after_taken_by_the_fast_lane_is_never_resynced():
    """The fast lane must keep ``last_arrival`` as ``accept`` does, or a node that only ever took the fast lane
    looks silent once ``resync_after`` has passed since its session began. Mutation: ``take_in_order``
    did not update ``last_arrival`` (every node resynced after ``resync_after``)."""
    body = arms_body(1, receiver=ReceiverSettings(resync_after=1.0))
    stats = assert_equal_runs(body, stream(body, seed=33, seconds=4.0), sizes=(8, 64))
    assert all(n["resyncs"] == 0 and n["restarts"] == 0 for n in stats["nodes"].values())

