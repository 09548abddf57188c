"""The recording process's CPU per packet: one 250-node session's 1 s batches written by ``BatchWriter``.

Not a test. ``.venv/bin/python benchmarks/record_cpu.py [--seconds 24] [--rounds 4] [--profile] [--session | --ticks]``.

A 250-node body of the loopback benchmark (:mod:`realtime`: arms at 50 Hz,
6 samples per packet, 2,083 packets/s, no loss) is fed through source pinning
to a receiver on a virtual clock, in wake-ups of 64 datagrams, with a
:class:`~wsnmocap.streaming.recorder.Recorder` whose writer only keeps the
batches it is handed (one a second, as the session's flush timer hands them).
Those batches are pickled once (what the recording process is sent) and then,
in this one process, unpickled and written as the recording process writes
them: held ``WRITE_EVERY`` s, merged, written by a
:class:`~wsnmocap.streaming.record_writer.BatchWriter` into a fresh file, and
closed. Reported: CPU seconds (``time.process_time``) per packet of that
child's work, in rounds alternating ``--base`` (a git commit's ``src``,
imported from a temporary worktree in a fresh interpreter) and this tree (or
``--new``, another commit) when ``--base`` is given, with the load average at each round; "after the first
write" leaves out the file's creation and its first write (the tables made). ``--profile``
prints a cProfile top list of one round.

``--session`` measures the other side instead, the session process's share: the recorder's listener calls of a
250-node body (wake-ups of ``--wakeup`` datagrams, 8 being one body's share of the 64-datagram wake-ups of 2,000
nodes) are captured once, then replayed into a fresh recorder whose writer pickles what it is handed as the
recording process's queue does (``multiprocessing.reduction.ForkingPickler``): CPU µs per packet of the listener
calls, the flushes and the pickling, in rounds alternating ``--base`` and this tree as above.

``--ticks`` measures what the recorders put on the session's event loop per event, at ``--nodes`` (2,000: eight
250-node bodies): every body's listener calls are captured once per 64-datagram ``ReceiverGroup.feed`` (one
wake-up of the shared receive loop), then replayed into one fresh recorder per body (writer: :class:`_Pickle`,
pickling in the event), and every 0.25 s each recorder's ``maybe_flush(slack=0.125)`` is called, in one event, as
the sessions' tickers (started together) call them. Printed per round: the loop thread's CPU per wake-up (p50,
p99, p99.9, max), the wake-ups carrying a pack or a flush (how many packs at most in one, their median and max),
the ticks that flushed (how many flushes each, and the pack / merge / pickle split), events over 2 ms a second, and
µs/packet in all. ``--base`` / ``--new`` alternate commits as above. Not a latency figure: it shows what one event
carries (the p99 of the loopback is what those events do to the packets behind them).

At 2,000 nodes (16,667 packets/s) ``x`` µs/packet is ``x / 60`` of a core.
"""

from __future__ import annotations

import argparse
import cProfile
import inspect
import io
import os
import pickle
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


class _Keep:
    """A recorder's writer that keeps what it is handed (the interface of the record_writer writers)."""

    pending = 0
    error = None

    def __init__(self):
        self.batches = []

    def submit(self, batch) -> bool:
        self.batches.append(batch)
        return True

    def wait(self, timeout=None) -> bool:
        return True

    def close(self, statistics=None, timeout=30.0) -> None:
        pass

    def counts(self) -> dict:
        return {k: 0 for k in ("flushed_datagrams", "packets_logged", "shed_datagrams", "unmatched_updates",
                               "write_errors", "dropped_batches", "dropped_datagrams")} | {"error": None}


def capture(seconds: float, path: Path) -> None:
    """Pickle to ``path`` the 1 s batches a 250-node session's recorder hands its writer, and the recorder's spec."""
    from realtime import START_PACKETS, _stream, make_bodies
    from wsnmocap.streaming import Receiver, VirtualClock
    from wsnmocap.streaming.pinning import SourcePinning
    from wsnmocap.streaming.receiver_group import ReceiverGroup
    from wsnmocap.streaming.recorder import Recorder
    from wsnmocap.streaming.transports import Datagram

    body = make_bodies(250)[0]
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    pin = SourcePinning(rx)
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp) / "spec.h5", body, clock=clock, statistics=pin.statistics)
        keep = _Keep()
        rec.close()
        rec._closed, rec._writing = False, keep
        keep.batches.clear()
        rx.add_listener(rec)
        group = ReceiverGroup([pin])
        rows = [Datagram(d, t, "udp:127.0.0.1:40000") for t, d in _stream(body, seconds)]
        for i in range(0, len(rows), 64):
            part = rows[i : i + 64]
            clock.advance_to(part[-1].arrival_time)
            group.feed([part])
            group.poll()
            rec.maybe_flush()
        rec.flush(wait=False)
        spec = {"nodes": [(str(n.node_id), n.segment, rec._sensor_config(n)) for n in body.nodes],
                "node_configs": rec._nodes, "metadata": rec._metadata(None), "hold_horizon": rec.hold_horizon,
                "warm_packets": START_PACKETS * 250}
    from wsnmocap.streaming.record_batch import merge

    # One batch per flush, as the recording process writes it (since session 12 a flush hands over its pieces).
    batches = [merge(b) if isinstance(b, list) else b for b in keep.batches]
    blobs = [pickle.dumps(b, protocol=pickle.HIGHEST_PROTOCOL) for b in batches]
    path.write_bytes(pickle.dumps({"spec": spec, "blobs": blobs}, protocol=pickle.HIGHEST_PROTOCOL))


class _Pickle(_Keep):
    """A recorder's writer that pickles what it is handed, as the recording process's queue does, and keeps the size."""

    def submit(self, batch) -> bool:
        from multiprocessing.reduction import ForkingPickler

        c0 = time.thread_time_ns()
        self.batches.append(len(ForkingPickler.dumps(batch)))
        if self.clock_ns is not None:
            self.clock_ns[0] += time.thread_time_ns() - c0
        return True

    clock_ns = None  # (--ticks) a one-item list the pickling's CPU ns are added to


class _Calls:
    """A listener keeping the recorder's calls (method name, argument), in order."""

    def __init__(self):
        self.calls = []

    def on_datagram_batch(self, datagrams) -> None:
        self.calls.append(("on_datagram_batch", list(datagrams)))

    def on_segment_batch(self, batch) -> None:
        self.calls.append(("on_segment_batch", batch))

    def on_joint_batch(self, batch) -> None:
        self.calls.append(("on_joint_batch", batch))


def capture_calls(seconds: float, wakeup: int, path: Path) -> None:
    """Pickle to ``path`` a 250-node body's listener calls (wake-ups of ``wakeup`` datagrams), with their clock times."""
    from realtime import START_PACKETS, _stream, make_bodies
    from wsnmocap.streaming import Receiver, VirtualClock
    from wsnmocap.streaming.pinning import SourcePinning
    from wsnmocap.streaming.transports import Datagram

    body = make_bodies(250)[0]
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    pin = SourcePinning(rx)
    calls = _Calls()
    rx.add_listener(calls)
    rows = [Datagram(d, t, "udp:127.0.0.1:40000") for t, d in _stream(body, seconds)]
    warm = START_PACKETS * 250
    timed = []
    for i in range(0, len(rows), wakeup):
        part = rows[i : i + wakeup]
        clock.advance_to(part[-1].arrival_time)
        n0 = len(calls.calls)
        pin.feed_batch(part)
        pin.poll()
        if i >= warm:
            timed.append((part[-1].arrival_time, calls.calls[n0:]))
    path.write_bytes(pickle.dumps({"body": body, "wakeups": timed, "packets": len(rows) - warm},
                                  protocol=pickle.HIGHEST_PROTOCOL))


def replay_calls(captured: dict, folder: Path, profiler=None) -> dict:
    """Replay the captured calls into a fresh recorder (writer: :class:`_Pickle`); CPU µs per packet."""
    import functools
    import operator

    from wsnmocap.streaming.recorder import Recorder

    # The session's clock is time.monotonic, a builtin: so is this one (a Python clock would be timed too).
    now = [captured["wakeups"][0][0]]
    clock = functools.partial(operator.getitem, now, 0)
    rec = Recorder(folder / f"s-{time.monotonic_ns()}.h5", captured["body"], clock=clock)
    rec.close()
    writer = _Pickle()
    rec._closed, rec._writing = False, writer
    rec._last_flush = clock()
    rec._auto_flush_at = rec._last_flush + rec.auto_flush_after  # (since s11; an older recorder ignores it)
    if profiler is not None:
        profiler.enable()
    c0 = time.process_time()
    for t, calls in captured["wakeups"]:
        now[0] = t
        for name, arg in calls:
            getattr(rec, name)(arg)
        rec.maybe_flush()
    rec.flush(wait=False)
    cpu = time.process_time() - c0
    if profiler is not None:
        profiler.disable()
    return {"packets": captured["packets"], "cpu_us_per_packet": 1e6 * cpu / captured["packets"],
            "flushes": len(writer.batches), "pickled_bytes": sum(writer.batches)}


def _one_session_round(captured_path: Path, profile: bool = False) -> dict:
    captured = pickle.loads(captured_path.read_bytes())
    with tempfile.TemporaryDirectory() as tmp:
        replay_calls(captured, Path(tmp))  # warm
        prof = cProfile.Profile() if profile else None
        out = replay_calls(captured, Path(tmp), prof)
        if prof is not None:
            s = io.StringIO()
            pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(25)
            out["profile"] = s.getvalue()
    return out


def capture_ticks(seconds: float, n_nodes: int, wakeup: int, path: Path) -> None:
    """Pickle to ``path`` every body's listener calls at ``n_nodes`` (one group feed per ``wakeup`` datagrams), per wake-up."""
    from realtime import START_PACKETS, _stream, make_bodies, split_by_body
    from wsnmocap.streaming import Receiver, VirtualClock
    from wsnmocap.streaming.pinning import SourcePinning
    from wsnmocap.streaming.receiver_group import ReceiverGroup
    from wsnmocap.streaming.transports import Datagram

    bodies = make_bodies(n_nodes)
    clock = VirtualClock()
    pins, calls, merged = [], [], []
    for b, body in enumerate(bodies):
        rx = Receiver(body, clock=clock)
        pins.append(SourcePinning(rx))
        calls.append(_Calls())
        rx.add_listener(calls[-1])
        src = f"udp:127.0.0.1:{40000 + b}"
        merged += [(t, b, Datagram(d, t, src)) for t, d in _stream(body, seconds)]
    merged.sort(key=lambda x: x[0])
    group = ReceiverGroup(pins)
    warm = START_PACKETS * n_nodes
    timed = []
    for i in range(0, len(merged), wakeup):
        part = merged[i : i + wakeup]
        clock.advance_to(part[-1][0])
        n0 = [len(c.calls) for c in calls]
        group.feed(split_by_body(part, len(pins)))
        group.poll()
        if i >= warm:
            timed.append((part[-1][0], [c.calls[k:] for c, k in zip(calls, n0)]))
    path.write_bytes(pickle.dumps({"bodies": bodies, "wakeups": timed, "packets": len(merged) - warm},
                                  protocol=pickle.HIGHEST_PROTOCOL))


def replay_ticks(captured: dict, folder: Path, tick: float = 0.25, slack: float = 0.125, auto: float = 2.0) -> dict:
    """Replay every body's calls into its own fresh recorder; CPU of the recorders' work per event on the loop.

    An event is one wake-up's listener calls of all bodies, or one status tick (every ``tick`` s, each session's
    ``maybe_flush(slack=...)`` as the serve loop's ticker calls it; the sessions' tickers start together, so one
    tick's flushes run back to back). The writer pickles what it is handed (:class:`_Pickle`), in the event.
    Times are the loop thread's CPU (``time.thread_time_ns``): preemption by other processes is not in them.
    """
    import functools
    import gc
    import operator

    import numpy as np

    from wsnmocap.streaming import recorder as recmod
    from wsnmocap.streaming.recorder import Recorder

    now = [captured["wakeups"][0][0]]
    clock = functools.partial(operator.getitem, now, 0)
    # All open before any is closed, as a serve process's sessions hold them: a recorder's phase is its slot among
    # the open recorders (closed at once, each would take slot 0 and all would pack and flush in the same events).
    recs = [Recorder(folder / f"t{b}-{time.monotonic_ns()}.h5", body, clock=clock)
            for b, body in enumerate(captured["bodies"])]
    for rec in recs:
        rec.close()
        rec._closed, rec._writing = False, _Pickle()
        rec.auto_flush_after = auto  # what a serve session sets (2 flush intervals)
        rec._last_flush = clock()
        rec._auto_flush_at = rec._last_flush + auto  # (since s11; an older recorder ignores it)
    packs = [0, 0]  # pack() calls and their CPU ns in the current event
    real_pack = recmod.pack

    def timed_pack(batch):
        c0 = time.thread_time_ns()
        out = real_pack(batch)
        packs[0] += 1
        packs[1] += time.thread_time_ns() - c0
        return out

    merges = [0]  # merge() CPU ns in the current event (a recorder before session 12 merged on the loop)
    real_merge = getattr(recmod, "merge", None)

    def timed_merge(parts):
        c0 = time.thread_time_ns()
        out = real_merge(parts)
        merges[0] += time.thread_time_ns() - c0
        return out

    recmod.pack = timed_pack
    if real_merge is not None:
        recmod.merge = timed_merge
    pickles = [0]
    for rec in recs:
        rec._writing.clock_ns = pickles
    gc.collect()
    gc.freeze()  # as the session does once datagrams flow
    wake, wake_packs, wake_pack_ns, wake_flushes, ticks, tick_flushes, tick_split = [], [], [], [], [], [], []
    next_tick = now[0] + tick
    try:
        for t, per_body in captured["wakeups"]:
            now[0] = t
            packs[:] = [0, 0]
            f0 = sum(r.flushes for r in recs)
            c0 = time.thread_time_ns()
            for rec, calls in zip(recs, per_body):
                for name, arg in calls:
                    getattr(rec, name)(arg)
            wake.append(time.thread_time_ns() - c0)
            wake_flushes.append(sum(r.flushes for r in recs) - f0)
            wake_packs.append(packs[0])
            wake_pack_ns.append(packs[1])
            if t >= next_tick:
                next_tick += tick
                f0 = sum(r.flushes for r in recs)
                packs[:], merges[0], pickles[0] = [0, 0], 0, 0
                c0 = time.thread_time_ns()
                for rec in recs:
                    rec.maybe_flush(slack=slack)
                ticks.append(time.thread_time_ns() - c0)
                tick_flushes.append(sum(r.flushes for r in recs) - f0)
                if tick_flushes[-1]:
                    tick_split.append((packs[1], merges[0], pickles[0]))
    finally:
        recmod.pack = real_pack
        if real_merge is not None:
            recmod.merge = real_merge
        gc.unfreeze()
    wake, wake_packs, wake_flushes, ticks, tick_flushes = map(np.asarray, (wake, wake_packs, wake_flushes, ticks,
                                                                          tick_flushes))
    seconds = captured["wakeups"][-1][0] - captured["wakeups"][0][0]

    def q(a, p):
        return float(np.percentile(a, p)) / 1e3 if a.size else 0.0

    flush_ticks = ticks[tick_flushes > 0]
    packed = wake[(wake_packs > 0) & (wake_flushes == 0)]
    flushed = wake[wake_flushes > 0]
    return {
        "packets": captured["packets"], "seconds": seconds, "wakeups": int(wake.size),
        "cpu_us_per_packet": (wake.sum() + ticks.sum()) / 1e3 / captured["packets"],
        "wake_us": {"p50": q(wake, 50), "p99": q(wake, 99), "p99.9": q(wake, 99.9), "max": q(wake, 100)},
        "wakeups_with_pack": int(packed.size), "packs": int(wake_packs.sum()),
        "packs_per_wakeup_max": int(wake_packs.max(initial=0)),
        "wake_with_pack_us": {"p50": q(packed, 50), "max": q(packed, 100)},
        "pack_us_in_wakeups_max": float(max(wake_pack_ns, default=0)) / 1e3,
        "wakeups_with_flush": int(flushed.size), "flushes_per_wakeup_max": int(wake_flushes.max(initial=0)),
        "wake_with_flush_us": {"p50": q(flushed, 50), "max": q(flushed, 100)},
        "flush_ticks": int(flush_ticks.size),
        "flushes_per_flush_tick": float(tick_flushes[tick_flushes > 0].mean()) if flush_ticks.size else 0.0,
        "flush_tick_us": {"p50": q(flush_ticks, 50), "max": q(flush_ticks, 100)},
        "flush_tick_split_us_median": dict(zip(("pack", "merge", "pickle"),
                                               (np.median(np.asarray(tick_split), axis=0) / 1e3).tolist()
                                               if tick_split else [0.0] * 3)),
        "wake_over_1ms": int((wake > 1e6).sum()), "wake_over_2ms": int((wake > 2e6).sum()),
        "events_over_2ms_per_s": float(((wake > 2e6).sum() + (ticks > 2e6).sum()) / seconds),
    }


def _one_ticks_round(captured_path: Path) -> dict:
    captured = pickle.loads(captured_path.read_bytes())
    with tempfile.TemporaryDirectory() as tmp:
        return replay_ticks(captured, Path(tmp))


def write_all(captured: dict, folder: Path, write_every: int, profiler=None) -> dict:
    """Unpickle and write the captured batches as the recording process does; CPU and wall of it, per packet."""
    from wsnmocap.io.recording import RecordingWriter
    from wsnmocap.streaming import record_process
    from wsnmocap.streaming.record_batch import merge
    from wsnmocap.streaming.record_writer import BatchWriter, InlineWriter
    from wsnmocap.streaming.recorder import _fit_statistics

    spec, blobs = captured["spec"], captured["blobs"]
    path = folder / f"rec-{time.monotonic_ns()}.h5"
    if profiler is not None:
        profiler.enable()
    c0, t0 = time.process_time(), time.perf_counter()
    writer = RecordingWriter(path, spec["metadata"], flush_interval=1e12)
    for nid, segment, config in spec["nodes"]:
        writer.add_node(nid, segment, config)
    extra = {"samples_per_packet": 6} if "samples_per_packet" in inspect.signature(BatchWriter).parameters else {}
    bw = BatchWriter(writer, spec["node_configs"], fit_statistics=_fit_statistics, hold_horizon=spec["hold_horizon"], **extra)
    writing = InlineWriter(bw)
    held, packets = [], 0
    write_held = getattr(record_process, "_write_held", None)
    c_first = None  # CPU up to the end of the first write (the file and its tables made): left out of "steady"
    steady_packets = 0
    for blob in blobs:
        batch = pickle.loads(blob)
        packets += len(batch.seg_node)
        if c_first is not None:
            steady_packets += len(batch.seg_node)
        held.append(batch)
        if len(held) >= write_every:
            if write_held is not None:
                write_held(writing, held, _NullBox())
            else:
                writing.submit(merge(held))
                held.clear()
            if c_first is None:
                c_first = time.process_time()
    if held:
        writing.submit(merge(held))
    writing.close({"done": True})
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    steady = time.process_time() - (c_first or c0)
    if profiler is not None:
        profiler.disable()
    size = path.stat().st_size
    path.unlink()
    counts = writing.counts()
    assert counts["error"] is None, counts["error"]
    return {"packets": packets, "cpu_us_per_packet": 1e6 * cpu / packets,
            "steady_cpu_us_per_packet": 1e6 * steady / max(steady_packets, 1), "wall_us_per_packet": 1e6 * wall / packets,
            "packets_logged": counts["packets_logged"], "unmatched": counts["unmatched_updates"], "file_bytes": size}


class _NullBox:
    def put(self, item) -> None:
        pass


def _one_round(captured_path: Path, write_every: int, profile: bool) -> dict:
    captured = pickle.loads(captured_path.read_bytes())
    prof = cProfile.Profile() if profile else None
    with tempfile.TemporaryDirectory() as tmp:
        write_all(captured, Path(tmp), write_every)  # warm: imports, h5py's first file
        out = write_all(captured, Path(tmp), write_every, prof)
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(30)
        out["profile"] = s.getvalue()
    return out


def _run_in(src: Path, captured_path: Path, write_every: int, session: bool = False, ticks: bool = False) -> dict:
    """One round in a fresh interpreter importing ``src`` (the package of a commit)."""
    call = (f"_one_ticks_round(Path({str(captured_path)!r}))" if ticks
            else f"_one_session_round(Path({str(captured_path)!r}))" if session
            else f"_one_round(Path({str(captured_path)!r}), {write_every}, False)")
    code = (f"import sys, json; sys.path[:0] = [{str(src)!r}, {str(HERE)!r}]; import record_cpu; "
            f"from pathlib import Path; r = record_cpu.{call}; print(json.dumps(r))")
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return __import__("json").loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=24.0, help="seconds of 250-node traffic captured")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--write-every", type=int, default=4, help="batches (s) held and written at once")
    ap.add_argument("--base", help="a git commit to alternate with (its src from a temporary worktree)")
    ap.add_argument("--new", help="a git commit to measure instead of this tree (from a temporary worktree too)")
    ap.add_argument("--captured", type=Path, help="reuse (or write) the captured batches here")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--session", action="store_true", help="the session process's share (module docstring)")
    ap.add_argument("--wakeup", type=int, default=8, help="--session: datagrams per wake-up of the body")
    ap.add_argument("--ticks", action="store_true",
                    help="the recorders' work per event on the loop at --nodes (module docstring)")
    ap.add_argument("--nodes", type=int, default=2000, help="--ticks: nodes (bodies of 250)")
    args = ap.parse_args(argv)
    repo = HERE.parent
    kind = (f"ticks-{args.nodes}-" if args.ticks else f"session-{args.wakeup}-" if args.session else "")
    captured = args.captured or Path(tempfile.gettempdir()) / f"wsnmocap-record-cpu-{kind}{args.seconds:g}s.pickle"
    if not captured.exists():
        if args.ticks:
            capture_ticks(args.seconds, args.nodes, 64, captured)
        elif args.session:
            capture_calls(args.seconds, args.wakeup, captured)
        else:
            capture(args.seconds, captured)
    if args.profile:
        r = _one_session_round(captured, True) if args.session else _one_round(captured, args.write_every, True)
        print(r.pop("profile"))
        print(r)
        return 0
    variants, made = [], []
    for commit in (args.base, args.new):
        if commit:
            made.append(Path(tempfile.mkdtemp(prefix="wsnmocap-record-ab-")))
            subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(made[-1]), commit], check=True,
                           capture_output=True)
            variants.append((commit, made[-1] / "src"))
    if not args.new:
        variants.append(("this tree", repo / "src"))
    try:
        results = {name: [] for name, _ in variants}
        for k in range(args.rounds):
            for name, src in (variants if k % 2 == 0 else variants[::-1]):
                r = _run_in(src, captured, args.write_every, args.session, args.ticks)
                r["load"] = os.getloadavg()[0]
                results[name].append(r)
                if args.ticks:
                    w, ft = r["wake_us"], r["flush_tick_us"]
                    print(f"round {k} {name:>12}: wake-up us p50 {w['p50']:.0f} p99 {w['p99']:.0f} p99.9 {w['p99.9']:.0f} "
                          f"max {w['max']:.0f}; {r['wakeups_with_pack']} wake-ups with a pack (up to "
                          f"{r['packs_per_wakeup_max']} packs, median {r['wake_with_pack_us']['p50']:.0f} us, max "
                          f"{r['wake_with_pack_us']['max']:.0f}); {r['wakeups_with_flush']} with a flush (up to "
                          f"{r['flushes_per_wakeup_max']}, median {r['wake_with_flush_us']['p50']:.0f} us, max "
                          f"{r['wake_with_flush_us']['max']:.0f}); {r['flush_ticks']} flush ticks "
                          f"({r['flushes_per_flush_tick']:.1f} flushes each) median {ft['p50']:.0f} max {ft['max']:.0f} us "
                          f"(pack/merge/pickle {'/'.join(f'{v:.0f}' for v in r['flush_tick_split_us_median'].values())}); "
                          f"events > 2 ms {r['events_over_2ms_per_s']:.2f}/s; {r['cpu_us_per_packet']:.2f} us/packet; "
                          f"load {r['load']:.2f}", flush=True)
                    continue
                if args.session:
                    print(f"round {k} {name:>12}: {r['cpu_us_per_packet']:6.2f} us/packet CPU in the session, "
                          f"{r['flushes']} flushes, {r['pickled_bytes'] / 1e6:.1f} MB pickled, load {r['load']:.2f}", flush=True)
                    continue
                print(f"round {k} {name:>12}: {r['cpu_us_per_packet']:6.1f} us/packet CPU (after the first write "
                      f"{r['steady_cpu_us_per_packet']:5.1f}), {r['wall_us_per_packet']:6.1f} wall, "
                      f"{r['packets_logged']} of {r['packets']} logged, {r['file_bytes'] / 1e6:.1f} MB, load {r['load']:.2f}",
                      flush=True)
        for name, rs in results.items():
            for key, what in (("cpu_us_per_packet", "all"), ("steady_cpu_us_per_packet", "after the first write")):
                if key not in rs[0]:
                    continue
                v = sorted(r[key] for r in rs)
                print(f"{name:>12}: CPU us/packet ({what}) median {v[len(v) // 2]:.1f} (range {v[0]:.1f}-{v[-1]:.1f})")
    finally:
        for folder in made:
            subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(folder)], capture_output=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
