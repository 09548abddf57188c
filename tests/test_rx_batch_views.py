"""The per-member views the group path cuts from a wake-up's batches: every field there, and the same values as built whole.

``SegmentBatch.packets`` and ``JointSlice.part`` build their results without the frozen dataclass's
``__init__`` (updates._built): a field left out would surface only when a listener reads it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from wsnmocap.joints import Joint
from wsnmocap.streaming.joint_batch import JointBank, JointBatch, join_banks
from wsnmocap.streaming.updates import SegmentBatch, SegmentUpdate


def _update(node: int, n: int, seed: int) -> SegmentUpdate:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return SegmentUpdate(node_id=node, segment=f"s{node}", seq=seed, session=node % 2, sample_index=np.arange(n) + 10 * seed,
                         t=rng.random(n), q=q / np.linalg.norm(q, axis=1, keepdims=True), in_gap=rng.random(n) < 0.3,
                         lam=seed % 3, saturated=rng.random(n) < 0.2, arrival_time=float(seed), published_time=99.0)


def test_packets_of_a_segment_batch_is_the_batch_of_those_packets_built_whole():
    ups = [_update(i % 3, 4 + i, i) for i in range(7)]
    whole = SegmentBatch.from_updates(ups)
    for a, b in [(0, 7), (2, 5), (6, 7), (3, 3)]:
        got, want = whole.packets(a, b), SegmentBatch.from_updates(ups[a:b])
        assert type(got) is SegmentBatch
        for f in dataclasses.fields(SegmentBatch):
            g, w = getattr(got, f.name), getattr(want, f.name)
            if f.name == "published_time":
                assert g == whole.published_time
            elif isinstance(w, np.ndarray):
                np.testing.assert_array_equal(g, w, err_msg=f.name)
            else:
                assert g == w, f.name
        assert vars(got).keys() == {f.name for f in dataclasses.fields(SegmentBatch)}


def test_a_member_part_of_a_shared_joint_batch_has_every_field_renamed_to_the_member():
    joints = (Joint("elbow", parent="upper", child="fore"),)
    banks = [JointBank(["upper", "fore"], joints, 20) for _ in range(2)]
    shared, slices = join_banks(banks)
    rng = np.random.default_rng(1)
    seg = np.array([0, 1, 2, 3, 0, 1, 2, 3], np.int64)  # member 0's two segments, then member 1's, twice
    start = np.arange(0, 8 * 3 + 1, 3, dtype=np.int64)
    t = np.repeat(np.arange(2.0), 12) + np.tile(np.arange(3) * 0.02, 8)
    q = rng.normal(size=(24, 4))
    out = shared.update(seg, np.zeros(8, np.int64), start, t, q / np.linalg.norm(q, axis=1, keepdims=True), np.zeros(24, bool), 5.0)
    owners = shared.owners[out.joint]
    for m, part in enumerate(slices):
        a, b = np.searchsorted(owners, [m, m + 1]).tolist()
        got = part.part(out, a, b)
        assert type(got) is JointBatch and vars(got).keys() == {f.name for f in dataclasses.fields(JointBatch)}
        assert got.names == ("elbow",) and got.parents == ("upper",) and got.children == ("fore",)
        np.testing.assert_array_equal(got.joint, out.joint[a:b] - m)
        r0, r1 = int(out.start[a]), int(out.start[b])
        assert r1 > r0 and got.start[0] == 0 and got.start[-1] == r1 - r0
        for name in ("t", "angle_rad", "pitch_difference_rad", "in_gap", "isb_rad"):
            np.testing.assert_array_equal(getattr(got, name), getattr(out, name)[r0:r1], err_msg=name)
        assert got.published_time == 5.0 and got.isb_angles == out.isb_angles[m:m + 1]
