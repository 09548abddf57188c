"""The receiver's timeout check skips a channel that waits for a timeout not yet come (``_NodeChannel.waiting_since``).

At a session's start every node holds its first packet for the reorder timeout, and the check runs at every
datagram: draining every holding channel each time was most of a 2,000-node start's cost. The skip must change
nothing: against a receiver whose check drains every holding channel (the code before the skip, written out
here as the reference), every update bit for bit and every counter agree, batched or one by one, with
reordering, loss, duplicates and restarts; at the timeout's boundary (``now - arrival == reorder_timeout``,
exact in binary) the packet is released at that datagram, as the drain's own test says.
"""

from __future__ import annotations

import numpy as np
import pytest

from test_receiver_batch import PERIOD, SRC, _stats, arms_body, assert_same_updates, run, stream
from wsnmocap.streaming import Receiver, ReceiverSettings, UpdateCollector, VirtualClock, encode_packet, packets_from_counts
from wsnmocap.streaming.channel import _NodeChannel
from wsnmocap.streaming.transports import Datagram


def _drain_every_holding_channel(self, now: float) -> None:
    """Receiver._expire as it was before the skip."""
    for i in sorted(self._holding):
        ch = self._ordered[i]
        if ch.buffer:
            ch.drain(now)
        if not ch.buffer:
            self._holding.discard(i)


def _counting_drains(monkeypatch) -> list:
    calls = []
    drain = _NodeChannel.drain

    def counted(self, now, force=False):
        calls.append(now)
        return drain(self, now, force)

    monkeypatch.setattr(_NodeChannel, "drain", counted)
    return calls


SCENARIOS = {
    "reordering": {"jitter": 3 * PERIOD},
    "loss+reordering": {"loss": 0.15, "jitter": 2 * PERIOD},
    "duplicates+restarts": {"dup": 0.1, "jitter": PERIOD, "restart": True, "loss": 0.05},
}


@pytest.mark.parametrize("batched", [True, False])
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_skipping_waiting_channels_changes_no_update_and_no_counter(monkeypatch, name, batched):
    body = arms_body(3, receiver=ReceiverSettings(reorder_timeout=0.2))  # longer than a period: waits span datagrams
    items = stream(body, seed=11 + len(name), seconds=3.0, **SCENARIOS[name])
    drains = _counting_drains(monkeypatch)
    pins, col, _ = run(body, items, 16, batched=batched)
    skipping = len(drains)
    with monkeypatch.context() as m:
        m.setattr(Receiver, "_expire", _drain_every_holding_channel)
        drains.clear()
        ref_pins, ref, _ = run(body, items, 16, batched=batched)
    assert len(ref.segments) > 100
    assert_same_updates(ref.segments, col.segments)
    assert _stats(ref_pins) == _stats(pins)
    assert skipping < 0.8 * len(drains)  # and it does skip


def _first_packets(node_id: int, k: int):
    rng = np.random.default_rng(node_id)
    counts = rng.integers(-300, 300, size=(k * 6, 9)).astype(np.int16)
    counts[:, 5] = 1000  # gravity on z: the filter starts
    return [encode_packet(p) for p in packets_from_counts(node_id, counts, 6)]


@pytest.mark.parametrize("batched", [True, False])
def test_a_held_packet_is_released_at_the_datagram_that_reaches_its_timeout_exactly(batched):
    tmo = 0.0625  # binary: 100.0625 - 100.0 is exactly the timeout
    body = arms_body(1, receiver=ReceiverSettings(reorder_timeout=tmo))
    clock, col = VirtualClock(), UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[col])
    a, b = _first_packets(1, 1)[0], _first_packets(2, 1)[0]

    def feed(t, data):
        clock.advance_to(t)
        rx.feed_batch([Datagram(data, t, SRC)]) if batched else rx.feed_datagram(Datagram(data, t, SRC))

    feed(100.0, a)  # node 1's first packet: held (the start waits for the timeout or later packets)
    feed(100.03125, b)  # node 2's, before node 1's timeout: nothing released
    assert [u.node_id for u in col.segments] == []
    feed(100.0625, b)  # a copy of node 2's at node 1's timeout exactly: node 1's packet goes out now
    assert [(u.node_id, u.published_time) for u in col.segments] == [(1, 100.0625)]
