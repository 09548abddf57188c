"""Issue 9: what serve exposes and what it refuses (local-only outputs, WebSocket origins and cap,
outputs that cannot open, configuration values of the wrong type or range)."""

from __future__ import annotations

import asyncio
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from click.testing import CliRunner
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from wsnmocap.cli.realtime import serve_command
from wsnmocap.outputs import WebSocketSink
from wsnmocap.streaming import BodyConfigError, ReceiverSettings, arm_body, parse_body
from wsnmocap.streaming.serve_config import ServeConfig, is_loopback, load_serve_file
from wsnmocap.streaming.session import Session

BODY = """
[[nodes]]
id = 1
segment = "humerus"
"""


def client(url, **kw):
    return connect(url, open_timeout=5, close_timeout=1, proxy=None, **kw)


# -- configuration values: type and range, the key named (item 6) ----------------------------
@pytest.mark.parametrize("line, key", [
    ("record = 5", "outputs.record"),
    ("host = 5", "outputs.host"),
    ("host = ''", "outputs.host"),
    ("serial = [1]", "outputs.serial"),
    ("framing = 'hdlc'", "outputs.framing"),
    ("baudrate = 0", "outputs.baudrate"),
    ("baudrate = 9600.5", "outputs.baudrate"),
    ("lsl = 3", "outputs.lsl"),
    ("ws = 'x'", "outputs.ws"),
    ("ws = 70000", "outputs.ws"),
    ("udp = [5005, -1]", "outputs.udp"),
    ("osc = 9000", "outputs.osc"),
])
def test_outputs_table_values_are_checked_and_the_key_named(tmp_path, line, key):
    f = tmp_path / "b.toml"
    f.write_text(BODY + f"\n[outputs]\n{line}\n")
    with pytest.raises(BodyConfigError) as e:
        load_serve_file(f)
    assert f"{f}: {key}:" in str(e.value)


@pytest.mark.parametrize("text, key", [
    ("rate = 1e9\n", "rate"),
    ("rate = 0.0\n", "rate"),
    ("samples_per_packet = 7\n", "samples_per_packet"),
    ("[receiver]\nreorder_packets = 1e8\n", "receiver.reorder_packets"),
    ("[receiver]\nreorder_packets = 100000000\nhistory_packets = 200000000\n", "receiver.reorder_packets"),
    ("[receiver]\nhistory_packets = 40000\n", "receiver.history_packets"),
    ("[receiver]\nlatency_window = 1e12\n", "receiver.latency_window"),
    ("[receiver]\nreorder_timeout = 1e9\n", "receiver.reorder_timeout"),
    ("[receiver]\ntrack_seconds = 'long'\n", "receiver.track_seconds"),
    ("rate = 5000.0\n[receiver]\ntrack_seconds = 3000.0\n", "rate"),
])
def test_body_numbers_out_of_range_name_their_key(text, key):
    with pytest.raises(BodyConfigError) as e:
        parse_body(text + BODY, "b.toml")
    assert str(e.value).startswith(f"b.toml: {key}:"), str(e.value)


def test_the_limits_keep_the_defaults_and_the_edges():
    ReceiverSettings(reorder_packets=1024, history_packets=1 << 15, reorder_timeout=None, jump_tolerance=0)
    b = parse_body("rate = 10000.0\n[receiver]\ntrack_seconds = 100.0\n" + BODY, "b.toml")
    assert b.rate == 10000.0 and isinstance(b.samples_per_packet, int)
    with pytest.raises(ValueError, match=r"reorder_packets must be an integer packets in \[0, 1024\]"):
        ReceiverSettings(reorder_packets=1025, history_packets=2000)


def test_serve_config_arguments_of_the_wrong_type_are_value_errors():
    for kw, name in (({"record": 5}, "record"), ({"host": 5}, "host"), ({"lsl_scope": "lan"}, "lsl_scope"),
                     ({"ws_origins": "http://x"}, "ws_origins"), ({"ws_max_clients": 0}, "ws_max_clients")):
        with pytest.raises(ValueError, match=name):
            ServeConfig(**kw)


# -- WebSocket: Origin allow-list and a cap (item 6) ----------------------------------------
def test_websocket_accepts_local_pages_and_plain_clients_and_refuses_other_origins():
    with WebSocketSink(port=0, origins=("http://viewer.lab:8000",)).open(["humerus"]) as s:
        for origin in (None, "http://localhost:8000", "http://127.0.0.1", "https://[::1]:9", "http://viewer.lab:8000"):
            kw = {} if origin is None else {"origin": origin}
            with client(s.url, **kw):
                pass
        for origin in ("http://evil.example", "http://localhost.evil.example", "http://viewer.lab:8001", "null"):
            with pytest.raises(InvalidStatus) as e:
                client(s.url, origin=origin)
            assert e.value.response.status_code == 403
        assert s.clients_refused == 4


def test_websocket_refuses_connections_beyond_its_cap():
    with WebSocketSink(port=0, max_clients=2).open(["humerus"]) as s:
        with client(s.url) as a, client(s.url):
            assert s.wait_for_clients(2, 5)
            with pytest.raises(InvalidStatus) as e:
                client(s.url)
            assert e.value.response.status_code == 503 and s.clients_refused == 1
            a.close()
            deadline = time.monotonic() + 5
            while s.clients > 1 and time.monotonic() < deadline:
                time.sleep(0.01)
            with client(s.url):  # a freed place is given again
                pass


# -- an output that cannot open is an error (item 6) ----------------------------------------
def test_a_websocket_port_in_use_stops_the_session_with_an_error(tmp_path):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    try:
        port = taken.getsockname()[1]
        config = ServeConfig(body=arm_body(), udp_ports=(0,), ws=port, status=False, duration=5.0,
                             record=tmp_path / "r.h5")
        result = asyncio.run(Session(config, install_signals=False).run())
        assert not result.started and result.errors and "could not be opened" in result.errors[0]
        assert not (tmp_path / "r.h5").exists()  # nothing was started after the failure
        body = tmp_path / "b.toml"
        body.write_text(BODY)
        r = CliRunner().invoke(serve_command, ["--body", str(body), "--udp", "0", "--ws", str(port), "--no-status",
                                               "--duration", "5"])
        assert r.exit_code == 1 and "could not be opened" in r.output
    finally:
        taken.close()


# -- local only unless asked (item 3) -------------------------------------------------------
def test_a_host_beyond_this_machine_prints_a_warning(tmp_path):
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost") and is_loopback("127.3.0.1")
    assert not is_loopback("0.0.0.0") and not is_loopback("::") and not is_loopback("192.0.2.1")
    body = tmp_path / "b.toml"
    body.write_text(BODY)
    # 192.0.2.1 (TEST-NET-1) is no local address: the bind fails, so nothing listens beyond loopback here.
    r = CliRunner().invoke(serve_command, ["--body", str(body), "--host", "192.0.2.1", "--udp", "0", "--no-status",
                                           "--duration", "1"])
    assert "WARNING: --host 192.0.2.1 listens beyond this machine" in r.output
    r = CliRunner().invoke(serve_command, ["--help"])
    assert "this machine only" in r.output and "--lsl-network" in r.output and "--ws-origin" in r.output


_LSL_PROBE = textwrap.dedent("""
    import os, sys, threading, time, asyncio, subprocess
    from wsnmocap.streaming import arm_body
    from wsnmocap.streaming.serve_config import ServeConfig
    from wsnmocap.streaming.session import Session
    config = ServeConfig(body=arm_body(), udp_ports=(0,), lsl="relprobe%d" % os.getpid(), status=False,
                         duration=60.0, lsl_scope=sys.argv[1])
    s = Session(config, install_signals=False)
    th = threading.Thread(target=lambda: print("RESULT", asyncio.run(s.run()).errors, flush=True), daemon=True)
    th.start()
    assert s.ready.wait(120) and s.started  # the warm-up compiles first: slow with an empty numba cache
    time.sleep(0.5)
    out = subprocess.run(["ss", "-H", "-lnupta"], capture_output=True, text=True).stdout
    mine = [l for l in out.splitlines() if "pid=%d," % os.getpid() in l]
    print("SOCKETS", repr(mine), flush=True)
    s.request_stop(); th.join(30)
""")


def _lsl_sockets(scope):
    env = {k: v for k, v in os.environ.items() if k != "LSLAPICFG"}  # a fresh process, as a user starts it
    run = subprocess.run([sys.executable, "-c", _LSL_PROBE, scope], capture_output=True, text=True, env=env,
                         timeout=120)
    sockets = next((eval(line[8:]) for line in run.stdout.splitlines() if line.startswith("SOCKETS ")), None)
    assert sockets is not None, run.stdout + run.stderr
    # ss columns: netid state recv-q send-q local peer process; liblsl's ports are 16571 and up.
    return [f[4] for f in map(str.split, sockets) if f[4].rsplit(":", 1)[-1].startswith(("165", "166"))]


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2) to list the process's sockets")
def test_lsl_outlets_stay_off_multicast_and_ipv6_by_default():
    pytest.importorskip("pylsl")
    local = _lsl_sockets("machine")
    assert local  # the outlets listen
    # No IPv6 socket, and the discovery port (multicast 16571) only on loopback.
    assert not any(a.startswith(("[", "*")) for a in local), local
    assert {a for a in local if a.endswith(":16571")} == {"127.0.0.1:16571"}, local
    if not os.path.exists("/etc/lsl_api/lsl_api.cfg"):
        # liblsl's own defaults, which the session used to run with, join multicast on every interface.
        wide = _lsl_sockets("network")
        assert any(a.endswith(":16571") and not a.startswith("127.") for a in wide), wide
