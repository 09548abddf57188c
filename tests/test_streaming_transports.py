"""Framing (COBS, SLIP), serial over loop://, UDP on 127.0.0.1, replay."""

import asyncio
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.streaming import (
    Datagram,
    DatagramQueue,
    Packet,
    Receiver,
    ReceiverSettings,
    Replay,
    SerialReader,
    SerialSender,
    UdpSender,
    UpdateCollector,
    VirtualClock,
    arm_body,
    decode_packet,
    encode_packet,
    open_serial,
    open_udp_receiver,
    try_decode_packet,
)
from wsnmocap.streaming.framing import (
    CobsDeframer,
    FramingError,
    SlipDeframer,
    cobs_decode,
    cobs_encode,
    frame,
    make_deframer,
    slip_decode,
    slip_encode,
)


def packets(n, node=1, seed=0):
    rng = np.random.default_rng(seed)
    return [Packet(node, k, 6 * k, rng.integers(-2000, 2000, (6, 9)).astype(np.int16)) for k in range(n)]


# -- COBS / SLIP -----------------------------------------------------------------------------

COBS_VECTORS = [  # from the COBS paper's and common reference examples
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
    (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255)) + b"\x01"),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
]


def test_cobs_known_vectors():
    for raw, enc in COBS_VECTORS:
        assert cobs_encode(raw) == enc, raw[:8]
        assert cobs_decode(enc) == raw
    # The minimal encoding of exactly 254 non-zero bytes (no trailing 0x01 block) decodes too.
    assert cobs_decode(b"\xff" + bytes(range(1, 255))) == bytes(range(1, 255))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=1200))
def test_cobs_round_trip_has_no_zero(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(enc) == data


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600))
def test_slip_round_trip_has_no_end_byte(data):
    enc = slip_encode(data)
    assert 0xC0 not in enc
    assert slip_decode(enc) == data


def test_slip_known_escapes_and_errors():
    assert slip_encode(b"\xc0\xdb\x01") == b"\xdb\xdc\xdb\xdd\x01"
    for bad in (b"\xdb", b"\xdb\x01", b"\x01\xc0"):
        with pytest.raises(FramingError):
            slip_decode(bad)
    for bad in (b"", b"\x00", b"\x05\x01", b"\x02\x00"):
        with pytest.raises(FramingError):
            cobs_decode(bad)
    with pytest.raises(ValueError, match="framing"):
        make_deframer("hdlc")
    with pytest.raises(ValueError, match="framing"):
        frame(b"x", "hdlc")


def _chunks(stream: bytes, cuts):
    cuts = sorted({c % (len(stream) + 1) for c in cuts})
    out, last = [], 0
    for c in cuts + [len(stream)]:
        out.append(stream[last:c])
        last = c
    return out


@pytest.mark.parametrize("framing", ["cobs", "slip"])
@settings(max_examples=60, deadline=None)
@given(
    payloads=st.lists(st.binary(min_size=1, max_size=200), min_size=1, max_size=12),
    garbage=st.lists(st.binary(max_size=80), min_size=13, max_size=13),
    cuts=st.lists(st.integers(0, 10_000), max_size=30),
)
def test_deframer_resyncs_after_garbage(framing, payloads, garbage, cuts):
    # Garbage before each frame (any bytes, delimiters included) costs at most junk frames.
    stream = b"".join(g + frame(p, framing) for g, p in zip(garbage, payloads))
    de = make_deframer(framing, max_frame=64 if framing == "cobs" else 600)
    out = []
    for c in _chunks(stream, cuts):
        out += de.feed(c)
    big = [p for p in payloads if len(frame(p, framing)) - 2 > de.max_frame]
    it = iter(out)
    # Every payload that fits comes out, in order, among possible junk frames.
    for p in payloads:
        if p in big:
            continue
        assert any(x == p for x in it), p
    assert de.frames == len(out)


@pytest.mark.parametrize("framing", ["cobs", "slip"])
def test_deframer_recovers_packets_from_noise_and_a_cut_start(framing):
    pks = packets(20)
    rng = np.random.default_rng(1)
    stream = b""
    for p in pks:
        stream += rng.integers(0, 256, rng.integers(0, 40)).astype(np.uint8).tobytes() + frame(encode_packet(p), framing)
    stream = stream[7:]  # the reader joined mid-frame
    de = make_deframer(framing)
    got = []
    for i in range(0, len(stream), 13):
        got += [r for r in map(try_decode_packet, de.feed(stream[i : i + 13])) if isinstance(r, Packet)]
    assert got == pks[1:] or got == pks
    assert de.bad_frames + de.frames >= len(got)


def test_deframer_overrun_skips_to_next_delimiter():
    de = CobsDeframer(max_frame=10)
    out = de.feed(b"\x01" * 50) + de.feed(b"\x01" * 50 + b"\x00" + cobs_encode(b"ok") + b"\x00")
    assert out == [b"ok"] and de.overruns == 1
    de = SlipDeframer(max_frame=10)
    assert de.feed(b"\x01" * 30 + b"\xc0abc\xc0") == [b"abc"] and de.overruns == 1
    with pytest.raises(ValueError, match="max_frame"):
        CobsDeframer(0)


# -- serial ----------------------------------------------------------------------------------


@pytest.mark.parametrize("framing", ["cobs", "slip"])
def test_serial_loop_end_to_end(framing):
    port = open_serial("loop://", timeout=0.02)
    got = []
    reader = SerialReader(port, got.append, framing=framing)
    sender = SerialSender(port, framing)
    pks = packets(30)
    for i, p in enumerate(pks):
        if i % 7 == 3:
            port.write(b"\x13\x37 line noise \xc0\x00\xdb")
        sender.send(encode_packet(p))
    deadline = time.monotonic() + 5.0
    while len([d for d in got if isinstance(try_decode_packet(d.data), Packet)]) < len(pks) and time.monotonic() < deadline:
        reader.read_available()
    decoded = [r for r in (try_decode_packet(d.data) for d in got) if isinstance(r, Packet)]
    assert decoded == pks
    assert all(d.source.startswith("serial:") for d in got)
    t = [d.arrival_time for d in got]
    assert t == sorted(t)
    port.close()


def test_serial_reader_thread_feeds_a_receiver():
    port = open_serial("loop://", timeout=0.02)
    body = arm_body(receiver=ReceiverSettings(reorder_packets=0))
    col = UpdateCollector()
    rx = Receiver(body, listeners=[col])
    lock_got = []

    def cb(d):
        lock_got.append(d)

    reader = SerialReader(port, cb).start()
    try:
        sender = SerialSender(port)
        for p in packets(12):
            sender.send(encode_packet(p))
        deadline = time.monotonic() + 5.0
        while len(lock_got) < 12 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        reader.stop()
    assert not reader.running and reader.error is None
    for d in list(lock_got):
        rx.feed_datagram(d)
    assert rx.node_stats(1).received == 12
    assert len(col.segments) == 12
    port.close()


def test_serial_reader_survives_a_raising_callback_and_keeps_port_errors():
    port = open_serial("loop://", timeout=0.01)

    def boom(d):
        raise RuntimeError("listener bug")

    reader = SerialReader(port, boom)
    SerialSender(port).send(encode_packet(packets(1)[0]))
    for _ in range(20):
        reader.read_available()
    assert reader.callback_errors == 1 and reader.datagrams == 1
    port.close()
    reader.start()
    reader._thread.join(2.0)
    assert reader.error is not None and not reader.running
    with pytest.raises(ValueError, match="framing"):
        SerialReader(port, print, framing="x")
    with pytest.raises(ValueError, match="baudrate"):
        open_serial("loop://", baudrate=0)


# -- UDP -------------------------------------------------------------------------------------


def test_udp_loopback_end_to_end():
    pks = packets(40, node=2)

    async def main():
        col = UpdateCollector()
        rx = Receiver(arm_body(receiver=ReceiverSettings(reorder_timeout=None)), listeners=[col])
        seen = []

        def cb(d):
            seen.append(d)
            rx.feed_datagram(d)

        udp = await open_udp_receiver(cb, "127.0.0.1", 0)
        host, port = udp.address
        assert host == "127.0.0.1" and port > 0
        with UdpSender(host, port) as tx:
            for p in pks:
                tx.send(encode_packet(p))
                await asyncio.sleep(0)
            tx.send(b"garbage")
        deadline = time.monotonic() + 5.0
        while len(seen) < len(pks) + 1 and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        udp.close()
        await asyncio.wait_for(udp.protocol.closed.wait(), 2.0)
        rx.flush()
        return seen, rx, col

    seen, rx, col = asyncio.run(main())
    assert len(seen) == len(pks) + 1
    assert [decode_packet(d.data) for d in seen[:-1]] == pks  # loopback keeps the order
    assert all(d.source.startswith("udp:127.0.0.1:") for d in seen)
    assert np.all(np.diff([d.arrival_time for d in seen]) >= 0)
    st = rx.statistics()
    assert st["decode_errors"]["short"] == 1
    assert st["nodes"][2]["received"] == len(pks) and st["nodes"][2]["lost"] == 0
    assert sum(len(u) for u in col.segments) == 6 * len(pks)


def test_udp_into_queue_and_consume_task():
    from wsnmocap.streaming import consume

    pks = packets(10, node=1)

    async def main():
        q = DatagramQueue(maxsize=100, loop=asyncio.get_running_loop())
        rx = Receiver(arm_body())
        stop = asyncio.Event()
        task = asyncio.create_task(consume(q, rx, poll_interval=0.02, stop=stop))
        udp = await open_udp_receiver(q.put, "127.0.0.1", 0)
        with UdpSender(*udp.address) as tx:
            for p in pks:
                tx.send(encode_packet(p))
        deadline = time.monotonic() + 5.0
        while rx.stats.datagrams < len(pks) and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        stop.set()
        await asyncio.wait_for(task, 2.0)
        udp.close()
        return rx

    rx = asyncio.run(main())
    # consume() flushes on stop, so even the packets held for the window are released.
    assert rx.node_stats(1).received == len(pks)
    assert rx.pending(1) == 0


def test_serial_thread_into_the_event_loop_through_the_queue():
    from wsnmocap.streaming import consume

    pks = packets(15, node=2)
    port = open_serial("loop://", timeout=0.01)

    async def main():
        q = DatagramQueue(loop=asyncio.get_running_loop())
        rx = Receiver(arm_body())
        stop = asyncio.Event()
        task = asyncio.create_task(consume(q, rx, poll_interval=0.02, stop=stop))
        reader = SerialReader(port, q.put_threadsafe).start()
        sender = SerialSender(port)
        for p in pks:
            sender.send(encode_packet(p))
        deadline = time.monotonic() + 5.0
        while rx.stats.datagrams < len(pks) and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        reader.stop()
        stop.set()
        await asyncio.wait_for(task, 2.0)
        return rx

    rx = asyncio.run(main())
    port.close()
    assert rx.node_stats(2).received == len(pks) and rx.stats.internal_errors == 0
    with pytest.raises(RuntimeError, match="loop"):
        DatagramQueue().put_threadsafe(Datagram(b"", 0.0))


def test_datagram_queue_drops_oldest():
    async def main():
        q = DatagramQueue(maxsize=3)
        for i in range(5):
            q.put(Datagram(bytes([i]), float(i)))
        out = [q.get_nowait().data[0] for _ in range(3)]
        return out, q.dropped, q.get_nowait()

    out, dropped, empty = asyncio.run(main())
    assert out == [2, 3, 4] and dropped == 2 and empty is None
    with pytest.raises(ValueError, match="maxsize"):
        DatagramQueue(0)


def test_udp_sender_validates_port():
    with pytest.raises(ValueError, match="port"):
        UdpSender("127.0.0.1", 0)


# -- replay ----------------------------------------------------------------------------------


def test_replay_fast_with_virtual_clock_and_skips_bad_items():
    items = [(0.1, b"a"), (0.2, b"b"), ("x", b"c"), (0.15, b"d"), (float("nan"), b"e"), (0.3, bytearray(b"f")), (0.4,)]
    rp = Replay(items)
    seen = []
    for d in rp:
        seen.append((d.arrival_time, d.data, rp.clock()))
    assert seen == [(0.1, b"a", 0.1), (0.2, b"b", 0.2), (0.3, b"f", 0.3)]
    assert rp.skipped == 4 and rp.yielded == 3
    with pytest.raises(ValueError, match="speed"):
        Replay([], speed=0)


def test_replay_realtime_paces_and_restamps():
    items = [(100.0 + 0.05 * k, bytes([k])) for k in range(5)]
    wall = VirtualClock(7.0)
    sleeps = []

    def sleep(s):
        sleeps.append(s)
        wall.now += s

    out = list(Replay(items, realtime=True, speed=2.0, wall_clock=wall, sleep=sleep))
    assert [d.data for d in out] == [bytes([k]) for k in range(5)]
    assert [d.arrival_time for d in out] == pytest.approx([7.0 + 0.025 * k for k in range(5)])
    assert sum(sleeps) == pytest.approx(0.1)


def test_replay_drives_a_receiver_like_live_arrival():
    pks = packets(25, node=1)
    items = [(10.0 + 0.12 * k, encode_packet(p)) for k, p in enumerate(pks)]
    live = UpdateCollector()
    rx = Receiver(arm_body(), clock=VirtualClock(), listeners=[live])
    for t, b in items:
        rx.clock.advance_to(t)
        rx.feed(b, t)
    rp = Replay(items)
    col = UpdateCollector()
    rx2 = Receiver(arm_body(), clock=rp.clock, listeners=[col])

    async def main():
        return await rp.run(rx2)

    assert asyncio.run(main()) == 25
    a, b = live.segment_arrays("humerus"), col.segment_arrays("humerus")
    assert np.array_equal(a["q"], b["q"], equal_nan=True) and np.array_equal(a["t"], b["t"])
    assert [u.published_time for u in live.segments] == [u.published_time for u in col.segments]
    # Latency on the virtual clock is the jitter-buffer hold: 0 once the window has filled.
    assert rx2.node_stats(1).latency_percentiles((50,))[0] == 0.0
