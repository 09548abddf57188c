"""Wire format v2: byte layout, 12-bit packing, history word, and every way bytes can be bad."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import quaternion as qt
from wsnmocap.node import decode_history, encode_history, mantissa_bits, q14_to_quat, quat_to_q14
from wsnmocap.node.wire_v2 import (
    DecodeError, PacketV2, decode_v2, encode_v2, node_packets, pack12, pack_tail, unpack12, unpack_tail, v2_packet_size,
)
from wsnmocap.streaming import wire
from wsnmocap.streaming.wire import crc16_ccitt_false, decode_packet, encode_packet, try_decode_packet


def v2_packet(p=6, seed=0, k=5) -> PacketV2:
    rng = np.random.default_rng(seed)
    raw = np.hstack([rng.integers(-32768, 32768, (p, 3)), rng.integers(-2048, 2048, (p, 6))])
    q = qt.normalize(rng.normal(size=4))
    hist = rng.normal(scale=0.3, size=(k, 3))
    return PacketV2(int(rng.integers(256)), int(rng.integers(65536)), int(rng.integers(2**24)), raw,
                    quat_to_q14(q), encode_history(hist, k))


def _recrc(body: bytes) -> bytes:
    return body + crc16_ccitt_false(body).to_bytes(2, "little")


def test_sizes_fit_the_802154_payload_and_differ_from_v1():
    assert [v2_packet_size(p) for p in range(1, 7)] == [41, 56, 71, 86, 101, 116]
    assert v2_packet_size(6) == wire.MAX_802154_PAYLOAD
    for p in range(1, 7):
        assert len(encode_packet(v2_packet(p, p))) == v2_packet_size(p)


def test_byte_layout_known_answer():
    raw = np.zeros((1, 9), dtype=np.int16)
    raw[0, :3] = [1, -1, 256]
    raw[0, 3:] = [1, -1, 2047, -2048, 0, 0x123]
    pk = PacketV2(7, 0x0102, 0x030405, raw, np.array([16383, 0, 0, -1]), 0xABC)
    b = encode_v2(pk)
    assert b[:7] == bytes([2, 7, 0x02, 0x01, 0x05, 0x04, 0x03])
    assert b[7:13] == bytes([1, 0, 0xFF, 0xFF, 0, 1])
    # pairs (1, -1), (2047, -2048), (0, 0x123): lo8(a), hi4(a) | lo4(b) << 4, hi8(b)
    assert b[13:22] == bytes([0x01, 0xF0, 0xFF, 0xFF, 0x07, 0x80, 0x00, 0x30, 0x12])
    # one 136-bit integer: w = 0x3FFF in bits 0-14, z = -1 (0x7FFF) in bits 45-59, history 0xABC from bit 60
    assert b[22:39] == bytes([0xFF, 0x3F, 0, 0, 0, 0xE0, 0xFF, 0xCF, 0xAB]) + bytes(8)
    assert b[39:] == crc16_ccitt_false(b[:39]).to_bytes(2, "little")
    assert decode_packet(b) == pk


def test_widest_fields_round_trip_and_wider_ones_are_refused():
    raw = np.zeros((6, 9), dtype=np.int16)
    for q in ([16384, 0, 0, 0], [0, -16384, 0, 0], [0, 0, 16383, 0], [8192, -8192, 8192, -8192]):
        pk = PacketV2(255, 0xFFFF, 2**24 - 1, raw, np.array(q), 2**76 - 1)
        back = decode_v2(encode_v2(pk))
        assert back == pk and back.history == 2**76 - 1 and back.counter == 2**24 - 1
    with pytest.raises(ValueError, match="history"):
        PacketV2(1, 1, 1, raw, np.array([16383, 0, 0, 0]), 2**76)
    for q in ([0, 16384, 0, 0], [-1, 0, 0, 16383], [32768, 0, 0, 0]):
        with pytest.raises(ValueError, match="q_end"):
            PacketV2(1, 1, 1, raw, np.array(q))
    # w is unsigned on the wire: bits 0-14 all set read back as 32767, not -1 (and fail the norm check)
    assert unpack_tail(pack_tail([32767, 0, 0, -1], 5))[0] == [32767, 0, 0, -1]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-2048, 2047), min_size=2, max_size=40).filter(lambda v: len(v) % 2 == 0))
def test_pack12_round_trip(values):
    b = pack12(values)
    assert len(b) == 3 * len(values) // 2
    assert unpack12(b, len(values)).tolist() == values


@pytest.mark.parametrize("p,seed", [(6, 0), (1, 1), (3, 2)])
def test_round_trip_through_the_v1_entry_point(p, seed):
    pk = v2_packet(p, seed)
    b = encode_packet(pk)
    back = decode_packet(b)
    assert isinstance(back, PacketV2) and back == pk and encode_packet(back) == b


def test_every_single_bit_flip_is_caught():
    for seed, p in ((0, 6), (1, 1)):
        good = bytearray(encode_v2(v2_packet(p, seed)))
        for i in range(len(good) * 8):
            bad = bytearray(good)
            bad[i // 8] ^= 1 << (i % 8)
            r = try_decode_packet(bytes(bad))
            assert isinstance(r, DecodeError) and r.reason == "crc", i
            with pytest.raises(DecodeError):
                decode_v2(bytes(bad))


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 200), st.integers(0, 2**32 - 1))
def test_fuzzed_lengths_give_only_decode_errors(n, seed):
    good = encode_v2(v2_packet(6, seed % 7))
    rng = np.random.default_rng(seed)
    data = bytes([2]) + rng.integers(0, 256, max(n - 1, 0), dtype=np.uint8).tobytes() if n else b""
    for b in (data, _recrc(data[:-2]) if n >= 3 else data, good[:n], _recrc(good[: max(n - 2, 0)])):
        r = try_decode_packet(b)
        if isinstance(r, PacketV2):
            assert len(b) in [v2_packet_size(p) for p in range(1, 7)]
        else:
            assert isinstance(r, DecodeError) and r.reason in wire.DECODE_REASONS


def test_wrong_version_and_non_unit_quaternion():
    good = encode_v2(v2_packet())
    for v in (0, 3, 255):
        assert try_decode_packet(_recrc(bytes([v]) + good[1:-2])).reason == "version"
    with pytest.raises(DecodeError) as ei:
        decode_v2(_recrc(bytes([1]) + good[1:-2]))
    assert ei.value.reason == "version"
    off = 7 + 15 * 6
    hist = unpack_tail(good[off:])[1]
    for q in ([16383, 0, 0, 100], [0, 0, 0, 0], [11585, 11585, 11585, 0]):  # |q| = 1.00002 passes, the others not
        body = bytearray(good[:-2])
        body[off:off + 17] = pack_tail(q, hist)
        r = try_decode_packet(_recrc(bytes(body)))
        norm = np.linalg.norm(q) / 16384
        if abs(norm - 1) <= 2e-3:
            assert isinstance(r, PacketV2)
        else:
            assert isinstance(r, DecodeError) and r.reason == "quaternion" and r.node_hint == good[1]


def test_v1_packets_still_decode_as_v1():
    raw = np.arange(54, dtype=np.int16).reshape(6, 9)
    b = encode_packet(wire.Packet(3, 4, 5, raw))
    back = decode_packet(b)
    assert isinstance(back, wire.Packet) and back.version == 1 and np.array_equal(back.raw, raw)


def test_packet_fields_are_validated():
    good = v2_packet()
    with pytest.raises(ValueError, match="12 bits"):
        PacketV2(1, 1, 1, np.full((6, 9), 2048), good.q_end)
    with pytest.raises(ValueError, match="counter"):
        PacketV2(1, 1, 2**24, good.raw, good.q_end)
    with pytest.raises(ValueError, match="q_end"):
        PacketV2(1, 1, 1, good.raw, np.zeros(3, dtype=np.int16))


@pytest.mark.parametrize("k,exp_bits", [(1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0), (4, 1), (4, 2), (5, 2)])
def test_history_round_trip_within_half_a_step(k, exp_bits):
    rng = np.random.default_rng(k)
    for scale in (1e-4, 0.05, 0.4):  # within range (|h| up to 8 rad is representable)
        h = rng.normal(scale=scale, size=(k, 3)) * np.arange(1, k + 1)[:, None]  # older entries larger (longer spans)
        h[-1] = np.nan  # unknown entry
        back, known, steps = decode_history(encode_history(h, k, exp_bits), k, exp_bits)
        assert known.tolist() == [True] * (k - 1) + [False]
        assert np.all(np.isnan(back[-1]))
        if k > 1:
            assert np.all(np.abs(back[:-1] - h[:-1]) <= steps[:-1, None] / 2 + 1e-12)
            top = (1 << (mantissa_bits(k, exp_bits) - 1)) - 1
            need = np.max(np.abs(h[:-1]), axis=1)
            if exp_bits == 0:
                assert len(set(steps)) == 1
                # the shared exponent is the smallest that holds the largest component
                assert need.max() > (top + 0.5) * steps[0] / 2 or steps[0] == 2.0**-14
            else:
                assert steps[-2] >= steps[0]


def test_history_known_answer():
    # K = 5: m = 4 bits; increments 0.25 rad on x of h_1 -> exponent 12 (step 0.25), mantissa 1.
    h = np.zeros((5, 3))
    h[0, 0] = 0.25 * 7
    w = encode_history(h, 5)
    assert w & 0xF == 12 and (w >> 4) & 0xF == 7 and w >> 8 == 0


@pytest.mark.parametrize("spans", [(1, 1, 2, 2, 4), (1, 1, 1, 1, 1), (1, 2, 4, 8, 16)])
def test_predicted_history_round_trip_within_half_a_step(spans):
    # Closed-loop prediction: each decoded entry is off by its own residual's rounding only.
    rng = np.random.default_rng(len(spans) + spans[-1])
    rate = rng.normal(scale=0.3, size=3)
    for wobble in (0.0, 0.02, 0.3):
        h = np.array([rate * s for s in spans]) + rng.normal(scale=wobble, size=(5, 3))
        h[-1] = np.nan
        w = encode_history(h, 5, 2, spans, predict=True)
        assert w >> 75 == 1
        back, known, steps = decode_history(w, 5, 2, spans)
        assert known.tolist() == [True] * 4 + [False]
        assert np.all(np.abs(back[:4] - h[:4]) <= steps[:4, None] / 2 + 1e-12)


def test_prediction_makes_steady_rotation_finer():
    # A constant rate: after entry 0 every prediction is exact up to entry 0's rounding.
    spans = (1, 1, 2, 2, 4)
    h = np.array([[0.31, -0.12, 0.05]]) * np.array(spans)[:, None]
    plain = decode_history(encode_history(h, 5, 2, spans, predict=False), 5, 2, spans)
    pred = decode_history(encode_history(h, 5, 2, spans, predict=True), 5, 2, spans)
    assert np.all(pred[2][1:] < plain[2][1:])
    assert np.abs(np.cumsum(pred[0] - h, axis=0)).max() < np.abs(np.cumsum(plain[0] - h, axis=0)).max()


def test_predicted_word_is_the_plain_word_plus_the_scaled_previous_entry():
    # The documented formula, checked against the same bits read without prediction (bit 75 cleared).
    rng = np.random.default_rng(2)
    spans = (1, 1, 2, 2, 4)
    for _ in range(10):
        h = rng.normal(scale=0.2, size=(5, 3)) * np.array(spans)[:, None]
        w = encode_history(h, 5, 2, spans, predict=True)
        raw = decode_history(w & ~(1 << 75), 5, 2, spans)[0]
        got = decode_history(w, 5, 2, spans)[0]
        want = raw.copy()
        for j in range(1, 5):
            want[j] = raw[j] + spans[j] / spans[j - 1] * want[j - 1]
        assert np.allclose(got, want, atol=1e-15)


def test_automatic_mode_keeps_the_closer_chain():
    rng = np.random.default_rng(11)
    spans = (1, 1, 2, 2, 4)
    # The node's criterion: squared error of the chain ends Σ_{i≤j} h_i it rebuilds.
    err = lambda w: np.cumsum(decode_history(w, 5, 2, spans)[0] - h, axis=0) ** 2
    for _ in range(40):
        h = rng.normal(scale=rng.uniform(0.01, 1.0), size=(5, 3)) * (rng.uniform() < 0.5 or np.array(spans)[:, None])
        auto = encode_history(h, 5, 2, spans, predict=None)
        both = [encode_history(h, 5, 2, spans, predict=m) for m in (False, True)]
        assert auto in both
        assert np.sum(err(auto)) <= min(np.sum(err(w)) for w in both) + 1e-15
    # A plain word decodes the same with or without spans (bit 75 clear): the old words keep their meaning.
    plain = encode_history(h, 5, 2, spans, predict=False)
    assert np.array_equal(decode_history(plain, 5, 2)[0], decode_history(plain, 5, 2, spans)[0])


def test_history_layout_errors_are_named():
    # Every layout leaves the word's last bit for the prediction flag: 4 + 6·(3·3) = 58 bits for K = 6
    # (not 4 + 6·(3·4) = 76, which would take bit 75).
    assert mantissa_bits(6, 0) == 3 and mantissa_bits(5, 2) == 4 and mantissa_bits(1, 0) == 23
    assert all(4 + k * (e + 3 * mantissa_bits(k, e)) <= 75 for k in range(1, 8) for e in range(4)
               if (71 - k * e) // (3 * k) >= 2)

    with pytest.raises(ValueError, match="exp_bits"):
        mantissa_bits(4, 4)
    with pytest.raises(ValueError, match="leaves"):
        mantissa_bits(10, 3)
    with pytest.raises(ValueError, match="history word"):
        decode_history(-1, 4)


def test_node_packets_with_spans():
    rng = np.random.default_rng(6)
    rv = np.cumsum(rng.normal(scale=0.05, size=(120, 3)), axis=0)
    q = qt.from_rotvec(rv)
    pks = node_packets(1, np.zeros((120, 9), dtype=np.int16), q, 6, 3, spans=(1, 2, 4))
    ends = np.array([q14_to_quat(x.q_end) for x in pks])
    h, known, steps = decode_history(pks[19].history, 3, spans=(1, 2, 4))
    # entries: packet 18; packets 16-17; packets 12-15
    for (a, b), got, st in zip(((17, 18), (15, 17), (11, 15)), h, steps):
        true = qt.as_rotvec(qt.multiply(qt.conjugate(ends[a]), ends[b]))
        assert np.max(np.abs(got - true)) <= st / 2 + 1e-12
    with pytest.raises(ValueError, match="spans"):
        node_packets(1, np.zeros((120, 9), dtype=np.int16), q, 6, 3, spans=(1, 0, 4))


def test_q14_conversion_keeps_w_non_negative_and_unit():
    rng = np.random.default_rng(3)
    q = qt.normalize(rng.normal(size=(100, 4)))
    back = q14_to_quat(quat_to_q14(q))
    assert np.all(back[:, 0] >= 0)
    assert np.max(np.abs(np.linalg.norm(back, axis=1) - 1)) < 2.5e-4
    assert np.max(np.degrees(qt.angle_between(back, q))) < 0.01
    # The 15-bit fields: w = 1 exactly (unsigned), a half turn's +1 component one count short.
    assert quat_to_q14(np.array([1.0, 0, 0, 0])).tolist() == [16384, 0, 0, 0]
    assert quat_to_q14(np.array([0.0, 1, 0, 0])).tolist() == [0, 16383, 0, 0]
    assert quat_to_q14(np.array([0.0, 0, 0, -1])).tolist() == [0, 0, 0, -16384]


def test_node_packets_history_matches_the_cumulative_values():
    rng = np.random.default_rng(5)
    n, p, k = 60, 6, 3
    rv = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    q = qt.from_rotvec(rv)
    counts = np.zeros((n, 9), dtype=np.int16)
    pks = node_packets(9, counts, q, p, k)
    assert len(pks) == 10 and [x.counter for x in pks] == list(range(0, 60, 6))
    ends = np.array([q14_to_quat(x.q_end) for x in pks])
    for i, pk in enumerate(pks):
        h, known, steps = decode_history(pk.history, k)
        assert known.tolist() == [i - j >= 1 for j in range(1, k + 1)]
        for j in range(1, k + 1):
            if i - j >= 1:
                true = qt.as_rotvec(qt.multiply(qt.conjugate(ends[i - j - 1]), ends[i - j]))
                assert np.max(np.abs(h[j - 1] - true)) <= steps[j - 1] / 2 + 1e-12
