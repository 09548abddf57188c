"""WebSocketSink: JSON frames to real websockets clients on 127.0.0.1, slow and leaving clients."""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from wsnmocap.outputs import BodyFrame, FanOut, WebSocketSink, frame_to_json
from wsnmocap.quaternion import normalize

SEGMENTS = ["humerus", "forearm"]
JOINTS = ["elbow"]


def client(url, **kw):
    # proxy=None: never route a loopback test through a proxy from the environment
    return connect(url, open_timeout=5, close_timeout=1, proxy=None, **kw)


def frames(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        q = normalize(rng.normal(size=(2, 4)))
        segs = {"humerus": q[0], "forearm": q[1]} if k % 2 else {"humerus": q[0]}
        out.append(BodyFrame(500.0 + 0.02 * k, segs, {"elbow": float(rng.normal())}, {"humerus": k == 3}))
    return out


def as_json(fr: BodyFrame) -> dict:
    return {
        "t": fr.t,
        "segments": {k: v.tolist() for k, v in fr.segments.items()},
        "joints": dict(fr.joints),
        "in_gap": dict(fr.in_gap),
    }


def recv_n(ws, n, timeout=5.0):
    out, deadline = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        try:
            out.append(json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic()))))
        except TimeoutError:
            break
    return out


@pytest.fixture
def sink():
    s = WebSocketSink(port=0, close_timeout=0.5).open(SEGMENTS, JOINTS)
    try:
        yield s
    finally:
        s.close()


def test_two_clients_receive_every_frame_as_json(sink):
    sent = frames(10)
    with client(sink.url) as a, client(sink.url) as b:
        assert sink.wait_for_clients(2, 5)
        for fr in sent:
            sink.publish(fr)
        want = [as_json(fr) for fr in sent]
        assert recv_n(a, 10) == want
        assert recv_n(b, 10) == want
    assert sink.frames_sent == 10 and sink.errors == 0 and sink.clients_dropped == 0


def test_a_client_leaving_mid_stream_does_not_disturb_publishing(sink):
    sent = frames(12, seed=1)
    with client(sink.url) as stays:
        with client(sink.url) as leaves:
            assert sink.wait_for_clients(2, 5)
            for fr in sent[:6]:
                sink.publish(fr)
            assert len(recv_n(leaves, 6)) == 6
        # publish while the server notices the departure, and after
        for fr in sent[6:]:
            sink.publish(fr)
        assert recv_n(stays, 12) == [as_json(fr) for fr in sent]
        deadline = time.monotonic() + 5
        while sink.clients != 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sink.clients == 1
    assert sink.errors == 0 and sink.frames_sent == 12 and sink.clients_dropped == 0


def test_a_client_that_does_not_read_is_dropped_and_the_others_keep_up():
    segs = [f"s{k:02d}" for k in range(40)]  # ~1 kB messages fill buffers sooner
    q = np.array([1.0, 0.0, 0.0, 0.0])
    with WebSocketSink(port=0, queue_size=8, close_timeout=0.5).open(segs, []) as s:
        raw = socket.socket()
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)  # before connect: small window
        raw.settimeout(5)
        raw.connect(("127.0.0.1", s.port))
        with client(s.url) as fast, client(s.url, sock=raw, max_queue=1) as slow:
            assert slow is not None and s.wait_for_clients(2, 5)
            # bursts smaller than the queue, each read by the fast client before the next,
            # so only the idle client can fall behind; bounded in count and time
            sent = got = 0
            deadline = time.monotonic() + 20
            while s.clients_dropped == 0 and sent < 40_000 and time.monotonic() < deadline:
                for _ in range(4):
                    s.publish(BodyFrame(1.0 + 0.02 * sent, {n: q for n in segs}))
                    sent += 1
                got += len(recv_n(fast, sent - got))
                assert got == sent
            assert s.clients_dropped == 1, f"slow client still connected after {sent} frames"
            assert s.clients == 1
            s.publish(BodyFrame(9999.0, {"s00": q}))
            assert recv_n(fast, 1)[0]["t"] == 9999.0
            assert s.errors == 0 and s.frames_dropped == 0


def test_publishing_without_clients_and_with_non_finite_values(sink):
    sink.publish(frames(1)[0])  # nobody connected: counted, nothing to do
    assert sink.frames_sent == 1
    with client(sink.url) as ws:
        assert sink.wait_for_clients(1, 5)
        sink.publish(BodyFrame(7.0, {"humerus": [np.nan, 0.0, np.inf, 1.0]}, {"elbow": -np.inf}))
        (msg,) = recv_n(ws, 1)
    assert msg == {
        "t": 7.0,
        "segments": {"humerus": [None, 0.0, None, 1.0]},
        "joints": {"elbow": None},
        "in_gap": {},
    }


def test_close_is_clean_and_frees_the_port():
    s = WebSocketSink(port=0, close_timeout=0.5).open(SEGMENTS, JOINTS)
    port, thread = s.port, s._thread
    with client(s.url) as ws:
        assert s.wait_for_clients(1, 5)
        s.close()
        assert not thread.is_alive() and not s.is_open
        with pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=5)
    assert info.value.rcvd is not None and info.value.rcvd.code == 1001  # going away
    s.close()  # second close: no-op
    # the port is free again; reopening works
    with WebSocketSink(port=port, close_timeout=0.5).open(SEGMENTS, []) as again:
        assert again.port == port
    with pytest.raises(RuntimeError, match="not open"):
        s.publish(frames(1)[0])


def test_a_port_in_use_fails_open_with_a_counted_error(sink):
    other = WebSocketSink(port=sink.port)
    with pytest.raises(OSError):
        other.open(SEGMENTS, JOINTS)
    assert other.errors == 1 and not other.is_open
    # inside a FanOut the failure only disables that output
    out = FanOut([other, WebSocketSink(port=0, close_timeout=0.5)]).open(SEGMENTS, JOINTS)
    assert len(out.active_sinks) == 1 and "open failed" in out.disabled_sinks[0][1]
    out.publish(frames(1)[0])
    out.close()


def test_bad_constructor_arguments():
    for kwargs in (
        {"port": -1},
        {"port": 65536},
        {"port": True},
        {"host": ""},
        {"queue_size": 0},
        {"max_pending": 0},
        {"start_timeout": 0},
        {"close_timeout": -1.0},
    ):
        with pytest.raises(ValueError):
            WebSocketSink(**kwargs)


finite = st.floats(-1e9, 1e9, allow_nan=False)
maybe = st.one_of(finite, st.just(math.nan), st.just(math.inf))


@settings(max_examples=60, deadline=None)
@given(
    t=st.floats(1e-6, 1e9),
    quats=st.dictionaries(
        st.text(min_size=1, max_size=8).filter(str.isprintable),
        st.lists(maybe, min_size=4, max_size=4),
        max_size=4,
    ),
    joints=st.dictionaries(st.sampled_from(["elbow", "knee", "wrist"]), maybe, max_size=3),
)
def test_frame_to_json_is_strict_json_and_exact(t, quats, joints):
    fr = BodyFrame(t, quats, joints)
    decoded = json.loads(frame_to_json(fr), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert decoded["t"] == t
    for name, q in quats.items():
        assert decoded["segments"][name] == [v if math.isfinite(v) else None for v in q]
    for name, a in joints.items():
        assert decoded["joints"][name] == (a if math.isfinite(a) else None)
