"""benchmarks' loop tracing (stall_trace.CallbackTimer, overlap_by_callback) and realtime.py's spread over runs.

The issue-15 tail figures rest on these: which callbacks ran while late packets waited, and the median of p99
over several runs (single runs of the same code gave 14.6 and 99.5 ms).
"""

import asyncio
import gc
import json
import time

import numpy as np
import pytest

from bench_modules import load_benchmark


def _load(name):
    return load_benchmark(name, "loop_trace_test")


st = _load("stall_trace")


def _busy(seconds):
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def test_overlap_by_callback_sums_each_callbacks_time_inside_every_wait():
    cbs = [(0.0, 1.0, 0.0, "a"), (2.0, 1.0, 0.0, "a"), (1.0, 0.5, 0.0, "b")]
    waits = np.array([[0.5, 2.5], [-1.0, 10.0], [1.2, 1.3], [3.5, 4.0]])
    got = st.overlap_by_callback(waits, cbs)
    # a: 0.5 + 0.5, then both whole (2.0), nothing in [1.2, 1.3] or [3.5, 4]; b: 0.5, 0.5, 0.1.
    assert got == pytest.approx({"a": 3.0, "b": 1.1})
    assert list(got) == ["a", "b"]  # most first
    assert st.overlap_by_callback(np.zeros((0, 2)), cbs) == {"a": 0.0, "b": 0.0}
    assert st.overlap_by_callback(waits, []) == {}


def test_overlap_by_callback_agrees_with_a_direct_sum():
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.001, 0.01, 200))
    cbs = [(s, w, 0.0, "x" if i % 3 else "y") for i, (s, w) in enumerate(zip(t, rng.uniform(0, 0.001, 200)))]
    a = rng.uniform(0, t[-1], 300)
    waits = np.column_stack([a, a + rng.uniform(0, 0.05, 300)])
    got = st.overlap_by_callback(waits, cbs)
    for name in ("x", "y"):
        direct = sum(max(0.0, min(e, s + w) - max(b, s)) for b, e in waits for s, w, _, n in cbs if n == name)
        assert got[name] == pytest.approx(direct, rel=1e-9, abs=1e-12)


def test_the_callback_timer_times_every_callback_by_name_and_keeps_the_slow_ones():
    async def slow_step():
        await asyncio.sleep(0)
        _busy(0.03)

    def quick():
        pass

    async def main():
        loop = asyncio.get_running_loop()
        timer = st.CallbackTimer(keep_over=0.02).start()
        try:
            for _ in range(5):
                loop.call_soon(quick)
            t0 = time.monotonic()
            await slow_step()
            await asyncio.sleep(0.01)
        finally:
            timer.stop()
        return timer, t0

    orig = asyncio.events.Handle._run
    timer, t0 = asyncio.run(main())
    assert asyncio.events.Handle._run is orig  # stop() puts the loop back
    totals = timer.totals
    name_quick = f"{__name__}.test_the_callback_timer_times_every_callback_by_name_and_keeps_the_slow_ones.<locals>.quick"
    assert totals[name_quick]["count"] == 5
    # The step that ran the busy code is the first kept one to start after t0: on a loaded machine the
    # step before it (which started the task) can be preempted past keep_over too, so it may be kept as well.
    start, wall, cpu, name = next(s for s in timer.slow if s[0] >= t0 - 0.001)
    assert name.endswith("main")  # the task whose step ran the busy code
    assert 0.03 <= wall < 1.0 and t0 - 0.001 <= start <= t0 + 0.5 and 0 < cpu <= wall + 0.01
    assert totals[name]["max_ms"] == pytest.approx(1e3 * max(s[1] for s in timer.slow if s[3] == name))
    assert all(s[1] >= 0.02 for s in timer.slow)
    with pytest.raises(RuntimeError):
        timer.start().start()
    timer.stop()


def test_the_loop_trace_times_the_calls_it_was_given_and_restores_them():
    class Thing:
        def feed(self, batches):
            _busy(0.001 * len(batches))

    async def main():
        lt = st.LoopTrace(keep_over=0.5, timed=[(Thing, "feed", lambda args: len(args[1]))]).start()
        thing = Thing()
        for n in (1, 3):
            thing.feed([0] * n)
            await asyncio.sleep(0.02)
        gc.collect()
        await lt.stop()
        gc.collect()  # after stop: not counted
        return lt.result()

    orig, callbacks = Thing.feed, list(gc.callbacks)
    # The worker's own heap out of the collector's view: in a full suite run the traced gc.collect() walked every
    # earlier test's objects for over 0.5 s inside main's step (the callback the last assertion checks).
    gc.freeze()
    try:
        res = asyncio.run(main())
    finally:
        gc.unfreeze()
    assert Thing.feed is orig
    calls = res["calls"]["feed"]
    assert calls[:, 2].tolist() == [1, 3] and np.all(calls[:, 1] >= [0.001, 0.003])
    assert res["probe_lateness_ms"]["n"] >= 2
    assert res["collections"]["gen2"]["count"] >= 1 and gc.callbacks == callbacks  # ours, and any the interpreter ran
    assert all(name.startswith("gc gen") for *_, name in res["slow_callbacks"])  # callbacks all under 0.5 s


rt = _load("realtime")


def test_spread_gives_the_median_and_range_over_runs():
    keys = ("lat_p99_ms", "lat_p99_sent_on_time_ms", "e2e_p99_ms", "sender_late_p99_ms", "sent_late_share", "kernel_dropped",
            "queue_dropped", "receiver_cpu", "load_average")
    rows = [{"nodes": 2000, **{k: v for k in keys}} for v in (5.0, 1.0, 30.0)]
    sp = rt._spread(rows)
    assert sp["nodes"] == 2000 and sp["runs"] == 3
    assert sp["lat_p99_ms"] == {"median": 5.0, "min": 1.0, "max": 30.0, "runs": [5.0, 1.0, 30.0]}
    assert "median 5.0 (range 1.0–30.0)" in rt._spread_text(sp)


def test_the_trace_summary_attributes_late_packets_only():
    arrival = np.array([0.0, 1.0, 2.0])
    published = np.array([0.001, 1.1, 2.002])  # one late packet (100 ms), waiting 1.0–1.1
    trace = {"probe_lateness_ms": {}, "stalls_over_10ms": {}, "callbacks": {},
             "slow_callbacks": [(1.05, 0.02, 0.02, "feed"), (0.0, 0.5, 0.5, "elsewhere")],
             "calls": {"feed": np.array([[0.0, 0.001, 10], [1.0, 0.004, 30]])}}
    out = rt._trace_summary(trace, arrival, published)
    assert out["late"]["packets"] == 1 and out["late"]["wait_s"] == pytest.approx(0.1)
    assert out["late"]["wait_share_by_callback"] == {"feed": pytest.approx(0.2), "elsewhere": 0.0}
    assert out["feeds"]["count"] == 2 and out["feeds"]["datagrams_max"] == 30
    assert "slow_callbacks" not in out and "calls" not in out


def test_a_run_that_fails_is_reported_and_the_others_still_count(monkeypatch, tmp_path, capsys):
    keys = ("lat_p99_ms", "lat_p99_sent_on_time_ms", "e2e_p99_ms", "sender_late_p99_ms", "sent_late_share", "kernel_dropped",
            "queue_dropped", "receiver_cpu", "load_average",
            "lat_p50_ms", "lat_max_ms", "e2e_p50_ms", "offered_pps", "processed_pps", "datagrams_per_read")
    calls = []

    def fake(n, *a, **k):
        calls.append(n)
        if len(calls) == 1:
            raise RuntimeError("receiver process did not report")
        return {"nodes": n, "record": True, "receivers": 1, "grouped": True, "sent": 10, "trace": None,
                **{key: float(len(calls)) for key in keys}}

    monkeypatch.setattr(rt, "run_loopback", fake)
    monkeypatch.setattr(rt, "RESULTS", tmp_path / "realtime.json")
    assert rt.main(["--nodes", "20", "--runs", "3", "--no-profile"]) == 0
    out = json.loads((tmp_path / "realtime.json").read_text())
    assert len(calls) == 3 and [r["run"] for r in out["loopback"]] == [2, 3]
    assert out["failed_runs"] == [{"nodes": 20, "run": 1, "error": "receiver process did not report"}]
    assert out["loopback_spread"][0]["lat_p99_ms"]["runs"] == [2.0, 3.0]
    assert "run 1: FAILED" in capsys.readouterr().out


def test_the_sender_split_keeps_the_packets_sent_late_apart():
    """Packets the sender sent over 1 ms late (or of unknown lateness) are left out of the on-time p99, and counted."""
    latency = np.array([0.001] * 98 + [0.050, 0.040])  # the two slow ones came in a late sender's burst
    sender_late = np.array([0.0002] * 97 + [np.nan, 0.004, 0.0011])
    out = rt.split_by_sender(latency, sender_late)
    assert out["sent_late_share"] == pytest.approx(0.03)
    assert out["lat_p99_sent_on_time_ms"] == pytest.approx(1.0)
    assert out["lat_p99_sent_late_ms"] == pytest.approx(1e3 * np.percentile([0.001, 0.050, 0.040], 99))
    everything = rt.split_by_sender(latency, np.zeros(100))
    assert everything["sent_late_share"] == 0.0
    assert everything["lat_p99_sent_on_time_ms"] == pytest.approx(1e3 * np.percentile(latency, 99))
