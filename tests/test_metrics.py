"""Tests for wsnmocap.metrics: known answers, invariants, cross-checks against scipy."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from wsnmocap import metrics as M
from wsnmocap import quaternion as qt

SETTINGS = settings(max_examples=100, deadline=None)

unit_quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1
).map(lambda v: np.asarray(v) / np.linalg.norm(v))
angles = st.floats(0.0, math.pi, allow_nan=False)


def rot(axis, angle):
    return qt.from_axis_angle(np.asarray(axis, float), angle)


def random_quats(n, seed=0):
    return Rotation.random(n, random_state=seed).as_quat(scalar_first=True)


# ------------------------------------------------------------------ orientation error
@pytest.mark.parametrize("theta", [0.0, 1e-6, 0.3, 1.0, 2.5, math.pi])
def test_rotation_about_vertical_is_pure_heading(theta):
    q_ref = random_quats(5, seed=1)
    # Earth-frame error about z: q_est = R_z(θ) ⊗ q_ref.
    q_est = qt.multiply(rot([0, 0, 1], theta), q_ref)
    e = M.orientation_error(q_est, q_ref)
    np.testing.assert_allclose(e.total, theta, atol=1e-12)
    np.testing.assert_allclose(e.heading, theta, atol=1e-12)
    np.testing.assert_allclose(e.inclination, 0.0, atol=1e-12)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [1, -2, 0]])
@pytest.mark.parametrize("theta", [1e-7, 0.4, 1.7, 3.1])
def test_rotation_about_horizontal_axis_is_pure_inclination(axis, theta):
    q_ref = random_quats(5, seed=2)
    q_est = qt.multiply(rot(axis, theta), q_ref)
    e = M.orientation_error(q_est, q_ref)
    np.testing.assert_allclose(e.total, theta, atol=1e-12)
    np.testing.assert_allclose(e.heading, 0.0, atol=1e-12)
    np.testing.assert_allclose(e.inclination, theta, atol=1e-12)


def test_upside_down_leaves_heading_undefined_but_bounded():
    # Inclination π means w_e = z_e = 0: heading is 0/0 there, only its range is guaranteed.
    q_ref = random_quats(5, seed=2)
    e = M.orientation_error(qt.multiply(rot([1, -2, 0], math.pi), q_ref), q_ref)
    np.testing.assert_allclose(e.total, math.pi, atol=1e-12)
    np.testing.assert_allclose(e.inclination, math.pi, atol=1e-12)
    assert np.all((e.heading >= 0) & (e.heading <= math.pi))


@pytest.mark.parametrize("h,i,phi", [(0.2, 0.3, 0.0), (1.0, 0.5, 1.2), (2.9, 1.4, -2.0), (0.01, 3.0, 0.7)])
def test_heading_then_inclination_decomposition(h, i, phi):
    # q_e = R_z(h) ⊗ R_horizontal(i): heading h and inclination i by construction.
    q_e = qt.multiply(rot([0, 0, 1], h), rot([math.cos(phi), math.sin(phi), 0], i))
    q_ref = random_quats(3, seed=3)
    e = M.orientation_error(qt.multiply(q_e, q_ref), q_ref)
    np.testing.assert_allclose(e.heading, h, atol=1e-12)
    np.testing.assert_allclose(e.inclination, i, atol=1e-12)
    np.testing.assert_allclose(e.total, 2 * math.acos(math.cos(h / 2) * math.cos(i / 2)), atol=1e-12)


def test_matches_broad_readme_formulas_directly():
    q_est = random_quats(500, seed=4)
    q_ref = random_quats(500, seed=5)
    e = M.orientation_error(q_est, q_ref)
    qe = qt.multiply(q_est, qt.inverse(q_ref))
    w, x, y, z = qe.T
    total = 2 * np.arccos(np.clip(np.abs(w), 0, 1))
    heading = 2 * np.arctan(np.abs(z / w))
    inclination = 2 * np.arccos(np.clip(np.sqrt(w**2 + z**2), 0, 1))
    np.testing.assert_allclose(e.total, total, atol=1e-7)
    np.testing.assert_allclose(e.heading, heading, atol=1e-7)
    np.testing.assert_allclose(e.inclination, inclination, atol=1e-7)


def test_total_matches_scipy_magnitude():
    q_est = random_quats(300, seed=6)
    q_ref = random_quats(300, seed=7)
    r_e = Rotation.from_quat(q_est, scalar_first=True) * Rotation.from_quat(q_ref, scalar_first=True).inv()
    np.testing.assert_allclose(M.orientation_error(q_est, q_ref).total, r_e.magnitude(), atol=1e-10)


def test_small_errors_keep_precision():
    theta = 1e-9
    e = M.orientation_error(rot([0.3, -0.2, 0.9], theta), qt.identity())
    assert e.total == pytest.approx(theta, rel=1e-9)


def test_nan_and_zero_rows_give_nan_errors_only_there():
    q_est = random_quats(6, seed=8)
    q_ref = random_quats(6, seed=9)
    q_est[1] = np.nan
    q_ref[3] = [np.nan, 0, 0, 0]
    q_ref[4] = 0.0
    e = M.orientation_error(q_est, q_ref)
    for arr in e:
        assert np.isnan(arr[[1, 3, 4]]).all()
        assert np.isfinite(arr[[0, 2, 5]]).all()


def test_unnormalised_and_sign_flipped_inputs():
    q_est = random_quats(20, seed=10)
    q_ref = random_quats(20, seed=11)
    a = M.orientation_error(q_est, q_ref)
    b = M.orientation_error(-3.0 * q_est, 0.5 * q_ref)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, atol=1e-12)


def test_single_quaternion_broadcasts_and_deg_helper():
    q_ref = random_quats(4, seed=12)
    e = M.orientation_error(qt.identity(), q_ref)
    assert e.total.shape == (4,)
    d = e.deg()
    np.testing.assert_allclose(d.total, np.degrees(e.total))


def test_shape_errors_name_parameter():
    with pytest.raises(ValueError, match="q_est"):
        M.orientation_error(np.zeros((3, 3)), random_quats(3))
    with pytest.raises(ValueError, match="q_ref"):
        M.orientation_error(random_quats(3), random_quats(4))


@SETTINGS
@given(unit_quats, unit_quats)
def test_total_bounded_by_heading_and_inclination(q_est, q_ref):
    e = M.orientation_error(q_est, q_ref)
    t, h, i = float(e.total), float(e.heading), float(e.inclination)
    eps = 1e-9
    assert t >= max(h, i) - eps
    assert t <= h + i + eps
    # Spherical Pythagoras: cos(t/2) = cos(h/2) cos(i/2), so t² <= h² + i².
    assert math.cos(t / 2) == pytest.approx(math.cos(h / 2) * math.cos(i / 2), abs=1e-9)
    assert t * t <= h * h + i * i + eps


@SETTINGS
@given(unit_quats, unit_quats, unit_quats)
def test_invariances(q_est, q_ref, b):
    e = M.orientation_error(q_est, q_ref)
    # Symmetric in estimate and reference (q_e -> q_e*).
    s = M.orientation_error(q_ref, q_est)
    # Common sensor-frame rotation leaves q_e unchanged.
    body = M.orientation_error(qt.multiply(q_est, b), qt.multiply(q_ref, b))
    # Heading is 0/0 when inclination is π (documented), so it is compared only away from there.
    heading_defined = math.cos(float(e.inclination) / 2) > 1e-6
    for name, x, y, z in zip(e._fields, e, s, body):
        if name == "heading" and not heading_defined:
            continue
        assert float(y) == pytest.approx(float(x), abs=1e-9)
        assert float(z) == pytest.approx(float(x), abs=1e-9)
    # Common earth-frame rotation conjugates q_e: total is unchanged ...
    earth = M.orientation_error(qt.multiply(b, q_est), qt.multiply(b, q_ref))
    assert float(earth.total) == pytest.approx(float(e.total), abs=1e-9)


@SETTINGS
@given(unit_quats, unit_quats, angles)
def test_heading_inclination_invariant_under_vertical_earth_rotation(q_est, q_ref, yaw):
    # ... heading and inclination only for rotations about the vertical.
    a = rot([0, 0, 1], yaw)
    e = M.orientation_error(q_est, q_ref)
    r = M.orientation_error(qt.multiply(a, q_est), qt.multiply(a, q_ref))
    if math.cos(float(e.inclination) / 2) > 1e-6:
        assert float(r.heading) == pytest.approx(float(e.heading), abs=1e-9)
    assert float(r.inclination) == pytest.approx(float(e.inclination), abs=1e-9)


def test_heading_not_invariant_under_tilting_earth_rotation():
    # Documented limitation: a pure heading error becomes partly inclination in a tilted earth frame.
    q_est = rot([0, 0, 1], 0.5)
    a = rot([1, 0, 0], math.pi / 2)
    r = M.orientation_error(qt.multiply(a, q_est), a)
    assert float(r.inclination) == pytest.approx(0.5, abs=1e-12)
    assert float(r.heading) == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------ rmse
def test_rmse_known_answer_mask_and_nan():
    err = np.array([3.0, 4.0, np.nan, 100.0])
    assert M.rmse(err[:2]) == pytest.approx(math.sqrt(12.5))
    assert M.rmse(err, mask=np.array([1, 1, 1, 0], bool)) == pytest.approx(math.sqrt(12.5))
    assert M.rmse(err, mask=np.array([1, 1, 1, 0])) == pytest.approx(math.sqrt(12.5))
    assert math.isnan(M.rmse([np.nan, np.nan]))
    assert math.isnan(M.rmse(err, mask=np.zeros(4, bool)))
    assert M.rmse_deg(np.full(5, math.radians(2.0))) == pytest.approx(2.0)
    assert M.to_deg(math.pi) == pytest.approx(180.0)


def test_rmse_bad_inputs():
    with pytest.raises(ValueError, match="mask"):
        M.rmse(np.ones(3), mask=np.ones(4, bool))
    with pytest.raises(ValueError, match="mask"):
        M.rmse(np.ones(3), mask=np.array([0.5, 1, 1]))
    with pytest.raises(ValueError, match="err"):
        M.rmse(np.ones((3, 2)))


# ------------------------------------------------------------------ events and gaps
def test_as_loss_events_accepts_objects_duck_types_and_tuples():
    evs = M.as_loss_events(
        [M.LossEvent(50, 5, 55), SimpleNamespace(start=10, length=3, end=13), (30, 2), (40, 4, 44)]
    )
    assert evs == [M.LossEvent(10, 3, 13), M.LossEvent(30, 2, 32), M.LossEvent(40, 4, 44),
                   M.LossEvent(50, 5, 55)]
    assert M.as_loss_events(None) == []
    # The loss module's spelling: next_received, None for a gap at the end of the recording.
    evs = M.as_loss_events([SimpleNamespace(start=5, length=2, next_received=7),
                            SimpleNamespace(start=90, length=10, next_received=None), (1, 2, None)])
    assert evs == [M.LossEvent(1, 2, 3), M.LossEvent(5, 2, 7), M.LossEvent(90, 10, 100)]
    with pytest.raises(ValueError, match="events"):
        M.as_loss_events([(5, 2, 3)])
    with pytest.raises(ValueError, match="events"):
        M.as_loss_events([(1, 2, 3, 4)])
    with pytest.raises(ValueError, match="events"):
        M.as_loss_events([object()])


def test_loss_events_from_mask_and_gap_mask_round_trip():
    lost = np.zeros(20, bool)
    lost[[0, 1, 5, 6, 7, 19]] = True
    evs = M.loss_events_from_mask(lost)
    assert evs == [M.LossEvent(0, 2, 2), M.LossEvent(5, 3, 8), M.LossEvent(19, 1, 20)]
    np.testing.assert_array_equal(M.gap_mask(evs, 20), lost)


def test_post_gap_mask_windows_are_cut_at_next_gap():
    rate, n = 10.0, 100
    evs = [M.LossEvent(10, 5, 15), M.LossEvent(25, 5, 30), M.LossEvent(95, 10, 105)]
    m = M.post_gap_mask(evs, n, rate, window=2.0)  # 20 samples
    expected = np.zeros(n, bool)
    expected[15:25] = True  # cut at the next start
    expected[30:50] = True
    np.testing.assert_array_equal(m, expected)
    with pytest.raises(ValueError, match="rate"):
        M.post_gap_mask(evs, n, 0.0)
    with pytest.raises(ValueError, match="window"):
        M.post_gap_mask(evs, n, 10.0, window=-1)


def test_gap_and_post_gap_rmse_known_answer():
    rate, n = 10.0, 60
    err = np.full(n, 1.0)
    err[10:20] = 4.0  # in gap
    err[20:30] = 2.0  # first second after the gap
    err[45] = np.nan
    evs = [M.LossEvent(10, 10, 20)]
    in_gap = M.gap_mask(evs, n)
    assert M.gap_rmse(err, in_gap) == pytest.approx(4.0)
    # 2 s window: 10 samples of 2, 10 samples of 1.
    assert M.post_gap_rmse(err, evs, rate) == pytest.approx(math.sqrt((10 * 4 + 10 * 1) / 20))
    assert M.post_gap_rmse(err, evs, rate, window=1.0) == pytest.approx(2.0)
    mask = np.ones(n, bool)
    mask[20:25] = False
    assert M.post_gap_rmse(err, evs, rate, window=1.0, mask=mask) == pytest.approx(2.0)
    assert math.isnan(M.gap_rmse(err, np.zeros(n, bool)))


# ------------------------------------------------------------------ recovery
def deg(x):
    return np.radians(np.asarray(x, float))


def test_recovery_time_peak_and_area_known_answer():
    rate, n = 100.0, 400
    base = np.full(n, 1.0)
    err = base.copy()
    evs = [M.LossEvent(50, 50, 100)]
    err[50:100] = 20.0
    err[100:130] = 6.0  # excess 5° for 0.3 s
    err[130:150] = 0.5  # below the lossless run: no excess, within tolerance
    err[150:160] = 3.5  # excess 2.5° > 2° tolerance: recovery only after this
    err[160:170] = 2.9  # excess 1.9°: within tolerance
    (r,) = M.event_recovery(deg(err), evs, rate, err_lossless=deg(base))
    assert r.recovered
    assert r.recovery_time_s == pytest.approx(0.6)
    assert r.peak_error_deg == pytest.approx(6.0)
    assert r.peak_excess_deg == pytest.approx(5.0)
    assert r.excess_area_deg_s == pytest.approx(5.0 * 0.3 + 2.5 * 0.1 + 1.9 * 0.1)
    assert r.window_s == pytest.approx(2.0)
    assert (r.start, r.length, r.end) == (50, 50, 100)


def test_recovery_exponential_decay():
    rate, tau = 200.0, 0.25
    n = 1000
    base = np.full(n, 0.7)
    t = (np.arange(n) - 100) / rate
    err = base + np.where(t >= 0, 10.0 * np.exp(-t / tau), 0.0)
    (r,) = M.event_recovery(deg(err), [(50, 50, 100)], rate, err_lossless=deg(base), tolerance_deg=2.0)
    # 10·exp(-t/τ) <= 2 from t = τ·ln 5 on, rounded up to the next sample.
    assert r.recovery_time_s == pytest.approx(math.ceil(tau * math.log(5) * rate) / rate)
    assert r.excess_area_deg_s == pytest.approx(10 * tau * (1 - math.exp(-2.0 / tau)), rel=0.02)


def test_never_recovered_reports_window_and_flag():
    rate, n = 50.0, 300
    err = np.full(n, 5.0)
    (r,) = M.event_recovery(deg(err), [M.LossEvent(10, 10, 20)], rate, window=3.0)
    assert not r.recovered
    assert r.recovery_time_s == pytest.approx(3.0)
    assert r.excess_area_deg_s == pytest.approx(5.0 * 3.0)


def test_recovery_immediate_scalar_baseline_and_truncated_window():
    rate, n = 10.0, 100
    err = np.full(n, 3.0)
    err[40:45] = 9.0
    evs = [M.LossEvent(10, 5, 15), M.LossEvent(35, 5, 40)]
    r1, r2 = M.event_recovery(deg(err), evs, rate, err_lossless=math.radians(3.0))
    assert r1.recovered and r1.recovery_time_s == 0.0 and r1.excess_area_deg_s == 0.0
    assert r1.window_s == pytest.approx(2.0)  # samples 15..34, next start at 35
    assert r2.recovery_time_s == pytest.approx(0.5)
    assert r2.peak_error_deg == pytest.approx(9.0)


def test_recovery_window_cut_by_next_gap():
    rate = 10.0
    err = np.zeros(100)
    (r1, _) = M.event_recovery(err, [(10, 5, 15), (20, 5, 25)], rate)
    assert r1.window_s == pytest.approx(0.5)


def test_recovery_nan_samples_are_unknown():
    rate, n = 10.0, 100
    err = np.zeros(n)
    err[20:25] = math.radians(10.0)
    err[25:] = np.nan
    (r,) = M.event_recovery(err, [(10, 10, 20)], rate)
    # No finite sample after the last violation: not confirmed as recovered.
    assert not r.recovered and r.recovery_time_s == pytest.approx(2.0)
    err[30] = 0.0
    (r,) = M.event_recovery(err, [(10, 10, 20)], rate)
    assert r.recovered and r.recovery_time_s == pytest.approx(0.5)
    (r,) = M.event_recovery(np.full(n, np.nan), [(10, 10, 20)], rate)
    assert math.isnan(r.recovery_time_s) and math.isnan(r.peak_error_deg) and not r.recovered
    (r,) = M.event_recovery(np.zeros(n), [(95, 5, 100)], rate)
    assert math.isnan(r.peak_error_deg) and r.window_s == 0.0


def test_recovery_bad_inputs():
    with pytest.raises(ValueError, match="err_lossless"):
        M.event_recovery(np.zeros(10), [(1, 1, 2)], 10.0, err_lossless=np.zeros(9))
    with pytest.raises(ValueError, match="tolerance_deg"):
        M.event_recovery(np.zeros(10), [(1, 1, 2)], 10.0, tolerance_deg=-1)


# ------------------------------------------------------------------ smoothness
def constant_rate_trajectory(q0, omega_body, dt, n):
    step = qt.from_rotvec(np.asarray(omega_body) * dt)
    out = np.empty((n, 4))
    out[0] = q0
    for k in range(1, n):
        out[k] = qt.multiply(out[k - 1], step)
    return qt.normalize(out)


def test_angular_velocity_matches_scipy():
    dt = 0.01
    q = random_quats(50, seed=13)
    # Keep steps small so the shortest arc is the intended one.
    steps = np.random.default_rng(0).normal(0, 0.05, (50, 3))
    q = qt.multiply(q[:1], qt.from_rotvec(np.cumsum(steps, axis=0)))
    r = Rotation.from_quat(q, scalar_first=True)
    expected = (r[:-1].inv() * r[1:]).as_rotvec() / dt
    np.testing.assert_allclose(M.angular_velocity(q, dt), expected, atol=1e-9)
    # ±q flips do not change the rate.
    flipped = q.copy()
    flipped[::2] *= -1
    np.testing.assert_allclose(M.angular_velocity(flipped, dt), expected, atol=1e-9)


@SETTINGS
@given(unit_quats, st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3))
def test_constant_rate_rotation_has_no_jerk(q0, omega):
    dt = 0.005
    q = constant_rate_trajectory(q0, omega, dt, 60)
    np.testing.assert_allclose(M.angular_velocity(q, dt), np.tile(omega, (59, 1)), atol=1e-6)
    # Round-off in ω is ~1e-16/dt, amplified by 1/dt² in the second difference.
    assert M.rms_jerk(q, dt) < 1e-12 / dt**3


def test_quadratic_rate_gives_constant_jerk():
    # θ(t) = a t³ / 3 about a fixed axis: ω = a t², jerk = d²ω/dt² = 2a exactly,
    # also for the finite differences (ω from chords is a(t_mid² + dt²/12)).
    a, dt, n = 1.5, 0.01, 200
    t = np.arange(n) * dt
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    q0 = random_quats(1, seed=14)[0]
    q = qt.multiply(q0, qt.from_rotvec(np.outer(a * t**3 / 3, axis)))
    j = M.angular_jerk(q, dt)
    assert j.shape == (n - 3, 3)
    np.testing.assert_allclose(j, np.tile(2 * a * axis, (n - 3, 1)), atol=1e-5)
    assert M.rms_jerk(q, dt) == pytest.approx(2 * a, rel=1e-5)

    q2 = qt.multiply(q0, qt.from_rotvec(np.outer(3 * a * t**3 / 3, axis)))
    assert M.jerk_ratio(q2, q, dt) == pytest.approx(3.0, rel=1e-5)
    assert M.jerk_ratio(q, q, dt) == pytest.approx(1.0)


def test_jerk_skips_nan_neighbourhoods_and_mask():
    a, dt, n = 2.0, 0.01, 100
    t = np.arange(n) * dt
    q = qt.from_rotvec(np.outer(a * t**3 / 3, [0, 0, 1.0]))
    q[50] = np.nan
    j = np.linalg.norm(M.angular_jerk(q, dt), axis=1)
    assert np.isnan(j[47:51]).all()  # rows 47..50 use q[50]
    assert np.isfinite(np.delete(j, range(47, 51))).all()
    assert M.rms_jerk(q, dt) == pytest.approx(2 * a, rel=1e-4)

    # A large kink outside the mask does not count.
    q_kink = q.copy()
    q_kink[80:] = qt.multiply(rot([1, 0, 0], 0.2), q_kink[80:])
    mask = np.ones(n, bool)
    mask[75:] = False
    assert M.rms_jerk(q_kink, dt) > 10 * 2 * a
    assert M.rms_jerk(q_kink, dt, mask=mask) == pytest.approx(2 * a, rel=1e-4)

    # jerk_ratio uses only samples where both trajectories have a finite jerk.
    assert M.jerk_ratio(q, q_kink, dt, mask=mask) == pytest.approx(1.0)
    assert math.isnan(M.rms_jerk(np.full((10, 4), np.nan), dt))
    assert math.isnan(M.rms_jerk(q[:3], dt))


def test_jerk_bad_inputs():
    with pytest.raises(ValueError, match="dt"):
        M.rms_jerk(random_quats(10), 0.0)
    with pytest.raises(ValueError, match="q"):
        M.rms_jerk(np.zeros((10, 3)), 0.01)
    with pytest.raises(ValueError, match="q_ref|rows"):
        M.jerk_ratio(random_quats(10), random_quats(11), 0.01)


# ------------------------------------------------------------------ summaries
def _synthetic_run():
    rate, n = 100.0, 1000
    dt = 1 / rate
    t = np.arange(n) * dt
    q_ref = qt.multiply(random_quats(1, seed=15)[0], qt.from_rotvec(np.outer(np.sin(t), [0.3, 0.4, 0.5])))
    # Lossless estimate: constant 1° heading error. Lossy: 6° during the gap, 4° for 0.5 s after it.
    off = np.full(n, 1.0)
    off[300:400] = 6.0
    off[400:450] = 4.0
    q_lossless = qt.multiply(rot([0, 0, 1], math.radians(1.0)), q_ref)
    q_est = qt.multiply(qt.from_rotvec(np.outer(np.radians(off), [0, 0, 1.0])), q_ref)
    return dt, q_est, q_ref, q_lossless, [M.LossEvent(300, 100, 400)], off


def test_summarize_known_answers():
    dt, q_est, q_ref, q_lossless, evs, off = _synthetic_run()
    s = M.summarize("synthetic", q_est, q_ref, dt, events=evs, q_lossless=q_lossless)
    assert s.name == "synthetic" and s.n_events == 1
    assert s.total_rmse_deg == pytest.approx(math.sqrt(np.mean(off**2)), rel=1e-9)
    assert s.heading_rmse_deg == pytest.approx(s.total_rmse_deg, rel=1e-9)
    assert s.inclination_rmse_deg == pytest.approx(0.0, abs=1e-6)
    assert s.gap_rmse_deg == pytest.approx(6.0)
    assert s.post_gap_rmse_deg == pytest.approx(math.sqrt((50 * 16 + 150 * 1) / 200))
    assert s.mean_recovery_time_s == pytest.approx(0.5)
    assert s.n_unrecovered == 0
    assert s.peak_error_deg == pytest.approx(4.0)
    assert s.excess_area_deg_s == pytest.approx(3.0 * 0.5)
    assert s.mean_excess_area_deg_s == pytest.approx(1.5)
    assert np.isfinite(s.jerk_rms) and np.isfinite(s.jerk_ratio)

    # Without events, the gap fields are NaN; without a lossless run recovery is against zero error.
    s0 = M.summarize("plain", q_est, q_ref, dt)
    assert s0.n_events == 0 and math.isnan(s0.gap_rmse_deg) and math.isnan(s0.mean_recovery_time_s)
    s1 = M.summarize("vs-zero", q_est, q_ref, dt, events=evs)
    assert s1.excess_area_deg_s == pytest.approx(4.0 * 0.5 + 1.0 * 1.5)

    # mask (e.g. BROAD movement) restricts every metric.
    mask = np.ones(len(q_ref), bool)
    mask[300:450] = False
    sm = M.summarize("masked", q_est, q_ref, dt, events=evs, q_lossless=q_lossless, mask=mask)
    assert sm.total_rmse_deg == pytest.approx(1.0)
    assert math.isnan(sm.gap_rmse_deg)
    assert sm.mean_recovery_time_s == pytest.approx(0.0)

    with pytest.raises(ValueError, match="q_lossless"):
        M.summarize("x", q_est, q_ref, dt, events=evs, q_lossless=q_lossless[:-1])
    with pytest.raises(ValueError, match="q_est"):
        M.summarize("x", q_est[0], q_ref, dt)


def test_run_summary_json_round_trip():
    dt, q_est, q_ref, q_lossless, evs, _ = _synthetic_run()
    for s in (
        M.summarize("lossy", q_est, q_ref, dt, events=evs, q_lossless=q_lossless),
        M.summarize("no-events", q_est, q_ref, dt),
    ):
        text = s.to_json()
        json.loads(text)  # strict JSON: NaN written as null
        assert "NaN" not in text
        back = M.RunSummary.from_json(text)
        for k, v in s.to_dict().items():
            w = getattr(back, k)
            if isinstance(v, float) and math.isnan(v):
                assert math.isnan(w), k
            else:
                assert w == v and type(w) is type(v), k
    with pytest.raises(ValueError, match="unknown"):
        M.RunSummary.from_dict({"name": "a", "total_rmse_deg": 1, "heading_rmse_deg": 1,
                                "inclination_rmse_deg": 1, "bogus": 2})


def test_summaries_table_is_aligned():
    dt, q_est, q_ref, q_lossless, evs, _ = _synthetic_run()
    rows = [
        M.summarize("lossy-estimator", q_est, q_ref, dt, events=evs, q_lossless=q_lossless),
        M.summarize("b", q_est, q_ref, dt),
    ]
    text = M.summaries_table(rows)
    lines = text.splitlines()
    assert len(lines) == 4
    assert lines[0].startswith("run")
    assert lines[2].startswith("lossy-estimator") and lines[3].startswith("b ")
    # Right-aligned columns end at the same character position in every line.
    assert len({len(line) for line in lines}) == 1
    assert "-" in lines[3].split()  # NaN shown as '-'

    table = M.summaries_to_rich_table(rows, title="runs")
    assert table.row_count == 2 and len(table.columns) == 13
