"""Mutation review (session 6) of ReceiverGroup's failure path and SharedReceiveLoop's life cycle (receiver_group.py).

test_receiver_group.py checks a group against its members fed alone and one UDP run of two sessions: a failing
shared bank call not counted on its members, a member that left still fed, datagrams queued at the stop dropped, a
shared task that never ends (or is not restarted for a session that comes later), and a failure of that task
swallowed all left it green. Writing them found a hang (xfail below, reported to rx2000). Here the loop is driven directly (queues, receivers; no sockets).
"""

from __future__ import annotations

import asyncio
import dataclasses

import pytest

from test_receiver_batch import arms_body, stream

from wsnmocap.streaming import Receiver, UpdateCollector, VirtualClock
from wsnmocap.streaming.receiver_group import ReceiverGroup, SharedReceiveLoop
from wsnmocap.streaming.transports import Datagram, DatagramQueue


def _bodies(n):
    return [dataclasses.replace(arms_body(1), name=f"body{b}") for b in range(n)]


def _datagrams(body, seed, seconds=6.0):
    return [Datagram(d, t, s) for t, d, s in stream(body, seed=seed, seconds=seconds)]


def test_a_failing_shared_release_is_counted_on_each_member_with_fast_rows():
    """As a receiver fed alone counts a failing fast-lane release as an internal error (and loses those rows only),
    a group counts it on every member whose rows were in the failed call, and on no other."""
    bodies = _bodies(3)
    clock = VirtualClock()
    rxs = [Receiver(b, clock=clock) for b in bodies]
    group = ReceiverGroup(rxs)
    grams = [_datagrams(b, 20 + i) for i, b in enumerate(bodies)]
    clock.advance_to(max(d.arrival_time for d in grams[0][:40] + grams[1][:40]))
    group.feed([grams[0][:40], grams[1][:40], []])  # the start: fast rows from here on
    assert all(rx.stats.internal_errors == 0 for rx in rxs)

    def broken(*a, **kw):
        raise RuntimeError("bank failure (test)")

    group._lane.release = broken
    clock.advance_to(max(d.arrival_time for d in grams[0][40:60] + grams[1][40:60]))
    group.feed([grams[0][40:60], grams[1][40:60], []])
    assert [rx.stats.internal_errors for rx in rxs] == [1, 1, 0]


async def _serve(loop_, queue, rx, stop):
    await loop_.serve(queue, rx, stop=stop)


def _wait(cond, timeout=20.0):
    async def go():
        t = 0.0
        while not cond():
            await asyncio.sleep(0.01)
            t += 0.01
            if t > timeout:
                raise AssertionError("timed out")
    return go()


def _poll_guard(monkeypatch, limit=2000):
    """Make a shared task fail (instead of hanging the test) if it polls far more often than its interval allows."""
    calls = [0]
    plain = ReceiverGroup.poll

    def poll(self, now=None):
        calls[0] += 1
        if calls[0] > limit:
            raise RuntimeError("the shared receive task spins without yielding to the event loop")
        return plain(self, now)

    monkeypatch.setattr(ReceiverGroup, "poll", poll)


async def _start(bodies, clock, shared):
    loop = asyncio.get_running_loop()
    rxs = [Receiver(b, clock=clock, listeners=[UpdateCollector()]) for b in bodies]
    queues = [DatagramQueue(100000, loop=loop) for _ in bodies]
    stops = [asyncio.Event() for _ in bodies]
    tasks = [asyncio.ensure_future(_serve(shared, q, rx, s)) for q, rx, s in zip(queues, rxs, stops)]
    await asyncio.sleep(0.02)
    return rxs, queues, stops, tasks


def test_a_shared_loop_drains_at_the_stop_ends_with_its_members_and_restarts(monkeypatch):
    """Datagrams still queued when a member stops are fed before its serve returns; the task ends when every member
    has left, and a session attaching later gets a new one that feeds it. Mutations killed: the drain dropped, the
    members never marked as gone (the task runs on), no new task when the old one ended."""
    bodies = _bodies(2)
    grams = [_datagrams(b, 30 + i) for i, b in enumerate(bodies)]

    async def main():
        clock = VirtualClock()
        clock.advance_to(1e6)
        shared = SharedReceiveLoop(poll_interval=2.0)
        rxs, queues, stops, tasks = await _start(bodies, clock, shared)
        _poll_guard(monkeypatch)
        for q, g in zip(queues, grams):
            for d in g[:30]:
                q.put(d)
        await _wait(lambda: all(rx.stats.datagrams == 30 for rx in rxs))
        # Queued without waking the shared task (as datagrams arriving in the loop iteration of the stop), which
        # sleeps its whole poll interval: only the stopping member's own drain can feed them.
        queues[0]._q.extend(grams[0][30:50])
        stops[0].set()
        await tasks[0]
        assert rxs[0].stats.datagrams == 50 and queues[0].qsize() == 0
        for d in grams[1][30:60]:
            queues[1].put(d)
        await _wait(lambda: rxs[1].stats.datagrams == 60)
        stops[1].set()
        await tasks[1]
        await asyncio.wait_for(asyncio.shield(shared._task), 10.0)  # at its next wake-up
        # A session attaching later gets a task that feeds it.
        rx2 = Receiver(dataclasses.replace(bodies[0], name="late"), clock=clock)
        q2, stop2 = DatagramQueue(100000, loop=asyncio.get_running_loop()), asyncio.Event()
        late = asyncio.ensure_future(_serve(shared, q2, rx2, stop2))
        await asyncio.sleep(0.02)
        for d in grams[0][:20]:
            q2.put(d)
        await _wait(lambda: rx2.stats.datagrams == 20, timeout=5.0)
        stop2.set()
        await late

    asyncio.run(main())


def test_a_member_that_left_is_not_fed_and_the_others_are_still_served(monkeypatch):
    """Member 0 stops; its nodes keep sending (its socket is still open while its session shuts down): what reaches
    its queue is not fed by the shared task, and member 1 is still served. Mutation killed (once the defect is
    fixed): the shared task feeding every queue, left members' too."""
    bodies = _bodies(2)
    grams = [_datagrams(b, 50 + i) for i, b in enumerate(bodies)]

    async def main():
        clock = VirtualClock()
        clock.advance_to(1e6)
        shared = SharedReceiveLoop(poll_interval=0.01)
        rxs, queues, stops, tasks = await _start(bodies, clock, shared)
        _poll_guard(monkeypatch)
        stops[0].set()
        await tasks[0]
        for d in grams[0][:10]:
            queues[0].put(d)
        for d in grams[1][:30]:
            queues[1].put(d)
        try:
            await _wait(lambda: rxs[1].stats.datagrams == 30 or tasks[1].done(), timeout=10.0)
            if tasks[1].done():
                tasks[1].result()  # the guard's RuntimeError, raised by serve
            assert rxs[0].stats.datagrams == 0 and queues[0].qsize() == 10
        finally:
            stops[1].set()
            await asyncio.wait(tasks[1:], timeout=5.0)

    asyncio.run(main())


def test_a_failure_of_the_shared_task_is_raised_by_every_serve():
    bodies = _bodies(2)

    async def main():
        loop = asyncio.get_running_loop()
        clock = VirtualClock()
        shared = SharedReceiveLoop(poll_interval=0.01)
        rxs = [Receiver(b, clock=clock) for b in bodies]
        queues = [DatagramQueue(1000, loop=loop) for _ in bodies]
        stops = [asyncio.Event() for _ in bodies]
        tasks = [asyncio.ensure_future(_serve(shared, q, rx, s)) for q, rx, s in zip(queues, rxs, stops)]
        await _wait(lambda: shared._group is not None)  # built by the shared task's first wake-up, later under load

        def broken(batches):
            raise RuntimeError("group failure (test)")

        shared._group.feed = broken
        queues[1].put(_datagrams(bodies[1], 40)[0])
        done, _ = await asyncio.wait(tasks, timeout=10.0)
        assert len(done) == 2
        for t in tasks:
            with pytest.raises(RuntimeError, match="group failure"):
                t.result()

    asyncio.run(main())
