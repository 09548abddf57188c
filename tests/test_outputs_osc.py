"""OscSink: encoding cross-checked against python-osc, and a real UDP round trip on 127.0.0.1."""

from __future__ import annotations

import math
import queue
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_server import BlockingOSCUDPServer

from wsnmocap.outputs import BodyFrame, FanOut, OscSink
from wsnmocap.quaternion import normalize

SEGMENTS = ["humerus", "forearm"]
JOINTS = ["elbow"]


def f32(x):
    return float(np.float32(x))


@pytest.fixture
def osc_server():
    """A python-osc server on an ephemeral loopback port; yields (port, queue of (address, args))."""
    got: queue.Queue = queue.Queue()
    disp = Dispatcher()
    disp.set_default_handler(lambda address, *args: got.put((address, list(args))))
    # one handler thread keeps datagrams in arrival order
    server = BlockingOSCUDPServer(("127.0.0.1", 0), disp)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield server.server_address[1], got
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


def collect(got: queue.Queue, n: int, timeout: float = 5.0) -> list:
    out, deadline = [], time.monotonic() + timeout
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            out.append(got.get(timeout=min(left, 0.2)))
        except queue.Empty:
            pass
    return out


def frames(n, seed=0):
    rng = np.random.default_rng(seed)
    t0 = 1000.0 + rng.random()
    out = []
    for k in range(n):
        q = normalize(rng.normal(size=(2, 4)))
        segs = {"humerus": q[0], "forearm": q[1]} if k % 3 else {"forearm": q[1]}
        out.append(
            BodyFrame(
                t0 + 0.02 * k,
                segs,
                {"elbow": float(rng.uniform(-3, 3))},
                {"forearm": bool(k % 2)},
            )
        )
    return out


def expected_messages(fr: BodyFrame, seq: int, *, prefix="/wsnmocap", degrees=False, send_time=True):
    msgs = []
    if send_time:
        msgs.append((f"{prefix}/frame", [fr.t, seq]))
    for name, q in fr.segments.items():
        msgs.append((f"{prefix}/segment/{name}", [f32(v) for v in q]))
    for name, a in fr.joints.items():
        msgs.append((f"{prefix}/joint/{name}", [f32(a)]))
        if degrees:
            msgs.append((f"{prefix}/joint/{name}/deg", [f32(math.degrees(a))]))
    for name, g in fr.in_gap.items():
        msgs.append((f"{prefix}/gap/{name}", [int(g)]))
    return msgs


def test_encoding_is_byte_identical_to_python_osc_builders():
    sink = OscSink("127.0.0.1", 9, degrees=True)  # port 9 (discard): nothing is sent here
    sink.open(SEGMENTS, JOINTS)
    try:
        fr = frames(2)[1]
        ours = sink.bundle_of(sink.encode(fr))
        ref = OscBundleBuilder(IMMEDIATELY)
        for address, args in expected_messages(fr, 0, degrees=True):
            m = OscMessageBuilder(address)
            types = {"/frame": "di", "/segment": "ffff", "/gap": "i"}
            tags = next((v for k, v in types.items() if k in address), "f")
            for v, tag in zip(args, tags):
                m.add_arg(v, tag)
            ref.add_content(m.build())
        assert ours == ref.build().dgram
    finally:
        sink.close()


def test_bundles_arrive_with_values_time_and_sequence(osc_server):
    port, got = osc_server
    sent = frames(12)
    with OscSink("127.0.0.1", port).open(SEGMENTS, JOINTS) as sink:
        for fr in sent:
            sink.publish(fr)
        want = [m for k, fr in enumerate(sent) for m in expected_messages(fr, k)]
        received = collect(got, len(want))
        assert sink.frames_sent == 12 and sink.errors == 0
    assert received == want
    # the frame time survives as a float64
    assert received[0] == ("/wsnmocap/frame", [sent[0].t, 0])


def test_unbundled_messages_with_degrees_and_custom_prefix(osc_server):
    port, got = osc_server
    sent = frames(4, seed=3)
    sink = OscSink("127.0.0.1", port, prefix="/avatar/1", bundle=False, degrees=True, send_time=False)
    with sink.open(SEGMENTS, JOINTS):
        sink.publish_many(sent)
        want = [
            m
            for k, fr in enumerate(sent)
            for m in expected_messages(fr, k, prefix="/avatar/1", degrees=True, send_time=False)
        ]
        received = collect(got, len(want))
    assert received == want
    deg = [args[0] for address, args in received if address.endswith("/deg")]
    rad = [args[0] for address, args in received if address == "/avatar/1/joint/elbow"]
    np.testing.assert_allclose(np.radians(deg), rad, rtol=1e-6)


def test_osc_sink_in_a_fanout_keeps_going_beside_a_broken_sink(osc_server):
    port, got = osc_server

    class Broken(OscSink):
        def _send(self, frame):
            raise OSError("network down")

    broken = Broken("127.0.0.1", port)
    good = OscSink("127.0.0.1", port, send_time=False)
    sent = frames(6, seed=5)
    with FanOut([broken, good], max_errors=2).open(SEGMENTS, JOINTS) as out:
        for fr in sent:
            out.publish(fr)
        want = [m for k, fr in enumerate(sent) for m in expected_messages(fr, k, send_time=False)]
        assert collect(got, len(want)) == want
        assert out.active_sinks == (good,) and broken.errors == 2


@pytest.mark.parametrize("name", ["upper arm", "a/b", "hand#1", "x*", "q?", "s,1", "{a}", "[b]"])
def test_names_with_osc_reserved_characters_are_rejected(name):
    sink = OscSink("127.0.0.1", 9)
    with pytest.raises(ValueError, match="OSC reserved"):
        sink.open([name], [])
    with pytest.raises(ValueError, match="OSC reserved"):
        sink.open(["humerus"], [name])
    assert not sink.is_open


def test_bad_constructor_arguments_and_oversized_layouts():
    for kwargs, match in [
        ({"port": 0}, "port"),
        ({"port": 70000}, "port"),
        ({"port": "9000"}, "port"),
        ({"host": ""}, "host"),
        ({"prefix": "wsnmocap"}, "prefix"),
        ({"prefix": "/wsnmocap/"}, "prefix"),
        ({"prefix": "/ws mocap"}, "prefix"),
        ({"prefix": "//x"}, "prefix"),
    ]:
        with pytest.raises(ValueError, match=match):
            OscSink(**kwargs)
    many = [f"segment_with_a_rather_long_name_{k:04d}" for k in range(1200)]
    with pytest.raises(ValueError, match="UDP"):
        OscSink("127.0.0.1", 9).open(many, [])
    OscSink("127.0.0.1", 9, bundle=False).open(many, []).close()  # one datagram per message is fine


def test_non_finite_and_out_of_range_values_are_sent_not_raised():
    sink = OscSink("127.0.0.1", 9).open(["a"], ["j"])
    try:
        fr = BodyFrame(5.0, {"a": [np.nan, np.inf, -1e300, 1.0]}, {"j": 1e300})
        msgs = [OscMessage(m) for m in sink.encode(fr)]
        quat, angle = msgs[1].params, msgs[2].params
        assert math.isnan(quat[0]) and quat[1:] == [math.inf, -math.inf, 1.0]
        assert angle == [math.inf]
    finally:
        sink.close()


_names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789.", min_size=1, max_size=12)


@settings(max_examples=50, deadline=None)
@given(
    names=st.lists(_names, min_size=1, max_size=6, unique=True),
    data=st.data(),
)
def test_encode_then_python_osc_parse_recovers_the_frame(names, data):
    floats = st.floats(-1e6, 1e6, allow_nan=False)
    segs = {n: data.draw(st.lists(floats, min_size=4, max_size=4)) for n in names}
    joints = {n: data.draw(floats) for n in names[:2]}
    gaps = {n: data.draw(st.booleans()) for n in names[::2]}
    t = data.draw(st.floats(1e-3, 1e7))
    sink = OscSink("127.0.0.1", 9).open(names, names[:2])
    try:
        fr = BodyFrame(t, segs, joints, gaps)
        parsed = [(m.address, m.params) for m in OscBundle(sink.bundle_of(sink.encode(fr)))]
    finally:
        sink.close()
    assert parsed == expected_messages(fr, 0)
    assert struct.pack(">d", parsed[0][1][0]) == struct.pack(">d", t)
