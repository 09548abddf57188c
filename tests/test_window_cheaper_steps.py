"""The window's cheaper steps (issue 15): each equals the exact computation it replaces, to rounding or to a bound.

* ``exp_s``: the exponential map by series in θ² below 0.2 rad, libm's ``from_rotvec_s`` beyond;
* ``_dip_deviation``: |asin(sd) − dip_ref| from the difference's sine near the reference;
* ``_north``: cos and sin of the dip reference, kept until it changes;
* ``renormalize_s``: a product of unit quaternions renormalised by one Newton step instead of a square root;
* ``_solve``: the second Gauss–Newton step only after a first of more than 1e-3 rad (1e-4 before session 10;
  BROAD post-gap unchanged to 1e-5°, docs/evaluation.md), checked sample by
  sample against the restart and two steps from the same sums (bit for bit where both steps are taken).
"""

import numpy as np

from wsnmocap import frames
from wsnmocap import quaternion as qt
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.hybrid import window as W
from wsnmocap.quaternion import from_rotvec_s, mul_s
from wsnmocap.quaternion.kernels import RENORM_EPS, normalize_s, renormalize_s

from rotation_scenes import smooth_turn  # tests/rotation_scenes.py

DT = 0.02
DIP = np.radians(60.0)


def test_exp_s_is_the_exponential_map_to_rounding():
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(20000):
        r = rng.normal(size=3)
        r *= 10.0 ** rng.uniform(-14, np.log10(0.5)) / np.linalg.norm(r)
        got, want = np.array(W.exp_s(*r)), np.array(from_rotvec_s(*r))
        worst = max(worst, np.abs(got - want).max())
        if np.linalg.norm(r) >= 0.2:  # beyond the series' cut: libm's map itself
            assert np.array_equal(got, want)
    assert worst < 4e-16, worst  # (the series through h⁸ is exact to rounding at the cut)


def test_renormalize_s_is_the_normalisation_to_rounding_and_exact_beyond_its_range():
    rng = np.random.default_rng(7)
    q = qt.from_rotvec(rng.normal(0.0, 1.5, (3000, 3)))
    worst = 0.0
    for k in range(len(q) - 1):
        p = mul_s(*q[k], *q[k + 1])  # a product of unit quaternions: unit up to rounding
        got, want = np.array(renormalize_s(*p)), np.array(normalize_s(*p))
        worst = max(worst, np.abs(got - want).max())
    assert worst <= 2.3e-16, worst
    # Chained, as q_base is: the norm stays 1 to rounding over many steps instead of drifting.
    c = (1.0, 0.0, 0.0, 0.0)
    for k in range(len(q)):
        c = renormalize_s(*mul_s(*c, *q[k]))
    assert abs(np.dot(c, c) - 1.0) < 1e-15
    # Far from unit (|n² − 1| >= RENORM_EPS) it is normalize_s itself, and a zero quaternion gives NaNs.
    for scale in (1.0 + 2 * RENORM_EPS, 0.5, 3.0, 1e-30):
        p = tuple(scale * x for x in q[0])
        assert renormalize_s(*p) == normalize_s(*p)
    assert np.all(np.isnan(renormalize_s(0.0, 0.0, 0.0, 0.0)))


def test_dip_deviation_is_the_arcsine_difference_to_rounding():
    rng = np.random.default_rng(6)
    near = 0
    for _ in range(20000):
        ref = rng.uniform(-1.5, 1.5)
        dip = ref + rng.normal(0.0, rng.choice([1e-9, 1e-4, 0.01, 0.05, 0.5, 2.0]))
        cd = np.sin(np.clip(dip, -np.pi / 2, np.pi / 2)) if rng.random() < 0.9 else rng.uniform(-1.2, 1.2)
        got = W._dip_deviation(cd, np.sqrt(max(0.0, 1.0 - min(1.0, cd * cd))), ref, np.cos(ref), np.sin(ref))
        want = abs(np.arcsin(min(1.0, max(-1.0, cd))) - ref)
        assert abs(got - want) <= 2e-15 + 1e-12 * want, (cd, ref)
        near += want < 0.06
    assert near > 8000  # the series, not arcsin, decided most cases


def test_north_is_recomputed_exactly_when_the_reference_changes():
    wc = np.zeros(W.W_SIZE)
    assert W._north(wc, 0.0) == (1.0, 0.0)  # a zero carry is not taken for a computed 0 rad
    for ref in (0.5, 0.5, 1.0471975511965976, -0.3, -0.3, 0.0):
        assert W._north(wc, ref) == (np.cos(ref), np.sin(ref))


def _two_steps(wc, wp, dip_ref):
    """δ after the restart and two Gauss–Newton steps on ``wc``'s sums (the rule before the skip), from its δ."""
    c = wc.copy()
    cos_ref, sin_ref = W._north(c, dip_ref)
    wa, wm, use_a, use_m, ua, um = W._noises(c, wp, dip_ref)
    assert use_a
    i_t, i_h = 1.0 / max(c[W.W_PT], 1e-12), 1.0 / max(c[W.W_PH], 1e-12)
    north = (0.0, cos_ref, -sin_ref)
    ra, rm = W._restart_from_triad(c, i_t, i_h, ua, wa, use_m, um, north, wm)
    first = np.sqrt(W._gauss_newton(c, i_t, i_h, ra, wa, use_m, rm, north, wm))
    ra, rm = W._rotated(*c[W.W_D:W.W_D + 3], ua, use_m, um)
    W._gauss_newton(c, i_t, i_h, ra, wa, use_m, rm, north, wm)
    return c[W.W_D:W.W_D + 3], first


def test_the_second_step_is_left_out_only_after_a_first_under_1e_3_rad_and_is_small():
    n = 400
    q, gyr = smooth_turn(n, DT)
    rng = np.random.default_rng(2)
    up = frames.gravity_reference(g=9.81)
    north = frames.magnetic_reference(DIP, magnitude=48.0)
    acc = qt.rotate(qt.conjugate(q), np.tile(up, (n, 1))) + rng.normal(0, 0.05, (n, 3))
    mag = qt.rotate(qt.conjugate(q), np.tile(north, (n, 1))) + rng.normal(0, 0.2, (n, 3))
    wp = RecoverySettings().window_params()
    wc = np.zeros(W.W_SIZE)
    start = qt.multiply(qt.from_rotvec(np.radians(30.0) * np.array([0.6, -0.64, 0.48])), q[50])
    W.window_start(wc, start, 0.3, 0.3)
    out = np.empty(4)
    skipped = taken = 0
    for k in range(50, n):
        before = wc.copy()
        W.window_update(wc, gyr[k], acc[k], mag[k], DT, wp, 9.81, 48.0, DIP, k == 50, out)
        at_start = wc.copy()
        at_start[W.W_D:W.W_D + 3] = before[W.W_D:W.W_D + 3]  # this sample's sums, the last sample's δ
        want, first = _two_steps(at_start, wp, DIP)
        got = wc[W.W_D:W.W_D + 3]
        if first > 1e-3:
            taken += 1
            assert np.array_equal(got, want), k
        else:
            skipped += 1
            # Gauss–Newton here contracts by ~0.2 per step (the 30° correction, noisy means): the step left out
            # is a fraction of the first, under 3e-4 rad (the next sample's step starts from what is left).
            assert np.abs(got - want).max() < 0.3 * first, (k, first)
    # The first samples (a 30° correction) take both steps; the later ones mostly one.
    assert taken > 5 and skipped > 150, (taken, skipped)
