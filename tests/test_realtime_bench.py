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
