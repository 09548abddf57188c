"""Mutation review (session 9) of the bridged driver (hybrid/bridged.py): what the suite left open.

tests/test_bridge.py and the other v2 tests run ``bridge+fill`` without a gyro bias in the fill, and never ask
for another ``fill_packets`` through :func:`run_bridged`. Each test below fails on a mutation that left the
suite green:

* the fill takes the bias out as ``exp(−b·τ)``, τ the time since the pre-gap sample (``dt·1 … dt·n``): the
  opposite sign, or τ counted from 0, kept every test green;
* :func:`run_bridged` bridges over the gap's own duration (from the last received sample to the sample before
  the first packet after it) and passes the ``fill_packets`` asked for: a packet more, or the default instead,
  kept every test green;
* a non-finite bias estimate of the filter is not used (zeros instead);
* the least-squares refinement over later packets keeps the last lost packet's end fixed (it is exact: the
  post-gap value and its own gyro): leaving it free let rounded histories move it, and the suite stayed green.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import LossTolerantEstimator, NodePackets, run_bridged
from wsnmocap.hybrid import bridged
from wsnmocap.hybrid.bridged import BridgeCounts, gap_fill

from rotation_scenes import tilted_rotation  # tests/rotation_scenes.py
from test_bridge import _gap_case

DT, P = 0.02, 6


def test_the_fill_takes_a_known_gyro_bias_out_sample_by_sample():
    """A constant rate w about z, the node integrating w + b (a bias along the same axis): the node's ends drift
    by b·t, and the fill with bias b must be the true orientation F ⊗ exp(w·t) at every lost sample (exactly:
    a constant rate is filled exactly, and rotations about one axis commute)."""
    w, b = np.array([0.0, 0.0, 0.9]), np.array([0.0, 0.0, 0.05])
    m, post, lost = 30, 20, 4
    pre = post - lost - 1
    t_end = (np.arange(m) + 1) * P * DT  # time at each packet's last sample
    node = qt.from_rotvec((w + b)[None, :] * t_end[:, None])
    rec = np.ones(m, bool)
    rec[pre + 1:post] = False
    pk = NodePackets(rec, np.where(rec[:, None], node, np.nan), np.full((m, 1, 3), np.nan), np.full((m, 1), 1e-4))
    gyr = np.tile(w + b, (m * P, 1))  # what the node measures
    frame = qt.from_rotvec([0.3, -1.1, 0.4])  # the estimate's earth frame against the node's power-on frame
    q_pre = qt.multiply(frame, qt.from_rotvec(w * t_end[pre]))
    node_last = qt.from_rotvec((w + b) * (t_end[post] - P * DT))  # at the sample before the post-gap packet
    q = gap_fill(pk, gyr, DT, P, pre, post, q_pre, node_last, BridgeCounts(), b, 1)
    t = t_end[pre] + DT * np.arange(1, lost * P + 1)
    truth = qt.multiply(np.tile(frame, (t.size, 1)), qt.from_rotvec(w[None, :] * t[:, None]))
    assert q.shape == (lost * P, 4)
    assert np.degrees(qt.angle_between(q, truth)).max() < 1e-9
    # Without the bias the fill drifts by b·τ: the known answer is not met by chance.
    q0 = gap_fill(pk, gyr, DT, P, pre, post, q_pre, node_last, BridgeCounts(), np.zeros(3), 1)
    assert qt.angle_between(q0, truth)[-1] == pytest.approx(b[2] * (t[-1] - t_end[pre]), rel=1e-6)


def test_run_bridged_bridges_over_the_gaps_duration_and_fills_with_the_packets_asked_for(monkeypatch):
    m = 40
    gyr, acc, mag, q_true = tilted_rotation(m * P, DT)
    node = qt.multiply(np.tile(qt.conjugate(q_true[0]), (m, 1)), q_true[P - 1::P])
    rec = np.ones(m, bool)
    rec[20:24] = False  # 4 packets lost: 24 samples between the last received one and the one before packet 24
    pk = NodePackets(rec, node, np.full((m, 1, 3), np.nan), np.full((m, 1), 1e-4))
    durations, fills = [], []

    def bridge_spy(*args):
        durations.append(args[4])
        return bridged_orientation(*args)

    def fill_spy(*args):
        fills.append(args[-1])
        return filled(*args)

    bridged_orientation, filled = bridged.bridge_orientation, bridged.gap_fill
    monkeypatch.setattr(bridged, "bridge_orientation", bridge_spy)
    monkeypatch.setattr(bridged, "gap_fill", fill_spy)
    for asked in (1, 3):
        durations.clear(), fills.clear()
        _, counts = run_bridged(LossTolerantEstimator("madgwick", "hold"), gyr, acc, mag, DT, pk, P, fill=True,
                                correct_bias=True, fill_packets=asked)
        assert counts.gaps == counts.bridged == 1
        assert durations == [pytest.approx(4 * P * DT, rel=1e-12)] and fills == [asked]


def test_a_non_finite_bias_estimate_is_not_taken_out():
    def est(bias):
        return types.SimpleNamespace(filter=types.SimpleNamespace(state=types.SimpleNamespace(bias=bias)))

    assert np.array_equal(bridged._bias(est(np.array([0.01, -0.02, 0.03]))), [0.01, -0.02, 0.03])
    for bad in (np.array([np.nan, 0.0, 0.0]), np.array([0.0, np.inf, 0.0]), np.zeros(2), None):
        assert np.array_equal(bridged._bias(est(bad)), np.zeros(3)), bad


@pytest.mark.parametrize("lost", [3, 4, 6])
def test_the_refined_fill_keeps_the_exact_end_before_the_packet_after_the_gap(lost):
    """Histories rounded to 0.03 rad, the fill refined over three packets: the end of the last lost packet is the
    node's exact value (the first packet after the gap and its own gyro), not moved by the rounded links."""
    fill, true = _gap_case((1, 1, 2, 2, 4), lost, noise=0.03)
    ends, counts = fill(3)
    assert counts.history_inconsistent == 0
    assert np.degrees(qt.angle_between(ends[-1], true[-1])) < 1e-9
    assert np.degrees(qt.angle_between(ends[:-1], true[:-1])).max() > 1e-3  # the others do carry the rounding
