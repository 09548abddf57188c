"""Offline gap filling (wsnmocap.offline): SO(3) Hermite fill, time reversal, the two-pass smoother."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import quaternion as qt
from wsnmocap.evaluation.synthetic import constant_rotation_trial
from wsnmocap.hybrid import LossTolerantEstimator
from wsnmocap.metrics import orientation_error
from wsnmocap.filters import make_filter
from wsnmocap.offline import (OfflineSettings, fill_gaps, hermite_fill, inverse_right_jacobian, reverse_inputs, seeded_pass,
                              smooth, usable_runs, window_seed)

DT = 0.02


def ang(p, q):
    return orientation_error(p, q).total


@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.lists(st.floats(-1, 1), min_size=4, max_size=4),
       st.integers(1, 40))
@settings(max_examples=40, deadline=None)
def test_constant_body_rate_is_reproduced_exactly(w, q0, n):
    """q_b = q_a ⊗ exp(ω·T) with ω at both ends: the fill is q_a ⊗ exp(ω·t) (J⁻¹(r)·ω = ω for r ∥ ω)."""
    q_a = np.asarray(q0) + np.array([1.5, 0, 0, 0])
    q_a /= np.linalg.norm(q_a)
    w = np.asarray(w)
    big_t = (n + 1) * DT
    if np.linalg.norm(w) * big_t >= np.pi - 1e-3:
        return
    q_b = qt.multiply(q_a, qt.from_rotvec(w * big_t))
    fill = hermite_fill(q_a, w * big_t, q_b, w * big_t, n)
    t = np.arange(1, n + 1) * DT
    want = qt.multiply(q_a, qt.from_rotvec(np.outer(t, w)))
    assert np.max(ang(fill, want)) < 1e-9


def test_zero_rates_give_the_geodesic_and_exact_ends():
    q_a = qt.from_axis_angle([0, 0, 1], 0.2)
    q_b = qt.from_axis_angle([1, 1, 0], 1.1)
    fill = hermite_fill(q_a, np.zeros(3), q_b, np.zeros(3), 9)
    rel = qt.as_rotvec(qt.multiply(qt.conjugate(q_a), fill))
    r = qt.as_rotvec(qt.multiply(qt.conjugate(q_a), q_b))
    # Every point on the geodesic (axis of r), angles increasing from 0 to |r| with smooth-step timing.
    np.testing.assert_allclose(np.cross(rel, r), 0.0, atol=1e-12)
    s = np.arange(1, 10) / 10.0
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), (3 * s**2 - 2 * s**3) * np.linalg.norm(r), atol=1e-12)
    assert hermite_fill(q_a, np.zeros(3), q_b, np.zeros(3), 0).shape == (0, 4)


def test_inverse_right_jacobian_inverts_the_right_jacobian():
    """Against an independent J_r: dr/dt from a finite difference of log(exp(r) ⊗ exp(w·h))."""
    r = np.array([0.4, -1.1, 0.7])
    w = np.array([0.3, 0.2, -0.5])
    h = 1e-6
    num = (qt.as_rotvec(qt.multiply(qt.from_rotvec(r), qt.from_rotvec(w * h))) - r) / h
    np.testing.assert_allclose(inverse_right_jacobian(r) @ w, num, atol=1e-5)
    np.testing.assert_allclose(inverse_right_jacobian(np.zeros(3)), np.eye(3), atol=1e-15)


def test_reversed_gyro_integrates_the_recording_backwards():
    tr = constant_rotation_trial(n=200, omega=0.9)
    n = 200
    ok = np.ones(n, bool)
    ok[50] = False
    g, a, m, d, u = reverse_inputs(tr.gyr, tr.acc, tr.mag, np.full(n, DT), ok)
    q = tr.quat_ref[-1]
    for i in range(1, n):
        q = qt.multiply(q, qt.from_rotvec(g[i] * d[i]))
        assert ang(q, tr.quat_ref[n - 1 - i]) < 1e-9
    np.testing.assert_array_equal(a, tr.acc[::-1])
    # Reversed sample i needs original samples n-1-i and n-i.
    assert list(np.flatnonzero(~u)) == [n - 1 - 50, n - 50]


def test_fill_gaps_holds_at_the_edges_and_fills_inside():
    tr = constant_rotation_trial(n=100, omega=0.5)
    usable = np.ones(100, bool)
    usable[:3] = usable[40:52] = usable[95:] = False
    out = fill_gaps(np.where(usable[:, None], tr.quat_ref, np.nan), tr.gyr, np.full(100, DT), usable)
    np.testing.assert_array_equal(out[:3], np.tile(tr.quat_ref[3], (3, 1)))
    np.testing.assert_array_equal(out[95:], np.tile(tr.quat_ref[94], (5, 1)))
    assert np.max(ang(out[40:52], tr.quat_ref[40:52])) < 1e-9  # constant rate: exact


def madgwick(beta=0.0):
    """β = 0: pure gyro integration, exact up to its first-order steps on noise-free data (a Madgwick filter with a
    gain keeps a lag of its own on a rotating sensor, ≈ 1.7° at 1.5 rad/s and β = 0.05)."""
    return make_filter("madgwick", beta=beta)


def test_smooth_of_an_exact_recording_is_exact_in_and_around_a_gap():
    """Noise-free constant rotation: the restarts find the truth (the rotated means are exact), the Hermite fill is
    exact for a constant rate; the passes weigh the same where both have an estimate."""
    tr = constant_rotation_trial(n=400, omega=0.7)
    rec = np.ones(400, bool)
    rec[200:224] = False
    res = smooth(madgwick(), tr.gyr, tr.acc, tr.mag, DT, rec)
    assert np.max(ang(res.q, tr.quat_ref)) < 1e-4
    w = res.forward_weight
    # Sample 199's reversed rate would span the lost sample 200: only the forward pass has it.
    assert np.isnan(w[200:224]).all() and w[199] == 1.0
    np.testing.assert_array_equal(w[:199], 0.5)
    np.testing.assert_array_equal(w[224:], 0.5)
    np.testing.assert_array_equal(res.in_gap, ~rec)


def test_smooth_beats_the_causal_pass_after_a_gap():
    """Madgwick on a constant rotation: the causal pass keeps the gap's error (β = 0: for ever; β = 0.05: for
    seconds); the smoother restarts from the samples after the gap and is within its filter's own lag."""
    tr = constant_rotation_trial(n=600, omega=1.5)
    rec = np.ones(600, bool)
    rec[300:330] = False
    for beta, within_deg in ((0.0, 0.05), (0.05, 1.8)):
        res = smooth(madgwick(beta), tr.gyr, tr.acc, tr.mag, DT, rec)
        fwd = LossTolerantEstimator(madgwick(beta), "hold").run(tr.gyr, tr.acc, tr.mag, dt=DT, received=rec).q
        e_s = ang(res.q, tr.quat_ref)
        e_f = ang(fwd, tr.quat_ref)
        assert e_f[330:380].min() > np.radians(40)
        assert np.max(e_s) < np.radians(within_deg)


def test_smooth_leaves_the_given_filter_alone_and_refuses_other_objects():
    f = madgwick()
    f.q = [1.0, 0.0, 0.0, 0.0]
    tr = constant_rotation_trial(n=100, omega=0.7)
    smooth(f, tr.gyr, tr.acc, tr.mag, DT)
    np.testing.assert_array_equal(f.q, [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="filt"):
        smooth(lambda *a: None, tr.gyr, tr.acc, tr.mag, DT)


@given(st.lists(st.booleans(), min_size=0, max_size=40))
def test_usable_runs_are_the_runs_of_true(flags):
    u = np.array(flags, bool)
    runs = usable_runs(u)
    back = np.zeros(len(u), bool)
    for s, e in runs:
        assert s < e and back[s:e].sum() == 0
        back[s:e] = True
    np.testing.assert_array_equal(back, u)
    # Runs are maximal: separated by at least one False.
    assert all(b[0] > a[1] for a, b in zip(runs, runs[1:]))


def test_window_seed_is_exact_on_noise_free_samples_and_averages_out_zero_mean_acceleration():
    tr = constant_rotation_trial(n=300, omega=1.1)
    q = window_seed(tr.gyr, tr.acc, tr.mag, np.full(300, DT))
    assert ang(q, tr.quat_ref[0]) < 1e-9
    # A cosine body acceleration over whole periods (in the earth frame) has zero mean: the seed stays exact,
    # while a TRIAD on the first sample alone is off by the acceleration's tilt.
    t = np.arange(300) * DT
    push = np.outer(3.0 * np.cos(2 * np.pi * t / (100 * DT)), [1.0, 0.0, 0.0])
    acc = tr.acc + qt.rotate(qt.conjugate(tr.quat_ref), push)
    assert ang(window_seed(tr.gyr, acc, tr.mag, np.full(300, DT)), tr.quat_ref[0]) < 1e-6
    assert ang(window_seed(tr.gyr[:1], acc[:1], tr.mag[:1], np.full(1, DT)), tr.quat_ref[0]) > np.radians(1)
    assert np.isnan(window_seed(tr.gyr[:2], np.full((2, 3), np.nan), tr.mag[:2], np.full(2, DT))).all()


def test_seeded_pass_restarts_between_the_prediction_and_the_window_by_gap_rate_change_and_window_length():
    """The magnetometer lies by a constant heading after the gap (the window estimate is turned by 30° about up, the
    prediction is not): the restart is SLERP(prediction, window, x / (x + balance²)), x = (T·(ω0 + |Δω|)·L)², T the
    gap's span (lost samples + 1), L the window's length, Δω the change of the rate across the gap. Cases: short and
    long gaps, a one-packet run, and a rate change (a rate offset at the run's first sample, which only the
    prediction uses)."""
    n = 400
    tr = constant_rotation_trial(n=n, omega=0.4)
    turn = qt.from_axis_angle([0, 0, 1], np.radians(30))
    for gap, stop, kick in ((1, n, 0.0), (5, n, 0.0), (100, n, 0.0), (1, 207, 0.0), (5, n, 2.0), (100, 306, 0.0)):
        rec = np.ones(n, bool)
        rec[200:200 + gap] = False
        rec[stop:] = False
        k = 200 + gap
        m = tr.mag.copy()
        m[k:] = qt.rotate(qt.conjugate(tr.quat_ref[k:]), qt.rotate(turn, qt.rotate(tr.quat_ref[k:], tr.mag[k:])))
        g = tr.gyr.copy()
        g[k] += [kick, 0.0, 0.0]
        q = seeded_pass(make_filter("madgwick", beta=0.0), g, tr.acc, m, np.full(n, DT), rec,
                        window=3.01, balance=0.9, rate_floor=1.0)
        span, length = (gap + 1) * DT, min(stop - k, 151) * DT
        x = (span * (1.0 + kick) * length) ** 2
        pred = qt.multiply(tr.quat_ref[199], qt.from_rotvec(0.5 * (g[199] + g[k]) * span))
        # The turned field makes TRIAD see the sensor turned back by 30°: turn⁻¹ ⊗ q.
        window = qt.multiply(qt.conjugate(turn), tr.quat_ref[k])
        want = qt.slerp(qt.canonical(pred), qt.canonical(window), x / (x + 0.9**2))
        assert ang(q[k], want) < 1e-4
        assert np.isnan(q[200:k]).all() and np.isnan(q[stop:]).all()


def test_bad_settings_name_the_parameter():
    with pytest.raises(ValueError, match="balance"):
        OfflineSettings(balance=float("nan"))
    with pytest.raises(ValueError, match="window"):
        OfflineSettings(window=-1.0)
    with pytest.raises(ValueError, match="balance"):
        OfflineSettings(balance=0.0)
    with pytest.raises(ValueError, match="rate_floor"):
        OfflineSettings(rate_floor=True)
