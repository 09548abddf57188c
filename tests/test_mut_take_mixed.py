"""The batched path keeps each node's arrival order when a batch mixes rows of the joined decode with datagrams
decoded one by one (session-8 mutation review of ``fast_path.take_fast_rows``).

A batch whose datagrams are not all valid v1 rows of the body's length (here: junk, and a node's packets sent
as v2) takes the per-datagram path for those. Once one of a node's datagrams is on that path, the node's later
datagrams of the batch must follow it there, or the channel sees them out of arrival order: a packet that
arrived *after* a higher-numbered one would be released as if in order, and the reorder count (and what is
held) would differ from feeding the same datagrams one by one. The invariant asserted: ``feed_batch`` gives,
per node, the same updates and every counter the same as ``feed_datagram`` one datagram at a time.
"""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap.node.wire_v2 import PacketV2
from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import Receiver, UpdateCollector, VirtualClock, arm_body, encode_packet, packets_from_counts
from wsnmocap.streaming.pinning import SourcePinning

from test_receiver_batch import feed_part  # one part fed batched or one by one, then a poll

SRC = "udp:127.0.0.1:40000"
JUNK = b"\x07not a packet"


def _v2(p) -> bytes:
    raw = p.raw.copy()
    raw[:, 3:] = np.clip(raw[:, 3:], -2048, 2047)
    return encode_packet(PacketV2(p.node_id, p.seq, p.counter, raw, np.array([16384, 0, 0, 0], dtype=np.int16)))


def _packets(body, seconds=6.0):
    rec = simulate_arm(RandomMotion(seed=3, length=seconds), seed=3)
    out = {}
    for node, seg in zip(body.nodes, ("humerus", "forearm")):
        c = node.sensors.to_counts(rec[seg].gyr, rec[seg].acc, rec[seg].mag)
        out[node.node_id] = packets_from_counts(node.node_id, c, body.samples_per_packet, seq0=65500, counter0=7)
    return out


def _batches(body, swap_v2: bool):
    """Batches of 8 ``(arrival, bytes, source)`` datagrams (test_receiver_batch.feed_part's parts), each with junk
    first (the batch cannot go through the all-rows path) and, for node 1, two consecutive packets swapped: the
    higher first, sent as v2 when ``swap_v2`` (decoded one by one), else as v1 (a row its channel refuses: not the
    next expected)."""
    pks = _packets(body)
    period = body.samples_per_packet / body.rate
    batches, t = [], 100.0
    n = min(len(v) for v in pks.values())
    for k in range(2, n - 1, 3):
        a, b = pks[1][k], pks[1][k + 1]
        first = _v2(b) if swap_v2 else encode_packet(b)
        items = [JUNK, encode_packet(pks[2][k]), first, encode_packet(a), encode_packet(pks[2][k + 1]),
                 encode_packet(pks[1][k + 2]), encode_packet(pks[2][k + 2]), JUNK]
        batches.append([(t + 1e-4 * i, d, SRC) for i, d in enumerate(items)])
        t += 3 * period
    # Each node's first packets in order, before the pattern: the sessions start.
    head = [(99.0 + 0.01 * (2 * k + nid), encode_packet(pks[nid][k]), SRC) for k in range(2) for nid in (1, 2)]
    return [head] + batches


def _run(body, batches, batched: bool):
    clock = VirtualClock()
    col = UpdateCollector()
    pins = SourcePinning(Receiver(body, clock=clock, listeners=[col]))
    for part in batches:
        feed_part(pins, clock, part, batched)
    pins.flush()
    stats = pins.statistics()
    stats.pop("joint_updates")
    per_node = {}
    for u in col.segments:
        per_node.setdefault(u.node_id, []).append((u.seq, u.session, u.lam, u.arrival_time, u.published_time,
                                                    u.q.tobytes(), u.in_gap.tobytes()))
    return stats, per_node


@pytest.mark.parametrize("swap_v2", [True, False], ids=["v2-decoded-alone", "v1-row-refused"])
def test_a_mixed_batch_keeps_each_nodes_arrival_order(swap_v2):
    body = arm_body()
    batches = _batches(body, swap_v2)
    ref_stats, ref = _run(body, batches, batched=False)
    stats, got = _run(body, batches, batched=True)
    reordered = sum(n["reordered"] for n in ref_stats["nodes"].values())
    assert reordered >= len(batches) - 2  # every swapped pair is a reorder, one by one
    assert stats == ref_stats
    assert got.keys() == ref.keys() and all(got[k] == ref[k] for k in ref)
    assert sum(len(v) for v in ref.values()) >= 90  # nearly all 2 × 50 packets released
