"""Tests for wsnmocap.joints: relative orientation and elbow-angle definitions."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from wsnmocap import joints
from wsnmocap import quaternion as qt
from wsnmocap.simulation import planar_arm_orientations

SETTINGS = settings(max_examples=100, deadline=None)


def random_quats(seed, n):
    return Rotation.random(n, random_state=seed).as_quat(scalar_first=True)


def test_relative_orientation_known_answer():
    qp = qt.from_euler("ZYX", np.array([0.3, 0.0, 0.0]))
    qc = qt.from_euler("ZYX", np.array([0.3, 0.4, 0.0]))
    r = joints.relative_orientation(qp, qc)
    # Parent yaw 0.3 then the child pitched by 0.4 about the parent's y axis.
    np.testing.assert_allclose(qt.canonical(r), qt.from_euler("ZYX", np.array([0.0, 0.4, 0.0])), atol=1e-15)
    np.testing.assert_allclose(joints.relative_orientation(qt.identity(), qc), qc)


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_relative_orientation_matches_scipy_and_maps_child_to_parent_frame(seed):
    qp, qc = random_quats(seed, 2)
    r = joints.relative_orientation(qp, qc)
    expected = (Rotation.from_quat(qp, scalar_first=True).inv() * Rotation.from_quat(qc, scalar_first=True))
    assert qt.angle_between(r, expected.as_quat(scalar_first=True)) < 1e-12
    v_child = np.array([0.2, -0.7, 0.4])
    # Child vector → earth via q_c equals child → parent via r then parent → earth via q_p.
    np.testing.assert_allclose(qt.rotate(qp, qt.rotate(r, v_child)), qt.rotate(qc, v_child), atol=1e-14)


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_relative_rotation_angle_is_frame_invariant_and_matches_scipy(seed):
    qp, qc, g = random_quats(seed, 3)
    angle = joints.relative_rotation_angle(qp, qc)
    expected = (Rotation.from_quat(qp, scalar_first=True).inv() * Rotation.from_quat(qc, scalar_first=True)).magnitude()
    assert angle == pytest.approx(expected, abs=1e-12)
    # A change of earth frame g (applied to both) leaves the joint unchanged.
    assert joints.relative_rotation_angle(qt.multiply(g, qp), qt.multiply(g, qc)) == pytest.approx(angle, abs=1e-12)
    assert joints.relative_rotation_angle(qp, qp) == pytest.approx(0.0, abs=1e-7)


@SETTINGS
@given(
    st.floats(-np.pi, np.pi),
    st.floats(-1.5, 1.5),
    st.floats(-np.pi, np.pi),
)
def test_pitch_is_middle_zyx_angle(yaw, pitch, roll):
    q = qt.from_euler("ZYX", np.array([yaw, pitch, roll]))
    assert joints.pitch(q) == pytest.approx(pitch, abs=1e-9)


def test_pitch_sign_x_axis_below_horizon_is_positive():
    # Rotating about +y (ENU north) by +θ tips the sensor x axis (east) downwards.
    q = qt.from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.5)
    assert qt.rotate(q, np.array([1.0, 0.0, 0.0]))[2] < 0
    assert joints.pitch(q) == pytest.approx(0.5)


def test_pitch_is_elevation_of_distal_end_in_simulator_frames():
    # Simulator segments point x proximally: pitch = elevation of the distal end (−x).
    phi = np.linspace(0.0, np.pi, 13)
    q = planar_arm_orientations(phi, np.zeros_like(phi))["humerus"]
    distal = qt.rotate(q, np.tile([-1.0, 0.0, 0.0], (len(phi), 1)))
    np.testing.assert_allclose(joints.pitch(q), np.arcsin(distal[:, 2]), atol=1e-7)
    np.testing.assert_allclose(joints.pitch(q), phi - np.pi / 2, atol=1e-7)


@SETTINGS
@given(st.floats(0.0, np.pi / 2), st.floats(-1.2, 1.2), st.floats(-np.pi, np.pi))
def test_pitch_difference_equals_relative_angle_for_pure_pitch(phi, eps, heading):
    # Keep both segments strictly between the pitch singularities.
    phi = min(phi, np.pi / 2 - 1e-3)
    eps = float(np.clip(eps, -phi + 1e-3, np.pi - 1e-3 - phi))
    q = planar_arm_orientations(np.array([phi]), np.array([eps]), heading)
    diff = joints.pitch_difference_angle(q["humerus"], q["forearm"])[0]
    assert diff == pytest.approx(eps, abs=1e-6)
    assert joints.relative_rotation_angle(q["humerus"], q["forearm"])[0] == pytest.approx(abs(eps), abs=1e-9)


def test_pitch_difference_differs_from_relative_angle_off_plane():
    # A twist of the forearm about its own long axis changes the rotation angle, not the pitch.
    qh = planar_arm_orientations(np.array([0.5]), np.array([0.0]))["humerus"]
    qf = qt.multiply(qh, qt.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.array([0.7])))
    assert joints.pitch_difference_angle(qh, qf)[0] == pytest.approx(0.0, abs=1e-12)
    assert joints.relative_rotation_angle(qh, qf)[0] == pytest.approx(0.7, abs=1e-12)


@SETTINGS
@given(st.integers(0, 2**32 - 1), st.sampled_from(["ZXY", "XYZ", "ZYZ", "zyx"]))
def test_euler_decomposition_matches_scipy(seed, seq):
    qp, qc = random_quats(seed, 2)
    angles = joints.euler_decomposition(qp, qc, seq)
    rel = Rotation.from_quat(qp, scalar_first=True).inv() * Rotation.from_quat(qc, scalar_first=True)
    rebuilt = qt.from_euler(seq, angles)
    assert qt.angle_between(rebuilt, rel.as_quat(scalar_first=True)) < 1e-9


def test_joint_dataclass_and_elbow():
    assert (joints.ELBOW.name, joints.ELBOW.parent, joints.ELBOW.child) == ("elbow", "humerus", "forearm")
    phi = np.linspace(0.1, 0.5, 5)
    eps = np.linspace(0.0, 1.0, 5)
    q = planar_arm_orientations(phi, eps)
    np.testing.assert_allclose(joints.ELBOW.pitch_difference_angle(q), eps, atol=1e-9)
    np.testing.assert_allclose(joints.ELBOW.relative_rotation_angle(q), eps, atol=1e-9)
    np.testing.assert_allclose(
        joints.ELBOW.relative_orientation(q), joints.relative_orientation(q["humerus"], q["forearm"])
    )
    np.testing.assert_allclose(joints.ELBOW.euler_decomposition(q, "ZXY")[:, 2], eps, atol=1e-9)
    with pytest.raises(ValueError, match="forearm"):
        joints.ELBOW.pitch_difference_angle({"humerus": q["humerus"]})


def test_bad_input_names_parameter():
    with pytest.raises(ValueError, match="q_parent"):
        joints.relative_orientation(np.zeros((3, 3)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="q_child"):
        joints.pitch_difference_angle(qt.identity(3), np.zeros(5))
    with pytest.raises(ValueError, match="q_parent and q_child"):
        joints.relative_rotation_angle(qt.identity(3), qt.identity(4))


def _near_gimbal_lock(seed, n):
    """Quaternions with pitch within ~1e-6 rad (and some exactly at) ±π/2, any yaw and roll."""
    rng = np.random.default_rng(seed)
    off = np.where(rng.random(n) < 0.2, 0.0, rng.normal(size=n) * 10.0 ** rng.uniform(-12, -6, n))
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    eul = np.column_stack([rng.uniform(-np.pi, np.pi, n), sign * (np.pi / 2 - np.abs(off)), rng.uniform(-np.pi, np.pi, n)])
    return qt.from_euler("ZYX", eul)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pitch_rows_kernel_equals_pitch(seed):
    q = np.vstack([random_quats(seed, 5000), _near_gimbal_lock(seed, 2000), -random_quats(seed + 10, 500),
                   [[1.0, 0, 0, 0], [np.sqrt(0.5), 0, np.sqrt(0.5), 0], [np.sqrt(0.5), 0, -np.sqrt(0.5), 0]]])
    out = np.full(len(q), -7.0)
    joints.pitch_rows(q, out)
    np.testing.assert_allclose(out, joints.pitch(q), rtol=0, atol=1e-15)
    assert all(abs(joints.pitch_s(*row) - p) <= 1e-15 for row, p in zip(q[:50], out[:50]))
    # A view as output (the receiver writes into its window) and a non-finite row.
    buf = np.full(12, -7.0)
    bad = q[:10].copy()
    bad[3] = np.nan
    joints.pitch_rows(bad, buf[1:11])
    assert buf[0] == -7.0 and buf[11] == -7.0 and np.isnan(buf[4])
    np.testing.assert_allclose(np.delete(buf[1:11], 3), np.delete(joints.pitch(bad), 3), rtol=0, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_relative_rotation_angle_rows_kernel_equals_numpy(seed):
    qp = np.vstack([random_quats(seed, 4000), _near_gimbal_lock(seed, 1000)])
    qc = np.vstack([random_quats(seed + 100, 4000), _near_gimbal_lock(seed + 100, 1000)])
    # Nearly equal, equal and opposite-sign (same rotation) pairs, where the angle is tiny.
    qc[:300] = qt.normalize(qp[:300] + 1e-9 * np.random.default_rng(seed).normal(size=(300, 4)))
    qc[300:400] = qp[300:400]
    qc[400:500] = -qp[400:500]
    out = np.empty(len(qp))
    joints.relative_rotation_angle_rows(qp, qc, out)
    np.testing.assert_allclose(out, joints.relative_rotation_angle(qp, qc), rtol=0, atol=1e-15)
    assert np.all(out[300:500] < 1e-15)
    assert abs(joints.relative_angle_s(*qp[7], *qc[7]) - out[7]) <= 1e-15


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_fast_kernels_property(seed):
    qp, qc = random_quats(seed, 8), random_quats(seed ^ 1, 8)
    p, a = np.empty(8), np.empty(8)
    joints.pitch_rows(qc, p)
    joints.relative_rotation_angle_rows(qp, qc, a)
    np.testing.assert_allclose(p, joints.pitch(qc), rtol=0, atol=1e-15)
    np.testing.assert_allclose(a, joints.relative_rotation_angle(qp, qc), rtol=0, atol=1e-15)
