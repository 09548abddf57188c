"""Real-time path end to end over loopback: emulator → UDP → serve (receiver, outputs, recorder, shutdown).

Everything on 127.0.0.1, every wait bounded. The in-process tests run the
session on its own event loop in a thread and the emulator in the test thread
at a fast speed; the subprocess tests run ``python -m wsnmocap.cli.realtime
serve`` and signal it. With sample time running faster than wall time, the
receiver's jump check (a real-time plausibility test) is switched off in the
bodies used here.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner

from wsnmocap.io import read_recording, recording_to_node_data
from wsnmocap.streaming import ReceiverSettings, UdpSender, UpdateCollector, arm_body
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.recorder import read_datagrams
from wsnmocap.streaming.session import ServeConfig, Session

P = 6
RATE = 50.0
WAIT = 20.0  # s, the bound of every wait
START = 120.0  # s, a session's start-up bound: the warm-up compiles first: slow with an empty numba cache
FAST_BODY_TOML = """
name = "arm"
rate = 50.0
samples_per_packet = 6
[receiver]
jump_tolerance = 1000000.0   # emulated at high speed: sample time runs faster than wall time
[[nodes]]
id = 1
segment = "humerus"
[[nodes]]
id = 2
segment = "forearm"
[nodes.estimator]
strategy = "interp+slerp"
[[joints]]
name = "elbow"
parent = "humerus"
child = "forearm"
"""


def fast_body():
    return arm_body(receiver=ReceiverSettings(jump_tolerance=None))


def start_session(config, listeners=()):
    session = Session(config, listeners=listeners, install_signals=False)
    out = {}

    def target():
        out["result"] = asyncio.run(session.run())

    th = threading.Thread(target=target, name="serve", daemon=True)
    th.start()
    assert session.ready.wait(START), "session did not start"
    assert not session.finished.is_set(), "session ended at once"
    return session, th, out


def stop_session(session, th, out):
    session.request_stop()
    th.join(WAIT)
    assert not th.is_alive(), "session did not stop"
    return out["result"]


def wait_for(pred, timeout=WAIT, what="condition"):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def emulate(body, port, *, duration, speed, loss, seed=4, **kw):
    signals = load_source("sim", body, duration=duration, seed=seed)
    emu = Emulator(body, signals, loss=loss, seed=seed, speed=speed, **kw)
    with UdpSender("127.0.0.1", port) as udp:
        result = emu.run(udp.send)
    return emu, signals, result


def batch_estimates(body, emu, signals, node_id):
    """LossTolerantEstimator.run on the samples from the first to the last delivered packet, received = delivered."""
    plan = next(p for p in emu.plans if p.node_id == node_id)
    keep = plan.exists & ~plan.dropped & ~plan.corrupt
    idx = np.flatnonzero(keep)
    k0, k1 = idx[0], idx[-1]
    counts = signals[node_id].counts[k0 * P : (k1 + 1) * P]
    received = np.repeat(keep[k0 : k1 + 1], P)
    cfg = body.node(node_id)
    gyr, acc, mag = cfg.sensors.to_si(counts)
    return cfg.estimator.build().run(gyr, acc, mag, dt=1.0 / RATE, received=received), received


def test_emulate_into_serve_estimates_equal_batch_and_statistics_match(tmp_path):
    body = fast_body()
    path = tmp_path / "live.h5"
    session, th, out = start_session(ServeConfig(body=body, udp_ports=(0,), record=path, status=False))
    port = session.udp_addresses[0][1]
    loss = {1: "ge:p=0.05,r=0.25", 2: "bernoulli:0.06"}
    emu, signals, res = emulate(body, port, duration=12.0, speed=10.0, loss=loss, duplicate=0.03, corrupt=0.02)
    wait_for(lambda: session.receiver.stats.datagrams >= res.sent, what="all datagrams")
    result = stop_session(session, th, out)
    assert result.errors == []
    st = result.statistics
    # Loopback does not drop at this rate: every datagram sent arrived (and was recorded).
    assert st["datagrams"] == res.sent
    assert result.queue_dropped == 0
    assert st["decode_errors"]["crc"] == sum(n.corrupted for n in res.nodes.values()) > 0
    for nid, n in res.nodes.items():
        s = st["nodes"][nid]
        assert n.dropped > 0
        assert s["lost"] == n.lost_between
        assert s["received"] == n.delivered
        assert s["duplicates"] == n.duplicates
        assert s["crc_errors"] == n.corrupted
        assert s["late"] == s["stale"] == s["restarts"] == s["pending"] == 0
    rec = read_recording(path, require_complete=True)
    assert len(read_datagrams(path)) == res.sent
    assert rec.statistics["nodes"]["1"]["lost"] == res.nodes[1].lost_between
    for nid in (1, 2):
        expected, received = batch_estimates(body, emu, signals, nid)
        got = rec.nodes[str(nid)].estimates
        assert np.array_equal(got.q, expected.q, equal_nan=True)
        assert np.array_equal(got.in_gap, expected.in_gap)
        assert np.array_equal(got.lam, expected.lam)
        # The received mask rebuilt from the recorded packets is the emulator's.
        _, _, _, rec_mask, _ = recording_to_node_data(rec, str(nid))
        assert np.array_equal(rec_mask, received)
    assert len(rec.joints["elbow"]) > 0


def _osc_listener(stop, got):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    got["port"] = sock.getsockname()[1]
    got["bundles"] = []
    got["ready"].set()
    while not stop.is_set():
        try:
            got["bundles"].append(sock.recv(65536))
        except socket.timeout:
            continue
    sock.close()


def _ws_client(url, got):
    from websockets.sync.client import connect

    with connect(url, open_timeout=5, close_timeout=2) as ws:
        got["connected"].set()
        try:
            for msg in ws:
                got["messages"].append(msg)
        except Exception:  # connection closed by the server's shutdown
            pass


def test_lsl_osc_and_websocket_receive_what_the_session_sends():
    import pylsl
    from pythonosc.osc_bundle import OscBundle

    body = fast_body()
    stop_osc = threading.Event()
    osc = {"ready": threading.Event()}
    t_osc = threading.Thread(target=_osc_listener, args=(stop_osc, osc), daemon=True)
    t_osc.start()
    assert osc["ready"].wait(WAIT)
    col = UpdateCollector()
    name = f"e2e-{os.getpid()}-{time.monotonic_ns()}"  # other runs on this machine publish streams too
    cfg = ServeConfig(body=body, udp_ports=(0,), lsl=name, osc=("127.0.0.1", osc["port"]), ws=0, status=False)
    session, th, out = start_session(cfg, listeners=[col])
    try:
        lsl_sink, ws_sink, osc_sink = session.sinks["lsl"], session.sinks["ws"], session.sinks["osc"]
        inlets = {}
        for kind in ("segments", "joints"):
            infos = pylsl.resolve_byprop("name", f"{name}-{kind}", 1, 10.0)
            assert infos, f"LSL stream {name}-{kind} not found"
            inlets[kind] = pylsl.StreamInlet(infos[0], max_buflen=60, recover=False)
            inlets[kind].open_stream(timeout=10.0)
        ws = {"connected": threading.Event(), "messages": []}
        t_ws = threading.Thread(target=_ws_client, args=(ws_sink.url, ws), daemon=True)
        t_ws.start()
        assert ws["connected"].wait(WAIT) and ws_sink.wait_for_clients(1, WAIT)
        assert lsl_sink.wait_for_consumers(WAIT)
        port = session.udp_addresses[0][1]
        _, _, res = emulate(body, port, duration=4.0, speed=5.0, loss="bernoulli:0.05")
        rx = session.receiver
        wait_for(lambda: rx.stats.datagrams >= res.sent, what="all datagrams")
        # Held packets go out on the reorder timeout; after that nothing more is published.
        wait_for(lambda: all(rx.pending(n) == 0 for n in rx.node_ids), what="jitter buffers to empty")
        delivered = sum(n.delivered for n in res.nodes.values())
        wait_for(lambda: len(col.segments) == delivered, what="every delivered packet published")
        time.sleep(0.3)  # the receive loop is idle now; its last frame is out
        rows = sum(len(u) for u in col.segments)
        sent_before_stop = lsl_sink.frames_sent  # the last frames wait for the node that is behind: sent at stop
        rates = {kind: inlets[kind].info().nominal_srate() for kind in inlets}
        pulled = {}
        for kind in ("segments", "joints"):
            samples, stamps = [], []
            deadline = time.monotonic() + WAIT
            while len(stamps) < sent_before_stop and time.monotonic() < deadline:
                chunk, ts = inlets[kind].pull_chunk(timeout=0.2)
                samples += chunk
                stamps += ts
            pulled[kind] = (np.asarray(samples), np.asarray(stamps))
    finally:
        result = stop_session(session, th, out)
    assert result.errors == []
    assert rows > 0 and sent_before_stop > 0
    assert sum(len(u) for u in col.segments) == rows  # the final flush released nothing more
    n_frames = lsl_sink.frames_sent
    assert osc_sink.frames_sent == ws_sink.frames_sent == n_frames >= sent_before_stop
    dt = 1.0 / body.rate
    # One frame per sample instant from the first sample seen to the newest one, none twice, none skipped.
    anchor = col.segments[0].t[0]
    newest = max(u.t[-1] for u in col.segments)
    assert n_frames == int(np.floor((newest - anchor) / dt + 0.5)) + 1

    # LSL: the declared rate; regular stamps; each segment's own sample of that instant, or a gap flag.
    assert rates == {"segments": body.rate, "joints": body.rate}
    data, stamps = pulled["segments"]
    assert len(stamps) == sent_before_stop and data.shape[1] == 5 * len(body.segments)
    assert np.allclose(np.diff(stamps), dt, atol=1e-9, rtol=0) and stamps[0] == anchor
    for k, seg in enumerate(body.segments):
        a = col.segment_arrays(seg)
        gap = data[:, 4 * len(body.segments) + k]
        assert set(np.unique(gap)) <= {0.0, 1.0}
        i = np.searchsorted(a["t"], stamps + dt / 2, side="right") - 1
        live = gap == 0.0
        assert (i[live] >= 0).all() and (a["t"][i[live]] >= stamps[live] - dt / 2).all() and not a["in_gap"][i[live]].any()
        assert np.array_equal(data[live, 4 * k : 4 * k + 4], a["q"][i[live]])
        assert live.any()  # how many depends on the machine's load: sample time runs 5× faster than wall time
        lost_rows = a["in_gap"].sum()
        assert (gap == 1.0).sum() >= 0.5 * lost_rows  # rows standing for lost samples show as gaps
    from wsnmocap import joints as jt

    jdata, jstamps = pulled["joints"]
    assert np.array_equal(jstamps, stamps)
    q_h, q_f = data[:, 0:4], data[:, 4:8]
    assert np.allclose(jdata[:, 0], jt.relative_rotation_angle(q_h, q_f), atol=1e-12, equal_nan=True)

    # OSC: one bundle per frame (loopback does not drop these); the first decodes to the first LSL sample.
    wait_for(lambda: len(osc["bundles"]) >= osc_sink.frames_sent, what="OSC bundles")
    stop_osc.set()
    t_osc.join(WAIT)
    assert len(osc["bundles"]) == n_frames
    msgs = {m.address: m.params for m in OscBundle(osc["bundles"][0])}
    assert msgs["/wsnmocap/frame"][0] == stamps[0]
    assert np.allclose(msgs["/wsnmocap/segment/humerus"], data[0, 0:4], atol=1e-6, equal_nan=True)

    # WebSocket: the client, connected before any data, got every frame as JSON: all segments, same gaps.
    t_ws.join(WAIT)
    assert len(ws["messages"]) == n_frames
    frames = [json.loads(m) for m in ws["messages"]]
    assert all(set(f["segments"]) == set(f["in_gap"]) == set(body.segments) for f in frames)
    assert [f["t"] for f in frames[: len(stamps)]] == stamps.tolist()
    ws_gap = np.array([[f["in_gap"][s] for s in body.segments] for f in frames[: len(stamps)]], float)
    assert np.array_equal(ws_gap, data[:, 4 * len(body.segments):])


def test_help_of_both_commands():
    from wsnmocap.cli.realtime import emulate_command, serve_command

    r = CliRunner().invoke(emulate_command, ["--help"])
    assert r.exit_code == 0
    for opt in ("--loss", "--source", "--speed", "--duration", "--port", "--seed", "--body"):
        assert opt in r.output
    r = CliRunner().invoke(serve_command, ["--help"])
    assert r.exit_code == 0
    for opt in ("--lsl", "--osc", "--ws", "--record", "--udp", "--host", "--serial", "--duration", "--no-status"):
        assert opt in r.output


def test_cli_option_errors_are_click_errors(tmp_path):
    from wsnmocap.cli.realtime import emulate_command, serve_command

    r = CliRunner().invoke(emulate_command, ["--loss", "elbow=ge:p=0.1,r=0.3", "--duration", "1"])
    assert r.exit_code == 2 and "elbow" in r.output
    r = CliRunner().invoke(emulate_command, ["--source", "nosuch.h5"])
    assert r.exit_code == 2 and "nosuch.h5" in r.output
    r = CliRunner().invoke(serve_command, ["--osc", "localhost"])
    assert r.exit_code == 2 and "HOST:PORT" in r.output
    existing = tmp_path / "x.h5"
    existing.write_bytes(b"")
    r = CliRunner().invoke(serve_command, ["--record", str(existing), "--duration", "1"])
    assert r.exit_code == 2 and "--overwrite" in r.output


def test_emulate_command_counts_match_its_json(tmp_path):
    from wsnmocap.cli.realtime import emulate_command

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    try:
        r = CliRunner().invoke(emulate_command, ["--port", str(port), "--duration", "3", "--speed", "50", "--json",
                                                 "--loss", "humerus=ge:p=0.1,r=0.3", "--loss", "forearm=none"],
                               standalone_mode=False)
        assert r.exception is None, r.output
        got = json.loads(r.output)
        sock.settimeout(0.5)
        n = 0
        try:
            while True:
                sock.recv(2048)
                n += 1
        except socket.timeout:
            pass
    finally:
        sock.close()
    assert n == got["sent"] == r.return_value.sent
    assert got["nodes"]["1"]["dropped"] > 0 and got["nodes"]["2"]["dropped"] == 0
    assert got["nodes"]["1"]["packets"] == 25 and got["nodes"]["1"]["sent"] == 25 - got["nodes"]["1"]["dropped"]


# -- subprocess serve ------------------------------------------------------------------------


def _spawn_serve(tmp_path, *args):
    body = tmp_path / "body.toml"
    body.write_text(FAST_BODY_TOML)
    cmd = [sys.executable, "-m", "wsnmocap.cli.realtime", "serve", "--body", str(body), "--udp", "0", "--no-status", *args]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines: queue.Queue = queue.Queue()

    def pump():
        for line in proc.stderr:
            lines.put(line)
        proc.stderr.close()
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + START  # serve warms up (compiles) before it listens: slow on a loaded machine
    while True:
        try:
            line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
        except queue.Empty:
            proc.kill()
            raise AssertionError("serve did not report its port in time") from None
        if line is None:
            raise AssertionError(f"serve ended early: {proc.wait(5)}")
        m = re.search(r"udp://127\.0\.0\.1:(\d+)", line)
        if m:
            return proc, int(m.group(1)), lines


def _progress(lines, until, timeout=WAIT):
    """Read progress lines until ``until(fields)`` holds; return the last fields."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.1)
        except queue.Empty:
            continue
        if line is None:
            break
        m = re.search(r"t=([\d.]+)s datagrams=(\d+) updates=(\d+) flushed=(\d+)", line)
        if m:
            f = {"t": float(m.group(1)), "datagrams": int(m.group(2)), "flushed": int(m.group(4))}
            if until(f):
                return f
    raise AssertionError("progress condition not reached")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_emulate_into_serve_then_a_signal_shuts_serve_down_cleanly(tmp_path, sig):
    """The two commands end to end: ``emulate --json`` (in process) into a ``serve`` subprocess, then Ctrl-C / SIGTERM."""
    from wsnmocap.cli.realtime import emulate_command

    path = tmp_path / "signal.h5"
    proc, port, lines = _spawn_serve(tmp_path, "--record", str(path), "--json", "--progress")
    try:
        body_file = tmp_path / "body.toml"  # written by _spawn_serve: both commands use one body
        r = CliRunner().invoke(emulate_command, ["--body", str(body_file), "--port", str(port), "--duration", "6",
                                                 "--speed", "10", "--loss", "humerus=ge:p=0.05,r=0.25",
                                                 "--loss", "forearm=bernoulli:0.05", "--seed", "9", "--json"],
                               standalone_mode=False)
        assert r.exception is None, r.output
        res = r.return_value
        printed = json.loads(r.output)
        # Datagrams still in the socket buffer when the signal arrives are not read: wait until serve has them all.
        _progress(lines, lambda f: f["datagrams"] >= res.sent)
        proc.send_signal(sig)
        proc.wait(WAIT)
        out = proc.stdout.read()
        proc.stdout.close()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    final = json.loads(out.strip().splitlines()[-1])
    st = final["statistics"]
    assert final["errors"] == [] and st["datagrams"] == res.sent
    for nid, n in res.nodes.items():
        assert n.dropped > 0 and printed["nodes"][str(nid)]["dropped"] == n.dropped
        assert st["nodes"][str(nid)]["lost"] == n.lost_between == printed["nodes"][str(nid)]["lost_between"]
        assert st["nodes"][str(nid)]["received"] == n.delivered
    rec = read_recording(path, require_complete=True)
    assert len(read_datagrams(path)) == res.sent == final["recorded_datagrams"]
    assert rec.statistics["datagrams"] == res.sent
    assert sum(len(n.packets) for n in rec.nodes.values()) == res.sent


def _descendants(pid: int) -> list[int]:
    """The processes below ``pid`` (children, theirs, ...), from /proc's parent links (Linux)."""
    parent = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    parent[int(entry)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass  # ended meanwhile
    out, todo = [], [pid]
    while todo:
        above = todo.pop()
        kids = [c for c, p in parent.items() if p == above]
        out += kids
        todo += kids
    return out


def _ended(pid: int) -> bool:
    """``pid`` is gone or a zombie (a reparented child nobody has reaped yet)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in "ZX"
    except OSError:
        return True


def test_sigkill_leaves_a_readable_recording_with_what_was_flushed(tmp_path):
    path = tmp_path / "killed.h5"
    proc, port, lines = _spawn_serve(tmp_path, "--record", str(path), "--progress")
    stop = threading.Event()
    body = arm_body()
    emu = Emulator(body, load_source("sim", body, duration=30.0, seed=2), loss="bernoulli:0.05", speed=1.0)
    sender = UdpSender("127.0.0.1", port)
    sent_at = []
    th = threading.Thread(target=emu.run, args=(sender.send,), daemon=True,
                          kwargs={"stop": stop, "on_send": lambda *_: sent_at.append(time.monotonic())})
    th.start()
    try:
        # The first write comes write_every (4 s) after the first batch, from a niced process: bound it by START.
        last = _progress(lines, lambda f: f["flushed"] > 0 and f["t"] >= 3.5, timeout=START)
        below = _descendants(proc.pid)  # the recording process (and multiprocessing's helper), found before the kill
        assert below, "serve runs no recording process"
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(WAIT)
        # The recording process outlives serve: it sees the death (within 1 s), writes the batches it holds
        # (up to write_every, 4 s, of them) and exits. Read the file once it has: a read before that misses them,
        # or overlaps the write. Niced and on a loaded machine that write can take long: a bound, not a sleep.
        wait_for(lambda: all(_ended(p) for p in below), timeout=START, what="the recording process to end")
    finally:
        stop.set()
        th.join(WAIT)
        sender.close()
        if proc.poll() is None:
            proc.kill()
    proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    rec = read_recording(path)
    assert not rec.complete
    log = read_datagrams(path)
    assert len(log) >= last["flushed"] > 0
    # Flushed once a second: what was sent more than 2 s before the kill is all there (loopback: sent = arrived).
    assert len(log) >= sum(t < t_kill - 2.0 for t in sent_at) > 0
    # The node tables and estimates of the last flush are there too.
    assert sum(len(n.packets) for n in rec.nodes.values()) >= last["flushed"]
    assert all(len(n.estimates) > 0 for n in rec.nodes.values())


# -- serial input, status, configuration ----------------------------------------------------------


def test_serial_input_over_a_socket_url():
    """``--serial socket://...``: COBS-framed packets over a byte stream reach the receiver."""
    from wsnmocap.streaming import SerialSender

    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(WAIT)
    url = f"socket://127.0.0.1:{server.getsockname()[1]}"
    body = fast_body()
    session, th, out = start_session(ServeConfig(body=body, udp_ports=(), serial=(url,), status=False))
    conn, _ = server.accept()
    try:
        class Port:
            def write(self, data):
                conn.sendall(data)

        signals = load_source("sim", body, duration=6.0, seed=1)
        emu = Emulator(body, signals, loss="bernoulli:0.1", seed=2, speed=20.0)
        res = emu.run(SerialSender(Port()).send)
        wait_for(lambda: session.receiver.stats.datagrams >= res.sent, what="serial datagrams")
    finally:
        result = stop_session(session, th, out)
        conn.close()
        server.close()
    assert result.errors == []
    for nid, n in res.nodes.items():
        assert result.statistics["nodes"][nid]["lost"] == n.lost_between
        assert result.statistics["nodes"][nid]["received"] == n.delivered


def test_live_status_shows_every_node():
    import io

    from rich.console import Console

    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=200)
    body = fast_body()
    session = Session(ServeConfig(body=body, udp_ports=(0,), status=True), console=console, install_signals=False)
    out = {}
    th = threading.Thread(target=lambda: out.update(result=asyncio.run(session.run())), daemon=True)
    th.start()
    assert session.ready.wait(START)
    _, _, res = emulate(body, session.udp_addresses[0][1], duration=4.0, speed=8.0, loss="ge:p=0.1,r=0.3")
    wait_for(lambda: session.receiver.stats.datagrams >= res.sent, what="all datagrams")
    wait_for(lambda: session.board.renders >= 3, what="status refreshes")
    result = stop_session(session, th, out)
    assert result.errors == []
    text = buf.getvalue()
    assert "humerus" in text and "forearm" in text and "p99 ms" in text
    assert f"datagrams {res.sent}" in text
    # The last frame shows the final counts of node 1.
    st = result.statistics["nodes"][1]
    assert re.search(rf"│\s*1\s*│\s*humerus\s*│\s*{st['received']}\s*│\s*{st['lost']}\s*│", text)


def test_status_board_with_many_nodes_shows_the_worst_and_totals():
    from wsnmocap.streaming import BodyConfig, NodeConfig, Packet, Receiver, encode_packet
    from wsnmocap.streaming.status import StatusBoard

    body = BodyConfig(nodes=tuple(NodeConfig(i, f"s{i}") for i in range(40)))
    rx = Receiver(body)
    raw = np.tile(np.array([0, 0, 0, 0, 0, 1000, 200, 0, -400], np.int16), (6, 1))
    for i in range(40):
        for k in range(12):
            if i == 7 and k in (3, 4, 5, 6):
                continue  # node 7 loses a 4-packet burst
            rx.feed(encode_packet(Packet(i, k, 6 * k, raw)), 100.0 + 0.12 * k + 0.001 * i)
    rx.flush()
    board = StatusBoard(rx, max_rows=5)
    buf = __import__("io").StringIO()
    from rich.console import Console

    Console(file=buf, width=200).print(board.render())
    text = buf.getvalue()
    assert "s7" in text and "+35" in text and "40 nodes" in text
    assert re.search(r"all\s*│\s*40 nodes\s*│\s*476\s*│\s*4\s*│", text)


def test_burst_sparkline_buckets():
    from wsnmocap.streaming.status import burst_sparkline

    assert burst_sparkline({}) == "·······"
    s = burst_sparkline({1: 100, 2: 1, 6: 3, 40: 1})
    assert len(s) == 7 and s[0] == "█" and s[2] == s[3] == s[5] == " " and s[1] != " " and s[4] != " " and s[6] != " "


def test_serve_file_outputs_table_and_config_errors(tmp_path):
    from wsnmocap.streaming import BodyConfigError
    from wsnmocap.streaming.session import load_serve_file

    f = tmp_path / "b.toml"
    f.write_text(FAST_BODY_TOML + '\n[outputs]\nudp = 6000\nlsl = true\nosc = "127.0.0.1:9001"\nws = 8800\nrecord = "x.h5"\n')
    body, kw = load_serve_file(f)
    assert [n.segment for n in body.nodes] == ["humerus", "forearm"]
    assert kw == {"udp_ports": (6000,), "lsl": "wsnmocap", "osc": ("127.0.0.1", 9001), "ws": 8800,
                  "record": __import__("pathlib").Path("x.h5")}
    f.write_text(FAST_BODY_TOML + '\n[outputs]\nvideo = 1\n')
    with pytest.raises(BodyConfigError, match="outputs.video"):
        load_serve_file(f)
    f.write_text(FAST_BODY_TOML + '\n[outputs]\nosc = "nohost"\n')
    with pytest.raises(BodyConfigError, match="osc"):
        load_serve_file(f)
    with pytest.raises(ValueError, match="input"):
        ServeConfig(udp_ports=())
    with pytest.raises(ValueError, match="osc port"):
        ServeConfig(osc=("127.0.0.1", 0))
    assert ServeConfig().host == "127.0.0.1"


def test_cli_json_uses_the_one_encoder_numpy_values_paths_and_non_finite_numbers():
    from pathlib import Path

    from wsnmocap.cli.realtime import _dump

    got = json.loads(_dump({"n": np.int64(3), "q": np.array([1.0, 0.5]), "p": Path("/tmp/x.h5"), "bad": math.nan,
                            7: [math.inf, np.float64(2.5)], "o": object}))
    # Arrays as lists (not their repr), numpy scalars as numbers, paths as text, NaN/inf as null, keys as text.
    assert got == {"n": 3, "q": [1.0, 0.5], "p": "/tmp/x.h5", "bad": None, "7": [None, 2.5], "o": str(object)}
