"""The recording process's CPU per packet: one 250-node session's 1 s batches written by ``BatchWriter``.

Not a test. ``.venv/bin/python benchmarks/record_cpu.py [--seconds 24] [--rounds 4] [--profile]``.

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
    blobs = [pickle.dumps(b, protocol=pickle.HIGHEST_PROTOCOL) for b in keep.batches]
    path.write_bytes(pickle.dumps({"spec": spec, "blobs": blobs}, protocol=pickle.HIGHEST_PROTOCOL))


class _Pickle(_Keep):
    """A recorder's writer that pickles what it is handed, as the recording process's queue does, and keeps the size."""

    def submit(self, batch) -> bool:
        from multiprocessing.reduction import ForkingPickler

        self.batches.append(len(ForkingPickler.dumps(batch)))
        return True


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


def _run_in(src: Path, captured_path: Path, write_every: int, session: bool = False) -> dict:
    """One round in a fresh interpreter importing ``src`` (the package of a commit)."""
    call = (f"_one_session_round(Path({str(captured_path)!r}))" if session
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
    args = ap.parse_args(argv)
    repo = HERE.parent
    kind = f"session-{args.wakeup}-" if args.session else ""
    captured = args.captured or Path(tempfile.gettempdir()) / f"wsnmocap-record-cpu-{kind}{args.seconds:g}s.pickle"
    if not captured.exists():
        (capture_calls(args.seconds, args.wakeup, captured) if args.session else capture(args.seconds, captured))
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
                r = _run_in(src, captured, args.write_every, args.session)
                r["load"] = os.getloadavg()[0]
                results[name].append(r)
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
