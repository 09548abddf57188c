"""Mutation review (session 6) of bridge+fill's C2 tangents (wsnmocap.hybrid.bridge.c2_knot_rates, fill_gap's switch).

test_bridge.py checks the C2 rates on a rotation about a fixed axis, where every knot's body frame carries a
neighbour's rate unchanged and the first two spacings are equal: a frame carried the wrong way (or not at all),
or a spacing taken from the wrong side, left it green. Here the reference is independent: carried into the
earth frame, the spline's equations are those of a Euclidean clamped cubic spline through the points
``P_{i+1} = P_i + R_i·log(E_i⁻¹E_{i+1})`` (the chord's axis is the same in both knots' frames), which
scipy's CubicSpline solves; its derivative at each knot, rotated back into the knot's body frame, is the rate.
Quaternions Hamilton, scalar first, rotating body vectors into the earth frame; rad/s, s.
"""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from wsnmocap import quaternion as qt
from wsnmocap.hybrid.bridge import c2_knot_rates, fill_gap


def _precessing(t):
    """A spin of 6 rad/s about body x whose axis turns about earth z at 3 rad/s: the body rate turns in the body."""
    a = qt.from_rotvec(np.outer(3.0 * t, [0.0, 0.0, 1.0]))
    b = qt.from_rotvec(np.outer(6.0 * t, [1.0, 0.0, 0.0]))
    rate = qt.rotate(qt.conjugate(b), np.tile([0.0, 0.0, 3.0], (len(t), 1))) + [6.0, 0.0, 0.0]
    return qt.multiply(a, b), rate


def _scipy_c2_rates(knots, t, rate_first, rate_last):
    rot = qt.to_matrix(knots)
    chords = [rot[i] @ qt.as_rotvec(qt.multiply(qt.conjugate(knots[i]), knots[i + 1])) for i in range(len(t) - 1)]
    points = np.vstack([np.zeros(3), np.cumsum(chords, axis=0)])
    spline = CubicSpline(t, points, bc_type=((1, rot[0] @ rate_first), (1, rot[-1] @ rate_last)))
    world = spline(t, 1)
    return np.einsum("nji,nj->ni", rot, world)  # R_iᵀ · world rate


@pytest.mark.parametrize("t", [
    np.array([0.0, 0.12, 0.36, 0.48, 0.84, 0.96]),  # every spacing differs from its neighbour somewhere
    np.array([0.0, 0.24, 0.36, 0.72, 0.84]),
    np.array([0.0, 0.12, 0.48]),  # one inner knot
])
def test_c2_rates_are_the_earth_frame_clamped_spline_of_the_chords(t):
    """Mutations killed: the neighbour's frame carried by the inverse rotation, or not at all (identity); the
    clamped end rates or a neighbour's term divided by the spacing on the other side."""
    knots, rate = _precessing(t)
    got = np.array(c2_knot_rates(knots, t, rate[0], rate[-1]))
    want = _scipy_c2_rates(knots, t, rate[0], rate[-1])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got[[0, -1]], rate[[0, -1]])  # clamped
    # The reference is not trivially the truth nor the mean of the chord rates: the test can tell them apart.
    assert np.abs(want[1:-1] - rate[1:-1]).max() > 1e-3


def _cubic_axis_motion(t):
    axis = np.array([0.36, -0.48, 0.8])
    theta = 2.0 * t**3 - 3.0 * t**2 + 4.0 * t
    rate = 6.0 * t**2 - 6.0 * t + 4.0
    return qt.from_rotvec(theta[:, None] * axis), rate[:, None] * axis


def test_a_fast_gap_with_a_single_recovered_end_takes_the_c2_tangent():
    """Ten lost packets, only the end of the fourth recovered (three knots): above c2_speed the fill is the C2
    spline, which reproduces a cubic rotation angle about a fixed axis exactly (the mean of the chord rates does
    not). Mutation killed: the switch wanting more than three known ends."""
    P, DT, lost = 6, 0.02, 10
    t = np.arange(lost * P + 1) * DT
    q, rate = _cubic_axis_motion(t)
    ends = q[::P].copy()
    keep = np.zeros(lost + 1, dtype=bool)
    keep[[0, 4, lost]] = True
    ends[~keep] = np.nan
    c2 = fill_gap(ends, rate[0], rate[-1], P, DT, c2_speed=1.0)
    assert np.degrees(qt.angle_between(c2, q[1:])).max() < 1e-6
    default = fill_gap(ends, rate[0], rate[-1], P, DT, c2_speed=None)
    assert np.degrees(qt.angle_between(default, q[1:])).max() > 0.1
