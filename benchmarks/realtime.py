"""Real-time receiver benchmark: packets per second one serve process sustains, and its latency.

Not a test. ``.venv/bin/python benchmarks/realtime.py [--nodes 20,200,2000] [--seconds 10] [--runs 5] [--trace]``.

Tails vary from run to run far more than any change (the same code gave p99
14.6 and 99.5 ms): ``--runs N`` repeats each loopback row in fresh processes
and prints each run's p99, then the median and range. ``--trace`` traces the
receiver's event loop over the measured window (:mod:`stall_trace`: every
callback timed, its stalls sampled, each ``ReceiverGroup.feed`` with its
datagrams) and splits the waiting of the packets later than 5 ms by the
callbacks that ran meanwhile.

Loopback (per node count N, 50 Hz, 6 samples per packet: N · 8.33 packets/s):

* a **receiver process** runs ``ceil(N / 250)`` :class:`~wsnmocap.streaming.Session`
  objects on one asyncio loop (the serve loop exactly: UDP endpoint →
  DatagramQueue → consume → Receiver → listeners), each for a body of at most
  250 nodes (the node id is one byte: one receiver per radio network of up to
  256 nodes) made of arms (humerus/forearm pairs with an elbow joint, so
  joints are computed), default estimator (Madgwick + SLERP recovery), no
  outputs and no status, but **recording** (``record=``, one HDF5 file per
  session in a temporary folder, removed afterwards): recording is part of
  the real job (``--no-record`` leaves it out, for comparison);
* a **sender process** sends every node's pre-encoded packets (simulated arm
  data, no loss) at absolute deadlines, nodes spread evenly over the packet
  period, to the session of its body.

Measured over the window after a warm-up: packets offered and processed per
second, datagrams lost in the kernel (sent − received: the receiver fell
behind and the socket buffer overflowed) or in the DatagramQueue, the
receiver process's CPU use, and latency

* **arrival → published**: ``SegmentUpdate.published_time − arrival_time``
  (``arrival_time`` is the kernel's receive time of the datagram on Linux,
  ``SO_TIMESTAMPNS``, :class:`~wsnmocap.streaming.udp.UdpBatchReader`:
  so this is the receiver's processing plus every wait after the datagram
  reached its socket, in the socket buffer included; where the kernel does
  not stamp, the time the event loop read it);
* **sent → published**: ``published_time`` minus the sender's deadline for
  that packet (same CLOCK_MONOTONIC in both processes): includes the kernel's
  socket buffer, i.e. what a consumer sees when the receiver falls behind.

In-process figure: :func:`profile_nodes`, the receiver process's CPU per
packet at 250 and 2,000 nodes (the issue-15 goal is ≤ 15 µs at 2,000), fed
through source pinning with recording, as a session feeds it.

In-process profile: the same datagrams of one 250-node body fed to
``Receiver.feed`` on a virtual clock (no network) and to
``Receiver.feed_batch`` in batches of 1, 16 and 64 (µs per packet: the
receiver's own cost, the "in-process figure"), with exclusive timers on
the stages of the feed path (decode, sequencing, to_si/saturation,
push_packet, orientation track incl. pitch, joints, publishing to listeners),
a cProfile top list, the per-packet parts timed alone (the numba joint/pitch
kernels of :mod:`wsnmocap.joints` against the NumPy functions, ``push_packet``'s
fast path against the generic path and the recovery kernel alone), and a check
that the receiver's quaternions are bit-identical with the fast path declined.

Quaternions are Hamilton, scalar first, sensor→ENU.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import io
import json
import math
import multiprocessing as mp
import os
import pstats
import resource
import socket
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

RATE = 50.0
P = 6
PERIOD = P / RATE
MAX_NODES_PER_BODY = 250
RESULTS = Path(__file__).resolve().parent / "results" / "realtime.json"


# ------------------------------------------------------------------ set-up shared by both processes
def make_bodies(n_nodes: int):
    """Bodies of at most 250 nodes: arms (humerus_k, forearm_k, joint elbow_k); an odd node out has no joint."""
    from wsnmocap.joints import Joint
    from wsnmocap.streaming import BodyConfig, NodeConfig

    bodies = []
    left = n_nodes
    r = 0
    while left > 0:
        n = min(left, MAX_NODES_PER_BODY)
        nodes, joints = [], []
        for i in range(n):
            arm, part = divmod(i, 2)
            nodes.append(NodeConfig(i, f"{'humerus' if part == 0 else 'forearm'}_{arm}"))
            if part == 1:
                joints.append(Joint(f"elbow_{arm}", f"humerus_{arm}", f"forearm_{arm}"))
        bodies.append(BodyConfig(nodes=tuple(nodes), joints=tuple(joints), name=f"bench-{r}"))
        left -= n
        r += 1
    return bodies


def global_phase(n_nodes: int, body_index: int, node_index: int) -> float:
    """Send phase (s) of a node within the packet period: all N nodes spread evenly."""
    g = body_index * MAX_NODES_PER_BODY + node_index
    return g * PERIOD / n_nodes


# ------------------------------------------------------------------ receiver process
class _LatencyTap:
    """Listener keeping (body, node, seq, arrival, published) of every segment update.

    It takes the batches whole (``on_segment_batch``: their columns kept as they are) rather than one
    :class:`~wsnmocap.streaming.SegmentUpdate` per packet: the tap is the benchmark's instrument, and
    building 16,667 update objects a second in the receiver's loop (~3 µs each, session 9) put its own
    cost into the CPU and the stamps of the members published after it.
    """

    def __init__(self, body_index: int):
        self.b = body_index
        self._parts: list[tuple] = []

    def on_segment_batch(self, batch) -> None:
        self._parts.append((batch.node_id, batch.seq, batch.arrival_time, batch.published_time))

    @property
    def rows(self) -> np.ndarray:
        """``(n, 5)`` float64: body, node, seq, arrival, published of every packet, in publication order."""
        if not self._parts:
            return np.zeros((0, 5))
        node, seq, arrival = (np.concatenate([p[k] for p in self._parts]).astype(np.float64) for k in range(3))
        published = np.concatenate([np.full(len(p[0]), p[3]) for p in self._parts])
        return np.column_stack([np.full(len(node), float(self.b)), node, seq, arrival, published])


def _receiver_main(n_nodes: int, conn, record: bool = True, grouped: bool = True, trace: bool = False,
                   feed_interval: float = 0.0) -> None:
    import shutil
    import tempfile

    bodies = make_bodies(n_nodes)
    taps = [_LatencyTap(i) for i in range(len(bodies))]
    folder = Path(tempfile.mkdtemp(prefix="wsnmocap-rt-bench-"))
    try:
        _receive(bodies, taps, folder if record else None, conn, grouped, trace, feed_interval)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _start_trace():
    """The receiver process's :class:`stall_trace.LoopTrace`, timing every ``ReceiverGroup.feed`` with its datagrams."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from stall_trace import LoopTrace
    from wsnmocap.streaming.receiver_group import ReceiverGroup

    return LoopTrace(timed=[(ReceiverGroup, "feed", lambda args: sum(len(b) for b in args[1]))]).start()


def _reader_counts(sessions) -> dict:
    """Reads of the UDP sockets so far (wake-ups that found datagrams), and how many hit the drain bound."""
    readers = [u.protocol for s in sessions for u in s._udp]
    return {k: sum(getattr(r, k, 0) for r in readers) for k in ("datagrams", "batches", "full_batches")}


def _children_cpu(sessions) -> float:
    """CPU seconds so far of the sessions' recording processes (Linux ``/proc``; 0 where unknown)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from stall_trace import process_cpu_s

    procs = [getattr(getattr(s.recorder, "_writing", None), "_proc", None) for s in sessions]
    return float(np.nansum([process_cpu_s(p.pid) for p in procs if p is not None]))


def _receive(bodies, taps, folder, conn, grouped: bool = True, trace: bool = False, feed_interval: float = 0.0) -> None:
    """Run one session per body on one event loop (recording into ``folder`` unless None) and report to ``conn``.

    ``grouped``: the sessions share one receive task (:class:`~wsnmocap.streaming.receiver_group.SharedReceiveLoop`:
    one estimator call and one joint call per wake-up for all bodies); else each runs its own. ``trace``: a
    :class:`stall_trace.LoopTrace` over the measured window (its result in the report's ``trace``). ``feed_interval``:
    the shared task's (s, :class:`~wsnmocap.streaming.receiver_group.SharedReceiveLoop`).
    """
    from wsnmocap.streaming import ServeConfig, Session
    from wsnmocap.streaming.receiver_group import SharedReceiveLoop

    shared = SharedReceiveLoop(feed_interval=feed_interval) if grouped else None
    sessions = [Session(ServeConfig(body=b, udp_ports=(0,), status=False,
                                    record=None if folder is None else folder / f"body{i}.h5"),
                        listeners=[taps[i]], install_signals=False, receive_loop=shared)
                for i, b in enumerate(bodies)]

    async def main():
        tasks = [asyncio.ensure_future(s.run()) for s in sessions]
        while not all(s.ready.is_set() for s in sessions):
            await asyncio.sleep(0.01)
        conn.send([s.udp_addresses[0][1] for s in sessions])
        loop = asyncio.get_running_loop()
        t0, t_measure, t_end = await loop.run_in_executor(None, conn.recv)
        while time.monotonic() < t_measure:
            await asyncio.sleep(0.01)
        tracer = _start_trace() if trace else None
        ru0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        dg0, reads0 = sum(s.receiver.stats.datagrams for s in sessions), _reader_counts(sessions)
        children0 = _children_cpu(sessions)
        while time.monotonic() < t_end:
            await asyncio.sleep(0.01)
        ru1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        dg1, reads1 = sum(s.receiver.stats.datagrams for s in sessions), _reader_counts(sessions)
        children1 = _children_cpu(sessions)
        if tracer is not None:
            await tracer.stop()
        # Let the receiver drain what is queued (bounded), then stop.
        last, quiet_since = -1, time.monotonic()
        while time.monotonic() - quiet_since < 0.5 and time.monotonic() < t_end + 30:
            n = sum(s.receiver.stats.datagrams for s in sessions)
            if n != last:
                last, quiet_since = n, time.monotonic()
            await asyncio.sleep(0.05)
        for s in sessions:
            s.request_stop()
        results = await asyncio.gather(*tasks)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        rows = np.concatenate([t.rows for t in taps]).reshape(-1, 5)
        conn.send({
            "t0": t0, "window": (w0, w1), "datagrams_in_window": dg1 - dg0, "cpu_s": cpu, "recording_cpu_s": children1 - children0,
            "datagrams": sum(r.statistics["datagrams"] for r in results),
            "queue_dropped": sum(r.queue_dropped for r in results),
            "received": sum(n["received"] for r in results for n in r.statistics["nodes"].values()),
            "lost": sum(n["lost"] for r in results for n in r.statistics["nodes"].values()),
            "errors": [e for r in results for e in r.errors],
            # A recording that fell behind drops whole batches (counted, never packets): recording is part of the job.
            "recorded_datagrams": sum(r.recorded_datagrams for r in results),
            "recording_dropped_datagrams": sum(r.recorder.get("dropped_datagrams", 0) for r in results),
            "reads_in_window": {k: reads1[k] - reads0[k] for k in reads0},
            "rows": rows,
            "trace": tracer.result() if tracer is not None else None,
        })

    asyncio.run(main())


# ------------------------------------------------------------------ sender process
def _sender_main(n_nodes: int, seconds: float, conn) -> None:
    from wsnmocap.streaming import Emulator, load_source

    bodies = make_bodies(n_nodes)
    offsets, dest, payload, slot = [], [], [], []
    ports = conn.recv()
    for b, body in enumerate(bodies):
        emu = Emulator(body, load_source("sim", body, duration=seconds, seed=1))
        for j, plan in enumerate(emu.plans):
            ph = global_phase(n_nodes, b, j)
            for k, data in enumerate(plan.packets):
                offsets.append(ph + (k + 1) * PERIOD)
                dest.append(ports[b])
                payload.append(data)
                slot.append((b * MAX_NODES_PER_BODY + j, k))
    order = np.argsort(offsets, kind="stable")
    off = np.asarray(offsets)[order]
    dest = [dest[i] for i in order]
    payload = [payload[i] for i in order]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    conn.send(len(off))
    t0 = conn.recv()
    late = np.zeros(len(off))
    i, n = 0, len(off)
    send = sock.sendto
    clock = time.monotonic
    while i < n:
        now = clock()
        wait = t0 + off[i] - now
        if wait > 0:
            time.sleep(wait)
            continue
        while i < n and t0 + off[i] <= now:
            send(payload[i], ("127.0.0.1", dest[i]))
            late[i] = now - (t0 + off[i])
            i += 1
    sock.close()
    # Each packet's lateness at (its node's global index, its sequence number): the receiver's rows name both.
    slots = np.asarray(slot, dtype=np.int64)[order]
    by_slot = np.full((len(bodies) * MAX_NODES_PER_BODY, int(slots[:, 1].max()) + 1), np.nan)
    by_slot[slots[:, 0], slots[:, 1]] = late
    conn.send({"sent": n, "late_p50": float(np.percentile(late, 50)), "late_p99": float(np.percentile(late, 99)),
               "late_max": float(late.max()), "late_by_slot": by_slot})


#: Packets later than this (arrival → published) are the ones ``--trace`` attributes to the callbacks that ran meanwhile.
LATE_S = 0.005
#: A packet the sender sent more than this after its deadline was sent late (its own process was preempted).
SENT_LATE_S = 0.001


def split_by_sender(latency: np.ndarray, sender_late: np.ndarray, sent_late: float = SENT_LATE_S) -> dict:
    """arrival → published of the packets the sender sent on time, apart from the rest (the sender's own lateness).

    A sender that was preempted sends what it owed in one burst: the burst's
    packets reach the receiver together and queue behind each other, a wait
    that is the sender's, not the receiver's. Packets sent within
    ``sent_late`` s of their deadline are "on time"; their p99 is the
    receiver's figure without the bursts' own packets (they may still queue
    behind a burst). ``sender_late`` is NaN where unknown (counted as late).
    """
    on_time = sender_late <= sent_late
    pct = (lambda a, q: float(np.percentile(a, q)) if len(a) else math.nan)
    return {"sent_late_share": float(1.0 - on_time.mean()) if len(on_time) else math.nan,
            "lat_p99_sent_on_time_ms": 1e3 * pct(latency[on_time], 99),
            "lat_p99_sent_late_ms": 1e3 * pct(latency[~on_time], 99)}


def _trace_summary(trace: dict, arrival, published) -> dict:
    """The receiver's trace with its timed feeds summarised and the late packets' waits attributed to callbacks."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from stall_trace import overlap_by_callback

    out = {k: v for k, v in trace.items() if k not in ("slow_callbacks", "calls")}
    feeds = trace["calls"].get("feed", np.zeros((0, 3)))
    pct = (lambda a, q: float(np.percentile(a, q)) if len(a) else math.nan)
    out["feeds"] = {"count": len(feeds),
                    "datagrams_p50": pct(feeds[:, 2], 50), "datagrams_p99": pct(feeds[:, 2], 99),
                    "datagrams_max": float(feeds[:, 2].max()) if len(feeds) else math.nan,
                    "wall_ms_p50": 1e3 * pct(feeds[:, 1], 50), "wall_ms_p99": 1e3 * pct(feeds[:, 1], 99),
                    "wall_ms_max": 1e3 * float(feeds[:, 1].max()) if len(feeds) else math.nan}
    late = (published - arrival) > LATE_S
    waits = np.column_stack([arrival[late], published[late]])
    wait_total = float(np.sum(waits[:, 1] - waits[:, 0]))
    by = overlap_by_callback(waits, trace["slow_callbacks"])
    out["late"] = {"over_ms": 1e3 * LATE_S, "packets": int(late.sum()), "share": float(late.mean()) if len(late) else math.nan,
                   "wait_s": wait_total,
                   # Of the late packets' waiting, the share spent while each callback (over 2 ms) ran.
                   "wait_share_by_callback": {k: round(v / wait_total, 4) for k, v in list(by.items())[:10]} if wait_total else {}}
    return out


def _save_raw_trace(path: Path, trace: dict, rows: np.ndarray, in_win: np.ndarray) -> None:
    """The raw rows behind a ``--trace`` summary, for a closer look: every packet in the window (body, node, seq,
    arrival, published), every callback of 2 ms or more (start, wall, CPU, name), every feed (start, wall, datagrams)."""
    slow = trace["slow_callbacks"]
    names = sorted({n for *_, n in slow})
    index = {n: i for i, n in enumerate(names)}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, packets=rows[in_win], callback_names=np.array(names, dtype=str),
                        callbacks=np.array([(t, w, c, index[n]) for t, w, c, n in slow], dtype=np.float64).reshape(-1, 4),
                        feeds=trace["calls"].get("feed", np.zeros((0, 3))))


def run_loopback(n_nodes: int, seconds: float, warmup: float, record: bool = True, grouped: bool = True,
                 trace: bool = False, raw_trace: Path | None = None, feed_interval: float = 0.0) -> dict:
    """One loopback row (module docstring); with ``trace``, its summary under ``trace``, and the raw rows saved to
    ``raw_trace`` (an ``.npz``) if given."""
    ctx = mp.get_context("spawn")
    rx_parent, rx_child = ctx.Pipe()
    tx_parent, tx_child = ctx.Pipe()
    # Not a daemon: its sessions record from recording processes of their own (a daemon falls back to threads).
    rx = ctx.Process(target=_receiver_main, args=(n_nodes, rx_child, record, grouped, trace, feed_interval), daemon=False)
    tx = ctx.Process(target=_sender_main, args=(n_nodes, seconds, tx_child), daemon=True)
    rx.start()
    tx.start()
    try:
        if not rx_parent.poll(600):  # 8 sessions of 250 estimators, compiled on a loaded machine
            raise RuntimeError("receiver process did not start")
        ports = rx_parent.recv()
        tx_parent.send(ports)
        if not tx_parent.poll(300):
            raise RuntimeError("sender process did not prepare its packets")
        n_packets = tx_parent.recv()
        t0 = time.monotonic() + 0.5
        t_measure, t_end = t0 + warmup, t0 + seconds
        rx_parent.send((t0, t_measure, t_end))
        tx_parent.send(t0)
        sender = tx_parent.recv() if tx_parent.poll(seconds + 120) else {}
        res = rx_parent.recv() if rx_parent.poll(seconds + 180) else None
        if res is None:
            raise RuntimeError("receiver process did not report")
    finally:
        for p in (rx, tx):
            p.join(10)
            if p.is_alive():
                p.kill()
    rows = res.pop("rows")
    w0, w1 = res["window"]
    body_i, node, seq, arrival, published = rows.T if len(rows) else (np.zeros(0),) * 5
    phase = (body_i * MAX_NODES_PER_BODY + node) * PERIOD / n_nodes
    deadline = t0 + phase + (seq + 1) * PERIOD
    in_win = (arrival >= w0) & (arrival < w1)
    lat = (published - arrival)[in_win]
    e2e = (published - deadline)[in_win]
    late_by_slot = sender.get("late_by_slot")
    slot, k = (body_i * MAX_NODES_PER_BODY + node).astype(np.int64)[in_win], seq.astype(np.int64)[in_win]
    known = (late_by_slot is not None) & (k < (0 if late_by_slot is None else late_by_slot.shape[1]))
    sender_late = np.full(len(lat), np.nan)
    if late_by_slot is not None:
        sender_late[known] = late_by_slot[slot[known], k[known]]
    pct = (lambda a, q: float(np.percentile(a, q)) if len(a) else math.nan)
    window = w1 - w0
    reads = res["reads_in_window"]
    if res["trace"] is not None and raw_trace is not None:
        _save_raw_trace(raw_trace, res["trace"], rows, in_win)
    return {
        "nodes": n_nodes,
        "load_average": os.getloadavg()[0],
        "record": record,
        "receivers": len(make_bodies(n_nodes)),
        "grouped": grouped,
        "offered_pps": n_nodes * RATE / P,
        "processed_pps": res["datagrams_in_window"] / window,
        "sent": sender.get("sent", n_packets),
        "received": res["datagrams"],
        "kernel_dropped": sender.get("sent", n_packets) - res["datagrams"],
        "queue_dropped": res["queue_dropped"],
        "receiver_cpu": res["cpu_s"] / window,
        "recording_cpu": res["recording_cpu_s"] / window,  # cores the recording processes used meanwhile
        "lat_p50_ms": 1e3 * pct(lat, 50), "lat_p99_ms": 1e3 * pct(lat, 99), "lat_max_ms": 1e3 * (lat.max() if len(lat) else math.nan),
        "e2e_p50_ms": 1e3 * pct(e2e, 50), "e2e_p99_ms": 1e3 * pct(e2e, 99),
        "sender_late_p99_ms": 1e3 * sender.get("late_p99", math.nan),
        **split_by_sender(lat, sender_late),
        # The kernel's own part, sent → kernel stamp (µs, ≥ 0 and small on loopback): a check that each packet's
        # sender lateness was matched to the right packet (a wrong match would spread this by ms either way).
        "send_to_stamp_us": {q: 1e6 * pct((e2e - lat - sender_late)[np.isfinite(sender_late)], q) for q in (1, 50, 99)},
        "datagrams_per_read": reads["datagrams"] / max(reads["batches"], 1), "reads_at_bound": reads["full_batches"],
        "errors": res["errors"],
        "recorded_datagrams": res["recorded_datagrams"], "recording_dropped_datagrams": res["recording_dropped_datagrams"],
        "trace": None if res["trace"] is None else _trace_summary(res["trace"], arrival[in_win], published[in_win]),
    }


# ------------------------------------------------------------------ in-process profile of the feed path
class _Stages:
    """Exclusive wall time per stage, with nesting (a stage's time excludes the stages it calls)."""

    def __init__(self):
        self.total = defaultdict(float)
        self.calls = defaultdict(int)
        self.stack: list[list] = []

    def wrap(self, name, fn):
        clock = time.perf_counter

        def timed(*a, **k):
            frame = [0.0]
            self.stack.append(frame)
            t = clock()
            try:
                return fn(*a, **k)
            finally:
                dt = clock() - t
                self.stack.pop()
                self.total[name] += dt - frame[0]
                self.calls[name] += 1
                if self.stack:
                    self.stack[-1][0] += dt

        return timed


#: Packets per node left out of in-process timings: the session start holds a node's first packets
#: until ``reorder_packets`` (4) later ones arrived, and meanwhile every datagram drains every held node.
START_PACKETS = 8


def _stream(body, seconds: float, loss: str = "none"):
    """(arrival, bytes) of every node's packets sent every 0.12 s, nodes spread over the period; dropped ones left out."""
    from wsnmocap.streaming import Emulator, load_source

    emu = Emulator(body, load_source("sim", body, duration=seconds, seed=1), loss=loss, seed=3)
    items = []
    n = len(emu.plans)
    for j, plan in enumerate(emu.plans):
        for k, data in enumerate(plan.packets):
            if not plan.dropped[k] or k < START_PACKETS:
                items.append((100.0 + j * PERIOD / n + (k + 1) * PERIOD, data))
    items.sort(key=lambda x: x[0])
    return items


def feed_stages() -> list[tuple[object, str, str]]:
    """The (owner, attribute, stage name) pairs :func:`profile_feed` wraps with timers.

    Kept apart so a test can check each still exists: a renamed method would
    otherwise stop the benchmark at its profile step (``channel._Track`` did).
    """
    import wsnmocap.streaming.batch_decode as dmod
    import wsnmocap.streaming.channel as cmod
    from wsnmocap.hybrid import LossTolerantEstimator
    from wsnmocap.streaming import Receiver
    from wsnmocap.streaming.joint_batch import BankTrack
    from wsnmocap.streaming.wire import SensorConfig

    return [
        (Receiver, "feed", "receiver.feed (rest)"),
        (dmod, "try_decode_packet", "decode"),  # what the receiver's decode_one calls
        (cmod._NodeChannel, "accept", "sequencing (accept, jitter buffer)"),
        (cmod._NodeChannel, "_release", "release (bookkeeping, SegmentUpdate)"),
        (SensorConfig, "to_si", "to_si"),
        (SensorConfig, "saturated", "saturation flags"),
        (LossTolerantEstimator, "push_packet", "push_packet (estimator)"),
        (BankTrack, "append", "track append (incl. pitch)"),
        (Receiver, "_publish_joints", "joints"),
        (Receiver, "_call", "listeners (dispatch)"),
    ]


def profile_feed(seconds: float = 8.0, loss: str = "none") -> dict:
    """Time the feed path of one 250-node body in process."""
    from wsnmocap.streaming import Receiver, VirtualClock
    from wsnmocap.streaming.session import warm_up

    body = make_bodies(MAX_NODES_PER_BODY)[0]
    warm_up(body)
    items = _stream(body, seconds, loss)
    n_warm = START_PACKETS * MAX_NODES_PER_BODY

    class Sink:
        def on_segment(self, u):
            pass

        def on_joint(self, u):
            pass

    def fresh():
        clock = VirtualClock()
        rx = Receiver(body, clock=clock, listeners=[Sink()])
        for t, b in items[:n_warm]:
            clock.advance_to(t)
            rx.feed(b, t)
        return rx, clock

    # 1. plain timing (best of two)
    per_packet = math.inf
    for _ in range(2):
        rx, clock = fresh()
        t = time.perf_counter()
        for tt, b in items[n_warm:]:
            clock.advance_to(tt)
            rx.feed(b, tt)
        per_packet = min(per_packet, (time.perf_counter() - t) / (len(items) - n_warm))

    # 2. exclusive stage timers (wrappers cost ~0.5 µs each; reported as measured)
    st = _Stages()
    patches = feed_stages()
    saved = [(obj, attr, getattr(obj, attr)) for obj, attr, _ in patches]
    try:
        for obj, attr, name in patches:
            setattr(obj, attr, st.wrap(name, getattr(obj, attr)))
        rx, clock = fresh()
        st.total.clear()
        st.calls.clear()
        t = time.perf_counter()
        for tt, b in items[n_warm:]:
            clock.advance_to(tt)
            rx.feed(b, tt)
        timed_total = time.perf_counter() - t
    finally:
        for obj, attr, fn in saved:
            setattr(obj, attr, fn)
    n = len(items) - n_warm
    stages = {k: {"us_per_packet": 1e6 * v / n, "share": v / timed_total} for k, v in sorted(st.total.items(), key=lambda kv: -kv[1])}

    # 3. cProfile top functions
    rx, clock = fresh()
    pr = cProfile.Profile()
    pr.enable()
    for tt, b in items[n_warm:]:
        clock.advance_to(tt)
        rx.feed(b, tt)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(18)
    top = "\n".join(line for line in s.getvalue().splitlines() if line.strip())[:6000]
    return {"packets": n, "us_per_packet": 1e6 * per_packet, "max_pps_one_core": 1.0 / per_packet,
            "stages": stages, "timed_us_per_packet": 1e6 * timed_total / n, "cprofile_top": top}


def profile_batches(seconds: float = 8.0, sizes=(1, 16, 64)) -> dict:
    """µs per packet of ``Receiver.feed_batch`` on one 250-node body, datagrams cut into batches of each size.

    Batch size 1 is the per-datagram path's cost through ``feed_batch``; ``feed`` is timed too. Best of two.
    """
    from wsnmocap.streaming import Receiver, VirtualClock
    from wsnmocap.streaming.session import warm_up
    from wsnmocap.streaming.transports import Datagram

    body = make_bodies(MAX_NODES_PER_BODY)[0]
    warm_up(body)
    items = _stream(body, seconds)
    n_warm = START_PACKETS * MAX_NODES_PER_BODY
    dgs = [Datagram(b, t, "udp:127.0.0.1:9") for t, b in items]

    def fresh():
        clock = VirtualClock()
        rx = Receiver(body, clock=clock)
        for d in dgs[:n_warm]:
            clock.advance_to(d.arrival_time)
            rx.feed_datagram(d)
        return rx, clock

    out = {}
    rest = dgs[n_warm:]
    for size in ("feed",) + tuple(sizes):
        best = math.inf
        for _ in range(2):
            rx, clock = fresh()
            t = time.perf_counter()
            if size == "feed":
                for d in rest:
                    clock.advance_to(d.arrival_time)
                    rx.feed_datagram(d)
            else:
                for i in range(0, len(rest), size):
                    part = rest[i : i + size]
                    clock.advance_to(part[-1].arrival_time)
                    rx.feed_batch(part)
            best = min(best, time.perf_counter() - t)
        out[f"batch {size}" if size != "feed" else "feed (one by one)"] = 1e6 * best / len(rest)
    return out


def split_by_body(part, n_bodies: int) -> list[list]:
    """A wake-up's ``(time, body, datagram)`` rows as one list of datagrams per body, in arrival order."""
    per_body = [[] for _ in range(n_bodies)]
    for _, b, d in part:
        per_body[b].append(d)
    return per_body


def profile_nodes(n_nodes: int = 2000, seconds: float = 4.0, batch: int = 64, record: bool = True, grouped: bool = True,
                  profiler: "cProfile.Profile | None" = None) -> dict:
    """The in-process figure at ``n_nodes``: CPU µs of this process per packet, as one serve process runs them.

    One receiver per body of at most 250 nodes (as the loopback rows), each
    behind its source pinning and, with ``record``, recording through its
    own recording process (``background="process"``: the HDF5 work is in the
    children, so it is not in this process's CPU time; packing and handing
    over the batches is). The bodies' datagrams, merged in arrival order, are
    cut into runs of ``batch`` and each run is fed per body with
    ``feed_batch`` (a session's wake-up), then ``poll``, and every
    ``status_interval`` (0.25 s) each recorder's ``maybe_flush(slack=0.125)``,
    as the serve sessions' tickers call it, on a virtual clock. With ``grouped`` (the serve process's
    :class:`~wsnmocap.streaming.receiver_group.SharedReceiveLoop`) each run is
    one :meth:`~wsnmocap.streaming.receiver_group.ReceiverGroup.feed` of all
    bodies' datagrams instead. No network; bounded by ``seconds`` of traffic.
    A ``profiler`` (``cProfile.Profile``) is enabled around the measured part only.
    """
    import shutil
    import tempfile

    import dataclasses
    import functools

    from wsnmocap.streaming import Receiver, ServeConfig, VirtualClock
    from wsnmocap.streaming.pinning import SourcePinning
    from wsnmocap.streaming.receiver_group import ReceiverGroup
    from wsnmocap.streaming.recorder import Recorder
    from wsnmocap.streaming.session import warm_up
    from wsnmocap.streaming.transports import Datagram

    bodies = make_bodies(n_nodes)
    warm_up(bodies[0])
    serve = {f.name: f.default for f in dataclasses.fields(ServeConfig)}
    tick, flush_interval = serve["status_interval"], serve["flush_interval"]
    clock = VirtualClock()
    folder = Path(tempfile.mkdtemp(prefix="wsnmocap-rt-inproc-"))
    pins, recs, merged = [], [], []
    try:
        for b, body in enumerate(bodies):
            rx = Receiver(body, clock=clock)
            pins.append(SourcePinning(rx))
            if record:
                # As a serve session makes it (session.Session._add_listeners): snapshots without the latency
                # percentiles, auto flush after two flush intervals.
                recs.append(Recorder(folder / f"body{b}.h5", body, clock=clock, background="process",
                                     flush_interval=flush_interval, auto_flush_after=2 * flush_interval,
                                     statistics=functools.partial(pins[-1].statistics, latency=False)))
                rx.add_listener(recs[-1])
            src = f"udp:127.0.0.1:{40000 + b}"
            merged += [(t, b, Datagram(d, t, src)) for t, d in _stream(body, seconds)]
        merged.sort(key=lambda x: x[0])
        n_warm = START_PACKETS * n_nodes
        packets = len(merged) - n_warm
        group = ReceiverGroup(pins) if grouped else None

        next_tick = [-math.inf]

        def feed(rows):
            for i in range(0, len(rows), batch):
                part = rows[i : i + batch]
                clock.advance_to(part[-1][0])
                per_body = split_by_body(part, len(pins))
                if group is not None:
                    group.feed(per_body)
                    group.poll()
                else:
                    for b, ds in enumerate(per_body):
                        if ds:
                            pins[b].feed_batch(ds)
                            pins[b].poll()
                if clock() >= next_tick[0]:  # the sessions' tickers, started together, as the serve loop calls them
                    next_tick[0] = max(next_tick[0] + tick, clock())
                    for r in recs:
                        r.maybe_flush(slack=tick / 2)

        feed(merged[:n_warm])
        if profiler is not None:
            profiler.enable()
        c0, t0 = time.process_time(), time.perf_counter()
        feed(merged[n_warm:])
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        if profiler is not None:
            profiler.disable()
        for r in recs:
            r.close()
        written = sum(r.packets_logged for r in recs)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {"nodes": n_nodes, "receivers": len(bodies), "grouped": grouped, "record": record, "batch": batch, "packets": packets,
            "cpu_us_per_packet": 1e6 * cpu / packets, "wall_us_per_packet": 1e6 * wall / packets,
            "max_pps_one_core": packets / cpu, "packets_recorded": written, "goal_us_per_packet": 15.0}


# ------------------------------------------------------------------ the per-packet parts, measured
def _best(fn, n=2000, repeat=5) -> float:
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return best


def measure_parts() -> dict:
    """µs per call on one 6-row packet: the receiver's numba joint/pitch kernels against the NumPy
    functions they replace, and ``push_packet`` (its fast path) against the generic path and the
    recovery kernel alone."""
    from wsnmocap import joints as jt
    from wsnmocap.estimators import estimate
    from wsnmocap.hybrid import LossTolerantEstimator
    from wsnmocap.hybrid.kernel import run_recovery
    from wsnmocap.streaming.wire import SensorConfig

    rng = np.random.default_rng(0)
    qp = rng.normal(size=(6, 4))
    qp /= np.linalg.norm(qp, axis=1, keepdims=True)
    qc = rng.normal(size=(6, 4))
    qc /= np.linalg.norm(qc, axis=1, keepdims=True)
    angle, pp, pc = np.empty(6), np.empty(6), np.empty(6)

    def kernels():
        jt.relative_rotation_angle_rows(qp, qc, angle)
        jt.pitch_rows(qp, pp)
        jt.pitch_rows(qc, pc)

    kernels()
    exact = {
        "angle_max_abs_diff": float(np.max(np.abs(angle - jt.relative_rotation_angle(qp, qc)))),
        "pitch_max_abs_diff": float(max(np.max(np.abs(pp - jt.pitch(qp))), np.max(np.abs(pc - jt.pitch(qc))))),
    }
    numpy_joint = _best(lambda: (jt.relative_rotation_angle(qp, qc), jt.pitch(qp), jt.pitch(qc)))
    numba_joint = _best(kernels)
    pitch_only = _best(lambda: jt.pitch(qc))

    sc = SensorConfig()
    raw = np.tile(np.array([60, -30, 10, 120, 40, 980, 2000, 300, -4000], np.int16), (6, 1))
    gyr, acc, mag = sc.to_si(raw)
    est = LossTolerantEstimator()
    est.push_packet(gyr, acc, mag, dt=0.02)
    fast = _best(lambda: est.push_packet(gyr, acc, mag, dt=0.02))
    rec6 = np.ones(6, bool)
    generic = _best(lambda: est.run(gyr, acc, mag, dt=0.02, received=rec6))
    single = _best(lambda: estimate(acc, mag, method="triad"))
    f, s = est.filter, est.settings
    q_s = estimate(acc, mag, method="triad")
    d = np.full(6, 0.02)
    g, a, m = (np.ascontiguousarray(x) for x in (gyr, acc, mag))
    oq, og, ol, om = np.empty((6, 4)), np.empty(6, bool), np.empty(6, np.int64), np.empty(6)
    sv = s.as_vector()
    kernel = _best(lambda: run_recovery(f.kind, est.flags, f._state, f._params, sv, est._carry,
                                        g, a, m, d, rec6, q_s, oq, og, ol, om))
    to_si = _best(lambda: sc.to_si(raw))
    sat = _best(lambda: sc.saturated(raw))
    return {
        "joint_numpy_us": 1e6 * numpy_joint, "joint_numba_us": 1e6 * numba_joint, "pitch_numpy_us": 1e6 * pitch_only,
        "joint_kernel_check": exact,
        "push_packet_us": 1e6 * fast, "run_generic_us": 1e6 * generic, "triad_6_rows_us": 1e6 * single,
        "run_recovery_kernel_us": 1e6 * kernel, "to_si_us": 1e6 * to_si, "saturated_us": 1e6 * sat,
    }


def fast_path_check(seconds: float = 8.0) -> dict:
    """The same stream through the receiver as it is and with ``push_packet``'s fast path declined
    (the generic validating path): time per packet and whether the quaternions are bit-identical."""
    from wsnmocap.hybrid import LossTolerantEstimator
    from wsnmocap.streaming import Receiver, UpdateCollector, VirtualClock
    from wsnmocap.streaming.session import warm_up

    body = make_bodies(MAX_NODES_PER_BODY)[0]
    warm_up(body)
    items = _stream(body, seconds)
    n_warm = START_PACKETS * MAX_NODES_PER_BODY

    def run():
        clock = VirtualClock()
        col = UpdateCollector()
        rx = Receiver(body, clock=clock, listeners=[col])
        for t, b in items[:n_warm]:
            clock.advance_to(t)
            rx.feed(b, t)
        t0 = time.perf_counter()
        for t, b in items[n_warm:]:
            clock.advance_to(t)
            rx.feed(b, t)
        return (time.perf_counter() - t0) / (len(items) - n_warm), col

    lib_t, lib = min((run() for _ in range(2)), key=lambda r: r[0])
    fast = LossTolerantEstimator._push_fast
    LossTolerantEstimator._push_fast = lambda self, *a: None
    try:
        gen_t, gen = min((run() for _ in range(2)), key=lambda r: r[0])
    finally:
        LossTolerantEstimator._push_fast = fast
    same_q = len(lib.segments) == len(gen.segments) and all(
        np.array_equal(a.q, b.q, equal_nan=True) for a, b in zip(lib.segments, gen.segments))
    return {
        "library_us_per_packet": 1e6 * lib_t, "generic_push_us_per_packet": 1e6 * gen_t,
        "library_pps": 1 / lib_t, "generic_push_pps": 1 / gen_t,
        "segment_q_bit_identical": bool(same_q),
    }


# ------------------------------------------------------------------ report
def _table(rows) -> str:
    head = ("nodes", "record", "rx", "grouped", "offered/s", "processed/s", "kernel drop", "queue drop", "rx CPU", "arr→pub p50 ms",
            "p99 ms", "max ms", "sent→pub p50 ms", "p99 ms", "sender late p99 ms", "goal met")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        ok = r["kernel_dropped"] == 0 and r["queue_dropped"] == 0 and r["lat_p99_ms"] < 5.0 and r["e2e_p99_ms"] < 5.0
        lines.append("| " + " | ".join([
            str(r["nodes"]), "yes" if r.get("record") else "no", str(r["receivers"]), "yes" if r.get("grouped") else "no",
            f"{r['offered_pps']:.0f}", f"{r['processed_pps']:.0f}",
            f"{r['kernel_dropped']} ({100 * r['kernel_dropped'] / max(r['sent'], 1):.1f}%)", str(r["queue_dropped"]),
            f"{100 * r['receiver_cpu']:.0f}%", f"{r['lat_p50_ms']:.2f}", f"{r['lat_p99_ms']:.2f}", f"{r['lat_max_ms']:.1f}",
            f"{r['e2e_p50_ms']:.2f}", f"{r['e2e_p99_ms']:.1f}", f"{r['sender_late_p99_ms']:.2f}", "yes" if ok else "no",
        ]) + " |")
    return "\n".join(lines)


def _spread(rows) -> dict:
    """Median and range over runs of the figures a single run gets wrong (tails and drops)."""
    out = {"nodes": rows[0]["nodes"], "runs": len(rows)}
    for k in ("lat_p99_ms", "lat_p99_sent_on_time_ms", "e2e_p99_ms", "sender_late_p99_ms", "sent_late_share", "kernel_dropped",
              "queue_dropped", "receiver_cpu", "load_average"):
        v = np.array([r[k] for r in rows], dtype=np.float64)
        out[k] = {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "runs": v.tolist()}
    return out


def _spread_text(sp: dict) -> str:
    f = (lambda k, d=1: f"median {sp[k]['median']:.{d}f} (range {sp[k]['min']:.{d}f}–{sp[k]['max']:.{d}f})")
    return (f"arrival→published p99 {f('lat_p99_ms')} ms, of the packets sent on time {f('lat_p99_sent_on_time_ms')} ms; "
            f"sent→published p99 {f('e2e_p99_ms')} ms; "
            f"sender late p99 {f('sender_late_p99_ms')} ms; kernel dropped {f('kernel_dropped', 0)}; "
            f"queue dropped {f('queue_dropped', 0)}; load {f('load_average', 2)}")


def _print_trace(t: dict) -> None:
    fd, late, pr = t["feeds"], t["late"], t["probe_lateness_ms"]
    print(f"    trace: probe (5 ms) late p99 {pr['p99']:.1f} ms max {pr['max']:.1f} ms; {fd['count']} feeds of "
          f"p50 {fd['datagrams_p50']:.0f} / p99 {fd['datagrams_p99']:.0f} / max {fd['datagrams_max']:.0f} datagrams, "
          f"wall p50 {fd['wall_ms_p50']:.2f} / p99 {fd['wall_ms_p99']:.1f} / max {fd['wall_ms_max']:.1f} ms")
    print(f"    packets over {late['over_ms']:g} ms: {late['packets']} ({100 * late['share']:.2f}%); their wait spent in "
          + ", ".join(f"{k} {100 * v:.0f}%" for k, v in list(late["wait_share_by_callback"].items())[:5]))
    for name, c in list(t["callbacks"].items())[:6]:
        print(f"    callback {name}: {c['count']} runs, {c['wall_s']:.2f} s wall, {c['cpu_s']:.2f} s CPU, max {c['max_ms']:.1f} ms")
    print("    collections: " + ", ".join(f"{g} {c['count']} (max {c['max_ms']:.1f} ms, total {c['total_ms']:.0f} ms)"
                                          for g, c in t["collections"].items()))
    kinds = t["stalls_over_10ms"]["kinds"]
    print(f"    stalls over 10 ms (sampled): {t['stalls_over_10ms']['traced']} {kinds}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--nodes", default="20,200,2000", help="comma-separated node counts")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of traffic per node count")
    ap.add_argument("--warmup", type=float, default=2.0, help="seconds left out of the measurement")
    ap.add_argument("--no-profile", action="store_true", help="skip the in-process profile")
    ap.add_argument("--no-record", action="store_true", help="leave recording out of the loopback rows (default: every row records)")
    ap.add_argument("--runs", type=int, default=1, help="loopback runs per node count (fresh processes each); "
                    "prints each run's p99 and the median and range over the runs")
    ap.add_argument("--trace", action="store_true", help="trace the receiver's event loop over the measured window "
                    "(stall tracer, every callback timed, late packets attributed to the callbacks that ran meanwhile)")
    ap.add_argument("--trace-out", type=Path, default=None, metavar="DIR",
                    help="--trace, and save each run's raw trace rows to DIR/trace-<nodes>-run<k>.npz")
    ap.add_argument("--feed-interval", type=float, default=0.0, metavar="MS",
                    help="the shared receive task starts its feeds at least MS ms apart (default 0: at every wake-up)")
    ap.add_argument("--separate", action="store_true",
                    help="each session runs its own receive task (default: the sessions share one, SharedReceiveLoop)")
    args = ap.parse_args(argv)
    counts = [int(x) for x in args.nodes.split(",") if x.strip()]
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    if not 0 <= args.feed_interval < 50:
        ap.error("--feed-interval must be in [0, 50) ms (the shared task's poll interval)")
    load0 = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}, load average {load0[0]:.2f} "
          "(other processes compete for the cores; numbers scale with what is left)")
    rows, spread, failed = [], [], []
    for n in counts:
        print(f"loopback: {n} nodes ({n * RATE / P:.0f} packets/s) for {args.seconds:g} s, {args.runs} run(s) ...", flush=True)
        mine = []
        for k in range(args.runs):
            try:
                r = run_loopback(n, args.seconds, args.warmup, record=not args.no_record, grouped=not args.separate,
                                 trace=args.trace or args.trace_out is not None,
                                 raw_trace=None if args.trace_out is None else args.trace_out / f"trace-{n}-run{k + 1}.npz",
                                 feed_interval=1e-3 * args.feed_interval)
            except RuntimeError as exc:  # one run that did not report (e.g. starved) does not end the others
                print(f"  run {k + 1}: FAILED: {exc}", flush=True)
                failed.append({"nodes": n, "run": k + 1, "error": str(exc)})
                continue
            r["run"] = k + 1
            r["feed_interval_ms"] = args.feed_interval
            mine.append(r)
            print(f"  run {k + 1}: processed {r['processed_pps']:.0f}/s, kernel dropped {r['kernel_dropped']}, queue dropped "
                  f"{r['queue_dropped']}, arrival→published p50 {r['lat_p50_ms']:.2f} ms p99 {r['lat_p99_ms']:.2f} ms, "
                  f"(sent on time: {r['lat_p99_sent_on_time_ms']:.2f} ms; {100 * r['sent_late_share']:.1f}% sent over "
                  f"{1e3 * SENT_LATE_S:g} ms late), "
                  f"sent→published p99 {r['e2e_p99_ms']:.1f} ms, sender late p99 {r['sender_late_p99_ms']:.2f} ms, "
                  f"receiver CPU {100 * r['receiver_cpu']:.0f}%, recording processes {100 * r.get('recording_cpu', 0):.0f}% "
                  f"({r.get('recording_dropped_datagrams', 0)} datagrams not recorded), "
                  f"{r['datagrams_per_read']:.1f} datagrams/read, "
                  f"load {r['load_average']:.2f}", flush=True)
            if r["trace"] is not None:
                _print_trace(r["trace"])
        rows += mine
        if not mine:
            continue
        spread.append(_spread(mine))
        if args.runs > 1:
            print(f"  {n} nodes over {args.runs} runs: {_spread_text(spread[-1])}", flush=True)
    print()
    print(_table(rows))
    out = {"loopback": rows, "loopback_spread": spread, "runs": args.runs, "failed_runs": failed}
    if not args.no_profile:
        out["profile"] = {}
        for loss in ("none", "ge:p=0.028,r=0.25"):
            print(f"\nin-process feed path, one 250-node body (arms), loss {loss}:")
            prof = profile_feed(loss=loss)
            out["profile"][loss] = prof
            print(f"  {prof['us_per_packet']:.1f} µs/packet → {prof['max_pps_one_core']:.0f} packets/s on one core "
                  f"(with stage timers: {prof['timed_us_per_packet']:.1f} µs/packet)")
            for k, v in prof["stages"].items():
                print(f"  {k:40s} {v['us_per_packet']:7.1f} µs  {100 * v['share']:5.1f}%")
            print("\n" + prof["cprofile_top"])
        # Back to back in one process: the receivers grouped (the serve loop's default) and fed one by one.
        inproc = [profile_nodes(n, record=not args.no_record, grouped=g) for n, g in ((250, True), (2000, True), (2000, False))]
        out["in_process"] = inproc
        print("\nin-process figure (CPU of this process per packet; 64-datagram wake-ups, recording in child processes):")
        for r in inproc:
            how = "one ReceiverGroup.feed per wake-up" if r["grouped"] else "feed_batch per receiver"
            print(f"  {r['nodes']:5d} nodes ({r['receivers']} receivers, {how}): {r['cpu_us_per_packet']:.1f} µs/packet CPU, "
                  f"{r['wall_us_per_packet']:.1f} µs wall → {r['max_pps_one_core']:.0f} packets/s on one core "
                  f"(goal ≤ {r['goal_us_per_packet']:g} µs at 2,000 nodes)", flush=True)
        batches = profile_batches()
        out["feed_batch_us_per_packet"] = batches
        print("\nReceiver.feed_batch, one 250-node body, µs per packet by batch size:")
        for k, v in batches.items():
            print(f"  {k:28s} {v:7.1f}")
        parts = measure_parts()
        out["parts"] = parts
        print("\nper-packet parts (µs per call, 6-row packet):")
        for k, v in parts.items():
            print(f"  {k:28s} {v if isinstance(v, dict) else round(v, 2)}")
        check = fast_path_check()
        out["fast_path_check"] = check
        print("\npush_packet fast path against the generic path, same stream through the receiver:")
        for k, v in check.items():
            print(f"  {k:32s} {round(v, 2) if isinstance(v, float) else v}")
    out["load_average"] = {"start": load0[0], "end": os.getloadavg()[0]}
    print(f"\nload average at the end: {out['load_average']['end']:.2f}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2, default=float))
    print(f"\nwritten: {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
