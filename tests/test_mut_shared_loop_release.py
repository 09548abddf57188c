"""A SharedReceiveLoop lets go of its sessions once all have left (session-8 mutation review, receiver_group.py).

Its group holds every member's receiver and the shared banks (for 2,000 segments' tracks ~100 MB); once the
last session left and the shared task ended, nothing of theirs may stay reachable from the loop object, which
a server keeps for the sessions to come.
"""

from __future__ import annotations

import asyncio
import gc
import weakref

from test_receiver_group import bodies_and_items

from wsnmocap.streaming import Receiver, SourcePinning, VirtualClock
from wsnmocap.streaming.receiver_group import SharedReceiveLoop
from wsnmocap.streaming.transports import DatagramQueue


async def _one_session(shared, body, grams):
    """Serve one session on ``shared`` until it was fed everything, stop it; a weak reference to its receiver."""
    clock = VirtualClock()
    clock.advance_to(max(d.arrival_time for d in grams) + 10.0)
    rx = Receiver(body, clock=clock)
    queue = DatagramQueue(100000, loop=asyncio.get_running_loop())
    stop = asyncio.Event()
    task = asyncio.ensure_future(shared.serve(queue, SourcePinning(rx), stop=stop))
    for d in grams:
        queue.put(d)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 30.0
    while rx.stats.datagrams < len(grams) and loop.time() < deadline:
        await asyncio.sleep(0.005)
    assert rx.stats.datagrams == len(grams)
    stop.set()
    await task
    return weakref.ref(rx)


def test_the_loop_keeps_no_session_after_the_last_one_left():
    bodies, items = bodies_and_items([{}], seconds=1.0)
    grams = [d for _, _b, d in items]

    async def main():
        shared = SharedReceiveLoop(poll_interval=0.01)
        ref = await _one_session(shared, bodies[0], grams)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10.0  # the shared task notices at its next wake-up (poll_interval)
        while loop.time() < deadline:
            gc.collect()
            if ref() is None:
                break
            await asyncio.sleep(0.01)
        # And the loop still serves the next session.
        again = await _one_session(shared, bodies[0], grams)
        return ref() is None, again is not None

    released, served_again = asyncio.run(main())
    assert released and served_again


def test_a_member_whose_tracks_are_another_length_fails_alone():
    """Shared banks need one track length: a session keeping another number of rows is refused when it attaches
    (its own serve raises), not when the shared task rebuilds the group, which would fail every session."""
    import dataclasses

    import pytest

    from wsnmocap.streaming import ReceiverSettings

    bodies, items = bodies_and_items([{}], seconds=1.0)
    grams = [d for _, _b, d in items]

    async def main():
        loop = asyncio.get_running_loop()
        clock = VirtualClock()
        clock.advance_to(items[-1][0] + 10.0)
        rx = Receiver(bodies[0], clock=clock)
        short = Receiver(dataclasses.replace(bodies[0], receiver=ReceiverSettings(track_seconds=0.5)), clock=clock)
        queues = [DatagramQueue(100000, loop=loop) for _ in range(2)]
        shared = SharedReceiveLoop(poll_interval=0.01)
        stop = asyncio.Event()
        first = asyncio.ensure_future(shared.serve(queues[0], SourcePinning(rx), stop=stop))
        await asyncio.sleep(0.02)
        with pytest.raises(ValueError, match="rows"):
            await shared.serve(queues[1], SourcePinning(short), stop=stop)
        for d in grams:
            queues[0].put(d)
        deadline = loop.time() + 30.0
        while rx.stats.datagrams < len(grams) and not first.done() and loop.time() < deadline:
            await asyncio.sleep(0.005)
        stop.set()
        await first  # the session already served is not failed by the refused one
        return rx

    rx = asyncio.run(main())
    assert rx.stats.datagrams == len(grams) and rx.stats.segment_updates > 0
