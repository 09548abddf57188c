"""Tests for wsnmocap.simulation: motions, kinematics, IMU synthesis and sensor models."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import joints
from wsnmocap import quaternion as qt
from wsnmocap.frames import STANDARD_GRAVITY, dip_from_static
from wsnmocap.simulation import (
    L3GD20_GYRO,
    LSM303DLHC_ACC,
    LSM303DLHC_MAG,
    PAPER_PLATFORM,
    Q_NEUTRAL,
    SEGMENTS,
    ArmExtension,
    ArmModel,
    ElbowFlexion,
    LinearPitch,
    RandomMotion,
    SensorSet,
    SensorSpec,
    Static,
    arm_kinematics,
    body_rate_numerical,
    minimum_jerk,
    simulate_arm,
)

SETTINGS = settings(max_examples=50, deadline=None)
DEG = np.pi / 180.0
UP = np.array([0.0, 0.0, 1.0])


def _angle(u, v):
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1))


def _unbiased(sensors: SensorSet) -> SensorSet:
    return SensorSet(*(replace(s, bias_range=0.0, bias_random_walk=0.0) for s in (sensors.gyr, sensors.acc, sensors.mag)))


# --------------------------------------------------------------------------- conventions
def test_neutral_pose_axes():
    r = qt.to_matrix(Q_NEUTRAL)
    # Columns are the segment axes in ENU: x up (proximal), y east (lateral), z north (anterior).
    np.testing.assert_allclose(r, [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-15)


def test_minimum_jerk_profile():
    s, ds, dds = minimum_jerk(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]))
    np.testing.assert_allclose(s, [0, 0, 0.5, 1, 1])
    np.testing.assert_allclose(ds[[0, 1, 3, 4]], 0)
    assert ds[2] == pytest.approx(1.875)
    np.testing.assert_allclose(dds, 0, atol=1e-15)


def test_arm_extension_geometry_pitch_and_elbow():
    arm = ArmModel()
    motion = ArmExtension()
    rec = simulate_arm(motion, arm=arm, ideal=True)
    assert len(rec) == round(motion.duration * 50)
    pitch_h = joints.pitch(rec.humerus.q)
    pitch_f = joints.pitch(rec.forearm.q)
    # Rises from hanging (−90°) to horizontal (0°), monotonically.
    assert pitch_h[0] == pytest.approx(-np.pi / 2, abs=1e-6)
    assert pitch_h[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(pitch_h) >= -1e-9)
    np.testing.assert_array_equal(pitch_h, pitch_f)
    # Elbow kept straight: the ideal elbow angle is 0 under both definitions.
    np.testing.assert_array_equal(rec.elbow_angle, 0.0)
    np.testing.assert_allclose(rec.elbow_rotation_angle, 0.0, atol=1e-7)
    # Facing north: the elbow starts below the shoulder and ends in front of it.
    np.testing.assert_allclose(rec.elbow_position[0], [0, 0, -arm.humerus_length], atol=1e-15)
    np.testing.assert_allclose(rec.elbow_position[-1], [0, arm.humerus_length, 0], atol=1e-15)
    np.testing.assert_allclose(rec.wrist_position[-1], [0, arm.humerus_length + arm.forearm_length, 0], atol=1e-15)
    np.testing.assert_allclose(rec.forearm.position[-1], [0, 0.30 + 0.75 * 0.27, 0], atol=1e-15)


def test_heading_turns_the_subject():
    rec = simulate_arm(ArmExtension(heading=np.pi / 2), ideal=True)
    # Facing west, the raised arm points west; pitch is unaffected by heading.
    np.testing.assert_allclose(rec.wrist_position[-1], [-0.57, 0, 0], atol=1e-15)
    ref = simulate_arm(ArmExtension(), ideal=True)
    np.testing.assert_allclose(joints.pitch(rec.humerus.q), joints.pitch(ref.humerus.q), atol=1e-7)


def test_linear_pitch_grows_linearly():
    motion = LinearPitch()
    rec = simulate_arm(motion, ideal=True)
    assert rec.t[-1] == pytest.approx(60.0 - 0.02)
    np.testing.assert_allclose(joints.pitch(rec.humerus.q), -60 * DEG + 2 * DEG * rec.t, atol=1e-12)
    np.testing.assert_allclose(rec.humerus.gyr, np.tile([0, 2 * DEG, 0], (len(rec), 1)), atol=1e-15)


def test_elbow_cycle_amplitude_and_definitions_agree():
    motion = ElbowFlexion(amplitude=100 * DEG, frequency=0.5, cycles=3, min_angle=10 * DEG)
    rec = simulate_arm(motion, rate=200.0, ideal=True)
    assert rec.elbow_angle.min() == pytest.approx(10 * DEG, abs=1e-9)
    assert rec.elbow_angle.max() == pytest.approx(110 * DEG, abs=1e-6)
    # Pure pitch motion: paper definition = relative rotation angle.
    np.testing.assert_allclose(rec.elbow_angle, rec.elbow_rotation_angle, atol=1e-7)
    # The humerus does not move.
    np.testing.assert_allclose(rec.humerus.gyr, 0.0, atol=0)
    # Peaks at the middle of each cycle.
    t_peak = rec.t[np.argmax(rec.elbow_angle)]
    assert (t_peak - motion.rest_before) % (1 / motion.frequency) == pytest.approx(1.0, abs=1e-9)


def test_linear_pitch_with_bent_elbow_definitions_agree():
    rec = simulate_arm(LinearPitch(elbow_flexion=40 * DEG, length=20.0), ideal=True)
    np.testing.assert_allclose(rec.elbow_angle, 40 * DEG, atol=1e-12)
    np.testing.assert_allclose(rec.elbow_rotation_angle, 40 * DEG, atol=1e-12)


# --------------------------------------------------------------------------- kinematics
@pytest.mark.parametrize(
    "motion",
    [RandomMotion(seed=3), RandomMotion(seed=11, heading=1.0), ArmExtension(), LinearPitch(), ElbowFlexion()],
    ids=["random3", "random11", "extension", "linear", "elbow"],
)
def test_angular_velocity_matches_numerical_derivative(motion):
    # Away from the elbow cycles' onset, where the angular acceleration steps.
    t = np.linspace(1.3, 9.7, 400)
    w = motion.angular_velocity(t)
    for s in SEGMENTS:
        num = body_rate_numerical(lambda tt, s=s: motion.orientations(tt)[s], t)
        np.testing.assert_allclose(w[s], num, atol=1e-9)


@pytest.mark.parametrize("motion", [RandomMotion(seed=5), ElbowFlexion(frequency=1.0), ArmExtension()])
def test_node_acceleration_is_second_derivative_of_position(motion):
    arm = ArmModel(humerus_sensor=0.4, forearm_sensor=0.9)
    t = np.linspace(1.3, 5.7, 200)
    h = 1e-3
    pos = {k: arm_kinematics(motion, t + k * h, arm).position for k in (-2, -1, 0, 1, 2)}
    acc = arm_kinematics(motion, t, arm).acceleration
    for s in SEGMENTS:
        p = {k: pos[k][s] for k in pos}
        num = (-p[2] + 16 * p[1] - 30 * p[0] + 16 * p[-1] - p[-2]) / (12 * h * h)
        np.testing.assert_allclose(acc[s], num, atol=1e-7)


def _rk4_integrate(q0, omega, dt):
    """Integrate q̇ = ½ q ⊗ (0, ω) with RK4 over steps of 2·dt: samples k, k+1, k+2 are start, mid, end."""

    def f(q, w):
        return 0.5 * qt.multiply(q, np.concatenate([[0.0], w]))

    h = 2 * dt
    q = q0.copy()
    out = [q]
    for k in range(0, len(omega) - 2, 2):
        w0, w1, w2 = omega[k], omega[k + 1], omega[k + 2]
        k1 = f(q, w0)
        k2 = f(q + 0.5 * h * k1, w1)
        k3 = f(q + 0.5 * h * k2, w1)
        k4 = f(q + h * k3, w2)
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = q / np.linalg.norm(q)
        out.append(q)
    return np.array(out)


def test_instant_gyro_integrates_back_to_truth():
    # gyr[k] is the angular rate at t_k; a 4th-order integrator at 1 kHz must recover the
    # true orientation to 1e-6 rad over 10 s, which bounds the rate error to ~1e-7 rad/s.
    rec = simulate_arm(RandomMotion(seed=7), duration=10.0, rate=1000.0, ideal=True)
    for node in rec.nodes.values():
        q_int = _rk4_integrate(node.q[0], node.gyr, rec.dt)
        err = qt.angle_between(q_int, node.q[::2][: len(q_int)])
        assert err.max() < 1e-6


def test_instant_gyro_zero_order_hold_at_50hz_is_not_exact():
    # Why the integration test above needs a high rate: the naive 50 Hz update drifts.
    rec = simulate_arm(RandomMotion(seed=7), duration=10.0, ideal=True)
    q = rec.forearm.q[0]
    errs = []
    for k in range(len(rec) - 1):
        q = qt.multiply(q, qt.from_rotvec(rec.forearm.gyr[k] * rec.dt))
        errs.append(qt.angle_between(q, rec.forearm.q[k + 1]))
    assert max(errs) > 1e-4


@pytest.mark.parametrize("mode", ["forward", "backward"])
def test_interval_gyro_integrates_exactly_at_50hz(mode):
    rec = simulate_arm(RandomMotion(seed=2), duration=10.0, ideal=True, gyro_sampling=mode)
    for node in rec.nodes.values():
        q = node.q[0]
        errs = []
        for k in range(len(rec) - 1):
            w = node.gyr[k] if mode == "forward" else node.gyr[k + 1]
            q = qt.multiply(q, qt.from_rotvec(w * rec.dt))
            errs.append(qt.angle_between(q, node.q[k + 1]))
        assert max(errs) < 1e-9
        # The interval rate is the instantaneous rate at the interval's midpoint, to O(dt²).
    inst = simulate_arm(RandomMotion(seed=2), duration=10.0, ideal=True)
    assert np.abs(rec.forearm.gyr - inst.forearm.gyr).max() < 0.05


def test_mounting_rotation_rotates_sensor_frame():
    mount = qt.from_euler("ZYX", np.array([0.4, -0.2, 1.1]))
    arm = ArmModel(forearm_mounting=tuple(mount))
    motion = RandomMotion(seed=4)
    rec = simulate_arm(motion, duration=5.0, arm=arm, ideal=True)
    ref = simulate_arm(motion, duration=5.0, ideal=True)
    f, f0 = rec.forearm, ref.forearm
    np.testing.assert_allclose(f.q, qt.multiply(f0.q, mount), atol=1e-15)
    # Same physical vectors, expressed in the rotated sensor frame.
    for a, b in ((f.gyr, f0.gyr), (f.acc, f0.acc), (f.mag, f0.mag)):
        np.testing.assert_allclose(qt.rotate(mount, a), b, atol=1e-12)
    np.testing.assert_allclose(qt.rotate(f.q, f.acc), qt.rotate(f0.q, f0.acc), atol=1e-12)
    np.testing.assert_allclose(rec.elbow_angle, ref.elbow_angle)


# --------------------------------------------------------------------------- IMU signals
@SETTINGS
@given(st.floats(0.0, 2.5), st.floats(0.0, 2.5), st.floats(-np.pi, np.pi), st.floats(-80.0, 80.0))
def test_static_accelerometer_and_magnetometer(phi, eps, heading, dip_deg):
    dip = dip_deg * DEG
    rec = simulate_arm(Static(phi, eps, heading, length=0.2), ideal=True, dip=dip, field_intensity=51.0)
    for node in rec.nodes.values():
        np.testing.assert_allclose(np.linalg.norm(node.acc, axis=1), STANDARD_GRAVITY, rtol=1e-14)
        # The specific force at rest points up.
        np.testing.assert_allclose(qt.rotate(node.q, node.acc), np.tile(STANDARD_GRAVITY * UP, (len(rec), 1)), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(node.mag, axis=1), 51.0, rtol=1e-14)
        np.testing.assert_allclose(_angle(node.acc, node.mag), np.pi / 2 + dip, atol=1e-12)
        assert dip_from_static(node.acc, node.mag) == pytest.approx(dip, abs=1e-12)
        np.testing.assert_allclose(node.gyr, 0.0)


def test_arm_extension_rest_reads_gravity_and_moving_does_not():
    motion = ArmExtension()
    rec = simulate_arm(motion, ideal=True)
    rest = rec.t < motion.rest_before
    moving = (rec.t > motion.rest_before + 0.2) & (rec.t < motion.rest_before + 0.8)
    for node in rec.nodes.values():
        np.testing.assert_allclose(node.acc[rest], np.tile([STANDARD_GRAVITY, 0, 0], (rest.sum(), 1)), atol=1e-12)
        assert np.all(np.abs(np.linalg.norm(node.acc[moving], axis=1) - STANDARD_GRAVITY) > 1e-3)
    assert rec.gravity_reference == pytest.approx([0, 0, STANDARD_GRAVITY])


def test_default_earth_field():
    rec = simulate_arm(Static(length=1.0), ideal=True)
    assert rec.field_intensity == 48.0 and rec.dip == pytest.approx(60 * DEG)
    np.testing.assert_allclose(rec.mag_reference, 48 * np.array([0, np.cos(60 * DEG), -np.sin(60 * DEG)]))
    # Hanging arm, sensor x up, z north: mag = (−48 sin 60°, 0, 48 cos 60°).
    np.testing.assert_allclose(rec.humerus.mag[0], [-48 * np.sin(60 * DEG), 0, 24.0], atol=1e-12)


# --------------------------------------------------------------------------- sensor models
def test_datasheet_values():
    assert L3GD20_GYRO.lsb[0] == pytest.approx(np.deg2rad(8.75e-3))
    assert L3GD20_GYRO.count_range == (-32768, 32767)
    assert L3GD20_GYRO.full_scale == pytest.approx(np.deg2rad(250))
    assert L3GD20_GYRO.noise_std(50.0) == pytest.approx(np.deg2rad(0.03 * 5))
    assert LSM303DLHC_ACC.lsb[0] == pytest.approx(1e-3 * STANDARD_GRAVITY)
    assert LSM303DLHC_ACC.count_range == (-2048, 2047)
    assert LSM303DLHC_ACC.noise_std(50.0) == pytest.approx(220e-6 * STANDARD_GRAVITY * 5)
    assert LSM303DLHC_MAG.lsb == pytest.approx((100 / 1100, 100 / 1100, 100 / 980))
    # Register limits reach past the nominal full scales.
    for spec in (L3GD20_GYRO, LSM303DLHC_ACC, LSM303DLHC_MAG):
        assert np.all(spec.saturation[1] >= spec.full_scale)


def test_quantisation_step_is_lsb_and_fast_motion_saturates():
    fast = ElbowFlexion(amplitude=120 * DEG, frequency=2.0, cycles=4)
    rec = simulate_arm(fast, seed=1)
    f = rec.forearm
    assert np.abs(f.gyr_true).max() > np.deg2rad(400)
    for kind, spec in (("gyr", L3GD20_GYRO), ("acc", LSM303DLHC_ACC), ("mag", LSM303DLHC_MAG)):
        values, counts = getattr(f, kind), getattr(f, f"{kind}_counts")
        assert counts.dtype == np.int16
        np.testing.assert_array_equal(values, counts * np.asarray(spec.lsb))
        steps = np.diff(np.unique(values[:, 0]))
        np.testing.assert_allclose(steps.min(), spec.lsb[0], rtol=1e-9)
    lo, hi = L3GD20_GYRO.count_range
    # The flexion axis (y) clamps at the register limits, both ways.
    assert f.gyr_counts[:, 1].max() == hi and f.gyr_counts[:, 1].min() == lo
    np.testing.assert_allclose(f.gyr[:, 1].max(), hi * L3GD20_GYRO.lsb[1])
    over = f.gyr_true[:, 1] > L3GD20_GYRO.saturation[1][1] + 0.1
    assert over.sum() > 10 and np.all(f.gyr_counts[over, 1] == hi)
    # The forearm's centripetal acceleration exceeds ±2 g as well.
    assert np.abs(f.acc_true).max() > 2.1 * STANDARD_GRAVITY
    assert np.abs(f.acc).max() <= 2048 * LSM303DLHC_ACC.lsb[0]
    assert f.acc_counts.max() == 2047 or f.acc_counts.min() == -2048


def test_ideal_mode_is_exact_and_unquantised():
    rec = simulate_arm(RandomMotion(seed=0), duration=4.0, ideal=True)
    for node in rec.nodes.values():
        for kind in ("gyr", "acc", "mag"):
            np.testing.assert_array_equal(getattr(node, kind), getattr(node, f"{kind}_true"))
            np.testing.assert_array_equal(getattr(node, f"{kind}_bias"), 0.0)
    # Ideal values are not on the LSB grid.
    frac = rec.humerus.gyr[:, 1] / L3GD20_GYRO.lsb[1]
    assert np.abs(frac - np.rint(frac)).max() > 0.1


@pytest.mark.parametrize("bandwidth", [None, 12.5])
def test_noise_std_matches_density(bandwidth):
    base = _unbiased(PAPER_PLATFORM)
    sensors = SensorSet(*(replace(s, bandwidth=bandwidth) for s in (base.gyr, base.acc, base.mag)))
    rate = 50.0
    rec = simulate_arm(Static(0.7, 0.4, length=120.0), rate=rate, sensors=sensors, seed=3)
    n = len(rec)
    for node in rec.nodes.values():
        for kind in ("gyr", "acc", "mag"):
            spec = getattr(sensors, kind)
            err = getattr(node, kind) - getattr(node, f"{kind}_true")
            # Rounding adds LSB²/12 of (nearly independent) variance to the white noise.
            expected = np.sqrt(spec.noise_std(rate) ** 2 + np.asarray(spec.lsb) ** 2 / 12)
            # std of a sample std ≈ σ/√(2n); allow 5 of those.
            np.testing.assert_allclose(err.std(axis=0), expected, rtol=5 / np.sqrt(2 * n))
            assert np.abs(err.mean(axis=0)).max() < 5 * expected.max() / np.sqrt(n)


def test_bias_constant_range_and_random_walk():
    gyr = replace(L3GD20_GYRO, noise_density=0.0, bias_range=np.deg2rad(0.3), bias_random_walk=np.deg2rad(0.01))
    sensors = SensorSet(gyr, LSM303DLHC_ACC, LSM303DLHC_MAG)
    biases0, increments = [], []
    for seed in range(40):
        rec = simulate_arm(Static(length=20.0), sensors=sensors, seed=seed)
        for node in rec.nodes.values():
            b = node.gyr_bias
            biases0.append(b[0])
            increments.append(np.diff(b, axis=0))
            # Without white noise the gyro reads its bias, quantised.
            np.testing.assert_allclose(node.gyr, b, atol=L3GD20_GYRO.lsb[0] / 2 + 1e-15)
    biases0 = np.array(biases0)
    assert np.abs(biases0).max() <= gyr.bias_range
    assert biases0.std() == pytest.approx(gyr.bias_range / np.sqrt(3), rel=0.2)  # uniform on ±range
    inc = np.concatenate(increments)
    assert inc.std() == pytest.approx(gyr.bias_random_walk * np.sqrt(1 / 50.0), rel=0.03)


def test_seeded_reproducibility():
    motion = RandomMotion(seed=9)
    a = simulate_arm(motion, duration=6.0, seed=5)
    b = simulate_arm(motion, duration=6.0, seed=5)
    c = simulate_arm(motion, duration=6.0, seed=6)
    for s in SEGMENTS:
        for kind in ("gyr", "acc", "mag", "gyr_counts"):
            np.testing.assert_array_equal(getattr(a[s], kind), getattr(b[s], kind))
            assert not np.array_equal(getattr(a[s], kind), getattr(c[s], kind))
    # The two nodes draw independent noise.
    assert not np.array_equal(a.humerus.gyr - a.humerus.gyr_true, a.forearm.gyr - a.forearm.gyr_true)
    # The motion itself is fixed by its own seed, independent of the noise seed.
    np.testing.assert_array_equal(a.forearm.q, c.forearm.q)
    assert not np.array_equal(RandomMotion(seed=10).orientations(a.t)["humerus"], a.humerus.q)
    np.testing.assert_array_equal(
        simulate_arm(motion, duration=2.0, ideal=True, seed=1).forearm.acc,
        simulate_arm(motion, duration=2.0, ideal=True, seed=2).forearm.acc,
    )


def test_per_node_sensor_sets():
    quiet = PAPER_PLATFORM.noiseless()
    rec = simulate_arm(Static(length=2.0), sensors={"humerus": quiet, "forearm": PAPER_PLATFORM})
    h = rec.humerus
    assert np.abs(h.gyr - h.gyr_true).max() <= L3GD20_GYRO.lsb[0] / 2 + 1e-15
    assert np.abs(rec.forearm.gyr - rec.forearm.gyr_true).max() > 10 * L3GD20_GYRO.lsb[0]


def test_recording_layout():
    rec = simulate_arm(ArmExtension(), duration=3.0)
    n = 150
    assert rec.samples_per_packet == 6 and rec.rate == 50.0 and rec.dt == pytest.approx(0.02)
    np.testing.assert_allclose(rec.t, np.arange(n) / 50.0)
    assert set(rec.nodes) == set(SEGMENTS) and rec["humerus"] is rec.humerus
    for node in rec.nodes.values():
        for kind in ("gyr", "acc", "mag", "gyr_true", "position", "gyr_bias"):
            assert getattr(node, kind).shape == (n, 3)
        assert node.q.shape == (n, 4) and node.q_segment.shape == (n, 4)
        np.testing.assert_allclose(np.linalg.norm(node.q, axis=1), 1.0, atol=1e-15)
    assert rec.elbow_angle.shape == (n,)
    assert set(rec.orientations) == set(SEGMENTS)
    with pytest.raises(KeyError):
        rec["wrist"]


def test_bad_arguments_raise_value_error_naming_parameter():
    m = Static(length=1.0)
    with pytest.raises(ValueError, match="duration"):
        simulate_arm(m, duration=-1.0)
    with pytest.raises(ValueError, match="rate"):
        simulate_arm(m, rate=0.0)
    with pytest.raises(ValueError, match="seed"):
        simulate_arm(m, seed=-3)
    with pytest.raises(ValueError, match="gyro_sampling"):
        simulate_arm(m, gyro_sampling="mean")
    with pytest.raises(ValueError, match="motion"):
        simulate_arm(lambda t: t)
    with pytest.raises(ValueError, match="sensors"):
        simulate_arm(m, sensors={"humerus": PAPER_PLATFORM})
    with pytest.raises(ValueError, match="dip"):
        simulate_arm(m, dip=2.0)
    with pytest.raises(ValueError, match="humerus_length"):
        ArmModel(humerus_length=0.0)
    with pytest.raises(ValueError, match="forearm_sensor"):
        ArmModel(forearm_sensor=1.5)
    with pytest.raises(ValueError, match="humerus_mounting"):
        ArmModel(humerus_mounting=(1.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="movement_time"):
        ArmExtension(movement_time=0.0)
    with pytest.raises(ValueError, match="frequency"):
        ElbowFlexion(frequency=-1.0)
    with pytest.raises(ValueError, match="bits"):
        SensorSpec("x", "u", (1.0, 1.0, 1.0), bits=20, full_scale=1.0, noise_density=0.0)
    with pytest.raises(ValueError, match="t must"):
        ArmExtension().orientations(np.zeros((2, 2)))


def test_sensor_distances_in_metres():
    arm = ArmModel.with_sensor_distances(0.12, 0.2, forearm_length=0.25)
    assert arm.sensor_distance("humerus") == pytest.approx(0.12)
    assert arm.sensor_distance("forearm") == pytest.approx(0.2)
    assert arm.forearm_sensor == pytest.approx(0.8)
    rec = simulate_arm(Static(length=0.1), arm=arm, ideal=True)
    np.testing.assert_allclose(rec.humerus.position[0], [0, 0, -0.12], atol=1e-15)
    np.testing.assert_allclose(rec.forearm.position[0], [0, 0, -0.50], atol=1e-15)  # elbow 0.30 m + 0.20 m
