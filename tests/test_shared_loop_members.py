"""A SharedReceiveLoop forgets the sessions that left (review s7's LOW finding, receiver_group.py).

It used to keep every member it ever had: each later group rebuild copied the left sessions' estimators and
tracks into the shared banks again, and the left receivers were still asked whether a new one could join, so
a session on another clock was refused by a session that had already ended.
"""

from __future__ import annotations

import asyncio

from test_receiver_group import bodies_and_items

from wsnmocap.streaming import Receiver, SourcePinning, UpdateCollector, VirtualClock
from wsnmocap.streaming import receiver_group
from wsnmocap.streaming.receiver_group import ReceiverGroup, SharedReceiveLoop
from wsnmocap.streaming.transports import DatagramQueue


def _counting_groups(monkeypatch) -> list[int]:
    """The number of members of every group the shared task builds, in order."""
    builds: list[int] = []

    class Counted(ReceiverGroup):
        def __init__(self, members):
            builds.append(len(members))
            super().__init__(members)

    monkeypatch.setattr(receiver_group, "ReceiverGroup", Counted)
    return builds


def _member(body, items, clock):
    """A pinned receiver on ``clock`` with its collector and queue, and its datagrams."""
    col = UpdateCollector()
    pins = SourcePinning(Receiver(body, clock=clock, listeners=[col]))
    return pins, col, DatagramQueue(100000, loop=asyncio.get_running_loop()), [d for _, _b, d in items]


async def _fed(pins, grams, done, timeout=30.0):
    """Wait until ``pins`` was fed every datagram (or ``done`` finished, or the timeout)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while pins.receiver.stats.datagrams < len(grams) and not done.done() and loop.time() < deadline:
        await asyncio.sleep(0.005)


def test_sessions_one_after_another_each_get_a_group_of_their_own(monkeypatch):
    """Three sessions in turn, each on its own clock: each is served alone, none refused by one that ended."""
    builds = _counting_groups(monkeypatch)
    bodies, items = bodies_and_items([{}], seconds=2.0)

    async def serve():
        shared = SharedReceiveLoop(poll_interval=0.01)
        fed = []
        for _ in range(3):
            clock = VirtualClock()
            clock.advance_to(items[-1][0] + 10.0)
            pins, col, queue, grams = _member(bodies[0], items, clock)
            stop = asyncio.Event()
            task = asyncio.ensure_future(shared.serve(queue, pins, stop=stop))
            for d in grams:
                queue.put(d)
            await _fed(pins, grams, task)
            fed.append(pins.receiver.stats.datagrams == len(grams))
            stop.set()
            await task  # a refused member would raise here
            fed[-1] = fed[-1] and len(col.segments) > 0
        return fed

    assert asyncio.run(serve()) == [True, True, True]
    assert builds == [1, 1, 1]


def test_a_rebuild_leaves_out_the_member_that_left(monkeypatch):
    """A and B served together; B leaves; C attaches: the group is rebuilt over A and C only, and both are fed."""
    builds = _counting_groups(monkeypatch)
    bodies, items = bodies_and_items([{}, {}, {}], seconds=2.0)

    async def serve():
        clock = VirtualClock()
        clock.advance_to(items[-1][0] + 10.0)
        shared = SharedReceiveLoop(poll_interval=0.01)
        members = [_member(b, [it for it in items if it[1] == i], clock) for i, b in enumerate(bodies)]
        stops = [asyncio.Event() for _ in members]
        tasks = [asyncio.ensure_future(shared.serve(members[i][2], members[i][0], stop=stops[i])) for i in (0, 1)]
        deadline = asyncio.get_running_loop().time() + 30.0
        while not builds and asyncio.get_running_loop().time() < deadline:  # the task built the group over A and B
            await asyncio.sleep(0.005)
        stops[1].set()
        await tasks[1]
        tasks.append(asyncio.ensure_future(shared.serve(members[2][2], members[2][0], stop=stops[2])))
        for pins, _col, queue, grams in (members[0], members[2]):
            for d in grams:
                queue.put(d)
        for (pins, _col, _q, grams), task in zip((members[0], members[2]), (tasks[0], tasks[2])):
            await _fed(pins, grams, task)
        fed = [m[0].receiver.stats.datagrams == len(m[3]) for m in (members[0], members[2])]
        for s in stops:
            s.set()
        await asyncio.gather(*tasks)
        return fed, members[1][0].receiver.stats.datagrams

    fed, left_fed = asyncio.run(serve())
    assert fed == [True, True] and left_fed == 0
    assert builds == [2, 2]  # A+B, then A+C: B's estimators are not copied into the new banks
