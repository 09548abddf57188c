"""Mutation review (session 6) of benchmarks/stall_trace.py, which had no test: every mutation of it survived.

The soak's verdict on issue 9 (what held the loop) rests on :func:`classify` and :func:`summarize`; here each class
gets a stall built to be it (the module docstring's rules), and a real watchdog traces a loop thread held busy.
"""

import math
import time

import pytest

from bench_modules import load_benchmark

st = load_benchmark("stall_trace", "under_test")

CODE = ("wsnmocap/recorder.py:120 pack", "streaming/recorder.py:300 flush", "asyncio/events.py:80 _run",
        "asyncio/base_events.py:1900 _run_once")
SELECT = ("selectors.py:468 select", "asyncio/base_events.py:1880 _run_once")


def _stall(wall, on_cpu=0.0, runqueue=0.0, gc_s=0.0, others=None, samples=(CODE,), t=10.0):
    return {"t": t, "wall_s": wall, "on_cpu_s": on_cpu, "runqueue_s": runqueue, "gc_s": gc_s,
            "other_threads_s": others or {}, "samples": list(samples)}


@pytest.mark.parametrize("stall, cause", [
    # 10 ms of its own CPU is code holding the loop, whatever else happened (preemption only stretches it).
    (_stall(0.100, on_cpu=0.010, runqueue=0.09), "running wsnmocap/recorder.py:120 pack"),
    (_stall(0.100, on_cpu=0.0099, runqueue=0.09), "preempted (runnable, waiting for a core)"),
    # ... unless a collection ran in it for most of that CPU time.
    (_stall(0.100, on_cpu=0.020, gc_s=0.050), "gc"),
    (_stall(0.100, on_cpu=0.020, gc_s=0.009), "running wsnmocap/recorder.py:120 pack"),
    (_stall(0.100, on_cpu=0.020, gc_s=0.010), "blocked wsnmocap/recorder.py:120 pack"),  # gc half of it: not code
    (_stall(0.100, gc_s=0.049, runqueue=0.05), "preempted (runnable, waiting for a core)"),
    (_stall(0.100, runqueue=0.049), "blocked wsnmocap/recorder.py:120 pack"),
    # Short stalls: on-CPU for half the wall time is still running.
    (_stall(0.016, on_cpu=0.008), "running wsnmocap/recorder.py:120 pack"),
    (_stall(0.016, on_cpu=0.0079), "blocked wsnmocap/recorder.py:120 pack"),
    # Not runnable while another thread of the process ran: the GIL (30 % of the wall time at least).
    (_stall(0.100, others={"writer": 0.03, "lsl": 0.01}), "other-thread writer (GIL) while at wsnmocap/recorder.py:120 pack"),
    (_stall(0.100, others={"writer": 0.029}), "blocked wsnmocap/recorder.py:120 pack"),
    # The frame is the innermost one sampled most often.
    (_stall(0.100, on_cpu=0.05, samples=(SELECT, CODE, CODE)), "running wsnmocap/recorder.py:120 pack"),
    (_stall(0.100, on_cpu=0.05, samples=(SELECT, SELECT, CODE)), "running selectors.py:468 select"),
    (_stall(0.100, samples=()), "blocked no sample"),
])
def test_each_stall_gets_the_class_the_rules_give(stall, cause):
    got, stack = st.classify(stall)
    assert got == cause
    if stall["samples"]:
        assert stack in stall["samples"]  # an example stack, showing the frame the cause names
        assert not cause.startswith(("running", "blocked")) or cause.endswith(stack[0])
    else:
        assert stack == ()


def test_callback_of_names_the_frame_the_loop_called():
    assert st.callback_of(CODE) == "streaming/recorder.py flush"
    assert st.callback_of(SELECT) == "loop (select, timers)"
    assert st.callback_of(("a.py:1 f", "b.py:2 g")) == "b.py:2 g"
    assert st.callback_of(("asyncio/events.py:80 _run",)) == "asyncio/events.py:80 _run"  # no frame inside it
    assert st.callback_of(()) == "no sample"


def test_summarize_counts_stalls_after_since_and_over_the_threshold():
    stalls = [_stall(0.030, on_cpu=0.02, t=1.0),  # before `since`: left out
              _stall(0.030, on_cpu=0.02, t=5.0), _stall(0.050, on_cpu=0.03, t=6.0),
              _stall(0.012, on_cpu=0.011, t=7.0),  # not over 20 ms: left out
              _stall(0.080, runqueue=0.07, t=8.0, samples=(SELECT,))]
    s = st.summarize(stalls, since=5.0, over=0.020)
    assert s["traced"] == 3 and s["over_ms"] == 20.0
    assert s["kinds"] == {"running": 2, "preempted": 1}
    assert s["max_on_cpu_ms"] == 30.0
    # Causes by their longest stall first; totals in ms.
    assert [c["cause"] for c in s["causes"]] == ["preempted (runnable, waiting for a core)",
                                                 "running wsnmocap/recorder.py:120 pack"]
    run = s["causes"][1]
    assert (run["count"], run["max_ms"], run["total_ms"], run["on_cpu_ms"]) == (2, 50.0, 80.0, 50.0)
    assert s["by_callback"]["streaming/recorder.py flush"] == {"count": 2, "max_ms": 50.0, "max_on_cpu_ms": 30.0}
    assert [x["wall_ms"] for x in s["longest"]] == [80.0, 50.0, 30.0]
    assert st.summarize(stalls, top=1)["causes"][0]["max_ms"] == 80.0 and len(st.summarize(stalls, top=1)["causes"]) == 1


def _busy(seconds):
    end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < end:
        x += 1
    return x


def test_the_watchdog_allows_the_probe_its_own_tick():
    """A probe sleeping 50 ms per tick beats about every 55 ms: late by less than the 15 ms threshold beyond its
    tick, so no stall (one late wake on a loaded machine is allowed). Mutation killed: the threshold counted from
    the last beat without the tick (every beat then looks like a stall)."""
    tick = 0.05
    tracer = st.StallTracer(tick, threshold=0.015, poll=0.002).start()
    try:
        for _ in range(8):
            time.sleep(tick + 0.005)
            tracer.beat()
    finally:
        tracer.stop()
    assert len(tracer.stalls) <= 1


def test_a_watchdog_traces_a_busy_loop_thread_and_measures_the_stall_beyond_the_tick():
    """The probe beats every tick; 120 ms of busy code between two beats is one stall of the beats' interval − tick
    (wall time beyond the probe's own sleep), with stack samples inside the busy function. The interval is
    bracketed by clock reads around the two beats: at least the busy time, at most the time from before the first
    beat to after the second (a loaded machine may preempt the thread between a beat and the busy code, so a
    bound on the busy time alone is not true; one at +1 ms failed at 0.118 s under load 5 in session 12)."""
    tick = 0.005
    tracer = st.StallTracer(tick, threshold=0.015, poll=0.002).start()
    try:
        for _ in range(10):
            time.sleep(tick)
            before_first = time.perf_counter()
            tracer.beat()
        t0 = time.perf_counter()
        _busy(0.120)
        held = time.perf_counter() - t0
        tracer.beat()
        after_second = time.perf_counter()
        time.sleep(0.05)
    finally:
        tracer.stop()
    long = [s for s in tracer.stalls if s["wall_s"] > 0.05]
    assert len(long) == 1
    s = long[0]
    assert held - tick <= s["wall_s"] <= after_second - before_first - tick
    assert any(any(f.endswith(" _busy") for f in stack) for stack in s["samples"])
    if not math.isnan(s["on_cpu_s"]):
        assert 0.0 < s["on_cpu_s"] <= s["wall_s"] + tick + 0.01
