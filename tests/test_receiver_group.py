"""ReceiverGroup (several bodies' receivers released together) against feeding each receiver alone.

Each body has its own receiver, source pinning and datagram source; the
streams of all bodies are merged in arrival order and cut into parts, and
each part is fed either to every receiver alone (``feed_batch`` of its
datagrams of that part) or to the group (one ``feed``). Per body, asserted
exactly: every segment update (fields and arrays bit for bit), every counter
of ``statistics()`` including ``joint_updates`` (the group cuts each member's
joint rows as the member's own ``feed_batch`` does), every joint's rows and
their names, the datagram taps. Both sides run on one virtual clock standing
at each part's last arrival.
"""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

from test_receiver_batch import PERIOD, SRC, arms_body, assert_same_updates, stream

from wsnmocap.streaming import Receiver, ReceiverSettings, UpdateCollector, VirtualClock
from wsnmocap.streaming.pinning import SourcePinning
from wsnmocap.streaming.receiver_group import ReceiverGroup, consume_group
from wsnmocap.streaming.transports import Datagram, DatagramQueue


def bodies_and_items(scenarios: list[dict], seconds: float = 4.0):
    """One body per scenario (1-3 arms; the same node ids and segment names in every body), each with its own source."""
    bodies, items = [], []
    for b, sc in enumerate(scenarios):
        body = dataclasses.replace(arms_body(1 + b % 3, calibrated=sc.pop("calibrated", False)), name=f"body{b}")
        bodies.append(body)
        src = f"udp:127.0.0.1:{41000 + b}"
        # the body's nodes send from its own source; spoofed packets keep theirs
        items += [(t, b, Datagram(d, t, src if s == SRC else s)) for t, d, s in stream(body, seed=11 + b, seconds=seconds, **sc)]
    items.sort(key=lambda x: (x[0], x[1]))
    return bodies, items


def run(bodies, items, size: int, grouped, pinned: bool = True):
    """Feed ``items`` in parts of ``size``; ``grouped(part_index)`` says whether that part goes through the group."""
    clock = VirtualClock()
    cols = [UpdateCollector() for _ in bodies]
    rxs = [Receiver(body, clock=clock, listeners=[c]) for body, c in zip(bodies, cols)]
    members = [SourcePinning(rx) for rx in rxs] if pinned else rxs
    group = ReceiverGroup(members)
    for k, i in enumerate(range(0, len(items), size)):
        part = items[i:i + size]
        clock.advance_to(part[-1][0])
        per_body = [[d for _, b, d in part if b == m] for m in range(len(bodies))]
        if grouped(k):
            group.feed(per_body)
        else:
            for member, ds in zip(members, per_body):
                if ds:
                    member.feed_batch(ds)
        group.poll()
    group.flush()
    return members, cols


def assert_same_per_body(bodies, a, b) -> None:
    (ma, ca), (mb, cb) = a, b
    for body, x, y, cx, cy in zip(bodies, ma, mb, ca, cb):
        assert len(cx.segments) > 50
        assert_same_updates(cx.segments, cy.segments)
        assert x.statistics() == y.statistics()
        for j in body.joints:
            ja, jb = cx.joint_arrays(j.name), cy.joint_arrays(j.name)
            assert ja["t"].size > 0 and all(np.array_equal(ja[k], jb[k], equal_nan=True) for k in ja), j.name
            assert [u.name for u in cx.joints] == [u.name for u in cy.joints]
            assert [len(u.t) for u in cx.joints] == [len(u.t) for u in cy.joints]
        assert {u.name for u in cy.joints} <= {j.name for j in body.joints}  # the member's own joint names
        isb = [[u.isb_rad for u in c.joints if u.isb_rad is not None] for c in (cx, cy)]
        assert len(isb[0]) == len(isb[1]) and (not isb[0] or np.array_equal(np.vstack(isb[0]), np.vstack(isb[1]), equal_nan=True))
        taps = [(d.data, d.arrival_time, d.source) for d in cx.datagrams]
        assert taps == [(d.data, d.arrival_time, d.source) for d in cy.datagrams]


SCENARIOS = [{}, {"loss": 0.1, "jitter": PERIOD}, {"restart": True, "corrupt": 0.05, "calibrated": True},
             {"zeros": True, "wild": True, "junk": 40, "spoof": True}]


@pytest.mark.parametrize("size", [1, 7, 48, 400])
def test_a_group_feeds_each_member_as_its_own_feed_batch(size):
    bodies, items = bodies_and_items([dict(s) for s in SCENARIOS])
    alone = run(bodies, items, size, grouped=lambda k: False)
    together = run(bodies, items, size, grouped=lambda k: True)
    assert_same_per_body(bodies, alone, together)
    stats = [m.statistics() for m in together[0]]
    # each body's scenario shows in its own counters, and nowhere else
    assert sum(n["lost"] for n in stats[1]["nodes"].values()) > 0 and sum(n["lost"] for n in stats[0]["nodes"].values()) == 0
    assert sum(n["restarts"] for n in stats[2]["nodes"].values()) > 0
    assert sum(n["conflicts"] for n in stats[3]["nodes"].values()) > 0
    assert all(sum(n["conflicts"] for n in s["nodes"].values()) == 0 for s in stats[:3])
    assert sum(s["segment_updates"] for s in stats) == sum(len(c.segments) for c in together[1])


def test_members_fed_alone_between_group_feeds_stay_bit_identical():
    """After grouping, a member's own feed_batch goes through the shared banks: mixing both paths changes nothing."""
    bodies, items = bodies_and_items([{}, {"loss": 0.08}, {"jitter": PERIOD}])
    alone = run(bodies, items, 30, grouped=lambda k: False, pinned=False)
    mixed = run(bodies, items, 30, grouped=lambda k: k % 3 != 1, pinned=False)
    assert_same_per_body(bodies, alone, mixed)


def test_one_estimator_call_and_one_joint_call_per_group_feed(monkeypatch):
    bodies, items = bodies_and_items([{}, {}, {}])
    calls = {"bank": 0, "joints": 0}
    import wsnmocap.hybrid.bank as hb
    import wsnmocap.streaming.joint_batch as jbm

    for mod, name, key in ((hb.EstimatorBank, "_push", "bank"), (jbm.JointBank, "update_rows", "joints")):
        plain = getattr(mod, name)
        def counted(self, rows, *a, _plain=plain, _key=key, **kw):
            calls[_key] += len(rows) > 0  # calls with packets (the receivers' constructors compile with none)
            return _plain(self, rows, *a, **kw)

        monkeypatch.setattr(mod, name, counted)
    # 12 nodes in all, their packets a few ms apart every 0.12 s: a part of 12 holds one packet of each node
    n_parts = len(range(0, len(items), 12))
    run(bodies, items, 12, grouped=lambda k: True)
    # every part after the start carries fast rows of all three bodies: one call each, not three
    assert n_parts - 3 <= calls["bank"] <= n_parts and n_parts - 3 <= calls["joints"] <= n_parts


def test_a_group_refuses_members_it_cannot_share():
    clock = VirtualClock()
    a = Receiver(arms_body(1), clock=clock)
    with pytest.raises(ValueError, match="same clock"):
        ReceiverGroup([a, Receiver(arms_body(1), clock=VirtualClock())])
    with pytest.raises(ValueError, match="samples_per_packet and rate"):
        ReceiverGroup([a, Receiver(dataclasses.replace(arms_body(1), rate=100.0), clock=clock)])
    with pytest.raises(ValueError, match="same number of rows"):
        ReceiverGroup([a, Receiver(arms_body(1, receiver=ReceiverSettings(track_seconds=0.5)), clock=clock)])
    with pytest.raises(ValueError, match="appears twice"):
        ReceiverGroup([a, SourcePinning(a)])
    with pytest.raises(ValueError, match="one entry per member"):
        ReceiverGroup([a]).feed([[], []])



def _pinned_members(bodies, items):
    """Per body: a collector, a pinned receiver on one virtual clock past the last item, a datagram queue on this loop."""
    clock = VirtualClock()
    clock.advance_to(items[-1][0] + 10.0)
    cols = [UpdateCollector() for _ in bodies]
    pins = [SourcePinning(Receiver(b, clock=clock, listeners=[c])) for b, c in zip(bodies, cols)]
    return cols, pins, [DatagramQueue(100000, loop=asyncio.get_running_loop()) for _ in bodies]


def test_consume_group_feeds_every_queue_and_flushes_on_stop():
    bodies, items = bodies_and_items([{}, {"jitter": PERIOD}])

    async def serve():
        cols, pins, queues = _pinned_members(bodies, items)
        stop = asyncio.Event()
        task = asyncio.ensure_future(consume_group(queues, ReceiverGroup(pins), poll_interval=0.01, stop=stop))
        for i in range(0, len(items), 50):
            for _, b, d in items[i:i + 50]:
                queues[b].put(d)
            await asyncio.sleep(0)
        while any(q.qsize() for q in queues):
            await asyncio.sleep(0.005)
        stop.set()
        await task
        return pins, cols

    pins, cols = asyncio.run(serve())
    for m, (p, c) in enumerate(zip(pins, cols)):
        sent = sum(1 for _, b, _d in items if b == m)
        assert p.statistics()["datagrams"] == sent
        assert sum(n["received"] for n in p.statistics()["nodes"].values()) == len(c.segments) > 0
        assert sum(n["pending"] for n in p.statistics()["nodes"].values()) == 0  # flushed


def test_sessions_sharing_a_receive_loop_serve_each_body_as_alone():
    """Two sessions (same node ids, own ports) on one event loop with one SharedReceiveLoop: each body's estimates are its own."""
    import socket
    import threading
    import time

    from wsnmocap.streaming import ServeConfig, Session, arm_body
    from wsnmocap.streaming.emulator import Emulator, load_source
    from wsnmocap.streaming.receiver_group import SharedReceiveLoop

    bodies = [dataclasses.replace(arm_body(receiver=ReceiverSettings(jump_tolerance=None)), name=f"b{i}") for i in range(2)]
    cols = [UpdateCollector() for _ in bodies]
    shared = SharedReceiveLoop(poll_interval=0.01)
    sessions = [Session(ServeConfig(body=b, udp_ports=(0,), status=False), listeners=[c], install_signals=False,
                        receive_loop=shared) for b, c in zip(bodies, cols)]
    results = {}

    def serve():
        async def main():
            return await asyncio.gather(*(s.run() for s in sessions))

        results["all"] = asyncio.run(main())

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    for s in sessions:
        assert s.ready.wait(120), "session did not start"
    plans = [Emulator(b, load_source("sim", b, duration=3.0, seed=5 + i)).plans for i, b in enumerate(bodies)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = [[] for _ in bodies]
    n = len(plans[0][0].packets)
    for k in range(n):
        for i, s in enumerate(sessions):
            for plan in plans[i]:
                sock.sendto(plan.packets[k], s.udp_addresses[0])
                sent[i].append(plan.packets[k])
        time.sleep(0.002)
    sock.close()
    deadline = time.monotonic() + 60
    while any(s.receiver.stats.datagrams < len(d) for s, d in zip(sessions, sent)) and time.monotonic() < deadline:
        time.sleep(0.02)
    for s in sessions:
        s.request_stop()
    th.join(60)
    assert not th.is_alive() and all(not r.errors for r in results["all"]), [r.errors for r in results["all"]]
    for body, col, data in zip(bodies, cols, sent):
        ref = UpdateCollector()
        alone = Receiver(body, listeners=[ref])
        for d in data:
            alone.feed(d)
        alone.flush()
        for node in (1, 2):
            a = np.vstack([u.q for u in ref.segments if u.node_id == node])
            b = np.vstack([u.q for u in col.segments if u.node_id == node])
            assert a.shape == b.shape == (n * 6, 4) and np.array_equal(a.view(np.uint8), b.view(np.uint8)), node


def test_a_session_attaching_while_the_shared_task_waits_is_fed_with_the_others(monkeypatch):
    """The shared task waits with the members it had; one attaching meanwhile must be in the very next feed.

    (The race behind a session error seen once in a full run: the task built its feed from the member
    list of before its wait, one entry short of the rebuilt group, and ended with a ValueError.)
    """
    from wsnmocap.streaming import receiver_group
    from wsnmocap.streaming.receiver_group import SharedReceiveLoop

    builds = []

    class Counted(ReceiverGroup):
        def __init__(self, members):
            builds.append(len(members))
            super().__init__(members)

    monkeypatch.setattr(receiver_group, "ReceiverGroup", Counted)
    bodies, items = bodies_and_items([{}, {}], seconds=2.0)

    async def serve():
        loop = asyncio.get_running_loop()
        cols, pins, queues = _pinned_members(bodies, items)
        shared = SharedReceiveLoop(poll_interval=0.05)
        stop = asyncio.Event()
        first = asyncio.ensure_future(shared.serve(queues[0], pins[0], stop=stop))
        await asyncio.sleep(0.01)  # the shared task is now waiting for datagrams with one member
        second = asyncio.ensure_future(shared.serve(queues[1], pins[1], stop=stop))
        await asyncio.sleep(0)  # the second member attaches while the task still waits
        for _, b, d in items:
            queues[b].put(d)
        deadline = loop.time() + 30.0
        while any(q.qsize() for q in queues) and not first.done() and loop.time() < deadline:
            await asyncio.sleep(0.005)
        fed = [p.receiver.stats.datagrams for p in pins]  # before the stop: what the shared task fed
        stop.set()
        await asyncio.gather(first, second)
        return fed, cols

    fed, cols = asyncio.run(serve())
    assert fed == [sum(1 for _, b, _d in items if b == m) for m in range(len(bodies))]
    assert all(len(c.segments) > 0 for c in cols)
    assert builds == [2]  # both members' banks built once, by the task, not once per attach


def test_a_member_that_cannot_join_the_shared_loop_fails_alone():
    from wsnmocap.streaming.receiver_group import SharedReceiveLoop

    bodies, items = bodies_and_items([{}], seconds=2.0)

    async def serve():
        loop = asyncio.get_running_loop()
        clock = VirtualClock()
        clock.advance_to(items[-1][0] + 10.0)
        pins = SourcePinning(Receiver(bodies[0], clock=clock))
        other = SourcePinning(Receiver(dataclasses.replace(bodies[0], rate=100.0), clock=clock))
        queues = [DatagramQueue(100000, loop=loop) for _ in range(2)]
        shared = SharedReceiveLoop(poll_interval=0.05)
        stop = asyncio.Event()
        first = asyncio.ensure_future(shared.serve(queues[0], pins, stop=stop))
        await asyncio.sleep(0.01)
        with pytest.raises(ValueError, match="samples_per_packet and rate"):
            await shared.serve(queues[1], other, stop=stop)
        for _, _b, d in items:
            queues[0].put(d)
        deadline = loop.time() + 30.0
        while queues[0].qsize() and not first.done() and loop.time() < deadline:
            await asyncio.sleep(0.005)
        stop.set()
        await first
        return pins

    pins = asyncio.run(serve())
    assert pins.receiver.stats.datagrams == len(items) and pins.receiver.stats.segment_updates > 0
