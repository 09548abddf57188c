"""``gated``'s cheaper steps (issue 15, session 9): each equals the exact computation it replaces, to rounding.

* ``arcsin_series_s``: arcsin by its series below 1/16 (shared, :mod:`wsnmocap.quaternion.kernels`);
* ``_tilt_angle``: the angle between a unit vector and z by that series of |v × z| instead of atan2;
* ``_angle``: atan2 by its series (to t^13) below a ratio of 1/16;
* ``_dip_offset``: dip − δ_ref from the difference's sine instead of libm's arcsin of the dip;
* ``_move_dip_reference``: the reference's sine, cosine and capped |tan| carried through its small steps
  (a turn by the step) instead of computed by libm, afresh every 64th step;
* ``_apply_turns``: the normalisation of a product of unit factors without square root or division.
Angles rad; quaternions scalar first, sensor→ENU.
"""

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import carry as C
from wsnmocap.hybrid import gated_kernel as G
from wsnmocap.quaternion.kernels import ARCSIN_SERIES_Y, arcsin_series_s


def _ulps(got, want):
    return abs(got - want) / np.spacing(abs(want)) if want != 0.0 else abs(got) / np.spacing(1e-300)


def test_arcsin_series_is_libms_arcsin_to_rounding_below_its_cut():
    rng = np.random.default_rng(1)
    y = np.concatenate([rng.uniform(-ARCSIN_SERIES_Y, ARCSIN_SERIES_Y, 20000),
                        rng.choice([-1, 1], 2000) * 10.0 ** rng.uniform(-12, np.log10(ARCSIN_SERIES_Y), 2000),
                        [ARCSIN_SERIES_Y, -ARCSIN_SERIES_Y, 0.0]])
    worst = max(_ulps(arcsin_series_s(v, v * v), np.arcsin(v)) for v in y)
    assert worst <= 2.0, worst  # the Horner sum's own rounding: 1 unit in 2 of 5 cases, 2 in 1 of 700


def test_tilt_angle_is_atan2_of_the_unit_vector_to_rounding():
    """Random unit vectors near z (the series) and anywhere (atan2 beyond the cut, bit for bit)."""
    rng = np.random.default_rng(2)
    series = 0
    for k in range(20000):
        v = rng.normal(size=3)
        if k % 2:
            v = np.array([0.0, 0.0, 1.0]) + 10.0 ** rng.uniform(-9, -1) * rng.normal(size=3)
        v /= np.linalg.norm(v)
        sn2 = v[0] * v[0] + v[1] * v[1]
        sn = np.sqrt(sn2)
        got, want = G._tilt_angle(sn, sn2, v[2]), np.arctan2(sn, v[2])
        if v[2] > 0.0 and sn2 <= ARCSIN_SERIES_Y ** 2:
            series += 1
            # |v| = 1 only to rounding: asin(|v|·sin θ) - θ ≈ (|v| - 1)·tan θ, a few units in the last place.
            assert abs(got - want) <= 4.0 * np.spacing(want) + 1e-300, (v, got, want)
        else:
            assert got == G._angle(sn, v[2])
            assert abs(got - want) <= 2.0 * np.spacing(want), (v, got, want)
    assert series > 8000


def test_angle_series_is_atan2_to_rounding():
    rng = np.random.default_rng(3)
    for _ in range(20000):
        x = rng.uniform(0.1, 50.0)
        y = x * rng.uniform(-1.0, 1.0) * G._ATAN_SERIES_RATIO * rng.choice([1e-9, 1e-3, 0.5, 1.0])
        assert _ulps(G._angle(y, x), np.arctan2(y, x)) <= 1.0, (y, x)


def dip_offset_and_arcsine_difference(ref, dip):
    """``_dip_offset`` of a dip against a fresh carry whose reference is ``ref`` (rad), the exact arcsine
    difference it stands for, the carry after the call and the dip's cosine (as ``_dip_sin_cos`` gives it)."""
    sd = np.sin(dip)
    cd = np.sqrt(max(0.0, 1.0 - sd * sd))
    carry = np.zeros(C.CARRY_SIZE)
    carry[C.C_DREF] = ref
    return G._dip_offset(carry, sd, cd), np.arcsin(sd) - ref, carry, cd


def test_dip_offset_is_the_arcsine_difference_to_rounding():
    rng = np.random.default_rng(4)
    near = 0
    for _ in range(20000):
        ref = rng.uniform(-1.5, 1.5)
        dip = np.clip(ref + rng.normal(0.0, rng.choice([1e-9, 1e-4, 0.01, 0.05, 0.5, 2.0])), -np.pi / 2, np.pi / 2)
        got, want, carry, cd = dip_offset_and_arcsine_difference(ref, dip)
        sd = np.sin(dip)
        # Both carry the rounding of sd, magnified by 1/cos(dip) near a vertical field.
        assert abs(got - want) <= 4e-16 / max(cd, 1e-3) + 1e-12 * abs(want), (sd, ref, got, want)
        near += abs(want) < 0.06
        # The reference's sine and cosine were computed (by libm) at the first need and kept.
        assert (carry[C.C_DSIN], carry[C.C_DCOS]) == (np.sin(ref), np.cos(ref))
    assert near > 8000  # the series, not arcsin, decided most cases


def test_the_carried_sine_cosine_and_tangent_follow_the_moving_reference():
    """10,000 small reference steps: sin, cos and min(5, |tan|) of δ_ref to 1e-14, libm's exactly every 64th."""
    rng = np.random.default_rng(5)
    carry = np.zeros(C.CARRY_SIZE)
    G._set_dip_reference(carry, 1.0, np.sin(1.0), np.cos(1.0), 0.0)
    worst = 0.0
    for k in range(1, 10001):
        delta = rng.normal(0.0, 3e-4) if k % 1000 else 0.3  # now and then a step beyond the series (refreshed)
        G._move_dip_reference(carry, delta)
        d = carry[C.C_DREF]
        worst = max(worst, abs(carry[C.C_DSIN] - np.sin(d)), abs(carry[C.C_DCOS] - np.cos(d)),
                    abs(carry[C.C_TREF] - min(5.0, abs(np.tan(d)))) / 5.0)
        if carry[C.C_DTURNS] == 0.0:
            assert (carry[C.C_DSIN], carry[C.C_DCOS]) == (np.sin(d), np.cos(d))
        assert carry[C.C_DTURNS] < 64
    assert worst < 1e-14, worst


def test_the_kept_tangent_is_capped_without_dividing_by_a_zero_cosine():
    """|sin/cos| capped at 5: exactly the one division, and libm's tan to the division's rounding (sin/cos and tan
    are each correctly rounded to about an ulp, so their quotient and tan may differ in the last place: seen on a
    new machine of this workplace, 0.3093362496096232 against tan's 0.30933624960962325)."""
    for dip in (np.pi / 2, -np.pi / 2, 1.4, 1.3734, -1.3734, 1.35, 0.3, 0.0):  # tan 1.3734 = 4.99998
        carry = np.zeros(C.CARRY_SIZE)
        sr, cr = np.sin(dip), 0.0 if abs(dip) == np.pi / 2 else np.cos(dip)
        G._set_dip_reference(carry, dip, sr, cr, 0.0)
        if abs(dip) == np.pi / 2:
            assert carry[C.C_TREF] == 5.0
            continue
        assert carry[C.C_TREF] == min(5.0, abs(sr / cr))
        assert carry[C.C_TREF] == pytest.approx(min(5.0, abs(np.tan(dip))), rel=4.5e-16, abs=0.0)


def test_turns_are_applied_with_a_normalisation_to_rounding():
    """The product of the turns and q, normalised without a root near |·| = 1 and exactly beyond."""
    rng = np.random.default_rng(6)
    for k in range(5000):
        q = qt.from_rotvec(rng.normal(0.0, 1.5, 3))
        if k % 5 == 0:
            q = q * rng.uniform(0.5, 2.0)  # a state off the unit sphere takes the exact normalisation
        tilt, heading = rng.normal(0.0, 0.05), rng.normal(0.0, 0.1)
        ang = rng.uniform(0.0, 2.0 * np.pi)
        u = np.array([np.cos(ang), np.sin(ang), 0.0])
        st, ct = G._sin_cos(0.5 * tilt)
        state = np.zeros(16)
        state[:4] = q
        carry = np.zeros(C.CARRY_SIZE)
        carry[C.C_ABAR:C.C_ABAR + 3] = (0.0, 0.0, 1.0)
        G._apply_turns(state, carry, u[0], u[1], st, ct, heading)
        p = qt.multiply(qt.from_rotvec([0.0, 0.0, heading]), qt.from_rotvec(tilt * u))
        want = qt.multiply(p, q / np.linalg.norm(q))
        np.testing.assert_allclose(state[:4], want, rtol=0, atol=2e-15)
        assert abs(np.linalg.norm(state[:4]) - 1.0) <= 1e-15
