"""The batched receive path: decode_many = decode_packet, feed_batch = feed one by one, the UDP batch reader."""

import asyncio
import time

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import (
    DatagramQueue,
    Receiver,
    ReceiverSettings,
    UdpSender,
    UpdateCollector,
    VirtualClock,
    arm_body,
    encode_packet,
    open_udp_receiver,
    packets_from_counts,
)
from wsnmocap.streaming.batch_decode import decode_many
from wsnmocap.streaming.transports import Datagram
from wsnmocap.streaming.wire import DecodeError, decode_packet

P = 6
PERIOD = P / 50.0
H, F = 1, 2


def counts(seed: int, n_packets: int, p: int = P) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(-32768, 32768, size=(n_packets * p, 9)).astype(np.int16)


def _reference(d):
    try:
        return decode_packet(d)
    except DecodeError as exc:
        return exc


def _same(a, b) -> bool:
    if isinstance(a, DecodeError) or isinstance(b, DecodeError):
        return type(a) is type(b) and (a.reason, a.node_hint) == (b.reason, b.node_hint)
    return a == b and a.version == b.version and a.raw.dtype == b.raw.dtype and a.raw.shape == b.raw.shape


def _mangle(kind: str, b: bytes, r: int) -> bytes:
    if kind == "flip":
        i = r % len(b)
        return b[:i] + bytes([b[i] ^ (1 + r % 255)]) + b[i + 1 :]
    if kind == "cut":
        return b[: r % len(b)]
    if kind == "long":
        return b + bytes(r % 40)
    if kind == "version":
        return bytes([2 + r % 250]) + b[1:]
    return b


@settings(max_examples=60, deadline=None)
@given(items=st.lists(st.tuples(st.integers(1, 6), st.sampled_from(["ok", "ok", "ok", "flip", "cut", "long", "version"]),
                                st.integers(0, 2**31)), min_size=0, max_size=60))
def test_decode_many_equals_decode_packet_datagram_by_datagram(items):
    datas = []
    for k, (p, kind, r) in enumerate(items):
        pk = packets_from_counts(r % 256, counts(r, 1, p), p, seq0=k * 7, counter0=r % 65536)[0]
        datas.append(_mangle(kind, encode_packet(pk), r))
    got = decode_many(datas)
    assert len(got) == len(datas)
    for d, g in zip(datas, got):
        assert _same(g, _reference(d)), d


def test_decode_many_takes_any_bytes_like_input_as_decode_packet_does():
    pk = packets_from_counts(3, counts(0, 8), P)
    datas = [memoryview(encode_packet(p)) for p in pk[:4]] + [bytearray(encode_packet(p)) for p in pk[4:]] + [None, 12]
    for d, g in zip(datas, decode_many(datas)):
        assert _same(g, _reference(d))


# -- feed_batch --------------------------------------------------------------------------------------


def _stream(seed: int):
    """(arrival, bytes) of a humerus/forearm pair with loss, reordering, duplicates, corruption, junk, unknown nodes."""
    rng = np.random.default_rng(seed)
    rec = simulate_arm(RandomMotion(seed=seed % 7, length=8.0), seed=5)
    items = []
    for node, seg in ((H, "humerus"), (F, "forearm")):
        n = rec[seg]
        c = np.hstack([n.gyr_counts, n.acc_counts, n.mag_counts])
        for k, pk in enumerate(packets_from_counts(node, c, P, seq0=int(rng.integers(0, 65536)))):
            if rng.random() < 0.1:
                continue  # lost
            t = 100.0 + (k + 1) * PERIOD + node * 0.01 + rng.uniform(0, 3 * PERIOD)  # jitter reorders
            b = encode_packet(pk)
            items.append((t, b))
            if rng.random() < 0.05:
                items.append((t + 0.05, b))  # duplicate
            if rng.random() < 0.05:
                items.append((t + 0.01, _mangle("flip", b, int(rng.integers(0, 2**31)))))
    items += [(100.0 + rng.uniform(0, 8.0), b) for b in (b"junk", bytes(40), encode_packet(packets_from_counts(77, counts(1, 1), P)[0]))]
    items.sort(key=lambda x: x[0])
    return items


def _run(items, sizes=None, timeout=0.3):
    clock = VirtualClock()
    col = UpdateCollector()
    rx = Receiver(arm_body(receiver=ReceiverSettings(reorder_packets=3, reorder_timeout=timeout)), clock=clock, listeners=[col])
    if sizes is None:
        for t, b in items:
            clock.advance_to(t)
            rx.feed(b, t, "test")
    else:
        i = 0
        for n in sizes:
            part = items[i : i + n]
            i += n
            if part:
                clock.advance_to(part[-1][0])
                rx.feed_batch([Datagram(b, t, "test") for t, b in part])
    rx.flush()
    return rx, col


_SEGMENT_FIELDS = ("node_id", "segment", "seq", "session", "lam", "arrival_time")
_SEGMENT_ARRAYS = ("sample_index", "t", "q", "in_gap", "saturated")


def _stats(rx):
    s = rx.statistics()
    for node in s["nodes"].values():  # publication times differ: a batch is published when it has been read
        node.pop("latency_p50_s")
        node.pop("latency_p99_s")
    s.pop("joint_updates")  # the batched path updates a joint once per batch
    return s


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), batch=st.integers(1, 64), timeout=st.sampled_from([None, 0.3]))
def test_feed_batch_gives_bit_identical_estimates_to_feeding_one_by_one(seed, batch, timeout):
    items = _stream(seed)
    rng = np.random.default_rng(seed)
    sizes = list(rng.integers(1, batch + 1, size=len(items)))
    rx1, one = _run(items, timeout=timeout)
    rx2, many = _run(items, sizes, timeout=timeout)
    assert len(one.segments) == len(many.segments) > 0
    # Per node the same updates in the same order (between nodes the order may differ: tests/test_receiver_batch.py).
    for node in (H, F):
        ua = [u for u in one.segments if u.node_id == node]
        ub = [u for u in many.segments if u.node_id == node]
        assert len(ua) == len(ub) > 0
        for a, b in zip(ua, ub):
            assert all(getattr(a, f) == getattr(b, f) for f in _SEGMENT_FIELDS)
            assert all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True) for f in _SEGMENT_ARRAYS)
    ja, jb = one.joint_arrays("elbow"), many.joint_arrays("elbow")
    assert ja["t"].size > 0 and all(np.array_equal(ja[k], jb[k], equal_nan=True) for k in ja)
    assert [(d.data, d.arrival_time, d.source) for d in one.datagrams] == [(d.data, d.arrival_time, d.source) for d in many.datagrams]
    assert _stats(rx1) == _stats(rx2)


def test_feed_batch_survives_bad_arrival_times_like_feed():
    pks = packets_from_counts(H, counts(3, 12), P)
    items = [(float("nan") if k == 3 else 100.0 + k * PERIOD, encode_packet(p)) for k, p in enumerate(pks)]
    rx1, one = _run(items)
    rx2, many = _run(items, [len(items)])
    assert [u.seq for u in one.segments] == [u.seq for u in many.segments]
    assert _stats(rx1) == _stats(rx2)


# -- the UDP batch reader and the queue ------------------------------------------------------------


def test_udp_batches_reach_the_queue_in_order_with_their_source():
    pks = packets_from_counts(H, counts(4, 200), P)

    async def main():
        q = DatagramQueue(maxsize=1000)
        udp = await open_udp_receiver(None, "127.0.0.1", 0, batch_callback=q.put_many)
        with UdpSender(*udp.address) as tx:
            for p in pks:
                tx.send(encode_packet(p))  # no yield: the datagrams pile up in the socket
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < len(pks) and time.monotonic() < deadline:
            got += await asyncio.wait_for(q.get_batch(), 5.0)
        batches = udp.protocol.batches
        udp.close()
        return got, batches

    got, batches = asyncio.run(main())
    assert [decode_packet(d.data) for d in got] == pks
    assert all(d.source.startswith("udp:127.0.0.1:") for d in got)
    assert np.all(np.diff([d.arrival_time for d in got]) >= 0)
    assert batches < len(pks)  # drained many per wake-up


def test_queue_put_many_drops_the_oldest_beyond_maxsize_and_get_batch_takes_all():
    async def main():
        q = DatagramQueue(maxsize=5)
        q.put_many([Datagram(bytes([i]), float(i)) for i in range(8)])
        first = await q.get_batch(max_items=2)
        rest = await q.get_batch()
        return q, first, rest

    q, first, rest = asyncio.run(main())
    assert q.dropped == 3 and q.qsize() == 0
    assert [d.data[0] for d in first] == [3, 4] and [d.data[0] for d in rest] == [5, 6, 7]
