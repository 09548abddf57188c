"""The window's session-10 cheaper steps (issue 15), each against the exact computation it replaces.

* the magnet's tracker (:mod:`wsnmocap.hybrid.hard_iron`) learns in the frame of the window's q_base instead of
  keeping a gyro-only orientation of its own: the normal equations of ``b`` are the same for any gyro-only
  orientation of a run (G and C·G, C constant), so the field learned is the same to rounding;
* acc and mag are rotated into q_base's frame by its rotation matrix, built once per sample and shared with the
  tracker (``g·(m − b) = g·m − g·b``), instead of one quaternion rotation each: the window's sums to rounding;
* TRIAD's heading turn from the half-angle formula instead of atan2, cos and sin: TRIAD to rounding.
Quaternions Hamilton, scalar first, sensor→ENU.
"""

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.hybrid import hard_iron as H
from wsnmocap.hybrid import window as W
from wsnmocap.quaternion import mul_s, rotate_s
from wsnmocap.quaternion.kernels import matrix_s, matvec_s

from hard_iron_scene import B, DT, fed, turning  # tests/hard_iron_scene.py


def test_matrix_s_rotates_as_rotate_s():
    rng = np.random.default_rng(3)
    for q in qt.from_rotvec(rng.normal(0.0, 2.0, (500, 3))):
        v = rng.normal(0.0, 50.0, 3)
        np.testing.assert_allclose(matvec_s(matrix_s(*q), *v), rotate_s(*q, *v), rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.reshape(matrix_s(*q), (3, 3)), qt.to_matrix(q), rtol=0, atol=1e-15)


def _learned_in_frame(gyr, mag, c):
    """iron_add_rotated fed the matrix of C·G (G integrated here as iron_add does); returns the normal equations."""
    hc = np.zeros(H.I_SIZE)
    g = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(len(gyr)):
        if k:
            g = qt.normalize(qt.multiply(g, qt.from_rotvec(gyr[k] * DT)))
        r = matrix_s(*qt.multiply(c, g))
        H.iron_add_rotated(hc, 0, r, *matvec_s(r, *mag[k]), *mag[k], DT, np.exp(-DT / 10.0))
    return np.array(H.iron_normal(hc, 0, 0.1))


def test_the_tracker_learns_the_same_field_in_any_frame_of_the_run():
    _, gyr, field, _ = turning(n=600)
    mag = field + B
    own = np.zeros(H.I_SIZE)
    for k in range(len(gyr)):
        H.iron_add(own, 0, *gyr[k], *mag[k], DT, 10.0)
    want = np.array(H.iron_normal(own, 0, 0.1))
    for c in (np.array([1.0, 0.0, 0.0, 0.0]), qt.from_rotvec([0.3, -2.0, 1.1]), qt.from_rotvec([np.pi - 1e-3, 0.0, 0.0])):
        got = _learned_in_frame(gyr, mag, c)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9 * np.abs(want).max())
    # A frame that turns within the run (not a constant C) is another problem: the field comes out wrong.
    hc = np.zeros(H.I_SIZE)
    for k in range(len(gyr)):
        r = matrix_s(*qt.from_rotvec([0.0, 0.0, 0.01 * k]))
        H.iron_add_rotated(hc, 0, r, *matvec_s(r, *mag[k]), *mag[k], DT, np.exp(-DT / 10.0))
    assert np.abs(np.array(H.iron_normal(hc, 0, 0.1)) - want).max() > 1e-3 * np.abs(want).max()


def test_the_window_sums_are_the_rotated_samples_without_the_magnet_where_it_helps():
    """A turning window (q_base far from the identity) with a carried field: Σ q_base·acc and the sum of unit
    q_base·(m − b) or q_base·m, whichever |·| is nearer the earth's field, as NumPy computes them."""
    q, gyr, field, grav = turning(n=120)
    rng = np.random.default_rng(4)
    acc = grav + rng.normal(0.0, 1.0, grav.shape)
    mag = field + rng.normal(0.0, 1.0, field.shape)
    mag[::2] += B  # the magnet on every other sample: both branches
    wp = RecoverySettings().window_params()
    wc = np.zeros(W.W_SIZE)
    W.window_start(wc, q[0], 0.02, 0.02)
    W.window_set_offset(wc, *B)
    sa, sm, out = np.zeros(3), np.zeros(3), np.empty(4)
    for k in range(len(gyr)):
        W.window_update(wc, gyr[k], acc[k], mag[k], DT, wp, 9.81, 48.0, np.radians(65.0), k == 0, out)
        qb = wc[W.W_QB:W.W_QB + 4]
        m = mag[k] - B if abs(np.linalg.norm(mag[k] - B) - 48.0) < abs(np.linalg.norm(mag[k]) - 48.0) else mag[k]
        sa += qt.rotate(qb, acc[k])
        sm += qt.rotate(qb, m / np.linalg.norm(m))
    assert np.abs(qt.multiply(qt.conjugate(q[0]), qb)[0]) < 0.9  # q_base turned far: the rotation matters
    np.testing.assert_allclose(wc[W.W_SA:W.W_SA + 3], sa, rtol=0, atol=1e-11)
    np.testing.assert_allclose(wc[W.W_SM:W.W_SM + 3], sm, rtol=0, atol=1e-12)


def _triad_atan2(ua, use_m, um):
    """TRIAD with the heading turn by atan2, cos and sin (the form before session 10)."""
    c = ua[2]
    t = np.array([1.0 + c, ua[1], -ua[0], 0.0]) if c > -0.999999 else np.array([0.0, 1.0, 0.0, 0.0])
    t = t / np.sqrt(t @ t)
    if not use_m:
        return t
    lx, ly, _ = rotate_s(*t, *um)
    h = np.arctan2(lx, ly)
    return np.array(mul_s(np.cos(0.5 * h), 0.0, 0.0, np.sin(0.5 * h), *t))


def test_triads_heading_by_the_half_angle_is_the_atan2_form_to_rounding():
    rng = np.random.default_rng(8)
    beyond_quarter = 0
    for _ in range(20000):
        ua = rng.normal(size=3)
        ua /= np.linalg.norm(ua)
        um = rng.normal(size=3)
        um /= np.linalg.norm(um)
        got = np.array(W._triad_s(tuple(ua), True, tuple(um)))
        want = _triad_atan2(ua, True, um)
        if got @ want < 0.0:
            got = -got  # the same rotation (the branch beyond a quarter turn may return −q)
        # h is conditioned by the horizontal field's length r: atan2's inputs carry ~1e-16 absolute error.
        lx, ly, _ = rotate_s(*_triad_atan2(ua, False, um), *um)
        r = np.hypot(lx, ly)
        assert np.abs(got - want).max() <= 1e-15 + 2e-16 / r, (ua, um)
        assert abs(got @ got - 1.0) < 1e-15
        beyond_quarter += ly < 0.0
    assert beyond_quarter > 5000
    # A vertical field says nothing about heading: the tilt turn alone, as atan2(0, 0) = 0 gave.
    ua, down = (0.0, 0.0, 1.0), (0.0, 0.0, -1.0)
    np.testing.assert_array_equal(W._triad_s(ua, True, down), W._triad_s(ua, False, down))


def _standalone_normal(gyr, mag, received, tau, prior):
    """The normal equations of ``b`` a standalone tracker (its own gyro orientation) learns from the received rows."""
    hc = np.zeros(H.I_SIZE)
    for _, hc in fed(gyr, mag, received, tau):
        pass
    return np.array(H.iron_normal(hc, 0, prior))


def test_the_estimators_tracker_learns_as_a_standalone_one_outside_windows_too():
    """In the estimator the tracker uses q_base, which must follow the gyro at every received row: before the first
    gap (no window yet), inside a window, and after it closed (``window_tmax``) while the run goes on."""
    from wsnmocap.hybrid import LossTolerantEstimator

    _, gyr, field, grav = turning(n=700)
    mag = field + B
    received = np.ones(len(gyr), bool)
    received[250:256] = False  # the first run has no window; the second's closes after 4 s, 300 rows before its end
    s = RecoverySettings(window_tmax=4.0)
    est = LossTolerantEstimator("madgwick", "interp+window", settings=s)
    est.run(gyr, grav, mag, dt=DT, received=received)
    got = np.array(H.iron_normal(est._wcarry, W.W_IRON, s.window_iron_prior))
    # The first row seeds the filter and is not fed to the kernel.
    want = _standalone_normal(gyr[1:], mag[1:], received[1:], s.window_iron_tau, s.window_iron_prior)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    assert not W.window_active(est._wcarry)


def test_the_noise_terms_share_1_over_n_only_when_every_sample_had_a_usable_mag():
    """``_noises`` computes 1/n once for the acc terms and the mag terms when the two sums have the same count, and
    1/n_m of its own when some samples had no usable mag: R_a and R_m are the stated formulas either way."""
    from wsnmocap.frames import magnetic_reference

    rng = np.random.default_rng(9)
    dip, g_ref, m_ref = np.radians(65.0), 9.81, 48.0
    north = magnetic_reference(dip, magnitude=m_ref)
    wp = RecoverySettings().window_params()
    for missing in (0, 7):
        n = 30
        acc = np.array([0.3, -0.2, g_ref]) + rng.normal(0.0, 1.5, (n, 3))
        mag = north * 1.05 + rng.normal(0.0, 3.0, (n, 3))
        mag[:missing] = np.nan
        wc = np.zeros(W.W_SIZE)
        W.window_start(wc, np.array([1.0, 0.0, 0.0, 0.0]), 0.02, 0.02)
        out = np.empty(4)
        for k in range(n):
            W.window_update(wc, np.zeros(3), acc[k], mag[k], DT, wp, g_ref, m_ref, dip, k == 0, out)
        ok = np.isfinite(mag[:, 0])
        assert wc[W.W_NM] == ok.sum() and wc[W.W_N] == n
        ev = (1.0 + (n - 1) * DT / wp[W.WP_TAU]) ** 2
        mean = acc.mean(axis=0)
        num_a = (wp[W.WP_NOISE] ** 2 + wp[W.WP_SPREAD] ** 2 * ((acc ** 2).sum(axis=1).mean() - mean @ mean) / (mean @ mean)
                 + (wp[W.WP_ACC] * np.abs(np.linalg.norm(acc, axis=1) / g_ref - 1.0).mean()) ** 2)
        units = mag[ok] / np.linalg.norm(mag[ok], axis=1)[:, None]
        ua, um = mean / np.linalg.norm(mean), units.sum(axis=0) / np.linalg.norm(units.sum(axis=0))
        dip_dev = max(0.0, abs(np.arcsin(-ua @ um) - dip) - 2.0 * np.sqrt(num_a / ev))
        dm = wp[W.WP_MAG] * (np.abs(np.linalg.norm(mag[ok], axis=1) / m_ref - 1.0).mean() + dip_dev)
        spread2 = 2.0 * (1.0 - np.linalg.norm(units.sum(axis=0)) / ok.sum())
        num_m = wp[W.WP_NOISE] ** 2 + wp[W.WP_SPREAD] ** 2 * spread2 + dm * dm
        w_a, w_m, use_a, use_m, _, _ = W._noises(wc, wp, dip)
        assert use_a and use_m
        np.testing.assert_allclose([1.0 / w_a, 1.0 / w_m], [num_a / ev, num_m / ev], rtol=1e-9)
