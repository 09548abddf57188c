"""The batched receive path (Receiver.feed_batch and its fast lane) against feeding the same datagrams one by one.

What is equal, stated exactly (and asserted below):

* per node, the sequence of segment updates: every field (seq, session, λ,
  arrival and publication time) and every array (q, in_gap, sample_index, t,
  saturated) bit for bit; the order of updates *between* nodes may differ;
* every counter of ``statistics()``, per node and global (latency
  percentiles included), except ``joint_updates``: the fast lane updates a
  joint once per batch, so the joint's rows are cut into other updates;
* per joint, the concatenated rows (t, angle, pitch difference, gap flag);
* the ``on_datagram`` taps and the ``bridge+fill`` corrections.

Both sides run on one virtual clock that stands at each batch's last arrival
while the batch is fed (so publication times agree), and are polled after
every batch, as the serve loop's ``consume`` does.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import skeleton as sk
from wsnmocap.calibration import Calibration, SegmentCalibration
from wsnmocap.calibration.bodyfile import Biomechanics
from wsnmocap.joints import Joint
from wsnmocap.node.wire_v2 import PacketV2
from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import (
    BodyConfig,
    NodeConfig,
    Receiver,
    ReceiverSettings,
    UpdateCollector,
    VirtualClock,
    arm_body,
    encode_packet,
    packets_from_counts,
)
from wsnmocap.streaming.batch_decode import decode_many, v1_columns
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.pinning import SourcePinning
from wsnmocap.streaming.session import with_strategy
from wsnmocap.streaming.transports import Datagram
from wsnmocap.streaming.updates import SegmentBatch
from wsnmocap.streaming.wire import Packet, SensorConfig, counts_to_si_rows

P = 6
RATE = 50.0
PERIOD = P / RATE
SRC = "udp:127.0.0.1:40000"


def arms_body(n_arms: int, receiver: ReceiverSettings | None = None, calibrated: bool = False) -> BodyConfig:
    """``n_arms`` humerus/forearm pairs (node ids 1, 2, 3, ...) with an elbow joint each."""
    base = arm_body()
    nodes, joints = [], []
    for a in range(n_arms):
        h, f = f"humerus{a}", f"forearm{a}"
        nodes += [NodeConfig(2 * a + 1, h, base.nodes[0].sensors, base.nodes[0].estimator),
                  NodeConfig(2 * a + 2, f, base.nodes[1].sensors, base.nodes[1].estimator)]
        joints.append(Joint(f"elbow{a}", h, f))
    body = BodyConfig(nodes=tuple(nodes), joints=tuple(joints), rate=RATE, samples_per_packet=P,
                      receiver=receiver or ReceiverSettings(), name="arms")
    if calibrated:
        body = arm_body(receiver=receiver)
        cal = Calibration({"forearm": SegmentCalibration("forearm", (np.cos(0.2), 0.0, np.sin(0.2), 0.0), "functional")})
        object.__setattr__(body, "biomechanics", Biomechanics(sk.body_model("arm"), cal))
    return body


def node_counts(body: BodyConfig, seed: int, seconds: float) -> dict[int, np.ndarray]:
    """Simulated arm counts per node id."""
    out = {}
    for a in range(0, len(body.nodes), 2):
        rec = simulate_arm(RandomMotion(seed=seed + a, length=seconds), seed=seed + a)
        for node, seg in zip(body.nodes[a:a + 2], ("humerus", "forearm")):
            r = rec[seg]
            out[node.node_id] = node.sensors.to_counts(r.gyr, r.acc, r.mag)
    return out


def _v2_of(p: Packet) -> bytes:
    raw = p.raw.copy()
    raw[:, 3:] = np.clip(raw[:, 3:], -2048, 2047)
    return encode_packet(PacketV2(p.node_id, p.seq, p.counter, raw, np.array([16384, 0, 0, 0], dtype=np.int16)))


def stream(body: BodyConfig, seed: int, seconds: float = 5.0, *, loss=0.0, jitter=0.0, dup=0.0, corrupt=0.0, junk=0,
           unknown=0, restart=False, v2=0.0, zeros=False, wild=False, spoof=False) -> list[tuple[float, bytes, str]]:
    """(arrival, bytes, source) of every node of ``body``, sorted by arrival, with the named impairments."""
    rng = np.random.default_rng(seed)
    items = []
    for node_id, c in node_counts(body, seed, seconds).items():
        c = c.copy()
        if zeros:
            c[: 6 * P] = 0  # the filter cannot start (no gravity): NaN rows, the estimator's generic path
            c[40 * P: 42 * P] = 0
        if wild:
            c[20 * P: 24 * P] = rng.integers(-32768, 32768, size=(4 * P, 9))  # saturated, any values
        pks = packets_from_counts(node_id, c, P, seq0=int(rng.integers(0, 65536)), counter0=int(rng.integers(0, 65536)))
        if restart and node_id % 2 == 1:
            cut = len(pks) // 2
            pks = pks[:cut] + [Packet(node_id, k, k * P, p.raw) for k, p in enumerate(pks[cut:])]
        for k, p in enumerate(pks):
            if rng.random() < loss:
                continue
            t = 100.0 + (k + 1) * PERIOD + node_id * 0.003 + rng.uniform(0, jitter)
            b = _v2_of(p) if rng.random() < v2 else encode_packet(p)
            items.append((t, b, SRC))
            if rng.random() < dup:
                items.append((t + rng.uniform(0, 0.2), b, SRC))
            if rng.random() < corrupt:
                i = int(rng.integers(0, len(b)))
                items.append((t + 0.001, b[:i] + bytes([b[i] ^ 0x5A]) + b[i + 1:], SRC))
            if spoof and k % 7 == 3:
                ahead = Packet(node_id, (p.seq + 1) % 65536, (p.counter + P) % 65536, p.raw)
                items.append((t + 0.002, encode_packet(ahead), "udp:127.0.0.1:40999"))
    end = 100.0 + seconds
    items += [(float(rng.uniform(100, end)), rng.bytes(int(rng.integers(1, 130))), SRC) for _ in range(junk)]
    items += [(float(rng.uniform(100, end)), encode_packet(Packet(200 + i % 5, i, i * P, np.zeros((P, 9), np.int16))), SRC)
              for i in range(unknown)]
    items.sort(key=lambda x: x[0])
    return items


class BatchTap:
    """A listener taking batches only (it gets per-datagram releases and ``feed`` datagrams as batches of one)."""

    def __init__(self):
        self.batches = []
        self.datagram_lists = []

    def on_segment_batch(self, batch):
        self.batches.append(batch)

    def on_datagram_batch(self, datagrams):
        self.datagram_lists.append(list(datagrams))


def run(body, items, size: int, batched: bool = True, between=None):
    """Feed ``items`` through source pinning in parts of ``size``: each part with ``feed_batch`` or one by one; poll after each.

    ``between(receiver, t)``, when given, runs before each part (``t``: its first arrival).
    """
    clock = VirtualClock()
    col, tap = UpdateCollector(), BatchTap()
    rx = Receiver(body, clock=clock, listeners=[col, tap])
    pins = SourcePinning(rx)
    for i in range(0, len(items), size):
        part = items[i:i + size]
        if between is not None:
            between(rx, part[0][0])
        feed_part(pins, clock, part, batched)
    pins.flush()
    return pins, col, tap


def feed_part(pins, clock, part, batched: bool) -> None:
    """One part of ``(arrival, bytes, source)`` items into ``pins`` (``feed_batch`` or one by one), then a poll."""
    clock.advance_to(part[-1][0])  # the clock stands at the part's last arrival while it is fed
    ds = [Datagram(b, t, s) for t, b, s in part]
    if batched:
        pins.feed_batch(ds)
    else:
        for d in ds:
            pins.feed_datagram(d)
    pins.poll()


_FIELDS = ("node_id", "segment", "seq", "session", "lam", "arrival_time", "published_time")
_ARRAYS = ("sample_index", "t", "q", "in_gap", "saturated")


def per_node(updates) -> dict[int, list]:
    out: dict[int, list] = {}
    for u in updates:
        out.setdefault(u.node_id, []).append(u)
    return out


def assert_same_updates(a_list, b_list) -> None:
    a, b = per_node(a_list), per_node(b_list)
    assert a.keys() == b.keys()
    for node in a:
        assert len(a[node]) == len(b[node]), node
        for x, y in zip(a[node], b[node]):
            assert all(getattr(x, f) == getattr(y, f) for f in _FIELDS), (node, x.seq, y.seq)
            for f in _ARRAYS:
                u, v = getattr(x, f), getattr(y, f)
                assert u.dtype == v.dtype and u.shape == v.shape, (node, f)
                assert np.array_equal(u.view(np.uint8), v.view(np.uint8)), (node, x.seq, f)  # bit for bit, NaN and -0.0 too


def _stats(pins):
    s = pins.statistics()
    s.pop("joint_updates")
    return s


def assert_equal_runs(body, items, sizes=(1, 3, 16, 64, 500), between=None) -> dict:
    for size in sizes:
        ref_pins, ref, _ = run(body, items, size, batched=False, between=between)
        assert len(ref.segments) > 0
        pins, col, tap = run(body, items, size, between=between)
        assert_same_updates(ref.segments, col.segments)
        # the batch-only listener sees the same rows as the per-update one
        assert_same_updates(col.segments, [u for b in tap.batches for u in b.updates()])
        assert _stats(ref_pins) == _stats(pins)
        for j in body.joints:
            ja, jb = ref.joint_arrays(j.name), col.joint_arrays(j.name)
            assert ja["t"].size > 0 and all(np.array_equal(ja[k], jb[k], equal_nan=True) for k in ja), j.name
            isb = [[u.isb_rad for u in c.joints if u.name == j.name and u.isb_rad is not None] for c in (ref, col)]
            assert len(isb[0]) == 0 or np.array_equal(np.vstack(isb[0]), np.vstack(isb[1]), equal_nan=True)
        taps = [(d.data, d.arrival_time, d.source) for d in ref.datagrams]
        assert taps == [(d.data, d.arrival_time, d.source) for d in col.datagrams]
        assert taps == [(d.data, d.arrival_time, d.source) for ds in tap.datagram_lists for d in ds]
        assert [(c.node_id, c.seq) for c in ref.corrections] == [(c.node_id, c.seq) for c in col.corrections]
    return ref_pins.statistics()


SCENARIOS = {
    "lossless": {},
    "ge-loss": {"loss": 0.12},
    "reordering": {"jitter": 3 * PERIOD},
    "duplicates": {"dup": 0.1, "jitter": PERIOD},
    "corrupt": {"corrupt": 0.1},
    "junk+unknown": {"junk": 300, "unknown": 30},
    "restarts": {"restart": True, "loss": 0.05},
    "v2-mixed": {"v2": 0.2},
    "nan-producing": {"zeros": True, "wild": True},
    "spoofed": {"spoof": True},
    "everything": {"loss": 0.1, "jitter": PERIOD, "dup": 0.05, "corrupt": 0.05, "junk": 100, "unknown": 10, "v2": 0.05,
                   "zeros": True, "wild": True, "spoof": True},
}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_feed_batch_equals_feeding_one_by_one(name):
    body = arms_body(3)
    stats = assert_equal_runs(body, stream(body, seed=len(name), **SCENARIOS[name]))
    nodes = stats["nodes"].values()
    assert sum(n["received"] for n in nodes) > 200
    # each scenario exercises what it names
    expect = {"ge-loss": "lost", "reordering": "reordered", "duplicates": "duplicates", "corrupt": "crc_errors",
              "restarts": "restarts", "spoofed": "conflicts", "nan-producing": "saturated_samples"}
    if name in expect:
        assert sum(n[expect[name]] for n in nodes) > 0
    if name == "junk+unknown":
        assert sum(stats["unknown_nodes"].values()) == 30 and sum(stats["decode_errors"].values()) > 250


def test_the_fast_lane_takes_the_common_case(monkeypatch):
    """Lossless in-order traffic is released by the fast lane (SegmentBatch of many packets), not one by one."""
    one_by_one = []
    plain = Receiver._publish_segment
    monkeypatch.setattr(Receiver, "_publish_segment", lambda self, ch, u: (one_by_one.append(u), plain(self, ch, u)))
    body = arms_body(3)
    items = stream(body, seed=4)
    _, col, tap = run(body, items, 64)
    # Only the first batch goes one by one: each node's first packet is held (the session starts at the lowest
    # number within the jitter window), and its later packets of that batch follow it.
    assert len(one_by_one) > 0 and max(u.arrival_time for u in one_by_one) <= items[63][0]
    assert len(col.segments) > 200 and max(len(b) for b in tap.batches) > 10


def test_feed_batch_applies_the_mounting_like_feed():
    body = arms_body(1, calibrated=True)
    assert Receiver(body)._joints[0].isb is not None  # the arm model gives the elbow ISB angles: compared too
    assert_equal_runs(body, stream(body, seed=7, loss=0.05), sizes=(1, 16, 200))


def test_feed_batch_equals_feed_for_live_bridge_fill():
    body = with_strategy(dataclasses.replace(arm_body(receiver=ReceiverSettings(jump_tolerance=None)), wire_format="v2"), "bridge+fill")
    emu = Emulator(body, load_source("sim", body, duration=8.0, seed=3), packet_format="v2", loss="ge:p=0.06,r=0.3", seed=5)
    items = sorted((100.0 + (k + 1) * PERIOD + 0.003 * plan.node_id, plan.packets[k], SRC)
                   for plan in emu.plans for k in range(len(plan.packets)) if not plan.dropped[k])
    stats = assert_equal_runs(body, items, sizes=(1, 16, 300))
    assert sum(n["lost"] for n in stats["nodes"].values()) > 0


def test_a_non_finite_filter_state_is_reset_after_the_packet_as_one_by_one():
    """The receiver's guard: a filter state gone non-finite is re-initialised after that packet, on both paths."""
    from wsnmocap.filters import layout

    done = {}

    def poison(rx, t):
        # Node 3's filter state goes NaN before the first part after 101.5 s, nodes 3 and 4 after 103 s.
        for when, nodes in ((101.5, (3,)), (103.0, (3, 4))):
            if t >= when and (id(rx), when) not in done:
                done[id(rx), when] = rx  # kept alive: no other receiver gets its id
                for node in nodes:
                    rx.estimator(node).filter._state[layout.Q] = np.nan

    body = arms_body(2)
    stats = assert_equal_runs(body, stream(body, seed=5), sizes=(1, 4, 40), between=poison)
    assert stats["nodes"][3]["filter_resets"] >= 2


def test_several_packets_of_one_node_in_a_batch_are_estimated_in_order():
    """A replay-sized batch holds many packets per node: the lane's rounds keep each estimator's order."""
    body = arms_body(1)
    items = stream(body, seed=9, seconds=8.0)
    assert_equal_runs(body, items, sizes=(len(items),))


# -- the parts -----------------------------------------------------------------------------------


def test_v1_columns_are_what_decode_packet_reads():
    rng = np.random.default_rng(3)
    good = [encode_packet(Packet(int(rng.integers(0, 256)), int(rng.integers(0, 65536)), int(rng.integers(0, 65536)),
                                 rng.integers(-32768, 32768, size=(P, 9)).astype(np.int16))) for _ in range(40)]
    other = [good[0][:-1], b"\x02" + good[1][1:], bytearray(good[2]), good[3][:5] + bytes([good[3][5] ^ 1]) + good[3][6:],
             encode_packet(Packet(1, 2, 3, np.zeros((P - 1, 9), np.int16)))]
    datas = good[:20] + other + good[20:]
    cols = v1_columns(datas, P)
    ref = decode_many(datas)
    expect = [i for i, d in enumerate(datas) if isinstance(ref[i], Packet) and ref[i].samples_per_packet == P and type(d) is bytes]
    assert cols.rows.tolist() == expect and len(expect) == 40
    for j, i in enumerate(expect):
        p = ref[i]
        assert (cols.node_id[j], cols.seq[j], cols.counter[j]) == (p.node_id, p.seq, p.counter)
        assert cols.raw[j].dtype == np.int16 and np.array_equal(cols.raw[j], p.raw)
        assert cols.crc[j] == int.from_bytes(datas[i][-2:], "little")


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 120), st.lists(st.tuples(st.binary(min_size=120, max_size=120), st.booleans()), min_size=0, max_size=12))
def test_crc_matches_is_binascii_crc_hqx_row_by_row(n, rows):
    """The compiled CRC of the receive path against ``binascii.crc_hqx`` (CRC-16/CCITT-FALSE), on rows whose CRC is
    right (made with crc_hqx) and rows of random bytes."""
    import binascii

    from wsnmocap.streaming.batch_decode import crc_matches

    datas = []
    for b, right in rows:
        body = b[: n - 2]
        datas.append(body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little") if right else b[:n])
    buf = np.frombuffer(b"".join(datas), np.uint8).reshape(len(datas), n)
    expect = [binascii.crc_hqx(d[:-2], 0xFFFF) == int.from_bytes(d[-2:], "little") for d in datas]
    assert crc_matches(buf).tolist() == expect
    assert all(expect[i] for i, (_, right) in enumerate(rows) if right)


def test_crc_matches_refuses_what_is_not_rows_of_bytes():
    from wsnmocap.streaming.batch_decode import crc_matches

    for bad in (np.zeros(8, np.uint8), np.zeros((2, 8), np.int16), np.zeros((2, 1), np.uint8)):
        with pytest.raises(ValueError, match="buf must be"):
            crc_matches(bad)


def test_counts_to_si_rows_is_to_si_saturated_bit_for_bit():
    rng = np.random.default_rng(1)
    configs = [SensorConfig(), SensorConfig(gyr_lsb=(1e-3, 2e-3, 3e-3), acc_full_scale=5.0, mag_full_scale=20.0)]
    raw = rng.integers(-1500, 1500, size=(7, P, 9)).astype(np.int16)
    raw[rng.random(raw.shape) < 0.01] = -32768  # some readings at full scale
    which = [0, 1, 1, 0, 1, 0, 0]
    v, sat = counts_to_si_rows(raw, np.array([configs[w].scale for w in which]), np.array([configs[w].limit for w in which]))
    for r, w in enumerate(which):
        g, a, m, s = configs[w].to_si_saturated(raw[r])
        assert np.array_equal(v[r], np.hstack([g, a, m])) and np.array_equal(sat[r], s)
    assert sat.any() and not sat.all()


def test_segment_batch_of_the_lane_round_trips_through_updates():
    body = arms_body(2)
    _, col, tap = run(body, stream(body, seed=2), 40)
    batch = max(tap.batches, key=len)
    again = SegmentBatch.from_updates(batch.updates())
    for f in ("node_id", "seq", "session", "lam", "arrival_time", "start", "sample_index", "t", "q", "in_gap", "saturated"):
        assert np.array_equal(getattr(batch, f), getattr(again, f), equal_nan=True), f
