"""A ReceiverGroup stamps each member's share when it hands it to the member's listeners, not at the wake-up's start.

arrival → published is the figure of issue 15: stamped before the estimator and joint work of a big wake-up,
it left out most of the wait a packet sees (session 8: about 2/3 of a feed's time came after the stamp).
Here the clock is a :class:`~wsnmocap.streaming.VirtualClock` moved on by the work itself (the estimators'
release, the joint update, the first member's listener), so a stamp taken before any of it is seen: every
batch must carry the clock's reading at the moment its listener gets it.
"""

from __future__ import annotations

import numpy as np

from test_receiver_group import bodies_and_items

from wsnmocap.streaming import Receiver, VirtualClock
from wsnmocap.streaming.pinning import SourcePinning
from wsnmocap.streaming.receiver_group import ReceiverGroup

# What each piece of work moves the clock on by: distinct, and small beside the 0.3 s between feeds.
RELEASE_S, JOINTS_S, LISTENER_S = 1e-4, 2e-4, 4e-4


class _Stamps:
    """Batches' ``published_time`` beside the clock's reading when the listener got them; ``work`` s spent in it."""

    def __init__(self, clock: VirtualClock, feeds: list, work: float = 0.0):
        self.clock, self.feeds, self.work = clock, feeds, work
        self.segments: list[tuple[float, float, int, int]] = []  # (published_time, clock at the call, packets, feed)
        self.joints: list[tuple[float, float]] = []
        self.one_by_one: list[tuple[float, float]] = []  # the per-datagram path's updates (held ones, session starts)

    def on_segment(self, update) -> None:
        self.one_by_one.append((update.published_time, self.clock()))

    def on_segment_batch(self, batch) -> None:
        self.segments.append((batch.published_time, self.clock(), len(batch), len(self.feeds) - 1))
        self.clock.now += self.work

    def on_joint_batch(self, batch) -> None:
        self.joints.append((batch.published_time, self.clock()))


def _slowed(clock: VirtualClock, fn, seconds: float):
    def slow(*args, **kwargs):
        out = fn(*args, **kwargs)
        clock.now += seconds
        return out
    return slow


def _grouped_feed(monkeypatch):
    bodies, items = bodies_and_items([{}, {}], seconds=4.0)
    clock = VirtualClock()
    starts: list[float] = []  # the clock at each feed's start
    taps = [_Stamps(clock, starts, work=LISTENER_S if m == 0 else 0.0) for m in range(len(bodies))]
    group = ReceiverGroup([SourcePinning(Receiver(b, clock=clock, listeners=[tap])) for b, tap in zip(bodies, taps)])
    monkeypatch.setattr(group._lane, "release", _slowed(clock, group._lane.release, RELEASE_S))
    monkeypatch.setattr(group._joints, "update_rows", _slowed(clock, group._joints.update_rows, JOINTS_S))
    for i in range(0, len(items), 4):
        part = items[i:i + 4]
        clock.advance_to(part[-1][0])
        starts.append(clock())
        group.feed([[d for _, b, d in part if b == m] for m in range(len(bodies))])
    return taps, starts


def test_each_share_is_stamped_when_its_listeners_get_it(monkeypatch):
    taps, starts = _grouped_feed(monkeypatch)
    for tap in taps:
        stamps = np.array([(p, c) for p, c, *_ in tap.segments])
        assert len(stamps) > 20 and sum(n for _, _, n, _ in tap.segments) > 50
        assert np.array_equal(stamps[:, 0], stamps[:, 1])
        assert tap.joints and all(p <= c for p, c in tap.joints)
        assert tap.one_by_one and all(p == c for p, c in tap.one_by_one)


def test_the_stamp_includes_the_work_before_the_share(monkeypatch):
    """Member 0 after the estimators and the joints; member 1 after member 0's listener too, when it had a share."""
    taps, starts = _grouped_feed(monkeypatch)
    member0_feeds = {f for *_, f in taps[0].segments}
    for m, tap in enumerate(taps):
        for published, _, _, feed in tap.segments:
            before = RELEASE_S + JOINTS_S + (LISTENER_S if m == 1 and feed in member0_feeds else 0.0)
            assert abs(published - starts[feed] - before) < 1e-9, (m, feed)
    assert len(member0_feeds) > 20 and any(f in member0_feeds for *_, f in taps[1].segments)
    # a member's joints carry its share's stamp (or, on the per-datagram path, that of the update before them)
    shares, one_by_one = {p for p, *_ in taps[0].segments}, {p for p, _ in taps[0].one_by_one}
    joints = {p for p, _ in taps[0].joints}
    assert joints <= shares | one_by_one and len(joints & shares) > 20


def test_the_nodes_latency_statistics_count_to_publication_too(monkeypatch):
    """Each node's latency window holds published − arrival of exactly the updates its listeners got (status's p50/p99).

    With the work moving the virtual clock, a window filled from the wake-up's start would hold values short by the
    estimators', joints' and earlier members' listeners' time.
    """
    from wsnmocap.streaming import UpdateCollector

    bodies, items = bodies_and_items([{}, {"loss": 0.05}], seconds=4.0)
    clock = VirtualClock()
    cols = [UpdateCollector() for _ in bodies]
    slow = _Stamps(clock, [], work=LISTENER_S)  # member 0's listener takes time: member 1's share is stamped later
    rxs = [Receiver(b, clock=clock, listeners=[c] + ([slow] if m == 0 else [])) for m, (b, c) in enumerate(zip(bodies, cols))]
    group = ReceiverGroup(rxs)
    monkeypatch.setattr(group._lane, "release", _slowed(clock, group._lane.release, RELEASE_S))
    for i in range(0, len(items), 6):
        part = items[i:i + 6]
        clock.advance_to(part[-1][0])
        group.feed([[d for _, b, d in part if b == m] for m in range(len(bodies))])
    for rx, col in zip(rxs, cols):
        for nid in rx.node_ids:
            got = sorted(u.published_time - u.arrival_time for u in col.segments if u.node_id == nid)
            held = np.sort(rx.node_stats(nid).latencies.values())
            assert len(got) > 20 and np.array_equal(held, np.array(got)), nid
