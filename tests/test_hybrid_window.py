"""The ``window`` recovery strategy (wsnmocap.hybrid.window): evidence since the gap, trusted as it grows."""

import numpy as np
import pytest

from wsnmocap import frames
from wsnmocap import quaternion as qt
from wsnmocap.evaluation.synthetic import constant_rotation_trial
from wsnmocap.filters import EKF, Madgwick, Mahony
from wsnmocap.hybrid import LossTolerantEstimator, RecoverySettings, parse_strategy
from wsnmocap.hybrid import window as W
from wsnmocap.metrics import orientation_error

from rotation_scenes import smooth_turn  # tests/rotation_scenes.py, one home for the turn
from packet_stream import stream_by_packet  # tests/packet_stream.py

DT = 0.02
P = 6
DIP = np.radians(65.0)
UP = frames.gravity_reference(g=9.81)
NORTH = frames.magnetic_reference(DIP, magnitude=48.0)


def make(strategy, kind="madgwick", beta=0.1, **kw):
    f = {"madgwick": lambda: Madgwick(beta), "mahony": Mahony, "ekf": EKF}[kind]()
    return LossTolerantEstimator(f, strategy, settings=RecoverySettings(**kw))


def wobble(n=900, noise=0.05, seed=0):
    q, gyr = smooth_turn(n, DT)
    rng = np.random.default_rng(seed)
    acc = qt.rotate(qt.conjugate(q), np.tile(UP, (n, 1))) + rng.normal(0, 0.1 * noise, (n, 3))
    mag = qt.rotate(qt.conjugate(q), np.tile(NORTH, (n, 1)))
    return q, gyr + rng.normal(0, noise * 0.1, (n, 3)), acc, mag + rng.normal(0, noise, (n, 3))


def run_core(q_true, gyr, acc, mag, q_start, p, wp=None, k0=0, steps=100, smooth=0.0):
    """Feed samples k0.. to a window opened at k0 with prediction q_start; errors (rad) per sample.

    ``smooth`` is window_smooth (0: the MAP estimate itself, so the known answers are exact).
    """
    wp = RecoverySettings(window_smooth=smooth).window_params() if wp is None else wp
    wc = np.zeros(W.W_SIZE)
    out = np.empty(4)
    W.window_start(wc, q_start, p, p)
    err = []
    for k in range(k0, k0 + steps):
        W.window_update(wc, gyr[k], acc[k], mag[k], DT, wp, 9.81, 48.0, DIP, k == k0, out)
        err.append(orientation_error(out, q_true[k]).total)
    return np.array(err), wc


def test_names():
    assert parse_strategy("interp+window") == parse_strategy("window+interp")
    for bad in ("window+slerp", "slerp-output+window"):
        with pytest.raises(ValueError, match="exclude"):
            parse_strategy(bad)
    for name, bad in (("window_noise", 0.0), ("window_tau", -1.0), ("window_mag", -0.1), ("window_tmax", float("nan"))):
        with pytest.raises(ValueError, match=name):
            RecoverySettings(**{name: bad})


@pytest.mark.parametrize("kind, strategy", [("madgwick", "interp+window"), ("mahony", "window"), ("ekf", "ekf+window")])
def test_without_loss_it_is_exactly_the_plain_filter(kind, strategy):
    _, gyr, acc, mag = wobble(600)
    plain = make("hold", kind).filter.run(gyr, acc, mag, dt=DT).q
    np.testing.assert_array_equal(make(strategy, kind).run(gyr, acc, mag, dt=DT).q, plain)


@pytest.mark.parametrize("strategy", ["window", "interp+window"])
def test_batch_equals_streaming_packet_by_packet(strategy):
    n = 1200
    _, gyr, acc, mag = wobble(n)
    ok = np.random.default_rng(3).random(n // P) > 0.2
    rec = np.repeat(ok, P)
    batch = make(strategy).run(gyr, acc, mag, dt=DT, received=rec)
    stream = make(strategy)
    joined = stream_by_packet(stream, gyr, acc, mag, ok, P, DT)
    np.testing.assert_array_equal(joined.q, batch.q[: len(joined.q)])


def test_exact_measurements_and_a_large_prior_converge_to_the_truth():
    """Noise-free directions, a 40° wrong prediction, P = 10 rad²: the MAP estimate reaches the truth."""
    q, gyr, acc, mag = wobble(300, noise=0.0)
    start = qt.multiply(qt.from_rotvec(np.radians(40.0) * np.array([0.6, -0.64, 0.48])), q[100])
    err, _ = run_core(q, gyr, acc, mag, start, 10.0, k0=100, steps=60)
    assert np.degrees(err[0]) < 40.0 and np.degrees(err[10]) < 0.5 and np.degrees(err[-1]) < 0.05


def test_a_small_prior_keeps_the_prediction():
    """When little can have happened (P = 1e-8 rad²) the window follows the gyro from the prediction."""
    q, gyr, acc, mag = wobble(300, noise=0.0)
    start = qt.multiply(qt.from_rotvec([0.0, 0.0, np.radians(5.0)]), q[100])
    err, _ = run_core(q, gyr, acc, mag, start, 1e-8, k0=100, steps=60)
    np.testing.assert_allclose(np.degrees(err), 5.0, atol=0.05)


def test_body_acceleration_averages_away_but_a_single_sample_does_not():
    """A resting sensor shaken sideways at 2 Hz (6 m/s²): one sample tilts TRIAD by up to 31°; the window's mean does not."""
    n = 200
    q = np.tile(qt.from_axis_angle([1.0, 0.0, 0.0], np.radians(15.0)), (n, 1))
    t = np.arange(n) * DT
    push = np.stack([6.0 * np.sin(2 * np.pi * 2.0 * t + 0.3), np.zeros(n), np.zeros(n)], axis=1)
    acc = qt.rotate(qt.conjugate(q), UP + push)
    mag = qt.rotate(qt.conjugate(q), np.tile(NORTH, (n, 1)))
    gyr = np.zeros((n, 3))
    start = qt.multiply(qt.from_rotvec([np.radians(20.0), 0.0, 0.0]), q[0])
    err, wc = run_core(q, gyr, acc, mag, start, 0.1, steps=150)
    single = np.degrees(np.arctan2(np.abs(push[:, 0]), 9.81)).max()
    assert single > 30.0
    # The mean's error falls about as 1/T (a bounded velocity change over a growing window). In the first
    # half period it is as large as one sample's (the means are trusted fast: window_tau 0.05 s); from the
    # second half period on it is well below it, and its envelope halves from the second second to the third.
    e = np.degrees(err)
    assert e[:25].max() < 1.2 * single and e[25:50].max() < 0.6 * single
    assert e[50:100].max() < 12.0 and e[100:150].max() < 0.7 * e[50:100].max() and e[-1] < 1.5
    # The residual uncertainty shrinks with the evidence.
    assert 0.0 < wc[W.W_POST_T] < 0.01


def test_the_window_averages_acceleration_vectors_not_their_directions():
    """Shaken along (1, 0, 1)/√2 at 2 Hz, 6 m/s²: over whole periods the vectors' mean is gravity exactly,
    while the mean of the unit directions is 5° off (normalising weighs each sample by 1/|acc|)."""
    n = 200
    q = np.tile(qt.from_axis_angle([1.0, 0.0, 0.0], np.radians(15.0)), (n, 1))
    t = np.arange(n) * DT
    push = 6.0 * np.sin(2 * np.pi * 2.0 * t + 0.3)[:, None] * (np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0))
    acc = qt.rotate(qt.conjugate(q), UP + push)
    mag = qt.rotate(qt.conjugate(q), np.tile(NORTH, (n, 1)))
    start = qt.multiply(qt.from_rotvec([np.radians(20.0), 0.0, 0.0]), q[0])
    err, _ = run_core(q, np.zeros((n, 3)), acc, mag, start, 10.0, steps=150)
    u = (UP + push[:150]) / np.linalg.norm(UP + push[:150], axis=1, keepdims=True)
    m = u.mean(axis=0)
    assert np.degrees(np.arctan2(np.hypot(m[0], m[1]), m[2])) > 5.0
    # Ends of whole periods (25 samples each): the estimate is the truth up to Gauss–Newton's convergence.
    assert np.degrees(err[[24, 49, 99, 149]]).max() < 1e-3


@pytest.mark.parametrize("angle, axis", [(170.0, (0.6, -0.64, 0.48)), (150.0, (0.0, 1.0, 0.0)), (120.0, (0.0, 0.0, 1.0))])
def test_a_prediction_far_off_with_no_prior_is_found_at_once(angle, axis):
    """A prediction 120-170° off and P = 100 rad²: the estimate starts from TRIAD of the means when that costs
    less, so it does not settle in a wrong basin (Gauss–Newton from the prediction alone stays 70-90° off)."""
    q, gyr, acc, mag = wobble(300, noise=0.0)
    start = qt.multiply(qt.from_rotvec(np.radians(angle) * np.asarray(axis) / np.linalg.norm(axis)), q[100])
    err, _ = run_core(q, gyr, acc, mag, start, 100.0, k0=100, steps=60)
    assert np.degrees(err).max() < 0.2 and np.degrees(err[-1]) < 2e-3


def test_trust_grows_smoothly_and_the_window_hands_over_after_tmax():
    """Constant rotation about the vertical, β = 0: after a gap the heading error falls monotonically,
    the window closes at tmax and the filter carries on from its last estimate without a jump."""
    tr = constant_rotation_trial(n=800, omega=0.5, dip_deg=65.0)
    rec = np.ones(800, bool)
    rec[504:528] = False
    est = make("window", beta=0.0, window_tmax=1.0, window_smooth=0.0)
    q = est.run(tr.gyr, tr.acc, tr.mag, dt=DT, received=rec).q
    err = orientation_error(q, tr.quat_ref).total[528:]
    hold = orientation_error(make("hold", beta=0.0).run(tr.gyr, tr.acc, tr.mag, dt=DT, received=rec).q, tr.quat_ref).total
    assert hold[528] == pytest.approx(24 * 0.5 * DT, abs=1e-4)  # the rotation the 24 lost samples missed
    # Partly corrected at once (clean samples), then monotonically as the evidence grows.
    assert 0.1 * hold[528] < err[0] < 0.75 * hold[528]
    assert np.all(np.diff(err[:50]) <= 1e-12) and err[49] < 0.02 * hold[528]
    # Closed at 1 s; from there on the filter (beta = 0) keeps the error where the window left it, up to
    # its first-order integration (~1e-7 rad per step).
    assert not W.window_active(est._wcarry)
    np.testing.assert_allclose(err[50:], err[50], atol=3e-5)


def test_the_low_pass_smooths_later_changes_but_not_the_first_correction():
    """window_smooth applies δ through a two-stage low-pass after the gap's first sample (where the output
    jumps from the held orientation anyway): the same answer, later, in smaller steps.

    The first sample's acc is tilted 30° (a tap), so the first estimate is wrong and the clean samples after it
    move the raw estimate back by ~41° in one step; the low-pass spreads that move over its time constant.
    """
    q, gyr, acc, mag = wobble(300, noise=0.0)
    acc = acc.copy()
    acc[100] = qt.rotate(qt.conjugate(q[100]), qt.rotate(qt.from_rotvec([np.radians(30.0), 0.0, 0.0]), UP))
    start = qt.multiply(qt.from_rotvec(np.radians(40.0) * np.array([0.6, -0.64, 0.48])), q[100])
    raw, _ = run_core(q, gyr, acc, mag, start, 10.0, k0=100, steps=150)
    smooth, _ = run_core(q, gyr, acc, mag, start, 10.0, k0=100, steps=150, smooth=0.2)
    assert smooth[0] == raw[0] and np.degrees(raw[0]) > 40.0
    assert np.degrees(raw[0] - raw[1]) > 35.0
    assert np.abs(np.diff(smooth)).max() < 0.15 * np.abs(np.diff(raw)).max()
    # Two stages of smooth/2: the applied correction speeds up into the move instead of jumping to its fastest
    # rate at once (one first-order stage would move most in its first step), so its rate changes smoothly too.
    steps = np.abs(np.diff(smooth[:6]))
    assert steps[0] < 0.7 * steps[1]
    # After one time constant (10 samples) about 1/e of the move is left (a little more: the raw estimate
    # itself still moves); at the end both agree.
    assert 0.3 < (smooth[10] - raw[-1]) / (smooth[0] - raw[-1]) < 0.5
    assert np.degrees(abs(smooth[-1] - raw[-1])) < 0.01 and np.degrees(raw[-1]) < 0.1


def test_the_window_uncertainty_carries_into_the_next_gap():
    _, gyr, acc, mag = wobble(900)
    rec = np.ones(900, bool)
    rec[300:324] = False
    est = make("interp+window", window_tmax=1.0)
    est.run(gyr, acc, mag, dt=DT, received=rec)
    wc = est._wcarry
    assert not W.window_active(wc) and wc[W.W_RES_T] > 0.0
    p_left = wc[W.W_RES_T]
    W.window_start(wc, np.array([1.0, 0, 0, 0]), 0.5, 0.5)
    assert wc[W.W_PT] == pytest.approx(0.5 + p_left)


def test_bad_rows_after_a_gap_neither_crash_nor_poison_the_state():
    _, gyr, acc, mag = wobble(600)
    rec = np.ones(600, bool)
    rec[200:224] = False
    acc = acc.copy()
    mag = mag.copy()
    acc[224:230] = np.nan
    mag[230:236] = 0.0
    q = make("interp+window").run(gyr, acc, mag, dt=DT, received=rec).q
    assert np.all(np.isfinite(q[1:])) and np.allclose(np.linalg.norm(q[1:], axis=1), 1.0)


def test_window_every_solves_on_its_schedule_and_holds_the_correction_in_between():
    """window_every = 3 samples: δ is solved at the window's first sample and every third one after it, held
    exactly in between, and each solve comes back to the every-sample solution from the same sums (both
    approach the MAP of the same cost; only their Gauss–Newton starts differ)."""
    q, gyr, acc, mag = wobble(300, noise=0.5)
    start = qt.multiply(qt.from_rotvec(np.radians(20.0) * np.array([0.6, -0.64, 0.48])), q[100])
    deltas = {}
    for every in (0.0, 3 * DT):
        wp = RecoverySettings(window_smooth=0.15, window_every=every).window_params()
        wc = np.zeros(W.W_SIZE)
        out = np.empty(4)
        W.window_start(wc, start, 1.0, 1.0)
        d = []
        for k in range(100, 130):
            W.window_update(wc, gyr[k], acc[k], mag[k], DT, wp, 9.81, 48.0, DIP, k == 100, out)
            d.append(wc[W.W_D:W.W_D + 3].copy())
        deltas[every] = np.array(d)
        # A window opened again on the same carry solves at its first sample as the first window did.
        W.window_start(wc, start, 1.0, 1.0)
        W.window_update(wc, gyr[100], acc[100], mag[100], DT, wp, 9.81, 48.0, DIP, True, out)
        np.testing.assert_array_equal(wc[W.W_D:W.W_D + 3], d[0])
    every_sample, held = deltas[0.0], deltas[3 * DT]
    moved = np.any(held[1:] != held[:-1], axis=1)
    assert np.flatnonzero(moved).tolist() == list(range(2, 29, 3))  # steps into samples 3, 6, ..., 27
    assert np.all(np.any(every_sample[1:] != every_sample[:-1], axis=1))
    solved = np.abs(held[::3] - every_sample[::3]).max()
    assert solved < 2e-4  # two Gauss–Newton steps from a start three samples old
    # Every held sample (two samples after its solve) is farther from the every-sample δ than any re-solve is.
    assert solved < np.abs(held[2::3] - every_sample[2::3]).max(axis=1).min()


def test_window_every_keeps_batch_equal_to_streaming_and_is_checked():
    n = 1200
    _, gyr, acc, mag = wobble(n)
    ok = np.random.default_rng(5).random(n // P) > 0.2
    rec = np.repeat(ok, P)
    batch = make("interp+window", window_every=0.1).run(gyr, acc, mag, dt=DT, received=rec)
    stream = make("interp+window", window_every=0.1)
    joined = stream_by_packet(stream, gyr, acc, mag, ok, P, DT)
    np.testing.assert_array_equal(joined.q, batch.q[: len(joined.q)])
    assert np.nanmax(np.abs(batch.q - make("interp+window").run(gyr, acc, mag, dt=DT, received=rec).q)) > 1e-6
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="window_every"):
            RecoverySettings(window_every=bad)
