"""Batch-aware output listeners: a SegmentBatch gives the frames / messages of its packets' per-packet calls.

The stream is a real receiver's (three nodes, two joints, loss, a restart), cut into batches of several sizes;
the frame aligner (LSL, OSC, WebSocket frames), the per-row SinkListener and the page's LiveFeed must send
exactly what they send per packet, with fewer calls.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_joint_batch import _per_packet, _stream

from wsnmocap.joints import Joint
from wsnmocap.outputs import AlignedFrameListener, SinkListener
from wsnmocap.outputs.base import Sink
from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import BodyConfig, NodeConfig, SegmentBatch
from wsnmocap.view.layout import body_layout
from wsnmocap.view.live import LiveFeed


class Capture(Sink):
    """A sink keeping every frame it is handed, and how many publish calls brought them."""

    def __init__(self):
        super().__init__()
        self.frames, self.calls = [], 0

    def _open_transport(self, segment_names, joint_names):
        pass

    def _send(self, frame):
        self.frames.append(frame)

    def _send_many(self, frames):
        self.calls += 1
        self.frames.extend(frames)

    def _close_transport(self):
        pass


class Server:
    def __init__(self):
        self.batches = []

    def publish(self, msgs):
        self.batches.append(msgs)


@pytest.fixture(scope="module")
def stream():
    nodes = (NodeConfig(1, "humerus"), NodeConfig(2, "forearm"), NodeConfig(3, "hand"))
    body = BodyConfig(nodes=nodes, joints=(Joint("elbow", "humerus", "forearm"), Joint("wrist", "forearm", "hand")),
                      name="chain")
    motion = simulate_arm(RandomMotion(seed=5, length=12.0), seed=2)
    items = _stream(motion, [(1, "humerus"), (2, "forearm"), (3, "humerus")], restart_node=3)
    rx, col = _per_packet(body, items)
    assert rx.node_stats(3).restarts == 1 and sum(rx.node_stats(n).lost for n in (1, 2, 3)) > 10
    return body, col.segments


def _batches(segments, size):
    return [SegmentBatch.from_updates(segments[a:a + size]) for a in range(0, len(segments), size)]


def _same_frames(a, b):
    assert len(a) == len(b) > 0
    for f, g in zip(a, b):
        assert f.t == g.t and f.joints.keys() == g.joints.keys() and f.in_gap == g.in_gap
        assert all(np.array_equal(f.joints[k], g.joints[k], equal_nan=True) for k in f.joints)
        assert f.segments.keys() == g.segments.keys()
        assert all(np.array_equal(f.segments[k], g.segments[k], equal_nan=True) for k in f.segments)


@pytest.mark.parametrize("size", [1, 4, 50])
def test_aligned_frames_of_a_batch_are_those_of_its_packets(stream, size):
    body, segments = stream
    joints = [(j.name, j.parent, j.child) for j in body.joints]

    def listener():
        sink = Capture()
        sink.open(list(body.segments), [j.name for j in body.joints])
        return sink, AlignedFrameListener(sink, list(body.segments), joints, rate=body.rate, max_wait=0.15,
                                          clock_offset=0.5)

    one, per_packet = listener()
    for u in segments:
        per_packet.on_segment(u)
    per_packet.flush()
    many, batched = listener()
    for b in _batches(segments, size):
        batched.on_segment_batch(b)
    batched.flush()
    _same_frames(one.frames, many.frames)
    assert len(one.frames) > 400 and any(any(f.in_gap.values()) for f in one.frames)
    assert many.calls <= one.calls  # one publish per batch (fewer when no frame was due)


def test_per_row_frames_of_a_batch_are_those_of_its_packets(stream):
    body, segments = stream
    sinks = []
    for _ in range(2):
        s = Capture()
        s.open(list(body.segments), [j.name for j in body.joints])
        sinks.append(s)
    a, b = SinkListener(sinks[0], clock_offset=0.25), SinkListener(sinks[1], clock_offset=0.25)
    for u in segments:
        a.on_segment(u)
    for batch in _batches(segments, 16):
        b.on_segment_batch(batch)
    _same_frames(sinks[0].frames, sinks[1].frames)
    assert len(sinks[1].frames) == sum(len(u) for u in segments) and sinks[1].calls == len(_batches(segments, 16))


def test_the_live_feed_sends_the_same_messages_in_one_publish_per_batch(stream):
    body, segments = stream
    stats = {"nodes": {}, "decode_errors": {}, "unknown_nodes": {}}

    def feed():
        srv = Server()
        return srv, LiveFeed(srv, body_layout(body), statistics=lambda: stats, clock=lambda: 500.0, wall=lambda: 1e9)

    srv_one, one = feed()
    for u in segments:
        one.on_segment(u)
    srv_many, many = feed()
    batches = _batches(segments, 25)
    for b in batches:
        many.on_segment_batch(b)
    flat = [[m for batch in srv.batches for m in batch] for srv in (srv_one, srv_many)]
    segs = [[m for m in f if m["type"] == "seg"] for f in flat]
    assert segs[0] == segs[1] and len(segs[1]) == len(segments) and len(srv_many.batches) == len(batches)
    # A status that is due goes after the batch's rows (per packet: after the packet's); the same statuses.
    status = [[m for m in f if m["type"] == "status"] for f in flat]
    assert status[0] == status[1] and len(status[1]) == 1 and srv_many.batches[0][-1]["type"] == "status"
    # What corrections will be applied to (the rows kept per segment) is the same too.
    for seg in body.segments:
        mine, theirs = many._recent[seg], one._recent[seg]
        assert mine.session == theirs.session
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(mine.view(), theirs.view()))
        assert len(mine.view()[0]) > 0
