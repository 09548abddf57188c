"""The VQF backend (wsnmocap.filters.vqf) against the vqf package it wraps, and its orientation contract."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import frames
from wsnmocap import quaternion as qt
from wsnmocap.filters import BasicVQFFilter, VQFFilter, VQFSettings, make_filter
from wsnmocap.filters.vqf import vqf_inputs

vqf = pytest.importorskip("vqf")

DT = 0.02
UP = np.array([0.0, 0.0, 9.81])
FIELD = 40.0 * np.array([0.0, np.cos(1.0), -np.sin(1.0)])  # ENU: north and down by a 57° dip, µT


def moving_sensor(n=600, seed=0, rate=(0.4, -0.3, 0.8)):
    """A sensor turning at a constant body rate from a tilted start: (true q sensor→ENU, gyr, acc, mag), with noise."""
    rng = np.random.default_rng(seed)
    w = np.asarray(rate, dtype=float)
    q0 = qt.from_rotvec(np.array([0.3, -0.2, 1.0]))
    q = qt.multiply(q0, qt.from_rotvec(np.arange(n)[:, None] * DT * w))
    qc = qt.conjugate(q)
    gyr = w + rng.normal(0, 0.01, (n, 3)) + np.array([0.01, -0.005, 0.003])
    acc = qt.rotate(qc, np.broadcast_to(UP, (n, 3))) + rng.normal(0, 0.05, (n, 3))
    mag = qt.rotate(qc, np.broadcast_to(FIELD, (n, 3))) + rng.normal(0, 0.3, (n, 3))
    return q, gyr, acc, mag


def test_run_and_step_equal_vqf_update_batch_exactly():
    _, g, a, m = moving_sensor()
    ref = vqf.VQF(DT).updateBatch(g, a, m)
    f = make_filter("vqf")
    r = f.run(g, a, m, dt=DT)
    np.testing.assert_allclose(r.q, ref["quat9D"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.bias, ref["bias"][-1], rtol=0, atol=1e-15)
    stepped = make_filter("vqf")
    qs = np.array([stepped.step(g[k], a[k], m[k], dt=DT) for k in range(len(g))])
    np.testing.assert_allclose(qs, ref["quat9D"], rtol=0, atol=1e-12)
    # Chunks continue the same state.
    c = make_filter("vqf", ts=DT)
    parts = [c.run(g[i:j], a[i:j], m[i:j], dt=DT).q for i, j in ((0, 7), (7, 250), (250, 600))]
    np.testing.assert_array_equal(np.vstack(parts), r.q)


def test_6d_basic_and_settings_reach_vqf():
    _, g, a, m = moving_sensor()
    six = make_filter("vqf", use_mag=False).run(g, a, m, dt=DT).q
    np.testing.assert_allclose(six, vqf.VQF(DT).updateBatch(g, a)["quat6D"], rtol=0, atol=1e-12)
    basic = make_filter("basicvqf", tau_acc=1.5).run(g, a, m, dt=DT).q
    np.testing.assert_allclose(basic, vqf.BasicVQF(DT, tauAcc=1.5).updateBatch(g, a, m)["quat9D"], rtol=0, atol=1e-12)
    tuned = make_filter("vqf", tau_mag=4.0, rest_min_t=0.7, mag_dist_rejection_enabled=False)
    assert tuned.params["tauMag"] == 4.0 and tuned.params["restMinT"] == 0.7
    ref = vqf.VQF(DT, tauMag=4.0, restMinT=0.7, magDistRejectionEnabled=False).updateBatch(g, a, m)["quat9D"]
    np.testing.assert_allclose(tuned.run(g, a, m, dt=DT).q, ref, rtol=0, atol=1e-12)


def test_settings_defaults_are_the_packages():
    ours = VQFSettings().vqf_params()
    assert ours == vqf.VQF(DT).params
    assert make_filter("basicvqf").params == vqf.BasicVQF(DT).params


def test_output_is_sensor_to_enu():
    """A still sensor in a known orientation: VQF's 9D output converges to it (ENU, scalar first)."""
    q_true = qt.normalize(np.array([0.8, 0.2, -0.3, 0.45]))
    n = 1500
    acc = np.tile(qt.rotate(qt.conjugate(q_true), UP), (n, 1))
    mag = np.tile(qt.rotate(qt.conjugate(q_true), FIELD), (n, 1))
    f = VQFFilter()
    q = f.run(np.zeros((n, 3)), acc, mag, dt=DT).q
    assert np.degrees(qt.angle_between(q[-1], q_true)) < 0.1
    ned = VQFFilter(frame="NED").run(np.zeros((n, 3)), acc, mag, dt=DT).q
    np.testing.assert_allclose(ned, frames.convert(q, "ENU", "NED"), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1), st.booleans())
def test_setting_q_writes_gyrquat_only(v, use_mag):
    _, g, a, m = moving_sensor(n=120)
    f = VQFFilter(use_mag=use_mag)
    f.run(g, a, m, dt=DT)
    before = f.vqf_state
    target = qt.normalize(np.asarray(v))
    f.q = target
    after = f.vqf_state
    assert min(np.abs(f.q - target).max(), np.abs(f.q + target).max()) < 1e-12
    for key in before:
        if key != "gyrQuat":
            np.testing.assert_array_equal(np.asarray(after[key]), np.asarray(before[key]), err_msg=key)


def test_setting_q_to_the_truth_after_missed_rotation_keeps_vqf_consistent():
    """A rotation the gyro never saw, told through q, leaves VQF as good as if it had seen it."""
    q_true, g, a, m = moving_sensor(n=1200)
    full = VQFFilter().run(g, a, m, dt=DT).q
    f = VQFFilter()
    f.run(g[:500], a[:500], m[:500], dt=DT)
    f.q = full[549]  # samples 500..549 are never fused; the estimate jumps to where the full run is
    q = f.run(g[550:], a[550:], m[550:], dt=DT).q
    err = np.degrees(qt.angle_between(q, full[550:]))
    assert err.max() < 1.0
    assert err[-1] < 0.1


def test_rotate_sensor_post_multiplies():
    _, g, a, m = moving_sensor(n=50)
    f = VQFFilter()
    f.run(g, a, m, dt=DT)
    q0 = f.q
    dq = qt.from_rotvec(np.array([0.1, 0.2, -0.3]))
    f.rotate_sensor(dq)
    np.testing.assert_allclose(f.q, qt.multiply(q0, dq), atol=1e-12)


def test_state_round_trips_and_vqf_state_restores_exactly():
    _, g, a, m = moving_sensor(n=400)
    f = VQFFilter()
    f.run(g[:200], a[:200], m[:200], dt=DT)
    saved = f.vqf_state
    s = f.state
    assert np.array_equal(s.bias, vqf.VQF(DT).updateBatch(g[:200], a[:200], m[:200])["bias"][-1])
    assert not np.any(s.covariance)
    tail = f.run(g[200:], a[200:], m[200:], dt=DT).q
    f.vqf_state = saved
    np.testing.assert_array_equal(f.run(g[200:], a[200:], m[200:], dt=DT).q, tail)
    other = VQFFilter(ts=DT)
    other.state = s
    np.testing.assert_allclose(other.q, s.q, atol=1e-12)
    np.testing.assert_array_equal(other.state.bias, s.bias)


def test_q0_before_the_sample_time_is_known_is_applied_at_creation():
    q0 = qt.normalize(np.array([0.9, 0.1, 0.2, 0.3]))
    f = VQFFilter(q0=q0)
    assert f.initialized and f.vqf is None
    np.testing.assert_allclose(f.q, q0, atol=1e-15)
    f.run(np.zeros((1, 3)), np.full((1, 3), np.nan), np.full((1, 3), np.nan), dt=DT)
    # A sample with no acc and no mag only integrates the (zero) rate: q0 stays.
    np.testing.assert_allclose(f.q, q0, atol=1e-12)


def test_missing_rows_are_skipped_as_vqf_skips_zero_rows():
    _, g, a, m = moving_sensor(n=200)
    a[10] = np.nan
    m[20:25] = np.nan
    g[30] = np.nan
    a0, m0 = vqf_inputs(a, m)
    keep = np.ones(200, bool)
    keep[30] = False
    ref = vqf.VQF(DT).updateBatch(np.ascontiguousarray(g[keep]), a0[keep], m0[keep])["quat9D"]
    r = VQFFilter().run(g, a, m, dt=DT)
    assert not r.updated[30] and r.updated[keep].all()
    np.testing.assert_allclose(r.q[keep], ref, atol=1e-12)
    np.testing.assert_array_equal(r.q[30], r.q[29])


def test_bad_input_gets_errors_naming_it():
    _, g, a, m = moving_sensor(n=20)
    f = VQFFilter(ts=DT)
    with pytest.raises(ValueError, match="dt"):
        f.run(g, a, m, dt=0.01)
    with pytest.raises(ValueError, match="tau_accel"):
        VQFFilter(tau_accel=2.0)
    with pytest.raises(ValueError, match="rest_bias_est_enabled"):
        VQFFilter(rest_bias_est_enabled=1)
    with pytest.raises(ValueError, match="tau_acc"):
        BasicVQFFilter(tau_acc=float("nan"))
    with pytest.raises(ValueError, match="ts"):
        VQFFilter(ts=0.0)
    with pytest.raises(ValueError, match="q must be"):
        f.q = [0, 0, 0, 0]


def test_missing_package_says_how_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "vqf", None)
    with pytest.raises(ImportError, match=r"wsnmocap\[vqf\]"):
        VQFFilter()


@pytest.mark.parametrize("lost,after", [(1, 0), (1, 1), (24, 25), (7, 0), (300, 3), (5, 200)])
def test_lowpass_pulse_response_is_vqfs_own_filter_fed_the_pulse(lost, after):
    """The closed form against VQF's C++ filterStep, run step by step from a zero state."""
    from wsnmocap.filters.vqf_lowpass import lowpass_pulse_response

    co = vqf.VQF(DT).coeffs
    b, a = np.asarray(co["accLpB"]), np.asarray(co["accLpA"])
    state = np.zeros(2)
    y = np.nan
    for k in range(lost + after):
        y = vqf.VQF.filterStep(1.0 if k < lost else 0.0, b, a, state)
    s, out = lowpass_pulse_response(b, a, lost, after)
    np.testing.assert_allclose(s, state, rtol=1e-10, atol=1e-13)
    assert out == pytest.approx(y, rel=1e-10, abs=1e-13)


def test_give_missed_velocity_adds_the_pulse_to_the_acc_lowpass_and_nothing_else():
    _, g, a, m = moving_sensor(n=400, seed=4)
    f = VQFFilter(ts=DT)
    assert not f.give_missed_velocity([0.3, -0.2, 0.0], 10, 5)  # no VQF state yet
    f.run(g[:100], a[:100], m[:100], dt=DT)  # 2 s: the low-pass still averages its first tau_acc = 3 s
    assert not f.give_missed_velocity([0.3, -0.2, 0.0], 10, 5)
    f.run(g[100:], a[100:], m[100:], dt=DT)
    before = f.vqf_state
    dv = np.array([0.3, -0.2, 0.1])
    assert f.give_missed_velocity(dv, 12, 25)
    after = f.vqf_state
    changed = {k for k in before if not np.array_equal(np.asarray(before[k]), np.asarray(after[k]))}
    assert changed == {"accLpState", "lastAccLp"}
    # The pulse in the gyro frame I (the low-pass's frame), replayed through VQF's own filterStep per axis.
    x = qt.rotate(qt.conjugate(np.asarray(before["accQuat"])), dv) / (12 * DT)
    co = f.vqf.coeffs
    for i in range(3):
        st = np.zeros(2)
        for k in range(12 + 25):
            y = vqf.VQF.filterStep(x[i] if k < 12 else 0.0, np.asarray(co["accLpB"]), np.asarray(co["accLpA"]), st)
        np.testing.assert_allclose(np.asarray(after["accLpState"])[2 * i:2 * i + 2] - np.asarray(before["accLpState"])[2 * i:2 * i + 2],
                                   st, rtol=1e-9, atol=1e-12)
        assert after["lastAccLp"][i] - before["lastAccLp"][i] == pytest.approx(y, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("steps", [1, 2, 17, 300])
def test_lowpass_steps_is_vqfs_own_filter_step_from_any_state(steps):
    """The closed form against VQF's C++ filterStep from a non-zero state, three axes at once."""
    from wsnmocap.filters.vqf_lowpass import lowpass_steps

    co = vqf.VQF(DT).coeffs
    b, a = np.asarray(co["accLpB"]), np.asarray(co["accLpA"])
    rng = np.random.default_rng(steps)
    state, x = rng.normal(0, 3, 6), rng.normal(0, 5, 3)
    s, y = lowpass_steps(b, a, state, x, steps)
    for i in range(3):
        ref = state[2 * i:2 * i + 2].copy()
        for _ in range(steps):
            out = vqf.VQF.filterStep(x[i], b, a, ref)
        np.testing.assert_allclose(s[2 * i:2 * i + 2], ref, rtol=1e-9, atol=1e-11)
        assert y[i] == pytest.approx(out, rel=1e-9, abs=1e-11)


@pytest.mark.parametrize("use_mag,frame", [(True, "ENU"), (True, "NED"), (False, "ENU"), (False, "NWU")])
def test_give_missed_specific_force_is_what_vqfs_accelerometer_updates_do_to_the_lowpass(use_mag, frame):
    """Against VQF itself: ``lost`` calls of updateAcc with the sensor-frame specific force whose earth-frame
    integral is ``dv`` (no gyro step: the orientation stays), on a copy of the state."""
    _, g, a, m = moving_sensor(n=400, seed=5)
    f = VQFFilter(ts=DT, use_mag=use_mag, frame=frame)
    assert not f.give_missed_specific_force([0.0, 0.0, 1.0], 10)  # no VQF state yet
    f.run(g[:100], a[:100], m[:100], dt=DT)  # VQF still averages its first tau_acc = 3 s
    assert not f.give_missed_specific_force([0.0, 0.0, 1.0], 10)
    f.run(g[100:], a[100:], m[100:], dt=DT)
    lost = 14
    dv_enu = np.array([0.4, -0.3, 9.81 * lost * DT + 0.2])
    f_sensor = qt.rotate(qt.conjugate(frames.convert(f.q, frame, "ENU")), dv_enu) / (lost * DT)
    ref = vqf.VQF(DT)
    ref.state = f.vqf_state
    for _ in range(lost):
        ref.updateAcc(f_sensor)
    before = f.vqf_state
    f.orientation_given = True
    dv = qt.rotate(frames.frame_rotation("ENU", frame), dv_enu)
    assert f.give_missed_specific_force(dv, lost)
    after = f.vqf_state
    changed = {k for k in before if not np.array_equal(np.asarray(before[k]), np.asarray(after[k]), equal_nan=True)}
    assert changed == {"accLpState", "lastAccLp"}
    np.testing.assert_allclose(after["accLpState"], ref.state["accLpState"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(after["lastAccLp"], ref.state["lastAccLp"], rtol=1e-9, atol=1e-9)
    assert not f.orientation_given  # the gap's velocity is known: no estimate of it
    with pytest.raises(ValueError, match="dv"):
        f.give_missed_specific_force([0.0, np.nan, 1.0], lost)


def test_gap_velocity_window_is_wsnmocaps_and_checked():
    f = make_filter("vqf", gap_velocity_window=0.3, ts=DT)
    assert "gapVelocityWindow" not in f.params and f.gap_velocity_samples == 15
    assert make_filter("vqf", gap_velocity_window=0).gap_velocity_samples == 0
    with pytest.raises(ValueError, match="gap_velocity_window"):
        make_filter("vqf", gap_velocity_window=-1.0)


def test_only_a_public_orientation_set_marks_a_given_gap():
    _, g, a, m = moving_sensor(n=50)
    f = VQFFilter(q0=[1.0, 0.0, 0.0, 0.0])
    assert not f.orientation_given  # a start orientation is no gap's
    f.run(g, a, m, dt=DT)
    f._set_q_enu(np.array([0.0, 1.0, 0.0, 0.0]))  # the loop's own re-seeds (slerp, the true-reseed bound)
    assert not f.orientation_given
    f.q = [0.0, 0.0, 1.0, 0.0]
    assert f.orientation_given
    f.step(g[0], a[0], m[0], dt=DT)
    assert not f.orientation_given
