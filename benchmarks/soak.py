"""Soak benchmark of the live path: many nodes, a recording and a junk flood, for minutes (issue 9).

Not a test. ``.venv/bin/python benchmarks/soak.py [--nodes 200] [--seconds 120] [--junk 10000] [--no-trace]``.
Bounded (``--seconds``) and loopback only: three processes on 127.0.0.1,

* a **receiver**: one :class:`~wsnmocap.streaming.Session` (the serve loop: UDP
  → queue → source pinning → receiver → listeners) for a body of ``--nodes``
  nodes (arms with elbow joints, Madgwick + SLERP), recording to a temporary
  HDF5 file (``--record``: writer thread, bounded queue), no status;
* a **sender** of every node's packets (simulated arm data, no loss) at
  absolute deadlines, nodes spread over the 0.12 s packet period;
* a **junk sender**: ``--junk`` datagrams/s of 100 bytes that name configured
  nodes (a plausible header, no valid CRC) from another UDP port: once a
  node is pinned to the good sender (its first valid packet), they are
  dropped as source conflicts before the receiver and the recorder.

Measured after ``--warmup`` s: good packets lost anywhere (sent − released
to the estimators), the receiver's RSS (sampled every second: spread after
warm-up: largest deviation from the first sample), arrival → published latency per packet (p50/p99/max), event-loop
stalls (a task asking to wake every 5 ms: how late it wakes, p99/max), what
the stalls over 20 ms (and over 10 ms) were (``stall_trace``: a watchdog thread
samples the loop thread's stack during each and reads the kernel's on-CPU and
run-queue time of it, :mod:`stall_trace`; top causes, by loop callback, the
five longest with their stacks), and the recorder's counters (written,
dropped, shed datagrams, write seconds).

Every stall, traced or not, is also split by the loop thread's own kernel
account read at each probe wake (``stalls_kernel_split``: on a CPU /
runnable waiting for a core / asleep or blocked / its vCPU stolen by the
host, :func:`kernel_split_of_stalls`), and ``cpu_in_window_s`` says what the
soak's four processes and the rest of the machine ran in the measured window:
on two cores the senders, the recording and any other work take the cores the
receiver waits for. ``--no-trace`` leaves out the watchdog thread and the
callback timer (instruments inside the process they measure); the probe and
its kernel split stay.
Writes ``benchmarks/results/soak.json``.

Quaternions are Hamilton, scalar first, sensor→ENU.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing as mp
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine_info  # noqa: E402
from realtime import PERIOD, global_phase, make_bodies  # noqa: E402
from stall_trace import (CallbackTimer, MachineSteal, StallTracer, ThreadStat, cpu_lines, process_cpu_s,  # noqa: E402
                         split_stall, summarize as summarize_stalls)

RESULTS = Path(__file__).resolve().parent / "results" / "soak.json"
TICK = 0.005  # s, the stall probe's requested sleep
#: The probe's row per wake: time, lateness, then the loop thread's on-CPU s, run-queue s, minor and major faults,
#: involuntary switches, and the host's steal s (most stolen CPU) over the interval (:func:`_probe`).
PROBE_COLUMNS = 8
TRACE_OVER = 0.010  # s: stalls longer than this get their stacks sampled (benchmarks/stall_trace.py)
GOALS = {"good_lost": 0, "rss_dev_mb": 20.0, "lat_p99_ms": 5.0, "stall_max_ms": 20.0}


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class _Rows:
    """Rows of floats in an array allocated (and touched) up front: recording them does not grow the RSS measured."""

    def __init__(self, n: int, width: int):
        self.a = np.full((n, width), np.nan)
        self.n = 0

    def add(self, *row) -> None:
        if self.n < len(self.a):
            self.a[self.n] = row
            self.n += 1

    def add_columns(self, *cols) -> None:
        k = min(len(cols[0]), len(self.a) - self.n)
        for j, c in enumerate(cols):
            self.a[self.n:self.n + k, j] = c[:k]
        self.n += k

    def rows(self) -> np.ndarray:
        return self.a[: self.n].copy()


class _Tap:
    """Listener keeping (arrival, arrival → published) of every released packet (per packet or per batch)."""

    def __init__(self, n: int):
        self.rows = _Rows(n, 2)

    def on_segment(self, u) -> None:
        self.rows.add(u.arrival_time, u.published_time - u.arrival_time)

    def on_segment_batch(self, b) -> None:
        # The batch's columns as they are: no per-packet update object is built for the tap (the session's own
        # listeners take batches too; a per-packet tap would add its own cost to the loop it measures).
        self.rows.add_columns(b.arrival_time, b.published_time - b.arrival_time)


class _GcTimer:
    """gc.callbacks: (time, generation, pause s, objects freed) of every collection of the receiver process.

    Objects freed by a collection are cyclic garbage (refcounting frees the rest): many of them say the live path
    makes cycles (e.g. an exception kept with its traceback), which is what fills gen 2 and brings full collections.
    """

    def __init__(self, n: int):
        self.rows = _Rows(n, 4)
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.rows.add(time.monotonic(), info["generation"], time.perf_counter() - self._t0, info.get("collected", 0))


def most_stolen(before: np.ndarray, after: np.ndarray) -> float:
    """Seconds stolen between two :class:`stall_trace.MachineSteal` readings on the most stolen CPU (NaN: unknown).

    Which CPU the loop thread was on is not known, so this is an upper bound of what its CPU lost.
    """
    if not len(after) or len(after) != len(before):
        return math.nan
    return float((after - before).max())


async def _probe(stop: asyncio.Event, out: _Rows, tracer) -> None:
    """Wake every TICK s and record (time, lateness) and the loop thread's own kernel account of the interval.

    The account (:class:`stall_trace.ThreadStat`, read at each wake by the loop thread itself) splits every
    interval into on a CPU, runnable waiting for one, and neither: it needs no other thread to run during a
    stall, so it covers the stalls the watchdog cannot see (the whole process off the CPU).
    """
    loop = asyncio.get_running_loop()
    steal = MachineSteal()
    prev, stolen_prev = tracer.beat(), steal.read()
    while not stop.is_set():
        t = loop.time()
        await asyncio.sleep(TICK)
        rec, stolen = tracer.beat(), steal.read()
        split = split_stall(0.0, prev, rec)
        out.add(time.monotonic(), loop.time() - t - TICK, split["on_cpu_s"], split["runqueue_s"], split["minor_faults"],
                split["major_faults"], split["involuntary_switches"], most_stolen(stolen_prev, stolen))
        prev, stolen_prev = rec, stolen
    steal.close()


class _NoTracer:
    """Stands in for :class:`StallTracer` with ``--no-trace``: no watchdog thread beside the loop it measures."""

    stalls: list = []

    def __init__(self):
        self._stat = ThreadStat()  # made in the loop's thread: it is the account of that thread

    def beat(self) -> tuple:
        return self._stat.read()


def _receiver_main(n_nodes: int, seconds: float, record: str, conn, trace: bool = True) -> None:
    import gc
    import resource

    from wsnmocap.streaming import ServeConfig, Session

    (body,) = make_bodies(n_nodes)
    tap = _Tap(int(1.2 * n_nodes * (seconds + 10) / PERIOD) + 1000)
    gc_timer = _GcTimer(1_000_000)
    session = Session(ServeConfig(body=body, udp_ports=(0,), status=False, record=Path(record)), listeners=[tap],
                      install_signals=False)

    async def main():
        task = asyncio.ensure_future(session.run())
        while not session.ready.is_set():
            await asyncio.sleep(0.01)
        conn.send(session.udp_addresses[0][1])
        loop = asyncio.get_running_loop()
        t_end = await loop.run_in_executor(None, conn.recv)
        stop, stalls, rss = asyncio.Event(), _Rows(int(1.5 * (seconds + 10) / TICK), PROBE_COLUMNS), []
        gc.callbacks.append(gc_timer)
        # The watchdog thread and the callback timer are instruments in the process they measure (a thread that
        # wants the GIL every few ms, a wrapper around every callback); --no-trace leaves the probe alone.
        tracer = StallTracer(TICK, threshold=TRACE_OVER).start() if trace else _NoTracer()
        callbacks = CallbackTimer(keep_over=0.002).start() if trace else None  # which callback held the loop
        probe = asyncio.ensure_future(_probe(stop, stalls, tracer))
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        while time.monotonic() < t_end:
            rss.append((time.monotonic(), _rss_mb()))
            await asyncio.sleep(1.0)
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        await asyncio.sleep(1.0)  # the last packets through the jitter buffer
        stop.set()
        await probe
        if trace:
            tracer.stop()
            callbacks.stop()
        gc.callbacks.remove(gc_timer)
        session.request_stop()
        result = await task
        rc = resource.getrusage(resource.RUSAGE_CHILDREN)  # the recording process, ended by now
        conn.send({"result": result.as_dict(), "stalls": stalls.rows(), "rss": np.array(rss), "tap": tap.rows.rows(),
                   "gc": gc_timer.rows.rows(), "traced_stalls": tracer.stalls, "slow_callbacks": callbacks.slow if trace else [],
                   "cpu_s": (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
                   "recorder_cpu_s": rc.ru_utime + rc.ru_stime})

    asyncio.run(main())


def _sender_main(n_nodes: int, seconds: float, conn) -> None:
    from wsnmocap.streaming import Emulator, load_source

    (body,) = make_bodies(n_nodes)
    emu = Emulator(body, load_source("sim", body, duration=seconds, seed=1))
    offs, payload = [], []
    for j, plan in enumerate(emu.plans):
        for k, data in enumerate(plan.packets):
            offs.append(global_phase(n_nodes, 0, j) + (k + 1) * PERIOD)
            payload.append(data)
    order = np.argsort(offs, kind="stable")
    offs = np.asarray(offs)[order]
    payload = [payload[i] for i in order]
    port = conn.recv()
    conn.send(len(offs))
    t0 = conn.recv()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    i, n = 0, len(offs)
    while i < n:
        now = time.monotonic()
        if t0 + offs[i] > now:
            time.sleep(t0 + offs[i] - now)
            continue
        while i < n and t0 + offs[i] <= now:
            sock.sendto(payload[i], ("127.0.0.1", port))
            i += 1
    sock.close()
    conn.send(n)


def _junk_main(n_nodes: int, rate: float, conn) -> None:
    port, t0, t_end = conn.recv()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    burst = max(1, int(rate * 0.01))  # every 10 ms
    k = sent = 0
    while time.monotonic() < t0:
        time.sleep(0.001)
    nxt = t0
    while time.monotonic() < t_end:
        for _ in range(burst):
            k += 1
            sock.sendto(bytes([1, k % n_nodes, k & 0xFF, (k >> 8) & 0xFF]) + bytes(96), ("127.0.0.1", port))
        sent += burst
        nxt += 0.01
        time.sleep(max(0.0, nxt - time.monotonic()))
    sock.close()
    conn.send(sent)


def _processes(args, record):
    ctx = mp.get_context("spawn")
    pipes = [ctx.Pipe() for _ in range(3)]
    # Not a daemon: the receiver's recorder writes from a child process of its own.
    procs = [ctx.Process(target=_receiver_main, args=(args.nodes, args.seconds, record, pipes[0][1], not args.no_trace),
                         daemon=False),
             ctx.Process(target=_sender_main, args=(args.nodes, args.seconds, pipes[1][1]), daemon=True),
             ctx.Process(target=_junk_main, args=(args.nodes, args.junk, pipes[2][1]), daemon=True)]
    for p in procs:
        p.start()
    return procs, [p[0] for p in pipes]


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except (OSError, ValueError):
        return []


def _machine_cpu_s() -> tuple[float, float]:
    """(busy, stolen) CPU seconds of the whole machine so far, all cores (``/proc/stat``; NaN elsewhere)."""
    try:
        with open("/proc/stat", "rb") as f:
            user, nice, system, _idle, _iowait, irq, softirq, steal = cpu_lines(f.read())[b"cpu"][:8]
    except (OSError, ValueError, KeyError):
        return math.nan, math.nan
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


def _cpu_snapshot(pids: dict) -> dict:
    out = {name: process_cpu_s(pid) for name, pid in pids.items()}
    out["recorder"] = sum(process_cpu_s(c) for c in _children(pids["receiver"])) if "receiver" in pids else math.nan
    out["machine_busy"], out["machine_stolen"] = _machine_cpu_s()
    out["t"] = time.monotonic()
    return out


def window_cpu(first: dict, last: dict) -> dict:
    """CPU seconds of each soak process and of the machine between two :func:`_cpu_snapshot` (the measured window).

    ``not_the_soak``: the machine's busy time less the soak's four processes: other work, kernel threads, the
    harness. A stall figure is only as quiet as this says: on 2 cores the senders and that share compete
    with the receiver for the same cores (the real nodes send from elsewhere).
    """
    span = last["t"] - first["t"]
    out = {k: round(last[k] - first[k], 2) for k in last if k != "t"}
    ours = sum(out[k] for k in ("receiver", "recorder", "sender", "junk") if k in out)
    out["not_the_soak"] = round(out["machine_busy"] - ours, 2)
    out["window_s"], out["cores"] = round(span, 2), os.cpu_count()
    return out


def _watch_cpu(pids: dict, start: float, end: float, got: list) -> None:
    """Snapshots at the measured window's start and end (a thread of the harness's parent: two looks, no load)."""
    for when in (start, end):
        time.sleep(max(0.0, when - time.monotonic()))
        got.append(_cpu_snapshot(pids))


def run(args) -> dict:
    with tempfile.TemporaryDirectory(prefix="wsnmocap-soak-") as tmp:
        procs, (rx, tx, junk) = _processes(args, os.path.join(tmp, "soak.h5"))
        try:
            port = rx.recv() if rx.poll(180) else None
            if port is None:
                raise RuntimeError("receiver did not start")
            tx.send(port)
            if not tx.poll(600):
                raise RuntimeError("sender did not prepare its packets")
            n_packets = tx.recv()
            t0 = time.monotonic() + 1.0
            t_end = t0 + args.seconds
            rx.send(t_end + 0.5)
            tx.send(t0)
            junk.send((port, t0, t_end))
            snaps: list = []
            pids = {"receiver": procs[0].pid, "sender": procs[1].pid, "junk": procs[2].pid}
            threading.Thread(target=_watch_cpu, args=(pids, t0 + args.warmup, t_end - 0.1, snaps), daemon=True).start()
            sent = tx.recv() if tx.poll(args.seconds + 120) else n_packets
            junk_sent = junk.recv() if junk.poll(args.seconds + 120) else math.nan
            res = rx.recv() if rx.poll(args.seconds + 300) else None
            if res is None:
                raise RuntimeError("receiver did not report")
            size = os.path.getsize(os.path.join(tmp, "soak.h5"))
            res["cpu_in_window_s"] = window_cpu(*snaps) if len(snaps) == 2 else None
        finally:
            for p in procs:
                p.join(10)
                if p.is_alive():
                    p.kill()
    return summarize(args, t0, sent, junk_sent, res, size)


def summarize(args, t0, sent, junk_sent, res, size) -> dict:
    r = res["result"]
    warm = t0 + args.warmup
    stalls, rss = res["stalls"], res["rss"]
    st = stalls[stalls[:, 0] >= warm, 1] if len(stalls) else np.zeros(0)
    rs = rss[rss[:, 0] >= warm, 1] if len(rss) else np.zeros(0)
    tap, gcs = res["tap"], res["gc"]
    lat = tap[tap[:, 0] >= warm, 1]
    gcs = gcs[gcs[:, 0] >= warm]
    nodes = r["statistics"]["nodes"].values()
    received = sum(n["received"] for n in nodes)
    pct = (lambda a, q: float(np.percentile(a, q)) if len(a) else math.nan)
    return {
        "nodes": args.nodes, "seconds": args.seconds, "warmup_s": args.warmup, "junk_per_s": args.junk,
        "good_sent": int(sent), "good_received": int(received), "good_lost": int(sent - received),
        "receiver_lost": int(sum(n["lost"] for n in nodes)), "queue_dropped": r["queue_dropped"],
        "junk_sent": junk_sent, "datagrams": r["statistics"]["datagrams"],
        # Junk from the junk sender's port names nodes pinned to the good sender: dropped before the receiver.
        "source_conflicts": r["statistics"].get("source_conflicts"),
        "rss_mb_after_warmup": {"first": float(rs[0]) if len(rs) else math.nan, "min": float(rs.min()) if len(rs) else math.nan,
                                "max": float(rs.max()) if len(rs) else math.nan, "last": float(rs[-1]) if len(rs) else math.nan},
        "rss_dev_mb": float(np.abs(rs - rs[0]).max()) if len(rs) else math.nan,
        "lat_p50_ms": 1e3 * pct(lat, 50), "lat_p99_ms": 1e3 * pct(lat, 99), "lat_max_ms": 1e3 * float(lat.max()) if len(lat) else math.nan,
        "stall_p99_ms": 1e3 * pct(st, 99), "stall_max_ms": 1e3 * float(st.max()) if len(st) else math.nan,
        "stall_p999_ms": 1e3 * pct(st, 99.9), "stalls_over_ms": {str(ms): int((st > ms / 1e3).sum()) for ms in (10, 20, 50, 100)},
        "recorder": r["recorder"], "recording_bytes": size, "errors": r["errors"],
        # Why the loop stalls (issue 9): collections after warm-up, per generation; CPU of the measured window.
        "gc_after_warmup": {f"gen{g}": {"count": int((gcs[:, 1] == g).sum()),
                                        "max_ms": 1e3 * float(gcs[gcs[:, 1] == g, 2].max()) if (gcs[:, 1] == g).any() else 0.0,
                                        "total_s": float(gcs[gcs[:, 1] == g, 2].sum()),
                                        "objects_freed": int(np.nansum(gcs[gcs[:, 1] == g, 3])) if gcs.shape[1] > 3 else -1}
                           for g in range(3)},
        "receiver_cpu_s": res["cpu_s"], "recorder_process_cpu_s": res["recorder_cpu_s"],
        # Who else had the two cores in the measured window (the soak's own senders included).
        "cpu_in_window_s": res.get("cpu_in_window_s"), "traced": not getattr(args, "no_trace", False),
        # What every long stall was by the loop thread's own kernel account (no watchdog needed: all of them).
        "stalls_kernel_split": kernel_split_of_stalls(stalls, warm, over=GOALS["stall_max_ms"] / 1e3),
        "stalls_kernel_split_over_10ms": kernel_split_of_stalls(stalls, warm, over=TRACE_OVER),
        # What the long stalls were (stacks sampled during each, the kernel's view of the loop thread).
        "stall_trace": summarize_stalls(res["traced_stalls"], since=warm, over=GOALS["stall_max_ms"] / 1e3),
        "stall_trace_over_10ms": summarize_stalls(res["traced_stalls"], since=warm, over=TRACE_OVER, top=4),
        # Every stall the probe saw (not only those the watchdog traced) against the callbacks that ran in it.
        "callbacks_in_stalls": callbacks_in_stalls(probe_stalls(stalls), res.get("slow_callbacks", []), since=warm,
                                                   over=GOALS["stall_max_ms"] / 1e3),
    }


#: How a stall is called by the loop thread's own kernel account (:func:`kernel_split_of_stalls`).
SPLIT_KINDS = ("on a CPU (its code ran)", "runnable, waiting for a core", "off the CPU (asleep or blocked)",
               "the VM's CPU stolen by its host")


def kernel_split_of_stalls(rows: np.ndarray, since: float, over: float = TRACE_OVER, top: int = 5) -> dict:
    """Every probe interval late by more than ``over`` s after ``since``, split by the loop thread's own account.

    ``rows``: the probe's (time, lateness, on-CPU s, run-queue s, minor faults, major faults, involuntary
    switches, stolen s) per wake. An interval's wall time is the probe's sleep plus its lateness; what was neither
    on a CPU nor waiting for one was asleep or blocked (``select``, the GIL, I/O), or its vCPU was not running at
    all: the host's steal (``/proc/stat``, in 10 ms steps, on the most stolen CPU). A stall with steal of half its
    lateness or more, in which the thread was on a CPU or queued for less than half of it, is the host's; any other is called by the largest of on-CPU, run-queue and off-CPU beyond
    the probe's own sleep. Needs no watchdog: it covers every stall.
    """
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, PROBE_COLUMNS)
    sel = rows[(rows[:, 0] >= since) & (rows[:, 1] > over)]
    wall = sel[:, 1] + TICK
    on, rq = sel[:, 2], sel[:, 3]
    off = wall - on - rq
    known = np.isfinite(on) & np.isfinite(rq)
    shares = np.stack([on, rq, off - TICK], axis=1)
    kind = np.where(known, np.argmax(np.where(np.isfinite(shares), shares, -np.inf), axis=1), -1)
    stolen = sel[:, 7]
    # The steal is the most stolen CPU's (an upper bound for the loop's own): it calls a stall the host's only when
    # the loop thread itself was mostly neither on a CPU nor queued, so steal on the other CPU cannot relabel a
    # stall the loop spent running or waiting; a row without a kernel account stays unknown (counted once).
    host = known & (stolen >= 0.5 * sel[:, 1]) & (on + rq < 0.5 * sel[:, 1])
    kind = np.where(host, 3, kind)
    kinds = {k: int((kind == j).sum()) for j, k in enumerate(SPLIT_KINDS)}
    if (~known).any():
        kinds["unknown (no kernel account)"] = int((~known).sum())
    order = np.argsort(-sel[:, 1], kind="stable")[:top]
    ms = (lambda x: round(1e3 * float(x), 2))
    return {"stalls": len(sel), "over_ms": 1e3 * over, "kinds": kinds,
            "total_ms": {"late": ms(sel[:, 1].sum()), "on_cpu": ms(np.nansum(on)), "runqueue": ms(np.nansum(rq)),
                         "off_cpu": ms(np.nansum(off)), "stolen_up_to": ms(np.nansum(stolen))},
            "longest": [{"late_ms": ms(sel[i, 1]), "wall_ms": ms(wall[i]), "on_cpu_ms": ms(on[i]), "runqueue_ms": ms(rq[i]),
                         "off_cpu_ms": ms(off[i]), "minor_faults": int(sel[i, 4]), "major_faults": int(sel[i, 5]),
                         "involuntary_switches": int(sel[i, 6]), "stolen_ms_up_to": ms(stolen[i]),
                         "kind": SPLIT_KINDS[kind[i]] if kind[i] >= 0 else "unknown"} for i in order]}


def probe_stalls(rows: np.ndarray, over: float = TRACE_OVER) -> list[dict]:
    """The probe's late wakes as stalls (``t``: when the late interval began, ``wall_s``: how late), as the tracer
    keeps them: the probe slept from ``wake − TICK − late``, and the loop did not come back for ``late`` s."""
    rows = np.asarray(rows, dtype=np.float64)
    late = rows[rows[:, 1] > over] if len(rows) else rows
    return [{"t": float(w - TICK - d), "wall_s": float(d)} for w, d in late[:, :2]]


def callbacks_in_stalls(stalls: list[dict], slow: list, since: float, over: float, top: int = 5) -> dict:
    """The loop callbacks of 2 ms or more that ran in each stall over ``over`` s: inside a callback or not.

    A stall is ``inside`` a callback when callbacks cover at least half of it (that code held the loop; the stack
    samples say where), else ``outside`` (the loop was between callbacks: select, the GIL, the kernel).
    """
    kept = sorted((s for s in stalls if s["t"] >= since and s["wall_s"] > over), key=lambda s: -s["wall_s"])
    rows, inside = [], 0
    for s in kept:
        a, b = s["t"], s["t"] + s["wall_s"] + TICK
        hits = [(name, t, w, c) for t, w, c, name in slow if t < b and t + w > a]
        covered = sum(min(b, t + w) - max(a, t) for _, t, w, _ in hits)
        inside += covered >= 0.5 * (b - a)
        if len(rows) < top:
            rows.append({"wall_ms": round(1e3 * s["wall_s"], 2), "covered_ms": round(1e3 * covered, 2),
                         "callbacks": [{"name": n, "wall_ms": round(1e3 * w, 2), "cpu_ms": round(1e3 * c, 2)} for n, _, w, c in hits]})
    return {"stalls": len(kept), "inside_a_callback": int(inside), "outside": len(kept) - int(inside), "longest": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nodes", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--warmup", type=float, default=15.0)
    ap.add_argument("--junk", type=float, default=10_000.0, help="junk datagrams per second")
    ap.add_argument("--no-trace", action="store_true",
                    help="no stall tracer thread nor callback timer in the receiver (the probe alone measures stalls)")
    ap.add_argument("--no-write", action="store_true", help="do not write the result file")
    ap.add_argument("--out", type=Path, default=RESULTS, help="result file [default: benchmarks/results/soak.json]")
    args = ap.parse_args(argv)
    if not (1 <= args.nodes <= 250 and 0 < args.seconds <= 3600 and 0 <= args.warmup < args.seconds):
        ap.error("--nodes 1..250, --seconds in (0, 3600], --warmup below --seconds")
    load_start = os.getloadavg()
    out = run(args)
    out["load_average_at_start"] = load_start
    out["goals"] = GOALS
    out["met"] = {"good_lost": out["good_lost"] <= 0, "rss_dev_mb": out["rss_dev_mb"] <= GOALS["rss_dev_mb"],
                  "lat_p99_ms": out["lat_p99_ms"] <= GOALS["lat_p99_ms"], "stall_max_ms": out["stall_max_ms"] <= GOALS["stall_max_ms"]}
    out["command"] = "python benchmarks/soak.py " + " ".join(argv if argv is not None else sys.argv[1:])
    out["machine"] = machine_info()
    print(json.dumps({k: v for k, v in out.items() if k != "machine"}, indent=1, default=float))
    if not args.no_write:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
