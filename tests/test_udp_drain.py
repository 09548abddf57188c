"""UdpBatchReader: the drain bound per wake-up, nothing lost across it, and honest arrival times.

Arrival must never be later than the datagram was there to be read: with the kernel's receive stamps
(Linux SO_TIMESTAMPNS) a datagram that waited in the socket keeps the time it arrived; without them, a
datagram left behind by a read that stopped at the bound keeps (at most) the time of that read.
"""

import asyncio
import math
import socket
import struct
import sys
import time

import pytest

from wsnmocap.streaming import udp as tr
from wsnmocap.streaming.udp import UdpBatchReader, open_udp_receiver


def _pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return rx, tx


def _send(tx, rx, payloads):
    for p in payloads:
        tx.sendto(p, rx.getsockname())
    time.sleep(0.02)  # loopback delivers synchronously; a margin for a loaded machine


@pytest.mark.parametrize("kernel", [False, True])
def test_a_backlog_comes_out_in_bounded_reads_in_order_and_complete(kernel):
    rx, tx = _pair()
    try:
        reader = UdpBatchReader(rx, None, batch_callback=lambda b: None, max_batch=64, kernel_timestamps=kernel)
        payloads = [b"p%05d" % i for i in range(300)]
        _send(tx, rx, payloads)
        reads = []
        while batch := reader.read_batch():
            reads.append(batch)
        assert [len(b) for b in reads] == [64, 64, 64, 64, 44]
        assert [d.data for b in reads for d in b] == payloads  # nothing lost or reordered across the bound
        assert reader.full_batches == 4
        times = [d.arrival_time for b in reads for d in b]
        assert all(b >= a for a, b in zip(times, times[1:]))
        assert all(d.source == f"udp:127.0.0.1:{tx.getsockname()[1]}" for b in reads for d in b)
    finally:
        rx.close()
        tx.close()


async def _receiver_sent_to(pattern: bytes, n: int):
    """An event-loop UDP receiver read at most 16 datagrams at a time, and n datagrams (pattern % i) sent to it."""
    got = []
    udp = await open_udp_receiver(None, batch_callback=got.append, max_batch=16)
    udp.transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for i in range(n):
        tx.sendto(pattern % i, udp.address)
    return udp, got, tx


def test_the_event_loop_reader_counts_reads_and_reads_at_the_bound():
    async def main():
        udp, got, tx = await _receiver_sent_to(b"x%03d", 100)
        deadline = time.monotonic() + 5
        while sum(map(len, got)) < 100 and time.monotonic() < deadline:
            await asyncio.sleep(0.005)
        tx.close()
        udp.close()
        return got, udp.protocol

    got, reader = asyncio.run(main())
    assert [d.data for b in got for d in b] == [b"x%03d" % i for i in range(100)]
    assert max(map(len, got)) <= 16
    assert reader.datagrams == 100 and reader.batches == len(got)
    assert reader.full_batches == sum(len(b) == 16 for b in got) >= 100 // 16 - 1


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="kernel receive stamps: Linux SO_TIMESTAMPNS")
def test_kernel_stamps_keep_the_time_a_datagram_waited_in_the_socket():
    rx, tx = _pair()
    try:
        stamped = UdpBatchReader(rx, None, batch_callback=lambda b: None)  # default: kernel stamps on time.monotonic
        assert stamped.kernel_timestamps
        t0 = time.monotonic()
        _send(tx, rx, [b"a"] * 5)
        t1 = time.monotonic()
        time.sleep(0.15)  # the loop is busy elsewhere: they wait in the socket
        batch = stamped.read_batch()
        t_read = time.monotonic()
        assert len(batch) == 5
        for d in batch:
            assert t0 - 0.002 <= d.arrival_time <= t1 + 0.002  # when they arrived, not when they were read
        assert t_read - batch[-1].arrival_time > 0.1
        # Read-time stamps (the fallback) would have hidden the 150 ms.
        rx.setsockopt(socket.SOL_SOCKET, tr._SO_TIMESTAMPNS, 0)
        plain = UdpBatchReader(rx, None, batch_callback=lambda b: None, kernel_timestamps=False)
        _send(tx, rx, [b"b"])
        t2 = time.monotonic()
        time.sleep(0.05)
        (d,) = plain.read_batch()
        assert d.arrival_time >= t2 + 0.05
    finally:
        rx.close()
        tx.close()


class _FakeSocket:
    """recvmsg/recvfrom over a list of (bytes, kernel stamp in s on the realtime clock or None); then EAGAIN."""

    def __init__(self):
        self.queue = []
        self.options = {}

    def setsockopt(self, level, name, value):
        self.options[(level, name)] = value

    def recvmsg(self, size, ancsize):
        if not self.queue:
            raise BlockingIOError
        data, stamp = self.queue.pop(0)
        anc = [] if stamp is None else [(socket.SOL_SOCKET, tr._SO_TIMESTAMPNS,
                                         struct.pack("@ll", int(stamp // 1), int(round(stamp % 1 * 1e9))))]
        return data, anc, 0, ("10.0.0.9", 4000)

    def recvfrom(self, size):
        if not self.queue:
            raise BlockingIOError
        return self.queue.pop(0)[0], ("10.0.0.9", 4000)


@pytest.mark.skipif(tr._SO_TIMESTAMPNS is None, reason="kernel receive stamps: Linux SO_TIMESTAMPNS")
def test_kernel_stamps_are_kept_between_the_last_empty_socket_and_the_read(monkeypatch):
    """A stamp from a realtime clock that jumped is clamped: never after the read, never before the socket was last
    found empty (every datagram queued now came later)."""
    now = {"mono": 100.0, "real": 5000.0}
    monkeypatch.setattr(tr.time, "time", lambda: now["real"])
    clock = lambda: now["mono"]  # noqa: E731
    sock = _FakeSocket()
    reader = UdpBatchReader(sock, None, clock=clock, batch_callback=lambda b: None, kernel_timestamps=True)
    assert reader.kernel_timestamps and sock.options[(socket.SOL_SOCKET, tr._SO_TIMESTAMPNS)] == 1
    sock.queue = [(b"early", 4999.25), (b"future", 5003.0), (b"none", None)]
    a, b, c = reader.read_batch()  # found empty at its end: at mono 100
    assert a.arrival_time == pytest.approx(99.25, abs=1e-6)  # 0.75 s in the socket, kept
    assert b.arrival_time == 100.0  # after the read: clamped to it
    assert c.arrival_time == 100.0  # no stamp: the read time
    now.update(mono=101.0, real=5001.0)
    sock.queue = [(b"stale", 5000.5), (b"ok", 5000.75)]  # 5000.5 real = 100.5 mono: fine; 99.0 would not be
    sock.queue.insert(0, (b"before-empty", 4999.0))
    x, y, z = reader.read_batch()
    assert x.arrival_time == 100.0  # before the socket was last found empty (mono 100): clamped up to it
    assert y.arrival_time == pytest.approx(100.5, abs=1e-6) and z.arrival_time == pytest.approx(100.75, abs=1e-6)


@pytest.mark.skipif(tr._SO_TIMESTAMPNS is None, reason="kernel receive stamps: Linux SO_TIMESTAMPNS")
def test_kernel_stamps_keep_the_kernels_order_when_one_was_clamped_to_its_read(monkeypatch):
    """A stamp the offset's error puts after its read is clamped to the read; the next datagram's stamp may then
    fall before that: it gets the one before it (the kernel queues in arrival order), in one read and across a
    read that stopped at the bound. (Seen in a clean-clone run: test_udp_loopback_end_to_end's arrivals went
    back by microseconds.)"""
    now = {"mono": 100.0, "real": 5000.0}
    monkeypatch.setattr(tr.time, "time", lambda: now["real"])
    sock = _FakeSocket()
    reader = UdpBatchReader(sock, None, clock=lambda: now["mono"], batch_callback=lambda b: None, max_batch=3,
                            kernel_timestamps=True)
    sock.queue = [(b"a", 4999.9), (b"b", 5000.00002), (b"c", 4999.99999), (b"d", 4999.999995), (b"e", 5000.0)]
    first = reader.read_batch()  # stops at the bound: d and e stay in the socket
    assert [d.arrival_time for d in first] == [pytest.approx(99.9, abs=1e-6), 100.0, 100.0]
    now.update(mono=100.5, real=5000.5)
    second = reader.read_batch()
    assert [d.arrival_time for d in second] == [100.0, 100.0]  # stamps before c's arrival: c's, not earlier
    now.update(mono=101.0, real=5001.0)
    sock.queue = [(b"f", 5000.75)]  # after the socket was found empty (mono 100.5)
    (f,) = reader.read_batch()
    assert f.arrival_time == pytest.approx(100.75, abs=1e-6)  # a stamp in order is kept as it is


def test_without_kernel_stamps_datagrams_left_at_the_bound_keep_the_time_of_that_read():
    now = [1.0]
    sock = _FakeSocket()
    reader = UdpBatchReader(sock, None, clock=lambda: now[0], batch_callback=lambda b: None, max_batch=4)
    assert not reader.kernel_timestamps  # not time.monotonic: the kernel's stamps cannot be brought onto it
    sock.queue = [(b"%d" % i, None) for i in range(10)]
    first = reader.read_batch()
    assert [d.arrival_time for d in first] == [1.0] * 4 and reader.full_batches == 1
    now[0] = 2.0
    second = reader.read_batch()  # these were there at 1.0 already: not stamped later
    assert [d.arrival_time for d in second] == [1.0] * 4 and reader.full_batches == 2
    now[0] = 3.0
    third = reader.read_batch()  # the last two, and the socket is empty again
    assert [d.data for d in third] == [b"8", b"9"] and [d.arrival_time for d in third] == [1.0, 1.0]
    now[0] = 4.0
    sock.queue = [(b"new", None)]
    (d,) = reader.read_batch()
    assert d.arrival_time == 4.0  # a fresh datagram after an empty socket: its read time
    assert reader.full_batches == 2


def test_max_batch_is_checked():
    sock = _FakeSocket()
    with pytest.raises(ValueError, match="max_batch"):
        UdpBatchReader(sock, None, batch_callback=lambda b: None, max_batch=0)
    with pytest.raises(ValueError, match="max_batch"):
        asyncio.run(open_udp_receiver(None, batch_callback=lambda b: None, max_batch=0))
    assert math.isfinite(tr.MAX_BATCH) and tr.MAX_BATCH >= 1


def test_closing_hands_on_what_the_bound_left_in_the_socket():
    """Nothing lost across the bound at the end either: a session closes its sockets, then processes its queue."""

    async def main():
        udp, got, tx = await _receiver_sent_to(b"c%03d", 300)
        tx.close()
        udp.close()  # before the loop read any of them
        return got, udp.protocol

    got, reader = asyncio.run(main())
    assert [d.data for b in got for d in b] == [b"c%03d" % i for i in range(300)]
    assert max(map(len, got)) == 16 and reader.datagrams == 300 and reader.closed.is_set()


def test_the_wall_clock_offset_skips_preempted_readings_and_follows_steps(monkeypatch):
    """The offset of the kernel's CLOCK_REALTIME stamps: a reading with the two clock() calls far apart (preempted)
    is not taken over a clean one, a change under 1 ms is noise (kept: stamps stay in the kernel's order), a step is
    followed."""
    mono = [[100.0, 100.0]]  # the two clock() values of the next reading
    real = [5000.0]
    monkeypatch.setattr(tr.time, "time", lambda: real[0])
    calls = []

    def clock():
        pair = mono[0]
        calls.append(pair[len(calls) % 2])
        return calls[-1]

    reader = UdpBatchReader(_FakeSocket(), None, clock=clock, batch_callback=lambda b: None, kernel_timestamps=True)

    def reading(m1, m2, r):
        calls.clear()
        mono[0], real[0] = [m1, m2], r
        return reader._realtime_offset()

    assert reading(100.0, 100.01, 5000.0) == pytest.approx(4899.995)  # preempted, but the only one so far
    assert reading(101.0, 101.00001, 5001.0) == pytest.approx(4900.0, abs=1e-5)  # clean: replaces it
    assert reading(102.0, 102.00001, 5002.0005) == pytest.approx(4900.0, abs=1e-5)  # 0.5 ms off: noise, kept
    assert reading(103.0, 103.2, 5013.0) == pytest.approx(4900.0, abs=1e-5)  # preempted: not taken
    assert reading(104.0, 104.00001, 5014.0) == pytest.approx(4910.0, abs=1e-5)  # a clean 10 s step: followed

