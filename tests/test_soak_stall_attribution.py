"""benchmarks/soak.py's attribution of its long stalls (issue 9): inside a loop callback or between callbacks.

A stall of the soak's probe is either code holding the loop (a callback ran through it) or the loop waiting
between callbacks (select, the GIL held by another thread, the kernel). Its stack samples are biased towards
code that gives up the GIL; the callback timer is not, so the soak says for each stall which callbacks of
2 ms or more overlapped it. The tracer also counts the loop thread's page faults in each stall (a thread
blocked on memory is neither on a CPU nor runnable, like one in ``select``).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from bench_modules import load_benchmark

soak = load_benchmark("soak", "attribution_test")
st = load_benchmark("stall_trace", "attribution_test")


def _stall(t, wall):
    return {"t": t, "wall_s": wall, "on_cpu_s": 0.0, "runqueue_s": 0.0, "gc_s": 0.0, "other_threads_s": {}, "samples": []}


def test_a_stall_covered_by_callbacks_is_inside_one_and_a_bare_one_outside():
    tick = soak.TICK
    stalls = [_stall(10.0, 0.030), _stall(20.0, 0.025), _stall(30.0, 0.015), _stall(1.0, 0.050)]
    slow = [(9.000, 0.500, 0.500, "before"),       # ended before the first stall began: not in it
            (10.001, 0.030, 0.029, "tick"),          # covers 30 of the first stall's 35 ms (its wall + the tick)
            (20.000, 0.004, 0.004, "feed"),          # 4 of the second's 30 ms: the loop waited between callbacks
            (20.040, 0.010, 0.010, "after"),         # after the second stall: not in it
            (30.000, 0.020, 0.020, "short stall")]   # in a stall under the threshold: not counted
    out = soak.callbacks_in_stalls(stalls, slow, since=5.0, over=0.020)
    assert (out["stalls"], out["inside_a_callback"], out["outside"]) == (2, 1, 1)
    first, second = out["longest"]
    assert first["wall_ms"] == 30.0 and [c["name"] for c in first["callbacks"]] == ["tick"]
    assert abs(first["covered_ms"] - 30.0) < 1e-6
    assert second["wall_ms"] == 25.0 and [c["name"] for c in second["callbacks"]] == ["feed"]
    assert abs(second["covered_ms"] - 4.0) < 1e-6 and 4.0 < 0.5 * 1e3 * (0.025 + tick)


def test_the_faults_of_a_thread_count_the_pages_it_first_touched():
    got = {}

    def touch():
        tid = threading.get_native_id()
        before = st._faults(tid)
        a = np.ones(64 * 2**20 // 8)  # 64 MB written: at least one fault per 2 MB even with huge pages
        after = st._faults(tid)
        got.update(before=before, after=after, size=a.size)

    t = threading.Thread(target=touch)
    t.start()
    t.join()
    (min0, maj0), (min1, maj1) = got["before"], got["after"]
    assert min0 >= 0 and maj0 >= 0
    assert min1 - min0 >= 32 and maj1 >= maj0


def test_an_unknown_thread_has_no_fault_counts():
    assert st._faults(2**31 - 1) == (-1, -1)


def test_the_gc_timer_counts_the_cyclic_garbage_each_collection_frees():
    import gc

    timer = soak._GcTimer(16)
    gc.collect()
    gc.callbacks.append(timer)
    try:
        for _ in range(50):
            a, b = [], []
            a.append(b), b.append(a)  # a cycle refcounting cannot free
        del a, b
        gc.collect(0)
    finally:
        gc.callbacks.remove(timer)
    rows = timer.rows.rows()
    assert rows.shape == (1, 4) and rows[0, 1] == 0 and rows[0, 3] >= 100
