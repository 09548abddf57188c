"""Receiver: sequencing, jitter buffer, restarts, isolation, statistics, and equality with the batch estimator."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wsnmocap import joints
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.loss import inject
from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import (
    EstimatorConfig,
    Packet,
    Receiver,
    ReceiverSettings,
    UpdateCollector,
    VirtualClock,
    arm_body,
    encode_packet,
    packets_from_counts,
)
from wsnmocap.streaming.wire import SensorConfig

RATE = 50.0
P = 6
DT = 1.0 / RATE
PERIOD = P / RATE  # one packet every 0.12 s
H, F = 1, 2  # node ids: humerus, forearm


@pytest.fixture(scope="module")
def rec():
    return simulate_arm(RandomMotion(seed=2, length=24.0), seed=5)  # 1200 samples, 200 packets per node


def counts_of(rec, seg):
    n = rec[seg]
    return np.hstack([n.gyr_counts, n.acc_counts, n.mag_counts])


def body(**rs):
    est = rs.pop("estimator", None)
    return arm_body(estimator=est, receiver=ReceiverSettings(**rs))


def in_order(pks, t0=100.0, keep=None, offset=0.0):
    """(arrival, bytes) of packets ``pks`` sent every 0.12 s, without the lost ones."""
    keep = np.ones(len(pks), bool) if keep is None else keep
    return [(t0 + offset + (k + 1) * PERIOD, encode_packet(p)) for k, p in enumerate(pks) if keep[k]]


def run(bd, stream, clock=None, flush=True):
    clock = clock or VirtualClock()
    col = UpdateCollector()
    rx = Receiver(bd, clock=clock, listeners=[col])
    for t, b in stream:
        clock.advance_to(t)
        rx.feed(b, t)
    if flush:
        rx.flush()
    return rx, col


def batch(est_cfg, counts, keep, sensors=SensorConfig()):
    """LossTolerantEstimator.run over the samples from the first to the last received packet."""
    idx = np.flatnonzero(keep)
    k0, k1 = idx[0], idx[-1]
    c = counts[k0 * P : (k1 + 1) * P]
    received = np.repeat(keep[k0 : k1 + 1], P)
    gyr, acc, mag = sensors.to_si(c)
    return est_cfg.build().run(gyr, acc, mag, dt=DT, received=received)


def check_invariants(rx):
    s = rx.statistics()
    total = sum(s["decode_errors"].values()) + sum(s["unknown_nodes"].values())
    for nid, n in s["nodes"].items():
        total += n["packets"] + n["wrong_size"]
        assert n["packets"] == n["received"] + n["duplicates"] + n["late"] + n["stale"] + n["pending"], (nid, n)
        assert sum(k * v for k, v in n["burst_lengths"].items()) == n["lost"]
        assert n["reordered"] <= n["received"]
        assert n["filter_resets"] == 0
    assert total == s["datagrams"]
    assert s["internal_errors"] == 0 and s["listener_errors"] == 0


# -- the key equivalence ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "filt,strategy,gap_output",
    [("madgwick", "slerp", "hold"), ("madgwick", "hold", "predict"), ("mahony", "interp+slerp", "hold"),
     ("ekf", "ekf+slerp", "predict"), ("madgwick", "adaptive-gain", "hold"), ("madgwick", "dt-stretch+slerp", "hold")],
)
def test_receiver_equals_batch_estimator_on_the_received_samples(rec, filt, strategy, gap_output):
    est = EstimatorConfig(filter=filt, strategy=strategy, settings=RecoverySettings(gap_output=gap_output))
    bd = body(estimator=est, reorder_timeout=None)
    streams, expected = [], {}
    for nid, seg, seed in ((H, "humerus", 11), (F, "forearm", 12)):
        counts = counts_of(rec, seg)
        pks = packets_from_counts(nid, counts)
        keep = inject(len(pks) * P, "ge:p=0.08,r=0.3", seed=seed).packet_received
        keep[0] = True  # so the batch run starts where the receiver does
        streams += in_order(pks, keep=keep, offset=0.01 * nid)
        expected[seg] = (batch(est, counts, keep), keep)
    streams.sort(key=lambda x: x[0])
    rx, col = run(bd, streams)
    check_invariants(rx)
    for seg, (r, keep) in expected.items():
        got = col.segment_arrays(seg)
        assert np.array_equal(got["q"], r.q, equal_nan=True), seg
        assert np.array_equal(got["in_gap"], r.in_gap)
        lam = np.concatenate([np.r_[u.lam, np.zeros(len(u) - 1, int)] for u in col.segments if u.segment == seg])
        # The receiver reports λ on the update; the batch at the first received sample after the gap.
        assert np.array_equal(np.flatnonzero(lam), np.flatnonzero(r.lam) - r.lam[r.lam > 0])
        st_ = rx.node_stats(H if seg == "humerus" else F)
        last = np.flatnonzero(keep)[-1]
        # Losses after the last received packet are not known to the receiver.
        assert st_.lost == int((~keep[:last]).sum()) and st_.received == int(keep.sum())
        assert np.all(np.diff(got["sample_index"]) == 1) and np.allclose(np.diff(got["t"]), DT)


def test_wrap_around_is_not_a_loss(rec):
    counts = counts_of(rec, "humerus")
    ref = run(body(), in_order(packets_from_counts(H, counts)))[1].segment_arrays("humerus")
    # Sequence number and counter both wrap inside the recording.
    pks = packets_from_counts(H, counts, seq0=65500, counter0=65500 * 6 % 65536)
    assert any(p.seq == 65535 for p in pks) and any(p.seq == 0 for p in pks)
    rx, col = run(body(), in_order(pks))
    got = col.segment_arrays("humerus")
    s = rx.node_stats(H)
    assert s.lost == 0 and s.restarts == 0 and s.resyncs == 0 and s.received == len(pks)
    assert np.array_equal(got["q"], ref["q"], equal_nan=True) and np.array_equal(got["t"], ref["t"])
    assert got["sample_index"][0] == 65500 * 6 % 65536 and np.all(np.diff(got["sample_index"]) == 1)
    # A counter that is not synced with the sequence number wraps on its own, also fine.
    pks = packets_from_counts(H, counts, seq0=100, counter0=65000)
    rx, col = run(body(), in_order(pks))
    assert rx.node_stats(H).restarts == 0 and np.array_equal(col.segment_arrays("humerus")["q"], ref["q"], equal_nan=True)


def test_clock_model_anchors_the_last_sample_of_the_first_packet(rec):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:20]
    stream = in_order(pks, t0=50.0)
    rx, col = run(body(reorder_packets=0), stream)
    t = col.segment_arrays("humerus")["t"]
    a0 = stream[0][0]
    assert t[P - 1] == pytest.approx(a0)
    assert np.allclose(t, a0 + (np.arange(20 * P) - (P - 1)) * DT)
    # With no reordering allowed, in-order packets are published on arrival: zero latency on the virtual clock.
    assert [u.published_time - u.arrival_time for u in col.segments] == [0.0] * 20


# -- jitter buffer -----------------------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    seed=st.integers(0, 2**31),
    window=st.integers(0, 6),
    loss=st.floats(0.0, 0.3),
    n_dup=st.integers(0, 10),
)
def test_reordering_within_the_window_gives_the_in_order_estimates(rec, seed, window, loss, n_dup):
    rng = np.random.default_rng(seed)
    counts = counts_of(rec, "forearm")[: 60 * P]
    pks = packets_from_counts(F, counts, seq0=int(rng.integers(0, 65536)))
    keep = rng.random(len(pks)) >= loss
    keep[:2] = True
    bd = body(reorder_packets=window, reorder_timeout=None)
    rx0, ref = run(bd, in_order(pks, keep=keep))
    # Each packet arrives before any packet more than `window` after it: sort by seq + U[0, window].
    idx = np.flatnonzero(keep)
    order = idx[np.argsort(idx + rng.uniform(0, window, idx.size), kind="stable")]
    arrivals = [encode_packet(pks[k]) for k in order]
    for _ in range(n_dup):  # duplicates a few positions later
        j = int(rng.integers(0, len(arrivals)))
        arrivals.insert(min(len(arrivals), j + int(rng.integers(1, 4))), arrivals[j])
    stream = [(100.0 + (i + 1) * PERIOD, b) for i, b in enumerate(arrivals)]
    rx, col = run(bd, stream)
    check_invariants(rx)
    a, b = ref.segment_arrays("forearm"), col.segment_arrays("forearm")
    assert np.array_equal(a["q"], b["q"], equal_nan=True)
    assert np.array_equal(a["in_gap"], b["in_gap"]) and np.array_equal(a["sample_index"], b["sample_index"])
    s0, s = rx0.node_stats(F), rx.node_stats(F)
    assert (s.received, s.lost, s.late, s.restarts) == (s0.received, s0.lost, 0, 0)
    assert s.duplicates == n_dup and s.burst_lengths == s0.burst_lengths
    assert s.reordered == sum(1 for i, k in enumerate(order) if k < order[:i].max(initial=-1))


def test_packet_later_than_the_window_is_late_and_counted_lost(rec):
    counts = counts_of(rec, "humerus")[: 30 * P]
    pks = packets_from_counts(H, counts)
    order = list(range(30))
    order.remove(10)
    order.insert(13, 10)  # 10 arrives after 11, 12, 13: three late, window is 2
    stream = [(100.0 + (i + 1) * PERIOD, encode_packet(pks[k])) for i, k in enumerate(order)]
    rx, col = run(body(reorder_packets=2, reorder_timeout=None), stream)
    s = rx.node_stats(H)
    assert (s.lost, s.late, s.received, s.restarts) == (1, 1, 29, 0) and dict(s.burst_lengths) == {1: 1}
    keep = np.ones(30, bool)
    keep[10] = False
    r = batch(EstimatorConfig(), counts, keep)
    assert np.array_equal(col.segment_arrays("humerus")["q"], r.q, equal_nan=True)
    check_invariants(rx)


def test_reorder_timeout_releases_on_poll_and_on_other_nodes_traffic(rec):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:20]
    fpk = packets_from_counts(F, counts_of(rec, "forearm"))[:20]
    clock = VirtualClock()
    col = UpdateCollector()
    rx = Receiver(body(reorder_packets=4, reorder_timeout=0.25), clock=clock, listeners=[col])
    for k in list(range(10)) + [11]:  # packet 10 lost, 11 held
        rx.feed(encode_packet(pks[k]), 100.0 + k * PERIOD)
    assert rx.pending(H) == 1 and rx.node_stats(H).lost == 0
    assert rx.poll(100.0 + 11 * PERIOD + 0.2) == 0
    assert rx.poll(100.0 + 11 * PERIOD + 0.25) == 1  # 10 declared lost, 11 released with λ = 6
    assert rx.node_stats(H).lost == 1 and col.segments[-1].lam == 6 and col.segments[-1].in_gap[:6].all()
    # Held packets also time out when another node's datagram comes in.
    rx.feed(encode_packet(pks[13]), 110.0)
    assert rx.pending(H) == 1
    rx.feed(encode_packet(fpk[0]), 110.3)
    assert rx.pending(H) == 0 and rx.node_stats(H).lost == 2
    check_invariants(rx)


def test_session_start_waits_for_the_window(rec):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:12]
    # 1 and 2 overtake 0 at start: the session must still start at 0.
    stream = [(100 + i * PERIOD, encode_packet(pks[k])) for i, k in enumerate([1, 2, 0] + list(range(3, 12)))]
    rx, col = run(body(reorder_packets=3, reorder_timeout=None), stream)
    assert rx.node_stats(H).lost == 0 and col.segments[0].seq == 0 and rx.node_stats(H).reordered == 1


# -- restarts ----------------------------------------------------------------------------------


def fresh(counts, **kw):
    """Estimates of a fresh estimator on in-order counts."""
    g, a, m = SensorConfig().to_si(counts)
    return EstimatorConfig(**kw).build().run(g, a, m, dt=DT).q


@pytest.mark.parametrize("case", ["seq_reset", "random_seq", "early_reset", "forward_jump", "far_back"])
def test_restart_is_detected_and_the_estimator_reinitialised(rec, case):
    c_h = counts_of(rec, "humerus")
    before_n = {"seq_reset": 60, "random_seq": 60, "early_reset": 4, "forward_jump": 100, "far_back": 400}[case]
    c_after = counts_of(rec, "forearm")[: 40 * P]  # different data after the reboot
    if case == "far_back":
        c_h = np.vstack([c_h, c_h])
    old = packets_from_counts(H, c_h[: before_n * P])
    seq0, counter0 = {"seq_reset": (0, 0), "random_seq": (40000, 0), "early_reset": (0, 0),
                      "forward_jump": (300, 1800), "far_back": (10, 60)}[case]
    new = packets_from_counts(H, c_after, seq0=seq0, counter0=counter0)
    t_boot = 100.0 + before_n * PERIOD + 1.0  # a reboot takes about a second
    stream = in_order(old) + [(t_boot + (k + 1) * PERIOD, encode_packet(p)) for k, p in enumerate(new)]
    rx, col = run(body(reorder_timeout=None), stream)
    s = rx.node_stats(H)
    assert (s.restarts, s.resyncs, s.lost, s.late) == (1, 0, 0, 0), s
    assert s.received == before_n + 40
    check_invariants(rx)
    second = [u for u in col.segments if u.session == 1]
    assert len(second) == 40 and second[0].seq == seq0 and second[0].lam == 0
    q2 = np.vstack([u.q for u in second])
    assert np.array_equal(q2, fresh(c_after), equal_nan=True)
    t1 = np.concatenate([u.t for u in second])
    assert t1[P - 1] == pytest.approx(t_boot + PERIOD)  # re-anchored on the new session's first packet


def test_restart_confirmed_by_a_reordered_pair(rec):
    old = packets_from_counts(H, counts_of(rec, "humerus")[: 50 * P])
    c_after = counts_of(rec, "forearm")[: 20 * P]
    new = packets_from_counts(H, c_after)
    t_boot = 100.0 + 50 * PERIOD + 1.0
    order = [1, 0] + list(range(2, 20))
    stream = in_order(old) + [(t_boot + (i + 1) * PERIOD, encode_packet(new[k])) for i, k in enumerate(order)]
    rx, col = run(body(reorder_timeout=None), stream)
    s = rx.node_stats(H)
    assert (s.restarts, s.stale, s.received) == (1, 0, 70)
    second = [u for u in col.segments if u.session == 1]
    assert [u.seq for u in second] == list(range(20))
    assert np.array_equal(np.vstack([u.q for u in second]), fresh(c_after), equal_nan=True)


@pytest.mark.parametrize("stray", ["far_back", "late", "very_late", "other_seq", "jump_ahead"])
def test_one_stray_packet_cannot_reset_the_filter(rec, stray):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:120]
    keep = np.ones(120, bool)
    raw = pks[0].raw[::-1].copy()
    if stray in ("late", "very_late"):
        # Packet 95 is lost on the way and turns up after its slot was given up:
        # 0.6 s late (after 100) or 2.8 s late (after 118, more than jump_tolerance).
        keep[95] = False
        bad, after = pks[95], 100 if stray == "late" else 118
    else:
        bad = {
            "far_back": Packet(H, 3, 18, raw),  # an old packet, beyond the history
            "other_seq": Packet(H, 40000, 1234, raw),
            "jump_ahead": Packet(H, 119 + 200, (119 + 200) * 6, raw),
        }[stray]
        after = 100
    clean = in_order(pks, keep=keep)
    ref = run(body(), clean)[1].segment_arrays("humerus")
    pos = next(i for i, (t, b) in enumerate(clean) if b == encode_packet(pks[after])) + 1
    stream = clean[:pos] + [(clean[pos - 1][0] + 0.001, encode_packet(bad))] + clean[pos:]
    rx, col = run(body(), stream)
    s = rx.node_stats(H)
    assert s.restarts == 0 and s.resyncs == 0
    assert (s.late, s.stale) == ((1, 0) if stray == "late" else (0, 1))
    assert np.array_equal(col.segment_arrays("humerus")["q"], ref["q"], equal_nan=True)
    check_invariants(rx)


def test_two_nodes_with_the_same_id_do_not_disturb_the_first(rec):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:80]
    rogue = packets_from_counts(H, counts_of(rec, "forearm"), seq0=20000, counter0=7)[:80]
    clean = in_order(pks)
    ref = run(body(), clean)[1].segment_arrays("humerus")
    stream = []
    for (t, b), r in zip(clean, rogue):
        stream += [(t, b), (t + 0.05, encode_packet(r))]
    rx, col = run(body(), stream)
    s = rx.node_stats(H)
    assert s.restarts == 0 and s.stale == 80 and s.received == 80
    assert np.array_equal(col.segment_arrays("humerus")["q"], ref["q"], equal_nan=True)
    check_invariants(rx)


def test_silence_resyncs(rec):
    c = counts_of(rec, "humerus")
    pks = packets_from_counts(H, c)[:100]
    stream = in_order(pks[:50]) + [(t + 40.0, b) for t, b in in_order(pks)[50:]]
    rx, col = run(body(reorder_timeout=None), stream)
    s = rx.node_stats(H)
    assert (s.resyncs, s.restarts, s.lost, s.received) == (1, 0, 0, 100)
    second = np.vstack([u.q for u in col.segments if u.session == 1])
    assert np.array_equal(second, fresh(c[50 * P : 100 * P]), equal_nan=True)


def test_mac_retransmission_duplicate_is_not_a_restart(rec):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:30]
    stream = in_order(pks)
    stream.insert(20, (stream[19][0] + 0.001, stream[10][1]))  # packet 10 again, 10 packets later
    rx, _ = run(body(), stream)
    s = rx.node_stats(H)
    assert (s.duplicates, s.restarts, s.received) == (1, 0, 30)


# -- robustness and isolation --------------------------------------------------------------------


def test_unknown_nodes_and_corrupt_packets_are_counted_and_dropped(rec):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:5]
    rx = Receiver(body())
    good = encode_packet(pks[0])
    rx.feed(encode_packet(Packet(9, 0, 0, pks[0].raw)), 1.0)
    rx.feed(good[:-1] + bytes([good[-1] ^ 0x40]), 1.0)  # CRC error, node byte says humerus
    rx.feed(good[:40], 1.0)
    rx.feed(b"", 1.0)
    rx.feed(12345, float("nan"))  # not bytes at all, and no usable time
    rx.feed(encode_packet(Packet(H, 0, 0, pks[0].raw[:3])), 1.0)  # 3 samples, body says 6
    s = rx.statistics()
    assert s["unknown_nodes"] == {9: 1}
    assert s["decode_errors"]["crc"] == 2
    assert s["nodes"][H]["crc_errors"] == 2 and s["nodes"][H]["wrong_size"] == 1 and s["nodes"][H]["packets"] == 0
    assert s["datagrams"] == 6 and s["segment_updates"] == 0 and s["decode_errors"]["short"] == 2
    check_invariants(rx)


def test_statistics_without_latency_are_the_same_counters_without_the_percentiles(rec):
    pks = packets_from_counts(H, counts_of(rec, "humerus"))[:30]
    rx = Receiver(body())
    for t, data in in_order(pks):
        rx.feed(data, t)
    full, lean = rx.statistics(), rx.statistics(latency=False)
    assert np.isfinite(full["nodes"][H]["latency_p99_s"])
    for d in (full, lean):
        d["nodes"] = {nid: {k: v for k, v in n.items() if not k.startswith("latency_")} for nid, n in d["nodes"].items()}
    assert lean == full and full["nodes"][H]["received"] > 20
    assert not any(k.startswith("latency_") for k in rx.statistics(latency=False)["nodes"][H])


def test_garbage_for_node_b_leaves_node_a_identical(rec):
    a_pks = packets_from_counts(H, counts_of(rec, "humerus"))[:80]
    clean = in_order(a_pks)
    _, ref = run(body(), clean)
    rng = np.random.default_rng(3)
    b_pks = packets_from_counts(F, counts_of(rec, "forearm"))[:80]
    dirty = []
    extremes = [np.full((P, 9), 32767, np.int16), np.full((P, 9), -32768, np.int16), np.zeros((P, 9), np.int16)]
    for k, (t, b) in enumerate(clean):
        dirty.append((t, b))
        good_b = encode_packet(b_pks[k])
        junk = [
            good_b,
            bytes(bytearray(good_b[:50]) + bytes(66)),
            rng.integers(0, 256, int(rng.integers(0, 130))).astype(np.uint8).tobytes(),
            encode_packet(Packet(F, int(rng.integers(0, 65536)), int(rng.integers(0, 65536)), rng.integers(-32768, 32768, (P, 9)))),
            encode_packet(Packet(F, k, 6 * k, extremes[k % 3])),
            encode_packet(Packet(F, k, 6 * k, b_pks[k].raw[:2])),
            encode_packet(Packet(200, k, 0, b_pks[k].raw)),
            good_b[:-2] + bytes([good_b[-2] ^ 1, good_b[-1]]),
        ]
        for j in rng.permutation(len(junk))[:4]:
            dirty.append((t + 0.001 * (j + 1), junk[j]))
    rx, col = run(body(), dirty)
    got = col.segment_arrays("humerus")
    want = ref.segment_arrays("humerus")
    for key in ("q", "t", "in_gap", "sample_index"):
        assert np.array_equal(got[key], want[key], equal_nan=True), key
    check_invariants(rx)
    qb = col.segment_arrays("forearm")["q"]
    ok = ~np.isnan(qb[:, 0])
    assert np.allclose(np.linalg.norm(qb[ok], axis=1), 1.0)


def test_a_raising_listener_is_counted_and_others_still_served(rec):
    class Bad:
        def on_segment(self, u):
            raise RuntimeError("sink bug")

    col = UpdateCollector()
    rx = Receiver(body(reorder_packets=0), clock=VirtualClock(), listeners=[Bad(), col])
    for t, b in in_order(packets_from_counts(H, counts_of(rec, "humerus"))[:10]):
        rx.feed(b, t)
    assert rx.stats.listener_errors == 10 and len(col.segments) == 10 and rx.stats.internal_errors == 0
    with pytest.raises(ValueError, match="listener"):
        rx.add_listener(object())
    rx.remove_listener(col)
    rx.feed(in_order(packets_from_counts(H, counts_of(rec, "humerus"))[10:11])[0][1], 102.0)
    assert len(col.segments) == 10


def _chaos_items():
    return st.lists(
        st.tuples(
            st.sampled_from(["good", "dup", "jump", "corrupt", "junk", "unknown", "restart", "silence", "backwards"]),
            st.integers(0, 2**32 - 1),
        ),
        min_size=1,
        max_size=80,
    )


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=_chaos_items(), window=st.integers(0, 5), timeout=st.sampled_from([None, 0.05, 0.3]))
def test_chaos_never_raises_and_counts_add_up(rec, items, window, timeout):
    col = UpdateCollector()
    clock = VirtualClock()
    rx = Receiver(body(reorder_packets=window, reorder_timeout=timeout), clock=clock, listeners=[col])
    seq = {H: 0, F: 0}
    t = 0.0
    sent = []
    for kind, r in items:
        rng = np.random.default_rng(r)
        nid = H if r % 2 else F
        t += float(rng.exponential(PERIOD / 2))
        raw = rng.integers(-32768, 32768, (P, 9))
        if kind == "silence":
            t += 35.0
        if kind == "jump":
            seq[nid] = (seq[nid] + int(rng.integers(-300, 40000))) % 65536
        if kind == "restart":
            seq[nid] = 0
        if kind == "backwards":  # an arrival stamp out of order (two transports, clock trouble)
            t_feed = t - float(rng.uniform(0, 1.0))
        else:
            t_feed = t
        if kind in ("good", "jump", "restart", "silence", "backwards"):
            b = encode_packet(Packet(nid, seq[nid], seq[nid] * P % 65536, raw))
            seq[nid] = (seq[nid] + 1) % 65536
            sent.append(b)
        elif kind == "dup" and sent:
            b = sent[int(rng.integers(0, len(sent)))]
        elif kind == "corrupt" and sent:
            bb = bytearray(sent[-1])
            bb[int(rng.integers(0, len(bb)))] ^= 1 << int(rng.integers(0, 8))
            b = bytes(bb)
        elif kind == "unknown":
            b = encode_packet(Packet(int(rng.integers(3, 256)), 0, 0, raw))
        else:
            b = rng.integers(0, 256, int(rng.integers(0, 140))).astype(np.uint8).tobytes()
        clock.advance_to(t)
        rx.feed(b, t_feed)
        if r % 5 == 0:
            rx.poll(t)
    rx.flush()
    check_invariants(rx)
    s = rx.statistics()
    for nid in (H, F):
        ups = [u for u in col.segments if u.node_id == nid]
        n = s["nodes"][nid]
        assert n["pending"] == 0
        assert sum(len(u) for u in ups) == P * (n["received"] + n["lost"])
        assert all(u.lam == int(u.in_gap.sum()) and not u.in_gap[u.lam :].any() for u in ups)
        for sess in {u.session for u in ups}:
            ts = np.concatenate([u.t for u in ups if u.session == sess])
            assert np.all(np.diff(ts) > 0) and np.all(np.isfinite(ts))
        q = np.vstack([u.q for u in ups]) if ups else np.empty((0, 4))
        ok = ~np.isnan(q[:, 0])
        assert np.all(np.isnan(q[~ok])) and np.allclose(np.linalg.norm(q[ok], axis=1), 1.0)
    jt_ = col.joint_arrays("elbow")["t"]
    assert np.all(np.diff(jt_) > 0)


# -- joints --------------------------------------------------------------------------------------


def test_joint_updates_pair_latest_orientations_at_the_childs_sample_times(rec):
    hp = packets_from_counts(H, counts_of(rec, "humerus"))
    fp = packets_from_counts(F, counts_of(rec, "forearm"))
    keep = inject(len(hp) * P, "bernoulli:0.1", seed=4).packet_received
    stream = sorted(in_order(hp, keep=keep) + in_order(fp, offset=0.05), key=lambda x: x[0])
    rx, col = run(body(), stream)
    j = col.joint_arrays("elbow")
    sh, sf = col.segment_arrays("humerus"), col.segment_arrays("forearm")
    assert np.all(np.diff(j["t"]) > 0)
    assert np.isin(j["t"], sf["t"]).all()
    i_f = np.searchsorted(sf["t"], j["t"])
    i_h = np.searchsorted(sh["t"], j["t"], side="right") - 1
    assert (i_h >= 0).all()
    assert np.allclose(j["angle_rad"], joints.relative_rotation_angle(sh["q"][i_h], sf["q"][i_f]), equal_nan=True)
    assert np.allclose(j["pitch_difference_rad"], joints.pitch_difference_angle(sh["q"][i_h], sf["q"][i_f]), equal_nan=True)
    assert np.array_equal(j["in_gap"], sh["in_gap"][i_h] | sf["in_gap"][i_f])
    # Nearly every forearm sample gets a joint value (all but the last, waiting for the humerus).
    assert len(j["t"]) >= len(sf["t"]) - 2 * P
    # And the angle follows the truth once the filters have converged.
    t_true = 100.0 + 0.05 + np.arange(len(rec)) * DT + PERIOD - (P - 1) * DT
    true = np.interp(j["t"], t_true, rec.elbow_rotation_angle)
    late = j["t"] > j["t"][0] + 5.0
    assert np.median(np.abs(j["angle_rad"][late] - true[late])) < np.radians(5)


@settings(max_examples=60, deadline=None)
@given(size=st.integers(1, 200), values=st.lists(st.floats(-1e3, 1e3), max_size=700))
def test_latency_window_holds_what_a_bounded_deque_holds(size, values):
    from collections import deque

    from wsnmocap.streaming.counters import LatencyWindow

    w, ref = LatencyWindow(size), deque(maxlen=size)
    for v in values:
        w.append(v)
        ref.append(v)
    assert len(w) == len(ref) and sorted(w.values().tolist()) == sorted(ref)
