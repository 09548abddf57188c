"""Issue 9, items 1, 4 and 5: a recording that fails, falls behind or is flooded never takes the live session down.

* disk full (a real small tmpfs when running as root, otherwise an ``OSError(ENOSPC)`` injected at the
  write layer): the recording stops cleanly and reads back up to its last good flush, the session keeps
  publishing, its status and exit code say what happened;
* a disk slower than the packets: the event loop keeps its pace, the recording drops batches and counts them;
* junk naming a configured node: the recorder's waiting index stays within its byte bound and counts what it sheds.
"""

from __future__ import annotations

import asyncio
import errno
import functools
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc

import pytest
from click.testing import CliRunner

from wsnmocap.cli.realtime import EXIT_RECORDING_FAILED, serve_command
from wsnmocap.io import read_recording
from wsnmocap.streaming import ReceiverSettings, UdpSender, UpdateCollector, arm_body
from wsnmocap.streaming import datagrams as datagrams_module
from wsnmocap.streaming import record_writer
from wsnmocap.streaming.datagrams import read_datagrams
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.recorder import Recorder
from wsnmocap.streaming.serve_config import ServeConfig
from wsnmocap.streaming.session import Session
from wsnmocap.streaming.transports import Datagram

WAIT = 30.0
START = 120.0  # the warm-up compiles first: slow with an empty numba cache
BODY_TOML = """
rate = 50.0
[receiver]
jump_tolerance = 1000000.0   # emulated faster than real time
[[nodes]]
id = 1
segment = "humerus"
[[nodes]]
id = 2
segment = "forearm"
[[joints]]
name = "elbow"
parent = "humerus"
child = "forearm"
"""


def fast_body():
    return arm_body(receiver=ReceiverSettings(jump_tolerance=None))


@functools.lru_cache(maxsize=1)
def _signals():
    return load_source("sim", fast_body(), duration=30.0, seed=3)


class Traffic:
    """Good packets of the arm (emulator, fast) plus junk naming node 1, sent to ``port`` until stopped."""

    def __init__(self, port, *, speed=20.0, junk_per_burst=50):
        self.speed = speed
        self.stop = threading.Event()
        self.port, self.junk_per_burst = port, junk_per_burst
        self.sent_good = 0
        self.threads = [threading.Thread(target=self._good, daemon=True), threading.Thread(target=self._junk, daemon=True)]

    def __enter__(self):
        for th in self.threads:
            th.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        for th in self.threads:
            th.join(WAIT)

    def _good(self):
        with UdpSender("127.0.0.1", self.port) as udp:
            def send(data):
                self.sent_good += 1
                udp.send(data)
            seq0 = 0
            while not self.stop.is_set():  # 30 s of motion, again and again, the sequence numbers running on
                emu = Emulator(fast_body(), _signals(), speed=self.speed, seq0=seq0)
                emu.run(send, stop=self.stop)
                seq0 = (seq0 + emu.n_packets) & 0xFFFF

    def _junk(self):
        # Valid-looking header of node 1 (version byte, id 1, a sequence number), no valid CRC: counted, never released.
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        k = 0
        while not self.stop.is_set():
            for _ in range(self.junk_per_burst):
                k += 1
                s.sendto(bytes([1, 1, k & 0xFF, (k >> 8) & 0xFF]) + bytes(96), ("127.0.0.1", self.port))
            time.sleep(0.005)
        s.close()


def start_session(config, listeners=()):
    session = Session(config, listeners=listeners, install_signals=False)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("result", asyncio.run(session.run())), daemon=True)
    th.start()
    assert session.ready.wait(START) and session.started, "session did not start"
    return session, th, out


def wait_for(pred, what, timeout=WAIT):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _check_stopped_recording(path, flushed):
    """The file closes cleanly and reads back: every committed datagram row, node tables, the reason."""
    rec = read_recording(path)
    log = read_datagrams(path)
    assert len(log) == flushed > 0
    assert sum(len(n.packets) for n in rec.nodes.values()) > 0
    assert "recording_stopped" in rec.statistics
    return rec


# -- item 1: disk full --------------------------------------------------------------------------
def test_an_enospc_at_the_write_layer_stops_the_recording_and_the_session_goes_on(tmp_path, monkeypatch):
    real_flush = datagrams_module.DatagramTable.flush
    col = UpdateCollector()
    calls = []  # every non-empty flush's datagram count, in order
    failing = []  # the index in calls of the flush that fails

    def failing_flush(self, f, times=(), sizes=(), data=b""):
        if len(times):
            # Counted from the first flush after good packets were published: on a loaded machine the
            # first flushes can hold the junk alone, and the file must hold node packets to check.
            if not failing and col.segments:
                failing.append(len(calls) + 2)
            calls.append(len(times))
            if failing and len(calls) - 1 == failing[0]:
                raise OSError(errno.ENOSPC, "No space left on device (injected)")
        return real_flush(self, f, times, sizes, data)

    monkeypatch.setattr(datagrams_module.DatagramTable, "flush", failing_flush)
    path = tmp_path / "full.h5"
    # The thread writer runs the same BatchWriter in this process, where the injection can reach it.
    config = ServeConfig(body=fast_body(), udp_ports=(0,), record=path, status=False, flush_interval=0.2,
                         record_writer="thread")
    session, th, out = start_session(config, listeners=[col])
    with Traffic(session.udp_addresses[0][1], junk_per_burst=5):
        wait_for(lambda: session.recorder.error is not None, "the recording to stop")
        stopped_at = len(col.segments)
        assert "No space left on device" in session._info()["recording"]
        assert session._info()["recording"].startswith("STOPPED: recording stopped:")
        wait_for(lambda: len(col.segments) > stopped_at + 50, "updates after the recording stopped")
    session.request_stop()
    th.join(WAIT)
    result = out["result"]
    assert result.started and result.recording_error.startswith("recording stopped: [Errno 28]")
    assert result.errors == [result.recording_error]
    assert result.recorder["dropped_batches"] >= 1 and result.recorder["dropped_datagrams"] > 0
    rec = _check_stopped_recording(path, result.recorded_datagrams)
    assert result.recorded_datagrams == sum(calls[:failing[0]])  # the good flushes, not the failed one
    assert rec.complete


def test_serve_exits_3_when_only_the_recording_failed(tmp_path):
    # A reserve larger than any disk: the writer process stops the recording at its first write.
    body = tmp_path / "b.toml"
    body.write_text(BODY_TOML)
    r = CliRunner().invoke(serve_command, ["--body", str(body), "--udp", "0", "--no-status", "--duration", "1",
                                           "--record", str(tmp_path / "r.h5"), "--record-reserve", str(10**15), "--json"])
    assert r.exit_code == EXIT_RECORDING_FAILED == 3, r.output
    printed = json.loads(r.output[r.output.index("{"):r.output.rindex("}") + 1])
    assert printed["started"] and "disk almost full" in printed["recording_error"]
    assert read_recording(tmp_path / "r.h5").statistics["recording_stopped"] == printed["recording_error"]


def _mount_tmpfs(size):
    where = tempfile.mkdtemp(prefix="wsnmocap-full-")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", where], capture_output=True, text=True)
    if r.returncode:
        os.rmdir(where)
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.strip()}")
    return where


def _spawn_serve(body, *args):
    cmd = [sys.executable, "-m", "wsnmocap.cli.realtime", "serve", "--body", str(body), "--udp", "0", "--no-status",
           "--progress", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stderr] + [lines.put(None)], daemon=True).start()
    return proc, lines


def _next_line(lines, pattern, deadline):
    while True:
        line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
        if line is None:
            raise AssertionError("serve ended early")
        m = re.search(pattern, line)
        if m:
            return m


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_a_full_tmpfs_stops_the_recording_while_serve_keeps_publishing(tmp_path):
    """``serve --record`` on a 6 MiB tmpfs (in a subprocess: HDF5 failing inside a flush used to segfault it)."""
    where = _mount_tmpfs("6m")
    osc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    osc.bind(("127.0.0.1", 0))
    osc.settimeout(0.2)
    try:
        body = tmp_path / "b.toml"
        body.write_text(BODY_TOML)
        path = os.path.join(where, "full.h5")
        proc, lines = _spawn_serve(body, "--record", path, "--json", "--duration", "120",
                                   "--osc", f"127.0.0.1:{osc.getsockname()[1]}")
        deadline = time.monotonic() + 2 * WAIT
        port = int(_next_line(lines, r"udp://127\.0\.0\.1:(\d+)", deadline).group(1))
        published_after = 0
        with Traffic(port, speed=40.0):
            _next_line(lines, r"recording=STOPPED", deadline)
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                try:
                    osc.recv(65536)
                    published_after += 1
                except TimeoutError:
                    pass
        proc.send_signal(signal.SIGINT)  # a clean stop; the exit code still tells of the recording
        out, _ = proc.communicate(timeout=WAIT)
        assert proc.returncode == EXIT_RECORDING_FAILED, (proc.returncode, out)
        result = json.loads(out)
        assert "disk almost full" in result["recording_error"]
        assert published_after > 50  # OSC bundles kept coming after the recording stopped
        assert result["statistics"]["segment_updates"] > result["recorder"]["packets_logged"] > 0
        _check_stopped_recording(path, result["recorded_datagrams"])
    finally:
        osc.close()
        subprocess.run(["umount", "-l", where], check=False)
        os.rmdir(where)


# -- item 4: a slow disk never stalls the loop ------------------------------------------------------
def test_a_slow_disk_does_not_stall_the_live_path_and_drops_are_counted(tmp_path, monkeypatch):
    real_write = record_writer.BatchWriter.write

    def slow_write(self, batch):
        time.sleep(3.0)  # a disk far slower than the 0.2 s flush interval
        return real_write(self, batch)

    monkeypatch.setattr(record_writer.BatchWriter, "write", slow_write)
    config = ServeConfig(body=fast_body(), udp_ports=(0,), record=tmp_path / "slow.h5", status=False, flush_interval=0.2,
                         record_writer="thread")
    col = UpdateCollector()
    session, th, out = start_session(config, listeners=[col])
    lateness = []

    async def probe():  # on the session's own loop: how late does a 10 ms sleep wake?
        loop = asyncio.get_running_loop()
        for _ in range(400):
            t = loop.time()
            await asyncio.sleep(0.01)
            lateness.append(loop.time() - t - 0.01)

    with Traffic(session.udp_addresses[0][1], junk_per_burst=5):
        wait_for(lambda: len(col.segments) > 0, "the first update")
        asyncio.run_coroutine_threadsafe(probe(), session._loop).result(WAIT)
    session.request_stop()
    th.join(3 * WAIT)  # the queued 3 s writes finish first
    result = out["result"]
    # Writes of 3 s each, flushes every 0.2 s: the loop never waited for one (an oversubscribed machine adds seconds).
    assert len(lateness) == 400 and max(lateness) < 2.5, max(lateness)
    assert len(col.segments) > 100
    assert result.recorder["dropped_batches"] > 0 and result.errors == []
    assert result.recorded_datagrams + result.recorder["dropped_datagrams"] == result.statistics["datagrams"]


# -- item 5: junk naming a configured node cannot grow memory ----------------------------------------
def test_the_waiting_index_is_bounded_in_bytes_and_counts_what_it_sheds(tmp_path):
    bound = 1 << 20
    rec = Recorder(tmp_path / "junk.h5", fast_body(), recent_bytes=bound, flush_interval=1.0, clock=lambda: 0.0)
    junk = [bytes([1, 1, k & 0xFF, (k >> 8) & 0xFF]) + bytes(96) for k in range(4096)]
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    n = 100_000
    for k in range(n):
        rec.on_datagram(Datagram(junk[k % 4096], 1000.0 + k * 1e-4))  # 10 s of 10,000 junk datagrams/s
        if k % 10_000 == 9_999:
            rec.flush()
    grown = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    recent = rec._writing.batch_writer.recent  # the writer's index (inline writer: this process)
    assert recent.nbytes <= bound
    assert rec.shed_datagrams + recent.held() == n
    assert rec.shed_datagrams > n // 2
    # 100,000 datagrams × ~300 B held would be 30 MB; the bound keeps it near 1 MiB.
    assert grown < 4 * bound, grown
    rec.close()
    assert len(read_datagrams(tmp_path / "junk.h5")) == n  # shed from the index, not from the recording
