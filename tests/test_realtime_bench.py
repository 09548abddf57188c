"""benchmarks/realtime.py's in-process profile wraps named receiver stages with timers: each must still exist.

The benchmark is not run by the suite (it takes minutes); a method renamed in the receiver once stopped
its profile step with an AttributeError (``channel._Track``, removed in session 5), which only the lead's
quiet-window run found. This keeps that list honest at the cost of an import.
"""

from __future__ import annotations


from bench_modules import load_benchmark

rt = load_benchmark("realtime", "bench_under_test")


def test_every_stage_the_profile_times_exists_and_is_callable():
    stages = rt.feed_stages()
    assert len({name for _, _, name in stages}) == len(stages)
    missing = [f"{getattr(o, '__name__', o)}.{a}" for o, a, _ in stages if not callable(getattr(o, a, None))]
    assert missing == []


def test_the_latency_tap_keeps_every_packet_the_receiver_publishes():
    """The loopback figure is read from the tap's rows: one per update, batched or one by one, with its own stamps."""
    import numpy as np

    from test_receiver_batch import arms_body, stream

    from wsnmocap.streaming import Receiver, UpdateCollector, VirtualClock
    from wsnmocap.streaming.transports import Datagram

    body = arms_body(2)
    clock = VirtualClock()
    tap, ref = rt._LatencyTap(3), UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[tap, ref])
    items = stream(body, seed=4, seconds=3.0, loss=0.1, jitter=0.05)
    for i in range(0, len(items), 9):  # held packets come out one by one, the rest in batches
        part = items[i:i + 9]
        clock.advance_to(part[-1][0] + 0.001 * i)
        rx.feed_batch([Datagram(d, t, s) for t, d, s in part])
    rx.flush()
    want = np.array([(3, u.node_id, u.seq, u.arrival_time, u.published_time) for u in ref.segments])
    assert len(want) > 80 and len({u.published_time for u in ref.segments}) > 10
    assert np.array_equal(tap.rows, want)
