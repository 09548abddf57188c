"""Mutation review (session 11) of the session's shutdown (streaming/session.py, ``_shutdown`` and ``_tick``).

* The last frames. The frame aligner sends an instant once every segment that is not silent has reached it,
  so when the nodes stop one packet apart, the frames of the leader's last packet wait for a node that will
  not send again. Only the shutdown's ``frames.flush()`` sends them. Session 10's review left that flush
  undecided: its end-to-end test ends the nodes in step (unless a loss happens to take a last packet).
  Here node 2 sends one packet fewer than node 1, so the outputs must still get one frame per instant up to
  node 1's newest sample, and the last one must be at that instant.
* The ticker's recording hand-over. ``flush_interval`` is documented as "the recorder writes at least this
  often", and the ticker runs every ``status_interval``: it hands the rows over once ``flush_interval``
  minus half a tick has passed, so a tick that comes a little before the interval is due does not push
  the write a whole tick later. With ``flush_interval`` 1.5 ticks, every tick must hand the rows over.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import numpy as np
from pythonosc.osc_bundle import OscBundle

from test_receiver_batch import P, arms_body, stream

from wsnmocap.streaming import ReceiverSettings, ServeConfig, Session, UpdateCollector

WAIT = 30.0  # s, the bound of every wait
START = 300.0  # s, a session's start-up bound: the warm-up compiles with an empty numba cache (minutes at load 7)


def _wait_for(pred, what: str, timeout: float = WAIT) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def _run(session: Session):
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", asyncio.run(session.run())), daemon=True)
    th.start()
    assert session.ready.wait(START), "session did not start"
    return th, out


def _stop(session: Session, th, out):
    session.request_stop()
    th.join(WAIT)
    assert not th.is_alive(), "session did not stop"
    return out["r"]


def _osc_frames(sock: socket.socket, stop: threading.Event, got: list) -> None:
    sock.settimeout(0.05)
    while not stop.is_set():
        try:
            got.append(sock.recv(65536))
        except socket.timeout:
            continue


def test_the_frames_that_wait_for_a_node_one_packet_behind_go_out_at_the_stop():
    body = arms_body(1, receiver=ReceiverSettings(jump_tolerance=None))
    per_node: dict[int, list] = {}
    for _, d, _ in stream(body, seed=5, seconds=3.0):
        per_node.setdefault(d[1], []).append(d)
    sent = {1: per_node[1][:12], 2: per_node[2][:11]}  # node 2 stops one packet before node 1
    osc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    osc.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    osc.bind(("127.0.0.1", 0))
    bundles: list[bytes] = []
    stop_osc = threading.Event()
    t_osc = threading.Thread(target=_osc_frames, args=(osc, stop_osc, bundles), daemon=True)
    t_osc.start()
    col = UpdateCollector()
    session = Session(ServeConfig(body=body, udp_ports=(0,), osc=("127.0.0.1", osc.getsockname()[1]), status=False),
                      listeners=[col], install_signals=False)
    th, out = _run(session)
    try:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k in range(12):
            for nid in (1, 2):
                if k < len(sent[nid]):
                    tx.sendto(sent[nid][k], session.udp_addresses[0])
        tx.close()
        rx = session.receiver
        _wait_for(lambda: rx.stats.datagrams == 23 and len(col.segments) == 23, "every packet published")
        time.sleep(0.2)  # the receive loop is idle: whatever frames it sends on its own are out
        osc_sink = session.sinks["osc"]
        before_stop = osc_sink.frames_sent
    finally:
        result = _stop(session, th, out)
    assert result.errors == []
    assert sum(len(u) for u in col.segments) == 23 * P  # no packet was held back: nothing more at the stop
    dt = 1.0 / body.rate
    anchor = min(u.t[0] for u in col.segments)
    newest = max(u.t[-1] for u in col.segments)
    n_instants = int(np.floor((newest - anchor) / dt + 0.5)) + 1
    assert n_instants == 12 * P  # the scene: one frame per sample of node 1
    # The scene: node 1's last packet's frames waited for node 2 while the session ran ...
    assert before_stop == 11 * P
    # ... and went out at the stop: every instant once, the last at node 1's newest sample.
    assert osc_sink.frames_sent == n_instants
    _wait_for(lambda: len(bundles) >= n_instants, "the OSC bundles")
    stop_osc.set()
    t_osc.join(WAIT)
    osc.close()
    assert len(bundles) == n_instants
    times = [{m.address: m.params for m in OscBundle(b)}["/wsnmocap/frame"][0] for b in bundles]
    np.testing.assert_allclose(np.diff(times), dt, rtol=0, atol=1e-9)
    assert times[-1] == anchor + (n_instants - 1) * dt
    assert abs(times[-1] - newest) < dt / 2


def _send_paced(body, port: int, stop: threading.Event, sent: list) -> None:
    """The body's packets to ``port`` at their own pace (one every 60 ms a node), until ``stop``; counted in ``sent``."""
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    items = stream(body, seed=9, seconds=60.0)
    t0, first = time.monotonic(), items[0][0]
    for t, d, _ in items:
        if stop.is_set():
            break
        time.sleep(max(0.0, t0 + (t - first) - time.monotonic()))
        tx.sendto(d, ("127.0.0.1", port))
        sent.append(t)
    tx.close()


def test_with_a_flush_interval_of_one_and_a_half_ticks_every_tick_hands_the_recording_over(tmp_path, monkeypatch):
    """With traffic: a tick finding rows hands them over at the first listener call phase * slack later (the
    recorder's deferral, returning False), so between every two ticks there is one hand-over; and what the traffic
    left at the stop (collected since the last one, a hand-over perhaps still deferred) is written by the shutdown."""
    from wsnmocap.io import read_recording
    from wsnmocap.streaming.recorder import Recorder, read_datagrams

    events: list[str] = []
    handed_over, flush = Recorder.maybe_flush, Recorder.flush

    def maybe_flush(self, slack: float = 0.0) -> bool:
        events.append("tick")
        return handed_over(self, slack)

    def flushed(self, wait: bool = True) -> None:
        events.append("flush")
        flush(self, wait)

    monkeypatch.setattr(Recorder, "maybe_flush", maybe_flush)
    monkeypatch.setattr(Recorder, "flush", flushed)
    body = arms_body(1)
    session = Session(ServeConfig(body=body, udp_ports=(0,), record=tmp_path / "r.h5", record_writer="thread",
                                  status=False, status_interval=0.2, flush_interval=0.3), install_signals=False)
    th, out = _run(session)
    stop, sent = threading.Event(), []
    tx = threading.Thread(target=_send_paced, args=(body, session.udp_addresses[0][1], stop, sent), daemon=True)
    try:
        tx.start()
        _wait_for(lambda: session.receiver.stats.datagrams > 0, "the first datagram")
        n0 = events.count("tick")
        _wait_for(lambda: events.count("tick") >= n0 + 10, "ten ticks with traffic", timeout=120.0)
        timed = list(events)  # the stop wakes the ticker early: its last tick is not a full interval
        stop.set()
        tx.join(WAIT)
        _wait_for(lambda: session.receiver.stats.datagrams == len(sent), "every datagram sent received")
    finally:
        stop.set()
        result = _stop(session, th, out)
    assert result.errors == []
    # Each tick comes one status interval (0.2 s, more under load) after the last hand-over: that is flush_interval
    # minus half a tick, so each one hands over (at the tick or deferred to a listener call before the next tick);
    # waiting for the whole 0.3 s would skip every other.
    ticks = [k for k, e in enumerate(timed) if e == "tick"][-9:]
    assert all("flush" in timed[a:b] for a, b in zip(ticks, ticks[1:])), " ".join(timed)
    # Everything received is in the file: the rows collected after the last hand-over went in at the shutdown.
    assert len(sent) > 20 and result.recorded_datagrams == len(sent)
    assert len(read_datagrams(tmp_path / "r.h5")) == len(sent) and read_recording(tmp_path / "r.h5").complete
