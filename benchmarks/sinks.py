"""Sinks benchmark: CPU each receiver listener costs the receiving process per packet, per-packet vs per-batch calls.

Not a test. ``.venv/bin/python benchmarks/sinks.py [--nodes 2000] [--seconds 3] [--batch 64]``.

The stream is what ``benchmarks/realtime.py`` sends: ``--nodes`` nodes at 50 Hz, 6 samples per packet, in
bodies of at most 250 nodes (arms: humerus/forearm pairs with an elbow joint), one receiver (session) per
body. Per body its released packets are cut into batches of ``--batch`` (a ``feed_batch`` wake-up). What
the receiver hands the listeners (datagrams, :class:`SegmentUpdate` / :class:`SegmentBatch`, joint
updates) is built before the clock starts; each row then times, with ``time.process_time`` (every thread of
this process: the recording's queue feeder pickling its batches included, the recording *process* not), the
listener calls of a whole stream and prints µs per packet:

* **recorder** (``background="process"``, what serve uses; flushed every 1 s of stream time, as the session's
  timer does): ``on_datagram`` + ``on_segment`` + ``on_joint`` per packet, against ``on_datagram_batch`` +
  ``on_segment_batch`` + ``on_joint_batch`` per batch; and the **datagram tap** alone (``on_datagram`` per
  datagram against ``on_datagram_batch``);
* **joints**: the per-packet receiver's step (a track append, ``JointBank.evaluate`` and its ``JointUpdate``
  objects, per packet) against :meth:`~wsnmocap.streaming.joint_batch.JointBank.update_batch` (one compiled
  call per batch and its ``JointUpdate`` objects);
* **frame aligner** (LSL / OSC / WebSocket frames, a sink that drops them): ``AlignedFrameListener.on_segment``
  against ``on_segment_batch``; with ``--before REV`` also the aligner of git revision ``REV`` per packet;
* **page feed** (``view.live.LiveFeed``, a server that drops the messages): ``on_segment`` against
  ``on_segment_batch``.

Results go to ``benchmarks/results/sinks.json`` with the load average and the command.
Quaternions are Hamilton, scalar first, sensor→ENU.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from realtime import P, PERIOD, RATE, make_bodies  # noqa: E402

from wsnmocap.streaming import Packet, SegmentBatch, SegmentUpdate, encode_packet  # noqa: E402
from wsnmocap.streaming.joint_batch import JointBank  # noqa: E402
from wsnmocap.streaming.transports import Datagram  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "sinks.json"


# ------------------------------------------------------------------ the stream
def body_stream(body, seconds: float, batch: int, rng) -> list[dict]:
    """Batches of one body's released packets: datagrams, per-packet updates and the same as a SegmentBatch."""
    n_nodes, n_packets = len(body.nodes), int(seconds / PERIOD)
    phase = np.arange(n_nodes) * PERIOD / n_nodes
    raw = rng.integers(-2000, 2000, size=(n_nodes, P, 9)).astype(np.int16)
    q = rng.normal(size=(n_nodes, P, 4))
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    packets = []
    for k in range(n_packets):
        for i, node in enumerate(body.nodes):
            arrival = 100.0 + (k + 1) * PERIOD + phase[i]
            data = encode_packet(Packet(node.node_id, k, k * P, raw[i]))
            idx = np.arange(k * P, (k + 1) * P, dtype=np.int64)
            u = SegmentUpdate(node_id=node.node_id, segment=node.segment, seq=k, session=0, sample_index=idx,
                              t=arrival - (P - 1 - np.arange(P)) / RATE, q=q[i], in_gap=np.zeros(P, bool), lam=0,
                              saturated=np.zeros(P, bool), arrival_time=arrival, published_time=arrival)
            packets.append((Datagram(data, arrival), u))
    return [{"datagrams": [d for d, _ in packets[a:a + batch]], "updates": [u for _, u in packets[a:a + batch]],
             "batch": SegmentBatch.from_updates([u for _, u in packets[a:a + batch]])}
            for a in range(0, len(packets), batch)]


def add_joints(body, chunks: list[dict]) -> None:
    """Each chunk's joint updates as the per-packet receiver publishes them, and as one JointBatch."""
    keep = int(np.ceil(body.receiver.track_seconds * body.rate)) + body.samples_per_packet
    per_packet, batched = JointBank(list(body.segments), body.joints, keep), JointBank(list(body.segments), body.joints, keep)
    for c in chunks:
        c["joints"] = [u for b in (per_packet.update_batch(SegmentBatch.from_updates([x])) for x in c["updates"])
                       if b is not None for u in b.updates()]
        c["joint_batch"] = batched.update_batch(c["batch"])


# ------------------------------------------------------------------ timing
def cpu_us_per_packet(run, packets: int) -> float:
    t0 = time.process_time()
    run()
    return 1e6 * (time.process_time() - t0) / packets


def recorder_rows(bodies, streams, folder: Path, packets: int) -> dict:
    from wsnmocap.streaming.recorder import Recorder

    def make(tag, i):
        clock = [0.0]
        rec = Recorder(folder / f"{tag}{i}.h5", bodies[i], clock=lambda: clock[0], flush_interval=1.0,
                       auto_flush_after=2.0, background="process")
        return rec, clock

    def per_packet(tap_only):
        def run():
            for rec, clock, chunks in recs:
                for c in chunks:
                    clock[0] = c["datagrams"][-1].arrival_time
                    for d in c["datagrams"]:
                        rec.on_datagram(d)
                    if not tap_only:
                        for u in c["updates"]:
                            rec.on_segment(u)
                        for j in c["joints"]:
                            rec.on_joint(j)
                    rec.maybe_flush()
        return run

    def batched(tap_only):
        def run():
            for rec, clock, chunks in recs:
                for c in chunks:
                    clock[0] = c["datagrams"][-1].arrival_time
                    rec.on_datagram_batch(c["datagrams"])
                    if not tap_only:
                        rec.on_segment_batch(c["batch"])
                        if c["joint_batch"] is not None:
                            rec.on_joint_batch(c["joint_batch"])
                    rec.maybe_flush()
        return run

    out = {}
    for name, run_of in (("recorder_per_packet", per_packet), ("recorder_batched", batched),
                         ("tap_per_datagram", per_packet), ("tap_batched", batched)):
        recs = [(*make(name, i), streams[i]) for i in range(len(bodies))]
        out[name] = cpu_us_per_packet(run_of(name.startswith("tap")), packets)
        logged = 0
        for rec, _, _ in recs:
            rec.close()
            logged += rec.packets_logged
        out[name + "_packets_logged"] = logged
    return out


def joint_rows(bodies, streams, packets: int) -> dict:
    def per_packet():
        # The receiver's per-packet path: the channel appends to its track, then each touched joint is evaluated.
        for body, chunks in zip(bodies, streams):
            keep = int(np.ceil(body.receiver.track_seconds * body.rate)) + body.samples_per_packet
            bank = JointBank(list(body.segments), body.joints, keep)
            index = {s: i for i, s in enumerate(body.segments)}
            for c in chunks:
                for u in c["updates"]:
                    i = index[u.segment]
                    bank.track(i).append(u.t, u.q, u.in_gap)
                    jb = bank.evaluate(i, 0.0)
                    if jb is not None:
                        jb.updates()

    def batched():
        for body, chunks in zip(bodies, streams):
            keep = int(np.ceil(body.receiver.track_seconds * body.rate)) + body.samples_per_packet
            bank = JointBank(list(body.segments), body.joints, keep)
            for c in chunks:
                jb = bank.update_batch(c["batch"])
                if jb is not None:
                    jb.updates()

    per_packet()  # compile / warm both once
    batched()
    return {"joints_per_packet": cpu_us_per_packet(per_packet, packets),
            "joints_bank_batched": cpu_us_per_packet(batched, packets)}


class _NullSink:
    """Stands in for the FanOut of LSL / OSC / WebSocket: takes the frames, sends nothing."""

    frames = 0

    def publish_many(self, frames):
        self.frames += len(frames)


def _aligners(bodies, frames_module):
    from wsnmocap.outputs.base import Sink

    class Null(Sink):
        def _open_transport(self, s, j):
            pass

        def _send(self, f):
            pass

        def _close_transport(self):
            pass

    out = []
    for body in bodies:
        sink = Null().open(list(body.segments), [j.name for j in body.joints])
        out.append(frames_module.AlignedFrameListener(sink, list(body.segments),
                                                      [(j.name, j.parent, j.child) for j in body.joints],
                                                      rate=body.rate, max_wait=PERIOD + 0.03))
    return out


def _before_frames(rev: str):
    """``outputs/frames.py`` of git revision ``rev``, imported beside today's (for a before/after row)."""
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(["git", "-C", str(root), "show", f"{rev}:src/wsnmocap/outputs/frames.py"], check=True,
                          capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "frames_before.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("wsnmocap.outputs.frames_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def output_rows(bodies, streams, packets: int, before: str | None) -> dict:
    from wsnmocap.outputs import frames
    from wsnmocap.view.layout import body_layout
    from wsnmocap.view.live import LiveFeed

    class NullServer:
        def publish(self, msgs):
            pass

    def deliver(listener, chunks, batched):
        for c in chunks:
            if batched:
                listener.on_segment_batch(c["batch"])
            else:
                for u in c["updates"]:
                    listener.on_segment(u)

    def aligned(module, batched):
        def run():
            for al, chunks in zip(_aligners(bodies, module), streams):
                deliver(al, chunks, batched)
        return run

    def feed(batched):
        def run():
            for body, chunks in zip(bodies, streams):
                deliver(LiveFeed(NullServer(), body_layout(body)), chunks, batched)
        return run

    out = {"aligner_per_packet": cpu_us_per_packet(aligned(frames, False), packets),
           "aligner_batched": cpu_us_per_packet(aligned(frames, True), packets),
           "page_feed_per_packet": cpu_us_per_packet(feed(False), packets),
           "page_feed_batched": cpu_us_per_packet(feed(True), packets)}
    if before:
        out[f"aligner_per_packet_at_{before}"] = cpu_us_per_packet(aligned(_before_frames(before), False), packets)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--before", default=None, help="git revision whose frame aligner gets a per-packet row too")
    ap.add_argument("--no-save", action="store_true")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(15)
    bodies = make_bodies(a.nodes)
    streams = [body_stream(b, a.seconds, a.batch, rng) for b in bodies]
    for b, s in zip(bodies, streams):
        add_joints(b, s)
    packets = sum(len(c["updates"]) for s in streams for c in s)
    load_before = os.getloadavg()
    res = {"nodes": a.nodes, "bodies": len(bodies), "seconds": a.seconds, "batch": a.batch, "packets": packets}
    with tempfile.TemporaryDirectory() as folder:
        res.update(recorder_rows(bodies, streams, Path(folder), packets))
    res.update(joint_rows(bodies, streams, packets))
    res.update(output_rows(bodies, streams, packets, a.before))
    res["loadavg_before"], res["loadavg_after"] = [round(x, 2) for x in load_before], [round(x, 2) for x in os.getloadavg()]
    res["command"] = "benchmarks/sinks.py " + " ".join(argv if argv is not None else sys.argv[1:])
    res["date_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    print(f"{a.nodes} nodes, {packets} packets, batches of {a.batch}; load {res['loadavg_before']} → {res['loadavg_after']}")
    for k, v in res.items():
        if isinstance(v, float) and k != "seconds":
            print(f"  {k:40s} {v:8.2f} µs/packet")
    if not a.no_save:
        RESULTS.write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
