"""Earth frames and reference vectors: known answers and invariants."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation as R

from wsnmocap import frames
from wsnmocap import quaternion as qt


def test_frame_axes_known_answers():
    east, north, up = np.eye(3)
    for name, expect in {
        "NED": (north, east, -up),
        "NWU": (north, -east, up),
        "ENU": (east, north, up),
    }.items():
        r = frames.frame_rotation("ENU", name)
        # Components in the new frame of the ENU basis vectors.
        comps = qt.rotate(np.tile(r, (3, 1)), np.eye(3))
        # The frame's own x axis is, in ENU, expect[0]: so ENU vector expect[0] maps to e_x.
        for axis, enu_vec in enumerate(expect):
            np.testing.assert_allclose(qt.rotate(r, enu_vec), np.eye(3)[axis], atol=1e-15)
        assert comps.shape == (3, 3)


@pytest.mark.parametrize("src,dst", [("ENU", "NED"), ("NED", "NWU"), ("NWU", "ENU"), ("ned", "enu")])
def test_convert_round_trip_and_vectors(src, dst):
    q = R.random(20, random_state=2).as_quat(scalar_first=True)
    back = frames.convert(frames.convert(q, src, dst), dst, src)
    assert np.all(qt.angle_between(back, q) < 1e-12)
    # A sensor vector mapped into src then re-expressed in dst equals mapping with the converted q.
    v = np.random.default_rng(0).normal(size=(20, 3))
    in_src = qt.rotate(q, v)
    r = frames.frame_rotation(src, dst)
    np.testing.assert_allclose(qt.rotate(frames.convert(q, src, dst), v), qt.rotate(np.tile(r, (20, 1)), in_src), atol=1e-12)


def test_gravity_reference_points_up():
    np.testing.assert_allclose(frames.gravity_reference("ENU"), [0, 0, 1])
    np.testing.assert_allclose(frames.gravity_reference("NED", g=9.8), [0, 0, -9.8])
    np.testing.assert_allclose(frames.gravity_reference("NWU"), [0, 0, 1])


def test_magnetic_reference_dip():
    dip = np.radians(60.0)
    m = frames.magnetic_reference(dip, "ENU", 50.0)
    np.testing.assert_allclose(m, [0.0, 25.0, -50 * np.sin(dip)], atol=1e-12)
    np.testing.assert_allclose(frames.magnetic_reference(dip, "NED", 1.0), [0.5, 0.0, np.sin(dip)], atol=1e-12)
    with pytest.raises(ValueError, match="dip"):
        frames.magnetic_reference(2.0)


def test_dip_and_reference_from_static_stretch_any_orientation():
    dip = np.radians(-35.0)
    q = R.random(random_state=9).as_quat(scalar_first=True)
    rng = np.random.default_rng(4)
    acc = qt.rotate(qt.conjugate(q), frames.gravity_reference(g=9.81)) + rng.normal(0, 0.01, (500, 3))
    mag = qt.rotate(qt.conjugate(q), frames.magnetic_reference(dip, magnitude=48.0)) + rng.normal(0, 0.2, (500, 3))
    assert frames.dip_from_static(acc, mag) == pytest.approx(dip, abs=2e-3)
    ref = frames.magnetic_reference_from_static(acc, mag, "NED")
    assert np.linalg.norm(ref) == pytest.approx(48.0, rel=1e-3)
    assert ref[1] == pytest.approx(0.0, abs=1e-12)


def test_bad_frames_and_static_data_are_named():
    with pytest.raises(ValueError, match="unknown earth frame 'XYZ'"):
        frames.check_frame("XYZ")
    with pytest.raises(ValueError, match="same shape"):
        frames.dip_from_static(np.ones((3, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="no finite"):
        frames.dip_from_static(np.full((3, 3), np.nan), np.ones((3, 3)))
