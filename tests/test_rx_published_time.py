"""A lone Receiver's feed_batch stamps the fast rows when it hands them to the listeners, after the estimators' work.

As tests/test_group_published_time.py for a group: the clock is a VirtualClock that the lane's release moves
on, so a stamp taken before the release is seen. Each batch's ``published_time`` must be the clock's reading
when its listener gets it, and the node's latency window holds that published - arrival.
"""

from __future__ import annotations

from test_receiver_batch import arms_body, stream

from wsnmocap.streaming import Receiver, VirtualClock
from wsnmocap.streaming.transports import Datagram

RELEASE_S = 1e-3


def test_feed_batch_stamps_the_fast_rows_after_their_release(monkeypatch):
    body = arms_body(2)
    clock = VirtualClock()
    seen = []

    class Tap:
        def on_segment_batch(self, batch):
            seen.append((batch.published_time, clock(), len(batch), batch))

    rx = Receiver(body, clock=clock, listeners=[Tap()])
    release = rx._lane.release

    def slow_release(*args, **kwargs):
        out = release(*args, **kwargs)
        clock.now += RELEASE_S
        return out

    monkeypatch.setattr(rx._lane, "release", slow_release)
    items = stream(body, seed=4, seconds=3.0)
    for i in range(0, len(items), 8):
        part = items[i:i + 8]
        clock.advance_to(max(clock.now, part[-1][0]))
        rx.feed_batch([Datagram(b, t, s) for t, b, s in part])
    fast = [s for s in seen if s[2] > 1]
    assert len(fast) >= 8
    assert all(stamp == at for stamp, at, _, _ in fast)  # the clock's reading when the listener got it
    last = fast[-1][3]
    node = int(last.node_id[-1])
    window = rx.node_stats(node).latencies.values()
    assert window[len(window) - 1] == last.published_time - last.arrival_time[-1]
