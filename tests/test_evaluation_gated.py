"""The confidence-weighted ``gated`` recovery strategy found by the evaluation (wsnmocap.hybrid)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import frames
from wsnmocap import quaternion as qt
from wsnmocap.evaluation.synthetic import constant_rotation_trial
from wsnmocap.filters import EKF, Madgwick, Mahony, layout
from wsnmocap.hybrid import ALL_STRATEGIES, STRATEGIES, LossTolerantEstimator, RecoverySettings, parse_strategy
from wsnmocap.hybrid import kernel as K
from wsnmocap.metrics import orientation_error

from rotation_scenes import smooth_turn  # tests/rotation_scenes.py, one home for the turn
from packet_stream import stream_by_packet  # tests/packet_stream.py

DT = 0.02
P = 6


def wobble(n=900, noise=0.05, seed=0):
    """Smooth 3-D rotation with sensor noise (rad/s, m/s², µT), truth (N, 4) scalar first, sensor→ENU."""
    q, gyr = smooth_turn(n, DT)
    rng = np.random.default_rng(seed)
    acc = qt.rotate(qt.conjugate(q), np.tile(frames.gravity_reference(g=9.81), (n, 1))) + rng.normal(0, 0.1 * noise, (n, 3))
    mag = qt.rotate(qt.conjugate(q), np.tile(frames.magnetic_reference(np.radians(60), magnitude=48.0), (n, 1)))
    return q, gyr + rng.normal(0, noise * 0.1, (n, 3)), acc, mag + rng.normal(0, noise, (n, 3))


def burst(n, first, packets):
    rec = np.ones(n, bool)
    rec[first:first + packets * P] = False
    return rec


def make(strategy, kind="madgwick", beta=0.1, **kw):
    f = {"madgwick": lambda: Madgwick(beta), "mahony": Mahony, "ekf": EKF}[kind]()
    return LossTolerantEstimator(f, strategy, settings=RecoverySettings(**kw))


def test_names_and_exclusions():
    assert "gated" in ALL_STRATEGIES and "gated" not in STRATEGIES  # the demo's default set is unchanged
    assert parse_strategy("interp+gated") == parse_strategy("gated+interp")
    for bad in ("gated+slerp", "slerp-output+gated"):
        with pytest.raises(ValueError, match="exclude"):
            parse_strategy(bad)
    for name, bad in (("gate_noise", 0.0), ("gate_window", -1.0), ("gate_acc", -0.1), ("gate_learn", float("nan")),
                      ("gate_sigma", float("inf"))):
        with pytest.raises(ValueError, match=name):
            RecoverySettings(**{name: bad})


@pytest.mark.parametrize("kind, strategy", [("madgwick", "gated"), ("madgwick", "interp+gated"), ("mahony", "gated"),
                                            ("ekf", "ekf+gated"), ("madgwick", "adaptive-gain+gated")])
def test_without_loss_it_is_exactly_the_plain_filter(kind, strategy):
    _, gyr, acc, mag = wobble(600)
    plain = make("hold", kind).filter.run(gyr, acc, mag, dt=DT).q
    res = make(strategy, kind).run(gyr, acc, mag, dt=DT)
    np.testing.assert_array_equal(res.q, plain)


@pytest.mark.parametrize("strategy", ["gated", "interp+gated", "dt-stretch+gated", "ekf+gated"])
@pytest.mark.parametrize("gap_output", ["hold", "predict"])
def test_batch_equals_streaming_packet_by_packet(strategy, gap_output):
    n = 1200
    _, gyr, acc, mag = wobble(n)
    ok = np.random.default_rng(3).random(n // P) > 0.2
    rec = np.repeat(ok, P)
    kind = "ekf" if "ekf" in strategy else "madgwick"
    batch = make(strategy, kind, gap_output=gap_output).run(gyr, acc, mag, dt=DT, received=rec)
    stream = make(strategy, kind, gap_output=gap_output)
    joined = stream_by_packet(stream, gyr, acc, mag, ok, P, DT)
    np.testing.assert_array_equal(joined.q, batch.q[: len(joined.q)])


def test_constant_rotation_gap_known_answers():
    """β = 0, rotation about the vertical, noise-free: the gap leaves a pure heading error of λ·ω·Δt.

    hold keeps it; interp+gated rebuilds the rate exactly (the learned shrink
    factor is 1 for a constant rate); gated alone waits three samples for the
    spread of the measured up direction, then pulls the heading onto the
    magnetometer's, averaging over the next samples as a Kalman filter of a
    constant offset does (it takes each sample as 0.09 rad noisy).
    """
    tr = constant_rotation_trial(n=800, omega=0.5)
    rec = burst(800, 504, 4)
    missed = 24 * 0.5 * DT
    out = {}
    for s in ("hold", "gated", "interp+gated"):
        q = make(s, beta=0.0).run(tr.gyr, tr.acc, tr.mag, dt=DT, received=rec).q
        out[s] = orientation_error(q, tr.quat_ref)
    k = 528
    assert out["hold"].total[k + 50] == pytest.approx(missed, abs=1e-4)
    assert np.all(out["interp+gated"].total[k:] < 1e-4)
    g = out["gated"]
    assert np.all(np.abs(g.total[k:k + 2] - missed) < 1e-3)  # waiting for evidence
    assert g.total[k + 5] < 0.25 * missed and g.total[k + 30] < 0.05 * missed and g.total[-1] < 1e-3
    assert np.all(g.inclination[k:] < 1e-9)  # a heading-only correction never tilts the estimate


def test_body_acceleration_after_a_gap_is_not_taken_for_gravity():
    """8 m/s² of sideways acceleration for 0.5 s right after the gap: TRIAD tilts by ~39°.

    slerp re-seeds onto it at once. gated weighs each sample by how far |acc|
    is from g: interp+gated, whose rebuilt gap leaves little uncertainty,
    keeps its inclination; gated alone (a whole gap's rotation uncertain) is
    pulled part of the way, because a lasting push looks like gravity apart
    from its norm. That is the limit the BROAD translation trials show.
    """
    tr = constant_rotation_trial(n=800, omega=0.5)
    acc = tr.acc.copy()
    k = 528
    push = qt.rotate(qt.conjugate(tr.quat_ref[k:k + 25]), np.tile([8.0, 0.0, 0.0], (25, 1)))
    acc[k:k + 25] += push
    rec = burst(800, 504, 4)
    incl = {}
    for s in ("slerp", "interp+gated", "gated"):
        q = make(s, beta=0.0).run(tr.gyr, acc, tr.mag, dt=DT, received=rec).q
        incl[s] = np.degrees(orientation_error(q, tr.quat_ref).inclination[k:k + 25]).max()
    assert incl["slerp"] > 25.0
    assert incl["interp+gated"] < 3.0 and incl["gated"] < 0.75 * incl["slerp"]


def test_learned_gap_statistics_known_answers():
    """The virtual-gap statistics on two rate signals with known answers.

    Constant rate: linear interpolation is exact, shrink 1, residual 0.
    White gyro noise (σ per axis): the interpolation carries no information
    about the L samples in between (shrink → 0), whose rotation has variance
    3·L·σ²·Δt².
    """
    carry = np.zeros(K.CARRY_SIZE)
    for _ in range(600):
        K._learn(carry, np.array([0.3, -0.2, 0.5]), DT, 10.0)
    for lam in (6.0, 24.0, 30.0, 96.0):
        a, sd = K._gap_prediction(carry, lam, True)
        assert a == pytest.approx(1.0, abs=1e-9) and sd < 1e-6  # sqrt of a round-off difference
    carry = np.zeros(K.CARRY_SIZE)
    rng = np.random.default_rng(0)
    sigma = 0.5
    for g in rng.normal(0, sigma, (20000, 3)):
        K._learn(carry, g, DT, 10.0)
    a, sd = K._gap_prediction(carry, 24.0, True)
    assert a < 0.15
    assert sd == pytest.approx(math.sqrt(3 * 24) * sigma * DT, rel=0.2)
    _, sd_hold = K._gap_prediction(carry, 24.0, False)
    assert sd_hold == pytest.approx(math.sqrt(3 * 24) * sigma * DT, rel=0.2)
    # Nothing learned yet: no shrink, and the caller falls back to its rate model.
    assert K._gap_prediction(np.zeros(K.CARRY_SIZE), 24.0, True) == (1.0, -1.0)


def test_bad_rows_after_a_gap_neither_crash_nor_poison_the_state():
    q, gyr, acc, mag = wobble(600)
    rec = burst(600, 300, 4)
    acc[324:330] = np.nan
    mag[330:336] = 0.0
    acc[336] = [0.0, 0.0, 0.0]
    for s in ("gated", "interp+gated"):
        est = make(s)
        res = est.run(gyr, acc, mag, dt=DT, received=rec)
        assert np.all(np.isfinite(res.q[1:])) and np.all(np.isfinite(est.filter.q))
        np.testing.assert_allclose(np.linalg.norm(res.q[1:], axis=1), 1.0, atol=1e-9)
        assert qt.angle_between(res.q[-1], q[-1]) < np.radians(10)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=40, max_size=40), st.sampled_from(["gated", "interp+gated"]),
       st.sampled_from(["hold", "predict"]))
def test_any_loss_pattern_gives_unit_quaternions(packets, strategy, gap_output):
    n = 40 * P
    _, gyr, acc, mag = wobble(n, seed=1)
    rec = np.repeat(np.array(packets, dtype=bool), P)
    res = make(strategy, gap_output=gap_output).run(gyr, acc, mag, dt=DT, received=rec)
    started = np.flatnonzero(np.all(np.isfinite(res.q), axis=1))
    if started.size:
        q = res.q[started[0]:]
        assert np.all(np.isfinite(q))
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize("strategy", ["gated", "interp+gated"])
def test_the_correction_ends_and_the_plain_filter_carries_on(strategy):
    """Once both uncertainties fall below (0.01 rad)² (or the filter's own correction is faster) they are set to 0:
    the correction ends, and from then on the
    strategy is the plain filter carried on from where the correction left it (no endless weak corrections, and
    gated's cheap no-loss path again). Bit for bit: the plain filter gets the state's q as it is (setting ``q``
    renormalises it, and this wobble grows a 1e-16 change to 1e-13 over the 600 samples)."""
    from wsnmocap.hybrid.carry import C_PH, C_PT

    n = 1500
    _, gyr, acc, mag = wobble(n)
    rec = np.ones(n, bool)
    rec[300:324] = False
    est = make(strategy)
    first = est.run(gyr[:330], acc[:330], mag[:330], dt=DT, received=rec[:330])
    assert est._carry[C_PT] > 1e-3 and est._carry[C_PH] > 1e-3  # the gap left an uncertainty, still being corrected
    assert not np.array_equal(first.q[324:], make("hold").run(gyr[:330], acc[:330], mag[:330], dt=DT, received=rec[:330]).q[324:])
    est.run(gyr[330:900], acc[330:900], mag[330:900], dt=DT, received=rec[330:900])
    assert est._carry[C_PT] == 0.0 and est._carry[C_PH] == 0.0
    plain = Madgwick(0.1)
    plain.q = est.filter.q
    plain._state[layout.Q] = est.filter._state[layout.Q]
    np.testing.assert_array_equal(est.run(gyr[900:], acc[900:], mag[900:], dt=DT).q,
                                  plain.run(gyr[900:], acc[900:], mag[900:], dt=DT).q)
