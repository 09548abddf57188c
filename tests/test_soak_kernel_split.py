"""benchmarks/soak.py's split of every stall by the loop thread's own kernel account, and its CPU census.

Session 10's quiet soaks each had one stall of ~21 ms that the stall tracer's watchdog thread never saw: a
watchdog needs a core and the GIL to look, so it is blind exactly when the whole process waits for a core.
The probe now reads the loop thread's own account at every wake (:class:`stall_trace.ThreadStat`: its CPU
clock, its run-queue wait from ``/proc/thread-self/schedstat``, its faults and involuntary switches), so every
stall splits into on a CPU / runnable waiting for one / neither. The watchdog reads nothing between stalls
(its two /proc reads every 4 ms had handed the GIL back and forth ~3,300 times a second). The report also
says what the soak's own processes and the rest of the machine ran in the measured window.
"""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from bench_modules import load_benchmark

soak = load_benchmark("soak", "kernel_split_test")
st = load_benchmark("stall_trace", "kernel_split_test")

linux_only = pytest.mark.skipif(not os.path.exists("/proc/thread-self/schedstat"), reason="needs Linux schedstat")


def test_split_stall_gives_each_part_of_the_wall_time():
    before, after = (1.000, 2.000, 10, 0, 5), (1.004, 2.015, 12, 1, 7)
    got = st.split_stall(0.025, before, after)
    assert got["on_cpu_s"] == pytest.approx(0.004) and got["runqueue_s"] == pytest.approx(0.015)
    assert got["off_cpu_s"] == pytest.approx(0.006)
    assert (got["minor_faults"], got["major_faults"], got["involuntary_switches"]) == (2, 1, 2)
    unknown = st.split_stall(0.025, (1.0, math.nan, -1, -1, -1), (1.01, math.nan, -1, -1, -1))
    assert math.isnan(unknown["runqueue_s"]) and unknown["minor_faults"] == -1 and unknown["involuntary_switches"] == -1


def _row(t, late_ms, on_ms, rq_ms, faults=0, stolen_ms=0.0):
    return [t, late_ms / 1e3, on_ms / 1e3, rq_ms / 1e3, faults, 0, 1, stolen_ms / 1e3]


def test_each_stall_is_called_by_its_largest_part():
    tick_ms = 1e3 * soak.TICK
    rows = np.array([
        _row(1.0, 50.0, 0.0, 50.0),          # before `since`: not counted
        _row(10.0, 30.0, 32.0, 2.0),         # its code ran
        _row(11.0, 25.0, 3.0, 26.0),         # waited for a core
        _row(12.0, 22.0, 1.0, 1.0, faults=3),  # neither: asleep or blocked (25 ms beyond the probe's sleep)
        _row(13.0, 8.0, 8.0, 0.0),           # under the threshold
        _row(14.0, 21.0, 2.0, 11.0),          # 13 ms asleep, but only 8 beyond the probe's own sleep: waited
    ])
    out = soak.kernel_split_of_stalls(rows, since=5.0, over=0.020)
    on, rq, off, _ = soak.SPLIT_KINDS
    assert out["stalls"] == 4
    assert out["kinds"] == {on: 1, rq: 2, off: 1, soak.SPLIT_KINDS[3]: 0}
    assert [s["late_ms"] for s in out["longest"]] == [30.0, 25.0, 22.0, 21.0]
    assert [s["kind"] for s in out["longest"]] == [on, rq, off, rq]
    third = out["longest"][2]
    assert third["off_cpu_ms"] == pytest.approx(22.0 + tick_ms - 2.0) and third["minor_faults"] == 3
    assert out["total_ms"]["late"] == pytest.approx(98.0)
    assert out["total_ms"]["runqueue"] == pytest.approx(2.0 + 26.0 + 1.0 + 11.0)
    assert out["total_ms"]["off_cpu"] == pytest.approx(4 * tick_ms + 98.0 - 38.0 - 40.0)


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _never_slept(split: dict, wall: float) -> None:
    """A spinning thread's time was on a CPU or waiting for one: never more than the wall time around the reads.

    No lower bound: what the host steals from a vCPU is neither by the guest's account (``/proc/stat`` counts it
    late and in 10 ms steps), and on this VM a spinning thread once had 24 ms of 105 in neither with no steal
    counted (load 12).
    """
    assert split["on_cpu_s"] + split["runqueue_s"] <= wall + 0.005, (split, wall)
    assert split["on_cpu_s"] > 0.0


@linux_only
def test_thread_stat_tells_running_from_sleeping():
    stat = st.ThreadStat()
    try:
        w0 = time.perf_counter()
        a = stat.read()
        _spin(0.08)
        b = stat.read()
        w1 = time.perf_counter()  # the wall time brackets the two reads
        time.sleep(0.08)
        c = stat.read()
        w2 = time.perf_counter()
    finally:
        stat.close()
    ran, slept = st.split_stall(w1 - w0, a, b), st.split_stall(w2 - w1, b, c)
    _never_slept(ran, w1 - w0)
    assert ran["on_cpu_s"] > 0.004 and ran["on_cpu_s"] > 2 * slept["on_cpu_s"]
    assert slept["on_cpu_s"] < 0.01
    assert slept["off_cpu_s"] > 0.06  # asleep: neither on a CPU nor waiting for one


@linux_only
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs sched_setaffinity")
def test_thread_stat_counts_the_wait_for_a_core_taken_by_another_process():
    """This thread and a spinning process on one core: about half the wall time runnable and waiting."""
    cpu = sorted(os.sched_getaffinity(0))[0]
    hog = subprocess.Popen([sys.executable, "-c", f"import os; os.sched_setaffinity(0, {{{cpu}}})\nwhile True: pass"])
    got = {}

    def measured():
        os.sched_setaffinity(0, {cpu})
        stat = st.ThreadStat()
        time.sleep(0.2)  # the hog is spinning by now
        w0 = time.perf_counter()
        a = stat.read()
        _spin(0.3)
        b = stat.read()
        w1 = time.perf_counter()
        stat.close()
        got.update(st.split_stall(w1 - w0, a, b), wall=w1 - w0)

    try:
        t = threading.Thread(target=measured)
        t.start()
        t.join(30)
    finally:
        hog.kill()
        hog.wait()
    assert got["runqueue_s"] >= 0.06, got
    _never_slept(got, got["wall"])


def test_the_watchdog_reads_nothing_between_stalls(monkeypatch):
    """Between stalls the watchdog only compares the last beat's time (the loop thread reads its own account);
    it reads /proc only while it traces a stall (a loaded machine can make real ones)."""
    inside, outside_reads = [False], []
    for name in ("_schedstat", "_faults", "_thread_cpu"):
        orig = getattr(st, name)
        monkeypatch.setattr(st, name, lambda *a, _o=orig, _n=name: (inside[0] or outside_reads.append(_n)) and _o(*a)
                            or _o(*a))
    trace = st.StallTracer._trace

    def traced(self, *a):
        inside[0] = True
        try:
            return trace(self, *a)
        finally:
            inside[0] = False

    monkeypatch.setattr(st.StallTracer, "_trace", traced)
    tick = 0.005
    tracer = st.StallTracer(tick, threshold=0.015, poll=0.002).start()
    try:
        for _ in range(40):
            time.sleep(tick)
            tracer.beat()
    finally:
        tracer.stop()
    assert outside_reads == []


def _probe_rows(blocking) -> np.ndarray:
    """The soak's probe beside one callback of the loop that holds it ``blocking()``; the probe's rows."""
    rows = soak._Rows(1000, soak.PROBE_COLUMNS)

    async def main():
        stop = asyncio.Event()
        probe = asyncio.ensure_future(soak._probe(stop, rows, soak._NoTracer()))
        await asyncio.sleep(0.05)
        asyncio.get_running_loop().call_soon(blocking)
        await asyncio.sleep(0.05)
        stop.set()
        await probe

    asyncio.run(main())
    return rows.rows()


@linux_only
def test_the_probe_calls_a_busy_callback_code_and_a_blocking_one_off_the_cpu():
    """The longest stall is the one callback's (120 ms); a loaded machine may add shorter ones of its own."""
    on, rq, off, _ = soak.SPLIT_KINDS
    busy = soak.kernel_split_of_stalls(_probe_rows(lambda: _spin(0.12)), since=-math.inf, over=0.08)["longest"][0]
    assert busy["late_ms"] >= 100
    # Spinning, the loop thread never slept: its time was on a CPU, or waiting for one on a loaded machine.
    assert busy["kind"] in (on, rq) and busy["on_cpu_ms"] + busy["runqueue_ms"] >= 100 and busy["off_cpu_ms"] < 30
    assert busy["on_cpu_ms"] > 0.5
    asleep = soak.kernel_split_of_stalls(_probe_rows(lambda: time.sleep(0.12)), since=-math.inf, over=0.08)["longest"][0]
    assert asleep["late_ms"] >= 100 and asleep["kind"] == off
    assert asleep["on_cpu_ms"] < 10 and asleep["off_cpu_ms"] >= 100


def test_window_cpu_is_each_process_and_the_rest_of_the_machine():
    first = {"receiver": 10.0, "sender": 1.0, "junk": 0.5, "recorder": 2.0, "machine_busy": 100.0,
             "machine_stolen": 0.1, "t": 50.0}
    last = {"receiver": 100.0, "sender": 9.0, "junk": 8.5, "recorder": 6.0, "machine_busy": 250.0,
            "machine_stolen": 0.3, "t": 155.0}
    out = soak.window_cpu(first, last)
    assert (out["receiver"], out["sender"], out["junk"], out["recorder"]) == (90.0, 8.0, 8.0, 4.0)
    assert out["machine_busy"] == 150.0 and out["not_the_soak"] == 40.0 and out["window_s"] == 105.0
    assert out["machine_stolen"] == pytest.approx(0.2)


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs Linux /proc")
def test_cpu_snapshot_reads_processes_and_their_children():
    child = subprocess.Popen([sys.executable, "-c", "import time\nend = time.time() + 0.3\nwhile time.time() < end: pass"])
    try:
        assert child.pid in soak._children(os.getpid())
        before = soak._cpu_snapshot({"receiver": os.getpid()})
        _spin(0.3)
        child.wait(30)
        after = soak._cpu_snapshot({"receiver": os.getpid()})
    finally:
        child.kill()
        child.wait()
    # Clock ticks of 10 ms; what a loaded machine gives of 300 ms spun is at least a few of them.
    assert after["receiver"] - before["receiver"] >= 0.02 - 1e-9
    assert after["machine_busy"] - before["machine_busy"] >= after["receiver"] - before["receiver"] - 0.02
    assert math.isnan(st.process_cpu_s(2**31 - 1))


def test_every_late_probe_wake_is_a_stall_for_the_callback_attribution():
    """The watchdog misses stalls: the callbacks that ran in each are looked up for all the probe saw."""
    tick = soak.TICK
    rows = np.array([_row(10.0, 30.0, 30.0, 0.0), _row(11.0, 4.0, 1.0, 0.0), _row(12.0, 12.0, 0.0, 12.0)])
    got = soak.probe_stalls(rows)
    assert [round(s["wall_s"], 6) for s in got] == [0.030, 0.012]
    assert got[0]["t"] == pytest.approx(10.0 - tick - 0.030)
    slow = [(10.0 - 0.030, 0.029, 0.029, "feed")]  # began as the probe should have woken; held the loop 29 ms
    out = soak.callbacks_in_stalls(got, slow, since=0.0, over=0.010)
    assert (out["stalls"], out["inside_a_callback"], out["outside"]) == (2, 1, 1)
    assert [c["name"] for c in out["longest"][0]["callbacks"]] == ["feed"]


def test_a_stall_whose_cpu_the_host_stole_is_the_hosts():
    """Steal of half the lateness or more: the vCPU ran nothing (its thread neither ran nor queued, as asleep)."""
    rows = np.array([_row(10.0, 19.0, 1.0, 0.0, stolen_ms=19.0), _row(11.0, 20.0, 1.0, 0.0, stolen_ms=10.0),
                     _row(12.0, 24.0, 1.0, 0.0, stolen_ms=10.0)])
    out = soak.kernel_split_of_stalls(rows, since=0.0, over=0.015)
    on, rq, off, host = soak.SPLIT_KINDS
    assert out["kinds"] == {on: 0, rq: 0, off: 1, host: 2}
    assert [s["kind"] for s in out["longest"]] == [off, host, host]
    assert [s["stolen_ms_up_to"] for s in out["longest"]] == [10.0, 10.0, 19.0]  # 10 of 24 ms: not half
    assert out["total_ms"]["stolen_up_to"] == pytest.approx(39.0)


def test_steal_does_not_relabel_a_stall_the_loop_ran_or_queued_through():
    """The steal is the most stolen CPU's: the other CPU's steal leaves a stall the loop spent on a CPU or queued as it
    is, and a row without a kernel account is unknown only (counted once, not also as the host's)."""
    rows = np.array([_row(10.0, 30.0, 25.0, 0.0, stolen_ms=20.0), _row(11.0, 30.0, 1.0, 25.0, stolen_ms=20.0),
                     _row(12.0, 30.0, math.nan, math.nan, stolen_ms=30.0)])
    out = soak.kernel_split_of_stalls(rows, since=0.0, over=0.015)
    on, rq, off, host = soak.SPLIT_KINDS
    assert out["kinds"] == {on: 1, rq: 1, off: 0, host: 0, "unknown (no kernel account)": 1}
    assert sum(out["kinds"].values()) == out["stalls"] == 3


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="needs Linux /proc/stat")
def test_machine_steal_reads_every_cpu_and_never_goes_back():
    steal = st.MachineSteal()
    try:
        a = steal.read()
        time.sleep(0.02)
        b = steal.read()
    finally:
        steal.close()
    with open("/proc/stat") as f:
        cpus = [ln for ln in f if ln.startswith("cpu") and ln[3].isdigit()]
    assert len(a) == len(b) == len(cpus) and (b >= a).all() and (a >= 0).all()
    # The steal column (the 8th number of each cpuN line), in seconds: it moves in 10 ms steps, rarely, so a read
    # just after agrees to one step.
    listed = np.array([int(ln.split()[8]) for ln in cpus]) / os.sysconf("SC_CLK_TCK")
    assert np.abs(listed - b).max() <= 0.0101


def test_most_stolen_is_the_largest_steal_of_any_cpu():
    assert soak.most_stolen(np.array([1.0, 2.0, 3.0]), np.array([1.01, 2.03, 3.0])) == pytest.approx(0.03)
    assert math.isnan(soak.most_stolen(np.zeros(0), np.zeros(0)))
    assert math.isnan(soak.most_stolen(np.zeros(2), np.zeros(3)))


def test_proc_stat_fields_cut_the_command_name_at_its_last_parenthesis(tmp_path):
    """A thread may name itself ``a) (b``: the fields after the name still start at proc(5)'s field 3 (state)."""
    p = tmp_path / "stat"
    p.write_bytes(b"4242 (a) (b c) S 1 2 3 4 5 6 7 8 9 10 11 12\n")
    fields = st.proc_stat_fields(str(p))
    assert fields[0] == b"S" and [int(x) for x in fields[1:]] == list(range(1, 13))
    with pytest.raises(OSError):
        st.proc_stat_fields(str(tmp_path / "gone"))


def test_cpu_lines_name_every_cpu_line_and_nothing_else():
    text = (b"cpu  10 1 20 300 4 5 6 7 0 0\ncpu0 5 1 10 150 2 3 3 4 0 0\ncpu1 5 0 10 150 2 2 3 3 0 0\n"
            b"intr 99 1 2\nctxt 1234\n")
    got = st.cpu_lines(text)
    assert list(got) == [b"cpu", b"cpu0", b"cpu1"]
    assert got[b"cpu"][:8] == [10, 1, 20, 300, 4, 5, 6, 7] and got[b"cpu1"][7] == 3


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="needs Linux /proc/stat")
def test_machine_cpu_is_the_all_cores_line_busy_and_stolen():
    """busy = user + nice + system + irq + softirq, stolen = steal, of the ``cpu`` line, in seconds; both only grow."""
    busy0, stolen0 = soak._machine_cpu_s()
    with open("/proc/stat", "rb") as f:
        v = [int(x) for x in f.readline().split()[1:9]]
    busy1, stolen1 = soak._machine_cpu_s()
    tick = os.sysconf("SC_CLK_TCK")
    listed_busy = (v[0] + v[1] + v[2] + v[5] + v[6]) / tick
    assert busy0 <= listed_busy <= busy1 and stolen0 <= v[7] / tick <= stolen1
    assert busy1 - busy0 < 0.02 * (os.cpu_count() or 1) + 0.1  # three reads back to back: a tick or two a core
