"""JointBank: the joints of a batch of packets in one compiled call equal the per-packet receiver's, bit for bit.

The reference is the real receiver fed packet by packet (its tracks and ``_update_joint``); the bank is fed the
same released rows in chunks of several sizes. Streams have loss, a node restart (new session: the track is
cleared) and tracks short enough that rows wrap around the track's storage many times.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from wsnmocap.calibration.bodyfile import live_convention_of
from wsnmocap.joints import Joint
from wsnmocap.loss import inject
from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import (
    BodyConfig,
    NodeConfig,
    Receiver,
    SegmentBatch,
    UpdateCollector,
    VirtualClock,
    encode_packet,
    load_body,
    packets_from_counts,
)
from wsnmocap.streaming.joint_batch import JointBank

P, PERIOD = 6, 6 / 50.0
DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.fixture(scope="module")
def motion():
    return simulate_arm(RandomMotion(seed=4, length=20.0), seed=9)


def _counts(rec, seg):
    n = rec[seg]
    c = np.hstack([n.gyr_counts, n.acc_counts, n.mag_counts])
    return c[: len(c) // P * P]


def _stream(rec, node_segments, restart_node):
    """(arrival, bytes): every node's packets with loss; ``restart_node`` reboots halfway (sequence from 0)."""
    items = []
    for k, (nid, seg) in enumerate(node_segments):
        pks = packets_from_counts(nid, _counts(rec, seg))
        rebooted = packets_from_counts(nid, _counts(rec, seg), seq0=0, counter0=0)
        keep = inject(len(pks) * P, "ge:p=0.1,r=0.3", seed=30 + k).packet_received
        half = len(pks) // 2
        keep[0] = keep[half] = True
        for i, p in enumerate(pks):
            if not keep[i]:
                continue
            t = 100.0 + 0.013 * k + (i + 1) * PERIOD
            if nid == restart_node and i >= half:
                p, t = rebooted[i - half], t + 1.0  # a reboot: sequence and counter from 0, a second later
            items.append((t, encode_packet(p)))
    return sorted(items, key=lambda x: x[0])


def _per_packet(body, items):
    clock, col = VirtualClock(), UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[col])
    for t, b in items:
        clock.advance_to(t)
        rx.feed(b, t)
    rx.flush()
    return rx, col


def _bank_rows(body, segments, chunk):
    """Feed the receiver's released rows to a JointBank ``chunk`` packets at a time; joined rows per joint."""
    keep = int(np.ceil(body.receiver.track_seconds * body.rate)) + body.samples_per_packet
    conventions = {j.name: live_convention_of(body.biomechanics, j) for j in body.joints}
    bank = JointBank(list(body.segments), body.joints, keep, conventions={k: v for k, v in conventions.items() if v})
    got = {j.name: [] for j in body.joints}
    for a in range(0, len(segments), chunk):
        jb = bank.update_batch(SegmentBatch.from_updates(segments[a:a + chunk]))
        for u in ([] if jb is None else jb.updates()):
            got[u.name].append(u)
    return bank, got


def _joined(updates, name):
    return np.concatenate([getattr(u, name) for u in updates]) if updates else np.empty(0)


def _check_equal(rx, col, bank, got, body):
    n_rows = 0
    for j in body.joints:
        want = [u for u in col.joints if u.name == j.name]
        assert want, j.name
        for f in ("t", "angle_rad", "pitch_difference_rad", "in_gap"):
            a, b = _joined(got[j.name], f), _joined(want, f)
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), (j.name, f)
        isb = [u.isb_rad for u in want if u.isb_rad is not None]
        if isb:
            assert got[j.name][0].isb_angles == want[0].isb_angles
            assert np.array_equal(_joined(got[j.name], "isb_rad"), np.vstack(isb), equal_nan=True)
        n_rows += len(_joined(want, "t"))
        assert all(u.parent == j.parent and u.child == j.child for u in got[j.name])
    # The tracks end in the same state: what the next packet's joints would read.
    for i, seg in enumerate(bank.segments):
        mine, theirs = bank.track(i).view(), rx._by_segment[seg].track.view()
        for a, b in zip(mine, theirs):
            assert np.array_equal(a, b, equal_nan=True), seg
    return n_rows


@pytest.mark.parametrize("chunk", [1, 3, 64, 10_000])
def test_isb_arm_with_a_restart_and_short_tracks(motion, chunk):
    body = load_body(DOCS / "body-arm-model.toml")
    body = dataclasses.replace(body, receiver=dataclasses.replace(body.receiver, track_seconds=0.3))
    items = _stream(motion, [(1, "humerus"), (2, "forearm")], restart_node=1)
    rx, col = _per_packet(body, items)
    assert rx.node_stats(1).restarts == 1 and {u.session for u in col.segments if u.node_id == 1} == {0, 1}
    assert rx.node_stats(2).lost > 5
    bank, got = _bank_rows(body, col.segments, chunk)
    assert _check_equal(rx, col, bank, got, body) > 500
    assert all(u.isb_rad is not None and u.isb_rad.shape == (len(u), 3) for u in got["elbow"])


@pytest.mark.parametrize("chunk", [1, 7, 10_000])
def test_a_chain_where_one_segment_is_parent_and_child(motion, chunk):
    """humerus → forearm → hand (the forearm is in two joints) and a lone node: the joints' order per segment."""
    nodes = (NodeConfig(1, "humerus"), NodeConfig(2, "forearm"), NodeConfig(3, "hand"), NodeConfig(4, "head"))
    joints = (Joint("wrist", "forearm", "hand"), Joint("elbow", "humerus", "forearm"))
    body = BodyConfig(nodes=nodes, joints=joints, name="chain")
    body = dataclasses.replace(body, receiver=dataclasses.replace(body.receiver, track_seconds=0.5))
    segs = [(1, "humerus"), (2, "forearm"), (3, "humerus"), (4, "forearm")]
    items = _stream(motion, segs, restart_node=2)
    rx, col = _per_packet(body, items)
    bank, got = _bank_rows(body, col.segments, chunk)
    assert _check_equal(rx, col, bank, got, body) > 500
    assert got["elbow"][0].isb_rad is None
    # The lone node's track keeps no pitch (as the receiver's: it is in no joint).
    assert np.isnan(bank.track(3).view()[3]).all() and len(bank.track(3).view()[0]) > 0


def test_one_call_gives_one_update_per_joint_and_none_without_rows():
    bank = JointBank(["a", "b"], [Joint("j", "a", "b")], 20)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (6, 1))
    assert bank.update([0], [0], [0, 6], np.arange(6.0), q, np.zeros(6, bool), 1.0) is None  # b has no rows
    jb = bank.update([1, 0, 1], [0, 0, 0], [0, 6, 12, 18], np.r_[np.arange(6.0), np.arange(6.0, 12), np.arange(6.0, 12)],
                     np.tile(q, (3, 1)), np.zeros(18, bool), 2.0)
    (u,) = jb.updates()
    # After b's first packet rows 0..5, after a's second packet 6..11 (b's second packet brings nothing new).
    assert u.name == "j" and u.t.tolist() == list(np.arange(12.0)) and u.published_time == 2.0
    assert np.all(u.angle_rad == 0.0) and not u.in_gap.any()


def test_bad_arguments_are_value_errors():
    with pytest.raises(ValueError, match="segment 'c'"):
        JointBank(["a", "b"], [Joint("j", "a", "c")], 20)
    with pytest.raises(ValueError, match="keep"):
        JointBank(["a", "b"], [Joint("j", "a", "b")], 0)
    bank = JointBank(["a", "b"], [Joint("j", "a", "b")], 20)
    with pytest.raises(ValueError, match="segment numbers"):
        bank.update([2], [0], [0, 1], [0.0], [[1.0, 0, 0, 0]], [False], 0.0)
    with pytest.raises(ValueError, match="start"):
        bank.update([0], [0], [0], [0.0], [[1.0, 0, 0, 0]], [False], 0.0)
    # The lane's form skips the conversions, not the range: its kernels have no bounds checks.
    i64 = lambda *v: np.array(v, np.int64)  # noqa: E731
    for bad in (2, -1):
        with pytest.raises(ValueError, match="segment numbers"):
            bank.update_rows(i64(bad), i64(0), i64(0, 1), np.zeros(1), np.array([[1.0, 0, 0, 0]]), np.zeros(1, bool), 0.0)
    assert bank.update_rows(i64(0), i64(0), i64(0, 1), np.zeros(1), np.array([[1.0, 0, 0, 0]]), np.zeros(1, bool), 0.0) is None
    # A bad number after a good one: refused before the good packet's row is written.
    turned = np.array([[np.cos(0.4), np.sin(0.4), 0, 0]] * 2)
    with pytest.raises(ValueError, match="segment numbers"):
        bank.update_rows(i64(0, 2), i64(0, 0), i64(0, 1, 2), np.array([0.02, 0.02]), turned, np.zeros(2, bool), 0.0)
    fresh = JointBank(["a", "b"], [Joint("j", "a", "b")], 20)
    fresh.update_rows(i64(0), i64(0), i64(0, 1), np.zeros(1), np.array([[1.0, 0, 0, 0]]), np.zeros(1, bool), 0.0)
    both = (i64(1, 0), i64(0, 0), i64(0, 1, 2), np.array([0.02, 0.04]), np.array([[1.0, 0, 0, 0]] * 2), np.zeros(2, bool), 0.0)
    got, want = bank.update_rows(*both), fresh.update_rows(*both)
    np.testing.assert_array_equal(got.t, want.t)
    np.testing.assert_array_equal(got.angle_rad, want.angle_rad)


def test_a_bank_track_keeps_the_newest_rows_with_or_without_given_pitch():
    """The window is the last ``keep`` rows appended since the last clear (the receiver's track contract)."""
    from wsnmocap import joints as jt

    rng = np.random.default_rng(8)
    keep = 13
    bank = JointBank(["a", "b"], [Joint("j", "a", "b")], keep)
    track, every = bank.track(0), [[], [], [], []]
    for k, n in enumerate([5, 6, 1, 13, 20, 6, 6, 6, 3]):  # wraps the storage, and a packet longer than the track
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        t, gap = np.arange(n) + 100.0 * k, rng.random(n) < 0.3
        pitch = np.empty(n)
        jt.pitch_rows(q, pitch)
        given = pitch + 1.0 if k % 2 else None  # a given pitch is stored as given
        track.append(t, q, gap, given)
        for rows, x in zip(every, (t, q, gap, pitch if given is None else given)):
            rows.append(x)
        for got, rows in zip(track.view(), every):
            assert np.array_equal(got, np.concatenate(rows)[-keep:])
    track.clear()
    assert len(track.view()[0]) == 0
