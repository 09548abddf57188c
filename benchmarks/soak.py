"""Soak benchmark of the live path: many nodes, a recording and a junk flood, for minutes (issue 9).

Not a test. ``.venv/bin/python benchmarks/soak.py [--nodes 200] [--seconds 120] [--junk 10000]``.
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
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine_info  # noqa: E402
from realtime import PERIOD, global_phase, make_bodies  # noqa: E402
from stall_trace import CallbackTimer, StallTracer, summarize as summarize_stalls  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "soak.json"
TICK = 0.005  # s, the stall probe's requested sleep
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


async def _probe(stop: asyncio.Event, out: _Rows, tracer: StallTracer) -> None:
    """Wake every TICK s and record (time, lateness): the loop's stalls (the tracer samples the long ones)."""
    loop = asyncio.get_running_loop()
    while not stop.is_set():
        t = loop.time()
        await asyncio.sleep(TICK)
        tracer.beat()
        out.add(time.monotonic(), loop.time() - t - TICK)


def _receiver_main(n_nodes: int, seconds: float, record: str, conn) -> None:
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
        stop, stalls, rss = asyncio.Event(), _Rows(int(1.5 * (seconds + 10) / TICK), 2), []
        gc.callbacks.append(gc_timer)
        tracer = StallTracer(TICK, threshold=TRACE_OVER).start()
        callbacks = CallbackTimer(keep_over=0.002).start()  # which callback (if any) held the loop in each stall
        probe = asyncio.ensure_future(_probe(stop, stalls, tracer))
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        while time.monotonic() < t_end:
            rss.append((time.monotonic(), _rss_mb()))
            await asyncio.sleep(1.0)
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        await asyncio.sleep(1.0)  # the last packets through the jitter buffer
        stop.set()
        await probe
        tracer.stop()
        callbacks.stop()
        gc.callbacks.remove(gc_timer)
        session.request_stop()
        result = await task
        rc = resource.getrusage(resource.RUSAGE_CHILDREN)  # the recording process, ended by now
        conn.send({"result": result.as_dict(), "stalls": stalls.rows(), "rss": np.array(rss), "tap": tap.rows.rows(),
                   "gc": gc_timer.rows.rows(), "traced_stalls": tracer.stalls, "slow_callbacks": callbacks.slow,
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
    procs = [ctx.Process(target=_receiver_main, args=(args.nodes, args.seconds, record, pipes[0][1]), daemon=False),
             ctx.Process(target=_sender_main, args=(args.nodes, args.seconds, pipes[1][1]), daemon=True),
             ctx.Process(target=_junk_main, args=(args.nodes, args.junk, pipes[2][1]), daemon=True)]
    for p in procs:
        p.start()
    return procs, [p[0] for p in pipes]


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
            sent = tx.recv() if tx.poll(args.seconds + 120) else n_packets
            junk_sent = junk.recv() if junk.poll(args.seconds + 120) else math.nan
            res = rx.recv() if rx.poll(args.seconds + 300) else None
            if res is None:
                raise RuntimeError("receiver did not report")
            size = os.path.getsize(os.path.join(tmp, "soak.h5"))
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
        # What the long stalls were (stacks sampled during each, the kernel's view of the loop thread).
        "stall_trace": summarize_stalls(res["traced_stalls"], since=warm, over=GOALS["stall_max_ms"] / 1e3),
        "stall_trace_over_10ms": summarize_stalls(res["traced_stalls"], since=warm, over=TRACE_OVER, top=4),
        "callbacks_in_stalls": callbacks_in_stalls(res["traced_stalls"], res.get("slow_callbacks", []), since=warm,
                                                   over=GOALS["stall_max_ms"] / 1e3),
    }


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
