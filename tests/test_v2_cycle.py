"""History layouts that alternate by sequence number (a cycle of layouts): node encoding, receiver decoding, fill."""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import NodePackets
from wsnmocap.hybrid.bridged import BridgeCounts, check_history, gap_ends
from wsnmocap.node import decode_history, q14_to_quat
from wsnmocap.node.history import history_entries, layout_cycle, packet_spans
from wsnmocap.node.wire_v2 import decode_v2, encode_v2, node_packets

NEAR, FAR = (1, 1, 2), (2, 3, 4)


def test_layout_cycle_takes_one_layout_or_a_cycle_and_names_what_is_wrong():
    assert layout_cycle((1, 1, 3, 4, 4)) == ((1, 1, 3, 4, 4),)
    assert layout_cycle([NEAR, list(FAR)]) == (NEAR, FAR)
    assert history_entries((NEAR, FAR)) == 3 and history_entries((1, 2)) == 2
    assert packet_spans((NEAR, FAR), 7).tolist() == list(FAR) and packet_spans((NEAR, FAR), 0x10000).tolist() == list(NEAR)
    assert packet_spans(NEAR, 7).tolist() == list(NEAR)
    for bad in ((NEAR, (1, 2)), (NEAR, FAR, NEAR), (), ((),), (NEAR, (1, 0, 2)), (1, -1)):
        with pytest.raises(ValueError, match="spans"):
            layout_cycle(bad)


def _packets(cycle, seq0=0, n=240):
    rng = np.random.default_rng(11)
    q = qt.from_rotvec(np.cumsum(rng.normal(scale=0.04, size=(n, 3)), axis=0))
    pks = node_packets(3, np.zeros((n, 9), dtype=np.int16), q, 6, 3, spans=cycle, seq0=seq0)
    return [decode_v2(encode_v2(p)) for p in pks]


@pytest.mark.parametrize("seq0", [0, 1, 0xFFFF - 20])
def test_each_packet_carries_the_layout_of_its_sequence_number(seq0):
    pks = _packets((NEAR, FAR), seq0)
    ends = np.array([q14_to_quat(x.q_end) for x in pks])
    wrong = 0
    for i, pk in enumerate(pks[12:], start=12):
        sp = packet_spans((NEAR, FAR), pk.seq)
        assert sp.tolist() == list(FAR if pk.seq % 2 else NEAR)
        offs = np.concatenate([[0], np.cumsum(sp)])
        h, known, steps = decode_history(pk.history, 3, 2 * 0, sp)
        assert known.all()
        for j in range(3):
            true = qt.as_rotvec(qt.multiply(qt.conjugate(ends[i - 1 - offs[j + 1]]), ends[i - 1 - offs[j]]))
            assert np.max(np.abs(h[j] - true)) <= steps[j] / 2 + 1e-12
        # read with the other layout, the entries over the longer spans are not that layout's rotations
        other = np.array(NEAR if pk.seq % 2 else FAR)
        oo = np.concatenate([[0], np.cumsum(other)])
        true = qt.as_rotvec(qt.multiply(qt.conjugate(ends[i - 1 - oo[3]]), ends[i - 1 - oo[2]]))
        wrong += np.max(np.abs(decode_history(pk.history, 3, 0, other)[0][2] - true)) > steps[2]
    assert wrong > 0.9 * (len(pks) - 12)


def _gap_packets(spans_per_packet, lost, post=30, m=40, corrupt=None):
    """Exact node values and histories of ``m`` packets (each its own spans), a burst of ``lost`` ending at ``post``."""
    node = [np.array([1.0, 0, 0, 0])]
    for i in range(m - 1):
        node.append(qt.multiply(node[-1], qt.from_rotvec([0.3 * np.sin(0.9 * i), 0.2, -0.1 * np.cos(0.5 * i)])))
    node = np.array(node)
    k = spans_per_packet.shape[1]
    hist = np.full((m, k, 3), np.nan)
    for i in range(m):
        offs = np.concatenate([[0], np.cumsum(spans_per_packet[i])])
        for j in range(k):
            if i - 1 - offs[j + 1] >= 0:
                hist[i, j] = qt.as_rotvec(qt.multiply(qt.conjugate(node[i - 1 - offs[j + 1]]), node[i - 1 - offs[j]]))
    if corrupt is not None:
        hist[corrupt, 0] += 0.4
    rec = np.ones(m, bool)
    rec[post - lost:post] = False
    pk = NodePackets(rec, np.where(rec[:, None], node, np.nan), hist, np.full((m, k), 1e-9), spans_per_packet)
    return pk, node, post - lost - 1, post


@pytest.mark.parametrize("post", [30, 31])
def test_an_alternating_layout_reaches_ends_one_layout_alone_does_not(post):
    lost = 9  # beyond NEAR's reach (5), within FAR's (10)
    m = 40
    cyc = np.array([packet_spans((NEAR, FAR), i) for i in range(m)])
    near = np.tile(NEAR, (m, 1))
    got = {}
    for name, sp in (("cycle", cyc), ("near", near)):
        pk, node, pre, post_ = _gap_packets(sp, lost, post)
        c = BridgeCounts()
        ends = gap_ends(pk, pre, post_, node[post_ - 1], c, 4)
        ok = np.all(np.isfinite(ends), axis=1)
        assert np.degrees(qt.angle_between(ends[ok], node[pre:post_][ok])).max() < 1e-6  # exact histories: exact knots
        got[name] = int(ok.sum())
        assert c.history_inconsistent == 0
    assert got["cycle"] > got["near"]


def test_a_contradicting_history_is_counted_in_either_layout_of_the_cycle():
    m = 40
    cyc = np.array([packet_spans((NEAR, FAR), i) for i in range(m)])
    for corrupt in (12, 13):  # an even (NEAR) and an odd (FAR) packet, all received
        pk, _, _, _ = _gap_packets(cyc, 0, corrupt=corrupt)
        c = BridgeCounts()
        check_history(pk, c)
        assert c.history_inconsistent == 1
    pk, _, _, _ = _gap_packets(cyc, 0)
    c = BridgeCounts()
    check_history(pk, c)
    assert c.history_inconsistent == 0


def test_a_span_measured_past_pi_names_the_same_rotation_and_is_neither_dropped_nor_misread():
    """The wire rounds a span's rotation vector, so a turn of nearly π can arrive as 190° about ``−a`` for 170° about
    ``a``: the same rotation. The least squares and its consistency check compare rotations, not vectors (a vector
    difference calls them 360° apart, and the check dropped such packets as inconsistent; mutation killed: _excess on
    the vectors' difference)."""
    from wsnmocap.hybrid.bridge import solve_ends
    from wsnmocap.hybrid.bridged import _excess
    axis = np.array([0.48, -0.6, 0.64])
    true = np.array([[1.0, 0, 0, 0], qt.from_rotvec(np.radians(170) * axis), qt.from_rotvec(np.radians(200) * axis)])
    true[2] = qt.normalize(true[2])
    far = -(2 * np.pi - np.radians(170)) * axis  # |far| = 190°, exp(far) = exp(170°·a)
    assert np.degrees(qt.angle_between(qt.from_rotvec(far), true[1])) < 1e-9
    links = [(0, 1, far, 0.25), (1, 2, np.radians(30) * axis, 0.25)]
    fixed = np.array([True, False, True])
    guess = true.copy()
    guess[1] = qt.slerp(true[0], true[2], 0.5)
    out = solve_ends(guess, fixed, links, iterations=8)
    assert np.degrees(qt.angle_between(out[1], true[1])) < 1e-6
    assert _excess(true, links) < 1e-6
