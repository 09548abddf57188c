"""Bridging and filling gaps with the node's orientation (strategies bridge, bridge+fill)."""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import LossTolerantEstimator, NodePackets, parse_strategy, run_bridged
from wsnmocap.hybrid.bridge import bridge_orientation, fill_gap, packet_increment, recover_ends

from rotation_scenes import tilted_rotation  # tests/rotation_scenes.py, shared with test_mut_bridge_fill

DT = 0.02
P = 6


def _ends(rv_per_packet, n):
    """Node orientations at packet ends for a motion of rotation vectors per packet."""
    q = [np.array([1.0, 0, 0, 0])]
    for i in range(n):
        q.append(qt.multiply(q[-1], qt.from_rotvec(rv_per_packet(i))))
    return np.array(q)


def test_bridge_carries_the_estimate_by_the_increment_only():
    rng = np.random.default_rng(0)
    q_pre = qt.normalize(rng.normal(size=4))
    frame = qt.normalize(rng.normal(size=4))  # the node's unknown power-on frame
    inc = qt.from_rotvec([0.3, -0.2, 0.5])
    got = bridge_orientation(q_pre, frame, qt.multiply(frame, inc))
    assert np.degrees(qt.angle_between(got, qt.multiply(q_pre, inc))) < 1e-9


def test_a_gyro_bias_costs_only_bias_times_gap():
    """The node integrates uncorrected gyro: its absolute drift grows without bound, the bridge's error does not."""
    bias = np.radians([1.0, -0.5, 0.8])  # rad/s
    true_rate = np.array([0.0, 0.0, 0.5])
    node = lambda t: qt.from_rotvec((true_rate + bias) * t)
    truth = lambda t: qt.from_rotvec(true_rate * t)
    gap = 0.5
    errs, drift = [], []
    for t0 in (1.0, 100.0, 3600.0):
        got = bridge_orientation(truth(t0), node(t0), node(t0 + gap))
        errs.append(float(qt.angle_between(got, truth(t0 + gap))))
        drift.append(float(qt.angle_between(node(t0), truth(t0))))
    assert errs == pytest.approx([errs[0]] * 3, abs=1e-9)  # the same after 1 s or 1 h
    assert errs[0] == pytest.approx(np.linalg.norm(bias) * gap, rel=0.01)
    assert drift[1] > 50 * errs[0]  # while the node's own value has long drifted


def test_packet_increment_integrates_the_samples():
    g = np.tile([0.0, 1.0, 0.0], (P, 1))
    assert np.degrees(qt.angle_between(packet_increment(g, DT), qt.from_rotvec([0, P * DT, 0]))) < 1e-9


def test_recover_ends_closes_and_corrects_rounding():
    rv = lambda i: np.array([0.1 * np.sin(i), 0.2, -0.05 * i])
    ends = _ends(rv, 8)  # ends[i]: end of packet i - 1
    lost = 3  # packets 4, 5, 6 lost; 7 received; row 0 = end of packet 3
    # hist[j-1]: rotation over packet 7 - j  (ends index 7 - j + 1 is its end)
    hist = np.array([qt.as_rotvec(qt.multiply(qt.conjugate(ends[7 - j]), ends[8 - j])) for j in range(1, 6)])
    step = 0.01
    noisy = hist + np.random.default_rng(1).uniform(-step / 2, step / 2, hist.shape)
    er = recover_ends(ends[4], ends[7], noisy, np.ones(5, bool), step, lost)
    assert er.closed and not er.inconsistent and er.recovered == 3
    err = np.degrees(qt.angle_between(er.ends, ends[4:8]))
    assert err[0] < 1e-9 and err[-1] < 1e-9 and err.max() < np.degrees(step)
    # a rounding common to every increment is removed by spreading the closure residual
    er = recover_ends(ends[4], ends[7], hist + [step / 2, 0, 0], np.ones(5, bool), step, lost)
    assert np.degrees(qt.angle_between(er.ends, ends[4:8])).max() < 0.2 * np.degrees(step)  # uncorrected: 0.5 to 1.5 steps
    # a history that contradicts the cumulative values is refused
    bad = hist.copy()
    bad[1] += 0.3
    er = recover_ends(ends[4], ends[7], bad, np.ones(5, bool), step, lost)
    assert er.inconsistent and er.recovered == 0
    # a burst longer than K + 1: the K ends after the gap are rebuilt, the rest is not
    er = recover_ends(ends[0], ends[7], hist[:2], np.ones(2, bool), step, 7)
    assert not er.closed and er.recovered == 3
    assert np.all(np.isnan(er.ends[1:5])) and np.degrees(qt.angle_between(er.ends[5:], ends[5:8])).max() < 1e-6


def test_hermite_fill_is_exact_for_a_constant_rate():
    w = np.array([0.4, -1.0, 2.0])
    lost = 3
    ends = np.array([qt.from_rotvec(w * P * DT * i) for i in range(lost + 1)])
    ends[1] = np.nan  # an unrecovered end is spanned
    out = fill_gap(ends, w, w, P, DT)
    true = qt.from_rotvec(w[None, :] * DT * np.arange(1, lost * P + 1)[:, None])
    assert out.shape == (lost * P, 4)
    assert np.degrees(qt.angle_between(out, true)).max() < 1e-6


def _synthetic(n):
    """Rotation about a tilted axis with consistent acc/mag (ENU, no noise)."""
    return tilted_rotation(n, DT)


def test_run_bridged_matches_the_lossless_run_after_a_gap():
    m = 60
    n = m * P
    gyr, acc, mag, q_true = _synthetic(n)
    node = qt.multiply(np.tile(qt.conjugate(q_true[0]), (m, 1)), q_true[P - 1::P])  # node frame = start pose
    k = 5
    hist = np.full((m, k, 3), np.nan)
    for i in range(m):
        for j in range(1, k + 1):
            if i - j >= 1:
                hist[i, j - 1] = qt.as_rotvec(qt.multiply(qt.conjugate(node[i - j - 1]), node[i - j]))
    rec = np.ones(m, bool)
    rec[20:24] = False
    pk = NodePackets(rec, node, hist, np.full((m, k), 1e-6))
    lossless = LossTolerantEstimator("madgwick", "hold").run(gyr, acc, mag, dt=DT).q
    res, counts = run_bridged(LossTolerantEstimator("madgwick", "hold"), gyr, acc, mag, DT, pk, P)
    held = LossTolerantEstimator("madgwick", "hold").run(gyr, acc, mag, dt=DT, received=np.repeat(rec, P)).q
    after = slice(24 * P, 24 * P + 10)
    assert counts.gaps == 1 and counts.bridged == 1
    # what differs is the acc/mag correction the lossless filter applied during the gap
    assert np.degrees(qt.angle_between(res.q[after], lossless[after])).max() < 0.2
    assert np.degrees(qt.angle_between(held[after], lossless[after])).max() > 5
    filled, c2 = run_bridged(LossTolerantEstimator("madgwick", "hold"), gyr, acc, mag, DT, pk, P, fill=True)
    gap = slice(20 * P, 24 * P)
    assert c2.history_closed == 1 and c2.ends_recovered == 4
    # the fill is the pre-gap estimate moved by the node's true increments (exact history here)
    s_pre = 20 * P - 1
    carried = qt.multiply(np.tile(qt.multiply(res.q[s_pre], qt.conjugate(q_true[s_pre])), (4 * P, 1)), q_true[gap])
    assert np.degrees(qt.angle_between(filled.q[gap], carried)).max() < 0.01
    assert np.degrees(qt.angle_between(held[gap], carried)).max() > 5
    assert np.array_equal(filled.q[after], res.q[after])  # the fill is a late correction only


def test_strategy_names():
    assert parse_strategy("bridge+fill") == parse_strategy("fill+bridge")
    for bad in ("fill", "bridge+slerp", "bridge+gated"):
        with pytest.raises(ValueError):
            parse_strategy(bad)


def test_a_history_contradicting_the_cumulative_values_is_counted_not_used():
    m = 40
    n = m * P
    gyr, acc, mag, q_true = _synthetic(n)
    node = qt.multiply(np.tile(qt.conjugate(q_true[0]), (m, 1)), q_true[P - 1::P])
    k = 2
    hist = np.full((m, k, 3), np.nan)
    for i in range(2, m):
        for j in range(1, k + 1):
            if i - j >= 1:
                hist[i, j - 1] = qt.as_rotvec(qt.multiply(qt.conjugate(node[i - j - 1]), node[i - j]))
    hist[10, 0] += 0.5  # corrupt (or a node that rebooted): received packets around it disagree
    hist[25, 1] += 0.5  # inside a gap: the chain does not close
    rec = np.ones(m, bool)
    rec[23:25] = False
    pk = NodePackets(rec, node, hist, np.full((m, k), 1e-4))
    res, counts = run_bridged(LossTolerantEstimator("madgwick", "hold"), gyr, acc, mag, DT, pk, P, fill=True)
    assert counts.history_inconsistent == 2 and counts.history_closed == 0 and counts.gaps == 1
    assert np.all(np.isfinite(res.q[P:]))


def test_the_filters_bias_estimate_is_taken_out_of_the_increment():
    true_rate = np.array([0.0, 0.0, 0.7])
    truth = lambda t: qt.from_rotvec(true_rate * t)
    t0, gap = 50.0, 0.96
    for bias, factor in ((np.radians([0.0, 0.0, 3.0]), 0.003), (np.radians([3.0, -2.0, 1.0]), 0.35)):
        node = lambda t: qt.from_rotvec((true_rate + bias) * t)
        plain = qt.angle_between(bridge_orientation(truth(t0), node(t0), node(t0 + gap)), truth(t0 + gap))
        fixed = qt.angle_between(bridge_orientation(truth(t0), node(t0), node(t0 + gap), bias, gap), truth(t0 + gap))
        assert plain == pytest.approx(np.linalg.norm(bias) * gap, rel=0.05)
        # exact for a bias along the motion's axis, first order (|ω||b|T²/2 left) across it
        assert fixed < factor * plain


@pytest.mark.parametrize("filt", ["ekf", "mahony"])
def test_other_filters_are_bridged_through_their_public_state(filt):
    m = 60
    n = m * P
    gyr, acc, mag, q_true = _synthetic(n)
    node = qt.multiply(np.tile(qt.conjugate(q_true[0]), (m, 1)), q_true[P - 1::P])
    rec = np.ones(m, bool)
    rec[20:26] = False
    pk = NodePackets(rec, node, np.full((m, 1, 3), np.nan), np.full((m, 1), 1e-4))
    lossless = LossTolerantEstimator(filt, "hold").run(gyr, acc, mag, dt=DT).q
    held = LossTolerantEstimator(filt, "hold").run(gyr, acc, mag, dt=DT, received=np.repeat(rec, P)).q
    res, counts = run_bridged(LossTolerantEstimator(filt, "hold"), gyr, acc, mag, DT, pk, P, correct_bias=True)
    after = slice(26 * P, 26 * P + 10)
    assert counts.bridged == 1
    assert np.degrees(qt.angle_between(res.q[after], lossless[after])).max() < 0.5
    assert np.degrees(qt.angle_between(held[after], lossless[after])).max() > 5



def test_solve_ends_gives_back_exact_ends_from_exact_links():
    from wsnmocap.hybrid.bridge import solve_ends
    rng = np.random.default_rng(4)
    true = qt.normalize(rng.normal(size=(8, 4)))
    fixed = np.zeros(8, bool)
    fixed[[0, 3, 7]] = True
    rel = lambda a, b: qt.as_rotvec(qt.multiply(qt.conjugate(true[a]), true[b]))
    links = [(a, b, rel(a, b), 1e-3) for a, b in ((0, 1), (1, 2), (2, 3), (0, 2), (3, 5), (5, 6), (4, 6))]
    guess = np.where(fixed[:, None], true, qt.normalize(true + rng.normal(scale=0.2, size=(8, 4))))
    guess[7] = true[7]
    out = solve_ends(guess, fixed, links, iterations=8)
    assert np.degrees(qt.angle_between(out[:7], true[:7])).max() < 1e-6
    assert np.array_equal(out[fixed], true[fixed])  # fixed rows untouched
    with pytest.raises(ValueError, match="first guess"):
        solve_ends(np.where(fixed[:, None], true, np.nan), fixed, links)


def _gap_case(spans, lost, corrupt=None, noise=0.0):
    """Exact (or rounded) node values of 30 packets with a burst of ``lost`` packets ending at packet 20."""
    from wsnmocap.hybrid.bridged import BridgeCounts, gap_fill
    rng = np.random.default_rng(lost)
    m, post = 30, 20
    node = _ends(lambda i: np.array([0.3 * np.sin(0.9 * i), 0.2, -0.1 * np.cos(0.5 * i)]), m - 1)
    offs = np.concatenate([[0], np.cumsum(spans)])
    hist = np.full((m, len(spans), 3), np.nan)
    for i in range(m):
        for j in range(len(spans)):
            if i - 1 - offs[j + 1] >= 0:
                hist[i, j] = qt.as_rotvec(qt.multiply(qt.conjugate(node[i - 1 - offs[j + 1]]), node[i - 1 - offs[j]]))
    hist += rng.uniform(-noise, noise, size=hist.shape)
    if corrupt is not None:
        hist[corrupt, 0] += 0.4
    rec = np.ones(m, bool)
    rec[post - lost:post] = False
    pk = NodePackets(rec, np.where(rec[:, None], node, np.nan), hist, np.full(hist.shape[:2], max(2 * noise, 1e-9)),
                     np.array(spans))
    gyr = np.zeros((m * P, 3))  # the fill reads the rates at the gap's ends only
    pre = post - lost - 1

    def fill(f):
        c = BridgeCounts()
        q = gap_fill(pk, gyr, DT, P, pre, post, node[pre], node[post - 1], c, np.zeros(3), f)
        return q[P - 1::P], c  # the estimate at each lost packet's end (q_pre = node: same frame)
    return fill, node[pre + 1:post]


def test_later_packets_measure_the_ends_the_first_skips():
    # spans 1, 2, 2: a burst of 4 leaves the end two packets into the gap to the Hermite, the next packet gives it.
    fill, true = _gap_case((1, 2, 2), 4)
    one, c1 = fill(1)
    two, c2 = fill(2)
    assert c1.ends_recovered == 3 and c2.ends_recovered == 4 and c2.history_inconsistent == 0
    assert np.degrees(qt.angle_between(two, true)).max() < 1e-6
    assert np.degrees(qt.angle_between(one, true)).max() > 0.5


def test_more_packets_shrink_the_rounding_error():
    errs = {f: [] for f in (1, 3)}
    for lost in (3, 4, 5, 6):
        fill, true = _gap_case((1, 1, 2, 2, 4), lost, noise=0.03)
        for f in errs:
            errs[f].append(np.degrees(qt.angle_between(fill(f)[0], true)))
    rms = {f: np.sqrt(np.mean(np.concatenate(e) ** 2)) for f, e in errs.items()}
    assert rms[3] < 0.8 * rms[1]


def test_a_corrupt_history_after_the_gap_is_counted_and_left_out():
    # packet 22 re-measures ends that packets 20 and 21 give too
    fill, true = _gap_case((1, 1, 2, 2, 4), 4, corrupt=22)
    got, c = fill(3)
    assert c.history_inconsistent == 1
    assert np.degrees(qt.angle_between(got, true)).max() < 1e-6
    # a corrupt first packet: its chain does not close, the next two still give every end
    fill, true = _gap_case((1, 1, 2, 2, 4), 4, corrupt=20)
    got, c = fill(3)
    assert c.history_inconsistent == 1
    assert np.degrees(qt.angle_between(got, true)).max() < 1e-6


def _cubic_axis_motion(t):
    """Rotation about a fixed axis by a cubic angle: a C2 spline through its knots is exact."""
    axis = np.array([0.36, -0.48, 0.8])
    theta = 2.0 * t**3 - 3.0 * t**2 + 4.0 * t
    rate = 6.0 * t**2 - 6.0 * t + 4.0
    return qt.from_rotvec(theta[:, None] * axis), rate[:, None] * axis


def test_c2_knot_rates_reproduce_a_cubic_rotation_exactly():
    from wsnmocap.hybrid.bridge import c2_knot_rates

    t = np.array([0.0, 0.12, 0.24, 0.6, 0.72, 1.2])  # uneven: skipped packet ends
    knots, rate = _cubic_axis_motion(t)
    got = np.array(c2_knot_rates(knots, t, rate[0], rate[-1]))
    assert np.max(np.abs(got - rate)) < 1e-9
    # The mean of the neighbouring chord rates (the default tangents) is not exact here.
    chord = [qt.as_rotvec(qt.multiply(qt.conjugate(knots[i]), knots[i + 1])) / (t[i + 1] - t[i]) for i in range(5)]
    mean = 0.5 * (np.array(chord[:-1]) + np.array(chord[1:]))
    assert np.max(np.abs(mean - rate[1:-1])) > 0.05


def test_fill_switches_to_the_c2_spline_above_its_speed():
    lost = 10
    t = np.arange(lost * P + 1) * DT
    q, rate = _cubic_axis_motion(t)
    ends = q[::P].copy()
    ends[[3, 5, 6, 7]] = np.nan  # ends the history did not give
    true = q[1:]
    c2 = fill_gap(ends, rate[0], rate[-1], P, DT, c2_speed=0.0)
    herm = fill_gap(ends, rate[0], rate[-1], P, DT)
    assert np.max(np.degrees(qt.angle_between(c2, true))) < 1e-6  # exact: cubic angle, fixed axis
    assert np.max(np.degrees(qt.angle_between(herm, true))) > 0.1
    # The gap's mean speed here is 4 rad/s: a threshold above it keeps the default tangents.
    assert np.array_equal(fill_gap(ends, rate[0], rate[-1], P, DT, c2_speed=5.0), herm)
    assert np.array_equal(fill_gap(ends, rate[0], rate[-1], P, DT, c2_speed=3.0), c2)
