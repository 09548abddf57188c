"""SharedReceiveLoop's ``feed_interval``: feeds start at least that far apart, and nothing changes in what is published.

A group feed has a fixed cost whatever it carries; a loop woken at every datagram pays it a thousand times a
second. With ``feed_interval`` the shared task waits until that long after its last feed's start (the queues
keep filling meanwhile) and feeds everything queued at once. Asserted: the feeds' starts on the event loop's
clock are never closer than the interval, datagrams given over many wake-ups are coalesced into fewer feeds,
and every node's estimates are bit for bit those of feeding its receiver alone, one datagram at a time.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from test_receiver_group import bodies_and_items

from wsnmocap.streaming import Receiver, UpdateCollector
from wsnmocap.streaming.receiver_group import ReceiverGroup, SharedReceiveLoop
from wsnmocap.streaming.transports import DatagramQueue

INTERVAL = 0.004


@pytest.mark.parametrize("bad", [-0.001, 0.05, 1.0, "0.002", None])
def test_a_feed_interval_outside_zero_to_the_poll_interval_is_refused(bad):
    with pytest.raises(ValueError, match="feed_interval"):
        SharedReceiveLoop(poll_interval=0.05, feed_interval=bad)


def _serve(bodies, items, feed_interval: float, monkeypatch) -> tuple[list, list]:
    """Items put into the members' queues a few at a time (the loop runs between); the feeds' start times."""
    starts: list[float] = []
    plain = ReceiverGroup.feed

    def timed(self, batches):
        starts.append(asyncio.get_running_loop().time())
        return plain(self, batches)

    monkeypatch.setattr(ReceiverGroup, "feed", timed)
    cols = [UpdateCollector() for _ in bodies]

    async def main():
        loop = asyncio.get_running_loop()
        shared = SharedReceiveLoop(poll_interval=0.05, feed_interval=feed_interval)
        queues = [DatagramQueue(100000, loop=loop) for _ in bodies]
        stop = asyncio.Event()
        tasks = [asyncio.ensure_future(shared.serve(q, Receiver(b, listeners=[c]), stop=stop))
                 for q, b, c in zip(queues, bodies, cols)]
        for i in range(0, len(items), 4):
            for _, m, d in items[i:i + 4]:
                queues[m].put(d)
            await asyncio.sleep(0)
        # Bounded, and ended by a task that finished (failed): gather below then raises what ended it.
        deadline = loop.time() + 60.0
        while any(q.qsize() for q in queues) and not any(t.done() for t in tasks) and loop.time() < deadline:
            await asyncio.sleep(0.005)
        stop.set()
        await asyncio.gather(*tasks)

    asyncio.run(main())
    return cols, starts


def test_feeds_start_at_least_the_interval_apart_and_publish_what_feeding_alone_does(monkeypatch):
    bodies, items = bodies_and_items([{}, {"loss": 0.05}], seconds=3.0)
    cols, starts = _serve(bodies, items, INTERVAL, monkeypatch)
    gaps = np.diff(starts)
    assert len(starts) >= 2 and gaps.min() >= INTERVAL - 1e-6
    assert len(starts) < len(range(0, len(items), 4)) / 2  # many wake-ups' datagrams per feed
    for m, (body, col) in enumerate(zip(bodies, cols)):
        ref = UpdateCollector()
        alone = Receiver(body, listeners=[ref])
        for _, b, d in items:
            if b == m:
                alone.feed_datagram(d)
        alone.flush()
        for node in {u.node_id for u in ref.segments}:
            a = np.vstack([u.q for u in ref.segments if u.node_id == node])
            b = np.vstack([u.q for u in col.segments if u.node_id == node])
            assert a.shape == b.shape and a.shape[0] > 60 and np.array_equal(a.view(np.uint8), b.view(np.uint8)), (m, node)
