"""Mutation review (session 11) of SharedReceiveLoop's ``feed_interval`` (streaming/receiver_group.py).

The shared task waits until ``feed_interval`` after the last feed's *start* (the docstring's promise), so a
feed that itself took longer than the interval is followed at once by the next one when datagrams are
queued. Measuring from the feed's end instead (a one-line slip: the stamp taken after ``feed``) adds a whole
interval of wait after every long feed, which is exactly when the queues have filled most; the existing test
(feeds never closer than the interval) cannot see it. Here every feed takes three intervals (a blocking
sleep, as a big wake-up's estimator work would), and the next feed must follow within a fraction of an
interval of its end, while the starts stay at least one interval apart.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from test_receiver_group import bodies_and_items

from wsnmocap.streaming import Receiver
from wsnmocap.streaming.receiver_group import ReceiverGroup, SharedReceiveLoop
from wsnmocap.streaming.transports import DatagramQueue

INTERVAL = 0.02  # s
FEED = 3 * INTERVAL  # s, what each feed takes


def test_after_a_feed_longer_than_the_interval_the_next_starts_at_once(monkeypatch):
    starts, ends = [], []
    plain = ReceiverGroup.feed

    def slow(self, batches):
        loop = asyncio.get_running_loop()
        starts.append(loop.time())
        n = plain(self, batches)
        time.sleep(FEED)  # the event loop is held, as by a big feed's work
        ends.append(loop.time())
        return n

    monkeypatch.setattr(ReceiverGroup, "feed", slow)
    bodies, items = bodies_and_items([{}], seconds=2.0)

    async def main():
        loop = asyncio.get_running_loop()
        shared = SharedReceiveLoop(poll_interval=0.2, feed_interval=INTERVAL)
        queue = DatagramQueue(100000, loop=loop)
        stop = asyncio.Event()
        task = asyncio.ensure_future(shared.serve(queue, Receiver(bodies[0]), stop=stop))
        for _, _, d in items[:12]:
            queue.put(d)  # datagrams are always waiting when a feed ends
            await asyncio.sleep(0)
            while queue.qsize():
                await asyncio.sleep(0.001)
        stop.set()
        await task

    asyncio.run(main())
    assert len(starts) >= 8, len(starts)
    after_end = np.array(starts[1:]) - np.array(ends[:-1])
    assert np.diff(starts).min() >= INTERVAL - 1e-6
    # From its start the interval has long passed when a feed ends: no more waiting (the loop's own turn
    # takes well under a millisecond; the median keeps a loaded machine's odd late wake-up out).
    assert np.median(after_end) < INTERVAL / 2, after_end
