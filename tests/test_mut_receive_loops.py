"""Mutation review (session 7) of the group receive loops' releases (receiver_group.py): consume_group's final flush
and the SharedReceiveLoop task's poll.

Session 6's review left both as gaps: consume_group's test stands its clock past every reorder timeout, so the poll
of each wake-up releases what the flush would; and a shared task that never polled still passed, because every
serve flushes its member when it stops. Here each node's third-to-last packet is lost, so its last two wait in the
jitter buffer (fewer than ``reorder_packets``) until the reorder timeout (2 s here, longer than the packets'
spread), on a virtual clock the test moves.
"""

from __future__ import annotations

import asyncio
import dataclasses

from test_receiver_batch import arms_body, stream

from wsnmocap.streaming import Receiver, ReceiverSettings, UpdateCollector, VirtualClock
from wsnmocap.streaming.receiver_group import ReceiverGroup, SharedReceiveLoop, consume_group
from wsnmocap.streaming.transports import Datagram, DatagramQueue

REORDER_TIMEOUT = 2.0  # s


def _with_a_late_gap(body, seed, packets=30):
    """Each node's first ``packets`` datagrams without its third-to-last: the last two are held behind that gap."""
    per_node: dict[int, list] = {}
    for t, d, s in stream(body, seed=seed, seconds=4.0):
        per_node.setdefault(d[1], []).append(Datagram(d, t, s))
    out = []
    for grams in per_node.values():
        kept = grams[:packets]
        out += kept[:-3] + kept[-2:]
    return sorted(out, key=lambda d: d.arrival_time)


def _members(n, clock):
    settings = ReceiverSettings(reorder_timeout=REORDER_TIMEOUT)
    bodies = [dataclasses.replace(arms_body(1, receiver=settings), name=f"body{b}") for b in range(n)]
    cols = [UpdateCollector() for _ in bodies]
    rxs = [Receiver(b, clock=clock, listeners=[c]) for b, c in zip(bodies, cols)]
    return bodies, cols, rxs


async def _until(cond, timeout):
    t = 0.0
    while not cond() and t < timeout:
        await asyncio.sleep(0.01)
        t += 0.01
    return cond()


def _pending(rx):
    return sum(rx.pending(n) for n in rx.node_ids)


def test_consume_group_flushes_what_its_polls_hold_at_the_stop():
    """With the clock at the last arrival no reorder timeout has passed: only the final flush releases the packets
    behind each node's gap, and every received packet is then an update."""
    async def main():
        clock = VirtualClock()
        bodies, cols, rxs = _members(2, clock)
        grams = [_with_a_late_gap(b, 60 + i) for i, b in enumerate(bodies)]
        clock.advance_to(max(g[-1].arrival_time for g in grams))
        queues = [DatagramQueue(100000, loop=asyncio.get_running_loop()) for _ in bodies]
        stop = asyncio.Event()
        task = asyncio.ensure_future(consume_group(queues, ReceiverGroup(rxs), poll_interval=0.01, stop=stop))
        for q, g in zip(queues, grams):
            for d in g:
                q.put(d)
        assert await _until(lambda: all(rx.stats.datagrams == len(g) for rx, g in zip(rxs, grams)), 20.0)
        await asyncio.sleep(0.05)  # a few polls: they release nothing at this clock
        assert [_pending(rx) for rx in rxs] == [4, 4]  # two nodes, two held packets each
        stop.set()
        await asyncio.wait_for(task, 10.0)
        for rx, col, g in zip(rxs, cols, grams):
            assert _pending(rx) == 0
            assert len(col.segments) == len(g) == sum(n["received"] for n in rx.statistics()["nodes"].values())

    asyncio.run(main())


def test_the_shared_task_releases_timed_out_packets_while_its_members_are_served():
    """Once the clock passes the reorder timeout the shared task's poll releases the held packets, with no datagram
    arriving and before any member stops (the stop's flush would hide a task that never polls)."""
    async def main():
        clock = VirtualClock()
        bodies, cols, rxs = _members(2, clock)
        grams = [_with_a_late_gap(b, 70 + i) for i, b in enumerate(bodies)]
        last = max(g[-1].arrival_time for g in grams)
        clock.advance_to(last)
        loop = asyncio.get_running_loop()
        shared = SharedReceiveLoop(poll_interval=0.01)
        queues = [DatagramQueue(100000, loop=loop) for _ in bodies]
        stops = [asyncio.Event() for _ in bodies]
        tasks = [asyncio.ensure_future(shared.serve(q, rx, stop=s)) for q, rx, s in zip(queues, rxs, stops)]
        try:
            for q, g in zip(queues, grams):
                for d in g:
                    q.put(d)
            assert await _until(lambda: all(rx.stats.datagrams == len(g) for rx, g in zip(rxs, grams)), 20.0)
            await asyncio.sleep(0.05)
            assert [_pending(rx) for rx in rxs] == [4, 4]
            held = [len(c.segments) for c in cols]
            clock.advance_to(last + 2 * REORDER_TIMEOUT)
            assert await _until(lambda: all(_pending(rx) == 0 for rx in rxs), 3.0), "the shared task never polled"
            assert [len(c.segments) - h for c, h in zip(cols, held)] == [4, 4]
            assert not any(t.done() for t in tasks)
        finally:
            for s in stops:
                s.set()
            await asyncio.wait_for(asyncio.gather(*tasks), 10.0)

    asyncio.run(main())
