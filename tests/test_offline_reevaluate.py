"""``reevaluate(..., offline=True)``: a recording smoothed offline, node by node."""

import numpy as np
import pytest

from test_streaming_recorder import P, RATE, counts_of, lossy_stream, rec, run_live  # noqa: F401 (rec is a fixture)
from wsnmocap.metrics import orientation_error
from wsnmocap.offline import smooth
from wsnmocap.streaming import EstimatorConfig, SensorConfig, arm_body
from wsnmocap.streaming.recorder import reevaluate


def test_offline_reevaluation_is_the_smoother_on_each_nodes_timeline_and_fills_the_gaps(rec, tmp_path):  # noqa: F811
    body = arm_body()
    items, keeps = lossy_stream(rec)
    path = tmp_path / "r.h5"
    run_live(body, items, path)
    strategy = "interp+window"
    off = reevaluate(path, strategy, offline=True)
    causal = reevaluate(path, strategy, method="batch")
    assert off.method == "offline" and causal.method == "batch"
    for nid, seg in ((1, "humerus"), (2, "forearm")):
        gyr, acc, mag = SensorConfig().to_si(counts_of(rec, seg))
        received = np.repeat(keeps[nid], P)

        want = smooth(EstimatorConfig(strategy=strategy).build().filter, gyr, acc, mag, 1 / RATE, received)
        got = off.segments[seg]
        assert np.array_equal(got["q"], want.q, equal_nan=True)
        assert np.array_equal(got["in_gap"], ~received)
        truth = rec[seg].q[: len(received)]
        gap = ~received
        e_off = orientation_error(got["q"][gap], truth[gap]).total
        e_causal = orientation_error(causal.segments[seg]["q"][gap], truth[gap]).total
        assert np.sqrt(np.mean(e_off**2)) < 0.5 * np.sqrt(np.mean(e_causal**2))
    with pytest.raises(ValueError, match="offline"):
        reevaluate(path, offline="yes")
