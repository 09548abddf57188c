"""Loss-tolerant estimation: the paper's SLERP recovery and its alternatives."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from packet_stream import stream_by_packet  # tests/packet_stream.py

from wsnmocap import frames
from wsnmocap import quaternion as qt
from wsnmocap.filters import EKF, Madgwick, Mahony
from wsnmocap.hybrid import STRATEGIES, LossTolerantEstimator, RecoverySettings, mu_lambda, parse_strategy
from wsnmocap.metrics import LossEvent, event_recovery, orientation_error

DT = 0.02  # 50 Hz, the paper's node rate
P = 6  # samples per packet

ALL = list(STRATEGIES) + ["interp+slerp", "dt-stretch+slerp", "adaptive-gain+slerp", "ekf+slerp", "interp+adaptive-gain"]


def filter_for(strategy, **kw):
    if "ekf" in strategy.split("+"):
        return EKF(**kw)
    return Madgwick(0.1, **kw)


def motion(n=1500, dt=DT, rate_scale=1.0, noise=0.0, seed=0):
    """Smooth rotation; gyro = mean rate over each step, so integration is exact."""
    t = np.arange(n + 1) * dt
    rv = rate_scale * np.stack([0.9 * np.sin(0.5 * t), 0.6 * np.sin(0.8 * t + 1), 1.5 * np.sin(0.25 * t + 2)], axis=1)
    q = qt.from_rotvec(rv)
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q[:-1]), q[1:])) / dt
    q = q[1:]
    rng = np.random.default_rng(seed)
    acc = qt.rotate(qt.conjugate(q), np.tile(frames.gravity_reference(g=9.81), (n, 1))) + rng.normal(0, noise * 0.5, (n, 3))
    mag = qt.rotate(qt.conjugate(q), np.tile(frames.magnetic_reference(np.radians(60), magnitude=48.0), (n, 1)))
    mag = mag + rng.normal(0, noise * 1.0, (n, 3))
    return q, gyr, acc, mag


def burst_mask(n, at, packets, p=P):
    """Received mask with ``packets`` packets lost from the first packet starting at or after ``at``."""
    rec = np.ones(n, bool)
    first = -(-at // p) * p
    rec[first : first + packets * p] = False
    return rec, first, packets * p


def test_mu_lambda_values_and_limits():
    assert mu_lambda(0) == 1.0
    assert mu_lambda(4, rho=1, tau=1) == pytest.approx(0.2)
    assert mu_lambda(24, rho=2, tau=6) == pytest.approx(2 / 6)
    lam = np.arange(0, 1000)
    mu = mu_lambda(lam, rho=3, tau=2)
    assert np.all(np.diff(mu) < 0) and mu[-1] < 0.01 and np.all(mu > 0)
    for bad in [0, -1, 1.5, True]:
        with pytest.raises(ValueError, match="rho"):
            mu_lambda(3, rho=bad)
        with pytest.raises(ValueError, match="tau"):
            mu_lambda(3, tau=bad)
    with pytest.raises(ValueError, match="lambda"):
        mu_lambda(-1)


def test_strategy_parsing_and_settings_errors():
    assert parse_strategy("interp+slerp") == parse_strategy("slerp+interp")
    for bad, msg in [("slerp+slerp-output", "exclude"), ("dt-stretch+interp", "exclude"), ("magic", "unknown strategy 'magic'"), ("", "non-empty")]:
        with pytest.raises(ValueError, match=msg):
            parse_strategy(bad)
    with pytest.raises(ValueError, match="rho"):
        RecoverySettings(rho=0)
    with pytest.raises(ValueError, match="gap_output"):
        RecoverySettings(gap_output="guess")
    with pytest.raises(ValueError, match="needs the 'ekf' filter"):
        LossTolerantEstimator(Madgwick(), "ekf")
    with pytest.raises(ValueError, match="adaptive-gain"):
        LossTolerantEstimator(EKF(), "adaptive-gain")
    with pytest.raises(ValueError, match="unknown single_frame estimator 'magic'"):
        LossTolerantEstimator(Madgwick(), "slerp", single_frame="magic")


@pytest.mark.parametrize("method", ["quest", "fqa"])
def test_other_single_frame_estimators_drive_the_blend(method):
    """With the dip taken from each sample (the default) the two-vector Wahba problem
    is consistent, so every estimator gives the same q_s up to round-off."""
    _, gyr, acc, mag = motion(300, noise=0.05)
    rec, first, lost = burst_mask(300, 80, 4)
    a = LossTolerantEstimator(Madgwick(), "slerp", single_frame="triad").run(gyr, acc, mag, dt=DT, received=rec).q
    b = LossTolerantEstimator(Madgwick(), "slerp", single_frame=method).run(gyr, acc, mag, dt=DT, received=rec).q
    k = first + lost
    np.testing.assert_array_equal(a[:k], b[:k])
    assert qt.angle_between(a[k], b[k]) < 1e-9


@pytest.mark.parametrize("strategy", ALL)
def test_no_loss_gives_exactly_the_plain_filter(strategy):
    _, gyr, acc, mag = motion(600, noise=0.05)
    plain = filter_for(strategy).run(gyr, acc, mag, dt=DT).q
    res = LossTolerantEstimator(filter_for(strategy), strategy).run(gyr, acc, mag, dt=DT)
    np.testing.assert_array_equal(res.q, plain)
    assert not res.in_gap.any() and np.all(res.lam == 0) and np.all(res.mu == 1.0)


@pytest.mark.parametrize("strategy", ALL + ["gated", "adaptive-gain+gated", "mahony:slerp", "mahony:adaptive-gain+gated"])
@pytest.mark.parametrize("gap_output", ["hold", "predict"])
def test_batch_equals_streaming_packet_by_packet(strategy, gap_output):
    n = 900
    _, gyr, acc, mag = motion(n, noise=0.05)
    rng = np.random.default_rng(5)
    packet_ok = rng.random(n // P) > 0.25
    rec = np.repeat(packet_ok, P)
    s = RecoverySettings(gap_output=gap_output, rho=2, tau=3)
    make = (lambda: Mahony()) if strategy.startswith("mahony:") else (lambda: filter_for(strategy))
    strategy = strategy.removeprefix("mahony:")
    batch = LossTolerantEstimator(make(), strategy, settings=s).run(gyr, acc, mag, dt=DT, received=rec)
    stream = LossTolerantEstimator(make(), strategy, settings=s)
    joined = stream_by_packet(stream, gyr, acc, mag, packet_ok, P, DT)
    m = len(joined.q)  # trailing lost packets never reach the stream
    np.testing.assert_array_equal(joined.q, batch.q[:m])
    np.testing.assert_array_equal(joined.in_gap, batch.in_gap[:m])
    np.testing.assert_array_equal(joined.lam, batch.lam[:m])
    np.testing.assert_array_equal(joined.mu, batch.mu[:m])


def test_records_gaps_and_lambda():
    _, gyr, acc, mag = motion(200)
    rec, first, lost = burst_mask(200, 80, 4)
    res = LossTolerantEstimator(Madgwick(), "slerp").run(gyr, acc, mag, dt=DT, received=rec)
    np.testing.assert_array_equal(res.in_gap, ~rec)
    assert res.lam[first + lost] == 24 and res.lam.sum() == 24
    s = RecoverySettings()
    assert res.mu[first + lost] == pytest.approx(mu_lambda(24, s.rho, s.tau))
    # Held output through the gap.
    assert np.all(res.q[first:first + lost] == res.q[first - 1])


def test_slerp_reseeds_state_and_slerp_output_does_not():
    q, gyr, acc, mag = motion(300)
    rec, first, lost = burst_mask(300, 80, 4)
    k = first + lost
    hold = LossTolerantEstimator(Madgwick(), "hold").run(gyr, acc, mag, dt=DT, received=rec).q
    est = LossTolerantEstimator(Madgwick(), "slerp")
    sl = est.run(gyr, acc, mag, dt=DT, received=rec).q
    out = LossTolerantEstimator(Madgwick(), "slerp-output").run(gyr, acc, mag, dt=DT, received=rec).q
    from wsnmocap.estimators import estimate

    q_s = estimate(acc[k : k + 1], mag[k : k + 1], method="triad")[0]
    expected = qt.slerp(q_s, hold[k], mu_lambda(lost, RecoverySettings().rho, RecoverySettings().tau))
    assert qt.angle_between(sl[k], expected) < 1e-12
    assert qt.angle_between(out[k], expected) < 1e-12
    # After the recovery sample slerp-output is back on the untouched filter, slerp is not.
    np.testing.assert_array_equal(out[k + 1 :], hold[k + 1 :])
    assert qt.angle_between(sl[k + 1], hold[k + 1]) > 1e-3


def _recovery_time(q_est, q_true, q_lossless, first, lost):
    err = orientation_error(q_est, q_true).total
    base = orientation_error(q_lossless, q_true).total
    ev = event_recovery(err, [LossEvent(first, lost, first + lost)], rate=1 / DT, err_lossless=base, window=6.0, tolerance_deg=2.0)
    return ev[0].recovery_time_s, ev[0].peak_error_deg


def test_slerp_recovers_faster_than_hold_on_the_papers_burst():
    q, gyr, acc, mag = motion(1200, rate_scale=1.5, noise=0.02)
    rec, first, lost = burst_mask(1200, 80 + 300, 4)
    lossless = Madgwick(0.05).run(gyr, acc, mag, dt=DT).q
    times = {}
    for strategy in ("hold", "slerp"):
        res = LossTolerantEstimator(Madgwick(0.05), strategy).run(gyr, acc, mag, dt=DT, received=rec)
        times[strategy] = _recovery_time(res.q, q, lossless, first, lost)
    assert times["slerp"][0] < times["hold"][0]
    assert times["slerp"][1] < times["hold"][1]


def test_rate_based_strategies_rebuild_a_constant_rate_gap():
    """β = 0 (pure gyro integration), constant rate: interp reproduces the lossless run
    exactly; dt-stretch turns the state by exactly ω·λΔt before the normal step."""
    n = 300
    w = np.array([0.4, -0.7, 1.1])
    gyr = np.tile(w, (n, 1))
    acc = np.full((n, 3), np.nan)  # gyro-only steps
    rec, first, lost = burst_mask(n, 80, 4)
    k = first + lost

    def make():
        return Madgwick(0.0, use_mag=False, q0=qt.identity())

    lossless = make().run(gyr, acc, None, dt=DT).q
    res = {s: LossTolerantEstimator(make(), s).run(gyr, acc, None, dt=DT, received=rec).q for s in ("hold", "interp", "dt-stretch")}
    assert qt.angle_between(res["interp"][k], lossless[k]) < 1e-12
    angle_missed = np.linalg.norm(w) * lost * DT
    assert qt.angle_between(res["hold"][k], lossless[k]) == pytest.approx(angle_missed, rel=1e-3)
    # Exact turn over the gap, then one ordinary step, identical to hold's step from there.
    turned = qt.multiply(res["hold"][first - 1], qt.from_rotvec(w * lost * DT))
    one_step = Madgwick(0.0, use_mag=False, q0=turned).run(gyr[k : k + 1], acc[k : k + 1], None, dt=DT).q[0]
    assert qt.angle_between(res["dt-stretch"][k], one_step) < 1e-12


@pytest.mark.parametrize("lost_packets", [4, 8, 16])
def test_dt_stretch_error_does_not_grow_with_the_gap_at_constant_rate(lost_packets):
    n = 400
    w = np.array([0.0, 1.5, 2.5])
    gyr = np.tile(w, (n, 1))
    acc = np.full((n, 3), np.nan)
    rec, first, lost = burst_mask(n, 80, lost_packets)
    lossless = Madgwick(0.0, use_mag=False, q0=qt.identity()).run(gyr, acc, None, dt=DT).q
    out = LossTolerantEstimator(Madgwick(0.0, use_mag=False, q0=qt.identity()), "dt-stretch").run(
        gyr, acc, None, dt=DT, received=rec
    ).q
    # Only the lossless run's own Euler error over the lost samples remains (≈ λ·(ωΔt)³/12).
    assert qt.angle_between(out[first + lost], lossless[first + lost]) < lost * (np.linalg.norm(w) * DT) ** 3


def test_adaptive_gain_with_default_boost_does_not_overshoot_mahony():
    q, gyr, acc, mag = motion(800, rate_scale=1.5, noise=0.02)
    rec, first, lost = burst_mask(800, 200, 8)
    k = first + lost
    res = {s: LossTolerantEstimator(Mahony(), s).run(gyr, acc, mag, dt=DT, received=rec).q for s in ("hold", "adaptive-gain")}
    jumps = {s: np.degrees(qt.angle_between(r[k + 1 : k + 50], r[k : k + 49])).max() for s, r in res.items()}
    err = {s: np.degrees(qt.angle_between(r[k + 50], q[k + 50])) for s, r in res.items()}
    assert err["adaptive-gain"] < err["hold"]
    assert jumps["adaptive-gain"] < 15.0


def test_slerp_needs_the_magnetometer():
    with pytest.raises(ValueError, match="needs the magnetometer"):
        LossTolerantEstimator(Madgwick(use_mag=False), "slerp")


def test_mu_reports_one_where_no_blend_was_applied():
    _, gyr, acc, mag = motion(300)
    rec, first, lost = burst_mask(300, 80, 4)
    k = first + lost
    mag_bad = mag.copy()
    mag_bad[k] = np.nan  # no valid single-frame estimate at the recovery sample
    res = LossTolerantEstimator(Madgwick(), "slerp").run(gyr, acc, mag_bad, dt=DT, received=rec)
    assert res.lam[k] == lost and res.mu[k] == 1.0
    hold = LossTolerantEstimator(Madgwick(), "hold").run(gyr, acc, mag, dt=DT, received=rec)
    assert hold.mu[k] == 1.0


def test_held_gap_output_continues_from_the_last_emitted_output():
    """slerp-output blends the output at the recovery sample; a gap right after holds that output."""
    _, gyr, acc, mag = motion(300)
    rec = np.ones(300, bool)
    rec[84:108] = False  # gap, then one received packet, then another gap
    rec[114:138] = False
    res = LossTolerantEstimator(Madgwick(), "slerp-output").run(gyr, acc, mag, dt=DT, received=rec)
    np.testing.assert_array_equal(res.q[114], res.q[113])


def test_received_mask_must_be_boolean():
    _, gyr, acc, mag = motion(10)
    with pytest.raises(ValueError, match="received must hold booleans"):
        LossTolerantEstimator(Madgwick(), "slerp").run(gyr, acc, mag, dt=DT, received=np.full(10, 0.5))


def test_streaming_with_timestamps_equals_batch():
    _, gyr, acc, mag = motion(600, noise=0.05)
    t = np.cumsum(np.random.default_rng(3).uniform(0.015, 0.025, 600))
    rec = np.repeat(np.random.default_rng(4).random(100) > 0.2, 6)
    batch = LossTolerantEstimator(Madgwick(), "interp+slerp").run(gyr, acc, mag, t=t, received=rec).q
    est = LossTolerantEstimator(Madgwick(), "interp+slerp")
    parts = [est.run(gyr[i : i + 6], acc[i : i + 6], mag[i : i + 6], t=t[i : i + 6], received=rec[i : i + 6]).q for i in range(0, 600, 6)]
    np.testing.assert_array_equal(np.vstack(parts), batch)


def test_interp_rebuilds_linearly_varying_rate_exactly_in_gyro():
    """Linear rate ramp about a fixed axis: linear interpolation of gyro is exact."""
    n = 200
    axis = np.array([0.0, 0.6, 0.8])
    rate = 0.2 + 0.01 * np.arange(n)
    gyr = np.outer(rate, axis)
    acc = np.full((n, 3), np.nan)
    rec, first, lost = burst_mask(n, 80, 4)
    lossless = Madgwick(0.0, use_mag=False, q0=qt.identity()).run(gyr, acc, None, dt=DT).q
    res = LossTolerantEstimator(Madgwick(0.0, use_mag=False, q0=qt.identity()), "interp").run(gyr, acc, None, dt=DT, received=rec)
    assert qt.angle_between(res.q[-1], lossless[-1]) < 1e-10


def test_predicted_gap_output_follows_constant_rate():
    n = 200
    w = np.array([0.0, 0.0, 0.9])
    gyr = np.tile(w, (n, 1))
    q_true = qt.from_rotvec(np.outer(np.arange(1, n + 1) * DT, w))
    rec, first, lost = burst_mask(n, 80, 4)
    # The filter's first-order integration drifts slightly from q_true: compare increments.
    s = RecoverySettings(gap_output="predict")
    res = LossTolerantEstimator(Madgwick(0.0, use_mag=False, q0=qt.identity()), "hold", settings=s).run(
        gyr, np.full((n, 3), np.nan), None, dt=DT, received=rec
    )
    steps = np.arange(1, lost + 1)[:, None] * DT * w
    expected = qt.multiply(res.q[first - 1], qt.from_rotvec(steps))
    assert np.all(qt.angle_between(res.q[first : first + lost], expected) < 1e-12)
    assert np.all(qt.angle_between(res.q[first : first + lost], q_true[first : first + lost]) < 1e-3)


@pytest.mark.parametrize("packets", [1, 4])
def test_ekf_strategy_grows_covariance_by_the_gap(packets):
    """Without acc/mag updates P evolves by prediction only, so the gap's share is exact."""
    n = 200
    gyr = np.tile([0.1, 0.2, -0.3], (n, 1))
    acc = np.full((n, 3), np.nan)
    rec, first, lost = burst_mask(n, 80, packets)
    s = RecoverySettings(gap_rate=1.5)
    traces = {}
    for strategy in ("hold", "ekf"):
        f = EKF(q0=qt.identity())
        LossTolerantEstimator(f, strategy, settings=s).run(gyr, acc, None, dt=DT, received=rec)
        traces[strategy] = np.trace(f.covariance)
    assert traces["ekf"] - traces["hold"] == pytest.approx(3 * (1.5 * lost * DT) ** 2, rel=1e-9)


def test_ekf_strategy_weighs_the_update_by_the_gap():
    q, gyr, acc, mag = motion(600, rate_scale=1.5)
    rec, first, lost = burst_mask(600, 200, 4)
    k = first + lost
    err = {}
    for strategy in ("hold", "ekf"):
        res = LossTolerantEstimator(EKF(), strategy, settings=RecoverySettings(gap_rate=2.0)).run(gyr, acc, mag, dt=DT, received=rec)
        err[strategy] = qt.angle_between(res.q[k], q[k])
    assert err["ekf"] < 0.5 * err["hold"]


def test_adaptive_gain_speeds_recovery_and_vanishes_without_boost():
    q, gyr, acc, mag = motion(1500, noise=0.02)
    rec, first, lost = burst_mask(1500, 200, 4)
    k = first + lost
    lossless = Mahony(kp=0.5, ki=0.0).run(gyr, acc, mag, dt=DT).q

    def run(strategy, boost):
        s = RecoverySettings(gain_boost=boost, gain_decay=0.2)
        return LossTolerantEstimator(Mahony(kp=0.5, ki=0.0), strategy, settings=s).run(gyr, acc, mag, dt=DT, received=rec).q

    boosted, hold = run("adaptive-gain", 10.0), run("hold", 10.0)
    for j in (k + 25, k + 100, k + 300):
        assert qt.angle_between(boosted[j], lossless[j]) < qt.angle_between(hold[j], lossless[j])
    np.testing.assert_array_equal(run("adaptive-gain", 0.0), hold)


def test_lost_rows_may_hold_garbage():
    _, gyr, acc, mag = motion(300)
    rec, first, lost = burst_mask(300, 80, 4)
    a = LossTolerantEstimator(Madgwick(), "interp+slerp").run(gyr, acc, mag, dt=DT, received=rec).q
    g2, a2, m2 = gyr.copy(), acc.copy(), mag.copy()
    g2[~rec], a2[~rec], m2[~rec] = 1e9, np.nan, -np.inf
    b = LossTolerantEstimator(Madgwick(), "interp+slerp").run(g2, a2, m2, dt=DT, received=rec).q
    np.testing.assert_array_equal(a, b)


def test_frame_option_converts_the_output():
    _, gyr, acc, mag = motion(300)
    rec, _, _ = burst_mask(300, 80, 4)
    enu = LossTolerantEstimator(Madgwick(), "slerp").run(gyr, acc, mag, dt=DT, received=rec).q
    ned = LossTolerantEstimator(Madgwick(frame="NED"), "slerp").run(gyr, acc, mag, dt=DT, received=rec).q
    assert np.all(qt.angle_between(frames.convert(ned, "NED", "ENU"), enu) < 1e-12)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=10, max_size=60), st.sampled_from(ALL))
def test_any_loss_pattern_gives_unit_quaternions_and_consistent_records(packets, strategy):
    rec = np.repeat(np.array(packets), P)
    n = len(rec)
    _, gyr, acc, mag = motion(n, noise=0.05)
    res = LossTolerantEstimator(filter_for(strategy), strategy).run(gyr, acc, mag, dt=DT, received=rec)
    started = np.isfinite(res.q[:, 0])
    np.testing.assert_allclose(np.linalg.norm(res.q[started], axis=1), 1.0, atol=1e-12)
    assert np.all(res.in_gap[~rec])
    assert res.lam.sum() <= np.sum(~rec)


def _generic_push(est, gyr, acc, mag, dt, lost_before):
    """What push_packet computes without its fast path: run() on the gap rows plus the packet."""
    nan = np.full((lost_before, 3), np.nan)
    rec = np.r_[np.zeros(lost_before, bool), np.ones(len(gyr), bool)]
    return est.run(np.vstack([nan, gyr]), np.vstack([nan, acc]), np.vstack([nan, mag]), dt=dt, received=rec)


@pytest.mark.parametrize("strategy", ALL)
@pytest.mark.parametrize("single_frame,frame", [("triad", "ENU"), ("quest", "ENU"), ("triad", "NED")])
def test_push_packet_fast_path_equals_run_bit_for_bit(strategy, single_frame, frame):
    n = 600
    _, gyr, acc, mag = motion(n, noise=0.05, seed=2)
    # Column slices of one (N, 9) block, as the wire decoder hands them over, and a few bad rows.
    block = np.hstack([gyr, acc, mag])
    block[100, 3:6] = np.nan
    block[101, 6:9] = 0.0
    block[250, 0] = np.inf
    g, a, m = block[:, 0:3], block[:, 3:6], block[:, 6:9]
    rng = np.random.default_rng(7)
    packet_ok = rng.random(n // P) > 0.3
    kw = dict(frame=frame) if frame != "ENU" else {}
    fast = LossTolerantEstimator(filter_for(strategy, **kw), strategy, single_frame=single_frame)
    slow = LossTolerantEstimator(filter_for(strategy, **kw), strategy, single_frame=single_frame)
    lost, took_fast = 0, 0
    for i, ok in enumerate(packet_ok):
        if not ok:
            lost += P
            continue
        sl = slice(i * P, (i + 1) * P)
        took_fast += fast.filter.initialized
        r_fast = fast.push_packet(g[sl], a[sl], m[sl], dt=DT, lost_before=lost)
        r_slow = _generic_push(slow, g[sl], a[sl], m[sl], DT, lost)
        for name in ("q", "in_gap", "lam", "mu"):
            np.testing.assert_array_equal(getattr(r_fast, name), getattr(r_slow, name), err_msg=f"{name} packet {i}")
        np.testing.assert_array_equal(fast.filter._state, slow.filter._state)
        np.testing.assert_array_equal(fast._carry, slow._carry)
        lost = 0
    assert took_fast > len(packet_ok) // 2


def test_push_packet_fast_path_is_taken_only_for_plain_inputs():
    _, gyr, acc, mag = motion(12)
    est = LossTolerantEstimator()
    assert est._push_fast(gyr[:6], acc[:6], mag[:6], DT, 0) is None  # filter not started yet
    est.push_packet(gyr[:6], acc[:6], mag[:6], dt=DT)
    assert est._push_fast(gyr[6:], acc[6:], mag[6:], DT, 6) is not None
    for args in [(gyr[6:].tolist(), acc[6:], mag[6:], DT, 0), (gyr[6:], acc[6:], None, DT, 0),
                 (gyr[6:], acc[6:].astype(np.float32), mag[6:], DT, 0), (gyr[6:], acc[6:], mag[6:], 1, 0),
                 (gyr[6:], acc[6:], mag[6:], DT, True), (gyr[6:], acc[6:], mag[6:], -DT, 0),
                 (gyr[6:], acc[:5], mag[6:], DT, 0), (gyr[6:], acc[6:], mag[6:], DT, -1)]:
        assert est._push_fast(*args) is None
    # ... and the generic path still validates what the fast path declined.
    with pytest.raises(ValueError, match="lost_before"):
        est.push_packet(gyr[6:], acc[6:], mag[6:], dt=DT, lost_before=-1)
    with pytest.raises(ValueError, match="dt"):
        est.push_packet(gyr[6:], acc[6:], mag[6:], dt=-DT)
    with pytest.raises(ValueError, match="acc"):
        est.push_packet(gyr[6:], acc[:5], mag[6:], dt=DT)
