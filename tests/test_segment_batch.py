"""SegmentBatch: the column form of many SegmentUpdates, both ways, value for value."""

import numpy as np
import pytest

from wsnmocap.streaming import SegmentBatch, SegmentUpdate

FIELDS = ("sample_index", "t", "q", "in_gap", "saturated")


def _update(rng, node, n, lam):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gap = np.zeros(n, bool)
    gap[:lam] = True
    return SegmentUpdate(node_id=node, segment=f"seg{node}", seq=int(rng.integers(0, 65536)), session=node % 3,
                         sample_index=np.arange(n, dtype=np.int64) + 10 * node, t=rng.random(n), q=q, in_gap=gap,
                         lam=lam, saturated=rng.random(n) < 0.2, arrival_time=float(rng.random()), published_time=5.0)


@pytest.mark.parametrize("sizes", [(), (6,), (6, 12, 6, 30), (1, 1, 1)])
def test_round_trip_gives_the_same_values_per_packet(sizes):
    rng = np.random.default_rng(len(sizes))
    ups = [_update(rng, i + 1, n, n - 6 if n > 6 else 0) for i, n in enumerate(sizes)]
    batch = SegmentBatch.from_updates(ups)
    assert len(batch) == len(ups)
    assert batch.start[0] == 0 and batch.start[-1] == sum(sizes) == batch.q.shape[0]
    back = batch.updates()
    assert len(back) == len(ups)
    for u, v in zip(ups, back):
        for k in ("node_id", "segment", "seq", "session", "lam", "arrival_time", "published_time"):
            assert getattr(u, k) == getattr(v, k)
        for k in FIELDS:
            got, want = getattr(v, k), getattr(u, k)
            assert got.dtype == want.dtype and np.array_equal(got, want)


def test_rows_of_packet_i_are_its_own():
    rng = np.random.default_rng(7)
    ups = [_update(rng, i + 1, n, 0) for i, n in enumerate((6, 18, 6))]
    batch = SegmentBatch.from_updates(ups)
    np.testing.assert_array_equal(batch.q[6:24], ups[1].q)
    assert batch.node_id.tolist() == [1, 2, 3]
